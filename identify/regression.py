"""Closed-form stage: regression of the feedback signals ν on filtered regressors.

Model (ENU components E, N of ν, stacked):

    ν_h = Σ_i b_i r_i^g + Σ_{i∈X,Y} δf_i r_i^a + Φ_U0 r^Φ + Σ initial-condition responses + e
    r_i^g = H{(C_Ei, C_Ni)} + H{U cosφ ρ_i ê_E} + sH{ρ_i f_h/g},   ρ_i(t) = −∫ C_Ui dt
    r_i^a = sH{(1/g)(−C_Ni, C_Ei)},     r^Φ = H{U cosφ ê_E} + sH{f_h/g}

with H = g k3 / P(s) and sH = g k3 s / P(s), P the loop polynomial (= a³/(s + a)³ for the
triple-pole design). The regressors are made by driving the loop's transfer functions,
discretised exactly (zero-order hold) at the log interval, with the logged attitude Ĉ, specific
force f̂_h and latitude — from the start of the run with zero state, like the loops themselves —
so they follow the implemented loops, lag and turns included. The loops' free response to
the initial velocity, tilt and integral errors (three per channel) is fitted too, and the first
``skip`` seconds are left out of the fit.

The wave model replaces b_X, b_Y by one unknown per window (the inner signals multiplied by the
window's indicator before filtering): a joint deconvolution giving the piecewise-constant biases.

Standard errors: the residual is gyro white noise filtered by H (coloured), so the covariance of
the estimate is the sandwich (AᵀA)⁻¹ Aᵀ Σ A (AᵀA)⁻¹ with Σ = (N/T)·H Hᵀ per channel, computed
exactly by filtering the columns backwards through H; N, the noise PSD, is estimated per
channel from the residual (var = (N/T)·Σh²). A parameter whose standard error — with N at least
:data:`N_FLOOR` (ARW 0.1 °/√h) — exceeds :data:`OBSERVABLE_SE` is reported as unobservable and left out of a
second fit (e.g. the accelerometer biases of a drive without turns).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm, qr
from scipy.signal import cont2discrete, lfilter

from identify.loop import Gains, LoopLog
from nav.constants import DEG, DEG_PER_SQRT_H
from nav.exceptions import HilnavError

DEG_PER_H = DEG / 3600.0
#: noise PSD used at least when judging observability (ARW 0.1 °/√h, a navigation-grade-to-tactical
#: IMU): observability is a property of the drive, so a noise-free synthetic run must still call a
#: regressor unobservable that a real IMU's noise would swamp
N_FLOOR = (0.1 * DEG_PER_SQRT_H) ** 2
#: a parameter whose standard error exceeds this cannot be told from its typical size
OBSERVABLE_SE = {
    "gyro_xy": 1.0 * DEG_PER_H,
    "gyro_z": 2.0 * DEG_PER_H,
    "accel": 5e-3,
    "azimuth": 2.0 * DEG,
}


@dataclass(frozen=True)
class LoopFilters:
    """H and sH discretised (ZOH) at the log interval T, and the free-response basis."""

    t_log_s: float
    h: tuple[np.ndarray, np.ndarray]
    sh: tuple[np.ndarray, np.ndarray]
    a_mat: np.ndarray

    @classmethod
    def from_gains(cls, gains: Gains, t_log_s: float) -> LoopFilters:
        p = gains.polynomial()
        gk3 = gains.g_mps2 * gains.k3
        bh, ah, _ = cont2discrete(([gk3], p), t_log_s, method="zoh")
        bs, as_, _ = cont2discrete(([gk3, 0.0], p), t_log_s, method="zoh")
        g, r = gains.g_mps2, gains.radius_m
        a = np.array([[-gains.k1, g, 0.0], [-(1.0 / r + gains.k2), 0.0, 1.0], [-gains.k3, 0.0, 0.0]])
        return cls(t_log_s, (np.ravel(bh), np.ravel(ah)), (np.ravel(bs), np.ravel(as_)), a)

    def H(self, x: np.ndarray) -> np.ndarray:
        return lfilter(self.h[0], self.h[1], x, axis=0)

    def sH(self, x: np.ndarray) -> np.ndarray:
        return lfilter(self.sh[0], self.sh[1], x, axis=0)

    def free_responses(self, n: int) -> np.ndarray:
        """(n, 3): ν's response at t_k = k·T to a unit initial δV, Φ and ν."""
        step = expm(self.a_mat * self.t_log_s)
        blk = 256
        small = np.empty((blk, 3, 3))  # Ad^r, r < blk
        m = np.eye(3)
        for r in range(blk):
            small[r] = m
            m = m @ step
        big = m  # Ad^blk
        out = np.empty((n, 3))
        row = np.array([0.0, 0.0, 1.0])  # ν's row of Ad^(q·blk), advanced block by block
        for q in range(0, n, blk):
            k = min(blk, n - q)
            out[q : q + k] = np.einsum("j,rjk->rk", row, small[:k])
            row = row @ big
        return out

    def impulse_energy(self, n: int = 200000) -> float:
        """Σ h_d² of the discrete H (variance gain for white input of unit variance)."""
        x = np.zeros(min(n, 200000))
        x[0] = 1.0
        return float(np.sum(self.H(x) ** 2))


