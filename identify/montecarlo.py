"""Monte Carlo noise floor of the window biases (wave model) and of the continuous model.

Each run drives the loops' linear error model — the same discrete loop transfer H the regression
uses — along the recording's own attitude history Ĉ(t) (same route, T_c and windows) with a
synthetic gyro white noise of the identified ARW on a *constant* bias, and passes the resulting
feedback signals through the same least-squares operator as the real ones. What the window
biases then vary is the estimation noise alone: σ²_floor = E[var(c_j)] of the steps, and the
noise variance of one window value (the continuous model's R̂(0) floor). A constant bias enters
the linear model exactly, so it is left out of the runs.

Runs go to an executor (``concurrent.futures.ProcessPoolExecutor`` by default; any executor with
``submit`` works, e.g. a Dask client's), in chunks, each chunk with its own explicit seed
(``sim.errors.streams.stream_seed(seed, "identify-mc-<k>")``); the large arrays reach the workers
through one memory-mapped .npz file, not through pickling.
"""

from __future__ import annotations

import os
import tempfile
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from identify.regression import Fit, LoopFilters, _shift_inputs
from sim.errors.streams import stream_seed


@dataclass
class FloorResult:
    """Noise floor per horizontal axis (X, Y), SI."""

    runs: int
    step_var: np.ndarray  #: (2,) E[var(c_j)]
    step_var_spread: np.ndarray  #: (2,) std over runs of var(c_j)
    window_var: np.ndarray  #: (2,) E[(b̂_j − b)²] variance of one window value
    window_mean_err: np.ndarray  #: (2,) mean over runs of the mean window error (bias check)
    window_err_std: np.ndarray  #: (2,) std over runs of one window's error
    arw_rad_per_sqrt_s: float


def _run_chunk(
    npz: str, seeds: list[np.random.SeedSequence], arw: float, t_log: float, h: tuple[np.ndarray, np.ndarray]
) -> np.ndarray:
    """Window-bias errors (runs, J, 2) for the given seeds."""
    from scipy.signal import lfilter

    d = np.load(npz, mmap_mode="r")
    c = np.asarray(d["c"])  # (L, 2, 3) shifted inputs: rows E, N of Ĉ
    rows = np.asarray(d["rows"])
    solve = np.asarray(d["solve"])  # (2J, 2n)
    jj = solve.shape[0] // 2
    out = np.empty((len(seeds), jj, 2))
    sig = arw / np.sqrt(t_log)
    for k, ss in enumerate(seeds):
        rng = np.random.Generator(np.random.SFC64(ss))
        w = rng.standard_normal((c.shape[0], 3)) * sig
        w[-1] = 0.0
        eps = np.einsum("kij,kj->ki", c, w)
        nu = lfilter(h[0], h[1], eps, axis=0)
        y = np.concatenate([nu[rows, 0], nu[rows, 1]])
        th = solve @ y
        out[k, :, 0] = th[0::2]
        out[k, :, 1] = th[1::2]
    return out


def noise_floor(
    fit: Fit,
    c_bl: np.ndarray,
    filters: LoopFilters,
    arw_rad_per_sqrt_s: float,
    *,
    runs: int,
    seed: int = 0,
    executor: Executor | None = None,
    chunk: int = 25,
    progress=None,
) -> FloorResult:
    """The floor from ``runs`` runs of the windowed fit ``fit`` (columns gyro_x_w*, gyro_y_w*)."""
    names = fit.names
    idx = [i for i, n in enumerate(names) if n.startswith("gyro_x_w") or n.startswith("gyro_y_w")]
    solve = fit.solve[idx]  # ordered x0, y0, x1, y1, ...
    c = _shift_inputs(c_bl)[:, :2, :]
    own = executor is None
    ex = executor or ProcessPoolExecutor(max_workers=max(1, min(os.cpu_count() or 1, 4)))
    tmp = tempfile.NamedTemporaryFile(suffix=".npz", delete=False)
    tmp.close()
    try:
        np.savez(tmp.name, c=c, rows=fit.design.rows, solve=solve)
        seeds = [stream_seed(seed, f"identify-mc-{k}") for k in range(runs)]
        futs = [
            ex.submit(
                _run_chunk,
                tmp.name,
                seeds[a : a + chunk],
                float(arw_rad_per_sqrt_s),
                filters.t_log_s,
                filters.h,
            )
            for a in range(0, runs, chunk)
        ]
        parts = []
        for f in futs:
            parts.append(f.result())
            if progress is not None:
                progress(len(parts[-1]))
        err = np.concatenate(parts)  # (runs, J, 2)
    finally:
        if own:
            ex.shutdown()
        Path(tmp.name).unlink(missing_ok=True)
    steps = np.diff(err, axis=1)
    sv = steps.var(axis=1, ddof=1) if steps.shape[1] > 1 else np.zeros((runs, 2))
    return FloorResult(
        runs=runs,
        step_var=sv.mean(0),
        step_var_spread=sv.std(0),
        window_var=(err**2).mean((0, 1)),
        window_mean_err=err.mean(1).mean(0),
        window_err_std=err.std(0).mean(0),
        arw_rad_per_sqrt_s=float(arw_rad_per_sqrt_s),
    )
