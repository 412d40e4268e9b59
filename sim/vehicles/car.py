"""The car: a route of segments (``[[route]]``) or of waypoints (``[[waypoints]]`` + ``[drive]``).

Its scene sections (the models below) become a :class:`sim.speed_profile.CarRoute` or
:class:`sim.waypoints.WaypointRoute` (SI, rad) and, through :class:`sim.kinematic.CarRun`, the
trajectory, in pieces. The planning itself (route geometry, speed profile, car dynamics) is in
``sim.speed_profile``, ``sim.waypoints`` and ``sim.kinematic``.
"""

from __future__ import annotations

import math
import re
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from nav.constants import DEG
from nav.earth import SPHERE, WGS84
from nav.exceptions import HilnavError
from sim import kinematic, speed_profile, waypoints
from sim.autopilot import wrap_pi
from sim.vehicles.base import Strict, VehicleKind


class CarVehicle(Strict):
    kind: Literal["car"]


# --------------------------------------------------------------------------- scene sections
class RouteSegment(Strict):
    """One ``[[route]]`` segment of the car route.

    static   : stand still for ``duration_s``
    straight : accelerate/cruise/brake along the heading: reach ``speed_mps``, hold for ``duration_s``
               (``length_m`` instead of duration is allowed)
    turn     : turn by ``angle_deg`` (+ right, − left) at ``yaw_rate_dps`` keeping ``speed_mps``
    stop     : brake to a stop (then ``duration_s`` standing)
    """

    segment: Literal["static", "straight", "turn", "stop"]
    duration_s: float | None = Field(default=None, ge=0)
    length_m: float | None = Field(default=None, gt=0)
    speed_mps: float | None = Field(default=None, ge=0.1, le=60)  #: sim.speed_profile.MIN/MAX_SPEED_MPS
    angle_deg: float | None = Field(default=None, ge=-720, le=720)
    yaw_rate_dps: float | None = Field(default=None, gt=0, le=60)  #: sim.speed_profile.MAX_YAW_RATE_RADPS
    ramp_s: float | None = Field(default=None, gt=0, le=30)  #: yaw-rate ramp in/out of a turn
    accel_mps2: float | None = Field(default=None, gt=0, le=8)
    grade_pct: float | None = Field(default=None, ge=-15, le=15)

    _required: ClassVar[dict[str, tuple[str, ...]]] = {
        "static": ("duration_s",),
        "straight": ("speed_mps",),
        "turn": ("angle_deg", "yaw_rate_dps"),
        "stop": (),
    }

    @model_validator(mode="after")
    def _needs(self) -> RouteSegment:
        need = self._required[self.segment]  # type: ignore[index]
        missing = [k for k in need if getattr(self, k) is None]
        if missing:
            raise ValueError(
                f"segment {self.segment!r} needs {', '.join(missing)} (required: {', '.join(need)})"
            )
        if self.segment == "straight" and self.duration_s is None and self.length_m is None:
            raise ValueError("segment 'straight' needs duration_s or length_m")
        return self


class WaypointSpec(Strict):
    """One ``[[waypoints]]`` point: ``e_m``/``n_m`` (m east/north of the start) or ``lat_deg``/``lon_deg``
    (converted on the scene's Earth model at the start: sim.waypoints.geodetic_to_local_en);
    ``speed_mps`` = cruise speed from here on; ``stop_s`` = stop here and stand that long;
    ``corner_speed_mps`` caps the speed of the corner at this point."""

    e_m: float | None = Field(default=None, ge=-1e6, le=1e6, allow_inf_nan=False)
    n_m: float | None = Field(default=None, ge=-1e6, le=1e6, allow_inf_nan=False)
    lat_deg: float | None = Field(default=None, ge=-89.9, le=89.9)
    lon_deg: float | None = Field(default=None, ge=-180, le=180)
    speed_mps: float | None = Field(default=None, ge=0.1, le=60)
    stop_s: float | None = Field(default=None, ge=0, le=86_400)
    corner_speed_mps: float | None = Field(default=None, ge=0.1, le=60)

    @model_validator(mode="after")
    def _one_position(self) -> WaypointSpec:
        local = (self.e_m is not None, self.n_m is not None)
        geo = (self.lat_deg is not None, self.lon_deg is not None)
        if not ((all(local) and not any(geo)) or (all(geo) and not any(local))):
            raise ValueError("give the point as e_m and n_m, or as lat_deg and lon_deg (exactly one pair)")
        return self


