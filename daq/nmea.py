"""NMEA 0183 sentences: byte-exact batch generation (GGA, RMC, VTG, GST, ZDA) and parsing via pynmeagps.

Generation rounds every quantity once in numpy to an integer count of its last printed
digit and a numba kernel (:mod:`daq.nmea_format`) writes the ASCII, byte-identical to the
per-sentence string formatter kept as ``_nmea_sentences_reference`` (pynmeagps' builder
truncates time, can print 60.00000 minutes and leaks float reprs; protocols.md §2.1).
Formatting, identical for every sentence of a batch:

- ``$`` + talker (default ``GP``) + ID + ``,``-separated fields + ``*`` + checksum + CRLF; the
  checksum is the XOR of every byte between ``$`` and ``*``, two upper-case hex digits.
- time ``hhmmss.ss``: UTC, rounded to the nearest 10 ms (ties up), from integer ns; a
  rounding into the next day also moves the date.
- latitude ``ddmm.mmmmm``, longitude ``dddmm.mmmmm`` (5 decimals of minutes ≈ 1.9 cm),
  rounded on the integer count of 1e-5 minutes, so minutes never read 60; hemisphere N/S, E/W.
- GGA: quality, numSV two digits, HDOP one decimal, altitude MSL and geoid separation in
  m with two decimals, differential age and station empty.
- RMC: status A (V when quality is 0), speed over ground in knots with 3 decimals, course
  over ground (deg true, [0, 360)) as ddd.dd, date ``ddmmyy``, magnetic variation
  empty, posMode (NMEA 2.3: N/A/D/R/F/E from the quality); no navStatus field.
- VTG: course true 2 decimals, magnetic empty, speed in knots and km/h with 3 decimals, posMode.
- GST: RMS, σ semi-major, σ semi-minor (m, 2 decimals), orientation (deg, 1 decimal),
  σlat, σlon, σalt (m, 2 decimals).
- ZDA: time, day and month two digits, year four digits, local zone ``00,00``.

Speeds and course come from the ENU velocity: SOG = |v_EN|, COG = atan2(v_E, v_N).
"""

from __future__ import annotations

import datetime as _dt
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from daq.gps_time import DEFAULT_LEAP_S, gps_to_utc_ns, utc_fields
from nav.constants import KNOT, NS_PER_S
from nav.exceptions import HilnavError

__all__ = [
    "SENTENCES",
    "decode_nmea",
    "nmea_checksum",
    "nmea_problem",
    "nmea_sentences",
    "parse_nmea",
    "split_offsets",
]

SENTENCES = ("GGA", "RMC", "VTG", "GST", "ZDA")
_EPOCH_DATE = _dt.date(1970, 1, 1)
_POS_MODE = {0: "N", 1: "A", 2: "D", 4: "R", 5: "F", 6: "E"}
_MODE_ASCII = np.zeros(max(_POS_MODE) + 1, np.int64)  # quality → ASCII posMode, 0 where invalid
_MODE_ASCII[list(_POS_MODE)] = [ord(c) for c in _POS_MODE.values()]
#: argument and meaning of each fixed-point field, in daq.nmea_format's F_* order (for error messages)
_FIXED_SOURCE = (
    ("hdop", "HDOP"), ("h_msl_m", "altitude"), ("geoid_sep_m", "geoid separation"),
    ("vel_enu_mps", "ground speed in kn"), ("vel_enu_mps", "ground speed in km/h"), ("rms_m", "range RMS"),
    ("sigma_enu_m", "σ semi-major"), ("sigma_enu_m", "σ semi-minor"), ("sigma_enu_m", "orientation"),
    ("sigma_enu_m", "σ north"), ("sigma_enu_m", "σ east"), ("sigma_enu_m", "σ up"),
)  # fmt: skip
_T_LIMIT_NS = 2**62  # |t_gps_ns| bound (±146 years): every int64 step of the time arithmetic stays exact


def nmea_checksum(body: bytes) -> int:
    """XOR of the bytes between ``$`` and ``*`` (pass just those)."""
    x = int.from_bytes(body, "little")
    w = 8 * len(body)
    while w > 8:  # fold the byte lanes onto each other: XOR of every byte, ~log2(len) big-int steps
        h = (w + 8) // 16 * 8
        x = (x & ((1 << h) - 1)) ^ (x >> h)
        w = h
    return x


def split_offsets(buf: bytes, offsets: np.ndarray) -> list[bytes]:
    """Cut a concatenated batch into its pieces."""
    ends = [*offsets[1:].tolist(), len(buf)]
    return [buf[a:b] for a, b in zip(offsets.tolist(), ends, strict=True)]


