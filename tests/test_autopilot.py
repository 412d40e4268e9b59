"""Autopilot laws, scripted pilot and stability at the extremes (sim.autopilot, sim.pilot)."""

from __future__ import annotations

import numpy as np
import pytest

from nav.constants import DEG, FT, G0, KNOT
from nav.exceptions import HilnavError
from nav.frames import dcm_to_euler
from sim.aircraft import load_aircraft
from sim.autopilot import gains_from_dict
from sim.flight import simulate_flight
from sim.pilot import QUANTITIES, compile_schedule, parse_schedule, pattern_flight
from sim.trim import on_runway, state_from_trim, trim
from sim.wind import WindModel

ALT = 3000 * FT


@pytest.fixture(scope="module")
def ac():
    return load_aircraft()


@pytest.fixture(scope="module")
def cruise_state(ac):
    return state_from_trim(trim(ac, 100 * KNOT, ALT), ALT)


def cruise(**kw) -> dict:
    d = dict(name="cruise", elevator="altitude", alt_ft=3000, throttle="ias", ias_kt=100, lateral="heading",
             heading_deg=0.0)  # fmt: skip
    d.update(kw)
    return d


def test_coordinated_turn_rate_matches_g_tan_phi_over_v(ac, cruise_state) -> None:
    tr = simulate_flight(ac, cruise_state, [cruise(lateral="bank", bank_deg=30)], duration_s=100, rate_hz=100)
    e = dcm_to_euler(tr.c_bl)
    ts = np.arange(len(tr)) * 0.01
    m = ts > 50
    rate = np.polyfit(ts[m], np.unwrap(e[m, 0]), 1)[0]
    v = np.linalg.norm(tr.vel_enu_mps[m], axis=1)
    pred = np.mean(G0 * np.tan(e[m, 2]) / v)
    assert rate == pytest.approx(pred, rel=0.01)
    assert np.mean(e[m, 2]) == pytest.approx(30 * DEG, abs=0.5 * DEG)  # the roll integral: no steady error
    # coordinated: the ball is centred (lateral specific force) and the altitude is held
    fx = np.einsum("ni,ni->n", tr.c_bl[m][:, :, 0], tr.acc_enu_mps2[m] + [0.0, 0.0, G0])
    assert np.max(np.abs(fx)) < 0.02
    assert np.max(np.abs(tr.extra["alt_msl_m"] - ALT)) < 5 * FT
    assert np.max(np.abs(tr.extra["ias_mps"][m] / KNOT - 100)) < 1.0


def test_heading_altitude_and_speed_capture(ac, cruise_state) -> None:
    sched = [cruise(heading_deg=90.0, alt_ft=3200, ias_kt=90, bank_max_deg=25)]
    tr = simulate_flight(ac, cruise_state, sched, duration_s=150, rate_hz=100)
    e = dcm_to_euler(tr.c_bl)
    hdg = np.degrees(e[:, 0])
    assert hdg[-1] == pytest.approx(90.0, abs=0.1)
    assert hdg.max() < 92.0  # no real overshoot
    assert np.max(np.abs(e[:, 2])) < 26 * DEG  # bank limit respected
    assert tr.extra["alt_msl_m"][-1] / FT == pytest.approx(3200, abs=2)
    assert tr.extra["alt_msl_m"].max() / FT < 3215
    assert tr.extra["ias_mps"][-1] / KNOT == pytest.approx(90, abs=0.5)
    # vertical-speed limit of the altitude hold (3 m/s)
    assert tr.vel_enu_mps[:, 2].max() < 3.0 + 0.3


def test_seed_laws_signs(ac, cruise_state) -> None:
    """Each law opposes its deviation: too high → δE nose-down; too fast → throttle back;
    right wing down → δA > 0 (right wing up)."""
    tr = simulate_flight(ac, cruise_state, [cruise(alt_ft=2900, ias_kt=95)], duration_s=2.0, rate_hz=100)
    de0 = trim(ac, 100 * KNOT, ALT).elevator
    assert tr.extra["elevator_rad"][50] > de0  # too high → nose-down elevator
    assert tr.extra["throttle"][50] < tr.extra["throttle"][0]  # too fast → less throttle
    sched = [cruise(lateral="bank", bank_deg=-20)]
    tr = simulate_flight(ac, cruise_state, sched, duration_s=1.0, rate_hz=100)
    assert tr.extra["aileron_rad"][20] > 0.0  # roll left commanded: right wing up
    assert dcm_to_euler(tr.c_bl[-1])[2] < -2 * DEG


