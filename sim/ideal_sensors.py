"""Ideal sensor outputs from a `Trajectory` (method.md §1.4): IMU increments, 600 Hz samples, GNSS.

Steps, all at the trajectory's internal rate (samples t_k = t0 + k·dt):

1. Latitude/longitude on the Earth model from the flat-Earth velocity, φ̇ = V_N/(R_M+h),
   λ̇ = V_E/((R_N+h) cos φ), by the Hermite-corrected trapezoid rule (4th order, uses the
   analytic dV/dt); h = h0 + Up displacement.
2. Gyro ω_B = ω_{B−L} + C_L^B ω_L (Earth + transport rate) and specific force
   f_B = C_L^B (dV/dt + (2Ω_ie + ω_EL) × V + g·up), in a numba kernel; `body_signals_reference`
   computes the same with `nav.earth.gyro_rate_b` / `specific_force_l` (the tests' oracle).
3. Continuous-time signals between samples: on step [t_k, t_k+1] the cubic through the four
   nearest samples (k−1 … k+2; one-sided at the ends). Its integral gives the exact-to-4th-order
   increments Δθ = ∫ω_B dt, Δv = ∫f_B dt over any window (interior full-step weights
   (−1, 13, 13, −1)/24), its values give the 600 Hz samples. Windows need not align with the
   internal grid, so any internal rate works (e.g. 600 Hz → dt = 1 666 667 ns, which is not
   exactly 1/600 s); when it divides the window the interpolation is exact at the samples.

IMU frames: frame j covers (t0 + j·F, t0 + (j+1)·F], F = ``frame_dt_ns`` (10 ms); its time tag
``t_frame_ns`` is the END of the window. Control samples: ``control_sub`` per frame at
t0 + round(q·F/control_sub), q = 1 … control_sub·N, so the last one of each frame falls on the
frame end (the inertial message carries the rates of that instant). Outputs are in the IMU's
axes: x_IMU = C_B^IMU x_B with the optional mounting rotation ``mount`` = C_B^IMU.

Chunked processing: the stencils become one-sided at a chunk's ends (still 4th order, so chunks
differ from one long run only at the quadrature-error level, in the frames next to the cut; a
margin of ≥ 2 samples beyond the windows makes them identical); pass
``geodetic(..., start=previous chunk's last lat/lon)`` so that position carries over.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from daq.gps_time import DEFAULT_LEAP_S, gps_week_tow, utc_to_gps_ns
from nav.constants import WGS84_A, WGS84_E2
from nav.earth import WGS84, Earth, gravity_scalar, gyro_rate_b, specific_force_l
from nav.exceptions import HilnavError
from nav.frames import orthogonality_error
from sim.trajectory import Trajectory


# --------------------------------------------------------------------------- geodetic position
@njit(cache=True)
def _radii(code: int, r: float, lat: float) -> tuple[float, float, float, float]:
    """(R_M, R_N, dR_M/dφ, dR_N/dφ) for the sphere (code 0) or WGS-84 (code 1)."""
    if code == 0:
        return r, r, 0.0, 0.0
    a = WGS84_A
    e2 = WGS84_E2
    s = math.sin(lat)
    c = math.cos(lat)
    w2 = 1.0 - e2 * s * s
    w = math.sqrt(w2)
    rm = a * (1.0 - e2) / (w2 * w)
    rn = a / w
    sc = e2 * s * c
    return rm, rn, 3.0 * rm * sc / w2, rn * sc / w2


@njit(cache=True)
def _rates(
    code: int, r: float, lat: float, h: float, ve: float, vn: float, vu: float, ae: float, an: float
) -> tuple[float, float, float, float]:
    """(φ̇, λ̇, φ̈, λ̈) from position, ENU velocity and its derivative (E, N components)."""
    rm, rn, drm, drn = _radii(code, r, lat)
    cl = math.cos(lat)
    mh = rm + h
    nh = rn + h
    dphi = vn / mh
    dlam = ve / (nh * cl)
    ddphi = an / mh - vn * (vu + drm * dphi) / (mh * mh)
    ddlam = ae / (nh * cl) - ve * (vu + drn * dphi) / (nh * nh * cl) + dlam * math.tan(lat) * dphi
    return dphi, dlam, ddphi, ddlam


@njit(cache=True)
def _lat_rates(
    code: int, r: float, lat: float, h: float, vn: float, vu: float, an: float
) -> tuple[float, float]:
    """(φ̇, φ̈) alone, by the same operations as `_rates` (the corrector needs only these)."""
    rm, _, drm, _ = _radii(code, r, lat)
    mh = rm + h
    dphi = vn / mh
    return dphi, an / mh - vn * (vu + drm * dphi) / (mh * mh)


@njit(cache=True)
def _geodetic_kernel(
    code: int, r: float, lat0: float, lon0: float, prev: np.ndarray, dt: float, h: np.ndarray,
    v: np.ndarray, a: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Offsets (dlat, dlon) from (lat0, lon0) and the rates (n, 2) at the samples, and the state
    (dlat, dlon, φ̇, λ̇, φ̈, λ̈) at the last one. ``prev``: that state at the sample before the
    first (continue from it), or empty (the first sample is the start, offsets 0)."""
    n = h.shape[0]
    dlat = np.empty(n)  # offsets from the origin: accumulated with full relative precision
    dlon = np.empty(n)
    rates = np.empty((n, 2))
    if prev.shape[0] == 6:
        d0, e0, p0, l0, pp0, ll0 = prev[0], prev[1], prev[2], prev[3], prev[4], prev[5]
        first = 0
    else:
        d0, e0 = 0.0, 0.0
        p0, l0, pp0, ll0 = _rates(code, r, lat0, h[0], v[0, 0], v[0, 1], v[0, 2], a[0, 0], a[0, 1])
        dlat[0], dlon[0] = d0, e0
        rates[0, 0], rates[0, 1] = p0, l0
        first = 1
    c = dt * dt / 12.0
    # one Hermite correction: on WGS-84 φ enters φ̇ only through R_M, a fixed point contracting by
    # dt·∂φ̇/∂φ ≈ 4e-13 per pass, so more passes change nothing (3 passes: the same bits over the
    # 20-min cessna-pattern's 1.2 M samples, at 2.2× the cost of this stage)
    iters = 1
    for k1 in range(first, n):
        d = d0 + dt * p0 + 0.5 * dt * dt * pp0  # predictor
        ve, vn, vu, ae, an = v[k1, 0], v[k1, 1], v[k1, 2], a[k1, 0], a[k1, 1]
        for _ in range(iters):  # Hermite corrector
            p1, pp1 = _lat_rates(code, r, lat0 + d, h[k1], vn, vu, an)
            d = d0 + 0.5 * dt * (p0 + p1) + c * (pp0 - pp1)
        p1, l1, pp1, ll1 = _rates(code, r, lat0 + d, h[k1], ve, vn, vu, ae, an)
        e = e0 + 0.5 * dt * (l0 + l1) + c * (ll0 - ll1)
        dlat[k1], dlon[k1] = d, e
        rates[k1, 0], rates[k1, 1] = p1, l1
        d0, e0, p0, l0, pp0, ll0 = d, e, p1, l1, pp1, ll1
    state = np.array([d0, e0, p0, l0, pp0, ll0])
    return dlat, dlon, rates, state


