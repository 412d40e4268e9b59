"""Acquisition sources for the logger: serial ports (IMU, GNSS) and CAN buses.

Source syntax (one command-line value per source)::

    --serial NAME=PORT[@BAUD[:KEY=VALUE[,KEY=VALUE...]]]      IMU serial stream
    --gnss   NAME=PORT[@BAUD[:KEY=VALUE[,KEY=VALUE...]]]      GNSS receiver (NMEA and/or UBX)
    --can    NAME=INTERFACE:CHANNEL[@BITRATE[:KEY=VALUE,...]] any python-can interface

PORT is a device path (``/dev/ttyUSB0``) or any pyserial URL (``loop://``, ``spy://...``,
``socket://host:port``, ``rfc2217://...``); BAUD in bit/s. The text after the *last* ``@`` is the
baud (or CAN bit rate) and the options, so ports may contain ``:``. Serial keys: ``profile``
(IMU scale-factor profile, imu only), ``format`` (``8N1``, ``8E1``, ``8O1``, ``8N2``, ``7E1``…),
``rtscts`` (0/1), ``read_interval_ms`` (shortest time between reads, default 1; 0 = read at every
wake-up), ``proto`` (gnss only: ``nmea``, ``ubx``, ``mixed``). CAN keys: ``profile`` (CAN profile /
DBC name, stored as metadata), ``dbc`` (DBC file, or ``hg1700``) and ``mapping`` (field-mapping
TOML, see :func:`daq.can_profile.load_mapping`) — both loaded and checked when the option is
parsed, their paths stored in the settings so ``hilnav log info|export`` decode the IMU —,
``read_interval_ms`` (slcan) and any python-can bus keyword
(``sleep_after_open=0``, ``tty_baudrate=115200``, ``receive_own_messages=false`` …).

Each source runs in its own reader thread (:meth:`Source.run`): it stamps every read with the
logger's one host clock (:class:`daq.clock.HostClock`, UTC ns), hands it to the sink, and on loss
(unplugged adapter, EIO on a closed pty, CAN bus error) tells the sink, closes the port and
re-opens it with exponential back-off until stopped. Decoding for the status line happens
elsewhere (the reader only queues a copy of the bytes), so it can never slow the recording.
"""

from __future__ import annotations

import collections
import os
import re
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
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
from nav.exceptions import HilnavError

#: serial line formats: name -> (bytesize, parity, stopbits)
SERIAL_FORMATS = {
    "8N1": (8, "N", 1),
    "8E1": (8, "E", 1),
    "8O1": (8, "O", 1),
    "8N2": (8, "N", 2),
    "7E1": (7, "E", 1),
    "7O1": (7, "O", 1),
}
GNSS_PROTOS = {"nmea": "gnss-nmea", "ubx": "gnss-ubx", "mixed": "gnss-mixed"}
#: defaults without @BAUD; an IMU takes its profile's line rate instead (daq.imu_profile)
DEFAULT_BAUD = {"imu-serial": 1_000_000, "gnss": 115200}
MAX_BAUD = 16_000_000
#: python-can interfaces the logger refuses: udp_multicast sends on the machine's LAN interface
REFUSED_CAN_INTERFACES = {"udp_multicast": "it sends on the LAN interface; use slcan over a pty or socketcan"}
#: CAN frames per stored batch at most, and the longest a batch waits (ns)
CAN_BATCH_MAX = 2000
CAN_BATCH_NS = 100_000_000
#: shortest time between two reads of a serial port or slcan adapter (ms). A pty (or a native
#: UART) wakes the reader for every few bytes — ~4000 wake-ups/s at 1 Mbaud, the logger's main
#: CPU cost; reading at most every 1 ms bounds that at the time-stamp resolution of a USB
#: adapter with a 1 ms latency timer. Receive times are then up to this much late.
DEFAULT_READ_INTERVAL_MS = 1.0
#: CAN flags (recording format): bit0 extended id, bit1 remote, bit2 error frame, bit3 rx-from-bus
# the CAN block flag bits, one definition (daq.recording_format), re-exported under these names
FLAG_EXTENDED, FLAG_REMOTE, FLAG_ERROR, FLAG_RX = CAN_EXTENDED, CAN_REMOTE, CAN_ERROR, CAN_RX
FLAG_FD, FLAG_BRS, FLAG_ESI = CAN_FD, CAN_BRS, CAN_ESI
_FD_LENGTHS = frozenset(CAN_FD_LENGTHS)

_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.-]*$")
_TAIL_RE = re.compile(r"^(?P<rate>[^:]*)(?::(?P<opts>.*))?$")


def imu_profile_names() -> list[str]:
    """Allowed IMU profile names (from ``daq.imu_profile`` when present)."""
    try:
        from daq import imu_profile

        names = getattr(imu_profile, "PROFILES", None)
        if names:
            return sorted(names)
    except ImportError:
        pass
    return ["hg1700-ag58", "hg1700-ag62", "hg4930"]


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


