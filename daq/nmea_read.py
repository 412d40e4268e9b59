"""Reading NMEA 0183 sentences: framing checks, the fields of GGA/RMC/ZDA/VTG, epochs in SI.

- :func:`nmea_problem`: why a sentence is not well formed, over its actual bytes (``$`` first,
  printable ASCII without a further ``$`` or ``*``, ``*hh``, the XOR checksum).
- :func:`parse_nmea`: one sentence → a ``pynmeagps`` message, after the checks above and the
  field checks below (HilnavError otherwise).
- :func:`decode_nmea` / :func:`decode_nmea_buffer`: many sentences → per-epoch SI arrays; the
  framing and fields are read in bulk by the compiled :mod:`daq.nmea_parse` (the per-sentence
  reader here, ``_read_sentence`` + ``_epoch_fields``, is its reference and gives error texts).

Generation lives in :mod:`daq.nmea`, which re-exports these names.
"""

from __future__ import annotations

import datetime as _dt
import math
import re
from typing import Any

import numpy as np

from daq.gps_time import DEFAULT_LEAP_S
from nav.constants import KNOT, NS_PER_S
from nav.exceptions import HilnavError

__all__ = [
    "NmeaFieldError",
    "decode_nmea",
    "decode_nmea_buffer",
    "nmea_checksum",
    "nmea_problem",
    "parse_nmea",
]

_EPOCH_DATE = _dt.date(1970, 1, 1)


def nmea_checksum(body: bytes) -> int:
    """XOR of the bytes between ``$`` and ``*`` (pass just those)."""
    x = int.from_bytes(body, "little")
    w = 8 * len(body)
    while w > 8:  # fold the byte lanes onto each other: XOR of every byte, ~log2(len) big-int steps
        h = (w + 8) // 16 * 8
        x = (x & ((1 << h) - 1)) ^ (x >> h)
        w = h
    return x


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


def _decode_nmea_reference(
    sentences: Any, leap_s: int = DEFAULT_LEAP_S, *, errors: str = "raise",
    counts: dict[str, int] | None = None,
) -> dict[str, np.ndarray]:
    """:func:`decode_nmea` sentence by sentence in Python (same arguments, same result): the
    original implementation, kept as the test oracle of the bulk reader (~50x slower)."""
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


def _frames_of(sentences: Any, errors: str, cnt: dict[str, int]
               ) -> tuple[bytes, np.ndarray, np.ndarray, list[bytes]]:
    """Join a sequence of sentences into one buffer: (buffer, starts, ends without the line end, items)."""
    if isinstance(sentences, bytes | bytearray | str):
        raise HilnavError("decode_nmea: pass a sequence of sentences (bytes each), not one buffer")
    items: list[bytes] = []
    for k, s in enumerate(sentences):
        if not isinstance(s, bytes | bytearray | memoryview):
            if errors == "raise":
                raise HilnavError(f"NMEA sentence {k}: expected bytes, got {type(s).__name__}")
            items.append(b"")  # keeps the sequence numbers; the bulk reader counts it as malformed
            continue
        items.append(bytes(s))
    lens = np.fromiter((len(x) for x in items), np.int64, len(items))
    starts = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64) if len(items) else lens
    cut = np.fromiter((2 if x.endswith(b"\r\n") else 1 if x.endswith(b"\n") else 0 for x in items), np.int64,
                      len(items))
    return b"".join(items), starts, starts + lens - cut, items


