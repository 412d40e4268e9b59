"""Wind: mean wind, Gauss–Markov and Dryden turbulence, exact discretisation (sim.wind)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nav.constants import FT, KNOT
from nav.exceptions import HilnavError
from sim.errors.streams import stream_seed
from sim.wind import WindModel, WindNoise, dryden_scales, generate_wind, wind_from_dict

V = 50.0  # m/s


def acf(x: np.ndarray, lag: int) -> float:
    x = x - x.mean()
    return float(np.dot(x[: len(x) - lag], x[lag:]) / np.dot(x, x))


def ar1_acf_se(phi: float, lag: int, n: int) -> float:
    """Standard error of the sample autocorrelation at ``lag`` of n samples of an AR(1) with
    coefficient phi (Bartlett's formula): sqrt([(1+φ²)(1−φ^{2k})/(1−φ²) − 2kφ^{2k}]/n)."""
    p2k = phi ** (2 * lag)
    return math.sqrt(((1 + phi**2) * (1 - p2k) / (1 - phi**2) - 2 * lag * p2k) / n)


def dryden_lateral_r(t: float, tau: float) -> float:
    """Normalised autocorrelation of the 8785C v/w Dryden form: e^{−t/τ}(1 − t/(2τ))."""
    return math.exp(-t / tau) * (1.0 - t / (2.0 * tau))


def test_dryden_scales_low_altitude_reference() -> None:
    # peers.md §5 example: 300 ft, light: σ_u = σ_v = 1.09 m/s, σ_w = 0.77 m/s, L_u = 256 m, L_w = 91 m
    su, sw, lu, lw = dryden_scales(WindModel(turbulence="dryden").params(), 300 * FT)
    assert su == pytest.approx(1.088, abs=2e-3)
    assert sw == pytest.approx(0.1 * 15 * KNOT, rel=1e-12)
    assert lu == pytest.approx(256.1, abs=0.2)
    assert lw == pytest.approx(300 * FT, rel=1e-12)
    # isotropic above 2000 ft, blended in between
    su, sw, lu, lw = dryden_scales(WindModel(turbulence="dryden").params(), 3000 * FT)
    assert su == sw == pytest.approx(5 * FT) and lu == lw == pytest.approx(1750 * FT)
    s_mid = dryden_scales(WindModel(turbulence="dryden").params(), 1500 * FT)
    assert lw < s_mid[3] < 1750 * FT or s_mid[3] == pytest.approx(0.5 * (1000 + 1750) * FT)


@pytest.mark.parametrize("rate_hz", [100, 400])
def test_gauss_markov_variance_and_correlation(rate_hz: int) -> None:
    sig, tau = (1.0, 0.5, 2.0), (2.0, 1.0, 0.5)
    m = WindModel(turbulence="gauss_markov", gm_sigma_mps=sig, gm_tau_s=tau)
    dt = 1.0 / rate_hz
    n = 4000 * rate_hz  # 4000 s: ≥ 2000 correlation times per axis
    w = generate_wind(m, n, dt, V, 100.0, seed=7)
    for ax in range(3):
        assert w[:, ax].std() == pytest.approx(sig[ax], rel=0.04)
        phi = math.exp(-dt / tau[ax])
        for lag_s in (0.5 * tau[ax], tau[ax], 2 * tau[ax]):
            k = round(lag_s * rate_hz)
            # within 4 standard errors of the estimator (σ ≈ 0.01–0.022 here: the former fixed
            # ±0.03 was 1.4σ at 2τ of the τ = 2 s axis, so it failed for ~1 seed in 6)
            se = ar1_acf_se(phi, k, n)
            assert acf(w[:, ax], k) == pytest.approx(math.exp(-lag_s / tau[ax]), abs=4 * se)
    # exact AR(1): the lag-1 correlation is e^{−T/τ} at any rate
    assert acf(w[:, 2], 1) == pytest.approx(math.exp(-dt / tau[2]), abs=2e-3)


@pytest.mark.parametrize("rate_hz", [100, 400])
def test_dryden_variance_and_correlation_rate_independent(rate_hz: int) -> None:
    h = 20 * FT  # short scale lengths (L_u = 43 m, L_w = 6 m) → many correlation times
    m = WindModel(turbulence="dryden", dryden_intensity="moderate")
    su, sw, lu, lw = dryden_scales(m.params(), h)
    tau_u, tau_w = lu / V, lw / V
    n = 6000 * rate_hz  # ≥ 6900 correlation times of u
    w = generate_wind(m, n, 1.0 / rate_hz, V, h, seed=3)
    # no mean wind: u along North, v East (to the right), w up
    u, v, ww = w[:, 1], w[:, 0], w[:, 2]
    assert u.std() == pytest.approx(su, rel=0.05)
    assert v.std() == pytest.approx(su, rel=0.05)
    assert ww.std() == pytest.approx(sw, rel=0.05)
    for k in (0.5, 1.0, 2.0):
        assert acf(u, round(k * tau_u * rate_hz)) == pytest.approx(math.exp(-k), abs=0.04)
        assert acf(v, round(k * tau_u * rate_hz)) == pytest.approx(
            dryden_lateral_r(k * tau_u, tau_u), abs=0.04
        )
        assert acf(ww, round(k * tau_w * rate_hz)) == pytest.approx(
            dryden_lateral_r(k * tau_w, tau_w), abs=0.04
        )


def test_dryden_stationary_from_first_sample() -> None:
    h = 300 * FT
    m = WindModel(turbulence="dryden")
    su, sw, _, _ = dryden_scales(m.params(), h)
    first = np.array([generate_wind(m, 1, 0.01, V, h, seed=s)[0] for s in range(3000)])
    assert first[:, 1].std() == pytest.approx(su, rel=0.05)
    assert first[:, 2].std() == pytest.approx(sw, rel=0.05)


def test_determinism_and_named_streams() -> None:
    m = WindModel(turbulence="dryden", mean_speed_mps=5.0, mean_from_deg=270.0)
    a = generate_wind(m, 5000, 0.01, V, 200.0, seed=11)
    b = generate_wind(m, 5000, 0.01, V, 200.0, seed=11)
    c = generate_wind(m, 5000, 0.01, V, 200.0, seed=12)
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 0.1
    # each axis is its own named stream of the master seed
    # (numpy's Generator on SFC64 is the oracle of the compiled draws; blocks continue a sequence)
    noise = WindNoise(11)
    eta = np.concatenate([noise.draw(60), noise.draw(40)])
    for col, name, shape in ((slice(0, 1), "wind/u", (100, 1)), (slice(1, 3), "wind/v", (100, 2)),
                             (slice(3, 5), "wind/w", (100, 2))):  # fmt: skip
        ref = np.random.Generator(np.random.SFC64(stream_seed(11, name))).standard_normal(shape)
        np.testing.assert_array_equal(eta[:, col], ref)
    with pytest.raises(HilnavError, match="seed"):
        stream_seed(-1, "wind/u")


def test_zero_and_mean_wind_are_exact() -> None:
    np.testing.assert_array_equal(generate_wind(WindModel(), 1000, 0.01, V, 100.0, seed=1), 0.0)
    # a Gauss–Markov process with σ = 0 is exactly zero too
    m0 = WindModel(turbulence="gauss_markov", gm_sigma_mps=(0.0, 0.0, 0.0))
    np.testing.assert_array_equal(generate_wind(m0, 1000, 0.01, V, 100.0, seed=1), 0.0)
    # 10 m/s from the west blows toward the east
    w = generate_wind(WindModel(mean_speed_mps=10.0, mean_from_deg=270.0), 10, 0.01, V, 100.0, seed=1)
    np.testing.assert_allclose(w, np.tile([10.0, 0.0, 0.0], (10, 1)), atol=1e-12)
    # log-law shear: the reference speed at 20 ft, more above, nothing at the roughness height
    ms = WindModel(mean_speed_mps=10.0, mean_from_deg=0.0, shear=True)
    agl = np.array([20 * FT, 200 * FT, 0.0])
    w = generate_wind(ms, 3, 0.01, V, agl, seed=1)
    assert w[0, 1] == pytest.approx(-10.0) and w[1, 1] < -10.0 and w[2, 1] == pytest.approx(0.0)


def test_bad_config_names_the_key() -> None:
    with pytest.raises(HilnavError, match=r"wind\.turbulence"):
        wind_from_dict({"turbulence": "vonkarman"}, "scene.toml")
    with pytest.raises(HilnavError, match=r"wind\.mean_speed_mps"):
        wind_from_dict({"mean_speed_mps": -3.0}, "scene.toml")
    with pytest.raises(HilnavError, match=r"wind\.gm_tau_s\.1"):
        wind_from_dict({"turbulence": "gauss_markov", "gm_tau_s": [1.0, 0.0, 1.0]}, "scene.toml")
    with pytest.raises(HilnavError, match="dt_s"):
        generate_wind(WindModel(), 10, 0.0, V, 100.0, seed=1)


def test_dryden_scales_are_held_at_10_ft_on_the_ground() -> None:
    """MIL-F-8785C's low-altitude forms hold for h ≥ 10 ft: a parked aircraft (CG ~1 m up, or
    a wheel below the runway plane) sees the 10 ft scales and intensities, not L_w → 0."""
    wp = WindModel(mean_speed_mps=5.0, turbulence="dryden", dryden_intensity="light").params()
    at10 = np.array(dryden_scales(wp, 10 * FT))
    for h in (-0.5, 0.0, 1.1, 3.0):
        np.testing.assert_array_equal(np.array(dryden_scales(wp, h)), at10)
    su, sw, lu, lw = at10
    assert abs(lw - 10 * FT) < 1e-12 and abs(sw - 0.1 * 15 * KNOT) < 1e-12  # L_w = h, σ_w = 0.1·W20
    assert su > sw and lu > lw
    assert dryden_scales(wp, 20 * FT)[3] > lw  # above 10 ft they vary again
