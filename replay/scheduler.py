"""The scheduler loop of a replay session's process (see :mod:`replay.engine` for the design).

:func:`main` is the process entry point: it opens the ports, reports ``("ready", ports, info)`` on
its pipe, then obeys commands (``start``, ``pause``, ``resume``, ``stop``, ``seek``, ``faults``,
``status``, ``close``) and sends ``("event", dict)`` and ``("status", dict)`` messages back.
"""

from __future__ import annotations

import array
import contextlib
import gc
import heapq
import os
import queue
import resource
import select
import signal
import sys
import time
import traceback
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from replay.config import FaultSpec, SessionConfig, default_run_dir
from replay.engine import (
    HOUSEKEEP_MIN_NS,
    LEAD_NS,
    NS,
    STATUS_NS,
    OutSlot,
    enable_realtime,
    open_port,
)
from replay.faults import FaultSet
from replay.feeder import LOCAL_MAX, FeederProcess, Segment
from replay.outputs import SETTLE_NS, CanPort, PtyPort
from replay.slcan_adapter import SlcanAdapter, slcan_line

mono = time.monotonic_ns
DRAIN_S = 2.0  # at the end, a pty whose queue has not changed for this long (or stale_s) is done
DRAIN_MAX_S = 120.0  # the longest a finished session waits for slow readers to empty the ptys
GC0_NS = 200_000_000  # collect the youngest generation this often (small, ~0.1 ms) ...
GC1_NS = 20 * NS  # ... and the next one this often (ms: only in a gap long enough for it)
PRIME_NS = 300_000_000  # before the time line is anchored, read this far ahead
LATE_CAUSE_NS = 50_000  # a send this late at its spin point is counted against what preceded it
# housekeeping steps run in a gap only when its time left exceeds the step's recent cost (µs-decayed
# maximum, starting from these): a status snapshot near a deadline made the next send ~0.3 ms late
HK_COST0 = {
    "margin": 60_000,
    "poll": 60_000,
    "fill": 150_000,
    "status": 600_000,
    "gc0": 300_000,
    "gc1": 3_000_000,
}
HK_SAFETY_NS = 50_000


