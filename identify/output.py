"""The identification's outputs: the error-model file (`sim.errors` schema) and a JSON summary.

Error model: ``[gyro]`` with both tables (``[gyro.wave]``: σ_0 = |b̂_0|, Δt, M̂[c], σ̂[c] — the
upper bound when σ[c] is not identifiable; ``[gyro.continuous]``: |δω_0|, |δω_t|, σ, τ_COR) and the
ARW; ``[accel]`` the identified horizontal biases (the vertical one is not observable with a
GNSS-aided vertical channel: written 0) and the VRW; ``[gnss]`` the delay and velocity noise;
``[uncertainty]`` the standard errors; ``[provenance]`` the recording, its SHA-256 and the settings.
The vertical gyro has no window estimates: its wave steps are written 0 and its σ_0 is |b̂_Z|.
"""

from __future__ import annotations

import datetime as _dt
import math
from typing import Any

import numpy as np

from identify.noise import loop_arw_interval
from identify.pipeline import Identification
from nav.constants import DEG, DEG_PER_SQRT_H
from nav.version import __version__
from sim.errors import ErrorModel
from sim.errors.model_file import error_model_from_dict

DPH = DEG / 3600.0  #: 1 °/h in rad/s


def _f(x: float | None, scale: float = 1.0) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return float(x) / scale


def summary(idn: Identification) -> dict[str, Any]:
    """The JSON object of ``hilnav identify run --json`` (SI or datasheet units in the key names)."""
    f = idn.fit
    gb = [_f(f.value(f"gyro_{a}"), DPH) for a in "xyz"]
    gse = [_f(f.std(f"gyro_{a}"), DPH) for a in "xyz"]
    acc_ok = f.observable.get("accel", False)
    out: dict[str, Any] = {
        "recording": idn.inputs.path,
        "recording_sha256": idn.inputs.sha256,
        "imu_source": idn.inputs.imu_source or None,
        "gnss_source": idn.inputs.gnss_source or None,
        "gnss_source_reason": idn.inputs.gnss_source_reason or None,
        "duration_s": idn.inputs.duration_s,
        "settings": idn.settings.as_dict(),
        "gyro_bias_deg_per_h": gb,
        "gyro_bias_se_deg_per_h": gse,
        "accel_bias_mps2": [_f(f.value("accel_x")), _f(f.value("accel_y"))] if acc_ok else None,
        "accel_bias_se_mps2": [_f(f.std("accel_x")), _f(f.std("accel_y"))] if acc_ok else None,
        "azimuth_error0_deg": _f(
            (f.value("azimuth0") or 0.0) + idn.heading_correction_rad + idn.settings.heading_offset_deg * DEG,
            DEG,
        )
        if f.observable.get("azimuth", False)
        else None,
        "azimuth_error0_se_deg": _f(f.std("azimuth0"), DEG),
        "gnss_delay_s": idn.delay_s,
        "gnss_delay_se_s": idn.delay.delay_se_s if idn.delay else None,
        "gnss_vel_sigma_mps": idn.delay.vel_sigma_mps if idn.delay else None,
        "window_s": idn.settings.window_s,
        "window_start_s": [float(x) for x in idn.window_start_s],
        "window_gyro_bias_deg_per_h": (idn.window_bias / DPH).tolist(),
        "window_gyro_bias_se_deg_per_h": (idn.window_se / DPH).tolist(),
        "arw_deg_per_sqrt_h": (idn.allan.arw_deg_per_sqrt_h.tolist() if idn.allan else None),
        "arw_ci_deg_per_sqrt_h": ((idn.allan.arw_ci / DEG_PER_SQRT_H).tolist() if idn.allan else None),
        "vrw_m_per_s_per_sqrt_h": ((idn.allan.vrw_m_per_s_per_sqrt_s * 60.0).tolist() if idn.allan else None),
        "arw_from_loop_residual_deg_per_sqrt_h": idn.arw_from_loop_rad_per_sqrt_s / DEG_PER_SQRT_H,
        "arw_from_loop_residual_ci_deg_per_sqrt_h": [
            _f(x, DEG_PER_SQRT_H) for x in loop_arw_interval(f.noise_psd_residual, f.noise_psd_dof)
        ],
        "arw_from_loop_residual_dof": _f(f.noise_psd_dof),
        "static_segment_s": ([idn.allan.start_s, idn.allan.duration_s] if idn.allan else None),
        "condition_number": f.condition,
        "passes": idn.passes,
        "notes": idn.notes,
    }
    if not acc_ok:
        out["accel_bias_reason"] = f.reasons.get("accel", "unobservable")
    if not f.observable.get("azimuth", False):
        out["azimuth_error0_reason"] = f.reasons.get("azimuth", "unobservable")
    obs: dict[str, Any] = {"condition_number": f.condition, "parameters": {}}
    for g, ok in f.observable.items():
        obs[g] = {"observable": ok, "reason": f.reasons.get(g, "")}
    for name, th, se in zip(f.names, f.theta, f.se, strict=True):
        if name.startswith("init_"):
            continue
        unit, sc = (
            ("deg_per_h", DPH)
            if name.startswith("gyro")
            else ("mps2", 1.0)
            if name.startswith("accel")
            else ("deg", DEG)
        )
        obs["parameters"][name] = {"value": float(th) / sc, "se": float(se) / sc, "unit": unit}
    out["observability"] = obs
    w = idn.wave
    out["wave"] = (
        None
        if w is None
        else {
            "window_s": w.window_s,
            "n_windows": w.n_windows,
            "bias0_deg_per_h": (w.bias0 / DPH).tolist(),
            "step_mean_deg_per_h": (w.step_mean / DPH).tolist(),
            "step_mean_se_deg_per_h": (w.step_mean_se / DPH).tolist(),
            "step_sigma_deg_per_h": (w.step_sigma / DPH).tolist(),
            "step_sigma_raw_deg_per_h": (np.sqrt(w.step_var_raw) / DPH).tolist(),
            "floor_sigma_deg_per_h": (np.sqrt(w.floor_var) / DPH).tolist(),
            "floor_source": w.floor_source,
            "step_sigma_identifiable": w.identifiable.tolist(),
            "step_sigma_upper_bound_deg_per_h": (w.upper_bound / DPH).tolist(),
        }
    )
    c = idn.continuous
    out["continuous"] = (
        None
        if c is None
        else {
            "bias0_deg_per_h": (c.bias0 / DPH).tolist(),
            "trend_deg_per_h_per_h": (c.trend * 3600.0 / DPH).tolist(),
            "trend_se_deg_per_h_per_h": (c.trend_se * 3600.0 / DPH).tolist(),
            "gm_sigma_deg_per_h": (c.gm_sigma / DPH).tolist(),
            "tau_cor_s": c.tau_cor_s.tolist(),
            "tau_cor_flag": c.flag,
        }
    )
    if idn.floor is not None:
        out["monte_carlo"] = {
            "runs": idn.floor.runs,
            "mode": idn.floor.mode,
            "step_sigma_floor_deg_per_h": (np.sqrt(idn.floor.step_var) / DPH).tolist(),
            "window_sigma_deg_per_h": (np.sqrt(idn.floor.window_var) / DPH).tolist(),
        }
    return _finite(out)


