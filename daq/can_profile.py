"""CAN profile of the HG1700-style IMU: DBC-described frames, packed and unpacked in bulk with numpy.

The DBC (built-in ``daq/data/hg1700.dbc``, or the user's own) is loaded and validated with
cantools; cantools' per-frame ``encode`` (≈ 8.5 µs) is too slow for 1.44 M frames/h, so
:class:`MessagePacker` re-implements the bit layout of one message over whole arrays
(Intel and Motorola signals, signed and unsigned integers, scale/offset with cantools'
round-half-to-even) and cantools is the oracle in the tests.

A :class:`CanProfile` maps the codec's fields (``delta_angle_x`` …, ``status1``,
``counter``, ``rate_x`` …) onto ``(message, signal)`` pairs, optionally with a factor
to SI (``("MSG", "SIG", 0.3048)`` when a signal is in ft/s). The 100 Hz inertial cycle
is the set of messages carrying inertial fields, sent in the order of
:data:`INERTIAL_FIELDS`; the message carrying the last of them (the status frame in the
built-in DBC) closes a cycle. Frames travel as :class:`CanFrames` (numpy arrays), with
converters to/from ``can.Message`` for live buses.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numba
import numpy as np

from daq.imu_profile import quantize_with_carry
from nav.exceptions import HilnavError

__all__ = [
    "BUILTIN_DBC",
    "CONTROL_FIELDS",
    "DEFAULT_MAPPING",
    "INERTIAL_FIELDS",
    "CanFrames",
    "CanProfile",
    "MessagePacker",
    "from_messages",
    "to_messages",
]

INERTIAL_FIELDS = (
    "delta_angle_x",
    "delta_velocity_x",
    "delta_angle_y",
    "delta_velocity_y",
    "delta_angle_z",
    "delta_velocity_z",
    "counter",
    "status1",
    "status2",
)
CONTROL_FIELDS = (
    "rate_x",
    "rate_y",
    "rate_z",
    "rate_counter",
    "accel_x",
    "accel_y",
    "accel_z",
    "accel_counter",
)

DEFAULT_MAPPING: dict[str, tuple[str, str]] = {
    **{f"delta_angle_{a}": (f"HG_DELTA_{a.upper()}", f"DELTA_ANGLE_{a.upper()}") for a in "xyz"},
    **{f"delta_velocity_{a}": (f"HG_DELTA_{a.upper()}", f"DELTA_VELOCITY_{a.upper()}") for a in "xyz"},
    "counter": ("HG_STATUS", "COUNTER"),
    "status1": ("HG_STATUS", "STATUS1"),
    "status2": ("HG_STATUS", "STATUS2"),
    **{f"rate_{a}": ("HG_RATE", f"RATE_{a.upper()}") for a in "xyz"},
    "rate_counter": ("HG_RATE", "RATE_COUNTER"),
    **{f"accel_{a}": ("HG_ACCEL", f"ACCEL_{a.upper()}") for a in "xyz"},
    "accel_counter": ("HG_ACCEL", "ACCEL_COUNTER"),
}


def _builtin_dbc() -> Path:
    return Path(str(resources.files("daq") / "data" / "hg1700.dbc"))


BUILTIN_DBC = _builtin_dbc()


@dataclass
class CanFrames:
    """Classic CAN frames as arrays: arb_id uint32 (N,), dlc uint8 (N,), data uint8 (N, 8)
    (bytes beyond dlc are 0), is_extended bool (N,), optional t_ns int64 (N,) send/receive times."""

    arb_id: np.ndarray
    dlc: np.ndarray
    data: np.ndarray
    is_extended: np.ndarray
    t_ns: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.arb_id)

    @classmethod
    def concat(cls, parts: Sequence[CanFrames]) -> CanFrames:
        if not parts:
            return cls(
                np.zeros(0, np.uint32), np.zeros(0, np.uint8), np.zeros((0, 8), np.uint8), np.zeros(0, bool)
            )
        t = None
        if all(p.t_ns is not None for p in parts):
            t = np.concatenate([p.t_ns for p in parts])  # type: ignore[misc]
        return cls(
            np.concatenate([p.arb_id for p in parts]),
            np.concatenate([p.dlc for p in parts]),
            np.concatenate([p.data for p in parts]),
            np.concatenate([p.is_extended for p in parts]),
            t,
        )

    def take(self, idx: np.ndarray) -> CanFrames:
        return CanFrames(
            self.arb_id[idx],
            self.dlc[idx],
            self.data[idx],
            self.is_extended[idx],
            None if self.t_ns is None else self.t_ns[idx],
        )


def to_messages(frames: CanFrames) -> list[Any]:
    """CanFrames → list of ``can.Message`` (timestamp = t_ns / 1e9 s when present)."""
    import can

    t = frames.t_ns
    out = []
    for i in range(len(frames)):
        n = int(frames.dlc[i])
        out.append(
            can.Message(
                arbitration_id=int(frames.arb_id[i]),
                is_extended_id=bool(frames.is_extended[i]),
                dlc=n,
                data=frames.data[i, :n].tobytes(),
                timestamp=0.0 if t is None else int(t[i]) / 1e9,
            )
        )
    return out


def from_messages(msgs: Sequence[Any], t_ns: np.ndarray | None = None) -> CanFrames:
    """``can.Message`` list → CanFrames; times from ``t_ns`` or else round(timestamp·1e9)."""
    n = len(msgs)
    data = np.zeros((n, 8), np.uint8)
    for i, m in enumerate(msgs):
        if m.is_fd or len(m.data) > 8:
            raise HilnavError(f"CAN message {i} (id 0x{m.arbitration_id:X}): CAN FD frames are not supported")
        data[i, : len(m.data)] = np.frombuffer(bytes(m.data), np.uint8)
    t = (
        np.asarray(t_ns, np.int64)
        if t_ns is not None
        else np.array([round(m.timestamp * 1e9) for m in msgs], dtype=np.int64)
    )
    return CanFrames(
        np.array([m.arbitration_id for m in msgs], np.uint32),
        np.array([m.dlc for m in msgs], np.uint8),
        data,
        np.array([m.is_extended_id for m in msgs], bool),
        t,
    )


@dataclass(frozen=True)
class _Sig:
    name: str
    shift: int  # bit shift of the raw value's LSB inside the 64-bit word
    length: int
    big_endian: bool
    signed: bool
    scale: float
    offset: float


class MessagePacker:
    """Bulk encode/decode of one DBC message (all its signals) over arrays of frames."""

    def __init__(self, message: Any, where: str = "DBC") -> None:
        self.message = message
        self.name: str = message.name
        self.frame_id: int = int(message.frame_id)
        self.is_extended: bool = bool(message.is_extended_frame)
        self.length: int = int(message.length)
        if self.length > 8:
            raise HilnavError(
                f"{where}: message {self.name} has {self.length} bytes; only classic CAN (<= 8)"
            )
        if message.is_multiplexed():
            raise HilnavError(
                f"{where}: message {self.name} is multiplexed; not supported by the bulk packer"
            )
        self.signals: dict[str, _Sig] = {}
        for s in message.signals:
            if s.is_float:
                raise HilnavError(f"{where}: signal {self.name}.{s.name} is a float signal; not supported")
            if s.byte_order == "little_endian":
                shift, big = s.start, False
            else:
                msb_be = 8 * (s.start // 8) + (7 - s.start % 8)
                shift, big = 64 - msb_be - s.length, True
            if shift < 0 or shift + s.length > 64:
                raise HilnavError(f"{where}: signal {self.name}.{s.name} does not fit in 8 bytes")
            self.signals[s.name] = _Sig(
                s.name, shift, s.length, big, bool(s.is_signed), float(s.scale), float(s.offset)
            )

    def raw_range(self, name: str) -> tuple[int, int]:
        s = self.signals[name]
        return (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.signed else (0, (1 << s.length) - 1)

    def to_raw(self, name: str, phys: np.ndarray) -> np.ndarray:
        """Physical → raw integer counts, as cantools does (round-half-to-even of (x − offset)/scale)."""
        s = self.signals[name]
        x = np.asarray(phys, dtype=np.float64)
        if not np.all(np.isfinite(x)):
            raise HilnavError(
                f"{self.name}.{name}[{int(np.flatnonzero(~np.isfinite(x))[0])}]: non-finite value"
            )
        return np.rint((x - s.offset) / s.scale).astype(np.int64)

    def encode_raw(self, raw: Mapping[str, np.ndarray], n: int | None = None) -> np.ndarray:
        """Raw integer counts per signal (missing signals are 0) → data (N, 8) uint8."""
        unknown = set(raw) - set(self.signals)
        if unknown:
            raise HilnavError(f"{self.name}: unknown signal(s) {sorted(unknown)}; has {sorted(self.signals)}")
        if n is None:
            n = max((np.size(v) for v in raw.values()), default=0)
        le = np.zeros(n, np.uint64)
        be = np.zeros(n, np.uint64)
        for name, v in raw.items():
            s = self.signals[name]
            a = np.broadcast_to(np.asarray(v, dtype=np.int64), (n,))
            lo, hi = self.raw_range(name)
            bad = (a < lo) | (a > hi)
            if np.any(bad):
                i = int(np.flatnonzero(bad)[0])
                raise HilnavError(f"{self.name}.{name}[{i}]: raw value {int(a[i])} outside [{lo}, {hi}]")
            mask = np.uint64((1 << s.length) - 1)
            bits = (a.astype(np.uint64) & mask) << np.uint64(s.shift)
            if s.big_endian:
                be |= bits
            else:
                le |= bits
        data = le.astype("<u8").view(np.uint8).reshape(n, 8)
        if np.any(be):
            data = data | be.astype(">u8").view(np.uint8).reshape(n, 8)
        if self.length < 8:
            data[:, self.length :] = 0
        return data

    def encode(self, phys: Mapping[str, np.ndarray], n: int | None = None) -> np.ndarray:
        """Physical values per signal → data (N, 8) uint8 (bit-exact with cantools' encode)."""
        unknown = set(phys) - set(self.signals)
        if unknown:
            raise HilnavError(f"{self.name}: unknown signal(s) {sorted(unknown)}; has {sorted(self.signals)}")
        return self.encode_raw({k: self.to_raw(k, v) for k, v in phys.items()}, n)

    def decode_raw(self, data: np.ndarray) -> dict[str, np.ndarray]:
        """data (N, 8) uint8 → raw int64 counts per signal."""
        d = np.ascontiguousarray(np.asarray(data, dtype=np.uint8).reshape(-1, 8))
        le = d.view("<u8")[:, 0]
        be = d.view(">u8")[:, 0].astype(np.uint64)
        out = {}
        for name, s in self.signals.items():
            w = be if s.big_endian else le
            mask = np.uint64((1 << s.length) - 1)
            r = ((w >> np.uint64(s.shift)) & mask).astype(np.int64)
            if s.signed and s.length < 64:
                r = np.where(r >= (1 << (s.length - 1)), r - (1 << s.length), r)
            out[name] = r
        return out

    def decode(self, data: np.ndarray) -> dict[str, np.ndarray]:
        """data (N, 8) → physical float64 per signal (raw · scale + offset)."""
        return {
            k: r * self.signals[k].scale + self.signals[k].offset for k, r in self.decode_raw(data).items()
        }


def _field_spec(v: Any, key: str) -> tuple[str, str, float]:
    if isinstance(v, str) or not isinstance(v, Sequence) or len(v) not in (2, 3):
        raise HilnavError(
            f"CAN mapping[{key!r}]: expected (message, signal) or (message, signal, factor_to_si)"
        )
    return str(v[0]), str(v[1]), float(v[2]) if len(v) == 3 else 1.0


class CanProfile:
    """DBC + field mapping: bulk encoding of IMU arrays into CAN frames and back."""

    def __init__(
        self, dbc: str | Path | None = None, mapping: Mapping[str, Sequence[Any]] | None = None
    ) -> None:
        import cantools

        path = Path(dbc) if dbc is not None else BUILTIN_DBC
        try:
            self.db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
        except FileNotFoundError:
            raise HilnavError(f"{path}: DBC file not found") from None
        except Exception as e:  # cantools raises several parser/validation types
            raise HilnavError(
                f"{path}: invalid DBC: {str(e).splitlines()[0] if str(e) else type(e).__name__}"
            ) from None
        self.path = path
        raw_map = DEFAULT_MAPPING if mapping is None else mapping
        allowed = set(INERTIAL_FIELDS) | set(CONTROL_FIELDS)
        self.fields: dict[str, tuple[str, str, float]] = {}
        self.packers: dict[str, MessagePacker] = {}
        for key, v in raw_map.items():
            if key not in allowed:
                raise HilnavError(
                    f"CAN mapping: unknown field {key!r}; allowed: {', '.join(sorted(allowed))}"
                )
            msg, sig, fac = _field_spec(v, key)
            try:
                m = self.db.get_message_by_name(msg)
            except KeyError:
                names = ", ".join(m.name for m in self.db.messages)
                raise HilnavError(
                    f"{path}: mapping[{key!r}]: no message {msg!r}; messages: {names}"
                ) from None
            if msg not in self.packers:
                self.packers[msg] = MessagePacker(m, where=str(path))
            if sig not in self.packers[msg].signals:
                raise HilnavError(
                    f"{path}: mapping[{key!r}]: message {msg} has no signal {sig!r}; "
                    f"signals: {', '.join(self.packers[msg].signals)}"
                )
            self.fields[key] = (msg, sig, fac)
        self.inertial_messages = self._order(INERTIAL_FIELDS)
        self.control_messages = self._order(CONTROL_FIELDS)
        ids = [(p.frame_id, p.is_extended) for p in self.packers.values()]
        if len(set(ids)) != len(ids):
            raise HilnavError(f"{path}: mapped messages share a CAN ID")

    def _order(self, names: Sequence[str]) -> list[str]:
        out: list[str] = []
        for f in names:
            if f in self.fields and self.fields[f][0] not in out:
                out.append(self.fields[f][0])
        return out

    # ------------------------------------------------------------------ encoding
    def _raw(self, field: str, si: np.ndarray, carry: bool, residual: float) -> tuple[np.ndarray, float]:
        msg, sig, fac = self.fields[field]
        p = self.packers[msg]
        s = p.signals[sig]
        x = np.asarray(si, dtype=np.float64) / fac
        if carry and s.offset == 0.0:
            c, r = quantize_with_carry(x, s.scale, residual)
            return c, float(r)
        return p.to_raw(sig, x), residual

    def _frames(
        self, messages: list[str], values: dict[str, dict[str, np.ndarray]], n: int, t_ns: np.ndarray | None
    ) -> CanFrames:
        k = len(messages)
        data = np.zeros((n, k, 8), np.uint8)
        for j, msg in enumerate(messages):
            data[:, j] = self.packers[msg].encode_raw(values.get(msg, {}), n)
        ids = np.array([self.packers[m].frame_id for m in messages], np.uint32)
        dlc = np.array([self.packers[m].length for m in messages], np.uint8)
        ext = np.array([self.packers[m].is_extended for m in messages], bool)
        t = None
        if t_ns is not None:
            t = np.asarray(t_ns, np.int64)
            if t.shape == (n,):
                t = np.repeat(t, k)
            elif t.shape != (n * k,):
                raise HilnavError(
                    f"t_ns: expected shape ({n},) (per cycle) or ({n * k},) (per frame), got {t.shape}"
                )
        return CanFrames(np.tile(ids, n), np.tile(dlc, n), data.reshape(n * k, 8), np.tile(ext, n), t)

    def encode_inertial(
        self,
        dtheta_rad: np.ndarray,
        dv_mps: np.ndarray,
        *,
        status1: np.ndarray | int = 0x0004,
        status2a: int = 0x0001,
        status2b: int = 25,
        first_cycle: int = 0,
        carry: bool = True,
        residual: np.ndarray | None = None,
        t_ns: np.ndarray | None = None,
    ) -> CanFrames:
        """100 Hz cycles: Δθ (M, 3) rad and Δv (M, 3) m/s per 10 ms (native axes) → CanFrames.

        Frames per cycle in :attr:`inertial_messages` order. ``counter`` = cycle mod 2^bits,
        status 1 bits 0–1 = cycle mod 4, status 2 alternates 2A (even cycles) and 2B | 0x8000.
        With ``carry`` the increments are quantised with residual carry (``residual`` (2, 3)
        in LSB from a previous block is updated in place). ``t_ns``: per cycle or per frame.
        """
        dth = np.asarray(dtheta_rad, np.float64)
        dv = np.asarray(dv_mps, np.float64)
        m = len(dth)
        if dth.shape != (m, 3) or dv.shape != (m, 3):
            raise HilnavError(
                f"encode_inertial: dtheta_rad and dv_mps must both be (M, 3); got {dth.shape}, {dv.shape}"
            )
        if residual is None:
            residual = np.zeros((2, 3))
        cyc = np.arange(first_cycle, first_cycle + m, dtype=np.int64)
        vals: dict[str, dict[str, np.ndarray]] = {}

        def put(f: str, raw: np.ndarray) -> None:
            if f in self.fields:
                msg, sig, _ = self.fields[f]
                vals.setdefault(msg, {})[sig] = raw

        for i, a in enumerate("xyz"):
            for j, (f, x) in enumerate(((f"delta_angle_{a}", dth[:, i]), (f"delta_velocity_{a}", dv[:, i]))):
                if f in self.fields:
                    raw, residual[j, i] = self._raw(f, x, carry, residual[j, i])
                    put(f, raw)
        if "counter" in self.fields:
            msg, sig, _ = self.fields["counter"]
            put("counter", cyc % (self.packers[msg].raw_range(sig)[1] + 1))
        s1 = (np.asarray(status1, np.int64) & 0xFFFC) | (cyc & 3)
        put("status1", np.broadcast_to(s1, (m,)))
        put("status2", np.where(cyc % 2 == 0, status2a & 0x7FFF, (status2b & 0x7FFF) | 0x8000))
        return self._frames(self.inertial_messages, vals, m, t_ns)

    def encode_control(
        self,
        rate_rps: np.ndarray,
        accel_mps2: np.ndarray,
        *,
        first_slot: int = 0,
        t_ns: np.ndarray | None = None,
    ) -> CanFrames:
        """600 Hz control slots: rate (N, 3) rad/s and acceleration (N, 3) m/s² → CanFrames (rounded)."""
        rate = np.asarray(rate_rps, np.float64)
        acc = np.asarray(accel_mps2, np.float64)
        n = len(rate)
        if rate.shape != (n, 3) or acc.shape != (n, 3):
            raise HilnavError(
                f"encode_control: rate_rps and accel_mps2 must both be (N, 3); got {rate.shape}, {acc.shape}"
            )
        if not self.control_messages:
            raise HilnavError(f"{self.path}: the CAN mapping has no control-rate fields (rate_x …)")
        k = np.arange(first_slot, first_slot + n, dtype=np.int64)
        vals: dict[str, dict[str, np.ndarray]] = {}
        for i, a in enumerate("xyz"):
            for f, x in ((f"rate_{a}", rate[:, i]), (f"accel_{a}", acc[:, i])):
                if f in self.fields:
                    msg, sig, _ = self.fields[f]
                    vals.setdefault(msg, {})[sig] = self._raw(f, x, False, 0.0)[0]
        for f in ("rate_counter", "accel_counter"):
            if f in self.fields:
                msg, sig, _ = self.fields[f]
                vals.setdefault(msg, {})[sig] = k % (self.packers[msg].raw_range(sig)[1] + 1)
        return self._frames(self.control_messages, vals, n, t_ns)

    # ------------------------------------------------------------------ decoding
    def _message_index(self, frames: CanFrames, msg: str) -> np.ndarray:
        """Frames of ``msg``: its id and id type, and a DLC holding the whole message (else missing)."""
        p = self.packers[msg]
        return np.flatnonzero(
            (frames.arb_id == p.frame_id) & (frames.is_extended == p.is_extended) & (frames.dlc >= p.length)
        )

    def _decode_group(
        self, frames: CanFrames, messages: list[str], names: Sequence[str], counter: str
    ) -> dict[str, np.ndarray]:
        if not messages:
            return {}
        closing = messages[-1]
        idx = {m: self._message_index(frames, m) for m in messages}
        code = np.full(len(frames), -1, np.int64)
        for j, m in enumerate(messages):
            code[idx[m]] = j
        cyc_all, ncyc = _segment_cycles(code, np.ascontiguousarray(frames.data), len(messages))
        out: dict[str, np.ndarray] = {}
        present = {}
        for m in messages:
            sel = idx[m][cyc_all[idx[m]] >= 0]  # duplicates dropped
            c = cyc_all[sel]  # one frame of each message per cycle, by construction
            ok = np.zeros(ncyc, bool)
            ok[c] = True
            present[m] = ok
            raw = self.packers[m].decode_raw(frames.data[sel])
            for f in names:
                if f in self.fields and self.fields[f][0] == m:
                    _, sig, fac = self.fields[f]
                    s = self.packers[m].signals[sig]
                    is_int_field = f in ("counter", "status1", "status2", "rate_counter", "accel_counter")
                    col = np.zeros(ncyc, np.int64) if is_int_field else np.full(ncyc, np.nan)
                    col[c] = raw[sig] if is_int_field else (raw[sig] * s.scale + s.offset) * fac
                    out[f] = col
        out["complete"] = np.logical_and.reduce([present[m] for m in messages])
        gaps = np.zeros(ncyc, np.int64)
        if counter in self.fields and counter in out:
            msg, sig, _ = self.fields[counter]
            has = np.flatnonzero(present[msg])
            if has.size > 1:
                period = self.packers[msg].raw_range(sig)[1] + 1
                gaps[has[1:]] = (np.diff(out[counter][has]) - 1) % period
        out["counter_gap"] = gaps
        t_close = np.full(ncyc, -1, np.int64)
        if frames.t_ns is not None:
            ci = idx[closing][cyc_all[idx[closing]] >= 0]  # a closing frame ends its cycle: one per cycle
            t_close[cyc_all[ci]] = frames.t_ns[ci]
        out["t_ns"] = t_close
        t_first = np.full(ncyc, -1, np.int64)
        if frames.t_ns is not None and ncyc:
            fi = np.flatnonzero(cyc_all >= 0)
            tf = np.full(ncyc, np.iinfo(np.int64).max, np.int64)
            np.minimum.at(tf, cyc_all[fi], np.asarray(frames.t_ns, np.int64)[fi])
            t_first = np.where(tf == np.iinfo(np.int64).max, -1, tf)
        out["t_first_ns"] = t_first
        return out

    def decode_inertial(self, frames: CanFrames) -> dict[str, np.ndarray]:
        """CanFrames (any mix of IDs) → per-cycle arrays: ``dtheta_rad`` (K, 3), ``dv_mps`` (K, 3),
        ``counter``, ``status1``, ``status2`` (int64), ``complete`` (bool: all frames of the cycle
        present; missing values NaN/0), ``counter_gap`` (int64: cycles the counter skipped since
        the previous cycle with a counter), ``t_ns`` (time of the closing frame, −1 if none),
        ``t_first_ns`` (time of the cycle's first frame, −1 without frame times).

        Frames of a cycle are sent in :attr:`inertial_messages` order, which is also the built-in
        DBC's id order, so CAN arbitration keeps it on the bus. A cycle ends with its closing
        frame, or when a message does not come after the open cycle's last one (the closing frame
        was lost: the earlier cycle is incomplete, never merged with the next); a frame repeating
        the previous one byte for byte is a duplicate and ignored. Frames out of send order split
        their cycle (both parts incomplete). A frame whose DLC is below its message's length counts
        as missing. Limit: when cycle k loses its closing frame and cycle k+1 loses every message
        from the first one cycle k kept on, the two cannot be told apart from the frames (only the
        closing message carries the counter); ``counter_gap`` > 0 on that cycle flags it."""
        d = self._decode_group(frames, self.inertial_messages, INERTIAL_FIELDS, "counter")
        if not d:
            return d
        d["dtheta_rad"] = _pop_xyz(d, "delta_angle")
        d["dv_mps"] = _pop_xyz(d, "delta_velocity")
        return d

    def decode_control(self, frames: CanFrames) -> dict[str, np.ndarray]:
        """CanFrames → per-slot ``rate_rps`` (K, 3), ``accel_mps2`` (K, 3), counters, ``complete``,
        ``counter_gap`` (from ``rate_counter``), ``t_ns``; slots split like inertial cycles.
        """
        d = self._decode_group(frames, self.control_messages, CONTROL_FIELDS, "rate_counter")
        if not d:
            return d
        d["rate_rps"] = _pop_xyz(d, "rate")
        d["accel_mps2"] = _pop_xyz(d, "accel")
        return d


def _pop_xyz(d: dict[str, np.ndarray], prefix: str) -> np.ndarray:
    """Pop a decoded group's ``prefix_x/_y/_z`` columns → (K, 3) (NaN for an axis the profile lacks)."""
    k = len(d["complete"])
    return np.stack([d.pop(f"{prefix}_{a}", np.full(k, np.nan)) for a in "xyz"], axis=1)


@numba.njit(cache=True)
def _segment_cycles(code: np.ndarray, data: np.ndarray, n_msg: int) -> tuple[np.ndarray, int]:
    """Cycle index per frame (−1: not a message of the group, or a duplicate) and the cycle count.

    ``code`` is the frame's message index in the group, in send order (−1 none; ``n_msg − 1``
    closes a cycle). A message that does not come after the open cycle's last one starts a new
    cycle, unless it repeats that last frame byte for byte (a duplicated frame: ignored).
    """
    n = code.size
    cyc = np.full(n, -1, np.int64)
    c = 0
    last = -1  # message index of the open cycle's last frame (−1: no open cycle)
    j = -1  # that frame
    for i in range(n):
        m = code[i]
        if m < 0:
            continue
        if last >= 0 and m <= last:
            if m == last:
                same = True
                for b in range(data.shape[1]):
                    if data[i, b] != data[j, b]:
                        same = False
                        break
                if same:
                    continue
            c += 1
        cyc[i] = c
        last, j = m, i
        if m == n_msg - 1:
            c += 1
            last = -1
    return cyc, c + (1 if last >= 0 else 0)


BUILTIN_NAMES = ("hg1700", "builtin")


def load_mapping(path: str | Path) -> dict[str, list[Any]]:
    """A field mapping from TOML: ``field = ["MESSAGE", "SIGNAL"]`` or ``[…, factor_to_si]``,
    at top level or in a ``[mapping]`` (or ``[can.mapping]``) table; HilnavError naming file and key."""
    import tomllib

    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise HilnavError(f"{p}: CAN mapping file not found") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise HilnavError(f"{p}: CAN mapping is not readable TOML ({' '.join(str(e).split())})") from None
    table = doc.get("can", {}).get("mapping") if isinstance(doc.get("can"), dict) else None
    table = table if table is not None else doc.get("mapping", doc)
    if not isinstance(table, dict):
        raise HilnavError(f"{p}: key 'mapping' must be a table of field = [message, signal(, factor)]")
    allowed = set(INERTIAL_FIELDS) | set(CONTROL_FIELDS)
    out: dict[str, list[Any]] = {}
    for k, v in table.items():
        if k not in allowed:
            raise HilnavError(f"{p}: key {k!r} is no CAN field; allowed: {', '.join(sorted(allowed))}")
        ok = isinstance(v, list) and len(v) in (2, 3) and all(isinstance(x, str) for x in v[:2])
        if not ok or (len(v) == 3 and not isinstance(v[2], int | float)):
            raise HilnavError(f"{p}: key {k!r} must be [MESSAGE, SIGNAL] or [MESSAGE, SIGNAL, factor_to_si]")
        out[k] = list(v)
    return out


def load_profile(dbc: str | Path | None = None, mapping: str | Path | None = None) -> CanProfile:
    """A CanProfile from a DBC name/path (None or "hg1700": built in) and a mapping TOML path."""
    d = None if dbc is None or str(dbc) in BUILTIN_NAMES else dbc
    return CanProfile(d, None if mapping is None else load_mapping(mapping))


def profile_for(
    settings: Mapping[str, Any], dbc: str | Path | None = None, mapping: str | Path | None = None
) -> tuple[CanProfile | None, str]:
    """The CAN profile a recorded source names, or the one given; (profile or None, description).

    ``dbc``/``mapping`` given → those; else the source settings' ``dbc`` (rendered recordings),
    or ``profile`` (logger option; a DBC name or path) with an optional ``mapping`` path. None
    when the settings name none, or a file that is not here (the description says which).
    """
    if dbc is None and mapping is None:
        name = settings.get("dbc") or settings.get("profile")
        mapping = settings.get("mapping")
        if not name and not mapping:
            return None, "no CAN profile named in the source settings"
        if name and str(name) not in BUILTIN_NAMES and not Path(str(name)).is_file():
            return None, f"CAN profile/DBC {name!r} is not a file here (pass --dbc)"
        dbc = name or None
    prof = load_profile(dbc, mapping)
    return prof, f"{prof.path.name}" + (f" + {Path(str(mapping)).name}" if mapping else "")


def frames_of(can: Mapping[str, np.ndarray]) -> CanFrames:
    """CanFrames of a recording's CAN arrays (RecordingReader.read_can); FD and remote frames are
    left out (the profile is classic CAN), error frames too."""
    from daq.recording_format import CAN_ERROR, CAN_EXTENDED, CAN_FD, CAN_REMOTE

    fl = can["flags"]
    keep = np.flatnonzero((fl & (CAN_FD | CAN_REMOTE | CAN_ERROR)) == 0)
    return CanFrames(
        can["arb_id"][keep],
        can["dlc"][keep],
        np.ascontiguousarray(can["data"][keep, :8]),
        (fl[keep] & CAN_EXTENDED) != 0,
        can["t_ns"][keep],
    )
