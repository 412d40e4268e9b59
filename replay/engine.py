"""The scheduler process of a replay session: streams the recording and sends each piece on time.

One process per session (started by :class:`replay.session.Session` with the ``spawn`` context),
so the caller's event loop, GIL and HTTP handling never delay a send. Inside it:

- a *feeder* process (:mod:`replay.feeder`) streams the recording block by block
  (``RecordingReader.iter_blocks``: memory is bounded by a few blocks whatever the recording's
  length), merges the mapped sources into one time-ordered list of sends and hands it over in
  segments of at most 256 sends through a bounded pipe, which the scheduler reads in the gaps
  between sends;
- the *scheduler* (main thread) sends each piece at its deadline on CLOCK_MONOTONIC:
  ``deadline = anchor_mono + (t_recording − anchor_recording) / rate``, computed from integers for
  every piece (never accumulated, so it cannot drift); it sleeps in ``select`` on its command pipe
  until ``margin`` before the deadline, then spins (``timing="spin"``) or wakes at the deadline
  (``"sleep"``). The margin adapts to the measured wake-up lateness (p99 of the last 256 sleeps +
  30 µs, at most ``spin_us``), so spinning costs little CPU. Each output has its own non-blocking
  writer; the send time (taken just before the write) minus the deadline is the send-time error.

Pause/resume and seek re-take the anchor; loop plays the recording again with its time shifted by
the loop length (last piece − first + one period of the fastest source), anchored to the first
pass, so loops do not drift either. When permitted, the scheduler thread runs SCHED_FIFO with the
process memory locked (``mlockall``) and a 1 ns timer slack; ``status()["realtime"]`` says what took
effect. Python's cyclic garbage collector is off in the scheduler (collections in gaps instead).
"""

from __future__ import annotations

import array
import contextlib
import ctypes
import os
from pathlib import Path
from typing import Any

import numpy as np

from replay.faults import FaultSet
from replay.outputs import CanPort, Port, PtyPort, SerialPort
from replay.slcan_adapter import SlcanAdapter

NS = 1_000_000_000
RING = 4096  # send-time errors kept per output for p50/p99
LEAD_NS = 20_000_000  # first send this long after start: ports and feeder are ready
STATUS_NS = 200_000_000  # status snapshot period
HOUSEKEEP_MIN_NS = 900_000  # only do housekeeping when the next send is this far away
SCHED_PRIORITY = 50  # SCHED_FIFO priority of the scheduler thread


def enable_realtime(enable: bool) -> dict[str, Any]:
    """SCHED_FIFO for the calling thread, mlockall, timer slack 1 ns: what took effect and why not."""
    info: dict[str, Any] = {"sched_fifo": False, "mlockall": False, "timerslack_ns": None, "notes": []}
    libc = None
    with contextlib.suppress(OSError):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
    if libc is not None:
        if libc.prctl(29, 1, 0, 0, 0) == 0:  # PR_SET_TIMERSLACK
            info["timerslack_ns"] = 1
    if not enable:
        info["notes"].append("real-time scheduling not requested")
        return info
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(SCHED_PRIORITY))
        info["sched_fifo"] = True
    except (PermissionError, OSError) as exc:
        info["notes"].append(f"SCHED_FIFO not permitted ({exc.strerror or exc}); normal scheduling")
    if libc is not None:
        if libc.mlockall(3) == 0:  # MCL_CURRENT | MCL_FUTURE
            info["mlockall"] = True
        else:
            info["notes"].append(f"mlockall failed ({os.strerror(ctypes.get_errno())}); memory not locked")
    return info


def percentiles(x: np.ndarray, qs: tuple[float, ...]) -> list[float]:
    """``np.percentile(x, qs)`` (linear interpolation) from one ``np.partition``: 17 µs instead of
    84 µs for 4096 values on the development VM, which matters in the scheduler's gaps."""
    n = x.size
    pos = [q / 100.0 * (n - 1) for q in qs]
    idx = sorted({int(p) for p in pos} | {min(int(p) + 1, n - 1) for p in pos})
    part = np.partition(x, idx)
    out = []
    for p in pos:
        lo = int(p)
        hi = min(lo + 1, n - 1)
        a, b = float(part[lo]), float(part[hi])
        out.append(a + (b - a) * (p - lo))
    return out


class OutSlot:
    """Per-output state of the scheduler: port, counters, send-time error ring, faults."""

    def __init__(self, index: int, name: str, port: Port, plan: dict[str, Any], is_can: bool) -> None:
        self.index = index
        self.name = name
        self.port = port
        self.is_can = is_can
        self.plan = plan
        self.frames = 0
        self.bytes = 0
        self.unsent = 0
        self.late = 0
        self.err = array.array("q", bytes(8 * RING))
        self.n_err = 0
        self.max_err = 0
        self.faults = FaultSet([])
        self.busy_until = 0  # monotonic ns: a split frame's rest is due then, later pieces wait

    def note(self, err_ns: int, late_ns: int) -> None:
        self.err[self.n_err % RING] = err_ns
        self.n_err += 1
        if err_ns > self.max_err:
            self.max_err = err_ns
        if err_ns > late_ns:
            self.late += 1

    def status(self) -> dict[str, Any]:
        n = min(self.n_err, RING)
        if n:
            p50, p99 = (x / 1e3 for x in percentiles(np.frombuffer(self.err, dtype=np.int64)[:n], (50, 99)))
        else:
            p50 = p99 = 0.0
        d = {
            "kind": self.port.kind,
            "port": self.port.path,
            "frames": self.frames,
            "bytes": self.bytes,
            # not delivered: not written (no room), or discarded unread by the stale-reader flush
            "unsent": self.unsent + self.port.unsent_frames,
            "unsent_flushed": self.port.unsent_frames,
            "unsent_bytes": self.port.unsent_bytes,
            "late": self.late,
            "send_err_us": {
                "p50": round(float(p50), 1),
                "p99": round(float(p99), 1),
                "max": round(self.max_err / 1e3, 1),
                "window": n,
            },
            "faults_injected": self.faults.injected,
            "reader_connected": self.port.reader_connected,
            "load": self.plan.get("load"),
        }
        if isinstance(self.port, SlcanAdapter):
            d.update(
                channel_open=self.port.opened,
                client_bitrate=self.port.client_bitrate,
                client_frames=self.port.client_frames,
            )
        return d


def open_port(o: Any, plan_out: dict[str, Any], run_dir: Path, stale_s: float) -> Port:
    if o.kind == "pty":
        return PtyPort(o.name, o.target or run_dir / o.name, stale_s)
    if o.kind == "slcan-pty":
        return SlcanAdapter(
            o.name, o.target or run_dir / o.name, int(plan_out.get("bitrate", 1_000_000)), stale_s
        )
    if o.kind == "serial":
        if not o.target:
            from nav.exceptions import HilnavError

            raise HilnavError(f"output {o.name}: a serial output needs a target (device or pyserial URL)")
        return SerialPort(o.name, o.target, int(plan_out["baud"]), stale_s)
    if not o.target:
        from nav.exceptions import HilnavError

        raise HilnavError(f"output {o.name}: a can output needs a target like socketcan:can0")
    return CanPort(o.name, o.target, int(plan_out.get("bitrate", 1_000_000)), stale_s)