def _per_epoch(x: Any, n: int, name: str, dtype: Any = np.float64) -> np.ndarray:
    a = np.asarray(x, dtype=dtype)
    if a.ndim == 0:
        a = np.full(n, a, dtype=dtype)
    if a.shape != (n,):
        raise HilnavError(f"{name}: expected a scalar or shape ({n},), got {a.shape}")
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        raise HilnavError(f"{name}[{int(np.flatnonzero(~np.isfinite(a))[0])}]: non-finite value")
    return a


@dataclass(frozen=True)
class _Epochs:
    """Validated inputs of one batch; lat/lon in degrees, fields no requested sentence uses are None."""

    which: tuple[str, ...]
    talker: str
    leap_s: int
    t: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    v: np.ndarray
    q: np.ndarray
    nsv: np.ndarray
    sog: np.ndarray | None  # m/s, when RMC or VTG is requested
    sep: np.ndarray | None
    hdop: np.ndarray | None
    sig: np.ndarray | None
    rms: np.ndarray | None


def _epochs(
    t_gps_ns: np.ndarray,
    lat_rad: np.ndarray,
    lon_rad: np.ndarray,
    h_msl_m: np.ndarray,
    vel_enu_mps: np.ndarray,
    *,
    which: Sequence[str] = ("GGA", "RMC"),
    talker: str = "GP",
    leap_s: int = DEFAULT_LEAP_S,
    quality: np.ndarray | int = 1,
    num_sv: np.ndarray | int = 10,
    hdop: np.ndarray | float = 0.9,
    geoid_sep_m: np.ndarray | float = 0.0,
    sigma_enu_m: Sequence[float] | np.ndarray = (1.5, 1.5, 3.0),
    rms_m: np.ndarray | float = 1.0,
) -> _Epochs | None:
    """Check the arguments of :func:`nmea_sentences` → validated arrays, or None for no epochs."""
    t = np.asarray(t_gps_ns, np.int64)
    n = len(t)
    which = tuple(which)
    bad = [w for w in which if w not in SENTENCES]
    if not which:
        raise HilnavError(f"which: name at least one sentence of {', '.join(SENTENCES)}")
    if bad:
        raise HilnavError(f"which: unknown sentence(s) {bad}; allowed: {', '.join(SENTENCES)}")
    if len(talker) != 2 or not talker.isalpha() or not talker.isupper() or not talker.isascii():
        raise HilnavError(f"talker: {talker!r} must be two upper-case letters (GP, GN, GL, GA, BD …)")
    lat = np.degrees(_per_epoch(lat_rad, n, "lat_rad"))
    lon = np.degrees(_per_epoch(lon_rad, n, "lon_rad"))
    if np.any(np.abs(lat) > 90) or np.any(np.abs(lon) > 180):
        raise HilnavError("lat_rad/lon_rad: outside [-π/2, π/2] / [-π, π]")
    h = _per_epoch(h_msl_m, n, "h_msl_m")
    v = np.asarray(vel_enu_mps, np.float64)
    if v.shape != (n, 3):
        raise HilnavError(f"vel_enu_mps: expected shape ({n}, 3), got {v.shape}")
    if n == 0:
        return None
    q = _per_epoch(quality, n, "quality", np.int64)
    if not np.all((q >= 0) & (q < len(_MODE_ASCII))) or not np.all(_MODE_ASCII[q]):
        raise HilnavError(f"quality: allowed values {sorted(_POS_MODE)}")
    nsv = _per_epoch(num_sv, n, "num_sv", np.int64)
    if np.any((nsv < 0) | (nsv > 99)):
        raise HilnavError("num_sv: must be in [0, 99]")
    gps_to_utc_ns(t[:1], leap_s)  # checks leap_s
    t_bad = (t > _T_LIMIT_NS) | (t < -_T_LIMIT_NS)
    if np.any(t_bad):
        i = int(np.flatnonzero(t_bad)[0])
        raise HilnavError(f"t_gps_ns[{i}]: {int(t[i])} outside ±2**62 ns (UTC 1833-11-16 to 2126-02-24)")
    need = set(which)
    sog = None
    if need & {"RMC", "VTG"}:
        fin = np.isfinite(v[:, 0]) & np.isfinite(v[:, 1])
        if not fin.all():
            raise HilnavError(f"vel_enu_mps[{int(np.flatnonzero(~fin)[0])}]: non-finite east/north velocity")
        sog = np.hypot(v[:, 0], v[:, 1])
    sep = hdp = sig = rms = None
    if "GGA" in need:
        sep = _per_epoch(geoid_sep_m, n, "geoid_sep_m")
        hdp = _per_epoch(hdop, n, "hdop")
    if "GST" in need:
        sig = np.broadcast_to(np.asarray(sigma_enu_m, np.float64), (n, 3))
        if not np.all(np.isfinite(sig)) or np.any(sig < 0):
            raise HilnavError("sigma_enu_m: must be finite and >= 0")
        rms = _per_epoch(rms_m, n, "rms_m")
    return _Epochs(which, talker, int(leap_s), t, lat, lon, h, v, q, nsv, sog, sep, hdp, sig, rms)


