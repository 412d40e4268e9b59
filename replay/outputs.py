"""Output ports of a replay session: pseudo-terminals, serial devices/URLs, python-can buses.

Every write is non-blocking: a slow or absent reader never stalls the scheduler or another output.

- :class:`PtyPort`: a raw pty whose slave is reachable at a stable symlink (like socat's
  ``link=``). The session keeps the slave open itself, so a reader that closes and re-opens the
  link never gets EIO; to serve a re-connecting reader from "now" rather than with stale bytes, the
  port watches the slave's input queue (``FIONREAD``): bytes left unread for ``stale_s`` mean no one
  is reading, so they are discarded (``tcflush``) and counted as unsent, and the port reports the
  reader as gone until the queue drains again.
- :class:`SerialPort`: a device or any pyserial URL (``socket://``, ``rfc2217://``…); on a device the
  UART output queue (``TIOCOUTQ``) is watched the same way.
- :class:`CanPort`: any python-can interface (``socketcan:can0``); ``send(timeout=0)`` errors
  (ENOBUFS on a full SocketCAN queue) count the frame as unsent instead of aborting.
- the virtual CAN adapter (:class:`replay.slcan_adapter.SlcanAdapter`) is a :class:`PtyPort` that
  speaks slcan.
"""

from __future__ import annotations

import array
import collections
import contextlib
import errno
import fcntl
import os
import select
import termios
import time
import tty
from pathlib import Path
from typing import Any

from nav.exceptions import HilnavError

NS = 1_000_000_000
N_TTY_BUF = 4095  # what FIONREAD on a pty slave can report at most
SETTLE_NS = 20_000_000  # after a write, the reader queue count may lag (a kernel worker moves the bytes)


def _inq(fd: int, req: int = termios.FIONREAD) -> int:
    buf = array.array("i", [0])
    try:
        fcntl.ioctl(fd, req, buf, True)
    except OSError:
        return 0
    return int(buf[0])


class Port:
    """Common counters and reader state of an output port."""

    kind = "?"

    def __init__(self, name: str, stale_s: float) -> None:
        self.name = name
        self.path = ""
        self.stale_ns = int(stale_s * NS)
        self.reader_connected: bool | None = None
        self.unsent_bytes = 0
        #: frames (whole or in part) discarded unread by a stale-reader flush; frames not written at
        #: all are the engine's count (the status' ``unsent`` is the sum)
        self.unsent_frames = 0
        self._written = 0  # bytes accepted for the line so far (written or pending)
        self._starts: collections.deque[int] = collections.deque()  # _written at recent frame starts
        self.events: list[tuple[str, str]] = []  # (kind, detail), drained by the engine
        self._last_empty = 0
        self._recent: collections.deque[tuple[int, int]] = collections.deque()
        self._recent_bytes = 0
        self._aged = 0  # bytes written more than SETTLE_NS ago since the last flush
        self._since_ok = 0  # bytes written since the reader was last seen keeping up
        self._pending = b""
        self.fast = False  # as-fast-as-possible session: writes wait for room instead (ptys)

    def _set_connected(self, value: bool, why: str) -> None:
        if self.reader_connected is not value:
            if self.reader_connected is not None or value:
                self.events.append(("reader-connected" if value else "reader-disconnected", why))
            self.reader_connected = value

    def write(self, data: bytes, now_ns: int, first: bool = True) -> bool:
        """Queue ``data`` (``first``: it starts a frame) without blocking; False if it (or part of
        it) could not be sent."""
        raise NotImplementedError

    def _accepted(self, n: int, first: bool) -> None:
        """``n`` bytes went to the line (``first``: they start a frame): noted for the flush count."""
        if first:
            self._starts.append(self._written)
            if len(self._starts) > 65_536:
                self._starts.popleft()
        self._written += n

    def _frames_in(self, lo: int, hi: int) -> int:
        """Frames with a byte in the line's byte range [lo, hi)."""
        if hi <= lo:
            return 0
        n = 0
        for x in reversed(self._starts):  # newest first: the range is at the new end
            if x >= hi:
                continue
            if x < lo:
                return n + 1  # the frame that began before lo runs into the range
            n += 1
            if x == lo:
                return n
        return n

    def _read_upto(self, pos: int) -> None:
        """The reader has taken the line up to byte ``pos``: forget the frames it finished."""
        st = self._starts
        while len(st) > 1 and st[1] <= pos:
            st.popleft()

    def poll(self, now_ns: int) -> None:
        """Housekeeping between sends (read commands from a client, check the reader)."""

    def close(self) -> None:
        pass


