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
