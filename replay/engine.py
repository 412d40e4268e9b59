"""The scheduler process of a replay session: streams the recording and sends each piece on time.

One process per session (started by :class:`replay.session.Session` with the ``spawn`` context),
so the caller's event loop, GIL and HTTP handling never delay a send. Inside it:

- a *feeder* thread streams the recording block by block (``RecordingReader.iter_blocks``: memory
  is bounded by a few blocks whatever the recording's length), merges the mapped sources into one
  time-ordered list of sends and hands it over in segments through a small bounded queue;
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
effect.
"""

from __future__ import annotations

import array
import contextlib
import ctypes
import os
import queue
import sys
import threading
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from daq.recording import RecordingReader
from replay.config import SessionConfig
from replay.faults import FaultSet
from replay.outputs import CanPort, Port, PtyPort, SerialPort
from replay.slcan_adapter import SlcanAdapter

NS = 1_000_000_000
RING = 4096  # send-time errors kept per output for p50/p99
LEAD_NS = 20_000_000  # first send this long after start: ports and feeder are ready
STATUS_NS = 200_000_000  # status snapshot period
HOUSEKEEP_MIN_NS = 900_000  # only do housekeeping when the next send is this far away
PACE_CHUNK_NS = 100_000  # pace_bytes: one write per ~100 µs of line time
SCHED_PRIORITY = 50  # SCHED_FIFO priority of the scheduler thread
FEEDER_PRIORITY = 45  # ... and of the feeder thread (below the scheduler)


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
            e = np.frombuffer(self.err, dtype=np.int64)[:n]
            p50, p99 = np.percentile(e, [50, 99]) / 1e3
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


class Segment:
    """A time-ordered run of sends: effective recording times, output indices, pieces."""

    __slots__ = ("firsts", "gen", "items", "n", "offset", "outs", "ts")

    def __init__(
        self, gen: int, offset: int, ts: list[int], outs: list[int], items: list, firsts: list[bool]
    ) -> None:
        self.gen, self.offset, self.ts, self.outs, self.items, self.firsts = (
            gen,
            offset,
            ts,
            outs,
            items,
            firsts,
        )
        self.n = len(ts)


