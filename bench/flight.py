"""Benchmark: the C172P 6-DOF kernel (sim.flight) — steps/s per integrator and a 1 h flight.

    python -m bench.flight [--quick] [--json]

A cruise on autopilot (altitude, IAS and heading hold, controls at 100 Hz) at 3000 ft,
100 KIAS. Reports medians over several runs of the CPU time (the steadier figure on a shared
machine) and the wall time: RK4/RK2/Euler steps per second at 500 Hz with every step stored
(the Trajectory contract) and with storage every 100th step (kernel only), the x-real-time
factor of a 1 h flight at 500 Hz RK4, and the same with light Dryden turbulence; the CPU
seconds of a 1 h flight (every step stored) at 400 Hz and 200 Hz, and at 400 Hz flown as a
FlightRun in 10 s pieces (as a chunked render does).

Numba cache caveat (see sim/flight.py): after editing kernel code in sim.aircraft/autopilot/
pilot/wind/atmosphere, delete sim/__pycache__/flight.*.nbi|nbc before timing.
"""

from __future__ import annotations

import argparse
import json

from bench._timing import median_cpu_wall as _time
from nav.constants import FT, KNOT
from sim.aircraft import load_aircraft
from sim.flight import FlightRun, simulate_flight
from sim.trim import state_from_trim, trim
from sim.wind import WindModel

RATE_HZ = 500


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10 min flights, 3 runs")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args()
    span = 600.0 if a.quick else 3600.0
    runs = 3 if a.quick else 5
    ac = load_aircraft()
    alt = 3000 * FT
    x0 = state_from_trim(trim(ac, 100 * KNOT, alt), alt)
    sched = [dict(name="cruise", elevator="altitude", alt_ft=3000, throttle="ias", ias_kt=100,
                  lateral="heading", heading_deg=30.0)]  # fmt: skip
    simulate_flight(ac, x0, sched, WindModel(turbulence="dryden"), duration_s=1.0, rate_hz=RATE_HZ)  # warm-up
    n = round(span * RATE_HZ)
    out: dict[str, float] = {"rate_hz": RATE_HZ, "span_s": span}
    for integ in ("rk4", "rk2", "euler"):
        for se, tag in ((1, "stored"), (100, "kernel")):
            cpu, wall = _time(
                lambda integ=integ, se=se: simulate_flight(ac, x0, sched, duration_s=span, rate_hz=RATE_HZ,
                                                            integrator=integ, store_every=se),
                runs,
            )  # fmt: skip
            out[f"{integ}_{tag}_steps_per_s"] = round(n / cpu)
            out[f"{integ}_{tag}_wall_steps_per_s"] = round(n / wall)
    cpu, wall = _time(lambda: simulate_flight(ac, x0, sched, duration_s=span, rate_hz=RATE_HZ), runs)
    out["flight_1h_cpu_s"] = round(cpu * 3600 / span, 3)
    out["flight_x_realtime"] = round(span / cpu)
    wind = WindModel(turbulence="dryden", dryden_intensity="light", mean_speed_mps=5.0)
    cpu, wall = _time(lambda: simulate_flight(ac, x0, sched, wind, duration_s=span, rate_hz=RATE_HZ), runs)
    out["flight_turbulence_x_realtime"] = round(span / cpu)
    for rate in (400, 200):
        cpu, _ = _time(lambda rate=rate: simulate_flight(ac, x0, sched, duration_s=span, rate_hz=rate), runs)
        out[f"flight_1h_{rate}hz_cpu_s"] = round(cpu * 3600 / span, 3)

    def chunked() -> None:
        run = FlightRun(ac, x0, sched, rate_hz=400)
        for _ in range(round(span / 10)):
            run.advance(4000)

    cpu, _ = _time(chunked, runs)
    out["flightrun_10s_pieces_1h_400hz_cpu_s"] = round(cpu * 3600 / span, 3)
    if a.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:36s} {v:>14,}" if isinstance(v, int) else f"{k:36s} {v:>14}")


if __name__ == "__main__":
    main()