class Scheduler:
    def __init__(
        self, config: SessionConfig, plan: dict[str, Any], conn: Any, send_log: str | None = None
    ) -> None:
        self.config = config
        self.plan = plan
        self.conn = conn
        self.fd = conn.fileno()
        run_dir = Path(config.run_dir or default_run_dir())
        self.slots: list[OutSlot] = []
        try:
            for i, o in enumerate(config.outputs):
                po = dict(plan["outputs"][o.name])
                po["pace_bytes"] = o.pace_bytes
                port = open_port(o, po, run_dir, config.stale_s)
                self.slots.append(OutSlot(i, o.name, port, po, o.kind in ("can", "slcan-pty")))
        except Exception:
            self.close_ports()
            raise
        for sl in self.slots:
            sl.port.fast = bool(config.fast)
        self.set_faults(config.faults, log=False)
        try:
            self.feeder = FeederProcess(config, plan, self.slots)
        except Exception:
            self.close_ports()
            raise
        self.state = "ready"
        self.gen = 0
        self.rate = float(config.rate)
        self.inv_rate = 1.0 / self.rate
        self.anchor_mono = 0
        self.anchor_rec = 0
        self.offset = 0
        self.loop_count = 0
        self.pos_rec = plan["start_ns"]
        self.errors: list[str] = []
        self.started_at: str | None = None
        self.seg: Segment | None = None
        self.idx = 0
        self.feeder_done = False
        self.delayed: list[tuple] = []  # (deadline, seq, out, piece, t_rec, starts a frame)
        self._seq = 0
        self.margin = config.spin_us * 1000
        self.overshoot = array.array("q", [0] * 256)
        self.n_over = 0
        self.late_ns = 500_000
        self.last_status = 0
        self.send_log_path = send_log
        self.log_out = array.array("b")
        self.log_sched = array.array("q")
        self.log_sent = array.array("q")
        self.log_rec = array.array("q")
        self.realtime: dict[str, Any] = {}
        self._cpu0 = resource.getrusage(resource.RUSAGE_SELF)
        self._wall0 = mono()
        self._last_poll = 0
        self._last_gc = [0, 0]
        self.hk_cost = dict(HK_COST0)
        self.late_causes = {"housekeeping": 0, "wake": 0, "send": 0}
        self._last_what = "wake"
        self._margin_due = False
        self._pre: tuple[Any, bytes] | None = None
        # warm up what the status snapshot runs (the first np.percentile in a process took ~12 ms)
        np.percentile(np.zeros(8), [50, 99])
        self.status()

    # ------------------------------------------------------------------ messages
    def send(self, msg: tuple) -> None:
        with contextlib.suppress(BrokenPipeError, OSError):
            self.conn.send(msg)

    def event(self, kind: str, output: str | None, detail: str, t_rec: int | None = None) -> None:
        self.send(
            (
                "event",
                {
                    "t_ns": time.time_ns(),
                    "recording_s": round(
                        ((t_rec if t_rec is not None else self.pos_rec) - self.plan["origin_ns"]) / NS, 6
                    ),
                    "kind": kind,
                    "output": output,
                    "detail": detail,
                },
            )
        )

    def status(self) -> dict[str, Any]:
        ru = resource.getrusage(resource.RUSAGE_SELF)
        wall = max(mono() - self._wall0, 1) / NS
        cpu = (ru.ru_utime + ru.ru_stime) - (self._cpu0.ru_utime + self._cpu0.ru_stime)
        return {
            "state": self.state,
            "position_s": round((self.pos_rec - self.plan["origin_ns"]) / NS, 6),
            "duration_s": self.plan["duration_s"],
            "rate": self.rate,
            "fast": self.config.fast,
            "loop": self.config.loop,
            "loop_count": self.loop_count,
            "timing": self.config.timing,
            "outputs": {s.name: s.status() for s in self.slots},
            "errors": list(self.errors[-20:]),
            "started_at": self.started_at,
            "realtime": self.realtime,
            "spin_margin_us": round(self.margin / 1e3, 1),
            "late_causes": dict(self.late_causes),
            "housekeeping_cost_us": {k: round(v / 1e3, 1) for k, v in self.hk_cost.items()},
            "cpu_percent": round(100.0 * cpu / wall, 1),
            "max_rss_mb": round(ru.ru_maxrss / 1024.0, 1),
            "pid": os.getpid(),
        }

    def push_status(self, ack: int | None = None) -> None:
        """Send a snapshot; ``ack``: the id of the command it follows (the controller waits for it)."""
        self.last_status = mono()
        self.send(("status", self.status(), ack))

    def drain_port_events(self) -> None:
        for s in self.slots:
            while s.port.events:
                kind, detail = s.port.events.pop(0)
                self.event(kind, s.name, detail)
            while s.faults.events:
                kind, detail = s.faults.events.pop(0)
                self.event(kind, s.name, detail)

    # ------------------------------------------------------------------ commands
    def set_faults(self, faults: list[FaultSpec], log: bool = True) -> None:
        for s in self.slots:
            injected = s.faults.injected
            s.faults = FaultSet([f for f in faults if f.output == s.name], self.plan["origin_ns"])
            s.faults.injected = injected
        if log:
            self.event(
                "faults",
                None,
                f"{len(faults)} fault(s) set: " + ", ".join(f"{f.output}:{f.kind}" for f in faults),
            )

    def set_state(self, state: str, detail: str = "") -> None:
        if state != self.state:
            self.state = state
            self.event("state", None, state + (f": {detail}" if detail else ""))

    def restart_feed(self, start_ns: int, powerup: bool = False) -> None:
        self.gen += 1
        self.seg = None
        self.idx = 0
        self.feeder_done = False
        self.delayed.clear()
        for sl in self.slots:
            sl.busy_until = 0
        self.feeder.restart(self.gen, start_ns, 0, powerup)  # older generations still queued are dropped
        self.loop_count = 0
        self.offset = 0
        self.prime()

    def prime(self, timeout_s: float = 10.0) -> None:
        """Wait for the feeder's first segment, so the time line is anchored once sends can start
        (reading and decoding the first blocks must not make the first pieces late)."""
        t_end = mono() + int(timeout_s * NS)
        while mono() < t_end and self.seg is None and not self.feeder_done and self.state != "error":
            if not self.next_segment():
                select.select([], [], [], 0.001)
        # and PRIME_NS ahead: the feeder's first segments come while it still decodes the first
        # blocks (tens of ms); anchored on the first one alone, the next sends starved (measured:
        # the second send 41-53 ms late)
        while self.seg is not None and mono() < t_end and not self._primed():
            if not self.feeder.fill(1):
                select.select([], [], [], 0.001)

    def _primed(self) -> bool:
        if len(self.feeder.local) >= LOCAL_MAX:
            return True
        assert self.seg is not None
        for item in reversed(self.feeder.local):
            if isinstance(item, Segment):
                if item.gen == self.gen and item.ts[-1] - self.seg.ts[0] >= PRIME_NS * self.rate:
                    return True
            elif item[1] == self.gen:  # the end, a loop or an error
                return True
        return False

    def anchor(self, rec_ns: int, lead_ns: int = LEAD_NS) -> None:
        self.anchor_rec = rec_ns
        self.anchor_mono = mono() + lead_ns

    def command(self, msg: tuple, ack: int | None = None) -> bool:
        """Handle one command; False when the process should exit."""
        cmd = msg[0]
        if cmd == "start":
            if self.state in ("ready", "stopped", "finished"):
                start = self.plan["start_ns"]
                pu = bool(self.config.powerup)
                self.restart_feed(start, pu)
                self.anchor(start - (int(self.config.powerup_s * NS) if pu else 0))
                self.pos_rec = start
                self.started_at = datetime.now(UTC).isoformat(timespec="milliseconds")
                self.set_state("running")
        elif cmd == "pause":
            if self.state == "running":  # not before what was sent (a pause in the start lead)
                self.pos_rec = max(self.current_rec(), self.pos_rec)
                self.set_state("paused")
        elif cmd == "resume":
            if self.state == "paused":
                self.anchor(self.pos_rec + self.offset, 0)
                self.set_state("running")
        elif cmd == "stop":
            if self.state in ("running", "paused"):
                self.set_state("stopped")
        elif cmd == "seek":
            t_ns = self.plan["origin_ns"] + round(float(msg[1]) * NS)
            t_ns = min(max(t_ns, self.plan["first_ns"]), self.plan["last_ns"])
            self.restart_feed(t_ns)
            self.pos_rec = t_ns
            self.anchor(t_ns)
            self.event("seek", None, f"to {(t_ns - self.plan['origin_ns']) / NS:.3f} s")
            if self.state in ("stopped", "finished", "ready"):
                self.set_state("paused")
        elif cmd == "faults":
            self.set_faults([FaultSpec.model_validate(f) for f in msg[1]])
        elif cmd == "status":
            pass
        elif cmd == "close":
            return False
        self.push_status(ack)
        return True

    def read_commands(self) -> bool:
        while self.conn.poll():
            try:
                msg = self.conn.recv()
            except (EOFError, OSError):
                return False
            ack = None
            if msg[0] == "#":  # ("#", id, command): the status sent after it carries the id
                ack, msg = msg[1], msg[2]
            if not self.command(msg, ack):
                return False
        return True

    # ------------------------------------------------------------------ timing
    def current_rec(self) -> int:
        if self.state != "running":
            return self.pos_rec
        return self.anchor_rec + int((mono() - self.anchor_mono) * self.rate) - self.offset

    def deadline(self, t_eff: int) -> int:
        return self.anchor_mono + int((t_eff - self.anchor_rec) * self.inv_rate)

    def _hk(self, what: str, until: int | None) -> bool:
        """May housekeeping step ``what`` start now (before ``until``)? A step skipped for want of
        time has its cost estimate decay (1/256 per skip), so one outlier (a host stall while it
        ran) does not keep it from running for long."""
        if until is None or until - mono() > self.hk_cost[what] + HK_SAFETY_NS:
            return True
        self.hk_cost[what] -= self.hk_cost[what] >> 8
        return False

    def _hk_done(self, what: str, t0: int) -> None:
        dt = mono() - t0
        c = self.hk_cost[what]
        self.hk_cost[what] = dt if dt > c else c - (c - dt) // 64  # decaying maximum

    def idle(self, until: int | None, now: int) -> bool:
        """Housekeeping if there is time, then wait on the command pipe until ``until``."""
        if until is None or until - now > HOUSEKEEP_MIN_NS or now - self._last_poll > 50_000_000:
            self._last_poll = now
            for s in self.slots:
                s.port.poll(now)
            self.drain_port_events()
            self._hk_done("poll", now)
            if self._margin_due and self._hk("margin", until):
                t0 = mono()
                self._update_margin()
                self._hk_done("margin", t0)
            if self._hk("fill", until):
                t0 = mono()
                if self.feeder.fill(1 if until is not None else 4):
                    self._hk_done("fill", t0)
            if now - self.last_status > STATUS_NS and self._hk("status", until):
                t0 = mono()
                self.push_status()
                self._hk_done("status", t0)
            else:  # the young generations only, in a gap (automatic GC is off: see main)
                for g, every in ((1, GC1_NS), (0, GC0_NS)):
                    what = f"gc{g}"
                    if now - self._last_gc[g] > every and self._hk(what, until):
                        t0 = mono()
                        self._last_gc[g] = self._last_gc[0] = t0
                        gc.collect(g)
                        self._hk_done(what, t0)
                        break
            self._last_what = "housekeeping"
            now = mono()
        timeout = 0.05 if until is None else max(0.0, (until - now) / NS)
        r, _, _ = select.select([self.fd], [], [], min(timeout, 0.05))
        if r:
            return self.read_commands()
        self._last_what = "wake"
        if until is not None and timeout < 0.05:
            over = mono() - until
            self.overshoot[self.n_over % 256] = over
            self.n_over += 1
            if self.n_over % 256 == 0 and self.config.timing == "spin":
                self._margin_due = True  # computed in a gap (np.percentile here made a send late)
        return True

    def _update_margin(self) -> None:
        p99 = sorted(self.overshoot)[253]  # of the last 256 sleeps
        self.margin = min(max(p99 + 30_000, 30_000), self.config.spin_us * 1000)
        self._margin_due = False

    # ------------------------------------------------------------------ sending
    def next_segment(self) -> bool:
        """Move to the next segment; False if none is ready yet."""
        while True:
            try:
                item = self.feeder.get_nowait()
            except queue.Empty:
                return False
            if isinstance(item, Segment):
                if item.gen != self.gen:
                    continue
                self.seg, self.idx = item, 0
                return True
            kind, gen = item[0], item[1]
            if gen != self.gen:
                continue
            if kind == "end":
                self.feeder_done = True
                return False
            if kind == "loop":
                self.loop_count = item[2]
                self.event("loop", None, f"pass {item[2] + 1}")
                continue
            if kind == "error":
                self.errors.append(item[2])
                self.set_state("error", item[2])
                return False

    def send_piece(self, s: OutSlot, piece: Any, first: bool, deadline: int, t_rec: int) -> None:
        port = s.port
        if s.is_can:
            data = self._encode_can(s, piece)
        else:
            data = piece
        now = mono()
        if self.config.fast and isinstance(port, PtyPort) and not s.is_can:
            # as fast as the reader takes it: wait for room rather than drop (up to stale_s)
            ok = port.write_waiting(data, now, first)
            self._account(s, piece, data, ok, first, deadline, now, t_rec)
            return
        now = mono()
        if isinstance(port, CanPort):
            ok = port.send_frame(data)
        else:
            ok = port.write(data, now, first)
        self._account(s, piece, data, ok, first, deadline, now, t_rec)

    def _account(
        self, s: OutSlot, piece: Any, data: Any, ok: bool, first: bool, deadline: int, now: int, t_rec: int
    ) -> None:
        err = now - deadline
        if ok:
            if first:
                s.frames += 1
            s.bytes += len(data) if not isinstance(s.port, CanPort) else int(piece[1])
            s.note(err, self.late_ns)
        elif first:
            s.unsent += 1
        if self.send_log_path is not None and first:
            self.log_out.append(s.index)
            self.log_sched.append(deadline)
            self.log_sent.append(now if ok else -1)
            self.log_rec.append(t_rec)

    def _encode_can(self, s: OutSlot, frame: Any) -> Any:
        if self._pre is not None and self._pre[0] is frame:  # encoded before the spin
            return self._pre[1]
        arb, dlc, data, flags = frame
        if isinstance(s.port, SlcanAdapter):
            return slcan_line(arb, dlc, data, flags)
        import can

        return can.Message(
            arbitration_id=arb,
            is_extended_id=bool(flags & 1),
            dlc=dlc,
            data=data[:dlc],
            is_remote_frame=bool(flags & 2),
            is_fd=bool(flags & 16),
            bitrate_switch=bool(flags & 32),
        )

    def dispatch(self, s: OutSlot, piece: Any, first: bool, deadline: int, t_rec: int) -> None:
        if s.busy_until > deadline:  # a split frame's second part is still to come: the line is FIFO
            self._seq += 1
            heapq.heappush(self.delayed, (s.busy_until, self._seq, s.index, piece, t_rec, first))
            return
        if s.faults:
            rep = s.faults.apply(t_rec, piece, s.is_can)
            if rep is not None:
                for k, (delay, p, start) in enumerate(rep):  # [] : dropped (counted as a fault)
                    if delay == 0 and k == 0:
                        self.send_piece(s, p, first and start, deadline, t_rec)
                    else:
                        self._seq += 1
                        heapq.heappush(
                            self.delayed, (deadline + delay, self._seq, s.index, p, t_rec, first and start)
                        )
                        if not start:  # the rest of a split frame: hold the frames behind it
                            s.busy_until = max(s.busy_until, deadline + delay)
                return
        self.send_piece(s, piece, first, deadline, t_rec)

    def drain(self) -> None:
        """At the end: connected readers take what is still queued on the ptys for as long as they
        keep taking it. A port whose queue has not changed for max(stale_s, DRAIN_S) is done (a
        reader that stops is also flushed and counted by poll() after stale_s, as during the
        session); the wait ends at DRAIN_MAX_S or when a command arrives. What is still queued
        when a port closes is counted as unsent then (close_ports)."""
        t_end = mono() + int(DRAIN_MAX_S * NS)
        stall_ns = int(max(self.config.stale_s, DRAIN_S) * NS)
        select.select([], [], [], SETTLE_NS / NS)  # the last bytes reach the readers' queues
        ports = [s.port for s in self.slots if isinstance(s.port, PtyPort)]
        # (backlog, when it last changed): a reader's reads change it (the line discipline's queue
        # drops, then refills from the pty's buffer), nothing changes it when nobody reads
        seen = {id(p): (p.backlog(), mono()) for p in ports}
        while mono() < t_end and not self.conn.poll():
            now = mono()
            busy = False
            for p in ports:
                b = p.backlog()
                if b != seen[id(p)][0]:
                    seen[id(p)] = (b, now)
                if b > 0 and p.reader_connected is True and now - seen[id(p)][1] < stall_ns:
                    busy = True
            if not busy:
                break
            for p in ports:
                p.poll(mono())
            self.drain_port_events()
            select.select([], [], [], 0.002)

    # ------------------------------------------------------------------ main loop
    def run(self) -> None:
        self.realtime = enable_realtime(self.config.realtime)
        spin = self.config.timing == "spin"
        fast = self.config.fast
        alive = True
        while alive:
            if self.state != "running":
                alive = self.idle(None, mono())
                continue
            seg = self.seg
            if seg is None or self.idx >= seg.n:
                if not self.next_segment():
                    if self.feeder_done and not self.delayed:
                        self.drain()
                        self.pos_rec = min(self.pos_rec, self.plan["last_ns"])
                        self.set_state("finished")
                        self.push_status()
                        continue
                    if self.state != "running":
                        continue
                    if not self.delayed:
                        alive = self.idle(mono() + 2_000_000, mono())
                        continue
                seg = self.seg
            # the next send: from the segment or a delayed/split piece, whichever is due first
            use_delayed = False
            if seg is not None and self.idx < seg.n:
                t_eff = seg.ts[self.idx]
                dl = mono() if fast else self.deadline(t_eff)
                if self.delayed and self.delayed[0][0] < dl:
                    use_delayed = True
                    dl = self.delayed[0][0]
            elif self.delayed:
                use_delayed = True
                dl = self.delayed[0][0]
            else:
                continue
            now = mono()
            if dl - now > self.margin:
                alive = self.idle(dl - self.margin if spin else dl, now)
                if spin or mono() < dl:
                    continue
            if not fast and mono() - dl > LATE_CAUSE_NS:
                self.late_causes[self._last_what] += 1
            if not use_delayed:  # encode a CAN frame before the deadline, not after it (~8 µs)
                assert seg is not None
                slot = self.slots[seg.outs[self.idx]]
                if slot.is_can and isinstance(slot.port, SlcanAdapter):
                    item = seg.items[self.idx]
                    self._pre = (item, slcan_line(*item))
            if spin:
                while mono() < dl:
                    pass
            self._last_what = "send"
            if use_delayed:
                d, _, out, piece, t_rec, start = heapq.heappop(self.delayed)
                slot = self.slots[out]
                if not start or d >= slot.busy_until:
                    self.send_piece(slot, piece, start, d, t_rec)
                else:
                    self.dispatch(slot, piece, start, d, t_rec)
                continue
            assert seg is not None
            i = self.idx
            self.idx = i + 1
            self.offset = seg.offset
            t_rec = seg.ts[i] - seg.offset
            self.pos_rec = t_rec
            if fast:
                self.anchor_mono, self.anchor_rec = dl, seg.ts[i]
            self.dispatch(self.slots[seg.outs[i]], seg.items[i], seg.firsts[i], dl, t_rec)
            if fast and (i & 255) == 0:
                alive = self.idle(mono(), mono())
        self.shutdown()

    def save_send_log(self) -> None:
        if self.send_log_path is None:
            return
        tmp = self.send_log_path + ".tmp.npz"
        np.savez(
            tmp,
            out=np.frombuffer(self.log_out, np.int8),
            sched_ns=np.frombuffer(self.log_sched, np.int64),
            sent_ns=np.frombuffer(self.log_sent, np.int64),
            rec_ns=np.frombuffer(self.log_rec, np.int64),
            names=np.array([s.name for s in self.slots]),
        )
        os.replace(tmp, self.send_log_path)

    def close_ports(self) -> None:
        for s in self.slots:
            if isinstance(s.port, PtyPort) and s.port.master >= 0:  # closing discards what is unread
                with contextlib.suppress(OSError):
                    n = s.port.discard_unread(mono(), exact=True)
                    if n:
                        s.port.events.append(("unread-at-close", f"{n} bytes still queued for the "
                                                                  "reader were discarded"))
        self.drain_port_events()
        for s in self.slots:
            with contextlib.suppress(Exception):
                s.port.close()

    def shutdown(self) -> None:
        if self.state in ("running", "paused"):
            self.set_state("stopped", "closed")
        self.feeder.close()
        with contextlib.suppress(Exception):
            self.save_send_log()
        self.close_ports()  # first: the final status counts what closing them discarded
        self.send(("status", self.status()))
        self.send(("closed",))