class Feeder(threading.Thread):
    """Streams the recording into segments (see the module docstring)."""

    def __init__(self, config: SessionConfig, plan: dict[str, Any], slots: list[OutSlot]) -> None:
        super().__init__(name="replay-feeder", daemon=True)
        self.config = config
        self.plan = plan
        self.slots = slots
        self.by_name = {s.name: s for s in slots}
        self.reader = RecordingReader(config.recording)
        self.q: queue.Queue = queue.Queue(maxsize=6)
        self.sources = list(plan["mapping"])
        # a pass lasts from its first piece to one period of the fastest source after its last
        self.loop_len = int(plan["last_ns"] - max(plan["start_ns"], plan["first_ns"]) + plan["tail_ns"])
        self._cv = threading.Condition()
        self._request: tuple[int, int, int, bool] | None = None  # gen, start_ns, loop_k, powerup
        self._gen = -1
        self._closed = False
        self.error: str | None = None
        self._can_msg: Any = None
        self._powerup_frames: dict[str, tuple[bytes, np.ndarray]] = {}
        if config.powerup:  # encode now: importing the (compiled) encoder takes seconds on a busy host
            from daq.hg1700 import Hg1700Encoder

            for src in plan["mapping"]:
                info = self.reader.sources[src]
                profile = str(info.settings.get("profile", "hg1700-ag58"))
                if info.kind == "imu-serial" and profile.startswith("hg1700"):
                    n = round(config.powerup_s * float(info.settings.get("frame_rate_hz", 600)))
                    self._powerup_frames[src] = Hg1700Encoder(profile).powerup(n)

    # ------------------------------------------------------------ control (scheduler thread)
    def restart(self, gen: int, start_ns: int, loop_k: int = 0, powerup: bool = False) -> None:
        with self._cv:
            self._request = (gen, start_ns, loop_k, powerup)
            self._cv.notify()

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()

    def _stale(self, gen: int) -> bool:
        return (
            self._closed
            or (self._request is not None and self._request[0] != gen)
            or (self._request is not None and self._request[0] == gen and False)
        )

    def _put(self, item: Any, gen: int) -> bool:
        while True:
            if self._closed or (self._request is not None):
                return False
            try:
                self.q.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue

    # ------------------------------------------------------------ production
    def run(self) -> None:
        if self.config.realtime:
            # the feeder holds the GIL while it decodes: were it preempted by ordinary processes then,
            # the real-time scheduler thread would wait for it (priority inversion)
            with contextlib.suppress(PermissionError, OSError):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FEEDER_PRIORITY))
        try:
            while True:
                with self._cv:
                    while self._request is None and not self._closed:
                        self._cv.wait()
                    if self._closed:
                        return
                    gen, start_ns, loop_k, powerup = self._request  # type: ignore[misc]
                    self._request = None
                self._produce(gen, start_ns, loop_k, powerup)
        except Exception as exc:  # reported through status; the scheduler stops with state "error"
            self.error = f"feeder: {type(exc).__name__}: {exc}"
            traceback.print_exc(file=sys.stderr)
            with contextlib.suppress(Exception):
                self.q.put(("error", self._gen, self.error), timeout=1.0)

    def _produce(self, gen: int, start_ns: int, loop_k: int, powerup: bool) -> None:
        self._gen = gen
        line_free = [0] * len(self.slots)
        if powerup:
            seg = self._powerup(gen, start_ns)
            if seg is not None and not self._put(seg, gen):
                return
        while True:
            offset = loop_k * self.loop_len
            pending: list[list] = []  # [t (np int64, effective), out, items, firsts]
            for blk in self.reader.iter_blocks(self.sources, start_ns):
                if self._request is not None or self._closed:
                    return
                if blk.t_ns.size == 0:
                    continue
                t_first = int(blk.t_ns[0]) + offset
                if not self._emit(gen, offset, pending, t_first):
                    return
                pending.append(self._chunk(blk, offset, line_free))
            if not self._emit(gen, offset, pending, None):
                return
            if not self.config.loop:
                self._put(("end", gen, loop_k), gen)
                return
            loop_k += 1
            start_ns = self.plan["start_ns"]
            if not self._put(("loop", gen, loop_k), gen):
                return

    def _powerup(self, gen: int, start_ns: int) -> Segment | None:
        ts, outs, items = [], [], []
        dur = int(self.config.powerup_s * NS)
        for src, out in self.plan["mapping"].items():
            info = self.reader.sources[src]
            if src not in self._powerup_frames:
                continue
            rate = float(info.settings.get("frame_rate_hz", 600))
            n = round(self.config.powerup_s * rate)
            data, offs = self._powerup_frames[src]
            ends = [*offs[1:].tolist(), len(data)]
            for k in range(n):
                ts.append(start_ns - dur + round(k * NS / rate))
                outs.append(self.by_name[out].index)
                items.append(data[int(offs[k]) : ends[k]])
        if not ts:
            return None
        order = np.argsort(np.array(ts), kind="stable").tolist()
        return Segment(
            gen,
            0,
            [ts[i] for i in order],
            [outs[i] for i in order],
            [items[i] for i in order],
            [True] * len(order),
        )

    def _chunk(self, blk: Any, offset: int, line_free: list[int]) -> list:
        slot = self.by_name[self.plan["mapping"][blk.source]]
        t = blk.t_ns.astype(np.int64) + offset
        rate = self.config.rate
        if blk.block == "bytes":
            data = blk.arrays["data"].tobytes()
            offs = [*blk.offsets.tolist(), len(data)]
            items = [data[offs[i] : offs[i + 1]] for i in range(t.size)]
            o = slot.port
            if isinstance(o, PtyPort) and self.slots[slot.index].plan.get("pace_bytes"):
                bpb = int(slot.plan.get("bits_per_byte", 10))
                byte_rec = bpb * NS * rate / float(slot.plan["baud"])  # one byte, in recording ns
                chunk = max(1, int(PACE_CHUNK_NS * rate / byte_rec))
                tl, it, fl = [], [], []
                free = line_free[slot.index]
                for i, piece in enumerate(items):
                    t0 = max(int(t[i]), free)
                    for k in range(0, len(piece), chunk):
                        tl.append(t0 + int(k * byte_rec))
                        it.append(piece[k : k + chunk])
                        fl.append(k == 0)
                    free = t0 + int(len(piece) * byte_rec)
                line_free[slot.index] = free
                return [np.array(tl, np.int64), slot.index, it, fl]
            return [t, slot.index, items, None]
        a = blk.arrays
        arb, dlc, flags = a["arb_id"].tolist(), a["dlc"].tolist(), a["flags"].tolist()
        raw = a["data"]
        w = raw.shape[1]
        rb = raw.tobytes()
        frames = [(arb[i], dlc[i], rb[i * w : (i + 1) * w], flags[i]) for i in range(t.size)]
        if isinstance(slot.port, SlcanAdapter) or (slot.port.path or "").startswith("virtual:"):
            # a virtual bus has no arbitration: pace frames at the bit rate (worst-case stuffing)
            from replay.plan import can_frame_bits

            bits = can_frame_bits(a["dlc"], a["flags"]).tolist()
            bit_rec = NS * rate / float(slot.plan.get("bitrate", 1_000_000))
            free = line_free[slot.index]
            tl = t.tolist()
            for i in range(len(tl)):
                tl[i] = max(tl[i], free)
                free = tl[i] + int(bits[i] * bit_rec)
            line_free[slot.index] = free
            t = np.array(tl, np.int64)
        return [t, slot.index, frames, None]

    def _emit(self, gen: int, offset: int, pending: list[list], upto: int | None) -> bool:
        """Merge and hand over every pending send before ``upto`` (all if None)."""
        heads_t, heads = [], []
        keep = []
        for ch in pending:
            t = ch[0]
            i = t.size if upto is None else int(np.searchsorted(t, upto, "left"))
            if i > 0:
                heads_t.append(t[:i])
                heads.append((ch[1], ch[2][:i], None if ch[3] is None else ch[3][:i]))
            if i < t.size:
                keep.append([t[i:], ch[1], ch[2][i:], None if ch[3] is None else ch[3][i:]])
        pending[:] = keep
        if not heads_t:
            return True
        ts = np.concatenate(heads_t)
        outs_all: list[int] = []
        items_all: list = []
        firsts_all: list[bool] = []
        for out, items, firsts in heads:
            outs_all += [out] * len(items)
            items_all += items
            firsts_all += firsts if firsts is not None else [True] * len(items)
        order = np.argsort(ts, kind="stable")
        ol = order.tolist()
        seg = Segment(
            gen,
            offset,
            ts[order].tolist(),
            [outs_all[i] for i in ol],
            [items_all[i] for i in ol],
            [firsts_all[i] for i in ol],
        )
        return self._put(seg, gen)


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
