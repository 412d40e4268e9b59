"""End to end, through the real ports: a rendered car drive with HG1700-class errors, served by
the replay engine faster than real time (IMU serial and GNSS on pseudo-terminals, the IMU's CAN
frames on the virtual CAN adapter), recorded by a real `hilnav daq record` process, identified by
`hilnav identify run`: the recorded wire bytes are the served ones, nothing is lost, and the
identified parameters fall within their reported uncertainty of the realised truth."""

from __future__ import annotations

import numpy as np
import pytest

from daq.log_info import recording_info
from daq.recording_reader import RecordingReader
from hilnav.closed_loop import compare, identify_json, render_drive, retime, serve_and_record, true_errors

RATE = 2.5  # × real time: 120 s of drive in 48 s (rate 4 lost a 0.1-s logger stall on the loaded 2-core VM)


@pytest.mark.slow
def test_closed_loop_render_serve_record_identify(tmp_path):
    rendered, _ = render_drive(tmp_path, duration_s=120.0, seed=3)
    served = serve_and_record(rendered, tmp_path / "logged.mcap", rate=RATE, progress=lambda s: None)
    st = served.status
    assert st["state"] == "finished"
    assert served.wall_s < 120.0 / RATE + 5.0  # faster than real time, on its time line

    # byte for byte, frame for frame; nothing lost on the way
    cmp = compare(rendered, served.logged)
    assert cmp.equal == {"imu": True, "imu_can": True, "gnss": True}, cmp
    r = RecordingReader(rendered)
    pieces = {"imu": len(r.read_bytes("imu")[1]), "gnss": len(r.read_bytes("gnss")[1]),
              "can": len(r.read_can("imu_can")["arb_id"])}  # fmt: skip
    for out, n in pieces.items():
        o = st["outputs"][out]
        assert o["frames"] == n and o["unsent"] == 0 and o["unsent_bytes"] == 0, (out, o)
    info = recording_info(served.logged)["sources"]
    dec = info["imu"]["decoded"]
    assert dec["checksum_errors"] == 0 and dec["counter_gaps"] == 0 and dec["resyncs"] == 0
    assert info["imu_can"]["decoded"]["counter_gaps"] == 0
    assert not [e for e in RecordingReader(served.logged).events() if e.kind != "source-opened"]

    # identified from the logged recording (its host clock stretched back to real time)
    retimed = retime(served.logged, tmp_path / "logged-retimed.mcap", RATE)
    got = identify_json(retimed, tmp_path / "errors.toml", t_c_s=10.0, window_s=60.0)
    ref = identify_json(rendered, tmp_path / "errors-rendered.toml", t_c_s=10.0, window_s=60.0)
    truth = true_errors(rendered)
    for i in range(2):  # X, Y gyro; the vertical one is unobservable on a 2-min drive (None)
        g, se = got["gyro_bias_deg_per_h"][i], got["gyro_bias_se_deg_per_h"][i]
        tg = truth["gyro_bias_deg_per_h"][i]
        assert abs(g - tg) < 3.0 * se, (i, g, tg, se)
        a, sa = got["accel_bias_mps2"][i], got["accel_bias_se_mps2"][i]
        assert abs(a - truth["accel_bias_mps2"][i]) < 3.0 * sa, (i, a, truth["accel_bias_mps2"][i], sa)
        # the wire bytes are the render's; only the receive times differ
        assert abs(g - ref["gyro_bias_deg_per_h"][i]) < 0.1 * se
        assert abs(a - ref["accel_bias_mps2"][i]) < 0.1 * sa
    assert got["gyro_bias_deg_per_h"][2] is None
    assert abs(got["azimuth_error0_deg"]) < 3.0 * got["azimuth_error0_se_deg"]
    # without GNSS velocity noise the delay's standard error (~0.1 ms) understates its ~1-ms
    # resolution on 10 Hz epochs; the logged-drive test of the identifier uses the same 5 ms
    assert abs(got["gnss_delay_s"] - 0.1) < 0.005
    # HG1700-class uncertainty on a 2-min drive: realistic, not vanishing
    assert 0.1 < got["gyro_bias_se_deg_per_h"][0] < 10.0
    assert np.isfinite(got["accel_bias_se_mps2"]).all()
