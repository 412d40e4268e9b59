"""The static vehicle: an IMU at rest at ``[initial]`` (position, heading, pitch, roll)."""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Literal

from nav.constants import DEG
from sim.kinematic import StaticScene, static_trajectory
from sim.trajectory import Trajectory, hold_at_rest, slice_trajectory
from sim.vehicles.base import Strict, VehicleKind


class StaticVehicle(Strict):
    kind: Literal["static"]


def static_of(scene: Any) -> StaticScene:
    """``[initial]`` → :class:`sim.kinematic.StaticScene`."""
    i = scene.initial
    return StaticScene(
        lat_rad=i.lat_deg * DEG,
        lon_rad=i.lon_deg * DEG,
        h_m=i.h_m,
        duration_s=scene.scene.duration_s,
        heading_rad=i.heading_deg * DEG,
        pitch_rad=i.pitch_deg * DEG,
        roll_rad=i.roll_deg * DEG,
    )


class StaticRun:
    """A vehicle at rest: every sample the same (sim.kinematic.static_trajectory's values)."""

    def __init__(self, scene: Any) -> None:
        one = static_trajectory(replace(static_of(scene), duration_s=scene.dt_ns / 1e9), dt_ns=scene.dt_ns)
        self.first = slice_trajectory(one, 0, 1)
        self.done = 0

    def advance(self, n: int) -> Trajectory:
        t = hold_at_rest(self.first, n)
        t.t0_ns = self.first.t0_ns + self.done * self.first.dt_ns
        self.done += n
        return t


class Static(VehicleKind):
    kind = "static"
    vehicle_model = StaticVehicle
    what = "static scene"

    def run(self, scene: Any) -> StaticRun:
        return StaticRun(scene)
