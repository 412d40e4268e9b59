"""GNSS delay τ and velocity noise σ_w from the loops' mismatch (method: m ≈ δV_INS + τ·a − w).

The INS velocity error δV_INS is slow (loop bandwidth ≈ 1/T_c), so after the same zero-phase
high-pass of the per-epoch mismatch m = V̂ − Ṽ_G and of the INS acceleration a (Butterworth
order 2 at f_c = 1/T_c Hz), the least-squares slope over E and N pooled is the residual delay
τ̂ = Σ m̃·ã / Σ ã², and σ̂_w = std(m̃ − τ̂ ã) per epoch. Run with the loops already compensating
a delay τ_0, the total is τ_0 + τ̂ (the identification iterates: pass 1 at τ = 0, pass 2 at τ̂);
:func:`combine_passes` turns the passes into the reported delay, the fixed point of the iteration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, sosfiltfilt

from identify.loop import LoopLog
from nav.constants import NS_PER_S
from nav.exceptions import HilnavError

#: batch-means blocks (of T_c) needed to trust the standard error without the white-noise floor
MIN_BLOCKS = 8


@dataclass(frozen=True)
class DelayNoise:
    """delay_s: residual delay found in this pass (add the pass's compensation for the total);
    delay_se_s: its standard error; vel_sigma_mps: per-epoch white velocity noise (horizontal);
    n_epochs: epochs used; accel_rms_mps2: rms of the high-passed acceleration (excitation)."""

    delay_s: float
    delay_se_s: float
    vel_sigma_mps: float
    n_epochs: int
    accel_rms_mps2: float


def estimate_delay(log: LoopLog, *, skip_s: float) -> DelayNoise:
    """Delay and noise from the epochs after ``skip_s`` (s after the start)."""
    t = (log.epoch_t_ns - log.t_ns[0]) / NS_PER_S
    ok = np.isfinite(log.mismatch).all(1) & (t >= 0)
    if ok.sum() < 50:
        raise HilnavError(f"too few GNSS epochs inside the run ({int(ok.sum())}) for the delay estimate")
    idx = np.flatnonzero(ok)
    m = log.mismatch[idx]
    a = log.epoch_accel[idx]
    te = t[idx]
    dt = float(np.median(np.diff(te)))
    fs = 1.0 / dt
    fc = 1.0 / log.gains.t_c_s
    if fc >= 0.45 * fs:
        raise HilnavError(
            f"GNSS rate {fs:g} Hz is too low for the delay estimate at T_c = {log.gains.t_c_s:g} s"
        )
    sos = butter(2, fc, btype="highpass", fs=fs, output="sos")
    if len(te) < 30:
        raise HilnavError("too few GNSS epochs for the delay estimate")
    mh = sosfiltfilt(sos, m, axis=0)
    ah = sosfiltfilt(sos, a, axis=0)
    use = te >= skip_s
    mh, ah = mh[use], ah[use]
    saa = float(np.sum(ah * ah))
    if saa <= 0:
        raise HilnavError("no accelerations in the drive: the GNSS delay cannot be estimated")
    tau = float(np.sum(mh * ah) / saa)
    r = mh - tau * ah
    sigma = float(np.std(r))
    # standard error by batch means: the score Σ r·ã summed over blocks of T_c. Not the white-noise
    # σ/√Σã²: the loops pull V̂ towards the GNSS noise at frequencies below ~1/T_c, where ã has its
    # power, so the residual is not white there (that formula overstated the spread of τ̂ by ~20 %
    # on the reference route; blocks of 2 T_c, fewer of them, understated it by ~12 %). The least
    # squares fit makes the block sums add to zero: one degree of freedom, nb/(nb − 1). With fewer
    # than MIN_BLOCKS blocks the white-noise value is the floor.
    g = np.sum(r * ah, axis=1)
    blk = max(1, round(log.gains.t_c_s * fs))
    nb = len(g) // blk
    white = sigma / math.sqrt(saa)
    if nb >= 4:
        sums = g[: nb * blk].reshape(nb, blk).sum(1)
        var_score = float(np.sum(sums**2)) * len(g) / (nb * blk) * nb / (nb - 1)
        se = math.sqrt(var_score) / saa
        if nb < MIN_BLOCKS:
            se = max(se, white)
    else:
        se = white
    return DelayNoise(tau, se, sigma, int(use.sum()), float(np.sqrt(np.mean(ah * ah))))


#: the accepted range of the loops' delay gain κ (below: the secant is not trusted, κ = 1)
KAPPA_RANGE = (0.5, 1.2)


def combine_passes(passes: list[tuple[float, DelayNoise]]) -> tuple[float, float, float]:
    """The total delay and its standard error from the passes: (compensation τ_k, its residual).

    A pass run at compensation τ measures a residual r(τ) = κ·(τ* − τ): κ < 1 because the loops
    absorb part of a delay's velocity signature τ·a into the INS velocity error, which the
    estimator then does not see (κ ≈ 0.91 at T_c = 10 s on the reference route). The passes' last
    two distinct compensations give κ = (r_{k−1} − r_k) / (τ_k − τ_{k−1}) (a secant on the same
    data, so the noise nearly cancels), and τ* = τ_k + r_k/κ with standard error se(r_k)/κ. With a
    single compensation κ is unknown and taken as 1. Reporting τ_k alone (the compensation of the
    last pass, without its residual) was off by up to the iteration's 1-ms stop tolerance.

    Returns (τ*, se, κ)."""
    if not passes:
        raise HilnavError("no identification pass gave a delay estimate")
    tau_k, dn_k = passes[-1]
    kappa = 1.0
    prev = [(t, d) for t, d in passes[:-1] if abs(t - tau_k) > 1e-9]
    if prev:
        tau_j, dn_j = prev[-1]
        k = (dn_j.delay_s - dn_k.delay_s) / (tau_k - tau_j)
        if KAPPA_RANGE[0] <= k <= KAPPA_RANGE[1]:
            kappa = float(k)
    return tau_k + dn_k.delay_s / kappa, dn_k.delay_se_s / kappa, kappa
