"""One sensor triad's errors as a resumable stream: processes, carried state, one compiled pass.

A triad (three gyros or three accelerometers) is corrupted chunk by chunk of consecutive frames;
everything that links one chunk to the next is state held here, so any split into chunks gives
bit-identical output (tests/test_error_synthesis.py):

- **high-rate processes** (white noise, fast Gauss–Markov): a named stream each (SFC64 state,
  advanced by the compiled pass) and the Gauss–Markov value at the last sub-interval's end;
- **grid processes** (slow Gauss–Markov, random walks, the continuous model's constant and
  trend, a constant bias) on the frame boundaries t_k = k·frame_dt: the last boundary value
  (shared by two chunks) and the stream;
- the **wave model**: the running level and the number of steps drawn;
- the **quantisation residuals** of both output rates.

The pass (:func:`_triad_pass`) works in blocks of frames: per process it draws the block's
normals into a small buffer, runs its recursion and adds it to the block's error e (3, block),
accumulating each term's frame sums for the truth; then it interpolates the grid terms, applies
y = A·u (+ G·f) + e, saturation and quantisation with carry, and adds the exact integral of e to
each frame's increment (Σ e·T_hi for white, wave and grid terms; a fast Gauss–Markov's exact
integral instead of its midpoint samples × T_hi; less any clipped excess·T_hi). Numbers are SI
(rad/s or m/s²; increments rad or m/s).

Numba cache caveat: the pass compiles in :func:`sim.errors.ziggurat.fill`, but numba's on-disk
cache is invalidated only when THIS file changes; after editing ziggurat.py, delete
``sim/errors/__pycache__/triad.*.nbi|nbc`` (or touch this file).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from sim.errors.grid import Grid
from sim.errors.imu_terms import apply_linear, ar1_coefficients, ou_pair_coefficients, quantize, saturate
from sim.errors.streams import Stream
from sim.errors.ziggurat import fill

#: frames per block of the compiled pass (block buffers stay in the L2 cache)
BLOCK_FRAMES = 256


@njit(cache=True, nogil=True)
def ar1_draw(state: np.ndarray, a: float, b: float, out: np.ndarray) -> float:
    """out[i] = a·out[i−1] + b·η_i for i ≥ 1 (out[0] given), η the stream's next normals; returns out[-1]."""
    n = out.shape[0] - 1
    fill(state, out[1:], n)
    x = out[0]
    for i in range(1, n + 1):
        x = a * x + b * out[i]
        out[i] = x
    return x


@dataclass
class HiProcess:
    """A process generated at the high rate on one axis: white (sample = b·η, the mean of white
    noise of root PSD b·√T_hi over the sample's sub-interval) or a stationary Gauss–Markov
    integrated exactly: x(0) = σ·η, then per sub-interval two half-steps h = T_hi/2 of
    :func:`sim.errors.imu_terms.ou_pair_coefficients` (a, c, b = l11, l21, l22) give the value
    at the midpoint (the sample) and the exact integral over the sub-interval (the increment)."""

    term: str
    axis: int
    stream: Stream
    white: bool
    a: float = 0.0
    b: float = 0.0
    sigma: float = 0.0
    c: float = 0.0
    l21: float = 0.0
    l22: float = 0.0


def gauss_markov_process(term: str, axis: int, stream: Stream, sigma: float, tau_s: float,
                         g: Grid) -> GridProcess | HiProcess:  # fmt: skip
    """A stationary Gauss–Markov (σ, τ) term: on the frame grid if τ ≥ FAST_TAU_FRAMES frames
    (exact AR(1) at the boundaries, linear between), else at the high rate with its exact integral."""
    if g.slow_on_grid(tau_s):
        a, b = ar1_coefficients(sigma, tau_s, g.frame_dt_s)
        return GridAR1(term, axis, stream, a, b, sigma)
    a, c, l11, l21, l22 = ou_pair_coefficients(sigma, tau_s, 0.5 * g.dt_hi_s)
    return HiProcess(term, axis, stream, False, a, l11, sigma, c, l21, l22)


class GridProcess:
    """A process on the frame boundaries of one axis, generated incrementally.

    ``values(k0, out)`` writes the values at boundaries k0 … k0+n into out (n+1,) for the chunk
    of frames [k0, k0+n); boundary k0 is the previous chunk's last one (repeated, not redrawn).
    """

    term: str
    axis: int

    def values(self, k0: int, out: np.ndarray) -> None:
        raise NotImplementedError


