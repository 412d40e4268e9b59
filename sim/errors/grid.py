"""The two-rate time grid the IMU errors live on.

N inertial frames of ``frame_dt_ns`` (10 ms), each split into ``sub`` high-rate samples
(6 → 600 Hz). High-rate sample j stands for the sub-interval [j, j+1)·T_hi with
T_hi = frame_dt/sub; its error value is the process at the sub-interval's midpoint (white
noise: its mean over the sub-interval). A fast Gauss–Markov (τ < FAST_TAU_FRAMES frames) is
realised at the midpoints jointly with its exact integral over each sub-interval, which goes
into the increment. Slow processes are generated exactly on the N+1 frame boundaries
t_k = k·frame_dt and linearly interpolated to the midpoints, so Σ_frame e_j·T_hi is the
trapezoid integral of the same realisation — exact for the interpolant, not for the process:
at τ = 20 frames the 600 Hz sample variance is 1.6 % and the frame-increment variance 0.8 %
below σ² resp. the exact OU integral's (both ∝ frame_dt/τ: 0.16 % / 0.08 % at 200 frames).
Times are integers in ns; T_hi is only used as a float factor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nav.exceptions import HilnavError

AXES = ("x", "y", "z")
#: a Gauss–Markov process is generated on the frame grid only if τ ≥ FAST_TAU_FRAMES · frame_dt,
#: else at the high rate with its exact integral (so τ ≪ frame_dt stays exact); the grid's
#: interpolation deficit at the threshold: −1.6 % sample variance, −0.8 % increment variance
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
