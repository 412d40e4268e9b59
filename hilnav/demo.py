"""`hilnav demo`: the main job on embedded defaults.

Until the replay daemon exists it runs the most complete chain that works and says
which steps it ran. Each step is a function here; the README describes the chain.
"""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the main job on embedded defaults")
    p.add_argument("--out", default="out", help="output folder (default: ./out)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run every step that exists so far, in pipeline order; print what each showed."""
    steps = [step_strapdown]
    for step in steps:
        step(args.out)
    return 0


def step_strapdown(out: str) -> None:
    """Free strapdown INS on an analytic flight: ideal closure (S1) and the Schuler response (S3)."""
    import math
    import time

    import numpy as np
    from scipy.optimize import curve_fit

    from nav.constants import DEG, DEG_PER_H, NS_PER_S
    from nav.earth import Earth
    from nav.frames import attitude_error
    from nav.motion import ClimbingTurn, Stationary, reference
    from nav.strapdown import run_free_ins

    t_start = time.perf_counter()
    dt_ns = NS_PER_S // 100
    ref = reference(ClimbingTurn(lat0=45.0 * DEG), 60_000, dt_ns, order=4, truth_every=100)
    sol = run_free_ins(ref.dtheta, ref.dv, ref.init, dt_ns=dt_ns, decimate=100)
    dv = np.abs(sol.v_enu - ref.v_enu).max()
    da = np.linalg.norm(attitude_error(sol.c_bl, ref.c_bl), axis=-1).max()
    print(f"strapdown S1: 10 min climbing 3°/s turn at 45°N, 100 Hz, two-sample/quaternion: "
          f"max |δv| {dv:.2e} m/s (< 1e-3), max attitude error {da:.2e} rad (< 1e-6)")

    # S3: a static IMU on a non-rotating sphere with a sensor bias; fit the Schuler response of V_N
    earth = Earth(rate_radps=0.0)
    still = reference(Stationary(lat0=45.0 * DEG), 1, NS_PER_S // 10, earth=earth)
    n = 63_000  # 1.75 h at 10 Hz
    results = []
    for name, gyro, accel, model in (
        ("1 °/h east gyro", [DEG_PER_H, 0.0, 0.0], [0.0, 0.0, 0.0], lambda t, a, w: -a * (1 - np.cos(w * t))),
        ("0.003 m/s² north accel", [0.0, 0.0, 0.0], [0.0, 0.003, 0.0], lambda t, a, w: a * np.sin(w * t)),
    ):
        th = np.tile(still.dtheta[0] + np.asarray(gyro) * 0.1, (n, 1))
        dvel = np.tile(still.dv[0] + np.asarray(accel) * 0.1, (n, 1))
        s = run_free_ins(th, dvel, still.init, dt_ns=NS_PER_S // 10, earth=earth, decimate=10)
        (amp, w), _ = curve_fit(model, s.t_ns / NS_PER_S, s.v_enu[:, 1], p0=(10.0, 1.2e-3))
        results.append(f"{name}: amplitude {amp:.2f} m/s, period {2 * math.pi / w / 60:.1f} min")
    print("strapdown S3 Schuler: " + "; ".join(results) + " (expected 30.9 m/s and 2.42 m/s, 84.4 min)")
    print(f"strapdown: done in {time.perf_counter() - t_start:.1f} s")
