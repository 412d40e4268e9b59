"""Fixes of the issue-5 review of sim/errors: exact integrated Gauss–Markov increments, bounds
without tracebacks, saturation after quantisation, the wire range of the built-in profiles, and
the accelerometer statistics the review found untested.

Statistical bounds: Z = 4.5 standard errors (two-sided false alarm ≈ 7e-6 per check).
"""

from __future__ import annotations

import numpy as np
import pytest

from daq.imu_profile import PROFILES, quantize_with_carry
from nav.constants import DEG, DEG_PER_H, FT
from nav.exceptions import HilnavError
from sim.errors.imu_terms import ou_pair_coefficients, quantize
from sim.errors.model_file import error_model_from_dict, error_model_to_dict, load_error_model
from sim.errors.synthesis import synthesize_imu
from sim.errors.wire_range import check_wire_range

Z = 4.5


def _zero(n: int, sub: int, hi: bool = True):
    z = np.zeros((n, 3)), np.zeros((n, 3))
    return (*z, np.zeros((n * sub, 3)), np.zeros((n * sub, 3))) if hi else z


def _closed_form_var(sigma: float, tau: float, t: float) -> float:
    """Var ∫_0^T x dt of a stationary Gauss–Markov (σ, τ): σ²·2τ²(T/τ − 1 + e^{−T/τ})
    (x − 1 + e^{−x} by its series below x = 1e-3, where the closed form cancels)."""
    x = t / tau
    g = x * x / 2 - x**3 / 6 + x**4 / 24 if x < 1e-3 else x - 1 + np.exp(-x)
    return sigma**2 * 2 * tau**2 * g


# ------------------------------------------------------------ 1: exact integrated Gauss–Markov
@pytest.mark.parametrize("tau", [1e-6, 1e-3, 4e-3])
def test_fast_gauss_markov_increment_error_is_exact_and_rate_independent(tau: float) -> None:
    """The frame increment error of a fast Gauss–Markov term (τ ≪ T_hi up to τ ≈ T) has the
    variance of the exact OU integral over the frame, at every high rate (sub = 1, 6, 24)."""
    sigma = 100 * DEG_PER_H
    n = 20_000
    m = error_model_from_dict({"gyro": {"bias_instability": {"sigma_deg_per_h": 100.0, "tau_cor_s": tau}}})
    want = _closed_form_var(sigma, tau, 0.01)
    a = np.exp(-0.01 / tau)  # lag-1 correlation of consecutive frame integrals: τ²(1−a)²σ²/Var
    rho1 = sigma**2 * tau**2 * (1 - a) ** 2 / want
    se = np.sqrt(2 * (1 + 2 * rho1**2 / (1 - a**2)) / (3 * n))  # three axes, Bartlett
    for sub in (1, 6, 24):
        out = synthesize_imu(m, *_zero(n, sub, hi=False), sub=sub, seed=11)
        got = np.mean(out.dtheta**2)
        assert abs(got / want - 1) < Z * se, (sub, got / want)
        # the truth's frame mean is the exact mean of the process over the frame
        assert np.allclose(out.truth["gyro_bias_instability_radps"] * 0.01, out.dtheta, rtol=1e-12, atol=0)


def test_fast_gauss_markov_samples_stay_stationary_point_values() -> None:
    """With high-rate samples the 600 Hz values are the process at the sample midpoints: variance
    σ², lag-1 correlation e^{−T_hi/τ} — and the increments are the exact integral, not Σ x·T_hi."""
    tau, n = 2e-3, 20_000
    m = error_model_from_dict({"gyro": {"bias_instability": {"sigma_deg_per_h": 100.0, "tau_cor_s": tau}}})
    out = synthesize_imu(m, *_zero(n, 6), seed=5)
    x = out.rate / (100 * DEG_PER_H)
    assert abs(np.mean(x**2) - 1) < Z * np.sqrt(
        2 * (1 + np.exp(-2 / 600 / tau)) / (1 - np.exp(-2 / 600 / tau)) / (3 * n * 6)
    )
    r1 = np.mean(x[1:] * x[:-1])
    assert abs(r1 - np.exp(-1 / 600 / tau)) < 0.02
    midpoint = out.rate.reshape(n, 6, 3).sum(axis=1) / 600
    assert not np.allclose(out.dtheta, midpoint, rtol=1e-6, atol=0)  # the exact integral


