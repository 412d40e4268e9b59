"""Timing helpers the benchmarks share: medians of repeated runs, and printing the result dict."""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable
from typing import Any


def median_time(
    fn: Callable[[], Any], runs: int, clock: Callable[[], float] = time.perf_counter
) -> tuple[float, Any]:
    """Median over ``runs`` calls of ``fn`` of ``clock`` seconds (wall by default) → (s, last result)."""
    out = None
    times = []
    for _ in range(runs):
        t = clock()
        out = fn()
        times.append(clock() - t)
    return statistics.median(times), out


def median_cpu_wall(fn: Callable[[], Any], runs: int) -> tuple[float, float]:
    """Medians over ``runs`` calls of ``fn`` → (process CPU s, wall s)."""
    cpu, wall = [], []
    for _ in range(runs):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return statistics.median(cpu), statistics.median(wall)


def emit(res: dict[str, Any], as_json: bool, width: int, spec: str = "") -> None:
    """Print ``res`` as one JSON object, or as ``key value`` lines (key padded to ``width``)."""
    if as_json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:{width}s} {v:{spec}}")


def _baseline_work() -> float:
    """The fixed reference workload: sort 2¹⁹ seeded normals (numpy, one thread) and a pure-Python
    loop of 2·10⁵ multiply-adds — project-independent, so a regression never moves it."""
    import numpy as np

    x = np.random.default_rng(20261214).standard_normal(1 << 19)
    s = float(np.sort(x)[-1])
    for i in range(200_000):
        s += i * 1e-9
    return s


def baseline_run() -> tuple[float, float]:
    """One run of the fixed baseline workload (~40 ms on the 2-core VM) → (wall s, process CPU s).

    Timed right before each repeat of a benchmark, its ratio to that repeat tells a loaded
    machine (both slow down, the ratio holds) from a regression (only the benchmark slows)."""
    c0, w0 = time.process_time(), time.perf_counter()
    _baseline_work()
    return time.perf_counter() - w0, time.process_time() - c0

