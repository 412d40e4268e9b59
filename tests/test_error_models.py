"""Statistics of the generated error processes (docs/method.md §9 S8, S9; Allan deviation levels).

Statistical bounds: every Monte Carlo comparison uses the standard error estimated from
independent runs (or axes) and a bound of Z = 4.5 standard errors — a two-sided false-alarm
probability of about 7e-6 per check for a Gaussian statistic (the CLT applies: ≥ 30 iid runs).
All tests are seeded, so they are deterministic.
"""

from __future__ import annotations

import allantools
import numpy as np
import pytest

from nav.constants import DEG_PER_H, DEG_PER_SQRT_H
from nav.exceptions import HilnavError
from sim.errors.imu_terms import gauss_markov, quantize, quantize_with_carry, random_walk
from sim.errors.model_file import error_model_from_dict
from sim.errors.synthesis import synthesize_imu

Z = 4.5


def _zero(n_frames: int, sub: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    return (
        np.zeros((n_frames, 3)),
        np.zeros((n_frames, 3)),
        np.zeros((n_frames * sub, 3)),
        np.zeros((n_frames * sub, 3)),
    )


def _gyro_rate(gyro: dict, n_frames: int, frame_dt_ns: int, seed: int, sub: int = 1):
    model = error_model_from_dict({"gyro": gyro})
    dth, dv, r, a = _zero(n_frames, sub)
    return synthesize_imu(model, dth, dv, r, a, frame_dt_ns=frame_dt_ns, sub=sub, seed=seed)


def _truth_runs_deg_per_h(gyro: dict, key: str, n_frames: int, frame_dt_ns: int, runs: int) -> np.ndarray:
    """Truth channel ``key`` (rad/s) of seeds 0 … runs−1, each axis a row → (3·runs, n_frames) °/h."""
    return (
        np.concatenate([_gyro_rate(gyro, n_frames, frame_dt_ns, s).truth[key].T for s in range(runs)])
        / DEG_PER_H
    )


def _avar(x: np.ndarray, rate: float, taus: np.ndarray) -> np.ndarray:
    """Non-overlapping Allan variance of a rate signal with allantools (windows aligned at 0)."""
    t, ad, _, _ = allantools.adev(x, rate=rate, data_type="freq", taus=taus)
    assert np.allclose(t, taus)
    return ad**2


def _mean_se(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return samples.mean(axis=0), samples.std(axis=0, ddof=1) / np.sqrt(len(samples))


# ----------------------------------------------------------------------------- S8 wave model
WAVE = {
    "bias_sigma_deg_per_h": 1.0,
    "step_interval_s": 10.0,
    "step_mean_deg_per_h": 0.05,
    "step_sigma_deg_per_h": 0.3,
}


def test_s8_wave_mean_and_variance_growth() -> None:
    """E[b(t)] = M[c]·n(t), Var[b(t)] = σ_0² + n(t)·σ²[c], n(t) = ⌊t/Δt⌋ (1 Hz samples, Δt = 10 s)."""
    runs = 700  # × 3 axes = 2100 iid realisations
    b = _truth_runs_deg_per_h(
        {"model": "wave", "wave": WAVE}, "gyro_wave_radps", 100, 1_000_000_000, runs
    )  # (2100, 100) °/h
    n = np.floor((np.arange(100) + 0.5) / 10.0)
    mean, se = _mean_se(b)
    assert np.all(np.abs(mean - 0.05 * n) < Z * se)
    var = b.var(axis=0, ddof=1)
    expect = 1.0 + n * 0.3**2
    # sample variance of a Gaussian: relative standard error sqrt(2/(R−1))
    assert np.all(np.abs(var / expect - 1) < Z * np.sqrt(2 / (len(b) - 1)))
    # piecewise constant between steps, steps exactly at kΔt
    d = np.diff(b, axis=1)
    assert np.all(d[:, [i for i in range(99) if (i + 1) % 10]] == 0)
    assert np.all(d[:, 9::10] != 0)


def test_s8_wave_allan_variance_formula() -> None:
    """σ_A²(mΔt) = σ_P²/τ + σ²[c](2m²+1)/(6m) + M²m²/2 with windows aligned to the step grid."""
    arw = 0.01  # °/√h → σ_P = 0.6 °/h·√s, comparable to the step terms
    gyro = {"model": "wave", "arw_deg_per_sqrt_h": arw, "wave": WAVE}
    m = np.array([1, 2, 4, 8])
    taus = 10.0 * m
    runs = 150
    av = np.concatenate(
        [
            np.array([_avar(col, 1.0, taus) for col in _gyro_rate(gyro, 2000, 1_000_000_000, seed).rate.T])
            for seed in range(runs)
        ]
    )  # (450, 4) rad²/s²
    sp2 = (arw * DEG_PER_SQRT_H) ** 2
    sc, mc = 0.3 * DEG_PER_H, 0.05 * DEG_PER_H
    theory = sp2 / taus + sc**2 * (2 * m**2 + 1) / (6 * m) + mc**2 * m**2 / 2
    mean, se = _mean_se(av)
    assert np.all(np.abs(mean - theory) < Z * se), (mean / theory, se / theory)


def test_wave_random_phase_moves_the_grid() -> None:
    w = {**WAVE, "random_phase": True}
    firsts = []
    # 200 runs: a given one of the 10 positions is missed with probability 0.9^200 ≈ 7e-10
    # (with 40 runs it was 0.9^40 ≈ 1.5 %, so ≈ 14 % that some position is missed)
    for seed in range(200):
        b = _gyro_rate({"model": "wave", "wave": w}, 60, 1_000_000_000, seed).truth["gyro_wave_radps"][:, 0]
        steps = np.flatnonzero(np.diff(b)) + 1
        assert np.all(np.diff(steps) == 10)  # still every Δt
        firsts.append(steps[0])
    assert set(firsts) == set(range(1, 11))  # first step anywhere in (0, Δt]


# ----------------------------------------------------------------------------- S9 Gauss–Markov
@pytest.mark.parametrize("tau", [3.0, 20.0, 200.0])
def test_s9_gauss_markov_variance_and_lag1(tau: float) -> None:
    """Sample variance → σ², lag-1 correlation → e^{−T/τ}; stationary from the first sample."""
    rng = np.random.default_rng(7)
    runs, n, sigma, dt = 200, 4000, 2.0, 1.0
    x = np.array([gauss_markov(rng.standard_normal(n), sigma, tau, dt) for _ in range(runs)])
    # each run gives an unbiased variance estimate (known zero mean) and a lag-1 estimate
    v = (x**2).mean(axis=1)
    rho = (x[:, 1:] * x[:, :-1]).mean(axis=1) / sigma**2
    m, s = _mean_se(v)
    assert abs(m - sigma**2) < Z * s
    m, s = _mean_se(rho)
    assert abs(m - np.exp(-dt / tau)) < Z * s
    # first and last sample have the stationary variance (no start-up transient)
    for k in (0, n - 1):
        assert abs(np.var(x[:, k]) / sigma**2 - 1) < Z * np.sqrt(2 / (runs - 1))


def test_gauss_markov_on_frame_grid_is_the_interpolated_process() -> None:
    """τ ≥ 20 frames: generated at the frame boundaries, the sample is (x_k + x_{k+1})/2, so its
    variance is σ²(1+ρ)/2 and its lag-1 correlation (1+ρ)/2 (ρ = e^{−T/τ}) — the same realisation
    the increments integrate."""
    sigma, tau = 0.05, 40.0
    gyro = {"bias_instability": {"sigma_deg_per_h": sigma, "tau_cor_s": tau}}
    y = np.concatenate([_gyro_rate(gyro, 3000, 1_000_000_000, s).rate.T for s in range(40)]) / DEG_PER_H
    rho = np.exp(-1.0 / tau)
    m, s = _mean_se((y**2).mean(axis=1))
    assert abs(m - sigma**2 * (1 + rho) / 2) < Z * s
    m, s = _mean_se((y[:, 1:] * y[:, :-1]).mean(axis=1) / (y**2).mean(axis=1))
    assert abs(m - (1 + rho) / 2) < Z * s + 2e-3  # ratio estimator: O(τ/n) bias allowance


# ------------------------------------------------------------------------------- Allan levels
def test_allan_white_noise_slope_minus_half_at_arw() -> None:
    arw = 0.125  # °/√h
    out = _gyro_rate({"arw_deg_per_sqrt_h": arw}, 360_000, 10_000_000, seed=3)
    taus = np.array([0.1, 1.0, 10.0])
    n_rad = arw * DEG_PER_SQRT_H
    for col in out.rate.T:
        ad = np.sqrt(_avar(col, 100.0, taus))
        # rel. s.e. of a non-overlapping ADEV with K windows ≈ 1/√(2(K−1)): 1.2 % at τ = 1 s
        assert abs(ad[1] / n_rad - 1) < Z / np.sqrt(2 * 3599)
        slope = np.polyfit(np.log(taus), np.log(ad), 1)[0]
        assert abs(slope + 0.5) < 0.03


def test_allan_random_walk_slope_plus_half_at_rrw() -> None:
    k_deg = 0.05  # °/h/√h
    gyro = {"rate_random_walk": {"rrw_deg_per_h_per_sqrt_h": k_deg}}
    taus = np.array([10.0, 30.0, 100.0, 300.0])
    av = np.concatenate(
        [
            np.array([_avar(c, 10.0, taus) for c in _gyro_rate(gyro, 36_000, 100_000_000, s).rate.T])
            for s in range(12)
        ]
    )  # 36 iid runs of 1 h at 10 Hz
    k = k_deg * DEG_PER_H / 60.0  # rad/s/√s
    theory = k**2 * taus / 3
    mean, se = _mean_se(av)
    assert np.all(np.abs(mean - theory) < Z * se), mean / theory
    slope = np.polyfit(np.log(taus), 0.5 * np.log(mean), 1)[0]
    assert abs(slope - 0.5) < 0.05


def _avar_theory(n: float, k: float, sigma: float, tc: float, taus: np.ndarray) -> np.ndarray:
    x = taus / tc
    gm = sigma**2 / x**2 * (2 * x - 3 + 4 * np.exp(-x) - np.exp(-2 * x))
    return n**2 / taus + k**2 * taus / 3 + gm


def test_allan_curve_is_rate_independent() -> None:
    """The same parameters at 100 Hz and 400 Hz give the same Allan curve (and the theory's)."""
    gyro = {
        "arw_deg_per_sqrt_h": 0.05,
        "rate_random_walk": {"rrw_deg_per_h_per_sqrt_h": 0.2},
        "bias_instability": {"sigma_deg_per_h": 0.5, "tau_cor_s": 30.0},
    }
    taus = np.array([0.1, 1.0, 10.0, 100.0])
    res = {}
    for hz in (100, 400):
        dt_ns = 1_000_000_000 // hz
        res[hz] = np.concatenate(
            [
                np.array([_avar(c, float(hz), taus) for c in _gyro_rate(gyro, 1200 * hz, dt_ns, s).rate.T])
                for s in range(12)
            ]
        )
    theory = _avar_theory(0.05 * DEG_PER_SQRT_H, 0.2 * DEG_PER_H / 60, 0.5 * DEG_PER_H, 30.0, taus)
    (m1, s1), (m4, s4) = _mean_se(res[100]), _mean_se(res[400])
    assert np.all(np.abs(m1 - m4) < Z * np.hypot(s1, s4)), m1 / m4
    for m, s in ((m1, s1), (m4, s4)):
        assert np.all(np.abs(m - theory) < Z * s), m / theory


def test_random_walk_increments_have_psd_scaling() -> None:
    rng = np.random.default_rng(11)
    for dt in (0.01, 1.0):
        x = random_walk(rng.standard_normal(200_001), 3.0, dt)
        assert x[0] == 0.0
        s = np.std(np.diff(x))
        assert abs(s / (3.0 * np.sqrt(dt)) - 1) < Z / np.sqrt(2 * 200_000)


# ------------------------------------------------------------------------------- quantisation
def test_quantisation_with_carry_has_no_long_run_bias_truncation_has() -> None:
    rng = np.random.default_rng(5)
    lsb = 2.0**-33
    x = 1e-6 + 3.7e-9 * rng.standard_normal((200_000, 3))  # Δθ per frame, rad
    counts, resid = quantize_with_carry(x, lsb)
    q = counts * lsb
    err_sum = (q - x).sum(axis=0)
    assert np.all(np.abs(err_sum) <= 0.5 * lsb * (1 + 1e-6))  # bounded for any length
    assert np.allclose(resid, x.sum(axis=0) / lsb - counts.sum(axis=0), atol=1e-3)
    trunc = np.floor(x / lsb) * lsb  # truncation without carry
    mean_trunc = (trunc - x).mean(axis=0) / lsb
    assert np.all(np.abs(mean_trunc + 0.5) < 0.01)  # biased by −½ LSB per sample
    assert np.all(np.abs(err_sum / len(x) / lsb) < 1e-5)  # carry: mean error → 0
    # block-by-block equals one call (state carried in the residual)
    c1, r1 = quantize_with_carry(x[:77_777], lsb)
    c2, _ = quantize_with_carry(x[77_777:], lsb, r1)
    assert np.array_equal(np.concatenate([c1, c2]), counts)
    assert np.array_equal(quantize(x, lsb), q)


def test_quantisation_term_in_synthesis() -> None:
    lsb_th, lsb_r = 2.0**-33, 2.0**-20 * 600
    model = error_model_from_dict(
        {
            "gyro": {
                "arw_deg_per_sqrt_h": 0.125,
                "quantization": {"dtheta_lsb_rad": lsb_th, "rate_lsb_rad_per_s": lsb_r},
            }
        }
    )
    n = 20_000
    dth, dv, r, a = _zero(n, 6)
    r[:, 2] = 0.01
    dth[:, 2] = 0.01 * 0.01
    out = synthesize_imu(model, dth, dv, r, a, seed=2)
    assert np.array_equal(out.dtheta / lsb_th, np.round(out.dtheta / lsb_th))
    assert np.array_equal(out.rate / lsb_r, np.round(out.rate / lsb_r))
    # the quantisation error of the increments never accumulates: cumulative sum of the output
    # equals that of the unquantised output within ½ LSB
    noq = synthesize_imu(
        error_model_from_dict({"gyro": {"arw_deg_per_sqrt_h": 0.125}}), dth, dv, r, a, seed=2
    )
    drift = np.cumsum(out.dtheta - noq.dtheta, axis=0)
    assert np.abs(drift).max() <= 0.5 * lsb_th * (1 + 1e-6)
    # the fused synthesis pass agrees with the codec's helper (the oracle) applied afterwards
    for got, raw, lsb in ((out.rate, noq.rate, lsb_r), (out.dtheta, noq.dtheta, lsb_th)):
        counts, _ = quantize_with_carry(raw, lsb)
        assert np.array_equal(np.rint(got / lsb), counts)


# ------------------------------------------------------------------------------- extremes
def test_extreme_parameters_stay_finite() -> None:
    """τ ≪ T (→ white, variance σ²), τ ≫ record (→ a random constant of variance σ²), Δt = T,
    huge noise: all finite (docs/error-model.md, 'Extreme parameters')."""
    grid_dt = 10_000_000
    # τ_COR ≪ T: exact AR(1) has a = e^{−T/τ} = 0 → white with variance σ²
    x = gauss_markov(np.random.default_rng(1).standard_normal(100_000), 1.0, 1e-9, 0.01)
    assert np.all(np.isfinite(x)) and abs(np.var(x) - 1) < Z * np.sqrt(2 / 1e5)
    assert abs(np.corrcoef(x[1:], x[:-1])[0, 1]) < Z / np.sqrt(1e5)
    # τ_COR ≫ record: nearly constant, still stationary variance σ² across runs
    starts = np.array(
        [gauss_markov(np.random.default_rng(s).standard_normal(1000), 1.0, 1e12, 0.01) for s in range(400)]
    )
    assert np.all(np.isfinite(starts))
    assert np.ptp(starts, axis=1).max() < 1e-3
    assert abs(np.var(starts[:, -1]) - 1) < Z * np.sqrt(2 / 399)
    # Δt = T (a step every frame) and huge ARW through the whole synthesis
    gyro = {
        "model": "wave",
        "arw_deg_per_sqrt_h": 1e6,
        "wave": {"bias_sigma_deg_per_h": 1e3, "step_interval_s": 0.01, "step_sigma_deg_per_h": 1e3},
        "bias_instability": {"sigma_deg_per_h": 1e4, "tau_cor_s": 1e-6},
        "rate_random_walk": {"rrw_deg_per_h_per_sqrt_h": 1e6},
    }
    out = _gyro_rate(gyro, 5000, grid_dt, seed=1, sub=6)
    assert all(np.all(np.isfinite(v)) for v in (out.dtheta, out.rate, *out.truth.values()))
    b = out.truth["gyro_wave_radps"][:, 0]
    assert np.count_nonzero(np.diff(b)) == len(b) - 1  # a new level every frame


def test_wave_step_interval_below_the_sample_interval_is_refused() -> None:
    gyro = {
        "model": "wave",
        "wave": {"bias_sigma_deg_per_h": 1.0, "step_interval_s": 1e-4, "step_sigma_deg_per_h": 0.3},
    }
    with pytest.raises(HilnavError, match=r"gyro\.wave\.step_interval_s = 0\.0001 is shorter"):
        _gyro_rate(gyro, 100, 10_000_000, seed=1, sub=6)
    gyro["wave"]["step_interval_s"] = 0.01 / 6  # exactly one step per 600 Hz sample is fine
    out = _gyro_rate(gyro, 100, 10_000_000, seed=1, sub=6)
    assert np.count_nonzero(np.diff(out.rate[:, 0])) == 599


def test_grid_terms_are_linear_between_boundaries_and_integrate_exactly() -> None:
    """The compiled pass's grid terms (slow Gauss–Markov, random walk): the 600 Hz samples of a
    frame lie on the line through the boundary values x_k, x_{k+1} at (i + ½)/sub, continuous
    across frames, and the increment is its exact (trapezoid) integral (x_k + x_{k+1})/2·T."""
    gyro = {
        "bias_instability": {"sigma_deg_per_h": 3.0, "tau_cor_s": 40.0},
        "rate_random_walk": {"rrw_deg_per_h_per_sqrt_h": 50.0},
    }
    out = _gyro_rate(gyro, 400, 10_000_000, seed=3, sub=6)
    r = out.rate.reshape(400, 6, 3)
    w = (np.arange(6) + 0.5) / 6
    slope = (r[:, 5] - r[:, 0]) / (w[5] - w[0])
    x0 = r[:, 0] - slope * w[0]  # boundary k from frame k's line …
    x1 = x0 + slope  # … and boundary k+1
    scale = np.abs(r).max()
    assert np.allclose(r, x0[:, None] + slope[:, None] * w[None, :, None], rtol=0, atol=1e-12 * scale)
    assert np.allclose(x1[:-1], x0[1:], rtol=0, atol=1e-11 * scale)  # continuous at the boundaries
    assert np.abs(np.diff(slope, axis=0)).max() > 1e-3 * np.abs(slope).max()  # a real process
    assert np.allclose(out.dtheta, 0.5 * (x0 + x1) * 0.01, rtol=0, atol=1e-12 * scale * 0.01)
    assert np.allclose(out.truth["gyro_bias_radps"], 0.5 * (x0 + x1), rtol=0, atol=1e-12 * scale)


# ---------------------------------------------------------------------- continuous model
def test_continuous_model_moments() -> None:
    """E[b] = 0, E[b(t)²] = σ_0² + σ_t²·t² + σ²[δω̃] (independent random constant, slope and GM)."""
    c = {
        "bias_sigma_deg_per_h": 1.0,
        "trend_sigma_deg_per_h_per_h": 3.0,
        "gm_sigma_deg_per_h": 0.5,
        "tau_cor_s": 100.0,
    }
    runs = 500  # × 3 axes
    b = _truth_runs_deg_per_h(
        {"model": "continuous", "continuous": c}, "gyro_continuous_radps", 360, 10_000_000_000, runs
    )  # (1500, 360) °/h, frames of 10 s over 1 h
    t_h = (np.arange(360) + 0.5) * 10.0 / 3600.0  # frame-mean time, h
    idx = [0, 120, 359]
    m2 = b[:, idx] ** 2
    expect = 1.0 + 9.0 * t_h[idx] ** 2 + 0.25
    mean, se = _mean_se(m2)
    assert np.all(np.abs(mean - expect) < Z * se), mean / expect
    mean, se = _mean_se(b[:, idx])
    assert np.all(np.abs(mean) < Z * se)


def test_scene_can_select_the_gyro_model() -> None:
    model = error_model_from_dict(
        {
            "gyro": {
                "model": "wave",
                "wave": {"bias_sigma_deg_per_h": 1.0, "step_interval_s": 1.0},
                "continuous": {"bias_sigma_deg_per_h": 1.0},
            }
        }
    )
    dth, dv, r, a = _zero(200, 6)
    w = synthesize_imu(model, dth, dv, r, a, seed=1)
    c = synthesize_imu(model, dth, dv, r, a, seed=1, gyro_model="continuous")
    n = synthesize_imu(model, dth, dv, r, a, seed=1, gyro_model="none")
    assert "gyro_wave_radps" in w.truth and "gyro_continuous_radps" not in w.truth
    assert "gyro_continuous_radps" in c.truth and "gyro_wave_radps" not in c.truth
    assert np.array_equal(n.rate, r) and not n.truth


def test_accel_identified_bias_is_used_as_given() -> None:
    model = error_model_from_dict({"accel": {"bias_mps2": [0.001, -0.002, 0.0005]}})
    dth, dv, r, a = _zero(100, 6)
    out = synthesize_imu(model, dth, dv, r, a, seed=3)
    assert np.allclose(out.accel, [0.001, -0.002, 0.0005], rtol=1e-12, atol=0)
    assert np.allclose(out.dv, np.array([0.001, -0.002, 0.0005]) * 0.01, rtol=1e-12, atol=0)
