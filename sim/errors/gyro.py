"""Gyro bias models of docs/method.md §7: the wave model and the continuous model (per axis, SI).

Wave:        δω_BIAS(t) = b_0 + Σ_{k: t_k ≤ t} c_k,  b_0 ~ N(0, σ_0²), c_k ~ N(M[c], σ²[c]),
             steps at t_k = φ + (k−1)Δt (φ = Δt, i.e. n(t) = ⌊t/Δt⌋, or φ ~ U(0, Δt] with random_phase)
Continuous:  δω_BIAS(t) = δω_0 + δω_t·t + δω̃(t), δω_0 ~ N(0, σ_0²), δω_t ~ N(0, σ_t²),
             δω̃ stationary Gauss–Markov (σ, τ_COR).
t runs from the start of the run (the first sample's interval starts at t = 0). Both are built
as resumable processes of :mod:`sim.errors.triad`.
"""

from __future__ import annotations

from nav.constants import DEG_PER_H
from nav.exceptions import HilnavError
from sim.errors.grid import AXES, Grid
from sim.errors.model_file import GyroContinuous, GyroWave
from sim.errors.streams import Stream
from sim.errors.triad import GridLinear, GridProcess, HiProcess, WaveLevels, gauss_markov_process


def wave_steps_ns(cfg: GyroWave, seed: int, axis: str) -> tuple[int, int]:
    """(Δt_ns, φ_ns): the step interval and the time of the first step, integer ns."""
    dt_ns = max(1, round(cfg.step_interval_s * 1e9))
    if not cfg.random_phase:
        return dt_ns, dt_ns
    u = Stream(seed, f"gyro/{axis}/wave/phase").uniform()
    return dt_ns, min(dt_ns, 1 + int(u * dt_ns))


def wave(cfg: GyroWave, seed: int, axis: str, g: Grid, source: str = "error model") -> WaveLevels:
    """Piecewise-constant wave-model bias (rad/s) of one axis, held at the high-rate midpoints."""
    i = AXES.index(axis)
    b0 = cfg.bias_sigma_deg_per_h[i] * DEG_PER_H * Stream(seed, f"gyro/{axis}/wave/initial").normals(1)[0]
    dt_ns, phase_ns = wave_steps_ns(cfg, seed, axis)
    if dt_ns * g.sub < g.frame_dt_ns:  # more steps than samples: a random walk, not a wave model
        raise HilnavError(
            f"{source}: gyro.wave.step_interval_s = {cfg.step_interval_s} is shorter than the high-rate "
            f"sample interval {g.dt_hi_s:.6g} s; use step_interval_s >= {g.dt_hi_s:.6g} "
            "or [gyro.rate_random_walk]"
        )
    return WaveLevels(
        i, b0, dt_ns, phase_ns,
        cfg.step_mean_deg_per_h[i] * DEG_PER_H, cfg.step_sigma_deg_per_h[i] * DEG_PER_H,
        Stream(seed, f"gyro/{axis}/wave/steps"), g.frame_dt_ns, g.sub,
    )  # fmt: skip


def continuous(
    cfg: GyroContinuous, seed: int, axis: str, g: Grid
) -> tuple[list[GridProcess], list[HiProcess]]:
    """Continuous-model bias (rad/s): constant + trend on the frame grid, δω̃ on the grid (τ ≥
    FAST_TAU_FRAMES frames) or at the high rate with its exact integral."""
    i = AXES.index(axis)
    eta = Stream(seed, f"gyro/{axis}/continuous/constants").normals(2)
    w0 = cfg.bias_sigma_deg_per_h[i] * DEG_PER_H * eta[0]
    wt = cfg.trend_sigma_deg_per_h_per_h[i] * DEG_PER_H / 3600.0 * eta[1]
    grid: list[GridProcess] = [GridLinear("continuous", i, w0, wt, g.frame_dt_s)]
    hi: list[HiProcess] = []
    sigma = cfg.gm_sigma_deg_per_h[i] * DEG_PER_H
    if sigma > 0:
        p = gauss_markov_process("continuous", i, Stream(seed, f"gyro/{axis}/continuous/gm"), sigma,
                                 cfg.tau_cor_s, g)  # fmt: skip
        (hi if isinstance(p, HiProcess) else grid).append(p)  # type: ignore[arg-type]
    return grid, hi
