"""Increment integration: the piecewise-cubic signal model and its exact integrals over windows.

Between samples, on step [t_k, t_k+1] a signal is the cubic through the four nearest samples
(k−1 … k+2; one-sided at the ends, and at *breaks*: samples where the model's inputs change,
see CONTINUOUS/JUMP). Its integral gives the exact-to-4th-order increments Δθ = ∫ω_B dt,
Δv = ∫f_B dt over any window (interior full-step weights (−1, 13, 13, −1)/24). Windows need
not align with the internal grid, so any internal rate works (e.g. 600 Hz → dt = 1 666 667 ns,
which is not exactly 1/600 s). The stencil, node and basis kernels here are shared with
sim.sampling (the same cubic's values); the IMU stage that uses both is sim.ideal_sensors.

Numba cache caveat: the kernels here are compiled into sim.sampling's and sim.ideal_sensors'
callers' caches; after editing one, delete ``sim/__pycache__/{increments,sampling}.*.nbi|nbc``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from nav.exceptions import HilnavError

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
