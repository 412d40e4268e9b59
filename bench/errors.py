"""Benchmark: error synthesis for 1 h of 600 Hz + 100 Hz IMU streams, six axes, all terms on.

    python -m bench.errors [--quick] [--json]

Model: built-in ``hg1700-ag58-aircraft`` (wave model, ARW/VRW, biases, scale factor,
non-orthogonality, misalignment, g-sensitivity, saturation, quantisation with carry) plus
gyro/accel bias instability (Gauss–Markov) and rate/acceleration random walk. Reports the
median over several runs (target: synthesis_s ≤ 0.3 s for 1 h) of wall and CPU time: one call
with the gyro/accel triads in one thread (the default) and in two (``threads=2``), and the same
hour through ``ImuErrorStream`` in 60 s chunks (as ``sim/render.py`` renders). For scale, the CPU
time of the six 600 Hz white-noise streams' standard-normal draws with the compiled stream
generator (``white_noise_draws_cpu_s``, the floor) and with numpy's ``standard_normal``, and
the CPU time of a model with only a fast Gauss–Markov term (τ = 50 ms: at 600 Hz with its exact
integral, 4 draws per sample) on all six axes (``fast_gm_model_cpu_s``). On a shared machine
the CPU times are the steadier figures.

Every ``*_s`` time is **per 1 h of data** except ``measured_duration_s`` and
``synthesis_measured_s`` (the raw wall time of the data measured): ``--quick`` measures 10 min
and scales by 6.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bench._timing import emit
from sim.errors.model_file import error_model_from_dict, error_model_to_dict, load_error_model
from sim.errors.streams import Stream
from sim.errors.synthesis import ImuErrorStream, synthesize_imu


def all_terms_model():
    d = error_model_to_dict(load_error_model("hg1700-ag58-aircraft"))
    d["gyro"]["bias_instability"] = {"sigma_deg_per_h": 0.05, "tau_cor_s": 3600.0}
    d["gyro"]["rate_random_walk"] = {"rrw_deg_per_h_per_sqrt_h": 0.01}
    d["accel"]["bias_instability"] = {"sigma_mps2": 1e-4, "tau_cor_s": 1000.0}
    d["accel"]["random_walk"] = {"rw_m_per_s2_per_sqrt_s": 1e-6}
    return error_model_from_dict(d, "bench model")


def ideal(duration_s: float, sub: int = 6):
    n = round(duration_s * 100)
    dt_hi = 0.01 / sub
    t = (np.arange(n * sub) + 0.5) * dt_hi
    rate = np.column_stack([0.3 * np.sin(0.7 * t), 0.2 * np.cos(0.3 * t), 0.1 + 0.05 * np.sin(t)])
    acc = np.column_stack([0.5 * np.sin(0.2 * t), 2.0 * np.cos(0.1 * t), 9.81 + 0.3 * np.sin(0.5 * t)])
    return rate.reshape(n, sub, 3).sum(1) * dt_hi, acc.reshape(n, sub, 3).sum(1) * dt_hi, rate, acc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10 min of data, 3 runs (times still per hour)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args()
    duration = 600.0 if a.quick else 3600.0
    runs = 3 if a.quick else 5
    model = all_terms_model()
    dth, dv, rate, acc = ideal(duration)
    synthesize_imu(model, dth[:100], dv[:100], rate[:600], acc[:600], seed=0)  # numba cache warm-up
    fast = error_model_from_dict(
        {
            "gyro": {"bias_instability": {"sigma_deg_per_h": 1.0, "tau_cor_s": 0.05}},
            "accel": {"bias_instability": {"sigma_mps2": 1e-4, "tau_cor_s": 0.05}},
        },
        "bench fast-GM model",
    )
    synthesize_imu(fast, dth[:100], dv[:100], rate[:600], acc[:600], seed=0)
    wall, cpu, wall2, cpu2, wallc, cpuc, draws, np_draws, fgm = [], [], [], [], [], [], [], [], []
    chunk = 6000  # frames: 60 s
    for k in range(runs):
        for th, w, c in ((1, wall, cpu), (2, wall2, cpu2)):
            t0, c0 = time.perf_counter(), time.process_time()
            out = synthesize_imu(model, dth, dv, rate, acc, seed=k, threads=th)
            w.append(time.perf_counter() - t0)
            c.append(time.process_time() - c0)
        t0, c0 = time.perf_counter(), time.process_time()
        s = ImuErrorStream(model, seed=k)
        for f0 in range(0, len(dth), chunk):
            f1 = min(f0 + chunk, len(dth))
            s.apply(dth[f0:f1], dv[f0:f1], rate[6 * f0 : 6 * f1], acc[6 * f0 : 6 * f1], first_frame=f0)
        wallc.append(time.perf_counter() - t0)
        cpuc.append(time.process_time() - c0)
        buf = np.empty(len(rate))
        t0 = time.process_time()
        for i in range(6):
            Stream(k, f"bench/{i}").normals(len(rate), out=buf)
        draws.append(time.process_time() - t0)
        rng = np.random.default_rng(k)
        t0 = time.process_time()
        for _ in range(6):
            rng.standard_normal(len(rate), out=buf)
        np_draws.append(time.process_time() - t0)
        t0 = time.process_time()
        synthesize_imu(fast, dth, dv, rate, acc, seed=k)
        fgm.append(time.process_time() - t0)
    med = float(np.median(wall))
    per_h = 3600.0 / duration  # every time below is per hour of data

    def hour(x: list[float]) -> float:
        return float(np.median(x)) * per_h

    res = {
        "measured_duration_s": duration,
        "runs_count": runs,
        "synthesis_s": med * per_h,
        "synthesis_measured_s": med,
        "synthesis_cpu_s": hour(cpu),
        "synthesis_2threads_s": hour(wall2),
        "synthesis_2threads_cpu_s": hour(cpu2),
        "synthesis_60s_chunks_s": hour(wallc),
        "synthesis_60s_chunks_cpu_s": hour(cpuc),
        "synthesis_x_realtime": duration / med,
        "white_noise_draws_cpu_s": hour(draws),
        "numpy_white_noise_draws_cpu_s": hour(np_draws),
        "fast_gm_model_cpu_s": hour(fgm),
        "measured_samples_600hz": len(rate),
        "truth_channels_count": len(out.truth),
    }
    emit(res, a.json, 24)


if __name__ == "__main__":
    main()
