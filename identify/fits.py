"""Gyro bias models from the window biases: the wave model and the continuous model.

Wave model (steps c_j = b̂_j − b̂_{j−1} between windows of length Δt): M̂[c] = mean c_j and
σ̂²[c] = var c_j − σ²_floor, where σ²_floor is the variance the estimation noise alone adds to
the differences (from the regression's covariance, or measured by Monte Carlo:
:mod:`identify.montecarlo`). Identifiability: var(σ̂²) ≈ 2(σ²[c] + σ²_floor)²/(J − 2); when σ̂²
is not above twice its standard deviation, σ[c] cannot be told from the noise and only an
upper bound √(max(σ̂², 0) + 2·sd) is reported.

Continuous model: the window biases held over their windows, sampled every second; least-squares
trend δω_0 + δω_t·t; the residual's autocorrelation R̂ by FFT (biased estimator, zero-padded to
≥ 2N); τ_0 the first lag with R̂ ≤ ½R̂(0) (or the first inside [0.3, 0.7]·R̂(0) when it drops
steeply); τ_COR = τ_0 / ln(R̂(0)/R̂(τ_0)); σ² = R̂(0) − floor. A finite record and the detrending
bias τ_COR low: it is flagged as a lower bound when τ_COR > T_record/50, and as unresolved
below one window (the window biases cannot follow faster variations).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class WaveFit:
    """Per horizontal axis (X, Y), SI (rad/s)."""

    window_s: float
    n_windows: int
    bias0: np.ndarray  #: (2,) first-window bias b̂_0 (run-to-run bias: |b̂_0|)
    step_mean: np.ndarray  #: (2,) M̂[c]
    step_var_raw: np.ndarray  #: (2,) var(c_j)
    floor_var: np.ndarray  #: (2,) σ²_floor
    floor_source: str  #: "covariance" or "monte-carlo"
    step_sigma: np.ndarray  #: (2,) √max(σ̂², 0)
    step_sigma_sd: np.ndarray  #: (2,) sd of σ̂² (rad²/s²)
    identifiable: np.ndarray  #: (2,) bool
    upper_bound: np.ndarray  #: (2,) σ[c] upper bound when not identifiable (else the estimate)
    step_mean_se: np.ndarray  #: (2,)


def fit_wave(b: np.ndarray, window_s: float, floor_var: np.ndarray, floor_source: str) -> WaveFit:
    """b: (J, 2) window biases (rad/s); floor_var: (2,) variance of estimated steps under noise only."""
    b = np.asarray(b, float)
    j = b.shape[0]
    c = np.diff(b, axis=0)
    if len(c) >= 2:
        mean = c.mean(0)
        var = c.var(0, ddof=1)
        mean_se = np.sqrt(var / len(c))
    elif len(c) == 1:
        mean, var, mean_se = c[0], np.zeros(2), np.full(2, np.inf)
    else:
        mean, var, mean_se = np.zeros(2), np.zeros(2), np.full(2, np.inf)
    fl = np.asarray(floor_var, float)
    s2 = var - fl
    sd = np.sqrt(2.0 * (np.maximum(s2, 0.0) + fl) ** 2 / (j - 2)) if j > 2 else np.full(2, np.inf)
    ident = (s2 > 2.0 * sd) & np.isfinite(sd)
    sigma = np.sqrt(np.maximum(s2, 0.0))
    upper = np.where(ident, sigma, np.sqrt(np.maximum(s2, 0.0) + np.where(np.isfinite(sd), 2.0 * sd, var)))
    return WaveFit(
        float(window_s), j, b[0].copy(), mean, var, fl, floor_source, sigma, sd, ident, upper, mean_se
    )


@dataclass
class ContinuousFit:
    """Per axis (X, Y), SI: bias0 δω_0 (rad/s), trend δω_t (rad/s²), gm_sigma (rad/s), tau_cor_s,
    flags: 'ok', 'lower-bound' (τ_COR > T/50), 'unresolved' (below one window or no decay)."""

    bias0: np.ndarray
    trend: np.ndarray
    trend_se: np.ndarray
    gm_sigma: np.ndarray
    tau_cor_s: np.ndarray
    flag: list[str]
    series_t_s: np.ndarray
    series: np.ndarray  #: (K, 2) the held window biases at 1 s
    record_s: float


def autocorrelation(x: np.ndarray) -> np.ndarray:
    """Biased R̂(m) = (1/N) Σ x_k x_{k+m} by FFT, zero-padded to ≥ 2N."""
    n = len(x)
    nfft = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(x, nfft)
    return np.fft.irfft(f * np.conj(f), nfft)[:n] / n


def tau_from_autocorrelation(r: np.ndarray, dt: float) -> tuple[float | None, float]:
    """(τ_COR, R̂(0)): τ_0 the first lag with R ≤ 0.5 R0, or the first inside [0.3, 0.7] R0."""
    r0 = float(r[0])
    if r0 <= 0:
        return None, r0
    rel = r / r0
    below = np.flatnonzero(rel <= 0.5)
    if len(below) == 0:
        return None, r0
    k = int(below[0])
    if rel[k] < 0.3:  # steep drop: the first lag inside the band, if any
        band = np.flatnonzero((rel >= 0.3) & (rel <= 0.7))
        if len(band):
            k = int(band[0])
    if k == 0 or rel[k] <= 0:
        return None, r0
    return k * dt / math.log(1.0 / rel[k]), r0


def fit_continuous(
    b: np.ndarray, edges_s: np.ndarray, record_s: float, window_s: float, floor_var: np.ndarray
) -> ContinuousFit:
    """b: (J, 2) window biases, held over [edges_j, edges_{j+1}); floor_var: (2,) noise variance
    of one window value."""
    t = np.arange(0.0, record_s, 1.0)
    idx = np.clip(np.searchsorted(edges_s, t, side="right") - 1, 0, len(b) - 1)
    series = np.asarray(b, float)[idx]
    a = np.stack([np.ones_like(t), t], 1)
    coef, *_ = np.linalg.lstsq(a, series, rcond=None)
    resid = series - a @ coef
    # trend se from the window values (J independent-ish points)
    tj = edges_s + 0.5 * window_s
    if len(b) > 2:
        aj = np.stack([np.ones_like(tj), tj], 1)
        cj, *_ = np.linalg.lstsq(aj, b, rcond=None)
        rj = b - aj @ cj
        s2 = (rj**2).sum(0) / (len(b) - 2)
        trend_se = np.sqrt(s2 / np.sum((tj - tj.mean()) ** 2))
    else:
        trend_se = np.full(2, np.inf)
    taus, sig, flags = np.full(2, np.nan), np.zeros(2), []
    for i in range(2):
        r = autocorrelation(resid[:, i])
        tau, r0 = tau_from_autocorrelation(r, 1.0)
        sig[i] = math.sqrt(max(r0 - float(floor_var[i]), 0.0))
        if tau is None:
            taus[i] = record_s
            flags.append("unresolved")
        else:
            taus[i] = tau
            if tau < window_s:
                flags.append("unresolved")
            elif tau > record_s / 50.0:
                flags.append("lower-bound")
            else:
                flags.append("ok")
    return ContinuousFit(coef[0], coef[1], trend_se, sig, taus, flags, t, series, float(record_s))
