"""bench.sim's speed/accuracy table: the 600 Hz rows (index-grid path) and its check against the
render's ns-grid path. A few seconds of scene each (the bench runs 90–300 s)."""

from __future__ import annotations

import numpy as np
import pytest

from bench import sim as bench_sim
from bench._timing import baseline_run
from nav.exceptions import HilnavError
from sim.geodetic import geodetic

SUFFIXES = ("pos_err_m", "vel_err_mps", "att_err_rad", "dtheta_err_rad", "dv_err_mps", "flight_s",
            "ideal_imu_s", "steps_per_s")
ERRORS = SUFFIXES[:5]


@pytest.fixture(scope="module")
def table() -> dict[str, float]:
    out, lines = bench_sim.accuracy_table(4.0, airborne_s=4.0, rates_hz=(100, 600), integrators=("rk4",),
                                          check_hz=None, repeats=1)
    assert any(" 600*" in line for line in lines)  # the 600 Hz rows are printed, marked index-grid
    return out


def test_600hz_rows_have_every_key_and_beat_100hz(table: dict[str, float]) -> None:
    for prefix in ("", "airborne_"):
        for hz in (100, 600):
            for s in SUFFIXES:
                v = table[f"{prefix}rk4_{hz}hz_{s}"]
                assert np.isfinite(v) and v >= 0, (prefix, hz, s, v)
        for s in ERRORS:  # RK4 at 600 Hz is closer to the 2 kHz reference than at 100 Hz
            e6, e1 = table[f"{prefix}rk4_600hz_{s}"], table[f"{prefix}rk4_100hz_{s}"]
            assert 0 < e6 < e1, (prefix, s, e6, e1)
    # airborne (smooth, no control steps): RK4's Δθ error falls ~ dt⁴ from 100 to 600 Hz (6⁴ ≈ 1296)
    assert table["airborne_rk4_100hz_dtheta_err_rad"] / table["airborne_rk4_600hz_dtheta_err_rad"] > 300
    assert table["table_baseline_wall_s"] > 0 and table["table_repeats_count"] == 1
    flights = [v for k, v in table.items() if k.endswith("hz_flight_s")]
    assert len(flights) == 4  # 2 rates × 2 segments: the reference and the warm-up are not rows
    assert table["table_flight_total_s"] == pytest.approx(sum(flights))
    assert table["table_flight_over_baseline_ratio"] > 0


@pytest.mark.parametrize("label", ["pattern", "airborne"])
def test_index_grid_path_reproduces_the_render_path(label: str) -> None:
    """At 200 Hz (whole ns) the index-grid path (every-step FlightRun, kernels on a step grid)
    gives the render's numbers: the same flight bits, the increments to rounding."""
    ns, _, _ = bench_sim.row(label, "rk4", 200, 3.0, index=False)
    ix, _, _ = bench_sim.row(label, "rk4", 200, 3.0, index=True)
    assert len(ix.dtheta) == len(ns.dtheta) >= 300  # the pattern adds render's 4-step margin
    for name in ("pos_enu", "h", "vel_enu", "c_bl"):
        assert np.array_equal(getattr(ix, name), getattr(ns, name)), name
    assert bench_sim.rel_diff(ix, ns) <= 1e-12
    assert np.abs(ns.dtheta).max() > 0 and np.abs(ns.dv).max() > 1e-3  # not trivially equal zeros


def test_every_step_flies_the_stored_steps_and_refuses_misuse() -> None:
    steps = bench_sim.every_step(bench_sim._airborne_run("rk2", 600, 6), 601)
    stored = bench_sim._airborne_run("rk2", 600, 6).advance(101)
    bench_sim._check_stride(steps, stored, 6)  # raises if any of the 101 samples differs
    assert not np.array_equal(steps.pos_enu_m[1], steps.pos_enu_m[0])  # really one sample per step
    with pytest.raises(TypeError):  # dt_ns is unusable (None): a ns-grid consumer must not run
        geodetic(steps)
    with pytest.raises(HilnavError, match="advanced"):
        run = bench_sim._airborne_run("rk2", 600, 6)
        run.advance(2)
        bench_sim.every_step(run, 10)
    with pytest.raises(HilnavError, match="every 6 steps"):
        shifted = bench_sim._airborne_run("rk2", 600, 6).advance(102)
        shifted.pos_enu_m = shifted.pos_enu_m[1:]
        bench_sim._check_stride(steps, shifted, 6)


def test_baseline_run_times_a_fixed_workload() -> None:
    wall, cpu = baseline_run()
    assert 0 < wall < 5 and 0 < cpu < 5