def _utc_centiseconds(e: _Epochs) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """UTC rounded to centiseconds on integers (ties up) → (cs since 1970, civil fields of it)."""
    cs = (gps_to_utc_ns(e.t, e.leap_s) + 5_000_000) // 10_000_000
    return cs, utc_fields(cs * 10_000_000)


def nmea_sentences(
    t_gps_ns: np.ndarray,
    lat_rad: np.ndarray,
    lon_rad: np.ndarray,
    h_msl_m: np.ndarray,
    vel_enu_mps: np.ndarray,
    *,
    which: Sequence[str] = ("GGA", "RMC"),
    talker: str = "GP",
    leap_s: int = DEFAULT_LEAP_S,
    quality: np.ndarray | int = 1,
    num_sv: np.ndarray | int = 10,
    hdop: np.ndarray | float = 0.9,
    geoid_sep_m: np.ndarray | float = 0.0,
    sigma_enu_m: Sequence[float] | np.ndarray = (1.5, 1.5, 3.0),
    rms_m: np.ndarray | float = 1.0,
) -> tuple[bytes, np.ndarray]:
    """One batch of sentences, epoch by epoch in ``which`` order → (bytes, int64 sentence offsets).

    ``t_gps_ns`` (N,) GPS-epoch ns; ``lat_rad``, ``lon_rad`` (N,) rad; ``h_msl_m`` (N,) m
    above MSL; ``vel_enu_mps`` (N, 3). ``quality``, ``num_sv``, ``hdop``, ``geoid_sep_m``,
    ``rms_m`` scalar or (N,); ``sigma_enu_m`` (3,) or (N, 3) 1-σ position errors for GST.
    Values whose fixed-point count would not fit an int64 (e.g. |h| ≥ 9.2e16 m) and
    non-finite east/north velocity (when RMC/VTG are asked for) raise HilnavError.
    """
    e = _epochs(
        t_gps_ns, lat_rad, lon_rad, h_msl_m, vel_enu_mps, which=which, talker=talker, leap_s=leap_s,
        quality=quality, num_sv=num_sv, hdop=hdop, geoid_sep_m=geoid_sep_m, sigma_enu_m=sigma_enu_m,
        rms_m=rms_m,
    )  # fmt: skip
    if e is None:
        return b"", np.zeros(0, np.int64)
    from daq import nmea_format as nf  # numba: only generators pay its import, not parsers

    n = len(e.t)
    need = set(e.which)
    iv = np.zeros((nf.NI, n), np.int64)  # one row per field: contiguous numpy writes
    fx = np.zeros((nf.NF, n))  # fixed-point values, rounded together below

    cs = (gps_to_utc_ns(e.t, e.leap_s) + 5_000_000) // 10_000_000  # UTC, 10 ms, ties up
    days = cs // 8_640_000
    iv[nf.I_TOD] = cs - days * 8_640_000
    if need & {"RMC", "ZDA"}:  # civil date once per run of equal days
        first = np.flatnonzero(np.concatenate([[True], days[1:] != days[:-1]]))
        f = utc_fields(days[first] * (86_400 * NS_PER_S))
        run = np.diff(np.append(first, n))
        iv[nf.I_DAY], iv[nf.I_MON] = np.repeat(f["day"], run), np.repeat(f["month"], run)
        iv[nf.I_YEAR] = np.repeat(f["year"], run)
        iv[nf.I_YY] = np.repeat(f["year"] % 100, run)
    if need & {"GGA", "RMC"}:
        iv[nf.I_LAT] = np.round(np.abs(e.lat) * 6_000_000.0).astype(np.int64)  # 1e-5 arc-minutes
        iv[nf.I_LON] = np.round(np.abs(e.lon) * 6_000_000.0).astype(np.int64)
        iv[nf.I_NS] = np.where(e.lat < 0, ord("S"), ord("N"))
        iv[nf.I_EW] = np.where(e.lon < 0, ord("W"), ord("E"))
    if e.sog is not None:
        cog = np.degrees(np.arctan2(e.v[:, 0], e.v[:, 1])) % 360.0
        iv[nf.I_COG] = np.round(cog * 100).astype(np.int64) % 36000
        fx[nf.F_KN], fx[nf.F_KMH] = e.sog / KNOT, e.sog * 3.6
        iv[nf.I_MODE] = _MODE_ASCII[e.q]
        iv[nf.I_STATUS] = np.where(e.q != 0, ord("A"), ord("V"))
    if "GGA" in need:
        assert e.hdop is not None and e.sep is not None
        iv[nf.I_Q], iv[nf.I_NSV] = e.q, e.nsv
        fx[nf.F_HDOP], fx[nf.F_ALT], fx[nf.F_SEP] = e.hdop, e.h, e.sep
    if "GST" in need:
        assert e.sig is not None and e.rms is not None
        se, sn, su = e.sig[:, 0], e.sig[:, 1], e.sig[:, 2]
        fx[nf.F_RMS], fx[nf.F_MAJ], fx[nf.F_MIN] = e.rms, np.maximum(se, sn), np.minimum(se, sn)
        fx[nf.F_ORI], fx[nf.F_SLAT], fx[nf.F_SLON], fx[nf.F_SALT] = np.where(sn >= se, 0.0, 90.0), sn, se, su
    scale = np.array([10**d for d in nf.DECIMALS], np.float64)
    scaled = np.abs(fx)
    scaled *= scale[:, None]
    if not np.all(scaled < 2.0**63):  # no int64 count of the last digit: no exact digits exist
        j, i = (int(x[0]) for x in np.nonzero(~(scaled < 2.0**63)))
        name, what = _FIXED_SOURCE[j]
        lim = 2.0**63 / scale[j]
        val = float(fx[j, i])
        raise HilnavError(f"{name}[{i}]: {what} {val!r} outside the NMEA field range |x| < {lim:.3g}")
    fq = np.round(scaled, out=scaled).astype(np.int64)
    np.negative(fq, out=fq, where=fx < 0)  # -0 stays 0: a minus only when a digit is non-zero
    codes = np.array([nf.CODES[w] for w in e.which], np.int64)
    out = np.empty(n * sum(nf.max_sentence_len(c) for c in codes.tolist()), np.uint8)
    offsets = np.empty(n * len(codes), np.int64)
    talker = np.frombuffer(e.talker.encode("ascii"), np.uint8)
    end = nf.write_sentences(codes, talker, iv, fq, out, offsets)
    return out[:end].tobytes(), offsets


