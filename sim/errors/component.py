"""One realised additive error term of one axis, as the synthesis stage sums it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.errors.grid import Grid


@dataclass
class Component:
    """An additive error signal in SI (rad/s or m/s²) of one axis.

    ``hi``: (N·sub,) values at the high-rate midpoints, or None; ``grid``: (N+1,) values on the
    frame boundaries (interpolated linearly in between), or None. Either or both may be given.
    """

    name: str
    hi: np.ndarray | None = None
    grid: np.ndarray | None = None

    def frame_mean(self, g: Grid) -> np.ndarray:
        out = np.zeros(g.n_frames)
        if self.hi is not None:
            out += g.frame_mean(self.hi)
        if self.grid is not None:
            out += g.frame_mean_of_grid(self.grid)
        return out
