"""Fault injection on an output's stream: what a bad sensor or a bad cable does to the wire.

A fault is scheduled (``at_s``: the first piece at or after that recording time; with
``duration_s``, every piece in ``[at_s, at_s + duration_s)``) or random (``probability`` per piece,
from a seeded stream named by the output and the kind; within the window when ``at_s`` is also
given). A *piece* is what the recording stores per time stamp: one frame of a rendered recording, one
serial read of a logged one, one CAN frame. Frame-aware faults find the HG1700 / NMEA / UBX frames
inside each piece and rewrite them with valid checksums (except ``corrupt_checksum``).

======================  ===========================================================================
kind                    effect (params, defaults)
======================  ===========================================================================
drop                    the piece / CAN frame is not sent
corrupt_checksum        HG1700 checksum word, NMEA ``*HH``, UBX CK_A/CK_B inverted; CAN: last data
                        byte inverted; unknown bytes: last byte inverted
split                   the piece is written in two parts ``gap_us`` (2000) apart, cut at ``at``
                        (fraction 0.5)
delay                   the piece leaves ``delay_ms`` (20) late (later pieces are not held back)
duplicate               the piece is written twice
status_fail             HG1700 status word 1 |= ``mask`` (0x8070: IMU, gyro, accelerometer failed,
                        "IMU OK" bit 15 = failed); window default 1 s
stuck_axis              HG1700 ``sensor`` (gyro|accel) ``axis`` (0..2): rate/accel and Δθ/Δv fields
                        hold their values from the window's first frame; window default 1 s
saturate_axis           the same fields at full scale (``sign`` +1 / -1); window default 1 s
gnss_outage             GNSS output silent for the window (default 5 s)
position_jump           NMEA GGA/RMC/GLL and UBX NAV-PVT positions moved ``north_m`` (100) /
                        ``east_m`` (0) for the window (default 5 s)
======================  ===========================================================================
"""

from __future__ import annotations

import re
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from replay.config import FaultSpec

NS = 1_000_000_000
WINDOW_DEFAULT_S = {
    "status_fail": 1.0,
    "stuck_axis": 1.0,
    "saturate_axis": 1.0,
    "gnss_outage": 5.0,
    "position_jump": 5.0,
}
_NMEA = re.compile(rb"\$([A-Z]{2}[A-Z]{3}),([^*\r\n$]*)\*([0-9A-Fa-f]{2})")
_EARTH_R = 6_371_000.0


@dataclass
class Fault:
    """One live fault of an output (a FaultSpec with its random stream and window)."""

    spec: FaultSpec
    start_ns: int | None
    end_ns: int | None
    rng: np.random.Generator | None
    fired: bool = False  # single-piece scheduled faults fire once
    active: bool = False
    hold: dict[int, bytes] = field(default_factory=dict)  # stuck_axis: field offset -> held bytes
    _draws: np.ndarray | None = None
    _k: int = 0

    def draw(self) -> float:
        if self._draws is None or self._k >= self._draws.size:
            assert self.rng is not None
            self._draws = self.rng.random(4096)
            self._k = 0
        v = float(self._draws[self._k])
        self._k += 1
        return v


def make_faults(specs: list[FaultSpec], origin_ns: int = 0) -> list[Fault]:
    out = []
    for s in specs:
        start = None if s.at_s is None else origin_ns + round(s.at_s * NS)
        dur = s.duration_s if s.duration_s is not None else WINDOW_DEFAULT_S.get(s.kind)
        end = None if (start is None or dur is None) else start + round(dur * NS)
        rng = None
        if s.probability is not None:
            name = zlib.crc32(f"replay.fault/{s.output}/{s.kind}".encode())
            rng = np.random.default_rng(np.random.SeedSequence([int(s.seed) & 0xFFFFFFFF, name]))
        out.append(Fault(s, start, end, rng))
    return out


def _hg_frames(piece: bytes) -> list[tuple[int, int]]:
    """(offset, length) of complete HG1700 0x01/0x02 frames with a valid checksum in ``piece``."""
    out, i, n = [], 0, len(piece)
    while i + 20 <= n:
        if piece[i] == 0x0E and piece[i + 1] in (1, 2):
            ln = 20 if piece[i + 1] == 1 else 44
            if i + ln <= n:
                words = struct.unpack_from(f"<{ln // 2}H", piece, i)
                if sum(words[:-1]) & 0xFFFF == words[-1]:
                    out.append((i, ln))
                    i += ln
                    continue
        i += 1
    return out


def _hg_fix(buf: bytearray, off: int, ln: int) -> None:
    words = struct.unpack_from(f"<{ln // 2 - 1}H", buf, off)
    struct.pack_into("<H", buf, off + ln - 2, sum(words) & 0xFFFF)


