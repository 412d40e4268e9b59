"""Session planning: open the recording, map sources to outputs, compute line and bus loads.

:func:`validate` is what a session request goes through before any port exists. It refuses a
session with a :class:`ReplayConfigError` that says what to fix when

- the recording cannot be read, or a mapping names a source/output that does not exist, or sends a
  CAN source to a serial output (or the reverse);
- a serial line would be loaded above ``max_load`` (80 %): bytes/s of the sources mapped to it ×
  bits per byte of the frame format (8N1: 10) × the rate factor / baud;
- a CAN bus would be loaded above ``max_load`` with worst-case bit stuffing.

Loads are measured on the recording itself: the first ``SAMPLE_S`` seconds from the start time
(the whole recording when shorter) — streaming, one block at a time. Where the line rate is real (a
serial device, a pty paced byte by byte, a non-virtual CAN interface) the load is checked at the
session's rate factor; a plain pty, the virtual CAN adapter and python-can's ``virtual`` bus do not
enforce a rate, so there the check is at real time (rate 1: the line they stand in for), and the
load at the session's rate is reported beside it. As-fast-as-possible sessions are not checked.

Default mapping (when the request gives none for a source): a source goes to the output of the
same name; else an ``imu-serial`` source to the output named ``imu``, a ``gnss-*`` source to the
output named ``gnss``, a ``can`` source to the output named ``can`` or to the only CAN output.
Sources left unmapped are not played (listed in the plan).

Recording times (``start_s``, ``seek``, fault ``at_s``, status ``position_s``) are seconds from
the recording's time origin (:func:`time_origin`): 0 of the scene clock for a rendered recording,
the first piece for a logged one (whose times are host UTC nanoseconds).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from daq.imu_profile import PROFILES
from daq.recording import RecordingReader
from daq.recording_format import BYTES_KINDS, CAN_EXTENDED, CAN_FD
from nav.exceptions import HilnavError
from replay.config import FAULT_KINDS, GNSS_FAULTS, IMU_FAULTS, OutputSpec, ReplayConfigError, SessionConfig

NS = 1_000_000_000
SAMPLE_S = 60.0
DAY_NS = 86_400 * NS
SERIAL_KINDS = ("pty", "serial")
CAN_KINDS = ("can", "slcan-pty")
DEFAULT_BAUD = {"imu-serial": 1_000_000}  # the HG4930-family async link; gnss: 115200
DEFAULT_BITRATE = 1_000_000
UNENFORCED_CAN = ("virtual",)


def time_origin(first_ns: int) -> int:
    """Recording time 0: the scene clock's zero for a rendered recording (its pieces start near 0),
    the first piece for a logged one (host UTC nanoseconds)."""
    return 0 if first_ns < DAY_NS else int(first_ns)


def can_frame_bits(dlc: np.ndarray, flags: np.ndarray) -> np.ndarray:
    """Worst-case bits on the wire per frame (stuff bits included, interframe space of 3 included).

    Classic: std id 47 + 8n bits of which 34 + 8n are stuffable, ext id 67 + 8n (54 + 8n
    stuffable); worst case one stuff bit per 4 stuffable bits after the first. CAN FD (no bit-rate
    switch assumed, so an upper bound): 29 arbitration/control/tail bits + 8n data + CRC-21, with
    the same worst-case stuffing on the stuffable part (an approximation to ±5 %).
    """
    n = dlc.astype(np.int64)
    ext = (flags & CAN_EXTENDED) != 0
    fd = (flags & CAN_FD) != 0
    classic_stuffable = np.where(ext, 54, 34) + 8 * n
    classic = np.where(ext, 67, 47) + 8 * n + (classic_stuffable - 1) // 4
    fd_stuffable = np.where(ext, 50, 30) + 8 * n + 21
    fd_bits = fd_stuffable + 16 + (fd_stuffable - 1) // 4 + np.where(n > 16, 5, 4)
    return np.where(fd, fd_bits, classic)


def bits_per_byte(line_format: str) -> int:
    """Bits on the line per byte for a frame format like ``8N1``, ``7E1``, ``8N2`` (start bit included)."""
    f = (line_format or "8N1").strip().upper()
    try:
        data, parity, stop = int(f[0]), f[1], float(f[2:])
    except (ValueError, IndexError):
        raise ReplayConfigError(f"line format {line_format!r}: expected like 8N1, 7E1 or 8N2") from None
    if data not in (5, 6, 7, 8) or parity not in "NEOMS" or stop not in (1, 1.5, 2):
        raise ReplayConfigError(f"line format {line_format!r}: expected like 8N1, 7E1 or 8N2")
    return math.ceil(1 + data + (parity != "N") + stop)


def default_mapping(sources: dict[str, str], outputs: list[OutputSpec]) -> dict[str, str]:
    """source name -> output name by the documented default rule (sources: name -> kind)."""
    names = {o.name: o for o in outputs}
    can_outs = [o.name for o in outputs if o.kind in CAN_KINDS]
    out: dict[str, str] = {}
    for src, kind in sources.items():
        if src in names:
            out[src] = src
        elif kind == "imu-serial" and "imu" in names:
            out[src] = "imu"
        elif kind.startswith("gnss") and "gnss" in names:
            out[src] = "gnss"
        elif kind == "can" and "can" in names:
            out[src] = "can"
        elif kind == "can" and len(can_outs) == 1:
            out[src] = can_outs[0]
    return out


def _sample(reader: RecordingReader, source: str, kind: str, start_ns: int) -> dict[str, Any]:
    """Rates and sizes of one source over the first SAMPLE_S s from start_ns (streamed)."""
    end = start_ns + int(SAMPLE_S * NS)
    n, nbytes, max_piece, bits = 0, 0, 0, 0
    t_first, t_last = None, None
    intervals: list[np.ndarray] = []
    for blk in reader.iter_blocks(source, start_ns, end):
        t = blk.t_ns
        if t.size == 0:
            continue
        if t_first is None:
            t_first = int(t[0])
        if t_last is not None:
            intervals.append(np.array([int(t[0]) - t_last]))
        intervals.append(np.diff(t))
        t_last = int(t[-1])
        n += t.size
        if blk.block == "bytes":
            sizes = np.diff(np.append(blk.offsets, blk.arrays["data"].size))
            nbytes += int(sizes.sum())
            max_piece = max(max_piece, int(sizes.max()))
        else:
            dlc, flags = blk.arrays["dlc"], blk.arrays["flags"]
            nbytes += int(dlc.astype(np.int64).sum())
            bits += int(can_frame_bits(dlc, flags).sum())
            max_piece = max(max_piece, int(dlc.max()))
    iv = np.concatenate(intervals) if intervals else np.zeros(0, np.int64)
    iv = iv[iv > 0]
    span_ns = (t_last - t_first) if (t_first is not None and t_last is not None) else 0
    # rate over the sampled span, counting the one period after the last piece too
    period = int(np.median(iv)) if iv.size else 0
    span_s = max(span_ns + period, 1) / NS
    return {
        "kind": kind,
        "pieces": n,
        "frames_per_s": n / span_s if n else 0.0,
        "bytes_per_s": nbytes / span_s if n else 0.0,
        "bits_per_s": bits / span_s if n else 0.0,
        "max_piece_bytes": max_piece,
        "period_ns": period,
        "sampled_s": span_s if n else 0.0,
    }


def _source_end(reader: RecordingReader, source: str) -> tuple[int | None, int | None]:
    """First and last piece times of a source (ns), reading only its first and last blocks."""
    topic = reader.sources[source].topic
    first = None
    for _, t, _d in reader.iter_messages([topic]):
        first = int(t)
        break
    if first is None:
        return None, None
    stats = reader.statistics
    start = None
    if stats is not None and reader.block_max_span_ns > 0:
        start = max(int(stats.message_end_time) - 2 * reader.block_max_span_ns, 0)
    last = first
    for blk in reader.iter_blocks(source, start_ns=start):
        if blk.t_ns.size:
            last = max(last, int(blk.t_ns[-1]))
    return first, last


def _serial_baud(o: OutputSpec, settings: list[dict], kinds: list[str]) -> tuple[int, str, str]:
    if o.baud:
        return o.baud, "output", "8N1"
    fmt = "8N1"
    for s in settings:
        fmt = str(s.get("format") or s.get("line_format") or fmt)
        for key in ("baud", "baud_bps"):
            if isinstance(s.get(key), int) and s[key] > 0:
                return int(s[key]), "recording", fmt
    for s in settings:  # no stated rate: the line rate of the IMU profile the source names
        if s.get("profile") in PROFILES:
            prof = PROFILES[s["profile"]]
            return prof.line_rate_bps, "profile", prof.line_format
    for k in kinds:
        if k in DEFAULT_BAUD:
            return DEFAULT_BAUD[k], "default", fmt
    return 115_200, "default", fmt


def validate(config: SessionConfig) -> dict[str, Any]:
    """Check ``config`` against its recording; the plan (mapping, loads per output) or ReplayConfigError."""
    try:
        reader = RecordingReader(config.recording)
    except ReplayConfigError:
        raise
    except HilnavError as exc:
        raise ReplayConfigError(f"recording: {exc}") from None
    except OSError as exc:
        raise ReplayConfigError(f"recording {config.recording}: {exc.strerror or exc}") from None
    kinds = {name: s.kind for name, s in reader.sources.items()}
    if not kinds:
        raise ReplayConfigError(f"recording {config.recording}: has no wire sources to replay")
    outputs = {o.name: o for o in config.outputs}
    for src, out in config.mapping.items():
        if src not in kinds:
            raise ReplayConfigError(
                f"mapping: recording has no source {src!r} (sources: {', '.join(sorted(kinds))})"
            )
        if out not in outputs:
            raise ReplayConfigError(
                f"mapping: source {src!r} -> {out!r}, but there is no output {out!r} "
                f"(outputs: {', '.join(outputs)})"
            )
    mapping = default_mapping({k: v for k, v in kinds.items() if k not in config.mapping}, config.outputs)
    mapping.update(config.mapping)
    for src, out in mapping.items():
        o = outputs[out]
        is_can = kinds[src] == "can"
        if is_can and o.kind not in CAN_KINDS:
            raise ReplayConfigError(
                f"mapping: source {src!r} is CAN but output {out!r} is {o.kind}; map it to a can or "
                f"slcan-pty output"
            )
        if not is_can and o.kind not in SERIAL_KINDS:
            raise ReplayConfigError(
                f"mapping: source {src!r} is {kinds[src]} (bytes) but output {out!r} is {o.kind}; map "
                f"it to a pty or serial output"
            )
        if not is_can and kinds[src] not in BYTES_KINDS:
            raise ReplayConfigError(f"source {src!r}: kind {kinds[src]!r} cannot be replayed")
    if not mapping:
        raise ReplayConfigError(
            f"mapping: no recording source goes to any output (sources: "
            f"{', '.join(f'{k} [{v}]' for k, v in sorted(kinds.items()))}; outputs: "
            f"{', '.join(outputs)}); name outputs imu/gnss/can or give a mapping"
        )
    firsts, lasts = [], []
    ends: dict[str, tuple[int | None, int | None]] = {}
    for src in mapping:
        first, last = ends[src] = _source_end(reader, src)
        if first is not None:
            firsts.append(first)
            lasts.append(last)
    if not lasts:
        raise ReplayConfigError(f"recording {config.recording}: the mapped sources hold no data")
    rec_first, rec_last = min(firsts), max(lasts)
    origin = time_origin(rec_first)
    start_ns = origin + round(config.start_s * NS)
    srcs: dict[str, dict[str, Any]] = {}
    for src in mapping:
        first, last = ends[src]
        info = _sample(reader, src, kinds[src], max(start_ns, first or 0))
        info.update(output=mapping[src], first_ns=first, last_ns=last)
        srcs[src] = info
    if start_ns > rec_last:
        raise ReplayConfigError(
            f"start_s {config.start_s:g} is after the end of the recording "
            f"({(rec_last - origin) / NS:.3f} s)"
        )
    periods = [s["period_ns"] for s in srcs.values() if s["period_ns"] > 0]
    tail_ns = min(periods) if periods else 0
    plan_outputs: dict[str, dict[str, Any]] = {}
    problems: list[str] = []
    warnings: list[str] = []
    for name, o in outputs.items():
        mine = [s for s, out in mapping.items() if out == name]
        entry: dict[str, Any] = {"kind": o.kind, "sources": mine}
        enforced = (
            o.kind == "serial"
            or (o.kind == "pty" and o.pace_bytes)
            or (o.kind == "can" and (o.target or "").split(":", 1)[0] not in UNENFORCED_CAN)
        )
        check_rate = config.rate if enforced else 1.0
        if not mine:
            warnings.append(f"output {name!r} gets no source")
        if o.kind in SERIAL_KINDS:
            baud, baud_from, fmt = _serial_baud(
                o, [reader.sources[s].settings for s in mine], [kinds[s] for s in mine]
            )
            bpb = bits_per_byte(fmt)
            bps = sum(srcs[s]["bytes_per_s"] for s in mine)
            load1 = bps * bpb / baud
            entry.update(baud=baud, baud_from=baud_from, line_format=fmt, bytes_per_s=bps, bits_per_byte=bpb)
            what = f"{bps:.0f} B/s × {bpb} bits at {baud} baud {fmt}"
        else:
            bitrate = o.bitrate or DEFAULT_BITRATE
            for s in mine:
                b = reader.sources[s].settings.get("bitrate_bps")
                if not o.bitrate and isinstance(b, int) and b > 0:
                    bitrate = b
            bits = sum(srcs[s]["bits_per_s"] for s in mine)
            load1 = bits / bitrate
            entry.update(
                bitrate=bitrate, bits_per_s=bits, frames_per_s=sum(srcs[s]["frames_per_s"] for s in mine)
            )
            what = (
                f"{entry['frames_per_s']:.0f} frames/s, {bits:.0f} bit/s worst-case stuffing "
                f"at {bitrate} bit/s"
            )
        entry.update(
            load=load1 * config.rate,
            load_real_time=load1,
            load_checked=load1 * check_rate,
            rate_enforced=enforced,
        )
        if not config.fast and load1 * check_rate > config.max_load:
            fix = "lower the rate factor, raise the " + ("baud" if o.kind in SERIAL_KINDS else "bit rate")
            if len(mine) > 1:
                fix += " or map fewer sources to it"
            rate_txt = f" × rate {check_rate:g}" if check_rate != 1.0 else ""
            problems.append(
                f"output {name!r}: load {100 * load1 * check_rate:.0f} % ({what}{rate_txt}) is above "
                f"{100 * config.max_load:.0f} %; {fix}"
            )
        plan_outputs[name] = entry
    for f in config.faults:
        o = outputs[f.output]
        why = fault_problem(f.kind, o.kind, {kinds[s] for s, out in mapping.items() if out == f.output})
        if why:
            problems.append(f"fault {f.kind} on {f.output!r}: {why}")
    if problems:
        raise ReplayConfigError("; ".join(problems))
    return {
        "recording": str(config.recording),
        "mapping": mapping,
        "unmapped": sorted(set(kinds) - set(mapping)),
        "sources": srcs,
        "outputs": plan_outputs,
        "first_ns": rec_first,
        "last_ns": rec_last,
        "start_ns": max(start_ns, rec_first),
        "origin_ns": origin,
        "tail_ns": tail_ns,
        "duration_s": (rec_last - rec_first + tail_ns) / NS,
        "warnings": warnings,
        "block_max_span_ns": reader.block_max_span_ns,
        "source_kinds": {src: kinds[src] for src in kinds},
        #: per output, the fault kinds its streams take (the page's toggles)
        "fault_kinds": {
            name: fault_kinds_for(o.kind, {kinds[s] for s, out in mapping.items() if out == name})
            for name, o in outputs.items()
        },
    }


def fault_problem(kind: str, output_kind: str, source_kinds: set[str]) -> str | None:
    """Why a fault of ``kind`` cannot be injected on an output of ``output_kind`` carrying sources
    of ``source_kinds`` (None: it can). The one rule the planner, the API and the page follow."""
    if kind in IMU_FAULTS and "imu-serial" not in source_kinds:
        return "that output carries no HG1700-style IMU serial stream"
    if kind in GNSS_FAULTS and not any(k.startswith("gnss") for k in source_kinds):
        return "that output carries no GNSS stream"
    if kind == "split" and output_kind in CAN_KINDS:
        return "a CAN frame cannot be split; use a serial output"
    return None


def fault_kinds_for(output_kind: str, source_kinds: set[str]) -> list[str]:
    """The fault kinds (in FAULT_KINDS order) an output of this kind and these sources takes."""
    return [k for k in FAULT_KINDS if fault_problem(k, output_kind, source_kinds) is None]