def test_full_pattern_flight_from_brake_release_to_stop(ac) -> None:
    sched = pattern_flight(cruise_s=30.0)
    tr = simulate_flight(ac, on_runway(ac), sched, duration_s=1500.0, rate_hz=100)
    ph = tr.extra["phase"]
    assert list(np.unique(ph)) == list(range(len(sched)))
    assert np.all(np.diff(ph) >= 0)  # phases in order
    assert tr.extra["alt_msl_m"].max() / FT == pytest.approx(3000, abs=20)
    assert tr.extra["on_ground"][0] == 1 and tr.extra["on_ground"][-1] == 1
    assert np.hypot(*tr.vel_enu_mps[-1, :2]) <= 0.5 * KNOT
    assert len(tr) < 1500 * 100  # ended by the braking phase's condition
    cruise_m = ph == [s.name for s in sched].index("cruise")
    assert np.max(np.abs(tr.extra["alt_msl_m"][cruise_m] / FT - 3000)) < 10


@pytest.mark.parametrize(
    "case",
    ["10h_light_turbulence", "2khz", "60deg_bank", "severe_turbulence", "zero_wind"],
)
def test_stability_at_the_extremes(ac, cruise_state, case) -> None:
    if case == "10h_light_turbulence":
        # 10 h on autopilot at 50 Hz (≈ 3 s), stored at 1 Hz
        wind = WindModel(turbulence="dryden", dryden_intensity="light", mean_speed_mps=5.0,
                         mean_from_deg=200.0)  # fmt: skip
        tr = simulate_flight(ac, cruise_state, [cruise(heading_deg=30.0)], wind, duration_s=36_000.0,
                             rate_hz=50, store_every=50, seed=5)  # fmt: skip
        assert len(tr) == 36_001 and tr.dt_ns == 10**9
        # held within ±50 ft through every gust (IAS follows the gusts: u and the power to
        # hold altitude in downdrafts), and no drift: hourly means stay on the targets
        assert np.max(np.abs(tr.extra["alt_msl_m"] - ALT)) < 50 * FT
        hourly_alt = tr.extra["alt_msl_m"][:36_000].reshape(10, 3600).mean(axis=1)
        hourly_ias = tr.extra["ias_mps"][:36_000].reshape(10, 3600).mean(axis=1)
        assert np.max(np.abs(hourly_alt - ALT)) < 5 * FT
        assert np.max(np.abs(hourly_ias / KNOT - 100)) < 2.0
        assert np.std(tr.extra["ias_mps"]) / KNOT < 5.0
        assert np.std(tr.extra["wind_enu_mps"][:, 2]) == pytest.approx(5 * FT, rel=0.15)
        # one orthonormalisation pass per step keeps C orthonormal over 1.8 M steps
        e = np.einsum("nji,njk->nik", tr.c_bl, tr.c_bl) - np.eye(3)
        assert np.max(np.abs(e)) < 1e-12
    elif case == "2khz":
        tr = simulate_flight(ac, cruise_state, [cruise(heading_deg=60.0)], duration_s=20.0, rate_hz=2000)
        assert len(tr) == 40_001
        assert np.max(np.abs(tr.extra["alt_msl_m"] - ALT)) < 5 * FT
        e = np.einsum("nji,njk->nik", tr.c_bl, tr.c_bl) - np.eye(3)
        assert np.max(np.abs(e)) < 1e-12
    elif case == "60deg_bank":
        x0 = state_from_trim(trim(ac, 110 * KNOT, ALT), ALT)
        sched = [cruise(ias_kt=110, lateral="bank", bank_deg=60, until=["t_phase_s >= 15"]),
                 cruise(ias_kt=110, heading_deg=None)]  # fmt: skip
        tr = simulate_flight(ac, x0, sched, duration_s=60.0, rate_hz=200)
        e = dcm_to_euler(tr.c_bl)
        assert np.max(e[:, 2]) == pytest.approx(60 * DEG, abs=2 * DEG)
        load = np.linalg.norm(tr.acc_enu_mps2 + np.array([0, 0, G0]), axis=1) / G0
        assert 1.9 < load.max() < 2.3  # 1/cos 60° = 2 g
        assert np.max(np.abs(tr.extra["alt_msl_m"] - ALT)) < 30 * FT
        assert abs(e[-1, 2]) < 1 * DEG  # rolled out
    elif case == "severe_turbulence":
        wind = WindModel(turbulence="dryden", dryden_intensity="severe", mean_speed_mps=10.0,
                         mean_from_deg=30.0)  # fmt: skip
        x0 = state_from_trim(trim(ac, 100 * KNOT, 1000 * FT), 1000 * FT)
        tr = simulate_flight(ac, x0, [cruise(alt_ft=1000)], wind, duration_s=300.0, rate_hz=100, seed=9)
        assert np.max(np.abs(tr.extra["alt_msl_m"] / FT - 1000)) < 80
        assert np.std(tr.extra["wind_enu_mps"][:, 2]) == pytest.approx(0.1 * 45 * KNOT, rel=0.2)
        assert np.std(tr.extra["ias_mps"]) > 1.0  # it really was rough
    else:
        a = simulate_flight(ac, cruise_state, [cruise(heading_deg=45)], None, duration_s=30.0, rate_hz=100)
        b = simulate_flight(ac, cruise_state, [cruise(heading_deg=45)], WindModel(), duration_s=30.0,
                            rate_hz=100, seed=3)  # fmt: skip
        np.testing.assert_array_equal(b.extra["wind_enu_mps"], 0.0)
        np.testing.assert_array_equal(a.pos_enu_m, b.pos_enu_m)
        np.testing.assert_array_equal(a.c_bl, b.c_bl)
    for arr in (tr.pos_enu_m, tr.vel_enu_mps, tr.acc_enu_mps2, tr.omega_bl_b) if case != "zero_wind" else ():
        assert np.all(np.isfinite(arr))


