"""Acquisition sources for the logger: serial ports (IMU, GNSS) and CAN buses.

Each source (opened from a parsed spec, daq.source_specs: :func:`make_source`) runs in its own
reader thread (:meth:`Source.run`): it stamps every read with the
logger's one host clock (:class:`daq.clock.HostClock`, UTC ns), hands it to the sink, and on loss
(unplugged adapter, EIO on a closed pty, CAN bus error) tells the sink, closes the port and
re-opens it with exponential back-off until stopped. Decoding for the status line happens
elsewhere (the reader only queues a copy of the bytes), so it can never slow the recording.
"""

from __future__ import annotations

import collections
import os
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from daq.clock import HostClock
from daq.recording_format import (
    CAN_BRS,
    CAN_ERROR,
    CAN_ESI,
    CAN_EXTENDED,
    CAN_FD,
    CAN_FD_LENGTHS,
    CAN_REMOTE,
    CAN_RX,
)
from daq.source_specs import SERIAL_FORMATS, CanSpec, SerialSpec
from nav.exceptions import HilnavError

#: CAN frames per stored batch at most, and the longest a batch waits (ns)
CAN_BATCH_MAX = 2000


CAN_BATCH_NS = 100_000_000


#: CAN flags (recording format): bit0 extended id, bit1 remote, bit2 error frame, bit3 rx-from-bus
# the CAN block flag bits, one definition (daq.recording_format), re-exported under these names
FLAG_EXTENDED, FLAG_REMOTE, FLAG_ERROR, FLAG_RX = CAN_EXTENDED, CAN_REMOTE, CAN_ERROR, CAN_RX


FLAG_FD, FLAG_BRS, FLAG_ESI = CAN_FD, CAN_BRS, CAN_ESI


_FD_LENGTHS = frozenset(CAN_FD_LENGTHS)


def usb_serial_latency_ms(port: str, sysfs: str = "/sys/bus/usb-serial/devices") -> int | None:
    """The latency timer (ms) of a USB-serial adapter (FTDI: default 16 ms), or None if it has none.

    The adapter holds received bytes up to this long before sending them to the host, so host
    time stamps come in batches that late (hil.md §2). 1 ms is the usual setting (udev rule
    ``ATTR{latency_timer}="1"``).
    """
    if "://" in port:
        return None
    name = os.path.basename(os.path.realpath(port))
    try:
        with open(os.path.join(sysfs, name, "latency_timer")) as f:
            return int(f.read().strip())
    except (OSError, ValueError):
        return None


class Sink(Protocol):
    """Where sources deliver data (the logger). Methods are called from reader threads."""

    def on_bytes(self, source: str, data: bytes, t_ns: int) -> None: ...

    def on_can(self, source: str, batch: dict[str, np.ndarray]) -> None: ...

    def on_event(self, source: str, t_ns: int, kind: str, text: str) -> None: ...


class SourceLost(Exception):
    """The device went away (read error, EIO, bus error); the source re-opens it."""


@dataclass
class SourceStats:
    """Counters a reader thread updates (plain ints: single writer, readers tolerate staleness).

    bytes: serial bytes read, or CAN payload bytes; reads: OS reads (serial, slcan) or messages;
    dropped: CAN messages python-can handed over that no CAN frame can be (id or length out of
    range), each reported in a ``frames-dropped`` event.
    """

    bytes: int = 0
    reads: int = 0
    frames: int = 0
    error_frames: int = 0
    malformed: int = 0
    dropped: int = 0
    losses: int = 0
    reopens: int = 0
    state: str = "closed"
    last_error: str = ""


