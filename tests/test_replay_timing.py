"""Scheduler timing machinery: the feeder process keeps the schedule exact with bounded read-ahead,
and a session's time line is anchored only once the first PRIME_NS of sends are at hand."""

from __future__ import annotations

import multiprocessing
import time
from pathlib import Path

import numpy as np
import pytest

from hilnav.testing_replay import write_replay_recording
from replay.engine import OutSlot
from replay.feeder import LOCAL_MAX, SEG_MAX, FeederProcess, Producer, Segment, slot_info
from replay.outputs import PtyPort
from replay.scheduler import PRIME_NS, Scheduler
from replay.session import OutputSpec, SessionConfig, validate
from replay.slcan_adapter import SlcanAdapter

NS = 1_000_000_000


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("timing") / "t.mcap"
    return path, write_replay_recording(path, 12.0, can_hz=600, block_s=5.0)


def _slots(cfg: SessionConfig, plan: dict, run: Path) -> list[OutSlot]:
    ports = [PtyPort("imu", run / "imu"), PtyPort("gnss", run / "gnss"), SlcanAdapter("can", run / "can")]
    return [OutSlot(i, p.name, p, plan["outputs"][p.name], p.name == "can") for i, p in enumerate(ports)]


def _config(path: Path, run: Path) -> SessionConfig:
    outs = [
        OutputSpec(name="imu", kind="pty"),
        OutputSpec(name="gnss", kind="pty"),
        OutputSpec(name="can", kind="slcan-pty"),
    ]
    return SessionConfig(recording=path, outputs=outs, run_dir=run)


def _flatten(items: list) -> tuple[list, list, list]:
    ts, outs, pieces = [], [], []
    for it in items:
        if isinstance(it, Segment):
            ts += it.ts
            outs += it.outs
            pieces += it.items
    return ts, outs, pieces


def test_feeder_process_gives_the_exact_schedule_in_small_segments(rec, tmp_path):
    path, src = rec
    cfg = _config(path, tmp_path)
    plan = validate(cfg)
    slots = _slots(cfg, plan, tmp_path)
    try:
        local: list = []
        Producer(cfg, plan, [slot_info(s) for s in slots], lambda it: local.append(it) or True).produce(
            1, plan["start_ns"]
        )
        fp = FeederProcess(cfg, plan, slots)
        try:
            fp.restart(1, plan["start_ns"])
            got: list = []
            t_end = time.monotonic() + 60
            while time.monotonic() < t_end:
                try:
                    item = fp.get_nowait()
                except Exception:
                    time.sleep(0.001)
                    continue
                got.append(item)
                if not isinstance(item, Segment) and item[0] == "end":
                    break
            assert fp.max_local <= LOCAL_MAX
        finally:
            fp.close()
        assert not fp.proc.is_alive()
    finally:
        for s in slots:
            s.port.close()
    assert got[-1] == ("end", 1, 0)
    segs = [g for g in got if isinstance(g, Segment)]
    assert all(0 < s.n <= SEG_MAX and s.gen == 1 for s in segs)
    ts, outs, pieces = _flatten(got)
    assert (ts, outs, pieces) == _flatten(local)  # the same sends as the producer in this process
    assert ts == sorted(ts)
    # every IMU frame, byte for byte, at its recorded time
    data, _, t_imu = src["imu"]
    imu = [p for o, p in zip(outs, pieces, strict=True) if o == 0]
    assert b"".join(imu) == data and len(imu) == t_imu.size
    assert [t for t, o in zip(ts, outs, strict=True) if o == 0] == t_imu.tolist()
    assert sum(o == 2 for o in outs) == src["can"][1].size


def test_feeder_read_ahead_is_bounded_and_a_restart_gets_through_a_full_pipe(tmp_path):
    path = tmp_path / "long.mcap"
    write_replay_recording(path, 240.0, gnss=False, block_s=10.0)  # ~5 MB of pickled sends
    cfg = SessionConfig(recording=path, outputs=[OutputSpec(name="imu", kind="pty")], run_dir=tmp_path)
    plan = validate(cfg)
    port = PtyPort("imu", tmp_path / "imu")
    slot = OutSlot(0, "imu", port, plan["outputs"]["imu"], False)
    fp = FeederProcess(cfg, plan, [slot])
    try:
        fp.restart(1, plan["start_ns"])
        time.sleep(3.0)  # the producer runs ahead until the pipe is full, then blocks
        ahead = 0
        while True:  # everything it could produce without a reader
            fp.fill(LOCAL_MAX)
            if not fp.local:
                break
            item = fp.local.popleft()
            if isinstance(item, Segment):
                ahead = max(ahead, item.ts[-1])
            assert not (isinstance(item, tuple) and item[0] == "end")
            if fp.received > 10_000:
                break
        span_s = (ahead - plan["start_ns"]) / NS
        assert 1.0 < span_s < 120.0, span_s  # ran ahead, but nowhere near the 240 s recording
        fp.restart(2, plan["start_ns"] + 200 * NS)
        t_end = time.monotonic() + 30
        first = None
        while time.monotonic() < t_end and first is None:
            try:
                item = fp.get_nowait()
            except Exception:
                time.sleep(0.001)
                continue
            if isinstance(item, Segment) and item.gen == 2:
                first = item
        assert first is not None and first.ts[0] >= plan["start_ns"] + 200 * NS
    finally:
        fp.close()
        port.close()
    assert not fp.proc.is_alive()


def test_the_time_line_is_anchored_with_prime_ns_of_sends_at_hand(rec, tmp_path):
    path, _ = rec
    cfg = _config(path, tmp_path)
    plan = validate(cfg)
    a, b = multiprocessing.Pipe()
    sched = Scheduler(cfg, plan, b)
    try:
        sched.command(("start",))
        assert sched.state == "running" and sched.seg is not None
        last = max(s.ts[-1] for s in sched.feeder.local if isinstance(s, Segment))
        # a first segment alone can hold one send (the first block's sends before the next block)
        assert last - sched.seg.ts[0] >= PRIME_NS or len(sched.feeder.local) >= LOCAL_MAX
        st = sched.status()
        assert set(st["late_causes"]) == {"housekeeping", "wake", "send"}
        assert set(st["housekeeping_cost_us"]) >= {"poll", "fill", "status", "gc0"}
    finally:
        sched.feeder.close()
        sched.close_ports()
        a.close()
        b.close()
    assert np.isfinite(st["cpu_percent"])


@pytest.mark.parametrize("n", [1, 2, 3, 101, 4096])
def test_status_percentiles_equal_numpys(n):
    from replay.engine import percentiles

    x = np.random.default_rng(n).integers(-50_000, 5_000_000, n)
    assert np.allclose(percentiles(x, (50, 99)), np.percentile(x, [50, 99]), rtol=0, atol=1e-6)
    assert percentiles(np.full(7, 3), (0, 100)) == [3.0, 3.0]
