"""The Cessna 172P: a 6-DOF flight (sim.flight) under the scripted pilot and autopilot.

``[vehicle] aircraft`` names the aircraft data (sim.aircraft), ``[pilot]`` its schedule of phases
(sim.pilot) and autopilot gains, ``[environment.wind]`` the wind (sim.wind); ``[initial]`` is the
runway threshold (on the ground) or an airborne trim point (``speed_mps`` > 0).
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

from pydantic import Field, field_validator

from nav.constants import DEG
from nav.exceptions import HilnavError
from sim.aircraft import load_aircraft
from sim.vehicles.base import Strict, VehicleKind

#: the flight's pilot/autopilot rate (sim.flight.FlightRun's default control_rate_hz), Hz
CONTROL_RATE_HZ = 100.0


class CessnaVehicle(Strict):
    kind: Literal["cessna"]
    aircraft: str = "c172p"  #: built-in aircraft name or path to an aircraft TOML
    #: kg per weight-and-balance station of the aircraft's [balance] (pilot, copilot, rear_left,
    #: rear_right, baggage, fuel_left, fuel_right for the c172p); absent stations keep their default
    loading: dict[str, float] | None = None


# --------------------------------------------------------------------------- [pilot]
def _gains_model() -> Any:
    from sim.autopilot import AutopilotGains

    return AutopilotGains


class Pilot(Strict):
    """``[pilot]``: the scripted pilot's schedule, ``[[pilot.phases]]`` tables.

    Each phase has exactly the keys of :class:`sim.pilot.Phase` (name, elevator, throttle,
    lateral, ias_kt, alt_ft, vs_fpm, pitch_deg, heading_deg, bank_deg, bank_max_deg,
    elevator_deg, brake, flare_tau_s, until); :func:`sim.pilot.parse_schedule` validates them.
    """

    phases: Annotated[list[dict[str, Any]], Field(min_length=1)]
    gains: _gains_model() | None = None  # type: ignore[valid-type]  #: sim.autopilot.AutopilotGains

    @field_validator("phases")
    @classmethod
    def _phases(cls, v: list[dict[str, Any]]) -> list[dict[str, Any]]:
        from sim.pilot import parse_schedule

        try:
            parse_schedule(v)
        except HilnavError as exc:
            raise ValueError(str(exc)) from None
        return v


# --------------------------------------------------------------------------- scene → flight
def _aircraft(v: CessnaVehicle) -> Any:
    """The scene's aircraft at its loading (mass, CG and inertia from the weight and balance)."""
    ac = load_aircraft(v.aircraft)
    return ac.with_loading(v.loading) if v.loading else ac


def flight_run(scene: Any) -> Any:
    """The Cessna's 6-DOF flight under the scripted pilot (sim.flight.FlightRun), origin at the runway."""
    from sim import trim  # imported when a flight is built (numba kernels, the aircraft tables)
    from sim.flight import FlightRun

    v, i, p = scene.vehicle, scene.initial, scene.pilot
    assert isinstance(v, CessnaVehicle) and p is not None
    ac = _aircraft(v)
    hdg = i.heading_deg * DEG
    if i.speed_mps > 0:  # airborne start: trimmed straight and level at that IAS
        tr = trim.trim(ac, i.speed_mps, i.h_m + i.agl_m, heading_rad=hdg)
        init = trim.state_from_trim(tr, i.agl_m, heading_rad=hdg)
    else:
        init = trim.on_runway(ac, heading_rad=hdg, h0_m=i.h_m)
    run = FlightRun(
        ac, init, list(p.phases), scene.environment.wind,
        rate_hz=scene.integration.rate_hz, integrator=scene.integration.integrator,
        seed=scene.scene.seed, gains=p.gains, origin=(i.lat_deg * DEG, i.lon_deg * DEG, i.h_m),
    )
    every = Cessna().control_every(scene)
    assert getattr(run, "_ctrl_every", every) == every  # the IMU's interpolation breaks
    return run


# --------------------------------------------------------------------------- the kind
class Cessna(VehicleKind):
    kind = "cessna"
    vehicle_model = CessnaVehicle
    sections: ClassVar[dict[str, str]] = {"pilot": "[pilot]", "environment.wind": "[environment.wind]"}
    what = "the flight (its last phase's 'until' held)"
    rest_fix = "let the last pilot phase brake to a stop (no 'until')"

    def check(self, scene: Any) -> None:
        if not scene.pilot:
            raise ValueError("vehicle 'cessna' needs a [pilot] schedule ([[pilot.phases]] tables)")
        if scene.integration.rate_hz % 100:
            # the pilot/autopilot and the wind step every 10 ms = a whole number of internal steps;
            # another rate would silently change the control (and gust) grid (250 Hz: every 8 ms)
            raise ValueError(
                f"key 'integration.rate_hz': {scene.integration.rate_hz} Hz; the Cessna's controls and wind "
                "step every 10 ms, so the rate must be a multiple of 100 Hz: 100, 200, 400, 500, 800, 1000, "
                "2000 … Hz"
            )
        try:  # the aircraft file's own checks, so `hilnav sim check` catches what render would reject
            load_aircraft(scene.vehicle.aircraft)
        except HilnavError as exc:
            raise ValueError(f"key 'vehicle.aircraft': {exc}") from None
        try:
            _aircraft(scene.vehicle)
        except HilnavError as exc:
            raise ValueError(f"key 'vehicle.loading': {exc}") from None

    def run(self, scene: Any) -> Any:
        return flight_run(scene)

    def control_every(self, scene: Any) -> int:
        """Internal steps between the flight's control updates (sim.flight.FlightRun at its default
        100 Hz control rate: round(rate_hz/100), ≥ 1)."""
        return max(1, round(scene.integration.rate_hz / CONTROL_RATE_HZ))
