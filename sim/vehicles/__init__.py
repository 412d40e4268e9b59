"""Vehicle kinds: each turns its scene sections into a trajectory source (sim.vehicles.base).

The registry :data:`KINDS` maps a scene's ``[vehicle] kind`` to its kind. Adding a vehicle kind
(a second aircraft, a boat) is one new module here with a :class:`~sim.vehicles.base.VehicleKind`
subclass, plus its entry below (and, if it has scene sections of its own, their fields on
``sim.scene.Scene``); no other kind, and not the render, changes.
"""

from __future__ import annotations

from sim.vehicles.base import VehicleKind
from sim.vehicles.car import Car
from sim.vehicles.cessna import Cessna
from sim.vehicles.static import Static

#: ``[vehicle] kind`` → the vehicle kind
KINDS: dict[str, VehicleKind] = {k.kind: k for k in (Cessna(), Car(), Static())}


def vehicle_kind(kind: str) -> VehicleKind:
    """The registered vehicle kind named ``kind`` (KeyError names the known ones)."""
    try:
        return KINDS[kind]
    except KeyError:
        raise KeyError(f"unknown vehicle kind {kind!r}; known: {', '.join(sorted(KINDS))}") from None
