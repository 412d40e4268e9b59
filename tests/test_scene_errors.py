"""Scene keys of the error synthesis: GNSS outage events, the gyro model chosen per scene, and
`hilnav sim check` / `hilnav sim render` refusing broken error-model files up front."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from daq.recording import RecordingReader
from hilnav.cli import main
from nav.exceptions import HilnavError
from sim.render import render_scene
from sim.scene import Scene, load_scene


def _static_data(**sensors: dict) -> dict:
    data = load_scene("static").scene.model_dump(exclude_none=True)
    for k, v in sensors.items():
        data["sensors"][k] = {**data["sensors"].get(k, {}), **v}
    return data


def _static(**sensors: dict) -> Scene:
    return Scene.model_validate(_static_data(**sensors))


def _load(tmp_path: Path, data: dict) -> None:
    """Write a scene file and load it the user's way (HilnavError on bad keys)."""
    p = tmp_path / "scene.toml"
    p.write_text(tomli_w.dumps(data))
    load_scene(p)


def _scene_file(tmp_path: Path, model_text: str, extra: str = "") -> Path:
    model = tmp_path / "broken.toml"
    model.write_text(model_text)
    text = Path(load_scene("static").origin).read_text()
    text = text.replace(
        '[sensors.imu]\nerror_model = "hg1700-ag58"', f'[sensors.imu]\nerror_model = "{model}"{extra}'
    )
    assert str(model) in text
    p = tmp_path / "scene.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("with_model", [True, False])
def test_gnss_outage_events_drop_epochs(tmp_path: Path, with_model: bool) -> None:
    sc = _static(gnss={"outages": [{"start_s": 3.0, "duration_s": 4.0}],
                       **({} if with_model else {"error_model": None})})  # fmt: skip
    s = render_scene(sc, tmp_path / "o.mcap", duration_s=12.0, seed=2)
    # 1 Hz, GGA + RMC, tags 0.1 … 11.1 s (0.1 s delay) or 0 … 12 s (ideal): [3, 7) drops 4 epochs
    assert s.frames["gnss"] == (2 * 12 if with_model else 2 * 13) - 2 * 4
    g = RecordingReader(tmp_path / "o.mcap").read_truth("gnss")
    t = g["t_ns"] / 1e9
    inside = (t >= 3.0) & (t < 7.0)
    assert inside.sum() == 4 and np.array_equal(g["valid"] == 0, inside)


def test_scene_outage_keys_are_validated(tmp_path: Path) -> None:
    for bad in ({"start_s": -1.0, "duration_s": 1.0}, {"start_s": 1.0, "duration_s": 0.0},
                {"start_s": 1e300, "duration_s": 1.0}, {"start_s": 1.0, "end_s": 2.0}):  # fmt: skip
        with pytest.raises(HilnavError, match=r"sensors\.gnss\.outages"):
            _load(tmp_path, _static_data(gnss={"outages": [bad]}))


def test_scene_selects_the_gyro_model(tmp_path: Path) -> None:
    keys = {}
    for gm in ("wave", "continuous", "none"):
        render_scene(_static(imu={"gyro_model": gm}), tmp_path / f"{gm}.mcap", duration_s=2.0, seed=1)
        keys[gm] = set(RecordingReader(tmp_path / f"{gm}.mcap").read_truth("imu_errors"))
    assert "gyro_wave_radps" in keys["wave"] and "gyro_continuous_radps" not in keys["wave"]
    assert "gyro_continuous_radps" in keys["continuous"] and "gyro_wave_radps" not in keys["continuous"]
    assert not {"gyro_wave_radps", "gyro_continuous_radps"} & keys["none"]
    with pytest.raises(HilnavError, match=r"sensors\.imu\.gyro_model"):
        _load(tmp_path, _static_data(imu={"gyro_model": "spline"}))
    d = _static_data(imu={"gyro_model": "wave"})
    del d["sensors"]["imu"]["error_model"]
    with pytest.raises(HilnavError, match="gyro_model needs error_model"):
        _load(tmp_path, d)