# ------------------------------------------------------------------ reference formatter (test oracle)


def _fixed(x: np.ndarray, decimals: int) -> list[str]:
    """Fixed-point strings of x with ``decimals`` decimals (nearest; exact ties to even)."""
    s = 10**decimals
    q = np.round(np.abs(x) * s).astype(np.int64)
    neg = (x < 0) & (q > 0)
    ip, fp = np.divmod(q, s)
    if decimals == 0:
        return [("-" if g else "") + str(i) for g, i in zip(neg.tolist(), ip.tolist(), strict=True)]
    return [
        f"{'-' if g else ''}{i}.{f:0{decimals}d}"
        for g, i, f in zip(neg.tolist(), ip.tolist(), fp.tolist(), strict=True)
    ]


def _latlon(deg: np.ndarray, width: int, hemis: str) -> tuple[list[str], list[str]]:
    q = np.round(np.abs(deg) * 6_000_000.0).astype(np.int64)  # 1e-5 arc-minutes
    d, rem = np.divmod(q, 6_000_000)
    mi, mf = np.divmod(rem, 100_000)
    txt = [
        f"{a:0{width}d}{b:02d}.{c:05d}" for a, b, c in zip(d.tolist(), mi.tolist(), mf.tolist(), strict=True)
    ]
    h = [hemis[1] if neg else hemis[0] for neg in (deg < 0).tolist()]
    return txt, h