def test_ou_pair_coefficients_reproduce_the_exact_covariance() -> None:
    """(a, c, l11, l21, l22) of one step h: Var x(h) = σ², Var I = closed form, and the
    series branch (h/τ small) is continuous with the direct formula."""
    sigma = 1.3
    for tau, h in ((1e-6, 1e-3), (1e-3, 1e-3), (0.2, 1e-3), (50.0, 1e-3), (1e9, 1e-3)):
        a, c, l11, l21, l22 = ou_pair_coefficients(sigma, tau, h)
        assert abs(a**2 * sigma**2 + l11**2 - sigma**2) <= 1e-12 * sigma**2
        var_i = c**2 * sigma**2 + l21**2 + l22**2
        assert var_i == pytest.approx(_closed_form_var(sigma, tau, h), rel=1e-9)
        cov = a * c * sigma**2 + l11 * l21  # Cov(x(h), I) = σ²τ(1 − a)
        assert cov == pytest.approx(sigma**2 * tau * -np.expm1(-h / tau), rel=1e-9)
    for tau in (1e-300, 5e-324):  # τ² underflows: still finite, a → 0, Var I → 2σ²τh ≈ 0
        coef = ou_pair_coefficients(sigma, tau, 1e-3)
        assert np.all(np.isfinite(coef)) and coef[0] == 0.0 and coef[2] == pytest.approx(sigma)
        m = error_model_from_dict({"gyro": {"bias_instability": {"sigma_deg_per_h": 1.0, "tau_cor_s": tau}}})
        out = synthesize_imu(m, *_zero(10, 6), seed=1)
        assert np.all(np.isfinite(out.rate)) and np.all(np.isfinite(out.dtheta)) and np.any(out.rate)
    x = 0.1  # the two branches meet
    lo = ou_pair_coefficients(sigma, 1.0, x * (1 - 1e-12))
    hi = ou_pair_coefficients(sigma, 1.0, x * (1 + 1e-12))
    assert np.allclose(lo, hi, rtol=1e-9)


# ------------------------------------------------------------------- 2: bounds, no tracebacks
@pytest.mark.parametrize("value", [1e10, 1e300])
def test_huge_wave_step_interval_is_refused_in_the_file(value: float) -> None:
    d = {"gyro": {"model": "wave", "wave": {"bias_sigma_deg_per_h": 1.0, "step_interval_s": value}}}
    with pytest.raises(
        HilnavError, match=r"my\.toml: gyro\.wave\.step_interval_s: .*less than or equal to 10000000"
    ):
        error_model_from_dict(d, "my.toml")


def test_longest_wave_step_interval_synthesises() -> None:
    d = {"gyro": {"model": "wave", "wave": {"bias_sigma_deg_per_h": 1.0, "step_interval_s": 1e7,
                                             "step_sigma_deg_per_h": 1.0, "random_phase": True}}}  # fmt: skip
    out = synthesize_imu(error_model_from_dict(d), *_zero(100, 6), seed=1)
    assert np.all(np.isfinite(out.rate)) and np.ptp(out.rate[:, 0]) == 0.0


@pytest.mark.parametrize("key", ["start_s", "end_s"])
def test_huge_outage_times_are_refused(key: str) -> None:
    o = {"start_s": 1.0, "end_s": 2.0, key: 1e300}
    with pytest.raises(HilnavError, match=rf"gnss\.outages\.0\.{key}"):
        error_model_from_dict({"gnss": {"outages": [o]}}, "x.toml")


def test_zero_dimensional_and_wrong_rank_arrays_raise_hilnav_error() -> None:
    m = load_error_model("hg1700-ag58")
    with pytest.raises(HilnavError, match=r"dtheta has shape \(\), expected \(N, 3\)"):
        synthesize_imu(m, np.float64(1.0), np.zeros((1, 3)))
    with pytest.raises(HilnavError, match=r"dtheta has shape \(4,\), expected \(N, 3\)"):
        synthesize_imu(m, np.zeros(4), np.zeros((4, 3)))


