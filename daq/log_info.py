"""`hilnav log info`: per-source statistics of a recording (counts, rates, span, errors, gaps).

Serial IMU sources are decoded with ``daq.hg1700.decode_buffer`` (checksum errors, resyncs,
counter gaps); GNSS sources are split with ``daq.gnss_stream.split_gnss`` (sentences and
frames by type, bad checksums); CAN sources are counted per identifier and flag. A *gap* is
an interval between consecutive stored pieces (reads, frames) longer than
``max(2 × 99th percentile of the intervals, 50 ms)`` — robust to bursty sources such as
GNSS (several sentences per epoch) and to rare outages, which are what it finds.
"""

from __future__ import annotations

import datetime as _dt
import os
from collections import Counter
from typing import Any

import numpy as np

from daq.recording_format import (
    CAN_ERROR,
    CAN_EXTENDED,
    CAN_FD,
    CAN_REMOTE,
    CAN_RX,
    DECODED_PREFIX,
    EVENTS_TOPIC,
    META_RECOVERY,
)
from daq.recording_reader import RecordingReader
from nav.exceptions import HilnavError

GAP_MIN_S = 0.05
GAP_P99_FACTOR = 2


def _span(t: np.ndarray) -> dict[str, Any]:
    if t.size == 0:
        return {"start_ns": None, "end_ns": None, "duration_s": 0.0}
    return {"start_ns": int(t[0]), "end_ns": int(t[-1]), "duration_s": (int(t[-1]) - int(t[0])) / 1e9}


def _gaps(t: np.ndarray) -> dict[str, Any]:
    if t.size < 3:
        return {"gaps": 0, "largest_gap_s": 0.0, "gap_threshold_s": None}
    d = np.diff(t)
    thr = max(GAP_P99_FACTOR * float(np.percentile(d, 99)), GAP_MIN_S * 1e9)
    big = d > thr
    return {
        "gaps": int(big.sum()),
        "largest_gap_s": float(d.max()) / 1e9,
        "gap_threshold_s": thr / 1e9,
        "first_gap_at_ns": int(t[1:][big][0]) if big.any() else None,
    }


def _rate(n: int, span: dict[str, Any]) -> float | None:
    """Events per second over the span from the first to the last: (n − 1) intervals."""
    return (n - 1) / span["duration_s"] if span["duration_s"] > 0 and n > 1 else None


def _decode_can(
    c: dict[str, np.ndarray], settings: dict, dbc: Any = None, mapping: Any = None
) -> dict[str, Any]:
    """IMU cycles decoded with the CAN profile the source names (or --dbc/--mapping)."""
    from daq.can_profile import frames_of, profile_for

    prof, what = profile_for(settings, dbc, mapping)
    if prof is None:
        return {"decoder": what}
    fr = frames_of(c)
    out: dict[str, Any] = {"decoder": f"can profile ({what})"}
    d = prof.decode_inertial(fr)
    if d:
        k = d["complete"]
        out.update(
            cycles=int(k.size),
            incomplete_cycles=int(np.count_nonzero(~k)),
            counter_gaps=int(np.count_nonzero(d["counter_gap"])),
            cycles_missed=int(d["counter_gap"].sum()),
        )
    if prof.control_messages:
        dc = prof.decode_control(fr)
        if dc and dc["complete"].size:
            out.update(
                control_slots=int(dc["complete"].size),
                incomplete_control_slots=int(np.count_nonzero(~dc["complete"])),
                control_counter_gaps=int(np.count_nonzero(dc["counter_gap"])),
            )
    return out


def _decode_imu(data: bytes, settings: dict) -> dict[str, Any]:
    """HG1700-style statistics via the serial codec."""
    try:
        from daq.hg1700 import decode_buffer
    except ImportError:  # codec not installed: raw statistics only
        return {"decoder": "not available"}
    profile = settings.get("profile", "hg1700-ag58")
    try:
        _frames, st = decode_buffer(data, profile)
    except HilnavError as exc:
        return {"decoder": f"error: {exc}"}
    return {"decoder": f"hg1700 ({profile})", **st.as_dict()}


def _decode_gnss(data: bytes) -> dict[str, Any]:
    try:
        from daq.gnss_stream import split_gnss
    except ImportError:
        return {"decoder": "not available"}
    pieces, st = split_gnss(data)
    types: Counter[str] = Counter()
    for p in pieces:
        if p.kind == "nmea":
            types[p.data[3:6].decode("ascii", "replace")] += 1
        else:
            types[f"UBX-{p.data[2]:02X}-{p.data[3]:02X}"] += 1
    return {"decoder": "nmea/ubx splitter", **st.as_dict(), "by_type": dict(sorted(types.items()))}


