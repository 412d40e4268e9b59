"""NMEA 0183 sentences: byte-exact batch generation (GGA, RMC, VTG, GST, ZDA); reading re-exported.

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

Reading (:func:`nmea_problem`, :func:`parse_nmea`, :func:`decode_nmea`) lives in
:mod:`daq.nmea_read` and is re-exported here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from daq.gps_time import DEFAULT_LEAP_S, gps_to_utc_ns, utc_fields
from daq.nmea_read import (
    NmeaFieldError,
    decode_nmea,
    decode_nmea_buffer,
    nmea_checksum,
    nmea_problem,
    parse_nmea,
)
from nav.constants import KNOT, NS_PER_S
from nav.exceptions import HilnavError

__all__ = [
    "SENTENCES",
    "NmeaFieldError",
    "decode_nmea",
    "decode_nmea_buffer",
    "nmea_checksum",
    "nmea_problem",
    "nmea_sentences",
    "parse_nmea",
    "split_offsets",
]

SENTENCES = ("GGA", "RMC", "VTG", "GST", "ZDA")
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