class PtyPort(Port):
    """A raw pseudo-terminal with a stable symlink; non-blocking writes to the master."""

    kind = "pty"

    def __init__(self, name: str, link: str | Path, stale_s: float = 0.5) -> None:
        super().__init__(name, stale_s)
        self.link = Path(link)
        self.link.parent.mkdir(parents=True, exist_ok=True)
        if self.link.exists() and not self.link.is_symlink():
            raise HilnavError(f"output {name}: {self.link} exists and is not a symlink; choose another path")
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave, termios.TCSANOW)
        attrs = termios.tcgetattr(self.slave)
        attrs[3] &= ~termios.ECHO
        termios.tcsetattr(self.slave, termios.TCSANOW, attrs)
        os.set_blocking(self.master, False)
        os.set_blocking(self.slave, False)  # the session only reads it to discard (_read_out)
        self.device = os.ttyname(self.slave)
        tmp = self.link.with_name(self.link.name + f".tmp{os.getpid()}")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        os.symlink(self.device, tmp)
        os.replace(tmp, self.link)
        self.path = str(self.link)

    def backlog(self) -> int:
        """Bytes written but not yet read by a reader of the slave."""
        return _inq(self.slave) + len(self._pending)

    def _check_reader(self, now_ns: int) -> None:
        """A reader is there when the queue holds less than what was written over SETTLE_NS ago
        (the kernel moves written bytes to the reader's queue asynchronously, so the newest may
        not be counted yet); it is gone when no such progress shows for stale_s: what is queued
        then is discarded and counted."""
        recent = self._recent
        while recent and now_ns - recent[0][0] > SETTLE_NS:
            n = recent.popleft()[1]
            self._recent_bytes -= n
            self._aged += n
        q = _inq(self.slave)
        if q < min(self._aged, N_TTY_BUF - 256):  # bytes written > SETTLE_NS ago were taken: a reader
            self._set_connected(True, "reading")
            self._last_empty = now_ns
            self._aged = q  # from now on, what is queued counts as old and unread
            self._since_ok = q + self._recent_bytes
            self._read_upto(self._written - len(self._pending) - self._since_ok)
        elif q == 0 and self._aged == 0:  # nothing old to read
            self._last_empty = now_ns
        elif now_ns - self._last_empty > self.stale_ns:
            # nobody has read for stale_s: drop what is queued so a reader that comes back gets "now"
            lost = self.discard_unread(now_ns)
            self._set_connected(False, f"{lost} bytes unread for {self.stale_ns / 1e9:g} s")

    def _read_out(self, budget_s: float = 0.02) -> int:
        """Read and discard what is queued for the reader, through the session's own slave fd (the
        queue is shared), until nothing more arrives for 2 ms or ``budget_s`` is spent; then flush
        any rest. The bytes read: exactly what a reader would have been given."""
        n = 0
        t_end = time.monotonic() + budget_s
        with contextlib.suppress(OSError):
            while time.monotonic() < t_end:
                r, _, _ = select.select([self.slave], [], [], 0.002)  # the pty's buffer refills it
                if not r:
                    break
                try:
                    got = os.read(self.slave, 65536)
                except BlockingIOError:
                    continue
                if not got:
                    break
                n += len(got)
        with contextlib.suppress(termios.error, OSError):
            termios.tcflush(self.slave, termios.TCIFLUSH)
        return n

    def discard_unread(self, now_ns: int, exact: bool = False) -> int:
        """Discard what is queued for the reader and the pending rest of a frame, counted as
        unsent bytes and as the frames those bytes belong to; the bytes counted.

        ``exact``: read the queue out (a few ms: only where no send waits, at the end of a session
        or in as-fast-as-possible mode). Otherwise (a stale reader during a timed session) flush it
        at once and estimate: FIONREAD stops at the line discipline's 4 KiB, so with a full queue
        what was written since the reader was last seen counts."""
        pending = len(self._pending)
        end_q = self._written - pending
        if exact:
            lost = self._read_out()
        else:
            q = _inq(self.slave)
            with contextlib.suppress(termios.error, OSError):
                termios.tcflush(self.slave, termios.TCIFLUSH)
            full = q >= N_TTY_BUF - 256
            lost = max(q, self._since_ok) if full else q
            # a queue that is not full lacks the newest SETTLE_NS of writes (still on their way)
            end_q -= 0 if full else self._recent_bytes
        self.unsent_bytes += lost + pending
        self.unsent_frames += self._frames_in(end_q - lost, end_q) + self._frames_in(
            self._written - pending, self._written)
        self._read_upto(self._written)
        self._pending = b""
        self._last_empty = now_ns
        self._recent.clear()
        self._recent_bytes = self._aged = self._since_ok = 0
        return lost + pending

    def write_waiting(self, data: bytes, now_ns: int, first: bool = True) -> bool:
        """As-fast-as-possible mode: write all of ``data``, waiting for room (POLLOUT) while a
        reader takes the bytes, up to stale_s; then what is queued and the rest are dropped and
        counted."""
        view = memoryview(self._pending + bytes(data))
        total = len(view)
        self._pending = b""
        t_end = now_ns + self.stale_ns
        waited = False
        while view:
            try:
                n = os.write(self.master, view)
            except BlockingIOError:
                n = 0
            view = view[n:]
            if not view:
                break
            left = (t_end - time.monotonic_ns()) / NS
            if left <= 0:
                # nobody reads: drop what is queued (counted exactly, with the frames it held:
                # earlier frames' bytes and this one's written part) and the rest of this one
                q = self._read_out()
                part = total - len(view)
                self.unsent_bytes += q + len(view)
                self.unsent_frames += self._frames_in(self._written - max(0, q - part), self._written)
                self._read_upto(self._written)
                self._set_connected(False, f"no room for {self.stale_ns / 1e9:g} s")
                return False
            waited = True
            select.select([], [self.master], [], min(left, 0.05))
        if waited:
            self._set_connected(True, "reading")
        self._accepted(total, first)
        return True

    def write(self, data: bytes, now_ns: int, first: bool = True) -> bool:
        # the reader check (an ioctl and the queue's book-keeping, 3-25 µs) runs in poll(), between
        # sends; here only what it needs is noted
        ok = self._write(data)
        if ok:
            self._accepted(len(data), first)
        self._recent.append((now_ns, len(data)))
        self._recent_bytes += len(data)
        self._since_ok += len(data)
        return ok

    def _write(self, data: bytes) -> bool:
        if self._pending:  # the rest of an earlier frame goes first, so no frame is cut short
            try:
                n = os.write(self.master, self._pending)
            except BlockingIOError:
                n = 0
            self._pending = self._pending[n:]
            if self._pending:
                self.unsent_bytes += len(data)
                return False
        try:
            n = os.write(self.master, data)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            if exc.errno in (errno.EIO, errno.EAGAIN):
                n = 0
            else:
                raise
        if n == 0:
            self.unsent_bytes += len(data)
            return False
        if n < len(data):
            self._pending = bytes(data[n:])
        return True

    def poll(self, now_ns: int) -> None:
        if self.fast:  # write_waiting is the reader check
            return
        if self._pending:
            with contextlib.suppress(BlockingIOError):
                n = os.write(self.master, self._pending)
                self._pending = self._pending[n:]
        self._check_reader(now_ns)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            if self.link.is_symlink() and os.readlink(self.link) == self.device:
                self.link.unlink()
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        self.master = self.slave = -1