def _nmea_sentences_reference(*args: Any, **kwargs: Any) -> tuple[bytes, np.ndarray]:
    """:func:`nmea_sentences` by per-sentence Python string formatting (6–19 µs a sentence).

    The original implementation, kept as the byte-exact test oracle of the numba kernel;
    same arguments and validation except the int64 range check of fixed-point values (here
    such values print wrapped digits, as they always did).
    """
    e = _epochs(*args, **kwargs)
    if e is None:
        return b"", np.zeros(0, np.int64)
    n, which, talker, q, nsv, v = len(e.t), e.which, e.talker, e.q, e.nsv, e.v
    cs, f = _utc_centiseconds(e)
    hh, mm, ss, cc = f["hour"].tolist(), f["minute"].tolist(), f["second"].tolist(), (cs % 100).tolist()
    times = [f"{a:02d}{b:02d}{c:02d}.{d:02d}" for a, b, c, d in zip(hh, mm, ss, cc, strict=True)]
    need = set(which)
    cols: dict[str, list[str]] = {}
    if need & {"GGA", "RMC"}:
        cols["lat"], cols["ns"] = _latlon(e.lat, 2, "NS")
        cols["lon"], cols["ew"] = _latlon(e.lon, 3, "EW")
    if need & {"RMC", "VTG"}:
        sog = np.hypot(v[:, 0], v[:, 1])
        cog = np.degrees(np.arctan2(v[:, 0], v[:, 1])) % 360.0
        cog_q = np.round(cog * 100).astype(np.int64) % 36000
        cols["cog"] = [f"{c // 100:03d}.{c % 100:02d}" for c in cog_q.tolist()]
        cols["kn"] = _fixed(sog / KNOT, 3)
        cols["kmh"] = _fixed(sog * 3.6, 3)
        cols["mode"] = [_POS_MODE[x] for x in q.tolist()]
    if "GGA" in need:
        assert e.sep is not None and e.hdop is not None
        cols["alt"] = _fixed(e.h, 2)
        cols["sep"] = _fixed(e.sep, 2)
        cols["hdop"] = _fixed(e.hdop, 1)
    if need & {"RMC", "ZDA"}:
        yy, mo, dd = f["year"].tolist(), f["month"].tolist(), f["day"].tolist()
        cols["ddmmyy"] = [f"{d:02d}{m:02d}{y % 100:02d}" for y, m, d in zip(yy, mo, dd, strict=True)]
        cols["zda"] = [f"{d:02d},{m:02d},{y:04d}" for y, m, d in zip(yy, mo, dd, strict=True)]
    if "GST" in need:
        assert e.sig is not None and e.rms is not None
        se, sn, su = e.sig[:, 0], e.sig[:, 1], e.sig[:, 2]
        cols["gst"] = [
            f"{a},{b},{c},{o},{la},{lo},{al}"
            for a, b, c, o, la, lo, al in zip(
                _fixed(e.rms, 2),
                _fixed(np.maximum(se, sn), 2),
                _fixed(np.minimum(se, sn), 2),
                _fixed(np.where(sn >= se, 0.0, 90.0), 1),
                _fixed(sn, 2),
                _fixed(se, 2),
                _fixed(su, 2),
                strict=True,
            )
        ]
    bodies: list[str] = []
    for i in range(n):
        for w in which:
            if w == "GGA":
                b = (
                    f"{talker}GGA,{times[i]},{cols['lat'][i]},{cols['ns'][i]},{cols['lon'][i]},{cols['ew'][i]},"
                    f"{q[i]},{nsv[i]:02d},{cols['hdop'][i]},{cols['alt'][i]},M,{cols['sep'][i]},M,,"
                )
            elif w == "RMC":
                b = (
                    f"{talker}RMC,{times[i]},{'A' if q[i] else 'V'},{cols['lat'][i]},{cols['ns'][i]},"
                    f"{cols['lon'][i]},{cols['ew'][i]},{cols['kn'][i]},{cols['cog'][i]},{cols['ddmmyy'][i]},"
                    f",,{cols['mode'][i]}"
                )
            elif w == "VTG":
                b = (
                    f"{talker}VTG,{cols['cog'][i]},T,,M,{cols['kn'][i]},N,"
                    f"{cols['kmh'][i]},K,{cols['mode'][i]}"
                )
            elif w == "GST":
                b = f"{talker}GST,{times[i]},{cols['gst'][i]}"
            else:
                b = f"{talker}ZDA,{times[i]},{cols['zda'][i]},00,00"
            bodies.append(b)
    return _frame(bodies)


def _frame(bodies: list[str]) -> tuple[bytes, np.ndarray]:
    """``$`` + body + ``*XX\\r\\n`` for each body, checksums computed with one numpy reduceat."""
    lens = np.fromiter((len(b) for b in bodies), np.int64, len(bodies))
    raw = np.frombuffer("".join(bodies).encode("ascii"), np.uint8)
    starts = np.concatenate([[0], np.cumsum(lens)[:-1]])
    ck = np.bitwise_xor.reduceat(raw, starts) if len(raw) else np.zeros(0, np.uint8)
    ck = np.where(lens > 0, ck, 0)
    hexd = np.frombuffer(b"0123456789ABCDEF", np.uint8)
    out_len = lens + 6
    offsets = np.concatenate([[0], np.cumsum(out_len)[:-1]]).astype(np.int64)
    out = np.empty(int(out_len.sum()), np.uint8)
    pos_body = np.repeat(offsets + 1 - starts, lens) + np.arange(len(raw))
    out[pos_body] = raw
    end = offsets + out_len
    out[offsets] = ord("$")
    out[end - 5] = ord("*")
    out[end - 4] = hexd[ck >> 4]
    out[end - 3] = hexd[ck & 15]
    out[end - 2] = 13
    out[end - 1] = 10
    return out.tobytes(), offsets


_HEXDIGITS = frozenset(b"0123456789ABCDEFabcdef")
_BAD_BODY = re.compile(rb"[^\x20-\x23\x25-\x29\x2b-\x7e]")  #: control, non-ASCII, '$' or '*'


