"""The gyro white noise from the loop residual (no static segment): the estimate N̂ of the ARW's
PSD is unbiased over noise realisations, its confidence interval (from the residual's equivalent
degrees of freedom) covers the truth as often as it says, and the gyro-bias standard errors built
on it are honest (errors within 3 SE, about 68 % within 1 SE).

One 30-min drive is rendered with GNSS velocity noise and its ideal increments as truth; the gyro
noise of each realisation is drawn like the render draws it (the named ``gyro/<axis>/white``
streams at the 600 Hz sample rate, summed per 10 ms increment), at two ARW levels, and added to the
ideal increments with known constant biases. (A 30-min drive gives N̂ only ≈ 13 degrees of
freedom: single drives read the ARW 20–30 % low or high; that spread, not a bias, is what the
interval reports.)"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from daq.recording_reader import RecordingReader
from identify.drive_plan import error_model_toml, scene_toml
from identify.noise import loop_arw_interval
from identify.pipeline import identify
from identify.regression import LoopFilters, build_design, solve_design
from identify.streams import load_inputs
from nav.constants import DEG, DEG_PER_SQRT_H
from sim.errors.streams import Stream
from sim.render import render_scene
from sim.scene import load_scene

DPH = DEG / 3600.0
SUB = 6  #: 600 Hz samples per 100 Hz increment, as the render synthesises white noise
K = 12  #: realisations per ARW level


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    tmp: Path = tmp_path_factory.mktemp("noise")
    (tmp / "em.toml").write_text(
        error_model_toml(
            gyro_bias_sigma_deg_per_h=0.0, accel_bias_mps2=(0.0, 0.0, 0.0), gnss_vel_sigma_mps=0.05
        )
    )
    (tmp / "s.toml").write_text(
        scene_toml(1800.0, error_model=str(tmp / "em.toml"), ideal_imu_truth=True, static_s=0.0, seed=5)
    )
    p = tmp / "g.mcap"
    render_scene(load_scene(tmp / "s.toml"), p)
    return load_inputs(p), RecordingReader(p).read_truth("ideal_imu")


def _white(seed: int, n: int, arw_rad_per_sqrt_s: float, dt_s: float) -> np.ndarray:
    w = np.stack([Stream(seed, f"gyro/{a}/white").normals(SUB * n).reshape(n, SUB).sum(1) for a in "xyz"], 1)
    return w * arw_rad_per_sqrt_s * math.sqrt(dt_s / SUB)


@pytest.mark.slow
def test_loop_residual_arw_unbiased_its_interval_and_the_bias_standard_errors_honest(drive):
    inp, ide = drive
    n = len(ide["dtheta_rad"])
    assert n == len(inp.dtheta)
    b = np.array([1.0, -0.7, 0.8]) * DPH
    df = np.array([0.003, -0.002, 0.0])
    inp.dv = ide["dv_mps"] + df * inp.dt_s
    ratio, cover, z, dof = [], [], [], []
    for level in (0.05, 0.3):
        arw = level * DEG_PER_SQRT_H
        r = []
        for k in range(K):
            w = _white(100 * round(level * 100) + k, n, arw, inp.dt_s)
            inp.dtheta = ide["dtheta_rad"] + b * inp.dt_s + w
            idn = identify(inp)
            assert idn.allan is None  # no static segment: the standard errors rest on N̂ alone
            f = idn.fit
            r.append(f.noise_psd_residual / arw**2)
            lo, hi = loop_arw_interval(f.noise_psd_residual, f.noise_psd_dof)
            cover.append(lo <= arw <= hi)
            dof.append(f.noise_psd_dof)
            z += [(f.value(f"gyro_{a}") - b[i]) / f.std(f"gyro_{a}") for i, a in enumerate("xy")]
        r = np.array(r)
        # unbiased within its spread at each level (GNSS noise is a larger share at the low one)
        assert abs(r.mean() - 1.0) < 3.0 * r.std(ddof=1) / math.sqrt(K), (level, r.mean(), r.std(ddof=1))
        ratio += list(r)
    ratio_a, z_a = np.array(ratio), np.abs(np.array(z))
    assert abs(ratio_a.mean() - 1.0) < 3.0 * ratio_a.std(ddof=1) / math.sqrt(len(ratio_a))
    # the spread is the one the degrees of freedom predict: var(N̂/N) = 2/ν (χ²_ν/ν)
    nu = float(np.mean(dof))
    assert 8.0 < nu < 25.0, nu
    assert 0.6 < ratio_a.std(ddof=1) / math.sqrt(2.0 / nu) < 1.5, (ratio_a.std(ddof=1), nu)
    # the 68 % interval covers the true ARW in 68 % of the drives (24 drives: ±3 binomial σ)
    assert 0.68 - 0.29 < np.mean(cover) < 0.68 + 0.29, np.mean(cover)
    # honest standard errors: within 3 SE (at most one of 48 outside, expected 0.1–0.5 with N̂'s
    # own scatter), none outside 4; the fraction within 1 SE near 68 %
    assert np.sum(z_a > 3.0) <= 1 and z_a.max() < 4.0, z_a.max()
    assert 0.68 - 0.2 < np.mean(z_a < 1.0) < 0.68 + 0.2, np.mean(z_a < 1.0)


def test_noise_dof_follows_the_record_length_and_the_loop_bandwidth(drive):
    """ν ≈ (2 channels · n samples / Σρ²)·(1 − absorbed fraction): half the record, less than half
    the degrees of freedom (the dozen fitted parameters take a larger share of a shorter record)."""
    inp, _ide = drive
    idn = identify(inp)
    log, f = idn.log, idn.fit
    filt = LoopFilters.from_gains(log.gains, 1.0 / idn.settings.log_rate_hz)
    d = build_design(log, filt, rate_radps=inp.earth.rate_radps, skip_s=150.0)
    half = d.rows & (log.t_s < 150.0 + 0.5 * (log.t_s[-1] - 150.0))
    d_half = build_design(log, filt, rate_radps=inp.earth.rate_radps, skip_s=150.0)
    d_half.rows = half
    nu_full = solve_design(log.nu, d, filt).noise_psd_dof
    nu_half = solve_design(log.nu, d_half, filt).noise_psd_dof
    assert f.noise_psd_dof == pytest.approx(nu_full, rel=0.2)
    assert 1.5 < nu_half < 0.5 * nu_full, (nu_full, nu_half)
    # ν N̂ / χ² bounds: the interval of a 13-dof estimate spans about ±20 % around it
    lo, hi = loop_arw_interval(1.0, nu_full)
    assert lo < 1.0 < hi and 0.1 < 1.0 - lo < 0.3 and 0.1 < hi - 1.0 < 0.4
    assert all(math.isnan(x) for x in loop_arw_interval(0.0, nu_full))
