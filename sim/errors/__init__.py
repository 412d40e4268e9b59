"""Sensor error models, the error-model file, and their synthesis (docs/error-model.md).

    model = load_error_model("hg1700-ag58")          # or a path to a TOML file
    out = synthesize_imu(model, dtheta, dv, rate, accel, frame_dt_ns=10_000_000, sub=6, seed=1234)
    gn = synthesize_gnss(model, t_ns, pos_lla, vel_enu, seed=1234)
    imu = ImuErrorStream(model, seed=1234); part = imu.apply(dth_chunk, dv_chunk, rate_chunk, acc_chunk)

Names are imported lazily so that light users (e.g. ``sim.errors.streams``) stay light.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "ErrorModel": "sim.errors.model_file",
    "Outage": "sim.errors.model_file",
    "builtin_profiles": "sim.errors.model_file",
    "error_model_from_dict": "sim.errors.model_file",
    "error_model_to_dict": "sim.errors.model_file",
    "load_error_model": "sim.errors.model_file",
    "save_error_model": "sim.errors.model_file",
    "ImuErrorStream": "sim.errors.synthesis",
    "ImuSynthesis": "sim.errors.synthesis",
    "synthesize_imu": "sim.errors.synthesis",
    "GnssErrorStream": "sim.errors.gnss",
    "GnssSynthesis": "sim.errors.gnss",
    "synthesize_gnss": "sim.errors.gnss",
    "Stream": "sim.errors.streams",
    "stream": "sim.errors.streams",
    "stream_key": "sim.errors.streams",
    "quantize_with_carry": "sim.errors.imu_terms",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'sim.errors' has no attribute {name!r}")