def nmea_problem(sentence: bytes) -> str | None:
    """Why ``sentence`` is no well-formed NMEA 0183 sentence (None when it is one).

    Checked over the sentence's actual bytes: ``$`` first, then printable ASCII with no further
    ``$`` or ``*`` up to the one ``*``, two hex digits, then nothing or CR LF / LF; the checksum
    (XOR of the bytes between ``$`` and ``*``) must match.
    """
    s = bytes(sentence)
    if s.endswith(b"\r\n"):
        s = s[:-2]
    elif s.endswith(b"\n"):
        s = s[:-1]
    if not s.startswith(b"$"):
        return "does not start with '$'"
    star = len(s) - 3
    if star < 1 or s[star] != 0x2A or s[star + 1] not in _HEXDIGITS or s[star + 2] not in _HEXDIGITS:
        return "does not end in '*' and two hex digits of checksum"
    body = s[1:star]
    bad = _BAD_BODY.search(body)
    if bad is not None:
        j, x = bad.start(), body[bad.start()]
        if x < 32 or x > 126:
            return f"control or non-ASCII byte 0x{x:02x} at position {j + 1}"
        return f"{chr(x)!r} inside the sentence at position {j + 1}"
    got, want = nmea_checksum(body), int(s[star + 1 : star + 3], 16)
    if got != want:
        return f"checksum {want:02X} does not match its bytes ({got:02X})"
    return None


def _where(sentence: bytes) -> str:
    return f"NMEA sentence {bytes(sentence)[:24]!r}…"


def parse_nmea(sentence: bytes) -> Any:
    """One sentence → ``pynmeagps.NMEAMessage``; HilnavError if malformed (checksum over the
    sentence's actual bytes, no control characters, no embedded ``$``, see :func:`nmea_problem`;
    GGA/RMC/ZDA/VTG fields as :func:`decode_nmea` reads them: times of day, calendar dates, numbers)."""
    from pynmeagps import NMEAReader
    from pynmeagps.exceptions import NMEAMessageError, NMEAParseError, NMEAStreamError, NMEATypeError

    if not isinstance(sentence, bytes | bytearray | memoryview):
        raise HilnavError(f"NMEA sentence: expected bytes, got {type(sentence).__name__}")
    try:
        _epoch_fields(*_read_sentence(sentence))  # the fields the decoders read: times, dates, numbers
    except NmeaFieldError as e:
        msg = str(e)
        raise HilnavError(msg if msg.startswith("NMEA sentence") else f"{_where(sentence)}: {msg}") from None
    try:
        m = NMEAReader.parse(bytes(sentence), validate=1)
    except (NMEAParseError, NMEAMessageError, NMEATypeError, NMEAStreamError, ValueError, TypeError,
            IndexError, KeyError, OverflowError, AttributeError) as e:
        raise HilnavError(f"{_where(sentence)}: {' '.join(str(e).split())}") from None
    if m is None:
        raise HilnavError(f"{_where(sentence)}: not a sentence pynmeagps can parse")
    return m


class NmeaFieldError(HilnavError):
    """A well-framed sentence whose field cannot be read (counted as malformed in streams)."""


_NUM = re.compile(r"-?(?:\d+\.?\d*|\.\d+)\Z")
_UINT = re.compile(r"\d+\Z")


def _f(v: str, what: str) -> float:
    """A numeric field: '' → NaN; anything but a plain decimal number raises."""
    if v == "":
        return math.nan
    if not _NUM.match(v):
        raise NmeaFieldError(f"{what} {v!r} is not a number")
    x = float(v)
    if not math.isfinite(x):
        raise NmeaFieldError(f"{what} {v!r} is out of range")
    return x


def _i(v: str, what: str, lo: int, hi: int, empty: int = -1) -> int:
    if v == "":
        return empty
    if not _UINT.match(v) or not lo <= int(v) <= hi:
        raise NmeaFieldError(f"{what} {v!r} is not a whole number in [{lo}, {hi}]")
    return int(v)


def _tod_ns(v: str) -> int | None:
    """``hhmmss[.s…]`` → ns after midnight (None when empty); 23:59:60 (a leap second) allowed."""
    if v == "":
        return None
    if len(v) < 6 or not v[:6].isdigit() or not v.isascii() or (len(v) > 6 and not (
            v[6] == "." and (len(v) == 7 or v[7:].isdigit()) and len(v) <= 16)):
        raise NmeaFieldError(f"time {v!r} is not hhmmss.ss")
    hh, mm, ss = int(v[0:2]), int(v[2:4]), int(v[4:6])
    if hh > 23 or mm > 59 or ss > 60:
        raise NmeaFieldError(f"time {v!r} is no time of day")
    frac = v[7:]
    ns = int((frac + "000000000")[:9]) if frac else 0
    return ((hh * 60 + mm) * 60 + ss) * NS_PER_S + ns


