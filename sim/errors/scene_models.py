"""The error models a scene names, loaded and checked as a render will use them.

``hilnav sim check`` and ``hilnav sim render`` call :func:`check_scene_error_models`, so a scene
whose error-model file is broken (bad TOML, unknown key, negative Δt, a wave step shorter than
a 600 Hz sample, a gyro model the file has no table for, a saturation beyond the wire range)
fails at check time with the file, key and rule — not half-way through a render.
"""

from __future__ import annotations

from typing import Any

from sim.errors.model_file import ErrorModel, load_error_model
from sim.errors.wire_range import WireLsbs, check_wire_range


def check_scene_error_models(
    sensors: Any, *, imu_profile: WireLsbs | None = None, frame_dt_ns: int = 10_000_000, sub: int = 6
) -> tuple[ErrorModel | None, ErrorModel | None]:
    """Load the IMU and GNSS error models of ``sensors`` (a scene's ``[sensors]``: ``imu`` with
    ``error_model``, ``gyro_model``; ``gnss`` with ``error_model``) and set up the IMU synthesis
    once on a 1-frame grid (frame_dt_ns, sub), which validates what depends on the rates; check
    the saturation against ``imu_profile``'s wire fields if given. Returns (imu_model,
    gnss_model), None where not named; HilnavError names the file, key and rule."""
    from sim.errors.synthesis import ImuErrorStream

    imu, gnss = sensors.imu, sensors.gnss
    imu_model = gnss_model = None
    if imu is not None and imu.error_model:
        imu_model = load_error_model(imu.error_model)
        ImuErrorStream(imu_model, frame_dt_ns=frame_dt_ns, sub=sub,
                       gyro_model=getattr(imu, "gyro_model", None), source=imu.error_model)  # fmt: skip
        if imu_profile is not None:
            check_wire_range(imu_model, imu_profile, imu.error_model)
    if gnss is not None and gnss.error_model:
        gnss_model = load_error_model(gnss.error_model)
    return imu_model, gnss_model
