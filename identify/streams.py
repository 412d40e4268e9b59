"""What the identifier needs from a recording: IMU increments and GNSS fixes in SI, one clock.

:func:`load_inputs` reads a hilnav recording through the decoded-streams layer
(``daq.decode.decode_recording``) and returns :class:`IdentInputs`: body-axis
Δθ/Δv per inertial frame on the recording clock, with dropped frames filled (:func:`fill_imu_gaps`),
the valid GNSS epochs, the Earth model and antenna lever arm from the recording's metadata, and
the recording's SHA-256. :func:`inputs_from_arrays` builds the same from arrays (tests, benchmarks).

Bad input raises :class:`HilnavError` saying what cannot be identified and why: no IMU, no GNSS,
gaps longer than the loops can bridge, a file that is not a hilnav recording.
"""

from __future__ import annotations

import hashlib
import json
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nav.constants import NS_PER_S
from nav.earth import SPHERE, WGS84, Earth
from nav.exceptions import HilnavError

#: longest IMU gap that is filled (the missing increments taken as the mean of the two frames
#: around it); a longer one makes the run unusable for the loops
MAX_IMU_GAP_S = 0.5
#: longest GNSS gap the identification accepts (the loops hold the last mismatch for 1 s and then
#: run open; a longer outage breaks the loop model the regression relies on)
MAX_GNSS_GAP_S = 2.0


@dataclass
class IdentInputs:
    """Everything the identification runs on (SI, body axes B: X right, Y forward, Z up)."""

    imu_t_ns: np.ndarray  #: (N,) int64, end of each increment's interval
    dtheta: np.ndarray  #: (N, 3) rad
    dv: np.ndarray  #: (N, 3) m/s
    dt_s: float
    gnss_t_ns: np.ndarray  #: (M,) int64 time tag of each valid epoch on the same clock
    gnss_vel: np.ndarray  #: (M, 3) m/s ENU (Up NaN when the receiver gives none)
    gnss_lat: np.ndarray
    gnss_lon: np.ndarray
    gnss_h: np.ndarray
    earth: Earth = SPHERE
    lever_arm_b_m: np.ndarray | None = None
    imu_filled: int = 0  #: increments filled into gaps
    path: str = ""
    sha256: str = ""
    notes: list[str] = field(default_factory=list)
    metadata: dict[str, Any] = field(default_factory=dict)
    imu_source: str = ""  #: the recording's source the increments came from
    gnss_source: str = ""  #: the recording's source the GNSS epochs came from
    gnss_source_reason: str = ""  #: why that one (named, the only one, UBX preferred over NMEA)

    @property
    def duration_s(self) -> float:
        return float(self.imu_t_ns[-1] - self.imu_t_ns[0]) / NS_PER_S + self.dt_s


