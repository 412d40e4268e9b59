"""The GNSS delay estimate and its standard error (identify.delay, method §2.8): the passes'
residuals are combined with the loops' delay gain κ, and over independent noise realisations the
delay error falls within its reported standard error about 68 % of the time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from identify.delay import DelayNoise, combine_passes
from identify.drive_plan import error_model_toml, scene_toml
from identify.pipeline import Settings, identify
from identify.streams import load_inputs
from nav.constants import DEG
from nav.exceptions import HilnavError
from sim.render import render_scene
from sim.scene import load_scene

N_REAL = 16
TAU = 0.1  # s, the rendered receiver's delay


def _dn(resid: float, se: float = 1e-3) -> DelayNoise:
    return DelayNoise(resid, se, 0.05, 1000, 1.0)


def test_combine_passes_recovers_the_fixed_point_of_a_linear_response():
    kappa, star = 0.9, 0.1
    taus = [0.0]
    for _ in range(3):  # what the pipeline does: τ ← τ + r(τ), r(τ) = κ(τ* − τ)
        taus.append(taus[-1] + kappa * (star - taus[-1]))
    passes = [(t, _dn(kappa * (star - t), 2e-3)) for t in taus]
    tau, se, k = combine_passes(passes)
    assert k == pytest.approx(kappa, rel=1e-9) and tau == pytest.approx(star, abs=1e-12)
    assert se == pytest.approx(2e-3 / kappa)
    # the last compensation alone is off by r/(κ) — what was reported before
    assert abs(taus[-1] - star) > 1e-4
    # a heading-only pass (same τ twice) does not count as a secant; one τ: κ = 1
    tau2, _, k2 = combine_passes([*passes, (passes[-1][0], passes[-1][1])])
    assert k2 == pytest.approx(kappa) and tau2 == pytest.approx(star, abs=1e-12)
    assert combine_passes([(0.0, _dn(0.0004))]) == (0.0004, 1e-3, 1.0)
    # a secant outside the plausible range is not trusted
    assert combine_passes([(0.0, _dn(0.002)), (0.002, _dn(0.0019))])[2] == 1.0
    with pytest.raises(HilnavError):
        combine_passes([])


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """A 5-min drive on the closed loop's route (20-s static, 90° turns every 25 s at 10 m/s),
    HG1700-class constant biases, GNSS delay 0.1 s, no noise (added per realisation)."""
    tmp = tmp_path_factory.mktemp("delay")
    # the defaults: 1 °/h σ gyro biases drawn per axis, accelerometer bias (3, −2, 0) mm/s²
    (tmp / "em.toml").write_text(error_model_toml(gnss_delay_s=TAU))
    (tmp / "s.toml").write_text(
        scene_toml(300.0, seed=4, error_model=str(tmp / "em.toml"), static_s=20.0, turn_every_s=25.0,
                   speed_mps=10.0)
    )  # fmt: skip
    render_scene(load_scene(tmp / "s.toml"), tmp / "r.mcap")
    return load_inputs(tmp / "r.mcap")


def test_noise_free_delay_is_the_fixed_point_not_the_last_compensation(drive):
    idn = identify(drive, Settings(t_c_s=10.0, window_s=60.0))
    assert idn.passes >= 2
    # the last pass's compensation alone was ≈ 0.5 ms short on this route (its residual dropped)
    assert abs(idn.delay_s - TAU) < 0.3e-3, idn.delay_s - TAU
    assert abs(idn.pass_history[-1]["delay_s"] + idn.pass_history[-1]["residual_delay_s"] - TAU) < 0.3e-3


@pytest.mark.slow
def test_delay_error_within_its_standard_error_about_68_percent_of_the_time(drive):
    """Sixteen realisations of HG1700 IMU noise (ARW 0.125 °/√h, VRW 0.065 ft/s/√h) and receiver
    velocity noise (0.05 m/s per axis and epoch) on one drive: the delay is unbiased within its
    Monte Carlo spread, the errors in units of their standard errors have an rms near 1 and about
    68 % of them are inside ±1."""
    base_dth, base_dv, base_v = drive.dtheta.copy(), drive.dv.copy(), drive.gnss_vel.copy()
    arw = 0.125 * DEG / 60.0  # rad/√s
    vrw = 0.065 * 0.3048 / 60.0  # m/s/√s
    dt = drive.dt_s
    err, se = [], []
    try:
        for k in range(N_REAL):
            rng = np.random.default_rng(2000 + k)
            drive.dtheta = base_dth + rng.standard_normal(base_dth.shape) * arw * math.sqrt(dt)
            drive.dv = base_dv + rng.standard_normal(base_dv.shape) * vrw * math.sqrt(dt)
            drive.gnss_vel = base_v + rng.standard_normal(base_v.shape) * 0.05
            idn = identify(drive, Settings(t_c_s=10.0, window_s=60.0))
            err.append(idn.delay_s - TAU)
            se.append(idn.delay.delay_se_s)
    finally:
        drive.dtheta, drive.dv, drive.gnss_vel = base_dth, base_dv, base_v
    err, se = np.array(err), np.array(se)
    z = err / se
    spread = err.std(ddof=1)
    assert abs(err.mean()) < 3.0 * spread / math.sqrt(N_REAL), (err.mean(), spread)
    rms = float(np.sqrt(np.mean(z**2)))
    # χ² with 16 degrees of freedom: rms(z) inside [0.66, 1.34] with 95 % probability
    assert 0.66 < rms < 1.34, (rms, z)
    inside = int(np.sum(np.abs(z) < 1.0))
    assert 7 <= inside <= 15, (inside, z)  # binomial(16, 0.68): 10.9 ± 1.9
    assert 0.5e-3 < se.mean() < 20e-3  # realistic: ms, not the noise-free 0.02 ms
