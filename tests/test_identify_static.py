"""The static segment and the Allan white-noise coefficients at two noise levels: the HG1700's and
30x it (a tactical MEMS IMU). A fixed still-detection bound set for the HG1700 splits a noisy
IMU's static start into pieces shorter than a minute, so ARW/VRW came out null; the bounds now
widen with the sensors' own 1-s noise on the slow seconds. Real parts: a rendered car drive with a
5-min static start, decoded from its MCAP file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from identify.drive_plan import error_model_toml, scene_toml
from identify.noise import allan, static_segment
from identify.streams import load_inputs
from sim.render import render_scene
from sim.scene import load_scene

ARW, VRW = 0.125, 0.065  #: HG1700: °/√h, ft/s/√h
STATIC_S = 300.0


@pytest.fixture(scope="module", params=[1.0, 30.0], ids=["hg1700", "30x"])
def drive(request, tmp_path_factory):
    k = request.param
    tmp: Path = tmp_path_factory.mktemp(f"static{k:g}")
    (tmp / "em.toml").write_text(error_model_toml(arw_deg_per_sqrt_h=ARW * k, vrw_ft_per_s_per_sqrt_h=VRW * k,
                                                  gnss_vel_sigma_mps=0.05, gnss_delay_s=0.1))  # fmt: skip
    scene = scene_toml(900.0, error_model=str(tmp / "em.toml"), static_s=STATIC_S, seed=4)
    (tmp / "s.toml").write_text(scene)
    p = tmp / "d.mcap"
    render_scene(load_scene(tmp / "s.toml"), p)
    return k, load_inputs(p)


def test_static_start_found_and_white_noise_read_at_both_levels(drive):
    k, inp = drive
    seg = static_segment(inp)
    assert seg is not None, f"no static segment at {k:g}x the HG1700's noise"
    a, b = seg
    t0 = inp.imu_t_ns[0]
    start_s, end_s = (inp.imu_t_ns[a] - t0) / 1e9, (inp.imu_t_ns[b - 1] - t0) / 1e9
    # the static start, less the 3-s margins and the settling of the GNSS speed, and nothing after
    assert start_s < 10.0 and STATIC_S - 15.0 < end_s <= STATIC_S, (start_s, end_s)
    al = allan(inp, seg)
    # a 5-min record: the 1-s Allan point has ~±4 % (1 sigma) on each axis
    assert np.allclose(al.arw_deg_per_sqrt_h, ARW * k, rtol=0.15), al.arw_deg_per_sqrt_h
    assert np.allclose(al.vrw_ft_per_s_per_sqrt_h, VRW * k, rtol=0.15), al.vrw_ft_per_s_per_sqrt_h
    lo, hi = al.arw_ci[:, 0] / np.radians(1.0) * 60.0, al.arw_ci[:, 1] / np.radians(1.0) * 60.0
    assert np.all(lo < ARW * k * 1.1) and np.all(hi > ARW * k * 0.9), (lo, hi)


def test_motion_is_never_called_static(drive):
    """The wider bounds of a noisy IMU still stop at the first turn of the wheels: no IMU sample
    of the segment lies where the car moves (GNSS speed above 0.3 m/s)."""
    _k, inp = drive
    a, b = static_segment(inp)
    sp = np.hypot(inp.gnss_vel[:, 0], inp.gnss_vel[:, 1])
    moving = inp.gnss_t_ns[sp > 0.3]
    assert not np.any((moving >= inp.imu_t_ns[a]) & (moving <= inp.imu_t_ns[b - 1]))
