"""Outputs beyond the pty: a pty paced byte by byte at its baud, a serial port opened by pyserial,
a python-can bus (its slcan interface) talking to an slcan adapter peer."""

from __future__ import annotations

import os
import select
import signal
import threading
import time

import numpy as np

from hilnav.testing import PtyLink, start_peer
from hilnav.testing_replay import arrivals, start_reader, write_replay_recording
from replay.session import OutputSpec, Session, SessionConfig

NS = 1_000_000_000


def test_pty_paced_at_the_baud(tmp_path):
    rec = tmp_path / "g.mcap"
    src = write_replay_recording(rec, 1.0, imu=False)
    out = OutputSpec(name="gnss", kind="pty", pace_bytes=True, baud=38400)
    log = tmp_path / "send.npz"
    with Session(SessionConfig(recording=rec, outputs=[out], run_dir=tmp_path), send_log=str(log)) as s:
        assert s.plan["outputs"]["gnss"]["rate_enforced"]
        rd = start_reader(["pty-reader", "--port", s.ports["gnss"], "--out", str(tmp_path / "r.npz"), "--rt"])
        s.start()
        assert s.wait(20)
    rd.wait(20)
    z = np.load(tmp_path / "r.npz")
    data, offs, _ = src["gnss"]
    assert z["data"].tobytes() == data
    lg = np.load(log)
    ends = np.append(offs[1:], len(data))
    took = arrivals(z["read_offsets"], z["read_t"], ends) - lg["sched_ns"]
    # a ~150-byte epoch takes 150 × 10 bits / 38400 baud ≈ 39 ms on the line, not one write
    line = (ends - offs) * 10 * NS / 38400
    assert np.median(took / line) > 0.9 and np.median(took - line) < 5e6
    # and the reader saw each epoch arrive in several reads, not in one
    assert z["read_offsets"].size > 3 * offs.size


def test_serial_output_through_pyserial(tmp_path):
    rec = tmp_path / "i.mcap"
    src = write_replay_recording(rec, 1.0, gnss=False)
    link = PtyLink(tmp_path / "ttyV0")  # the far end of a null-modem cable: we read its master
    got = bytearray()
    stop = threading.Event()

    def pump() -> None:
        while not stop.is_set():
            r, _, _ = select.select([link.master], [], [], 0.05)
            if r:
                got.extend(os.read(link.master, 65536))

    t = threading.Thread(target=pump, daemon=True)
    t.start()
    try:
        out = OutputSpec(name="imu", kind="serial", target=str(tmp_path / "ttyV0"), baud=921600)
        with Session(SessionConfig(recording=rec, outputs=[out], rate=2.0)) as s:
            assert s.ports["imu"] == str(tmp_path / "ttyV0")
            s.start()
            assert s.wait(20)
            st = s.status(fresh=True)
        time.sleep(0.2)
    finally:
        stop.set()
        t.join(2)
        link.close()
        link.unlink()
    assert bytes(got) == src["imu"][0]
    assert st["outputs"]["imu"]["frames"] == 600 and st["outputs"]["imu"]["unsent"] == 0


def test_python_can_bus_output_reaches_an_slcan_adapter(tmp_path):
    rec = tmp_path / "c.mcap"
    src = write_replay_recording(rec, 0.5, imu=False, gnss=False, can_hz=100)
    one = tmp_path / "one.npz"
    np.savez(
        one,
        arb_id=np.array([0x7FF], np.uint32),
        dlc=np.array([0], np.uint8),
        data=np.zeros((1, 8), np.uint8),
        flags=np.zeros(1, np.uint8),
    )
    link = tmp_path / "ttyACM0"
    peer = start_peer(
        [
            "slcan-peer",
            "--link",
            str(link),
            "--frames",
            str(one),
            "--sent",
            str(tmp_path / "peer.npz"),
            "--linger-s",
            "30",
        ]
    )
    try:
        out = OutputSpec(name="can", kind="can", target=f"slcan:{link}", bitrate=500_000)
        with Session(SessionConfig(recording=rec, outputs=[out])) as s:
            s.start()
            assert s.wait(20)
            st = s.status(fresh=True)
    finally:
        peer.send_signal(signal.SIGTERM)
        peer.wait(10)
    cmds = (tmp_path / "peer.cmds.txt").read_text().splitlines()
    assert "S6" in cmds and "O" in cmds  # python-can set 500 kbit/s and opened the channel
    fr, _ = src["can"]
    sent = [c for c in cmds if c.startswith("t")]
    want = [f"t{a:03X}8{bytes(d).hex().upper()}" for a, d in zip(fr["arb_id"], fr["data"], strict=True)]
    assert sent == want
    assert st["outputs"]["can"]["frames"] == 50 and st["outputs"]["can"]["unsent"] == 0
