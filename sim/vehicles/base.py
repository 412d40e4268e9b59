"""What every vehicle kind provides to the scene and the render: one small interface.

A vehicle kind (``sim.vehicles.static``, ``.car``, ``.cessna``) turns its scene sections into a
trajectory source. It names

- ``kind``: the value of the scene's ``[vehicle] kind``, and ``vehicle_model``: the pydantic model
  of that ``[vehicle]`` table (a ``kind: Literal[...]`` field plus the kind's own keys);
- ``sections``: the scene sections only this kind may have (attribute path → the name a user
  sees in an error, e.g. ``{"pilot": "[pilot]"}``), so a scene that gives another kind's section
  is rejected without any kind knowing the others;
- ``check(scene)``: the kind's own consistency checks, run when the scene is validated (what it
  needs, and its parts' own checks, so ``hilnav sim check`` catches what the render would
  reject); raise ``ValueError`` with the key in the message (pydantic reports it);
- ``run(scene)``: a :class:`VehicleRun` — the trajectory at the internal rate, handed out in
  consecutive pieces by ``advance(n)``; concatenated pieces are bit-identical whatever their
  lengths; fewer than n samples (or none) means the run has ended (the source holds the last
  state, allowed only at rest: ``rest_fix`` tells the user how to end at rest);
- ``control_every(scene)``: internal steps between the vehicle's control updates (the ideal
  IMU breaks its interpolation there, since the forces jump), 0 for a vehicle without them.

``scene`` is a validated ``sim.scene.Scene`` (this package sits below ``sim.scene``, which
imports the kinds' section models, so it takes the scene without importing its class).
"""

from __future__ import annotations

from typing import Any, ClassVar, Protocol

from pydantic import BaseModel, ConfigDict

from sim.trajectory import Trajectory


class Strict(BaseModel):
    """A scene table: unknown keys are errors, values are frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class VehicleRun(Protocol):
    """A vehicle's trajectory in consecutive pieces (see the module docstring)."""

    def advance(self, n: int) -> Trajectory: ...


class VehicleKind:
    """Base of a vehicle kind; a subclass per kind, one instance in the registry (sim.vehicles)."""

    kind: ClassVar[str]
    vehicle_model: ClassVar[type[BaseModel]]
    sections: ClassVar[dict[str, str]] = {}
    #: what the run is called in errors ("car route")
    what: ClassVar[str] = "vehicle"
    #: how to make a run end at rest (the error when it is shorter than the scene and ends moving)
    rest_fix: ClassVar[str] = "end at rest"

    def check(self, scene: Any) -> None:
        """The kind's own checks of a scene (raise ValueError naming the key)."""

    def run(self, scene: Any) -> VehicleRun:
        raise NotImplementedError

    def control_every(self, scene: Any) -> int:
        return 0