def _finite(o: Any) -> Any:
    """Non-finite floats → None (JSON has no NaN/inf)."""
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_finite(v) for v in o]
    if isinstance(o, float | np.floating):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.integer):
        return int(o)
    return o


def _three(xy: np.ndarray, z: float) -> list[float]:
    return [float(xy[0]), float(xy[1]), float(z)]


def to_error_model(idn: Identification, *, model: str | None = None, name: str = "") -> ErrorModel:
    """The error-model file's content (validated by the `sim.errors` schema)."""
    s = idn.settings
    f = idn.fit
    active = model or ("wave" if s.model in ("wave", "both") else "continuous")
    bz = abs(f.value("gyro_z") or 0.0) / DPH
    bz_se = (f.std("gyro_z") or 0.0) / DPH
    gyro: dict[str, Any] = {"model": active}
    unc: dict[str, Any] = {"gyro": {}}
    if idn.allan is not None:
        gyro["arw_deg_per_sqrt_h"] = [float(x) for x in idn.allan.arw_deg_per_sqrt_h]
        half = (idn.allan.arw_ci[:, 1] - idn.allan.arw_ci[:, 0]) / 2.0 / DEG_PER_SQRT_H
        unc["gyro"]["arw_deg_per_sqrt_h"] = [float(x) for x in half]
    else:
        gyro["arw_deg_per_sqrt_h"] = float(idn.arw_from_loop_rad_per_sqrt_s / DEG_PER_SQRT_H)
    w = idn.wave
    if w is not None and s.model in ("wave", "both"):
        sig = np.where(w.identifiable, w.step_sigma, w.upper_bound)
        gyro["wave"] = {
            "bias_sigma_deg_per_h": _three(np.abs(w.bias0) / DPH, bz),
            "step_interval_s": float(w.window_s),
            "step_mean_deg_per_h": _three(w.step_mean / DPH, 0.0),
            "step_sigma_deg_per_h": _three(sig / DPH, 0.0),
        }
        se0 = idn.window_se[0] / DPH
        sd_sigma = np.where(
            sig > 0, np.sqrt(np.where(np.isfinite(w.step_sigma_sd), w.step_sigma_sd, 0.0)) / DPH, 0.0
        )
        unc["gyro"]["wave"] = {
            "bias_sigma_deg_per_h": _three(se0, bz_se),
            "step_mean_deg_per_h": _three(
                np.where(np.isfinite(w.step_mean_se), w.step_mean_se, 0.0) / DPH, 0.0
            ),
            "step_sigma_deg_per_h": _three(sd_sigma, 0.0),
        }
    c = idn.continuous
    if c is not None and s.model in ("continuous", "both"):
        gyro["continuous"] = {
            "bias_sigma_deg_per_h": _three(np.abs(c.bias0) / DPH, bz),
            "trend_sigma_deg_per_h_per_h": _three(np.abs(c.trend) * 3600.0 / DPH, 0.0),
            "gm_sigma_deg_per_h": _three(c.gm_sigma / DPH, 0.0),
            "tau_cor_s": float(max(np.nanmean(c.tau_cor_s), 1.0)),
        }
        unc["gyro"]["continuous"] = {
            "trend_sigma_deg_per_h_per_h": _three(
                np.where(np.isfinite(c.trend_se), c.trend_se, 0.0) * 3600 / DPH, 0.0
            ),
        }
    if "wave" not in gyro and "continuous" not in gyro:
        gyro["model"] = "none"
    elif gyro["model"] not in gyro:
        gyro["model"] = "wave" if "wave" in gyro else "continuous"
    accel: dict[str, Any] = {}
    if f.observable.get("accel", False):
        accel["bias_mps2"] = [float(f.value("accel_x")), float(f.value("accel_y")), 0.0]
        unc["accel"] = {"bias_mps2": [float(f.std("accel_x")), float(f.std("accel_y")), 0.0]}
    if idn.allan is not None:
        accel["vrw_ft_per_s_per_sqrt_h"] = [float(x) for x in idn.allan.vrw_ft_per_s_per_sqrt_h]
    gnss: dict[str, Any] = {"delay_s": float(min(max(idn.delay_s, 0.0), 10.0))}
    if idn.delay is not None:
        gnss["vel_sigma_mps"] = float(idn.delay.vel_sigma_mps)
        unc["gnss"] = {"delay_s": float(idn.delay.delay_se_s)}
    settings = {k: v for k, v in s.as_dict().items() if isinstance(v, str | int | float | bool)}
    for key in ("imu_source", "gnss_source"):  # which of the recording's sources were used
        if getattr(idn.inputs, key):
            settings[key] = getattr(idn.inputs, key)
    notes = list(idn.notes)
    if not f.observable.get("accel", False):
        notes.append(f.reasons.get("accel", "accelerometer biases unobservable"))
    notes.append("vertical accelerometer bias not observable (GNSS-aided vertical channel): written 0")
    if idn.delay_s < 0:
        notes.append(f"estimated delay {idn.delay_s:.4f} s < 0: written 0")
    if w is not None and "wave" in gyro and not np.all(w.identifiable):
        axes = ", ".join("XY"[i] for i in range(2) if not w.identifiable[i])
        notes.append(
            f"wave step sigma of {axes}: not identifiable from the noise floor ({w.floor_source}); "
            "the upper bound is written"
        )
    if c is not None and "continuous" in gyro:
        for i in range(2):
            if c.flag[i] != "ok":
                notes.append(f"tau_cor of {'XY'[i]}: {c.flag[i]} ({c.tau_cor_s[i]:.0f} s)")
    data = {
        "schema": "hilnav-error-model/1",
        "name": name or "identified",
        "description": f"identified by hilnav identify from {idn.inputs.path or 'arrays'}",
        "gyro": gyro,
        "accel": accel,
        "gnss": gnss,
        "provenance": {
            "recording": idn.inputs.path or "arrays",
            "recording_sha256": idn.inputs.sha256 or "",
            "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "tool": f"hilnav identify {__version__}",
            "settings": settings,
            "notes": "; ".join(notes),
        },
        "uncertainty": {k: v for k, v in unc.items() if v},
    }
    return error_model_from_dict(data, source="identified error model")
