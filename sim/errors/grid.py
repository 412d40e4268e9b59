"""The two-rate time grid the IMU errors live on.

N inertial frames of ``frame_dt_ns`` (10 ms), each split into ``sub`` high-rate samples
(6 → 600 Hz). High-rate sample j stands for the sub-interval [j, j+1)·T_hi with
T_hi = frame_dt/sub; its error value is the process at the sub-interval's midpoint.
Slow processes are generated exactly on the N+1 frame boundaries t_k = k·frame_dt and
linearly interpolated to the midpoints, so Σ_frame e_j·T_hi is the trapezoid integral of
the same realisation. Times are integers in ns; T_hi is only used as a float factor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from nav.exceptions import HilnavError

AXES = ("x", "y", "z")
#: a Gauss–Markov process is generated on the frame grid only if τ ≥ FAST_TAU_FRAMES · frame_dt,
#: else at the high rate (so τ ≪ frame_dt stays exact)
FAST_TAU_FRAMES = 20


@dataclass(frozen=True)
class Grid:
    n_frames: int
    sub: int
    frame_dt_ns: int

    def __post_init__(self) -> None:
        for name in ("n_frames", "sub", "frame_dt_ns"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer):
                raise HilnavError(f"{name} must be an integer, got {v!r}")
        if self.n_frames < 1:
            raise HilnavError(f"need at least one frame, got n_frames = {self.n_frames}")
        if self.sub < 1:
            raise HilnavError(f"sub (high-rate samples per frame) must be >= 1, got {self.sub}")
        if self.frame_dt_ns <= 0:
            raise HilnavError(f"frame_dt_ns must be > 0, got {self.frame_dt_ns}")

    @property
    def n_hi(self) -> int:
        return self.n_frames * self.sub

    @property
    def frame_dt_s(self) -> float:
        return self.frame_dt_ns / 1e9

    @property
    def dt_hi_s(self) -> float:
        return self.frame_dt_ns / self.sub / 1e9

    def slow_on_grid(self, tau_s: float) -> bool:
        return tau_s >= FAST_TAU_FRAMES * self.frame_dt_s

    def interpolate(self, x_grid: np.ndarray) -> np.ndarray:
        """(N+1,) boundary values → (N·sub,) midpoint values by linear interpolation."""
        w = (np.arange(self.sub) + 0.5) / self.sub
        a, b = x_grid[:-1, None], x_grid[1:, None]
        return (a + (b - a) * w).reshape(-1)

    def frame_mean_of_grid(self, x_grid: np.ndarray) -> np.ndarray:
        """Frame means of the interpolated signal: (x_k + x_{k+1})/2."""
        return 0.5 * (x_grid[:-1] + x_grid[1:])

    def frame_mean(self, x_hi: np.ndarray) -> np.ndarray:
        """Frame means of a (N·sub,) high-rate signal."""
        return _frame_sum(x_hi, self.sub) / self.sub


@njit(cache=True, nogil=True)
def _frame_sum(x: np.ndarray, sub: int) -> np.ndarray:
    n = len(x) // sub
    out = np.empty(n)
    for k in range(n):
        s = 0.0
        for i in range(sub):
            s += x[k * sub + i]
        out[k] = s
    return out
