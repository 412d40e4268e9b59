"""Benchmark: kinematic car scene → ideal IMU/GNSS, speed and S1 closure through the free INS.

    python -m bench.ideal_sensors [--quick] [--json]

Full: the built-in 1 h ``car-loop``; --quick: its first block only (≈ 15 min). Internal rates
400 Hz (frames aligned with the grid) and 600 Hz (dt = 1 666 667 ns, frames interpolated).
Times are medians of several runs on one thread (numba compiled before timing).
"""

from __future__ import annotations

import argparse

import numpy as np

from bench._timing import emit, median_time
from nav.frames import attitude_error
from nav.strapdown import InsState, run_free_ins
from sim.geodetic import geodetic
from sim.ideal_sensors import ideal_gnss, ideal_imu
from sim.kinematic import car_trajectory
from sim.scene import load_scene
from sim.speed_profile import CarRoute
from sim.vehicles.car import car_route_of


def car_loop() -> CarRoute:
    """The route of the built-in ``car-loop`` scene, as ``hilnav sim render car-loop`` drives it."""
    return car_route_of(load_scene("car-loop").scene)



def _closure(imu) -> tuple[float, float]:
    init = InsState(imu.lat[0], imu.lon[0], imu.h[0], imu.vel_enu[0], imu.c_imu_l[0])
    sol = run_free_ins(imu.dtheta, imu.dv, init, dt_ns=imu.frame_dt_ns, algorithm="two-sample")
    dv = float(np.abs(sol.v_enu - imu.vel_enu).max())
    da = float(np.linalg.norm(attitude_error(sol.c_bl, imu.c_imu_l), axis=1).max())
    return dv, da


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.ideal_sensors")
    ap.add_argument("--quick", action="store_true", help="one block of the loop, fewer repeats")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    route = car_loop()
    if args.quick:
        route = CarRoute(route.segments[:17], route.lat_rad, route.lon_rad, route.h_m, route.heading_rad)
    repeats = 3 if args.quick else 5
    # compile everything once
    warm = car_trajectory(CarRoute(route.segments[:3], route.lat_rad, route.lon_rad), dt_ns=10_000_000)
    _closure(ideal_imu(warm))
    ideal_gnss(warm)

    res: dict[str, float] = {}
    for name, dt_ns in (("400hz", 2_500_000), ("600hz", 1_666_667)):
        t_traj, tr = median_time(lambda d=dt_ns: car_trajectory(route, dt_ns=d), repeats)
        n = len(tr)
        t_geo, geo = median_time(lambda t=tr: geodetic(t), repeats)
        t_imu, imu = median_time(lambda t=tr, g=geo: ideal_imu(t, geo=g), repeats)
        t_gnss, _ = median_time(lambda t=tr, g=geo: ideal_gnss(t, rate_hz=10, geo=g), repeats)
        dv, da = _closure(imu)
        res[f"scene_duration_{name}_s"] = (n - 1) * dt_ns * 1e-9
        res[f"car_trajectory_{name}_samples_per_s"] = n / t_traj
        res[f"geodetic_{name}_samples_per_s"] = n / t_geo
        res[f"ideal_imu_{name}_samples_per_s"] = n / t_imu
        res[f"ideal_imu_with_geodetic_{name}_samples_per_s"] = n / (t_imu + t_geo)
        res[f"ideal_imu_{name}_s"] = t_imu
        res[f"ideal_gnss_10hz_{name}_s"] = t_gnss
        res[f"closure_dv_{name}_mps"] = dv
        res[f"closure_att_{name}_rad"] = da
    emit(res, args.json, 45, ".4g")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