def _shift_inputs(x: np.ndarray) -> np.ndarray:
    """Log rows 1.. hold the means over (t_{k−1}, t_k]; lfilter's input n is held over [t_n, t_{n+1})."""
    out = np.zeros_like(x)
    out[:-1] = x[1:]
    return out


@dataclass
class Design:
    """Regressor matrix for both channels: cols_e, cols_n (L, p); parameter names; units."""

    names: list[str]
    cols_e: np.ndarray
    cols_n: np.ndarray
    rows: np.ndarray  #: bool (L,) rows used in the fit
    groups: dict[str, list[int]]  #: observability groups → column indices
    window_edges_s: np.ndarray | None = None


def window_edges(duration_s: float, window_s: float) -> np.ndarray:
    """Window starts from 0 every window_s; a last window shorter than half is merged."""
    if not (window_s > 0):
        raise HilnavError(f"window must be > 0 s, got {window_s}")
    n = max(1, int(duration_s // window_s))
    if duration_s - n * window_s >= 0.5 * window_s:
        n += 1
    return np.arange(n) * window_s


def build_design(
    log: LoopLog,
    filters: LoopFilters,
    *,
    rate_radps: float,
    skip_s: float,
    window_s: float | None = None,
    drop: set[str] | None = None,
) -> Design:
    """The filtered regressors (see the module). ``window_s``: window-wise X/Y biases."""
    drop = drop or set()
    n = len(log.t_ns)
    t_log = filters.t_log_s
    c = _shift_inputs(log.c_bl)  # (L, 3, 3)
    fh = _shift_inputs(log.f_h)
    g = _shift_inputs(log.g)
    g[-1] = g[-2] if n > 1 else log.g[0]
    lat = _shift_inputs(log.lat)
    ucos = rate_radps * np.cos(lat)
    ucos[-1] = 0.0
    t = log.t_s
    names: list[str] = []
    ce: list[np.ndarray] = []
    cn: list[np.ndarray] = []
    groups: dict[str, list[int]] = {}

    def add(name: str, group: str, inner_e, inner_n, der_e, der_n) -> None:
        names.append(name)
        groups.setdefault(group, []).append(len(names) - 1)
        ce.append(filters.H(inner_e) + filters.sH(der_e))
        cn.append(filters.H(inner_n) + filters.sH(der_n))

    def gyro(i: int, w: np.ndarray | None, name: str, group: str) -> None:
        we = c[:, 0, i] if w is None else w * c[:, 0, i]
        wn = c[:, 1, i] if w is None else w * c[:, 1, i]
        cu = c[:, 2, i] if w is None else w * c[:, 2, i]
        rho = -(np.cumsum(cu) - 0.5 * cu) * t_log
        add(name, group, we + ucos * rho, wn, rho * fh[:, 0] / g, rho * fh[:, 1] / g)

    edges = None
    if window_s is None:
        for i, ax in enumerate("xyz"):
            grp = "gyro_z" if ax == "z" else "gyro_xy"
            if f"gyro_{ax}" not in drop and grp not in drop:
                gyro(i, None, f"gyro_{ax}", grp)
    else:
        edges = window_edges(float(t[-1]), window_s)
        # window of each input sample (the interval starting at t_n)
        widx = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, len(edges) - 1)
        for j in range(len(edges)):
            w = (widx == j).astype(float)
            for i, ax in enumerate("xy"):
                gyro(i, w, f"gyro_{ax}_w{j}", "gyro_xy")
        if "gyro_z" not in drop:
            gyro(2, None, "gyro_z", "gyro_z")
    zero = np.zeros(n)
    if "accel" not in drop:
        for i, ax in enumerate("xy"):
            add(f"accel_{ax}", "accel", zero, zero, -c[:, 1, i] / g, c[:, 0, i] / g)
    if "azimuth" not in drop:
        add("azimuth0", "azimuth", ucos, zero, fh[:, 0] / g, fh[:, 1] / g)
    free = filters.free_responses(n)
    for ch in "en":
        for k, what in enumerate(("dv", "tilt", "nu")):
            names.append(f"init_{ch}_{what}")
            groups.setdefault("initial", []).append(len(names) - 1)
            ce.append(free[:, k] if ch == "e" else zero)
            cn.append(free[:, k] if ch == "n" else zero)
    rows = (t >= skip_s) & log.aided
    rows[0] = False
    return Design(names, np.stack(ce, 1), np.stack(cn, 1), rows, groups, edges)


@dataclass
class Fit:
    """Least-squares result in SI (rad/s, m/s², rad); se from the coloured-noise sandwich."""

    names: list[str]
    theta: np.ndarray
    se: np.ndarray
    condition: float
    residual: np.ndarray  #: (L, 2) ν − fitted (NaN outside the fit rows)
    fitted: np.ndarray  #: (L, 2)
    noise_psd: np.ndarray  #: (2,) N̂ per channel, rad²/s
    observable: dict[str, bool]
    reasons: dict[str, str]
    design: Design
    solve: np.ndarray = field(repr=False)  #: (p, 2·n_rows) least-squares operator on the stacked rows
    cov: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 0)))  #: (p, p) sandwich
    noise_psd_residual: float = 0.0  #: N from the residual alone (the ARW cross-check), rad²/s
    #: equivalent degrees of freedom of ``noise_psd_residual`` (N̂ ≈ N·χ²_ν/ν; ≈ 13 on 30 min, T_c 50 s)
    noise_psd_dof: float = math.inf

    def value(self, name: str) -> float | None:
        return float(self.theta[self.names.index(name)]) if name in self.names else None

    def std(self, name: str) -> float | None:
        return float(self.se[self.names.index(name)]) if name in self.names else None


