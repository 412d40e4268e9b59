"""Scene files: built-ins validate, bad files give one-line errors naming file, key and allowed values."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hilnav.cli import main
from nav.exceptions import HilnavError
from sim.errors.streams import stream_seed
from sim.scene import SCENE_DIR, builtin_scenes, load_scene, stream_int

STATIC = (SCENE_DIR / "static.toml").read_text()


def test_builtin_scenes_all_validate() -> None:
    names = builtin_scenes()
    assert set(names) == {"cessna-pattern", "cessna-cross-country", "car-loop", "car-waypoints", "static"}
    for name in names:
        sc = load_scene(name).scene
        assert sc.scene.name == name
        assert names[name]  # every built-in has a description
    assert load_scene("cessna-cross-country").scene.scene.duration_s >= 3600
    assert 900 <= load_scene("cessna-pattern").scene.scene.duration_s <= 1800
    assert 3000 <= load_scene("car-loop").scene.scene.duration_s <= 4500
    from sim.vehicles.source import vehicle_trajectory

    car = vehicle_trajectory(load_scene("car-loop").scene)
    assert np.linalg.norm(car.pos_enu_m[-1]) < 200 and np.all(car.vel_enu_mps[-1] == 0)  # closes, at rest


def test_car_loop_has_long_straights_turns_of_both_signs_and_static_start() -> None:
    route = load_scene("car-loop").scene.route
    assert route is not None
    assert route[0].segment == "static" and route[0].duration_s >= 300
    angles = [s.angle_deg for s in route if s.segment == "turn"]
    assert any(a > 0 for a in angles) and any(a < 0 for a in angles)
    assert sum(angles) % 360 == 0  # the loop's heading closes
    assert max(s.duration_s or 0 for s in route if s.segment == "straight") >= 300


def test_cessna_pattern_schedule_flies_a_whole_pattern() -> None:
    pilot = load_scene("cessna-pattern").scene.pilot
    assert pilot is not None
    names = [p["name"] for p in pilot.phases]
    assert names[0] == "take-off roll" and names[-1].startswith("braking")
    assert "until" not in pilot.phases[-1]  # the last phase lasts to the end of the scene
    assert sum("autopilot" in n for n in names) >= 2
    assert {p["elevator"] for p in pilot.phases} >= {"fixed", "pitch", "ias", "altitude", "vs", "flare"}
    assert len({p.get("heading_deg") for p in pilot.phases}) >= 4  # a pattern of turns


def _write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


BAD = [
    # (replacement of the static scene text, substrings the message must contain)
    (("[vehicle]", "[vehicel]"), ["unknown key 'vehicel'", "allowed keys:", "vehicle"]),
    (("rate_hz = 400", "rate_hzz = 400"), ["integration.rate_hzz", "allowed keys: rate_hz"]),
    (("rate_hz = 400", "rate_hz = 400\nintegrator = 'rk5'"), ["integration.integrator", "'rk4'", "'euler'"]),
    (('kind = "static"', 'kind = "boat"'), ["vehicle.kind", "'boat'", "'cessna', 'car', 'static'"]),
    (('["GGA", "RMC"]', '["GGA", "XYZ"]'), ["outputs.nmea.sentences[1]", "'VTG'", "XYZ"]),
    (("lat_deg = 55.0", "lat_deg = 95.0"), ["initial.lat_deg", "89.9", "95.0"]),
    (("duration_s = 1800\n", ""), ["missing key 'scene.duration_s'"]),
    (("rate_hz = 400", "rate_hz = 600"), ["integration.rate_hz", "whole ns", "500"]),
    (("rate_hz = 1\n", "rate_hz = 3\n"), ["sensors.gnss.rate_hz", "integer-ns period", "16"]),
    (('profile = "hg1700-ag58"', 'profile = "hg9999"'), ["outputs.imu_serial.profile", "'hg1700-ag62'"]),
]


@pytest.mark.parametrize(("edit", "needles"), BAD, ids=[b[1][0][:30] for b in BAD])
def test_bad_scene_file_one_line_error_through_cli(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], edit: tuple[str, str], needles: list[str]
) -> None:
    old, new = edit
    assert old in STATIC
    path = _write(tmp_path, STATIC.replace(old, new, 1))
    assert main(["sim", "check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("hilnav: error: scene file ")
    assert str(path) in err
    for n in needles:
        assert n in err, (n, err)


def test_wind_errors_name_the_wind_keys(tmp_path: Path) -> None:
    base = (SCENE_DIR / "cessna-pattern.toml").read_text()
    cases = {
        ("gm_tau_s = [20.0, 20.0, 10.0]", "gm_tau_s = [20.0, -1.0, 10.0]"): "gm_tau_s",
        ("turbulence = ", "sigma = 1\nturbulence = "): "unknown key 'environment.wind.sigma'",
        ('turbulence = "gauss_markov"', 'turbulence = "gusty"'): "'none', 'gauss_markov' or 'dryden'",
        ("mean_speed_mps = 3.0", "mean_speed_mps = -3.0"): "environment.wind.mean_speed_mps",
    }
    for (old, new), needle in cases.items():
        assert old in base
        with pytest.raises(HilnavError) as ei:
            load_scene(_write(tmp_path, base.replace(old, new, 1)))
        assert needle in str(ei.value) and "bad.toml" in str(ei.value), str(ei.value)
    with pytest.raises(HilnavError, match=r"\[environment.wind\] is only for vehicle 'cessna'"):
        load_scene(_write(tmp_path, STATIC + "\n[environment.wind]\nmean_speed_mps = 3.0\n"))


def test_cross_section_rules(tmp_path: Path) -> None:
    with pytest.raises(HilnavError, match=r"\[pilot\] is only for vehicle 'cessna'"):
        load_scene(_write(tmp_path, STATIC + '\n[[pilot.phases]]\nname = "x"\n'))
    text = STATIC.replace('kind = "static"', 'kind = "cessna"')
    with pytest.raises(HilnavError, match=r"key 'pilot.phases\[0\]' \('up'\): elevator 'up'; allowed: fixed"):
        load_scene(_write(tmp_path, text + '\n[[pilot.phases]]\nname = "up"\nelevator = "up"\n'))
    with pytest.raises(HilnavError, match=r"unknown key\(s\) \['ias'\]"):
        load_scene(_write(tmp_path, text + '\n[[pilot.phases]]\nias = 3\n'))
    with pytest.raises(HilnavError, match=r"unknown quantity 'speed'"):
        load_scene(_write(tmp_path, text + '\n[[pilot.phases]]\nuntil = ["speed >= 3"]\n'))
    with pytest.raises(HilnavError, match=r"outputs.nmea/ubx need a \[sensors.gnss\]"):
        load_scene(_write(tmp_path, STATIC.replace("[sensors.gnss]\nrate_hz = 1\n", "[sensors.x]\n")
                          .replace('[sensors.x]\nerror_model = "hg1700-ag58"\n', "")))
    with pytest.raises(HilnavError, match="invalid TOML"):
        load_scene(_write(tmp_path, STATIC + "\n[[["))
    with pytest.raises(HilnavError, match="not found"):
        load_scene(tmp_path / "nope.toml")
    with pytest.raises(HilnavError, match="built-in scenes: car-loop, car-waypoints, cessna-cross-country"):
        load_scene("cessna-patern")


def test_parts_own_checks_run_at_load(tmp_path: Path) -> None:
    car = (SCENE_DIR / "car-loop.toml").read_text()
    stop = '{ segment = "stop", duration_s = 20 },'
    moving_static = car.replace(stop, stop.replace("stop", "static"), 1)
    with pytest.raises(HilnavError, match=r"bad.toml.*key 'route': car route segment 8 \(Static\).*moving"):
        load_scene(_write(tmp_path, moving_static))
    plane = (SCENE_DIR / "cessna-pattern.toml").read_text().replace('aircraft = "c172p"', 'aircraft = "c999"')
    with pytest.raises(HilnavError, match=r"bad.toml.*key 'vehicle.aircraft'.*c999"):
        load_scene(_write(tmp_path, plane))


def test_overrides_are_validated() -> None:
    sc = load_scene("static").scene
    assert sc.with_overrides(seed=7, duration_s=2.5).scene.seed == 7
    with pytest.raises(HilnavError, match=r"command line.*scene\.duration_s"):
        sc.with_overrides(duration_s=-1)


def test_named_streams_are_independent_and_stable() -> None:
    a = stream_seed(5, "wind").generate_state(4)
    assert np.array_equal(a, stream_seed(5, "wind").generate_state(4))
    assert not np.array_equal(a, stream_seed(5, "gnss").generate_state(4))
    assert not np.array_equal(a, stream_seed(6, "wind").generate_state(4))
    assert stream_int(5, "wind") == stream_int(5, "wind") != stream_int(5, "imu")


def test_cli_scenes_lists_builtins(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "scenes"]) == 0
    out = capsys.readouterr().out
    for name in builtin_scenes():
        assert name in out


def test_cli_check_builtin_ok(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "check", "cessna-pattern"]) == 0
    out = capsys.readouterr().out
    assert "ok" in out and "cessna" in out and "gauss_markov" in out


def test_console_script_bad_scene_exit_2_no_traceback(tmp_path: Path) -> None:
    path = _write(tmp_path, STATIC.replace("seed = 1", "seeed = 1"))
    r = subprocess.run([sys.executable, "-m", "hilnav", "sim", "check", str(path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [r.stderr.strip()]
    assert "unknown key 'scene.seeed'" in r.stderr


# ------------------------------------------------------------------ review issue 4 (#3, #4, #5, wind)
def test_a_sensor_feeding_nothing_is_refused(tmp_path: Path) -> None:
    """#3: a sensor section that no output or truth channel uses would be computed for nothing."""
    no_outputs = STATIC.split("[outputs.imu_serial]")[0]
    with pytest.raises(HilnavError) as ei:
        load_scene(_write(tmp_path, no_outputs))
    msg = str(ei.value)
    assert "bad.toml" in msg and "sensors.imu is named but no output or truth channel uses it" in msg
    assert "\n" not in msg
    gnss_only = no_outputs + '[outputs.truth]\nrate_hz = 100\ntrajectory = false\nerrors = false\n'
    with pytest.raises(HilnavError, match=r"bad.toml.*sensors.gnss is named but no output or truth channel"
                       r" uses it: add \[outputs.nmea\]/\[outputs.ubx\]"):
        load_scene(_write(tmp_path, gnss_only))
    # the IMU feeding only the ideal-IMU truth channel is a use
    truth_only = no_outputs.replace("[sensors.gnss]\nrate_hz = 1\nerror_model = \"hg1700-ag58\"\n", "")
    assert "[sensors.gnss]" not in truth_only
    assert load_scene(_write(tmp_path, truth_only + "[outputs.truth]\n")).scene.sensors.imu is not None


