"""Benchmark of the free strapdown INS: accuracy and cost of each algorithm and attitude form.

``python -m bench.strapdown [--quick] [--json]``. Motion: coning (1°, 1 Hz) + sculling (1° roll,
1 m/s², 5 Hz) at rest at 45°N on the rotating sphere, exact increments from nav.motion, at
50/100/200/400 Hz for 1 h (``--quick``: 10 min). For each variant: attitude error (rad) and
velocity error (m/s) at the end, and the cost as IMU steps per second of ``run_free_ins``
(single thread, input validation included, median of ≥ 3 runs; ``--quick``: 3, else 5).
``--json`` prints one object: ``<alg>_<att>_<rate>hz_{steps_per_s,att_err_rad,vel_err_mps}``
plus the headlines ``two_sample_steps_per_s`` and ``first_order_steps_per_s`` (the default
quaternion form at 100 Hz, the seed's IMU rate) and ``two_sample_100hz_x_realtime``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from nav.constants import DEG, NS_PER_S
from nav.frames import attitude_error
from nav.motion import coning_sculling, reference
from nav.strapdown import run_free_ins

RATES_HZ = (50, 100, 200, 400)
VARIANTS = (("first-order", "quaternion"), ("first-order", "dcm"), ("two-sample", "quaternion"),
            ("two-sample", "dcm"))


def run(seconds: int, repeats: int) -> dict[str, float]:
    out: dict[str, float] = {}
    motion = coning_sculling(lat0=45.0 * DEG)
    for hz in RATES_HZ:
        dt_ns = NS_PER_S // hz
        n = seconds * hz
        ref = reference(motion, n, dt_ns, truth_every=n)
        for alg, att in VARIANTS:
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                sol = run_free_ins(ref.dtheta, ref.dv, ref.init, dt_ns=dt_ns, algorithm=alg, attitude=att,
                                   decimate=n)
                times.append(time.perf_counter() - t0)
            key = f"{alg.replace('-', '_')}_{att}_{hz}hz"
            out[f"{key}_steps_per_s"] = n / statistics.median(times)
            out[f"{key}_att_err_rad"] = float(np.linalg.norm(attitude_error(sol.c_bl[-1], ref.c_bl[-1])))
            out[f"{key}_vel_err_mps"] = float(np.linalg.norm(sol.v_enu[-1] - ref.v_enu[-1]))
    for alg in ("two_sample", "first_order"):
        out[f"{alg}_steps_per_s"] = out[f"{alg}_quaternion_100hz_steps_per_s"]
    out["two_sample_100hz_x_realtime"] = out["two_sample_steps_per_s"] / 100.0
    out["duration_s"] = float(seconds)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.strapdown", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="10 min of motion, 3 repeats")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    seconds, repeats = (600, 3) if args.quick else (3600, 5)
    # compile (or load the numba cache) outside the timing
    warm = reference(coning_sculling(), 10, NS_PER_S // 100)
    for alg, att in VARIANTS:
        run_free_ins(warm.dtheta, warm.dv, warm.init, dt_ns=NS_PER_S // 100, algorithm=alg, attitude=att)
    res = run(seconds, repeats)
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"free INS on coning + sculling, {seconds} s, median of {repeats} runs (single thread)")
    cols = ("steps/s", "att err rad", "vel err m/s")
    print(f"{'algorithm':12} {'attitude':10} {'rate':>6} " + " ".join(f"{c:>12}" for c in cols))
    for alg, att in VARIANTS:
        for hz in RATES_HZ:
            k = f"{alg.replace('-', '_')}_{att}_{hz}hz"
            vals = (res[k + "_steps_per_s"], res[k + "_att_err_rad"], res[k + "_vel_err_mps"])
            print(f"{alg:12} {att:10} {hz:>4}Hz " + " ".join(f"{v:12.3e}" for v in vals))
    print(f"headline (quaternion, 100 Hz): two-sample {res['two_sample_steps_per_s']:.3e} steps/s = "
          f"{res['two_sample_100hz_x_realtime']:.0f}x real time (target 2e6 steps/s); "
          f"first-order {res['first_order_steps_per_s']:.3e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