def _angle(v: str, hemi: str, deg_digits: int, pos: str, neg: str, limit: float, what: str) -> float:
    if v == "" and hemi == "":
        return math.nan
    if hemi not in (pos, neg) or len(v) < deg_digits + 2 or not v[:deg_digits].isdigit():
        raise NmeaFieldError(f"{what} {v!r},{hemi!r} is not d{'d' * (deg_digits - 1)}mm.mmm,{pos}|{neg}")
    minutes = _f(v[deg_digits:], what)
    if not 0.0 <= minutes < 60.0:
        raise NmeaFieldError(f"{what} {v!r}: minutes outside [0, 60)")
    a = int(v[:deg_digits]) + minutes / 60.0
    if a > limit:
        raise NmeaFieldError(f"{what} {v!r}: beyond {limit:g}°")
    return -a if hemi == neg else a


def _date(day: int, month: int, year: int, what: str) -> _dt.date:
    try:
        return _dt.date(year, month, day)
    except ValueError:
        raise NmeaFieldError(f"{what} {day:02d}.{month:02d}.{year:04d} is no calendar date") from None


def _field(f: list[str], i: int) -> str:
    return f[i] if i < len(f) else ""


def _read_sentence(s: bytes) -> tuple[str, list[str]]:
    """Checked sentence → (message ID, fields after the address); HilnavError if malformed."""
    why = nmea_problem(s)
    if why is not None:
        raise HilnavError(f"{_where(s)}: {why}")
    body = bytes(s).rstrip(b"\r\n")[1:-3].decode("ascii")
    f = body.split(",")
    addr = f[0]
    if not addr.isalnum():
        raise NmeaFieldError(f"{_where(s)}: address {addr!r} is not talker + sentence ID")
    return (addr[2:] if len(addr) == 5 and not addr.startswith("P") else addr), f[1:]


def _epoch_fields(mid: str, f: list[str]) -> dict[str, Any]:
    """The fields of one GGA/RMC/ZDA/VTG sentence that the epoch decoder uses."""
    if mid == "GGA":
        return {
            "tod": _tod_ns(_field(f, 0)),
            "lat": _angle(_field(f, 1), _field(f, 2), 2, "N", "S", 90.0, "latitude"),
            "lon": _angle(_field(f, 3), _field(f, 4), 3, "E", "W", 180.0, "longitude"),
            "q": _i(_field(f, 5), "quality", 0, 9, 0),
            "nsv": _i(_field(f, 6), "numSV", 0, 999, -1),
            "hdop": _f(_field(f, 7), "HDOP"),
            "h": _f(_field(f, 8), "altitude"),
            "sep": _f(_field(f, 10), "geoid separation"),
        }
    if mid == "RMC":
        d = _field(f, 8)
        date = None
        if d != "":
            if len(d) != 6 or not d.isdigit():
                raise NmeaFieldError(f"date {d!r} is not ddmmyy")
            date = _date(int(d[0:2]), int(d[2:4]), 2000 + int(d[4:6]), "date")
        st = _field(f, 1)
        if st not in ("A", "V", ""):
            raise NmeaFieldError(f"status {st!r} is not A or V")
        return {"tod": _tod_ns(_field(f, 0)), "ok": st == "A", "date": date,
                "sog": _f(_field(f, 6), "speed") * KNOT, "cog": _f(_field(f, 7), "course")}
    if mid == "ZDA":
        day, mon, yr = _field(f, 1), _field(f, 2), _field(f, 3)
        date = None
        if day or mon or yr:
            date = _date(_i(day, "day", 1, 31), _i(mon, "month", 1, 12), _i(yr, "year", 1980, 2099), "date")
        return {"tod": _tod_ns(_field(f, 0)), "date": date}
    if mid == "VTG":
        return {"sog": _f(_field(f, 4), "speed") * KNOT, "cog": _f(_field(f, 0), "course")}
    return {}


