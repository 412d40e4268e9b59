"""Replay timing: send-time and arrival-time error of a real session, beside python-can's player.

    python -m bench.replay [--quick] [--json] [--runs N] [--seconds S]

Workload: a synthetic recording of 10 minutes (``--quick``: 60 s) of 600 Hz HG1700 IMU frames
(24 B mean), 10 Hz NMEA GGA+RMC epochs and 600 Hz CAN frames (8 B, offset 1/3 period from the
IMU), served by one :class:`replay.session.Session` on two ptys and the virtual CAN adapter.

Measured per stream (``imu``, ``gnss``, ``can``):

- send-time error: the session's own send log (monotonic time just before each write minus its
  deadline);
- arrival-time error, independently, in separate receiving processes: raw pty reads stamped on
  CLOCK_MONOTONIC (``python -m hilnav.testing_replay pty-reader``; a frame arrives with the read
  that completes it), CAN through python-can's own ``slcan`` client (stamped when ``recv`` returns);
  minus the frame's deadline;
- ``lost_frames`` (sent by the schedule, never received), ``drift_us_per_10min`` (arrival error:
  median of the last 10 % minus median of the first 10 %, per 10 minutes of run);
- ``cpu_percent`` of the session process (one core = 100).

``python_can``: the same CAN schedule replayed by python-can's ``can.MessageSync`` (its player's
pacing) in its own process, writing the same slcan lines into the same kind of virtual adapter and
read by the same receiver; both processes get the same real-time privileges (SCHED_FIFO when
permitted; the receivers run SCHED_FIFO 40 when permitted, so the host's load does not add its
scheduling delay to what they measure). Each figure is the median over ``--runs`` runs (default
3). The load average before each run is reported: on a shared 2-core VM the numbers move with it.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench._timing import emit

NS = 1_000_000_000


def _stats_us(err_ns: np.ndarray) -> dict[str, float]:
    if err_ns.size == 0:
        return {"p50_us": float("nan"), "p99_us": float("nan"), "max_us": float("nan")}
    p50, p99 = np.percentile(err_ns, [50, 99])
    return {
        "p50_us": round(p50 / 1e3, 1),
        "p99_us": round(p99 / 1e3, 1),
        "max_us": round(err_ns.max() / 1e3, 1),
    }


def _drift(sched: np.ndarray, err: np.ndarray) -> float:
    """µs per 10 min: median arrival error of the last 10 % minus the first 10 %, scaled."""
    n = err.size
    if n < 20:
        return float("nan")
    k = max(n // 10, 1)
    span = (np.median(sched[-k:]) - np.median(sched[:k])) / NS
    return round(float(np.median(err[-k:]) - np.median(err[:k])) / 1e3 * 600.0 / max(span, 1e-9), 1)


def _start(argv: list[str]) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout is not None
    r, _, _ = select.select([p.stdout], [], [], 60)
    line = p.stdout.readline() if r else ""
    if not line.startswith("ready"):
        p.kill()
        raise RuntimeError(f"{argv[:3]} did not start: {line!r} {p.stderr.read()[-800:] if p.stderr else ''}")
    return p


def _arrivals_pty(npz: Path, data: bytes, offs: np.ndarray, sched: np.ndarray) -> tuple[np.ndarray, int]:
    from hilnav.testing_replay import arrivals

    z = np.load(npz)
    got = z["data"].tobytes()
    ends = np.append(offs[1:], len(data))
    if got == data:
        return arrivals(z["read_offsets"], z["read_t"], ends) - sched, 0
    # something was lost: match what arrived frame by frame (slow path, only then)
    pos, t_arr, lost = 0, [], 0
    for i in range(offs.size):
        piece = data[offs[i] : ends[i]]
        j = got.find(piece, pos)
        if j < 0:
            lost += 1
            continue
        pos = j + len(piece)
        k = int(np.searchsorted(z["read_offsets"], pos - 1, side="right")) - 1
        t_arr.append(int(z["read_t"][k]) - int(sched[i]))
    return np.array(t_arr, np.int64), lost


def _can_arrivals(npz: Path, fr: dict, sched: np.ndarray) -> tuple[np.ndarray, int]:
    z = np.load(npz)
    n = fr["arb_id"].size
    # frames carry random data: match them in order by (id, data)
    key = [(int(a), bytes(d)) for a, d in zip(fr["arb_id"], fr["data"], strict=True)]
    got = [(int(a), bytes(d)) for a, d in zip(z["arb_id"], z["data"], strict=True)]
    err, j = [], 0
    for i in range(n):
        if j < len(got) and got[j] == key[i]:
            err.append(int(z["recv_t"][j]) - int(sched[i]))
            j += 1
    return np.array(err, np.int64), n - len(err)


def _loadavg() -> float:
    return round(os.getloadavg()[0], 2)


def run_session(tmp: Path, rec: Path, src: dict) -> dict[str, Any]:
    from replay.session import OutputSpec, Session, SessionConfig

    outs = [
        OutputSpec(name="imu", kind="pty"),
        OutputSpec(name="gnss", kind="pty"),
        OutputSpec(name="can", kind="slcan-pty"),
    ]
    log = tmp / "send.npz"
    cfg = SessionConfig(recording=rec, outputs=outs, run_dir=tmp / "run", stale_s=2.0)
    readers = {}
    with Session(cfg, send_log=str(log)) as s:
        for name in ("imu", "gnss"):
            readers[name] = _start(
                [
                    "-m",
                    "hilnav.testing_replay",
                    "pty-reader",
                    "--port",
                    s.ports[name],
                    "--out",
                    str(tmp / f"{name}.npz"),
                    "--max-s",
                    "3600",
                    "--rt",
                ]
            )
        readers["can"] = _start(
            [
                "-m",
                "hilnav.testing_replay",
                "can-reader",
                "--port",
                s.ports["can"],
                "--out",
                str(tmp / "can.npz"),
                "--max-s",
                "3600",
                "--rt",
            ]
        )
        t_end = time.monotonic() + 20
        while not s.status(fresh=True)["outputs"]["can"].get("channel_open") and time.monotonic() < t_end:
            time.sleep(0.05)
        time.sleep(0.5)
        s.start()
        s.wait()
        st = s.status(fresh=True)
    for p in readers.values():
        p.wait(60)
    lg = np.load(log)
    names = list(lg["names"])
    res: dict[str, Any] = {}
    for name in ("imu", "gnss", "can"):
        m = lg["out"] == names.index(name)
        sched, sent = lg["sched_ns"][m], lg["sent_ns"][m]
        send = _stats_us(sent[sent >= 0] - sched[sent >= 0])
        if name == "can":
            arr, lost = _can_arrivals(tmp / "can.npz", src["can"][0], sched)
        else:
            data, offs, _ = src[name]
            arr, lost = _arrivals_pty(tmp / f"{name}.npz", data, offs, sched)
        res[name] = {
            **_stats_us(arr),
            "lost_frames": int(lost),
            "drift_us_per_10min": _drift(sched[: arr.size], arr),
            "send": send,
            "frames": int(m.sum()),
        }
    res["cpu_percent"] = st.get("cpu_percent")
    res["realtime"] = st.get("realtime", {})
    return res


# --------------------------------------------------------------------------- python-can's player


def pycan_player(args: argparse.Namespace) -> int:
    """A process that plays the CAN schedule with python-can's MessageSync into a virtual adapter."""
    import can

    from replay.engine import enable_realtime
    from replay.slcan_adapter import SlcanAdapter, slcan_line

    z = np.load(args.frames)
    adapter = SlcanAdapter("can", args.link, stale_s=10.0)
    print("ready", flush=True)
    while not adapter.opened:  # the receiver opens the channel (C, S8, O)
        adapter.poll(time.monotonic_ns())
        time.sleep(0.005)
    time.sleep(0.5)
    rt = enable_realtime(True)
    msgs = [
        can.Message(
            timestamp=float(t) / NS,
            arbitration_id=int(a),
            is_extended_id=False,
            dlc=int(n),
            data=bytes(d[:n]),
        )
        for t, a, n, d in zip(z["t_ns"], z["arb_id"], z["dlc"], z["data"], strict=True)
    ]
    lines = [slcan_line(m.arbitration_id, m.dlc, bytes(m.data), 0) for m in msgs]
    sent = np.zeros(len(msgs), np.int64)
    i = 0
    for _msg in can.MessageSync(iter(msgs), timestamps=True, gap=0.0001):
        sent[i] = time.monotonic_ns()
        adapter.write(lines[i], sent[i])
        i += 1
    np.savez(args.sent, sent_ns=sent, sched_fifo=rt["sched_fifo"])
    time.sleep(1.0)
    adapter.close()
    return 0


