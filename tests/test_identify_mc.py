"""The Monte Carlo noise floor (identify.montecarlo, identify.mc_route): the full pipeline on synthetic
drives along a recording's rebuilt route, and the linear model as the fast option — checked against
the spread of window biases over independently rendered seeds of the same scene, on a local process
pool and on a real Dask LocalCluster (worker processes on 127.0.0.1) with the data sent by value."""

from __future__ import annotations

import json
import math
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from daq.recording_reader import RecordingReader
from hilnav.cli import main
from identify.drive_plan import error_model_toml, scene_toml
from identify.mc_route import ideal_sensors, route_from_log
from identify.montecarlo import McErrors, full_floor, linear_floor, synthetic_inputs
from identify.pipeline import Settings, StartPoint, identify, mc_errors
from identify.regression import LoopFilters
from identify.streams import load_inputs
from nav.constants import DEG
from nav.exceptions import HilnavError
from sim.batch import open_executor, render_seeds
from sim.render import render_scene

DPH = DEG / 3600.0
SETTINGS = Settings(t_c_s=10.0, window_s=60.0)
SEEDS = 16


def _scene(tmp: Path) -> Path:
    """An 11-min drive (90 s static start, 90° turns every 25 s at 10 m/s) with HG1700-class noise:
    a constant gyro bias per seed (σ_0 = 1 °/h), ARW 0.125 °/√h, VRW 0.065 ft/s/√h, GNSS τ = 0.1 s
    and σ_v = 0.05 m/s."""
    (tmp / "em.toml").write_text(
        error_model_toml(
            arw_deg_per_sqrt_h=0.125, vrw_ft_per_s_per_sqrt_h=0.065, gnss_delay_s=0.1, gnss_vel_sigma_mps=0.05
        )
    )
    sp = tmp / "drive.toml"
    sp.write_text(
        scene_toml(660.0, error_model=str(tmp / "em.toml"), static_s=90.0, turn_every_s=25.0, speed_mps=10.0)
    )
    return sp


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """Seed 1 of the scene, rendered, and its identification (no Monte Carlo)."""
    tmp = tmp_path_factory.mktemp("mcdrive")
    sp = _scene(tmp)
    p = tmp / "drive-seed001.mcap"
    render_scene(str(sp), p, seed=1)  # as `hilnav batch render` does
    inp = load_inputs(p)
    return sp, p, inp, identify(inp, SETTINGS)


def _errors(idn) -> McErrors:
    return mc_errors(idn.fit, idn.allan, idn.arw_from_loop_rad_per_sqrt_s, idn.delay, idn.delay_s, [])


def _start(idn) -> StartPoint:
    return StartPoint(idn.delay_s, float(np.mean(idn.allan.arw_rad_per_sqrt_s[:2])) ** 2)


@pytest.mark.slow
def test_rebuilt_route_noise_free_reproduces_the_rendered_drive(drive, tmp_path):
    """The route rebuilt from a noise-free rendered drive's loop log, with the same constant biases
    and delay on its ideal sensors, gives the real pipeline the same window biases as the rendered
    drive itself (the few 0.01 °/h the method leaves at T_c = 10 s with a delay included)."""
    sp, _, noisy_inp, _ = drive
    (tmp_path / "em.toml").write_text(error_model_toml(gnss_delay_s=0.1))
    text = sp.read_text().replace(str(sp.parent / "em.toml"), str(tmp_path / "em.toml"))
    (tmp_path / "clean.toml").write_text(text)
    p = tmp_path / "clean.mcap"
    render_scene(str(tmp_path / "clean.toml"), p, seed=1)
    inp = load_inputs(p)
    idn = identify(inp, SETTINGS)
    b = RecordingReader(p).read_truth("imu_errors")["gyro_bias_radps"].mean(0)
    route = route_from_log(idn.log, inp)
    assert route.imu_n == len(inp.imu_t_ns) and route.duration_s == pytest.approx(inp.duration_s)
    ideal = ideal_sensors(route)
    # the route turns like the drive: the ideal yaw increments follow the rendered ones turn by turn
    up_rec, up_ide = np.cumsum(inp.dtheta[:, 2]), np.cumsum(ideal.dtheta[:, 2])
    assert abs(up_rec[-1]) > 80 * DEG  # it does turn (≈ 630°)
    assert np.max(np.abs(up_rec - up_ide)) < 1.0 * DEG, np.max(np.abs(up_rec - up_ide)) / DEG
    err = McErrors(tuple(b), (0.003, -0.002, 0.0), (0.0,) * 3, (0.0,) * 3, 0.0, 0.1)
    out = identify(synthetic_inputs(route, err, seed=0, run=0), SETTINGS)
    assert abs(out.delay_s - 0.1) < 1e-3
    d = (out.window_bias - idn.window_bias) / DPH
    assert np.sqrt(np.mean(d**2)) < 0.03 and np.max(np.abs(d)) < 0.1, d
    assert np.max(np.abs(out.window_bias - b[:2])) / DPH < 0.15  # both near the truth
    # seeded named streams: a run repeats exactly, another run differs
    noisy = McErrors(tuple(b), (0.003, -0.002, 0.0), (3.6e-5,) * 3, (3.3e-4,) * 3, 0.05, 0.1)
    a1, a2 = synthetic_inputs(route, noisy, 5, 1), synthetic_inputs(route, noisy, 5, 1)
    a3 = synthetic_inputs(route, noisy, 5, 2)
    assert np.array_equal(a1.dtheta, a2.dtheta) and np.array_equal(a1.gnss_vel, a2.gnss_vel, equal_nan=True)
    assert not np.array_equal(a1.dtheta, a3.dtheta) and not np.array_equal(a1.dv, a3.dv)
    assert np.isnan(a1.gnss_vel[:, 2]).all() and np.isnan(noisy_inp.gnss_vel[:, 2]).all()  # NMEA: no Up
    noise = (a1.dtheta - a3.dtheta)[:, 0] / math.sqrt(2 * 0.01)  # the ARW on 100 Hz increments
    assert np.std(noise) == pytest.approx(3.6e-5, rel=0.02)


