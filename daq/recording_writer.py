"""RecordingWriter: writes a hilnav recording (MCAP, format version 1; docs/recording-format.md).

Wire data and truth are buffered per channel and stored as *blocks* (one MCAP message holds
many frames/reads plus an int64 time and offset per piece), cut so that a block never spans
more than ``block_s`` seconds of its own time stamps. The MCAP writer renders into an
in-memory sink; daq.recording_file alone writes the file descriptor, so it always knows the last
offset that ends on a complete record. ``flush()`` (called by the logger about once a second,
and automatically by any ``write_*`` once ``flush_interval_s`` of wall time has passed)
emits every pending block, closes the MCAP chunk, writes it and fsyncs: a writer killed
afterwards loses nothing older than that flush (``hilnav log recover``). A background thread
also flushes every ``flush_interval_s / 2`` while there is unflushed data, so a killed writer
loses at most the last ``flush_interval_s``. A write error such
as a full disk (ENOSPC) truncates the file back to its last complete record, appends a
minimal MCAP tail (DataEnd, Footer, magic) so the file stays readable as it is, and raises
:class:`HilnavError`.

All times are integer nanoseconds (receive time for logged data, scheduled send time for
rendered data) and must be ≥ 0 and non-decreasing per channel.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import re
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import LIBRARY_IDENTIFIER

from daq import foxglove
from daq.mcap_writer import COMPRESSIONS, McapWriter
from daq.recording_file import RecordingFile
from daq.recording_format import (
    BLOCK_ENCODING,
    CAN_EXTENDED,
    CAN_FD,
    CAN_FD_LENGTHS,
    DECODED_PREFIX,
    EVENTS_TOPIC,
    FORMAT_VERSION,
    META_HILNAV,
    META_RECORDING,
    META_SOURCE_PREFIX,
    PROFILE,
    RAW_PREFIX,
    SOURCE_KINDS,
    TRUTH_PREFIX,
    BlockRows,
)
from nav.exceptions import HilnavError

try:
    _VERSION = version("hilnav")
except PackageNotFoundError:  # source tree without installation
    _VERSION = "0.0.0+src"

_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}$")
_ARRAY_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,63}$")
_EVENT_LEVELS = {
    "disk-full": 4,
    "write-error": 4,
    "source-lost": 3,
    "checksum-error-burst": 3,
    "decode-errors": 3,
    "bus-errors": 3,
    "frames-dropped": 3,
    "write-refused": 3,
}


@dataclass
class _Channel:
    """Pending rows of one block channel (a raw source or a truth channel)."""

    name: str
    topic: str
    block: str  # "bytes" | "can" | "arrays"
    channel_id: int
    spec: dict[str, tuple[str, tuple[int, ...]]] | None = None  # arrays: dtype str, trailing shape
    t: list[np.ndarray] = field(default_factory=list)
    cols: dict[str, list[np.ndarray]] = field(default_factory=dict)
    data: list[bytes] = field(default_factory=list)
    nbytes: int = 0
    first_t: int | None = None
    last_t: int = -1
    seq: int = 0

    def clear(self) -> None:
        self.t, self.cols, self.data, self.nbytes, self.first_t = [], {}, [], 0, None


def _int_array(x: Any, name: str, where: str) -> np.ndarray:
    a = np.asarray(x)
    if a.ndim != 1 or not (np.issubdtype(a.dtype, np.integer) or a.size == 0):
        raise HilnavError(
            f"{where}: {name} must be a 1-D integer array (got dtype {a.dtype}, shape {a.shape})"
        )
    return a.astype(np.int64, copy=False)


def _check_times(t: np.ndarray, last: int, where: str) -> None:
    if t.size == 0:
        return
    if t[0] < 0:
        raise HilnavError(f"{where}: t_ns must be >= 0 (index 0 is {int(t[0])})")
    if t[0] < last:
        raise HilnavError(f"{where}: t_ns goes backwards ({int(t[0])} after {last} ns)")
    if t.size > 1 and (t[1:] < t[:-1]).any():  # (a bool per row, not an int64 diff, when all is well)
        i = int(np.argmin(np.diff(t))) + 1
        raise HilnavError(f"{where}: t_ns must be non-decreasing (index {i}: {int(t[i])} < {int(t[i - 1])})")


def _str_dict(values: dict, where: str) -> dict[str, str]:
    if not isinstance(values, dict):
        raise HilnavError(f"{where}: metadata must be a dict of str -> str")
    for k, v in values.items():
        if not isinstance(k, str) or not isinstance(v, str):
            raise HilnavError(f"{where}: metadata key {k!r} must map str -> str (got {type(v).__name__})")
    return dict(values)


class RecordingWriter:
    """Write one recording; see the module docstring and docs/recording-format.md.

    path: output file (created/truncated). metadata: str→str stored as the "recording" record.
    flush_interval_s: automatic flush period (wall clock) checked on every write_*.
    block_s: maximum time span of one block, s. compression: "lz4" (fast), "zstd" (smaller) or "none".
    fsync: fsync the file at each flush (durability against power loss, not only process death).
    autoflush: a daemon thread flushes pending data every flush_interval_s / 2, so nothing older
    than flush_interval_s is only in memory even when writes stop (a quiet source).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        metadata: dict[str, str] | None = None,
        flush_interval_s: float = 1.0,
        block_s: float = 1.0,
        compression: str = "lz4",
        chunk_size: int = 1 << 20,
        max_block_bytes: int = 1 << 20,
        fsync: bool = True,
        autoflush: bool = True,
    ) -> None:
        self.path = Path(path)
        if compression not in COMPRESSIONS:
            raise HilnavError(f"compression {compression!r} unknown (allowed: {', '.join(COMPRESSIONS)})")
        if not flush_interval_s > 0 or not block_s > 0:
            raise HilnavError("flush_interval_s and block_s must be > 0")
        meta = _str_dict(metadata, f"{self.path}: metadata") if metadata else None
        self._lock = threading.RLock()
        self._flush_interval = float(flush_interval_s)
        self._block_ns = round(block_s * 1e9)
        self._max_block_bytes = int(max_block_bytes)
        self._fsync = fsync
        self._closed = False
        self._file = RecordingFile(self.path)
        self._emitted_t_ns = -1
        self._mcap = McapWriter(self._file.sink, chunk_size=chunk_size, compression=compression)
        self._mcap.start(profile=PROFILE, library=f"hilnav {_VERSION}; {LIBRARY_IDENTIFIER}")
        self._mcap.add_metadata(
            META_HILNAV,
            {
                "format_version": str(FORMAT_VERSION),
                "software": f"hilnav {_VERSION}",
                "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                "block_max_span_ns": str(self._block_ns),
                "time_unit": "ns",
            },
        )
        if meta:
            self._mcap.add_metadata(META_RECORDING, meta)
        self._channels: dict[str, _Channel] = {}  # key: topic
        self._sources: dict[str, str] = {}  # name -> kind
        self._json_channels: dict[str, int] = {}  # topic -> channel id
        self._schemas: dict[str, int] = {}
        self._file.drain()
        self._last_flush = time.monotonic()
        self._dirty = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if autoflush:
            self._thread = threading.Thread(
                target=self._autoflush_loop, name=f"flush {self.path.name}", daemon=True
            )
            self._thread.start()

    # ------------------------------------------------------------------ context manager
    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        if not self._closed and self._file.broken is None:
            self.close()

    # ------------------------------------------------------------------ sources & metadata
    def add_source(self, name: str, kind: str, *, settings: dict | None = None) -> None:
        """Declare a wire source (kind in SOURCE_KINDS); settings (JSON-able) go to metadata."""
        with self._lock:
            self._check_open()
            if not isinstance(name, str) or not _NAME_RE.match(name):
                raise HilnavError(f"source name {name!r} invalid (letters, digits, _ . -; at most 64)")
            if name in self._sources:
                raise HilnavError(f"source {name!r} added twice")
            if kind not in SOURCE_KINDS:
                raise HilnavError(
                    f"source {name!r}: kind {kind!r} unknown (allowed: {', '.join(SOURCE_KINDS)})"
                )
            try:
                settings_json = json.dumps(settings or {}, sort_keys=True)
            except (TypeError, ValueError) as exc:
                raise HilnavError(f"source {name!r}: settings not JSON-serialisable ({exc})") from None
            topic = RAW_PREFIX + name
            block = "can" if kind == "can" else "bytes"
            cid = self._mcap.register_channel(
                topic,
                BLOCK_ENCODING,
                0,
                {
                    "hilnav.block": block,
                    "hilnav.source": name,
                    "hilnav.kind": kind,
                    "hilnav.settings": settings_json,
                },
            )
            self._channels[topic] = _Channel(name, topic, block, cid)
            self._sources[name] = kind
            self._mcap.add_metadata(
                META_SOURCE_PREFIX + name,
                {
                    "kind": kind,
                    "topic": topic,
                    "block": block,
                    "settings_json": settings_json,
                    "channel_id": str(cid),
                },
            )
            self._file.drain()

    def set_metadata(self, name: str, values: dict[str, str]) -> None:
        """Add a metadata record (str→str); names starting with "hilnav" are reserved."""
        with self._lock:
            self._check_open()
            if not isinstance(name, str) or not name or name.startswith("hilnav"):
                raise HilnavError(f"metadata name {name!r} invalid (non-empty, not starting with 'hilnav')")
            self._mcap.add_metadata(name, _str_dict(values, f"metadata {name!r}"))
            self._file.drain()

    def _add_metadata_record(self, name: str, values: dict[str, str]) -> None:
        """Any metadata record, reserved names included (copying tools: view, recover)."""
        with self._lock:
            self._check_open()
            self._mcap.add_metadata(str(name), _str_dict(values, f"metadata {name!r}"))
            self._file.drain()

    def attach(self, name: str, data: bytes, media_type: str) -> None:
        """Store a file (scene, error model) as an MCAP attachment."""
        with self._lock:
            self._check_open()
            if not isinstance(data, bytes | bytearray | memoryview):
                raise HilnavError(f"attachment {name!r}: data must be bytes")
            now = time.time_ns()
            self._mcap.add_attachment(
                create_time=now, log_time=now, name=str(name), media_type=str(media_type), data=bytes(data)
            )
            self._file.drain()

    # ------------------------------------------------------------------ wire data
    def _source(self, source: str, block: str, where: str) -> _Channel:
        self._check_open()
        ch = self._channels.get(RAW_PREFIX + source) if isinstance(source, str) else None
        if ch is None:
            raise HilnavError(
                f"{where}: source {source!r} not added (known: {', '.join(self._sources) or 'none'})"
            )
        if ch.block != block:
            raise HilnavError(
                f"{where}: source {source!r} is of kind {self._sources[source]!r}, "
                f"which takes {'write_can' if ch.block == 'can' else 'write_bytes/write_frames'}"
            )
        return ch

    def write_bytes(self, source: str, data: bytes, t_ns: int) -> None:
        """Store one serial read as it arrived; t_ns = receive time (int ns)."""
        with self._lock:
            ch = self._source(source, "bytes", "write_bytes")
            if not isinstance(data, bytes | bytearray | memoryview):
                raise HilnavError(f"write_bytes({source!r}): data must be bytes, not {type(data).__name__}")
            if not isinstance(t_ns, int | np.integer):
                raise HilnavError(
                    f"write_bytes({source!r}): t_ns must be an int (ns), not {type(t_ns).__name__}"
                )
            t = int(t_ns)
            if t < 0 or t < ch.last_t:
                raise HilnavError(
                    f"write_bytes({source!r}): t_ns {t} must be >= 0 and >= the previous {ch.last_t}"
                )
            if len(data) == 0:
                return
            self._append(
                ch, np.array([t], np.int64), {"offset": np.array([ch.nbytes], np.int64)}, bytes(data)
            )
            self._after_write(ch)

    def write_frames(self, source: str, data: bytes, offsets: np.ndarray, t_ns: np.ndarray) -> None:
        """Store a block of scheduled frames: offsets = start of each frame in data, t_ns per frame
        (kept by reference until written: do not modify it afterwards)."""
        with self._lock:
            where = f"write_frames({source!r})"
            ch = self._source(source, "bytes", where)
            if not isinstance(data, bytes | bytearray | memoryview):
                raise HilnavError(f"{where}: data must be bytes")
            off = _int_array(offsets, "offsets", where)
            t = _int_array(t_ns, "t_ns", where)
            if off.size != t.size:
                raise HilnavError(f"{where}: offsets ({off.size}) and t_ns ({t.size}) differ in length")
            if off.size == 0:
                if len(data):
                    raise HilnavError(f"{where}: {len(data)} bytes but no frame offsets")
                return
            if off[0] != 0:
                raise HilnavError(f"{where}: offsets[0] must be 0 (got {int(off[0])})")
            if off.size > 1 and (off[1:] <= off[:-1]).any():
                raise HilnavError(
                    f"{where}: offsets must be strictly increasing (index {int(np.argmin(np.diff(off))) + 1})"
                )
            if off[-1] >= len(data):
                raise HilnavError(
                    f"{where}: last offset {int(off[-1])} is not inside data ({len(data)} bytes)"
                )
            _check_times(t, ch.last_t, where)
            self._append(ch, t, {"offset": off + ch.nbytes}, bytes(data))
            self._after_write(ch)

    def write_can(
        self,
        source: str,
        t_ns: np.ndarray,
        arb_id: np.ndarray,
        dlc: np.ndarray,
        data: np.ndarray,
        flags: np.ndarray | None = None,
        hw_t_ns: np.ndarray | None = None,
    ) -> None:
        """Store N CAN frames; data (N, 8) uint8; flags bit0 ext, bit1 remote, bit2 error, bit3 rx.

        CAN FD: flags bit4 (CAN_FD; bit5 BRS, bit6 ESI), dlc = payload length in bytes (one of
        CAN_FD_LENGTHS), data (N, 64); blocks holding no frame over 8 bytes stay (n, 8).

        flags=None sets only the extended bit, for ids above 0x7FF. hw_t_ns: python-can's own
        (driver/hardware) time stamp per frame, int ns on that clock's epoch; -1 = none.
        """
        with self._lock:
            where = f"write_can({source!r})"
            ch = self._source(source, "can", where)
            t = _int_array(t_ns, "t_ns", where)
            n = t.size
            ids = _int_array(arb_id, "arb_id", where)
            dl = _int_array(dlc, "dlc", where)
            d = np.asarray(data)
            if ids.size != n or dl.size != n:
                raise HilnavError(
                    f"{where}: t_ns, arb_id, dlc must have the same length ({n}, {ids.size}, {dl.size})"
                )
            if d.ndim != 2 or d.shape[0] != n or d.shape[1] not in (8, 64) or d.dtype != np.uint8:
                raise HilnavError(
                    f"{where}: data must be uint8 of shape ({n}, 8), or ({n}, 64) for CAN FD, "
                    f"got {d.dtype} {d.shape}"
                )
            if n == 0:
                return
            if ids.min() < 0 or ids.max() >= 1 << 29:
                i = int(np.argmax((ids < 0) | (ids >= 1 << 29)))
                raise HilnavError(f"{where}: arb_id must be in [0, 2**29) (index {i})")
            if flags is None:
                fl = np.where(ids > 0x7FF, CAN_EXTENDED, 0).astype(np.uint8)
            else:
                f = _int_array(flags, "flags", where)
                if f.size != n or f.min() < 0 or f.max() > 255:
                    raise HilnavError(f"{where}: flags must be N values in 0..255")
                fl = f.astype(np.uint8)
            fd = (fl & CAN_FD) != 0
            bad_dl = np.where(fd, ~np.isin(dl, CAN_FD_LENGTHS), (dl < 0) | (dl > 8))
            if bad_dl.any():
                raise HilnavError(
                    f"{where}: dlc must be in 0..8, or a CAN FD length {CAN_FD_LENGTHS} with the FD flag "
                    f"(index {int(np.argmax(bad_dl))})"
                )
            if d.shape[1] == 64 and dl.max() <= 8:
                d = d[:, :8]
            pend = ch.cols.get("data", [])
            if d.shape[1] == 64 and pend and pend[0].shape[1] == 8:  # one width per block: widen
                ch.cols["data"] = [np.pad(x, ((0, 0), (0, 56))) for x in pend]
            elif d.shape[1] == 8 and pend and pend[0].shape[1] == 64:
                d = np.pad(d, ((0, 0), (0, 56)))
            bad = (ids > 0x7FF) & ((fl & CAN_EXTENDED) == 0)
            if bad.any():
                raise HilnavError(
                    f"{where}: arb_id {int(ids[bad][0]):#x} > 0x7FF needs the extended flag "
                    f"(index {int(np.argmax(bad))})"
                )
            if hw_t_ns is None:
                hw = np.full(n, -1, np.int64)
            else:
                hw = _int_array(hw_t_ns, "hw_t_ns", where)
                if hw.size != n:
                    raise HilnavError(f"{where}: hw_t_ns has {hw.size} values for {n} frames")
            _check_times(t, ch.last_t, where)
            self._append(
                ch,
                t,
                {
                    "arb_id": ids.astype(np.uint32),
                    "dlc": dl.astype(np.uint8),
                    "flags": fl,
                    "data": np.ascontiguousarray(d),
                    "hw_t_ns": hw,
                },
                None,
            )
            self._after_write(ch)

    def write_truth(self, channel: str, t_ns: np.ndarray, **arrays: np.ndarray) -> None:
        """Store truth rows: arrays with leading dim N, names carrying units (e.g. vel_enu_mps).

        The arrays are kept by reference until written (no copy): do not modify them afterwards."""
        with self._lock:
            where = f"write_truth({channel!r})"
            self._check_open()
            if not isinstance(channel, str) or not _NAME_RE.match(channel):
                raise HilnavError(f"{where}: channel name invalid (letters, digits, _ . -)")
            t = _int_array(t_ns, "t_ns", where)
            if not arrays:
                raise HilnavError(f"{where}: no arrays given")
            cols: dict[str, np.ndarray] = {}
            spec: dict[str, tuple[str, tuple[int, ...]]] = {}
            for k, v in arrays.items():
                if not _ARRAY_RE.match(k) or k in ("t_ns",):
                    raise HilnavError(f"{where}: array name {k!r} invalid or reserved")
                a = np.asarray(v)
                if a.ndim < 1 or a.shape[0] != t.size:
                    raise HilnavError(
                        f"{where}: array {k!r} has shape {a.shape}, leading dim must be {t.size}"
                    )
                if a.dtype.kind not in "biuf":
                    raise HilnavError(f"{where}: array {k!r} dtype {a.dtype} not numeric")
                a = np.ascontiguousarray(a.astype(a.dtype.newbyteorder("<"), copy=False))
                cols[k] = a
                spec[k] = (a.dtype.str, a.shape[1:])
            topic = TRUTH_PREFIX + channel
            ch = self._channels.get(topic)
            if ch is None:
                cid = self._mcap.register_channel(
                    topic,
                    BLOCK_ENCODING,
                    0,
                    {
                        "hilnav.block": "arrays",
                        "hilnav.truth": channel,
                        "hilnav.arrays": json.dumps({k: [s[0], list(s[1])] for k, s in spec.items()}),
                    },
                )
                ch = self._channels[topic] = _Channel(channel, topic, "arrays", cid, spec=spec)
            elif ch.spec != spec:
                raise HilnavError(f"{where}: arrays {spec} differ from the channel's first block {ch.spec}")
            _check_times(t, ch.last_t, where)
            if t.size == 0:
                return
            self._append(ch, t, cols, None)
            self._after_write(ch)

    # ------------------------------------------------------------------ viewing channels & events
    def _json_channel(self, topic: str, schema_name: str, schema: dict) -> int:
        cid = self._json_channels.get(topic)
        if cid is None:
            sid = self._schemas.get(schema_name)
            if sid is None:
                sid = self._mcap.register_schema(schema_name, "jsonschema", json.dumps(schema).encode())
                self._schemas[schema_name] = sid
            cid = self._mcap.register_channel(topic, "json", sid)
            self._json_channels[topic] = cid
        return cid

    def write_decoded(
        self, name: str, schema: str | dict, t_ns: Sequence[int] | np.ndarray, messages: Sequence[dict]
    ) -> None:
        """Store viewing messages (JSON) on /decoded/<name>, one MCAP message each.

        schema: a name in daq.foxglove.SCHEMAS (e.g. "foxglove.LocationFix") or a JSON schema
        dict with a "title". Decimate before calling (see daq.foxglove.decimate).
        """
        with self._lock:
            self._check_open()
            if not isinstance(name, str) or not _NAME_RE.match(name):
                raise HilnavError(f"write_decoded: name {name!r} invalid")
            if isinstance(schema, str):
                if schema not in foxglove.SCHEMAS:
                    raise HilnavError(
                        f"write_decoded({name!r}): schema {schema!r} unknown "
                        f"(allowed: {', '.join(foxglove.SCHEMAS)}, or a JSON schema dict)"
                    )
                sname, sdict = schema, foxglove.SCHEMAS[schema]
            elif isinstance(schema, dict) and isinstance(schema.get("title"), str):
                sname, sdict = schema["title"], schema
            else:
                raise HilnavError(f"write_decoded({name!r}): schema must be a name or a dict with a title")
            t = _int_array(t_ns, "t_ns", f"write_decoded({name!r})")
            if t.size != len(messages):
                raise HilnavError(f"write_decoded({name!r}): {t.size} times for {len(messages)} messages")
            _check_times(t, 0, f"write_decoded({name!r})")
            cid = self._json_channel(DECODED_PREFIX + name, sname, sdict)
            for ti, m in zip(t.tolist(), messages, strict=True):
                try:  # strict JSON: Foxglove (JSON.parse) rejects NaN/Infinity
                    js = json.dumps(m, separators=(",", ":"), allow_nan=False)
                except ValueError:
                    raise HilnavError(
                        f"write_decoded({name!r}): message at t={ti} ns holds NaN or infinity (not JSON)"
                    ) from None
                self._mcap.add_message(cid, ti, js.encode(), ti)
            self._file.drain()
            self._maybe_autoflush()

    def write_location_fix(self, name: str, t_ns: np.ndarray, *fix: Any, **options: Any) -> None:
        """GNSS fixes as foxglove.LocationFix: ``fix`` and ``options`` are those of
        :func:`daq.foxglove.location_fixes` after ``t_ns`` (lat_deg, lon_deg, alt_m, cov_enu_m2, frame_id)."""
        self.write_decoded(name, "foxglove.LocationFix", t_ns, foxglove.location_fixes(t_ns, *fix, **options))

    def write_pose(
        self, name: str, t_ns: np.ndarray, pos_enu_m: np.ndarray, q_bl: np.ndarray, frame_id: str = "enu"
    ) -> None:
        """Attitude/position as foxglove.PoseInFrame; q_bl scalar-first q_B^L (body → ENU)."""
        self.write_decoded(
            name, "foxglove.PoseInFrame", t_ns, foxglove.poses(t_ns, pos_enu_m, q_bl, frame_id)
        )

    def write_scalars(self, name: str, t_ns: np.ndarray, **arrays: np.ndarray) -> None:
        """Scalars/vectors for plotting: a JSON-schema channel with one property per array."""
        schema, msgs = foxglove.scalars(f"hilnav.{name}", t_ns, **arrays)
        self.write_decoded(name, schema, t_ns, msgs)

    def write_event(self, source: str, t_ns: int, kind: str, text: str) -> None:
        """Store an event (e.g. "source-lost") on /events as foxglove.Log plus source/kind fields."""
        with self._lock:
            self._check_open()
            t = int(t_ns)
            if t < 0:
                raise HilnavError(f"write_event: t_ns must be >= 0 (got {t})")
            cid = self._json_channel(EVENTS_TOPIC, "foxglove.Log", foxglove.SCHEMAS["foxglove.Log"])
            msg = foxglove.log_message(t, _EVENT_LEVELS.get(kind, 2), f"{kind}: {text}", str(source))
            msg.update(source=str(source), kind=str(kind), text=str(text))
            self._mcap.add_message(cid, t, json.dumps(msg, allow_nan=False).encode(), t)
            self._file.drain()
            self._maybe_autoflush()

    # ------------------------------------------------------------------ flush / close
    def cut_blocks(self) -> None:
        """Emit every channel's pending rows as blocks now (the last ones may span less than
        block_s), without closing the MCAP chunk or syncing: a producer that writes in pieces
        aligned to block_s (a render's chunks) calls it after each piece, so no rows wait to be
        joined with the next piece's."""
        with self._lock:
            self._check_open()
            for ch in self._channels.values():
                self._emit(ch, force=True)

    def flush(self) -> None:
        """Emit every pending block, finish the MCAP chunk, write and fsync: all so far is recoverable."""
        with self._lock:
            self._check_open()
            for ch in self._channels.values():
                self._emit(ch, force=True)
            self._mcap.flush()
            self._file.drain()
            if self._fsync:
                self._file.fsync()
            self._file.durable_t_ns = self._emitted_t_ns
            self._last_flush = time.monotonic()
            self._dirty = False

    def _autoflush_loop(self) -> None:
        """Background flush: data older than flush_interval_s is on disk even if writes stop."""
        period = self._flush_interval / 2
        while not self._stop.wait(period):
            with self._lock:
                if self._closed or self._file.broken is not None:
                    return
                if self._dirty and time.monotonic() - self._last_flush >= period:
                    try:
                        self.flush()
                    except HilnavError:  # recorded in self._file.broken; the next write_* raises it
                        return

    def close(self) -> None:
        """Finish the file (summary, indexes, footer) and close it."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        with self._lock:
            if self._closed:
                return
            self._check_open()
            for ch in self._channels.values():
                self._emit(ch, force=True)
            self._mcap.finish()
            self._file.drain()
            if self._fsync:
                self._file.fsync()
            self._file.close()
            self._closed = True

    # ------------------------------------------------------------------ internals
    def _check_open(self) -> None:
        if self._file.broken is not None:
            raise HilnavError(f"recording {self.path} was stopped: {self._file.broken}")
        if self._closed:
            raise HilnavError(f"recording {self.path} is already closed")

    def _append(self, ch: _Channel, t: np.ndarray, cols: dict[str, np.ndarray], data: bytes | None) -> None:
        self._dirty = True
        if ch.first_t is None:
            ch.first_t = int(t[0])
        ch.last_t = int(t[-1])
        ch.t.append(t)
        for k, v in cols.items():
            ch.cols.setdefault(k, []).append(v)
        if data is not None:
            ch.data.append(data)
            ch.nbytes += len(data)
        else:
            ch.nbytes += sum(v.nbytes for v in cols.values()) + t.nbytes

    def _after_write(self, ch: _Channel) -> None:
        if ch.last_t - (ch.first_t or 0) >= self._block_ns or ch.nbytes >= self._max_block_bytes:
            self._emit(ch, force=False)
        self._maybe_autoflush()

    def _maybe_autoflush(self) -> None:
        self._dirty = True
        if time.monotonic() - self._last_flush >= self._flush_interval:
            self.flush()
        elif self._file.sink.parts:
            self._file.drain()

    def _emit(self, ch: _Channel, force: bool) -> None:
        """Cut the pending rows into blocks (span < block_s, size ≤ max_block_bytes) and add them."""
        if not ch.t:
            return
        t = ch.t[0] if len(ch.t) == 1 else np.concatenate(ch.t)
        cols = {k: (v[0] if len(v) == 1 else np.concatenate(v)) for k, v in ch.cols.items()}
        payload = b"".join(ch.data) if ch.block == "bytes" else b""
        ch.clear()
        n = t.size
        start = 0
        rows: BlockRows | None = None  # byte views of the columns, made once for all blocks cut here
        while start < n:
            end = start + int(t[start:].searchsorted(t[start] + self._block_ns, side="left"))
            if ch.block == "bytes":
                off = cols["offset"]
                lim = start + int(off[start:].searchsorted(off[start] + self._max_block_bytes, side="left"))
                end = max(min(end, lim), start + 1)
            if end >= n and not force:
                break
            if rows is None:
                rows = BlockRows({"t_ns": t} if ch.block == "bytes" else {"t_ns": t, **cols})
            self._add_block(ch, rows, t, cols, payload, start, end)
            start = end
        if start < n:  # keep the incomplete last block pending
            rest = {k: v[start:] for k, v in cols.items()}
            if ch.block == "bytes":
                base = int(rest["offset"][0])
                rest["offset"] = rest["offset"] - base
                self._append(ch, t[start:], rest, payload[base:])
            else:
                self._append(ch, t[start:], rest, None)

    def _add_block(
        self, ch: _Channel, rows: BlockRows, t: np.ndarray, cols: dict[str, np.ndarray], payload: bytes,
        i0: int, i1: int,
    ) -> None:
        """Rows i0 … i1−1 as one block message (its parts view the arrays: no copy)."""
        if ch.block == "bytes":
            off = cols["offset"]
            b0 = int(off[i0])
            b1 = int(off[i1]) if i1 < t.size else len(payload)
            parts = rows.parts(i0, i1, {
                "offset": off[i0:i1] - b0,
                "data": np.frombuffer(payload, np.uint8, count=b1 - b0, offset=b0),
            })  # fmt: skip
            size = None
        else:
            parts = rows.parts(i0, i1)
            size = rows.size(i1 - i0)
        t0 = int(t[i0])
        self._mcap.add_message(ch.channel_id, t0, parts, t0, ch.seq & 0xFFFFFFFF, size)
        ch.seq += 1
        last = int(t[i1 - 1])
        if last > self._emitted_t_ns:
            self._emitted_t_ns = last
        if self._file.sink.parts:
            self._file.drain()

