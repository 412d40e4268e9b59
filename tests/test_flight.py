"""C172P 6-DOF flight: aircraft data, trim, modes, gear, integrators and the Trajectory contract."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import curve_fit

from nav.constants import DEG, FT, G0, KNOT
from nav.exceptions import HilnavError
from nav.frames import dcm_to_euler, dcm_to_rotvec, euler_to_dcm
from sim.aircraft import aircraft_from_dict, load_aircraft
from sim.flight import (
    FlightRun,
    InitialState,
    longitudinal_modes,
    on_runway,
    simulate_flight,
    state_from_trim,
    trim,
)

FPM = FT / 60.0
MTOW_KG = 2400 * 0.45359237


@pytest.fixture(scope="module")
def ac():
    return load_aircraft()


# ---------------------------------------------------------------- aircraft data


def test_aircraft_file_loads_and_bad_values_name_the_key(ac, tmp_path) -> None:
    assert ac.name == "Cessna 172P"
    assert ac.geometry.span_m == pytest.approx(35.8 * FT, rel=1e-3)
    assert len(ac.gear.wheels) == 3
    data = ac.model_dump()
    data["geometry"]["span_m"] = -1.0
    with pytest.raises(HilnavError, match=r"x\.toml: key 'geometry\.span_m'"):
        aircraft_from_dict(data, "x.toml")
    data = ac.model_dump()
    data["aero"]["pitch"]["cmq"] = 1.0
    with pytest.raises(HilnavError, match=r"aero\.pitch\.cmq"):
        aircraft_from_dict(data, "x.toml")
    with pytest.raises(HilnavError, match="not found"):
        load_aircraft(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(HilnavError, match="not valid TOML"):
        load_aircraft(bad)
    # another aircraft is another file: a heavier copy flies (trims) with more α
    heavy = ac.with_mass(MTOW_KG)
    assert trim(heavy, 90 * KNOT, 914.4).alpha > trim(ac, 90 * KNOT, 914.4).alpha


# ---------------------------------------------------------------- trim, climb, modes


def test_trim_table_straight_and_level_3000ft(ac) -> None:
    table = {k: trim(ac, k * KNOT, 3000 * FT) for k in (60, 70, 80, 90, 100, 110, 115)}
    alphas = [t.alpha for t in table.values()]
    elev = [t.elevator for t in table.values()]
    assert all(np.diff(alphas) < 0)  # faster → less α
    assert all(np.diff(elev) > 0)  # faster → less nose-up (negative) elevator
    t100 = table[100]
    assert 1.0 * DEG < t100.alpha < 4.0 * DEG
    assert 0.55 < t100.throttle < 0.80
    assert t100.pitch == pytest.approx(t100.alpha, abs=1e-12)  # level: pitch = α
    assert t100.tas / KNOT == pytest.approx(104.5, abs=0.5)
    assert all(0 < t.throttle < 1 and t.residual < 1e-8 for t in table.values())
    # the trim is an equilibrium of the integrated dynamics: 20 s open loop, nothing moves
    tr = simulate_flight(ac, state_from_trim(t100, 900.0), None, duration_s=20.0, rate_hz=100,
                         origin=(0.0, 0.0, 3000 * FT - 900.0))  # fmt: skip
    assert np.ptp(tr.pos_enu_m[:, 2]) < 1e-6
    assert np.ptp(np.linalg.norm(tr.vel_enu_mps, axis=1)) < 1e-7
    with pytest.raises(HilnavError, match="no steady flight"):
        trim(ac, 140 * KNOT, 3000 * FT)  # beyond full power


def test_full_throttle_climb_at_vy_sea_level(ac) -> None:
    t = trim(ac, 74 * KNOT, 0.0, throttle=1.0)
    assert 600 < t.climb_rate / FPM < 800
    # flown: speed on pitch at 74 KIAS and full throttle from 500 ft; vs settles on the trim
    sched = [dict(name="climb", elevator="ias", ias_kt=74, throttle=1.0, lateral="wings_level")]
    tr = simulate_flight(ac, state_from_trim(t, 150.0), sched, duration_s=60.0, rate_hz=100)
    vs = tr.vel_enu_mps[-2000:, 2]
    ias = tr.extra["ias_mps"][-2000:]
    t_here = trim(ac, 74 * KNOT, float(np.mean(tr.pos_enu_m[-2000:, 2])), throttle=1.0)  # ~1000 ft
    assert np.mean(vs) == pytest.approx(t_here.climb_rate, rel=0.02)
    assert 600 < np.mean(vs) / FPM < t.climb_rate / FPM
    assert np.max(np.abs(ias / KNOT - 74)) < 0.5


def _damped(t, a, zeta, wn, phi, c0, c1):
    wd = wn * math.sqrt(max(1 - zeta**2, 1e-9))
    return a * np.exp(-zeta * wn * t) * np.cos(wd * t + phi) + c0 + c1 * t


def test_elevator_doublet_short_period_and_phugoid(ac) -> None:
    t90 = trim(ac, 90 * KNOT, 3000 * FT)
    sp, ph = longitudinal_modes(ac, t90)
    assert 1.0 < sp.period_s < 3.0 and 0.3 < sp.damping < 0.8
    assert 20.0 < ph.period_s < 40.0 and ph.damping < 0.2
    de0 = t90.elevator / DEG
    thr = t90.throttle
    common = dict(elevator="fixed", throttle=thr, lateral="wings_level")
    sched = [
        dict(name="trim", elevator_deg=de0, until=["t_phase_s >= 1"], **common),
        dict(name="up", elevator_deg=de0 - 2.0, until=["t_phase_s >= 0.5"], **common),
        dict(name="down", elevator_deg=de0 + 2.0, until=["t_phase_s >= 0.5"], **common),
        dict(name="free", elevator_deg=de0, **common),
    ]
    tr = simulate_flight(ac, state_from_trim(t90, 1000.0), sched, duration_s=200.0, rate_hz=100,
                         origin=(0.0, 0.0, 3000 * FT - 1000.0))  # fmt: skip
    ts = np.arange(len(tr)) * 0.01
    # δE up (negative) → nose up first (LaRCsim sign)
    q = tr.omega_bl_b[:, 0]
    assert q[np.searchsorted(ts, 1.3)] > 0.0 and q[np.searchsorted(ts, 1.8)] < 0.0
    # short period from the pitch-rate response after the doublet
    i0 = np.searchsorted(ts, 2.05)
    i1 = np.searchsorted(ts, 6.0)
    tt, qq = ts[i0:i1] - ts[i0], q[i0:i1]
    popt, _ = curve_fit(_damped, tt, qq, p0=[qq[0], 0.5, 2 * math.pi / sp.period_s, 0.0, 0.0, 0.0])
    wd = popt[2] * math.sqrt(1 - popt[1] ** 2)
    assert 2 * math.pi / wd == pytest.approx(sp.period_s, rel=0.1)
    assert popt[1] == pytest.approx(sp.damping, abs=0.08)
    # phugoid from the airspeed
    j0 = np.searchsorted(ts, 10.0)
    tt, vv = ts[j0:] - ts[j0], tr.extra["tas_mps"][j0:]
    popt, _ = curve_fit(
        _damped, tt, vv, p0=[vv[0] - vv.mean(), 0.1, 2 * math.pi / ph.period_s, 0.0, vv.mean(), 0.0]
    )
    wd = popt[2] * math.sqrt(1 - popt[1] ** 2)
    assert 2 * math.pi / wd == pytest.approx(ph.period_s, rel=0.05)
    assert popt[1] == pytest.approx(ph.damping, abs=0.03)
    assert abs(popt[0]) > 0.05  # the doublet really excited it (m/s), and the fit explains it:
    assert np.std(vv - _damped(tt, *popt)) < 0.05 * abs(popt[0])


def test_surface_sign_conventions_by_doublet_steps(ac) -> None:
    t = trim(ac, 90 * KNOT, 3000 * FT)
    x0 = state_from_trim(t, 900.0)

    def rates(dde=0.0, dda=0.0, ddr=0.0) -> np.ndarray:
        c = (t.throttle, t.elevator + dde, dda, ddr, 0.0)
        s = InitialState(x0.pos_enu_m, x0.vel_enu_mps, x0.c_bl, x0.omega_bl_b, c)
        return simulate_flight(ac, s, None, duration_s=0.3, rate_hz=200).omega_bl_b[-1]

    assert rates(dde=1 * DEG)[0] < -1e-3  # δE > 0: nose-down (ω_X = q < 0)
    assert rates(dda=1 * DEG)[1] < -1e-3  # δA > 0: right wing up (ω_Y = p < 0)
    assert rates(ddr=1 * DEG)[2] > 1e-3  # δR > 0: nose-left (ω_Z = −r > 0)


# ---------------------------------------------------------------- trajectory contract


def test_trajectory_is_self_consistent(ac) -> None:
    """acc is the analytic dV/dt at each sample, c_bl the Poisson integral of ω (RK4, 400 Hz)."""
    t = trim(ac, 100 * KNOT, 3000 * FT)
    sched = [dict(name="turn", elevator="altitude", alt_ft=3000, throttle="ias", ias_kt=100,
                  lateral="heading", heading_deg=120.0, bank_max_deg=30.0)]  # fmt: skip
    tr = simulate_flight(ac, state_from_trim(t, 914.4), sched, duration_s=20.0, rate_hz=400)
    assert tr.dt_ns == 2_500_000 and tr.t_ns[-1] == 20 * 10**9 and len(tr) == 8001
    dt = 0.0025
    # trapezoid of the analytic acc reproduces the velocity steps (RK4: O(dt³) per step)
    dv = np.diff(tr.vel_enu_mps, axis=0) - 0.5 * dt * (tr.acc_enu_mps2[1:] + tr.acc_enu_mps2[:-1])
    assert np.max(np.abs(dv)) < 1e-5
    # acc is not a finite difference, but agrees with the central one to O(dt²)
    fd = (tr.vel_enu_mps[2:] - tr.vel_enu_mps[:-2]) / (2 * dt)
    assert np.max(np.abs(fd - tr.acc_enu_mps2[1:-1])) < 2e-3
    dp = np.diff(tr.pos_enu_m, axis=0) - 0.5 * dt * (tr.vel_enu_mps[1:] + tr.vel_enu_mps[:-1])
    assert np.max(np.abs(dp)) < 1e-6
    # attitude increments = exp of the mean body rate (Poisson with ω in B)
    inc = np.einsum("nji,njk->nik", tr.c_bl[:-1], tr.c_bl[1:])  # C_k^T C_{k+1}
    phi = dcm_to_rotvec(inc)
    wbar = 0.5 * (tr.omega_bl_b[1:] + tr.omega_bl_b[:-1]) * dt
    # trapezoid error ≈ dt²·Δω̇/8 where the rate-limited aileron kinks ω (roll-in), far less after
    assert np.max(np.abs(phi - wbar)) < 1e-7
    assert np.median(np.abs(phi - wbar)) < 1e-9
    assert np.max(np.abs(tr.omega_bl_b)) > 0.05  # it did turn
    # S2: orthonormal after every step
    e = np.einsum("nji,njk->nik", tr.c_bl, tr.c_bl) - np.eye(3)
    assert np.max(np.abs(e)) < 1e-12
    for k in ("alpha_rad", "beta_rad", "tas_mps", "ias_mps", "throttle", "elevator_rad", "aileron_rad",
              "rudder_rad", "on_ground", "phase", "wind_enu_mps"):  # fmt: skip
        assert k in tr.extra and len(tr.extra[k]) == len(tr)
    np.testing.assert_array_equal(tr.extra["wind_enu_mps"], 0.0)


def test_integrators_converge_in_order(ac) -> None:
    t = trim(ac, 90 * KNOT, 3000 * FT)
    x0 = state_from_trim(t, 900.0)
    s = InitialState(x0.pos_enu_m, x0.vel_enu_mps, x0.c_bl, x0.omega_bl_b,
                     (t.throttle, t.elevator - 1 * DEG, 2 * DEG, 0.0, 0.0))  # fmt: skip
    ref = simulate_flight(ac, s, None, duration_s=10.0, rate_hz=2000)
    err = {}
    for name in ("euler", "rk2", "rk4"):
        tr = simulate_flight(ac, s, None, duration_s=10.0, rate_hz=200, integrator=name)
        err[name] = np.max(np.abs(tr.pos_enu_m[-1] - ref.pos_enu_m[-1]))
    assert err["rk4"] < 1e-5 < err["rk2"] < err["euler"]
    with pytest.raises(HilnavError, match="integrator"):
        simulate_flight(ac, s, None, integrator="rk45")
    with pytest.raises(HilnavError, match="whole nanoseconds"):
        simulate_flight(ac, s, None, rate_hz=600)


# ---------------------------------------------------------------- ground


def test_takeoff_roll_at_mtow_sea_level(ac) -> None:
    heavy = ac.with_mass(MTOW_KG)
    x0 = on_runway(heavy)
    assert abs(dcm_to_euler(x0.c_bl)[1]) < 3 * DEG  # sits about level on its wheels
    sched = [
        dict(name="roll", elevator="fixed", elevator_deg=0.0, throttle=1.0, lateral="ground", heading_deg=0.0,
             until=["ias_kt >= 55"]),
        dict(name="rotate", elevator="fixed", elevator_deg=-20.0, throttle=1.0, lateral="ground",
             heading_deg=0.0, until=["pitch_deg >= 7", "agl_ft >= 3"]),
        dict(name="lift-off", elevator="pitch", pitch_deg=8.0, throttle=1.0, lateral="ground",
             heading_deg=0.0, until=["agl_ft >= 50"]),
    ]  # fmt: skip
    tr = simulate_flight(heavy, x0, sched, duration_s=60.0, rate_hz=200)
    gnd = tr.extra["on_ground"].astype(bool)
    assert gnd[0] and not gnd[-1]
    lift = len(gnd) - np.argmax(gnd[::-1])  # first sample after the last ground contact
    roll_m = tr.pos_enu_m[lift, 1]
    assert 250.0 < roll_m < 350.0
    assert tr.extra["ias_mps"][lift] > 55 * KNOT
    assert np.max(np.abs(tr.pos_enu_m[:, 0])) < 1.0  # stays on the centre line
    assert tr.pos_enu_m[-1, 2] > 50 * FT  # ended by the last phase's condition
    assert len(tr) < 60 * 200


def test_landing_touches_down_and_stops(ac) -> None:
    t = trim(ac, 70 * KNOT, 300 * FT, flight_path_rad=-3 * DEG)
    sched = [
        dict(name="approach", elevator="vs", vs_fpm=-380.0, throttle="ias", ias_kt=70, lateral="wings_level",
             until=["agl_ft <= 40"]),
        dict(name="flare", elevator="flare", vs_fpm=-60.0, flare_tau_s=4.0, throttle=0.0,
             lateral="wings_level", until=["on_ground >= 1"]),
        dict(name="roll", elevator="fixed", elevator_deg=-10.0, throttle=0.0, lateral="ground",
             until=["t_phase_s >= 2"]),
        dict(name="brake", elevator="fixed", elevator_deg=-10.0, throttle=0.0, lateral="ground", brake=1.0,
             until=["gs_kt <= 0.5"]),
    ]  # fmt: skip
    tr = simulate_flight(ac, state_from_trim(t, 300 * FT), sched, duration_s=200.0, rate_hz=200)
    ph = tr.extra["phase"]
    assert list(np.unique(ph)) == [0, 1, 2, 3]
    td = np.argmax(ph == 2)
    assert -300 * FPM < tr.vel_enu_mps[td - 1, 2] < 0.0  # a normal touchdown sink rate
    assert 50 * KNOT < tr.extra["ias_mps"][td] < 70 * KNOT
    assert dcm_to_euler(tr.c_bl[td])[1] > 0.0  # mains first (nose up)
    assert np.hypot(*tr.vel_enu_mps[-1, :2]) <= 0.5 * KNOT  # stopped: the flight ended there
    assert tr.extra["on_ground"][-1] == 1 and len(tr) < 200 * 200
    assert np.max(np.abs(dcm_to_euler(tr.c_bl)[:, 2])) < 2 * DEG


def test_initial_state_validation(ac) -> None:
    with pytest.raises(HilnavError, match="rotation"):
        InitialState((0, 0, 100), (0, 50, 0), 2 * np.eye(3)).vector()
    with pytest.raises(HilnavError, match="duration_s"):
        simulate_flight(ac, on_runway(ac), None, duration_s=-1)
    c = euler_to_dcm(0.0, 0.0, 0.0)
    assert InitialState((0, 0, 1), (0, 0, 0), c).vector().shape == (18,)
    assert G0 == 9.81


def test_mean_wind_enters_through_the_airspeed(ac) -> None:
    """V_TAS = V − W: a trim flown inside a uniformly moving air mass is the same trim."""
    from sim.wind import WindModel

    t = trim(ac, 90 * KNOT, 3000 * FT)
    x0 = state_from_trim(t, 900.0)
    wind = WindModel(mean_speed_mps=12.0, mean_from_deg=60.0)  # from the right front (heading 0)
    w = np.array([-12.0 * np.sin(np.radians(60.0)), -12.0 * np.cos(np.radians(60.0)), 0.0])
    s = InitialState(x0.pos_enu_m, tuple(np.add(x0.vel_enu_mps, w)), x0.c_bl, x0.omega_bl_b, x0.controls)
    tr = simulate_flight(ac, s, None, wind, duration_s=30.0, rate_hz=100,
                         origin=(0.0, 0.0, 3000 * FT - 900.0))  # fmt: skip
    np.testing.assert_allclose(tr.extra["wind_enu_mps"], np.tile(w, (len(tr), 1)), atol=1e-12)
    assert np.max(np.abs(tr.extra["alpha_rad"] - t.alpha)) < 1e-7
    assert np.max(np.abs(tr.extra["beta_rad"])) < 1e-7
    assert np.max(np.abs(tr.extra["tas_mps"] - t.tas)) < 1e-6
    # the ground track drifts with the air mass; the attitude does not change
    np.testing.assert_allclose(tr.pos_enu_m[-1, :2], (np.array([0.0, t.tas]) + w[:2]) * 30.0, atol=1e-3)
    assert np.max(np.abs(tr.omega_bl_b)) < 1e-9


def test_flying_into_the_ground_is_an_error_not_a_trajectory(ac) -> None:
    t = trim(ac, 90 * KNOT, 200 * FT)
    sched = [dict(name="dive", elevator="fixed", elevator_deg=15.0, throttle=1.0, lateral="wings_level")]
    with pytest.raises(HilnavError, match=r"hit the ground at t = .* in pilot phase 0 \('dive'\)"):
        simulate_flight(ac, state_from_trim(t, 200 * FT), sched, duration_s=60.0, rate_hz=100)


# ---------------------------------------------------------------- resumable runs


def _arrays(tr) -> dict[str, np.ndarray]:
    d = dict(t_ns=tr.t_ns, pos=tr.pos_enu_m, vel=tr.vel_enu_mps, acc=tr.acc_enu_mps2, c=tr.c_bl,
             w=tr.omega_bl_b)  # fmt: skip
    d.update({f"extra.{k}": v for k, v in tr.extra.items()})
    return d


def _concat(pieces) -> dict[str, np.ndarray]:
    parts = [_arrays(p) for p in pieces]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


@pytest.mark.parametrize("store_every", [1, 3])
def test_chunked_flight_run_is_bit_identical_to_one_call(ac, store_every) -> None:
    """FlightRun.advance in random pieces = simulate_flight, bit for bit: rigid body, autopilot
    integrators, rate limiters, pilot phases and timers, turbulence filters and their streams,
    and the density expansion point all carry over; the flight ends inside a piece."""
    from sim.wind import WindModel

    t = trim(ac, 90 * KNOT, 2000 * FT)
    x0 = state_from_trim(t, 600.0)
    sched = [
        dict(name="a", elevator="altitude", alt_ft=2050, throttle="ias", ias_kt=95, lateral="heading",
             heading_deg=40.0, until=["t_phase_s >= 4.013"]),
        dict(name="b", elevator="vs", vs_fpm=-300, throttle="ias", ias_kt=85, lateral="bank", bank_deg=-15,
             until=["t_phase_s >= 3.5"]),
        dict(name="c", elevator="pitch", pitch_deg=3.0, throttle=0.8, lateral="wings_level",
             until=["t_s >= 11.2"]),
    ]  # fmt: skip
    wind = WindModel(turbulence="dryden", dryden_intensity="moderate", mean_speed_mps=6.0, mean_from_deg=250)
    kw = dict(rate_hz=400, seed=11, store_every=store_every, t0_ns=123_000_000_000,
              origin=(0.8, 0.1, 2000 * FT - 600.0))  # fmt: skip
    one = simulate_flight(ac, x0, sched, wind, duration_s=20.0, **kw)
    assert len(one) < 20 * 400 // store_every  # ended by the last phase's 'until'
    assert set(np.unique(one.extra["phase"])) == {0, 1, 2}
    rng = np.random.default_rng(7)
    run = FlightRun(ac, x0, sched, wind, **kw)
    pieces = []
    while not run.finished:
        assert run.t_next_ns == kw["t0_ns"] + run.samples_done * one.dt_ns
        pieces.append(run.advance(int(rng.integers(0, 700 // store_every))))
        assert len(pieces) < 200
    assert len(run.advance(50)) == 0 and run.samples_done == len(one)
    assert len(pieces) > 5 and sum(len(p) for p in pieces) == len(one)
    got, want = _concat(pieces), _arrays(one)
    assert got.keys() == want.keys()
    for k in want:
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)
        assert got[k].dtype == want[k].dtype, k
    assert all(p.dt_ns == one.dt_ns and p.origin == one.origin for p in pieces)


def test_flight_run_errors_persist(ac) -> None:
    t = trim(ac, 90 * KNOT, 200 * FT)
    sched = [dict(name="dive", elevator="fixed", elevator_deg=15.0, throttle=1.0, lateral="wings_level")]
    run = FlightRun(ac, state_from_trim(t, 200 * FT), sched, rate_hz=100)
    assert len(run.advance(100)) == 100 and run.phase == 0
    with pytest.raises(HilnavError, match=r"hit the ground at t = .* \('dive'\)"):
        run.advance(10_000)
    with pytest.raises(HilnavError, match="hit the ground"):
        run.advance(1)
    with pytest.raises(HilnavError, match="n must be an integer >= 0"):
        FlightRun(ac, state_from_trim(t, 200 * FT), sched, rate_hz=100).advance(-1)
    with pytest.raises(HilnavError, match="store_every"):
        FlightRun(ac, state_from_trim(t, 200 * FT), sched, store_every=0)


def test_density_expansion_between_control_steps_matches_exact_isa(ac) -> None:
    """ρ is evaluated exactly at the 100 Hz control steps and expanded to second order in
    between: a 10 s full-power climb at 400 Hz flies the same path as with the exact ISA at
    every step, to rounding level (far below the integration error)."""
    t = trim(ac, 74 * KNOT, 1000 * FT, throttle=1.0)
    sched = [dict(name="climb", elevator="vs", vs_fpm=1500, throttle=1.0, lateral="heading",
                  heading_deg=30.0)]  # fmt: skip
    a = FlightRun(ac, state_from_trim(t, 300.0), sched, rate_hz=400).advance(4001)
    b = FlightRun(ac, state_from_trim(t, 300.0), sched, rate_hz=400, exact_density=True).advance(4001)
    assert np.max(a.vel_enu_mps[:, 2]) > 5.0  # it climbs fast: > 5 cm between exact evaluations
    assert np.max(np.abs(a.pos_enu_m - b.pos_enu_m)) < 1e-9
    assert np.max(np.abs(a.vel_enu_mps - b.vel_enu_mps)) < 1e-10
    assert np.max(np.abs(a.acc_enu_mps2 - b.acc_enu_mps2)) < 1e-9
    assert not np.array_equal(a.pos_enu_m, b.pos_enu_m)  # the two really are different schemes
