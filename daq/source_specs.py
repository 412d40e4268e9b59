"""Source specs: the logger's ``--serial``/``--gnss``/``--can`` values parsed and checked.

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

The sources that read them are daq.sources'.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from typing import Any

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


#: shortest time between two reads of a serial port or slcan adapter (ms). A pty (or a native
#: UART) wakes the reader for every few bytes — ~4000 wake-ups/s at 1 Mbaud, the logger's main
#: CPU cost; reading at most every 1 ms bounds that at the time-stamp resolution of a USB
#: adapter with a 1 ms latency timer. Receive times are then up to this much late.
DEFAULT_READ_INTERVAL_MS = 1.0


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
