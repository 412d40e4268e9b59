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
    from pathlib import Path

    from nav.exceptions import HilnavError

    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise HilnavError(f"--out {args.out!r}: cannot create the output folder ({exc.strerror})") from None
    print("hilnav demo: strapdown core → render a Cessna 172P pattern with HG1700 errors → "
          "inspect the recording → navigate on its decoded wire bytes "
          "(identify and replay are not built yet)")
    for step in (step_strapdown, step_render, step_inspect, step_navigate):
        step(str(out))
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


DEMO_SCENE = "cessna-pattern"


def _recording(out: str) -> str:
    from pathlib import Path

    return str(Path(out) / f"{DEMO_SCENE}.mcap")


def step_render(out: str) -> None:
    """Render the built-in 20-min Cessna pattern with the hg1700-ag58 error model."""
    from sim.render import render_scene

    summary = render_scene(DEMO_SCENE, _recording(out))
    print("render: " + summary.one_line())


def step_inspect(out: str) -> None:
    """What `hilnav log info` sees in the recording: per-source counts and decoder counters."""
    from daq.log_info import recording_info

    info = recording_info(_recording(out))
    for name, src in info["sources"].items():
        dec = src.get("decoded", {})
        errs = {k: dec[k] for k in ("checksum_errors", "resyncs", "counter_gaps") if k in dec}
        count = src.get("pieces", src.get("frames"))
        print(f"inspect: source {name} [{src['kind']}]: {count} pieces over "
              f"{src['duration_s']:.1f} s, gaps {src['gaps']}, {errs or dec.get('by_type', '')}")


def step_navigate(out: str) -> None:
    """Free INS on the recording's decoded IMU bytes vs. its truth: the HG1700 errors' effect."""
    import numpy as np

    from daq.hg1700 import decode_buffer
    from daq.imu_profile import get_profile
    from daq.recording import RecordingReader
    from nav.frames import attitude_error, quat_to_dcm
    from nav.strapdown import InsState, run_free_ins

    rec = RecordingReader(_recording(out))
    profile = get_profile(rec.sources["imu"].settings["profile"])
    data, _, _ = rec.read_bytes("imu")
    frames, _ = decode_buffer(data, profile)
    inertial = frames.is_inertial
    dtheta = frames.to_body(frames.dtheta_rad[inertial])
    dv = frames.to_body(frames.dv_mps[inertial])
    truth = rec.read_truth("trajectory")  # 100 Hz: row k is the end of IMU frame k (row 0: start)
    ideal = rec.read_truth("ideal_imu")
    init = InsState(float(truth["lat_rad"][0]), float(truth["lon_rad"][0]), float(truth["h_m"][0]),
                    truth["vel_enu_mps"][0].copy(), quat_to_dcm(truth["q_bl"][0]))
    c_true = quat_to_dcm(truth["q_bl"])
    print("navigate: free INS (two-sample) from the true initial state, errors vs. truth:")
    for label, (th, vel) in (("ideal increments", (ideal["dtheta_rad"], ideal["dv_mps"])),
                             ("decoded wire bytes (HG1700 errors)", (dtheta, dv))):
        sol = run_free_ins(th, vel, init, dt_ns=10_000_000)
        n = len(sol.v_enu)
        dv_err = np.linalg.norm(sol.v_enu - truth["vel_enu_mps"][:n], axis=1)
        att = np.linalg.norm(attitude_error(sol.c_bl, c_true[:n]), axis=1)
        marks = [k for k in (6_000, 30_000, 60_000, n - 1) if k < n]
        cells = ", ".join(f"{k / 100 / 60:.0f} min {dv_err[k]:.3g} m/s" for k in marks)
        print(f"  {label}: |δv| {cells}; max attitude error {att.max():.2e} rad")
