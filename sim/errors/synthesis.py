"""Apply an error model to ideal IMU streams at both output rates with one realisation.

The IMU gives, per inertial frame (``frame_dt_ns``, 10 ms), increments Δθ (rad) and Δv (m/s),
and per high-rate sample (``sub`` per frame, 1/600 s) rates (rad/s) and accelerations (m/s²),
all in the sensor's native axes. Every additive error process is realised once, at the high
rate (see :mod:`sim.errors.grid`); a frame's increment error is the integral of that
realisation over the frame — Σ e_j·T_hi over its samples, except that a fast Gauss–Markov adds
its exact integral (drawn jointly with its midpoint samples) — so both rates carry the same
realisation. :class:`ImuErrorStream` applies the model chunk by
chunk of consecutive frames with all state carried (:mod:`sim.errors.triad`), so the output does
not depend on where the chunks are cut; :func:`synthesize_imu` is one chunk. Per sensor the order is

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

from nav.constants import DEG, DEG_PER_H, DEG_PER_SQRT_H, G0
from nav.exceptions import HilnavError
from sim.errors import accel as accel_models
from sim.errors import gyro as gyro_models
from sim.errors.arrays import rows3
from sim.errors.grid import AXES, Grid
from sim.errors.imu_terms import g_sensitivity, linear_map
from sim.errors.model_file import Accel, ErrorModel, Gyro, Misalignment, NonOrthogonality, ScaleFactor
from sim.errors.streams import Stream, check_seed, normals
from sim.errors.triad import (
    GridAR1,
    GridLinear,
    GridProcess,
    HiProcess,
    TriadErrors,
    WaveLevels,
    gauss_markov_process,
)

#: chunks with at least this many high-rate samples synthesise the two triads in parallel (threads=2)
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


def _gm(term: str, name: str, seed: int, axis: int, sigma: float, tau_s: float, g: Grid,
        grid: list[GridProcess], hi: list[HiProcess]) -> None:  # fmt: skip
    p = gauss_markov_process(term, axis, Stream(seed, name), sigma, tau_s, g)
    (hi if isinstance(p, HiProcess) else grid).append(p)  # type: ignore[arg-type]


def _rw(term: str, name: str, seed: int, axis: int, q: float, g: Grid) -> GridAR1:
    return GridAR1(term, axis, Stream(seed, name), 1.0, q * float(np.sqrt(g.frame_dt_s)), 0.0)


def _white(name: str, seed: int, axis: int, root_psd: float, g: Grid) -> HiProcess:
    return HiProcess("white", axis, Stream(seed, name), True, 0.0, root_psd / float(np.sqrt(g.dt_hi_s)))


def _gyro_processes(
    cfg: Gyro, seed: int, g: Grid, source: str
) -> tuple[list[HiProcess], list[GridProcess], list[WaveLevels]]:
    hi: list[HiProcess] = []
    grid: list[GridProcess] = []
    waves: list[WaveLevels] = []
    for i, axis in enumerate(AXES):
        if cfg.arw_deg_per_sqrt_h is not None and cfg.arw_deg_per_sqrt_h[i] > 0:
            hi.append(_white(f"gyro/{axis}/white", seed, i, cfg.arw_deg_per_sqrt_h[i] * DEG_PER_SQRT_H, g))
        if cfg.model == "wave" and cfg.wave is not None:
            w = cfg.wave
            if w.bias_sigma_deg_per_h[i] or w.step_mean_deg_per_h[i] or w.step_sigma_deg_per_h[i]:
                waves.append(gyro_models.wave(w, seed, axis, g, source))
        elif cfg.model == "continuous" and cfg.continuous is not None:
            c = cfg.continuous
            if c.bias_sigma_deg_per_h[i] or c.trend_sigma_deg_per_h_per_h[i] or c.gm_sigma_deg_per_h[i]:
                cg, ch = gyro_models.continuous(c, seed, axis, g)
                grid += cg
                hi += ch
        bi = cfg.bias_instability
        if bi is not None and bi.sigma_deg_per_h[i] > 0:
            _gm("bias_instability", f"gyro/{axis}/bias_instability", seed, i,
                bi.sigma_deg_per_h[i] * DEG_PER_H, bi.tau_cor_s, g, grid, hi)  # fmt: skip
        rrw = cfg.rate_random_walk
        if rrw is not None and rrw.rrw_deg_per_h_per_sqrt_h[i] > 0:
            q = rrw.rrw_deg_per_h_per_sqrt_h[i] * DEG_PER_H / 60.0
            grid.append(_rw("rate_random_walk", f"gyro/{axis}/rate_random_walk", seed, i, q, g))
    return hi, grid, waves


def _accel_processes(cfg: Accel, seed: int, g: Grid) -> tuple[list[HiProcess], list[GridProcess]]:
    hi: list[HiProcess] = []
    grid: list[GridProcess] = []
    vrw = cfg.vrw_si()
    for i, axis in enumerate(AXES):
        if vrw is not None and vrw[i] > 0:
            hi.append(_white(f"accel/{axis}/white", seed, i, float(vrw[i]), g))
        b = accel_models.constant_bias(cfg, seed, axis)
        if b is not None and b != 0.0:
            grid.append(GridLinear("bias_constant", i, b, 0.0, g.frame_dt_s))
        bi = cfg.bias_instability
        if bi is not None and bi.sigma_mps2[i] > 0:
            _gm("bias_instability", f"accel/{axis}/bias_instability", seed, i, bi.sigma_mps2[i],
                bi.tau_cor_s, g, grid, hi)  # fmt: skip
        rw = cfg.random_walk
        if rw is not None and rw.rw_m_per_s2_per_sqrt_s[i] > 0:
            q = rw.rw_m_per_s2_per_sqrt_s[i]
            grid.append(_rw("random_walk", f"accel/{axis}/random_walk", seed, i, q, g))
    return hi, grid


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


def _check(name: str, a: np.ndarray | None, rows: int | None) -> np.ndarray | None:
    return rows3("synthesize_imu", name, a, rows)


class ImuErrorStream:
    """An error model applied to consecutive chunks of ideal IMU frames, one realisation per seed.

    ``apply(dtheta, dv, rate_samples, accel_samples, first_frame)`` corrupts frames
    [first_frame, first_frame + N); chunks must follow each other (first_frame = the previous
    chunk's end, starting at 0). Concatenating the chunks' outputs (and their per-frame truth)
    gives bit-identically what one call over the whole record gives, however the record is cut.
    Parameters as :func:`synthesize_imu`; ``threads`` = 2 runs the two triads in parallel on
    chunks of ≥ PARALLEL_MIN_SAMPLES high-rate samples (same result); ``source`` (the model's
    file or built-in name) prefixes errors about the model's values.
    """

    def __init__(
        self,
        model: ErrorModel,
        *,
        seed: int = 0,
        frame_dt_ns: int = 10_000_000,
        sub: int = 6,
        t0_ns: int = 0,
        gyro_model: str | None = None,
        threads: int = 1,
        source: str | None = None,
    ) -> None:
        check_seed(seed)
        src = source or (f"error model {model.name!r}" if model.name else "error model")
        self.grid = g = Grid(1, sub, frame_dt_ns)  # validates sub and frame_dt_ns
        self.frame_dt_ns, self.sub, self.t0_ns, self.threads = int(frame_dt_ns), int(sub), int(t0_ns), threads
        self.next_frame = 0
        gy, ac = model.gyro, model.accel
        if gyro_model is not None and gyro_model != gy.model:  # the scene's choice overrides the file's
            if gyro_model not in ("wave", "continuous", "none"):
                raise HilnavError(f"gyro_model must be 'wave', 'continuous' or 'none', got {gyro_model!r}")
            if gyro_model != "none" and getattr(gy, gyro_model) is None:
                raise HilnavError(
                    f"{src}: gyro_model = {gyro_model!r}, but the error model has no [gyro.{gyro_model}]"
                )
            gy = gy.model_copy(update={"model": gyro_model})
        hi, grid, waves = _gyro_processes(gy, seed, g, src)
        gs = None
        if gy.g_sensitivity is not None and _any(gy.g_sensitivity.sigma_deg_per_h_per_g):
            sig = np.array(gy.g_sensitivity.sigma_deg_per_h_per_g) * DEG_PER_H / G0  # rad/s per m/s²
            gs = g_sensitivity(normals(seed, "gyro/g_sensitivity", 9), sig)
        gq = gy.quantization
        self.gyro = TriadErrors(
            "gyro", "radps", g.frame_dt_ns, g.sub, hi, grid, waves,
            _matrix("gyro", seed, gy.scale_factor, gy.non_orthogonality, gy.misalignment), gs,
            None if gy.saturation is None else gy.saturation.max_deg_per_s * DEG,
            None if gq is None else gq.dtheta_lsb_rad, None if gq is None else gq.rate_lsb_rad_per_s,
            True if gq is None else gq.carry,
        )  # fmt: skip
        hi, grid = _accel_processes(ac, seed, g)
        aq = ac.quantization
        self.accel = TriadErrors(
            "accel", "mps2", g.frame_dt_ns, g.sub, hi, grid, [],
            _matrix("accel", seed, ac.scale_factor, ac.non_orthogonality, ac.misalignment), None,
            None if ac.saturation is None else ac.saturation.max_mps2,
            None if aq is None else aq.dv_lsb_si(), None if aq is None else aq.accel_lsb_mps2,
            True if aq is None else aq.carry,
        )  # fmt: skip

    def apply(
        self,
        dtheta: np.ndarray,
        dv: np.ndarray,
        rate_samples: np.ndarray | None = None,
        accel_samples: np.ndarray | None = None,
        first_frame: int | None = None,
    ) -> ImuSynthesis:
        """Corrupt the next chunk: dtheta, dv (N, 3) rad, m/s; samples (N·sub, 3) rad/s, m/s² or None.

        ``first_frame`` (optional check) must equal :attr:`next_frame`. ``t_ns`` of the result is
        t0_ns + (first_frame + arange(N))·frame_dt_ns. Truth: as :class:`ImuSynthesis`; every chunk
        has the same keys, so the per-frame arrays concatenate.
        """
        k0 = self.next_frame
        if first_frame is not None and first_frame != k0:
            raise HilnavError(
                "ImuErrorStream.apply: chunks must be consecutive: "
                f"expected first_frame = {k0}, got {first_frame}"
            )
        dth = _check("dtheta", dtheta, None)
        if dth is None or len(dth) == 0:
            raise HilnavError("synthesize_imu: dtheta is empty")
        n = len(dth)
        dvv = _check("dv", dv, n)
        rate = _check("rate_samples", rate_samples, n * self.sub)
        acc = _check("accel_samples", accel_samples, n * self.sub)
        assert dvv is not None
        if self.gyro.gsens is not None and rate is not None and acc is None:
            raise HilnavError("synthesize_imu: g-sensitivity needs accel_samples for the rate output")

        def gyro_side() -> tuple[np.ndarray, np.ndarray | None, dict[str, np.ndarray]]:
            return self.gyro.apply(k0, dth, rate, dvv, acc)

        def accel_side() -> tuple[np.ndarray, np.ndarray | None, dict[str, np.ndarray]]:
            return self.accel.apply(k0, dvv, acc, None, None)

        # the two triads are independent (own streams and state): the compiled passes release the
        # GIL, so they may run in parallel; the result does not depend on it
        if self.threads > 1 and n * self.sub >= PARALLEL_MIN_SAMPLES:
            with ThreadPoolExecutor(max_workers=1) as ex:
                fa = ex.submit(accel_side)
                out_dth, out_rate, tg = gyro_side()
                out_dv, out_acc, ta = fa.result()
        else:
            out_dth, out_rate, tg = gyro_side()
            out_dv, out_acc, ta = accel_side()
        truth = {**tg, **ta}
        if self.gyro.active:
            truth["gyro_dtheta_error_rad"] = out_dth - dth
        if self.accel.active:
            truth["accel_dv_error_mps"] = out_dv - dvv
        self.next_frame = k0 + n
        t_ns = self.t0_ns + (k0 + np.arange(n, dtype=np.int64)) * np.int64(self.frame_dt_ns)
        return ImuSynthesis(out_dth, out_dv, out_rate, out_acc, t_ns, truth)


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
    source: str | None = None,
) -> ImuSynthesis:
    """Corrupt ideal IMU outputs with ``model`` (gyro and accel sections), one realisation per seed.

    dtheta, dv: (N, 3) ideal increments per frame (rad, m/s); rate_samples, accel_samples:
    (N·sub, 3) ideal high-rate samples (rad/s, m/s²) or None (the error process is still realised
    at the high rate). g-sensitivity needs accel_samples for the rate output. ``gyro_model``
    ("wave" | "continuous" | "none") overrides the file's ``gyro.model`` (a scene's choice).
    ``threads`` = 2 synthesises gyros and accelerometers in parallel on long records (same result;
    worth it only on an otherwise idle machine). One chunk of :class:`ImuErrorStream`, except that
    an all-zero total error with no other truth of its triad (e.g. saturation only, nothing
    clipped) is left out of ``truth`` (the stream always reports it, so its chunks concatenate).
    """
    s = ImuErrorStream(
        model, seed=seed, frame_dt_ns=frame_dt_ns, sub=sub, t0_ns=t0_ns, gyro_model=gyro_model,
        threads=threads, source=source,
    )  # fmt: skip
    out = s.apply(dtheta, dv, rate_samples, accel_samples)
    for kind, key in (("gyro", "gyro_dtheta_error_rad"), ("accel", "accel_dv_error_mps")):
        others = any(k.startswith(kind + "_") and k != key for k in out.truth)
        if key in out.truth and not others and not np.any(out.truth[key]):
            del out.truth[key]  # e.g. saturation only and nothing clipped: the output is the input
    return out
