"""Every fault kind, injected by a replay session and seen by an independent reader process that
decodes the served HG1700 and NMEA streams (scheduled and seeded-random faults, event log)."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest

from daq.hg1700 import decode_buffer
from daq.nmea import nmea_checksum
from hilnav.testing_replay import start_reader, write_replay_recording
from replay.faults import _jump_nmea
from replay.session import FAULT_KINDS, FaultSpec, OutputSpec, Session, SessionConfig

NS = 1_000_000_000
F = FaultSpec


def _frames(data: bytes, offs: np.ndarray, t: np.ndarray) -> list[tuple[int, bytes]]:
    ends = np.append(offs[1:], len(data))
    return [(int(t[i]), data[offs[i] : ends[i]]) for i in range(offs.size)]


def _at(frames, t_s: float) -> int:
    return next(i for i, (t, _) in enumerate(frames) if t >= t_s * NS)


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("faults")
    path = tmp / "f.mcap"
    src = write_replay_recording(path, 3.0)
    faults = [
        F(output="imu", kind="drop", at_s=0.5),
        F(output="imu", kind="corrupt_checksum", at_s=0.6),
        F(output="imu", kind="split", at_s=0.7, params={"gap_us": 4000}),
        F(output="imu", kind="delay", at_s=0.8, params={"delay_ms": 8}),
        F(output="imu", kind="duplicate", at_s=0.9),
        F(output="imu", kind="status_fail", at_s=1.0, duration_s=0.2),
        F(output="imu", kind="stuck_axis", at_s=1.4, duration_s=0.2, params={"axis": 1}),
        F(
            output="imu",
            kind="saturate_axis",
            at_s=1.8,
            duration_s=0.2,
            params={"sensor": "accel", "axis": 2},
        ),
        F(output="imu", kind="corrupt_checksum", at_s=2.2, duration_s=0.5, probability=0.05, seed=3),
        F(output="gnss", kind="gnss_outage", at_s=1.0, duration_s=0.5),
        F(output="gnss", kind="position_jump", at_s=2.0, duration_s=0.5, params={"north_m": 100.0}),
    ]
    cfg = SessionConfig(
        recording=path,
        outputs=[OutputSpec(name="imu", kind="pty"), OutputSpec(name="gnss", kind="pty")],
        run_dir=tmp,
        rate=2.0,
        faults=faults,
    )
    events: list[dict] = []
    with Session(cfg, on_event=events.append) as s:
        readers = [
            start_reader(
                ["pty-reader", "--port", s.ports[n], "--out", str(tmp / f"{n}.npz")]
            )
            for n in ("imu", "gnss")
        ]
        time.sleep(0.2)
        s.start()
        assert s.wait(20)
        st = s.status(fresh=True)
    for r in readers:
        r.wait(20)
        assert r.returncode == 0
    return src, np.load(tmp / "imu.npz"), np.load(tmp / "gnss.npz"), st, events


def test_drop_corrupt_split_delay_duplicate(served):
    src, imu, _, st, events = served
    frames = _frames(*src["imu"])
    data = imu["data"].tobytes()
    reads = imu["read_offsets"]
    dropped = frames[_at(frames, 0.5)][1]
    assert data.count(dropped) == 0
    corrupt = frames[_at(frames, 0.6)][1]
    assert data.count(corrupt) == 0
    bad = corrupt[:-2] + bytes([corrupt[-2] ^ 0xFF, corrupt[-1] ^ 0xFF])
    assert data.count(bad) == 1  # sent, with its checksum inverted
    split = frames[_at(frames, 0.7)][1]
    pos = data.find(split)
    assert pos >= 0 and data.count(split) == 1
    assert ((reads > pos) & (reads < pos + len(split))).any()  # it reached the reader in two reads
    i = _at(frames, 0.8)
    delayed, after = frames[i][1], frames[i + 1][1]
    assert data.count(delayed) == 1 and data.find(delayed) > data.find(after)  # overtaken: 8 ms late
    dup = frames[_at(frames, 0.9)][1]
    assert data.count(dup) == 2
    _f, stats = decode_buffer(data)
    assert stats.checksum_errors >= 1
    logged = {e["detail"].split(" at ")[0] for e in events if e["kind"] in ("fault", "fault-start")}
    assert set(FAULT_KINDS) <= logged  # every kind, each logged with its time
    assert st["outputs"]["imu"]["faults_injected"] > 5


def _decoded_by_time(src, data: bytes):
    """Reader frames (decoded) with the recording time of the source frame they carry."""
    sf, _ = decode_buffer(src["imu"][0])
    t = src["imu"][2]
    rf, _stats = decode_buffer(data)
    # the accelerometer counts and the counter bits identify a frame whatever else a fault changed
    key = lambda fr, i: (fr.accel_counts[i, :2].tobytes(), int(fr.msg_id[i]), int(fr.status1[i]) & 3)  # noqa: E731
    where = {key(sf, i): t[i] for i in range(len(sf))}
    rt = np.array([where.get(key(rf, i), -1) for i in range(len(rf))])
    return sf, rf, rt


def test_status_stuck_and_saturated_axes(served):
    src, imu, _, _, _ = served
    _sf, rf, rt = _decoded_by_time(src, imu["data"].tobytes())
    win = lambda a, b: (rt >= a * NS) & (rt < b * NS)  # noqa: E731
    s = win(1.0, 1.2)
    assert s.sum() >= 115  # 0.2 s at 600 Hz, all still valid frames (checksums redone)
    assert ((rf.status1[s] & 0x8070) == 0x8070).all()
    assert ((rf.status1[win(0.0, 0.95)] & 0x8070) == 0).all()
    k = win(1.4, 1.6)
    assert k.sum() >= 115
    assert np.unique(rf.rate_counts[k, 1]).size == 1  # gyro y stuck
    assert np.unique(rf.rate_counts[win(1.6, 1.8), 1]).size > 50
    inert = k & (rf.msg_id == 2)
    assert np.unique(rf.dtheta_counts[inert, 1]).size == 1
    sat = win(1.8, 2.0)
    # accel z is not in the matching key; the window is found by time
    assert sat.sum() >= 115 and (rf.accel_counts[sat, 2] == 32767).all()
    assert (rf.dv_counts[sat & (rf.msg_id == 2), 2] == 2**31 - 1).all()


def test_random_faults_are_seeded_and_logged(served):
    _src, imu, _, _, events = served
    _rf, stats = decode_buffer(imu["data"].tobytes())
    hits = [e for e in events if e["kind"] == "fault" and e["detail"].startswith("corrupt_checksum")]
    randoms = [e for e in hits if float(e["detail"].split(" at ")[1].rstrip(" s")) >= 2.2]
    assert 5 <= len(randoms) <= 35  # 5 % of 300 frames
    assert stats.checksum_errors == len(hits)  # every corrupted frame, and only those, fails its checksum
    # the same seed gives the same frames again
    from replay.faults import FaultSet

    def picks(seed):
        fs = FaultSet([F(output="imu", kind="drop", at_s=0.0, duration_s=10, probability=0.05, seed=seed)])
        return [k for k in range(2000) if fs.apply(k * NS // 600, b"x", False) == []]

    assert picks(3) == picks(3) and picks(3) != picks(4)


def _sentences(data: bytes) -> list[bytes]:
    return re.findall(rb"\$[^\r\n]*\r\n", data)


def test_gnss_outage_and_position_jump(served):
    src, _, gnss, _, _ = served
    data, offs, t = src["gnss"]
    pieces = _frames(data, offs, t)
    got = gnss["data"].tobytes()
    for tp, piece in pieces:
        if 1.0 * NS <= tp < 1.5 * NS:
            assert got.count(piece) == 0  # silent receiver
        elif 2.0 * NS <= tp < 2.5 * NS:
            assert got.count(piece) == 0
            moved = _jump_nmea(piece, 100.0, 0.0)
            assert got.count(moved) == 1
        else:
            assert got.count(piece) == 1
    for s in _sentences(got):  # every sentence still has a valid checksum
        body, _, cs = s[1:].partition(b"*")
        assert int(cs[:2], 16) == nmea_checksum(body)
    gga = [s for s in _sentences(got) if s.startswith(b"$GPGGA")]
    lat = np.array([int(s.split(b",")[2][:2]) + float(s.split(b",")[2][2:]) / 60 for s in gga])
    jump = np.diff(lat).max()
    assert jump == pytest.approx(np.degrees(100.0 / 6_371_000.0), rel=0.05)