class SerialPort(Port):
    """A serial device or pyserial URL at a baud rate; non-blocking writes."""

    kind = "serial"

    def __init__(self, name: str, target: str, baud: int, stale_s: float = 0.5) -> None:
        super().__init__(name, stale_s)
        import serial

        try:
            self.ser = serial.serial_for_url(target, baudrate=baud, timeout=0, write_timeout=0)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise HilnavError(f"output {name}: cannot open {target} at {baud} baud: {exc}") from None
        self.fd: int | None = None
        fileno = getattr(self.ser, "fileno", None)
        if fileno is not None and target.split("://")[0] not in ("socket", "rfc2217", "loop"):
            with contextlib.suppress(Exception):
                self.fd = int(fileno())
                os.set_blocking(self.fd, False)
        self.path = target

    def write(self, data: bytes, now_ns: int, first: bool = True) -> bool:
        if self.fd is not None:
            q = _inq(self.fd, termios.TIOCOUTQ)
            if q == 0:
                self._last_empty = now_ns
                self._read_upto(self._written)
            elif now_ns - self._last_empty > self.stale_ns:
                with contextlib.suppress(termios.error, OSError):
                    termios.tcflush(self.fd, termios.TCOFLUSH)
                self.unsent_bytes += q
                self.unsent_frames += self._frames_in(self._written - q, self._written)
                self._read_upto(self._written)
                self._last_empty = now_ns
            try:
                n = os.write(self.fd, data)
            except BlockingIOError:
                n = 0
        else:
            try:
                n = self.ser.write(data) or 0
            except Exception:  # pyserial's URL handlers raise their own timeout/socket errors
                n = 0
        if n < len(data):
            self.unsent_bytes += len(data) - n
            return False
        self._accepted(n, first)
        return True

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.ser.close()


class CanPort(Port):
    """A python-can bus; frames are sent with ``timeout=0`` and failures counted, never raised."""

    kind = "can"

    def __init__(self, name: str, target: str, bitrate: int, stale_s: float = 0.5) -> None:
        super().__init__(name, stale_s)
        import can

        interface, _, channel = target.partition(":")
        if not interface or not channel:
            raise HilnavError(
                f"output {name}: CAN target {target!r} must be '<python-can interface>:<channel>', "
                f"e.g. socketcan:can0"
            )
        kw: dict[str, Any] = {"interface": interface, "channel": channel}
        if interface not in ("virtual",):
            kw["bitrate"] = bitrate
        try:
            self.bus = can.Bus(**kw)
        except Exception as exc:  # python-can raises per-interface errors (and ImportErrors)
            raise HilnavError(f"output {name}: cannot open CAN bus {target}: {exc}") from None
        self.path = target
        self._can = can
        self.reader_connected = None

    def send_frame(self, msg: Any) -> bool:
        try:
            self.bus.send(msg, timeout=0)
        except self._can.CanError:
            return False
        return True

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.bus.shutdown()
