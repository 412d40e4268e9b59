"""Recording format v1: round trips of every write_* kind, block layout, crash safety, disk full,
malformed files. Real MCAP files in tmp_path; a real writer subprocess killed with SIGKILL;
a real tmpfs filled to ENOSPC."""

from __future__ import annotations

import errno
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer as McapWriter

import daq.recording_file as rw
from daq.recording import (
    CAN_ERROR,
    CAN_EXTENDED,
    CAN_RX,
    FORMAT_VERSION,
    RecordingReader,
    RecordingWriter,
    decode_block,
    encode_block,
)
from daq.recover import recover
from nav.exceptions import HilnavError

NS = 1_000_000_000
ROOT = Path(__file__).resolve().parents[1]


def _pieces(
    rng: np.random.Generator, n: int, t0: int = 0, dt_ns: int = 2_000_000
) -> tuple[list[bytes], list[int]]:
    data = [rng.integers(0, 256, int(rng.integers(1, 90)), dtype=np.uint8).tobytes() for _ in range(n)]
    t = (t0 + np.cumsum(rng.integers(0, 2 * dt_ns, n))).tolist()
    return data, t


def _full_recording(path: Path, rng: np.random.Generator, **kw: object) -> dict:
    """Write one of everything; return what was written."""
    exp: dict = {}
    with RecordingWriter(path, metadata={"operator": "test", "car": "A"}, **kw) as w:
        w.add_source(
            "imu", "imu-serial", settings={"port": "/dev/ttyUSB0", "baud": 921600, "profile": "hg1700-ag58"}
        )
        w.add_source("gps", "gnss-nmea")
        w.add_source("bus", "can", settings={"interface": "virtual"})
        w.add_source("sim_imu", "imu-serial")
        data, t = _pieces(rng, 3000)
        for d, ti in zip(data, t, strict=True):
            w.write_bytes("imu", d, ti)
        exp["imu"] = (data, t)
        # GNSS in two write_frames calls
        g = [rng.integers(32, 127, int(rng.integers(20, 80)), dtype=np.uint8).tobytes() for _ in range(400)]
        gt = np.arange(400, dtype=np.int64) * 25_000_000 + 7
        goff = np.concatenate([[0], np.cumsum([len(x) for x in g])[:-1]]).astype(np.int64)
        buf = b"".join(g)
        w.write_frames("gps", buf[: goff[200]], goff[:200], gt[:200])
        w.write_frames("gps", buf[goff[200] :], goff[200:] - goff[200], gt[200:])
        exp["gps"] = (g, gt)
        # one big scheduled block (a renderer's chunk), crossing many block boundaries
        n = 12_000
        sizes = np.tile([44, 20, 20, 20, 20, 20], n // 6)
        soff = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        sdata = rng.integers(0, 256, int(sizes.sum()), dtype=np.uint8).tobytes()
        st = (np.arange(n, dtype=np.int64) * NS) // 600
        w.write_frames("sim_imu", sdata, soff, st)
        exp["sim_imu"] = (sdata, soff, st)
        m = 2500
        can = {
            "t_ns": np.sort(rng.integers(0, 5 * NS, m)).astype(np.int64),
            "arb_id": rng.integers(0, 0x7FF, m).astype(np.uint32),
            "dlc": rng.integers(0, 9, m).astype(np.uint8),
            "data": rng.integers(0, 256, (m, 8), dtype=np.uint8),
        }
        can["arb_id"][:10] = 0x18FEE0F0  # extended
        flags = (np.where(can["arb_id"] > 0x7FF, CAN_EXTENDED, 0) | CAN_RX).astype(np.uint8)
        flags[20] |= CAN_ERROR
        can["flags"] = flags
        w.write_can(
            "bus",
            can["t_ns"][:1000],
            can["arb_id"][:1000],
            can["dlc"][:1000],
            can["data"][:1000],
            can["flags"][:1000],
        )
        w.write_can(
            "bus",
            can["t_ns"][1000:],
            can["arb_id"][1000:],
            can["dlc"][1000:],
            can["data"][1000:],
            can["flags"][1000:],
            hw_t_ns=can["t_ns"][1000:] - 12345,
        )
        can["hw_t_ns"] = np.concatenate([np.full(1000, -1), can["t_ns"][1000:] - 12345])
        exp["bus"] = can
        k = 700
        tt = np.arange(k, dtype=np.int64) * 10_000_000
        truth = {
            "pos_enu_m": rng.normal(size=(k, 3)),
            "q_bl": rng.normal(size=(k, 4)),
            "c_bl": rng.normal(size=(k, 3, 3)),
            "sample": np.arange(k, dtype=np.int32),
        }
        w.write_truth("trajectory", tt[:300], **{a: v[:300] for a, v in truth.items()})
        w.write_truth("trajectory", tt[300:], **{a: v[300:] for a, v in truth.items()})
        exp["truth"] = {"t_ns": tt, **truth}
        w.write_event("imu", 1234, "source-lost", "read failed: EIO")
        w.write_event("imu", 2 * NS, "source-reopened", "after 1 attempt")
        w.attach("scene.toml", b"[vehicle]\nkind = 'car'\n", "application/toml")
        w.attach("errors.toml", b"x = 1\n", "application/toml")
        w.set_metadata("device", {"profile": "hg1700-ag58", "rate_hz": "600"})
        w.write_location_fix(
            "fix", gt[:5], np.full(5, 55.75), np.full(5, 37.6), np.arange(5.0), cov_enu_m2=np.ones((5, 3))
        )
        w.write_pose("attitude", tt[:4], truth["pos_enu_m"][:4], np.tile([1.0, 0, 0, 0], (4, 1)))
        w.write_scalars("speed", tt[:3], speed_mps=np.array([1.0, 2.0, 3.0]), acc_b_mps2=np.ones((3, 3)))
    return exp


@pytest.fixture(scope="module")
def full(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    p = tmp_path_factory.mktemp("rec") / "full.mcap"
    return p, _full_recording(p, np.random.default_rng(42))


def test_round_trip_every_kind(full: tuple[Path, dict]) -> None:
    p, exp = full
    r = RecordingReader(p)
    assert r.format_version == FORMAT_VERSION == 1
    assert r.metadata["recording"] == {"operator": "test", "car": "A"}
    assert r.metadata["device"] == {"profile": "hg1700-ag58", "rate_hz": "600"}
    assert r.sources["imu"].kind == "imu-serial" and r.sources["imu"].settings["baud"] == 921600
    assert r.sources["bus"].kind == "can" and r.sources["gps"].kind == "gnss-nmea"

    data, t = exp["imu"]
    d, off, tt = r.read_bytes("imu")
    assert d == b"".join(data)
    assert off.tolist() == np.concatenate([[0], np.cumsum([len(x) for x in data])[:-1]]).tolist()
    assert tt.tolist() == t and tt.dtype == np.int64

    g, gt = exp["gps"]
    d, off, tt = r.read_bytes("gps")
    assert d == b"".join(g) and tt.tolist() == gt.tolist()
    assert [d[a:b] for a, b in zip(off, [*off[1:], len(d)], strict=True)] == g

    sdata, soff, st = exp["sim_imu"]
    d, off, tt = r.read_bytes("sim_imu")
    assert d == sdata and np.array_equal(off, soff) and np.array_equal(tt, st)

    c = r.read_can("bus")
    for k, v in exp["bus"].items():
        assert np.array_equal(c[k], v), k
    assert c["data"].shape == (2500, 8) and c["arb_id"].dtype == np.uint32

    tr = r.read_truth("trajectory")
    assert set(tr) == set(exp["truth"])
    for k, v in exp["truth"].items():
        assert np.array_equal(tr[k], v) and tr[k].dtype == v.dtype, k

    ev = r.events()
    assert [(e.t_ns, e.source, e.kind, e.text) for e in ev] == [
        (1234, "imu", "source-lost", "read failed: EIO"),
        (2 * NS, "imu", "source-reopened", "after 1 attempt"),
    ]
    assert r.attachments() == {"scene.toml": b"[vehicle]\nkind = 'car'\n", "errors.toml": b"x = 1\n"}
    assert r.attachment_info["scene.toml"] == ("application/toml", 23)


def test_decoded_channels_are_foxglove_json(full: tuple[Path, dict]) -> None:
    p, exp = full
    r = RecordingReader(p)
    assert r.decoded_channels == ["attitude", "fix", "speed"]
    t, msgs = r.read_decoded("fix")
    assert t.tolist() == exp["gps"][1][:5].tolist()
    assert msgs[0]["latitude"] == 55.75 and msgs[0]["position_covariance"][4] == 1.0
    assert msgs[0]["position_covariance_type"] == 2
    assert msgs[0]["timestamp"] == {"sec": 0, "nsec": 7}
    _, poses = r.read_decoded("attitude")
    assert poses[1]["pose"]["orientation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    _, sc = r.read_decoded("speed")
    assert sc[2]["speed_mps"] == 3.0 and sc[2]["acc_b_mps2"] == [1.0, 1.0, 1.0]
    from mcap.reader import make_reader

    with open(p, "rb") as f:
        summ = make_reader(f).get_summary()
    names = {
        summ.channels[c].topic: summ.schemas[summ.channels[c].schema_id]
        for c in summ.channels
        if summ.channels[c].schema_id
    }
    assert names["/decoded/fix"].name == "foxglove.LocationFix"
    assert names["/decoded/attitude"].name == "foxglove.PoseInFrame"
    assert names["/events"].name == "foxglove.Log"
    assert all(s.encoding == "jsonschema" and json.loads(s.data)["type"] == "object" for s in names.values())
    assert all(
        summ.channels[c].message_encoding == "json" for c in summ.channels if summ.channels[c].schema_id
    )


def test_blocks_are_time_bounded_and_stamped_with_first_time(full: tuple[Path, dict]) -> None:
    p, _ = full
    r = RecordingReader(p)
    span = r.block_max_span_ns
    assert span == NS
    n_msgs = 0
    for _topic, log_time, data in r.iter_messages(["/raw/sim_imu", "/raw/imu", "/truth/trajectory"]):
        b = decode_block(data)
        assert int(b["t_ns"][0]) == log_time
        assert int(b["t_ns"][-1]) - int(b["t_ns"][0]) < span
        n_msgs += 1
    # 12 000 frames at 600 Hz = 20 s → 20 blocks, not 12 000 messages
    assert r.message_count("/raw/sim_imu") == 20
    assert n_msgs == r.message_count("/raw/sim_imu") + r.message_count("/raw/imu") + r.message_count(
        "/truth/trajectory"
    )


def test_iter_blocks_time_window_and_order(full: tuple[Path, dict]) -> None:
    p, exp = full
    r = RecordingReader(p)
    a, b = int(2.3 * NS), int(7.9 * NS)
    sdata, soff, st = exp["sim_imu"]
    got = list(r.iter_blocks("sim_imu", a, b))
    t = np.concatenate([blk.t_ns for blk in got])
    sel = (st >= a) & (st < b)
    assert np.array_equal(t, st[sel])
    i0, i1 = np.flatnonzero(sel)[[0, -1]]
    assert b"".join(blk.data for blk in got) == sdata[soff[i0] : soff[i1 + 1]]
    assert all(blk.offsets[0] == 0 for blk in got)
    # all sources merged: block start times non-decreasing
    starts = [int(blk.t_ns[0]) for blk in r.iter_blocks(None, a, b)]
    assert starts == sorted(starts) and {blk.source for blk in r.iter_blocks(None, a, b)} == {
        "imu",
        "gps",
        "bus",
        "sim_imu",
    }
    cans = [blk for blk in r.iter_blocks("bus", a, b)]
    ct = np.concatenate([blk.t_ns for blk in cans])
    want = exp["bus"]["t_ns"]
    assert np.array_equal(ct, want[(want >= a) & (want < b)]) and cans[0].block == "can"


def test_block_codec_layout() -> None:
    arrays = {
        "t_ns": np.array([1, 2], np.int64),
        "data": np.frombuffer(b"abc", np.uint8),
        "m": np.arange(6, dtype=">f4").reshape(2, 3),
    }
    blk = encode_block(arrays)
    assert blk[:4] == b"HNB1" and int.from_bytes(blk[4:8], "little") == 3
    assert len(blk) % 8 == 0
    back = decode_block(blk)
    assert back["m"].dtype == np.dtype("<f4") and np.array_equal(back["m"], arrays["m"])
    assert bytes(back["data"]) == b"abc" and back["t_ns"].tolist() == [1, 2]
    with pytest.raises(HilnavError, match="not a hilnav block"):
        decode_block(b"XXXX" + blk[4:])
    with pytest.raises(HilnavError, match="runs past the end"):
        decode_block(blk[:-8])
    with pytest.raises(HilnavError, match="dtype"):
        encode_block({"s": np.array(["a"])})


def test_block_rows_cut_without_copy_give_encode_block_bytes() -> None:
    """The writer cuts pending rows into blocks with BlockRows (views, no copies): every cut, with
    extra per-block arrays, joins to exactly encode_block of the sliced arrays."""
    from daq.recording_format import BlockRows, encode_block_parts

    rng = np.random.default_rng(5)
    n = 37
    arrays = {
        "t_ns": np.arange(n, dtype=np.int64) * 7,
        "f": rng.normal(size=(n, 3)),
        "be": rng.normal(size=(n, 2)).astype(">f4"),  # big-endian: stored little-endian
        "strided": rng.normal(size=(n, 4))[:, ::2],  # not contiguous
        "b": rng.integers(0, 2, n).astype(bool),
        "u1": rng.integers(0, 255, (n, 5), dtype=np.uint8),  # rows of 5 bytes: padding varies
        "i2": rng.integers(-9, 9, n).astype(np.int16),
    }
    rows = BlockRows(arrays)
    for i0, i1 in [(0, n), (0, 1), (3, 11), (11, 12), (12, n), (5, 5)]:
        extra = {"off": np.arange(i1 - i0, dtype=np.int64), "data": rng.integers(0, 255, i1 - i0 + 3,
                                                                               dtype=np.uint8)}
        want = encode_block({**{k: v[i0:i1] for k, v in arrays.items()}, **extra})
        got = b"".join(rows.parts(i0, i1, extra))
        assert got == want, (i0, i1)
        assert b"".join(encode_block_parts(extra)) == encode_block(extra)
        plain = b"".join(rows.parts(i0, i1))
        assert plain == encode_block({k: v[i0:i1] for k, v in arrays.items()})
        assert rows.size(i1 - i0) == len(plain)
        back = decode_block(got)
        assert np.array_equal(back["strided"], arrays["strided"][i0:i1]) and back["be"].dtype == "<f4"
    with pytest.raises(HilnavError, match="leading"):
        BlockRows({"x": np.float64(1.0)})


def test_short_gathered_writes_are_finished_piece_by_piece(tmp_path: Path, monkeypatch) -> None:
    """The writer gathers pieces with os.writev; a short writev (allowed by POSIX, e.g. a signal
    or a filling disk) is completed piece by piece: the file equals one written without writev."""
    def render(p: Path) -> bytes:
        rng = np.random.default_rng(3)
        with RecordingWriter(p, compression="none", block_s=0.05, chunk_size=1 << 16) as w:
            w.add_source("imu", "imu-serial")
            for i in range(40):
                w.write_frames("imu", rng.bytes(3000), np.arange(0, 3000, 100), i * 10**7 + np.arange(30))
                w.write_truth("x", np.array([i * 10**7]), v=rng.normal(size=(1, 3)))
        return p.read_bytes()

    monkeypatch.setattr(rw, "_IOV_MAX", 0)  # the per-piece path
    want = render(tmp_path / "plain.mcap")
    monkeypatch.setattr(rw, "_IOV_MAX", 7)  # several writev batches per drain
    real, calls = os.writev, []

    def short(fd: int, bufs: list) -> int:  # every other call writes only part of what it was given
        calls.append(len(bufs))
        if len(calls) % 2:
            return real(fd, bufs)
        total = sum(len(b) for b in bufs)
        return os.write(fd, b"".join(bytes(b) for b in bufs)[: total // 3]) if total else 0

    monkeypatch.setattr(os, "writev", short)
    got = render(tmp_path / "gathered.mcap")
    assert len(calls) > 4 and max(calls) <= 7
    created = re.compile(rb"created_utc.{4}[^\x00-\x1f]{25}")  # the header's wall-clock stamp differs
    assert created.sub(b"", got) == created.sub(b"", want)


def test_writer_rejects_bad_input(tmp_path: Path) -> None:
    with RecordingWriter(tmp_path / "x.mcap") as w:
        w.add_source("imu", "imu-serial")
        w.add_source("bus", "can")
        cases = [
            (lambda: w.add_source("gps", "gnss"), "kind 'gnss' unknown .*allowed: imu-serial"),
            (lambda: w.add_source("imu", "can"), "added twice"),
            (lambda: w.add_source("a b", "can"), "name"),
            (lambda: w.write_bytes("nope", b"x", 1), "source 'nope' not added"),
            (lambda: w.write_bytes("bus", b"x", 1), "takes write_can"),
            (lambda: w.write_bytes("imu", b"x", -1), ">= 0"),
            (lambda: w.write_bytes("imu", "text", 1), "must be bytes"),
            (
                lambda: w.write_frames("imu", b"abcd", np.array([0, 2, 2]), np.array([1, 2, 3])),
                "strictly increasing",
            ),
            (lambda: w.write_frames("imu", b"abcd", np.array([1, 2]), np.array([1, 2])), r"offsets\[0\]"),
            (lambda: w.write_frames("imu", b"abcd", np.array([0, 4]), np.array([1, 2])), "not inside data"),
            (lambda: w.write_frames("imu", b"abcd", np.array([0, 2]), np.array([50, 40])), "index 1"),
            (lambda: w.write_can("bus", [1], [0x800], [8], np.zeros((1, 8), np.uint8), [0]), "extended flag"),
            (lambda: w.write_can("bus", [1], [1], [9], np.zeros((1, 8), np.uint8)), "dlc"),
            (lambda: w.write_can("bus", [1], [1], [8], np.zeros((1, 7), np.uint8)), r"shape \(1, 8\)"),
            (lambda: w.write_truth("tr", [1, 2], x=np.zeros(3)), "leading dim must be 2"),
            (lambda: w.set_metadata("hilnav.x", {"a": "b"}), "not starting with 'hilnav'"),
            (lambda: w.set_metadata("m", {"a": 1}), "str -> str"),
            (lambda: w.write_decoded("v", "foxglove.Nope", [1], [{}]), "allowed: foxglove.LocationFix"),
        ]
        w.write_bytes("imu", b"abc", 10)
        cases.append((lambda: w.write_bytes("imu", b"x", 9), "previous 10"))
        for fn, pat in cases:
            with pytest.raises(HilnavError, match=pat):
                fn()
        w.write_truth("tr", [1, 2], x=np.zeros(2))
        with pytest.raises(HilnavError, match="differ from the channel"):
            w.write_truth("tr", [3], x=np.zeros(1, np.float32))
    with pytest.raises(HilnavError, match="already closed"):
        w.write_bytes("imu", b"x", 20)
    assert RecordingReader(tmp_path / "x.mcap").read_bytes("imu")[0] == b"abc"
    with pytest.raises(HilnavError, match="cannot create recording"):
        RecordingWriter(tmp_path / "no" / "dir.mcap")


def test_flush_makes_everything_recoverable_and_autoflush(tmp_path: Path) -> None:
    p = tmp_path / "live.mcap"
    w = RecordingWriter(p, flush_interval_s=0.2, autoflush=False)  # the write-path check alone
    w.add_source("imu", "imu-serial")
    for i in range(100):
        w.write_bytes("imu", i.to_bytes(4, "little"), i * 1000)
    size0 = p.stat().st_size
    w.flush()
    snap = tmp_path / "snap.mcap"
    snap.write_bytes(p.read_bytes())  # what a crash right now would leave
    rep = recover(snap, tmp_path / "snap_rec.mcap")
    assert not rep.finished and rep.lost_tail_bytes == 0
    d, _, t = RecordingReader(tmp_path / "snap_rec.mcap").read_bytes("imu")
    assert d == b"".join(i.to_bytes(4, "little") for i in range(100)) and t.tolist() == list(
        range(0, 100000, 1000)
    )
    # automatic: a write older than flush_interval_s after the last flush triggers one
    size1 = p.stat().st_size
    assert size1 > size0
    w.write_bytes("imu", b"late", 200_000)
    assert p.stat().st_size == size1  # buffered
    time.sleep(0.25)
    w.write_bytes("imu", b"later", 300_000)
    assert p.stat().st_size > size1
    w.close()
    assert RecordingReader(p).read_bytes("imu")[0].endswith(b"latelater")


def test_background_flush_when_writes_stop(tmp_path: Path) -> None:
    p = tmp_path / "quiet.mcap"
    w = RecordingWriter(p, flush_interval_s=0.4)
    w.add_source("gps", "gnss-nmea")
    for i in range(5):
        w.write_bytes("gps", b"$GPGGA,%d*00\r\n" % i, i * 100_000_000)
    time.sleep(0.6)  # no more writes: the flusher thread (every 0.2 s) must have written them
    snap = tmp_path / "snap.mcap"
    snap.write_bytes(p.read_bytes())
    recover(snap, tmp_path / "snap_rec.mcap")
    d, _, t = RecordingReader(tmp_path / "snap_rec.mcap").read_bytes("gps")
    assert t.tolist() == [i * 100_000_000 for i in range(5)] and d.count(b"$GPGGA") == 5
    w.close()


def test_flush_from_another_thread_is_safe(tmp_path: Path) -> None:
    p = tmp_path / "thr.mcap"
    stop = threading.Event()
    with RecordingWriter(p, fsync=False) as w:
        w.add_source("imu", "imu-serial")

        def flusher() -> None:
            while not stop.is_set():
                w.flush()
                time.sleep(0.001)

        th = threading.Thread(target=flusher)
        th.start()
        for i in range(4000):
            w.write_bytes("imu", i.to_bytes(2, "little"), i * 100_000)
        stop.set()
        th.join()
    d, _off, t = RecordingReader(p).read_bytes("imu")
    assert d == b"".join(i.to_bytes(2, "little") for i in range(4000)) and t.size == 4000


_CHILD = r"""
import sys, time
sys.path.insert(0, sys.argv[2])
from daq.recording import RecordingWriter
w = RecordingWriter(sys.argv[1])            # default: flush at least once per second
w.add_source("imu", "imu-serial")
i = 0
print("started", flush=True)
while True:
    w.write_bytes("imu", b"%08d;" % i, time.time_ns())
    i += 1
    time.sleep(0.002)
"""


def test_sigkill_loses_nothing_older_than_one_second(tmp_path: Path) -> None:
    p = tmp_path / "killed.mcap"
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(p), str(ROOT)], stdout=subprocess.PIPE)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == b"started"
        time.sleep(3.0)
        t_kill = time.time_ns()
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.wait(10)
    assert child.returncode == -signal.SIGKILL
    with pytest.raises(HilnavError, match="hilnav log recover"):
        RecordingReader(p)
    rep = recover(p, tmp_path / "rec.mcap")
    assert not rep.finished
    d, _off, t = RecordingReader(tmp_path / "rec.mcap").read_bytes("imu")
    pieces = d.split(b";")[:-1]
    n = len(pieces)
    assert pieces == [b"%08d" % i for i in range(n)]  # an exact prefix, nothing torn
    # everything stamped more than 1 s before the kill is there: the next piece would be
    # younger than 1 s (the writer writes a piece every ~2 ms, so a 1 s loss is ~500 pieces)
    assert t.size == n and int(t[-1]) >= t_kill - NS, (t_kill - int(t[-1])) / 1e9
    assert rep.messages >= 2


def _try_mount_tmpfs(where: Path, size: str) -> bool:
    where.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True
    )
    return r.returncode == 0


def _fill_until_full(p: Path) -> tuple[Exception, list[bytes], int]:
    """Write 1 kB pieces, flushing every 20; return the error, pieces and the count flushed."""
    pieces: list[bytes] = []
    flushed = 0
    w = RecordingWriter(p, compression="none", flush_interval_s=3600)
    w.add_source("imu", "imu-serial")
    rng = np.random.default_rng(3)
    try:
        for i in range(100_000):
            piece = rng.integers(0, 256, 1000, dtype=np.uint8).tobytes()
            w.write_bytes("imu", piece, i * 1_000_000)
            pieces.append(piece)
            if i % 20 == 19:
                w.flush()
                flushed = len(pieces)
    except HilnavError as exc:
        with pytest.raises(HilnavError, match="was stopped: disk full"):
            w.write_bytes("imu", b"x", 10**12)
        return exc, pieces, flushed
    raise AssertionError("the disk never filled")


def test_disk_full_gives_clear_error_and_readable_file(tmp_path: Path) -> None:
    mnt = tmp_path / "small"
    if _try_mount_tmpfs(mnt, "192k"):
        try:
            exc, pieces, flushed = _fill_until_full(mnt / "full.mcap")
            r = RecordingReader(mnt / "full.mcap")  # finished in place by the salvage tail
            d, _, t = r.read_bytes("imu")
        finally:
            subprocess.run(["umount", str(mnt)], check=True)
    else:
        # Stand-in, used only where mounting a tmpfs is not permitted (non-root CI): the
        # writer's single write call fails with ENOSPC after 150 kB, as a full disk would.
        budget = [150_000]
        real = rw._os_write

        def full_disk(fd: int, data: memoryview) -> int:
            if len(data) > budget[0]:
                n = real(fd, data[: budget[0]])
                budget[0] = 0
                if n == 0:
                    raise OSError(errno.ENOSPC, "No space left on device")
                return n
            budget[0] -= len(data)
            return real(fd, data)

        rw._os_write = full_disk
        try:
            exc, pieces, flushed = _fill_until_full(tmp_path / "full.mcap")
            budget[0] = 10**9
        finally:
            rw._os_write = real
        r = RecordingReader(tmp_path / "full.mcap")
        d, _, t = r.read_bytes("imu")
    msg = str(exc)
    assert "disk full" in msg and "full.mcap" in msg and "\n" not in msg
    assert flushed > 0 and len(d) % 1000 == 0
    kept = len(d) // 1000
    assert flushed <= kept <= len(pieces)
    assert d == b"".join(pieces[:kept]) and t.tolist() == [i * 1_000_000 for i in range(kept)]


# ---------------------------------------------------------------------------------- malformed files
def _expect_reader_error(p: Path, pattern: str) -> None:
    with pytest.raises(HilnavError, match=pattern) as ei:
        r = RecordingReader(p)
        for s in r.sources:
            r.read_can(s) if r.sources[s].kind == "can" else r.read_bytes(s)
        for ch in r.truth_channels:
            r.read_truth(ch)
        r.events()
        r.attachments()
    assert "\n" not in str(ei.value)


def test_malformed_files_raise_one_line_errors(tmp_path: Path, full: tuple[Path, dict]) -> None:
    src, _ = full
    good = src.read_bytes()
    rng = np.random.default_rng(7)
    (tmp_path / "random.mcap").write_bytes(rng.integers(0, 256, 5000, dtype=np.uint8).tobytes())
    _expect_reader_error(tmp_path / "random.mcap", "not an MCAP file")
    (tmp_path / "magic.mcap").write_bytes(b"\x89MCAX0\r\n" + good[8:])
    _expect_reader_error(tmp_path / "magic.mcap", "not an MCAP file")
    (tmp_path / "empty.mcap").write_bytes(b"")
    _expect_reader_error(tmp_path / "empty.mcap", "truncated to 0 bytes")
    _expect_reader_error(tmp_path / "missing.mcap", "no such file")
    # a valid MCAP file from someone else
    with open(tmp_path / "other.mcap", "wb") as f:
        w = McapWriter(f)
        w.start("ros2", "x")
        cid = w.register_channel("/chatter", "json", 0)
        w.add_message(cid, 1, b"{}", 1)
        w.finish()
    _expect_reader_error(tmp_path / "other.mcap", "not a hilnav recording")
    # a newer format version
    with RecordingWriter(tmp_path / "v2.mcap") as w2:
        w2._mcap.add_metadata("hilnav", {"format_version": "2"})
    _expect_reader_error(tmp_path / "v2.mcap", "format version 2 is not supported")
    # a flipped byte inside a chunk: CRC error when read, recover skips just that chunk
    bad = bytearray(good)
    bad[len(good) // 3] ^= 0xFF
    (tmp_path / "flip.mcap").write_bytes(bytes(bad))
    _expect_reader_error(tmp_path / "flip.mcap", "corrupt recording|not a hilnav|crc")
    rep = recover(tmp_path / "flip.mcap", tmp_path / "flip_rec.mcap")
    assert rep.bad_chunks >= 1 or rep.stop_reason.startswith("unreadable")
    RecordingReader(tmp_path / "flip_rec.mcap")


def test_recover_skips_a_corrupt_first_chunk_and_restores_its_channel(tmp_path: Path) -> None:
    p = tmp_path / "c.mcap"
    with RecordingWriter(p, compression="none") as w:
        w.add_source("imu", "imu-serial", settings={"profile": "hg1700-ag58"})
        for i in range(6):
            w.write_bytes("imu", b"piece%d;" % i, i * NS)
            w.flush()  # one chunk per piece; the channel record is in the first
    buf = bytearray(p.read_bytes())
    first = buf.index(b"piece0;")
    buf[first] ^= 0x20  # payload byte of the first chunk: its CRC no longer matches
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(buf))
    rep = recover(bad, tmp_path / "fixed.mcap")
    assert rep.bad_chunks == 1 and rep.orphan_messages == 0 and rep.messages == 5
    r = RecordingReader(tmp_path / "fixed.mcap")
    assert r.read_bytes("imu")[0] == b"".join(b"piece%d;" % i for i in range(1, 6))
    assert r.sources["imu"].settings == {"profile": "hg1700-ag58"}


def _record_boundaries(buf: bytes) -> list[int]:
    pos, out = 8, [0, 8]
    while pos + 9 <= len(buf):
        op = buf[pos]
        ln = int.from_bytes(buf[pos + 1 : pos + 9], "little")
        out.append(pos)
        if op == 0x02:
            break
        pos += 9 + ln
        out.append(pos)
    return sorted(set(out))


def test_truncated_at_every_region(tmp_path: Path) -> None:
    p = tmp_path / "multi.mcap"
    sent = []
    with RecordingWriter(p, metadata={"k": "v"}) as w:
        w.add_source("imu", "imu-serial")
        w.attach("a.txt", b"hello", "text/plain")
        for i in range(12):
            piece = b"%06d|" % i
            w.write_bytes("imu", piece, i * NS // 2)
            sent.append(piece)
            if i % 3 == 2:
                w.flush()  # several chunks
    buf = p.read_bytes()
    bounds = _record_boundaries(buf)
    cuts = sorted(
        {c for b in bounds for c in (b - 1, b, b + 1, b + 5) if 0 <= c < len(buf)}
        | set(range(0, len(buf), max(1, len(buf) // 60)))
    )
    prev_n = -1
    for cut in cuts:
        q = tmp_path / "cut.mcap"
        q.write_bytes(buf[:cut])
        with pytest.raises(HilnavError) as ei:
            RecordingReader(q)
        assert "\n" not in str(ei.value)
        try:
            rep = recover(q, tmp_path / "cut_rec.mcap")
        except HilnavError as exc:  # too short to be MCAP at all
            assert cut < 8, (cut, exc)
            continue
        if rep.finished:  # the data section ended (DataEnd) before the cut: nothing lost
            assert rep.intact_bytes <= cut and rep.lost_tail_bytes == 0
        else:
            assert rep.lost_tail_bytes + rep.intact_bytes == cut
        try:
            r = RecordingReader(tmp_path / "cut_rec.mcap")
        except HilnavError as exc:  # cut before the 'hilnav' metadata record survived
            assert "not a hilnav recording" in str(exc) and rep.metadata == 0, cut
            continue
        d = r.read_bytes("imu")[0] if "imu" in r.sources else b""
        got = d.split(b"|")[:-1]
        assert got == [s[:-1] for s in sent[: len(got)]], cut  # a prefix, never garbage
        assert len(got) >= prev_n  # more file, never less data
        prev_n = len(got)
    assert prev_n == len(sent)  # the cut just before the summary keeps everything


def _with_block(p: Path, kind: str, arrays: dict[str, np.ndarray], t: int = 5) -> Path:
    """A finished recording whose one source holds one hand-made block (CRC valid)."""
    with RecordingWriter(p) as w:
        w.add_source("s", kind)
        w._mcap.add_message(w._channels["/raw/s"].channel_id, t, encode_block(arrays), t)
    return p


@pytest.mark.parametrize(
    ("kind", "arrays", "needle"),
    [
        ("gnss-nmea", {"t_ns": np.array([5]), "offset": np.array([0])}, "lacks array\\(s\\) data"),
        (
            "gnss-nmea",
            {"t_ns": np.array([5, 6]), "offset": np.array([0]), "data": np.ones(4, np.uint8)},
            "offset must be 2 integers",
        ),
        (
            "gnss-nmea",
            {"t_ns": np.array([5, 6]), "offset": np.array([0, 9]), "data": np.ones(4, np.uint8)},
            "stay inside the 4 data bytes",
        ),
        (
            "gnss-nmea",
            {"t_ns": np.array([5, 4]), "offset": np.array([0, 1]), "data": np.ones(4, np.uint8)},
            "times go backwards at row 1",
        ),
        (
            "can",
            {
                "t_ns": np.array([5, 6]),
                "arb_id": np.array([1, 2], np.uint32),
                "dlc": np.array([1], np.uint8),
                "flags": np.zeros(2, np.uint8),
                "data": np.zeros((2, 8), np.uint8),
            },
            "dlc do not have the 2 rows",
        ),
        (
            "can",
            {
                "t_ns": np.array([5]),
                "arb_id": np.array([1], np.uint32),
                "dlc": np.array([1], np.uint8),
                "flags": np.zeros(1, np.uint8),
                "data": np.zeros((1, 9), np.uint8),
            },
            "\\(n, 8\\) or \\(n, 64\\)",
        ),
    ],
)
def test_blocks_are_validated_when_read(tmp_path, capsys, kind, arrays, needle):
    """Review issue 3 #5: a block with a valid CRC but no `data` was a KeyError traceback in log info."""
    from hilnav.cli import main

    p = _with_block(tmp_path / "b.mcap", kind, arrays)
    _expect_reader_error(p, f"/raw/s block at t=5 ns: .*{needle}")
    for cmd in (["log", "info", str(p)], ["log", "export", str(p), "-o", str(tmp_path / "x")]):
        assert main(cmd) == 2
        err = capsys.readouterr().err
        assert err.startswith("hilnav: error: ") and "/raw/s block at t=5 ns" in err and err.count("\n") == 1


def test_raw_channel_without_source_record_is_read_from_channel_metadata_and_fd_widths_mix(tmp_path):
    from daq.recording_format import CAN_FD, META_SOURCE_PREFIX

    p = tmp_path / "c.mcap"
    fd = np.zeros((1, 64), np.uint8)
    fd[0] = np.arange(64)
    with RecordingWriter(p) as w:
        w.add_source("c", "can", settings={"bitrate": 500000})
        w.write_can("c", [1, 2], [0x10, 0x11], [2, 8], np.full((2, 8), 3, np.uint8))
        w.flush()
        w.write_can("c", [100], [0x12], [64], fd, [CAN_FD])
    r = RecordingReader(p)
    c = r.read_can("c")
    assert c["data"].shape == (3, 64) and bytes(c["data"][2]) == bytes(range(64))
    assert not c["data"][:2, 8:].any() and c["dlc"].tolist() == [2, 8, 64]
    assert [b.arrays["data"].shape[1] for b in r.iter_blocks("c")] == [8, 64]
    # the same blocks on a channel with no hilnav.source.c record: the channel's metadata names it
    assert META_SOURCE_PREFIX + "c" in r.metadata
    with RecordingWriter(tmp_path / "bare.mcap") as w:
        cid = w._mcap.register_channel(
            "/raw/c",
            "hilnav.block",
            0,
            {"hilnav.block": "can", "hilnav.source": "c", "hilnav.kind": "can", "hilnav.settings": "{}"},
        )
        for _, t, d in r.iter_messages(["/raw/c"]):
            w._mcap.add_message(cid, t, d, t)
    r3 = RecordingReader(tmp_path / "bare.mcap")
    assert r3.sources["c"].kind == "can" and np.array_equal(r3.read_can("c")["data"], c["data"])


def test_a_directory_is_not_called_missing(tmp_path):
    _expect_reader_error(tmp_path, "is a directory")
