"""Accelerometer bias of method.md §1.5 c: a constant per run (identified value or random).

δf = δf_BIAS + w; δf_BIAS = bias_mps2 (identified), or ~ N(0, bias_sigma_mps2²) per axis and run.
The white part w and the optional extension terms are in :mod:`sim.errors.imu_terms`.
"""

from __future__ import annotations

import numpy as np

from sim.errors.component import Component
from sim.errors.grid import AXES, Grid
from sim.errors.model_file import Accel
from sim.errors.streams import normals


def constant_bias(cfg: Accel, seed: int, axis: str, g: Grid) -> Component | None:
    """The per-run constant bias, m/s² (None if the file names neither value nor σ)."""
    i = AXES.index(axis)
    if cfg.bias_mps2 is not None:
        b = cfg.bias_mps2[i]
    elif cfg.bias_sigma_mps2 is not None:
        b = cfg.bias_sigma_mps2[i] * normals(seed, f"accel/{axis}/bias", 1)[0]
    else:
        return None
    return Component("bias_constant", grid=np.full(g.n_frames + 1, b))