class GridAR1(GridProcess):
    """x_0 = x0_sigma·η_0 (x0_sigma = 0: x_0 = 0 and no draw), x_{k+1} = a·x_k + b·η_{k+1}:
    a Gauss–Markov (stationary start) or, with a = 1, x0_sigma = 0, a random walk from 0."""

    def __init__(self, term: str, axis: int, stream: Stream, a: float, b: float, x0_sigma: float) -> None:
        self.term, self.axis, self.stream = term, axis, stream
        self.a, self.b, self.x0_sigma = a, b, x0_sigma
        self.next_k = 0  # first boundary not yet generated
        self.last = 0.0

    def values(self, k0: int, out: np.ndarray) -> None:
        if self.next_k == 0:
            out[0] = self.x0_sigma * self.stream.normals(1)[0] if self.x0_sigma > 0 else 0.0
        else:
            out[0] = self.last
        self.last = ar1_draw(self.stream.state, self.a, self.b, out)
        self.next_k = k0 + len(out)


class GridLinear(GridProcess):
    """c0 + c1·t_k with t_k = k·frame_dt_s (a random constant and trend, or a constant)."""

    def __init__(self, term: str, axis: int, c0: float, c1: float, frame_dt_s: float) -> None:
        self.term, self.axis, self.c0, self.c1, self.frame_dt_s = term, axis, c0, c1, frame_dt_s

    def values(self, k0: int, out: np.ndarray) -> None:
        if self.c1 == 0.0:
            out[:] = self.c0
        else:
            out[:] = self.c0 + self.c1 * (np.arange(k0, k0 + len(out)) * self.frame_dt_s)


