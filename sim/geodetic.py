"""Earth-rate and transport terms: a flat-Earth `Trajectory` on the Earth model (docs/method.md §6).

1. Latitude/longitude on the Earth model from the flat-Earth velocity, φ̇ = V_N/(R_M+h),
   λ̇ = V_E/((R_N+h) cos φ), by the Hermite-corrected trapezoid rule (4th order, uses the
   analytic dV/dt); h = h0 + Up displacement (:func:`geodetic`; chunked: pass
   ``start=`` the previous chunk's carry so that position carries over).
2. Gyro ω_B = ω_{B−L} + C_L^B ω_L (Earth + transport rate) and specific force
   f_B = C_L^B (dV/dt + (2Ω_ie + ω_EL) × V + g·up), in a numba kernel (:func:`body_signals`);
   `body_signals_reference` computes the same with `nav.earth.gyro_rate_b` / `specific_force_l`
   (the tests' oracle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from nav.constants import WGS84_A, WGS84_E2
from nav.earth import WGS84, Earth, gravity_scalar, gyro_rate_b, specific_force_l
from nav.exceptions import HilnavError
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


def body_signals(traj: Trajectory, geo: Geodetic, earth: Earth) -> tuple[np.ndarray, np.ndarray]:
    """(ω_B rad/s, f_B m/s²) in body axes at the internal samples (docs/method.md §6); numba."""
    sig = _body_signals(traj, geo, earth)
    return sig[:, :3], sig[:, 3:]


def _body_signals(traj: Trajectory, geo: Geodetic, earth: Earth, cols: int = 6) -> np.ndarray:
    return _body_kernel(
        earth.code, earth.radius_m, earth.g_mps2, earth.rate_radps, geo.lat, geo.h,
        np.ascontiguousarray(traj.vel_enu_mps), np.ascontiguousarray(traj.acc_enu_mps2),
        np.ascontiguousarray(traj.c_bl), np.ascontiguousarray(traj.omega_bl_b), cols,
    )


def body_signals_reference(traj: Trajectory, geo: Geodetic, earth: Earth) -> tuple[np.ndarray, np.ndarray]:
    """The same as `body_signals` through `nav.earth.gyro_rate_b` / `specific_force_l` (test oracle)."""
    v = traj.vel_enu_mps
    omega_l = earth.omega_l(v, geo.lat, geo.h)
    w_b = gyro_rate_b(traj.c_bl, traj.omega_bl_b, omega_l)
    f_l = specific_force_l(earth, traj.acc_enu_mps2, v, geo.lat, geo.h)
    f_b = np.einsum("nji,nj->ni", traj.c_bl, f_l)
    return w_b, f_b
