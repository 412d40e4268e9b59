"""daq.mcap_writer against its oracle, mcap's own Writer: the same calls give the same bytes."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from daq.mcap_writer import McapWriter
from nav.exceptions import HilnavError


class _Buf:
    def __init__(self) -> None:
        self.b = bytearray()

    def write(self, d: bytes | bytearray | memoryview) -> int:
        self.b += d
        return len(d)

    def tell(self) -> int:
        return len(self.b)

    def flush(self) -> None:
        pass


def _calls(w: Writer | McapWriter, rng: np.random.Generator) -> None:
    w.start(profile="hilnav", library="test")
    w.add_metadata("hilnav", {"format_version": "1"})
    raw = w.register_channel("/raw/imu", "hilnav.block", 0, {"hilnav.block": "bytes"})
    sid = w.register_schema("foxglove.Log", "jsonschema", b'{"title": "Log"}')
    ev = w.register_channel("/events", "json", sid)
    t = 0
    for i in range(2500):
        t += int(rng.integers(0, 2_000_000))  # non-decreasing, with repeats allowed
        size = int(rng.integers(0, 900))
        w.add_message(raw if i % 4 else ev, t, rng.bytes(size), t, i)
        if i == 1200:
            w.flush()  # a chunk closed early (the logger's periodic flush)
            w.add_attachment(5, 6, "scene/x.toml", "application/toml", b"[scene]\n" * 20)
            w.add_metadata("recording", {"seed": "1"})
    w.register_channel("/late", "json", 0)  # registered after the last message
    w.finish()


@pytest.mark.parametrize(("ours", "theirs"), [("none", CompressionType.NONE), ("lz4", CompressionType.LZ4),
                                              ("zstd", CompressionType.ZSTD)])
def test_same_bytes_as_the_mcap_library(ours: str, theirs: CompressionType) -> None:
    a, b = _Buf(), _Buf()
    _calls(Writer(a, chunk_size=64_000, compression=theirs), np.random.default_rng(7))
    _calls(McapWriter(b, chunk_size=64_000, compression=ours), np.random.default_rng(7))
    assert len(a.b) > 100_000
    assert bytes(b.b) == bytes(a.b)


def test_payload_given_as_parts_reads_back_whole(tmp_path) -> None:
    out = _Buf()
    w = McapWriter(out, chunk_size=1000)
    w.start("hilnav", "test")
    c = w.register_channel("/x", "hilnav.block", 0)
    payloads = [bytes([i]) * (i * 37 % 500) for i in range(60)]
    for i, p in enumerate(payloads):
        w.add_message(c, i, [p[: len(p) // 2], memoryview(p)[len(p) // 2 :]], i)
    w.finish()
    path = tmp_path / "x.mcap"
    path.write_bytes(out.b)
    with open(path, "rb") as f:
        got = [m.data for _, _, m in make_reader(f).iter_messages()]
        f.seek(0)
        summary = make_reader(f).get_summary()
    assert got == payloads
    assert summary is not None and summary.statistics.chunk_count > 10  # many small chunks, all indexed
    assert summary.statistics.message_count == 60


def test_unknown_compression_is_refused() -> None:
    with pytest.raises(HilnavError, match="allowed: none, lz4, zstd"):
        McapWriter(_Buf(), compression="gzip")


def test_cut_blocks_ends_the_pending_block_without_losing_rows(tmp_path) -> None:
    from daq.recording import RecordingReader, RecordingWriter

    path = tmp_path / "r.mcap"
    t = np.arange(3000, dtype=np.int64) * 10_000_000  # 100 Hz, 30 s
    x = np.random.default_rng(2).normal(size=(3000, 3))
    with RecordingWriter(path, block_s=10.0, fsync=False) as w:
        for a, b in ((0, 1000), (1000, 1500), (1500, 3000)):
            w.write_truth("tr", t[a:b], x_m=x[a:b])
            w.cut_blocks()  # after 10 s, 15 s, 30 s
    got = RecordingReader(path).read_truth("tr")
    assert np.array_equal(got["t_ns"], t) and np.array_equal(got["x_m"], x)
    with open(path, "rb") as f:
        blocks = [m.log_time for _, _, m in make_reader(f).iter_messages()]
    assert blocks == [0, 10 * 10**9, 15 * 10**9, 25 * 10**9]  # cut at 10 and 15 s, then 10 s blocks