def _ubx_frames(piece: bytes) -> list[tuple[int, int]]:
    out, i = [], piece.find(b"\xb5\x62")
    while 0 <= i and i + 8 <= len(piece):
        ln = struct.unpack_from("<H", piece, i + 4)[0] + 8
        if i + ln <= len(piece):
            out.append((i, ln))
            i = piece.find(b"\xb5\x62", i + ln)
        else:
            break
    return out


def _ubx_fix(buf: bytearray, off: int, ln: int) -> None:
    a = b = 0
    for c in buf[off + 2 : off + ln - 2]:
        a = (a + c) & 0xFF
        b = (b + a) & 0xFF
    buf[off + ln - 2], buf[off + ln - 1] = a, b


def _nmea_sum(body: bytes) -> int:
    c = 0
    for x in body:
        c ^= x
    return c


def _shift_coord(value: bytes, hemi: bytes, d_deg: float, lat: bool) -> tuple[bytes, bytes]:
    """ddmm.mmmm / dddmm.mmmm + hemisphere moved by d_deg (keeps the field's decimals)."""
    if not value:
        return value, hemi
    dd = 2 if lat else 3
    deg = int(value[:dd]) + float(value[dd:]) / 60.0
    if hemi in (b"S", b"W"):
        deg = -deg
    deg += d_deg
    h = (b"N" if deg >= 0 else b"S") if lat else (b"E" if deg >= 0 else b"W")
    a = abs(deg)
    d = int(a)
    m = (a - d) * 60.0
    dec = len(value) - value.index(b".") - 1 if b"." in value else 4
    txt = f"{d:0{dd}d}{m:0{3 + dec}.{dec}f}".encode()
    return txt, h


def _jump_nmea(piece: bytes, dn: float, de: float, lat0: float | None = None) -> bytes:
    def fix(m: re.Match) -> bytes:
        addr, body = m.group(1), m.group(2)
        f = body.split(b",")
        idx = {b"GGA": 1, b"RMC": 2, b"GLL": 0, b"GNS": 1}.get(addr[2:])
        if idx is None or len(f) < idx + 4 or not f[idx]:
            return m.group(0)
        lat_deg = int(f[idx][:2]) + float(f[idx][2:]) / 60.0
        d_lat = np.degrees(dn / _EARTH_R)
        d_lon = np.degrees(de / (_EARTH_R * max(np.cos(np.radians(lat_deg)), 1e-6)))
        f[idx], f[idx + 1] = _shift_coord(f[idx], f[idx + 1], float(d_lat), True)
        f[idx + 2], f[idx + 3] = _shift_coord(f[idx + 2], f[idx + 3], float(d_lon), False)
        nb = b",".join(f)
        return b"$" + addr + b"," + nb + b"*" + f"{_nmea_sum(addr + b',' + nb):02X}".encode()

    return _NMEA.sub(fix, piece)


def _corrupt(piece: bytes) -> bytes:
    buf = bytearray(piece)
    hit = False
    for off, ln in _hg_frames(piece):
        buf[off + ln - 2] ^= 0xFF
        buf[off + ln - 1] ^= 0xFF
        hit = True
    for m in _NMEA.finditer(piece):
        s = m.start(3)
        buf[s : s + 2] = f"{int(m.group(3), 16) ^ 0xFF:02X}".encode()
        hit = True
    for off, ln in _ubx_frames(piece):
        buf[off + ln - 2] ^= 0xFF
        buf[off + ln - 1] ^= 0xFF
        hit = True
    if not hit and buf:
        buf[-1] ^= 0xFF
    return bytes(buf)


def _corrupt_can(frame: tuple) -> tuple:
    arb, n, d, fl = frame
    k = max(int(n), 1) - 1
    b = bytearray(d)
    b[k] ^= 0xFF
    return (arb, n, bytes(b), fl)


def _imu_fields(sensor: str, axis: int, inertial: bool) -> list[tuple[int, int]]:
    """(offset in frame, size) of the fields of one sensor axis."""
    base = 2 if sensor == "gyro" else 8
    out = [(base + 2 * axis, 2)]
    if inertial:
        out.append(((18 if sensor == "gyro" else 30) + 4 * axis, 4))
    return out


def _imu_edit(piece: bytes, f: Fault) -> bytes:
    kind, p = f.spec.kind, f.spec.params
    buf = bytearray(piece)
    for off, ln in _hg_frames(piece):
        if kind == "status_fail":
            s1 = struct.unpack_from("<H", buf, off + 14)[0] | (int(p.get("mask", 0x8070)) & 0xFFFC)
            struct.pack_into("<H", buf, off + 14, s1 & 0xFFFF)
        else:
            sensor = str(p.get("sensor", "gyro"))
            axis = int(p.get("axis", 0)) % 3
            for fo, size in _imu_fields(sensor, axis, ln == 44):
                if kind == "stuck_axis":
                    key = fo * 10 + size
                    held = f.hold.setdefault(key, bytes(buf[off + fo : off + fo + size]))
                    buf[off + fo : off + fo + size] = held
                else:  # saturate_axis
                    neg = float(p.get("sign", 1)) < 0
                    v = (-(1 << (8 * size - 1))) if neg else (1 << (8 * size - 1)) - 1
                    struct.pack_into("<h" if size == 2 else "<i", buf, off + fo, v)
        _hg_fix(buf, off, ln)
    return bytes(buf)


