"""`hilnav log view`: copy a recording and add Foxglove viewing channels decoded from it.

Everything of the input is copied (sources' raw blocks, truth, events, attachments, metadata,
existing viewing channels); then, decimated to ``rate_hz``:

- GNSS sources: NMEA GGA and UBX NAV-PVT → ``/decoded/<source>_fix`` (``foxglove.LocationFix``;
  altitude above the ellipsoid = GGA MSL altitude + geoid separation, or NAV-PVT height;
  NAV-PVT adds the diagonal ENU covariance from hAcc/vAcc);
- imu-serial sources: control-frame rates and accelerations (SI, native axes) →
  ``/decoded/<source>_imu`` (JSON scalars: ``rate_rps``, ``accel_mps2``);
- truth ``trajectory``: ``lat_rad/lon_rad/h_m`` → ``/decoded/truth_fix``; ``pos_enu_m`` + ``q_bl``
  → ``/decoded/truth_pose`` (``foxglove.PoseInFrame``, frame ``enu``; orientation of the display
  frame X forward/Y left/Z up = q_B^L ⊗ Rz(+90°), so Foxglove's +X arrow is the nose);
  ``vel_enu_mps`` → ``/decoded/truth_vel``;
- truth ``vehicle`` (a simulated vehicle's own values: IAS/TAS, α, β, controls, on_ground, phase,
  wind …, SI, units in the names) → ``/decoded/truth_vehicle`` (JSON scalars for Plot panels).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from daq import foxglove
from daq.recording_format import META_HILNAV, META_SOURCE_PREFIX
from daq.recording_reader import RecordingReader
from daq.recording_writer import RecordingWriter
from nav.exceptions import HilnavError


def parse_gga(sentence: bytes) -> tuple[float, float, float] | None:
    """(lat_deg, lon_deg, h_ell_m) of a GGA sentence with a fix and an altitude, else None.

    Parsed by :func:`daq.nmea.parse_nmea` (pynmeagps, checksum checked); h_ell = MSL altitude +
    geoid separation (0 when the separation is empty).
    """
    from daq.nmea import parse_nmea

    try:
        m = parse_nmea(sentence.strip())
    except HilnavError:
        return None
    if getattr(m, "msgID", "") != "GGA" or not getattr(m, "quality", 0):
        return None
    try:
        lat, lon, alt = float(m.lat), float(m.lon), float(m.alt) + float(m.sep or 0.0)
    except (TypeError, ValueError, AttributeError):
        return None  # an empty field
    if not np.isfinite((lat, lon, alt)).all():
        return None
    return lat, lon, alt


def _gnss_fixes(
    data: bytes, off: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Times (ns), (N, 3) lat_deg/lon_deg/alt_m and optional (N, 3) ENU variances of every fix."""
    from daq.gnss_stream import split_gnss
    from daq.ubx import NAV_PVT_LEN, decode_nav_pvt

    pieces, _ = split_gnss(data)
    ts, rows, cov = [], [], []
    for p in pieces:
        ti = int(t[np.searchsorted(off, p.offset + len(p.data) - 1, side="right") - 1])
        if p.kind == "nmea":
            g = parse_gga(p.data)
            if g is not None:
                ts.append(ti)
                rows.append(g)
                cov.append((np.nan, np.nan, np.nan))
        elif p.data[2:4] == b"\x01\x07" and len(p.data) == 8 + NAV_PVT_LEN:
            d = decode_nav_pvt(p.data[6:-2])
            if int(d["fix_type"][0]) >= 2:
                ts.append(ti)
                rows.append((np.degrees(d["lat_rad"][0]), np.degrees(d["lon_rad"][0]), d["h_ell_m"][0]))
                h, v = float(d["h_acc_m"][0]), float(d["v_acc_m"][0])
                cov.append((h * h, h * h, v * v))
    c = np.array(cov, np.float64).reshape(-1, 3)
    return (
        np.array(ts, np.int64),
        np.array(rows, np.float64).reshape(-1, 3),
        (None if np.isnan(c).all() else c),
    )