@njit(cache=True)
def _body_kernel(
    code: int, r: float, g: float, u: float, lat: np.ndarray, h: np.ndarray, v: np.ndarray,
    a: np.ndarray, c: np.ndarray, w: np.ndarray, cols: int = 6,
) -> np.ndarray:
    """(n, 6): ω_B = ω_{B−L} + C_L^B ω_L and f_B = C_L^B (a + (2Ω_ie + ω_EL) × V + g up);
    ``cols`` = 12 adds v_B = C_L^B V and the smooth part of f_B, ω_{B−L} × v_B + C_L^B (… + g up)."""
    n = lat.shape[0]
    out = np.empty((n, cols))
    for k in range(n):
        rm, rn, _, _ = _radii(code, r, lat[k])
        sl, cl = math.sin(lat[k]), math.cos(lat[k])
        ve, vn, vu = v[k, 0], v[k, 1], v[k, 2]
        ee = -vn / (rm + h[k])  # ω_EL
        en = ve / (rn + h[k])
        eu = en * sl / cl
        ie_n, ie_u = u * cl, u * sl
        gk = gravity_scalar(code, g, lat[k], h[k])  # as nav.earth.Earth.gravity
        wl0, wl1, wl2 = ee, ie_n + en, ie_u + eu
        x0, x1, x2 = ee, 2.0 * ie_n + en, 2.0 * ie_u + eu
        fe = a[k, 0] + x1 * vu - x2 * vn
        fn = a[k, 1] + x2 * ve - x0 * vu
        fu = a[k, 2] + x0 * vn - x1 * ve + gk
        for i in range(3):
            out[k, i] = w[k, i] + c[k, 0, i] * wl0 + c[k, 1, i] * wl1 + c[k, 2, i] * wl2
            out[k, 3 + i] = c[k, 0, i] * fe + c[k, 1, i] * fn + c[k, 2, i] * fu
        if out.shape[1] == 12:  # v_B = C_L^B V and ω_{B−L} × v_B + C_L^B ((2Ω_ie + ω_EL) × V + g up)
            ge, gn, gu = fe - a[k, 0], fn - a[k, 1], fu - a[k, 2]
            for i in range(3):
                out[k, 6 + i] = c[k, 0, i] * ve + c[k, 1, i] * vn + c[k, 2, i] * vu
            b0, b1, b2 = out[k, 6], out[k, 7], out[k, 8]
            out[k, 9] = w[k, 1] * b2 - w[k, 2] * b1
            out[k, 10] = w[k, 2] * b0 - w[k, 0] * b2
            out[k, 11] = w[k, 0] * b1 - w[k, 1] * b0
            for i in range(3):
                out[k, 9 + i] += c[k, 0, i] * ge + c[k, 1, i] * gn + c[k, 2, i] * gu
    return out


@dataclass(frozen=True)
class GeodeticCarry:
    """Where `geodetic` stands at its last sample: base (lat0, lon0) rad, and ``state`` = the
    offsets from it (rad) and their first and second rates there (rad/s, rad/s²).

    ``geodetic(next_samples, resume=carry)`` continues bit-identically to one long run.
    """

    lat0: float
    lon0: float
    state: tuple[float, float, float, float, float, float]


@dataclass
class Geodetic:
    """Position on the Earth model at the internal samples: lat, lon (rad), h (m), rates (rad/s).

    ``carry``: the integration state at the last sample (None for slices built by hand).
    """

    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    lat_rate: np.ndarray
    lon_rate: np.ndarray
    carry: GeodeticCarry | None = None


def geodetic(
    traj: Trajectory,
    earth: Earth = WGS84,
    *,
    start: tuple[float, float] | None = None,
    resume: GeodeticCarry | None = None,
) -> Geodetic:
    """Integrate φ̇ = V_N/(R_M+h), λ̇ = V_E/((R_N+h) cos φ) over the trajectory (longitude unwrapped).

    ``start`` = (lat, lon) rad of the first sample; give the previous chunk's last values when a
    long trajectory is processed in chunks. Default: the origin, moved by the first sample's
    horizontal displacement (exact for the usual pos[0] = 0). ``resume`` = the previous piece's
    ``carry``, ``traj`` = the samples right after that piece's: bit-identical to one long run.
    """
    lat0, lon0, h0 = traj.origin
    if not (math.isfinite(lat0) and abs(lat0) < math.pi / 2):
        raise HilnavError(f"trajectory origin latitude {lat0!r} rad is outside (−π/2, π/2)")
    h = h0 + traj.pos_enu_m[:, 2]
    prev = np.zeros(0)
    if resume is not None:
        lat0, lon0, prev = resume.lat0, resume.lon0, np.array(resume.state, dtype=float)
    elif start is None:
        rm, rn = earth.radii(lat0)
        e0, n0 = traj.pos_enu_m[0, 0], traj.pos_enu_m[0, 1]
        lat0, lon0 = lat0 + n0 / (float(rm) + h[0]), lon0 + e0 / ((float(rn) + h[0]) * math.cos(lat0))
    else:
        lat0, lon0 = (float(x) for x in start)
        if not (math.isfinite(lat0) and abs(lat0) < math.pi / 2 and math.isfinite(lon0)):
            raise HilnavError(f"geodetic start {start!r} is not a finite (lat, lon) with |lat| < π/2")
    dlat, dlon, rates, state = _geodetic_kernel(
        earth.code,
        earth.radius_m,
        float(lat0),
        float(lon0),
        prev,
        traj.dt_ns * 1e-9,
        np.ascontiguousarray(h),
        np.ascontiguousarray(traj.vel_enu_mps),
        np.ascontiguousarray(traj.acc_enu_mps2),
    )
    lat, lon = lat0 + dlat, lon0 + dlon
    if np.any(np.abs(lat) >= math.pi / 2):
        raise HilnavError("trajectory passes over a pole (|latitude| reaches 90°)")
    carry = GeodeticCarry(float(lat0), float(lon0), tuple(float(x) for x in state))  # type: ignore[arg-type]
    return Geodetic(lat=lat, lon=lon, h=h, lat_rate=rates[:, 0], lon_rate=rates[:, 1], carry=carry)


# --------------------------------------------------------------------------- piecewise-cubic signals
#: signal kinds at a break (a sample where the model's inputs change, e.g. a control update):
#: CONTINUOUS — the value is continuous there (a kink at most: ω, V, C), the break sample is a
#: node of both sides; JUMP — the sample holds the right limit only (dV/dt), the left side must
#: not use it (its cubic is the one through the segment's own samples, extrapolated to the break)
CONTINUOUS = 0
JUMP = 1


@njit(cache=True)
def _stencil(i: int, n: int) -> int:
    j0 = i - 1
    if j0 < 0:
        j0 = 0
    if j0 > n - 4:
        j0 = n - 4
    return j0


@njit(cache=True)
def _nodes(i: int, n: int, every: int, phase: int, kind: int) -> tuple[int, int]:
    """(first node j0, node count m ≤ 4) of the cubic on step i (samples i, i+1).

    Without breaks (``every`` = 0): nodes i−1 … i+2 (one-sided at the ends). With breaks at the
    samples b ≡ −phase (mod every): only nodes of step i's own segment [b, b+every] (JUMP: b+every
    excluded), nearest to i; fewer than 4 when a segment holds fewer samples.
    """
    if every <= 0:
        return _stencil(i, n), 4
    return _nodes_b(i, i - (i + phase) % every, n, every, kind)


@njit(cache=True)
def _nodes_b(i: int, b: int, n: int, every: int, kind: int) -> tuple[int, int]:
    """`_nodes` given the break b at or before step i (b = i − (i + phase) mod every)."""
    if every <= 0:
        return _stencil(i, n), 4
    lo = b if b > 0 else 0
    hi = b + every - kind
    if hi > n - 1:
        hi = n - 1
    m = hi - lo + 1
    if m > 4:
        m = 4
    j0 = i - 1
    if j0 > hi - m + 1:
        j0 = hi - m + 1
    if j0 < lo:
        j0 = lo
    return j0, m


