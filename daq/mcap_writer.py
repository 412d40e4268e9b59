"""McapWriter: the MCAP records of `mcap.writer.Writer`, with a chunk path that does not copy.

`RecordingWriter` writes every recording through this class. It produces the same records in
the same order as ``mcap.writer.Writer`` (mcap 1.6.0, the test oracle: identical bytes for
the same calls), but builds chunks as a list of finished message records instead of copying
each one through three ``BytesIO`` buffers (the library's chunk builder, the chunk record,
the record builder): at 256 MB/h of render output those copies into fresh memory cost
~1 s CPU per hour of scene. Rare records (header, schemas, channels, metadata, attachments,
indexes, summary) are serialised by the library's own record classes.

Output goes to ``sink.write(buffer)`` (any bytes-like; the sink may keep the object) and
``sink.tell()``; the caller decides when bytes reach the file. Chunks are closed when their
uncompressed size exceeds ``chunk_size`` or on `flush`; the chunk CRC (uncompressed data) is
always written, the data-section CRC is 0 (as the library's default).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from nav.exceptions import HilnavError

try:  # ISA-L's CRC-32 (the same polynomial and bits as zlib's), ~3x faster: 3.8 vs 12.6 ms per 42 MB
    from isal.isal_zlib import crc32 as _crc32
except ImportError:  # pragma: no cover - isal is a dependency; zlib is the fallback
    from zlib import crc32 as _crc32

MAGIC = b"\x89MCAP0\r\n"
COMPRESSIONS = ("none", "lz4", "zstd")
_MSG_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish time
_CHUNK_HEAD = struct.Struct("<BQQQQII")  # opcode, length, start, end, uncompressed size, crc, len("")
_U64 = struct.Struct("<Q")
_MIDX_HEAD = struct.Struct("<BQHI")  # opcode, length, channel id, byte length of the (t, offset) array


class Sink(Protocol):
    def write(self, data: bytes | bytearray | memoryview) -> Any: ...

    def tell(self) -> int: ...


def _record(rec: Any) -> bytes:
    b = RecordBuilder()
    rec.write(b)
    return b.end()


class McapWriter:
    """Write an MCAP file into ``sink`` (see the module docstring).

    compression: "none" | "lz4" | "zstd" (per chunk, as the library). chunk_size: close a
    chunk once its uncompressed records exceed this many bytes.
    """

    def __init__(self, sink: Sink, *, chunk_size: int = 1 << 20, compression: str = "none") -> None:
        if compression not in COMPRESSIONS:
            raise HilnavError(f"compression {compression!r} unknown (allowed: {', '.join(COMPRESSIONS)})")
        self._sink = sink
        self._chunk_size = int(chunk_size)
        self._compression = compression
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._n_messages = self._n_chunks = self._n_metadata = self._n_attachments = 0
        self._t_start = self._t_end = 0
        self._new_chunk()

    # ------------------------------------------------------------------ chunk state
    def _new_chunk(self) -> None:
        self._parts: list[bytes | memoryview] = []
        self._size = 0
        self._msgs = 0
        self._c_start = self._c_end = 0
        self._index: dict[int, list[int]] = {}  # channel id → flat [t0, off0, t1, off1, …]

    def _chunk_add(self, rec: bytes) -> None:
        self._parts.append(rec)
        self._size += len(rec)
        if self._size > self._chunk_size:
            self._finalize_chunk()

    # ------------------------------------------------------------------ records
    def start(self, profile: str = "", library: str = "") -> None:
        self._sink.write(MAGIC)
        self._sink.write(_record(Header(profile, library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        schema = Schema(id=sid, data=data, encoding=encoding, name=name)
        self._schemas[sid] = schema
        self._chunk_add(_record(schema))
        return sid

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str] | None = None
    ) -> int:
        cid = len(self._channels) + 1
        ch = Channel(id=cid, topic=topic, message_encoding=message_encoding, schema_id=schema_id,
                     metadata=dict(metadata or {}))
        self._channels[cid] = ch
        self._chunk_add(_record(ch))
        return cid

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        rec = _record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=self._sink.tell(), length=len(rec), name=name))
        self._n_metadata += 1
        self._sink.write(rec)

    def add_attachment(
        self, create_time: int, log_time: int, name: str, media_type: str, data: bytes
    ) -> None:
        rec = _record(Attachment(create_time=create_time, log_time=log_time, name=name,
                                 media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(
            offset=self._sink.tell(), length=len(rec), create_time=create_time, log_time=log_time,
            data_size=len(data), name=name, media_type=media_type,
        ))
        self._n_attachments += 1
        self._sink.write(rec)

    def add_message(
        self, channel_id: int, log_time: int, data: bytes | Sequence[bytes | memoryview], publish_time: int,
        sequence: int = 0, size: int | None = None,
    ) -> None:
        """One message; ``data`` bytes or a sequence of buffers that make up its payload (kept by
        reference until the chunk is written, so they must not change afterwards); ``size`` their
        total length in bytes if the caller knows it."""
        if isinstance(data, bytes | bytearray | memoryview):
            parts: Sequence[bytes | bytearray | memoryview] = [data]
        else:
            parts = data if isinstance(data, list | tuple) else list(data)
        n = sum(len(p) for p in parts) if size is None else size
        if self._n_messages == 0:
            self._t_start, self._t_end = log_time, log_time
        else:
            self._t_start, self._t_end = min(self._t_start, log_time), max(self._t_end, log_time)
        self._n_messages += 1
        self._counts[channel_id] = self._counts.get(channel_id, 0) + 1
        if self._msgs == 0:
            self._c_start = self._c_end = log_time
        else:
            self._c_start, self._c_end = min(self._c_start, log_time), max(self._c_end, log_time)
        self._msgs += 1
        self._index.setdefault(channel_id, []).extend((log_time, self._size))
        head = _MSG_HEAD.pack(Opcode.MESSAGE, 22 + n, channel_id, sequence, log_time, publish_time)
        self._parts.append(head)
        self._parts.extend(parts)
        self._size += 31 + n
        if self._size > self._chunk_size:
            self._finalize_chunk()

    def _finalize_chunk(self) -> None:
        """Write the chunk record (if it holds messages) and its message indexes."""
        if self._msgs == 0:
            return
        self._n_chunks += 1
        parts, usize = self._parts, self._size
        crc = 0
        for p in parts:
            crc = _crc32(p, crc)
        if self._compression == "none":
            body: list[bytes | memoryview] = parts
            csize = usize
        else:
            raw = b"".join(parts)
            if self._compression == "lz4":
                import lz4.frame

                comp = lz4.frame.compress(raw)
            else:
                import zstandard

                comp = zstandard.compress(raw)
            body, csize = [comp], len(comp)
        name = b"" if self._compression == "none" else self._compression.encode()
        length = 8 + 8 + 8 + 4 + 4 + len(name) + 8 + csize
        start = self._sink.tell()
        head = _CHUNK_HEAD.pack(Opcode.CHUNK, length, self._c_start, self._c_end, usize, crc, len(name))
        self._sink.write(head + name + _U64.pack(csize))
        write_parts = getattr(self._sink, "write_parts", None)
        if write_parts is not None:  # a sink that takes the list at once (RecordingWriter's)
            write_parts(body, csize)
        else:
            for p in body:
                self._sink.write(p)
        chunk_len = 9 + length
        idx_start = self._sink.tell()
        offsets: dict[int, int] = {}
        pos = 0
        for cid, flat in self._index.items():
            offsets[cid] = idx_start + pos
            arr = np.asarray(flat, dtype="<u8").tobytes()
            rec = _MIDX_HEAD.pack(Opcode.MESSAGE_INDEX, 2 + 4 + len(arr), cid, len(arr)) + arr
            self._sink.write(rec)
            pos += len(rec)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=self._c_start, message_end_time=self._c_end, chunk_start_offset=start,
            chunk_length=chunk_len, message_index_offsets=offsets, message_index_length=pos,
            compression=self._compression if self._compression != "none" else "", compressed_size=csize,
            uncompressed_size=usize,
        ))
        self._new_chunk()

    def flush(self) -> None:
        """Close the chunk in progress (if it has messages), so all so far is in the sink."""
        self._finalize_chunk()

    def finish(self) -> None:
        """Close the last chunk, write DataEnd, the summary (as the library's), footer and magic."""
        self._finalize_chunk()
        if self._parts:  # schema/channel records of a chunk without messages: as the library, dropped
            self._new_chunk()
        self._sink.write(_record(DataEnd(0)))
        summary_start = self._sink.tell()
        groups: list[tuple[int, list[bytes]]] = [
            (Opcode.SCHEMA, [_record(s) for s in self._schemas.values()]),
            (Opcode.CHANNEL, [_record(c) for c in self._channels.values()]),
            (Opcode.STATISTICS, [_record(Statistics(
                attachment_count=self._n_attachments, channel_count=len(self._channels),
                channel_message_counts=dict(self._counts), chunk_count=self._n_chunks,
                message_count=self._n_messages, metadata_count=self._n_metadata,
                message_start_time=self._t_start, message_end_time=self._t_end,
                schema_count=len(self._schemas),
            ))]),
            (Opcode.CHUNK_INDEX, [_record(i) for i in self._chunk_indexes]),
            (Opcode.ATTACHMENT_INDEX, [_record(i) for i in self._attachment_indexes]),
            (Opcode.METADATA_INDEX, [_record(i) for i in self._metadata_indexes]),
        ]
        summary: list[bytes] = []
        offsets: list[bytes] = []
        pos = 0
        for op, recs in groups:
            n = sum(len(r) for r in recs)
            off = SummaryOffset(group_opcode=op, group_start=summary_start + pos, group_length=n)
            offsets.append(_record(off))
            summary.extend(recs)
            pos += n
        summary_offset_start = summary_start + pos
        data = b"".join(summary + offsets)
        crc = zlib.crc32(data)
        start_field = 0 if not data else summary_start
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, start_field, summary_offset_start), crc)
        self._sink.write(data)
        self._sink.write(_record(Footer(summary_start=start_field, summary_offset_start=summary_offset_start,
                                        summary_crc=crc)))
        self._sink.write(MAGIC)
