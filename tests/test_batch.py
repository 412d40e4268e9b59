"""Batches (sim.batch, identify.batch, `hilnav batch`): one executor interface — a local process
pool, or Dask distributed on a real LocalCluster (worker processes on 127.0.0.1) — with explicit
seeds, so a batch gives the same bytes and numbers wherever its jobs ran."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from daq.recording_reader import RecordingReader
from hilnav.cli import main
from identify.batch import identify_many, table
from identify.drive_plan import error_model_toml, scene_toml
from identify.pipeline import Settings, identify
from identify.streams import load_inputs
from nav.exceptions import HilnavError
from sim.batch import open_executor, parse_seeds, render_seeds


def _imu_bytes(path) -> bytes:
    return RecordingReader(path).read_bytes("imu")[0]


def test_parse_seeds_forms_and_refusals():
    assert parse_seeds("1-5") == [1, 2, 3, 4, 5]
    assert parse_seeds("7") == [7]
    assert parse_seeds("1,4,9-11,4") == [1, 4, 9, 10, 11]
    for bad, why in (("5-1", "backwards"), ("a", "not N or N-M"), ("-3", "not N or N-M"), ("1,,2", "not N")):
        with pytest.raises(HilnavError, match=why):
            parse_seeds(bad)


def test_without_dask_a_scheduler_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # what `import distributed` sees when absent
    hint = r"not installed; install the optional extra: pip install 'hilnav\[dask\]'"
    with pytest.raises(HilnavError, match=hint):
        with open_executor("tcp://127.0.0.1:8786"):
            pass


def test_bad_scheduler_and_workers_are_refused(capsys):
    with pytest.raises(HilnavError, match="give a Dask scheduler address"):
        with open_executor("my-cluster"):
            pass
    with pytest.raises(HilnavError, match="workers must be ≥ 1"):
        with open_executor(None, workers=0):
            pass
    assert main(["batch", "render", "no-such-scene", "--seeds", "1-2", "-o", "x"]) == 2
    assert "no-such-scene" in capsys.readouterr().err


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    """A 120-s identification drive (HG1700-class noise) rendered over seeds 1-3 by `hilnav batch
    render` on the local pool."""
    tmp = tmp_path_factory.mktemp("drives")
    (tmp / "em.toml").write_text(
        error_model_toml(arw_deg_per_sqrt_h=0.125, vrw_ft_per_s_per_sqrt_h=0.065, gnss_delay_s=0.1)
    )
    sp = tmp / "drive.toml"
    sp.write_text(scene_toml(120.0, error_model=str(tmp / "em.toml"), static_s=20.0, turn_every_s=25.0,
                             speed_mps=10.0))  # fmt: skip
    out = tmp / "local"
    argv = ["batch", "render", str(sp), "--seeds", "1-3", "-o", str(out), "--workers", "2", "--quiet"]
    assert main(argv) == 0
    return sp, sorted(out.glob("*.mcap"))


@pytest.mark.slow
def test_batch_render_seeds_differ_and_repeat(drives, tmp_path):
    sp, paths = drives
    assert [p.name for p in paths] == ["drive-seed001.mcap", "drive-seed002.mcap", "drive-seed003.mcap"]
    b = [_imu_bytes(p) for p in paths]
    assert len({*b}) == 3  # three seeds, three different error realisations
    for k, p in enumerate(paths, 1):
        assert RecordingReader(p).metadata["recording"]["seed"] == str(k)
    with open_executor(None, workers=1) as ex:  # one worker, another order: the same bytes
        again = render_seeds(str(sp), [2], tmp_path, executor=ex)
    assert _imu_bytes(again[0]["path"]) == b[1]


@pytest.mark.slow
def test_batch_identify_summary_table_and_histograms(drives, tmp_path, capsys):
    _, paths = drives
    out = tmp_path / "summary"
    argv = ["batch", "identify", *map(str, paths), "-o", str(out), "--tc", "10", "--window", "60", "--quiet"]
    assert main([*argv, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["recordings"] == 3 and doc["failed"] == []
    gx = doc["parameters"]["gyro_bias_x"]
    one = [identify(load_inputs(p), Settings(t_c_s=10.0, window_s=60.0)).fit.value("gyro_x") for p in paths]
    dph = np.pi / 180 / 3600
    assert np.allclose(gx["values"], np.array(one) / dph, rtol=0, atol=1e-9)  # the same numbers as one by one
    assert gx["mean"] == pytest.approx(np.mean(one) / dph)
    assert gx["spread"] == pytest.approx(np.std(one, ddof=1) / dph)
    assert gx["n"] == 3 and gx["unit"] == "°/h"
    for name in ("gyro_bias_x", "gyro_bias_y", "accel_bias_x", "accel_bias_y", "gnss_delay"):
        png = out / f"hist_{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "summary.json").read_text())["parameters"]["gnss_delay"]["n"] == 3
    assert main(argv) == 0  # the table
    text = capsys.readouterr().out
    assert "3 recordings, 3 identified, 0 failed" in text and "gyro_bias_x" in text and "spread" in text
    assert main(["batch", "identify", str(tmp_path / "none.mcap"), "-o", str(out)]) == 2
    assert "no such recording" in capsys.readouterr().err


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_bytes_and_numbers(drives, tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    sp, paths = drives
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address="127.0.0.1:0") as cluster:  # fmt: skip
        addr = cluster.scheduler_address
        assert addr.startswith("tcp://127.0.0.1:")
        out = tmp_path / "dask"
        assert main(["batch", "render", str(sp), "--seeds", "1,3", "-o", str(out), "--scheduler", addr,
                     "--quiet"]) == 0  # fmt: skip
        got = sorted(out.glob("*.mcap"))
        assert [_imu_bytes(p) for p in got] == [_imu_bytes(paths[0]), _imu_bytes(paths[2])]
        # the linear floor: the full one through a LocalCluster is tests/test_identify_mc.py's
        s = Settings(t_c_s=10.0, window_s=60.0, mc_runs=50, seed=4, mc_mode="linear")
        with open_executor(addr) as ex:
            res = identify_many(paths[:2], s, executor=ex)
            # the identifier's Monte Carlo floor through the same executor
            floor_dask = identify(load_inputs(paths[0]), s, executor=ex).floor
        with open_executor(None, workers=2) as ex:
            local = identify_many(paths[:2], s, executor=ex)
            floor_local = identify(load_inputs(paths[0]), s, executor=ex).floor
    assert table(res)["gyro_bias_x"]["values"] == table(local)["gyro_bias_x"]["values"]
    assert res[0]["wave"]["floor_source"] == "monte-carlo"
    assert floor_dask is not None and floor_dask.runs == 50
    assert np.array_equal(floor_dask.window_var, floor_local.window_var)
