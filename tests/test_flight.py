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
from sim.atmosphere import cas_from_tas
from sim.flight import FlightRun, simulate_flight
from sim.trim import InitialState, gear_modes, longitudinal_modes, on_runway, state_from_trim, trim

FPM = FT / 60.0
MTOW_KG = 2400 * 0.45359237


@pytest.fixture(scope="module")
def ac():
    return load_aircraft()


# ---------------------------------------------------------------- aircraft data


def test_aircraft_file_loads_and_bad_values_name_the_key(ac, tmp_path) -> None:
    assert ac.name == "Cessna 172P"
    assert ac.geometry.span_m == pytest.approx(35.8 * FT, rel=1e-3)
    assert [w.name for w in ac.gear.wheels] == ["nose", "left main", "right main", "tail skid"]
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
    with pytest.raises(HilnavError, match=r"not found: .*pa28\.toml \(built-in aircraft: c172p; or a path"):
        load_aircraft("pa28")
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
    # the stored IAS (between control steps: p = ρRT from the expanded ρ) is the ISA's CAS
    ias = cas_from_tas(tr.extra["tas_mps"], tr.extra["alt_msl_m"])
    np.testing.assert_allclose(tr.extra["ias_mps"], ias, rtol=1e-12, atol=0)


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
    for hz in (250, 1250):  # whole ns, but the 10 ms control period is no whole number of steps
        with pytest.raises(HilnavError, match=f"rate_hz {hz} is not a whole multiple of control_rate_hz"):
            simulate_flight(ac, s, None, rate_hz=hz, duration_s=1.0)
    # 600 Hz (dt = 1/600 s, not whole ns) flies when its stored samples fall on whole ns: every
    # 6th step = the 10 ms frames; Euler's error there sits between its 500 and 1000 Hz errors
    e600 = simulate_flight(ac, s, None, duration_s=10.0, rate_hz=600, store_every=6, integrator="euler")
    assert e600.dt_ns == 10_000_000 and len(e600) == 1001
    e_at = {}
    for hz in (500, 1000):
        tr = simulate_flight(ac, s, None, duration_s=10.0, rate_hz=hz, integrator="euler",
                             store_every=hz // 100)
        assert np.array_equal(tr.t_ns, e600.t_ns)
        e_at[hz] = np.max(np.abs(tr.pos_enu_m[-1] - ref.pos_enu_m[-1]))
    e6 = np.max(np.abs(e600.pos_enu_m[-1] - ref.pos_enu_m[-1]))
    assert e_at[1000] < e6 < e_at[500]
    assert e6 == pytest.approx(e_at[500] * 500 / 600, rel=0.05)  # first order: error ∝ dt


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


# ---------------------------------------------------------------- parked on the gear (issue 4)


def test_static_gear_attitude_and_tail_skid_clearance(ac) -> None:
    """On its wheels the C172 sits 1.05° nose-up with the CG 1.125 m up; the tail skid is clear
    (it touches only ≈ 12° further nose-up) and the static loads balance the weight."""
    x0 = on_runway(ac)
    c, h = x0.c_bl, x0.pos_enu_m[2]
    _, theta, gamma = dcm_to_euler(c)
    assert abs(theta - 1.046 * DEG) < 0.01 * DEG and abs(gamma) < 1e-9 and abs(h - 1.1251) < 1e-3
    loads = {}
    for w in ac.gear.wheels:
        zw = h + (c @ np.array(w.position_b_m))[2]
        loads[w.name] = max(-zw, 0.0) * w.spring_n_per_m
    assert loads["tail skid"] == 0.0
    np.testing.assert_allclose(sum(loads.values()), ac.mass.mass_kg * G0, rtol=1e-6)
    assert 0.15 < loads["nose"] / sum(loads.values()) < 0.3  # the nose wheel carries ~22 %
    skid = next(w for w in ac.gear.wheels if w.name == "tail skid")
    main = next(w for w in ac.gear.wheels if w.name == "left main")
    arm = np.array(skid.position_b_m[1:]) - np.array(main.position_b_m[1:])
    touch = math.atan2(arm[1], -arm[0]) - theta  # further nose-up rotation about the main wheels
    assert 10 * DEG < touch < 14 * DEG


def test_gear_modes_match_the_spring_damper_values_of_the_toml(ac) -> None:
    """Without tyre friction the linearised gear modes are those of the TOML springs and
    dampers — heave–pitch (2-DOF, m and I_pitch) and roll (I_roll), each angle also carrying the
    overturning stiffness −Σ N_i h_i of the static wheel loads N_i acting h_i below the CG:
    heave 1.7 Hz ζ 0.49 (the pitch pair is over-damped), roll 1.9 Hz ζ 0.35. With friction
    and brakes every mode stays damped (ζ > 0.2; heave and pitch ζ > 0.5: the nose gear is not
    under-damped)."""
    x0 = on_runway(ac)
    ws = [w for w in ac.gear.wheels if w.name != "tail skid"]
    k = np.array([w.spring_n_per_m for w in ws])
    cd = np.array([w.damper_n_s_per_m for w in ws])
    x, y, z = np.asarray(x0.c_bl) @ np.array([w.position_b_m for w in ws]).T  # arms, level axes (heading 0)
    load = k * -(x0.pos_enu_m[2] + z)
    np.testing.assert_allclose(load.sum(), ac.mass.mass_kg * G0, rtol=1e-6)
    k_geo = (load * z).sum()  # < 0: the CG above the contact points
    m_hp = np.diag([ac.mass.mass_kg, ac.mass.iyy_pitch_kgm2])
    # generalised coordinates (heave z, pitch θ nose-up): wheel deflection z + y θ
    k_hp = np.array([[k.sum(), (k * y).sum()], [(k * y).sum(), (k * y * y).sum() + k_geo]])
    c_hp = np.array([[cd.sum(), (cd * y).sum()], [(cd * y).sum(), (cd * y * y).sum()]])
    a = np.block(
        [[np.zeros((2, 2)), np.eye(2)], [-np.linalg.solve(m_hp, k_hp), -np.linalg.solve(m_hp, c_hp)]]
    )
    lam = [v for v in np.linalg.eigvals(a) if v.imag > 0]
    assert len(lam) == 1  # one oscillatory pair; the other is over-damped
    k_roll = (k * x * x).sum() + k_geo
    roll_wn = math.sqrt(k_roll / ac.mass.ixx_roll_kgm2)
    roll_zeta = (cd * x * x).sum() / (2.0 * math.sqrt(k_roll * ac.mass.ixx_roll_kgm2))
    gear = ac.gear.model_copy(update=dict(rolling_friction=0.0, side_friction=0.0, brake_friction=0.0))
    frictionless = gear_modes(ac.model_copy(update=dict(gear=gear)))
    assert set(frictionless) == {"heave", "roll"}
    md = frictionless["heave"]
    assert abs(md.omega_n_rps - abs(lam[0])) < 0.01 * abs(lam[0]), (md, lam)
    assert abs(md.damping + lam[0].real / abs(lam[0])) < 0.01, (md, lam)
    assert abs(frictionless["roll"].omega_n_rps - roll_wn) < 0.01 * roll_wn, (frictionless, roll_wn)
    assert abs(frictionless["roll"].damping - roll_zeta) < 0.01
    assert 1.5 < abs(lam[0]) / (2 * math.pi) < 2.0 and 0.4 < -lam[0].real / abs(lam[0]) < 0.6
    # the roll inertia of the default 2300 lb loading (1557 slug·ft², wing fuel and four seats):
    # 1.45 Hz (1.9 Hz with the seed's empty-weight 948 slug·ft²)
    assert 1.3 < roll_wn / (2 * math.pi) < 1.6 and 0.22 < roll_zeta < 0.32
    braked = gear_modes(ac)
    assert set(braked) == {"heave", "pitch", "roll"}
    assert all(md.damping > 0.2 for md in braked.values()), braked
    assert braked["heave"].damping > 0.5 and braked["pitch"].damping > 0.5


@pytest.mark.parametrize("wind_from_deg", [0.0, 90.0, 180.0, 270.0])
def test_parked_in_strong_turbulence_stays_put(ac, wind_from_deg) -> None:
    """Brakes on, throttle idle, controls locked neutral, heading north, 10 min in a 10 m/s wind
    with moderate Dryden turbulence (gusts to 20–23 m/s) from ahead, the right, behind and the
    left: no crash, pitch and roll rock by < 1° rms and < 8° at most about the static attitude,
    the aircraft moves < 0.5 m and turns < 25°. The failures this guards against: a tailwind
    put α near ±180°, where C_m^α·α ≈ ±5.6 flipped sign and threw the nose up (tens of degrees);
    a crosswind made α, undefined in a sideways flow, swing the nose down by 5° (rms 5°); no
    static friction let a braked aircraft creep and turn 90° in 10 min. Bounds from the spread
    over seeds 5–11 (the wind stepped every 10 ms, SFC64 streams): rms ≤ 0.52° pitch, ≤ 0.71°
    roll; maxima ≤ 4.3° pitch, ≤ 4.9° roll; in the crosswinds the 40-kt gusts overcome the
    tyres' side friction now and then: heading ≤ 14.5°, position ≤ 0.29 m (≤ 0.25° and 0.06 m
    head- or tailwind). Seed 7, asserted here: rms 0.62° roll, heading 7.2°, 0.16 m (90°). The
    former bounds (max 2°, 5°, 0.3 m) sat inside this spread (the per-step PCG64 wind reached
    11° of heading at seed 10)."""
    from sim.wind import WindModel

    x0 = on_runway(ac)
    s = InitialState(x0.pos_enu_m, x0.vel_enu_mps, x0.c_bl, x0.omega_bl_b, (0.0, 0.0, 0.0, 0.0, 1.0))
    wind = WindModel(mean_speed_mps=10.0, mean_from_deg=wind_from_deg, turbulence="dryden",
                     dryden_intensity="moderate")  # fmt: skip
    tr = simulate_flight(ac, s, None, wind, duration_s=600.0, rate_hz=400, store_every=4, seed=7)
    assert len(tr) == 600 * 100 + 1
    e = dcm_to_euler(tr.c_bl)
    e0 = dcm_to_euler(x0.c_bl)
    for axis in (1, 2):  # pitch, roll
        dev = e[:, axis] - e0[axis]
        assert np.sqrt(np.mean(dev**2)) < 1.0 * DEG
        assert np.max(np.abs(dev)) < 8 * DEG
    assert np.max(np.hypot(tr.vel_enu_mps[:, 0], tr.vel_enu_mps[:, 1])) < 0.5
    assert np.all(tr.extra["on_ground"] == 1)
    # the brakes hold (static friction): no creep; gusts may turn it a little, never 90°
    assert np.max(np.hypot(*(tr.pos_enu_m[:, :2] - tr.pos_enu_m[0, :2]).T)) < 0.5
    assert np.max(np.abs((e[:, 0] - e0[0] + np.pi) % (2 * np.pi) - np.pi)) < 25 * DEG
    w = tr.extra["wind_enu_mps"]
    assert np.max(np.hypot(w[:, 0], w[:, 1])) > 15.0  # the gusts were really strong
    if wind_from_deg == 180.0:  # a tailwind: the flow really came from behind
        assert np.mean(np.abs(tr.extra["alpha_rad"]) > 90 * DEG) > 0.5


@pytest.mark.parametrize("name", ["cessna-cross-country", "cessna-pattern"])
def test_builtin_cessna_scenes_fly_to_the_end_and_stop(name) -> None:
    """The whole scene at its own rate (cross-country 4500 s at 200 Hz ≈ 2 s, pattern 1200 s at
    1 kHz ≈ 2 s): no HilnavError, and it ends parked — on the ground, ground speed < 0.1 m/s and
    the attitude steady (pitch and roll within 1° of their median) over the last 60 s."""
    from sim.scene import load_scene
    from sim.vehicles.source import vehicle_trajectory

    sc = load_scene(name).scene
    tr = vehicle_trajectory(sc)
    n = round(sc.scene.duration_s * 1e9) // tr.dt_ns + 1
    assert len(tr) >= n  # the whole duration (render adds a few samples of margin)
    last = slice(len(tr) - round(60e9 / tr.dt_ns), None)
    assert np.all(tr.extra["on_ground"][last] == 1)
    assert np.max(np.hypot(tr.vel_enu_mps[last, 0], tr.vel_enu_mps[last, 1])) < 0.1
    e = dcm_to_euler(tr.c_bl[last])
    for ang in (e[:, 1], e[:, 2]):
        assert np.max(np.abs(ang - np.median(ang))) < 1 * DEG


def test_brakes_hold_against_a_steady_crosswind_and_release(ac) -> None:
    """Static friction: 10 m/s steady crosswind, brakes on, 10 min: the aircraft stays within
    5 cm and 0.5° of heading (viscous-only friction let it creep and turn 90° into the wind).
    Brakes released at full throttle, the anchors (capped at 2 % rolling friction) do not
    hold it back: the take-off roll starts."""
    from sim.wind import WindModel

    x0 = on_runway(ac)
    s = InitialState(x0.pos_enu_m, x0.vel_enu_mps, x0.c_bl, x0.omega_bl_b, (0.0, 0.0, 0.0, 0.0, 1.0))
    wind = WindModel(mean_speed_mps=10.0, mean_from_deg=90.0)
    tr = simulate_flight(ac, s, None, wind, duration_s=600.0, rate_hz=400, store_every=40)
    assert np.max(np.hypot(*(tr.pos_enu_m[:, :2] - tr.pos_enu_m[0, :2]).T)) < 0.05
    e = dcm_to_euler(tr.c_bl)
    assert np.max(np.abs(e[:, 0] - e[0, 0])) < 0.5 * DEG
    go = InitialState(x0.pos_enu_m, x0.vel_enu_mps, x0.c_bl, x0.omega_bl_b, (1.0, 0.0, 0.0, 0.0, 0.0))
    tr = simulate_flight(ac, go, None, duration_s=10.0, rate_hz=400, store_every=40)
    assert tr.vel_enu_mps[-1, 1] > 10.0  # static thrust ≫ rolling friction: it accelerates


def test_gusts_do_not_depend_on_the_internal_rate(ac) -> None:
    """The wind steps with the controls every 10 ms, one row of named-stream normals per step,
    so the same seed gives the same gusts at 200 and 800 Hz: they differ only through the
    filters' airspeed and height inputs, which differ at the integration-error level
    (measured ~1e-4 m/s). When the wind stepped per internal step the two runs drew different
    numbers per second and shared nothing."""
    from sim.wind import WindModel

    t = trim(ac, 100 * KNOT, 3000 * FT)
    s = state_from_trim(t, 300.0)
    wind = WindModel(mean_speed_mps=5.0, mean_from_deg=300.0, turbulence="dryden",
                     dryden_intensity="moderate")  # fmt: skip
    w = {}
    for hz in (200, 800):
        tr = simulate_flight(ac, s, None, wind, duration_s=60.0, rate_hz=hz, store_every=hz // 100, seed=3)
        w[hz] = tr.extra["wind_enu_mps"]
    assert w[200].shape == w[800].shape == (6001, 3)
    assert np.std(w[200][:, :2] - np.mean(w[200][:, :2], axis=0)) > 0.5  # real gusts
    assert np.max(np.abs(w[200] - w[800])) < 1e-2