def _back_weights(solve: np.ndarray, rows: np.ndarray, filters: LoopFilters) -> list[np.ndarray]:
    """Per channel c: G_c = Hᵀ Sᵀ W_cᵀ (L, p), the least-squares weights of channel c's fit rows
    (S: the rows in the full log) filtered backwards through H (anti-causal: Hᵀ)."""
    n_rows = int(rows.sum())
    out = []
    for k in range(2):
        full = np.zeros((len(rows), solve.shape[0]))
        full[rows] = solve[:, k * n_rows : (k + 1) * n_rows].T
        out.append(np.ascontiguousarray(filters.H(full[::-1])[::-1]))
    return out


def _unit_cov(g: list[np.ndarray], t_log: float) -> np.ndarray:
    """Cov(θ̂) per unit N for residual e_c = H{w_c}, var(w_c) = N/T: Σ_c (1/T)·G_cᵀ G_c."""
    return sum(gc.T @ gc for gc in g) / t_log


def _noise_psd(
    res: np.ndarray, d: Design, rows: np.ndarray, g: list[np.ndarray], filters: LoopFilters
) -> tuple[float, float]:
    """Gyro white-noise PSD N (rad²/s) from the fit residual, corrected for what the fit absorbs:
    E‖r‖² = (N/T)·[tr(S H Hᵀ Sᵀ) − tr(P S H Hᵀ Sᵀ)], P = A·solve, both channels pooled. The
    residual's correlation time (~3 T_c) leaves few independent samples per parameter, so the plain
    residual variance is far too low (by 2–4× on a 30-min drive).

    Also returns the estimate's equivalent degrees of freedom ν (N̂ ≈ N·χ²_ν/ν): a series of n
    samples of H-filtered white noise has var(Σe²) = 2σ⁴·n·Σ_k ρ_k² (ρ: the autocorrelation of
    H's impulse response), i.e. n/Σρ² degrees of freedom per channel, of which the fit takes the
    fraction tr(PΣ)/tr(Σ). On a 30-min drive with T_c = 50 s, ν ≈ 13 (Monte Carlo: 13–18): N̂
    scatters by ≈ ±37 % (the ARW by ±18 %) from drive to drive, unbiased."""
    x = np.zeros(len(rows))
    x[0] = 1.0
    hh = filters.H(x)
    h2 = np.cumsum(hh**2)  # Σ_{k≤t} h_k²: the variance of e_t from a zero start
    tr_total = 2.0 * float(np.sum(h2[np.flatnonzero(rows)]))
    tr_fit = 0.0
    for gc, a_c in zip(g, (d.cols_e, d.cols_n), strict=True):
        full_a = np.where(rows[:, None], a_c, 0.0)
        tr_fit += float(np.sum(gc * filters.H(full_a[::-1])[::-1]))
    ss = float(np.nansum(res[rows] ** 2))
    denom = max(tr_total - tr_fit, 1e-12 * tr_total)
    # autocorrelation of h (its tail below 1e-9 of the peak dropped): Σ_k ρ_k² over all lags
    keep = hh[: max(2, int(np.flatnonzero(np.abs(hh) > 1e-9 * np.abs(hh).max())[-1]) + 1)]
    nfft = 1 << int(2 * len(keep) - 1).bit_length()
    spec = np.abs(np.fft.rfft(keep, nfft)) ** 2
    ac = np.fft.irfft(spec, nfft)
    ac = np.concatenate([ac[: len(keep)], ac[nfft - len(keep) + 1 :]])
    rho2 = float(np.sum(ac**2) / ac[0] ** 2)
    dof = 2.0 * int(rows.sum()) / rho2 * (denom / tr_total)
    return ss * filters.t_log_s / denom, float(max(dof, 1.0))


