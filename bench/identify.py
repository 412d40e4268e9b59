"""Benchmark: the identifier on rendered car recordings (600 Hz frames, 100 Hz increments, 10 Hz GNSS).

    python -m bench.identify [--quick] [--json]

The drive: ``identify.drive_plan.scene_toml`` (5-min static start, 15 m/s, 90° turns of both
signs every 100 s) with HG1700-class errors (wave gyro bias σ_0 = 1 °/h, steps σ[c] = 0.3 °/h every
300 s, ARW 0.125 °/√h, accel bias (0.003, −0.002) m/s², VRW 0.065 ft/s/√h, GNSS τ = 0.1 s,
σ_v = 0.05 m/s), rendered once per length into a temporary folder.

Reports (medians of ``--runs`` repeats, each beside the fixed baseline workload of
``bench._timing.baseline_run``, so a loaded machine can be told from a regression):

- ``identify_2h_s``: the full identification of the 2 h recording without the Monte Carlo floor,
  from the file — decoding it (``identify.streams.load_inputs``: ``daq.decode`` and the file's
  SHA-256), loops, delay passes, Picard heading passes, constant and windowed regressions, Allan
  deviation, wave and continuous fits (target ≤ 15 s); ``decode_2h_s``: the decoding alone;
  ``identify_2h_from_streams_s``: the identification alone, on decoded streams;
  ``identify_2h_over_baseline_ratio``;
- ``mc_floor_s``: the Monte Carlo noise floor in its default mode (full), s per 100 runs on a fresh
  2-process pool; ``mc_floor_linear_s`` the linear mode's (100 runs measured) and
  ``mc_floor_full_s`` the full mode's, *scaled* to 100 runs from ``mc_floor_full_measured_runs``
  runs (``--mc-full-runs``, default 10: a full run costs about one identification);
  ``--mc-only`` renders just the main drive and reports only these;
- ``identify_streams_<L>h_s`` (the identification on decoded streams) for L = 0.5, 1, 2, 4 h and
  ``scaling_4h_over_1h`` (near-linear: ≈ 4);
- the speed/accuracy trade over T_c (20, 50, 100 s) × window (150, 300, 600 s): per pair the
  time, the constant-fit gyro X/Y error against the recording's realised mean bias, and the rms
  window-bias error against the realised window means (°/h); pairs with window < 6 T_c are refused
  by the identifier and reported as null.

``--quick``: lengths 0.25/0.5/1 h (the "2 h" figures then come from 1 h, named ``identify_1h_s``),
one run, the trade table on 1 h. ``load_average_1min`` is read before and after the timings
(``load_average_1min_start``, ``load_average_1min``): the machine's load beside the baseline.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from bench._timing import baseline_run, emit
from daq.recording_reader import RecordingReader
from identify.drive_plan import error_model_toml, scene_toml
from identify.pipeline import Settings, identify
from identify.regression import LoopFilters
from identify.streams import load_inputs
from nav.constants import DEG
from nav.exceptions import HilnavError
from sim.render import render_scene
from sim.scene import load_scene

DPH = DEG / 3600.0


def _render(tmp: Path, hours: float) -> Path:
    em = tmp / "em.toml"
    em.write_text(
        error_model_toml(
            arw_deg_per_sqrt_h=0.125,
            vrw_ft_per_s_per_sqrt_h=0.065,
            gnss_delay_s=0.1,
            gnss_vel_sigma_mps=0.05,
            step_interval_s=300.0,
            step_sigma_deg_per_h=0.3,
        )
    )
    sp = tmp / f"drive-{hours:g}h.toml"
    sp.write_text(scene_toml(hours * 3600.0, error_model=str(em), seed=3, static_s=300.0))
    out = tmp / f"drive-{hours:g}h.mcap"
    render_scene(load_scene(sp), out)
    return out


def _timed(fn, runs: int) -> tuple[float, float, object]:
    walls, ratios, res = [], [], None
    for _ in range(runs):
        b, _ = baseline_run()
        t = time.perf_counter()
        res = fn()
        walls.append(time.perf_counter() - t)
        ratios.append(walls[-1] / b)
    return statistics.median(walls), statistics.median(ratios), res


def _errors(path: Path, idn) -> tuple[float, float]:
    e = RecordingReader(path).read_truth("imu_errors")
    gb = e["gyro_bias_radps"][:, :2]
    t = (e["t_ns"] - e["t_ns"][0]) / 1e9
    const = np.array([idn.fit.value("gyro_x"), idn.fit.value("gyro_y")])
    c_err = float(np.sqrt(np.mean((const - gb.mean(0)) ** 2)) / DPH)
    w = idn.settings.window_s
    true_w = np.array([gb[(t >= a) & (t < a + w)].mean(0) for a in idn.window_start_s])
    we = (idn.window_bias - true_w)[1:-1]  # the first window holds the loops' settling, the last a tail
    w_err = float(np.sqrt(np.mean(we**2)) / DPH) if len(we) else math.nan
    return c_err, w_err


def _mc_floor(inp, idn, runs: int, full_runs: int) -> dict[str, float]:
    """The Monte Carlo floor's wall time per 100 runs on a fresh 2-process pool (its start-up and the
    workers' route rebuild included), both modes: linear measured over 100 runs, full over
    ``full_runs`` runs and scaled to 100 (``mc_floor_full_s``; ``mc_floor_s`` is the default mode's)."""
    s_lin = Settings(mc_runs=100, mc_mode="linear")
    s_full = Settings(mc_runs=full_runs, mc_mode="full")

    def floor(s: Settings):
        with ProcessPoolExecutor(max_workers=2) as ex:
            return _floor_only(inp, idn, s, ex)

    floor(Settings(mc_runs=4, mc_mode="full"))  # warm-up: numba caches, imports
    lin, _, _ = _timed(lambda: floor(s_lin), runs)
    full, _, _ = _timed(lambda: floor(s_full), runs)
    return {
        "mc_floor_linear_s": lin,
        "mc_floor_full_s": full * 100.0 / full_runs,
        "mc_floor_full_measured_runs": float(full_runs),
        "mc_floor_s": full * 100.0 / full_runs,
        "mc_floor_full_over_linear_ratio": full * 100.0 / full_runs / lin,
    }


def _floor_only(inp, idn, s: Settings, ex):
    """The floor of an identification already made (what ``identify`` adds for ``--mc N``)."""
    from identify.montecarlo import StartPoint, full_floor, linear_floor
    from identify.pipeline import mc_errors

    if s.mc_mode == "linear":
        filters = LoopFilters.from_gains(idn.log.gains, 1.0 / idn.settings.log_rate_hz)
        arw = float(np.mean(idn.allan.arw_rad_per_sqrt_s[:2]))
        return linear_floor(idn.wfit, idn.log.c_bl, filters, arw, runs=s.mc_runs, executor=ex)
    errs = mc_errors(idn.fit, idn.allan, idn.arw_from_loop_rad_per_sqrt_s, idn.delay, idn.delay_s, [])
    psd = float(np.mean(idn.allan.arw_rad_per_sqrt_s[:2])) ** 2
    return full_floor(
        inp,
        idn.log,
        errs,
        idn.settings,
        StartPoint(idn.delay_s, psd),
        pipeline=identify,
        runs=s.mc_runs,
        executor=ex,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter drives, one run")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--runs", type=int, default=None, help="repeats per timing (default 3, --quick 1)")
    ap.add_argument("--mc-full-runs", type=int, default=10,
                    help="runs of the full Monte Carlo floor timed (scaled to 100; default 10)")  # fmt: skip
    ap.add_argument("--mc-only", action="store_true", help="only the Monte Carlo floor on the main drive")
    a = ap.parse_args()
    runs = a.runs or (1 if a.quick else 3)
    main_h = 1.0 if a.quick else 2.0
    lengths = (0.25, 0.5, 1.0) if a.quick else (0.5, 1.0, 2.0, 4.0)
    if a.mc_only:
        with tempfile.TemporaryDirectory() as tmpd:
            inp = load_inputs(_render(Path(tmpd), main_h))
        idn = identify(inp)
        out = _mc_floor(inp, idn, runs, a.mc_full_runs)
        out[f"mc_drive_{main_h:g}h_s"] = inp.duration_s
        out["load_average_1min"] = os.getloadavg()[0]
        emit(out, a.json, 34, "")
        return
    res: dict[str, object] = {}
    res["load_average_1min_start"] = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        paths = {h: _render(tmp, h) for h in lengths}
        identify(load_inputs(paths[lengths[0]]))  # warm-up: numba caches, imports
        inputs = {h: load_inputs(paths[h]) for h in lengths}
        m = f"{main_h:g}h"
        res[f"decode_{m}_s"], _, _ = _timed(lambda: load_inputs(paths[main_h]), runs)
        wall, ratio, main_idn = _timed(lambda: identify(load_inputs(paths[main_h])), runs)
        res[f"identify_{m}_s"] = wall
        res[f"identify_{m}_over_baseline_ratio"] = ratio
        times = {}
        for h in lengths:
            wall, _, _idn = _timed(lambda h=h: identify(inputs[h]), runs)
            times[h] = wall
            res[f"identify_streams_{h:g}h_s"] = wall
        res[f"identify_{m}_from_streams_s"] = times[main_h]
        if 4.0 in times and 1.0 in times:
            res["scaling_4h_over_1h"] = times[4.0] / times[1.0]
        else:
            res[f"scaling_{lengths[-1]:g}h_over_{lengths[-2]:g}h"] = times[lengths[-1]] / times[lengths[-2]]
        res.update(_mc_floor(inputs[main_h], main_idn, 1 if a.quick else runs, a.mc_full_runs))
        # speed/accuracy trade over T_c and the window
        for tc in (20.0, 50.0, 100.0):
            for win in (150.0, 300.0, 600.0):
                key = f"tc{tc:g}_w{win:g}"
                try:
                    s = Settings(t_c_s=tc, window_s=win)
                except HilnavError:
                    res[f"{key}_s"] = res[f"{key}_gyro_err_deg_per_h"] = res[
                        f"{key}_window_err_deg_per_h"
                    ] = None
                    continue
                wall, _, idn = _timed(lambda s=s: identify(inputs[main_h], s), 1)
                ce, we = _errors(paths[main_h], idn)
                res[f"{key}_s"] = wall
                res[f"{key}_gyro_err_deg_per_h"] = ce
                res[f"{key}_window_err_deg_per_h"] = we
    b, _bc = baseline_run()
    res["baseline_wall_s"] = b
    res["load_average_1min"] = os.getloadavg()[0]
    emit(res, a.json, 34, "")


if __name__ == "__main__":
    main()
