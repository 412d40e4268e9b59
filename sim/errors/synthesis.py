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

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from numba import njit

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
    white,
)
from sim.errors.model_file import Accel, ErrorModel, Gyro, Misalignment, NonOrthogonality, ScaleFactor
from sim.errors.streams import check_seed, normals

#: records with at least this many high-rate samples synthesise the two triads in parallel
PARALLEL_MIN_SAMPLES = 200_000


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


@njit(cache=True, nogil=True)
def _sensor_pass(u, f, a, gm, lin, h0, h1, h2, g0, g1, g2, sub, dt_hi, limit, lsb, carry, inc, out):
    """One pass over the high-rate samples of a triad (compiled):

    e_j = h_c[j] + interp(g_c)_j;  inc[k] += Σ e_j·dt_hi;  if u has rows:
    y = A·u_j (+ G·f_j) + e_j → clip to ±limit (excess removed from inc[k]) → rint to lsb with
    the residual carried (lsb > 0; rint(y·(1/lsb) + r)) → out[j]. Empty arrays mean "absent".
    """
    n = inc.shape[0]
    have_u = u.shape[0] > 0
    have_f = f.shape[0] > 0
    hh = np.array([h0.shape[0] > 0, h1.shape[0] > 0, h2.shape[0] > 0])
    hg = np.array([g0.shape[0] > 0, g1.shape[0] > 0, g2.shape[0] > 0])
    r = np.zeros(3)
    inv = 1.0 / lsb if lsb > 0.0 else 0.0
    e = np.zeros(3)
    ga = np.zeros(3)  # grid value at the frame start
    gd = np.zeros(3)  # its change over the frame
    for k in range(n):
        if hg[0]:
            ga[0] = g0[k]
            gd[0] = g0[k + 1] - g0[k]
        if hg[1]:
            ga[1] = g1[k]
            gd[1] = g1[k + 1] - g1[k]
        if hg[2]:
            ga[2] = g2[k]
            gd[2] = g2[k + 1] - g2[k]
        for i in range(sub):
            j = k * sub + i
            w = (i + 0.5) / sub
            e[0] = h0[j] if hh[0] else 0.0
            e[1] = h1[j] if hh[1] else 0.0
            e[2] = h2[j] if hh[2] else 0.0
            for c in range(3):
                e[c] += ga[c] + gd[c] * w
                inc[k, c] += e[c] * dt_hi
            if not have_u:
                continue
            for c in range(3):
                if lin:
                    y = a[c, 0] * u[j, 0] + a[c, 1] * u[j, 1] + a[c, 2] * u[j, 2]
                else:
                    y = u[j, c]
                if have_f:
                    y += gm[c, 0] * f[j, 0] + gm[c, 1] * f[j, 1] + gm[c, 2] * f[j, 2]
                y += e[c]
                if y > limit:
                    inc[k, c] -= (y - limit) * dt_hi
                    y = limit
                elif y < -limit:
                    inc[k, c] += (-limit - y) * dt_hi
                    y = -limit
                if lsb > 0.0:
                    if carry:
                        v = y * inv + r[c]
                        q = np.rint(v)
                        r[c] = v - q
                    else:
                        q = np.rint(y * inv)
                    y = q * lsb
                out[j, c] = y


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
    none = np.empty((0, 3))
    a = np.eye(3) if matrix is None else matrix
    gm, dv_ideal, f_ideal = (np.zeros((3, 3)), None, None) if cross is None else cross
    if matrix is not None:
        truth[f"{kind}_matrix"] = matrix
    if cross is not None:
        truth[f"{kind}_g_sensitivity_radps_per_mps2"] = gm
        if hi is not None and f_ideal is None:
            raise HilnavError("synthesize_imu: g-sensitivity needs accel_samples for the rate output")
    additive = any(comps[x] for x in AXES)
    hi_work = hi is not None and (
        matrix is not None or cross is not None or additive or limit is not None or lsb_hi is not None
    )
    if not (hi_work or additive or matrix is not None or cross is not None or limit is not None or lsb_inc):
        return inc.copy(), None if hi is None else hi.copy()

    # increments: linear terms (N × 3, small), then the pass adds Σ e·dt and removes clipped excess
    if matrix is not None or cross is not None:
        inc_out = apply_linear(inc, a, none if dv_ideal is None else dv_ideal, gm)
    else:
        inc_out = inc.copy()
    empty = np.empty(0)
    hs, gs = [empty] * 3, [empty] * 3
    if additive:
        bias = np.zeros((g.n_frames, 3))
        for i, x in enumerate(AXES):
            his, grids = [], []
            for c in comps[x]:
                m = c.frame_mean(g)
                key = f"{kind}_{c.name}_{unit}"
                if key not in truth:
                    truth[key] = np.zeros((g.n_frames, 3))
                truth[key][:, i] = m
                if c.name != "white":
                    bias[:, i] += m
                if c.hi is not None:
                    his.append(c.hi)
                if c.grid is not None:
                    grids.append(c.grid)
            hs[i] = _total(his) if his else empty
            gs[i] = _total(grids) if grids else empty
        truth[f"{kind}_bias_{unit}"] = bias
    hi_out = None
    if hi_work or additive:
        u = hi if hi_work and hi is not None else none
        hi_out = np.empty_like(hi) if hi_work and hi is not None else none
        lim = np.inf if limit is None or hi is None else limit
        _sensor_pass(
            u,
            none if f_ideal is None else f_ideal,
            a,
            gm,
            matrix is not None,
            *hs,
            *gs,
            g.sub,
            g.dt_hi_s,
            lim,
            0.0 if lsb_hi is None else lsb_hi,
            carry,
            inc_out,
            hi_out,
        )
        if not hi_work:
            hi_out = None if hi is None else hi.copy()
    elif hi is not None:
        hi_out = hi.copy()
    if limit is not None and hi is None:  # increments only: clip the frame-mean rate
        inc_out, _ = saturate(inc_out, limit * g.frame_dt_s)
    if lsb_inc is not None:
        inc_out = quantize(inc_out, lsb_inc, carry)
    return inc_out, hi_out


