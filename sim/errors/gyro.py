"""Gyro bias models of method.md §1.5: the wave model and the continuous model (per axis, SI).

Wave:        δω_BIAS(t) = b_0 + Σ_{k: t_k ≤ t} c_k,  b_0 ~ N(0, σ_0²), c_k ~ N(M[c], σ²[c]),
             steps at t_k = φ + (k−1)Δt (φ = Δt, i.e. n(t) = ⌊t/Δt⌋, or φ ~ U(0, Δt] with random_phase)
Continuous:  δω_BIAS(t) = δω_0 + δω_t·t + δω̃(t), δω_0 ~ N(0, σ_0²), δω_t ~ N(0, σ_t²),
             δω̃ stationary Gauss–Markov (σ, τ_COR).
t runs from the start of the run (the first sample's interval starts at t = 0).
"""

from __future__ import annotations

import numpy as np

from nav.constants import DEG_PER_H
from nav.exceptions import HilnavError
from sim.errors.component import Component
from sim.errors.grid import AXES, Grid
from sim.errors.imu_terms import gauss_markov
from sim.errors.model_file import GyroContinuous, GyroWave
from sim.errors.streams import normals, stream


def wave_steps_ns(cfg: GyroWave, seed: int, axis: str) -> tuple[int, int]:
    """(Δt_ns, φ_ns): the step interval and the time of the first step, integer ns."""
    dt_ns = max(1, round(cfg.step_interval_s * 1e9))
    if not cfg.random_phase:
        return dt_ns, dt_ns
    u = stream(seed, f"gyro/{axis}/wave/phase").random()
    return dt_ns, min(dt_ns, 1 + int(u * dt_ns))


def wave(cfg: GyroWave, seed: int, axis: str, g: Grid) -> Component:
    """Piecewise-constant wave-model bias at the high-rate midpoints, rad/s."""
    i = AXES.index(axis)
    b0 = cfg.bias_sigma_deg_per_h[i] * DEG_PER_H * normals(seed, f"gyro/{axis}/wave/initial", 1)[0]
    dt_ns, phase_ns = wave_steps_ns(cfg, seed, axis)
    if dt_ns * g.sub < g.frame_dt_ns:  # more steps than samples: a random walk, not a wave model
        raise HilnavError(
            f"gyro.wave.step_interval_s = {cfg.step_interval_s} is shorter than the high-rate sample "
            f"interval {g.dt_hi_s:.6g} s; use step_interval_s >= {g.dt_hi_s:.6g} or [gyro.rate_random_walk]"
        )
    f2, s2 = 2 * g.frame_dt_ns, 2 * g.sub
    # sample j (midpoint (2j+1)·F/(2s)) has seen step k iff (2j+1)·F ≥ 2s·(φ + (k−1)Δt)
    last_mid = (2 * g.n_hi - 1) * g.frame_dt_ns
    n_steps = max(0, (last_mid - s2 * phase_ns) // (s2 * dt_ns) + 1)
    c = cfg.step_mean_deg_per_h[i] + cfg.step_sigma_deg_per_h[i] * normals(
        seed, f"gyro/{axis}/wave/steps", n_steps
    )
    levels = b0 + np.concatenate(([0.0], np.cumsum(c * DEG_PER_H)))
    k = np.arange(n_steps, dtype=np.int64)
    step_t2s = s2 * (phase_ns + k * dt_ns)  # 2s·t_k
    first_j = -((g.frame_dt_ns - step_t2s) // f2)  # ceil((2s·t_k − F) / 2F)
    bounds = np.concatenate(([0], np.clip(first_j, 0, g.n_hi), [g.n_hi]))
    return Component("wave", hi=np.repeat(levels, np.diff(bounds)))


def continuous(cfg: GyroContinuous, seed: int, axis: str, g: Grid) -> Component:
    """Continuous-model bias, rad/s: trend on the frame grid, δω̃ on the grid or at the high rate."""
    i = AXES.index(axis)
    eta = normals(seed, f"gyro/{axis}/continuous/constants", 2)
    w0 = cfg.bias_sigma_deg_per_h[i] * DEG_PER_H * eta[0]
    wt = cfg.trend_sigma_deg_per_h_per_h[i] * DEG_PER_H / 3600.0 * eta[1]
    t_grid = np.arange(g.n_frames + 1) * g.frame_dt_s
    grid = w0 + wt * t_grid
    hi = None
    sigma = cfg.gm_sigma_deg_per_h[i] * DEG_PER_H
    if sigma > 0:
        name = f"gyro/{axis}/continuous/gm"
        if g.slow_on_grid(cfg.tau_cor_s):
            grid += gauss_markov(normals(seed, name, g.n_frames + 1), sigma, cfg.tau_cor_s, g.frame_dt_s)
        else:
            hi = gauss_markov(normals(seed, name, g.n_hi), sigma, cfg.tau_cor_s, g.dt_hi_s)
    return Component("continuous", hi=hi, grid=grid)
