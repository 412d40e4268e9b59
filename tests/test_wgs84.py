"""WGS-84 is the default Earth (issue 13 item 1 and 5): a static WGS-84 scene's accelerometers read
Somigliana normal gravity at its latitude and height and its gyros Earth rate, to float precision;
a climb's gravity falls with height; every built-in scene names its Earth model.

The reference values are computed here from the published WGS-84 constants (NIMA TR8350.2, 3rd
ed., tables 3.1/3.4 and eq. 4-1 Somigliana, eq. 4-3 the second-order free-air reduction),
independently of ``nav.earth``."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from daq.recording_reader import RecordingReader
from nav.earth import SPHERE, WGS84, Earth
from nav.geoid import undulation_m
from sim.ideal_sensors import ideal_imu
from sim.render import render_scene
from sim.scene import Scene, builtin_scenes, load_scene
from sim.trajectory import Trajectory

A = 6_378_137.0  # semi-major axis, m
F = 1.0 / 298.257223563  # flattening
GM = 3.986004418e14  # m³/s²
OMEGA = 7.292115e-5  # rad/s
GAMMA_E, GAMMA_P = 9.7803253359, 9.8321849378  # normal gravity at the equator and the pole, m/s²


K_PUB, M_PUB = 0.00193185265241, 0.00344978650684  # TR8350.2 table 3.4 (published, rounded)


def somigliana(lat: float | np.ndarray, h: float | np.ndarray, *, derived: bool = False) -> np.ndarray:
    """TR8350.2 eq. 4-1 (closed Somigliana) and eq. 4-3 (height) with the published k and m, or
    (``derived``) with k and m derived from the defining constants and γ_e, γ_p."""
    b = A * (1.0 - F)
    e2 = F * (2.0 - F)
    k, m = (b * GAMMA_P / (A * GAMMA_E) - 1.0, OMEGA**2 * A**2 * b / GM) if derived else (K_PUB, M_PUB)
    s2 = np.sin(lat) ** 2
    g0 = GAMMA_E * (1.0 + k * s2) / np.sqrt(1.0 - e2 * s2)
    return g0 * (1.0 - 2.0 / A * (1.0 + F + m - 2.0 * F * s2) * h + 3.0 / A**2 * np.square(h))


def test_the_default_earth_is_wgs84() -> None:
    assert Earth().kind == "wgs84" and WGS84 == Earth() and SPHERE.kind == "sphere"
    data = load_scene("static").scene.model_dump(exclude_none=True)
    data.pop("environment", None)
    assert Scene.model_validate(data).environment.earth == "wgs84"  # no [environment]: WGS-84


@pytest.mark.parametrize("name", sorted(builtin_scenes()))
def test_every_builtin_scene_flies_wgs84_and_says_so(name: str) -> None:
    loaded = load_scene(name)
    assert loaded.scene.environment.earth == "wgs84"
    assert 'earth = "wgs84"' in loaded.text  # stated in the file, not only by the default


def test_static_wgs84_scene_reads_somigliana_gravity_and_earth_rate(tmp_path: Path) -> None:
    out = tmp_path / "static.mcap"
    render_scene("static", out, duration_s=3.0)
    rec = RecordingReader(out)
    assert rec.metadata["recording"]["earth"] == "wgs84"
    ini = load_scene("static").scene.initial
    # [initial] h_m is above MSL: the IMU sits h_m + N (EGM96) above the ellipsoid
    lat, lon = math.radians(ini.lat_deg), math.radians(ini.lon_deg)
    h = ini.h_m + float(undulation_m(lat, lon))
    np.testing.assert_allclose(rec.read_truth("trajectory")["h_m"], h, rtol=0, atol=1e-9)
    ideal = rec.read_truth("ideal_imu")
    g = float(somigliana(lat, h))
    # the published k, m are rounded: derived from γ_e, γ_p and the defining constants they agree to 5e-12
    assert g == pytest.approx(float(somigliana(lat, h, derived=True)), rel=5e-12, abs=0)
    assert g == pytest.approx(9.8144713, abs=1e-7)  # 55° N, 195 m: 4.5e-3 m/s² above the sphere's 9.81
    # heading 0, level: body X east, Y north, Z up; the increments over 10 ms, as rates
    acc = ideal["dv_mps"] / 0.01
    rate = ideal["dtheta_rad"] / 0.01
    np.testing.assert_allclose(acc, np.broadcast_to([0.0, 0.0, g], acc.shape), rtol=0, atol=4 * np.spacing(g))
    w = [0.0, OMEGA * math.cos(lat), OMEGA * math.sin(lat)]
    np.testing.assert_allclose(rate, np.broadcast_to(w, rate.shape), rtol=0, atol=4 * np.spacing(OMEGA))


def _vertical_climb(lat0: float, h0: float, vu: float, seconds: float, dt_ns: int = 2_500_000) -> Trajectory:
    n = round(seconds * 1e9 / dt_ns) + 1
    t = np.arange(n) * (dt_ns * 1e-9)
    pos = np.zeros((n, 3))
    pos[:, 2] = vu * t
    vel = np.zeros((n, 3))
    vel[:, 2] = vu
    return Trajectory(0, dt_ns, pos, vel, np.zeros((n, 3)), np.broadcast_to(np.eye(3), (n, 3, 3)).copy(),
                      np.zeros((n, 3)), (lat0, math.radians(37.6), h0))


def test_gravity_falls_with_height_in_a_climb() -> None:
    lat0, h0, vu = math.radians(55.75), 150.0, 5.0
    imu = ideal_imu(_vertical_climb(lat0, h0, vu, 60.0), earth=WGS84)  # 300 m at 5 m/s, level
    t = imu.t_ctrl_ns * 1e-9
    h = h0 + vu * t
    # a vertical velocity only: the up axis reads normal gravity at the height reached, the east
    # axis the Coriolis term 2 Ω cos φ v_up; nothing else
    np.testing.assert_allclose(imu.accel[:, 2], somigliana(lat0, h), rtol=0, atol=1e-12)
    np.testing.assert_allclose(imu.accel[:, 0], 2 * OMEGA * math.cos(lat0) * vu, rtol=0, atol=1e-14)
    drop = imu.accel[0, 2] - imu.accel[-1, 2]
    assert drop == pytest.approx(3.0861e-6 * (h[-1] - h[0]), rel=2e-3)  # free-air gradient ≈ 0.3086 mGal/m
    assert drop > 9e-4  # ≈ 1e-3 m/s² over 300 m: what the sphere (constant g) leaves out
    sphere = ideal_imu(_vertical_climb(lat0, h0, vu, 60.0), earth=SPHERE)
    np.testing.assert_allclose(sphere.accel[:, 2], SPHERE.g_mps2, rtol=0, atol=1e-12)