def _total(parts: list[np.ndarray]) -> np.ndarray:
    """Sum of the parts, accumulated in place into the first (the parts are owned, fresh arrays)."""
    out = parts[0]
    for p in parts[1:]:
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
    gyro_model: str | None = None,
    threads: int = 1,
) -> ImuSynthesis:
    """Corrupt ideal IMU outputs with ``model`` (gyro and accel sections), one realisation per seed.

    dtheta, dv: (N, 3) ideal increments per frame (rad, m/s); rate_samples, accel_samples:
    (N·sub, 3) ideal high-rate samples (rad/s, m/s²) or None (the error process is still realised
    at the high rate). g-sensitivity needs accel_samples for the rate output. ``gyro_model``
    ("wave" | "continuous" | "none") overrides the file's ``gyro.model`` (a scene's choice).
    ``threads`` = 2 synthesises gyros and accelerometers in parallel on long records (same result;
    worth it only on an otherwise idle machine).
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
    if gyro_model is not None and gyro_model != gy.model:  # the scene's choice overrides the file's
        if gyro_model not in ("wave", "continuous", "none"):
            raise HilnavError(f"gyro_model must be 'wave', 'continuous' or 'none', got {gyro_model!r}")
        if gyro_model != "none" and getattr(gy, gyro_model) is None:
            raise HilnavError(f"gyro_model = {gyro_model!r}, but the error model has no [gyro.{gyro_model}]")
        gy = gy.model_copy(update={"model": gyro_model})

    def gyro_side() -> tuple[np.ndarray, np.ndarray | None, dict[str, np.ndarray]]:
        tr: dict[str, np.ndarray] = {}
        gcomp = {a: _gyro_components(gy, seed, a, g) for a in AXES}
        gmat = _matrix("gyro", seed, gy.scale_factor, gy.non_orthogonality, gy.misalignment)
        cross = None
        if gy.g_sensitivity is not None and _any(gy.g_sensitivity.sigma_deg_per_h_per_g):
            sig = np.array(gy.g_sensitivity.sigma_deg_per_h_per_g) * DEG_PER_H / G0  # rad/s per m/s²
            cross = (g_sensitivity(normals(seed, "gyro/g_sensitivity", 9), sig), dvv, acc)
        gq = gy.quantization
        inc, hi = _apply(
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
            tr,
        )
        return inc, hi, tr

    def accel_side() -> tuple[np.ndarray, np.ndarray | None, dict[str, np.ndarray]]:
        tr: dict[str, np.ndarray] = {}
        acomp = {a: _accel_components(ac, seed, a, g) for a in AXES}
        amat = _matrix("accel", seed, ac.scale_factor, ac.non_orthogonality, ac.misalignment)
        aq = ac.quantization
        inc, hi = _apply(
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
            tr,
        )
        return inc, hi, tr

    # the two triads are independent (own streams): run them in parallel on long records (the
    # numpy draws and the compiled passes release the GIL); the result does not depend on it
    if threads > 1 and g.n_hi >= PARALLEL_MIN_SAMPLES:
        with ThreadPoolExecutor(max_workers=2) as ex:
            fa = ex.submit(accel_side)
            out_dth, out_rate, tg = gyro_side()
            out_dv, out_acc, ta = fa.result()
    else:
        out_dth, out_rate, tg = gyro_side()
        out_dv, out_acc, ta = accel_side()
    truth.update(tg)
    truth.update(ta)
    if any(k.startswith("gyro_") for k in truth) or not np.array_equal(out_dth, dth):
        truth["gyro_dtheta_error_rad"] = out_dth - dth
    if any(k.startswith("accel_") for k in truth) or not np.array_equal(out_dv, dvv):
        truth["accel_dv_error_mps"] = out_dv - dvv
    t_ns = int(t0_ns) + np.arange(g.n_frames, dtype=np.int64) * np.int64(frame_dt_ns)
    return ImuSynthesis(out_dth, out_dv, out_rate, out_acc, t_ns, truth)
