"""A scene's vehicle trajectory handed out in consecutive pieces: what the render's first stage reads.

:func:`vehicle_source` asks the scene's vehicle kind (sim.vehicles) for its run and wraps it in a
:class:`VehicleSource` that covers the whole scene plus the interpolation margin, holding the
last state when the run ends early (allowed only at rest).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nav.constants import DEG
from nav.exceptions import HilnavError
from sim.trajectory import Trajectory, concat_trajectories, hold_at_rest, slice_trajectory
from sim.vehicles import vehicle_kind
from sim.vehicles.base import VehicleRun

#: internal steps beyond the scene's end and around each chunk (the cubic stencils reach ±2)
MARGIN_STEPS = 4


def n_samples(scene: Any) -> int:
    """Internal samples a render needs: the scene plus the stencil margin."""
    span_ns = scene.duration_ns + MARGIN_STEPS * scene.dt_ns
    return -(-span_ns // scene.dt_ns) + 1


class VehicleSource:
    """The vehicle trajectory handed out in consecutive pieces (bounded memory).

    ``take(n)`` returns the next n of the ``n_total`` samples; a run that ends before the scene
    (a car route, a flight whose last phase ended) holds its last state — allowed only at rest.
    Concatenated pieces are bit-identical to one whole piece, however they are cut.
    ``control_every``: internal steps between the vehicle's control updates (0: none).
    """

    def __init__(self, run: VehicleRun, n_total: int, dt_ns: int, origin: tuple[float, float, float],
                 what: str, rest_fix: str, duration_s: float, control_every: int = 0) -> None:
        self.run, self.n_total, self.dt_ns, self.origin, self.what = run, n_total, dt_ns, origin, what
        self.rest_fix, self.duration_s, self.control_every = rest_fix, duration_s, control_every
        self.done = 0
        self.last: Trajectory | None = None  # the last sample handed out (held after the run ends)
        self.ended = False

    def take(self, n: int) -> Trajectory:
        n = max(0, min(int(n), self.n_total - self.done))
        if n == 0:
            got = self.run.advance(0) if self.last is None else slice_trajectory(self.last, 1, 1)
            got.origin = self.origin
            return got
        got = self.run.advance(n) if not self.ended else None
        m = 0 if got is None else len(got)
        if m < n:
            self.ended = True
            last = got if m else self.last
            if last is None:
                raise HilnavError(f"{self.what} produced no samples")
            end = slice_trajectory(last, len(last) - 1, len(last))
            if np.linalg.norm(end.vel_enu_mps[-1]) > 1e-9:
                raise HilnavError(
                    f"{self.what} lasts {end.t0_ns / 1e9:.1f} s, shorter than scene.duration_s "
                    f"{self.duration_s:g} s, and does not end at rest; {self.rest_fix} or shorten the scene"
                )
            held = hold_at_rest(end, n - m)
            got = held if not m else concat_trajectories([got, held])  # type: ignore[list-item]
        assert got is not None
        got.origin = self.origin  # the geodetic origin: height above the ellipsoid (vehicle_source)
        self.done += n
        if n:
            self.last = slice_trajectory(got, n - 1, n)
        return got


def vehicle_source(scene: Any) -> VehicleSource:
    """The scene's vehicle (whatever its kind) as a :class:`VehicleSource`."""
    kind, i = vehicle_kind(scene.vehicle.kind), scene.initial
    # [initial] h_m is above MSL (a runway's elevation); the geodetic origin's height is above the
    # ellipsoid: h_m + N (EGM96 on WGS-84, N = 0 on the sphere). The vehicles themselves (the
    # flight's atmosphere, the car's grade) keep working in MSL heights.
    from nav.geoid import undulation_for

    n0 = float(undulation_for(scene.environment.geoid_model, i.lat_deg * DEG, i.lon_deg * DEG))
    return VehicleSource(kind.run(scene), n_samples(scene), scene.dt_ns,
                         (i.lat_deg * DEG, i.lon_deg * DEG, i.h_m + n0), kind.what, kind.rest_fix,
                         scene.scene.duration_s, kind.control_every(scene))


def vehicle_trajectory(scene: Any) -> Trajectory:
    """The vehicle's trajectory at the internal rate over the whole scene (flat Earth), in one
    piece: the same samples the render takes in chunks."""
    src = vehicle_source(scene)
    return src.take(src.n_total)