def decode_nmea(
    sentences: Any, leap_s: int = DEFAULT_LEAP_S, *, errors: str = "raise",
    counts: dict[str, int] | None = None,
) -> dict[str, np.ndarray]:
    """GGA + RMC/ZDA (+VTG) sentences (any talker; others ignored) → per-epoch SI arrays.

    An epoch is one UTC time of day carried by a GGA; its date comes from an RMC or ZDA of
    the same time, else from the latest date seen (epochs before any date are dropped).
    Keys: ``t_gps_ns`` (int64, via ``leap_s``), ``lat_rad``, ``lon_rad``, ``h_msl_m``,
    ``h_ell_m`` (MSL + geoid separation), ``vel_enu_mps`` (N, 3) from RMC speed/course, else
    from a VTG after the GGA (up and missing values NaN), ``quality``, ``num_sv`` (int64, −1
    unknown), ``hdop``, ``valid`` (quality > 0 and no RMC status V), ``sentence_index`` (int64:
    the first sentence of the epoch that carries its time).

    ``errors="raise"``: a malformed sentence (framing, checksum, control characters, a field
    that is no number/time/calendar date …) raises HilnavError naming it; ``errors="skip"``
    counts it in ``counts`` (keys ``malformed``, ``ignored`` for other sentence types,
    ``undated`` epochs) and goes on. Fields are read by this module (pynmeagps is ~50x slower
    per sentence); :func:`parse_nmea` gives a full pynmeagps message of one sentence.
    """
    from daq.gps_time import utc_to_gps_ns

    if errors not in ("raise", "skip"):
        raise HilnavError(f"decode_nmea: errors={errors!r}, allowed: raise, skip")
    cnt = counts if counts is not None else {}
    for key in ("malformed", "ignored", "undated"):
        cnt.setdefault(key, 0)
    if isinstance(sentences, bytes | bytearray | str):
        raise HilnavError("decode_nmea: pass a sequence of sentences (bytes each), not one buffer")
    gga: list[tuple[int, int, dict[str, Any], Any]] = []  # (sequence, time of day ns, fields, date so far)
    rmc: dict[int, tuple[int, dict[str, Any]]] = {}
    vtg: dict[int, tuple[int, dict[str, Any]]] = {}  # by the GGA sequence number it follows
    dates: dict[int, tuple[int, Any]] = {}  # time of day → (sequence, date) of the latest RMC/ZDA
    last_date = None
    last_gga = -1
    for k, s in enumerate(sentences):
        try:
            if not isinstance(s, bytes | bytearray | memoryview):
                raise HilnavError(f"NMEA sentence {k}: expected bytes, got {type(s).__name__}")
            mid, f = _read_sentence(s)
            if mid not in ("GGA", "RMC", "ZDA", "VTG"):
                cnt["ignored"] += 1
                continue
            v = _epoch_fields(mid, f)
        except NmeaFieldError as e:
            if errors == "raise":
                msg = str(e)
                raise HilnavError(msg if msg.startswith("NMEA sentence") else f"{_where(s)}: {msg}") from None
            cnt["malformed"] += 1
            continue
        except HilnavError:
            if errors == "raise":
                raise
            cnt["malformed"] += 1
            continue
        if mid == "VTG":
            if last_gga >= 0:
                vtg.setdefault(last_gga, (k, v))
            continue
        tod = v["tod"]
        if tod is None:
            continue
        if mid == "GGA":
            gga.append((k, tod, v, last_date))
            last_gga = k
            continue
        if mid == "RMC":
            rmc[tod] = (k, v)
        d = v["date"]
        if d is not None:
            dates[tod] = (k, d)
            last_date = d
    cols: dict[str, list[Any]] = {
        k: [] for k in ("t", "lat", "lon", "h", "sep", "q", "nsv", "hdop", "ve", "vn", "ok", "idx")
    }
    near = 16  # sentences of one epoch lie within this many of each other
    for k, tod, g, before in gga:
        same = dates.get(tod)
        d = same[1] if same is not None and abs(same[0] - k) <= near else before
        if d is None:
            cnt["undated"] += 1
            continue
        first = k
        if same is not None and abs(same[0] - k) <= near:
            first = min(first, same[0])
        cols["t"].append((d - _EPOCH_DATE).days * 86_400 * NS_PER_S + tod)
        cols["lat"].append(g["lat"])
        cols["lon"].append(g["lon"])
        cols["h"].append(g["h"])
        cols["sep"].append(0.0 if math.isnan(g["sep"]) else g["sep"])
        cols["q"].append(g["q"])
        cols["nsv"].append(g["nsv"])
        cols["hdop"].append(g["hdop"])
        rr = rmc.get(tod)
        r = rr[1] if rr is not None and abs(rr[0] - k) <= near else None
        if r is not None:
            first = min(first, rr[0])  # type: ignore[index]
        src = r if r is not None else (vtg[k][1] if k in vtg and vtg[k][0] - k <= near else None)
        sog = src["sog"] if src is not None else math.nan
        cog = math.radians(src["cog"]) if src is not None else math.nan
        cols["ve"].append(sog * math.sin(cog))
        cols["vn"].append(sog * math.cos(cog))
        cols["ok"].append(g["q"] > 0 and (r is None or r["ok"]))
        cols["idx"].append(first)
    n = len(cols["t"])
    h = np.array(cols["h"], float)
    return {
        "t_gps_ns": utc_to_gps_ns(np.array(cols["t"], np.int64), leap_s),
        "lat_rad": np.radians(np.array(cols["lat"], float)),
        "lon_rad": np.radians(np.array(cols["lon"], float)),
        "h_msl_m": h,
        "h_ell_m": h + np.array(cols["sep"], float),
        "vel_enu_mps": np.stack(
            [np.array(cols["ve"], float), np.array(cols["vn"], float), np.full(n, np.nan)], axis=1
        ).reshape(n, 3),
        "quality": np.array(cols["q"], np.int64),
        "num_sv": np.array(cols["nsv"], np.int64),
        "hdop": np.array(cols["hdop"], float),
        "valid": np.array(cols["ok"], bool),
        "sentence_index": np.array(cols["idx"], np.int64),
    }
