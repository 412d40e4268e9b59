"""Decoded streams: a recording's IMU and GNSS sources as SI arrays on the recording clock.

One public layer shared by ``hilnav log export``, the identifier and the replay tools:

- :func:`decode_imu` — an HG1700-style serial source (any profile) or a CAN source with its
  DBC/profile → :class:`ImuSamples`, one row per Δθ/Δv increment in body axes.
- :func:`decode_gnss` — an NMEA, UBX or mixed source → :class:`GnssFixes`, one row per
  navigation epoch (NMEA GGA + RMC/ZDA/VTG and UBX NAV-PVT of the same epoch merged).
- :func:`decode_recording` — both, sources picked automatically when there is one of a kind; of
  several GNSS sources the UBX one (NAV-PVT: 3-D velocity with accuracy), then a mixed one, then
  NMEA (:func:`pick_gnss_source`).

Times. A recording stores each stored piece's time: in a rendered recording the scheduled send
time of each message, in a logged one the host time at which the *read* holding the piece
returned. Neither is the time of validity, so each stream is re-timed from the device's own
clock (:mod:`daq.schedule`):

- IMU: every message's slot on the device's schedule (600 Hz slots with the 2-bit rolling
  counter for serial, 100 Hz cycles with the 8-bit counter for CAN; losses found from the
  counter, the message pattern and the receive-time envelope), then a lower-envelope line
  through (slot end time, receive time). ``ImuSamples.t_ns`` is the END of each increment's
  integration interval: the render schedules an inertial message at the end of its 10 ms
  interval (slot 6f+5 of frame f goes out at (f+1)·10 ms, the time of the ``imu_errors`` /
  ``ideal_imu`` truth rows), and a CAN cycle's first frame at the same instant.
- GNSS: every epoch's own UTC/GPS time, mapped to the recording clock by a lower-envelope line
  through (stated GPS time, receive time of the epoch's first message).

The fits (offset, drift, residual) are in :attr:`DecodedRecording.clocks`.

Malformed input never raises out of a stream decoder: every bad message is counted in
``skipped`` (per source) and skipped; what cannot be decoded at all (no such source, not a
recording, no CAN profile) raises :class:`nav.exceptions.HilnavError`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numba
import numpy as np

from daq.recording_reader import RecordingReader
from daq.schedule import ClockFit, assign_slots, envelope_fit, fitted_times
from nav.exceptions import HilnavError

__all__ = [
    "ClockFit",
    "DecodedRecording",
    "GnssFixes",
    "ImuSamples",
    "can_cycles",
    "decode_gnss",
    "decode_imu",
    "decode_recording",
    "gnss_sources",
    "imu_sources",
    "pick_gnss_source",
    "piece_time",
    "serial_frames",
]

NS = 1_000_000_000
#: GNSS epochs (10 Hz, ms of latency jitter) fix the clock drift only over a minute or more
GNSS_DRIFT_MIN_SPAN_NS = 60 * NS
IMU_KINDS = ("imu-serial", "can")


@dataclass(frozen=True)
class ImuSamples:
    """One row per Δθ/Δv (inertial) frame, in body axes B (X right wing, Y forward, Z up)."""

    t_ns: np.ndarray  #: int64 (N,): END of each frame's integration interval on the recording clock
    dtheta_rad: np.ndarray  #: float64 (N, 3)
    dv_mps: np.ndarray  #: float64 (N, 3)
    dt_s: float  #: nominal interval of one increment (0.01 s for 100 Hz inertial frames)
    gap_before: np.ndarray  #: bool (N,): frames were lost just before this one
    status1: np.ndarray  #: uint16 (N,)
    status2: np.ndarray  #: uint16 (N,)
    source: str
    profile: str  #: IMU profile (serial) or CAN DBC/layout name
    index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  #: int64 (N,) increment
    #: number on the device's schedule (consecutive without losses; 0 = first decoded)
    receive_t_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  #: int64 (N,)
    #: stored time of the piece that completed the frame (rendered: schedule; logged: read time)
    clock: ClockFit | None = None
    skipped: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass(frozen=True)
class GnssFixes:
    """One row per navigation epoch (NMEA GGA/RMC/VTG/ZDA and UBX NAV-PVT merged per epoch)."""

    t_ns: np.ndarray  #: int64 (M,): the epoch's own time (time of validity) on the recording clock
    t_gps_ns: np.ndarray  #: int64 (M,): GPS time of the epoch as the receiver stated it
    lat_rad: np.ndarray
    lon_rad: np.ndarray
    h_ell_m: np.ndarray
    h_msl_m: np.ndarray
    vel_enu_mps: np.ndarray  #: float64 (M, 3) (up NaN when only NMEA gives velocity)
    valid: np.ndarray  #: bool (M,) fix valid
    n_sat: np.ndarray  #: int64 (M,), −1 unknown
    source: str
    kind: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))  #: int8 (M,): 0 NMEA, 1 NAV-PVT
    receive_t_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  #: int64 (M,)
    #: stored time of the epoch's first message
    clock: ClockFit | None = None
    skipped: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass(frozen=True)
class DecodedRecording:
    path: Path
    imu: ImuSamples | None
    gnss: GnssFixes | None
    clocks: dict[str, ClockFit]  #: per source
    skipped: dict[str, dict[str, int]]  #: per source: malformed/bad-checksum/unknown, counted and skipped
    metadata: dict[str, str]  #: recording metadata flattened to "record.key" (e.g. gnss.lever_arm_b_m)
    gnss_choice: str = ""  #: why ``gnss`` is the source it is (named, the only one, preferred over …)


# ----------------------------------------------------------------------------- helpers


@numba.njit(cache=True)
def _piece_index_sorted(piece_off, byte_pos):  # pragma: no cover - compiled
    """searchsorted(piece_off, byte_pos, "right") − 1 clipped at 0, for non-decreasing byte_pos:
    one merge pass instead of a binary search per position."""
    out = np.empty(byte_pos.size, np.int64)
    j = 0
    m = piece_off.size
    for i in range(byte_pos.size):
        while j < m and piece_off[j] <= byte_pos[i]:
            j += 1
        out[i] = j - 1 if j > 0 else 0
    return out


def piece_time(piece_off: np.ndarray, piece_t: np.ndarray, byte_pos: np.ndarray) -> np.ndarray:
    """Stored time of the piece holding each byte position (int64)."""
    if len(piece_off) == 0:
        return np.zeros(len(byte_pos), np.int64)
    pos = np.asarray(byte_pos)
    off = np.asarray(piece_off)
    if pos.dtype.kind in "iu" and off.dtype.kind in "iu" and len(pos) and np.all(pos[1:] >= pos[:-1]):
        idx = _piece_index_sorted(off.astype(np.int64, copy=False), pos.astype(np.int64, copy=False))
        return piece_t[idx]
    return piece_t[np.maximum(np.searchsorted(piece_off, byte_pos, side="right") - 1, 0)]


def _reader(rec: RecordingReader | str | os.PathLike) -> RecordingReader:
    return rec if isinstance(rec, RecordingReader) else RecordingReader(rec)


def _listing(r: RecordingReader) -> str:
    return ", ".join(f"{n} [{s.kind}]" for n, s in r.sources.items()) or "none"


def imu_sources(r: RecordingReader) -> list[str]:
    return [n for n, s in r.sources.items() if s.kind in IMU_KINDS]


def gnss_sources(r: RecordingReader) -> list[str]:
    return [n for n, s in r.sources.items() if s.kind.startswith("gnss")]


def _pick(r: RecordingReader, name: str | None, names: list[str], what: str) -> str | None:
    if name is not None:
        if name not in r.sources:
            raise HilnavError(f"{r.path}: no source {name!r} (sources: {_listing(r)})")
        if name not in names:
            raise HilnavError(f"{r.path}: source {name!r} [{r.sources[name].kind}] is no {what} source")
        return name
    if len(names) > 1:
        raise HilnavError(
            f"{r.path}: {len(names)} {what} sources ({', '.join(names)}); name the one to use"
        )
    return names[0] if names else None


def _check_source(r: RecordingReader, source: str, kinds: tuple[str, ...], what: str) -> str:
    if source not in r.sources:
        raise HilnavError(f"{r.path}: no source {source!r} (sources: {_listing(r)})")
    kind = r.sources[source].kind
    if not kind.startswith(kinds):
        raise HilnavError(f"{r.path}: source {source!r} [{kind}] is no {what} source")
    return kind


# ----------------------------------------------------------------------------- IMU


def _frames_and_times(data: bytes, off: np.ndarray, t: np.ndarray, profile: Any
                      ) -> tuple[Any, Any, np.ndarray]:
    """(ImuFrames, DecodeStats, stored time of the piece holding each frame's last byte)."""
    from daq.hg1700 import CONTROL_LEN, INERTIAL_LEN, MSG_INERTIAL, decode_buffer

    frames, st = decode_buffer(data, profile)
    length = np.where(frames.msg_id == MSG_INERTIAL, INERTIAL_LEN, CONTROL_LEN)
    tf = piece_time(off, t, frames.offset + length - 1) if len(frames) else np.zeros(0, np.int64)
    return frames, st, tf


def serial_frames(
    data: bytes, off: np.ndarray, t: np.ndarray, profile: str = "hg1700-ag58"
) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """Every HG1700-style message of a stored byte stream (native axes, SI and raw counts) with
    ``t_ns`` = stored time of the piece holding its last byte; and the decoder's counters."""
    frames, st, tf = _frames_and_times(data, off, t, profile)
    return {"t_ns": tf, **frames.to_dict()}, st.as_dict()


def _serial_imu(r: RecordingReader, source: str) -> ImuSamples:
    from daq.hg1700 import MSG_INERTIAL
    from daq.imu_profile import get_profile

    prof = get_profile(r.sources[source].settings.get("profile", "hg1700-ag58"))
    frames, st, t_rx = _frames_and_times(*r.read_bytes(source), prof)
    skipped = {k: v for k, v in st.as_dict().items()
               if k in ("checksum_errors", "bytes_skipped", "resyncs", "truncated", "powerup_frames")}
    n = len(frames)
    every = prof.inertial_every
    if n == 0:
        return _empty_imu(source, prof.name, 1.0 / prof.inertial_rate_hz, skipped)
    ins = frames.msg_id == MSG_INERTIAL
    t_rx = np.maximum.accumulate(t_rx)  # reads are stored in order; guard a stored clock step back
    slots, bad = assign_slots(frames.counter, ins, t_rx, modulus=4, every=every, rate_hz=prof.frame_rate_hz)
    # a slot's message goes out at the slot's end: (k + 1)/rate s after the device's slot 0 began
    nominal = ((slots + 1) * NS) // prof.frame_rate_hz
    fit = envelope_fit(nominal, t_rx, f"serial slots at {prof.frame_rate_hz} Hz, lower envelope")
    keep = ins & ~frames.powerup
    f_idx = (slots[keep] - (every - 1)) // every
    gap = np.zeros(int(keep.sum()), bool)
    gap[1:] = np.diff(f_idx) > 1
    fit = _with_gaps(fit, int(gap.sum()))
    skipped.update(schedule_mismatch=bad, slots_lost=int(np.sum(np.maximum(np.diff(slots) - 1, 0))),
                   inertial_lost=int(np.sum(np.diff(f_idx) - 1)) if len(f_idx) > 1 else 0)
    return ImuSamples(
        t_ns=fitted_times(fit, nominal[keep]),
        dtheta_rad=prof.axes.to_body(frames.dtheta_counts[keep] * prof.dtheta_lsb_rad),  # kept: valid SI
        dv_mps=prof.axes.to_body(frames.dv_counts[keep] * prof.dv_lsb_mps),
        dt_s=1.0 / prof.inertial_rate_hz,
        gap_before=gap,
        status1=frames.status1[keep].astype(np.uint16),
        status2=frames.status2[keep].astype(np.uint16),
        source=source,
        profile=prof.name,
        index=(f_idx - f_idx[0]).astype(np.int64) if len(f_idx) else np.zeros(0, np.int64),
        receive_t_ns=t_rx[keep],
        clock=fit,
        skipped=skipped,
    )


def _with_gaps(fit: ClockFit, gaps: int) -> ClockFit:
    from dataclasses import replace

    return replace(fit, gaps=gaps)


def _empty_imu(source: str, profile: str, dt_s: float, skipped: dict[str, int]) -> ImuSamples:
    z = np.zeros(0, np.int64)
    z3 = np.zeros((0, 3))
    return ImuSamples(z, z3, z3.copy(), dt_s, np.zeros(0, bool), z.astype(np.uint16), z.astype(np.uint16),
                      source, profile, z, z, None, skipped)


def can_cycles(c: dict[str, np.ndarray], settings: dict, dbc: Any = None, mapping: Any = None
               ) -> tuple[dict[str, np.ndarray] | None, Any, str]:
    """The 100 Hz inertial cycles of a CAN source's frames (``RecordingReader.read_can``) via the
    CAN profile its settings name (or ``dbc``/``mapping``): (per-cycle arrays of
    :meth:`daq.can_profile.CanProfile.decode_inertial` plus ``t_first_ns``, the time of each
    cycle's first frame; or None without a profile), the profile, and its description."""
    from daq.can_profile import frames_of, profile_for

    prof, what = profile_for(settings, dbc, mapping)
    if prof is None:
        return None, None, what
    d = prof.decode_inertial(frames_of(c))
    return (d or None), prof, what


def _can_imu(r: RecordingReader, source: str, dbc: Any, mapping: Any) -> ImuSamples:
    from daq.imu_profile import get_profile

    settings = r.sources[source].settings
    d, prof, what = can_cycles(r.read_can(source), settings, dbc, mapping)
    if prof is None:
        raise HilnavError(f"{r.path}: CAN source {source!r}: {what}; pass its DBC (--dbc) or mapping")
    if d is None:
        return _empty_imu(source, what, 0.01, {"cycles": 0})
    ok = d["complete"] & (d["t_first_ns"] >= 0)
    skipped = {"incomplete_cycles": int(np.count_nonzero(~d["complete"])),
               "counter_gaps": int(np.count_nonzero(d["counter_gap"]))}
    if not ok.any():
        return _empty_imu(source, what, 0.01, skipped)
    msg, sig, _ = prof.fields["counter"]
    modulus = prof.packers[msg].raw_range(sig)[1] + 1
    t_rx = np.maximum.accumulate(d["t_first_ns"][ok])
    rate = 100
    slots, bad = assign_slots(d["counter"][ok], np.ones(int(ok.sum()), bool), t_rx, modulus=modulus,
                              every=1, rate_hz=rate)
    nominal = ((slots + 1) * NS) // rate  # the cycle goes out at the end of its interval
    fit = envelope_fit(nominal, t_rx, f"CAN cycles at {rate} Hz, lower envelope")
    gap = np.zeros(len(slots), bool)
    gap[1:] = np.diff(slots) > 1
    fit = _with_gaps(fit, int(gap.sum()))
    lost = int(np.sum(np.diff(slots) - 1)) if len(slots) > 1 else 0
    skipped.update(schedule_mismatch=bad, inertial_lost=lost)
    axes = get_profile(settings.get("imu_profile", "hg1700-ag58")).axes
    return ImuSamples(
        t_ns=fitted_times(fit, nominal),
        dtheta_rad=axes.to_body(d["dtheta_rad"][ok]),
        dv_mps=axes.to_body(d["dv_mps"][ok]),
        dt_s=1.0 / rate,
        gap_before=gap,
        status1=d["status1"][ok].astype(np.uint16),
        status2=d["status2"][ok].astype(np.uint16),
        source=source,
        profile=what,
        index=(slots - slots[0]).astype(np.int64),
        receive_t_ns=t_rx,
        clock=fit,
        skipped=skipped,
    )


def decode_imu(reader: RecordingReader | str | os.PathLike, source: str, dbc: Any = None,
               mapping: Any = None) -> ImuSamples:
    """The inertial increments of one IMU source (``imu-serial`` or ``can``), re-timed on the
    device's schedule; see the module doc."""
    r = _reader(reader)
    kind = _check_source(r, source, IMU_KINDS, "IMU")
    if kind == "can":
        return _can_imu(r, source, dbc, mapping)
    return _serial_imu(r, source)


# ----------------------------------------------------------------------------- GNSS


def _pvt_ok(raw: np.ndarray) -> np.ndarray:
    """NAV-PVT rows whose UTC date and time the receiver marks valid (``valid`` bits 0, 1) and
    whose date/time/position fields are in range (a checksum-valid frame can hold any)."""
    return (((raw["valid"] & 0x03) == 0x03)
            & (raw["year"] >= 1980) & (raw["year"] <= 2099) & (raw["month"] >= 1) & (raw["month"] <= 12)
            & (raw["day"] >= 1) & (raw["day"] <= 31) & (raw["hour"] <= 23) & (raw["min"] <= 59)
            & (raw["sec"] <= 60) & (np.abs(raw["nano"].astype(np.int64)) < NS)
            & (np.abs(raw["lat"].astype(np.int64)) <= 900_000_000)
            & (np.abs(raw["lon"].astype(np.int64)) <= 1_800_000_000))


def decode_gnss(reader: RecordingReader | str | os.PathLike, source: str) -> GnssFixes:
    """The navigation epochs of one GNSS source (NMEA, UBX or mixed), re-timed by their own
    GPS time; see the module doc."""
    from daq.gnss_stream import split_gnss_arrays
    from daq.gps_time import DEFAULT_LEAP_S
    from daq.nmea import decode_nmea_buffer
    from daq.ubx import NAV_PVT_LEN, decode_nav_pvt

    r = _reader(reader)
    _check_source(r, source, ("gnss",), "GNSS")
    settings = r.sources[source].settings
    try:
        leap = int(settings.get("leap_seconds", DEFAULT_LEAP_S))
    except (TypeError, ValueError):
        raise HilnavError(f"{r.path}: source {source!r}: leap_seconds {settings.get('leap_seconds')!r} "
                          "is not a whole number") from None
    data, off, t = r.read_bytes(source)
    buf = np.frombuffer(data, np.uint8)
    kind, p_off, p_len, st = split_gnss_arrays(buf)
    sk = st.as_dict()
    skipped = {k: sk[k] for k in ("nmea_bad", "ubx_bad_checksum", "ubx_bad_length", "bytes_skipped",
                                  "resyncs", "truncated")}
    t_piece = piece_time(off, t, p_off + p_len - 1)
    nmea_i = np.flatnonzero(kind == 0)
    parts: list[dict[str, np.ndarray]] = []
    if len(nmea_i):
        cnt: dict[str, int] = {}
        g = decode_nmea_buffer(buf, p_off[nmea_i], p_off[nmea_i] + p_len[nmea_i], leap, errors="skip",
                               counts=cnt)
        skipped.update(nmea_malformed=cnt["malformed"], nmea_ignored=cnt["ignored"],
                       nmea_undated=cnt["undated"])
        m = len(g["t_gps_ns"])
        if m:
            parts.append({
                "t_gps_ns": g["t_gps_ns"], "lat_rad": g["lat_rad"], "lon_rad": g["lon_rad"],
                "h_ell_m": g["h_ell_m"], "h_msl_m": g["h_msl_m"], "vel_enu_mps": g["vel_enu_mps"],
                "valid": g["valid"], "n_sat": g["num_sv"], "kind": np.zeros(m, np.int8),
                "rx": t_piece[nmea_i[g["sentence_index"]]],
            })
    ubx = np.flatnonzero(kind == 1)
    is_pvt = ((buf[p_off[ubx] + 2] == 0x01) & (buf[p_off[ubx] + 3] == 0x07) & (p_len[ubx] == 8 + NAV_PVT_LEN)
              if len(ubx) else np.zeros(0, bool))
    pvt_i = ubx[is_pvt]
    skipped["ubx_ignored"] = int(len(ubx) - len(pvt_i))
    if len(pvt_i):
        u = decode_nav_pvt(buf[p_off[pvt_i][:, None] + 6 + np.arange(NAV_PVT_LEN)], leap)
        ok = _pvt_ok(u["raw"])
        skipped["ubx_malformed"] = int(np.count_nonzero(~ok))
        m = int(ok.sum())
        if m:
            fix_ok = (u["raw"]["flags"][ok] & 1).astype(bool) & (u["fix_type"][ok] >= 2)
            parts.append({
                "t_gps_ns": u["t_gps_ns"][ok], "lat_rad": u["lat_rad"][ok], "lon_rad": u["lon_rad"][ok],
                "h_ell_m": u["h_ell_m"][ok], "h_msl_m": u["h_msl_m"][ok], "vel_enu_mps": u["vel_enu_mps"][ok],
                "valid": fix_ok, "n_sat": u["num_sv"][ok], "kind": np.ones(m, np.int8),
                "rx": t_piece[pvt_i[ok]],
            })
    if not parts:
        z = np.zeros(0, np.int64)
        f = z.astype(float)
        return GnssFixes(z, z, f, f, f, f, np.zeros((0, 3)), np.zeros(0, bool), z, source,
                         np.zeros(0, np.int8), z, None, skipped)
    e = _merge_epochs(parts)
    rx = e.pop("rx")
    order = np.argsort(e["t_gps_ns"], kind="stable")
    fit = envelope_fit(e["t_gps_ns"][order], rx[order],
                       "GNSS epoch time (GPS) vs receive time of its first message, lower envelope",
                       min_span_ns=GNSS_DRIFT_MIN_SPAN_NS)
    t_ns = np.empty_like(e["t_gps_ns"])
    t_ns[order] = fitted_times(fit, e["t_gps_ns"][order])
    return GnssFixes(t_ns=t_ns, t_gps_ns=e["t_gps_ns"], lat_rad=e["lat_rad"], lon_rad=e["lon_rad"],
                     h_ell_m=e["h_ell_m"], h_msl_m=e["h_msl_m"], vel_enu_mps=e["vel_enu_mps"],
                     valid=e["valid"], n_sat=e["n_sat"], source=source, kind=e["kind"], receive_t_ns=rx,
                     clock=fit, skipped=skipped)


_SAME_EPOCH_NS = 5_000_000  #: NMEA states 10 ms: messages of one epoch lie within ±5 ms of each other


def _merge_epochs(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """All epochs by GPS time; an NMEA epoch and a NAV-PVT of the same time become one row (the
    NAV-PVT's values: full precision and vertical velocity; the earlier receive time)."""
    a = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    order = np.lexsort((-a["kind"], a["t_gps_ns"]))  # by time, NAV-PVT first within equal times
    a = {k: v[order] for k, v in a.items()}
    t = a["t_gps_ns"]
    new = np.ones(len(t), bool)
    new[1:] = np.diff(t) > _SAME_EPOCH_NS
    grp = np.cumsum(new) - 1
    first = np.flatnonzero(new)
    # prefer a NAV-PVT row in each group: rows sorted by time only, so pick per group explicitly
    best = first.copy()
    pvt = np.flatnonzero(a["kind"] == 1)
    best[grp[pvt[::-1]]] = pvt[::-1]  # the first NAV-PVT of each group (reverse: earliest written last)
    out = {k: v[best] for k, v in a.items()}
    out["rx"] = np.minimum.reduceat(a["rx"], first) if len(first) else a["rx"][:0]
    return out


# ----------------------------------------------------------------------------- recording


def _flat_metadata(r: RecordingReader) -> dict[str, str]:
    out: dict[str, str] = {}
    for name, rec in r.metadata.items():
        for k, v in rec.items():
            out[f"{name}.{k}"] = str(v)
    scene = r.metadata.get("scene", {}).get("json")
    if scene:
        try:
            g = (json.loads(scene).get("sensors") or {}).get("gnss") or {}
        except (ValueError, AttributeError):
            g = {}
        if isinstance(g, dict) and g.get("lever_arm_b_m") is not None:
            out["gnss.lever_arm_b_m"] = json.dumps(g["lever_arm_b_m"])
    for k in list(out):  # a logger note may carry the lever arm as any record's key
        if k.endswith(".lever_arm_b_m") and "gnss.lever_arm_b_m" not in out:
            out["gnss.lever_arm_b_m"] = out[k]
    return out


#: GNSS source kinds by preference when a recording has several: a UBX NAV-PVT stream carries the
#: 3-D velocity at 1 mm/s with the receiver's speed and position accuracy; a mixed stream may carry
#: NAV-PVT beside NMEA (the decoder prefers the NAV-PVT row of an epoch); NMEA only the 2-D speed
#: over ground and course at the sentence's precision
GNSS_PREFERENCE = ("gnss-ubx", "gnss-mixed", "gnss-nmea")
_GNSS_WHY = {
    "gnss-ubx": "UBX NAV-PVT carries the 3-D velocity and its accuracy",
    "gnss-mixed": "a mixed stream may carry UBX NAV-PVT (3-D velocity and its accuracy) beside NMEA",
    "gnss-nmea": "NMEA",
}


def pick_gnss_source(r: RecordingReader, name: str | None = None) -> tuple[str | None, str]:
    """(the GNSS source to decode, why it was chosen): ``name`` when given; the only GNSS source;
    or, among several, the single one of the most preferred kind (:data:`GNSS_PREFERENCE`: UBX,
    then mixed, then NMEA). Several of the most preferred kind: HilnavError listing the candidates."""
    names = gnss_sources(r)
    if name is not None:
        return _pick(r, name, names, "GNSS"), "named by the caller"
    if not names:
        return None, "no GNSS source"
    if len(names) == 1:
        return names[0], "the recording's only GNSS source"
    rank = {k: i for i, k in enumerate(GNSS_PREFERENCE)}
    kinds = {n: r.sources[n].kind for n in names}
    best = min(rank.get(k, len(rank)) for k in kinds.values())
    top = [n for n in names if rank.get(kinds[n], len(rank)) == best]
    listing = ", ".join(f"{n} [{kinds[n]}]" for n in names)
    if len(top) > 1:
        raise HilnavError(
            f"{r.path}: {len(names)} GNSS sources ({listing}) and {len(top)} of them of the preferred kind "
            f"{kinds[top[0]]}; name the one to use (hilnav identify: --gnss-source NAME)"
        )
    others = ", ".join(f"{n} [{kinds[n]}]" for n in names if n != top[0])
    return top[0], f"preferred over {others}: {_GNSS_WHY.get(kinds[top[0]], kinds[top[0]])}"


def decode_recording(path: str | os.PathLike, imu_source: str | None = None, gnss_source: str | None = None,
                     dbc: Any = None, mapping: Any = None) -> DecodedRecording:
    """Decode a recording's IMU and GNSS source (each picked automatically when the recording has
    exactly one of its kind — a CAN source counts as IMU when a CAN profile is known for it, and
    one serial IMU beside CAN ones is taken; of several GNSS sources the UBX one, see
    :func:`pick_gnss_source`; otherwise HilnavError lists them). ``DecodedRecording.gnss_choice``
    says why the GNSS source was taken."""
    r = RecordingReader(path)
    imus = [n for n in imu_sources(r) if r.sources[n].kind != "can" or dbc is not None or mapping is not None
            or r.sources[n].settings.get("dbc") or r.sources[n].settings.get("profile")]
    serial = [n for n in imus if r.sources[n].kind == "imu-serial"]
    if imu_source is None and len(imus) > 1 and len(serial) == 1:
        imus = serial  # one serial IMU beside CAN copies of it (a render's outputs): the serial one
    imu_name = _pick(r, imu_source, imu_sources(r) if imu_source else imus, "IMU")
    gnss_name, why = pick_gnss_source(r, gnss_source)
    imu = decode_imu(r, imu_name, dbc, mapping) if imu_name else None
    gnss = decode_gnss(r, gnss_name) if gnss_name else None
    clocks: dict[str, ClockFit] = {}
    skipped: dict[str, dict[str, int]] = {}
    for s in (imu, gnss):
        if s is not None:
            skipped[s.source] = dict(s.skipped)
            if s.clock is not None:
                clocks[s.source] = s.clock
    return DecodedRecording(Path(path), imu, gnss, clocks, skipped, _flat_metadata(r), why)
