"""Vehicle kinds behind one interface (sim.vehicles): the render runs stages and knows no vehicle."""

from __future__ import annotations

import inspect

import pytest
from test_import_graph import import_graph

import sim.render
from nav.exceptions import HilnavError
from sim.scene import builtin_scenes, load_scene
from sim.vehicles import KINDS, vehicle_kind
from sim.vehicles.base import VehicleKind
from sim.vehicles.source import vehicle_source


def test_the_render_imports_no_vehicle_and_names_none() -> None:
    deps = import_graph()["sim.render"]
    kinds = {f"sim.vehicles.{k}" for k in KINDS}
    vehicle_modules = kinds | {"sim.flight", "sim.kinematic", "sim.waypoints", "sim.speed_profile",
                               "sim.aircraft", "sim.pilot", "sim.autopilot"}
    assert not deps & vehicle_modules, deps & vehicle_modules
    text = inspect.getsource(sim.render)
    for kind in KINDS:
        assert f'"{kind}"' not in text and f"'{kind}'" not in text, kind


def test_every_built_in_scene_has_a_registered_kind_that_gives_its_trajectory() -> None:
    seen = set()
    for name in builtin_scenes():
        sc = load_scene(name).scene.with_overrides(duration_s=1.0)
        kind = vehicle_kind(sc.vehicle.kind)
        assert isinstance(kind, VehicleKind) and kind.kind == sc.vehicle.kind
        src = vehicle_source(sc)
        tr = src.take(src.n_total)
        assert len(tr) == src.n_total and tr.t_ns[0] == 0 and tr.dt_ns == sc.dt_ns
        seen.add(kind.kind)
    assert seen == set(KINDS)  # every kind is exercised by a built-in scene


def test_an_unknown_kind_names_the_known_ones() -> None:
    with pytest.raises(KeyError, match=r"boat.*car, cessna, static"):
        vehicle_kind("boat")


def test_a_scene_with_an_unknown_vehicle_kind_is_a_clear_error(tmp_path) -> None:
    text = load_scene("static").text.replace('kind = "static"', 'kind = "boat"')
    assert 'kind = "boat"' in text
    (tmp_path / "boat.toml").write_text(text)
    with pytest.raises(HilnavError, match="vehicle"):
        load_scene(tmp_path / "boat.toml")


BOAT = '''
from typing import Literal

import numpy as np

import sim.vehicles as registry
from sim.trajectory import Trajectory
from sim.vehicles.base import Strict, VehicleKind


class BoatVehicle(Strict):
    kind: Literal["boat"]
    speed_mps: float = 2.0


class BoatRun:
    """Due north at a constant speed, level: the simplest moving vehicle."""

    def __init__(self, scene):
        self.v, self.dt, self.done = scene.vehicle.speed_mps, scene.dt_ns, 0
        i = scene.initial
        self.origin = (float(np.radians(i.lat_deg)), float(np.radians(i.lon_deg)), i.h_m)

    def advance(self, n):
        k = np.arange(self.done, self.done + n)
        self.done += n
        z = np.zeros((n, 3))
        pos, vel = z.copy(), z.copy()
        pos[:, 1], vel[:, 1] = self.v * k * self.dt * 1e-9, self.v
        return Trajectory(t0_ns=int(k[0]) * self.dt if n else self.done * self.dt, dt_ns=self.dt,
                          pos_enu_m=pos, vel_enu_mps=vel, acc_enu_mps2=z.copy(),
                          c_bl=np.broadcast_to(np.eye(3), (n, 3, 3)).copy(), omega_bl_b=z.copy(),
                          origin=self.origin)


class Boat(VehicleKind):
    kind = "boat"
    vehicle_model = BoatVehicle
    what = "boat"

    def run(self, scene):
        return BoatRun(scene)


registry.KINDS["boat"] = Boat()  # the registry entry (in the product: a line in sim/vehicles/__init__.py)

from daq.recording import RecordingReader  # noqa: E402
from sim.render import render_scene  # noqa: E402
from sim.scene import load_scene  # noqa: E402

text = load_scene("static").text.replace('kind = "static"', 'kind = "boat"\\nspeed_mps = 3.0')
open(OUT + ".toml", "w").write(text)
render_scene(OUT + ".toml", OUT, duration_s=5.0)
tr = RecordingReader(OUT).read_truth("trajectory")
print(RecordingReader(OUT).metadata["recording"]["vehicle"], float(tr["vel_enu_mps"][-1, 1]))
'''


def test_a_new_vehicle_kind_is_one_module_and_a_registry_entry(tmp_path) -> None:
    """A boat defined outside the product, registered before the scene schema is built, renders
    through the unchanged scene loader and render (a fresh interpreter: the schema is built once)."""
    import subprocess
    import sys

    out = str(tmp_path / "boat.mcap")
    res = subprocess.run([sys.executable, "-c", f"OUT = {out!r}\n" + BOAT], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    kind, v_north = res.stdout.split()
    assert kind == "boat" and float(v_north) == 3.0