@njit(cache=True)
def _antideriv(u: float) -> tuple[float, float, float, float]:
    """∫_0^u of the Lagrange basis on nodes 0, 1, 2, 3."""
    u2 = u * u
    u3 = u2 * u
    u4 = u3 * u
    a0 = -(0.25 * u4 - 2.0 * u3 + 5.5 * u2 - 6.0 * u) / 6.0
    a1 = (0.25 * u4 - 5.0 * u3 / 3.0 + 3.0 * u2) / 2.0
    a2 = -(0.25 * u4 - 4.0 * u3 / 3.0 + 1.5 * u2) / 2.0
    a3 = (0.25 * u4 - u3 + u2) / 6.0
    return a0, a1, a2, a3


@njit(cache=True)
def _antideriv_m(m: int, u: float) -> tuple[float, float, float, float]:
    """∫_0^u of the Lagrange basis on nodes 0 … m−1 (m = 1 … 4; unused weights 0)."""
    if m == 4:
        return _antideriv(u)
    u2 = u * u
    u3 = u2 * u
    if m == 3:
        return (u3 / 3.0 - 1.5 * u2 + 2.0 * u) / 2.0, -(u3 / 3.0 - u2), (u3 / 3.0 - 0.5 * u2) / 2.0, 0.0
    if m == 2:
        return u - 0.5 * u2, 0.5 * u2, 0.0, 0.0
    return u, 0.0, 0.0, 0.0


@njit(cache=True)
def _basis(u: float) -> tuple[float, float, float, float]:
    return (
        -(u - 1.0) * (u - 2.0) * (u - 3.0) / 6.0,
        u * (u - 2.0) * (u - 3.0) / 2.0,
        -u * (u - 1.0) * (u - 3.0) / 2.0,
        u * (u - 1.0) * (u - 2.0) / 6.0,
    )


@njit(cache=True)
def _basis_m(m: int, u: float) -> tuple[float, float, float, float]:
    """Lagrange basis on nodes 0 … m−1 at u (m = 1 … 4; unused weights 0)."""
    if m == 4:
        return _basis(u)
    if m == 3:
        return 0.5 * (u - 1.0) * (u - 2.0), -u * (u - 2.0), 0.5 * u * (u - 1.0), 0.0
    if m == 2:
        return 1.0 - u, u, 0.0, 0.0
    return 1.0, 0.0, 0.0, 0.0


@njit(cache=True)
def _partial(f: np.ndarray, i: int, s0: float, s1: float, out: np.ndarray) -> None:
    """out += ∫_{s0}^{s1} p_i(s) ds (in steps) of the cubic on step i (no breaks)."""
    n = f.shape[0]
    j0 = _stencil(i, n)
    b0, b1, b2, b3 = _antideriv(i - j0 + s0)
    e0, e1, e2, e3 = _antideriv(i - j0 + s1)
    w0, w1, w2, w3 = e0 - b0, e1 - b1, e2 - b2, e3 - b3
    for c in range(f.shape[1]):
        out[c] += w0 * f[j0, c] + w1 * f[j0 + 1, c] + w2 * f[j0 + 2, c] + w3 * f[j0 + 3, c]


@njit(cache=True)
def _locate(off: int, dt: int, n: int) -> tuple[int, float]:
    k = off // dt
    s = (off - k * dt) / dt
    if k >= n - 1:  # the last sample: end of the last step
        return n - 2, 1.0 + (off - (n - 1) * dt) / dt
    return k, s