@pytest.mark.parametrize(
    ("model_text", "message"),
    [
        ("[gyro]\nmodel = \"wave\"\n[gyro.wave]\nbias_sigma_deg_per_h = 1.0\nstep_interval_s = -1\n",
         r"gyro\.wave\.step_interval_s: Input should be greater than 0"),
        ("[gyro]\nfoo = 1\n", r"gyro\.foo: unknown key"),
        ("[accel]\nbias_sigma_mps2 = [0.1, \"x\", 0.1]\n",
         r"accel\.bias_sigma_mps2: axis 1: expected a number"),
        ("[gyro]\nmodel = \"wave\"\n[gyro.wave]\nbias_sigma_deg_per_h = 1.0\nstep_interval_s = 1e-4\n",
         r"gyro\.wave\.step_interval_s = 0\.0001 is shorter than the high-rate sample interval"),
        ("[accel.saturation]\nmax_mps2 = 490.5\n",
         r"accel\.saturation\.max_mps2 = 490\.5 exceeds the hg1700-ag58"),
        ("[gyro]\nmodel = \"wave\"\n[gyro.wave]\nbias_sigma_deg_per_h = 1.0\nstep_interval_s = 1e300\n",
         r"step_interval_s: Input should be less than or equal to 10000000"),
    ],
)  # fmt: skip
def test_sim_check_and_render_refuse_a_broken_error_model(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], model_text: str, message: str
) -> None:
    scene = _scene_file(tmp_path, model_text)
    assert main(["sim", "check", str(scene)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("hilnav: error: ") and "broken.toml" in err, err
    assert re.search(message, err), err
    out = tmp_path / "x.mcap"
    assert main(["sim", "render", str(scene), "-o", str(out), "--duration", "1"]) == 2
    assert re.search(message, capsys.readouterr().err)
    assert not out.exists() and not list(tmp_path.glob("*.part"))


def test_sim_check_refuses_a_gyro_model_the_file_lacks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scene = _scene_file(tmp_path, "[gyro]\narw_deg_per_sqrt_h = 0.1\n", '\ngyro_model = "continuous"')
    assert main(["sim", "check", str(scene)]) == 2
    err = capsys.readouterr().err
    assert "broken.toml: gyro_model = 'continuous', but the error model has no [gyro.continuous]" in err


def test_sim_check_accepts_the_builtin_scenes(capsys: pytest.CaptureFixture[str]) -> None:
    for name in ("static", "car-loop", "cessna-pattern", "cessna-cross-country"):
        assert main(["sim", "check", name]) == 0
    assert capsys.readouterr().out.count(": ok (") == 4


def test_cessna_rate_must_keep_the_10ms_control_grid_and_truth_the_10hz_vehicle_grid(tmp_path: Path) -> None:
    """250 Hz divides 1 s into whole ns but not 10 ms into whole steps: the flight would update
    its controls and gusts every 8 ms (round(250/100) = 2 steps) and differ from any other rate's
    gusts; a 33 Hz truth period is truncated and the 10 Hz vehicle truth lost its samples."""
    data = load_scene("cessna-pattern").scene.model_dump(exclude_none=True)
    data["integration"]["rate_hz"] = 250
    with pytest.raises(HilnavError, match=r"key 'integration.rate_hz': 250 Hz.*multiple of 100 Hz"):
        _load(tmp_path, data)
    data["integration"]["rate_hz"] = 500
    _load(tmp_path, data)  # a multiple of 100 Hz is fine
    car = load_scene("car-loop").scene.model_dump(exclude_none=True)
    car["integration"]["rate_hz"] = 250  # the car has no control steps: any whole-ns rate
    _load(tmp_path, car)
    for bad in (33, 4, 125):
        data["outputs"]["truth"] = {"rate_hz": bad}
        msg = rf"key 'outputs.truth.rate_hz': must be a multiple of 10 Hz.*got {bad}"
        with pytest.raises(HilnavError, match=msg):
            _load(tmp_path, data)
    data["outputs"]["truth"] = {"rate_hz": 50}
    _load(tmp_path, data)
