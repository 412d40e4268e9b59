"""Benchmark of the recording format: write a 1 h 600 Hz render, read a 2 h car test.

``python -m bench.recording [--quick] [--json]``; medians of several runs. Keys:
``render_write_s`` (1 h of HG1700-style frames, 600 Hz + 100 Hz, plus 10 Hz GNSS and
100 Hz truth, to a finished file), ``render_write_x_realtime``, ``car_read_s`` (2 h car
test as logged: ~250 serial reads/s + 10 GNSS reads/s, whole-source reads of both),
``car_info_s`` (the ``hilnav log info`` statistics of that file), ``logger_write_us``
(per write_bytes call), ``car_recover_s`` (``hilnav log recover`` of that file cut at 90 %),
file sizes in bytes. Times are process CPU time (the machine is
shared; wall time under contention measures the neighbours), single-threaded code.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from bench._timing import emit
from daq.recording import RecordingReader, RecordingWriter

NS = 1_000_000_000


def _imu_stream(seconds: int, rng: np.random.Generator) -> tuple[bytes, np.ndarray, np.ndarray]:
    """Frame sizes and times of the 5×20 B + 1×44 B per 10 ms pattern (random payload)."""
    n10 = seconds * 100
    sizes = np.tile(np.array([44, 20, 20, 20, 20, 20], np.int64), n10)
    t = (np.arange(n10 * 6, dtype=np.int64) * NS) // 600
    off = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    data = rng.integers(0, 256, int(sizes.sum()), dtype=np.uint8).tobytes()
    return data, off, t


def write_render(path: Path, seconds: int, chunk_s: int = 60, **writer_kw: object) -> float:
    """Seconds to write ``seconds`` of render output in ``chunk_s`` pieces (data made beforehand)."""
    rng = np.random.default_rng(1)
    data, off, t = _imu_stream(chunk_s, rng)
    ng = chunk_s * 10 * 5
    gdata, goff = rng.integers(0, 256, 70 * ng, dtype=np.uint8).tobytes(), np.arange(ng, dtype=np.int64) * 70
    gt = (np.arange(ng, dtype=np.int64) // 5) * (NS // 10)
    nt = chunk_s * 100
    tt = np.arange(nt, dtype=np.int64) * (NS // 100)
    truth = {k: rng.normal(size=(nt, m)) for k, m in (("pos_enu_m", 3), ("vel_enu_mps", 3), ("q_bl", 4))}
    t0 = time.process_time()
    with RecordingWriter(path, metadata={"bench": "render"}, fsync=False, **writer_kw) as w:
        w.add_source("imu", "imu-serial")
        w.add_source("gps", "gnss-nmea")
        for c0 in range(0, seconds, chunk_s):
            w.write_frames("imu", data, off, t + c0 * NS)
            w.write_frames("gps", gdata, goff, gt + c0 * NS)
            w.write_truth("trajectory", tt + c0 * NS, **truth)
    return time.process_time() - t0


def write_car(path: Path, seconds: int) -> None:
    """A logged car test: IMU bytes cut into ~64 B reads, GNSS in 10 reads/s."""
    rng = np.random.default_rng(2)
    with RecordingWriter(path, metadata={"bench": "car"}, fsync=False) as w:
        w.add_source("imu", "imu-serial")
        w.add_source("gps", "gnss-nmea")
        for c0 in range(0, seconds, 600):
            n = min(600, seconds - c0)
            data, _, _ = _imu_stream(n, rng)
            nr = n * 250
            off = np.arange(nr, dtype=np.int64) * (len(data) // nr)
            w.write_frames("imu", data, off, c0 * NS + np.arange(nr, dtype=np.int64) * (NS // 250))
            ng = n * 10
            w.write_frames("gps", bytes(350 * ng), np.arange(ng, dtype=np.int64) * 350,
                           c0 * NS + np.arange(ng, dtype=np.int64) * (NS // 10))


def read_car(path: Path) -> float:
    t0 = time.process_time()
    r = RecordingReader(path)
    d, off, t = r.read_bytes("imu")
    _g, goff, gt = r.read_bytes("gps")
    assert len(d) > 0 and off.size == t.size and goff.size == gt.size
    return time.process_time() - t0


def logger_call_us(n: int = 20000) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        with RecordingWriter(Path(tmp) / "l.mcap", fsync=False) as w:
            w.add_source("imu", "imu-serial")
            piece = bytes(64)
            t0 = time.process_time()
            for i in range(n):
                w.write_bytes("imu", piece, i * 4_000_000)
            dt = time.process_time() - t0
    return dt / n * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.recording")
    ap.add_argument("--quick", action="store_true", help="10 min render, 20 min car test")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    render_s, car_s, runs = (600, 1200, 3) if a.quick else (3600, 7200, 3)
    with tempfile.TemporaryDirectory() as tmp:
        rp, cp = Path(tmp) / "render.mcap", Path(tmp) / "car.mcap"
        w = statistics.median(write_render(rp, render_s) for _ in range(runs))
        write_car(cp, car_s)
        rd = statistics.median(read_car(cp) for _ in range(runs))
        from daq.log_info import recording_info

        t0 = time.process_time()
        recording_info(cp)
        info_s = time.process_time() - t0
        cut = Path(tmp) / "killed.mcap"
        cut.write_bytes(cp.read_bytes()[: cp.stat().st_size * 9 // 10])
        from daq.recover import recover

        t0 = time.process_time()
        recover(cut, Path(tmp) / "recovered.mcap")
        recover_s = time.process_time() - t0
        res = {
            "render_seconds_s": render_s,
            "render_write_s": round(w, 4),
            "render_write_x_realtime": round(render_s / w, 1),
            "render_file_bytes": rp.stat().st_size,
            "car_seconds_s": car_s,
            "car_read_s": round(rd, 4),
            "car_info_s": round(info_s, 4),
            "car_file_bytes": cp.stat().st_size,
            "car_recover_s": round(recover_s, 4),
            "logger_write_us": round(statistics.median(logger_call_us() for _ in range(runs)), 3),
        }
    emit(res, a.json, 28)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
