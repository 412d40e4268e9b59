"""The identification pipeline: loops → delay → regression (Picard on the heading) → fits.

    run the corrected INS with Ṽ_G(t + τ̂) → ν, Ĉ, f̂_h, m, a
    τ̂, σ̂_w from (m, a); constant-bias regression → b_X, b_Y, b_Z, δf_X, δf_Y, Φ_U0
    repeat (≤ MAX_PASSES) while τ̂ moved by > 1 ms or |Φ̂_U0| > HEADING_TOL (heading ← heading − Φ̂_U0)
    the delay reported: the passes' fixed point τ_k + r_k/κ (identify.delay.combine_passes)
    windowed regression → window biases; noise floor (covariance, or Monte Carlo)
    wave and continuous fits; ARW/VRW by Allan deviation on the static segment; loop-residual
    cross-check of the ARW

:func:`identify` returns an :class:`Identification`; :mod:`identify.output` turns it into the
error-model file and the JSON summary.
"""

from __future__ import annotations

import math
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from identify.align import first_straight, initial_state
from identify.delay import DelayNoise, combine_passes, estimate_delay
from identify.fits import ContinuousFit, WaveFit, fit_continuous, fit_wave
from identify.loop import LoopLog, run_aided_ins, triple_pole_gains
from identify.montecarlo import MODES as MC_MODES
from identify.montecarlo import FloorResult, McErrors, StartPoint, full_floor, linear_floor
from identify.noise import AllanResult, allan, static_segment
from identify.regression import Fit, LoopFilters, regress
from identify.streams import IdentInputs
from nav.constants import DEG
from nav.exceptions import HilnavError

MAX_PASSES = 5
#: the initial heading is corrected and the loops rerun while |Φ̂_U0| exceeds this (the method
#: asks for it above 2°; the pass costs one INS run, so it is done down to 0.05°)
HEADING_TOL = 0.05 * DEG
DELAY_TOL_S = 1e-3
MODELS = ("wave", "continuous", "both")


@dataclass(frozen=True)
class Settings:
    t_c_s: float = 50.0
    window_s: float = 300.0
    log_rate_hz: float = 2.0  #: the loops' log and the regression's rate (the loops' bandwidth is ~1/T_c)
    skip_tc: float = 3.0  #: the fit starts this many T_c after the start
    model: str = "both"
    mc_runs: int = 0
    #: the Monte Carlo floor: "full" (the whole pipeline on synthetic drives along the recording's
    #: route) or "linear" (the loops' linear error model along the logged attitude; ~150× cheaper,
    #: gyro noise only)
    mc_mode: str = "full"
    seed: int = 0
    estimate_delay: bool = True
    delay_s: float | None = None  #: fixed delay (no estimate)
    #: start the loops with this extra heading error (what-if / the gyrocompass check S11)
    heading_offset_deg: float = 0.0

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise HilnavError(f"model {self.model!r} unknown; allowed: {', '.join(MODELS)}")
        if not (math.isfinite(self.window_s) and self.window_s > 0):
            raise HilnavError(f"window must be > 0 s, got {self.window_s}")
        if self.window_s < 6 * self.t_c_s:
            raise HilnavError(
                f"window {self.window_s:g} s is shorter than 6 T_c = {6 * self.t_c_s:g} s: a bias "
                "step would not settle within one window; lengthen the window or shorten T_c"
            )
        if self.mc_runs < 0:
            raise HilnavError(f"Monte Carlo runs must be ≥ 0, got {self.mc_runs}")
        if self.mc_mode not in MC_MODES:
            raise HilnavError(f"Monte Carlo mode {self.mc_mode!r} unknown; allowed: {', '.join(MC_MODES)}")

    def as_dict(self) -> dict[str, Any]:
        d = {
            "t_c_s": self.t_c_s,
            "window_s": self.window_s,
            "log_rate_hz": self.log_rate_hz,
            "skip_tc": self.skip_tc,
            "model": self.model,
            "mc_runs": self.mc_runs,
            "mc_mode": self.mc_mode,
            "seed": self.seed,
            "estimate_delay": self.estimate_delay,
        }
        if self.delay_s is not None:
            d["delay_s"] = self.delay_s
        if self.heading_offset_deg:
            d["heading_offset_deg"] = self.heading_offset_deg
        return d


@dataclass
class Identification:
    settings: Settings
    inputs: IdentInputs
    log: LoopLog
    fit: Fit  #: constant biases
    wfit: Fit  #: window-wise X/Y biases
    delay_s: float
    delay: DelayNoise | None
    heading_correction_rad: float
    passes: int
    wave: WaveFit | None
    continuous: ContinuousFit | None
    floor: FloorResult | None
    allan: AllanResult | None
    arw_from_loop_rad_per_sqrt_s: float
    window_bias: np.ndarray  #: (J, 2) rad/s
    window_se: np.ndarray  #: (J, 2)
    window_start_s: np.ndarray
    notes: list[str] = field(default_factory=list)
    pass_history: list[dict[str, float]] = field(default_factory=list)