def _problem_text(s: bytes) -> str:
    """The reference reader's reason why ``s`` is malformed (it is, by the bulk reader)."""
    try:
        _epoch_fields(*_read_sentence(s))
    except HilnavError as e:
        msg = str(e)
        return msg if msg.startswith("NMEA sentence") else f"{_where(s)}: {msg}"
    return f"{_where(s)}: not a readable sentence"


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
    ``undated`` epochs) and goes on. Fields are read in bulk (:mod:`daq.nmea_parse`, ~0.5 µs a
    sentence; pynmeagps takes ~200 µs); :func:`parse_nmea` gives a full pynmeagps message of one.
    """
    if errors not in ("raise", "skip"):
        raise HilnavError(f"decode_nmea: errors={errors!r}, allowed: raise, skip")
    cnt = counts if counts is not None else {}
    for key in ("malformed", "ignored", "undated"):
        cnt.setdefault(key, 0)
    buf, starts, ends, _ = _frames_of(sentences, errors, cnt)
    return decode_nmea_buffer(buf, starts, ends, leap_s, errors=errors, counts=cnt)


def decode_nmea_buffer(
    buf: bytes | np.ndarray, starts: np.ndarray, ends: np.ndarray, leap_s: int = DEFAULT_LEAP_S, *,
    errors: str = "raise", counts: dict[str, int] | None = None,
) -> dict[str, np.ndarray]:
    """:func:`decode_nmea` of the sentences ``buf[starts[i]:ends[i]]`` (``ends`` may include the
    line end) of one buffer, e.g. a recorded stream and the offsets of its split pieces."""
    from daq import nmea_parse as npz
    from daq.gps_time import utc_to_gps_ns

    if errors not in ("raise", "skip"):
        raise HilnavError(f"decode_nmea: errors={errors!r}, allowed: raise, skip")
    cnt = counts if counts is not None else {}
    for key in ("malformed", "ignored", "undated"):
        cnt.setdefault(key, 0)
    b = np.frombuffer(buf, np.uint8) if not isinstance(buf, np.ndarray) else buf.astype(np.uint8, copy=False)
    a = np.asarray(starts, np.int64)
    e = np.asarray(ends, np.int64).copy()
    if a.shape != e.shape or a.ndim != 1 or np.any(a < 0) or np.any(e < a) or np.any(e > len(b)):
        raise HilnavError(f"decode_nmea_buffer: sentence bounds outside the {len(b)}-byte buffer")
    if len(e) and len(b):  # drop a trailing CR LF / LF inside [start, end)
        lf = (e > a) & (b[np.maximum(e - 1, 0)] == 10)
        e[lf] -= 1
        cr = lf & (e > a) & (b[np.maximum(e - 1, 0)] == 13)
        e[cr] -= 1
    status, kind, f, iv = npz.read_sentences(b, a, e)
    bad = status != npz.OK
    if bad.any() and errors == "raise":
        i = int(np.flatnonzero(bad)[0])
        raise HilnavError(_problem_text(bytes(b[a[i] : max(e[i], a[i])])))
    cnt["malformed"] += int(np.count_nonzero(bad))
    cnt["ignored"] += int(np.count_nonzero(~bad & (kind == npz.OTHER)))
    sel = np.flatnonzero(~bad & (kind != npz.OTHER))
    ri, vi, rmc_i, t_day, first = _epochs(kind, iv, sel, cnt)
    n = len(ri)
    sog = np.where(vi >= 0, f[np.maximum(vi, 0), npz.F_SOG], np.nan) if n else np.zeros(0)
    cog = np.radians(np.where(vi >= 0, f[np.maximum(vi, 0), npz.F_COG], np.nan)) if n else np.zeros(0)
    q = iv[ri, npz.I_Q] if n else np.zeros(0, np.int64)
    rmc_ok = np.where(rmc_i >= 0, iv[np.maximum(rmc_i, 0), npz.I_OK] == 1, True) if n else np.zeros(0, bool)
    h = f[ri, npz.F_H] if n else np.zeros(0)
    sep = f[ri, npz.F_SEP] if n else np.zeros(0)
    return {
        "t_gps_ns": utc_to_gps_ns(t_day, leap_s),
        "lat_rad": np.radians(f[ri, npz.F_LAT]) if n else np.zeros(0),
        "lon_rad": np.radians(f[ri, npz.F_LON]) if n else np.zeros(0),
        "h_msl_m": h,
        "h_ell_m": h + np.where(np.isnan(sep), 0.0, sep),
        "vel_enu_mps": np.stack([sog * np.sin(cog), sog * np.cos(cog), np.full(n, np.nan)], 1).reshape(n, 3),
        "quality": q.astype(np.int64),
        "num_sv": (iv[ri, npz.I_NSV] if n else np.zeros(0, np.int64)).astype(np.int64),
        "hdop": f[ri, npz.F_HDOP] if n else np.zeros(0),
        "valid": (q > 0) & rmc_ok,
        "sentence_index": first,
    }


_NEAR = 16  #: sentences of one epoch lie within this many of each other


def _last_per_key(keys: np.ndarray, seq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique keys and the last (highest) sequence number having each."""
    if not len(keys):
        return keys, seq
    order = np.lexsort((seq, keys))
    k, s = keys[order], seq[order]
    last = np.append(k[1:] != k[:-1], True)
    return k[last], s[last]