def test_short_step_interval_message_names_the_file(tmp_path) -> None:
    p = tmp_path / "short.toml"
    p.write_text('[gyro]\nmodel = "wave"\n[gyro.wave]\nbias_sigma_deg_per_h = 1.0\nstep_interval_s = 1e-4\n')
    m = load_error_model(p)
    with pytest.raises(HilnavError, match=r"short\.toml: gyro\.wave\.step_interval_s = 0\.0001 is shorter"):
        synthesize_imu(m, *_zero(10, 6), seed=1, source=str(p))
    named = error_model_from_dict({**error_model_to_dict(m), "name": "mine"})
    with pytest.raises(HilnavError, match=r"^error model 'mine': gyro\.wave\.step_interval_s"):
        synthesize_imu(named, *_zero(10, 6), seed=1)


# ------------------------------------------------------- 4: saturation after quantisation
def test_saturated_quantised_rates_never_exceed_the_limit_and_the_carry_stays_bounded() -> None:
    lsb = 2.0**-20 * 600
    limit = 1 * DEG
    m = error_model_from_dict({"gyro": {"saturation": {"max_deg_per_s": 1.0},
                                        "quantization": {"rate_lsb_rad_per_s": lsb,
                                                         "dtheta_lsb_rad": 2.0**-33}}})  # fmt: skip
    n = 3000
    _, dv, rate, acc = _zero(n, 6)
    rate[:, 0] = np.linspace(-3 * limit, 3 * limit, len(rate))  # through both limits
    rate[:, 1] = 2 * limit  # held in saturation for the whole record
    rate[:, 2] = 0.4 * limit * np.sin(np.arange(len(rate)) / 50.0)  # never saturated
    dth = rate.reshape(n, 6, 3).sum(axis=1) / 600
    out = synthesize_imu(m, dth, dv, rate, acc, seed=1)
    qmax = np.floor(limit / lsb)
    assert np.abs(out.rate).max() <= limit
    assert np.array_equal(out.rate / lsb, np.rint(out.rate / lsb))
    assert np.all(out.rate[:, 1] == qmax * lsb)  # a held saturation: no residual build-up
    assert np.abs(out.rate[:, 0]).max() == qmax * lsb
    assert np.abs(out.dtheta).max() <= limit * 0.01
    # the carry is relative to the signal clipped to the representable limit: ½ LSB
    ref = np.clip(rate, -qmax * lsb, qmax * lsb)
    drift = np.cumsum(out.rate - ref, axis=0) / lsb
    assert np.abs(drift).max() <= 0.5 + 1e-6
    # unsaturated axis: the codec's carry rule exactly
    counts, _ = quantize_with_carry(rate[:, 2], lsb)
    assert np.array_equal(np.rint(out.rate[:, 2] / lsb), counts)


def test_saturated_increments_only_stay_within_the_limit() -> None:
    lsb = 2.0**-10  # coarse, so a 1-LSB overshoot would show
    m = error_model_from_dict(
        {"gyro": {"saturation": {"max_deg_per_s": 1.0}, "quantization": {"dtheta_lsb_rad": lsb}}}
    )
    n = 2000
    dth = np.zeros((n, 3))
    dth[:, 0] = np.linspace(-3, 3, n) * DEG * 0.01
    dth[:, 1] = 2 * DEG * 0.01
    out = synthesize_imu(m, dth, np.zeros((n, 3)), seed=1)
    assert np.abs(out.dtheta).max() <= 1 * DEG * 0.01
    q = np.floor(DEG * 0.01 / lsb) * lsb
    assert np.all(out.dtheta[:, 1] == q)


