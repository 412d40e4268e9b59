"""Monte Carlo noise floor of the window biases (wave model) and of the continuous model.

The floor is the variance the estimation noise alone gives the window biases b̂_j: the runs hold
a *constant* bias, so whatever the window biases vary is noise — σ²_floor = E[var_j(c_j)] of the
steps c_j = b̂_j − b̂_{j−1} (the wave model's floor) and E[(b̂_j − b)²] of one window value (the
continuous model's R̂(0) floor). Two ways to measure it (``Settings.mc_mode``):

``full`` (:func:`full_floor`) — the issue's "same pipeline on synthetic data": the recording's
route is rebuilt as a smooth car route (:mod:`identify.mc_route`: the aided INS's heading and
speed history, what is and is not reproduced is listed there), its ideal increments and GNSS
truth come from ``sim``'s ideal-sensor stage, and each run adds, from its own named streams
(``sim.errors.streams``: ``identify-mc-<k>/gyro/<axis>/white``, ``…/accel/<axis>/white``,
``…/gnss/vel/<e|n|u>``), the identified constant gyro and accelerometer biases, white gyro noise of
the identified ARW and accelerometer noise of the identified VRW on every 100 Hz increment
(the integral of the 600 Hz white noise over a frame has exactly that variance, so the 600 Hz
samples are not synthesised), and GNSS velocities delayed by the identified τ̂ with white noise of
the identified σ_w. Then the real pipeline runs on them (:func:`identify.pipeline.identify`: the
numba loops, the delay passes, the Picard heading passes, the constant and windowed regressions)
with the recording's settings, started at the identified delay and with the recording's ARW as the
noise PSD floor of the observability test; the Allan stage is skipped (not needed for the floor).

``linear`` (:func:`linear_floor`) — the fast option: the loops' *linear* error model — the same
discrete loop transfer H the regression uses — driven along the recording's logged attitude Ĉ(t)
with white gyro noise of the identified ARW, through the same least-squares operator as the real
feedback signals. It leaves out what the linear model does not hold: the accelerometer and GNSS
noise, the delay and heading estimates, the loops' nonlinearity and their attitude errors in the
regressors. On an HG1700-class drive, where the gyro ARW dominates, the two agree within the Monte
Carlo spread (``tests/test_identify_mc.py``) and the linear one costs ~1/150 as much
(``bench/identify.py``: ``mc_floor_*``); with noisier accelerometers it misses their share (VRW 30×
the HG1700's: the full floor's variance is 2.6× the linear one's).

Runs go to an executor (``concurrent.futures.ProcessPoolExecutor`` by default; any executor with
``submit``, e.g. a Dask client's, works: :func:`sim.batch.open_executor`), in chunks, every run
with its own explicit seed, so the floor is the same wherever the chunks ran. Workers get their
data by value, pickled with the task — the linear floor the (small) attitude rows and the
least-squares operator, the full floor the route's knots (:class:`identify.mc_route.McRoute`, a few
arrays per knot) from which each worker process rebuilds the ideal sensors once — never a path to
a local file, so a Dask cluster without a shared file system runs it as well.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from identify.mc_route import McRoute, ideal_sensors, route_from_log
from identify.regression import Fit, LoopFilters, _shift_inputs
from identify.streams import IdentInputs, inputs_from_arrays
from nav.constants import NS_PER_S
from nav.exceptions import HilnavError
from sim.errors.streams import Stream, stream_seed

if TYPE_CHECKING:
    from identify.loop import LoopLog

MODES = ("full", "linear")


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
    mode: str = "linear"  #: "full" or "linear"
    errors: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0, 2)), repr=False)
    #: (runs, J, 2) window-bias errors b̂_j − b of every run

    @property
    def step_var_se(self) -> np.ndarray:
        """(2,) standard error of ``step_var`` (the runs' spread / √runs)."""
        return self.step_var_spread / np.sqrt(max(self.runs, 1))

    @property
    def window_var_se(self) -> np.ndarray:
        """(2,) standard error of ``window_var`` from the runs' per-run mean squared errors."""
        per_run = (self.errors**2).mean(1)
        return per_run.std(0, ddof=1) / np.sqrt(self.runs) if self.runs > 1 else np.full(2, np.inf)


def floor_from_errors(err: np.ndarray, arw: float, mode: str) -> FloorResult:
    """The floor's statistics from the window-bias errors ``err`` (runs, J, 2) of constant-bias runs."""
    runs = err.shape[0]
    steps = np.diff(err, axis=1)
    sv = steps.var(axis=1, ddof=1) if steps.shape[1] > 1 else np.zeros((runs, 2))
    return FloorResult(
        runs=runs,
        step_var=sv.mean(0),
        step_var_spread=sv.std(0),
        window_var=(err**2).mean((0, 1)),
        window_mean_err=err.mean(1).mean(0),
        window_err_std=err.std(0).mean(0),
        arw_rad_per_sqrt_s=float(arw),
        mode=mode,
        errors=err,
    )


def _executor(executor: Executor | None) -> tuple[Executor, bool]:
    if executor is not None:
        return executor, False
    return ProcessPoolExecutor(max_workers=max(1, min(os.cpu_count() or 1, 4))), True


def _collect(ex: Executor, own: bool, fn, jobs: list[tuple], progress) -> np.ndarray:
    try:
        futs = [ex.submit(fn, *j) for j in jobs]
        parts = []
        for f in futs:
            parts.append(f.result())
            if progress is not None:
                progress(len(parts[-1]))
    finally:
        if own:
            ex.shutdown()
    return np.concatenate(parts)


# ------------------------------------------------------------------------------------ linear
def _linear_chunk(
    c: np.ndarray, rows: np.ndarray, solve: np.ndarray, seeds: list[np.random.SeedSequence], arw: float,
    t_log: float, h: tuple[np.ndarray, np.ndarray],
) -> np.ndarray:  # fmt: skip
    """Window-bias errors (runs, J, 2) of the linear model for the given seeds (arrays by value)."""
    from scipy.signal import lfilter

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


def linear_floor(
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
    """The linear-model floor from ``runs`` runs of the windowed fit ``fit`` (columns gyro_x_w*,
    gyro_y_w*) along the logged attitude ``c_bl``; run k's seed is
    ``stream_seed(seed, "identify-mc-<k>")``."""
    if runs < 1:
        raise HilnavError(f"Monte Carlo runs must be ≥ 1, got {runs}")
    names = fit.names
    idx = [i for i, n in enumerate(names) if n.startswith("gyro_x_w") or n.startswith("gyro_y_w")]
    solve = np.ascontiguousarray(fit.solve[idx])  # ordered x0, y0, x1, y1, ...
    c = np.ascontiguousarray(_shift_inputs(c_bl)[:, :2, :])
    rows = np.asarray(fit.design.rows)
    seeds = [stream_seed(seed, f"identify-mc-{k}") for k in range(runs)]
    ex, own = _executor(executor)
    jobs = [
        (c, rows, solve, seeds[a : a + chunk], float(arw_rad_per_sqrt_s), filters.t_log_s, filters.h)
        for a in range(0, runs, chunk)
    ]
    err = _collect(ex, own, _linear_chunk, jobs, progress)
    return floor_from_errors(err, arw_rad_per_sqrt_s, "linear")


def noise_floor(*args, **kwargs) -> FloorResult:
    """:func:`linear_floor` (the name before the full-pipeline floor existed)."""
    return linear_floor(*args, **kwargs)


# ------------------------------------------------------------------------------------ full
@dataclass(frozen=True)
class StartPoint:
    """A warm start of the pipeline for a full floor's run: the delay the loops start with, and the
    gyro noise PSD floor of the observability test (rad²/s, the recording's ARW²) in place of an
    Allan stage, which is skipped."""

    delay_s: float
    psd_min: float


@dataclass(frozen=True)
class McErrors:
    """What the full floor's runs put on the ideal sensors (SI, body axes X, Y, Z)."""

    gyro_bias_radps: tuple[float, float, float]
    accel_bias_mps2: tuple[float, float, float]
    arw_rad_per_sqrt_s: tuple[float, float, float]
    vrw_mps_per_sqrt_s: tuple[float, float, float]
    gnss_vel_sigma_mps: float
    gnss_delay_s: float


def synthetic_inputs(route: McRoute, err: McErrors, seed: int, run: int) -> IdentInputs:
    """Run ``run``'s synthetic recording: the route's ideal increments with constant biases and white
    noise, GNSS velocity V(t − τ) + noise at the route's epochs (named streams of ``seed``)."""
    ideal = ideal_sensors(route, err.gnss_delay_s)
    n = route.imu_n
    dt = route.imu_dt_ns / NS_PER_S
    pre = f"identify-mc-{run}/"
    dth = ideal.dtheta + np.asarray(err.gyro_bias_radps) * dt
    dv = ideal.dv + np.asarray(err.accel_bias_mps2) * dt
    for i, ax in enumerate("xyz"):
        if err.arw_rad_per_sqrt_s[i] > 0:
            w = Stream(seed, f"{pre}gyro/{ax}/white").normals(n)
            dth[:, i] += w * (err.arw_rad_per_sqrt_s[i] * np.sqrt(dt))
        if err.vrw_mps_per_sqrt_s[i] > 0:
            w = Stream(seed, f"{pre}accel/{ax}/white").normals(n)
            dv[:, i] += w * (err.vrw_mps_per_sqrt_s[i] * np.sqrt(dt))
    tags = route.gnss_t_ns[ideal.gnss_keep]
    vel = ideal.gnss_vel.copy()
    m = len(tags)
    if err.gnss_vel_sigma_mps > 0:
        for i, ax in enumerate("enu"):
            vel[:, i] += Stream(seed, f"{pre}gnss/vel/{ax}").normals(m) * err.gnss_vel_sigma_mps
    vel[~route.gnss_has_up[ideal.gnss_keep], 2] = np.nan
    lat, lon, h = ideal.gnss_lat, ideal.gnss_lon, ideal.gnss_h
    return inputs_from_arrays(ideal.imu_t_ns, dth, dv, dt, tags, vel, lat, lon, h, earth=route.earth)


def _full_chunk(
    identify: Callable[..., Any], route: McRoute, err: McErrors, settings: Any, start: StartPoint, seed: int,
    runs: list[int],
) -> np.ndarray:  # fmt: skip
    """Window-bias errors (runs, J, 2) of the real pipeline ``identify`` on the given runs' synthetic
    data (the function travels by reference: its module and name)."""
    b = np.asarray(err.gyro_bias_radps[:2])
    out = []
    for k in runs:
        try:
            idn = identify(synthetic_inputs(route, err, seed, k), settings, start=start)
        except HilnavError as exc:
            raise HilnavError(f"Monte Carlo run {k} (seed {seed}) failed: {exc}") from None
        out.append(idn.window_bias - b)
    return np.stack(out)


def full_floor(
    inp: IdentInputs,
    log: LoopLog,
    err: McErrors,
    settings: Any,
    start: StartPoint,
    *,
    pipeline: Callable[..., Any],
    runs: int,
    seed: int = 0,
    executor: Executor | None = None,
    chunk: int = 4,
    progress=None,
) -> FloorResult:
    """The full-pipeline floor: ``runs`` runs of ``pipeline`` (:func:`identify.pipeline.identify`,
    passed in so that this module need not import it) with ``settings`` (a
    :class:`identify.pipeline.Settings`; no Monte Carlo of their own, started at ``start``) on
    synthetic drives along ``inp``'s route (rebuilt from the loops' ``log``) with the errors
    ``err``; run k draws its noise from the named streams ``identify-mc-<k>/…`` of ``seed``."""
    if runs < 1:
        raise HilnavError(f"Monte Carlo runs must be ≥ 1, got {runs}")
    route = route_from_log(log, inp)
    s = dataclasses.replace(settings, mc_runs=0)
    ex, own = _executor(executor)
    jobs = [
        (pipeline, route, err, s, start, int(seed), list(range(a, min(a + chunk, runs))))
        for a in range(0, runs, chunk)
    ]
    out = _collect(ex, own, _full_chunk, jobs, progress)
    return floor_from_errors(out, float(np.mean(err.arw_rad_per_sqrt_s[:2])), "full")