# --------------------------------------------------------------------------- specs


@dataclass(frozen=True)
class SerialSpec:
    """A serial source: name, recording kind, pyserial port/URL, baud (bit/s), line format, options."""

    name: str
    kind: str
    port: str
    baud: int
    line_format: str = "8N1"
    rtscts: bool = False
    profile: str | None = None
    text: str = ""
    read_interval_ms: float = DEFAULT_READ_INTERVAL_MS

    def settings(self) -> dict[str, Any]:
        s: dict[str, Any] = {
            "port": self.port,
            "baud_bps": self.baud,
            "format": self.line_format,
            "rtscts": self.rtscts,
            "read_interval_ms": self.read_interval_ms,
            "spec": self.text,
        }
        if self.profile:
            s["profile"] = self.profile
        return s


@dataclass(frozen=True)
class CanSpec:
    """A CAN source: python-can interface and channel, bit rate (bit/s) and bus keywords."""

    name: str
    interface: str
    channel: str
    bitrate: int | None = None
    profile: str | None = None
    bus_kwargs: dict[str, Any] = field(default_factory=dict)
    text: str = ""
    kind: str = "can"
    read_interval_ms: float = DEFAULT_READ_INTERVAL_MS  #: slcan only (bulk reads)
    dbc: str | None = None  #: DBC name ("hg1700") or absolute path, checked when parsed
    mapping: str | None = None  #: field-mapping TOML (absolute path), checked when parsed

    def settings(self) -> dict[str, Any]:
        s: dict[str, Any] = {"interface": self.interface, "channel": self.channel, "spec": self.text}
        if self.dbc:
            s["dbc"] = self.dbc
        if self.mapping:
            s["mapping"] = self.mapping
        if self.interface == "slcan":
            s["read_interval_ms"] = self.read_interval_ms
        if self.bitrate is not None:
            s["bitrate_bps"] = self.bitrate
        if self.profile:
            s["profile"] = self.profile
        s.update({f"bus_{k}": v for k, v in self.bus_kwargs.items()})
        return s


def _split_name(text: str, option: str) -> tuple[str, str]:
    name, sep, rest = text.partition("=")
    if not sep or not rest:
        raise HilnavError(f"{option} {text!r}: expected NAME=PORT[@RATE[:KEY=VALUE,...]]")
    name = name.strip()
    if not _NAME_RE.match(name):
        raise HilnavError(f"{option} {text!r}: source name {name!r} must match [A-Za-z_][A-Za-z0-9_.-]*")
    return name, rest


def _split_rate(rest: str, text: str, option: str, what: str) -> tuple[str, str | None, dict[str, str]]:
    """Split ``PORT[@RATE[:OPTS]]`` at the last ``@``; returns (port, rate text or None, options)."""
    if "@" not in rest:
        return rest, None, {}
    port, _, tail = rest.rpartition("@")
    if not port:
        raise HilnavError(f"{option} {text!r}: empty port before '@'")
    m = _TAIL_RE.match(tail)
    assert m is not None
    opts: dict[str, str] = {}
    if m.group("opts"):
        for item in m.group("opts").split(","):
            key, sep, value = item.partition("=")
            if not sep or not key.strip():
                raise HilnavError(f"{option} {text!r}: option {item!r} is not KEY=VALUE")
            opts[key.strip()] = value.strip()
    return port, m.group("rate"), opts


def _parse_rate(rate: str | None, text: str, option: str, what: str, default: int | None) -> int | None:
    if rate is None:
        return default
    r = rate.strip().lower()
    mult = 1
    if r.endswith("k"):
        r, mult = r[:-1], 1000
    elif r.endswith("m"):
        r, mult = r[:-1], 1_000_000
    if not r.isdigit() or int(r) * mult <= 0 or int(r) * mult > MAX_BAUD:
        raise HilnavError(
            f"{option} {text!r}: bad {what} {rate!r}; expected a positive integer in bit/s "
            f"(e.g. 921600, 1000000, 500k, 1M) up to {MAX_BAUD}"
        )
    return int(r) * mult