def test_pilot_phase_error_keys_the_phase_and_does_not_echo_the_schedule(tmp_path: Path) -> None:
    """#4: the message is one short line keyed pilot.phases[1] (it appended the whole schedule)."""
    base = (SCENE_DIR / "cessna-pattern.toml").read_text()
    bad = base.replace('elevator = "pitch"', 'elevator = "pich"', 1)
    with pytest.raises(HilnavError) as ei:
        load_scene(_write(tmp_path, bad))
    msg = str(ei.value)
    assert "key 'pilot.phases[1]' ('rotate'): elevator 'pich'; allowed: fixed" in msg, msg
    assert "take-off roll" not in msg and len(msg) < 200, msg


def test_unknown_error_model_names_the_scene_file_and_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """#5: sim check and render name the scene file and sensors.imu/gnss.error_model."""
    from sim.render import render_scene

    cases = {
        "sensors.imu.error_model": STATIC.replace('error_model = "hg1700-ag58"\n[sensors.gnss]',
                                                  'error_model = "nope"\n[sensors.gnss]'),
        "sensors.gnss.error_model": STATIC.replace('rate_hz = 1\nerror_model = "hg1700-ag58"',
                                                   'rate_hz = 1\nerror_model = "nope"'),
    }
    for key, text in cases.items():
        assert text != STATIC
        path = _write(tmp_path, text)
        assert main(["sim", "check", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(path) in err and f"key '{key}'" in err and "'nope'" in err, err
        out = tmp_path / "o.mcap"
        with pytest.raises(HilnavError, match=rf"{path}.*key '{key}'.*'nope'"):
            render_scene(path, out, duration_s=1.0)
        assert not out.exists() and not (tmp_path / "o.mcap.part").exists()


def test_short_wind_vector_says_how_many_values(tmp_path: Path) -> None:
    base = (SCENE_DIR / "cessna-pattern.toml").read_text()
    old = "gm_sigma_mps = [1.0, 1.0, 0.5]"
    assert old in base
    needle = r"bad.toml.*key 'environment.wind.gm_sigma_mps' needs 3 values \(got 2\)"
    with pytest.raises(HilnavError, match=needle):
        load_scene(_write(tmp_path, base.replace(old, "gm_sigma_mps = [1.0, 1.0]")))