def recording_info(
    path: str | os.PathLike, decode: bool = True, dbc: Any = None, mapping: Any = None
) -> dict[str, Any]:
    """Everything `hilnav log info` prints, as a JSON-able dict (``dbc``/``mapping``: the CAN
    profile to decode CAN sources with, instead of the one their settings name)."""
    r = RecordingReader(path)
    out: dict[str, Any] = {
        "file": str(r.path),
        "bytes": r.size,
        "format_version": r.format_version,
        "library": r.header.library,
        "metadata": r.metadata,
        "attachments": {k: {"media_type": m, "bytes": n} for k, (m, n) in r.attachment_info.items()},
        "recovered": META_RECOVERY in r.metadata,
        "sources": {},
        "truth": {},
        "decoded": {},
        "events": [],
    }
    for name, src in r.sources.items():
        s: dict[str, Any] = {
            "kind": src.kind,
            "topic": src.topic,
            "settings": src.settings,
            "blocks": r.message_count(src.topic),
        }
        if src.kind == "can":
            c = r.read_can(name)
            t = c["t_ns"]
            span = _span(t)
            ids, counts = np.unique(c["arb_id"], return_counts=True)
            s.update(
                frames=int(t.size),
                **span,
                frames_per_s=_rate(t.size, span),
                **_gaps(t),
                by_id={f"{int(i):#x}": int(n) for i, n in zip(ids, counts, strict=True)},
                extended=int(np.count_nonzero(c["flags"] & CAN_EXTENDED)),
                remote=int(np.count_nonzero(c["flags"] & CAN_REMOTE)),
                error_frames=int(np.count_nonzero(c["flags"] & CAN_ERROR)),
                rx=int(np.count_nonzero(c["flags"] & CAN_RX)),
                fd=int(np.count_nonzero(c["flags"] & CAN_FD)),
            )
            if decode:
                s["decoded"] = _decode_can(c, src.settings, dbc, mapping)
        else:
            data, _off, t = r.read_bytes(name)
            span = _span(t)
            s.update(
                pieces=int(t.size),
                data_bytes=len(data),
                **span,
                pieces_per_s=_rate(t.size, span),
                bytes_per_s=_rate(len(data), span),
                **_gaps(t),
            )
            if decode and src.kind == "imu-serial":
                s["decoded"] = _decode_imu(data, src.settings)
                if "frames" in s["decoded"]:
                    s["decoded"]["frames_per_s"] = _rate(s["decoded"]["frames"], span)
            elif decode:
                s["decoded"] = _decode_gnss(data)
        out["sources"][name] = s
    for ch in r.truth_channels:
        tr = r.read_truth(ch)
        span = _span(tr["t_ns"])
        out["truth"][ch] = {
            "rows": int(tr["t_ns"].size),
            **span,
            "rows_per_s": _rate(tr["t_ns"].size, span),
            "arrays": {k: [str(v.dtype), list(v.shape[1:])] for k, v in tr.items() if k != "t_ns"},
        }
    for name in r.decoded_channels:
        ch = r.topics[DECODED_PREFIX + name]
        out["decoded"][name] = {"messages": r.message_count(DECODED_PREFIX + name), "schema_id": ch.schema_id}
    if EVENTS_TOPIC in r.topics:
        out["events"] = [e.__dict__ for e in r.events()]
    return out


def _t(ns: int | None) -> str:
    if ns is None:
        return "-"
    if ns > 10**17:  # UTC-like epoch time
        return _dt.datetime.fromtimestamp(ns / 1e9, _dt.UTC).isoformat(timespec="milliseconds")
    return f"{ns / 1e9:.3f} s"


def _ids(by_id: dict[str, int], n: int = 12) -> str:
    items = [f"{k}: {v}" for k, v in by_id.items()]
    return "{" + ", ".join(items[:n]) + (f", … {len(items) - n} more" if len(items) > n else "") + "}"


def format_info(info: dict[str, Any]) -> str:
    """Human-readable rendering of recording_info()."""
    L = [
        f"{info['file']}: {info['bytes']} bytes, hilnav recording format {info['format_version']}"
        + (" (recovered)" if info["recovered"] else "")
    ]
    for name, rec in info["metadata"].items():
        L.append(f"  metadata {name}: " + ", ".join(f"{k}={v}" for k, v in rec.items()))
    for name, s in info["sources"].items():
        L.append(
            f"source {name} [{s['kind']}] {s['topic']}: {s['blocks']} blocks, "
            f"{_t(s['start_ns'])} .. {_t(s['end_ns'])} ({s['duration_s']:.3f} s)"
        )
        if s["kind"] == "can":
            fr = s["frames_per_s"] or 0.0
            L.append(
                f"  {s['frames']} frames ({fr:.1f}/s), ids {_ids(s['by_id'])}, "
                f"error frames {s['error_frames']}, "
                f"remote {s['remote']}, extended {s['extended']}, fd {s['fd']}"
            )
            d = s.get("decoded")
            if d:
                L.append("  decoded: " + ", ".join(f"{k}={v}" for k, v in d.items()))
        else:
            pr, br = s["pieces_per_s"] or 0.0, s["bytes_per_s"] or 0.0
            L.append(f"  {s['pieces']} pieces ({pr:.1f}/s), {s['data_bytes']} bytes ({br:.0f} B/s)")
            d = s.get("decoded")
            if d:
                L.append("  decoded: " + ", ".join(f"{k}={v}" for k, v in d.items()))
        L.append(
            f"  gaps: {s['gaps']} (threshold {s['gap_threshold_s']} s), largest interval "
            f"{s['largest_gap_s']:.3f} s"
        )
    for name, tr in info["truth"].items():
        L.append(
            f"truth {name}: {tr['rows']} rows, {tr['duration_s']:.3f} s, arrays "
            + ", ".join(f"{k} {v[0]}{tuple(v[1])}" for k, v in tr["arrays"].items())
        )
    for name, d in info["decoded"].items():
        L.append(f"decoded {name}: {d['messages']} messages")
    for name, a in info["attachments"].items():
        L.append(f"attachment {name} ({a['media_type']}, {a['bytes']} bytes)")
    L.append(f"events: {len(info['events'])}")
    for e in info["events"]:
        L.append(f"  {_t(e['t_ns'])} {e['source']} {e['kind']}: {e['text']}")
    return "\n".join(L)
