"""Recover a recording whose writer was killed: lex the MCAP records, keep what is intact.

The file is read front to back, record by record (opcode, uint64 length). Every record that
lies wholly inside the file is taken; chunks are decompressed and checked against their
CRC and size, and a bad chunk is skipped (its bytes counted as lost) while lexing goes on
after it. The first record that runs past the end of the file (a torn chunk, or a torn
record header) ends the scan: everything from there on is lost. A DataEnd or Footer record
ends the data section (the file was finished). The intact schemas, channels, messages (in
log-time order), metadata and attachments are written into a new, finished MCAP file with a
``hilnav.recovery`` metadata record saying what was kept and what was lost.
"""

from __future__ import annotations

import datetime as _dt
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from daq.recording_format import BLOCK_ENCODING, META_RECOVERY, META_SOURCE_PREFIX, RAW_PREFIX
from nav.exceptions import HilnavError

_MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 0x09, 0x0C, 0x0F
_KNOWN_OPS = frozenset(range(0x01, 0x10))


@dataclass
class RecoveryReport:
    """What recover found: counts, time span (ns) and what was lost."""

    input_bytes: int = 0
    finished: bool = False  #: the input already had its DataEnd/Footer
    chunks: int = 0
    bad_chunks: int = 0
    messages: int = 0
    orphan_messages: int = 0  #: messages whose channel definition was lost
    topics: dict[str, int] = field(default_factory=dict)
    metadata: int = 0
    attachments: int = 0
    bad_attachments: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    intact_bytes: int = 0  #: input bytes up to the end of the last intact record
    lost_tail_bytes: int = 0  #: bytes after the last intact record (torn chunk, garbage)
    lost_chunk_bytes: int = 0  #: bytes of skipped (corrupt) chunks
    stop_reason: str = ""

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class _Rec:
    """Parsed content of a damaged file."""

    def __init__(self) -> None:
        self.profile = ""
        self.library = ""
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.messages: list[Message] = []
        self.metadata: list[Metadata] = []
        self.attachments: list[Attachment] = []


def _stream(body: bytes | memoryview) -> ReadDataStream:
    import io

    return ReadDataStream(io.BytesIO(bytes(body)))


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        return lz4.frame.decompress(data)
    if compression == "":
        return bytes(data)
    raise ValueError(f"unknown compression {compression!r}")


