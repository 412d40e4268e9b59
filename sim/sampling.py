"""Sampling: values of the piecewise-cubic signals (sim.increments) at any times, and the truth there.

Control samples (600 Hz): the same cubic's values at the control times (exact at the internal
samples when the rate divides the frame); with breaks, ω_B on broken stencils and f_B on
one-sided ones or by parts (:func:`_sample_rates_by_parts`). Truth at any time
(:func:`truth_at`): cubic Hermite interpolation of position, velocity and attitude, exact at
the samples; :func:`dcm_to_quat_fast` for the truth channels' quaternions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from nav.exceptions import HilnavError
from sim.geodetic import Geodetic
from sim.increments import (
    CONTINUOUS,
    JUMP,
    _basis,
    _basis_m,
    _breaks,
    _dbasis_m,
    _locate_all,
    _nodes_b,
    _partial,
    _stencil,
)
from sim.trajectory import Trajectory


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