def run_pycan(tmp: Path, src: dict) -> dict[str, Any]:
    fr, t = src["can"]
    frames = tmp / "pc_frames.npz"
    np.savez(frames, t_ns=t, arb_id=fr["arb_id"], dlc=fr["dlc"], data=fr["data"])
    link = tmp / "pycan"
    player = _start(
        [
            "-m",
            "bench.replay",
            "pycan-player",
            "--link",
            str(link),
            "--frames",
            str(frames),
            "--sent",
            str(tmp / "pc_sent.npz"),
        ]
    )
    rd = _start(
        [
            "-m",
            "hilnav.testing_replay",
            "can-reader",
            "--port",
            str(link),
            "--out",
            str(tmp / "pc_can.npz"),
            "--max-s",
            "3600",
            "--rt",
        ]
    )
    player.wait()
    rd.wait(60)
    z = np.load(tmp / "pc_sent.npz")
    sent = z["sent_ns"]
    # MessageSync's own time line: the first message's send time + the recorded offsets
    sched = sent[0] + (t - t[0])
    arr, lost = _can_arrivals(tmp / "pc_can.npz", fr, sched)
    return {
        **_stats_us(arr),
        "lost_frames": int(lost),
        "drift_us_per_10min": _drift(sched[: arr.size], arr),
        "send": _stats_us(sent - sched),
        "sched_fifo": bool(z["sched_fifo"]),
    }