def test_quantize_helper_clamps_counts_with_a_bounded_residual() -> None:
    """Input clipped to ±qmax·lsb: at a tie (8.5 then 9.0 + ½ carried) rint would give qmax + 1."""
    x = np.array([8.5] + [9.0] * 99)[:, None]
    assert quantize(x, 1.0).max() == 10.0  # without the clamp
    r = np.zeros(1)
    y = quantize(x, 1.0, True, r, qmax=9)
    assert y.max() == 9.0 and np.all(y[1:] == 9.0) and abs(r[0]) <= 0.5
    assert np.abs(np.cumsum(y[:, 0] - x[:, 0])).max() <= 0.5


def test_carry_rules_agree_except_at_exact_ties() -> None:
    """The fused carry (rint of value + residual) and the codec's (rint of the running sum) give
    the same counts off exact ties; at a constant ½ LSB both keep the running error within ½ LSB
    (0,1,0,1 vs 0,1,1,0: documented in docs/error-model.md)."""
    x = np.random.default_rng(3).normal(0.0, 3.7, (50_000, 2))
    counts, _ = quantize_with_carry(x, 1.0)
    assert np.array_equal(quantize(x, 1.0), counts.astype(float))
    half = np.full(8, 0.5)
    ours = quantize(half, 1.0)
    theirs, _ = quantize_with_carry(half, 1.0)
    assert ours.tolist() == [0, 1, 0, 1, 0, 1, 0, 1] and theirs.tolist() == [0, 1, 1, 0, 0, 1, 1, 0]
    for c in (ours, theirs):
        assert np.abs(np.cumsum(c - half)).max() <= 0.5


# ------------------------------------------------------------------- 6: wire range of profiles
@pytest.mark.parametrize("profile", sorted(PROFILES))
def test_builtin_error_models_saturate_within_the_wire_range(profile: str) -> None:
    p = PROFILES[profile]
    for name in ("hg1700-ag58", "hg1700-ag58-aircraft"):
        check_wire_range(load_error_model(name), p, name)  # does not raise
    m = load_error_model("hg1700-ag58-aircraft")
    assert m.accel.saturation is not None and m.accel.saturation.max_mps2 <= 32767 * p.accel_lsb_mps2
    assert m.gyro.saturation is not None and m.gyro.saturation.max_deg_per_s * DEG <= 32767 * p.rate_lsb_rad_s


def test_saturation_beyond_the_wire_range_is_refused_with_a_clear_message() -> None:
    d = error_model_to_dict(load_error_model("hg1700-ag58-aircraft"))
    d["accel"]["saturation"] = {"max_mps2": 490.5}
    m = error_model_from_dict(d)
    with pytest.raises(HilnavError, match=r"big\.toml: accel\.saturation\.max_mps2 = 490\.5 exceeds the "
                                          r"hg1700-ag58 control field range ±365\.7"):  # fmt: skip
        check_wire_range(m, PROFILES["hg1700-ag58"], "big.toml")
    d["accel"]["saturation"] = {"max_mps2": 300.0}
    d["gyro"]["saturation"] = {"max_deg_per_s": 5000.0}
    with pytest.raises(HilnavError, match=r"gyro\.saturation\.max_deg_per_s = 5000"):
        check_wire_range(error_model_from_dict(d), PROFILES["hg1700-ag58"], "big.toml")


# ------------------------------------------------------------------- accelerometer statistics
def test_accel_random_constant_bias_sigma_across_seeds() -> None:
    m = error_model_from_dict({"accel": {"bias_sigma_mps2": [0.003, 0.001, 0.002]}})
    runs = 400
    b = np.array(
        [synthesize_imu(m, *_zero(2, 6), seed=s).truth["accel_bias_constant_mps2"][0] for s in range(runs)]
    )
    sd = np.array([0.003, 0.001, 0.002])
    assert np.all(np.abs(b.mean(axis=0)) < Z * sd / np.sqrt(runs))
    assert np.all(np.abs(b.std(axis=0, ddof=1) / sd - 1) < Z * np.sqrt(1 / (2 * (runs - 1))))
    assert abs(np.corrcoef(b[:, 0], b[:, 1])[0, 1]) < Z / np.sqrt(runs)  # independent axes


