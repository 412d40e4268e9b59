"""u-blox UBX: NAV-PVT (class 0x01, id 0x07, 92-byte payload) packed and unpacked in bulk with numpy.

Frame: ``B5 62 | class | id | length u16 LE | payload | CK_A CK_B`` with the 8-bit Fletcher
checksum over class … payload. The payload layout is pyubx2 1.4.0's (protocols.md §2.2);
integers are computed from SI inputs by rounding to nearest (pyubx2's builder truncates
``int(val / scale)``, so its bytes can be 1 LSB off: pack yourself, parse with pyubx2).

Fields written (units as on the wire): iTOW ms (GPS time of week, floor), UTC year … sec
plus ``nano`` (ns past that second, 0 … 1e9−1), valid = 0x07 (date, time, fully
resolved), tAcc ns, fixType, flags (bit 0 gnssFixOK when fixType ≥ 2), flags2 0xE0
(confirmed available/date/time), numSV, lon/lat 1e-7 deg, height/hMSL mm, hAcc/vAcc mm,
velN/velE/velD mm/s (velD = −v_up), gSpeed mm/s, headMot 1e-5 deg ([0, 360)), sAcc mm/s,
headAcc 1e-5 deg, pDOP 0.01, flags3 0, headVeh = headMot, magDec/magAcc 0.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from daq.gps_time import DEFAULT_LEAP_S, gps_to_utc_ns, gps_week_tow, utc_fields, utc_to_gps_ns
from nav.exceptions import HilnavError

__all__ = [
    "NAV_PVT_DTYPE",
    "NAV_PVT_LEN",
    "decode_nav_pvt",
    "parse_ubx",
    "ubx_checksum",
    "ubx_frame",
    "ubx_nav_pvt",
]

SYNC = b"\xb5\x62"
NAV_PVT_CLASS, NAV_PVT_ID, NAV_PVT_LEN = 0x01, 0x07, 92

NAV_PVT_DTYPE = np.dtype(
    {
        "names": [
            "iTOW",
            "year",
            "month",
            "day",
            "hour",
            "min",
            "sec",
            "valid",
            "tAcc",
            "nano",
            "fixType",
            "flags",
            "flags2",
            "numSV",
            "lon",
            "lat",
            "height",
            "hMSL",
            "hAcc",
            "vAcc",
            "velN",
            "velE",
            "velD",
            "gSpeed",
            "headMot",
            "sAcc",
            "headAcc",
            "pDOP",
            "flags3",
            "headVeh",
            "magDec",
            "magAcc",
        ],
        "formats": [
            "<u4",
            "<u2",
            "u1",
            "u1",
            "u1",
            "u1",
            "u1",
            "u1",
            "<u4",
            "<i4",
            "u1",
            "u1",
            "u1",
            "u1",
            "<i4",
            "<i4",
            "<i4",
            "<i4",
            "<u4",
            "<u4",
            "<i4",
            "<i4",
            "<i4",
            "<i4",
            "<i4",
            "<u4",
            "<u4",
            "<u2",
            "<u2",
            "<i4",
            "<i2",
            "<u2",
        ],
        "offsets": [
            0,
            4,
            6,
            7,
            8,
            9,
            10,
            11,
            12,
            16,
            20,
            21,
            22,
            23,
            24,
            28,
            32,
            36,
            40,
            44,
            48,
            52,
            56,
            60,
            64,
            68,
            72,
            76,
            78,
            84,
            88,
            90,
        ],
        "itemsize": NAV_PVT_LEN,
    }
)


def ubx_checksum(body: bytes) -> bytes:
    """8-bit Fletcher checksum (CK_A, CK_B) of class … payload."""
    a = b = 0
    for x in body:
        a = (a + x) & 0xFF
        b = (b + a) & 0xFF
    return bytes((a, b))


def ubx_frame(cls: int, msg_id: int, payload: bytes) -> bytes:
    """Wrap one payload into a UBX frame."""
    body = bytes((cls, msg_id)) + len(payload).to_bytes(2, "little") + payload
    return SYNC + body + ubx_checksum(body)


def _frames(cls: int, msg_id: int, payloads: np.ndarray) -> tuple[bytes, np.ndarray]:
    """(N, L) uint8 payloads → concatenated frames with vectorised Fletcher checksums."""
    n, ln = payloads.shape
    body = np.empty((n, 4 + ln), np.uint8)
    body[:, 0], body[:, 1] = cls, msg_id
    body[:, 2], body[:, 3] = ln & 0xFF, ln >> 8
    body[:, 4:] = payloads
    w = np.arange(body.shape[1], 0, -1, dtype=np.int64)
    ck_a = body.sum(axis=1, dtype=np.int64) & 0xFF
    ck_b = (body.astype(np.int64) @ w) & 0xFF
    out = np.empty((n, 2 + body.shape[1] + 2), np.uint8)
    out[:, 0], out[:, 1] = 0xB5, 0x62
    out[:, 2:-2] = body
    out[:, -2], out[:, -1] = ck_a, ck_b
    return out.tobytes(), np.arange(n, dtype=np.int64) * out.shape[1]


def _col(x: Any, n: int, name: str) -> np.ndarray:
    a = np.asarray(x, np.float64)
    a = np.broadcast_to(a, (n,)) if a.ndim == 0 else a
    if a.shape != (n,):
        raise HilnavError(f"{name}: expected a scalar or shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise HilnavError(f"{name}[{int(np.flatnonzero(~np.isfinite(a))[0])}]: non-finite value")
    return a


def _int(x: np.ndarray, name: str, dtype: str) -> np.ndarray:
    info = np.iinfo(np.dtype(dtype))
    r = np.rint(x)
    bad = (r < info.min) | (r > info.max)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise HilnavError(f"NAV-PVT {name}[{i}]: {x[i]} outside the field range [{info.min}, {info.max}]")
    return r.astype(np.int64)


def ubx_nav_pvt(
    t_gps_ns: np.ndarray,
    lat_rad: np.ndarray,
    lon_rad: np.ndarray,
    h_ell_m: np.ndarray,
    vel_enu_mps: np.ndarray,
    *,
    h_msl_m: np.ndarray | None = None,
    leap_s: int = DEFAULT_LEAP_S,
    fix_type: int = 3,
    num_sv: np.ndarray | int = 10,
    h_acc_m: np.ndarray | float = 1.5,
    v_acc_m: np.ndarray | float = 3.0,
    s_acc_mps: np.ndarray | float = 0.1,
    head_acc_rad: np.ndarray | float = 0.01,
    pdop: np.ndarray | float = 1.5,
    t_acc_ns: np.ndarray | int = 20,
) -> tuple[bytes, np.ndarray]:
    """NAV-PVT frames for N epochs → (bytes, int64 frame offsets); each frame is 100 bytes.

    ``t_gps_ns`` GPS-epoch ns; ``lat_rad``/``lon_rad`` rad; ``h_ell_m`` m above the
    ellipsoid, ``h_msl_m`` above MSL (default = h_ell_m); ``vel_enu_mps`` (N, 3) m/s.
    Accuracy arguments are 1-σ in SI; scalars or (N,).
    """
    args = (t_gps_ns, lat_rad, lon_rad, h_ell_m, vel_enu_mps, h_msl_m, leap_s, fix_type, num_sv, h_acc_m,
            v_acc_m, s_acc_mps, head_acc_rad, pdop, t_acc_ns)  # fmt: skip
    try:
        fast = _nav_pvt_compiled(*args)
    except HilnavError:
        fast = None  # the numpy steps below name the first bad value, in their order
    if fast is not None:
        return fast
    return _nav_pvt_steps(*args)


def _nav_pvt_compiled(
    t_gps_ns: Any, lat_rad: Any, lon_rad: Any, h_ell_m: Any, vel_enu_mps: Any, h_msl_m: Any, leap_s: int,
    fix_type: int, num_sv: Any, h_acc_m: Any, v_acc_m: Any, s_acc_mps: Any, head_acc_rad: Any, pdop: Any,
    t_acc_ns: Any,
) -> tuple[bytes, np.ndarray] | None:
    """`ubx_nav_pvt` with the rounding, range checks, packing and checksums in one compiled pass
    (the numpy steps, `_nav_pvt_steps`, are its oracle: the same bytes); None (or HilnavError)
    when any value is out of range, for the steps to report."""
    t = np.asarray(t_gps_ns, np.int64)
    n = len(t)
    v = np.asarray(vel_enu_mps, np.float64)
    if n == 0 or v.shape != (n, 3) or not np.all(np.isfinite(v)) or fix_type not in range(6):
        return None
    lat = np.degrees(_col(lat_rad, n, "lat_rad"))
    lon = np.degrees(_col(lon_rad, n, "lon_rad"))
    if np.any(np.abs(lat) > 90) or np.any(np.abs(lon) > 180):
        return None
    h = _col(h_ell_m, n, "h_ell_m")
    hm = h if h_msl_m is None else _col(h_msl_m, n, "h_msl_m")
    _, tow = gps_week_tow(t)
    u = utc_fields(gps_to_utc_ns(t, leap_s))
    ints = np.stack([tow // 1_000_000, u["year"], u["month"], u["day"], u["hour"], u["minute"], u["second"],
                     u["nanosecond"]])  # fmt: skip
    head = np.rint(np.degrees(np.arctan2(v[:, 0], v[:, 1])) % 360.0 * 1e5).astype(np.int64) % 36_000_000
    vals = np.stack([
        _col(t_acc_ns, n, "t_acc_ns"), _col(num_sv, n, "num_sv"), lon * 1e7, lat * 1e7, h * 1e3, hm * 1e3,
        _col(h_acc_m, n, "h_acc_m") * 1e3, _col(v_acc_m, n, "v_acc_m") * 1e3, v[:, 1] * 1e3, v[:, 0] * 1e3,
        -v[:, 2] * 1e3, np.hypot(v[:, 0], v[:, 1]) * 1e3, _col(s_acc_mps, n, "s_acc_mps") * 1e3,
        np.degrees(_col(head_acc_rad, n, "head_acc_rad")) * 1e5, _col(pdop, n, "pdop") * 100,
    ])  # fmt: skip
    out = np.empty((n, 8 + NAV_PVT_LEN), np.uint8)
    if not _pack_nav_pvt(ints, vals, head, fix_type, 0x01 if fix_type >= 2 else 0x00, out):
        return None
    return out.tobytes(), np.arange(n, dtype=np.int64) * out.shape[1]


#: (payload offset, bytes, lowest, highest) of the rounded fields, in `_nav_pvt_compiled`'s vals order
_PVT_ROUNDED = np.array([
    (12, 4, 0, 2**32 - 1), (23, 1, 0, 255), (24, 4, -(2**31), 2**31 - 1), (28, 4, -(2**31), 2**31 - 1),
    (32, 4, -(2**31), 2**31 - 1), (36, 4, -(2**31), 2**31 - 1), (40, 4, 0, 2**32 - 1), (44, 4, 0, 2**32 - 1),
    (48, 4, -(2**31), 2**31 - 1), (52, 4, -(2**31), 2**31 - 1), (56, 4, -(2**31), 2**31 - 1),
    (60, 4, -(2**31), 2**31 - 1), (68, 4, 0, 2**32 - 1), (72, 4, 0, 2**32 - 1), (76, 2, 0, 2**16 - 1),
], dtype=np.int64)  # fmt: skip
#: (payload offset, bytes) of iTOW, year, month, day, hour, min, sec, nano (the ints rows)
_PVT_INTS = np.array([(0, 4), (4, 2), (6, 1), (7, 1), (8, 1), (9, 1), (10, 1), (16, 4)], dtype=np.int64)


@njit(cache=True)
def _put_le(out, i, p, x, nb):  # pragma: no cover - compiled
    for b in range(nb):
        out[i, p + b] = (x >> (8 * b)) & 0xFF


@njit(cache=True)
def _pack_nav_pvt(ints, vals, head, fix_type, flags, out):  # pragma: no cover - compiled
    """Frames (n, 100): sync, class/id/length, the payload (ints as they are, vals rounded to the
    nearest integer and range-checked as `_int`), Fletcher checksum; False if a value is out of range."""
    n = out.shape[0]
    rounded = _PVT_ROUNDED
    fixed = _PVT_INTS
    for i in range(n):
        for b in range(8 + NAV_PVT_LEN):
            out[i, b] = 0
        out[i, 0], out[i, 1], out[i, 2], out[i, 3], out[i, 4], out[i, 5] = 0xB5, 0x62, 0x01, 0x07, 92, 0
        for j in range(fixed.shape[0]):
            _put_le(out, i, 6 + fixed[j, 0], ints[j, i], fixed[j, 1])
        out[i, 6 + 11] = 0x07  # valid
        out[i, 6 + 20] = fix_type
        out[i, 6 + 21] = flags
        out[i, 6 + 22] = 0xE0  # flags2
        for j in range(rounded.shape[0]):
            r = np.rint(vals[j, i])
            if not (r >= rounded[j, 2] and r <= rounded[j, 3]):
                return False
            _put_le(out, i, 6 + rounded[j, 0], int(r), rounded[j, 1])
        _put_le(out, i, 6 + 64, head[i], 4)  # headMot
        _put_le(out, i, 6 + 84, head[i], 4)  # headVeh
        a = 0
        c = 0
        for b in range(2, 6 + NAV_PVT_LEN):
            a = (a + out[i, b]) & 0xFF
            c = (c + a) & 0xFF
        out[i, 6 + NAV_PVT_LEN] = a
        out[i, 7 + NAV_PVT_LEN] = c
    return True


def _nav_pvt_steps(
    t_gps_ns: Any, lat_rad: Any, lon_rad: Any, h_ell_m: Any, vel_enu_mps: Any, h_msl_m: Any, leap_s: int,
    fix_type: int, num_sv: Any, h_acc_m: Any, v_acc_m: Any, s_acc_mps: Any, head_acc_rad: Any, pdop: Any,
    t_acc_ns: Any,
) -> tuple[bytes, np.ndarray]:
    """`ubx_nav_pvt` in numpy steps (a structured array per field): the compiled pass's oracle."""
    t = np.asarray(t_gps_ns, np.int64)
    n = len(t)
    v = np.asarray(vel_enu_mps, np.float64)
    if v.shape != (n, 3) or not np.all(np.isfinite(v)):
        raise HilnavError(f"vel_enu_mps: expected finite values of shape ({n}, 3), got {v.shape}")
    if fix_type not in range(6):
        raise HilnavError(f"fix_type: {fix_type!r}; allowed 0 none, 1 DR, 2 2D, 3 3D, 4 GNSS+DR, 5 time only")
    lat = np.degrees(_col(lat_rad, n, "lat_rad"))
    lon = np.degrees(_col(lon_rad, n, "lon_rad"))
    if np.any(np.abs(lat) > 90) or np.any(np.abs(lon) > 180):
        raise HilnavError("lat_rad/lon_rad: outside [-π/2, π/2] / [-π, π]")
    h = _col(h_ell_m, n, "h_ell_m")
    hm = h if h_msl_m is None else _col(h_msl_m, n, "h_msl_m")
    p = np.zeros(n, NAV_PVT_DTYPE)
    _, tow = gps_week_tow(t)
    p["iTOW"] = tow // 1_000_000
    u = utc_fields(gps_to_utc_ns(t, leap_s))
    for k, f in (
        ("year", "year"),
        ("month", "month"),
        ("day", "day"),
        ("hour", "hour"),
        ("min", "minute"),
        ("sec", "second"),
        ("nano", "nanosecond"),
    ):
        p[k] = u[f]
    p["valid"] = 0x07
    p["tAcc"] = _int(_col(t_acc_ns, n, "t_acc_ns"), "tAcc", "<u4")
    p["fixType"] = fix_type
    p["flags"] = 0x01 if fix_type >= 2 else 0x00
    p["flags2"] = 0xE0
    p["numSV"] = _int(_col(num_sv, n, "num_sv"), "numSV", "u1")
    p["lon"] = _int(lon * 1e7, "lon", "<i4")
    p["lat"] = _int(lat * 1e7, "lat", "<i4")
    p["height"] = _int(h * 1e3, "height", "<i4")
    p["hMSL"] = _int(hm * 1e3, "hMSL", "<i4")
    p["hAcc"] = _int(_col(h_acc_m, n, "h_acc_m") * 1e3, "hAcc", "<u4")
    p["vAcc"] = _int(_col(v_acc_m, n, "v_acc_m") * 1e3, "vAcc", "<u4")
    p["velN"] = _int(v[:, 1] * 1e3, "velN", "<i4")
    p["velE"] = _int(v[:, 0] * 1e3, "velE", "<i4")
    p["velD"] = _int(-v[:, 2] * 1e3, "velD", "<i4")
    p["gSpeed"] = _int(np.hypot(v[:, 0], v[:, 1]) * 1e3, "gSpeed", "<i4")
    head = np.rint(np.degrees(np.arctan2(v[:, 0], v[:, 1])) % 360.0 * 1e5).astype(np.int64) % 36_000_000
    p["headMot"] = head
    p["headVeh"] = head
    p["sAcc"] = _int(_col(s_acc_mps, n, "s_acc_mps") * 1e3, "sAcc", "<u4")
    p["headAcc"] = _int(np.degrees(_col(head_acc_rad, n, "head_acc_rad")) * 1e5, "headAcc", "<u4")
    p["pDOP"] = _int(_col(pdop, n, "pdop") * 100, "pDOP", "<u2")
    return _frames(NAV_PVT_CLASS, NAV_PVT_ID, p.view(np.uint8).reshape(n, NAV_PVT_LEN))