def run(quick: bool = False, runs: int = 3, seconds: float | None = None) -> dict[str, Any]:
    from hilnav.testing_replay import write_replay_recording

    dur = seconds or (60.0 if quick else 600.0)
    out: list[dict[str, Any]] = []
    loads = []
    with tempfile.TemporaryDirectory(prefix="bench-replay-") as d:
        tmp = Path(d)
        rec = tmp / "bench.mcap"
        src = write_replay_recording(rec, dur, can_hz=600, block_s=10.0)
        for _ in range(runs):
            loads.append(_loadavg())
            r = run_session(tmp, rec, src)
            r["python_can"] = run_pycan(tmp, src)
            out.append(r)
    med = lambda xs: round(statistics.median(xs), 1)  # noqa: E731
    res: dict[str, Any] = {"seconds": dur, "runs": runs, "load_avg_1min": loads}
    for name in ("imu", "gnss", "can"):
        res[name] = {
            k: med([r[name][k] for r in out])
            for k in ("p50_us", "p99_us", "max_us", "lost_frames", "drift_us_per_10min")
        }
        res[name]["send_p50_us"] = med([r[name]["send"]["p50_us"] for r in out])
        res[name]["send_p99_us"] = med([r[name]["send"]["p99_us"] for r in out])
        res[name]["send_max_us"] = med([r[name]["send"]["max_us"] for r in out])
    res["cpu_percent"] = med([r["cpu_percent"] for r in out])
    res["python_can"] = {
        k: med([r["python_can"][k] for r in out])
        for k in ("p50_us", "p99_us", "max_us", "lost_frames", "drift_us_per_10min")
    }
    res["python_can"]["send_p99_us"] = med([r["python_can"]["send"]["p99_us"] for r in out])
    res["can_p99_ratio_to_python_can"] = round(
        res["can"]["p99_us"] / max(res["python_can"]["p99_us"], 1e-9), 3
    )
    res["sched_fifo"] = bool(out[-1]["realtime"].get("sched_fifo"))
    res["python_can_sched_fifo"] = bool(out[-1]["python_can"]["sched_fifo"])
    res["per_run"] = out
    return res


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.replay", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd")
    pp = sub.add_parser("pycan-player", help="(internal) python-can's MessageSync into a virtual adapter")
    pp.add_argument("--link", required=True)
    pp.add_argument("--frames", required=True)
    pp.add_argument("--sent", required=True)
    ap.add_argument("--quick", action="store_true", help="60 s of traffic instead of 10 minutes")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=None, help="override the traffic duration")
    args = ap.parse_args()
    if args.cmd == "pycan-player":
        sys.exit(pycan_player(args))
    res = run(args.quick, args.runs, args.seconds)
    if args.json:
        print(json.dumps(res))
    else:
        flat = {
            k: (json.dumps(v) if isinstance(v, dict | list) else v) for k, v in res.items() if k != "per_run"
        }
        emit(flat, False, 30, "")


if __name__ == "__main__":
    main()