class Source:
    """Base: open/close a device and run the reader loop with loss handling and back-off."""

    kind: str
    name: str

    def __init__(
        self, spec: SerialSpec | CanSpec, clock: HostClock, *, backoff_s: tuple[float, float] = (0.05, 2.0)
    ):
        self.spec = spec
        self.name = spec.name
        self.kind = spec.kind
        self.clock = clock
        self.stats = SourceStats()
        self.backoff_s = backoff_s
        #: copies of what was read, for the status decoder (drained by the monitor thread)
        self.monitor: collections.deque[Any] = collections.deque(maxlen=100_000)
        self.thread: threading.Thread | None = None

    # subclasses implement these
    def open(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def pump(self, stop: threading.Event, sink: Sink) -> None:
        """Read until ``stop`` is set (return) or the device is lost (raise SourceLost)."""
        raise NotImplementedError

    def settings(self) -> dict[str, Any]:
        return self.spec.settings()

    def warnings(self) -> list[str]:
        """Set-up problems worth telling the user (after opening), one line each."""
        return []

    def open_checked(self) -> None:
        """First open, before anything is recorded: any failure is a one-line HilnavError."""
        try:
            self.open()
        except HilnavError:
            raise
        except Exception as exc:
            raise HilnavError(f"cannot open {self._option()} {self.spec.text!r}: {_one_line(exc)}") from None
        self.stats.state = "ok"

    def _option(self) -> str:
        return (
            "--can"
            if isinstance(self.spec, CanSpec)
            else ("--serial" if self.kind == "imu-serial" else "--gnss")
        )

    def run(self, stop: threading.Event, sink: Sink) -> None:
        """Reader thread body: pump; on loss report, close, re-open with back-off; close on stop."""
        delay = self.backoff_s[0]
        is_open = self.stats.state == "ok"
        while not stop.is_set():
            if not is_open:
                try:
                    self.open()
                except Exception as exc:  # still gone: wait and retry
                    self.stats.last_error = _one_line(exc)
                    stop.wait(delay)
                    delay = min(2 * delay, self.backoff_s[1])
                    continue
                is_open = True
                self.stats.reopens += 1
                self.stats.state = "ok"
                delay = self.backoff_s[0]
                sink.on_event(
                    self.name,
                    self.clock.now_ns(),
                    "source-reopened",
                    f"{self.name}: re-opened {self._where()}",
                )
            try:
                self.pump(stop, sink)
            except Exception as exc:  # SourceLost, or anything unforeseen in a driver: never a dead thread
                text = str(exc) if isinstance(exc, SourceLost) else f"{type(exc).__name__}: {_one_line(exc)}"
                self.stats.losses += 1
                self.stats.state = "lost"
                self.stats.last_error = text
                sink.on_event(self.name, self.clock.now_ns(), "source-lost", f"{self.name}: {text}")
                self._close_quietly()
                is_open = False
                stop.wait(delay)
                delay = min(2 * delay, self.backoff_s[1])
        if is_open:
            self._close_quietly()
        self.stats.state = "closed"

    def _where(self) -> str:
        s = self.spec
        return f"{s.interface}:{s.channel}" if isinstance(s, CanSpec) else s.port

    def _close_quietly(self) -> None:
        try:
            self.close()
        except Exception:  # a vanished device may fail to close; nothing to save
            pass


def bulk_reader(ser: Any, timeout_s: float) -> Callable[[], bytes]:
    """A ``read() -> bytes`` returning whatever the port has (b"" after ``timeout_s`` of silence).

    For a POSIX device (pyserial's ``serialposix.Serial``, non-blocking fd) it is one ``poll`` and
    one ``os.read`` per wake-up — pyserial's ``read(1)`` + ``in_waiting`` + ``read(n)`` costs five
    system calls and Python loops, which dominated the logger's CPU at ~1000 reads/s. ``socket://``
    polls its socket the same way; other pyserial URL handlers (``loop://``, ``spy://``,
    ``rfc2217://``…) use pyserial's own calls.
    A vanished device raises OSError (EIO) or SerialException, like pyserial.
    """
    import serial

    fd = getattr(ser, "fd", None)
    if type(ser).__module__ == "serial.serialposix" and isinstance(fd, int):
        poller = select.poll()
        poller.register(fd, select.POLLIN | select.POLLERR | select.POLLHUP)
        timeout_ms = max(1, int(timeout_s * 1000))

        def read_fd() -> bytes:
            if not poller.poll(timeout_ms):
                return b""
            try:
                data = os.read(fd, 65536)
            except (BlockingIOError, InterruptedError):
                return b""
            if not data:
                raise serial.SerialException(
                    "device reports readiness to read but returned no data (device disconnected?)"
                )
            return data

        return read_fd

    sock = getattr(ser, "_socket", None)
    if type(ser).__module__ == "serial.urlhandler.protocol_socket" and sock is not None:
        # socket://: pyserial's in_waiting only says 0 or 1, so read(1) + read(in_waiting) gets 2 bytes
        sock_poller = select.poll()
        sock_poller.register(sock.fileno(), select.POLLIN | select.POLLERR | select.POLLHUP)
        sock_timeout_ms = max(1, int(timeout_s * 1000))

        def read_socket() -> bytes:
            if not sock_poller.poll(sock_timeout_ms):
                return b""
            try:
                data = sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return b""
            if not data:
                raise serial.SerialException("socket connection closed by the remote end")
            return data

        return read_socket

    def read_url() -> bytes:
        data = ser.read(1)  # blocks up to the port timeout for the first byte
        if data:
            waiting = ser.in_waiting
            if waiting:
                data += ser.read(waiting)
        return data

    return read_url


class SerialSource(Source):
    """A serial port (device path or pyserial URL); every OS read is stored as it arrived."""

    read_timeout_s = 0.1
    sysfs = "/sys/bus/usb-serial/devices"

    def __init__(self, spec: SerialSpec, clock: HostClock, **kw: Any):
        super().__init__(spec, clock, **kw)
        self.spec: SerialSpec = spec
        self._ser: Any = None
        self.latency_timer_ms: int | None = None

    def settings(self) -> dict[str, Any]:
        s = self.spec.settings()
        if self.latency_timer_ms is not None:
            s["latency_timer_ms"] = self.latency_timer_ms
        return s

    def warnings(self) -> list[str]:
        if self.latency_timer_ms is not None and self.latency_timer_ms > 1:
            return [
                f"{self.name}: {self.spec.port} has a USB latency timer of {self.latency_timer_ms} ms: bytes "
                f'reach the host in batches up to that late; set 1 ms (udev ATTR{{latency_timer}}="1")'
            ]
        return []

    def open(self) -> None:
        import serial

        self.latency_timer_ms = usb_serial_latency_ms(self.spec.port, self.sysfs)
        bytesize, parity, stopbits = SERIAL_FORMATS[self.spec.line_format]
        self._ser = serial.serial_for_url(
            self.spec.port,
            baudrate=self.spec.baud,
            bytesize=bytesize,
            parity=parity,
            stopbits=stopbits,
            rtscts=self.spec.rtscts,
            timeout=self.read_timeout_s,
        )

    def close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            ser.close()

    def pump(self, stop: threading.Event, sink: Sink) -> None:
        import serial

        read = bulk_reader(self._ser, self.read_timeout_s)
        interval_ns = int(self.spec.read_interval_ms * 1e6)
        stats = self.stats
        monitor = self.monitor
        clock = self.clock
        while not stop.is_set():
            try:
                data = read()
            except (serial.SerialException, OSError) as exc:
                raise SourceLost(f"read failed on {self.spec.port}: {_one_line(exc)}") from None
            if not data:
                continue
            t_ns = clock.now_ns()
            stats.bytes += len(data)
            stats.reads += 1
            sink.on_bytes(self.name, data, t_ns)
            monitor.append(data)
            _pace(clock, t_ns, interval_ns)


class CanSource(Source):
    """A python-can bus; frames batched (span < CAN_BATCH_NS, ≤ CAN_BATCH_MAX) with per-frame host times.

    Batches carry ``t_ns`` (host receive time, UTC ns), ``hw_t_ns`` (python-can's message time
    stamp, ns on the interface's own base — the kernel's for socketcan; −1 if none), ``arb_id``,
    ``dlc`` (CAN FD: payload bytes), ``data`` (N, 8) uint8 — (N, 64) when the batch holds an FD
    frame over 8 bytes, stored whole — and ``flags`` (daq.recording_format CAN_* bits). A message
    that is no valid frame (see :func:`can_message_problem`) is dropped, counted and reported in a
    ``frames-dropped`` event, never handed to the writer (which would refuse the whole batch).
    """

    recv_timeout_s = 0.02

    def __init__(self, spec: CanSpec, clock: HostClock, **kw: Any):
        super().__init__(spec, clock, **kw)
        self.spec: CanSpec = spec
        self._bus: Any = None

    def open(self) -> None:
        import can

        kwargs = dict(self.spec.bus_kwargs)
        if self.spec.bitrate is not None:
            kwargs["bitrate"] = self.spec.bitrate
        self._bus = can.Bus(interface=self.spec.interface, channel=self.spec.channel, **kwargs)

    def close(self) -> None:
        bus, self._bus = self._bus, None
        if bus is not None:
            bus.shutdown()

    def pump(self, stop: threading.Event, sink: Sink) -> None:
        import can

        bus = self._bus
        stats = self.stats
        clock = self.clock
        t_l: list[int] = []
        hw_l: list[float] = []
        id_l: list[int] = []
        dlc_l: list[int] = []
        fl_l: list[int] = []
        pay_l: list[bytes] = []
        refused: list[str] = []
        t_first = 0

        def emit() -> None:
            n = len(t_l)
            if refused:
                sink.on_event(
                    self.name,
                    clock.now_ns(),
                    "frames-dropped",
                    f"{self.name}: {len(refused)} CAN messages are no valid frame and were dropped: "
                    + "; ".join(refused[:5])
                    + (" …" if len(refused) > 5 else ""),
                )
                refused.clear()
            if not n:
                return
            width = 64 if any(len(p) > 8 for p in pay_l) else 8
            data = np.frombuffer(b"".join(p.ljust(width, b"\0") for p in pay_l), dtype=np.uint8)
            hw = np.asarray(hw_l, dtype=np.float64)
            batch = {
                "t_ns": np.asarray(t_l, dtype=np.int64),
                "hw_t_ns": np.where(hw > 0, np.round(hw * 1e9), -1).astype(np.int64),
                "arb_id": np.asarray(id_l, dtype=np.uint32),
                "dlc": np.asarray(dlc_l, dtype=np.uint8),
                "data": data.reshape(n, width).copy(),
                "flags": np.asarray(fl_l, dtype=np.uint8),
            }
            for lst in (t_l, hw_l, id_l, dlc_l, fl_l, pay_l):
                lst.clear()
            sink.on_can(self.name, batch)
            self.monitor.append(batch)

        try:
            while not stop.is_set():
                try:
                    msg = bus.recv(timeout=self.recv_timeout_s)
                except (can.CanError, OSError, ValueError) as exc:
                    raise SourceLost(f"CAN receive failed on {self._where()}: {_one_line(exc)}") from None
                except Exception as exc:  # e.g. serial.SerialException from slcan
                    raise SourceLost(f"CAN receive failed on {self._where()}: {_one_line(exc)}") from None
                now = clock.now_ns()
                if (t_l or refused) and now - t_first >= CAN_BATCH_NS:  # close the batch: spans < 100 ms
                    emit()
                if msg is not None:
                    if not t_l and not refused:
                        t_first = now
                    why = can_message_problem(msg)
                    if why:
                        stats.dropped += 1
                        refused.append(why)
                        continue
                    flags = (
                        (FLAG_EXTENDED if msg.is_extended_id else 0)
                        | (FLAG_REMOTE if msg.is_remote_frame else 0)
                        | (FLAG_ERROR if msg.is_error_frame else 0)
                        | (FLAG_RX if msg.is_rx else 0)
                        | (FLAG_FD if msg.is_fd else 0)
                        | (FLAG_BRS if msg.is_fd and msg.bitrate_switch else 0)
                        | (FLAG_ESI if msg.is_fd and msg.error_state_indicator else 0)
                    )
                    payload = b"" if msg.is_remote_frame else bytes(msg.data)
                    t_l.append(now)
                    hw_l.append(msg.timestamp or 0.0)
                    id_l.append(msg.arbitration_id)
                    dlc_l.append(len(payload) if msg.is_fd else msg.dlc)
                    fl_l.append(flags)
                    pay_l.append(payload)
                    stats.frames += 1
                    stats.bytes += len(payload)  # CAN payload bytes
                    stats.reads += 1
                    if msg.is_error_frame:
                        stats.error_frames += 1
                if len(t_l) >= CAN_BATCH_MAX:
                    emit()
        finally:
            emit()  # frames received before a stop or a loss are never dropped


def can_message_problem(msg: Any) -> str:
    """Why a python-can Message cannot be stored as a CAN frame ("" if it can): id/length ranges.

    python-can hands over what a driver (or a peer on a virtual bus) made, unchecked: a standard
    id above 0x7FF, an id ≥ 2²⁹, a classic frame over 8 bytes or an FD length that is no FD length.
    """
    aid = msg.arbitration_id
    ext = msg.is_extended_id
    n = len(msg.data) if msg.data is not None else 0
    what = f"arb_id {aid:#x} {'extended' if ext else 'standard'}"
    if aid < 0 or aid >= (1 << 29 if ext else 0x800):
        return f"{what}: id out of range (standard ≤ 0x7FF, extended < 2**29)"
    if msg.is_fd:
        if msg.is_remote_frame or n not in _FD_LENGTHS:
            return f"{what}: CAN FD payload of {n} bytes (allowed {sorted(_FD_LENGTHS)}, no remote)"
    elif msg.dlc < 0 or msg.dlc > 8 or (not msg.is_remote_frame and n > 8):
        return f"{what}: classic frame with dlc {msg.dlc} / {n} data bytes (allowed 0..8)"
    return ""


class SlcanSource(CanSource):
    """CAN through an slcan (LAWICEL) adapter: python-can opens, configures and closes it; the
    receive path reads the port in bulk and parses whole reads with :func:`daq.slcan.parse_slcan`
    (python-can's per-line Message path costs ~36 µs per frame, too much for a loaded bus).

    Per-frame host time = the receive time of the read that completed the frame's line; the
    adapter's own ms time stamp (``Z1`` mode) is not a wall time and is dropped (hw_t_ns = −1).
    """

    read_timeout_s = 0.02

    def pump(self, stop: threading.Event, sink: Sink) -> None:
        import serial

        from daq.slcan import parse_slcan

        port = self._bus.serialPortOrig
        port.timeout = self.read_timeout_s
        read = bulk_reader(port, self.read_timeout_s)
        interval_ns = int(self.spec.read_interval_ms * 1e6)
        stats = self.stats
        clock = self.clock
        rest = b""
        reads: list[bytes] = []
        read_t: list[int] = []
        pending = 0

        def emit() -> None:
            # parse everything read since the last batch at once (numpy overhead per call, not per read)
            nonlocal rest, pending
            if not reads:
                return
            sizes = np.fromiter((len(r) for r in reads), dtype=np.int64, count=len(reads))
            read_end = len(rest) + np.cumsum(sizes)
            t_read = np.asarray(read_t, dtype=np.int64)
            buf = rest + b"".join(reads)
            reads.clear()
            read_t.clear()
            pending = 0
            fr, used, bad = parse_slcan(buf)
            rest = buf[used:]
            if len(rest) > 4096:  # no line end for 4 KiB: not an slcan stream
                stats.malformed += 1
                rest = b""
            stats.malformed += bad
            n = fr["arb_id"].size
            if not n:
                return
            t_ns = t_read[np.searchsorted(read_end, fr["end"], side="right")]
            flags = (
                np.where(fr["extended"], FLAG_EXTENDED, 0)
                | np.where(fr["remote"], FLAG_REMOTE, 0)
                | np.where(fr["fd"], FLAG_FD, 0)
                | np.where(fr["brs"], FLAG_BRS, 0)
                | FLAG_RX
            ).astype(np.uint8)
            stats.frames += n
            stats.bytes += int(fr["dlc"][~fr["remote"]].sum())  # CAN payload bytes
            sink.on_can(
                self.name,
                {
                    "t_ns": t_ns,
                    "hw_t_ns": np.full(n, -1, dtype=np.int64),
                    "arb_id": fr["arb_id"],
                    "dlc": fr["dlc"],
                    "data": fr["data"],
                    "flags": flags,
                },
            )

        try:
            while not stop.is_set():
                try:
                    chunk = read()
                except (serial.SerialException, OSError) as exc:
                    raise SourceLost(f"CAN receive failed on {self._where()}: {_one_line(exc)}") from None
                now = clock.now_ns()
                if read_t and now - read_t[0] >= CAN_BATCH_NS:  # before adding: batch spans stay < 100 ms
                    emit()
                if chunk:
                    stats.reads += 1
                    reads.append(chunk)
                    read_t.append(now)
                    pending += len(chunk)
                    if pending >= 65536:
                        emit()
                if chunk:
                    _pace(clock, now, interval_ns)
        finally:
            emit()


def _pace(clock: HostClock, t_read_ns: int, interval_ns: int) -> None:
    """Sleep until ``interval_ns`` after the read at ``t_read_ns`` (bytes keep arriving meanwhile)."""
    if interval_ns > 0:
        wait = t_read_ns + interval_ns - clock.now_ns()
        if wait > 0:
            time.sleep(wait / 1e9)


def make_source(spec: SerialSpec | CanSpec, clock: HostClock, **kw: Any) -> Source:
    """The source object for a parsed spec."""
    if isinstance(spec, CanSpec):
        return SlcanSource(spec, clock, **kw) if spec.interface == "slcan" else CanSource(spec, clock, **kw)
    return SerialSource(spec, clock, **kw)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."
