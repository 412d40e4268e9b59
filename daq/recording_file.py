"""The recording's file: complete MCAP records written in order, and salvaged on a write error.

The MCAP writer renders records into an in-memory :class:`McapSink`; :class:`RecordingFile`
alone writes the file descriptor (``os.writev`` of the pieces, no joins of bulk data), so it
always knows the last offset that ends on a complete record. A write error such as a full disk
(ENOSPC) truncates the file back to that offset, appends a minimal MCAP tail (DataEnd, Footer,
magic) so the file stays readable as it is, closes it and raises :class:`HilnavError` (the
message also kept in ``broken``).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import Any, NoReturn

from nav.exceptions import HilnavError

_MCAP_MAGIC = b"\x89MCAP0\r\n"
#: DataEnd (crc 0) + Footer (no summary) + magic: the smallest valid end of an MCAP file
_MINIMAL_TAIL = struct.pack("<BQI", 0x0F, 4, 0) + struct.pack("<BQQQI", 0x02, 20, 0, 0, 0) + _MCAP_MAGIC

#: the one call that writes the file (a module attribute so a test can stand in a failing disk)
_os_write = os.write
#: pieces at least this long are written without being joined to their neighbours, bytes
_DIRECT_WRITE = 16_384
#: buffers per os.writev call (0: no writev on this system)
_IOV_MAX = min(1024, os.sysconf("SC_IOV_MAX")) if hasattr(os, "writev") and hasattr(os, "sysconf") else 0


class McapSink:
    """Target of the MCAP writer: keeps whole records (by reference) until drained."""

    def __init__(self) -> None:
        self.parts: list[bytes | bytearray | memoryview] = []
        self.pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        self.parts.append(data)
        self.pos += len(data)
        return len(data)

    def write_parts(self, parts: list[bytes | bytearray | memoryview], nbytes: int) -> None:
        """``write`` of each of ``parts`` (``nbytes`` long in all), in one call."""
        self.parts.extend(parts)
        self.pos += nbytes

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        pass


class RecordingFile:
    """The open recording file (created/truncated) and what of it is complete and durable."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        except OSError as exc:
            raise HilnavError(f"cannot create recording {self.path}: {exc.strerror}") from None
        self.sink = McapSink()
        self.written = 0  # file offset that ends on a complete record
        self.durable_t_ns = -1  # the latest data time that was flushed (for the error message)
        self.broken: str | None = None

    def fsync(self) -> None:
        self.io(os.fsync, self.fd)

    def close(self) -> None:
        os.close(self.fd)

    def io(self, fn: Any, *args: Any) -> Any:
        try:
            return fn(*args)
        except OSError as exc:
            self.fail(exc)

    def drain(self) -> None:
        """Write the sink's complete records to the file; on error salvage and raise.

        Large pieces (block payloads) are written as they are, runs of small ones (record
        headers) joined first: no copy of the bulk data, a few write calls per block.
        """
        parts = self.sink.parts
        if not parts:
            return
        self.sink.parts = []
        small: list[bytes | bytearray | memoryview] = []
        total = 0
        try:
            if _os_write is os.write and _IOV_MAX:  # the OS's own write: gather the pieces (writev)
                self.written += self._writev_all(parts, self.sink.pos - self.written)
                return
            for p in parts:
                if len(p) < _DIRECT_WRITE:
                    small.append(p)
                    continue
                if small:
                    total += self._write_all(b"".join(small))
                    small = []
                total += self._write_all(p)
            if small:
                total += self._write_all(b"".join(small))
        except OSError as exc:
            self.fail(exc)
        self.written += total

    def _writev_all(self, parts: list, expected: int) -> int:
        """Write the pieces in order with os.writev (≤ IOV_MAX per call, no joins); a short write
        goes on piece by piece. ``expected``: their total length (checked per call)."""
        done = 0
        for i in range(0, len(parts), _IOV_MAX):
            batch = parts[i : i + _IOV_MAX]
            want = expected if len(parts) <= _IOV_MAX else sum(len(p) for p in batch)
            got = os.writev(self.fd, batch)
            done += got
            if got < want:  # partial (e.g. the disk filled up): finish this batch piece by piece
                for p in batch:
                    if got >= len(p):
                        got -= len(p)
                        continue
                    done += self._write_all(memoryview(p).cast("B")[got:])
                    got = 0
        return done

    def _write_all(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data).cast("B")
        done = 0
        try:
            while done < len(view):
                done += _os_write(self.fd, view[done:])
        finally:
            view.release()
        return done

    def fail(self, exc: OSError) -> NoReturn:
        """Cut the file back to its last complete record, end it validly, mark broken, raise."""
        self.sink.parts = []
        tail_ok = False
        try:
            os.ftruncate(self.fd, self.written)
            os.lseek(self.fd, self.written, os.SEEK_SET)
            try:
                os.write(self.fd, _MINIMAL_TAIL)
                tail_ok = True
            except OSError:
                os.ftruncate(self.fd, self.written)
            os.fsync(self.fd)
        except OSError:
            pass
        try:
            os.close(self.fd)
        except OSError:
            pass
        what = "disk full" if exc.errno in (28, 122, 27) else f"write error ({exc.strerror})"
        kept = (
            f"data up to the last flush (t={self.durable_t_ns} ns) is kept"
            if self.durable_t_ns >= 0
            else "no wire data had been flushed yet"
        )
        how = "the file was closed and stays readable" if tail_ok else "run `hilnav log recover` on it"
        self.broken = f"{what} while writing {self.path}; {kept}; {how}"
        raise HilnavError(self.broken) from None
