"""Replay against real third-party peers: gpsd reading the GNSS pty, the hilnav logger recording the
served streams back, a logged (not rendered) recording replayed, `hilnav replay play` as a command,
a reader that disconnects and comes back, the IMU power-up pattern, bounded memory."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from daq.hg1700 import decode_buffer
from daq.recording import RecordingReader
from hilnav.testing_replay import start_reader, write_replay_recording
from replay.engine import OutSlot
from replay.feeder import Producer, Segment, slot_info
from replay.outputs import SETTLE_NS, PtyPort
from replay.session import OutputSpec, Session, SessionConfig, validate

NS = 1_000_000_000
CI = os.environ.get("CI") == "true"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _need(binary: str) -> str:
    path = shutil.which(binary) or (f"/usr/sbin/{binary}" if os.path.exists(f"/usr/sbin/{binary}") else None)
    if path is None:
        if CI:
            pytest.fail(f"{binary} is not installed (.ci/run installs it)")
        pytest.skip(f"{binary} is not installed (Debian package gpsd)")
    return path


def test_gpsd_reports_the_recordings_fixes(tmp_path):
    gpsd = _need("gpsd")
    rec = tmp_path / "g.mcap"
    src = write_replay_recording(rec, 3.0, imu=False)
    cfg = SessionConfig(
        recording=rec, outputs=[OutputSpec(name="gnss", kind="pty")], run_dir=tmp_path, rate=2.0
    )
    port = _free_port()
    with Session(cfg) as s:
        g = subprocess.Popen(
            [gpsd, "-N", "-n", "-b", "-S", str(port), "-F", str(tmp_path / "gpsd.sock"), s.devices["gnss"]],
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            for _ in range(100):
                try:
                    c = socket.create_connection(("127.0.0.1", port), timeout=5)
                    break
                except OSError:
                    time.sleep(0.05)
            else:
                pytest.fail("gpsd did not listen: " + g.stderr.read()[-500:])
            c.sendall(b'?WATCH={"enable":true,"json":true}\n')
            c.settimeout(0.3)
            time.sleep(0.3)
            s.start()
            buf = b""
            t_end = time.monotonic() + 15
            while time.monotonic() < t_end and buf.count(b'"TPV"') < 30:
                try:
                    b = c.recv(65536)
                except TimeoutError:
                    if s.state == "finished":
                        break
                    continue
                if not b:
                    break
                buf += b
            c.close()
        finally:
            g.terminate()
            g.wait(5)
    tpv = [m for m in (json.loads(x) for x in buf.splitlines() if x.strip()) if m.get("class") == "TPV"]
    assert len(tpv) >= 12, buf[-500:]  # gpsd needs the first epochs to lock on
    assert all(m["mode"] == 3 for m in tpv)
    # the fixes are the recording's: 55.75 N + k·1e-8 rad, 37.62 E + k·2e-8 rad per 0.1 s epoch
    lat = np.array([m["lat"] for m in tpv])
    k = np.round((np.radians(lat) - np.radians(55.75)) / 1e-8)
    lon_expect = np.degrees(np.radians(37.62) + k * 2e-8)
    assert np.allclose([m["lon"] for m in tpv], lon_expect, atol=2e-7)
    assert (np.diff(k) >= 0).all() and np.unique(k).size >= 10 and k.max() == 29  # through the last epoch
    assert src["gnss"][1].size == 30


def _wait(pred, timeout=20.0, step=0.05):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(step)
    return False


@pytest.mark.slow
def test_logger_records_the_served_streams_back_and_the_log_replays(tmp_path):
    rec = tmp_path / "s.mcap"
    src = write_replay_recording(rec, 3.0, can_hz=200)
    outs = [
        OutputSpec(name="imu", kind="pty"),
        OutputSpec(name="gnss", kind="pty"),
        OutputSpec(name="can", kind="slcan-pty"),
    ]
    back = tmp_path / "back.mcap"
    with Session(SessionConfig(recording=rec, outputs=outs, run_dir=tmp_path / "run")) as s:
        logger = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "hilnav",
                "daq",
                "record",
                "-o",
                str(back),
                "--quiet",
                "--duration",
                "12",
                "--serial",
                f"imu={s.ports['imu']}@921600:profile=hg1700-ag58",
                "--gnss",
                f"gps={s.ports['gnss']}@115200:proto=nmea",
                "--can",
                f"bus=slcan:{s.ports['can']}@1000000:sleep_after_open=0",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert _wait(lambda: s.status(fresh=True)["outputs"]["can"]["channel_open"]), (
            "logger never opened CAN"
        )
        time.sleep(1.0)  # its serial ports are opened by then too
        s.start()
        assert s.wait(20)
        st = s.status(fresh=True)
        logger.send_signal(2)
        _, err = logger.communicate(timeout=30)
        assert logger.returncode == 0, err[-2000:]
    assert st["outputs"]["can"]["unsent"] == 0
    r = RecordingReader(back)
    assert r.read_bytes("imu")[0] == src["imu"][0]  # the wire bytes equal the source's
    assert r.read_bytes("gps")[0] == src["gnss"][0]
    c = r.read_can("bus")
    fr, _ = src["can"]
    assert c["arb_id"].size == fr["arb_id"].size and (c["data"][:, :8] == fr["data"]).all()
    # and that real car-style log (pieces = serial reads at their receive times) replays in turn
    plan = validate(SessionConfig(recording=back, outputs=outs))
    assert plan["mapping"] == {"imu": "imu", "gps": "gnss", "bus": "can"}
    with Session(SessionConfig(recording=back, outputs=outs[:1], run_dir=tmp_path / "run2", rate=2.0)) as s2:
        rd = start_reader(
            ["pty-reader", "--port", s2.ports["imu"], "--out", str(tmp_path / "r.npz")]
        )
        s2.start()
        assert s2.wait(20)
    rd.wait(20)
    assert np.load(tmp_path / "r.npz")["data"].tobytes() == src["imu"][0]


def test_play_command_prints_its_ports_and_serves(tmp_path):
    rec = tmp_path / "s.mcap"
    src = write_replay_recording(rec, 2.0)
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hilnav",
            "replay",
            "play",
            str(rec),
            "--imu",
            "pty",
            "--gnss",
            f"pty:{tmp_path / 'gps0'}",
            "--rate",
            "2",
            "--wait",
            "1.0",
            "--run-dir",
            str(tmp_path),
            "--fault",
            "imu:drop@0.5",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert p.stdout is not None
    lines = [p.stdout.readline(), p.stdout.readline()]
    ports = dict(x.split(": ", 1) for x in (ln.strip() for ln in lines))
    assert ports["imu"].startswith(str(tmp_path / "imu")) and ports["gnss"].startswith(str(tmp_path / "gps0"))
    rd = start_reader(
        ["pty-reader", "--port", str(tmp_path / "gps0"), "--out", str(tmp_path / "g.npz")]
    )
    out, err = p.communicate(timeout=30)
    rd.wait(20)
    assert p.returncode == 0, err
    assert "playing" in out and "finished" in out and "imu: 1199 frames" in out  # one dropped
    assert "fault imu drop" in err
    assert np.load(tmp_path / "g.npz")["data"].tobytes() == src["gnss"][0]
    bad = subprocess.run(
        [sys.executable, "-m", "hilnav", "replay", "play", str(rec), "--imu", "/dev/ttyS0"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "needs its baud rate, e.g. /dev/ttyS0@1000000" in bad.stderr


def test_reader_that_disconnects_gets_the_stream_from_now(tmp_path):
    rec = tmp_path / "s.mcap"
    src = write_replay_recording(rec, 4.0, gnss=False)
    log = tmp_path / "send.npz"
    events: list[dict] = []
    cfg = SessionConfig(recording=rec, outputs=[OutputSpec(name="imu", kind="pty")], run_dir=tmp_path)
    with Session(cfg, on_event=events.append, send_log=str(log)) as s:
        rd = start_reader(
            [
                "pty-reader",
                "--port",
                s.ports["imu"],
                "--out",
                str(tmp_path / "r.npz"),
                "--close-after-bytes",
                "20000",
                "--closed-s",
                "1.0",
            ]
        )
        s.start()
        assert s.wait(20)
        st = s.status(fresh=True)
    rd.wait(20)
    z = np.load(tmp_path / "r.npz")
    data, offs, t = src["imu"]
    got = z["data"].tobytes()
    ((_t_close, t_open),) = z["gaps"]
    k = int(np.searchsorted(z["read_t"], t_open))  # reads after the reopen
    part1, part2 = got[: z["read_offsets"][k]], got[z["read_offsets"][k] :]
    assert data.startswith(part1) and len(part1) >= 20000
    x = data.find(part2)
    assert x > len(part1) and data.endswith(part2)  # contiguous to the end ...
    assert x in set(offs.tolist())  # ... starting on a frame boundary
    lg = np.load(log)
    rec_at_open = np.interp(t_open, lg["sched_ns"], lg["rec_ns"])
    t_first = t[np.searchsorted(offs, x)]
    # nothing older than the unread limit (stale_s, 0.5 s) is served to the returning reader
    assert t_first >= rec_at_open - 0.5 * NS - 0.1 * NS, (t_first / NS, rec_at_open / NS)
    kinds = [e["kind"] for e in events]
    i = kinds.index("reader-disconnected")
    assert "reader-connected" in kinds[i:]
    # what the absent reader missed is counted, to within what was written in the last SETTLE_NS
    # before it left (the kernel's hand-over window, where reading and not reading look alike)
    window = 14_400 * SETTLE_NS / NS + 44
    assert abs(st["outputs"]["imu"]["unsent_bytes"] - (len(data) - len(got))) <= window
    assert len(data) - len(got) > 5000


def test_powerup_pattern_precedes_the_recording(tmp_path):
    rec = tmp_path / "s.mcap"
    src = write_replay_recording(rec, 1.0, gnss=False)
    cfg = SessionConfig(
        recording=rec,
        outputs=[OutputSpec(name="imu", kind="pty")],
        run_dir=tmp_path,
        powerup=True,
        powerup_s=0.2,
        rate=2.0,
    )
    with Session(cfg) as s:
        rd = start_reader(
            ["pty-reader", "--port", s.ports["imu"], "--out", str(tmp_path / "r.npz")]
        )
        s.start()
        assert s.wait(20)
    rd.wait(20)
    got = np.load(tmp_path / "r.npz")["data"].tobytes()
    f, stats = decode_buffer(got)
    assert stats.checksum_errors == 0
    assert stats.powerup_frames == 120 and bool(f.powerup[:120].all()) and not f.powerup[120:].any()
    assert got.endswith(src["imu"][0])


def _feed_peak(path: Path, tmp: Path) -> tuple[int, int]:
    cfg = SessionConfig(recording=path, outputs=[OutputSpec(name="imu", kind="pty")], run_dir=tmp)
    plan = validate(cfg)
    port = PtyPort("imu", tmp / f"imu-{path.stem}")
    slot = OutSlot(0, "imu", port, plan["outputs"]["imu"], False)
    got = {"n": 0, "end": False}

    def sink(item: object) -> bool:  # the scheduler's side takes each item as it comes
        if isinstance(item, Segment):
            got["n"] += item.n
        elif item[0] == "end":  # type: ignore[index]
            got["end"] = True
        return True

    try:
        tracemalloc.start()
        Producer(cfg, plan, [slot_info(slot)], sink).produce(1, plan["start_ns"])
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    finally:
        port.close()
    assert got["end"]
    n = got["n"]
    return n, peak


@pytest.mark.slow
def test_memory_stays_bounded_whatever_the_recording_length(tmp_path):
    short, long_ = tmp_path / "short.mcap", tmp_path / "long.mcap"
    write_replay_recording(short, 60.0, gnss=False, block_s=10.0)
    write_replay_recording(long_, 600.0, gnss=False, block_s=10.0)
    n1, peak1 = _feed_peak(short, tmp_path)
    n2, peak2 = _feed_peak(long_, tmp_path)
    assert (n1, n2) == (36_000, 360_000)
    # ten times the recording, not ten times the memory: a few 10-s blocks are held at a time
    assert peak2 < 1.5 * peak1 + 2e6, (peak1, peak2)
