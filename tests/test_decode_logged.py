"""A rendered car drive logged for real (ptys, slcan, ``hilnav daq record``) decodes like the render."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from daq.decode import decode_gnss, decode_imu
from daq.recording import RecordingReader
from hilnav.testing import logged_car_recording

pytestmark = pytest.mark.slow  # plays 6 s of drive in real time through three peer processes


@pytest.fixture(scope="module")
def logged(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    p = logged_car_recording(tmp_path_factory.mktemp("logged") / "drive.mcap", "car-loop", duration_s=6.0)
    return p, json.loads(p.with_name(p.stem + ".json").read_text())


def test_logged_serial_imu_is_the_rendered_one_but_the_dropped_frame(logged: tuple[Path, dict]) -> None:
    p, info = logged
    log, ren = RecordingReader(p), RecordingReader(info["rendered"])
    assert log.metadata["recording"]["producer"] != ren.metadata["recording"]["producer"]
    a, b = decode_imu(log, info["imu"]), decode_imu(ren, info["imu"])
    f = info["dropped_inertial_frame"]
    assert len(b) == 600 and len(a) == 599 and f == 300
    # the same frames, in the same order, except the dropped one — which is detected as a gap
    assert np.array_equal(a.dtheta_rad, np.delete(b.dtheta_rad, f, axis=0))
    assert np.array_equal(a.dv_mps, np.delete(b.dv_mps, f, axis=0))
    assert np.flatnonzero(a.gap_before).tolist() == [f] and a.skipped["inertial_lost"] == 1
    assert np.array_equal(a.index, np.delete(b.index, f))
    # the logger stamped reads (split frames, batches); after the fit each frame has its schedule time
    data, off, _ = log.read_bytes(info["imu"])
    assert len(off) > 100 and len(data) == 600 * 144 - 44
    assert a.clock is not None and abs(a.clock.drift_ppm) < 200
    d = (a.t_ns - a.t_ns[0]) - np.delete(b.t_ns - b.t_ns[0], f)
    assert np.abs(d).max() < 500_000, "fitted times off the schedule by more than the pty jitter"
    assert np.all(a.receive_t_ns >= a.t_ns - 1)  # no frame fitted after it was received
    lat = a.receive_t_ns - a.t_ns
    assert np.median(lat) < 20_000_000


def test_logged_can_imu_and_gnss_epochs_equal_the_rendered(logged: tuple[Path, dict]) -> None:
    p, info = logged
    log, ren = RecordingReader(p), RecordingReader(info["rendered"])
    assert log.sources[info["can"]].kind == "can" and log.sources[info["can"]].settings.get("dbc") == "hg1700"
    ca, cb = decode_imu(log, info["can"]), decode_imu(ren, info["can"])
    assert len(ca) == len(cb) == 600 and not ca.gap_before.any()
    assert np.array_equal(ca.dtheta_rad, cb.dtheta_rad) and np.array_equal(ca.dv_mps, cb.dv_mps)
    d = (ca.t_ns - ca.t_ns[0]) - (cb.t_ns - cb.t_ns[0])
    assert np.abs(d).max() < 500_000
    ga, gb = decode_gnss(log, info["gnss"]), decode_gnss(ren, info["gnss"])
    assert len(ga) == len(gb) == 60
    for k in ("t_gps_ns", "lat_rad", "lon_rad", "h_ell_m", "valid", "n_sat"):
        assert np.array_equal(getattr(ga, k), getattr(gb, k)), k
    assert np.array_equal(ga.vel_enu_mps[:, :2], gb.vel_enu_mps[:, :2])
    dg = (ga.t_ns - ga.t_ns[0]) - (gb.t_ns - gb.t_ns[0])
    assert np.abs(dg).max() < 2_000_000
    assert ga.clock is not None and ga.clock.n == 60
    # one host clock: the IMU and GNSS times of the logged drive keep the render's relative timing
    a = decode_imu(log, info["imu"])
    b = decode_imu(ren, info["imu"])
    rel_log = int(ga.t_ns[0]) - int(a.t_ns[0])
    rel_ren = int(gb.t_ns[0]) - int(b.t_ns[0])
    assert abs(rel_log - rel_ren) < 20_000_000  # the peers start within a few ms of each other
