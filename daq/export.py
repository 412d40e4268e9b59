"""`hilnav log export`: a recording to NumPy .npz, CSV, or (CAN sources) Vector BLF / ASC.

One file per source or channel, in ``out_dir``:

- ``<source>.npz|.csv`` raw wire data: bytes sources as the piece table (``t_ns``, ``offset``,
  ``length`` and, in npz, the ``data`` bytes; in CSV the piece as hex); CAN sources as
  ``t_ns, arb_id, dlc, data, flags`` (CSV: flag columns and the payload as hex).
- ``<source>_imu.npz|.csv`` for imu-serial sources: frames decoded with ``daq.hg1700``
  (SI columns such as ``rate_x_rps``, ``dv_x_mps``; ``t_ns`` = time of the piece holding the
  frame's last byte, i.e. when it was completely received / its scheduled time).
- ``<source>_imu.npz|.csv`` for CAN sources whose settings name a CAN profile (``dbc`` or
  ``profile``; or ``--dbc``/``--mapping``): 100 Hz cycles decoded with :func:`daq.decode.can_cycles`
  (``dtheta_x_rad``…, ``dv_x_mps``…, ``counter``, ``complete``, ``counter_gap``, ``t_ns`` of the
  closing frame). CAN FD frames: ``data`` (N, 64), ``dlc`` = byte length, CSV ``is_fd``.
- ``<source>_sentences.csv`` for GNSS sources: each NMEA sentence (text) or UBX frame (hex)
  with its ``t_ns``.
- ``<source>_fix.npz|.csv`` for GNSS sources: one row per navigation epoch from
  :func:`daq.decode.decode_gnss` (NMEA GGA + RMC/ZDA date + RMC/VTG velocity, UBX NAV-PVT;
  both of one epoch merged): ``t_ns`` the epoch's own time mapped to the recording clock,
  ``t_gps_ns`` as stated, ``source`` 0 NMEA / 1 NAV-PVT, ``lat_rad``, ``lon_rad``, ``h_ell_m``,
  ``h_msl_m``, ``vel_e_mps``…, ``valid``, ``n_sat``, ``receive_t_ns`` (stored time of the
  epoch's first message). Malformed messages are counted and skipped, never fatal.
- ``truth_<channel>.npz|.csv``: truth arrays; CSV columns expand vectors with the axis in the
  name (``vel_enu_mps`` → ``vel_e_mps, vel_n_mps, vel_u_mps``; ``omega_bl_b_rps`` →
  ``omega_bl_b_x_rps``…; quaternions ``q_bl`` → ``q_bl_0…3``).
- ``<source>.blf|.asc`` with ``--format blf|asc`` via python-can's writers (timestamps s).
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from daq.decode import can_cycles, decode_gnss, piece_time, serial_frames
from daq.recording_format import CAN_BRS, CAN_ERROR, CAN_ESI, CAN_EXTENDED, CAN_FD, CAN_REMOTE, CAN_RX
from daq.recording_reader import RecordingReader
from nav.exceptions import HilnavError

FORMATS = ("npz", "csv", "blf", "asc")
_AXES = {"enu": "enu", "ned": "ned", "xyz": "xyz"}
#: trailing name tokens read as units: vector/matrix indices go before them
UNIT_TOKENS = frozenset(
    "m mps mps2 m2 rad rps radps rad2 deg degps s ns us ms hz counts lsb pa k degc g ftps mg dph".split()
)


def column_names(name: str, trailing: tuple[int, ...]) -> list[str]:
    """CSV column names for an array ``name`` with trailing shape, axis/index before the unit."""
    if trailing == ():
        return [name]
    k = int(np.prod(trailing))
    tok = name.split("_")
    for i, t in enumerate(tok):
        if t in _AXES and trailing == (3,):
            return ["_".join([*tok[:i], a, *tok[i + 1 :]]) for a in t]
    if len(trailing) == 2:
        labels = [f"{r + 1}{c + 1}" for r in range(trailing[0]) for c in range(trailing[1])]
    elif trailing == (3,) and not name.startswith("q"):
        labels = list("xyz")
    else:
        labels = [str(j) for j in range(k)]
    if len(tok) > 1 and tok[-1] in UNIT_TOKENS:
        return ["_".join([*tok[:-1], lab, tok[-1]]) for lab in labels]
    return [f"{name}_{lab}" for lab in labels]


def _write_csv(path: Path, cols: dict[str, np.ndarray]) -> None:
    header: list[str] = []
    flat: list[np.ndarray] = []
    for name, a in cols.items():
        a = np.asarray(a)
        header += column_names(name, a.shape[1:])
        flat.append(a.reshape(a.shape[0], math.prod(a.shape[1:])) if a.ndim > 1 else a[:, None])
    n = flat[0].shape[0] if flat else 0
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        pieces = [x.tolist() for x in flat]
        for i in range(n):
            w.writerow([v for p in pieces for v in p[i]])


def _imu_frames(data: bytes, off: np.ndarray, t: np.ndarray, settings: dict) -> dict[str, np.ndarray]:
    """Every message of an imu-serial source (:func:`daq.decode.serial_frames`; also used by daq.view)."""
    return serial_frames(data, off, t, settings.get("profile", "hg1700-ag58"))[0]


def _xyz(name: str, a: np.ndarray, unit: str) -> dict[str, np.ndarray]:
    return {f"{name}_{c}_{unit}": a[:, i] for i, c in enumerate("xyz")}


def _can_imu(
    c: dict[str, np.ndarray], settings: dict, dbc: Any = None, mapping: Any = None
) -> dict[str, np.ndarray] | None:
    """IMU cycles of a CAN source in SI (native axes), via the CAN profile it names (or dbc/mapping)."""
    d, _, _ = can_cycles(c, settings, dbc, mapping)
    if d is None:
        return None
    return {
        "t_ns": d["t_ns"],
        "counter": d["counter"],
        **_xyz("dtheta", d["dtheta_rad"], "rad"),
        **_xyz("dv", d["dv_mps"], "mps"),
        "status1": d["status1"],
        "status2": d["status2"],
        "complete": d["complete"],
        "counter_gap": d["counter_gap"],
    }


def _gnss_table(r: RecordingReader, name: str) -> dict[str, np.ndarray] | None:
    """GNSS epochs in SI (:func:`daq.decode.decode_gnss`): ``t_ns`` the epoch's own time on the
    recording clock, ``t_gps_ns`` as stated, ``source`` 0 NMEA / 1 NAV-PVT, ``receive_t_ns``."""
    g = decode_gnss(r, name)
    if not len(g):
        return None
    v = g.vel_enu_mps
    return {
        "t_ns": g.t_ns,
        "t_gps_ns": g.t_gps_ns,
        "source": g.kind.astype(np.int64),
        "lat_rad": g.lat_rad,
        "lon_rad": g.lon_rad,
        "h_ell_m": g.h_ell_m,
        "h_msl_m": g.h_msl_m,
        **{f"vel_{c}_mps": v[:, i] for i, c in enumerate("enu")},
        "valid": g.valid,
        "n_sat": g.n_sat,
        "receive_t_ns": g.receive_t_ns,
    }


def export(
    path: str | os.PathLike,
    out_dir: str | os.PathLike,
    fmt: str = "npz",
    dbc: Any = None,
    mapping: Any = None,
) -> list[Path]:
    """Export every source and truth channel of a recording; returns the files written.

    CAN sources whose settings name a CAN profile (or with ``dbc``/``mapping``) also get
    ``<source>_imu`` (decoded cycles in SI); GNSS sources get ``<source>_fix`` (solutions in SI).
    """
    if fmt not in FORMATS:
        raise HilnavError(f"export format {fmt!r} unknown (allowed: {', '.join(FORMATS)})")
    r = RecordingReader(path)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise HilnavError(f"cannot create output folder {out}: {exc.strerror}") from None
    written: list[Path] = []
    if fmt in ("blf", "asc"):
        cans = [n for n, s in r.sources.items() if s.kind == "can"]
        if not cans:
            raise HilnavError(
                f"{r.path}: no CAN source to export as {fmt} "
                f"(sources: {', '.join(f'{n} [{s.kind}]' for n, s in r.sources.items()) or 'none'})"
            )
        for n in cans:
            written.append(_export_can_log(r.read_can(n), out / f"{n}.{fmt}", fmt))
        return written
    for name, src in r.sources.items():
        if src.kind == "can":
            c = r.read_can(name)
            if fmt == "npz":
                written.append(_savez(out / f"{name}.npz", c))
            else:
                fl = c["flags"]
                cols = {
                    "t_ns": c["t_ns"],
                    "arb_id": c["arb_id"],
                    "dlc": c["dlc"],
                    "is_extended": (fl & CAN_EXTENDED) > 0,
                    "is_remote": (fl & CAN_REMOTE) > 0,
                    "is_error": (fl & CAN_ERROR) > 0,
                    "is_rx": (fl & CAN_RX) > 0,
                    "is_fd": (fl & CAN_FD) > 0,
                    "hw_t_ns": c["hw_t_ns"],
                }
                p = out / f"{name}.csv"
                _write_csv_with_hex(
                    p,
                    cols,
                    "data_hex",
                    [bytes(row[:k]).hex() for row, k in zip(c["data"], c["dlc"].tolist(), strict=True)],
                )
                written.append(p)
            imu = _can_imu(c, src.settings, dbc, mapping)
            if imu is not None:
                written.append(_table(out / f"{name}_imu.{fmt}", imu, fmt))
            continue
        data, off, t = r.read_bytes(name)
        length = np.diff(np.append(off, len(data)))
        if fmt == "npz":
            written.append(
                _savez(
                    out / f"{name}.npz",
                    {"t_ns": t, "offset": off, "length": length, "data": np.frombuffer(data, np.uint8)},
                )
            )
        else:
            p = out / f"{name}.csv"
            _write_csv_with_hex(
                p,
                {"t_ns": t, "offset": off, "length": length},
                "data_hex",
                [data[a : a + n].hex() for a, n in zip(off.tolist(), length.tolist(), strict=True)],
            )
            written.append(p)
        if src.kind == "imu-serial":
            written.append(_table(out / f"{name}_imu.{fmt}", _imu_frames(data, off, t, src.settings), fmt))
        else:
            if fmt == "csv":
                written.append(_export_sentences(data, off, t, out / f"{name}_sentences.csv"))
            fix = _gnss_table(r, name) if src.kind.startswith("gnss") else None
            if fix is not None:
                written.append(_table(out / f"{name}_fix.{fmt}", fix, fmt))
    for ch in r.truth_channels:
        tr = r.read_truth(ch)
        if fmt == "npz":
            written.append(_savez(out / f"truth_{ch}.npz", tr))
        else:
            p = out / f"truth_{ch}.csv"
            _write_csv(p, tr)
            written.append(p)
    return written


def _table(p: Path, cols: dict[str, np.ndarray], fmt: str) -> Path:
    if fmt == "npz":
        return _savez(p, cols)
    _write_csv(p, {k: v.astype(np.int64) if v.dtype == bool else v for k, v in cols.items()})
    return p


def _savez(p: Path, arrays: dict[str, np.ndarray]) -> Path:
    np.savez(p, **arrays)
    return p


def _write_csv_with_hex(p: Path, cols: dict[str, np.ndarray], hex_name: str, hexes: list[str]) -> None:
    header = [*list(cols), hex_name]
    vals = [np.asarray(v).astype(np.int64).tolist() for v in cols.values()]
    with open(p, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for i, h in enumerate(hexes):
            w.writerow([v[i] for v in vals] + [h])


def _export_sentences(data: bytes, off: np.ndarray, t: np.ndarray, p: Path) -> Path:
    from daq.gnss_stream import split_gnss

    pieces, _ = split_gnss(data)
    pos = np.array([q.offset + len(q.data) - 1 for q in pieces], np.int64)
    tq = piece_time(off, t, pos) if pieces else np.zeros(0, np.int64)
    with open(p, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_ns", "offset", "kind", "text_or_hex"])
        for q, ti in zip(pieces, tq.tolist(), strict=True):
            txt = q.data.decode("ascii").rstrip("\r\n") if q.kind == "nmea" else q.data.hex()
            w.writerow([ti, q.offset, q.kind, txt])
    return p


def _export_can_log(c: dict[str, np.ndarray], p: Path, fmt: str) -> Path:
    import can

    writer = can.BLFWriter(str(p)) if fmt == "blf" else can.ASCWriter(str(p))
    try:
        fl = c["flags"].tolist()
        for ts, i, dlc, d, f in zip(
            c["t_ns"].tolist(), c["arb_id"].tolist(), c["dlc"].tolist(), c["data"], fl, strict=True
        ):
            writer.on_message_received(
                can.Message(
                    timestamp=ts / 1e9,
                    arbitration_id=i,
                    is_extended_id=bool(f & CAN_EXTENDED),
                    is_remote_frame=bool(f & CAN_REMOTE),
                    is_error_frame=bool(f & CAN_ERROR),
                    is_rx=bool(f & CAN_RX),
                    is_fd=bool(f & CAN_FD),
                    bitrate_switch=bool(f & CAN_BRS),
                    error_state_indicator=bool(f & CAN_ESI),
                    dlc=dlc,
                    data=b"" if f & CAN_REMOTE else bytes(d[:dlc]),
                    channel=0,
                )
            )
    finally:
        writer.stop()
    return p