def test_wind_realisation_depends_only_on_its_seed(ac, cruise_state) -> None:
    wind = WindModel(turbulence="dryden", dryden_intensity="moderate")
    a = simulate_flight(ac, cruise_state, [cruise()], wind, duration_s=20.0, rate_hz=100, seed=1)
    b = simulate_flight(ac, cruise_state, [cruise()], wind, duration_s=20.0, rate_hz=100, seed=1)
    c = simulate_flight(ac, cruise_state, [cruise()], wind, duration_s=20.0, rate_hz=100, seed=2)
    np.testing.assert_array_equal(a.pos_enu_m, b.pos_enu_m)
    assert np.max(np.abs(a.extra["wind_enu_mps"] - c.extra["wind_enu_mps"])) > 0.1


def test_schedule_parsing_and_errors() -> None:
    _, cq, cop, cv = compile_schedule([cruise(until=["ias_kt >= 55", {"quantity": "alt_ft", "op": "<=",
                                                                       "value": 100}])])  # fmt: skip
    assert cq[0, 0] == QUANTITIES.index("ias_kt") and cv[0, 0] == pytest.approx(55 * KNOT)
    assert cq[0, 1] == QUANTITIES.index("alt_ft") and cop[0, 1] == 1 and cv[0, 1] == pytest.approx(100 * FT)
    assert cq[0, 2] == -1
    assert len(parse_schedule(pattern_flight())) == 12
    bad = [
        ([cruise(elevator="autoland")], "elevator 'autoland'"),
        ([cruise(until=["speed >= 3"])], "unknown quantity 'speed'"),
        ([cruise(until=["ias_kt > 3"])], "unknown operator"),
        ([cruise(until=["ias_kt >="])], "QUANTITY OP VALUE"),
        ([cruise(throttle=1.5)], "throttle 1.5 outside"),
        ([cruise(brake=2.0)], r"brake = 2.0 outside \[0.0, 1.0\]"),
        ([cruise(flaps=10)], "unknown key"),
        ([], "non-empty"),
    ]
    for sched, msg in bad:
        with pytest.raises(HilnavError, match=msg):
            compile_schedule(sched)
    with pytest.raises(HilnavError, match=r"pilot phase 1 \('b'\)"):
        compile_schedule([cruise(name="a"), cruise(name="b", lateral="spiral")])
    with pytest.raises(HilnavError, match=r"autopilot\.k_q"):
        gains_from_dict({"k_q": -1.0})


def test_flown_path_independent_of_internal_rate(ac, cruise_state) -> None:
    """The autopilot runs at 100 Hz whatever the internal rate: 200 vs 800 Hz differ only by
    the (tiny) integration error."""
    sched = [cruise(heading_deg=60.0, alt_ft=3100)]
    a = simulate_flight(ac, cruise_state, sched, duration_s=30.0, rate_hz=200)
    b = simulate_flight(ac, cruise_state, sched, duration_s=30.0, rate_hz=800)
    np.testing.assert_array_equal(a.t_ns, b.t_ns[::4])
    assert np.max(np.abs(a.pos_enu_m - b.pos_enu_m[::4])) < 1e-3
    assert np.max(np.abs(a.extra["elevator_rad"] - b.extra["elevator_rad"][::4])) < 1e-5  # 0.0006°
    assert np.ptp(a.pos_enu_m[:, 2]) > 20.0  # it climbed and turned meanwhile