def add_viewing_channels(src: str | os.PathLike, dst: str | os.PathLike, rate_hz: float = 10.0) -> list[str]:
    """Write ``dst``: a copy of ``src`` plus decoded viewing channels; returns the names added."""
    if not rate_hz > 0:
        raise HilnavError(f"--rate must be > 0 Hz (got {rate_hz})")
    src, dst = Path(src), Path(dst)
    if dst.exists() and dst.resolve() == src.resolve():
        raise HilnavError(f"{dst}: output must differ from the input")
    r = RecordingReader(src)
    added: list[str] = []
    user_meta = {
        k: v for k, v in r.metadata.items() if k != META_HILNAV and not k.startswith(META_SOURCE_PREFIX)
    }
    with RecordingWriter(dst, metadata=user_meta.pop("recording", None), fsync=False) as w:
        for name, v in user_meta.items():
            w._add_metadata_record(name, v)
        for name, s in r.sources.items():
            w.add_source(name, s.kind, settings=s.settings)
        for b in r.iter_blocks():
            if b.block == "can":
                a = b.arrays
                w.write_can(
                    b.source, a["t_ns"], a["arb_id"], a["dlc"], a["data"], a["flags"], a.get("hw_t_ns")
                )
            else:
                w.write_frames(b.source, b.data, b.offsets, b.t_ns)
        truth = {ch: r.read_truth(ch) for ch in r.truth_channels}
        for ch, arrays in truth.items():
            w.write_truth(ch, arrays["t_ns"], **{k: v for k, v in arrays.items() if k != "t_ns"})
        for e in r.events():
            w.write_event(e.source, e.t_ns, e.kind, e.text)
        for name, data in r.attachments().items():
            w.attach(name, data, r.attachment_info[name][0])
        for name in r.decoded_channels:
            t, msgs = r.read_decoded(name)
            sname, sdict = r.decoded_schema(name)
            sdict = {**(sdict or {"type": "object"}), "title": sname or f"hilnav.{name}"}
            w.write_decoded(name, sname if sname in foxglove.SCHEMAS else sdict, t, msgs)
        for name, s in r.sources.items():
            if s.kind.startswith("gnss"):
                data, off, t = r.read_bytes(name)
                tf, fx, cov = _gnss_fixes(data, off, t)
                keep = foxglove.decimate(tf, rate_hz)
                if keep.size:
                    w.write_location_fix(
                        f"{name}_fix",
                        tf[keep],
                        fx[keep, 0],
                        fx[keep, 1],
                        fx[keep, 2],
                        None if cov is None else cov[keep],
                        frame_id=name,
                    )
                    added.append(f"{name}_fix")
            elif s.kind == "imu-serial":
                from daq.export import _imu_frames

                data, off, t = r.read_bytes(name)
                imu = _imu_frames(data, off, t, s.settings)
                if imu is None or imu["t_ns"].size == 0:
                    continue
                ok = ~np.isnan(imu["rate_rps"]).any(axis=1)
                ti = imu["t_ns"][ok]
                keep = foxglove.decimate(ti, rate_hz)
                w.write_scalars(
                    f"{name}_imu",
                    ti[keep],
                    rate_rps=imu["rate_rps"][ok][keep],
                    accel_mps2=imu["accel_mps2"][ok][keep],
                )
                added.append(f"{name}_imu")
        tr = truth.get("trajectory")
        if tr is not None and tr["t_ns"].size:
            keep = foxglove.decimate(tr["t_ns"], rate_hz)
            t = tr["t_ns"][keep]
            if {"lat_rad", "lon_rad", "h_m"} <= set(tr):
                w.write_location_fix(
                    "truth_fix",
                    t,
                    np.degrees(tr["lat_rad"][keep]),
                    np.degrees(tr["lon_rad"][keep]),
                    tr["h_m"][keep],
                    frame_id="truth",
                )
                added.append("truth_fix")
            if {"pos_enu_m", "q_bl"} <= set(tr):
                # Foxglove's pose arrow is +X: show the X-forward display frame, not body X (right wing)
                q_dl = foxglove.display_attitude(tr["q_bl"][keep])
                w.write_pose("truth_pose", t, tr["pos_enu_m"][keep], q_dl)
                added.append("truth_pose")
            if "vel_enu_mps" in tr:
                w.write_scalars("truth_vel", t, vel_enu_mps=tr["vel_enu_mps"][keep])
                added.append("truth_vel")
        veh = truth.get("vehicle")
        if veh is not None and veh["t_ns"].size:
            keep = foxglove.decimate(veh["t_ns"], rate_hz)
            values = {k: np.asarray(a)[keep].astype(np.float64) for k, a in veh.items()
                      if k != "t_ns" and np.asarray(a).dtype.kind in "fiub"}
            if values:
                w.write_scalars("truth_vehicle", veh["t_ns"][keep], **values)
                added.append("truth_vehicle")
    return added