def _chunk_records(body: memoryview, rec: _Rec) -> int:
    """Parse a chunk body; add its schemas/channels/messages. Returns messages added; raises if bad."""
    _start, _end, usize, ucrc = struct.unpack_from("<QQQI", body, 0)
    (clen,) = struct.unpack_from("<I", body, 28)
    compression = bytes(body[32 : 32 + clen]).decode()
    (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
    p = 40 + clen
    if p + rlen > len(body):
        raise ValueError("chunk records run past the chunk")
    data = _decompress(compression, bytes(body[p : p + rlen]), usize)
    if len(data) != usize:
        raise ValueError("uncompressed size mismatch")
    if ucrc and zlib.crc32(data) != ucrc:
        raise ValueError("CRC mismatch")
    pos, n = 0, 0
    schemas, channels, messages = {}, {}, []
    while pos < len(data):
        if pos + 9 > len(data):
            raise ValueError("torn record inside chunk")
        op, ln = struct.unpack_from("<BQ", data, pos)
        b0, b1 = pos + 9, pos + 9 + ln
        if b1 > len(data):
            raise ValueError("record runs past the chunk")
        if op == OP_SCHEMA:
            s = Schema.read(_stream(data[b0:b1]))
            schemas[s.id] = s
        elif op == OP_CHANNEL:
            c = Channel.read(_stream(data[b0:b1]))
            channels[c.id] = c
        elif op == OP_MESSAGE:
            messages.append(Message.read(_stream(data[b0:b1]), ln))
            n += 1
        pos = b1
    rec.schemas.update(schemas)
    rec.channels.update(channels)
    rec.messages.extend(messages)
    return n


def _lex(buf: memoryview, rep: RecoveryReport) -> _Rec:
    rec = _Rec()
    size = len(buf)
    if size < 8 or bytes(buf[:8]) != _MAGIC:
        raise HilnavError("not an MCAP file (bad magic at offset 0)")
    pos = 8
    rep.intact_bytes = 8
    while True:
        if pos == size:
            rep.stop_reason = "end of file (no DataEnd/Footer: the writer did not finish)"
            break
        if pos + 9 > size:
            rep.stop_reason = f"torn record header at offset {pos}"
            break
        op, ln = struct.unpack_from("<BQ", buf, pos)
        end = pos + 9 + ln
        if op not in _KNOWN_OPS:
            rep.stop_reason = f"unknown record opcode {op:#x} at offset {pos} (garbage)"
            break
        if end > size:
            rep.stop_reason = f"record (opcode {op:#x}) at offset {pos} runs past the end of the file"
            break
        body = buf[pos + 9 : end]
        try:
            if op == OP_HEADER:
                s = _stream(body)
                rec.profile, rec.library = s.read_prefixed_string(), s.read_prefixed_string()
            elif op == OP_CHUNK:
                rep.chunks += 1
                try:
                    _chunk_records(body, rec)
                except Exception:  # corrupt chunk: skip it, keep lexing (its length was intact)
                    rep.bad_chunks += 1
                    rep.lost_chunk_bytes += end - pos
            elif op == OP_SCHEMA:
                sc = Schema.read(_stream(body))
                rec.schemas[sc.id] = sc
            elif op == OP_CHANNEL:
                ch = Channel.read(_stream(body))
                rec.channels[ch.id] = ch
            elif op == OP_MESSAGE:
                rec.messages.append(Message.read(_stream(body), ln))
            elif op == OP_METADATA:
                rec.metadata.append(Metadata.read(_stream(body)))
            elif op == OP_ATTACHMENT:
                (crc,) = struct.unpack_from("<I", body, len(body) - 4)
                if crc and zlib.crc32(body[:-4]) != crc:
                    rep.bad_attachments += 1
                else:
                    rec.attachments.append(Attachment.read(_stream(body)))
        except (struct.error, UnicodeDecodeError, ValueError, EOFError) as exc:
            rep.stop_reason = f"unreadable record (opcode {op:#x}) at offset {pos}: {exc}"
            break
        except Exception as exc:  # mcap's own EndOfFile etc. on a damaged record body
            rep.stop_reason = f"unreadable record (opcode {op:#x}) at offset {pos}: {type(exc).__name__}"
            break
        pos = end
        rep.intact_bytes = end
        if op in (OP_DATA_END, OP_FOOTER):
            rep.finished = True
            rep.stop_reason = "finished file (DataEnd found)"
            break
    rep.lost_tail_bytes = 0 if rep.finished else size - rep.intact_bytes
    return rec


def _restore_source_channels(rec: _Rec) -> None:
    """Rebuild raw-source channels lost with a corrupt chunk from their ``hilnav.source.*`` metadata."""
    for md in rec.metadata:
        if not md.name.startswith(META_SOURCE_PREFIX):
            continue
        try:
            cid = int(md.metadata.get("channel_id", ""))
        except ValueError:
            continue
        if cid in rec.channels:
            continue
        rec.channels[cid] = Channel(
            id=cid,
            topic=md.metadata.get("topic", RAW_PREFIX + md.name[len(META_SOURCE_PREFIX) :]),
            message_encoding=BLOCK_ENCODING,
            schema_id=0,
            metadata={
                "hilnav.block": md.metadata.get("block", "bytes"),
                "hilnav.source": md.name[len(META_SOURCE_PREFIX) :],
                "hilnav.kind": md.metadata.get("kind", ""),
                "hilnav.settings": md.metadata.get("settings_json", "{}"),
            },
        )


def recover(src: str | os.PathLike, dst: str | os.PathLike) -> RecoveryReport:
    """Write every intact record of ``src`` into a finished MCAP file ``dst``; return the report."""
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise HilnavError(f"{src}: no such file")
    if dst.exists() and src.resolve() == dst.resolve():
        raise HilnavError(f"{dst}: output must differ from the input")
    rep = RecoveryReport(input_bytes=src.stat().st_size)
    if rep.input_bytes == 0:
        raise HilnavError(f"{src}: empty file, nothing to recover")
    try:
        raw = src.read_bytes()
    except OSError as exc:
        raise HilnavError(f"{src}: cannot read ({exc.strerror})") from None
    try:
        rec = _lex(memoryview(raw), rep)
    except HilnavError as exc:
        raise HilnavError(f"{src}: {exc}") from None
    _restore_source_channels(rec)
    msgs = [m for m in rec.messages if m.channel_id in rec.channels]
    rep.orphan_messages = len(rec.messages) - len(msgs)
    msgs.sort(key=lambda m: m.log_time)  # stable: per-channel file order kept for equal times
    rep.messages = len(msgs)
    if msgs:
        rep.start_ns, rep.end_ns = msgs[0].log_time, msgs[-1].log_time
    for m in msgs:
        t = rec.channels[m.channel_id].topic
        rep.topics[t] = rep.topics.get(t, 0) + 1
    rep.metadata, rep.attachments = len(rec.metadata), len(rec.attachments)
    _write(dst, rec, msgs, rep, src)
    return rep


def _write(dst: Path, rec: _Rec, msgs: list[Message], rep: RecoveryReport, src: Path) -> None:
    tmp = dst.with_name(dst.name + ".part")
    try:
        with open(tmp, "wb") as f:
            w = McapWriter(f, compression=CompressionType.ZSTD)
            w.start(profile=rec.profile, library=rec.library or "hilnav recover")
            sid = {0: 0}
            for s in rec.schemas.values():
                sid[s.id] = w.register_schema(s.name, s.encoding, s.data)
            cid = {}
            for c in sorted(rec.channels.values(), key=lambda c: c.id):
                cid[c.id] = w.register_channel(
                    c.topic, c.message_encoding, sid.get(c.schema_id, 0), c.metadata
                )
            for md in rec.metadata:
                if md.name != META_RECOVERY:
                    w.add_metadata(md.name, md.metadata)
            for a in rec.attachments:
                w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
            for m in msgs:
                w.add_message(cid[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
            w.add_metadata(
                META_RECOVERY,
                {
                    "source_file": str(src),
                    "recovered_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                    **{k: str(v) for k, v in rep.as_dict().items() if k != "topics"},
                },
            )
            w.finish()
        os.replace(tmp, dst)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise HilnavError(f"cannot write {dst}: {exc.strerror}") from None
