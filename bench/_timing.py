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
