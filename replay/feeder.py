"""The feeder of a replay session: streams the recording into time-ordered segments of sends.

It runs in its **own process** (:class:`FeederProcess`), beside the session's scheduler process.
Reading, decompressing (an MCAP chunk of a 10-s block takes milliseconds) and merging the sources
hold the interpreter lock while they run; in a thread of the scheduler's process they made the
real-time thread wait for the lock (measured: send p99 ~300 µs, bursts of late sends whenever a
block was decoded). As a process it cannot delay a send; what it costs the scheduler is receiving
the segments, which the scheduler does in the gaps between sends (:meth:`FeederProcess.fill`).

- :class:`Producer` is the work itself: ``RecordingReader.iter_blocks`` block by block (memory is
  bounded by a few blocks whatever the recording's length), merged into segments of at most
  ``SEG_MAX`` sends (so receiving one costs tens of µs), loops, the IMU power-up pattern, byte-time
  pacing on ptys and bit-time spacing on virtual CAN buses.
- :class:`FeederProcess` is the scheduler's side: a control pipe (restart at a generation, close)
  and a data pipe of pickled segments. The data pipe is enlarged to ``PIPE_BYTES``; the producer
  blocks when it is full, so read-ahead (and memory) is bounded by the pipe plus at most
  ``LOCAL_MAX`` received segments.
"""

from __future__ import annotations

import collections
import contextlib
import fcntl
import multiprocessing
import queue
import sys
import traceback
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from daq.recording import RecordingReader
from nav.exceptions import HilnavError
from replay.config import SessionConfig

NS = 1_000_000_000
SEG_MAX = 256  # sends per segment: receiving one (unpickling) costs ~tens of µs, done in a gap
LOCAL_MAX = 8  # segments received ahead by the scheduler
PIPE_BYTES = 1 << 20  # data pipe size (Linux F_SETPIPE_SZ; the default is 64 KiB)
PACE_CHUNK_NS = 100_000  # pace_bytes: one write per ~100 µs of line time
F_SETPIPE_SZ = 1031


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

    def __reduce__(self) -> tuple:
        return (Segment, (self.gen, self.offset, self.ts, self.outs, self.items, self.firsts))


class SlotInfo(NamedTuple):
    """What the producer needs to know of an output (picklable; the ports stay in the scheduler)."""

    index: int
    name: str
    plan: dict[str, Any]
    pace_bytes: bool  # a pty paced byte by byte at the baud
    virtual_can: bool  # a CAN bus without arbitration: frames spaced by their bit time


def slot_info(slot: Any) -> SlotInfo:
    """The :class:`SlotInfo` of a scheduler's ``OutSlot``."""
    from replay.outputs import PtyPort
    from replay.slcan_adapter import SlcanAdapter

    port = slot.port
    pace = isinstance(port, PtyPort) and not slot.is_can and bool(slot.plan.get("pace_bytes"))
    virt = isinstance(port, SlcanAdapter) or (port.path or "").startswith("virtual:")
    return SlotInfo(slot.index, slot.name, dict(slot.plan), pace, bool(virt))


class Producer:
    """Streams the recording into segments, handed to ``put`` (False: stop, a new request came)."""

    def __init__(
        self,
        config: SessionConfig,
        plan: dict[str, Any],
        slots: list[SlotInfo],
        put: Callable[[Any], bool],
    ) -> None:
        self.config = config
        self.plan = plan
        self.slots = slots
        self.by_name = {s.name: s for s in slots}
        self.put = put
        self.reader = RecordingReader(config.recording)
        self.sources = list(plan["mapping"])
        # a pass lasts from its first piece to one period of the fastest source after its last
        self.loop_len = int(plan["last_ns"] - max(plan["start_ns"], plan["first_ns"]) + plan["tail_ns"])
        self._powerup_frames: dict[str, tuple[bytes, np.ndarray]] = {}
        if config.powerup:  # encode now: importing the (compiled) encoder takes seconds on a busy host
            from daq.hg1700 import Hg1700Encoder

            for src in plan["mapping"]:
                info = self.reader.sources[src]
                profile = str(info.settings.get("profile", "hg1700-ag58"))
                if info.kind == "imu-serial" and profile.startswith("hg1700"):
                    n = round(config.powerup_s * float(info.settings.get("frame_rate_hz", 600)))
                    self._powerup_frames[src] = Hg1700Encoder(profile).powerup(n)

    def produce(self, gen: int, start_ns: int, loop_k: int = 0, powerup: bool = False) -> None:
        """Every send from ``start_ns`` on (and the loops), then ``("end", gen, k)``."""
        line_free = [0] * len(self.slots)
        if powerup:
            seg = self._powerup(gen, start_ns)
            if seg is not None and not self.put(seg):
                return
        while True:
            offset = loop_k * self.loop_len
            pending: list[list] = []  # [t (np int64, effective), out, items, firsts]
            for blk in self.reader.iter_blocks(self.sources, start_ns):
                if blk.t_ns.size == 0:
                    continue
                t_first = int(blk.t_ns[0]) + offset
                if not self._emit(gen, offset, pending, t_first):
                    return
                pending.append(self._chunk(blk, offset, line_free))
            if not self._emit(gen, offset, pending, None):
                return
            if not self.config.loop:
                self.put(("end", gen, loop_k))
                return
            loop_k += 1
            start_ns = self.plan["start_ns"]
            if not self.put(("loop", gen, loop_k)):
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
            if slot.pace_bytes:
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
        if slot.virtual_can:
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
        """Merge and hand over every pending send before ``upto`` (all if None), SEG_MAX at a time."""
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
        ts_l = ts[order].tolist()
        ol = order.tolist()
        for a in range(0, len(ol), SEG_MAX):
            sel = ol[a : a + SEG_MAX]
            seg = Segment(
                gen,
                offset,
                ts_l[a : a + SEG_MAX],
                [outs_all[i] for i in sel],
                [items_all[i] for i in sel],
                [firsts_all[i] for i in sel],
            )
            if not self.put(seg):
                return False
        return True