class Drive(Strict):
    """``[drive]``: route-wide limits of a ``[[waypoints]]`` route (sim.waypoints.DriveLimits)."""

    speed_mps: float = Field(default=15.0, ge=0.1, le=60)  #: cruise speed until a waypoint sets one
    lat_accel_mps2: float = Field(default=2.0, gt=0, le=8)  #: |v·ψ̇| in corners
    accel_mps2: float = Field(default=1.5, gt=0, le=8)  #: peak acceleration
    decel_mps2: float = Field(default=2.0, gt=0, le=10)  #: peak braking
    yaw_accel_dps2: float = Field(default=10.0, gt=0, le=180)  #: peak |ψ̈| of the turn-entry/exit ramps
    max_yaw_rate_dps: float = Field(default=30.0, gt=0, le=60)  #: yaw-rate cap (slow corners)
    stop_turn_speed_mps: float = Field(default=5.0, ge=0.1, le=20)  #: corner speed after a stop there
    max_cut_m: float = Field(default=5.0, gt=0, le=1000)  #: farthest a corner's apex passes from its point
    close: bool = False  #: drive back to the first point (and stand its stop_s there again)


# --------------------------------------------------------------------------- scene → route
def car_route_of(scene: Any) -> speed_profile.CarRoute:
    """``[initial]`` + ``route`` (or ``[[waypoints]]``) → :class:`sim.speed_profile.CarRoute` (SI, rad)."""
    if scene.waypoints:
        return waypoints.waypoint_route(waypoint_route_of(scene))
    segs: list[Any] = []
    for s in scene.route or []:
        opt: dict[str, Any] = {}
        if s.segment == "static":
            segs.append(speed_profile.Static(duration_s=s.duration_s))
        elif s.segment == "straight":
            if s.accel_mps2 is not None:
                opt["accel_mps2"] = s.accel_mps2
            if s.grade_pct is not None:
                opt["grade_rad"] = math.atan(s.grade_pct / 100.0)
            segs.append(
                speed_profile.Straight(s.speed_mps, duration_s=s.duration_s, length_m=s.length_m, **opt)
            )
        elif s.segment == "turn":
            if s.ramp_s is not None:
                opt["ramp_s"] = s.ramp_s
            if s.accel_mps2 is not None:
                opt["accel_mps2"] = s.accel_mps2
            segs.append(
                speed_profile.Turn(s.angle_deg * DEG, s.yaw_rate_dps * DEG, speed_mps=s.speed_mps, **opt)  # type: ignore[operator]
            )
        else:
            if s.accel_mps2 is not None:
                opt["decel_mps2"] = s.accel_mps2
            segs.append(speed_profile.Stop(duration_s=s.duration_s or 0.0, **opt))
    i = scene.initial
    return speed_profile.CarRoute(
        segments=tuple(segs),
        lat_rad=i.lat_deg * DEG,
        lon_rad=i.lon_deg * DEG,
        h_m=i.h_m,
        heading_rad=i.heading_deg * DEG,
        grade_rad=i.pitch_deg * DEG,
    )


#: lat/lon waypoints: farthest from the start the tangent-plane mapping takes, m
MAX_LATLON_DIST_M = 20_000.0


