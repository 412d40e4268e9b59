"""Streaming splitter of a GNSS byte stream that may interleave NMEA 0183 sentences and UBX frames.

Scans left to right. ``$`` starts an NMEA candidate that must end in LF within
:data:`MAX_NMEA_LEN` bytes, consist of printable ASCII without a further ``$`` or ``*``, and
end ``*hh`` + CR LF (CR optional) with the right XOR checksum; ``B5 62`` starts a UBX candidate whose length
field is ≤ :data:`MAX_UBX_PAYLOAD` and whose Fletcher checksum matches. A failed
candidate is counted (``nmea_bad`` / ``ubx_bad_checksum``) and the scan resumes one byte
later, so a valid message hidden behind garbage is still found. Bytes outside accepted
messages count as skipped; each maximal run of them is one resync. Chunking never
changes the result: a candidate is only decided once all its bytes are there
(:meth:`GnssSplitter.finish` decides the rest, counting cut-off candidates as truncated).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numba
import numpy as np

from daq.nmea import nmea_problem
from daq.nmea_parse import frame_ok
from daq.ubx import ubx_checksum

__all__ = ["MAX_NMEA_LEN", "MAX_UBX_PAYLOAD", "GnssPiece", "GnssSplitter", "GnssStats", "split_gnss",
           "split_gnss_arrays"]

MAX_NMEA_LEN = 128  #: longest accepted sentence incl. ``$`` and CR LF (the standard says 82)
MAX_UBX_PAYLOAD = 8192  #: longest accepted UBX payload, bytes


@dataclass(frozen=True)
class GnssPiece:
    kind: str  #: "nmea" or "ubx"
    data: bytes  #: the complete sentence (with ``$`` … CR LF) or frame (with sync and checksum)
    offset: int  #: byte offset in the stream


@dataclass
class GnssStats:
    nmea: int = 0
    ubx: int = 0
    nmea_bad: int = 0  #: ``$`` … LF candidates with a wrong/missing checksum or non-printable bytes
    ubx_bad_checksum: int = 0  #: complete UBX candidates with a wrong checksum
    ubx_bad_length: int = 0  #: UBX headers announcing more than MAX_UBX_PAYLOAD bytes
    bytes_skipped: int = 0
    resyncs: int = 0
    truncated: int = 0  #: candidates cut off by the end of the stream (finish only)

    def as_dict(self) -> dict[str, int]:
        return {f.name: int(getattr(self, f.name)) for f in fields(self)}


def _nmea_ok(s: bytes) -> bool:
    """s: ``$`` … LF (the checks of :func:`daq.nmea.nmea_problem`)."""
    return nmea_problem(s) is None


class GnssSplitter:
    """``feed(chunk) -> list[GnssPiece]``; counters in :attr:`stats`."""

    def __init__(self) -> None:
        self.stats = GnssStats()
        self._buf = b""
        self._base = 0
        self._in_gap = False

    def _skip(self, n: int) -> None:
        if n > 0:
            self.stats.bytes_skipped += n
            if not self._in_gap:
                self.stats.resyncs += 1
            self._in_gap = True

    def _run(self, final: bool) -> list[GnssPiece]:
        buf = self._buf
        n = len(buf)
        out: list[GnssPiece] = []
        i = 0  # everything before i is decided
        st = self.stats
        d = u = -2  # next '$' / 0xB5 at or after i (-1: none left); searched again only once passed
        while i < n:
            if d != -1 and d < i:
                d = buf.find(b"$", i)
            if u != -1 and u < i:
                u = buf.find(b"\xb5", i)  # absent in a pure NMEA stream: one scan, not one per sentence
            j = min(x for x in (d, u, n) if x >= 0)
            self._skip(j - i)
            i = j
            if i >= n:
                break
            if buf[i] == 0x24:  # '$'
                lf = buf.find(b"\n", i, i + MAX_NMEA_LEN)
                if lf < 0:
                    if n - i < MAX_NMEA_LEN and not final:
                        break  # wait for more
                    if n - i < MAX_NMEA_LEN:
                        st.truncated += 1
                    self._skip(1)
                    i += 1
                    continue
                s = buf[i : lf + 1]
                if _nmea_ok(s):
                    out.append(GnssPiece("nmea", s, self._base + i))
                    st.nmea += 1
                    self._in_gap = False
                    i = lf + 1
                else:
                    st.nmea_bad += 1
                    self._skip(1)
                    i += 1
                continue
            # 0xB5
            if n - i < 6:
                if not final and (n - i < 2 or buf[i + 1] == 0x62):
                    break
                if n - i >= 2 and buf[i + 1] == 0x62:
                    st.truncated += 1
                self._skip(1)
                i += 1
                continue
            if buf[i + 1] != 0x62:
                self._skip(1)
                i += 1
                continue
            ln = int.from_bytes(buf[i + 4 : i + 6], "little")
            if ln > MAX_UBX_PAYLOAD:
                st.ubx_bad_length += 1
                self._skip(1)
                i += 1
                continue
            if n - i < 8 + ln:
                if not final:
                    break
                st.truncated += 1
                self._skip(1)
                i += 1
                continue
            f = buf[i : i + 8 + ln]
            if ubx_checksum(f[2:-2]) == f[-2:]:
                out.append(GnssPiece("ubx", f, self._base + i))
                st.ubx += 1
                self._in_gap = False
                i += 8 + ln
            else:
                st.ubx_bad_checksum += 1
                self._skip(1)
                i += 1
        self._buf = buf[i:]
        self._base += i
        return out

    def feed(self, data: bytes | bytearray | memoryview) -> list[GnssPiece]:
        """Split what ``data`` completes; an undecided tail is kept for the next call."""
        self._buf += bytes(data)
        return self._run(final=False)

    def finish(self) -> list[GnssPiece]:
        """End of stream: decide the kept tail."""
        out = self._run(final=True)
        self._in_gap = False
        return out


@numba.njit(cache=True)
def _split_all(b, max_nmea, max_ubx):  # pragma: no cover - compiled
    """:meth:`GnssSplitter._run` over a whole buffer (final): (kind 0 NMEA / 1 UBX, offset,
    length of each message; the GnssStats counters in field order)."""
    n = b.size
    most = n // 5 + 1  # the shortest message, "$*hh" LF, has 5 bytes
    kind = np.empty(most, np.int8)
    off = np.empty(most, np.int64)
    ln_out = np.empty(most, np.int64)
    m = 0
    nmea = ubx = nmea_bad = ubx_bad_ck = ubx_bad_len = skipped = resyncs = truncated = 0
    in_gap = False
    i = 0
    while i < n:
        c = b[i]
        if c != 0x24 and c != 0xB5:
            skipped += 1
            if not in_gap:
                resyncs += 1
            in_gap = True
            i += 1
            continue
        take = 0
        if c == 0x24:
            lf = -1
            for j in range(i, min(n, i + max_nmea)):
                if b[j] == 10:
                    lf = j
                    break
            if lf < 0:
                if n - i < max_nmea:
                    truncated += 1
            else:
                e = lf - 1 if lf - 1 > i and b[lf - 1] == 13 else lf
                if frame_ok(b, i, e):
                    take = lf + 1 - i
                    nmea += 1
                    kind[m] = 0
                else:
                    nmea_bad += 1
        elif n - i < 6:
            if n - i >= 2 and b[i + 1] == 0x62:
                truncated += 1
        elif b[i + 1] == 0x62:
            ln = np.int64(b[i + 4]) | (np.int64(b[i + 5]) << 8)
            if ln > max_ubx:
                ubx_bad_len += 1
            elif n - i < 8 + ln:
                truncated += 1
            else:
                ca = 0
                cb = 0
                for j in range(i + 2, i + 6 + ln):
                    ca = (ca + b[j]) & 0xFF
                    cb = (cb + ca) & 0xFF
                if ca == b[i + 6 + ln] and cb == b[i + 7 + ln]:
                    take = 8 + ln
                    ubx += 1
                    kind[m] = 1
                else:
                    ubx_bad_ck += 1
        if take:
            off[m] = i
            ln_out[m] = take
            m += 1
            in_gap = False
            i += take
        else:
            skipped += 1
            if not in_gap:
                resyncs += 1
            in_gap = True
            i += 1
    st = np.array([nmea, ubx, nmea_bad, ubx_bad_ck, ubx_bad_len, skipped, resyncs, truncated], np.int64)
    return kind[:m], off[:m], ln_out[:m], st


def _split_clean_nmea(b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, GnssStats] | None:
    """Fast path of :func:`split_gnss_arrays` for a buffer of nothing but well-formed NMEA
    sentences back to back (a render, a clean log): found and checked in bulk; None otherwise."""
    from daq import nmea_parse

    if not len(b) or np.any(b == 0xB5):
        return None
    dollar = np.flatnonzero(b == 0x24)
    lf = np.flatnonzero(b == 0x0A)
    if (len(dollar) == 0 or len(dollar) != len(lf) or dollar[0] != 0 or lf[-1] != len(b) - 1
            or not np.array_equal(dollar[1:], lf[:-1] + 1) or np.any(lf - dollar + 1 > MAX_NMEA_LEN)):
        return None
    end = lf - (b[np.maximum(lf - 1, 0)] == 0x0D)
    status, _, _, _ = nmea_parse.read_sentences(b, dollar, end)
    if np.any(status == nmea_parse.BAD_FRAME):
        return None
    n = len(dollar)
    return np.zeros(n, np.int8), dollar.astype(np.int64), lf + 1 - dollar, GnssStats(nmea=n)


def split_gnss_arrays(data: bytes | bytearray | memoryview | np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, GnssStats]:
    """Whole-buffer split as arrays: (kind int8 — 0 NMEA, 1 UBX —, byte offset, length of each
    message, stats); the messages and counters of :class:`GnssSplitter` fed the whole buffer."""
    b = data if isinstance(data, np.ndarray) else np.frombuffer(bytes(data), np.uint8)
    fast = _split_clean_nmea(b)
    if fast is not None:
        return fast
    kind, off, ln, st = _split_all(b, MAX_NMEA_LEN, MAX_UBX_PAYLOAD)
    return kind, off, ln, GnssStats(*st.tolist())


def split_gnss(data: bytes | bytearray | memoryview) -> tuple[list[GnssPiece], GnssStats]:
    """Whole-buffer split: (pieces, stats)."""
    data = bytes(data)
    kind, off, ln, st = split_gnss_arrays(data)
    names = ("nmea", "ubx")
    pieces = [GnssPiece(names[k], data[a : a + n], a)
              for k, a, n in zip(kind.tolist(), off.tolist(), ln.tolist(), strict=True)]
    return pieces, st
