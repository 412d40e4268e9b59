"""Benchmark of the simulator: render speed and the integrator speed/accuracy trade.

``python -m bench.sim [--quick] [--json] [--repeats N] [--no-table] [--profile]``.

1. **Render speed**, end to end to the MCAP file: the built-in ``cessna-cross-country`` scene
   (600 Hz HG1700 serial IMU with the hg1700-ag58 error model, 10 Hz GNSS as five NMEA
   sentences + UBX NAV-PVT, Dryden turbulence, truth channels), 1 h (``--quick``: 10 min),
   median of ``--repeats`` runs (default 3) after one warm-up render (numba compilation is
   cached, not counted). Reports ``render_x_realtime`` (scene seconds per wall second), the
   same per CPU second (``render_x_realtime_cpu``: the machine is shared, so the load average
   is reported too), the median wall and main-thread CPU time of each pipeline stage
   (``stage_<name>_s``, ``stage_<name>_cpu_s``), and peak RSS, each in a fresh process: of the
   ``car-loop`` scene rendered for 1 h and 3 h (``peak_rss_1h_mb``, ``peak_rss_3h_mb``; the route
   lasts 64 min, then the car stands; ``--quick``: 10 and 30 min, ``peak_rss_10min_mb``,
   ``peak_rss_30min_mb``) — the render is chunked, so they should be about equal — and of the
   cross-country render itself (``peak_rss_xc_mb``). The pair uses the car, which renders for
   any duration (it stands after its route); the 75-min cross-country flight would spend most of
   3 h braking on the runway (measured alike: ≈ 255 MB for 1 h and 3 h).
2. **Speed/accuracy table**: the Cessna pattern without turbulence (wind noise is drawn per
   internal step, so runs at different rates would see different gusts), first 300 s
   (``--quick``: 90 s: take-off roll, climb, turns), for each integrator (RK4, RK2, Euler) at
   100/200/400/500 Hz (600 Hz is not a whole number of ns per step, which sim.flight needs;
   500 Hz stands in — the table says so), against a 2 kHz RK4 reference: maximum position,
   velocity and attitude error of the trajectory at the 100 Hz frame boundaries, and maximum
   error of the ideal increments Δθ, Δv per 10 ms frame; with the wall time of the flight and
   of the ideal IMU stage. The pattern rows measure ground handling and the 100 Hz control
   steps (every integrator ~first order there); the **airborne** rows (``airborne_…`` keys) fly
   a 120 s trimmed cruise with a fixed small aileron (a gentle turn; no gear contact, no
   control steps, no wind), where RK4 ≫ RK2 ≫ Euler shows. ``--json`` prints ONE object with
   units in the keys.
3. ``--profile``: cProfile of one render (top functions by cumulative time) on stderr.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from nav.frames import attitude_error
from sim.render import render_scene, vehicle_trajectory
from sim.scene import Scene, load_scene, merge_edit

RATES_HZ = (100, 200, 400, 500)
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
        walls, cpus, stages, cpu_stages = [], [], [], []
        for _ in range(repeats):
            s = render_scene(loaded, path, duration_s=duration_s)
            walls.append(s.wall_s)
            cpus.append(s.cpu_s)
            stages.append(s.stage_s)
            cpu_stages.append(s.stage_cpu_s)
        size = path.stat().st_size
        if profile:
            import cProfile
            import pstats

            pr = cProfile.Profile()
            pr.enable()
            render_scene(loaded, path, duration_s=duration_s)
            pr.disable()
            pstats.Stats(pr, stream=sys.stderr).sort_stats("cumulative").print_stats(25)
    wall = statistics.median(walls)
    out["render_duration_s"] = duration_s
    out["render_wall_s"] = wall
    out["render_x_realtime"] = duration_s / wall
    out["render_cpu_s"] = statistics.median(cpus)
    out["render_x_realtime_cpu"] = duration_s / out["render_cpu_s"]
    out["load_average_1min"] = __import__("os").getloadavg()[0]
    out["render_file_mb"] = size / 1e6
    out["render_frames_per_s"] = s.frames.get("imu", 0) / wall
    for k in stages[0]:
        out[f"stage_{k}_s"] = statistics.median(st.get(k, 0.0) for st in stages)
    for k in cpu_stages[0]:
        out[f"stage_{k}_cpu_s"] = statistics.median(st.get(k, 0.0) for st in cpu_stages)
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


#: why the table has no 600 Hz row (printed with it)
NO_600_HZ = ("600 Hz is not a row: 1/600 s = 1 666 666.67 ns is not a whole number of ns, and sim.flight "
             "steps on an integer-ns grid (rate_hz must divide 1e9); 500 Hz stands in")
#: the airborne segment: trimmed at 100 KIAS, 1500 m, controls fixed with +0.002 rad aileron
#: (a gentle turn, bank → 16°, −21 m in 120 s): no gear contact, no control steps, no wind
AIRBORNE_S = 120.0


def _ideal(scene: Scene) -> tuple[Any, Any, float, float]:
    """(trajectory truth at frame boundaries, ideal IMU, flight wall s, ideal-IMU wall s)."""
    from sim.render import control_every

    t0 = time.perf_counter()
    traj = vehicle_trajectory(scene)
    t1 = time.perf_counter()
    return traj, *_imu_of(traj, control_every(scene)), t1 - t0  # type: ignore[return-value]


def _imu_of(traj: Any, every: int) -> tuple[Any, float]:
    """Ideal IMU of a flight trajectory (control-step breaks every ``every`` steps, as render)."""
    from nav.earth import SPHERE
    from sim.ideal_sensors import geodetic, ideal_imu

    t1 = time.perf_counter()
    geo = geodetic(traj, SPHERE)
    imu = ideal_imu(traj, earth=SPHERE, geo=geo, breaks=(every, 0) if every else None)
    return imu, time.perf_counter() - t1


def _airborne(integ: str, hz: int) -> tuple[Any, Any, float, float]:
    """The airborne-only segment at (integrator, rate): (trajectory, ideal IMU, flight s, ideal s)."""
    import dataclasses

    from nav.constants import DEG, KNOT
    from sim import flight
    from sim.aircraft import load_aircraft

    ac = load_aircraft("c172p")
    init = flight.state_from_trim(flight.trim(ac, 100 * KNOT, 1500.0), 1350.0)
    c = list(init.controls)
    c[2] += 0.002
    init = dataclasses.replace(init, controls=tuple(c))
    t0 = time.perf_counter()
    traj = flight.simulate_flight(ac, init, None, rate_hz=hz, integrator=integ, duration_s=AIRBORNE_S,
                                  origin=(55.75 * DEG, 37.62 * DEG, 150.0))
    t1 = time.perf_counter()
    imu, t_id = _imu_of(traj, 0)  # fixed controls: nothing jumps
    return traj, imu, t1 - t0, t_id


def accuracy_table(duration_s: float) -> tuple[dict[str, float], list[str]]:
    """Rows for the pattern (ground roll, take-off, autopilot turns: the 100 Hz control steps and
    gear contact make every integrator ~first order) and for the airborne-only segment (smooth:
    the integrators' own orders show)."""
    base = {"environment": {"wind": None}, "scene": {"duration_s": duration_s}}

    def pattern(integ: str, hz: int) -> tuple[Any, Any, float, float]:
        sc = _scene("cessna-pattern", {**base, "integration": {"rate_hz": hz, "integrator": integ}})
        return _ideal(sc)

    out: dict[str, float] = {}
    lines = [NO_600_HZ]
    for label, run, dur in (("pattern", pattern, duration_s), ("airborne", _airborne, AIRBORNE_S)):
        o, ls = _table(label, run, dur)
        out.update(o)
        lines += ls
    return out, lines


def _table(label: str, run: Any, duration_s: float) -> tuple[dict[str, float], list[str]]:
    _, ref, _, _ = run("rk4", REF_HZ)
    n_frames = int(duration_s * 100)
    out: dict[str, float] = {}
    prefix = "" if label == "pattern" else f"{label}_"
    lines = [f"\n{label} ({duration_s:g} s) vs {REF_HZ} Hz RK4:",
             f"{'integrator':>10} {'rate':>6} {'pos_m':>10} {'vel_mps':>10} {'att_rad':>10} "
             f"{'dtheta_rad':>10} {'dv_mps':>10} {'flight_s':>9} {'ideal_s':>8} {'steps/s':>10}"]
    for integ in INTEGRATORS:
        for hz in RATES_HZ:
            run(integ, hz) if (integ, hz) == (INTEGRATORS[0], RATES_HZ[0]) else None  # warm the JIT once
            _, imu, t_fl, t_id = run(integ, hz)
            m = min(n_frames, len(imu.dtheta), len(ref.dtheta))
            pos = np.abs((imu.lat[: m + 1] - ref.lat[: m + 1]) * 6_371_000.0).max()
            pos = max(pos, float(np.abs(imu.h[: m + 1] - ref.h[: m + 1]).max()))
            vel = float(np.abs(imu.vel_enu[: m + 1] - ref.vel_enu[: m + 1]).max())
            att = float(np.linalg.norm(attitude_error(imu.c_bl[: m + 1], ref.c_bl[: m + 1]), axis=-1).max())
            dth = float(np.abs(imu.dtheta[:m] - ref.dtheta[:m]).max())
            dv = float(np.abs(imu.dv[:m] - ref.dv[:m]).max())
            key = f"{prefix}{integ}_{hz}hz"
            steps = duration_s * hz / t_fl
            out.update({f"{key}_pos_err_m": float(pos), f"{key}_vel_err_mps": vel, f"{key}_att_err_rad": att,
                        f"{key}_dtheta_err_rad": dth, f"{key}_dv_err_mps": dv, f"{key}_flight_s": t_fl,
                        f"{key}_ideal_imu_s": t_id, f"{key}_steps_per_s": steps})
            lines.append(f"{integ:>10} {hz:>6} {pos:10.3e} {vel:10.3e} {att:10.3e} {dth:10.3e} {dv:10.3e} "
                         f"{t_fl:9.3f} {t_id:8.3f} {steps:10.3e}")
    return out, lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.sim", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="10-min render, 90-s accuracy table")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--repeats", type=int, default=3, help="render repeats (median), default 3")
    p.add_argument("--no-table", action="store_true", help="skip the speed/accuracy table")
    p.add_argument("--profile", action="store_true", help="cProfile one render (stderr)")
    a = p.parse_args(argv)
    res = render_speed(600.0 if a.quick else 3600.0, max(1, a.repeats), a.profile)
    rss = (("10min", 600.0), ("30min", 1800.0)) if a.quick else (("1h", 3600.0), ("3h", 10800.0))
    for name, d in rss:
        res[f"peak_rss_{name}_mb"] = peak_rss_mb("car-loop", d)
    res["peak_rss_xc_mb"] = peak_rss_mb("cessna-cross-country", res["render_duration_s"])
    lines: list[str] = []
    if not a.no_table:
        tab, lines = accuracy_table(90.0 if a.quick else 300.0)
        res.update(tab)
    if a.json:
        print(json.dumps(res, sort_keys=True))
        return 0
    print(f"render cessna-cross-country {res['render_duration_s']:.0f} s: "
          f"median {res['render_wall_s']:.2f} s wall = {res['render_x_realtime']:.0f}x real time "
          f"({res['render_file_mb']:.1f} MB); CPU {res['render_cpu_s']:.2f} s = "
          f"{res['render_x_realtime_cpu']:.0f}x; load average {res['load_average_1min']:.1f}; "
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