def fill_imu_gaps(
    t_ns: np.ndarray, dtheta: np.ndarray, dv: np.ndarray, dt_s: float, max_gap_s: float = MAX_IMU_GAP_S
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Put every increment on its slot of the nominal schedule and fill missing slots with the
    mean of the increments around the gap (a dropped 10 ms frame would otherwise lose its
    rotation: 2 mrad in a 0.2 rad/s turn). Returns (t_ns, dtheta, dv, number filled)."""
    t = np.asarray(t_ns, np.int64)
    if len(t) < 2:
        raise HilnavError("the IMU stream has fewer than 2 increments: nothing can be identified")
    if np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0))
        raise HilnavError(f"IMU increment times are not increasing at frame {k + 1}: a broken stream")
    dt_ns = round(dt_s * NS_PER_S)
    slot = np.rint((t - t[0]) / dt_ns).astype(np.int64)
    if np.any(np.diff(slot) == 0):
        k = int(np.argmax(np.diff(slot) == 0))
        raise HilnavError(
            f"two IMU increments fall on one {dt_s * 1e3:g} ms slot at frame {k + 1} "
            f"(t = {(t[k + 1] - t[0]) / 1e9:.3f} s): the stream's times are broken"
        )
    step = np.diff(slot)
    big = step > 1 + round(max_gap_s / dt_s)
    if np.any(big):
        k = int(np.argmax(big))
        raise HilnavError(
            f"IMU gap of {(step[k] - 1) * dt_s:.3f} s at t = {(t[k] - t[0]) / 1e9:.1f} s: longer than "
            f"{max_gap_s:g} s, the rotation lost in it cannot be restored; identify the parts before "
            "and after it separately"
        )
    n = int(slot[-1]) + 1
    if n == len(t):
        return t, np.asarray(dtheta, float), np.asarray(dv, float), 0
    out_t = t[0] + np.arange(n, dtype=np.int64) * dt_ns
    out_t[slot] = t
    th = np.empty((n, 3))
    vv = np.empty((n, 3))
    have = np.zeros(n, bool)
    have[slot] = True
    th[slot] = dtheta
    vv[slot] = dv
    miss = np.flatnonzero(~have)
    prev = slot[np.searchsorted(slot, miss) - 1]
    nxt = slot[np.searchsorted(slot, miss)]
    th[miss] = 0.5 * (th[prev] + th[nxt])
    vv[miss] = 0.5 * (vv[prev] + vv[nxt])
    return out_t, th, vv, len(miss)


def _check_gnss_gaps(t_ns: np.ndarray, t0_ns: int, max_gap_s: float) -> None:
    if len(t_ns) < 2:
        raise HilnavError(
            "no GNSS velocity in the recording (fewer than 2 valid epochs): the correction "
            "loops cannot run, nothing can be identified"
        )
    gaps = np.diff(t_ns) / NS_PER_S
    if np.any(gaps > max_gap_s):
        k = int(np.argmax(gaps > max_gap_s))
        raise HilnavError(
            f"GNSS gap of {gaps[k]:.1f} s at t = {(t_ns[k] - t0_ns) / 1e9:.1f} s "
            f"(longer than {max_gap_s:g} s): "
            "the loops run open there and the loop model no longer holds; identify the parts before "
            "and after it separately"
        )


def inputs_from_arrays(
    imu_t_ns: np.ndarray,
    dtheta: np.ndarray,
    dv: np.ndarray,
    dt_s: float,
    gnss_t_ns: np.ndarray,
    gnss_vel: np.ndarray,
    gnss_lat: np.ndarray,
    gnss_lon: np.ndarray,
    gnss_h: np.ndarray,
    *,
    earth: Earth = SPHERE,
    lever_arm_b_m: np.ndarray | None = None,
    gnss_valid: np.ndarray | None = None,
    max_gnss_gap_s: float = MAX_GNSS_GAP_S,
) -> IdentInputs:
    """Validated :class:`IdentInputs` from arrays (body-axis increments, valid or flagged epochs)."""
    th = np.asarray(dtheta, float)
    vv = np.asarray(dv, float)
    if th.ndim != 2 or th.shape[1] != 3 or vv.shape != th.shape or len(imu_t_ns) != len(th):
        raise HilnavError(
            f"IMU arrays do not match: t {np.shape(imu_t_ns)}, dtheta {th.shape}, dv {vv.shape}"
        )
    ok = np.isfinite(th).all(1) & np.isfinite(vv).all(1)
    t = np.asarray(imu_t_ns, np.int64)[ok]
    t, th, vv, filled = fill_imu_gaps(t, th[ok], vv[ok], dt_s)
    gt = np.asarray(gnss_t_ns, np.int64)
    gv = np.asarray(gnss_vel, float).reshape(-1, 3)
    keep = np.isfinite(gv[:, :2]).all(1) & np.isfinite(np.asarray(gnss_lat, float))
    if gnss_valid is not None:
        keep &= np.asarray(gnss_valid, bool)
    order = np.argsort(gt[keep], kind="stable")
    gt = gt[keep][order]
    _check_gnss_gaps(
        gt[(gt >= t[0]) & (gt <= t[-1])] if np.any((gt >= t[0]) & (gt <= t[-1])) else gt,
        int(t[0]),
        max_gnss_gap_s,
    )
    return IdentInputs(
        imu_t_ns=t,
        dtheta=th,
        dv=vv,
        dt_s=float(dt_s),
        gnss_t_ns=gt,
        gnss_vel=gv[keep][order],
        gnss_lat=np.asarray(gnss_lat, float)[keep][order],
        gnss_lon=np.asarray(gnss_lon, float)[keep][order],
        gnss_h=np.asarray(gnss_h, float)[keep][order],
        earth=earth,
        lever_arm_b_m=None if lever_arm_b_m is None else np.asarray(lever_arm_b_m, float),
        imu_filled=filled,
    )


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _scene_json(meta: dict[str, dict[str, str]]) -> dict[str, Any]:
    try:
        return json.loads(meta.get("scene", {}).get("json", "{}") or "{}")
    except json.JSONDecodeError:
        return {}


def earth_from_metadata(meta: dict[str, dict[str, str]]) -> Earth | None:
    """The Earth model a recording names (``recording.earth``: sphere or wgs84), or None."""
    kind = meta.get("recording", {}).get("earth", "")
    if kind == "sphere":
        return SPHERE
    if kind == "wgs84":
        return WGS84
    return None


def lever_arm_from_metadata(meta: dict[str, dict[str, str]]) -> np.ndarray | None:
    """Antenna lever arm in B (m) from the recording's scene (``sensors.gnss.lever_arm_b_m``) or a
    ``recording.lever_arm_b_m`` metadata key (JSON list), or None."""
    rec = meta.get("recording", {}).get("lever_arm_b_m")
    if rec:
        try:
            v = np.asarray(json.loads(rec), float).reshape(3)
            return v
        except (ValueError, json.JSONDecodeError):
            raise HilnavError(
                f"recording metadata lever_arm_b_m is not a list of 3 numbers: {rec!r}"
            ) from None
    la = ((_scene_json(meta).get("sensors") or {}).get("gnss") or {}).get("lever_arm_b_m")
    return None if la is None else np.asarray(la, float).reshape(3)


def load_inputs(
    path: str | Path,
    *,
    imu_source: str | None = None,
    gnss_source: str | None = None,
    earth: Earth | None = None,
    lever_arm_b_m: np.ndarray | None = None,
) -> IdentInputs:
    """Decode a recording into :class:`IdentInputs` (Earth model and lever arm from its metadata
    unless given)."""
    from daq.decode import decode_recording
    from daq.recording_reader import RecordingReader

    p = Path(path)
    # the file's SHA-256 (for the provenance) on a second thread while the streams decode: hashlib
    # releases the GIL, so the extra read of the file costs no wall time on a two-core machine
    with ThreadPoolExecutor(max_workers=1) as pool:
        sha = pool.submit(file_sha256, p)
        try:
            dec = decode_recording(p, imu_source=imu_source, gnss_source=gnss_source)
        except BaseException:
            sha.cancel()
            raise
        digest = sha.result()
    imu, gnss = dec.imu, dec.gnss
    if imu is None or len(imu.t_ns) < 2:
        raise HilnavError(f"{p}: no IMU increments (no inertial frames decoded): nothing can be identified")
    if gnss is None:
        raise HilnavError(
            f"{p}: no GNSS source: the correction loops need GNSS velocity; nothing can be identified"
        )
    full = RecordingReader(p).metadata
    e = earth or earth_from_metadata(full) or SPHERE
    la = lever_arm_b_m if lever_arm_b_m is not None else lever_arm_from_metadata(full)
    valid = np.asarray(getattr(gnss, "valid", np.ones(len(gnss.t_ns), bool)), bool)
    h = np.asarray(gnss.h_ell_m, float)
    out = inputs_from_arrays(
        imu.t_ns,
        imu.dtheta_rad,
        imu.dv_mps,
        float(imu.dt_s),
        gnss.t_ns,
        gnss.vel_enu_mps,
        gnss.lat_rad,
        gnss.lon_rad,
        h,
        earth=e,
        lever_arm_b_m=la,
        gnss_valid=valid,
    )
    out.path = str(p)
    out.sha256 = digest
    out.metadata = full
    out.imu_source, out.gnss_source, out.gnss_source_reason = imu.source, gnss.source, dec.gnss_choice
    if out.imu_filled:
        out.notes.append(
            f"{out.imu_filled} missing IMU increment(s) filled with the mean of their neighbours"
        )
    for src, counts in (dec.skipped or {}).items():
        bad = {k: v for k, v in counts.items() if v and "ignored" not in k}  # unused sentence types
        if bad:
            out.notes.append(f"{src}: skipped " + ", ".join(f"{v} {k}" for k, v in bad.items()))
    return out