def decode_nav_pvt(payloads: np.ndarray | bytes, leap_s: int = DEFAULT_LEAP_S) -> dict[str, np.ndarray]:
    """NAV-PVT payloads ((N, 92) uint8 or N·92 bytes) → SI arrays.

    Keys: ``t_gps_ns`` (from the UTC date/time + nano and ``leap_s``), ``itow_ms``,
    ``lat_rad``, ``lon_rad``, ``h_ell_m``, ``h_msl_m``, ``vel_enu_mps`` (N, 3), ``fix_type``,
    ``num_sv``, ``h_acc_m``, ``v_acc_m``, ``s_acc_mps``, ``pdop``, and ``raw`` (the structured array).
    """
    a = np.frombuffer(bytes(payloads), np.uint8) if isinstance(payloads, bytes | bytearray) else payloads
    a = np.ascontiguousarray(np.asarray(a, np.uint8))
    if a.size % NAV_PVT_LEN:
        raise HilnavError(f"NAV-PVT payloads: {a.size} bytes is not a multiple of {NAV_PVT_LEN}")
    p = a.reshape(-1).view(NAV_PVT_DTYPE)
    y, m, d = p["year"].astype(np.int64), p["month"].astype(np.int64), p["day"].astype(np.int64)
    # days from civil (inverse of gps_time.utc_fields)
    y2 = y - (m <= 2)
    era = y2 // 400
    yoe = y2 - era * 400
    doy = (153 * (m + np.where(m > 2, -3, 9)) + 2) // 5 + d - 1
    doe = yoe * 365 + yoe // 4 - yoe // 100 + doy
    days = era * 146_097 + doe - 719_468
    secs = days * 86_400 + p["hour"].astype(np.int64) * 3600 + p["min"].astype(np.int64) * 60 + p["sec"]
    unix_ns = secs * 1_000_000_000 + p["nano"].astype(np.int64)
    deg = np.pi / 180.0
    return {
        "t_gps_ns": utc_to_gps_ns(unix_ns, leap_s),
        "itow_ms": p["iTOW"].astype(np.int64),
        "lat_rad": p["lat"] * 1e-7 * deg,
        "lon_rad": p["lon"] * 1e-7 * deg,
        "h_ell_m": p["height"] * 1e-3,
        "h_msl_m": p["hMSL"] * 1e-3,
        "vel_enu_mps": np.stack([p["velE"], p["velN"], -p["velD"].astype(np.int64)], axis=1) * 1e-3,
        "fix_type": p["fixType"].astype(np.int64),
        "num_sv": p["numSV"].astype(np.int64),
        "h_acc_m": p["hAcc"] * 1e-3,
        "v_acc_m": p["vAcc"] * 1e-3,
        "s_acc_mps": p["sAcc"] * 1e-3,
        "pdop": p["pDOP"] * 0.01,
        "raw": p,
    }


def parse_ubx(frame: bytes) -> Any:
    """One UBX frame → ``pyubx2.UBXMessage`` (checksum verified); HilnavError if malformed."""
    import struct

    from pyubx2 import UBXReader
    from pyubx2.exceptions import UBXMessageError, UBXParseError, UBXStreamError, UBXTypeError

    if not isinstance(frame, bytes | bytearray | memoryview):
        raise HilnavError(f"UBX frame: expected bytes, got {type(frame).__name__}")
    frame = bytes(frame)
    try:
        m = UBXReader.parse(frame, validate=1)
    except (UBXParseError, UBXMessageError, UBXTypeError, UBXStreamError, ValueError, TypeError, IndexError,
            KeyError, OverflowError, AttributeError, struct.error) as e:
        raise HilnavError(f"UBX frame {frame[:8].hex()}…: {' '.join(str(e).split())}") from None
    if m is None:
        raise HilnavError(f"UBX frame {frame[:8].hex()}…: not a frame pyubx2 can parse")
    return m
