"""HG1700-style asynchronous serial codec (HG4930 0x01/0x02 layout, protocols.md §1.1).

Wire format: every message starts with the IMU address 0x0E and a message ID; all fields
are little-endian; the last u16 is the plain 16-bit sum of all preceding LE u16 words.

- 0x01 control, 20 B: rate X/Y/Z i16, accel X/Y/Z i16, status 1, status 2A/2B, checksum.
- 0x02 inertial, 44 B: the same 16 B of control data, then Δθ X/Y/Z i32, Δv X/Y/Z i32, checksum.

Slots run at 600 Hz; slot k carries an inertial message when ``k % 6 == 5`` (five control
messages, then one inertial: 100 Hz). Status word 1 bits 0–1 are a rolling counter
(``k % 4``); bits 2–3 the BIT mode (0 power-up BIT, 1 continuous BIT). Status word 2 is
multiplexed: even slots send 2A (bit 15 = 0: software version, health bits), odd slots
2B (bit 15 = 1: accelerometer temperature in bits 0–7, the same health bits).

Power-up pattern: until power-up BIT completes the IMU sends 0x5555 in every rate/accel
field and 0x55555555 in every Δθ/Δv field, with status 2 bit 9 (start-data) set.
:meth:`Hg1700Encoder.powerup` emits that pattern (BIT mode 0) so a replay can mimic
start-up; the decoder returns such frames but flags them (``ImuFrames.powerup``) and
reports their SI values as NaN; they are also counted in ``DecodeStats.powerup_frames``.

Everything is in the IMU's native axes; the body mapping lives in the profile
(:mod:`daq.imu_profile`). Decoding finds candidate headers and verifies checksums with
vectorised numpy; the only loop (choosing non-overlapping frames among the candidates,
greedily left to right like a byte-wise parser) is numba-compiled and runs over
candidates, not bytes. Encoding quantises with numpy and writes the bytes in one
numba-compiled pass (a numpy word grid cost ~2x more per hour of frames).

Rates and accelerations are rounded to the nearest LSB; Δθ/Δv are quantised with residual
carry (:func:`daq.imu_profile.quantize_with_carry`) unless ``carry=False``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field, fields

import numba
import numpy as np

from daq.imu_profile import CONTROL_BYTES, INERTIAL_BYTES, ImuProfile, get_profile, quantize_with_carry
from nav.exceptions import HilnavError

__all__ = [
    "ADDRESS",
    "CONTROL_LEN",
    "INERTIAL_LEN",
    "MSG_CONTROL",
    "MSG_INERTIAL",
    "POWERUP_WORD",
    "DecodeStats",
    "Hg1700Decoder",
    "Hg1700Encoder",
    "ImuFrames",
    "decode_buffer",
    "encode_counts",
    "encode_frames",
    "inertial_mask",
    "n_inertial",
    "quantize_with_carry",
]

ADDRESS = 0x0E
MSG_CONTROL = 0x01
MSG_INERTIAL = 0x02
CONTROL_LEN = CONTROL_BYTES  # the message lengths live with the profile (its line-rate check uses them)
INERTIAL_LEN = INERTIAL_BYTES
SLOTS_PER_CYCLE = 6
CYCLE_LEN = 5 * CONTROL_LEN + INERTIAL_LEN  # 144 B per 10 ms
POWERUP_WORD = 0x5555
STATUS1_CBIT = 0x0004  #: status 1 BIT mode = continuous BIT
STATUS2_START_DATA = 0x0200  #: status 2 bit 9: 0x5555 start-up data is being sent
STATUS2_B = 0x8000  #: status 2 bit 15: word is 2B (temperature) rather than 2A


def n_inertial(first_slot: int, n: int) -> int:
    """Number of inertial slots among first_slot … first_slot+n−1."""
    return (first_slot + n) // SLOTS_PER_CYCLE - first_slot // SLOTS_PER_CYCLE


def inertial_mask(first_slot: int, n: int) -> np.ndarray:
    """Boolean (n,): which of slots first_slot … first_slot+n−1 carry an inertial 0x02 message."""
    k = np.arange(first_slot, first_slot + n, dtype=np.int64)
    return k % SLOTS_PER_CYCLE == SLOTS_PER_CYCLE - 1


# ----------------------------------------------------------------------------------- encoder


def _as_counts(x: np.ndarray, lo: int, hi: int, name: str, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(x)
    if a.shape != shape:
        raise HilnavError(f"{name}: expected shape {shape}, got {a.shape}")
    if a.dtype.kind not in "iu":
        if a.size and not np.all(np.isfinite(a) & (a == np.rint(a))):
            raise HilnavError(f"{name}: counts must be integers")
        a = a.astype(np.int64)
    if a.size and (a.min() < lo or a.max() > hi):
        bad = (a < lo) | (a > hi)
        if np.any(bad):
            i = int(np.flatnonzero(bad.reshape(len(a), -1).any(axis=1))[0])
            raise HilnavError(f"{name}[{i}]: {a[i].tolist()} counts outside the field range [{lo}, {hi}]")
    return a


def _broadcast_u16(x: np.ndarray | int, n: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.int64)
    if a.ndim == 0:
        a = np.full(n, int(a), dtype=np.int64)
    if a.shape != (n,):
        raise HilnavError(f"{name}: expected a scalar or shape ({n},), got {a.shape}")
    if np.any((a < 0) | (a > 0xFFFF)):
        raise HilnavError(f"{name}: status words must be in [0, 0xFFFF]")
    return a


def encode_counts(
    rate_counts: np.ndarray,
    accel_counts: np.ndarray,
    dtheta_counts: np.ndarray,
    dv_counts: np.ndarray,
    status1: np.ndarray | int,
    status2: np.ndarray | int,
    first_slot: int = 0,
) -> tuple[bytes, np.ndarray]:
    """Pack integer LSB counts into the wire stream.

    ``rate_counts``, ``accel_counts``: (N, 3) i16 range, one row per slot; ``dtheta_counts``,
    ``dv_counts``: (M, 3) i32 range, one row per inertial slot (M = n_inertial(first_slot, N));
    ``status1``, ``status2``: complete status words (scalar or (N,)), written verbatim.
    Returns (bytes, int64 byte offsets of each slot's message), in wire order.
    """
    if first_slot < 0:
        raise HilnavError(f"first_slot: must be >= 0, got {first_slot}")
    rate_counts = np.asarray(rate_counts)
    n = len(rate_counts)
    m = n_inertial(first_slot, n)
    i16 = (-32768, 32767)
    i32 = (-(2**31), 2**31 - 1)
    rc = _as_counts(rate_counts, *i16, "rate_counts", (n, 3))
    ac = _as_counts(accel_counts, *i16, "accel_counts", (n, 3))
    dth = _as_counts(dtheta_counts, *i32, "dtheta_counts", (m, 3))
    dvc = _as_counts(dv_counts, *i32, "dv_counts", (m, 3))
    s1 = _broadcast_u16(status1, n, "status1")
    s2 = _broadcast_u16(status2, n, "status2")
    if n == 0:
        return b"", np.zeros(0, dtype=np.int64)
    out = np.empty(n * CONTROL_LEN + m * (INERTIAL_LEN - CONTROL_LEN), dtype=np.uint8)
    offsets = np.empty(n, dtype=np.int64)
    _pack(
        rc.astype(np.int64, copy=False),
        ac.astype(np.int64, copy=False),
        dth.astype(np.int64, copy=False),
        dvc.astype(np.int64, copy=False),
        s1,
        s2,
        first_slot,
        out,
        offsets,
    )
    return out.tobytes(), offsets


@numba.njit(cache=True)
def _put16(out, p, w):  # pragma: no cover - compiled
    out[p] = w & 0xFF
    out[p + 1] = (w >> 8) & 0xFF
    return w


@numba.njit(cache=True)
def _pack(rc, ac, dth, dvc, s1, s2, first_slot, out, offs):  # pragma: no cover - compiled
    """One pass over the slots writing each message and its 16-bit word-sum checksum."""
    pos = 0
    j = 0
    for i in range(rc.shape[0]):
        offs[i] = pos
        iner = (first_slot + i) % 6 == 5
        w0 = ADDRESS | ((MSG_INERTIAL if iner else MSG_CONTROL) << 8)
        csum = _put16(out, pos, w0)
        p = pos + 2
        for a in range(3):
            csum += _put16(out, p, rc[i, a] & 0xFFFF)
            p += 2
        for a in range(3):
            csum += _put16(out, p, ac[i, a] & 0xFFFF)
            p += 2
        csum += _put16(out, p, s1[i] & 0xFFFF)
        csum += _put16(out, p + 2, s2[i] & 0xFFFF)
        p += 4
        if iner:
            for a in range(6):
                v = (dth[j, a] if a < 3 else dvc[j, a - 3]) & 0xFFFFFFFF
                csum += _put16(out, p, v & 0xFFFF)
                csum += _put16(out, p + 2, v >> 16)
                p += 4
            j += 1
        _put16(out, p, csum & 0xFFFF)
        pos = p + 2


@numba.njit(cache=True)
def _count(x, lsb, lo, hi):  # pragma: no cover - compiled
    """(round(x/lsb), ok): ok False when x is non-finite or the count is outside [lo, hi]."""
    q = np.rint(x / lsb)
    if not (q >= lo and q <= hi):  # NaN fails too
        return 0, False
    return int(q), True


@numba.njit(cache=True)
def _carry_counts(x, lsb, res, axis, out):  # pragma: no cover - compiled
    """`quantize_with_carry` of column ``axis`` of x (M, 3) into out (M, 3) int64, residual
    res[axis] in/out, operation for operation (same bits); False on a non-finite or i32 overflow."""
    m = x.shape[0]
    r0 = res[axis]
    cs = 0.0  # the running sum of the fractional parts (np.cumsum)
    prev = 0.0
    fs = r0
    rs = 0.0
    for i in range(m):
        y = x[i, axis] / lsb
        if not (abs(y) <= 4.0e9):  # non-finite or far outside the i32 field
            return False
        fl = np.floor(y)
        f = y - fl
        cs = f if i == 0 else cs + f
        fs = r0 + cs
        rs = np.rint(fs)
        v = int(fl) + int(rs - prev)
        if v < -2147483648 or v > 2147483647:
            return False
        out[i, axis] = v
        prev = rs
    if m:
        res[axis] = fs - rs
    return True


@numba.njit(cache=True)
def _encode_si(rate, accel, dth, dv, lsb_r, lsb_a, lsb_t, lsb_v, carry, res, status1, s2a, s2b, first_slot,
               out, offs):  # pragma: no cover - compiled
    """SI values → wire bytes in one pass: rates/accelerations rounded to the LSB, Δθ/Δv with
    carry (res (2, 3) in/out) or rounded, status 1 counter = slot % 4, status 2A/2B by slot
    parity, written as `_pack` writes them; False (nothing valid written, res unchanged) when a
    value is non-finite or outside its field."""
    n = rate.shape[0]
    m = dth.shape[0]
    tc = np.empty((m, 3), dtype=np.int64)
    vc = np.empty((m, 3), dtype=np.int64)
    r = res.copy()
    for a in range(3):
        if carry:
            if not (_carry_counts(dth, lsb_t, r[0], a, tc) and _carry_counts(dv, lsb_v, r[1], a, vc)):
                return False
        else:
            for i in range(m):
                v, ok = _count(dth[i, a], lsb_t, -2147483648.0, 2147483647.0)
                w, ok2 = _count(dv[i, a], lsb_v, -2147483648.0, 2147483647.0)
                if not (ok and ok2):
                    return False
                tc[i, a] = v
                vc[i, a] = w
    o16 = out.view(np.uint16)  # every message and word starts on an even byte: write words (LE host)
    pos = 0
    j = 0
    for i in range(n):
        offs[i] = pos
        k = first_slot + i
        iner = k % 6 == 5
        w = pos >> 1
        csum = ADDRESS | ((MSG_INERTIAL if iner else MSG_CONTROL) << 8)
        o16[w] = csum
        for a in range(3):
            v, ok = _count(rate[i, a], lsb_r, -32768.0, 32767.0)
            if not ok:
                return False
            v &= 0xFFFF
            o16[w + 1 + a] = v
            csum += v
        for a in range(3):
            v, ok = _count(accel[i, a], lsb_a, -32768.0, 32767.0)
            if not ok:
                return False
            v &= 0xFFFF
            o16[w + 4 + a] = v
            csum += v
        v = ((status1 & 0xFFFC) | (k & 3)) & 0xFFFF
        o16[w + 7] = v
        csum += v
        v = (s2a if k % 2 == 0 else s2b | STATUS2_B) & 0xFFFF
        o16[w + 8] = v
        csum += v
        w += 9
        if iner:
            for a in range(6):
                v = (tc[j, a] if a < 3 else vc[j, a - 3]) & 0xFFFFFFFF
                o16[w] = v & 0xFFFF
                o16[w + 1] = v >> 16
                csum += (v & 0xFFFF) + (v >> 16)
                w += 2
            j += 1
        o16[w] = csum & 0xFFFF
        pos = (w + 1) << 1
    res[0, 0], res[0, 1], res[0, 2] = r[0, 0], r[0, 1], r[0, 2]
    res[1, 0], res[1, 1], res[1, 2] = r[1, 0], r[1, 1], r[1, 2]
    return True


def _round_counts(x: np.ndarray, lsb: float, name: str) -> np.ndarray:
    y = np.asarray(x, dtype=np.float64)
    if y.size and not np.all(np.isfinite(y)):
        i = int(np.flatnonzero(~np.isfinite(y).reshape(len(y), -1).all(axis=1))[0])
        raise HilnavError(f"{name}[{i}]: non-finite value")
    return np.rint(y / lsb).astype(np.int64)


@dataclass
class Hg1700Encoder:
    """Chunked encoder: SI arrays in native axes → wire bytes, keeping slot index and Δθ/Δv residuals.

    Encoding a long series in blocks gives exactly the bytes of one call.
    ``status1`` holds the flag bits (2–15) of status word 1 (the counter bits 0–1 are set
    from the slot index); ``status2a`` / ``status2b`` the low 15 bits of status words 2A/2B.
    """

    profile: ImuProfile | str = "hg1700-ag58"
    first_slot: int = 0
    carry: bool = True
    status1: int = STATUS1_CBIT
    status2a: int = 0x0001  #: software version 1, all health bits OK
    status2b: int = 25  #: accelerometer temperature 25 °C
    residual: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))

    def __post_init__(self) -> None:
        self.profile = get_profile(self.profile)
        self.next_slot = int(self.first_slot)

    def _status(
        self, n: int, s1: np.ndarray | int | None, s2a: int | None, s2b: int | None, startup: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        k = np.arange(self.next_slot, self.next_slot + n, dtype=np.int64)
        s1v = np.asarray(self.status1 if s1 is None else s1, dtype=np.int64)
        s1w = (s1v & 0xFFFC) | (k & 3)
        a = (self.status2a if s2a is None else s2a) & 0x7FFF
        b = (self.status2b if s2b is None else s2b) & 0x7FFF
        if startup:
            a, b = a | STATUS2_START_DATA, b | STATUS2_START_DATA
        s2w = np.where(k % 2 == 0, a, b | STATUS2_B)
        return s1w, s2w

    def encode(
        self,
        rate_rps: np.ndarray,
        accel_mps2: np.ndarray,
        dtheta_rad: np.ndarray,
        dv_mps: np.ndarray,
        *,
        status1: np.ndarray | int | None = None,
    ) -> tuple[bytes, np.ndarray]:
        """Encode the next N slots.

        ``rate_rps`` (N, 3) rad/s and ``accel_mps2`` (N, 3) m/s² per 600 Hz slot (rounded to
        the LSB); ``dtheta_rad`` (M, 3) rad and ``dv_mps`` (M, 3) m/s per inertial slot among
        them (increments over the 10 ms frame; quantised with carry unless ``carry=False``,
        then rounded). Returns (bytes, int64 offsets of each slot relative to this block).
        """
        p = self.profile
        assert isinstance(p, ImuProfile)
        rate = np.asarray(rate_rps, dtype=np.float64)
        n = len(rate)
        m = n_inertial(self.next_slot, n)
        for nm, a, rows in (
            ("rate_rps", rate, n),
            ("accel_mps2", accel_mps2, n),
            ("dtheta_rad", dtheta_rad, m),
            ("dv_mps", dv_mps, m),
        ):
            if np.shape(a) != (rows, 3):
                raise HilnavError(
                    f"{nm}: expected shape ({rows}, 3) for slots {self.next_slot}.."
                    f"{self.next_slot + n - 1}, got {np.shape(a)}"
                )
        if status1 is None:  # the usual case: one compiled pass (the numpy path below is its oracle)
            fast = self._encode_fused(rate, accel_mps2, dtheta_rad, dv_mps, n, m)
            if fast is not None:
                return fast
        rc = _round_counts(rate, p.rate_lsb_rad_s, "rate_rps")
        ac = _round_counts(accel_mps2, p.accel_lsb_mps2, "accel_mps2")
        if self.carry:
            dth, r0 = quantize_with_carry(dtheta_rad, p.dtheta_lsb_rad, self.residual[0])
            dvc, r1 = quantize_with_carry(dv_mps, p.dv_lsb_mps, self.residual[1])
        else:
            dth = _round_counts(dtheta_rad, p.dtheta_lsb_rad, "dtheta_rad")
            dvc = _round_counts(dv_mps, p.dv_lsb_mps, "dv_mps")
            r0, r1 = self.residual
        s1, s2 = self._status(n, status1, None, None, startup=False)
        out = encode_counts(rc, ac, dth, dvc, s1, s2, self.next_slot)
        self.residual = np.stack([r0, r1])
        self.next_slot += n
        return out

    def _encode_fused(self, rate: np.ndarray, accel: np.ndarray, dtheta: np.ndarray, dv: np.ndarray,
                      n: int, m: int) -> tuple[bytes, np.ndarray] | None:
        """`encode` in one compiled pass over the slots (rounding, carry, status words, packing),
        ~4x faster than the numpy steps and bit-identical to them (tests/test_hg1700.py); None
        when a value is non-finite or outside its field (the numpy path then names it)."""
        p = self.profile
        assert isinstance(p, ImuProfile)
        if n == 0 or sys.byteorder != "little":  # the pass writes native 16-bit words
            return None
        out = np.empty(n * CONTROL_LEN + m * (INERTIAL_LEN - CONTROL_LEN), dtype=np.uint8)
        offsets = np.empty(n, dtype=np.int64)
        res = np.array(self.residual, dtype=np.float64).reshape(2, 3)
        c = np.ascontiguousarray
        ok = _encode_si(
            c(rate, dtype=np.float64), c(accel, dtype=np.float64), c(dtheta, dtype=np.float64),
            c(dv, dtype=np.float64), p.rate_lsb_rad_s, p.accel_lsb_mps2, p.dtheta_lsb_rad, p.dv_lsb_mps,
            self.carry, res, int(self.status1), int(self.status2a) & 0x7FFF, int(self.status2b) & 0x7FFF,
            self.next_slot, out, offsets,
        )  # fmt: skip
        if not ok:
            return None
        self.residual = res
        self.next_slot += n
        return out.tobytes(), offsets

    def powerup(self, n: int) -> tuple[bytes, np.ndarray]:
        """The next n slots as the power-up pattern (0x5555 / 0x55555555, BIT mode 0, start-data bit)."""
        m = n_inertial(self.next_slot, n)
        s1, s2 = self._status(n, int(self.status1) & ~0x000C, None, None, startup=True)
        w = np.full((n, 3), POWERUP_WORD, dtype=np.int64)
        big = np.full((m, 3), 0x55555555, dtype=np.int64)
        out = encode_counts(w, w, big, big, s1, s2, self.next_slot)
        self.next_slot += n
        return out


def encode_frames(
    rate_rps: np.ndarray,
    accel_mps2: np.ndarray,
    dtheta_rad: np.ndarray,
    dv_mps: np.ndarray,
    *,
    profile: ImuProfile | str = "hg1700-ag58",
    first_slot: int = 0,
    carry: bool = True,
) -> tuple[bytes, np.ndarray]:
    """One-shot :meth:`Hg1700Encoder.encode` (SI, native axes → bytes + int64 slot offsets)."""
    enc = Hg1700Encoder(profile, first_slot=first_slot, carry=carry)
    return enc.encode(rate_rps, accel_mps2, dtheta_rad, dv_mps)


# ----------------------------------------------------------------------------------- decoder


@dataclass
class DecodeStats:
    """Counters of one decode (or accumulated over a stream)."""

    frames: int = 0  #: accepted messages (control + inertial)
    control_frames: int = 0
    inertial_frames: int = 0
    powerup_frames: int = 0  #: accepted messages with status 2 bit 9 (start-data) set
    checksum_errors: int = 0  #: complete headers (0x0E 01|02) outside accepted frames, bad checksum
    resyncs: int = 0  #: runs of skipped bytes (sync lost, then regained or stream ended)
    bytes_skipped: int = 0  #: bytes not belonging to any accepted frame
    truncated: int = 0  #: candidate headers cut off by the end of the data (decode_buffer / finish only)
    counter_gaps: int = 0  #: breaks in the 2-bit rolling counter between consecutive accepted frames

    def __iadd__(self, other: DecodeStats) -> DecodeStats:
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))
        return self

    def as_dict(self) -> dict[str, int]:
        return {f.name: int(getattr(self, f.name)) for f in fields(self)}


_RAW_FIELDS = (
    "offset",
    "msg_id",
    "rate_counts",
    "accel_counts",
    "status1",
    "status2",
    "dtheta_counts",
    "dv_counts",
)


@dataclass
class ImuFrames:
    """Decoded messages, one row each (native axes). Raw counts plus SI views via the profile.

    ``offset``: byte offset of each message in the buffer (or in the whole stream, for the
    streaming decoder); Δθ/Δv counts are 0 on control messages, their SI views NaN.
    """

    profile: ImuProfile
    offset: np.ndarray  # int64 (N,)
    msg_id: np.ndarray  # uint8 (N,)
    rate_counts: np.ndarray  # int16 (N, 3)
    accel_counts: np.ndarray  # int16 (N, 3)
    status1: np.ndarray  # uint16 (N,)
    status2: np.ndarray  # uint16 (N,)
    dtheta_counts: np.ndarray  # int32 (N, 3)
    dv_counts: np.ndarray  # int32 (N, 3)

    def __len__(self) -> int:
        return len(self.offset)

    @classmethod
    def empty(cls, profile: ImuProfile) -> ImuFrames:
        z3 = np.zeros((0, 3))
        return cls(
            profile,
            np.zeros(0, np.int64),
            np.zeros(0, np.uint8),
            z3.astype(np.int16),
            z3.astype(np.int16),
            np.zeros(0, np.uint16),
            np.zeros(0, np.uint16),
            z3.astype(np.int32),
            z3.astype(np.int32),
        )

    @classmethod
    def concat(cls, parts: list[ImuFrames], profile: ImuProfile) -> ImuFrames:
        if not parts:
            return cls.empty(profile)
        return cls(profile, *(np.concatenate([getattr(p, f) for p in parts]) for f in _RAW_FIELDS))

    @property
    def is_inertial(self) -> np.ndarray:
        return self.msg_id == MSG_INERTIAL

    @property
    def powerup(self) -> np.ndarray:
        return (self.status2 & STATUS2_START_DATA) != 0

    @property
    def counter(self) -> np.ndarray:
        return (self.status1 & 3).astype(np.uint8)

    def _si(self, counts: np.ndarray, lsb: float, valid: np.ndarray) -> np.ndarray:
        out = counts.astype(np.float64) * lsb
        out[~valid] = np.nan
        return out

    @property
    def rate_rps(self) -> np.ndarray:
        """Angular rate, rad/s (N, 3), NaN on power-up frames."""
        return self._si(self.rate_counts, self.profile.rate_lsb_rad_s, ~self.powerup)

    @property
    def accel_mps2(self) -> np.ndarray:
        """Acceleration, m/s² (N, 3), NaN on power-up frames."""
        return self._si(self.accel_counts, self.profile.accel_lsb_mps2, ~self.powerup)

    @property
    def dtheta_rad(self) -> np.ndarray:
        """Delta angle over the 10 ms frame, rad (N, 3); NaN on control and power-up frames."""
        return self._si(self.dtheta_counts, self.profile.dtheta_lsb_rad, self.is_inertial & ~self.powerup)

    @property
    def dv_mps(self) -> np.ndarray:
        """Delta velocity over the 10 ms frame, m/s (N, 3); NaN on control and power-up frames."""
        return self._si(self.dv_counts, self.profile.dv_lsb_mps, self.is_inertial & ~self.powerup)

    def to_body(self, native: np.ndarray) -> np.ndarray:
        """Native-axis vectors (..., 3), e.g. ``self.rate_rps``, → body frame by the profile's axis map."""
        return self.profile.axes.to_body(native)

    def to_dict(self) -> dict[str, np.ndarray]:
        """Raw fields plus SI arrays, names carrying units."""
        d = {f: getattr(self, f) for f in _RAW_FIELDS}
        d.update(
            rate_rps=self.rate_rps,
            accel_mps2=self.accel_mps2,
            dtheta_rad=self.dtheta_rad,
            dv_mps=self.dv_mps,
            counter=self.counter,
            powerup=self.powerup,
        )
        return d


@numba.njit(cache=True)
def _scan(b, final, in_gap, address, control_id, control_len, inertial_id, inertial_len):  # pragma: no cover
    """Greedy left-to-right scan for messages: a header (``address``, message id) whose 16-bit word
    sum checks is taken and the scan resumes after it; a header whose checksum fails is skipped
    byte by byte. One pass, the checksums computed only where the scan looks.

    Returns (accepted positions, their ids, checksum errors, bytes skipped, resyncs, truncated,
    stop, in_gap): bytes before ``stop`` are decided; the rest must wait for more data (a message
    cut off at the end, unless ``final``, where it counts as truncated).
    """
    n = b.size
    acc = np.empty(n // control_len + 1, np.int64)
    ids = np.empty(n // control_len + 1, np.uint8)
    na = 0
    cks = 0
    skipped = 0
    resyncs = 0
    truncated = 0
    end = 0
    stop = n
    p = 0
    while p < n:
        if b[p] != address:
            p += 1
            continue
        ln = 0
        mid = 0
        if p + 1 < n:
            mid = b[p + 1]
            if mid == control_id:
                ln = control_len
            elif mid == inertial_id:
                ln = inertial_len
            else:
                p += 1
                continue
        if ln == 0 or p + ln > n:
            if final:
                truncated += 1
                p += 1
                continue
            stop = p
            break
        nw = ln // 2
        sm = 0
        for k in range(nw - 1):
            sm += np.int64(b[p + 2 * k]) | (np.int64(b[p + 2 * k + 1]) << 8)
        last = np.int64(b[p + ln - 2]) | (np.int64(b[p + ln - 1]) << 8)
        if (sm & 0xFFFF) != last:
            cks += 1
            p += 1
            continue
        if p > end:
            skipped += p - end
            if not in_gap:
                resyncs += 1
        in_gap = False
        acc[na] = p
        ids[na] = mid
        na += 1
        end = p + ln
        p = end
    if stop > end:
        skipped += stop - end
        if not in_gap:
            resyncs += 1
        in_gap = True
    return acc[:na], ids[:na], cks, skipped, resyncs, truncated, stop, in_gap


@numba.njit(cache=True)
def _i16(b, p):  # pragma: no cover - compiled
    v = np.int64(b[p]) | (np.int64(b[p + 1]) << 8)
    return v - 65536 if v >= 32768 else v


@numba.njit(cache=True)
def _gather_kernel(b, pos, ids, rate, accel, st1, st2, dth, dv, inertial_id):  # pragma: no cover - compiled
    """Fields of each message at ``pos`` (little-endian): 3 rate + 3 accel int16 at byte 2, the
    two status words at 14 and 16; on inertial messages 6 int32 (Δθ, Δv) at byte 18."""
    for i in range(pos.size):
        p = pos[i]
        for a in range(3):
            rate[i, a] = _i16(b, p + 2 + 2 * a)
            accel[i, a] = _i16(b, p + 8 + 2 * a)
        st1[i] = np.int64(b[p + 14]) | (np.int64(b[p + 15]) << 8)
        st2[i] = np.int64(b[p + 16]) | (np.int64(b[p + 17]) << 8)
        if ids[i] == inertial_id:
            for a in range(6):
                q = p + 18 + 4 * a
                v = (np.int64(b[q]) | (np.int64(b[q + 1]) << 8) | (np.int64(b[q + 2]) << 16)
                     | (np.int64(b[q + 3]) << 24))
                if v >= 2147483648:
                    v -= 4294967296
                if a < 3:
                    dth[i, a] = v
                else:
                    dv[i, a - 3] = v


def _gather_frames(b: np.ndarray, pos: np.ndarray, ids: np.ndarray, base: int, prof: ImuProfile) -> ImuFrames:
    n = len(pos)
    fr = ImuFrames(
        prof,
        pos.astype(np.int64) + base,
        ids.astype(np.uint8),
        np.empty((n, 3), np.int16),
        np.empty((n, 3), np.int16),
        np.empty(n, np.uint16),
        np.empty(n, np.uint16),
        np.zeros((n, 3), np.int32),
        np.zeros((n, 3), np.int32),
    )
    if n:
        _gather_kernel(b, np.ascontiguousarray(pos, np.int64), fr.msg_id, fr.rate_counts, fr.accel_counts,
                       fr.status1, fr.status2, fr.dtheta_counts, fr.dv_counts, MSG_INERTIAL)
    return fr


def _decode(
    data: bytes | bytearray | memoryview | np.ndarray, final: bool, in_gap: bool, base: int, prof: ImuProfile
) -> tuple[ImuFrames, DecodeStats, int, bool]:
    if isinstance(data, np.ndarray):
        b = data.astype(np.uint8, copy=False)
    else:
        b = np.frombuffer(data, dtype=np.uint8)
    n = len(b)
    if n == 0:
        return ImuFrames.empty(prof), DecodeStats(), 0, in_gap
    acc, ids, cks, skipped, resyncs, trunc, stop, in_gap = _scan(
        b, final, in_gap, ADDRESS, MSG_CONTROL, CONTROL_LEN, MSG_INERTIAL, INERTIAL_LEN
    )
    frames = _gather_frames(b, acc, ids, base, prof)
    st = DecodeStats(
        frames=len(acc),
        control_frames=int(np.count_nonzero(frames.msg_id == MSG_CONTROL)),
        inertial_frames=int(np.count_nonzero(frames.msg_id == MSG_INERTIAL)),
        powerup_frames=int(np.count_nonzero(frames.powerup)),
        checksum_errors=int(cks),
        resyncs=int(resyncs),
        bytes_skipped=int(skipped),
        truncated=int(trunc),
    )
    return frames, st, int(stop), bool(in_gap)


def _counter_gaps(counter: np.ndarray, prev: int | None) -> int:
    c = counter.astype(np.int64)
    if prev is not None and len(c):
        c = np.concatenate([[prev], c])
    return int(np.count_nonzero((np.diff(c) & 3) != 1))  # & 3 is the non-negative residue mod 4


def decode_buffer(
    data: bytes | bytearray | memoryview | np.ndarray, profile: ImuProfile | str = "hg1700-ag58"
) -> tuple[ImuFrames, DecodeStats]:
    """Decode a complete buffer: every intact message, plus counters (a cut-off tail counts as truncated)."""
    prof = get_profile(profile)
    frames, st, _, _ = _decode(data, True, False, 0, prof)
    st.counter_gaps = _counter_gaps(frames.counter, None)
    return frames, st


class Hg1700Decoder:
    """Streaming decoder: ``feed(chunk) -> ImuFrames`` for the messages completed by the chunk.

    Split points never matter: feeding any chunking of a stream and then :meth:`finish`
    gives the frames and counters of :func:`decode_buffer` on the whole stream. Counters
    accumulate in :attr:`stats`; frame offsets count from the start of the stream.
    """

    def __init__(self, profile: ImuProfile | str = "hg1700-ag58") -> None:
        self.profile = get_profile(profile)
        self.stats = DecodeStats()
        self._buf = b""
        self._base = 0  # stream offset of self._buf[0]
        self._in_gap = False
        self._last_counter: int | None = None

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a message."""
        return len(self._buf)

    def _run(self, data: bytes, final: bool) -> ImuFrames:
        buf = self._buf + bytes(data) if self._buf else bytes(data)
        frames, st, stop, self._in_gap = _decode(buf, final, self._in_gap, self._base, self.profile)
        if final:
            stop = len(buf)
        st.counter_gaps = _counter_gaps(frames.counter, self._last_counter)
        if len(frames):
            self._last_counter = int(frames.counter[-1])
        self._buf = buf[stop:]
        self._base += stop
        self.stats += st
        return frames

    def feed(self, data: bytes | bytearray | memoryview) -> ImuFrames:
        """Decode what ``data`` completes; keeps an incomplete tail (< 44 B) for the next call."""
        return self._run(bytes(data), final=False)

    def finish(self) -> ImuFrames:
        """End of stream: decide the held-back tail (counted as truncated/skipped)."""
        frames = self._run(b"", final=True)
        self._in_gap = False
        return frames