@njit(cache=True)
def _locate_all(
    t_ns: np.ndarray, dt_ns: int, n: int, every: int, phase: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`_locate` of every offset (k, s) and (k + phase) mod every (0 without breaks). Increasing
    offsets (the usual case) step forward from the previous one instead of dividing (the same
    integers, hence the same s); others are divided afresh."""
    nq = t_ns.shape[0]
    ks = np.empty(nq, dtype=np.int64)
    ss = np.empty(nq)
    rs = np.empty(nq, dtype=np.int64)
    k = -1
    base = 0  # k·dt_ns
    r = 0  # (k + phase) mod every
    for q in range(nq):
        off = t_ns[q]
        if k >= 0 and off >= base and off - base < 8 * dt_ns:
            while off - base >= dt_ns:
                k += 1
                base += dt_ns
                if every > 0:
                    r += 1
                    if r == every:
                        r = 0
        else:
            k = off // dt_ns
            base = k * dt_ns
            r = (k + phase) % every if every > 0 else 0
        if k >= n - 1:  # the last sample: end of the last step (as _locate)
            ks[q] = n - 2
            ss[q] = 1.0 + (off - (n - 1) * dt_ns) / dt_ns
            rs[q] = (n - 2 + phase) % every if every > 0 else 0
        else:
            ks[q] = k
            ss[q] = (off - base) / dt_ns
            rs[q] = r
    return ks, ss, rs


@njit(cache=True)
def _window_integrals(
    f: np.ndarray, dt_ns: int, bounds_ns: np.ndarray, every: int = 0, phase: int = 0, kind: int = 0
) -> np.ndarray:
    """∫ f dt (f per s, result × s) over [bounds[j], bounds[j+1]] (ns offsets from the first
    sample); stencils broken at every ``every``-th sample (see `_nodes`)."""
    nw, m = bounds_ns.shape[0] - 1, f.shape[1]
    out = np.empty((nw, m))
    _window_integrals_to(f, np.arange(m), dt_ns, bounds_ns, every, phase, kind, out, out[:, m:])
    return out


@njit(cache=True)
def _partial_cols(
    f: np.ndarray, cols: np.ndarray, i: int, s0: float, s1: float, j0: int, m: int, out: np.ndarray
) -> None:
    """out[q] += ∫_{s0}^{s1} p_i(s) ds (in steps) of the polynomial through nodes j0 … j0+m−1 of
    column cols[q] of f."""
    b0, b1, b2, b3 = _antideriv_m(m, i - j0 + s0)
    e0, e1, e2, e3 = _antideriv_m(m, i - j0 + s1)
    w0, w1, w2, w3 = e0 - b0, e1 - b1, e2 - b2, e3 - b3
    for q in range(cols.shape[0]):
        c = cols[q]
        acc = w0 * f[j0, c]
        if m > 1:
            acc += w1 * f[j0 + 1, c]
        if m > 2:
            acc += w2 * f[j0 + 2, c]
        if m > 3:
            acc += w3 * f[j0 + 3, c]
        out[q] += acc


@njit(cache=True)
def _window_integrals_to(
    f: np.ndarray, cols: np.ndarray, dt_ns: int, bounds_ns: np.ndarray, every: int, phase: int, kind: int,
    lo: np.ndarray, hi: np.ndarray,
) -> None:
    """`_window_integrals` of the columns ``cols`` of f in one pass (one locate per bound, one node
    choice per step for all of them), the first lo.shape[1] into lo (nw, ·), the rest into hi:
    the same sums, term for term, as separate calls on those columns."""
    n = f.shape[0]
    mc = cols.shape[0]
    m1 = lo.shape[1]
    nw = bounds_ns.shape[0] - 1
    acc = np.zeros(mc)
    dt = dt_ns * 1e-9
    ks, ss, rs = _locate_all(bounds_ns, dt_ns, n, every, phase)
    for j in range(nw):
        ka, sa, ra = ks[j], ss[j], rs[j]
        kb, sb = ks[j + 1], ss[j + 1]
        acc[:] = 0.0
        j0, mm = _nodes_b(ka, ka - ra, n, every, kind)
        if ka == kb:
            _partial_cols(f, cols, ka, sa, sb, j0, mm, acc)
        else:
            _partial_cols(f, cols, ka, sa, 1.0, j0, mm, acc)
            r = ra
            for i in range(ka + 1, kb):
                if every > 0:
                    r += 1
                    if r == every:
                        r = 0
                j0, mm = _nodes_b(i, i - r, n, every, kind)
                if j0 == i - 1 and mm == 4:  # interior full step: weights (−1, 13, 13, −1)/24
                    for q in range(mc):
                        c = cols[q]
                        acc[q] += (13.0 * (f[i, c] + f[i + 1, c]) - f[i - 1, c] - f[i + 2, c]) / 24.0
                else:
                    _partial_cols(f, cols, i, 0.0, 1.0, j0, mm, acc)
            if sb > 0.0:
                j0, mm = _nodes_b(kb, kb - rs[j + 1], n, every, kind)
                _partial_cols(f, cols, kb, 0.0, sb, j0, mm, acc)
        for q in range(mc):
            if q < m1:
                lo[j, q] = acc[q] * dt
            else:
                hi[j, q - m1] = acc[q] * dt


#: the 12-column body signals' ω_B and smooth-f_B columns (Δθ and Δv by parts)
_OMEGA_SMOOTH = np.array([0, 1, 2, 9, 10, 11], dtype=np.int64)


@njit(cache=True)
def _sample(
    f: np.ndarray, dt_ns: int, t_ns: np.ndarray, every: int = 0, phase: int = 0, kind: int = 0
) -> np.ndarray:
    """Values of the piecewise cubic at ns offsets t_ns from the first sample. With breaks, a
    time exactly on a break takes the segment that ends there (the left limit: the frame it closes)."""
    out = np.empty((t_ns.shape[0], f.shape[1]))
    _sample_to(f, dt_ns, t_ns, every, phase, kind, out, out[:, f.shape[1]:])
    return out


@njit(cache=True)
def _dbasis_m(m: int, u: float) -> tuple[float, float, float, float]:
    """d/du of the Lagrange basis on nodes 0 … m−1 at u (m = 1 … 4; unused weights 0)."""
    if m == 4:
        a, b, c, d = u, u - 1.0, u - 2.0, u - 3.0
        return (
            -(b * c + b * d + c * d) / 6.0,
            (c * d + a * d + a * c) / 2.0,
            -(b * d + a * d + a * b) / 2.0,
            (b * c + a * c + a * b) / 6.0,
        )
    if m == 3:
        return u - 1.5, 2.0 - 2.0 * u, u - 0.5, 0.0
    if m == 2:
        return -1.0, 1.0, 0.0, 0.0
    return 0.0, 0.0, 0.0, 0.0


@njit(cache=True)
def _sample_rates_by_parts(
    sig: np.ndarray, dt_ns: int, t_ns: np.ndarray, every: int, phase: int, rate: np.ndarray,
    acc: np.ndarray,
) -> None:
    """600 Hz samples with breaks every ``every`` samples (columns of ``_body_kernel``: 0:3 ω_B,
    3:6 f_B, 6:9 v_B, 9:12 the continuous rest g = ω_{B−L} × v_B + C_L^B((2Ω_ie + ω_EL) × V + g up),
    so that f_B = dv_B/dt + g).

    ω_B is continuous: its cubic on stencils that stop at the breaks but include both ends
    (CONTINUOUS). f_B jumps at the breaks. With ≥ 3 samples per segment it comes from its own
    polynomial on one-sided stencils (JUMP: the break's right value and the segment's interior
    samples). With fewer (200 Hz: 2, 100 Hz: 1, where JUMP is a linear extrapolation or a
    constant) it comes by parts: dv_B/dt of the Hermite polynomial of v_B through the segment's
    values and the slopes known at its nodes, dv_B/dt = f_B − g at the break (right value) and
    inside (not at the closing break), plus g's interpolant — so it equals the stored f_B at
    those nodes. Measured on the cross-country flown at 2 kHz and sampled at 200 Hz: p99
    1.8e-6 m/s², max 1.1e-3 (JUMP 2.5e-4 and 2.5e-3; the derivative of v_B's Lagrange
    polynomial alone 3.4e-4), at 100 Hz p99 7.8e-4 (JUMP 2.7e-2). Segments cut by the ends of
    the samples (the chunk margins, never queried by the render) use that plain derivative. A
    sample on a break is the left limit (the frame it ends)."""
    n = sig.shape[0]
    dt = dt_ns * 1e-9
    idt = 1.0 / dt
    jump = every >= 3
    coef = np.zeros((3, 4))  # the current segment's dv_B/dt polynomial per axis (s0, a2, a3, a4)
    seg = -(1 << 62)  # its break
    ks, ss, rs = _locate_all(t_ns, dt_ns, n, every, phase)
    for q in range(t_ns.shape[0]):
        k, s, r = ks[q], ss[q], rs[q]
        if every > 0 and s == 0.0 and k > 0 and r == 0:
            k, s, r = k - 1, 1.0, every - 1
        b = k - r  # the segment's break
        j0, mm = _nodes_b(k, b, n, every, CONTINUOUS)
        u = k - j0 + s
        w0, w1, w2, w3 = _basis_m(mm, u)
        for c in range(3):
            v = w0 * sig[j0, c]
            if mm > 1:
                v += w1 * sig[j0 + 1, c]
            if mm > 2:
                v += w2 * sig[j0 + 2, c]
            if mm > 3:
                v += w3 * sig[j0 + 3, c]
            rate[q, c] = v
        if jump:
            j1, m1 = _nodes_b(k, b, n, every, JUMP)
            e0, e1, e2, e3 = _basis_m(m1, k - j1 + s)
            for c in range(3):
                v = e0 * sig[j1, 3 + c]
                if m1 > 1:
                    v += e1 * sig[j1 + 1, 3 + c]
                if m1 > 2:
                    v += e2 * sig[j1 + 2, 3 + c]
                if m1 > 3:
                    v += e3 * sig[j1 + 3, 3 + c]
                acc[q, c] = v
            continue
        hermite = b >= 0 and b + every <= n - 1 and every >= 1
        uu = (k - b) + s  # steps from the break
        if hermite and b != seg:  # a new segment: its polynomial, once for its six samples
            seg = b
            for c in range(3):
                v0 = sig[b, 6 + c]
                s0 = (sig[b, 3 + c] - sig[b, 9 + c]) * dt  # dv_B/dt at the break, per step
                if every == 1:  # v0, v1, slope at 0: a quadratic
                    coef[c, 0], coef[c, 1], coef[c, 2], coef[c, 3] = s0, sig[b + 1, 6 + c] - v0 - s0, 0.0, 0.0
                else:  # every == 2: v0, v1, v2, slopes at 0 and 1: a quartic
                    s1 = (sig[b + 1, 3 + c] - sig[b + 1, 9 + c]) * dt
                    aa = sig[b + 1, 6 + c] - v0 - s0
                    bb = sig[b + 2, 6 + c] - v0 - 2.0 * s0
                    cc = s1 - s0
                    a4 = 0.25 * (bb + 4.0 * aa - 4.0 * cc)
                    a3 = cc - 2.0 * aa - 2.0 * a4
                    coef[c, 0], coef[c, 1], coef[c, 2], coef[c, 3] = s0, aa - a3 - a4, a3, a4
        d0, d1, d2, d3 = _dbasis_m(mm, u)
        for c in range(3):
            g = w0 * sig[j0, 9 + c]
            if mm > 1:
                g += w1 * sig[j0 + 1, 9 + c]
            if mm > 2:
                g += w2 * sig[j0 + 2, 9 + c]
            if mm > 3:
                g += w3 * sig[j0 + 3, 9 + c]
            if hermite:  # P'(u) = s0 + 2 a2 u + 3 a3 u² + 4 a4 u³
                dv = coef[c, 0] + uu * (2.0 * coef[c, 1] + uu * (3.0 * coef[c, 2] + uu * 4.0 * coef[c, 3]))
            else:
                dv = d0 * sig[j0, 6 + c]
                if mm > 1:
                    dv += d1 * sig[j0 + 1, 6 + c]
                if mm > 2:
                    dv += d2 * sig[j0 + 2, 6 + c]
                if mm > 3:
                    dv += d3 * sig[j0 + 3, 6 + c]
            acc[q, c] = dv * idt + g


@njit(cache=True)
def _sample_to(
    f: np.ndarray, dt_ns: int, t_ns: np.ndarray, every: int, phase: int, kind: int, lo: np.ndarray,
    hi: np.ndarray,
) -> None:
    """`_sample` into two outputs: columns 0 … m1−1 of f into lo (nq, m1), the rest into hi."""
    n, m = f.shape[0], f.shape[1]
    m1 = lo.shape[1]
    ks, ss, rs = _locate_all(t_ns, dt_ns, n, every, phase)
    for q in range(t_ns.shape[0]):
        k, s, r = ks[q], ss[q], rs[q]
        if every > 0 and s == 0.0 and k > 0 and r == 0:
            k, s, r = k - 1, 1.0, every - 1
        j0, mm = _nodes_b(k, k - r, n, every, kind)
        w0, w1, w2, w3 = _basis_m(mm, k - j0 + s)
        if mm == 4:  # the usual full stencil: the same sums, without the per-term tests
            for c in range(m1):
                lo[q, c] = w0 * f[j0, c] + w1 * f[j0 + 1, c] + w2 * f[j0 + 2, c] + w3 * f[j0 + 3, c]
            for c in range(m1, m):
                hi[q, c - m1] = w0 * f[j0, c] + w1 * f[j0 + 1, c] + w2 * f[j0 + 2, c] + w3 * f[j0 + 3, c]
            continue
        if mm == 2:  # two nodes (e.g. a JUMP segment of two steps at 200 Hz): the same two terms
            for c in range(m1):
                lo[q, c] = w0 * f[j0, c] + w1 * f[j0 + 1, c]
            for c in range(m1, m):
                hi[q, c - m1] = w0 * f[j0, c] + w1 * f[j0 + 1, c]
            continue
        if mm == 3:
            for c in range(m1):
                lo[q, c] = w0 * f[j0, c] + w1 * f[j0 + 1, c] + w2 * f[j0 + 2, c]
            for c in range(m1, m):
                hi[q, c - m1] = w0 * f[j0, c] + w1 * f[j0 + 1, c] + w2 * f[j0 + 2, c]
            continue
        for c in range(m):
            v = w0 * f[j0, c]
            if mm > 1:
                v += w1 * f[j0 + 1, c]
            if mm > 2:
                v += w2 * f[j0 + 2, c]
            if mm > 3:
                v += w3 * f[j0 + 3, c]
            if c < m1:
                lo[q, c] = v
            else:
                hi[q, c - m1] = v


def _breaks(breaks: tuple[int, int] | None) -> tuple[int, int]:
    if breaks is None:
        return 0, 0
    every, phase = (int(x) for x in breaks)
    if every < 1:
        raise HilnavError(f"breaks: period {every!r} must be a whole number of samples >= 1")
    return every, phase % every


def integrate_windows(
    f: np.ndarray, dt_ns: int, bounds_ns: np.ndarray, *, breaks: tuple[int, int] | None = None,
    kind: int = CONTINUOUS,
) -> np.ndarray:
    """∫ f dt over consecutive windows [bounds[j], bounds[j+1]] of a signal sampled every dt_ns.

    ``f`` (n ≥ 4, m) samples at 0, dt, 2dt, …; ``bounds_ns`` int64 offsets within [0, (n−1)·dt].
    4th-order (piecewise-cubic) quadrature, exactly additive over adjacent windows.
    ``breaks`` = (every, phase): the model's inputs change at the samples k with
    (k + phase) % every == 0; no stencil crosses them (``kind``: CONTINUOUS or JUMP, see there).
    """
    f = np.ascontiguousarray(f, dtype=float)
    if f.ndim != 2 or f.shape[0] < 4:
        raise HilnavError(f"integrate_windows needs at least 4 samples of shape (n, m), got {f.shape}")
    b = np.asarray(bounds_ns, dtype=np.int64)
    if len(b) and (b[0] < 0 or b[-1] > (f.shape[0] - 1) * dt_ns or np.any(np.diff(b) < 0)):
        raise HilnavError("integrate_windows: window bounds must be increasing and inside the samples")
    every, phase = _breaks(breaks)
    return _window_integrals(f, int(dt_ns), b, every, phase, int(kind))


def sample_signal(
    f: np.ndarray, dt_ns: int, t_ns: np.ndarray, *, breaks: tuple[int, int] | None = None,
    kind: int = CONTINUOUS,
) -> np.ndarray:
    """Values of the same piecewise cubic at ns offsets ``t_ns`` (inside the samples' span)."""
    f = np.ascontiguousarray(f, dtype=float)
    t = np.asarray(t_ns, dtype=np.int64)
    if f.ndim != 2 or f.shape[0] < 4:
        raise HilnavError(f"sample_signal needs at least 4 samples of shape (n, m), got {f.shape}")
    if len(t) and (t.min() < 0 or t.max() > (f.shape[0] - 1) * dt_ns):
        raise HilnavError("sample_signal: times must lie inside the samples' span")
    every, phase = _breaks(breaks)
    return _sample(f, int(dt_ns), t, every, phase, int(kind))


# --------------------------------------------------------------------------- truth at any time
@dataclass
class TruthAt:
    """Trajectory truth interpolated at times ``t_ns`` (cubic Hermite; exact at the samples)."""

    t_ns: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    pos_enu_m: np.ndarray
    vel_enu: np.ndarray
    c_bl: np.ndarray
    omega_bl_b: np.ndarray


def truth_at(traj: Trajectory, geo: Geodetic, t_ns: np.ndarray, *, views: bool = False) -> TruthAt:
    """Position, velocity, attitude at arbitrary times inside the trajectory (exact at samples).

    ``views=True``: times evenly spaced on the sample grid give strided views of the trajectory's
    arrays (no gather; read-only use, e.g. straight into a recording) instead of copies.

    Between samples: cubic Hermite for position (with V), velocity (with dV/dt), lat/lon (with
    their rates); C_B^L = C_k exp([θ×]), θ the rotation vector of the partial step: the integral of
    the piecewise-cubic ω_{B−L} plus the coning term τ³/12 · ω_k × ω̇.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    n, dtn = len(traj), traj.dt_ns
    off = t - traj.t0_ns
    if len(t) and (off.min() < 0 or off.max() > (n - 1) * dtn):
        raise HilnavError("truth_at: times outside the trajectory")
    if np.all(off % dtn == 0):  # on the grid: the samples themselves
        k = off // dtn
        step = int(k[1] - k[0]) if len(k) > 1 else 1
        if views and step > 0 and np.all(np.diff(k) == step):  # evenly spaced: strided views
            sl = slice(int(k[0]), int(k[-1]) + 1, step)
            return TruthAt(
                t_ns=t, lat=geo.lat[sl], lon=geo.lon[sl], h=geo.h[sl], pos_enu_m=traj.pos_enu_m[sl],
                vel_enu=traj.vel_enu_mps[sl], c_bl=traj.c_bl[sl], omega_bl_b=traj.omega_bl_b[sl],
            )
        return TruthAt(
            t_ns=t, lat=geo.lat[k], lon=geo.lon[k], h=geo.h[k], pos_enu_m=traj.pos_enu_m[k],
            vel_enu=traj.vel_enu_mps[k], c_bl=traj.c_bl[k], omega_bl_b=traj.omega_bl_b[k],
        )
    pos, vel, ll, c, w = _truth_kernel(
        np.ascontiguousarray(traj.pos_enu_m), np.ascontiguousarray(traj.vel_enu_mps),
        np.ascontiguousarray(traj.acc_enu_mps2), np.ascontiguousarray(traj.c_bl),
        np.ascontiguousarray(traj.omega_bl_b), np.stack([geo.lat, geo.lon], 1),
        np.stack([geo.lat_rate, geo.lon_rate], 1), int(dtn), off,
    )
    return TruthAt(
        t_ns=t, lat=ll[:, 0], lon=ll[:, 1], h=traj.origin[2] + pos[:, 2], pos_enu_m=pos, vel_enu=vel,
        c_bl=c, omega_bl_b=w,
    )


@njit(cache=True)
def _herm(y: np.ndarray, yd: np.ndarray, k: int, s: float, dt: float, out: np.ndarray) -> None:
    s2 = s * s
    s3 = s2 * s
    h00, h10, h01, h11 = 2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * dt, -2 * s3 + 3 * s2, (s3 - s2) * dt
    for c in range(y.shape[1]):
        out[c] = h00 * y[k, c] + h10 * yd[k, c] + h01 * y[k + 1, c] + h11 * yd[k + 1, c]


@njit(cache=True)
def _truth_kernel(
    pos: np.ndarray, vel: np.ndarray, acc: np.ndarray, cbl: np.ndarray, w: np.ndarray,
    ll: np.ndarray, llr: np.ndarray, dt_ns: int, off: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cubic Hermite pos/vel/lat-lon and C_k·exp([θ×]) at ns offsets ``off`` (see `truth_at`)."""
    m = off.shape[0]
    n = pos.shape[0]
    po, vo, lo, wo = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 2)), np.empty((m, 3))
    co = np.empty((m, 3, 3))
    dt = dt_ns * 1e-9
    th = np.zeros(3)
    for q in range(m):
        k = min(off[q] // dt_ns, n - 2)
        s = (off[q] - k * dt_ns) / dt_ns
        _herm(pos, vel, k, s, dt, po[q])
        _herm(vel, acc, k, s, dt, vo[q])
        _herm(ll, llr, k, s, dt, lo[q])
        j0 = _stencil(k, n)
        b0, b1, b2, b3 = _basis(k - j0 + s)
        for c in range(3):
            wo[q, c] = b0 * w[j0, c] + b1 * w[j0 + 1, c] + b2 * w[j0 + 2, c] + b3 * w[j0 + 3, c]
        # rotation vector of the partial step: ∫ω (the sensors' cubic) + coning τ³/12 ω_k × ω̇
        th[:] = 0.0
        _partial(w, k, 0.0, s, th)
        g = dt * dt * s * s * s / 12.0  # τ³/12 · ω_k × (ω_k+1 − ω_k)/dt
        d0, d1, d2 = w[k + 1, 0] - w[k, 0], w[k + 1, 1] - w[k, 1], w[k + 1, 2] - w[k, 2]
        x = dt * th[0] + g * (w[k, 1] * d2 - w[k, 2] * d1)
        y = dt * th[1] + g * (w[k, 2] * d0 - w[k, 0] * d2)
        z = dt * th[2] + g * (w[k, 0] * d1 - w[k, 1] * d0)
        a2 = x * x + y * y + z * z
        if a2 < 1e-16:
            s1, s2 = 1.0 - a2 / 6.0, 0.5 - a2 / 24.0
        else:
            a = math.sqrt(a2)
            s1, s2 = math.sin(a) / a, (1.0 - math.cos(a)) / a2
        # R = I + s1 K + s2 K², K = [θ×]
        r00, r11, r22 = 1.0 - s2 * (y * y + z * z), 1.0 - s2 * (x * x + z * z), 1.0 - s2 * (x * x + y * y)
        r01, r10 = -s1 * z + s2 * x * y, s1 * z + s2 * x * y
        r02, r20 = s1 * y + s2 * x * z, -s1 * y + s2 * x * z
        r12, r21 = -s1 * x + s2 * y * z, s1 * x + s2 * y * z
        for i in range(3):
            ci0, ci1, ci2 = cbl[k, i, 0], cbl[k, i, 1], cbl[k, i, 2]
            co[q, i, 0] = ci0 * r00 + ci1 * r10 + ci2 * r20
            co[q, i, 1] = ci0 * r01 + ci1 * r11 + ci2 * r21
            co[q, i, 2] = ci0 * r02 + ci1 * r12 + ci2 * r22
    return po, vo, lo, co, wo


@njit(cache=True)
def _quat_kernel(c: np.ndarray) -> np.ndarray:
    """q_B^L (n, 4) from C_B^L (n, 3, 3): nav.frames.dcm_to_quat's Shepperd branches, operation
    for operation (same bits), compiled (the vectorised version cost ~0.07 s per hour of truth)."""
    n = c.shape[0]
    q = np.empty((n, 4))
    for k in range(n):
        a00, a01, a02 = c[k, 0, 0], c[k, 0, 1], c[k, 0, 2]
        a10, a11, a12 = c[k, 1, 0], c[k, 1, 1], c[k, 1, 2]
        a20, a21, a22 = c[k, 2, 0], c[k, 2, 1], c[k, 2, 2]
        tr = a00 + a11 + a22
        best, choice = tr, 0
        if a00 > best:
            best, choice = a00, 1
        if a11 > best:
            best, choice = a11, 2
        if a22 > best:
            choice = 3
        if choice == 0:
            s = 2.0 * math.sqrt(1.0 + tr)
            w, x, y, z = 0.25 * s, (a21 - a12) / s, (a02 - a20) / s, (a10 - a01) / s
        elif choice == 1:
            s = 2.0 * math.sqrt(1.0 + a00 - a11 - a22)
            w, x, y, z = (a21 - a12) / s, 0.25 * s, (a01 + a10) / s, (a02 + a20) / s
        elif choice == 2:
            s = 2.0 * math.sqrt(1.0 - a00 + a11 - a22)
            w, x, y, z = (a02 - a20) / s, (a01 + a10) / s, 0.25 * s, (a12 + a21) / s
        else:
            s = 2.0 * math.sqrt(1.0 - a00 - a11 + a22)
            w, x, y, z = (a10 - a01) / s, (a02 + a20) / s, (a12 + a21) / s, 0.25 * s
        nrm = math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / nrm, x / nrm, y / nrm, z / nrm
        if w < 0.0:
            w, x, y, z = -w, -x, -y, -z
        q[k, 0], q[k, 1], q[k, 2], q[k, 3] = w, x, y, z
    return q


def dcm_to_quat_fast(c_bl: np.ndarray) -> np.ndarray:
    """q_B^L (scalar first, ≥ 0) of C_B^L (n, 3, 3); the same bits as nav.frames.dcm_to_quat."""
    c = np.asarray(c_bl)
    if c.ndim == 3 and c.shape[1:] == (3, 3) and c.dtype == np.float64:  # any strides: read in place
        return _quat_kernel(c)
    return _quat_kernel(np.ascontiguousarray(c, dtype=float).reshape(-1, 3, 3))


# --------------------------------------------------------------------------- IMU
@dataclass
class IdealImu:
    """Ideal IMU outputs (IMU axes) and truth at the frame boundaries.

    t_frame_ns (N,): end of each frame window (int ns); dtheta (N,3) rad = ∫ω dt, dv (N,3) m/s = ∫f dt
    t_ctrl_ns (sub·N,): control sample times; rate (sub·N,3) rad/s; accel (sub·N,3) m/s² (specific force)
    t_truth_ns, lat, lon, h, vel_enu, c_bl: N+1 boundaries; index 0 = start of frame 0, index j+1 =
    t_frame_ns[j]. c_bl is the BODY attitude C_B^L; ``c_imu_l`` the IMU's, C_B^L (C_B^IMU)ᵀ.
    """

    frame_dt_ns: int
    t_frame_ns: np.ndarray
    dtheta: np.ndarray
    dv: np.ndarray
    t_ctrl_ns: np.ndarray
    rate: np.ndarray
    accel: np.ndarray
    t_truth_ns: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    vel_enu: np.ndarray
    c_bl: np.ndarray
    mount: np.ndarray
    earth: Earth

    @property
    def c_imu_l(self) -> np.ndarray:
        """C_IMU^L at the frame boundaries (N+1, 3, 3)."""
        return self.c_bl @ self.mount.T


def check_mount(mount: np.ndarray | None) -> np.ndarray:
    """C_B^IMU as a (3,3) rotation; identity if None; HilnavError if not a proper rotation."""
    if mount is None:
        return np.eye(3)
    m = np.asarray(mount, dtype=float)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise HilnavError(f"IMU mount C_B^IMU must be a finite 3×3 matrix, got shape {m.shape}")
    if orthogonality_error(m) > 1e-9 or np.linalg.det(m) < 0:
        raise HilnavError("IMU mount C_B^IMU must be a proper rotation (orthonormal, det +1)")
    return m


def body_signals(traj: Trajectory, geo: Geodetic, earth: Earth) -> tuple[np.ndarray, np.ndarray]:
    """(ω_B rad/s, f_B m/s²) in body axes at the internal samples (method.md §1.4); numba."""
    sig = _body_signals(traj, geo, earth)
    return sig[:, :3], sig[:, 3:]


def _body_signals(traj: Trajectory, geo: Geodetic, earth: Earth, cols: int = 6) -> np.ndarray:
    return _body_kernel(
        earth.code, earth.radius_m, earth.g_mps2, earth.rate_radps, geo.lat, geo.h,
        np.ascontiguousarray(traj.vel_enu_mps), np.ascontiguousarray(traj.acc_enu_mps2),
        np.ascontiguousarray(traj.c_bl), np.ascontiguousarray(traj.omega_bl_b), cols,
    )


def _need_four(traj: Trajectory) -> None:
    if len(traj) < 4:  # the cubic stencils index 4 samples (numba would wrap a −1 index)
        raise HilnavError(f"imu_increments needs at least 4 trajectory samples, got {len(traj)}")


def imu_increments(
    traj: Trajectory, geo: Geodetic, earth: Earth, bounds_ns: np.ndarray, t_ctrl_ns: np.ndarray,
    breaks: tuple[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(Δθ|Δv per window (nw, 6), ω_B|f_B at the control times (nc, 6)), body axes, from the
    trajectory's samples; ``bounds_ns``/``t_ctrl_ns`` ns offsets from its first sample.

    ``breaks`` = (every, phase): the vehicle's inputs (controls) change at the samples k with
    (k + phase) % every == 0, where dV/dt jumps and ω, V, C have kinks. Then Δv is taken by parts
    so that dV/dt never enters: with v_B = C_L^B V and dC_B^L/dt = C_B^L [ω_{B−L}×],
    C_L^B dV/dt = dv_B/dt + ω_{B−L} × v_B, hence

        ∫ f_B dt = v_B(t_b) − v_B(t_a) + ∫ (ω_{B−L} × v_B + C_L^B ((2Ω_ie + ω_EL) × V + g up)) dt,

    whose integrand is continuous: any jump of the forces (controls, the wind, both held over a
    control step) is only a kink in it; its stencils stop at the breaks (kind CONTINUOUS: 4th
    order again inside each control span). Δθ = ∫ω_B on the same broken stencils: ω is
    continuous with kinks at the breaks only (sim.flight steps the wind there too; when the wind
    stepped every internal step, its kinks made the global stencils the better choice — now the
    broken ones cut the 400 Hz pattern's attitude closure error 15-fold, docs/scenes.md). The
    control samples: ω_B on the same broken stencils, f_B on one-sided ones or, with fewer than
    4 samples per control step, by parts (:func:`_sample_rates_by_parts`); a sample on a break
    is the left limit (the frame it ends).
    """
    dtn = int(traj.dt_ns)
    _need_four(traj)
    if breaks is None:
        sig = _body_signals(traj, geo, earth)
        return _window_integrals(sig, dtn, bounds_ns), _sample(sig, dtn, t_ctrl_ns)
    every, phase = _breaks(breaks)
    sig = _body_signals(traj, geo, earth, 12)
    inc = np.empty((len(bounds_ns) - 1, 6))  # column views: numba reads them in place (no copies)
    inc[:, :3] = _window_integrals(sig[:, :3], dtn, bounds_ns, every, phase, CONTINUOUS)
    inc[:, 3:] = _window_integrals(sig[:, 9:], dtn, bounds_ns, every, phase, CONTINUOUS)
    vb = _sample(sig[:, 6:9], dtn, bounds_ns, every, phase, CONTINUOUS)
    inc[:, 3:] += vb[1:] - vb[:-1]
    ctrl = np.empty((len(t_ctrl_ns), 6))
    _sample_rates_by_parts(sig, dtn, t_ctrl_ns, every, phase, ctrl[:, :3], ctrl[:, 3:])
    return inc, ctrl


def imu_increments_split(
    traj: Trajectory, geo: Geodetic, earth: Earth, bounds_ns: np.ndarray, t_ctrl_ns: np.ndarray,
    breaks: tuple[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`imu_increments` as four C-contiguous (n, 3) arrays (Δθ rad, Δv m/s, ω_B rad/s, f_B m/s²),
    the same values, each computed into its own array (no column copies afterwards)."""
    dtn = int(traj.dt_ns)
    _need_four(traj)
    if breaks is None:
        inc, ctrl = imu_increments(traj, geo, earth, bounds_ns, t_ctrl_ns)
        c = np.ascontiguousarray
        return c(inc[:, :3]), c(inc[:, 3:]), c(ctrl[:, :3]), c(ctrl[:, 3:])
    every, phase = _breaks(breaks)
    sig = _body_signals(traj, geo, earth, 12)
    nw = len(bounds_ns) - 1
    dth, dv = np.empty((nw, 3)), np.empty((nw, 3))
    _window_integrals_to(sig, _OMEGA_SMOOTH, dtn, bounds_ns, every, phase, CONTINUOUS, dth, dv)
    vb = _sample(sig[:, 6:9], dtn, bounds_ns, every, phase, CONTINUOUS)
    dv += vb[1:] - vb[:-1]
    rate, acc = np.empty((len(t_ctrl_ns), 3)), np.empty((len(t_ctrl_ns), 3))
    _sample_rates_by_parts(sig, dtn, t_ctrl_ns, every, phase, rate, acc)
    return dth, dv, rate, acc


def body_signals_reference(traj: Trajectory, geo: Geodetic, earth: Earth) -> tuple[np.ndarray, np.ndarray]:
    """The same as `body_signals` through `nav.earth.gyro_rate_b` / `specific_force_l` (test oracle)."""
    v = traj.vel_enu_mps
    omega_l = earth.omega_l(v, geo.lat, geo.h)
    w_b = gyro_rate_b(traj.c_bl, traj.omega_bl_b, omega_l)
    f_l = specific_force_l(earth, traj.acc_enu_mps2, v, geo.lat, geo.h)
    f_b = np.einsum("nji,nj->ni", traj.c_bl, f_l)
    return w_b, f_b


def ideal_imu(
    traj: Trajectory,
    *,
    earth: Earth = WGS84,
    frame_dt_ns: int = 10_000_000,
    control_sub: int = 6,
    mount: np.ndarray | None = None,
    earth_rate: bool = True,
    geo: Geodetic | None = None,
    breaks: tuple[int, int] | None = None,
) -> IdealImu:
    """Ideal Δθ, Δv per frame and ``control_sub`` rate/acceleration samples per frame.

    ``earth_rate=False`` drops Ω_ie everywhere (gyros and Coriolis; debugging only). ``geo``
    reuses a `geodetic` result computed with the same ``earth``. Needs ≥ 4 internal samples.
    ``breaks`` = (every, phase): samples where the vehicle's inputs change (`imu_increments`).
    """
    if not isinstance(frame_dt_ns, int | np.integer) or frame_dt_ns <= 0:
        raise HilnavError(f"ideal_imu: frame_dt_ns must be a positive integer, got {frame_dt_ns!r}")
    if not isinstance(control_sub, int | np.integer) or control_sub < 1:
        raise HilnavError(f"ideal_imu: control_sub must be an integer >= 1, got {control_sub!r}")
    if len(traj) < 4:
        raise HilnavError(f"ideal_imu: trajectory has {len(traj)} samples, needs at least 4")
    m = check_mount(mount)
    if not earth_rate:
        earth = dataclasses.replace(earth, rate_radps=0.0)
        geo = None
    if geo is None:
        geo = geodetic(traj, earth)
    span = (len(traj) - 1) * traj.dt_ns
    nf = span // frame_dt_ns
    if nf < 1:
        raise HilnavError(f"ideal_imu: trajectory span {span} ns is shorter than a frame ({frame_dt_ns} ns)")
    bounds = np.arange(nf + 1, dtype=np.int64) * np.int64(frame_dt_ns)
    q = np.arange(1, control_sub * nf + 1, dtype=np.int64)
    t_ctrl = (2 * q * np.int64(frame_dt_ns) + control_sub) // (2 * control_sub)
    inc, ctrl = imu_increments(traj, geo, earth, bounds, t_ctrl, breaks)
    truth = truth_at(traj, geo, traj.t0_ns + bounds)
    def axes(x: np.ndarray) -> np.ndarray:  # body → IMU axes (a plain copy without a mount)
        x = np.ascontiguousarray(x)
        return x if mount is None else x @ m.T

    return IdealImu(
        frame_dt_ns=int(frame_dt_ns),
        t_frame_ns=traj.t0_ns + bounds[1:],
        dtheta=axes(inc[:, :3]),
        dv=axes(inc[:, 3:]),
        t_ctrl_ns=traj.t0_ns + t_ctrl,
        rate=axes(ctrl[:, :3]),
        accel=axes(ctrl[:, 3:]),
        t_truth_ns=truth.t_ns,
        lat=truth.lat,
        lon=truth.lon,
        h=truth.h,
        vel_enu=truth.vel_enu,
        c_bl=truth.c_bl,
        mount=m,
        earth=earth,
    )


# --------------------------------------------------------------------------- GNSS
@dataclass
class IdealGnss:
    """Ideal GNSS antenna position/velocity at the epochs.

    t_ns: epoch times on the trajectory's clock (int ns); gps_ns: the same instants as GPS time
    (ns since 1980-01-06T00:00:00, no leap seconds); lat, lon (rad), h (m), vel_enu (m/s).
    """

    t_ns: np.ndarray
    gps_ns: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    vel_enu: np.ndarray

    @property
    def gps_week(self) -> np.ndarray:
        return gps_week_tow(self.gps_ns)[0]

    @property
    def tow_ns(self) -> np.ndarray:
        """Time of week, ns."""
        return gps_week_tow(self.gps_ns)[1]


def utc_to_unix_ns(utc: str | int) -> int:
    """ISO-8601 UTC text (``2026-01-01T00:00:00Z``) or int ns since the Unix epoch → int ns
    (also the scene's ``start_utc`` check); HilnavError (a ValueError) for anything else."""
    if isinstance(utc, int | np.integer):
        return int(utc)
    try:
        t = np.datetime64(str(utc).strip().rstrip("Zz"), "ns")
    except ValueError:
        t = np.datetime64("NaT")
    if np.isnat(t):
        raise HilnavError(f"{utc!r} is not an ISO-8601 UTC time such as 2026-01-01T00:00:00Z")
    return int(t.astype(np.int64))


def ideal_gnss(
    traj: Trajectory,
    *,
    rate_hz: int = 10,
    lever_arm_b: np.ndarray | None = None,
    utc_start: str | int = "2026-01-01T00:00:00Z",
    leap_seconds: int = DEFAULT_LEAP_S,
    earth: Earth = WGS84,
    geo: Geodetic | None = None,
) -> IdealGnss:
    """GNSS epochs on the GPS-time grid (multiples of 1/rate_hz s of GPS time) inside the trajectory.

    The trajectory's t0_ns is the instant ``utc_start`` (UTC); GPS = UTC + ``leap_seconds``.
    With ``lever_arm_b`` = l (m, body axes) the antenna is at r + d, d = C_B^L l (lat/lon/h moved
    by d to first order in d/R), and its velocity is the Earth-relative one in the ANTENNA's
    local ENU, as a receiver reports it. Relative to Earth, in the vehicle's L (which turns by
    ω_EL): d/dt|_E d = Ċ l + ω_EL × d = C (ω_{B−L} × l) + ω_EL × d; the antenna's ENU is L
    turned by ρ(d) = ω_EL's formula with V → d, (−d_N/(R_M+h), d_E/(R_N+h), d_E tan φ/(R_N+h)), so

        v_a = u + ω_EL × d − ρ(d) × u,   u = v + C (ω_{B−L} × l)     (first order in d/R)

    — the time derivative of the antenna's lat/lon/h to that order (tested by differencing them;
    what is left, ~|Ċ l|·|d|/R, is the first-order position mapping's own error).
    """
    allowed = [r for r in range(1, 21) if 1_000_000_000 % r == 0]
    if not isinstance(rate_hz, int | np.integer) or rate_hz not in allowed:
        raise HilnavError(f"ideal_gnss: rate_hz {rate_hz!r} not allowed; allowed: {allowed}")
    if not isinstance(leap_seconds, int | np.integer) or not 0 <= leap_seconds <= 100:
        raise HilnavError(f"ideal_gnss: leap_seconds must be an integer in 0…100, got {leap_seconds!r}")
    if geo is None:
        geo = geodetic(traj, earth)
    period = 1_000_000_000 // int(rate_hz)
    offset = int(utc_to_gps_ns(utc_to_unix_ns(utc_start), int(leap_seconds)))
    gps0 = offset  # GPS time of t0
    gps_end = offset + (len(traj) - 1) * traj.dt_ns
    first = -(-gps0 // period) * period
    ne = (gps_end - first) // period + 1 if gps_end >= first else 0
    gps = first + np.arange(ne, dtype=np.int64) * np.int64(period)
    t = gps - offset + traj.t0_ns
    tr = truth_at(traj, geo, t)
    lat, lon, h, vel = tr.lat, tr.lon, tr.h, tr.vel_enu
    if lever_arm_b is not None:
        arm = np.asarray(lever_arm_b, dtype=float)
        if arm.shape != (3,) or not np.all(np.isfinite(arm)):
            raise HilnavError(f"ideal_gnss: lever_arm_b must be 3 finite numbers (m), got {lever_arm_b!r}")
        d = tr.c_bl @ arm
        w_el, rho = earth.omega_el_l(vel, lat, h), earth.omega_el_l(d, lat, h)
        v_l = vel + np.einsum("nij,nj->ni", tr.c_bl, np.cross(tr.omega_bl_b, arm))  # v + Ċ l
        vel = v_l + np.cross(w_el, d) - np.cross(rho, v_l)
        rm, rn = earth.radii(lat)
        lat, lon, h = lat + d[:, 1] / (rm + h), lon + d[:, 0] / ((rn + h) * np.cos(lat)), h + d[:, 2]
    return IdealGnss(t_ns=t, gps_ns=gps, lat=lat, lon=lon, h=h, vel_enu=vel)