def solve_design(nu: np.ndarray, d: Design, filters: LoopFilters, psd_min: float = 0.0) -> Fit:
    """Least squares of the stacked (E, N) ν on the design's columns, with standard errors."""
    rows = d.rows
    nrow = int(rows.sum())
    p = len(d.names)
    if nrow < 3 * p:
        raise HilnavError(
            f"too short: {nrow} usable log samples for {p} unknowns (the fit skips the loops' "
            "first transient); record longer or use a longer window"
        )
    a = np.vstack([d.cols_e[rows], d.cols_n[rows]])
    y = np.concatenate([nu[rows, 0], nu[rows, 1]])
    scale = np.sqrt(np.sum(a * a, axis=0))
    scale[scale == 0] = 1.0
    an = a / scale
    q, r = qr(an, mode="economic")  # A = QR, R = U S Vᵀ: the SVD of A at the cost of a QR
    ur, sv, vt = np.linalg.svd(r)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    tol = sv[0] * 1e-13
    sinv = np.where(sv > tol, 1.0 / np.where(sv > tol, sv, 1.0), 0.0)
    solve = (((vt.T * sinv) @ ur.T) @ q.T) / scale[:, None]
    theta = solve @ y
    fitted = np.full((len(rows), 2), np.nan)
    fe = d.cols_e @ theta
    fn = d.cols_n @ theta
    fitted[:, 0], fitted[:, 1] = fe, fn
    res = nu - fitted
    res[~rows] = np.nan
    # N from the residual, at least ``psd_min`` (the static segment's Allan ARW², when known: the
    # residual of a short drive has few independent samples and comes out low)
    g = _back_weights(solve, rows, filters)
    raw, dof = _noise_psd(res, d, rows, g, filters)
    psd = np.full(2, max(raw, psd_min))
    unit = _unit_cov(g, filters.t_log_s)
    cov = psd[0] * unit
    se = np.sqrt(np.diag(cov))
    se_floor = np.sqrt(np.diag(unit) * max(psd[0], N_FLOOR))
    observable: dict[str, bool] = {}
    for grp, idx in d.groups.items():
        if grp in OBSERVABLE_SE:
            ok = bool(np.all(se_floor[idx] <= OBSERVABLE_SE[grp]) and np.all(sv > tol))
            observable[grp] = ok and bool(np.all(np.isfinite(theta[idx])))
    return Fit(d.names, theta, se, cond, res, fitted, psd, observable, {}, d, solve, cov, raw, dof)