def _run(
    inp: IdentInputs, s: Settings, delay_s: float, heading: float, fit: Fit | None = None, straight=None
) -> LoopLog:
    """One run of the corrected INS; with ``fit``, on increments compensated by its biases."""
    gains = triple_pole_gains(s.t_c_s, inp.earth.radius_m, inp.earth.g_mps2)
    init = initial_state(inp, heading_correction_rad=heading, straight=straight)
    dth, dv = inp.dtheta, inp.dv
    if fit is not None:
        b = np.array([fit.value(f"gyro_{a}") or 0.0 for a in "xyz"])
        f = np.array([fit.value("accel_x") or 0.0, fit.value("accel_y") or 0.0, 0.0])
        dth = dth - b * inp.dt_s
        dv = dv - f * inp.dt_s
    return run_aided_ins(
        inp.imu_t_ns,
        dth,
        dv,
        inp.dt_s,
        inp.gnss_t_ns,
        inp.gnss_vel,
        inp.gnss_lat,
        inp.gnss_lon,
        inp.gnss_h,
        init,
        gains,
        earth=inp.earth,
        delay_s=delay_s,
        lever_arm_b_m=inp.lever_arm_b_m,
        log_rate_hz=s.log_rate_hz,
    )


def identify(
    inp: IdentInputs,
    settings: Settings = Settings(),
    *,
    executor: Executor | None = None,
    progress=None,
    start: StartPoint | None = None,
) -> Identification:
    """Identify the sensor-error statistics from ``inp`` (see the module); ``start``: a warm start
    (no Allan stage, no Monte Carlo floor)."""
    s = settings
    skip = s.skip_tc * s.t_c_s
    need = skip + s.window_s
    if inp.duration_s < need:
        raise HilnavError(
            f"too short for the window: {inp.duration_s:.0f} s of data, the identification needs at least "
            f"{need:.0f} s (the loops' settling {skip:.0f} s + one {s.window_s:g}-s window)"
        )
    tau = s.delay_s if s.delay_s is not None else (start.delay_s if start is not None else 0.0)
    heading = -settings.heading_offset_deg * DEG
    dn: DelayNoise | None = None
    history: list[dict[str, float]] = []
    delays: list[tuple[float, DelayNoise]] = []  # (compensation, its residual) per pass
    filters = None
    passes = 0
    seg = static_segment(inp) if start is None else None
    al = allan(inp, seg) if seg is not None else None
    psd_min = float(np.mean(al.arw_rad_per_sqrt_s[:2])) ** 2 if al is not None else 0.0
    if start is not None:
        psd_min = start.psd_min
    straight = first_straight(inp.gnss_t_ns, inp.gnss_vel)
    for passes in range(1, MAX_PASSES + 1):
        log = _run(inp, s, tau, heading, straight=straight)
        if filters is None:
            filters = LoopFilters.from_gains(log.gains, 1.0 / s.log_rate_hz)
        fit = regress(log, filters, rate_radps=inp.earth.rate_radps, skip_s=skip, psd_min=psd_min)
        # the delay from a run on bias-compensated increments: the biases' own velocity transients
        # in turns are correlated with the acceleration and would bias τ̂ (by ≈ 6 ms on the test route)
        dn = (
            estimate_delay(_run(inp, s, tau, heading, fit, straight), skip_s=skip)
            if s.estimate_delay
            else estimate_delay(log, skip_s=skip)
        )
        delays.append((tau, dn))
        az = fit.value("azimuth0") or 0.0
        history.append(
            {
                "delay_s": tau,
                "heading_correction_deg": heading / DEG,
                "azimuth0_deg": az / DEG,
                "residual_delay_s": dn.delay_s,
            }
        )
        if progress is not None:
            progress(1)
        moved = False
        if s.estimate_delay and s.delay_s is None and abs(dn.delay_s) > DELAY_TOL_S and passes < MAX_PASSES:
            tau += dn.delay_s
            moved = True
        az_se = fit.std("azimuth0") or math.inf
        if (
            fit.observable.get("azimuth", False)
            and abs(az) > max(HEADING_TOL, 3.0 * az_se)
            and passes < MAX_PASSES
        ):
            heading += az
            moved = True
        if not moved:
            break
    assert filters is not None and dn is not None
    delay_total = tau
    if s.estimate_delay and s.delay_s is None:  # the last residual too, scaled by the loops' gain
        delay_total, delay_se, _ = combine_passes(delays)
        dn = replace(dn, delay_se_s=delay_se)
    notes: list[str] = []
    wfit = regress(
        log, filters, rate_radps=inp.earth.rate_radps, skip_s=skip, window_s=s.window_s, psd_min=psd_min
    )
    jn = [n for n in wfit.names if n.startswith("gyro_x_w")]
    jj = len(jn)
    wb = np.array([[wfit.value(f"gyro_x_w{j}"), wfit.value(f"gyro_y_w{j}")] for j in range(jj)])
    wse = np.array([[wfit.std(f"gyro_x_w{j}"), wfit.std(f"gyro_y_w{j}")] for j in range(jj)])
    edges = wfit.design.window_edges_s
    assert edges is not None
    # noise floor of the steps and of one window value, from the covariance
    ix = [wfit.names.index(f"gyro_x_w{j}") for j in range(jj)]
    iy = [wfit.names.index(f"gyro_y_w{j}") for j in range(jj)]
    floor_step, floor_win = np.zeros(2), np.zeros(2)
    for a, ids in enumerate((ix, iy)):
        cv = wfit.cov[np.ix_(ids, ids)]
        if jj > 1:
            floor_step[a] = float(
                np.mean([cv[j, j] + cv[j - 1, j - 1] - 2 * cv[j, j - 1] for j in range(1, jj)])
            )
        floor_win[a] = float(np.mean(np.diag(cv)))
    source = "covariance"
    # white noise: Allan on the static segment; loop-residual cross-check (var ν = 3aN/16)
    arw_loop = float(math.sqrt(fit.noise_psd_residual))
    arw = float(np.mean(al.arw_rad_per_sqrt_s[:2])) if al is not None else arw_loop
    if al is None and start is None:
        notes.append(
            "no static segment of ≥ 60 s: ARW/VRW not identified (the Monte Carlo floor uses the "
            "loop-residual ARW)"
        )
    floor: FloorResult | None = None
    if s.mc_runs > 0 and start is None:
        if s.mc_mode == "linear":
            floor = linear_floor(
                wfit,
                log.c_bl,
                filters,
                arw,
                runs=s.mc_runs,
                seed=s.seed,
                executor=executor,
                progress=progress,
            )
        else:
            errs = mc_errors(fit, al, arw, dn, tau, notes)
            floor = full_floor(
                inp, log, errs, s, StartPoint(tau, psd_min), pipeline=identify, runs=s.mc_runs, seed=s.seed,
                executor=executor, progress=progress,
            )  # fmt: skip
        floor_step, floor_win, source = floor.step_var, floor.window_var, "monte-carlo"
    wave = fit_wave(wb, s.window_s, floor_step, source) if jj >= 1 else None
    record = float(log.t_s[-1])
    cont = fit_continuous(wb, edges, record, s.window_s, floor_win) if jj >= 1 else None
    if jj < 3:
        notes.append(f"only {jj} window(s) of {s.window_s:g} s: σ[c] of the wave model needs ≥ 3 windows")
    return Identification(
        settings=s,
        inputs=inp,
        log=log,
        fit=fit,
        wfit=wfit,
        delay_s=delay_total,
        delay=dn,
        heading_correction_rad=heading,
        passes=passes,
        wave=wave,
        continuous=cont,
        floor=floor,
        allan=al,
        arw_from_loop_rad_per_sqrt_s=arw_loop,
        window_bias=wb,
        window_se=wse,
        window_start_s=edges,
        notes=notes + list(inp.notes),
        pass_history=history,
    )


def mc_errors(
    fit: Fit, al: AllanResult | None, arw_loop: float, dn: DelayNoise, tau: float, notes: list[str]
) -> McErrors:
    """The errors of the full floor's synthetic drives: the identified constant biases (0 for an
    unobservable one), ARW/VRW per axis from the Allan stage (without one: the loop ARW on every
    gyro, noise-free accelerometers), the GNSS velocity noise and delay."""
    b = tuple(fit.value(f"gyro_{a}") or 0.0 for a in "xyz")
    f = (fit.value("accel_x") or 0.0, fit.value("accel_y") or 0.0, 0.0)
    if al is not None:
        arw = tuple(float(x) for x in al.arw_rad_per_sqrt_s)
        vrw = tuple(float(x) for x in al.vrw_m_per_s_per_sqrt_s)
    else:
        arw, vrw = (arw_loop,) * 3, (0.0, 0.0, 0.0)
        notes.append("Monte Carlo floor: no VRW identified, the synthetic accelerometers are noise-free")
    return McErrors(b, f, arw, vrw, float(dn.vel_sigma_mps), float(tau))  # type: ignore[arg-type]
