"""Vectorised parser of the slcan (LAWICEL) receive stream: bytes → numpy frame arrays.

An slcan adapter sends one ASCII line per frame, ending in CR::

    tIIIL<2L hex data>[TTTT]      standard id (3 hex), dlc L (0–8)
    TIIIIIIIIL<2L hex data>[TTTT] extended id (8 hex)
    rIIIL[TTTT] / RIIIIIIIIL[TTTT] remote frames (no data)

    dIIIL<2·len(L) hex>[TTTT]     CAN FD, standard id; L a hex digit, len(L) = 0–8, 12, …, 64 bytes
    DIIIIIIIIL…, bIIIL…, BIIIIIIIIL…  FD extended id; b/B: FD with bit-rate switch

(``TTTT``: optional adapter time stamp in ms, 4 hex, when enabled with ``Z1``.) Other lines —
command replies (empty line, ``z``, ``Z``, ``V…``, BEL for an error) — carry no frame and are
skipped; malformed frame lines are counted (a wrong length, a bad hex digit — also in the time
stamp —, a classic dlc > 8, a
standard id > 0x7FF or an extended id ≥ 2²⁹: nothing accepted here is refused by the writer).

python-can's ``slcan`` interface parses one Message object per line after reading the port one
byte per call: ~36 µs per frame measured on the 2-core VM, 29 % of a core at the 8000 frames/s of a
loaded 1 Mbit/s bus. This parser does whole reads with numpy at well under 1 µs per frame;
python-can's parser is its test oracle, and python-can still opens/configures/closes the adapter.
"""

from __future__ import annotations

import numpy as np

from daq.recording_format import CAN_FD_LENGTHS

_CR, _BEL = 13, 7
_LUT = np.full(256, 255, dtype=np.uint8)
for _i, _c in enumerate(b"0123456789ABCDEF"):
    _LUT[_c] = _i
for _i, _c in enumerate(b"abcdef"):
    _LUT[_c] = 10 + _i
_K_FRAME, _K_EXT, _K_RTR, _K_FD, _K_BRS = 1, 2, 4, 8, 16
_KIND = np.zeros(256, dtype=np.uint8)  # line type letter → frame kind bits (0: no frame line)
for _c, _k in (
    ("t", 0),
    ("T", _K_EXT),
    ("r", _K_RTR),
    ("R", _K_EXT | _K_RTR),
    ("d", _K_FD),
    ("D", _K_EXT | _K_FD),
    ("b", _K_FD | _K_BRS),
    ("B", _K_EXT | _K_FD | _K_BRS),
):
    _KIND[ord(_c)] = _K_FRAME | _k
_FD_LEN = np.array(CAN_FD_LENGTHS, dtype=np.int64)


def parse_slcan(buf: bytes | bytearray) -> tuple[dict[str, np.ndarray], int, int]:
    """Parse every complete line of ``buf``.

    Returns (frames, consumed, malformed): frames has ``arb_id`` uint32, ``dlc`` uint8 (payload
    length in bytes; for classic remote frames the requested dlc), ``data`` (N, 8) uint8 — (N, 64)
    when the lines hold a CAN FD frame — zero beyond the length, ``extended``, ``remote``, ``fd``,
    ``brs`` bool, ``adapter_ms`` int32 (the adapter's time stamp, −1 if absent) and ``end`` int64
    (offset of the line's CR in ``buf``, to find the read that completed it); ``consumed`` bytes up
    to and including the last line end (keep the rest for the next read); ``malformed`` frame lines
    (t/T/r/R/d/D/b/B with a wrong length, a bad hex digit, dlc > 8 or an id out of range).
    """
    a = np.frombuffer(bytes(buf), dtype=np.uint8)
    ends = np.flatnonzero((a == _CR) | (a == _BEL))
    if ends.size == 0:
        return _empty(), 0, 0
    consumed = int(ends[-1]) + 1
    starts = np.empty_like(ends)
    starts[0] = 0
    starts[1:] = ends[:-1] + 1
    lens = ends - starts
    first = np.where(lens > 0, a[np.minimum(starts, consumed - 1)], 0)
    kind = _KIND[first]
    cand = kind > 0
    s = starts[cand]
    k_c = kind[cand]
    e = (k_c & _K_EXT) != 0
    remote = (k_c & _K_RTR) != 0
    fd = (k_c & _K_FD) != 0
    brs = (k_c & _K_BRS) != 0
    ln = lens[cand]
    width = 64 if fd.any() else 8
    p = np.concatenate([a[:consumed], np.zeros(2 * width + 16, np.uint8)])
    nib = _LUT[p]
    idlen = np.where(e, 8, 3)
    # identifier: up to 8 nibbles after the type letter
    j = np.arange(8)
    id_pos = s[:, None] + 1 + j[None, :]
    id_nib = nib[id_pos].astype(np.uint32)
    use = j[None, :] < idlen[:, None]
    bad = np.any(use & (id_nib > 15), axis=1)
    shift = (idlen[:, None] - 1 - j[None, :]) * 4
    arb = np.where(use, id_nib << np.where(use, shift, 0).astype(np.uint32), 0).sum(axis=1, dtype=np.uint64)
    bad |= arb > np.where(e, (1 << 29) - 1, 0x7FF)
    code = nib[s + 1 + idlen].astype(np.int64)
    bad |= (code > 15) | (~fd & (code > 8))
    code = np.where(bad, 0, code)
    dlc = np.where(fd, _FD_LEN[np.minimum(code, 15)], code)
    nd = np.where(remote, 0, dlc)
    body = 2 + idlen + 2 * nd  # type letter + id + dlc digit + data hex
    has_ts = ln == body + 4
    bad |= ~((ln == body) | has_ts)
    # data: width bytes × 2 nibbles after the dlc digit
    k = np.arange(2 * width)
    d_pos = (s + 2 + idlen)[:, None] + k[None, :]
    d_nib = nib[d_pos]
    d_use = k[None, :] < 2 * nd[:, None]
    bad |= np.any(d_use & (d_nib > 15), axis=1)
    d_nib = np.where(d_use, d_nib, 0)
    data = ((d_nib[:, 0::2] << 4) | d_nib[:, 1::2]).astype(np.uint8)
    ts_pos = (s + 2 + idlen + 2 * nd)[:, None] + np.arange(4)[None, :]
    ts_nib = nib[ts_pos].astype(np.int32)
    ts_ok = has_ts & np.all(ts_nib <= 15, axis=1)
    bad |= has_ts & ~ts_ok  # a time stamp with a non-hex character is a malformed line too
    ts = np.where(ts_ok, (ts_nib << np.array([12, 8, 4, 0], np.int32)).sum(axis=1), -1).astype(np.int32)
    ok = ~bad
    frames = {
        "arb_id": arb[ok].astype(np.uint32),
        "dlc": dlc[ok].astype(np.uint8),
        "data": data[ok],
        "extended": e[ok],
        "remote": remote[ok],
        "fd": fd[ok],
        "brs": brs[ok],
        "adapter_ms": ts[ok],
        "end": ends[cand][ok].astype(np.int64),
    }
    return frames, consumed, int(bad.sum())


def _empty() -> dict[str, np.ndarray]:
    return {
        "arb_id": np.zeros(0, np.uint32),
        "dlc": np.zeros(0, np.uint8),
        "data": np.zeros((0, 8), np.uint8),
        "extended": np.zeros(0, bool),
        "remote": np.zeros(0, bool),
        "fd": np.zeros(0, bool),
        "brs": np.zeros(0, bool),
        "adapter_ms": np.zeros(0, np.int32),
        "end": np.zeros(0, np.int64),
    }
