"""End to end, through the real ports — one short `hilnav demo` run shared by the tests here: a
rendered car drive with HG1700-class errors (GNSS velocity noise and delay included), served by
the replay engine faster than real time (IMU serial and GNSS on pseudo-terminals, the IMU's CAN
frames on the virtual CAN adapter), recorded by a real `hilnav daq record` process, re-timed and
identified, then the aircraft render with the identified model and the free INS. Checked: the
recorded wire bytes are the served ones, nothing is lost, the identified parameters fall within
their reported uncertainty of the realised truth (also through `hilnav identify run`), and the
demo's progress lines, table and one HTML report."""

from __future__ import annotations

import contextlib
import io
import json
import re
from types import SimpleNamespace

import numpy as np
import pytest

from daq.log_info import recording_info
from daq.recording_reader import RecordingReader
from hilnav.cli import main
from hilnav.closed_loop import HG1700_CLASS, identify_json, retime, true_errors
from nav.constants import NS_PER_S as NS_
from nav.exceptions import HilnavError

RATE = 2.5  # × real time (rate 4 lost a 0.1-s logger stall on the loaded 2-core VM)
DRIVE_S = 180.0  # the demo's shortest drive: a 60-s static start, then 90° turns every 25 s


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """`hilnav demo` at reduced length (180-s drive, the first 60 s of the pattern), run once."""
    out = tmp_path_factory.mktemp("loop") / "demo"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["demo", "--out", str(out), "--drive-s", f"{DRIVE_S:g}", "--flight-s", "60",
                   "--rate", f"{RATE:g}"])  # fmt: skip
    report = json.loads((out / "report" / "report.json").read_text())
    return SimpleNamespace(rc=rc, out=out, text=buf.getvalue(), report=report)


@pytest.mark.slow
def test_demo_short_loop_writes_one_report(demo):
    assert demo.rc == 0
    text, out = demo.text, demo.out
    for k in range(1, 7):
        assert f"[{k}/6]" in text  # progress, step by step
    assert "arw_deg_per_sqrt_h = 0.125" in text and "gnss_vel_sigma_mps = 0.05" in text  # true parameters
    assert re.search(r"gyro bias x\s+identified\s+\S+ ± \S+\s+true", text)
    assert "imu → imu: served 2592000, logged 2592000 (byte for byte)" in text  # 180 s × 600 × 24 B
    page = out / "report" / "index.html"
    assert text.strip().splitlines()[-1].endswith(f"report: {page.resolve()}")
    html = page.read_text()
    assert "the recording equals the served stream byte for byte" in html
    assert "accel bias y" in html and "GNSS delay" in html and "GNSS velocity noise" in html
    assert (out / "report" / "navigation.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "report" / "identify" / "index.html").is_file()
    assert 'src="navigation.png"' in html and 'href="identify/index.html"' in html
    assert (out / "identified-errors.toml").read_text().startswith("schema")
    # the aircraft was rendered with the identified model (the file is attached to the render)
    r = RecordingReader(out / "cessna-pattern-identified.mcap")
    assert "identified-errors" in r.metadata["recording"]["imu_error_model"]
    cells = demo.report["navigate"]["cells"]
    assert cells and cells[0]["pos_m"] < 100.0  # a free INS after 1 min: metres, not kilometres


@pytest.mark.slow
def test_closed_loop_render_serve_record_identify(demo, tmp_path):
    rendered, logged = demo.out / "drive" / "drive.mcap", demo.out / "drive" / "logged.mcap"
    serve = demo.report["serve"]
    assert serve["wall_s"] < DRIVE_S / RATE + 5.0  # faster than real time, on its time line

    # byte for byte, frame for frame; nothing lost on the way
    rows = {x["source"]: x for x in serve["rows"]}
    assert serve["ok"] and {k: x["equal"] for k, x in rows.items()} == {"imu": True, "imu_can": True,
                                                                         "gnss": True}  # fmt: skip
    r = RecordingReader(rendered)
    pieces = {"imu": len(r.read_bytes("imu")[1]), "gnss": len(r.read_bytes("gnss")[1]),
              "imu_can": len(r.read_can("imu_can")["arb_id"])}  # fmt: skip
    for src, n in pieces.items():
        o = rows[src]
        assert o["frames"] == n and o["unsent"] == 0 and o["unsent_bytes"] == 0, (src, o)
        assert o["served"] == o["logged"] > 0
    info = recording_info(logged)["sources"]
    dec = info["imu"]["decoded"]
    assert dec["checksum_errors"] == 0 and dec["counter_gaps"] == 0 and dec["resyncs"] == 0
    assert info["imu_can"]["decoded"]["counter_gaps"] == 0
    assert not [e for e in RecordingReader(logged).events() if e.kind != "source-opened"]

    # identified from the logged recording (its host clock stretched back to real time) by
    # `hilnav identify run`, against the realised truth and against the render's own identification
    retimed = demo.out / "drive" / "logged-realtime.mcap"
    assert RecordingReader(retimed).metadata["recording"]["retimed_rate"] == f"{RATE:g}"
    got = identify_json(retimed, tmp_path / "errors.toml", t_c_s=10.0, window_s=60.0)
    ref = identify_json(rendered, tmp_path / "errors-rendered.toml", t_c_s=10.0, window_s=60.0)
    truth = true_errors(rendered)
    shown = {x["name"]: x for x in demo.report["identify"]["rows"]}
    for i, ax in enumerate("xy"):
        g, se = got["gyro_bias_deg_per_h"][i], got["gyro_bias_se_deg_per_h"][i]
        tg = truth["gyro_bias_deg_per_h"][i]
        assert abs(g - tg) < 3.0 * se, (i, g, tg, se)
        a, sa = got["accel_bias_mps2"][i], got["accel_bias_se_mps2"][i]
        assert abs(a - truth["accel_bias_mps2"][i]) < 3.0 * sa, (i, a, truth["accel_bias_mps2"][i], sa)
        # the wire bytes are the render's; only the receive times differ
        assert abs(g - ref["gyro_bias_deg_per_h"][i]) < 0.1 * se
        assert abs(a - ref["accel_bias_mps2"][i]) < 0.1 * sa
        # the demo's table is what `hilnav identify run` gives on the same recording
        assert shown[f"gyro bias {ax}"]["value"] == pytest.approx(g, rel=1e-9)
        assert shown[f"gyro bias {ax}"]["truth"] == pytest.approx(tg, rel=1e-9)
    assert abs(got["azimuth_error0_deg"]) < 3.0 * got["azimuth_error0_se_deg"]
    # the receiver's delay and velocity noise, with its realistic standard error (ms, not µs)
    tau, se_tau = got["gnss_delay_s"], got["gnss_delay_se_s"]
    assert abs(tau - HG1700_CLASS["gnss_delay_s"]) < 3.0 * se_tau, (tau, se_tau)
    assert 0.5e-3 < se_tau < 20e-3
    assert abs(tau - ref["gnss_delay_s"]) < 0.5 * se_tau
    assert got["gnss_vel_sigma_mps"] == pytest.approx(HG1700_CLASS["gnss_vel_sigma_mps"], rel=0.2)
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