# ------------------------------------------------------------------------------ the process


def _feeder_main(config_json: dict, plan: dict, slots: list[SlotInfo], data: Any, ctrl: Any) -> None:
    """The feeder process: obeys ``("restart", gen, start_ns, loop_k, powerup)`` / ``("close",)``."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the scheduler closes it
    request: list[tuple] = []

    def put(item: Any) -> bool:
        if ctrl.poll():  # a new request (or close) makes what is being produced stale
            with contextlib.suppress(EOFError, OSError):
                request.append(ctrl.recv())
            return False
        data.send(item)  # blocks while the pipe is full: read-ahead is bounded
        return True

    gen = -1
    try:
        prod = Producer(SessionConfig.model_validate(config_json), plan, slots, put)
        data.send(("ready",))
        while True:
            msg = request.pop(0) if request else ctrl.recv()
            if msg[0] == "close":
                return
            _, gen, start_ns, loop_k, powerup = msg
            prod.produce(gen, start_ns, loop_k, powerup)
    except (EOFError, BrokenPipeError, ConnectionResetError):  # the scheduler went away
        return
    except Exception as exc:  # reported through status; the scheduler stops with state "error"
        traceback.print_exc(file=sys.stderr)
        text = f"{exc}" if isinstance(exc, HilnavError) else f"{type(exc).__name__}: {exc}"
        with contextlib.suppress(Exception):
            data.send(("error", gen, f"feeder: {text}"))


class FeederProcess:
    """The scheduler's side of the feeder process (see the module docstring)."""

    def __init__(
        self, config: SessionConfig, plan: dict[str, Any], slots: list[Any], timeout_s: float = 120.0
    ) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._data, data_w = ctx.Pipe(duplex=False)
        ctrl_r, self._ctrl = ctx.Pipe(duplex=False)
        with contextlib.suppress(OSError):
            fcntl.fcntl(self._data.fileno(), F_SETPIPE_SZ, PIPE_BYTES)
        self.proc = ctx.Process(
            target=_feeder_main,
            args=(config.model_dump(mode="json"), plan, [slot_info(s) for s in slots], data_w, ctrl_r),
            name="replay-feeder",
            daemon=True,
        )
        self.proc.start()
        data_w.close()
        ctrl_r.close()
        self.local: collections.deque = collections.deque()
        self.received = 0  # segments and messages received (for tests and status)
        self.max_local = 0
        self.gen = -1
        self._dead = False
        if not self._data.poll(timeout_s):
            self.close()
            raise HilnavError(f"the feeder process did not start within {timeout_s:g} s")
        try:
            first = self._data.recv()
        except (EOFError, OSError):
            first = ("error", -1, "feeder: the process ended before it was ready")
        if first[0] != "ready":
            self.close()
            raise HilnavError(str(first[2]))

    def restart(self, gen: int, start_ns: int, loop_k: int = 0, powerup: bool = False) -> None:
        """Produce generation ``gen`` from ``start_ns``; segments of older generations still in the
        pipe are dropped by the caller (they carry their generation)."""
        self.local.clear()
        self.gen = gen
        with contextlib.suppress(OSError):
            self._ctrl.send(("restart", gen, start_ns, loop_k, powerup))

    def fill(self, n: int = 1) -> int:
        """Receive up to ``n`` items that are ready (never waits); how many were received."""
        k = 0
        while k < n and len(self.local) < LOCAL_MAX and not self._dead:
            try:
                if not self._data.poll():
                    break
                item = self._data.recv()
            except (EOFError, OSError):
                self._dead = True
                item = ("error", self.gen, "feeder: the feeder process ended unexpectedly")
            self.local.append(item)
            self.received += 1
            k += 1
        self.max_local = max(self.max_local, len(self.local))
        return k

    def get_nowait(self) -> Any:
        """The next item (a :class:`Segment` or a ``(kind, gen, …)`` message); ``queue.Empty``."""
        if not self.local:
            self.fill(1)
        if not self.local:
            raise queue.Empty
        return self.local.popleft()

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._ctrl.send(("close",))
        with contextlib.suppress(Exception):
            self._data.close()  # a producer blocked on a full pipe gets EPIPE and ends
        self.proc.join(2.0)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(2.0)
        with contextlib.suppress(Exception):
            self._ctrl.close()