def _lookup(ukeys: np.ndarray, useq: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Sequence of each key in (ukeys, useq), −1 when absent."""
    if not len(ukeys):
        return np.full(len(keys), -1, np.int64)
    j = np.minimum(np.searchsorted(ukeys, keys), len(ukeys) - 1)
    return np.where(ukeys[j] == keys, useq[j], -1)


def _epochs(kind: np.ndarray, iv: np.ndarray, sel: np.ndarray, cnt: dict[str, int]
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The epoch rules of :func:`decode_nmea` in bulk over the readable sentences ``sel``:
    (GGA rows, velocity rows (RMC, else the first VTG after the GGA; −1 none), RMC rows (−1),
    UTC ns since 1970, first sentence of each epoch)."""
    from daq import nmea_parse as npz

    k = sel.astype(np.int64)
    kd, tod, days = kind[sel], iv[sel, npz.I_TOD], iv[sel, npz.I_DAYS]
    timed = tod >= 0
    g = k[(kd == npz.GGA) & timed]
    g_tod = iv[g, npz.I_TOD]
    dated = timed & ((kd == npz.RMC) | (kd == npz.ZDA)) & (days != npz.NO_DAYS)
    d_seq, d_tod, d_days = k[dated], tod[dated], days[dated]
    # the date: an RMC/ZDA of the same time of day (the last such in the stream) near the GGA …
    u_tod, u_seq = _last_per_key(d_tod, d_seq)
    same = _lookup(u_tod, u_seq, g_tod)
    near_same = (same >= 0) & (np.abs(same - g) <= _NEAR)
    day_of = dict(zip(d_seq.tolist(), d_days.tolist(), strict=True))
    # … else the latest date before the GGA
    jb = np.searchsorted(d_seq, g) - 1
    before = np.where(jb >= 0, d_days[np.maximum(jb, 0)] if len(d_days) else 0, npz.NO_DAYS)
    same_days = np.array([day_of.get(x, npz.NO_DAYS) for x in same.tolist()], np.int64) if len(g) else before
    d = np.where(near_same, same_days, before)
    ok = d != npz.NO_DAYS
    cnt["undated"] += int(np.count_nonzero(~ok))
    # speed and course: the RMC of the same time near the GGA, else the first VTG after it
    r_seq = k[(kd == npz.RMC) & timed]
    ur_tod, ur_seq = _last_per_key(iv[r_seq, npz.I_TOD], r_seq)
    r = _lookup(ur_tod, ur_seq, g_tod)
    r = np.where((r >= 0) & (np.abs(r - g) <= _NEAR), r, -1)
    v_seq = k[kd == npz.VTG]
    jv = np.searchsorted(v_seq, g, side="right")
    v = v_seq[np.minimum(jv, len(v_seq) - 1)] if len(v_seq) else np.full(len(g), -1, np.int64)
    nxt = np.append(g[1:], np.iinfo(np.int64).max)
    v = np.where((jv < len(v_seq)) & (v < nxt) & (v - g <= _NEAR), v, -1)
    first = np.minimum(g, np.where(near_same, same, g))
    first = np.minimum(first, np.where(r >= 0, r, g))
    vel = np.where(r >= 0, r, v)
    t = d * (86_400 * NS_PER_S) + g_tod
    return g[ok], vel[ok], r[ok], t[ok].astype(np.int64), first[ok].astype(np.int64)
