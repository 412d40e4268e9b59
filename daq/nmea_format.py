"""Numba kernel writing NMEA 0183 sentences as ASCII into one preallocated uint8 buffer.

The kernel does no rounding and no floating point: :mod:`daq.nmea` rounds every quantity
once in numpy (the documented rules) into the integer table ``iv`` (``NI``, N: time of day
in centiseconds, latitude/longitude in 1e-5 arc-minutes, course in 0.01°, date fields,
ASCII codes) and the signed fixed-point table ``fq`` (``NF``, N, in units of 10^-decimals;
negative only when the value prints with a minus); here they become digits, separators,
the XOR checksum and CRLF.
Integer fields follow Python's ``f"{v:0{w}d}"`` exactly (sign counts toward the width), so
the output is byte-identical to the reference string formatter in :mod:`daq.nmea`.

Every helper lives in this module: numba's on-disk cache of ``write_sentences`` is
invalidated only when this file changes.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["CODES", "DECIMALS", "NF", "NI", "max_sentence_len", "write_sentences"]

#: sentence codes, in the order of daq.nmea.SENTENCES
GGA, RMC, VTG, GST, ZDA = range(5)
CODES = {"GGA": GGA, "RMC": RMC, "VTG": VTG, "GST": GST, "ZDA": ZDA}

#: columns of the integer table ``iv`` (characters are stored as their ASCII codes)
(I_TOD, I_DAY, I_MON, I_YEAR, I_YY, I_LAT, I_NS, I_LON, I_EW, I_Q, I_NSV, I_COG, I_MODE,
 I_STATUS) = range(14)
NI = 14

#: columns of the fixed-point table ``fq``, with their decimals
(F_HDOP, F_ALT, F_SEP, F_KN, F_KMH, F_RMS, F_MAJ, F_MIN, F_ORI, F_SLAT, F_SLON, F_SALT) = range(12)
NF = 12
DECIMALS = (1, 2, 2, 3, 3, 2, 2, 2, 1, 2, 2, 2)

# variable-width fields per sentence (fixed-point values, year); each is at most 24 characters
# (sign, 19 digits of an int64, '.', 3 decimals); all other parts of a sentence are < 96 bytes
_N_VARIABLE = (3, 1, 2, 7, 1)

# literal bytes (module-level arrays are compile-time constants for numba)
_HEX = np.frombuffer(b"0123456789ABCDEF", np.uint8).copy()
_NAMES = np.frombuffer(b"GGA,RMC,VTG,GST,ZDA,", np.uint8).copy()
_GGA_TAIL = np.frombuffer(b",M,,", np.uint8).copy()
_VTG_T = np.frombuffer(b",T,,M,", np.uint8).copy()
_ZDA_TAIL = np.frombuffer(b",00,00", np.uint8).copy()


def max_sentence_len(code: int) -> int:
    """Upper bound of one framed sentence's length in bytes (``$`` … CRLF)."""
    return 96 + 24 * _N_VARIABLE[code]


_U10 = np.uint64(10)
_U100 = np.uint64(100)
_U48 = np.uint64(48)


@numba.njit(cache=True, inline="always")
def _d2(out, p, v):  # pragma: no cover - compiled
    """Two digits of 0 ≤ v < 100."""
    u = np.uint64(v)
    out[p] = _U48 + u // _U10
    out[p + 1] = _U48 + u % _U10
    return p + 2