def waypoint_route_of(scene: Any) -> waypoints.WaypointRoute:
    """``[initial]`` + ``[[waypoints]]`` + ``[drive]`` → :class:`sim.waypoints.WaypointRoute` (SI, rad).

    Points given as lat/lon are mapped to E/N m on the tangent plane at the start (the scene's
    Earth model); the first point must be the start, and a lat/lon point must lie within
    MAX_LATLON_DIST_M of it, on the start's side of the pole (|Δlon| ≤ 90°), where the car reaches
    it within sim.waypoints.MAX_LATLON_ERROR_M of its lat/lon (`latlon_landing_error_m`). A
    waypoint route starts at rest ([initial] speed_mps 0), level and unrolled (pitch_deg, roll_deg
    0), along its first leg (heading_deg absent, else it must agree).
    """
    i, d = scene.initial, scene.drive or Drive()
    lat0, lon0 = i.lat_deg * DEG, i.lon_deg * DEG
    earth = WGS84 if scene.environment.earth == "wgs84" else SPHERE
    for key, value in (("speed_mps", i.speed_mps), ("pitch_deg", i.pitch_deg), ("roll_deg", i.roll_deg)):
        if value != 0.0:
            what = {"speed_mps": "starts at rest", "pitch_deg": "is level", "roll_deg": "has no roll"}[key]
            raise HilnavError(f"initial.{key}: a waypoint route {what}: must be 0 (or absent), got {value}")
    pts, geo = [], []
    for j, w in enumerate(scene.waypoints or []):
        if w.lat_deg is not None and w.lon_deg is not None:
            if abs(wrap_pi((w.lon_deg - i.lon_deg) * DEG)) > 90.0 * DEG:
                raise HilnavError(f"waypoints[{j}]: lat/lon is across the pole from the start "
                                  "(|Δlon| > 90°); give the point as e_m/n_m or split the route")
            e, n = waypoints.geodetic_to_local_en(w.lat_deg * DEG, w.lon_deg * DEG, lat0, lon0, i.h_m, earth)
            if j == 0:
                if math.hypot(e, n) > 0.01:
                    raise HilnavError(f"waypoints[0]: the first point is the start: it must be [initial] "
                                      f"lat_deg/lon_deg ({math.hypot(e, n):.2f} m away)")
                e = n = 0.0
            elif math.hypot(e, n) > MAX_LATLON_DIST_M:
                raise HilnavError(f"waypoints[{j}]: lat/lon is {math.hypot(e, n) / 1e3:.1f} km from the "
                                  f"start, farther than the tangent-plane mapping's "
                                  f"{MAX_LATLON_DIST_M / 1e3:g} km; give the point as e_m/n_m")
            geo.append(j)
        else:
            e, n = float(w.e_m or 0.0), float(w.n_m or 0.0)
        pts.append(waypoints.Waypoint(e, n, speed_mps=w.speed_mps, stop_s=w.stop_s,
                              corner_speed_mps=w.corner_speed_mps))
    if geo:
        land = waypoints.latlon_landing_error_m(np.array([(p.e_m, p.n_m) for p in pts]), lat0, i.h_m, earth)
        worst = max(geo, key=lambda j: land[j])
        if land[worst] > waypoints.MAX_LATLON_ERROR_M:
            raise HilnavError(
                f"waypoints[{worst}]: the car would reach this lat/lon point ≈ {land[worst]:.2f} m east/west"
                " of its coordinates (the ENU route maps back to lat/lon along the way: tan φ0 / R · ∫ n de),"
                f" more than {waypoints.MAX_LATLON_ERROR_M:g} m; give it as e_m/n_m or stay nearer the start")
    limits = waypoints.DriveLimits(
        speed_mps=d.speed_mps, lat_accel_mps2=d.lat_accel_mps2, accel_mps2=d.accel_mps2,
        decel_mps2=d.decel_mps2, yaw_accel_radps2=d.yaw_accel_dps2 * DEG,
        max_yaw_rate_radps=d.max_yaw_rate_dps * DEG, stop_turn_speed_mps=d.stop_turn_speed_mps,
        max_cut_m=d.max_cut_m, close=d.close,
    )
    wr = waypoints.WaypointRoute(tuple(pts), lat_rad=lat0, lon_rad=lon0, h_m=i.h_m, limits=limits)
    if "heading_deg" in i.model_fields_set and len(pts) > 1:
        b = math.degrees(math.atan2(pts[1].e_m - pts[0].e_m, pts[1].n_m - pts[0].n_m))
        if abs(wrap_pi((i.heading_deg - b) * DEG)) > 0.01 * DEG:
            raise HilnavError(f"initial.heading_deg: a waypoint route starts along its first leg "
                              f"(bearing {b:.2f}°), got {i.heading_deg}; omit it or make it agree")
    return wr


# --------------------------------------------------------------------------- the kind
class Car(VehicleKind):
    kind = "car"
    vehicle_model = CarVehicle
    sections: ClassVar[dict[str, str]] = {
        "route": "[[route]]", "waypoints": "[[waypoints]]", "drive": "[drive]",
    }
    what = "car route"
    rest_fix = "end the route with a 'stop' segment (or a stop at its last waypoint)"

    def check(self, scene: Any) -> None:
        if not (scene.route or scene.waypoints):
            raise ValueError("vehicle 'car' needs a [[route]] of segments or [[waypoints]]")
        if scene.route and scene.waypoints:
            raise ValueError("give the car route as [[route]] segments or as [[waypoints]], not both")
        if scene.drive is not None and not scene.waypoints:
            raise ValueError("[drive] is for a [[waypoints]] route: add [[waypoints]] or drop it")
        try:  # the planner's own checks, so `hilnav sim check` catches what render would reject
            speed_profile.compile_route(car_route_of(scene))
        except HilnavError as exc:
            msg = str(exc)
            if scene.waypoints:  # the planner names the SI fields of DriveLimits; the file has these
                msg = msg.replace("yaw_accel_radps2", "yaw_accel_dps2").replace("max_yaw_rate_radps",
                                                                                "max_yaw_rate_dps")
            head, sep, rest = msg.partition(": ")
            if scene.waypoints and sep and re.fullmatch(r"(waypoints|drive|initial)(\[\d+\])?(\.\w+)?", head):
                raise ValueError(f"key {head!r}: {rest}") from None
            raise ValueError(f"key {'waypoints' if scene.waypoints else 'route'!r}: {msg}") from None

    def run(self, scene: Any) -> kinematic.CarRun:
        return kinematic.CarRun(car_route_of(scene), dt_ns=scene.dt_ns)