def _ubx_jump(piece: bytes, dn: float, de: float) -> bytes:
    buf = bytearray(piece)
    for off, ln in _ubx_frames(piece):
        if buf[off + 2] == 0x01 and buf[off + 3] == 0x07 and ln >= 6 + 36 + 2:
            pay = off + 6
            lon, lat = struct.unpack_from("<ii", buf, pay + 24)
            lat_deg = lat * 1e-7
            lat2 = lat + round(np.degrees(dn / _EARTH_R) * 1e7)
            lon2 = lon + round(np.degrees(de / (_EARTH_R * max(np.cos(np.radians(lat_deg)), 1e-6))) * 1e7)
            struct.pack_into("<ii", buf, pay + 24, lon2, lat2)
            _ubx_fix(buf, off, ln)
    return bytes(buf)


class FaultSet:
    """The live faults of one output; :meth:`apply` rewrites one piece."""

    def __init__(self, specs: list[FaultSpec], origin_ns: int = 0) -> None:
        self.origin = origin_ns
        self.faults = make_faults(specs, origin_ns)
        self.injected = 0
        self.events: list[tuple[str, str]] = []  # (kind, detail) to log

    def __bool__(self) -> bool:
        return bool(self.faults)

    def _hits(self, f: Fault, t_rec: int) -> bool:
        s = f.spec
        if f.start_ns is not None:
            if f.end_ns is None:  # one scheduled piece
                if f.rng is None:
                    if f.fired or t_rec < f.start_ns:
                        return False
                    f.fired = True
                    return True
                if t_rec < f.start_ns:
                    return False
            else:
                inside = f.start_ns <= t_rec < f.end_ns
                if inside != f.active:
                    f.active = inside
                    if not inside:
                        f.hold.clear()
                    self.events.append(
                        (
                            "fault-start" if inside else "fault-end",
                            f"{s.kind} at {(t_rec - self.origin) / NS:.3f} s",
                        )
                    )
                if not inside:
                    return False
                if f.rng is None:
                    return True
        return f.draw() < float(s.probability or 0.0)

    def apply(self, t_rec: int, piece: Any, can: bool) -> list[tuple[int, Any, bool]] | None:
        """None: unchanged; else the (extra delay ns, piece, starts a frame) writes that replace it
        ([] = dropped).

        ``piece`` is bytes, or for CAN a tuple (arb_id, dlc, data bytes, flags).
        """
        out: list[tuple[int, Any, bool]] | None = None
        for f in self.faults:
            if not self._hits(f, t_rec):
                continue
            kind, p = f.spec.kind, f.spec.params
            cur = out if out is not None else [(0, piece, True)]
            self.injected += 1
            if f.end_ns is None or f.rng is not None:  # scheduled windows log start/end; hits each
                self.events.append(("fault", f"{kind} at {(t_rec - self.origin) / NS:.6f} s"))
            if kind in ("drop", "gnss_outage"):
                return []
            if kind == "duplicate":
                out = cur + cur
            elif kind == "delay":
                d = int(float(p.get("delay_ms", 20.0)) * 1e6)
                out = [(dl + d, x, st) for dl, x, st in cur]
            elif kind == "split" and not can:
                gap = int(float(p.get("gap_us", 2000.0)) * 1e3)
                frac = float(p.get("at", 0.5))
                nxt = []
                for dl, x, st in cur:
                    k = min(max(1, int(len(x) * frac)), max(len(x) - 1, 1))
                    nxt += [(dl, x[:k], st), (dl + gap, x[k:], False)] if len(x) > 1 else [(dl, x, st)]
                out = nxt
            elif kind == "corrupt_checksum":
                if can:
                    out = [(dl, _corrupt_can(x), st) for dl, x, st in cur]
                else:
                    out = [(dl, _corrupt(x), st) for dl, x, st in cur]
            elif kind in ("status_fail", "stuck_axis", "saturate_axis") and not can:
                out = [(dl, _imu_edit(x, f), st) for dl, x, st in cur]
            elif kind == "position_jump" and not can:
                dn, de = float(p.get("north_m", 100.0)), float(p.get("east_m", 0.0))
                out = [(dl, _ubx_jump(_jump_nmea(x, dn, de), dn, de), st) for dl, x, st in cur]
        return out
