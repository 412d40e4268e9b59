"""Benchmark of the simulator: render speed and the integrator speed/accuracy trade.

``python -m bench.sim [--quick] [--json] [--repeats N] [--table-repeats N] [--no-table] [--profile]``.

1. **Render speed**, end to end to the MCAP file: the built-in ``cessna-cross-country`` scene
   (600 Hz HG1700 serial IMU with the hg1700-ag58 error model, 10 Hz GNSS as five NMEA
   sentences + UBX NAV-PVT, Dryden turbulence, truth channels), 1 h (``--quick``: 10 min),
   median of ``--repeats`` runs (default 3) after one warm-up render (numba compilation is
   cached, not counted). Each repeat renders to a fresh file: the previous output is removed
   before it, outside the timed region (a user renders to a new file; the render's atomic
   rename over an old 42 MB file would free its blocks inside the timing, ~0.04 s of 0.6 s).
   Reports ``render_x_realtime`` (scene seconds per wall second), the same per CPU second
   (``render_x_realtime_cpu``), the median wall and main-thread CPU time of each pipeline stage
   (``stage_<name>_s``, ``stage_<name>_cpu_s``), and peak RSS, each in a fresh process: of the
   ``car-loop`` scene rendered for 1 h and 3 h (``peak_rss_1h_mb``, ``peak_rss_3h_mb``; the route
   lasts 64 min, then the car stands; ``--quick``: 10 and 30 min, ``peak_rss_10min_mb``,
   ``peak_rss_30min_mb``) — the render is chunked, so they should be about equal — and of the
   cross-country render itself (``peak_rss_xc_mb``). The pair uses the car, which renders for
   any duration (it stands after its route); the 75-min cross-country flight would spend most of
   3 h braking on the runway (measured alike: ≈ 255 MB for 1 h and 3 h).
   **Baseline**: the machine is shared and noisy, so right before each render repeat a fixed,
   project-independent workload runs (``bench._timing.baseline_run``: a numpy sort and a Python
   loop, ~36 ms on an idle 2-core VM): ``baseline_wall_s``/``baseline_cpu_s`` (medians) and
   ``render_wall_over_baseline_ratio`` (median of the per-repeat ratios). A loaded machine slows
   both (the ratio holds, the load average rises); a regression raises the ratio.
2. **Speed/accuracy table**: the Cessna pattern without turbulence (the gusts are drawn per
   10 ms control step, so all rates see the same ones, but their filters follow each run's own
   airspeed and height, which differ at the integration-error level; calm keeps the rows a pure
   integrator comparison), first 300 s
   (``--quick``: 90 s: take-off roll, climb, turns), for each integrator (RK4, RK2, Euler) at
   100/200/400/500/600 Hz, against a 2 kHz RK4 reference: maximum position (the flight's
   flat-Earth ENU displacement), velocity and attitude error of the trajectory at the 100 Hz
   frame boundaries, and maximum error of the ideal increments Δθ, Δv per 10 ms frame; with the
   wall time of the flight (every step stored) and of the ideal IMU stage, medians of
   ``--table-repeats`` runs (default 3; the errors must repeat bit for bit), and the sum of all
   rows' flight times over the median of baseline runs made before each row
   (``table_flight_total_s``, ``table_baseline_wall_s``, ``table_flight_over_baseline_ratio``;
   one row lasts tens of ms, too short for a steady ratio of its own). The pattern rows
   measure ground handling and the 100 Hz control steps (every integrator ~first order there);
   the **airborne** rows (``airborne_…`` keys) fly a 120 s trimmed cruise with a fixed small
   aileron (a gentle turn; no gear contact, no control steps, no wind), where RK4 ≫ RK2 ≫ Euler
   shows (RK4's position and velocity errors there sit at the reference's rounding floor,
   ~1e-9 m and ~3e-11 m/s after 240 000 steps of a 6 km displacement; its attitude, Δθ and Δv
   errors keep falling as dt⁴). 500 Hz stays as a row: it was the stand-in for 600 Hz before
   sim.flight flew 600 Hz, and costs about a fifth of the table.
   **600 Hz** (1/600 s = 1 666 666.67 ns, not whole ns; marked ``*``) takes the index-grid path:
   sim.flight flies dt = 1/600 s exactly but stores only whole-ns samples (every 3rd/6th step),
   and the render's ideal-IMU functions work on integer-ns grids. So (a) the flight is a
   FlightRun built with store_every = 6 and switched to store every step before it advances
   (`every_step`: store_every selects the stored rows only, never the dynamics), (b) a second
   run stored every 6th step (10 ms) must equal every 6th of those samples bit for bit and gives
   the trajectory truth at the frame boundaries, (c) the increments come from the render's own
   kernels with time in units of one step (`index_grid_imu`: ``_geodetic_kernel`` with
   dt = 1/600 s, ``_body_kernel``, ``_window_integrals``/``_sample`` with dt_ns = 1, bounds every
   6 samples, integrals scaled by (1/600 s)/(1e-9 s), control-step breaks every 6 samples). The
   table runs the same path at 400 Hz RK4 (pattern and airborne) against the render's path and
   stops if any field differs by more than 1e-12 relative (``…index_grid_check_400hz_max_rel_diff``;
   measured ~3e-16: the flights are bit-identical, the increments differ by the scaling's rounding).
   ``--json`` prints ONE object with units in the keys.
3. ``--profile``: cProfile of one render (top functions by cumulative time) on stderr.
4. ``--earth-compare`` (alone): the cross-country render on the sphere and on WGS-84 (the default),
   repeats interleaved with a baseline run before each: ``earth_<e>_render_wall_s``,
   ``earth_<e>_render_x_realtime``, ``earth_<e>_render_wall_over_baseline_ratio`` and the median of
   the per-repeat ``earth_wgs84_over_sphere_wall_ratio``.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import os
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench._timing import baseline_run
from nav.constants import DEG, KNOT, NS_PER_S
from nav.earth import SPHERE, Earth
from nav.exceptions import HilnavError
from nav.frames import attitude_error
from sim import trim
from sim.aircraft import load_aircraft
from sim.flight import FlightRun
from sim.geodetic import Geodetic, _body_signals, _geodetic_kernel, geodetic
from sim.ideal_sensors import ideal_imu
from sim.increments import CONTINUOUS, _window_integrals
from sim.render import render_scene
from sim.sampling import _sample
from sim.scene import Scene, load_scene, merge_edit
from sim.trajectory import Trajectory
from sim.vehicles.cessna import CONTROL_RATE_HZ
from sim.vehicles.source import MARGIN_STEPS, vehicle_source

RATES_HZ = (100, 200, 400, 500, 600)
INTEGRATORS = ("rk4", "rk2", "euler")
REF_HZ = 2000


def _scene(name: str, edit: dict[str, Any]) -> Scene:
    data = load_scene(name).scene.model_dump(exclude_none=True)
    merge_edit(data, edit)
    return Scene.model_validate(data)


def render_speed(duration_s: float, repeats: int, profile: bool = False) -> dict[str, float]:
    loaded = load_scene("cessna-cross-country")
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "xc.mcap"
        render_scene(loaded, path, duration_s=min(duration_s, 30.0))  # warm-up: numba caches, imports
        baseline_run()  # its imports and first-touch pages
        walls, cpus, stages, cpu_stages, base, base_cpu, ratio = [], [], [], [], [], [], []
        for _ in range(repeats):
            # a user renders to a new file: the atomic rename over the previous render would free
            # its blocks (~40 MB) inside the timed region (~0.04 s of 0.6 s in --profile)
            path.unlink(missing_ok=True)
            b, bc = baseline_run()  # the same moment's machine speed, for the ratio
            s = render_scene(loaded, path, duration_s=duration_s)
            walls.append(s.wall_s)
            cpus.append(s.cpu_s)
            stages.append(s.stage_s)
            cpu_stages.append(s.stage_cpu_s)
            base.append(b)
            base_cpu.append(bc)
            ratio.append(s.wall_s / b)
        size = path.stat().st_size
        if profile:
            import cProfile
            import pstats

            path.unlink()
            pr = cProfile.Profile()
            pr.enable()
            render_scene(loaded, path, duration_s=duration_s)
            pr.disable()
            pstats.Stats(pr, stream=sys.stderr).sort_stats("cumulative").print_stats(25)
    wall = statistics.median(walls)
    out["render_duration_s"] = duration_s
    out["render_repeats_count"] = repeats
    out["render_wall_s"] = wall
    out["render_x_realtime"] = duration_s / wall
    out["render_cpu_s"] = statistics.median(cpus)
    out["render_x_realtime_cpu"] = duration_s / out["render_cpu_s"]
    out["baseline_wall_s"] = statistics.median(base)
    out["baseline_cpu_s"] = statistics.median(base_cpu)
    out["render_wall_over_baseline_ratio"] = statistics.median(ratio)
    out["load_average_1min"] = os.getloadavg()[0]
    out["render_file_mb"] = size / 1e6
    out["render_frames_per_s"] = s.frames.get("imu", 0) / wall
    for k in stages[0]:
        out[f"stage_{k}_s"] = statistics.median(st.get(k, 0.0) for st in stages)
    for k in cpu_stages[0]:
        out[f"stage_{k}_cpu_s"] = statistics.median(st.get(k, 0.0) for st in cpu_stages)
    return out


def earth_compare(duration_s: float, repeats: int) -> dict[str, float]:
    """The cross-country render on each Earth model, repeats interleaved (sphere, WGS-84, sphere, …)
    with a baseline run before each render: WGS-84 (the default since issue 13) against the seed's
    sphere on the same machine at the same moment."""
    scenes = {e: _scene("cessna-cross-country", {"environment": {"earth": e}}) for e in ("sphere", "wgs84")}
    walls: dict[str, list[float]] = {e: [] for e in scenes}
    ratios: dict[str, list[float]] = {e: [] for e in scenes}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "xc.mcap"
        for sc in scenes.values():
            render_scene(sc, path, duration_s=min(duration_s, 30.0))  # warm-up
        baseline_run()
        for _ in range(repeats):
            for e, sc in scenes.items():
                path.unlink(missing_ok=True)
                b, _ = baseline_run()
                s = render_scene(sc, path, duration_s=duration_s)
                walls[e].append(s.wall_s)
                ratios[e].append(s.wall_s / b)
    out: dict[str, float] = {"earth_compare_duration_s": duration_s, "earth_compare_repeats_count": repeats}
    for e in scenes:
        out[f"earth_{e}_render_wall_s"] = statistics.median(walls[e])
        out[f"earth_{e}_render_x_realtime"] = duration_s / out[f"earth_{e}_render_wall_s"]
        out[f"earth_{e}_render_wall_over_baseline_ratio"] = statistics.median(ratios[e])
    out["earth_wgs84_over_sphere_wall_ratio"] = statistics.median(
        w / s for w, s in zip(walls["wgs84"], walls["sphere"], strict=True))
    return out


_RSS_SCRIPT = """
import resource, sys, tempfile, pathlib
from sim.render import render_scene
with tempfile.TemporaryDirectory() as tmp:
    render_scene(sys.argv[1], pathlib.Path(tmp) / "x.mcap", duration_s=float(sys.argv[2]))
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
"""


def peak_rss_mb(scene: str, duration_s: float) -> float:
    """Peak resident memory (MB) of a fresh process that renders ``scene`` for ``duration_s``."""
    import subprocess

    def run(d: float) -> subprocess.CompletedProcess:
        cmd = [sys.executable, "-c", _RSS_SCRIPT, scene, str(d)]
        return subprocess.run(cmd, capture_output=True, text=True)

    run(10.0)  # compile into numba's cache first: a compiling process peaks ~150 MB higher
    r = run(duration_s)
    if r.returncode:
        raise SystemExit(f"bench.sim: the {duration_s:g} s render of {scene} failed: "
                         f"{r.stderr.strip().splitlines()[-1]}")
    return float(r.stdout.split()[-1])


#: the airborne segment: trimmed at 100 KIAS, 1500 m, controls fixed with +0.002 rad aileron
#: (a gentle turn, bank → 16°, −21 m in 120 s): no gear contact, no control steps, no wind
AIRBORNE_S = 120.0
#: the whole-ns rate at which the table checks its index-grid path against the render's path
CHECK_HZ = 400
#: largest relative difference (per array, against its largest magnitude) the check allows
CHECK_REL = 1e-12


@dataclass(frozen=True)
class Frames:
    """What one table row compares: truth at the 10 ms frame boundaries k = 0 … N — pos_enu
    (m, the flight's flat-Earth ENU displacement), lat (rad), h (m), vel_enu (m/s, ENU), c_bl
    (C_B^L) — and the ideal increments of frame j = 0 … N−1 in body axes: dtheta (rad), dv (m/s)."""

    pos_enu: np.ndarray
    lat: np.ndarray
    h: np.ndarray
    vel_enu: np.ndarray
    c_bl: np.ndarray
    dtheta: np.ndarray
    dv: np.ndarray


def _frames_of(imu: Any, traj: Trajectory) -> Frames:
    spf = imu.frame_dt_ns // traj.dt_ns
    pos = traj.pos_enu_m[: spf * len(imu.h) : spf]
    return Frames(pos, imu.lat, imu.h, imu.vel_enu, imu.c_bl, imu.dtheta, imu.dv)


def whole_ns(hz: int) -> bool:
    """True when one step at ``hz`` is a whole number of ns (the render's grid)."""
    return NS_PER_S % hz == 0


# ----------------------------------------------------------------- the render's path (whole-ns rates)
def _imu_of(traj: Trajectory, every: int) -> tuple[Frames, float]:
    """Ideal IMU of a flight trajectory on its ns grid (control-step breaks every ``every``
    steps, as render) → (frames, wall s)."""
    t1 = time.perf_counter()
    # the sphere, explicitly: the table compares integrators against a reference run on the same
    # Earth, so the seed's model keeps the table's figures comparable with earlier sessions
    geo = geodetic(traj, SPHERE)
    imu = ideal_imu(traj, earth=SPHERE, geo=geo, breaks=(every, 0) if every else None)
    return _frames_of(imu, traj), time.perf_counter() - t1


# ----------------------------------------------------------------- the index-grid path (any rate)
def every_step(run: FlightRun, n: int) -> Trajectory:
    """The first ``n`` internal steps of a fresh ``run``, one sample per step, at any rate.

    ``FlightRun`` accepts 600 Hz only with stored samples on whole ns (``store_every`` 3 or 6),
    so ``run`` is built with a whole-ns ``store_every`` and switched to 1 before its first
    advance. ``store_every`` is the kernel's storage stride only (sim.flight._run: it selects the
    rows written and where the stored IAS is evaluated, never the state), so this flies the same
    steps; :func:`_check_stride` confirms it bit for bit against a run stored every 6th step. The
    returned Trajectory's ``dt_ns`` is set to None: the samples are 1/rate_hz s apart, which is
    not whole ns, and anything that reads ``dt_ns`` must fail instead of using a wrong grid.
    """
    if run.samples_done:
        raise HilnavError("every_step: needs a FlightRun that has not advanced yet")
    run.store_every = 1
    traj = run.advance(n)
    if len(traj) != n:
        raise HilnavError(f"every_step: the flight ended after {len(traj)} of {n} steps")
    traj.dt_ns = None  # type: ignore[assignment]
    return traj


def _check_stride(steps: Trajectory, stored: Trajectory, stride: int) -> None:
    """Every ``stride``-th sample of the every-step run is the stored run's, bit for bit."""
    for name in ("pos_enu_m", "vel_enu_mps", "acc_enu_mps2", "c_bl", "omega_bl_b"):
        a, b = getattr(steps, name)[::stride], getattr(stored, name)
        if a.shape != b.shape or not np.array_equal(a, b):
            raise HilnavError(f"bench.sim: the every-step flight's {name} differs from the run stored "
                              f"every {stride} steps; sim.flight's store_every now changes the dynamics")


def index_grid_imu(traj: Trajectory, rate_hz: int, every: int, earth: Earth = SPHERE) -> Frames:
    """The render's quadrature on the index grid of an every-step trajectory at ``rate_hz``.

    The kernels of sim.ideal_sensors, called as its public functions call them, with time in
    units of one internal step: latitude/longitude by ``_geodetic_kernel`` with dt = 1/rate_hz s;
    ω_B, f_B, v_B by ``_body_kernel``; Δθ, Δv over frames of rate_hz/100 samples by
    ``_window_integrals`` with dt_ns = 1 (one "ns" = one step) and bounds in samples, the
    integrals scaled by (1/rate_hz s)/(1e-9 s); Δv by parts (v_B at the bounds by ``_sample``,
    unscaled) with stencil breaks every ``every`` samples (the control steps; 0: none), exactly as
    ``imu_increments``. Truth at the frame boundaries: the samples there (``truth_at`` on the grid).
    """
    spf = rate_hz // 100
    if spf * 100 != rate_hz:
        raise HilnavError(f"index_grid_imu: rate_hz {rate_hz} is not a whole number of 10 ms frames")
    dt = 1.0 / rate_hz
    lat0, lon0, h0 = traj.origin
    h = h0 + traj.pos_enu_m[:, 2]
    rm, rn = earth.radii(lat0)  # geodetic()'s default start: the origin moved by pos[0]
    e0, n0 = traj.pos_enu_m[0, 0], traj.pos_enu_m[0, 1]
    lat0, lon0 = lat0 + n0 / (float(rm) + h[0]), lon0 + e0 / ((float(rn) + h[0]) * math.cos(lat0))
    dlat, dlon, rates, _ = _geodetic_kernel(
        earth.code, earth.radius_m, float(lat0), float(lon0), np.zeros(0), dt, np.ascontiguousarray(h),
        np.ascontiguousarray(traj.vel_enu_mps), np.ascontiguousarray(traj.acc_enu_mps2),
    )
    geo = Geodetic(lat0 + dlat, lon0 + dlon, h, rates[:, 0], rates[:, 1])
    nf = (len(traj) - 1) // spf
    bounds = np.arange(nf + 1, dtype=np.int64) * spf
    scale = dt / 1e-9  # _window_integrals multiplies by dt_ns·1e-9 = 1e-9
    if every:
        sig = _body_signals(traj, geo, earth, 12)
        dth = _window_integrals(sig[:, :3], 1, bounds, every, 0, CONTINUOUS) * scale
        dv = _window_integrals(sig[:, 9:], 1, bounds, every, 0, CONTINUOUS) * scale
        vb = _sample(sig[:, 6:9], 1, bounds, every, 0, CONTINUOUS)
        dv += vb[1:] - vb[:-1]
    else:
        inc = _window_integrals(_body_signals(traj, geo, earth), 1, bounds) * scale
        dth, dv = inc[:, :3], inc[:, 3:]
    c = traj.c_bl[bounds]
    return Frames(traj.pos_enu_m[bounds], geo.lat[bounds], h[bounds], traj.vel_enu_mps[bounds], c, dth, dv)


def rel_diff(a: Frames, b: Frames) -> float:
    """max over the fields of max|a − b| / max|b| (NaN-free frames of equal length)."""
    out = 0.0
    for f in dataclasses.fields(Frames):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if x.shape != y.shape:
            raise HilnavError(f"bench.sim: {f.name} has {x.shape} on the index grid, {y.shape} on ns")
        out = max(out, float(np.abs(x - y).max() / max(np.abs(y).max(), 1e-300)))
    return out


# ----------------------------------------------------------------- the two segments
def _pattern_scene(integ: str, hz: int, duration_s: float) -> Scene:
    """The Cessna pattern without wind for ``duration_s``; at a rate that is not whole ns the
    scene is validated at 100 Hz (its rate is then only the FlightRun's, see `_flight_run_at`)."""
    edit = {"environment": {"wind": None}, "scene": {"duration_s": duration_s},
            "integration": {"rate_hz": hz if whole_ns(hz) else 100, "integrator": integ}}
    return _scene("cessna-pattern", edit)


def _flight_run_at(scene: Scene, rate_hz: int, store_every: int) -> FlightRun:
    """sim.render's FlightRun of a Cessna scene (same aircraft, start, pilot, wind, seed, gains,
    origin) at ``rate_hz`` stored every ``store_every``-th step; the index check at CHECK_HZ
    compares its flight with the render's (``vehicle_source``) bit for bit."""
    v, i, p = scene.vehicle, scene.initial, scene.pilot
    assert p is not None and i.speed_mps == 0  # the pattern starts on the runway
    ac = load_aircraft(v.aircraft)  # type: ignore[union-attr]
    init = trim.on_runway(ac, heading_rad=i.heading_deg * DEG, h0_m=i.h_m)
    return FlightRun(ac, init, list(p.phases), scene.environment.wind, rate_hz=rate_hz,
                     integrator=scene.integration.integrator, seed=scene.scene.seed, gains=p.gains,
                     origin=(i.lat_deg * DEG, i.lon_deg * DEG, i.h_m), store_every=store_every)


@functools.cache
def _airborne_init() -> Any:
    ac = load_aircraft("c172p")
    init = trim.state_from_trim(trim.trim(ac, 100 * KNOT, 1500.0), 1350.0)
    c = list(init.controls)
    c[2] += 0.002
    return ac, dataclasses.replace(init, controls=tuple(c))


def _airborne_run(integ: str, hz: int, store_every: int) -> FlightRun:
    ac, init = _airborne_init()
    return FlightRun(ac, init, None, None, rate_hz=hz, integrator=integ, store_every=store_every,
                     origin=(55.75 * DEG, 37.62 * DEG, 150.0))


def row(label: str, integ: str, hz: int, duration_s: float, index: bool | None = None,
        check: bool = True) -> tuple[Frames, float, float]:
    """One table row of segment ``label`` ("pattern" | "airborne") → (frames, flight wall s,
    ideal-IMU wall s). ``index`` (default: when a step is not whole ns) takes the index-grid path:
    the flight stored every step (`every_step`), its ideal IMU by `index_grid_imu`, and a second
    flight stored every rate/100-th step (10 ms, whole ns) that must match it (`_check_stride`) and
    gives the trajectory truth at the frame boundaries (``check=False``: skipped, the every-step
    samples there are the same bits). Both paths' flight times store every step (the scene is
    loaded and the aircraft trimmed before the clock starts)."""
    pattern = label == "pattern"
    every = round(hz / CONTROL_RATE_HZ) if pattern else 0
    n = round(duration_s * hz) + (MARGIN_STEPS + 1 if pattern else 1)  # render.n_samples / simulate_flight
    scene = _pattern_scene(integ, hz, duration_s) if pattern else None
    if index is None:
        index = not whole_ns(hz)

    def make(store_every: int) -> FlightRun:
        if scene is not None:
            return _flight_run_at(scene, hz, store_every)
        return _airborne_run(integ, hz, store_every)

    if not index:  # the render's path: sim.render's vehicle source (= vehicle_trajectory) or simulate_flight
        src = vehicle_source(scene) if scene is not None else None
        run = make(1) if scene is None else None
        t0 = time.perf_counter()
        traj = src.take(src.n_total) if src is not None else run.advance(n)  # type: ignore[union-attr]
        t_fl = time.perf_counter() - t0
        fr, t_id = _imu_of(traj, every)
        return fr, t_fl, t_id
    spf = hz // 100
    # the render's geodetic origin: the scene's MSL height + the geoid undulation (sim.vehicles.source)
    origin = vehicle_source(scene).origin if scene is not None else None
    run = make(spf)
    t0 = time.perf_counter()
    steps = every_step(run, n)
    t_fl = time.perf_counter() - t0
    if origin is not None:
        steps.origin = origin
    t1 = time.perf_counter()
    fr = index_grid_imu(steps, hz, every)
    t_id = time.perf_counter() - t1
    if not check:
        return fr, t_fl, t_id
    stored = make(spf).advance((n - 1) // spf + 1)
    _check_stride(steps, stored, spf)
    nb = len(fr.h)
    fr = dataclasses.replace(
        fr, pos_enu=stored.pos_enu_m[:nb], h=steps.origin[2] + stored.pos_enu_m[:nb, 2],
        vel_enu=stored.vel_enu_mps[:nb], c_bl=stored.c_bl[:nb],
    )
    return fr, t_fl, t_id


def accuracy_table(
    duration_s: float, airborne_s: float = AIRBORNE_S, rates_hz: tuple[int, ...] = RATES_HZ,
    integrators: tuple[str, ...] = INTEGRATORS, check_hz: int | None = CHECK_HZ, repeats: int = 3,
) -> tuple[dict[str, float], list[str]]:
    """Rows for the pattern (ground roll, take-off, autopilot turns: the 100 Hz control steps and
    gear contact make every integrator ~first order) and for the airborne-only segment (smooth:
    the integrators' own orders show), and the index-grid check at ``check_hz`` (None: skip).
    Times: medians of ``repeats`` runs; one baseline run (bench._timing.baseline_run) before each
    row, whose median sets ``table_flight_over_baseline_ratio`` (the sum of the rows' flight times
    over it: the rows last tens of ms, too short for a steady ratio each on a shared machine)."""
    baseline_run()  # imports, first-touch pages
    out: dict[str, float] = {}
    lines: list[str] = []
    base: list[float] = []
    for label, dur in (("pattern", duration_s), ("airborne", airborne_s)):
        o, ls = _table(label, dur, rates_hz, integrators, check_hz, max(1, repeats), base)
        out.update(o)
        lines += ls
    out["table_repeats_count"] = max(1, repeats)
    out["table_baseline_wall_s"] = b = statistics.median(base)
    out["table_flight_total_s"] = t = sum(v for k, v in out.items() if k.endswith("hz_flight_s"))
    out["table_flight_over_baseline_ratio"] = t / b
    lines.append(f"\ntimes: medians of {max(1, repeats)} runs; all rows' flights {t:.2f} s = {t / b:.1f} "
                 f"baseline runs (bench._timing.baseline_run before each row, median {b * 1e3:.1f} ms)")
    return out, lines


def _table(label: str, duration_s: float, rates_hz: tuple[int, ...], integrators: tuple[str, ...],
           check_hz: int | None, repeats: int, base: list[float]) -> tuple[dict[str, float], list[str]]:
    ref, _, _ = row(label, "rk4", REF_HZ, duration_s)
    n_frames = round(duration_s * 100)
    out: dict[str, float] = {}
    prefix = "" if label == "pattern" else f"{label}_"
    lines = [f"\n{label} ({duration_s:g} s) vs {REF_HZ} Hz RK4 (* = index grid: a step is not whole ns):",
             f"{'integrator':>10} {'rate':>6} {'pos_m':>10} {'vel_mps':>10} {'att_rad':>10} "
             f"{'dtheta_rad':>10} {'dv_mps':>10} {'flight_s':>9} {'ideal_s':>8} {'steps/s':>10}"]
    check_key = f"{prefix}index_grid_check_{check_hz}hz_max_rel_diff"
    for integ in integrators:
        for hz in rates_hz:
            if (integ, hz) == (integrators[0], rates_hz[0]):
                row(label, integ, hz, min(duration_s, 2.0))  # warm the JIT once (numba cache: loads)
            t_fl, t_id = [], []
            fr = None
            base.append(baseline_run()[0])  # the machine's speed along the table
            for r in range(repeats):
                f, tf, ti = row(label, integ, hz, duration_s, check=r == 0)
                same = fr is None or (np.array_equal(f.dtheta, fr.dtheta) and np.array_equal(f.dv, fr.dv))
                if not same:
                    raise HilnavError(f"bench.sim: {label} {integ} {hz} Hz differs between repeats")
                fr = f
                t_fl.append(tf)
                t_id.append(ti)
            assert fr is not None
            if hz == check_hz and integ == "rk4":
                d = rel_diff(row(label, integ, hz, duration_s, index=True)[0], fr)
                out[check_key] = d
                if not d <= CHECK_REL:
                    raise HilnavError(f"bench.sim: the index-grid path differs from the render's path by "
                                      f"{d:.2e} (relative) at {hz} Hz on the {label}; allowed {CHECK_REL:g}")
            m = min(n_frames, len(fr.dtheta), len(ref.dtheta))
            pos = float(np.abs(fr.pos_enu[: m + 1] - ref.pos_enu[: m + 1]).max())
            vel = float(np.abs(fr.vel_enu[: m + 1] - ref.vel_enu[: m + 1]).max())
            att = float(np.linalg.norm(attitude_error(fr.c_bl[: m + 1], ref.c_bl[: m + 1]), axis=-1).max())
            dth = float(np.abs(fr.dtheta[:m] - ref.dtheta[:m]).max())
            dv = float(np.abs(fr.dv[:m] - ref.dv[:m]).max())
            key = f"{prefix}{integ}_{hz}hz"
            tf, ti = statistics.median(t_fl), statistics.median(t_id)
            steps = duration_s * hz / tf
            out.update({f"{key}_pos_err_m": pos, f"{key}_vel_err_mps": vel, f"{key}_att_err_rad": att,
                        f"{key}_dtheta_err_rad": dth, f"{key}_dv_err_mps": dv, f"{key}_flight_s": tf,
                        f"{key}_ideal_imu_s": ti,
                        f"{key}_steps_per_s": steps})
            mark = " " if whole_ns(hz) else "*"
            lines.append(f"{integ:>10} {hz:>5}{mark} {pos:10.3e} {vel:10.3e} {att:10.3e} {dth:10.3e} "
                         f"{dv:10.3e} {tf:9.3f} {ti:8.3f} {steps:10.3e}")
    if check_key in out:
        lines.append(f"index-grid path vs the render's path at {check_hz} Hz RK4: max relative difference "
                     f"{out[check_key]:.1e} (allowed {CHECK_REL:g})")
    return out, lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.sim", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="10-min render, 90-s accuracy table")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--repeats", type=int, default=3, help="render repeats (median), default 3")
    p.add_argument("--table-repeats", type=int, default=3, help="runs per table row (median), default 3")
    p.add_argument("--no-table", action="store_true", help="skip the speed/accuracy table")
    p.add_argument("--profile", action="store_true", help="cProfile one render (stderr)")
    p.add_argument("--earth-compare", action="store_true",
                   help="only: the render on the sphere and on WGS-84, repeats interleaved")
    a = p.parse_args(argv)
    if a.earth_compare:
        cmp = earth_compare(600.0 if a.quick else 3600.0, max(1, a.repeats))
        if a.json:
            print(json.dumps(cmp, sort_keys=True))
        else:
            for e in ("sphere", "wgs84"):
                print(f"{e:>6}: median {cmp[f'earth_{e}_render_wall_s']:.2f} s wall = "
                      f"{cmp[f'earth_{e}_render_x_realtime']:.0f}x real time, "
                      f"{cmp[f'earth_{e}_render_wall_over_baseline_ratio']:.1f} baseline runs")
            print(f"wgs84/sphere wall ratio {cmp['earth_wgs84_over_sphere_wall_ratio']:.3f}")
        return 0
    res = render_speed(600.0 if a.quick else 3600.0, max(1, a.repeats), a.profile)
    rss = (("10min", 600.0), ("30min", 1800.0)) if a.quick else (("1h", 3600.0), ("3h", 10800.0))
    for name, d in rss:
        res[f"peak_rss_{name}_mb"] = peak_rss_mb("car-loop", d)
    res["peak_rss_xc_mb"] = peak_rss_mb("cessna-cross-country", res["render_duration_s"])
    lines: list[str] = []
    if not a.no_table:
        tab, lines = accuracy_table(90.0 if a.quick else 300.0, repeats=max(1, a.table_repeats))
        res.update(tab)
    if a.json:
        print(json.dumps(res, sort_keys=True))
        return 0
    print(f"render cessna-cross-country {res['render_duration_s']:.0f} s: "
          f"median {res['render_wall_s']:.2f} s wall = {res['render_x_realtime']:.0f}x real time "
          f"({res['render_file_mb']:.1f} MB); CPU {res['render_cpu_s']:.2f} s = "
          f"{res['render_x_realtime_cpu']:.0f}x; {res['render_wall_over_baseline_ratio']:.1f} baseline runs "
          f"(baseline {res['baseline_wall_s'] * 1e3:.1f} ms); load average {res['load_average_1min']:.1f}; "
          "peak RSS " + ", ".join(f"{res[f'peak_rss_{n}_mb']:.0f} MB (car-loop {n})" for n, _ in rss)
          + f", {res['peak_rss_xc_mb']:.0f} MB (this render)")
    stages = sorted(((k[6:-2], v) for k, v in res.items()
                     if k.startswith("stage_") and not k.endswith("_cpu_s")), key=lambda kv: -kv[1])
    print(f"  {'stage':>14} {'wall_s':>7} {'cpu_s':>7}")
    for k, v in stages:
        print(f"  {k:>14} {v:7.3f} {res.get(f'stage_{k}_cpu_s', float('nan')):7.3f}")
    if lines:
        print("\nspeed/accuracy (Cessna, no turbulence):")
        print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