class _ByValue(Executor):
    """Runs jobs inline and records their arguments (to check that no file path is handed over)."""

    def __init__(self) -> None:
        self.args: list[tuple] = []

    def submit(self, fn, /, *args, **kwargs) -> Future:
        self.args.append(args)
        f: Future = Future()
        f.set_result(fn(*args, **kwargs))
        return f


def _flat(x):
    if isinstance(x, list | tuple):
        for y in x:
            yield from _flat(y)
    else:
        yield x


@pytest.mark.slow
def test_floors_identical_on_a_process_pool_and_a_dask_local_cluster_with_data_by_value(drive):
    distributed = pytest.importorskip("distributed")
    _, _, inp, idn = drive
    err, start = _errors(idn), _start(idn)
    filters = LoopFilters.from_gains(idn.log.gains, 1.0 / SETTINGS.log_rate_hz)
    arw = float(np.mean(idn.allan.arw_rad_per_sqrt_s[:2]))

    def both(ex):
        f = full_floor(
            inp, idn.log, err, SETTINGS, start, pipeline=identify, runs=4, seed=9, executor=ex, chunk=2
        )
        lin = linear_floor(idn.wfit, idn.log.c_bl, filters, arw, runs=6, seed=9, executor=ex, chunk=3)
        return f, lin

    rec = _ByValue()
    f_in, l_in = both(rec)
    assert len(rec.args) == 4  # 2 full chunks + 2 linear chunks
    kinds = {type(a) for a in _flat(rec.args)}
    assert not kinds & {str, Path}, kinds  # arrays, dataclasses, numbers: no path to a local file
    with ProcessPoolExecutor(max_workers=2) as ex:
        f_pool, l_pool = both(ex)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address="127.0.0.1:0") as cluster:  # fmt: skip
        with open_executor(cluster.scheduler_address) as ex:
            f_dask, l_dask = both(ex)
    for f in (f_pool, f_dask):
        assert f.mode == "full" and f.errors.shape == f_in.errors.shape
        assert np.array_equal(f.errors, f_in.errors)
    for lf in (l_pool, l_dask):
        assert lf.mode == "linear" and np.array_equal(lf.errors, l_in.errors)
    assert np.all(np.std(f_in.errors, axis=0) > 0)  # the runs differ


@pytest.mark.slow
def test_linear_floor_lies_within_the_full_floors_monte_carlo_spread(drive):
    _, _, inp, _ = drive
    with ProcessPoolExecutor(max_workers=2) as ex:
        full = identify(inp, Settings(t_c_s=10.0, window_s=60.0, mc_runs=24, seed=2), executor=ex).floor
        lin = identify(
            inp, Settings(t_c_s=10.0, window_s=60.0, mc_runs=200, mc_mode="linear", seed=2), executor=ex
        ).floor
    assert full.mode == "full" and full.runs == 24 and lin.mode == "linear"
    for what in ("step_var", "window_var"):
        a, b = getattr(full, what), getattr(lin, what)
        se = np.hypot(getattr(full, f"{what}_se"), getattr(lin, f"{what}_se"))
        z = (b - a) / se
        assert np.all(np.abs(z) < 3.0), (what, np.sqrt(a) / DPH, np.sqrt(b) / DPH, z)