def test_accel_vrw_level_through_synthesis_at_both_rates() -> None:
    vrw_ft = 0.065
    m = error_model_from_dict({"accel": {"vrw_ft_per_s_per_sqrt_h": vrw_ft}})
    n = 30_000
    out = synthesize_imu(m, *_zero(n, 6), seed=4)
    q = vrw_ft * FT / 60  # m/s/√s
    se = np.sqrt(1 / (2 * 3 * n))
    assert abs(out.dv.std() / (q * np.sqrt(0.01)) - 1) < Z * se
    assert abs(out.accel.std() / (q / np.sqrt(0.01 / 6)) - 1) < Z * se / np.sqrt(6)


def test_accel_bias_instability_and_random_walk_statistics() -> None:
    """Slow Gauss–Markov (τ on the frame grid): variance σ² at the boundaries → frame means of
    variance σ²(1+ρ)/2; random walk: Var of the frame-mean increment over k frames = q²·k·T."""
    sigma, tau = 1e-3, 2.0
    m = error_model_from_dict({"accel": {"bias_instability": {"sigma_mps2": sigma, "tau_cor_s": tau},
                                         "random_walk": {"rw_m_per_s2_per_sqrt_s": 1e-4}}})  # fmt: skip
    runs = 200
    bi, rw = [], []
    for s in range(runs):
        t = synthesize_imu(m, *_zero(1000, 1, hi=False), sub=1, seed=s).truth
        bi.append(t["accel_bias_instability_mps2"][::100])  # 1 s apart: ρ = e^{-0.5}
        rw.append(t["accel_random_walk_mps2"])
    x = np.concatenate(bi)
    rho = np.exp(-0.01 / tau)
    want = sigma**2 * (1 + rho) / 2
    r100 = np.exp(-1.0)  # ρ² of samples 1 s apart
    assert abs(np.mean(x**2) / want - 1) < Z * np.sqrt(2 * (1 + r100) / (1 - r100) / x.size)
    r = np.array(rw)  # (runs, 1000, 3): frame means (x_k + x_{k+1})/2 of a walk from 0
    inc = r[:, 900] - r[:, 100]  # ((x_900 − x_100) + (x_901 − x_101))/2: Var = q²·T·(800 − ½)
    q2 = 1e-8 * 0.01 * 799.5
    assert abs(np.mean(inc**2) / q2 - 1) < Z * np.sqrt(2 / inc.size)


def test_accel_saturation_and_quantisation() -> None:
    p = PROFILES["hg1700-ag58"]
    m = error_model_from_dict({"accel": {"saturation": {"max_mps2": 50.0},
                                         "quantization": {"accel_lsb_mps2": p.accel_lsb_mps2,
                                                          "dv_lsb_m_per_s": p.dv_lsb_mps}}})  # fmt: skip
    n = 1000
    _, _, rate, acc = _zero(n, 6)
    acc[:, 0] = np.linspace(-100, 100, len(acc))
    acc[:, 2] = 9.81
    dv = acc.reshape(n, 6, 3).sum(axis=1) / 600
    out = synthesize_imu(m, np.zeros((n, 3)), dv, rate, acc, seed=1)
    assert np.abs(out.accel).max() <= 50.0
    for y, lsb in ((out.accel, p.accel_lsb_mps2), (out.dv, p.dv_lsb_mps)):
        assert np.abs(y / lsb - np.rint(y / lsb)).max() < 1e-6  # multiples of the LSB (counts ≤ 2.2e8)
    assert np.abs(out.dv).max() <= 50.0 * 0.01
    counts, _ = quantize_with_carry(acc[:, 2], p.accel_lsb_mps2)
    assert np.array_equal(np.rint(out.accel[:, 2] / p.accel_lsb_mps2), counts)


def test_provenance_settings_name_the_bad_key_without_pydantic_jargon() -> None:
    msg = r"^p\.toml: provenance\.settings: t_c: expected a string, boolean or number, got a table$"
    with pytest.raises(HilnavError, match=msg):
        error_model_from_dict({"provenance": {"settings": {"t_c": {"s": 50}}}}, "p.toml")
    m = error_model_from_dict({"provenance": {"settings": {"t_c_s": 50, "window": "hann", "ok": True}}})
    assert m.provenance is not None and m.provenance.settings["t_c_s"] == 50
