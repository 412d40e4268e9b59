"""Logger ingest benchmark: HG1700-style serial at a 1 Mbaud byte rate plus CAN at full 1 Mbit/s load.

    python -m bench.daq_ingest [--quick] [--json] [--runs N] [--can virtual|slcan] [--read-interval-ms MS]

Each run: a writer *process* feeds HG1700-style frames through a pseudo-terminal at 100 kB/s
(1 Mbaud 8N1 equivalent; 5×20 B + 1×44 B slots, ≈ 4170 frames/s), and CAN frames arrive at
8000 frames/s (8-byte standard frames at 1 Mbit/s are 7400–9000 frames/s). The logger
(:class:`daq.logger.Logger`, the code behind ``hilnav daq record``) runs in this process and
records into MCAP for ``duration`` seconds (10 s, ``--quick`` 3 s). Then the recording is read
back and compared with what was sent.

CAN transport (``--can``): ``slcan`` (default) = an slcan adapter emulator *process* on a second
pty, read by the logger through python-can's slcan protocol (bulk reader, see daq.sources) —
the real cross-process path of a USB-CAN adapter, and the sender's CPU is not counted;
``virtual`` = python-can's in-process virtual bus fed by a sender thread here (its CPU
time, measured with ``time.thread_time``, is subtracted).

Reported (medians over runs): ``lost_frames`` (serial frames not recovered intact + CAN frames
missing; must be 0), ``ingest_cpu_share_pct`` (this process's user+system CPU time over wall
time while recording, % of one core; target ≤ 30), achieved rates, receive latency. The
sources read at most every ``read_interval_ms`` (default 1 ms; ``--read-interval-ms 0`` shows
the cost of waking for every write of the feeder).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

NS = 1_000_000_000
SERIAL_RATE_BPS = 100_000  # bytes/s: 1 Mbaud, 8N1
CAN_RATE_FPS = 8000


def _percentile_us(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q) / 1e3) if x.size else float("nan")


def _virtual_sender(
    channel: str,
    frames: dict[str, np.ndarray],
    rate: float,
    go: threading.Event,
    stop: threading.Event,
    out: dict,
) -> None:
    import can

    bus = can.Bus(interface="virtual", channel=channel)
    msgs = [
        can.Message(arbitration_id=int(a), data=bytes(d), is_extended_id=False)
        for a, d in zip(frames["arb_id"], frames["data"], strict=True)
    ]
    sent = np.full(len(msgs), -1, dtype=np.int64)
    go.wait()
    c0 = time.thread_time()
    t0 = time.monotonic_ns()
    k = 0
    n = len(msgs)
    while k < n and not stop.is_set():
        due = int((time.monotonic_ns() - t0) * rate / NS) + 1
        j = min(n, due)
        while k < j:
            sent[k] = time.monotonic_ns()
            bus.send(msgs[k])
            k += 1
        time.sleep(0.0005)
    out["sender_cpu_s"] = time.thread_time() - c0
    out["sent"] = sent
    bus.shutdown()


def ingest_run(
    duration_s: float, can_mode: str = "slcan", workdir: str | None = None, read_interval_ms: float = 1.0
) -> dict[str, float]:
    """One end-to-end ingest run; returns its measurements."""
    from daq.hg1700 import decode_buffer
    from daq.logger import Logger
    from daq.recording import RecordingReader
    from daq.source_specs import parse_can_spec, parse_serial_spec
    from hilnav.testing import can_traffic, hg1700_traffic, save_frames, start_peer

    tmp = Path(workdir or tempfile.mkdtemp(prefix="hilnav-ingest-"))
    n_serial = int(duration_s * SERIAL_RATE_BPS / 24)  # 24 B per slot on average (144 B / 6)
    n_serial -= n_serial % 6
    imu, imu_off = hg1700_traffic(n_serial)
    save_frames(tmp / "imu.npz", imu, imu_off)
    n_can = int(duration_s * CAN_RATE_FPS)
    cf = can_traffic(n_can)
    np.savez(tmp / "can.npz", **cf)
    go = tmp / "go"
    out = tmp / "ingest.mcap"
    for p in (go, out):
        p.unlink(missing_ok=True)
    peers = [
        start_peer(
            [
                "serial-writer",
                "--link",
                str(tmp / "ttyIMU"),
                "--frames",
                str(tmp / "imu.npz"),
                "--rate-bps",
                str(SERIAL_RATE_BPS),
                "--sent",
                str(tmp / "imu_sent.npz"),
                "--go-file",
                str(go),
                "--linger-s",
                "120",
            ]
        )
    ]
    specs = [parse_serial_spec(f"imu={tmp / 'ttyIMU'}@1000000:read_interval_ms={read_interval_ms}")]
    v_go, v_stop, v_out = threading.Event(), threading.Event(), {}
    v_thread = None
    if can_mode == "slcan":
        peers.append(
            start_peer(
                [
                    "slcan-peer",
                    "--link",
                    str(tmp / "ttyCAN"),
                    "--frames",
                    str(tmp / "can.npz"),
                    "--rate-fps",
                    str(CAN_RATE_FPS),
                    "--sent",
                    str(tmp / "can_sent.npz"),
                    "--start-delay-s",
                    "0.6",
                    "--linger-s",
                    "120",
                ]
            )
        )
        specs.append(
            parse_can_spec(
                f"can=slcan:{tmp / 'ttyCAN'}@1000000:sleep_after_open=0,read_interval_ms={read_interval_ms}"
            )
        )
    else:
        chan = f"ingest{os.getpid()}_{time.monotonic_ns()}"
        specs.append(parse_can_spec(f"can=virtual:{chan}"))
        v_thread = threading.Thread(
            target=_virtual_sender, args=(chan, cf, CAN_RATE_FPS, v_go, v_stop, v_out), daemon=True
        )
    lg = Logger(out, specs, status=None)
    result: dict = {}
    try:
        lg.open_sources()
        th = threading.Thread(target=lambda: result.update(r=lg.run()), daemon=True)
        th.start()
        while not out.exists():
            time.sleep(0.005)
        time.sleep(0.5)  # reader threads running; the slcan peer starts at 'O' + 0.6 s
        if v_thread is not None:
            v_thread.start()
        c0, w0 = os.times(), time.monotonic()
        go.touch()
        v_go.set()
        for p in peers:
            line = p.stdout.readline()
            assert line.startswith("sent"), line
        if v_thread is not None:
            v_thread.join()
        time.sleep(0.3)  # the last reads and batches (≤ 100 ms) reach the writer
        lg.stop("bench")
        th.join(30)
        c1, w1 = os.times(), time.monotonic()
    finally:
        v_stop.set()
        for p in peers:
            if p.poll() is None:
                p.terminate()
            p.communicate(timeout=10)
    cpu = (c1.user + c1.system) - (c0.user + c0.system) - v_out.get("sender_cpu_s", 0.0)
    wall = w1 - w0

    r = RecordingReader(out)
    hc = r.metadata["host_clock"]
    to_mono = int(hc["t0_utc_ns"]) - int(hc["t0_mono_ns"])
    data, ch_off, ch_t = r.read_bytes("imu")
    frames, st = decode_buffer(data)
    ends = np.append(imu_off[1:], len(imu)) - 1  # last byte of each sent frame
    intact = int(np.count_nonzero(ends < _common_prefix(data, imu)))  # frames recorded byte-exact, in order
    sent = np.load(tmp / "imu_sent.npz")["sent_mono_ns"]
    k = min(len(frames), n_serial)
    idx = np.searchsorted(ch_off, ends[:k], side="right") - 1
    s_lat = (ch_t[idx] - to_mono) - sent[:k]
    c = r.read_can("can")
    c_sent = v_out["sent"] if v_thread is not None else np.load(tmp / "can_sent.npz")["sent_mono_ns"]
    m = c["arb_id"].size
    ok = m <= n_can and np.array_equal(c["data"], cf["data"][:m])
    ok = ok and np.array_equal(c["arb_id"], cf["arb_id"][:m])
    c_lat = (c["t_ns"] - to_mono) - c_sent[:m] if ok else np.zeros(0)
    t_span_s = (sent.max() - sent.min()) / NS if sent.size else float("nan")
    c_span_s = (c_sent.max() - c_sent.min()) / NS if c_sent.size else float("nan")
    for f in tmp.iterdir():
        f.unlink()
    if workdir is None:
        tmp.rmdir()
    return {
        "serial_frames_sent": float(n_serial),
        "can_frames_sent": float(n_can),
        "lost_frames": float((n_serial - intact) + (n_can - (m if ok else 0))),
        "ingest_cpu_share_pct": 100.0 * cpu / wall,
        "serial_ingest_bytes_per_s": len(data) / t_span_s,
        "serial_ingest_frames_per_s": len(frames) / t_span_s,
        "can_ingest_frames_per_s": m / c_span_s,
        "serial_latency_p50_us": _percentile_us(s_lat, 50),
        "serial_latency_p99_us": _percentile_us(s_lat, 99),
        "can_latency_p50_us": _percentile_us(c_lat, 50),
        "can_latency_p99_us": _percentile_us(c_lat, 99),
        "serial_checksum_errors": float(st.checksum_errors),
        "recorded_wall_s": wall,
    }


def _common_prefix(a: bytes, b: bytes) -> int:
    n = min(len(a), len(b))
    x = np.frombuffer(a[:n], np.uint8) != np.frombuffer(b[:n], np.uint8)
    return int(np.argmax(x)) if x.any() else n


def ingest_bench(
    quick: bool = False, runs: int = 3, can_mode: str = "slcan", read_interval_ms: float = 1.0
) -> dict[str, float | str]:
    """Medians over ``runs`` ingest runs (10 s each, 3 s with ``quick``); keys carry units."""
    duration = 3.0 if quick else 10.0
    rows = [ingest_run(duration, can_mode, read_interval_ms=read_interval_ms) for _ in range(max(1, runs))]
    med: dict[str, float | str] = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
    med["lost_frames"] = float(max(r["lost_frames"] for r in rows))  # the worst run, not the median
    med["ingest_cpu_share_pct_max"] = float(max(r["ingest_cpu_share_pct"] for r in rows))
    med["ingest_runs_count"] = len(rows)
    med["ingest_run_s"] = duration
    med["ingest_read_interval_ms"] = read_interval_ms
    how = "slcan emulator process on a pty" if can_mode == "slcan" else "in-process"
    med["can_transport"] = f"{can_mode} ({how})"
    return med


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.daq_ingest", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="3 s runs instead of 10 s")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--can", choices=("slcan", "virtual"), default="slcan")
    p.add_argument(
        "--read-interval-ms", type=float, default=1.0, help="sources' read_interval_ms (0: every wake-up)"
    )
    a = p.parse_args(argv)
    res = ingest_bench(a.quick, a.runs, a.can, a.read_interval_ms)
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:32s} {v:.1f}" if isinstance(v, float) else f"{k:32s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