@pytest.mark.slow
def test_full_floor_predicts_the_window_bias_spread_over_independently_rendered_seeds(drive, tmp_path):
    """The ground truth of what the floor predicts: the same scene rendered with 16 seeds (independent
    noise and constant bias), each identified; the window biases' errors against each seed's realised
    bias have the spread the full floor (from seed 1 alone) predicts, within the sampling
    uncertainty of both and of the ARW the floor's runs take from seed 1's Allan deviation."""
    sp, p1, inp, idn = drive
    with open_executor(None, workers=2) as ex:
        res = render_seeds(str(sp), list(range(2, SEEDS + 1)), tmp_path, executor=ex)
        floor = identify(inp, Settings(t_c_s=10.0, window_s=60.0, mc_runs=32, seed=1), executor=ex).floor
    paths = [p1] + [r["path"] for r in res]
    errs = []
    for p in paths:
        one = idn if p == p1 else identify(load_inputs(p), SETTINGS)
        b = RecordingReader(p).read_truth("imu_errors")["gyro_bias_radps"][:, :2]
        assert np.ptp(b, axis=0).max() < 1e-12  # a constant bias per seed
        errs.append(one.window_bias - b.mean(0))
    errs = np.array(errs)  # (seeds, J, 2)
    assert errs.shape[0] == SEEDS and errs.shape[1:] == floor.errors.shape[1:]
    # ARW uncertainty: the floor scales with ARW², its 68 % interval from the Allan stage
    al = idn.allan
    rel_arw = float(np.max((al.arw_ci[:2, 1] - al.arw_ci[:2, 0]) / (2 * al.arw_rad_per_sqrt_s[:2])))
    obs_w = (errs**2).mean(1)  # per seed
    obs_s = np.diff(errs, axis=1).var(1, ddof=1)
    for what, obs, pred, pred_se in (
        ("window", obs_w, floor.window_var, floor.window_var_se),
        ("step", obs_s, floor.step_var, floor.step_var_se),
    ):
        se = np.sqrt(obs.var(0, ddof=1) / SEEDS + pred_se**2 + (2 * rel_arw * pred) ** 2)
        z = (obs.mean(0) - pred) / se
        assert np.all(np.abs(z) < 3.0), (what, np.sqrt(obs.mean(0)) / DPH, np.sqrt(pred) / DPH, z)
        # and the floor is not trivially wide: its uncertainty is well below the value
        assert np.all(se < 0.5 * pred)


def test_mc_mode_is_checked_and_reaches_the_json(tmp_path, capsys):
    with pytest.raises(HilnavError, match="Monte Carlo mode 'exact' unknown; allowed: full, linear"):
        Settings(mc_mode="exact")
    assert Settings().mc_mode == "full" and Settings().as_dict()["mc_mode"] == "full"
    with pytest.raises(SystemExit) as ex:  # argparse refuses the choice (exit 2, the usage on stderr)
        main(["identify", "run", "x.mcap", "-o", str(tmp_path / "e.toml"), "--mc-mode", "exact"])
    assert ex.value.code == 2
    assert "invalid choice: 'exact'" in capsys.readouterr().err
    with pytest.raises(HilnavError, match="runs must be ≥ 1"):
        linear_floor(None, None, None, 1.0, runs=0)  # type: ignore[arg-type]


@pytest.mark.slow
def test_cli_mc_mode_linear_and_full_in_the_json(drive, tmp_path, capsys):
    _, p, _, _ = drive
    for mode in ("linear", "full"):
        out = str(tmp_path / f"{mode}.toml")
        argv = ["identify", "run", str(p), "-o", out, "--tc", "10", "--window", "60", "--mc", "4",
                "--mc-mode", mode, "--seed", "3", "--json", "--quiet"]  # fmt: skip
        assert main(argv) == 0
        doc = json.loads(capsys.readouterr().out)
        assert doc["monte_carlo"]["mode"] == mode and doc["monte_carlo"]["runs"] == 4
        assert doc["settings"]["mc_mode"] == mode
        assert doc["wave"]["floor_source"] == "monte-carlo"
        assert all(math.isfinite(x) and x > 0 for x in doc["monte_carlo"]["step_sigma_floor_deg_per_h"])