def main(fd: int) -> None:
    """Process entry point (``python -m replay.scheduler FD``, started by replay.session.Session)."""
    # Ctrl-C in a terminal reaches the whole process group: the controller stops the session and
    # closes it (removing its ports); the session process must not die half-way on its own
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # a full cyclic collection walks every object and stopped sends for tens of ms; reference
    # counting frees the steady-state garbage, idle() collects the young generations in gaps
    gc.disable()
    from multiprocessing.connection import Connection

    conn = Connection(fd)
    try:
        config_json, plan, send_log = conn.recv()
    except (EOFError, OSError):
        return
    try:
        config = SessionConfig.model_validate(config_json)
        sched = Scheduler(config, plan, conn, send_log)
    except Exception as exc:
        conn.send(
            (
                "failed",
                f"{exc}" if exc.__class__.__name__ == "HilnavError" else f"{type(exc).__name__}: {exc}",
            )
        )
        return
    # what exists now (modules, the ports, the warm-up) lives as long as the process: out of the
    # collector's generations, so the in-gap collections only walk what came since
    gc.collect()
    gc.freeze()
    conn.send(
        (
            "ready",
            {s.name: s.port.path for s in sched.slots},
            {s.name: getattr(s.port, "device", s.port.path) for s in sched.slots},
        )
    )
    try:
        sched.run()
    except Exception as exc:
        traceback.print_exc(file=sys.stderr)
        with contextlib.suppress(Exception):
            sched.errors.append(f"scheduler: {type(exc).__name__}: {exc}")
            sched.state = "error"
            sched.send(("status", sched.status()))
            sched.shutdown()


if __name__ == "__main__":
    main(int(sys.argv[1]))
