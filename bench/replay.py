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
- ``cpu_percent`` of the session process (one core = 100);
- CAN twice: ``p50_us``… at ``bus.recv()`` of python-can's ``slcan`` client (the mandated receiver;
  it reads one byte per system call, ~300 µs per frame here) and ``pty_p50_us``… when the frame's
  line became readable on the pty (its first byte stamped as the same client reads it), which is
  what the player controls.

``reference``: the floor on this machine at this moment — a minimal sleep-then-spin writer (sleep
to 200 µs before the deadline, spin, ``os.write``; same privileges) sending the IMU frames into a
raw pty read by the same receiver, for ``--reference-s`` (default 60 s) after each session;
``reference_all``: the same loop serving all three streams (IMU and GNSS ptys, CAN through a virtual
adapter) to the same three receivers, the floor for the session's whole traffic, and the session's
p99 over it (``imu_p99_over_reference_all``…).
``--pin`` puts each timing process on one CPU and its receivers on the others; ``--no-receiver-rt``
runs the receivers at normal priority.

``python_can``: the same CAN schedule replayed by python-can's ``can.MessageSync`` (its player's
pacing) in its own process, writing the same slcan lines into the same kind of virtual adapter and
read by the same receiver; both processes get the same real-time privileges (SCHED_FIFO when
permitted; the receivers run SCHED_FIFO 40 when permitted, so the host's load does not add its
scheduling delay to what they measure). Each figure is the median over ``--runs`` runs (default
3). The load average before each run is reported: on a shared 2-core VM the numbers move with it.
"""

from __future__ import annotations

import argparse
import contextlib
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
BOUNDS = (
    "send_*: the player's own pacing (time before the write - deadline). Arrival at a pty adds the "
    "kernel's pty delivery (a normal-priority kernel worker): the reference writer shows that floor "
    "at this moment. CAN p50/p99/max are at bus.recv() of python-can's slcan client, which reads one "
    "byte per system call (can_client_us_per_frame_p50 per frame, for both players); CAN pty_* are "
    "when the frame became readable on the pty, which is what a player controls."
)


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


def _start(argv: list[str], stdin: bool = False) -> subprocess.Popen:
    p = subprocess.Popen(
        [sys.executable, *argv],
        stdin=subprocess.PIPE if stdin else None,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert p.stdout is not None
    r, _, _ = select.select([p.stdout], [], [], 60)
    line = p.stdout.readline() if r else ""
    if not line.startswith("ready"):
        p.kill()
        raise RuntimeError(f"{argv[:3]} did not start: {line!r} {p.stderr.read()[-800:] if p.stderr else ''}")
    return p


def _arrivals_pty(npz: Path, data: bytes, offs: np.ndarray, sched: np.ndarray) -> tuple[np.ndarray, int]:
    from hilnav.testing_replay import arrivals

    z = dict(np.load(npz))  # once: indexing an NpzFile re-reads the member each time
    got = z["data"].tobytes()
    ends = np.append(offs[1:], len(data))
    if got == data:
        return arrivals(z["read_offsets"], z["read_t"], ends) - sched, 0
    # something was lost: match what arrived frame by frame (slow path, only then)
    pos, t_arr, lost = 0, [], 0
    for i in range(offs.size):
        piece = data[offs[i] : ends[i]]
        j = got.find(piece, pos, pos + 65536 + len(piece))  # a lost piece must not rescan the rest
        if j < 0:
            lost += 1
            continue
        pos = j + len(piece)
        k = int(np.searchsorted(z["read_offsets"], pos - 1, side="right")) - 1
        t_arr.append(int(z["read_t"][k]) - int(sched[i]))
    return np.array(t_arr, np.int64), lost


def _can_arrivals(npz: Path, fr: dict, sched: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """(error at ``bus.recv()``, error when the frame's line became readable on the pty, lost)."""
    z = dict(np.load(npz))  # once: indexing an NpzFile re-reads the member each time
    n = fr["arb_id"].size
    # frames carry random data: match them in order by (id, data)
    key = [(int(a), bytes(d)) for a, d in zip(fr["arb_id"], fr["data"], strict=True)]
    got = [(int(a), bytes(d)) for a, d in zip(z["arb_id"], z["data"], strict=True)]
    recv_t, raw_t, sch = z["recv_t"].tolist(), z["raw_t"].tolist(), sched.tolist()
    err, raw, j = [], [], 0
    for i in range(n):
        if j < len(got) and got[j] == key[i]:
            err.append(recv_t[j] - sch[i])
            raw.append(raw_t[j] - sch[i])
            j += 1
    return np.array(err, np.int64), np.array(raw, np.int64), n - len(err)


def _reader_argv(kind: str, port: str, out: Path, rig: dict[str, bool]) -> list[str]:
    argv = ["-m", "hilnav.testing_replay", kind, "--port", port, "--out", str(out), "--max-s", "3600"]
    return [*argv, "--rt"] if rig["receiver_rt"] else argv


def _pin(timing_pid: int, receiver_pid: int | None, rig: dict[str, bool]) -> None:
    """--pin: the timing process (its main thread) on the last CPU, the receivers on the others."""
    cpus = sorted(os.sched_getaffinity(0))
    if not rig["pin"] or len(cpus) < 2:
        return
    with contextlib.suppress(OSError):
        os.sched_setaffinity(timing_pid, {cpus[-1]})
        if receiver_pid is not None:
            os.sched_setaffinity(receiver_pid, set(cpus[:-1]))


def _loadavg() -> float:
    return round(os.getloadavg()[0], 2)


def run_session(tmp: Path, rec: Path, src: dict, rig: dict[str, bool]) -> dict[str, Any]:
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
            readers[name] = _start(_reader_argv("pty-reader", s.ports[name], tmp / f"{name}.npz", rig))
        readers["can"] = _start(_reader_argv("can-reader", s.ports["can"], tmp / "can.npz", rig))
        pid = s.status(fresh=True)["pid"]
        for p in readers.values():
            _pin(pid, p.pid, rig)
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
        extra: dict[str, Any] = {}
        if name == "can":
            arr, raw, lost = _can_arrivals(tmp / "can.npz", src["can"][0], sched)
            extra["pty"] = _stats_us(raw)
        else:
            data, offs, _ = src[name]
            arr, lost = _arrivals_pty(tmp / f"{name}.npz", data, offs, sched)
        res[name] = {
            **_stats_us(arr),
            "lost_frames": int(lost),
            "drift_us_per_10min": _drift(sched[: arr.size], arr),
            "send": send,
            "frames": int(m.sum()),
            **extra,
        }
    res["cpu_percent"] = st.get("cpu_percent")
    res["realtime"] = st.get("realtime", {})
    res["late_causes"] = st.get("late_causes")
    res["housekeeping_cost_us"] = st.get("housekeeping_cost_us")
    return res


# --------------------------------------------------------------------------- the reference writer


def reference_writer(args: argparse.Namespace) -> int:
    """The floor: the fewest lines that pace the given streams with sleep-then-spin — IMU frames
    and GNSS epochs into raw ptys, CAN frames into a virtual adapter — merged in time order.

    Same frames, same kind of ports, same receivers and privileges as the session; no feeder, no
    status, no faults, no accounting: what is left is the host (wake-up, pty, receivers)."""
    import tty

    from replay.engine import enable_realtime
    from replay.slcan_adapter import SlcanAdapter, slcan_line

    z = dict(np.load(args.frames))
    streams = args.streams.split(",")
    fds: dict[int, int] = {}
    slaves, items = [], []
    for k, name in enumerate(streams):
        if name == "can":
            continue
        data, offs, t = z[f"{name}_data"].tobytes(), z[f"{name}_offs"].tolist(), z[f"{name}_t"].tolist()
        ends = [*offs[1:], len(data)]
        m, sl = os.openpty()
        tty.setraw(sl)
        os.set_blocking(m, False)
        os.symlink(os.ttyname(sl), f"{args.link}_{name}")
        fds[k] = m
        slaves.append(sl)
        items += [(ti, k, i, data[a:b]) for i, (ti, a, b) in enumerate(zip(t, offs, ends, strict=True))]
    adapter, k_can = None, -1
    if "can" in streams:
        k_can = streams.index("can")
        adapter = SlcanAdapter("can", f"{args.link}_can", stale_s=10.0)
        for i, (ti, a, n, d) in enumerate(
            zip(z["can_t"].tolist(), z["can_arb"], z["can_dlc"], z["can_data"], strict=True)
        ):
            items.append((ti, k_can, i, slcan_line(int(a), int(n), bytes(d[:n]), 0)))
    items.sort(key=lambda x: (x[0], x[1]))
    print("ready", flush=True)
    sys.stdin.readline()  # the receivers have opened the ptys
    if adapter is not None:
        while not adapter.opened:  # the CAN receiver opens the channel (C, S8, O)
            adapter.poll(time.monotonic_ns())
            time.sleep(0.005)
        time.sleep(0.5)
    rt = enable_realtime(True)
    n_of = [sum(1 for x in items if x[1] == k) for k in range(len(streams))]
    sched = [np.zeros(n, np.int64) for n in n_of]
    sent = [np.zeros(n, np.int64) for n in n_of]
    mono = time.monotonic_ns
    anchor = mono() + 20_000_000 - items[0][0]
    for ti, k, i, piece in items:
        dl = anchor + ti
        wait = dl - 200_000 - mono()
        if wait > 0:
            time.sleep(wait / NS)
        while mono() < dl:
            pass
        now = mono()
        if k == k_can:
            adapter.write(piece, now)  # type: ignore[union-attr]
        else:
            os.write(fds[k], piece)
        sent[k][i] = now
        sched[k][i] = dl
    np.savez(args.sent, **{f"{nm}_sched": sched[k] for k, nm in enumerate(streams)},
             **{f"{nm}_sent": sent[k] for k, nm in enumerate(streams)}, sched_fifo=rt["sched_fifo"])
    time.sleep(1.0)
    if adapter is not None:
        adapter.close()
    for fd in [*fds.values(), *slaves]:
        os.close(fd)
    return 0


def run_reference(
    tmp: Path, src: dict, seconds: float, rig: dict[str, bool], streams: tuple[str, ...]
) -> dict[str, Any]:
    """The reference writer on the first ``seconds`` of ``streams`` (of "imu", "gnss", "can"), each
    to the same kind of receiver as the session's: per stream the arrival and send statistics."""
    tag = "ref_" + "_".join(streams)
    cut: dict[str, Any] = {}
    arrays: dict[str, np.ndarray] = {}
    for name in streams:
        if name == "can":
            fr, t = src["can"]
            n = int(np.searchsorted(t, t[0] + int(seconds * NS)))
            cut["can"] = {k: v[:n] for k, v in fr.items()}
            arrays.update(can_t=t[:n], can_arb=cut["can"]["arb_id"], can_dlc=cut["can"]["dlc"],
                          can_data=cut["can"]["data"])  # fmt: skip
            continue
        data, offs, t = src[name]
        n = int(np.searchsorted(t, t[0] + int(seconds * NS)))
        end = int(offs[n]) if n < offs.size else len(data)
        cut[name] = (data[:end], offs[:n], t[:n])
        arrays.update({f"{name}_data": np.frombuffer(data[:end], np.uint8), f"{name}_offs": offs[:n],
                       f"{name}_t": t[:n]})  # fmt: skip
    frames = tmp / f"{tag}_frames.npz"
    np.savez(frames, **arrays)
    link = tmp / tag
    for name in streams:
        with contextlib.suppress(FileNotFoundError):
            Path(f"{link}_{name}").unlink()
    wr = _start(
        ["-m", "bench.replay", "reference-writer", "--link", str(link), "--frames", str(frames),
         "--sent", str(tmp / f"{tag}_sent.npz"), "--streams", ",".join(streams)],
        stdin=True,
    )  # fmt: skip
    kinds = {nm: "can-reader" if nm == "can" else "pty-reader" for nm in streams}
    rds = [_start(_reader_argv(kinds[nm], f"{link}_{nm}", tmp / f"{tag}_{nm}.npz", rig)) for nm in streams]
    for rd in rds:
        _pin(wr.pid, rd.pid, rig)
    assert wr.stdin is not None
    wr.stdin.write("go\n")
    wr.stdin.flush()
    wr.wait()
    for rd in rds:
        rd.wait(60)
    z = np.load(tmp / f"{tag}_sent.npz")
    res: dict[str, Any] = {"seconds": round(seconds, 1), "sched_fifo": bool(z["sched_fifo"])}
    for name in streams:
        sched = z[f"{name}_sched"]
        send = _stats_us(z[f"{name}_sent"] - sched)
        if name == "can":
            arr, raw, lost = _can_arrivals(tmp / f"{tag}_can.npz", cut["can"], sched)
            res[name] = {**_stats_us(arr), "pty": _stats_us(raw), "lost_frames": int(lost), "send": send}
        else:
            arr, lost = _arrivals_pty(tmp / f"{tag}_{name}.npz", cut[name][0], cut[name][1], sched)
            res[name] = {**_stats_us(arr), "lost_frames": int(lost), "send": send}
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


def run_pycan(tmp: Path, src: dict, rig: dict[str, bool]) -> dict[str, Any]:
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
    rd = _start(_reader_argv("can-reader", str(link), tmp / "pc_can.npz", rig))
    _pin(player.pid, rd.pid, rig)
    player.wait()
    rd.wait(60)
    z = np.load(tmp / "pc_sent.npz")
    sent = z["sent_ns"]
    # MessageSync's own time line: the first message's send time + the recorded offsets
    sched = sent[0] + (t - t[0])
    arr, raw, lost = _can_arrivals(tmp / "pc_can.npz", fr, sched)
    return {
        **_stats_us(arr),
        "pty": _stats_us(raw),
        "lost_frames": int(lost),
        "drift_us_per_10min": _drift(sched[: arr.size], arr),
        "send": _stats_us(sent - sched),
        "sched_fifo": bool(z["sched_fifo"]),
    }


def run(
    quick: bool = False,
    runs: int = 3,
    seconds: float | None = None,
    *,
    pin: bool = False,
    receiver_rt: bool = True,
    reference_s: float = 60.0,
) -> dict[str, Any]:
    from hilnav.testing_replay import write_replay_recording

    dur = seconds or (60.0 if quick else 600.0)
    rig = {"pin": pin, "receiver_rt": receiver_rt}
    out: list[dict[str, Any]] = []
    loads = []
    with tempfile.TemporaryDirectory(prefix="bench-replay-") as d:
        tmp = Path(d)
        rec = tmp / "bench.mcap"
        src = write_replay_recording(rec, dur, can_hz=600, block_s=10.0)
        for _ in range(runs):
            loads.append(_loadavg())
            r = run_session(tmp, rec, src, rig)
            r["python_can"] = run_pycan(tmp, src, rig)
            r["reference"] = run_reference(tmp, src, min(reference_s, dur), rig, ("imu",))
            r["reference_all"] = run_reference(tmp, src, min(reference_s, dur), rig, ("imu", "gnss", "can"))
            out.append(r)
    med = lambda xs: round(statistics.median(xs), 1)  # noqa: E731
    keys = ("p50_us", "p99_us", "max_us", "lost_frames", "drift_us_per_10min")
    res: dict[str, Any] = {
        "seconds": dur,
        "runs": runs,
        "load_avg_1min": loads,
        "cpus": len(os.sched_getaffinity(0)),
        "pinned": pin and len(os.sched_getaffinity(0)) >= 2,
        "receiver_sched_fifo": receiver_rt,
    }
    for name in ("imu", "gnss", "can"):
        res[name] = {k: med([r[name][k] for r in out]) for k in keys}
        for k in ("p50_us", "p99_us", "max_us"):
            res[name][f"send_{k}"] = med([r[name]["send"][k] for r in out])
    res["cpu_percent"] = med([r["cpu_percent"] for r in out])
    res["python_can"] = {k: med([r["python_can"][k] for r in out]) for k in keys}
    for k in ("p50_us", "p99_us", "max_us"):
        res["python_can"][f"send_{k}"] = med([r["python_can"]["send"][k] for r in out])
    for who, d in (("can", res["can"]), ("python_can", res["python_can"])):
        src_runs = [r["can"] if who == "can" else r["python_can"] for r in out]
        for k in ("p50_us", "p99_us", "max_us"):
            d[f"pty_{k}"] = med([x["pty"][k] for x in src_runs])
    res["can_p99_ratio_to_python_can"] = round(
        res["can"]["p99_us"] / max(res["python_can"]["p99_us"], 1e-9), 3
    )
    res["can_pty_p99_ratio_to_python_can"] = round(
        res["can"]["pty_p99_us"] / max(res["python_can"]["pty_p99_us"], 1e-9), 3
    )
    res["reference"] = {
        k: med([r["reference"]["imu"][k] for r in out]) for k in ("p50_us", "p99_us", "max_us", "lost_frames")
    }
    res["reference"]["send_p99_us"] = med([r["reference"]["imu"]["send"]["p99_us"] for r in out])
    res["reference"]["seconds"] = out[-1]["reference"]["seconds"]
    # the same loop serving all three streams to three receivers: the floor for the session's traffic
    ra: dict[str, Any] = {"seconds": out[-1]["reference_all"]["seconds"]}
    for name in ("imu", "gnss", "can"):
        xs = [r["reference_all"][name] for r in out]
        ra[name] = {k: med([x[k] for x in xs]) for k in ("p50_us", "p99_us", "max_us", "lost_frames")}
        ra[name]["send_p99_us"] = med([x["send"]["p99_us"] for x in xs])
    for k in ("p50_us", "p99_us", "max_us"):
        ra["can"][f"pty_{k}"] = med([r["reference_all"]["can"]["pty"][k] for r in out])
    res["reference_all"] = ra
    res["imu_p99_over_reference_all"] = round(res["imu"]["p99_us"] / max(ra["imu"]["p99_us"], 1e-9), 3)
    res["gnss_p99_over_reference_all"] = round(res["gnss"]["p99_us"] / max(ra["gnss"]["p99_us"], 1e-9), 3)
    res["can_pty_p99_over_reference_all"] = round(
        res["can"]["pty_p99_us"] / max(ra["can"]["pty_p99_us"], 1e-9), 3
    )
    # what python-can's slcan client adds per frame between the pty and bus.recv(), both players
    res["can_client_us_per_frame_p50"] = med([r["can"]["p50_us"] - r["can"]["pty"]["p50_us"] for r in out])
    res["python_can_client_us_per_frame_p50"] = med(
        [r["python_can"]["p50_us"] - r["python_can"]["pty"]["p50_us"] for r in out]
    )
    res["late_causes"] = {
        k: sum(int((r.get("late_causes") or {}).get(k, 0)) for r in out)
        for k in ("wake", "housekeeping", "send")
    }
    res["bounds"] = BOUNDS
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
    rw = sub.add_parser("reference-writer", help="(internal) the minimal sleep-then-spin writer")
    rw.add_argument("--link", required=True)
    rw.add_argument("--frames", required=True)
    rw.add_argument("--sent", required=True)
    rw.add_argument("--streams", default="imu", help="comma-separated: imu, gnss, can")
    ap.add_argument("--quick", action="store_true", help="60 s of traffic instead of 10 minutes")
    ap.add_argument("--pin", action="store_true", help="timing process on one CPU, receivers on the others")
    ap.add_argument("--no-receiver-rt", action="store_true", help="receivers at normal priority")
    ap.add_argument("--reference-s", type=float, default=60.0, help="seconds of the reference writer")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=None, help="override the traffic duration")
    args = ap.parse_args()
    if args.cmd == "pycan-player":
        sys.exit(pycan_player(args))
    if args.cmd == "reference-writer":
        sys.exit(reference_writer(args))
    res = run(
        args.quick,
        args.runs,
        args.seconds,
        pin=args.pin,
        receiver_rt=not args.no_receiver_rt,
        reference_s=args.reference_s,
    )
    if args.json:
        print(json.dumps(res))
    else:
        flat = {
            k: (json.dumps(v) if isinstance(v, dict | list) else v) for k, v in res.items() if k != "per_run"
        }
        emit(flat, False, 30, "")


if __name__ == "__main__":
    main()
