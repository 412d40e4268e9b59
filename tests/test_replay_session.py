"""Replay sessions end to end with real parts: ptys read by an independent process, python-can's
slcan client on the virtual CAN adapter, pause/resume/seek/loop timing, load refusal, mapping."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from hilnav.testing_replay import arrivals, start_reader, write_replay_recording
from replay.session import (
    FaultSpec,
    OutputSpec,
    ReplayConfigError,
    Session,
    SessionConfig,
    validate,
)

NS = 1_000_000_000


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("rec") / "s.mcap"
    return path, write_replay_recording(path, 3.0, can_hz=200)


def _outputs(run: Path) -> list[OutputSpec]:
    return [
        OutputSpec(name="imu", kind="pty"),
        OutputSpec(name="gnss", kind="pty"),
        OutputSpec(name="can", kind="slcan-pty"),
    ]


def _finish(proc, timeout: float = 20.0) -> None:
    proc.wait(timeout)
    assert proc.returncode == 0, proc.stderr.read()[-2000:]


def test_pty_and_slcan_streams_equal_the_recording(rec, tmp_path):
    path, src = rec
    cfg = SessionConfig(recording=path, outputs=_outputs(tmp_path), run_dir=tmp_path, rate=1.0)
    events: list[dict] = []
    log = tmp_path / "send.npz"
    with Session(cfg, on_event=events.append, send_log=str(log)) as s:
        assert set(s.ports) == {"imu", "gnss", "can"}
        assert Path(s.ports["imu"]).is_symlink()
        readers = {
            name: start_reader([kind, "--port", s.ports[name], "--out", str(tmp_path / f"{name}.npz")])
            for name, kind in (("imu", "pty-reader"), ("gnss", "pty-reader"), ("can", "can-reader"))
        }
        time.sleep(0.3)
        s.start()
        assert s.wait(30)
        st = s.status(fresh=True)
    for p in readers.values():  # the readers end when the session closes its ports
        _finish(p)
    assert st["state"] == "finished", st
    for name in ("imu", "gnss"):
        z = np.load(tmp_path / f"{name}.npz")
        data, offs, _t = src[name]
        assert z["data"].tobytes() == data, name  # byte for byte, nothing lost, nothing added
        assert st["outputs"][name]["frames"] == offs.size
        assert st["outputs"][name]["unsent"] == 0
    fr, t_can = src["can"]
    c = np.load(tmp_path / "can.npz")
    assert c["arb_id"].size == t_can.size
    assert (c["arb_id"] == fr["arb_id"]).all() and (c["data"] == fr["data"]).all()
    assert st["outputs"]["can"]["channel_open"] is True
    # every send measured against its schedule; the schedule is the recording's time line
    lg = np.load(log)
    names = list(lg["names"])
    imu = lg["out"] == names.index("imu")
    sched, rec_ns = lg["sched_ns"][imu], lg["rec_ns"][imu]
    assert (np.diff(sched) > 0).all()
    # no drift: the schedule is recording time + one constant (integer maths, never accumulated)
    d = sched - rec_ns
    assert d.max() - d.min() <= 1
    err = lg["sent_ns"][imu] - sched
    assert (err >= 0).all()
    # independent receiver: each IMU frame's arrival vs its schedule
    z = np.load(tmp_path / "imu.npz")
    data, offs, _ = src["imu"]
    ends = np.append(offs[1:], len(data))
    arr = arrivals(z["read_offsets"], z["read_t"], ends) - sched
    assert (arr > 0).all()  # a frame cannot arrive before it was due
    assert np.median(arr) < 2e6  # VM-tolerant: the median frame arrives within 2 ms
    # and the arrival error does not grow over the run (no drift at the receiver either):
    # medians of the first and the last second agree within 1 ms on a loaded VM
    first, last = arr[:600], arr[-600:]
    assert abs(np.median(last) - np.median(first)) < 1e6, (np.median(first), np.median(last))
    kinds = [e["kind"] for e in events]
    assert "state" in kinds and "reader-connected" in kinds


def test_pause_resume_seek_and_loop_keep_the_time_line(rec, tmp_path):
    path, _src = rec
    cfg = SessionConfig(
        recording=path, outputs=[OutputSpec(name="imu", kind="pty")], run_dir=tmp_path, rate=2.0, loop=True
    )
    log = tmp_path / "send.npz"
    with Session(cfg, send_log=str(log)) as s:
        reader = start_reader(
            ["pty-reader", "--port", s.ports["imu"], "--out", str(tmp_path / "r.npz")]
        )
        s.start()
        time.sleep(0.5)
        s.pause()
        p0 = s.status(fresh=True)["position_s"]
        assert s.state == "paused"
        time.sleep(0.4)
        assert abs(s.status(fresh=True)["position_s"] - p0) < 1e-9  # nothing moves while paused
        s.resume()
        time.sleep(2.2)  # past the end (1.5 s at rate 2): the second pass has begun
        st = s.status(fresh=True)
        assert st["loop_count"] >= 1 and st["state"] == "running"
        s.seek(1.0)
        time.sleep(0.3)
        s.stop()
        assert s.wait(5)
        assert s.state == "stopped"
    _finish(reader)
    lg = np.load(log)
    sched, rec_ns = lg["sched_ns"], lg["rec_ns"]
    gaps = np.diff(sched)
    # the pause shows as one gap of ≈ 0.4 s in the schedule, and nothing else was stretched
    big = np.flatnonzero(gaps > 0.2 * NS)
    assert big.size >= 1 and 0.3 * NS < gaps[big[0]] < 0.8 * NS
    # the loop: recording times restart, the schedule goes on at the frame period (no jump, no drift)
    wrap = np.flatnonzero(np.diff(rec_ns) < 0)
    assert wrap.size >= 1
    w = wrap[0]
    period = NS / 600 / 2.0
    assert abs(gaps[w] - period) < 0.05 * period + 2, (gaps[w], period)
    # the seek: the next sends start at recording time 1.0 s
    assert (rec_ns[wrap[-1] + 1 :] >= NS - NS // 600).all()
    assert np.isclose(rec_ns[wrap[-1] + 1] / NS, 1.0, atol=2 / 600)


def test_as_fast_as_possible_delivers_everything(rec, tmp_path):
    path, src = rec
    cfg = SessionConfig(
        recording=path, outputs=[OutputSpec(name="imu", kind="pty")], run_dir=tmp_path, fast=True
    )
    with Session(cfg) as s:
        reader = start_reader(
            ["pty-reader", "--port", s.ports["imu"], "--out", str(tmp_path / "r.npz")]
        )
        t0 = time.monotonic()
        s.start()
        assert s.wait(20)
        wall = time.monotonic() - t0
    _finish(reader)
    assert np.load(tmp_path / "r.npz")["data"].tobytes() == src["imu"][0]
    assert wall < 2.5  # 3 s of recording, much faster than real time


def test_load_above_80_percent_is_refused_with_why(rec, tmp_path):
    path, _ = rec
    # 600 × 24 B/s × 10 bits = 144 kbit/s: fits 921600 baud, not 115200 at 1:1
    cfg = SessionConfig(recording=path, outputs=[OutputSpec(name="imu", kind="pty", baud=115200)])
    with pytest.raises(ReplayConfigError, match=r"output 'imu': load 1\d\d % .* above 80 %.*raise the baud"):
        validate(cfg)
    ok = validate(cfg.model_copy(update={"outputs": [OutputSpec(name="imu", kind="pty")]}))
    assert 0.1 < ok["outputs"]["imu"]["load"] < 0.2  # 144000 / 921600 = 15.6 %
    # a paced pty enforces the baud, so the rate factor counts: × 6 is 94 %
    paced = [OutputSpec(name="imu", kind="pty", pace_bytes=True)]
    with pytest.raises(ReplayConfigError, match=r"load 9\d % .* × rate 6"):
        validate(cfg.model_copy(update={"outputs": paced, "rate": 6.0}))
    # CAN with worst-case stuffing: 200 frames/s × 135 bits = 27 kbit/s; at 20 kbit/s it cannot fit
    can = [OutputSpec(name="can", kind="slcan-pty", bitrate=20_000)]
    with pytest.raises(ReplayConfigError, match=r"output 'can': load 135 % .*worst-case stuffing"):
        validate(cfg.model_copy(update={"outputs": can}))
    plan = validate(cfg.model_copy(update={"outputs": [OutputSpec(name="can", kind="slcan-pty")]}))
    assert plan["outputs"]["can"]["load"] == pytest.approx(200 * 135 / 1e6, rel=0.02)


@pytest.mark.parametrize(
    ("update", "match"),
    [
        ({"mapping": {"nope": "imu"}}, r"no source 'nope' \(sources: can, gnss, imu\)"),
        ({"mapping": {"imu": "x"}}, r"there is no output 'x'"),
        ({"mapping": {"can": "imu"}}, r"source 'can' is CAN but output 'imu' is pty"),
        ({"mapping": {"imu": "can"}}, r"is imu-serial \(bytes\) but output 'can' is slcan-pty"),
        ({"start_s": 99.0}, r"start_s 99 is after the end of the recording"),
        ({"faults": [FaultSpec(output="gnss", kind="stuck_axis", at_s=1)]}, r"no HG1700-style IMU"),
        ({"faults": [FaultSpec(output="imu", kind="gnss_outage", at_s=1)]}, r"carries no GNSS stream"),
        ({"faults": [FaultSpec(output="can", kind="split", at_s=1)]}, r"a CAN frame cannot be split"),
    ],
)
def test_bad_session_requests_say_what_to_fix(rec, update, match):
    path, _ = rec
    cfg = SessionConfig(recording=path, outputs=_outputs(Path("/tmp")))
    with pytest.raises(ReplayConfigError, match=match):
        validate(cfg.model_copy(update=update))


def test_bad_recording_is_a_config_error(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(ReplayConfigError, match=r"recording: .*not an MCAP file"):
        Session(SessionConfig(recording=bad, outputs=[OutputSpec(name="imu", kind="pty")]))


def test_an_imu_source_without_a_stated_baud_gets_its_profile_line_rate(tmp_path):
    """A recording that names its IMU profile but no baud is planned at the profile's line rate
    (HG4930-family async link: 1 Mbit/s), not at a guessed PC-UART rate."""
    from daq.imu_profile import PROFILES
    from daq.recording import RecordingWriter

    path = tmp_path / "nobaud.mcap"
    with RecordingWriter(path, fsync=False, autoflush=False) as w:
        w.add_source("imu", "imu-serial", settings={"frame_rate_hz": 600, "profile": "hg1700-ag58"})
        for k in range(1200):  # 2 s of 24-byte slots at 600 Hz: 144 kbit/s
            w.write_bytes("imu", b"\x00" * 24, k * 1_000_000_000 // 600)
    plan = validate(SessionConfig(recording=path, outputs=[OutputSpec(name="imu", kind="pty")]))
    imu = plan["outputs"]["imu"]
    assert imu["baud_from"] == "profile"
    assert imu["baud"] == PROFILES["hg1700-ag58"].line_rate_bps == 1_000_000
    assert imu["load"] == pytest.approx(0.144, rel=0.01)


def test_the_fault_kinds_the_plan_offers_are_exactly_those_it_accepts(rec):
    """One rule (replay.plan.fault_problem): the page's toggles (plan["fault_kinds"]) and the
    planner's refusals agree for every output and fault kind."""
    from replay.config import FAULT_KINDS

    path, _ = rec
    cfg = SessionConfig(recording=path, outputs=_outputs(Path("/tmp")))
    plan = validate(cfg)
    assert plan["source_kinds"] == {"imu": "imu-serial", "gnss": "gnss-nmea", "can": "can"}
    assert "stuck_axis" in plan["fault_kinds"]["imu"] and "gnss_outage" in plan["fault_kinds"]["gnss"]
    for out in ("imu", "gnss", "can"):
        for kind in FAULT_KINDS:
            f = FaultSpec(output=out, kind=kind, at_s=1.0)
            try:
                validate(cfg.model_copy(update={"faults": [f]}))
                accepted = True
            except ReplayConfigError:
                accepted = False
            assert accepted == (kind in plan["fault_kinds"][out]), (out, kind)
