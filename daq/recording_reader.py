"""RecordingReader: reads a finished hilnav recording (written or recovered) into numpy arrays.

Blocks are decoded to arrays that view the MCAP message bytes; whole-source reads
concatenate them. A file that is not MCAP, not a hilnav recording, of a newer format
version, unfinished (writer killed: no footer) or corrupt raises :class:`HilnavError` with a
one-line message (for unfinished files: run ``hilnav log recover``).
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import json
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import SeekingReader
from mcap.records import Channel, Schema
from mcap.stream_reader import StreamReader

from daq.recording_format import (
    DECODED_PREFIX,
    EVENTS_TOPIC,
    FORMAT_VERSION,
    META_HILNAV,
    META_SOURCE_PREFIX,
    RAW_PREFIX,
    TRUTH_PREFIX,
    decode_block,
)
from nav.exceptions import HilnavError

_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class SourceInfo:
    """A wire source: kind (imu-serial, can, gnss-…), settings as written, MCAP topic."""

    kind: str
    settings: dict
    topic: str = ""


@dataclass(frozen=True)
class Event:
    """A recording event: time (ns), source name, kind (e.g. "source-lost"), free text."""

    t_ns: int
    source: str
    kind: str
    text: str


@dataclass(frozen=True)
class Block:
    """One stored block: ``arrays`` has ``t_ns`` (int64 ns) and the block's columns.

    block: "bytes" (offset int64 into data uint8), "can" (arb_id, dlc, flags, data (N, 8)) or
    "arrays" (truth columns).
    """

    source: str
    block: str
    arrays: dict[str, np.ndarray]

    @property
    def t_ns(self) -> np.ndarray:
        return self.arrays["t_ns"]

    @property
    def data(self) -> bytes:
        """Raw bytes of a bytes block (CAN: the (N, 8) payload array flattened)."""
        return self.arrays["data"].tobytes()

    @property
    def offsets(self) -> np.ndarray:
        return self.arrays["offset"]


@contextlib.contextmanager
def _mcap_errors(path: Path) -> Iterator[None]:
    """Turn anything the mcap library or a decompressor raises on a damaged file into one line."""
    try:
        yield
    except HilnavError:
        raise
    except Exception as exc:  # file-decoding boundary: mcap, zstd, lz4, struct all raise their own
        raise HilnavError(
            f"{path}: corrupt recording ({type(exc).__name__}: {exc}); try `hilnav log recover {path}`"
        ) from None


def check_mcap_file(path: Path) -> int:
    """Size of ``path`` after checking it is an MCAP file that was finished; else HilnavError."""
    if path.is_dir():
        raise HilnavError(f"{path}: is a directory, not a recording file")
    if not path.is_file():
        raise HilnavError(f"{path}: no such file")
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(8)
        if head != _MAGIC[: len(head)] or len(head) < 8:
            if len(head) < 8 and head == _MAGIC[: len(head)]:
                raise HilnavError(f"{path}: truncated to {size} bytes, not even an MCAP header")
            raise HilnavError(f"{path}: not an MCAP file (bad magic at offset 0)")
        f.seek(max(size - 8, 0))
        tail = f.read(8)
    if size < 8 + 9 + 8 + 29 or tail != _MAGIC:
        raise HilnavError(
            f"{path}: recording is not finished (no MCAP footer: the writer was killed or "
            f"the file was cut); run `hilnav log recover {path}`"
        )
    return size


_REQUIRED = {
    "bytes": ("t_ns", "offset", "data"),
    "can": ("t_ns", "arb_id", "dlc", "flags", "data"),
    "arrays": ("t_ns",),
}


def check_block(blk: dict[str, np.ndarray], block: str, where: str) -> dict[str, np.ndarray]:
    """Validate one decoded block (vectorised); HilnavError naming ``where`` (file, topic, block time).

    Required arrays for the block kind, one row count, integer times that never go backwards;
    bytes: offsets start at 0, strictly increase and stay inside ``data``; can: ``data`` (n, 8) or
    (n, 64); a CAN block without ``hw_t_ns`` (older writers) gets −1.
    """
    missing = [k for k in _REQUIRED.get(block, ("t_ns",)) if k not in blk]
    if missing:
        raise HilnavError(f"{where}: {block} block lacks array(s) {', '.join(missing)}")
    t = blk["t_ns"]
    n = t.shape[0] if t.ndim == 1 else -1
    if t.ndim != 1 or t.dtype.kind not in "iu":
        raise HilnavError(f"{where}: t_ns must be a 1-D integer array (got {t.dtype} {t.shape})")
    if n > 1 and bool((t[1:] < t[:-1]).any()):
        i = int(np.argmax(t[1:] < t[:-1])) + 1
        raise HilnavError(f"{where}: times go backwards at row {i} ({int(t[i - 1])} → {int(t[i])} ns)")
    if block == "bytes":
        off, data = blk["offset"], blk["data"]
        if off.shape != (n,) or off.dtype.kind not in "iu" or data.ndim != 1:
            raise HilnavError(
                f"{where}: offset must be {n} integers and data 1-D (got {off.shape}, {data.shape})"
            )
        if n and (int(off[0]) != 0 or bool((np.diff(off) <= 0).any()) or int(off[-1]) >= data.size):
            raise HilnavError(
                f"{where}: piece offsets must start at 0, strictly increase and stay inside the "
                f"{data.size} data bytes"
            )
        return blk
    lens = {k: v.shape[0] if v.ndim else -1 for k, v in blk.items()}
    bad = sorted(k for k, m in lens.items() if m != n)
    if bad:
        raise HilnavError(f"{where}: array(s) {', '.join(bad)} do not have the {n} rows of t_ns")
    if block == "can":
        d = blk["data"]
        if d.ndim != 2 or d.shape[1] not in (8, 64):
            raise HilnavError(f"{where}: CAN data must be (n, 8) or (n, 64) bytes (got {d.shape})")
        if "hw_t_ns" not in blk:
            blk = {**blk, "hw_t_ns": np.full(n, -1, np.int64)}
    return blk


def _trim(blk: dict[str, np.ndarray], block: str, start_ns: int | None, end_ns: int | None) -> dict | None:
    t = blk["t_ns"]
    i0 = 0 if start_ns is None else int(np.searchsorted(t, start_ns, "left"))
    i1 = t.size if end_ns is None else int(np.searchsorted(t, end_ns, "left"))
    if i0 == 0 and i1 == t.size:
        return blk
    if i1 <= i0:
        return None
    if block == "bytes":
        off = blk["offset"]
        b0 = int(off[i0])
        b1 = int(off[i1]) if i1 < t.size else blk["data"].size
        return {"t_ns": t[i0:i1], "offset": off[i0:i1] - b0, "data": blk["data"][b0:b1]}
    return {k: v[i0:i1] for k, v in blk.items()}


class RecordingReader:
    """Read a finished hilnav recording (see docs/recording-format.md)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.size = check_mcap_file(self.path)
        with open(self.path, "rb") as f, _mcap_errors(self.path):
            r = SeekingReader(f, validate_crcs=True)
            self.header = r.get_header()
            summary = r.get_summary()
            meta: dict[str, dict[str, str]] = {}
            for m in r.iter_metadata():
                meta.setdefault(m.name, {}).update(m.metadata)
            if summary is not None:
                self._channels: dict[int, Channel] = dict(summary.channels)
                self.schemas: dict[int, Schema] = dict(summary.schemas)
                self.statistics = summary.statistics
            else:  # summary-less file (e.g. closed after a disk-full error): scan once
                f.seek(0)
                self._channels, self.schemas = {}, {}
                for rec in StreamReader(f, validate_crcs=True).records:
                    if isinstance(rec, Channel):
                        self._channels[rec.id] = rec
                    elif isinstance(rec, Schema):
                        self.schemas[rec.id] = rec
                self.statistics = None
            self.attachment_info: dict[str, tuple[str, int]] = {}
            if summary is not None:
                self.attachment_info = {
                    a.name: (a.media_type, a.data_size) for a in summary.attachment_indexes
                }
            else:
                self.attachment_info = {a.name: (a.media_type, len(a.data)) for a in r.iter_attachments()}
        self.metadata = meta
        hil = meta.get(META_HILNAV)
        if hil is None:
            raise HilnavError(
                f"{self.path}: an MCAP file but not a hilnav recording (no '{META_HILNAV}' metadata record)"
            )
        try:
            self.format_version = int(hil.get("format_version", ""))
        except ValueError:
            raise HilnavError(
                f"{self.path}: metadata 'hilnav' key 'format_version' is "
                f"{hil.get('format_version')!r}, not an integer"
            ) from None
        if self.format_version > FORMAT_VERSION or self.format_version < 1:
            raise HilnavError(
                f"{self.path}: recording format version {self.format_version} is not supported "
                f"(this hilnav reads 1..{FORMAT_VERSION}); upgrade hilnav"
            )
        self.block_max_span_ns = int(hil.get("block_max_span_ns", "0") or 0)
        self.sources: dict[str, SourceInfo] = {}
        for name, rec in meta.items():
            if name.startswith(META_SOURCE_PREFIX):
                try:
                    settings = json.loads(rec.get("settings_json", "{}"))
                except json.JSONDecodeError:
                    raise HilnavError(
                        f"{self.path}: metadata {name!r} key 'settings_json' is not JSON"
                    ) from None
                src = name[len(META_SOURCE_PREFIX) :]
                self.sources[src] = SourceInfo(
                    rec.get("kind", ""), settings, rec.get("topic", RAW_PREFIX + src)
                )
        self.topics: dict[str, Channel] = {c.topic: c for c in self._channels.values()}
        for topic, ch in self.topics.items():  # raw channels without a hilnav.source.* record
            src = topic[len(RAW_PREFIX) :]
            if topic.startswith(RAW_PREFIX) and src not in self.sources:
                try:
                    settings = json.loads(ch.metadata.get("hilnav.settings", "{}") or "{}")
                except json.JSONDecodeError:
                    settings = {}
                kind = ch.metadata.get("hilnav.kind", "")
                if not kind:
                    kind = "can" if ch.metadata.get("hilnav.block") == "can" else ""
                self.sources[ch.metadata.get("hilnav.source", src) or src] = SourceInfo(kind, settings, topic)
        self.truth_channels = sorted(
            t[len(TRUTH_PREFIX) :] for t in self.topics if t.startswith(TRUTH_PREFIX)
        )
        self.decoded_channels = sorted(
            t[len(DECODED_PREFIX) :] for t in self.topics if t.startswith(DECODED_PREFIX)
        )

    # ------------------------------------------------------------------ low level
    def message_count(self, topic: str) -> int | None:
        """Number of MCAP messages on a topic (from the summary; None if the file has none)."""
        ch = self.topics.get(topic)
        if ch is None or self.statistics is None:
            return None if ch is not None else 0
        return int(self.statistics.channel_message_counts.get(ch.id, 0))

    def iter_messages(
        self,
        topics: Iterable[str],
        start_ns: int | None = None,
        end_ns: int | None = None,
        ordered: bool = True,
    ) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log_time ns, data) for the given topics: in log-time order, or in file order."""
        topics = [t for t in topics if t in self.topics]
        if not topics:
            return
        kw: dict[str, Any] = {}
        if start_ns is not None:
            kw["starting_at"] = max(int(start_ns), 0)
        if end_ns is not None:
            kw["ending_before"] = max(int(end_ns), 0)
        with open(self.path, "rb") as f, _mcap_errors(self.path):
            r = SeekingReader(f, validate_crcs=True)
            for _schema, channel, msg in r.iter_messages(topics=topics, log_time_order=ordered, **kw):
                yield channel.topic, msg.log_time, msg.data

    def _topic(self, name: str, prefix: str, what: str) -> str:
        topic = prefix + name
        if topic not in self.topics:
            known = sorted(t[len(prefix) :] for t in self.topics if t.startswith(prefix))
            if prefix == RAW_PREFIX and name in self.sources:
                return topic  # declared but never written: empty
            raise HilnavError(f"{self.path}: no {what} {name!r} (known: {', '.join(known) or 'none'})")
        return topic

    def block_kind(self, topic: str) -> str:
        """"bytes", "can" or "arrays": from the channel's metadata, else the source kind or topic."""
        ch = self.topics.get(topic)
        kind = ch.metadata.get("hilnav.block", "") if ch is not None else ""
        if kind in _REQUIRED:
            return kind
        if topic.startswith(TRUTH_PREFIX):
            return "arrays"
        name = topic[len(RAW_PREFIX) :]
        return "can" if self.sources.get(name, SourceInfo("", {})).kind == "can" else "bytes"

    def _decode(self, topic: str, kind: str, t: int, d: bytes) -> dict[str, np.ndarray]:
        where = f"{self.path} {topic} block at t={t} ns"
        return check_block(decode_block(d, where), kind, where)

    def _blocks(self, topic: str) -> list[dict[str, np.ndarray]]:
        kind = self.block_kind(topic)
        return [self._decode(topic, kind, t, d) for _, t, d in self.iter_messages([topic], ordered=False)]

    # ------------------------------------------------------------------ whole-channel reads
    def read_bytes(self, source: str) -> tuple[bytes, np.ndarray, np.ndarray]:
        """All raw bytes of a serial/GNSS source, with start offset and time (ns) of each stored piece."""
        topic = self._topic(source, RAW_PREFIX, "source")
        if source in self.sources and self.sources[source].kind == "can":
            raise HilnavError(f"{self.path}: source {source!r} is CAN; use read_can")
        blocks = self._blocks(topic)
        if not blocks:
            return b"", np.zeros(0, np.int64), np.zeros(0, np.int64)
        sizes = np.array([b["data"].size for b in blocks], np.int64)
        base = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        offs = np.concatenate([b["offset"] + o for b, o in zip(blocks, base, strict=True)])
        t = np.concatenate([b["t_ns"] for b in blocks])
        return b"".join(b["data"] for b in blocks), offs, t

    def _concat(
        self, blocks: list[dict[str, np.ndarray]], empty: dict[str, np.ndarray]
    ) -> dict[str, np.ndarray]:
        if not blocks:
            return empty
        keys = [k for k in blocks[0] if all(k in b for b in blocks)]
        out = {}
        for k in keys:
            parts = [b[k] for b in blocks]
            if k == "data" and parts[0].ndim == 2:  # CAN: blocks with FD frames are 64 bytes wide
                w = max(p.shape[1] for p in parts)
                parts = [p if p.shape[1] == w else np.pad(p, ((0, 0), (0, w - p.shape[1]))) for p in parts]
            out[k] = np.concatenate(parts)
        return out

    def read_can(self, source: str) -> dict[str, np.ndarray]:
        """CAN frames: t_ns int64, arb_id uint32, dlc uint8, data (N, 8) uint8 — (N, 64) when the source
        holds CAN FD frames over 8 bytes (flags bit4; dlc = byte length) — flags uint8, hw_t_ns int64."""
        topic = self._topic(source, RAW_PREFIX, "source")
        if source in self.sources and self.sources[source].kind != "can":
            raise HilnavError(
                f"{self.path}: source {source!r} is {self.sources[source].kind}; use read_bytes"
            )
        empty = {
            "t_ns": np.zeros(0, np.int64),
            "arb_id": np.zeros(0, np.uint32),
            "dlc": np.zeros(0, np.uint8),
            "flags": np.zeros(0, np.uint8),
            "hw_t_ns": np.zeros(0, np.int64),
            "data": np.zeros((0, 8), np.uint8),
        }
        return self._concat(self._blocks(topic), empty)

    def read_truth(self, channel: str) -> dict[str, np.ndarray]:
        """Truth arrays of a channel (leading dim N), including t_ns (int64 ns)."""
        return self._concat(
            self._blocks(self._topic(channel, TRUTH_PREFIX, "truth channel")), {"t_ns": np.zeros(0, np.int64)}
        )

    def decoded_schema(self, name: str) -> tuple[str, dict]:
        """Schema name and JSON schema of a viewing channel /decoded/<name>."""
        ch = self.topics[self._topic(name, DECODED_PREFIX, "decoded channel")]
        sc = self.schemas.get(ch.schema_id)
        if sc is None:
            return "", {}
        try:
            return sc.name, json.loads(sc.data)
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise HilnavError(f"{self.path}: schema {sc.name!r} of /decoded/{name} is not JSON") from None

    def read_decoded(self, name: str) -> tuple[np.ndarray, list[dict]]:
        """Times (ns) and JSON messages of a viewing channel /decoded/<name>."""
        topic = self._topic(name, DECODED_PREFIX, "decoded channel")
        ts, msgs = [], []
        for _, t, d in self.iter_messages([topic]):
            ts.append(t)
            msgs.append(json.loads(d))
        return np.array(ts, np.int64), msgs

    def iter_blocks(
        self,
        source: str | Iterable[str] | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[Block]:
        """Blocks of one source, several, or all raw sources (None), in time order, rows in [start, end)."""
        if source is None:
            names = list(self.sources)
        elif isinstance(source, str):
            names = [source]
        else:
            names = list(source)
        topics = {self._topic(n, RAW_PREFIX, "source"): n for n in names}
        kinds = {t: self.block_kind(t) for t in topics}
        first = None if start_ns is None else int(start_ns) - max(self.block_max_span_ns, 0)
        if start_ns is not None and self.block_max_span_ns <= 0:
            first = None
        # blocks that began before start_ns are trimmed, so their first time moves later:
        # hold them in a heap and merge, keeping the yielded blocks ordered by first time
        held: list[tuple[int, int, Block]] = []
        tie = itertools.count()
        for topic, t, d in self.iter_messages(topics, first, end_ns):
            while held and held[0][0] <= t:
                yield heapq.heappop(held)[2]
            blk = _trim(self._decode(topic, kinds[topic], t, d), kinds[topic], start_ns, end_ns)
            if blk is None:
                continue
            b = Block(topics[topic], kinds[topic], blk)
            t0 = int(blk["t_ns"][0])
            if t0 != t:
                heapq.heappush(held, (t0, next(tie), b))
            else:
                yield b
        while held:
            yield heapq.heappop(held)[2]

    def events(self) -> list[Event]:
        """Recording events in time order."""
        out = []
        for _, t, d in self.iter_messages([EVENTS_TOPIC]):
            m = json.loads(d)
            out.append(
                Event(
                    t,
                    str(m.get("source", m.get("name", ""))),
                    str(m.get("kind", "")),
                    str(m.get("text", m.get("message", ""))),
                )
            )
        return out

    def attachments(self) -> dict[str, bytes]:
        """Attachments, name → bytes."""
        with open(self.path, "rb") as f, _mcap_errors(self.path):
            return {a.name: a.data for a in SeekingReader(f, validate_crcs=True).iter_attachments()}
