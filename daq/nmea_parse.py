"""Compiled reader of NMEA 0183 sentences in bulk: framing checks and the GGA/RMC/ZDA/VTG fields.

The same rules as the per-sentence reader in :mod:`daq.nmea_read` (``nmea_problem``,
``_read_sentence``, ``_epoch_fields``, which stay the reference and give the error texts), over
a whole buffer at once: ~0.3 µs a sentence instead of ~25 µs, so that a 2 h drive at 10 Hz
(~300 000 sentences) reads in a fraction of a second.

:func:`read_sentences` takes the buffer and each sentence's ``[start, end)`` (``$`` … the two
checksum digits, line end excluded) and returns per sentence a status (:data:`OK`,
:data:`BAD_FRAME` — framing, characters or checksum —, :data:`BAD_FIELD` — a field that is no
number, time of day or calendar date —), a kind (:data:`GGA` … or :data:`OTHER`) and the
fields. Numbers are read as Python's ``float`` reads them (integer mantissa / power of ten,
both exact below 2**53 and 10**22, so the quotient is the correctly rounded value).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = [
    "BAD_FIELD",
    "BAD_FRAME",
    "F_COG",
    "F_H",
    "F_HDOP",
    "F_LAT",
    "F_LON",
    "F_SEP",
    "F_SOG",
    "GGA",
    "I_DAYS",
    "I_NSV",
    "I_OK",
    "I_Q",
    "I_TOD",
    "OK",
    "OTHER",
    "RMC",
    "VTG",
    "ZDA",
    "frame_ok",
    "read_sentences",
]

OK, BAD_FRAME, BAD_FIELD = 0, 1, 2
OTHER, GGA, RMC, ZDA, VTG = 0, 1, 2, 3, 4
F_LAT, F_LON, F_HDOP, F_H, F_SEP, F_SOG, F_COG = range(7)
I_TOD, I_Q, I_NSV, I_DAYS, I_OK = range(5)
NO_DAYS = np.iinfo(np.int64).min  #: I_DAYS when the sentence carries no date
KNOT = 1852.0 / 3600.0
_MAXF = 24  # fields looked at per sentence


@numba.njit(cache=True)
def _hexval(c):  # pragma: no cover - compiled
    if 48 <= c <= 57:
        return c - 48
    if 65 <= c <= 70:
        return c - 55
    if 97 <= c <= 102:
        return c - 87
    return -1


@numba.njit(cache=True)
def _num(b, a, e):  # pragma: no cover - compiled
    """(ok, value) of b[a:e] as ``-?(\\d+\\.?\\d*|\\.\\d+)``; empty → (True, NaN)."""
    if a >= e:
        return True, np.nan
    i = a
    neg = False
    if b[i] == 45:
        neg = True
        i += 1
    mant = 0
    nd = 0
    frac = 0
    dot = False
    big = False
    fval = 0.0
    while i < e:
        c = b[i]
        if 48 <= c <= 57:
            if nd < 18:
                mant = mant * 10 + (c - 48)
            else:
                big = True
            fval = fval * 10.0 + (c - 48)
            nd += 1
            if dot:
                frac += 1
        elif c == 46 and not dot:
            dot = True
        else:
            return False, np.nan
        i += 1
    if nd == 0:
        return False, np.nan
    if big or frac > 22:
        v = fval / 10.0**frac  # beyond exact mantissas: close, not always the correctly rounded value
    else:
        v = mant / 10.0**frac
    if not np.isfinite(v):
        return False, np.nan
    return True, -v if neg else v


@numba.njit(cache=True)
def _uint(b, a, e, lo, hi, empty):  # pragma: no cover - compiled
    """(ok, value) of b[a:e] as a whole number in [lo, hi]; empty → (True, empty)."""
    if a >= e:
        return True, empty
    if e - a > 18:
        return False, empty
    v = 0
    for i in range(a, e):
        c = b[i]
        if c < 48 or c > 57:
            return False, empty
        v = v * 10 + (c - 48)
    if v < lo or v > hi:
        return False, empty
    return True, v


@numba.njit(cache=True)
def _tod(b, a, e):  # pragma: no cover - compiled
    """(ok, ns after midnight or −1 when empty) of ``hhmmss[.s…]``."""
    if a >= e:
        return True, -1
    n = e - a
    if n < 6 or n > 16:
        return False, -1
    for i in range(a, a + 6):
        if b[i] < 48 or b[i] > 57:
            return False, -1
    ns = 0
    if n > 6:
        if b[a + 6] != 46:
            return False, -1
        k = 0
        for i in range(a + 7, e):
            c = b[i]
            if c < 48 or c > 57:
                return False, -1
            if k < 9:
                ns = ns * 10 + (c - 48)
                k += 1
        while k < 9:
            ns *= 10
            k += 1
    hh = (b[a] - 48) * 10 + b[a + 1] - 48
    mm = (b[a + 2] - 48) * 10 + b[a + 3] - 48
    ss = (b[a + 4] - 48) * 10 + b[a + 5] - 48
    if hh > 23 or mm > 59 or ss > 60:
        return False, -1
    return True, ((hh * 60 + mm) * 60 + ss) * 1_000_000_000 + ns


@numba.njit(cache=True)
def _days(y, m, d):  # pragma: no cover - compiled
    """Days since 1970-01-01 of a valid civil date, else NO_DAYS."""
    if m < 1 or m > 12 or d < 1:
        return NO_DAYS
    leap = (y % 4 == 0 and y % 100 != 0) or y % 400 == 0
    dim = 31
    if m == 2:
        dim = 29 if leap else 28
    elif m == 4 or m == 6 or m == 9 or m == 11:
        dim = 30
    if d > dim:
        return NO_DAYS
    y2 = y - 1 if m <= 2 else y
    era = y2 // 400
    yoe = y2 - era * 400
    mp = m - 3 if m > 2 else m + 9
    doy = (153 * mp + 2) // 5 + d - 1
    doe = yoe * 365 + yoe // 4 - yoe // 100 + doy
    return era * 146_097 + doe - 719_468


@numba.njit(cache=True)
def _angle(b, a, e, ha, he, dd, pos, neg, limit):  # pragma: no cover - compiled
    """(ok, degrees) of ``d…dmm.mmm`` + hemisphere; both empty → (True, NaN)."""
    if a >= e and ha >= he:
        return True, np.nan
    if he - ha != 1 or (b[ha] != pos and b[ha] != neg) or e - a < dd + 2:
        return False, np.nan
    deg = 0
    for i in range(a, a + dd):
        if b[i] < 48 or b[i] > 57:
            return False, np.nan
        deg = deg * 10 + (b[i] - 48)
    ok, minutes = _num(b, a + dd, e)
    if not ok or not (0.0 <= minutes < 60.0):
        return False, np.nan
    v = deg + minutes / 60.0
    if v > limit:
        return False, np.nan
    return True, -v if b[ha] == neg else v


@numba.njit(cache=True)
def frame_ok(b, a, e):  # pragma: no cover - compiled
    """Is ``b[a:e]`` ``$`` + printable body without ``$``/``*`` + ``*hh`` with the XOR checksum?"""
    star = e - 3
    if e - a < 4 or b[a] != 36 or b[star] != 42:
        return False
    h1, h2 = _hexval(b[star + 1]), _hexval(b[star + 2])
    if h1 < 0 or h2 < 0:
        return False
    ck = 0
    for i in range(a + 1, star):
        c = b[i]
        if c < 32 or c > 126 or c == 36 or c == 42:
            return False
        ck ^= c
    return ck == h1 * 16 + h2


@numba.njit(cache=True)
def _fld(fa, fe, m, q):  # pragma: no cover - compiled
    """[start, end) of field q (1 = first after the address), empty when the sentence has fewer."""
    if m >= q:
        return fa[q], fe[q]
    return 0, 0


@numba.njit(cache=True)
def read_sentences(b, starts, ends):  # pragma: no cover - compiled
    """Per sentence ``b[starts[i]:ends[i]]`` (``$`` … checksum digits): (status int8, kind int8,
    f float64 (n, 7) by F_*, iv int64 (n, 5) by I_*)."""
    n = starts.size
    status = np.zeros(n, np.int8)
    kind = np.zeros(n, np.int8)
    f = np.full((n, 7), np.nan)
    iv = np.zeros((n, 5), np.int64)
    fa = np.empty(_MAXF, np.int64)
    fe = np.empty(_MAXF, np.int64)
    for s in range(n):
        a, e = starts[s], ends[s]
        iv[s, I_TOD] = -1
        iv[s, I_NSV] = -1
        iv[s, I_DAYS] = NO_DAYS
        if not frame_ok(b, a, e):
            status[s] = BAD_FRAME
            continue
        star = e - 3
        bad = False
        # ---- fields
        nf = 0
        p = a + 1
        for i in range(a + 1, star + 1):
            if i == star or b[i] == 44:
                if nf < _MAXF:
                    fa[nf] = p
                    fe[nf] = i
                nf += 1
                p = i + 1
        alen = fe[0] - fa[0]
        for i in range(fa[0], fe[0]):
            c = b[i]
            if not ((48 <= c <= 57) or (65 <= c <= 90) or (97 <= c <= 122)):
                bad = True
        if bad or alen == 0:
            status[s] = BAD_FIELD
            continue
        k = OTHER
        if alen == 5 and b[fa[0]] != 80:  # 'P…': proprietary
            x, y, z = b[fa[0] + 2], b[fa[0] + 3], b[fa[0] + 4]
            if x == 71 and y == 71 and z == 65:
                k = GGA
            elif x == 82 and y == 77 and z == 67:
                k = RMC
            elif x == 90 and y == 68 and z == 65:
                k = ZDA
            elif x == 86 and y == 84 and z == 71:
                k = VTG
        kind[s] = k
        if k == OTHER:
            continue
        m = min(nf, _MAXF) - 1  # fields after the address: j → (fa[j + 1], fe[j + 1])
        ok = True
        if k != VTG:  # the time of day, first field of GGA, RMC and ZDA
            ta, te = _fld(fa, fe, m, 1)
            r, t = _tod(b, ta, te)
            ok &= r
            iv[s, I_TOD] = t
        if k == GGA:
            va, ve = _fld(fa, fe, m, 2)
            ha, he = _fld(fa, fe, m, 3)
            r, v = _angle(b, va, ve, ha, he, 2, 78, 83, 90.0)  # ddmm.mmm, N/S
            ok &= r
            f[s, F_LAT] = v
            va, ve = _fld(fa, fe, m, 4)
            ha, he = _fld(fa, fe, m, 5)
            r, v = _angle(b, va, ve, ha, he, 3, 69, 87, 180.0)  # dddmm.mmm, E/W
            ok &= r
            f[s, F_LON] = v
            va, ve = _fld(fa, fe, m, 6)
            r, v = _uint(b, va, ve, 0, 9, 0)
            ok &= r
            iv[s, I_Q] = v
            va, ve = _fld(fa, fe, m, 7)
            r, v = _uint(b, va, ve, 0, 999, -1)
            ok &= r
            iv[s, I_NSV] = v
            for col, q in ((F_HDOP, 8), (F_H, 9), (F_SEP, 11)):
                va, ve = _fld(fa, fe, m, q)
                r, v = _num(b, va, ve)
                ok &= r
                f[s, col] = v
        elif k == RMC:
            va, ve = _fld(fa, fe, m, 2)
            if ve - va > 1 or (ve - va == 1 and b[va] != 65 and b[va] != 86):
                ok = False
            iv[s, I_OK] = 1 if (ve - va == 1 and b[va] == 65) else 0
            va, ve = _fld(fa, fe, m, 9)
            if ve > va:
                good = ve - va == 6
                for i in range(va, ve):
                    if b[i] < 48 or b[i] > 57:
                        good = False
                if good:
                    dd_ = (b[va] - 48) * 10 + b[va + 1] - 48
                    mo = (b[va + 2] - 48) * 10 + b[va + 3] - 48
                    yy = (b[va + 4] - 48) * 10 + b[va + 5] - 48
                    dy = _days(2000 + yy, mo, dd_)
                    good = dy != NO_DAYS
                    iv[s, I_DAYS] = dy
                ok &= good
            for col, q, fac in ((F_SOG, 7, KNOT), (F_COG, 8, 1.0)):
                va, ve = _fld(fa, fe, m, q)
                r, v = _num(b, va, ve)
                ok &= r
                f[s, col] = v * fac
        elif k == ZDA:
            da, de = _fld(fa, fe, m, 2)
            ma, me = _fld(fa, fe, m, 3)
            ya, ye = _fld(fa, fe, m, 4)
            if de > da or me > ma or ye > ya:
                r1, dd_ = _uint(b, da, de, 1, 31, -1)
                r2, mo = _uint(b, ma, me, 1, 12, -1)
                r3, yr = _uint(b, ya, ye, 1980, 2099, -1)
                if r1 and r2 and r3:
                    dy = _days(yr, mo, dd_)
                    iv[s, I_DAYS] = dy
                    ok &= dy != NO_DAYS
                else:
                    ok = False
        else:  # VTG
            for col, q, fac in ((F_COG, 1, 1.0), (F_SOG, 5, KNOT)):
                va, ve = _fld(fa, fe, m, q)
                r, v = _num(b, va, ve)
                ok &= r
                f[s, col] = v * fac
        if not ok:
            status[s] = BAD_FIELD
    return status, kind, f, iv