class WaveLevels:
    """Piecewise-constant wave-model bias of one axis: level b_0 + Σ_{k ≤ n} c_k after step n.

    Step k ≥ 1 happens at t_k = φ + (k−1)·Δt (integer ns); high-rate sample j (midpoint
    (2j+1)·F/(2s), F = frame_dt_ns, s = sub) sees it iff (2j+1)·F ≥ 2s·t_k.
    """

    def __init__(
        self,
        axis: int,
        b0: float,
        dt_ns: int,
        phase_ns: int,
        mean: float,
        sigma: float,
        steps: Stream,
        frame_dt_ns: int,
        sub: int,
    ) -> None:
        self.axis, self.b0, self.dt_ns, self.phase_ns = axis, b0, dt_ns, phase_ns
        self.mean, self.sigma, self.steps = mean, sigma, steps
        self.f, self.s = frame_dt_ns, sub
        self.n_drawn = 0
        self.cum = 0.0  # Σ c_k of the steps drawn (rad/s)

    @property
    def level(self) -> float:
        return self.b0 + self.cum

    def seen_by(self, j: int) -> int:
        """Number of steps seen by high-rate sample j."""
        return max(0, ((2 * j + 1) * self.f - 2 * self.s * self.phase_ns) // (2 * self.s * self.dt_ns) + 1)

    def chunk(self, j1: int) -> tuple[np.ndarray, np.ndarray]:
        """The steps new to samples before j1 (global): (first sample that sees each, level after it)."""
        n_new = self.seen_by(j1 - 1) - self.n_drawn
        if n_new <= 0:
            return np.empty(0, dtype=np.int64), np.empty(0)
        c = self.mean + self.sigma * self.steps.normals(n_new)
        cum = np.cumsum(np.concatenate(([self.cum], c)))[1:]
        k = np.arange(self.n_drawn, self.n_drawn + n_new, dtype=np.int64)  # 0-based step index
        t2s = 2 * self.s * (self.phase_ns + k * self.dt_ns)
        first_j = -((self.f - t2s) // (2 * self.f))  # ceil((2s·t_k − F) / 2F)
        self.n_drawn += n_new
        self.cum = float(cum[-1])
        return first_j, self.b0 + cum


@njit(cache=True, nogil=True)
def _triad_pass(
    n, sub, jg0, dt_hi,
    p_axis, p_slot, p_white, p_a, p_b, p_sigma, p_c, p_l21, p_l22, p_x, p_started, p_rng,
    w_on, w_j, w_lv, w_off, w_level, w_slot,
    g_axis, g_slot, gv,
    u, f, a, gm, lin, limit, lsb, qmax, carry, r,
    inc, out, tr, bias_slot, bias,
):  # fmt: skip
    """The compiled pass over one chunk of n frames (see the module docstring).

    p_*: high-rate processes (axis, truth slot, white?, a, b, σ, c, l21, l22 (see HiProcess),
    the Gauss–Markov value at the last sub-interval end and started flag (in/out), SFC64 states
    (P, 4) (in/out)); w_*: wave steps per axis (flat global first-sample
    indices and levels, offsets (4,), level at the chunk start (3,)); g_*: grid processes (axis,
    truth slot, values (G, n+1) on the chunk's boundaries); u (n·sub, 3) ideal samples or empty,
    f: specific force for G or empty, A, G, lin (use A), limit, lsb (0: none), qmax (count clamp,
    limit = qmax·lsb when quantised), carry, r (3,) quantisation residuals (in/out); inc (n, 3)
    in/out (linear part in, + the exact integral of e − clipped excess·T_hi out); out (n·sub, 3);
    tr (S, n, 3) += frame means of each term; bias (n, 3) = the sum of the slots flagged in
    bias_slot (S,).
    """
    have_u = u.shape[0] > 0
    have_f = f.shape[0] > 0
    n_p = p_axis.shape[0]
    n_s = tr.shape[0]
    n_g = g_axis.shape[0]
    g_has = np.zeros(3, dtype=np.bool_)
    for q in range(n_g):
        g_has[g_axis[q]] = True
    gs = np.zeros((3, BLOCK_FRAMES + 1))  # the summed grid processes per axis over the block
    bs = BLOCK_FRAMES * sub
    e = np.zeros((3, bs))
    buf = np.empty(bs)
    has_int = False  # any exactly integrated (fast) Gauss–Markov?
    for p in range(n_p):
        if not p_white[p]:
            has_int = True
    xmv = np.zeros((3, bs if has_int else 0))  # their midpoint values (the samples)
    igv = np.zeros((3, bs if has_int else 0))  # their exact integrals over each sub-interval
    buf4 = np.empty(4 * bs if has_int else 1)
    frame_s = sub * dt_hi
    wts = (np.arange(sub) + 0.5) / sub
    wptr = w_off[:3].copy()
    level = w_level.copy()
    inv = 1.0 / lsb if lsb > 0.0 else 0.0
    r0, r1, r2 = r[0], r[1], r[2]
    for k0 in range(0, n, BLOCK_FRAMES):
        kb = min(BLOCK_FRAMES, n - k0)
        m = kb * sub
        j0 = k0 * sub
        for c in range(3):
            for i in range(m):
                e[c, i] = 0.0
                if has_int:
                    xmv[c, i] = 0.0
                    igv[c, i] = 0.0
        for p in range(n_p):
            c = p_axis[p]
            s = p_slot[p]
            if p_white[p]:
                fill(p_rng[p], buf, m)
                b = p_b[p]
                for kk in range(kb):
                    acc = 0.0
                    for ii in range(sub):
                        i = kk * sub + ii
                        v = b * buf[i]
                        e[c, i] += v
                        acc += v
                    tr[s, k0 + kk, c] += acc / sub
                continue
            # Gauss–Markov: x at the sub-interval start → (midpoint value, first-half integral) →
            # (end value, second-half integral), each half-step an exact Gaussian pair
            aa, cc, l11, l21, l22 = p_a[p], p_c[p], p_b[p], p_l21[p], p_l22[p]
            x = p_x[p]
            if not p_started[p]:
                fill(p_rng[p], buf4, 1)
                x = p_sigma[p] * buf4[0]
                p_started[p] = 1
            fill(p_rng[p], buf4, 4 * m)
            for kk in range(kb):
                acc = 0.0
                for ii in range(sub):
                    i = kk * sub + ii
                    n1, n2, n3, n4 = buf4[4 * i], buf4[4 * i + 1], buf4[4 * i + 2], buf4[4 * i + 3]
                    xm = aa * x + l11 * n1
                    ig = cc * x + l21 * n1 + l22 * n2
                    x = aa * xm + l11 * n3
                    ig += cc * xm + l21 * n3 + l22 * n4
                    xmv[c, i] += xm
                    igv[c, i] += ig
                    acc += ig
                tr[s, k0 + kk, c] += acc / frame_s
            p_x[p] = x
        for c in range(3):
            if not w_on[c]:
                continue
            lv = level[c]
            ptr = wptr[c]
            end = w_off[c + 1]
            nxt = w_j[ptr] if ptr < end else np.iinfo(np.int64).max  # next step's first sample
            for kk in range(kb):
                acc = 0.0
                for ii in range(sub):
                    i = kk * sub + ii
                    jg = jg0 + j0 + i
                    while jg >= nxt:
                        lv = w_lv[ptr]
                        ptr += 1
                        nxt = w_j[ptr] if ptr < end else np.iinfo(np.int64).max
                    e[c, i] += lv
                    acc += lv
                tr[w_slot, k0 + kk, c] += acc / sub
            level[c] = lv
            wptr[c] = ptr
        if n_g:
            for c in range(3):
                for kk in range(kb + 1):
                    gs[c, kk] = 0.0
            for q in range(n_g):
                c = g_axis[q]
                s = g_slot[q]
                for kk in range(kb + 1):
                    gs[c, kk] += gv[q, k0 + kk]
                for kk in range(kb):
                    tr[s, k0 + kk, c] += 0.5 * (gv[q, k0 + kk] + gv[q, k0 + kk + 1])
            for c in range(3):
                if not g_has[c]:
                    continue
                for kk in range(kb):
                    ga = gs[c, kk]
                    gd = gs[c, kk + 1] - ga
                    for ii in range(sub):
                        e[c, kk * sub + ii] += ga + gd * wts[ii]
        for kk in range(kb):
            for c in range(3):
                b = 0.0
                for s in range(n_s):
                    if bias_slot[s]:
                        b += tr[s, k0 + kk, c]
                bias[k0 + kk, c] = b
        for kk in range(kb):
            k = k0 + kk
            s0, s1, s2 = inc[k, 0], inc[k, 1], inc[k, 2]
            for ii in range(sub):
                i = kk * sub + ii
                e0, e1, e2 = e[0, i], e[1, i], e[2, i]
                s0 += e0 * dt_hi
                s1 += e1 * dt_hi
                s2 += e2 * dt_hi
                if has_int:  # integrated processes: the exact integral in, the midpoint value out
                    s0 += igv[0, i]
                    s1 += igv[1, i]
                    s2 += igv[2, i]
                    e0 += xmv[0, i]
                    e1 += xmv[1, i]
                    e2 += xmv[2, i]
                if not have_u:
                    continue
                j = j0 + i
                u0, u1, u2 = u[j, 0], u[j, 1], u[j, 2]
                if lin:
                    y0 = a[0, 0] * u0 + a[0, 1] * u1 + a[0, 2] * u2
                    y1 = a[1, 0] * u0 + a[1, 1] * u1 + a[1, 2] * u2
                    y2 = a[2, 0] * u0 + a[2, 1] * u1 + a[2, 2] * u2
                else:
                    y0, y1, y2 = u0, u1, u2
                if have_f:
                    f0, f1, f2 = f[j, 0], f[j, 1], f[j, 2]
                    y0 += gm[0, 0] * f0 + gm[0, 1] * f1 + gm[0, 2] * f2
                    y1 += gm[1, 0] * f0 + gm[1, 1] * f1 + gm[1, 2] * f2
                    y2 += gm[2, 0] * f0 + gm[2, 1] * f1 + gm[2, 2] * f2
                y0, x0 = _clip(y0 + e0, limit)
                y1, x1 = _clip(y1 + e1, limit)
                y2, x2 = _clip(y2 + e2, limit)
                s0 -= x0 * dt_hi
                s1 -= x1 * dt_hi
                s2 -= x2 * dt_hi
                if lsb > 0.0:
                    y0, r0 = _quant(y0, lsb, inv, qmax, carry, r0)
                    y1, r1 = _quant(y1, lsb, inv, qmax, carry, r1)
                    y2, r2 = _quant(y2, lsb, inv, qmax, carry, r2)
                out[j, 0] = y0
                out[j, 1] = y1
                out[j, 2] = y2
            inc[k, 0], inc[k, 1], inc[k, 2] = s0, s1, s2
    r[0], r[1], r[2] = r0, r1, r2


@njit(inline="always")
def _clip(y: float, limit: float) -> tuple[float, float]:
    """(clipped y, clipped-off excess y − clipped)."""
    if y > limit:
        return limit, y - limit
    if y < -limit:
        return -limit, y + limit
    return y, 0.0


@njit(inline="always")
def _quant(y: float, lsb: float, inv: float, qmax: float, carry: bool, r: float) -> tuple[float, float]:
    """y rounded to a multiple of lsb, counts clamped to ±qmax (y is already clipped to ±qmax·lsb,
    so the clamp only settles a tie and r stays in [−½, ½]); the residual r (in LSB) carried in
    and out if carry."""
    if carry:
        v = y * inv + r
        q = min(max(np.rint(v), -qmax), qmax)
        return q * lsb, v - q
    return min(max(np.rint(y * inv), -qmax), qmax) * lsb, r


_NONE3 = np.empty((0, 3))


class TriadErrors:
    """The errors of one triad (``kind`` "gyro" or "accel", truth unit ``unit``) as a stream.

    hi / grid / waves: the additive processes; matrix: A (3×3, sensor ← body) or None;
    gsens: G (3×3, rad/s per m/s²) or None; limit: saturation (SI, per sample) or None;
    lsb_inc / lsb_hi: output LSBs of the increments / samples or None; carry: carry the
    quantisation residual. :meth:`apply` corrupts the next chunk of frames.
    """

    def __init__(
        self,
        kind: str,
        unit: str,
        frame_dt_ns: int,
        sub: int,
        hi: list[HiProcess],
        grid: list[GridProcess],
        waves: list[WaveLevels],
        matrix: np.ndarray | None,
        gsens: np.ndarray | None,
        limit: float | None,
        lsb_inc: float | None,
        lsb_hi: float | None,
        carry: bool,
    ) -> None:
        self.kind, self.unit, self.frame_dt_ns, self.sub = kind, unit, frame_dt_ns, sub
        self.dt_hi_s = frame_dt_ns / sub / 1e9
        self.frame_dt_s = frame_dt_ns / 1e9
        self.grid, self.waves = grid, waves
        self.matrix, self.gsens, self.limit = matrix, gsens, limit
        self.lsb_inc, self.lsb_hi, self.carry = lsb_inc, lsb_hi, carry
        terms = [p.term for p in hi] + (["wave"] if waves else []) + [p.term for p in grid]
        self.terms = list(dict.fromkeys(_order(terms)))  # truth slots, a stable order
        self.additive = bool(self.terms)
        slot = {t: i for i, t in enumerate(self.terms)}
        self.p_axis = np.array([p.axis for p in hi], dtype=np.int64)
        self.p_slot = np.array([slot[p.term] for p in hi], dtype=np.int64)
        self.p_white = np.array([p.white for p in hi], dtype=np.uint8)
        self.p_a = np.array([p.a for p in hi], dtype=np.float64)
        self.p_b = np.array([p.b for p in hi], dtype=np.float64)
        self.p_sigma = np.array([p.sigma for p in hi], dtype=np.float64)
        self.p_c = np.array([p.c for p in hi], dtype=np.float64)
        self.p_l21 = np.array([p.l21 for p in hi], dtype=np.float64)
        self.p_l22 = np.array([p.l22 for p in hi], dtype=np.float64)
        self.p_x = np.zeros(len(hi))
        self.p_started = np.zeros(len(hi), dtype=np.uint8)
        self.p_rng = np.array([p.stream.state for p in hi], dtype=np.uint64).reshape(len(hi), 4)
        self.w_on = np.zeros(3, dtype=np.uint8)
        for w in waves:
            self.w_on[w.axis] = 1
        self.w_slot = slot.get("wave", 0)
        self.g_axis = np.array([gp.axis for gp in grid], dtype=np.int64)
        self.g_slot = np.array([slot[gp.term] for gp in grid], dtype=np.int64)
        self.bias_slot = np.array([t != "white" for t in self.terms], dtype=np.uint8)
        self.r_hi = np.zeros(3)  # quantisation residuals (LSB), carried across chunks
        self.r_inc = np.zeros(3)

    def constants(self) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        if self.matrix is not None:
            out[f"{self.kind}_matrix"] = self.matrix
        if self.gsens is not None:
            out[f"{self.kind}_g_sensitivity_radps_per_mps2"] = self.gsens
        return out

    @property
    def active(self) -> bool:
        """Does this triad change its input at all (any term, saturation or quantisation)?"""
        return bool(
            self.additive
            or self.matrix is not None
            or self.gsens is not None
            or self.limit is not None
            or self.lsb_inc
            or self.lsb_hi
        )

    def apply(
        self, k0: int, inc: np.ndarray, hi: np.ndarray | None, dv: np.ndarray | None, f: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray | None, dict[str, np.ndarray]]:
        """Frames [k0, k0+n): ideal increments inc (n, 3), samples hi (n·sub, 3) or None; for G the
        ideal Δv (n, 3) and specific force f (n·sub, 3). Returns (inc_out, hi_out, truth)."""
        n = inc.shape[0]
        truth = self.constants()
        work_hi = hi is not None and (
            self.matrix is not None
            or self.gsens is not None
            or self.additive
            or self.limit is not None
            or self.lsb_hi is not None
        )
        if not (work_hi or self.additive or self.matrix is not None or self.gsens is not None
                or self.limit is not None or self.lsb_inc):  # fmt: skip
            return inc.copy(), None if hi is None else hi.copy(), truth
        a = np.eye(3) if self.matrix is None else self.matrix
        gm = np.zeros((3, 3)) if self.gsens is None else self.gsens
        if self.matrix is not None or self.gsens is not None:
            inc_out = apply_linear(inc, a, _NONE3 if dv is None or self.gsens is None else dv, gm)
        else:
            inc_out = inc.copy()
        hi_out = None
        if work_hi or self.additive:
            gv = np.empty((len(self.grid), n + 1))
            for q, gp in enumerate(self.grid):
                gp.values(k0, gv[q])
            jg0 = k0 * self.sub
            js, lvs, off, lev0 = [], [], np.zeros(4, dtype=np.int64), np.zeros(3)
            for w in sorted(self.waves, key=lambda w: w.axis):
                lev0[w.axis] = w.level
                fj, lv = w.chunk(jg0 + n * self.sub)
                js.append(fj)
                lvs.append(lv)
                off[w.axis + 1 :] += len(fj)
            w_j = np.concatenate(js) if js else np.empty(0, dtype=np.int64)
            w_lv = np.concatenate(lvs) if lvs else np.empty(0)
            tr = np.zeros((len(self.terms), n, 3))
            bias = np.empty((n, 3))
            u = hi if work_hi and hi is not None else _NONE3
            out = np.empty_like(hi) if work_hi and hi is not None else _NONE3
            lim, qmax = np.inf, np.inf
            if self.limit is not None and hi is not None:
                lim = self.limit
                if self.lsb_hi is not None:  # saturate at the largest representable output
                    qmax = float(np.floor(self.limit / self.lsb_hi))
                    lim = qmax * self.lsb_hi
            _triad_pass(
                n, self.sub, jg0, self.dt_hi_s,
                self.p_axis, self.p_slot, self.p_white, self.p_a, self.p_b, self.p_sigma,
                self.p_c, self.p_l21, self.p_l22, self.p_x, self.p_started, self.p_rng,
                self.w_on, w_j, w_lv, off, lev0, self.w_slot,
                self.g_axis, self.g_slot, gv,
                u, _NONE3 if f is None or self.gsens is None else f, a, gm, self.matrix is not None,
                lim, 0.0 if self.lsb_hi is None else self.lsb_hi, qmax, self.carry, self.r_hi,
                inc_out, out, tr, self.bias_slot, bias,
            )  # fmt: skip
            if self.additive:
                for i, t in enumerate(self.terms):
                    truth[f"{self.kind}_{t}_{self.unit}"] = tr[i]
                truth[f"{self.kind}_bias_{self.unit}"] = bias
            hi_out = out if work_hi else (None if hi is None else hi.copy())
        elif hi is not None:
            hi_out = hi.copy()
        qi = np.inf
        if self.limit is not None:
            lim_inc = self.limit * self.frame_dt_s
            if self.lsb_inc is not None:  # the largest representable increment (< 1 LSB below)
                qi = float(np.floor(lim_inc / self.lsb_inc))
                lim_inc = qi * self.lsb_inc
            if hi is None or self.lsb_inc is not None:  # increments only: clip the frame-mean rate
                inc_out, _ = saturate(inc_out, lim_inc)
        if self.lsb_inc is not None:
            inc_out = quantize(inc_out, self.lsb_inc, self.carry, self.r_inc, qi)
        return inc_out, hi_out, truth


_TERM_ORDER = ("white", "wave", "continuous", "bias_instability", "rate_random_walk", "bias_constant",
               "random_walk")  # fmt: skip


def _order(terms: list[str]) -> list[str]:
    return sorted(terms, key=lambda t: _TERM_ORDER.index(t) if t in _TERM_ORDER else len(_TERM_ORDER))
