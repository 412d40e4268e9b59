"""Accelerometer bias of docs/method.md §7: a constant per run (identified value or random).

δf = δf_BIAS + w; δf_BIAS = bias_mps2 (identified), or ~ N(0, bias_sigma_mps2²) per axis and run.
The white part w and the optional extension terms are in :mod:`sim.errors.imu_terms`.
"""

from __future__ import annotations

from sim.errors.grid import AXES
from sim.errors.model_file import Accel
from sim.errors.streams import Stream


def constant_bias(cfg: Accel, seed: int, axis: str) -> float | None:
    """The per-run constant bias, m/s² (None if the file names neither value nor σ)."""
    i = AXES.index(axis)
    if cfg.bias_mps2 is not None:
        return cfg.bias_mps2[i]
    if cfg.bias_sigma_mps2 is not None:
        return cfg.bias_sigma_mps2[i] * Stream(seed, f"accel/{axis}/bias").normals(1)[0]
    return None