def parse_serial_spec(text: str, *, gnss: bool = False) -> SerialSpec:
    """Parse a ``--serial`` (IMU) or ``--gnss`` value; raises HilnavError naming the bad part."""
    option = "--gnss" if gnss else "--serial"
    name, rest = _split_name(text, option)
    port, rate, opts = _split_rate(rest, text, option, "baud rate")
    if not port.strip():
        raise HilnavError(f"{option} {text!r}: empty port")
    baud = _parse_rate(rate, text, option, "baud rate", DEFAULT_BAUD["gnss" if gnss else "imu-serial"])
    assert baud is not None
    allowed = {"format", "rtscts", "read_interval_ms"} | ({"proto"} if gnss else {"profile"})
    for key in opts:
        if key not in allowed:
            raise HilnavError(
                f"{option} {text!r}: unknown option {key!r}; allowed: {', '.join(sorted(allowed))}"
            )
    fmt = opts.get("format", "8N1").upper()
    if fmt not in SERIAL_FORMATS:
        raise HilnavError(f"{option} {text!r}: unknown format {fmt!r}; allowed: {', '.join(SERIAL_FORMATS)}")
    rtscts_text = opts.get("rtscts", "0").lower()
    if rtscts_text not in {"0", "1", "true", "false"}:
        raise HilnavError(f"{option} {text!r}: rtscts must be 0 or 1, not {rtscts_text!r}")
    profile = None
    if gnss:
        proto = opts.get("proto", "mixed").lower()
        if proto not in GNSS_PROTOS:
            raise HilnavError(
                f"{option} {text!r}: unknown proto {proto!r}; allowed: {', '.join(GNSS_PROTOS)}"
            )
        kind = GNSS_PROTOS[proto]
    else:
        kind = "imu-serial"
        profile = opts.get("profile", "hg1700-ag58")
        names = imu_profile_names()
        if profile not in names:
            raise HilnavError(f"{option} {text!r}: unknown profile {profile!r}; allowed: {', '.join(names)}")
        if rate is None:  # the device family's line rate (HG4930 async: 1 Mbit/s RS-422)
            from daq.imu_profile import get_profile

            baud = get_profile(profile).line_rate_bps
    return SerialSpec(
        name=name,
        kind=kind,
        port=port,
        baud=baud,
        line_format=fmt,
        rtscts=rtscts_text in {"1", "true"},
        profile=profile,
        text=text,
        read_interval_ms=_read_interval(opts, text, option),
    )


def _read_interval(opts: dict[str, str], text: str, option: str) -> float:
    value = opts.pop("read_interval_ms", None)
    if value is None:
        return DEFAULT_READ_INTERVAL_MS
    try:
        ms = float(value)
    except ValueError:
        ms = -1.0
    if not 0.0 <= ms <= 100.0:
        raise HilnavError(
            f"{option} {text!r}: read_interval_ms must be a number of ms in 0..100, not {value!r}"
        )
    return ms


def _typed(value: str) -> Any:
    low = value.lower()
    if low in {"true", "false"}:
        return low == "true"
    for conv in (int, float):
        try:
            return conv(value)
        except ValueError:
            pass
    return value


def parse_can_spec(text: str) -> CanSpec:
    """Parse a ``--can NAME=INTERFACE:CHANNEL[@BITRATE[:KEY=VALUE,...]]`` value."""
    import can

    option = "--can"
    name, rest = _split_name(text, option)
    iface, sep, chan_rest = rest.partition(":")
    iface = iface.strip()
    if not sep or not chan_rest:
        raise HilnavError(
            f"{option} {text!r}: expected NAME=INTERFACE:CHANNEL[@BITRATE], e.g. can0=socketcan:can0@500000"
        )
    if iface in REFUSED_CAN_INTERFACES:
        raise HilnavError(
            f"{option} {text!r}: interface {iface!r} is refused: {REFUSED_CAN_INTERFACES[iface]}"
        )
    valid = sorted(set(can.VALID_INTERFACES) - set(REFUSED_CAN_INTERFACES))
    if iface not in valid:
        raise HilnavError(f"{option} {text!r}: unknown CAN interface {iface!r}; allowed: {', '.join(valid)}")
    channel, rate, opts = _split_rate(chan_rest, text, option, "bit rate")
    if not channel.strip():
        raise HilnavError(f"{option} {text!r}: empty channel")
    bitrate = _parse_rate(rate, text, option, "bit rate", None) if rate else None
    profile = opts.pop("profile", None)
    dbc, mapping = opts.pop("dbc", None), opts.pop("mapping", None)
    if dbc or mapping:  # a user DBC / field mapping: load it now, so a bad file stops before recording
        from daq.can_profile import BUILTIN_NAMES, load_profile

        try:
            load_profile(dbc, mapping)
        except HilnavError as exc:
            raise HilnavError(f"{option} {text!r}: {exc}") from None
        dbc = dbc if dbc is None or dbc in BUILTIN_NAMES else os.path.abspath(dbc)
        mapping = None if mapping is None else os.path.abspath(mapping)
    read_interval_ms = _read_interval(opts, text, option)
    kwargs = {k: _typed(v) for k, v in opts.items()}
    for bad in ("interface", "channel", "bitrate"):
        if bad in kwargs:
            raise HilnavError(
                f"{option} {text!r}: option {bad!r} belongs in the INTERFACE:CHANNEL@BITRATE part"
            )
    return CanSpec(
        name=name,
        interface=iface,
        channel=channel,
        bitrate=bitrate,
        profile=profile,
        bus_kwargs=kwargs,
        text=text,
        read_interval_ms=read_interval_ms,
        dbc=dbc,
        mapping=mapping,
    )


# --------------------------------------------------------------------------- sink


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


# --------------------------------------------------------------------------- sources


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
