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
from nav.constants import NS_PER_S as NS_
from nav.exceptions import HilnavError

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


def test_retime_stretches_every_time_exactly_in_integer_ns(tmp_path):
    """A logger at rate r stores host times r × compressed; retime maps t → t0 + round((t − t0)·r)
    exactly (integers, no float rounding, even on a 2026 epoch and hours of span), CAN frames and
    events too; the wire bytes, sources and metadata are kept."""
    from daq.recording_writer import RecordingWriter

    t0 = 1_779_264_000_123_456_789  # 2026, ns since 1970: float64 would lose the last digits
    rng = np.random.default_rng(5)
    t_imu = t0 + np.sort(rng.integers(0, 4 * 3600 * NS_, 500)).astype(np.int64)
    t_imu[0] = t0 + 1  # the first piece is not t0 (the CAN one is)
    t_can = t0 + np.sort(rng.integers(0, 4 * 3600 * NS_, 40)).astype(np.int64)
    t_can[0] = t0
    frames = rng.integers(0, 256, 500 * 24, dtype=np.uint8).tobytes()
    src = tmp_path / "fast.mcap"
    with RecordingWriter(src, fsync=False) as w:
        w.set_metadata("recording", {"note": "at rate 2.5"})
        w.add_source("imu", "imu-serial", settings={"profile": "hg1700-ag58"})
        w.add_source("can", "can", settings={"dbc": "hg1700"})
        w.write_frames("imu", frames, np.arange(500, dtype=np.int64) * 24, t_imu)
        w.write_can("can", t_can, np.full(40, 0x100), np.full(40, 8), np.zeros((40, 8), np.uint8))
        w.write_event("imu", int(t_imu[7]) + 3, "source-lost", "unplugged")

    def expect(t: np.ndarray, p: int, q: int) -> list[int]:  # Python's exact integers
        out = []
        for x in t.tolist():
            d = (x - t0) * p
            out.append(t0 + (1 if d >= 0 else -1) * ((2 * abs(d) + q) // (2 * q)))
        return out

    for rate, (p, q) in ((2.5, (5, 2)), (4.0, (4, 1)), (1 / 3, (1, 3))):
        out = retime(src, tmp_path / f"slow-{rate:.3f}.mcap", rate)
        r = RecordingReader(out)
        d, off, t = r.read_bytes("imu")
        assert d == frames and off.tolist() == (np.arange(500) * 24).tolist()
        assert t.dtype == np.int64 and t.tolist() == expect(t_imu, p, q)
        assert r.read_can("can")["t_ns"].tolist() == expect(t_can, p, q)
        (ev,) = [e for e in r.events() if e.kind == "source-lost"]
        assert ev.t_ns == expect(np.array([int(t_imu[7]) + 3]), p, q)[0] and ev.text == "unplugged"
        assert r.sources["imu"].settings["profile"] == "hg1700-ag58"
        assert r.metadata["recording"]["note"] == "at rate 2.5"
        assert r.metadata["recording"]["retimed_rate"] == f"{rate:g}"
    # 2.5 × (t_imu − t0): exactly the half-ns ties are rounded away from zero
    r = RecordingReader(tmp_path / "slow-2.500.mcap")
    assert r.read_bytes("imu")[2][0] == t0 + 3  # 1 ns × 2.5 = 2.5 → 3
    with pytest.raises(HilnavError, match="positive"):
        retime(src, tmp_path / "x.mcap", 0.0)
