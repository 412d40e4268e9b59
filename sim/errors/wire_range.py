"""The error model's saturation against a wire profile's control-field range (i16 counts).

A saturation limit above what the wire's 16-bit rate/acceleration fields can carry would make
the encoder refuse the frames ("counts outside the field range") instead of the sensor
saturating; :func:`check_wire_range` refuses such a model up front with the keys and the range.
"""

from __future__ import annotations

from typing import Protocol

from nav.constants import DEG
from nav.exceptions import HilnavError
from sim.errors.model_file import ErrorModel

#: largest count of a signed 16-bit control field
I16_MAX = 32767


class WireLsbs(Protocol):
    """What the check needs of a wire profile (e.g. ``daq.imu_profile.ImuProfile``)."""

    name: str
    rate_lsb_rad_s: float
    accel_lsb_mps2: float


def check_wire_range(model: ErrorModel, profile: WireLsbs, source: str) -> None:
    """HilnavError if gyro/accel saturation exceeds ±32767 LSB of the profile's control fields."""
    rate_max = I16_MAX * profile.rate_lsb_rad_s  # rad/s
    acc_max = I16_MAX * profile.accel_lsb_mps2  # m/s²
    gs, as_ = model.gyro.saturation, model.accel.saturation
    if gs is not None and gs.max_deg_per_s * DEG > rate_max:
        raise HilnavError(
            f"{source}: gyro.saturation.max_deg_per_s = {gs.max_deg_per_s:g} exceeds the {profile.name} "
            f"control field range ±{rate_max / DEG:.5g} °/s; use max_deg_per_s <= {rate_max / DEG:.5g}"
        )
    if as_ is not None and as_.max_mps2 > acc_max:
        raise HilnavError(
            f"{source}: accel.saturation.max_mps2 = {as_.max_mps2:g} exceeds the {profile.name} "
            f"control field range ±{acc_max:.4g} m/s²; use max_mps2 <= {acc_max:.4g}"
        )