@numba.njit(cache=True, inline="always")
def _d3(out, p, v):  # pragma: no cover - compiled
    """Three digits of 0 ≤ v < 1000."""
    u = np.uint64(v)
    out[p] = _U48 + u // _U100
    out[p + 1] = _U48 + (u // _U10) % _U10
    out[p + 2] = _U48 + u % _U10
    return p + 3


@numba.njit(cache=True, inline="always")
def _digits(out, p, v, width):  # pragma: no cover - compiled
    """Exactly ``width`` digits of 0 ≤ v < 10**width."""
    u = np.uint64(v)
    for k in range(width - 1, -1, -1):
        out[p + k] = _U48 + u % _U10
        u //= _U10
    return p + width


@numba.njit(cache=True)
def _int(out, p, v, width):  # pragma: no cover - compiled
    """Python ``f"{v:0{width}d}"`` of an int64 v > -2**63."""
    if v < 0:
        out[p] = 45  # '-'
        p += 1
        v = -v
        width -= 1
    nd = 1
    x = np.uint64(v) // _U10
    while x > 0:
        nd += 1
        x //= _U10
    if nd < width:
        nd = width
    return _digits(out, p, v, nd)


@numba.njit(cache=True, inline="always")
def _fixed(out, p, q, decimals):  # pragma: no cover - compiled
    """Sign, integer part and ``decimals`` decimals of the fixed-point count q > -2**63."""
    if q < 0:
        out[p] = 45
        p += 1
        q = -q
    u = np.uint64(q)
    if decimals == 1:
        s = _U10
    elif decimals == 2:
        s = _U100
    else:
        s = np.uint64(1000)
    p = _int(out, p, np.int64(u // s), 1)
    out[p] = 46  # '.'
    return _digits(out, p + 1, u % s, decimals)


@numba.njit(cache=True, inline="always")
def _comma(out, p):  # pragma: no cover - compiled
    out[p] = 44
    return p + 1


@numba.njit(cache=True, inline="always")
def _lit(out, p, s):  # pragma: no cover - compiled
    """Literal bytes from a uint8 array."""
    for k in range(len(s)):
        out[p + k] = s[k]
    return p + len(s)


@numba.njit(cache=True, inline="always")
def _time(out, p, tod):  # pragma: no cover - compiled
    """``hhmmss.ss`` of 0 ≤ tod < 8 640 000 centiseconds of the day."""
    u = np.uint64(tod)
    sec = u // _U100
    p = _d2(out, p, sec // np.uint64(3600))
    p = _d2(out, p, (sec // np.uint64(60)) % np.uint64(60))
    p = _d2(out, p, sec % np.uint64(60))
    out[p] = 46
    return _d2(out, p + 1, u % _U100)


@numba.njit(cache=True, inline="always")
def _angle(out, p, q, width):  # pragma: no cover - compiled
    """``d…dmm.mmmmm`` (``width`` degree digits) of q ≥ 0 counts of 1e-5 arc-minutes."""
    u = np.uint64(q)
    m = u % np.uint64(6_000_000)
    p = _digits(out, p, u // np.uint64(6_000_000), width)
    p = _d2(out, p, m // np.uint64(100_000))
    out[p] = 46
    return _digits(out, p + 1, m % np.uint64(100_000), 5)


@numba.njit(cache=True, inline="always")
def _position(out, p, r):  # pragma: no cover - compiled
    """``ddmm.mmmmm,N,dddmm.mmmmm,E`` of integer-table row r."""
    p = _angle(out, p, r[I_LAT], 2)
    out[p] = 44
    out[p + 1] = r[I_NS]
    out[p + 2] = 44
    p = _angle(out, p + 3, r[I_LON], 3)
    out[p] = 44
    out[p + 1] = r[I_EW]
    return p + 2


@numba.njit(cache=True, inline="always")
def _cog(out, p, c):  # pragma: no cover - compiled
    """``ddd.dd`` of 0 ≤ c < 36000 hundredths of a degree."""
    u = np.uint64(c)
    p = _d3(out, p, u // _U100)
    out[p] = 46
    return _d2(out, p + 1, u % _U100)


@numba.njit(cache=True, inline="always")
def _xor(out, out64, a, b):  # pragma: no cover - compiled
    """XOR of out[a:b], eight bytes at a time through the uint64 view ``out64`` of ``out``."""
    ck = 0
    while a < b and a & 7:
        ck ^= out[a]
        a += 1
    w = np.uint64(0)
    for j in range(a >> 3, b >> 3):
        w ^= out64[j]
    a = max(a, b & ~7)
    while a < b:
        ck ^= out[a]
        a += 1
    w ^= w >> np.uint64(32)
    w ^= w >> np.uint64(16)
    w ^= w >> np.uint64(8)
    return ck ^ np.int64(w & np.uint64(255))


@numba.njit(cache=True)
def write_sentences(codes, talker, iv, fq, out, offsets):  # pragma: no cover - compiled
    """Write epoch by epoch the sentences ``codes`` → number of bytes written.

    ``talker`` (2,) uint8; ``iv`` (NI, N) int64; ``fq`` (NF, N) int64; ``out`` uint8 of at
    least N·Σ max_sentence_len; ``offsets`` (N·len(codes),) int64 receives each sentence's start.
    """
    has_pos = False
    for c in codes:
        has_pos |= c == GGA or c == RMC
    out64 = out[: len(out) // 8 * 8].view(np.uint64)
    hexd = _HEX
    names = _NAMES
    n = iv.shape[1]
    tb = np.empty(9, np.uint8)  # this epoch's hhmmss.ss and position, written once, copied per sentence
    pb = np.empty(26, np.uint8)
    p = 0
    k = 0
    for i in range(n):
        r = iv[:, i]
        f = fq[:, i]
        _time(tb, 0, r[I_TOD])
        if has_pos:
            _position(pb, 0, r)
        for c in codes:
            start = p
            offsets[k] = start
            k += 1
            out[p] = 36  # '$'
            out[p + 1] = talker[0]
            out[p + 2] = talker[1]
            p = _lit(out, p + 3, names[4 * c : 4 * c + 4])
            if c == GGA:
                p = _lit(out, p, tb)
                p = _comma(out, p)
                p = _lit(out, p, pb)
                p = _comma(out, p)
                p = _int(out, p, r[I_Q], 1)
                p = _comma(out, p)
                p = _int(out, p, r[I_NSV], 2)
                p = _comma(out, p)
                p = _fixed(out, p, f[F_HDOP], 1)
                p = _comma(out, p)
                p = _fixed(out, p, f[F_ALT], 2)
                out[p] = 44
                out[p + 1] = 77  # 'M'
                out[p + 2] = 44
                p = _fixed(out, p + 3, f[F_SEP], 2)
                p = _lit(out, p, _GGA_TAIL)
            elif c == RMC:
                p = _lit(out, p, tb)
                out[p] = 44
                out[p + 1] = r[I_STATUS]
                out[p + 2] = 44
                p = _lit(out, p + 3, pb)
                p = _comma(out, p)
                p = _fixed(out, p, f[F_KN], 3)
                p = _comma(out, p)
                p = _cog(out, p, r[I_COG])
                p = _comma(out, p)
                p = _d2(out, p, r[I_DAY])
                p = _d2(out, p, r[I_MON])
                p = _d2(out, p, r[I_YY])
                out[p] = 44
                out[p + 1] = 44
                out[p + 2] = 44
                out[p + 3] = r[I_MODE]
                p += 4
            elif c == VTG:
                p = _cog(out, p, r[I_COG])
                p = _lit(out, p, _VTG_T)
                p = _fixed(out, p, f[F_KN], 3)
                out[p] = 44
                out[p + 1] = 78  # 'N'
                out[p + 2] = 44
                p = _fixed(out, p + 3, f[F_KMH], 3)
                out[p] = 44
                out[p + 1] = 75  # 'K'
                out[p + 2] = 44
                out[p + 3] = r[I_MODE]
                p += 4
            elif c == GST:
                p = _lit(out, p, tb)
                for j in range(F_RMS, F_SALT + 1):
                    p = _comma(out, p)
                    p = _fixed(out, p, f[j], 1 if j == F_ORI else 2)
            else:
                p = _lit(out, p, tb)
                p = _comma(out, p)
                p = _int(out, p, r[I_DAY], 2)
                p = _comma(out, p)
                p = _int(out, p, r[I_MON], 2)
                p = _comma(out, p)
                p = _int(out, p, r[I_YEAR], 4)
                p = _lit(out, p, _ZDA_TAIL)
            ck = _xor(out, out64, start + 1, p)
            out[p] = 42  # '*'
            out[p + 1] = hexd[ck >> 4]
            out[p + 2] = hexd[ck & 15]
            out[p + 3] = 13
            out[p + 4] = 10
            p += 5
    return p