def yaw_rate_stats(log: LoopLog, rows: np.ndarray) -> tuple[float, int]:
    """(max |yaw rate| in rad/s, number of turns: spans ≥ 3 s above 2 °/s) over the fit rows."""
    c = log.c_bl
    psi = np.unwrap(np.arctan2(c[:, 0, 1], c[:, 1, 1]))
    rate = np.gradient(psi, log.t_s)
    r = np.abs(rate[rows]) if rows.any() else np.zeros(1)
    fast = np.abs(rate) > 2.0 * DEG
    fast &= rows
    edges = np.flatnonzero(np.diff(np.concatenate([[0], fast.astype(int), [0]])))
    starts, ends = edges[::2], edges[1::2]
    dt = float(np.median(np.diff(log.t_s))) if len(log.t_s) > 1 else 1.0
    turns = int(np.sum((ends - starts) * dt >= 3.0))
    return float(r.max()), turns


def regress(
    log: LoopLog,
    filters: LoopFilters,
    *,
    rate_radps: float,
    skip_s: float,
    window_s: float | None = None,
    psd_min: float = 0.0,
) -> Fit:
    """Fit, judge observability per group, refit without the unobservable groups."""
    d = build_design(log, filters, rate_radps=rate_radps, skip_s=skip_s, window_s=window_s)
    fit = solve_design(log.nu, d, filters, psd_min)
    dropped: set[str] = set()
    for _ in range(len(OBSERVABLE_SE)):  # dropping a group changes the others' standard errors
        bad = {g for g, ok in fit.observable.items() if not ok and g != "gyro_xy"}
        if not bad:
            break
        dropped |= bad
        d = build_design(log, filters, rate_radps=rate_radps, skip_s=skip_s, window_s=window_s, drop=dropped)
        fit = solve_design(log.nu, d, filters, psd_min)
    fit.observable.update({g: False for g in dropped})
    max_rate, turns = yaw_rate_stats(log, d.rows)
    for g, ok in fit.observable.items():
        if ok:
            continue
        if g == "accel":
            fit.reasons[g] = (
                "unobservable: the accelerometer biases show in the feedback only multiplied by the "
                "yaw rate, "
                f"and this drive has {turns} turn(s) (max |yaw rate| {max_rate / DEG:.2f} °/s); drive turns "
                "of both signs"
            )
        elif g == "azimuth":
            fit.reasons[g] = (
                "unobservable: the initial azimuth error needs accelerations or turns to be told "
                "from the horizontal gyro biases; taken as 0"
            )
        elif g == "gyro_z":
            fit.reasons[g] = (
                "unobservable: the vertical gyro bias shows only through the growth of the "
                "azimuth error in turns and accelerations; drive longer with more turns"
            )
        else:
            fit.reasons[g] = "unobservable: the horizontal gyro regressors are degenerate"
    return fit
