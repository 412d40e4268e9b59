"""Apply an error model to ideal IMU streams at both output rates with one realisation.

The IMU gives, per inertial frame (``frame_dt_ns``, 10 ms), increments Δθ (rad) and Δv (m/s),
and per high-rate sample (``sub`` per frame, 1/600 s) rates (rad/s) and accelerations (m/s²),
all in the sensor's native axes. Every additive error process is realised once, at the high
rate (see :mod:`sim.errors.grid`); a frame's increment error is Σ e_j·T_hi over its samples, so
both rates carry the same realisation. Per sensor the order is

    y = A·u (+ G·f for gyros)  →  + additive e  →  saturation  →  quantisation (with carry)

with A = I + scale factor + non-orthogonality − [misalignment×] acting on the ideal signal u
(increments: on the ideal increment; g-sensitivity on Δv). Terms the file does not name, or
names with all-zero parameters, are not computed: with no terms the output is bit-identical
to the input. Randomness: named streams of ``seed`` (:mod:`sim.errors.streams`), e.g.
``gyro/x/white``, ``gyro/x/wave/steps``, ``accel/y/bias_instability``, ``gyro/misalignment``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nav.constants import DEG, DEG_PER_H, DEG_PER_SQRT_H, G0
from nav.exceptions import HilnavError
from sim.errors import accel as accel_models
from sim.errors import gyro as gyro_models
from sim.errors.component import Component
from sim.errors.grid import AXES, Grid
from sim.errors.imu_terms import (
    apply_linear,
    g_sensitivity,
    gauss_markov,
    linear_map,
    quantize,
    random_walk,
    saturate,
    saturate_into,
    white,
)
from sim.errors.model_file import Accel, ErrorModel, Gyro, Misalignment, NonOrthogonality, ScaleFactor
from sim.errors.streams import check_seed, normals


@dataclass
class ImuSynthesis:
    """Corrupted IMU streams and the realised error signals (SI, native axes).

    dtheta (N, 3) rad, dv (N, 3) m/s, rate (N·sub, 3) rad/s, accel (N·sub, 3) m/s² (None if the
    caller gave no high-rate samples), t_ns (N,) frame start times (int64 ns). ``truth`` holds
    per-frame means (N, 3) of every additive term that was computed — ``gyro_<term>_radps``,
    ``accel_<term>_mps2``; their sums of non-white terms ``gyro_bias_radps``/``accel_bias_mps2``;
    the total increment errors ``gyro_dtheta_error_rad``/``accel_dv_error_mps`` — and the random
    constants ``gyro_matrix``/``accel_matrix`` (3, 3, sensor ← body) and
    ``gyro_g_sensitivity_radps_per_mps2`` (3, 3), when present.
    """

    dtheta: np.ndarray
    dv: np.ndarray
    rate: np.ndarray | None
    accel: np.ndarray | None
    t_ns: np.ndarray
    truth: dict[str, np.ndarray] = field(default_factory=dict)


def _any(v: tuple[float, float, float] | None) -> bool:
    return v is not None and any(x != 0.0 for x in v)


def _gm(name: str, seed: int, sigma: float, tau_s: float, g: Grid, label: str) -> Component:
    if g.slow_on_grid(tau_s):
        return Component(
            label, grid=gauss_markov(normals(seed, name, g.n_frames + 1), sigma, tau_s, g.frame_dt_s)
        )
    return Component(label, hi=gauss_markov(normals(seed, name, g.n_hi), sigma, tau_s, g.dt_hi_s))


def _rw(name: str, seed: int, q: float, g: Grid, label: str) -> Component:
    return Component(label, grid=random_walk(normals(seed, name, g.n_frames + 1), q, g.frame_dt_s))


def _gyro_components(cfg: Gyro, seed: int, axis: str, g: Grid) -> list[Component]:
    i = AXES.index(axis)
    out: list[Component] = []
    if cfg.arw_deg_per_sqrt_h is not None and cfg.arw_deg_per_sqrt_h[i] > 0:
        eta = normals(seed, f"gyro/{axis}/white", g.n_hi)
        out.append(Component("white", hi=white(eta, cfg.arw_deg_per_sqrt_h[i] * DEG_PER_SQRT_H, g.dt_hi_s)))
    if cfg.model == "wave" and cfg.wave is not None:
        w = cfg.wave
        if w.bias_sigma_deg_per_h[i] or w.step_mean_deg_per_h[i] or w.step_sigma_deg_per_h[i]:
            out.append(gyro_models.wave(w, seed, axis, g))
    elif cfg.model == "continuous" and cfg.continuous is not None:
        c = cfg.continuous
        if c.bias_sigma_deg_per_h[i] or c.trend_sigma_deg_per_h_per_h[i] or c.gm_sigma_deg_per_h[i]:
            out.append(gyro_models.continuous(c, seed, axis, g))
    bi = cfg.bias_instability
    if bi is not None and bi.sigma_deg_per_h[i] > 0:
        out.append(
            _gm(
                f"gyro/{axis}/bias_instability",
                seed,
                bi.sigma_deg_per_h[i] * DEG_PER_H,
                bi.tau_cor_s,
                g,
                "bias_instability",
            )
        )
    rrw = cfg.rate_random_walk
    if rrw is not None and rrw.rrw_deg_per_h_per_sqrt_h[i] > 0:
        out.append(
            _rw(
                f"gyro/{axis}/rate_random_walk",
                seed,
                rrw.rrw_deg_per_h_per_sqrt_h[i] * DEG_PER_H / 60.0,
                g,
                "rate_random_walk",
            )
        )
    return out


def _accel_components(cfg: Accel, seed: int, axis: str, g: Grid) -> list[Component]:
    i = AXES.index(axis)
    out: list[Component] = []
    vrw = cfg.vrw_si()
    if vrw is not None and vrw[i] > 0:
        out.append(
            Component("white", hi=white(normals(seed, f"accel/{axis}/white", g.n_hi), vrw[i], g.dt_hi_s))
        )
    b = accel_models.constant_bias(cfg, seed, axis, g)
    if b is not None and b.grid is not None and b.grid[0] != 0.0:
        out.append(b)
    bi = cfg.bias_instability
    if bi is not None and bi.sigma_mps2[i] > 0:
        out.append(
            _gm(f"accel/{axis}/bias_instability", seed, bi.sigma_mps2[i], bi.tau_cor_s, g, "bias_instability")
        )
    rw = cfg.random_walk
    if rw is not None and rw.rrw_m_per_s2_per_sqrt_s[i] > 0:
        out.append(_rw(f"accel/{axis}/random_walk", seed, rw.rrw_m_per_s2_per_sqrt_s[i], g, "random_walk"))
    return out


def _matrix(
    kind: str, seed: int, sf: ScaleFactor | None, no: NonOrthogonality | None, ma: Misalignment | None
) -> np.ndarray | None:
    sf_s = np.array(sf.sigma_ppm) if sf is not None and _any(sf.sigma_ppm) else None
    no_s = np.array(no.sigma_mrad) if no is not None and _any(no.sigma_mrad) else None
    ma_s = np.array(ma.sigma_mrad) if ma is not None and _any(ma.sigma_mrad) else None
    if sf_s is None and no_s is None and ma_s is None:
        return None
    return linear_map(
        None if sf_s is None else normals(seed, f"{kind}/scale_factor", 3),
        sf_s,
        None if no_s is None else normals(seed, f"{kind}/non_orthogonality", 3),
        no_s,
        None if ma_s is None else normals(seed, f"{kind}/misalignment", 3),
        ma_s,
    )


def _apply(
    kind: str,
    unit: str,
    comps: dict[str, list[Component]],
    inc: np.ndarray,
    hi: np.ndarray | None,
    g: Grid,
    matrix: np.ndarray | None,
    cross: tuple[np.ndarray, np.ndarray | None, np.ndarray] | None,
    limit: float | None,
    lsb_inc: float | None,
    lsb_hi: float | None,
    carry: bool,
    truth: dict[str, np.ndarray],
) -> tuple[np.ndarray, np.ndarray | None]:
    """One sensor triad: linear map, cross term, additive errors, saturation, quantisation."""
    inc_out, hi_out = inc, hi
    if matrix is not None or cross is not None:  # A·u (+ G·Δv on increments, G·f on samples)
        a = np.eye(3) if matrix is None else matrix
        if matrix is not None:
            truth[f"{kind}_matrix"] = matrix
        none = np.empty((0, 3))
        gm, dv_ideal, f_ideal = (np.zeros((3, 3)), none, none) if cross is None else cross
        if cross is not None:
            truth[f"{kind}_g_sensitivity_radps_per_mps2"] = gm
            if hi is not None and f_ideal is None:
                raise HilnavError("synthesize_imu: g-sensitivity needs accel_samples for the rate output")
        inc_out = apply_linear(inc, a, dv_ideal, gm)
        hi_out = None if hi is None else apply_linear(hi, a, none if f_ideal is None else f_ideal, gm)
    if any(comps[a] for a in AXES):
        inc_out = inc_out.copy() if inc_out is inc else inc_out
        if hi_out is not None and hi_out is hi:
            hi_out = hi.copy()
        bias = np.zeros((g.n_frames, 3))
        for i, a in enumerate(AXES):
            his = [c.hi for c in comps[a] if c.hi is not None]
            grids = [c.grid for c in comps[a] if c.grid is not None]
            for c in comps[a]:
                m = c.frame_mean(g)
                truth.setdefault(f"{kind}_{c.name}_{unit}", np.zeros((g.n_frames, 3)))[:, i] = m
                if c.name != "white":
                    bias[:, i] += m
            g.add_axis(i, _total(his), _total(grids), hi_out, inc_out)
        truth[f"{kind}_bias_{unit}"] = bias
    if limit is not None and hi_out is not None:
        inc_out = inc_out.copy() if inc_out is inc else inc_out
        hi_out = hi.copy() if hi_out is hi else hi_out
        saturate_into(hi_out, limit, inc_out, g.sub, g.dt_hi_s)
    elif limit is not None:  # increments only: clip the frame-mean rate
        inc_out, _ = saturate(inc_out, limit * g.frame_dt_s)
    if lsb_hi is not None and hi_out is not None:
        hi_out = quantize(hi_out, lsb_hi, carry)
    if lsb_inc is not None:
        inc_out = quantize(inc_out, lsb_inc, carry)
    if inc_out is inc:
        inc_out = inc.copy()
    if hi_out is hi and hi is not None:
        hi_out = hi.copy()
    return inc_out, hi_out


def _total(parts: list[np.ndarray]) -> np.ndarray | None:
    if not parts:
        return None
    if len(parts) == 1:
        return parts[0]
    out = parts[0] + parts[1]
    for p in parts[2:]:
        out += p
    return out


def _check(name: str, a: np.ndarray | None, rows: int) -> np.ndarray | None:
    if a is None:
        return None
    a = np.asarray(a, dtype=np.float64)
    if a.shape != (rows, 3):
        raise HilnavError(f"synthesize_imu: {name} has shape {a.shape}, expected ({rows}, 3)")
    bad = ~np.isfinite(a)
    if bad.any():
        raise HilnavError(
            f"synthesize_imu: {name} has a non-finite value at row {int(np.argwhere(bad)[0, 0])}"
        )
    return a


def synthesize_imu(
    model: ErrorModel,
    dtheta: np.ndarray,
    dv: np.ndarray,
    rate_samples: np.ndarray | None = None,
    accel_samples: np.ndarray | None = None,
    *,
    frame_dt_ns: int = 10_000_000,
    sub: int = 6,
    seed: int = 0,
    t0_ns: int = 0,
) -> ImuSynthesis:
    """Corrupt ideal IMU outputs with ``model`` (gyro and accel sections), one realisation per seed.

    dtheta, dv: (N, 3) ideal increments per frame (rad, m/s); rate_samples, accel_samples:
    (N·sub, 3) ideal high-rate samples (rad/s, m/s²) or None (the error process is still realised
    at the high rate). g-sensitivity needs accel_samples for the rate output.
    """
    check_seed(seed)
    dth = _check("dtheta", dtheta, len(np.asarray(dtheta)))
    if dth is None or len(dth) == 0:
        raise HilnavError("synthesize_imu: dtheta is empty")
    g = Grid(len(dth), sub, frame_dt_ns)
    dvv = _check("dv", dv, g.n_frames)
    rate = _check("rate_samples", rate_samples, g.n_hi)
    acc = _check("accel_samples", accel_samples, g.n_hi)
    assert dvv is not None
    truth: dict[str, np.ndarray] = {}

    gy, ac = model.gyro, model.accel
    gcomp = {a: _gyro_components(gy, seed, a, g) for a in AXES}
    gmat = _matrix("gyro", seed, gy.scale_factor, gy.non_orthogonality, gy.misalignment)
    cross = None
    if gy.g_sensitivity is not None and _any(gy.g_sensitivity.sigma_deg_per_h_per_g):
        sig = np.array(gy.g_sensitivity.sigma_deg_per_h_per_g) * DEG_PER_H / G0  # rad/s per m/s²
        cross = (g_sensitivity(normals(seed, "gyro/g_sensitivity", 9), sig), dvv, acc)
    gq = gy.quantization
    out_dth, out_rate = _apply(
        "gyro",
        "radps",
        gcomp,
        dth,
        rate,
        g,
        gmat,
        cross,
        None if gy.saturation is None else gy.saturation.max_deg_per_s * DEG,
        None if gq is None else gq.dtheta_lsb_rad,
        None if gq is None else gq.rate_lsb_rad_per_s,
        True if gq is None else gq.carry,
        truth,
    )
    acomp = {a: _accel_components(ac, seed, a, g) for a in AXES}
    amat = _matrix("accel", seed, ac.scale_factor, ac.non_orthogonality, ac.misalignment)
    aq = ac.quantization
    out_dv, out_acc = _apply(
        "accel",
        "mps2",
        acomp,
        dvv,
        acc,
        g,
        amat,
        None,
        None if ac.saturation is None else ac.saturation.max_mps2,
        None if aq is None else aq.dv_lsb_si(),
        None if aq is None else aq.accel_lsb_mps2,
        True if aq is None else aq.carry,
        truth,
    )
    if any(k.startswith("gyro_") for k in truth) or not np.array_equal(out_dth, dth):
        truth["gyro_dtheta_error_rad"] = out_dth - dth
    if any(k.startswith("accel_") for k in truth) or not np.array_equal(out_dv, dvv):
        truth["accel_dv_error_mps"] = out_dv - dvv
    t_ns = int(t0_ns) + np.arange(g.n_frames, dtype=np.int64) * np.int64(frame_dt_ns)
    return ImuSynthesis(out_dth, out_dv, out_rate, out_acc, t_ns, truth)
