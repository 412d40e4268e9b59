"""sim.ideal_sensors against independent oracles: analytic motions, Gauss–Legendre quadrature of
ω_B(t), f_B(t) built with nav.earth, closed-form static/turn/Coriolis readings, and the free INS."""

from __future__ import annotations

import dataclasses
import datetime as dtm
import itertools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from nav.constants import DEG, G0, OMEGA_EARTH, R_EARTH
from nav.earth import SPHERE, WGS84, specific_force_l
from nav.exceptions import HilnavError
from nav.frames import attitude_error, dcm_to_quat, euler_to_dcm, rotvec_to_dcm
from sim import geodetic as geodetic_module
from sim import ideal_sensors
from sim.geodetic import Geodetic, body_signals, body_signals_reference
from sim.ideal_sensors import imu_increments, imu_increments_split
from sim.increments import integrate_windows
from sim.kinematic import StaticScene, car_trajectory, static_trajectory
from sim.sampling import dcm_to_quat_fast, truth_at
from sim.scene import load_scene
from sim.speed_profile import CarRoute, Static, Stop, Straight, Turn, compile_route, evaluate
from sim.trajectory import Trajectory
from sim.vehicles.car import car_route_of

U = OMEGA_EARTH
FRAME = 10_000_000


# These tests check the ideal sensors against closed forms of the seed's sphere (R = 6 371 km,
# g = 9.81 m/s²): the module's functions default to WGS-84, so here the sphere is explicit unless
# a test names its Earth (the WGS-84 cases pass WGS84; tests/test_wgs84.py covers WGS-84 scenes).
def geodetic(traj: Trajectory, earth=SPHERE, **kw):
    return geodetic_module.geodetic(traj, earth, **kw)


def ideal_imu(traj: Trajectory, *, earth=SPHERE, **kw):
    return ideal_sensors.ideal_imu(traj, earth=earth, **kw)


def ideal_gnss(traj: Trajectory, *, earth=SPHERE, **kw):
    return ideal_sensors.ideal_gnss(traj, earth=earth, **kw)


# --------------------------------------------------------------------------- an analytic motion
class Circle:
    """Level circle at constant speed on a sphere at constant height, with a pitch/roll wobble.

    ψ = ψ0 + r t, V = v (sinψ, cosψ, 0); φ(t) = φ0 + N(t)/(R+h) exactly (h constant);
    C_B^L = R_Up(−ψ) R_X(ϑ) R_Y(γ), ϑ = a1 sin(w1 t), γ = a2 sin(w2 t + 0.4) (attitude need not
    follow the velocity for the sensor equations).
    """

    lat0, lon0, h0 = 45 * DEG, 0.2, 200.0
    v, r, psi0 = 20.0, 0.25, 0.3
    a1, w1, a2, w2 = 0.1, 3.0, 0.15, 5.0

    def state(self, t: np.ndarray):
        t = np.asarray(t, float)
        psi = self.psi0 + self.r * t
        vel = self.v * np.stack([np.sin(psi), np.cos(psi), 0 * t], -1)
        acc = self.v * self.r * np.stack([np.cos(psi), -np.sin(psi), 0 * t], -1)
        pos = self.v / self.r * np.stack(
            [np.cos(self.psi0) - np.cos(psi), np.sin(psi) - np.sin(self.psi0), 0 * t], -1)
        th, thd = self.a1 * np.sin(self.w1 * t), self.a1 * self.w1 * np.cos(self.w1 * t)
        ga, gad = self.a2 * np.sin(self.w2 * t + 0.4), self.a2 * self.w2 * np.cos(self.w2 * t + 0.4)
        c = euler_to_dcm(psi, th, ga)
        ry = euler_to_dcm(0 * t, 0 * t, ga)
        rx = euler_to_dcm(0 * t, th, 0 * t)
        ez = np.stack([0 * t, 0 * t, -self.r + 0 * t], -1)
        w = np.einsum("nji,nj->ni", ry, np.einsum("nji,nj->ni", rx, ez) + thd[:, None] * [1, 0, 0])
        w = w + gad[:, None] * np.array([0.0, 1.0, 0.0])
        lat = self.lat0 + pos[:, 1] / (R_EARTH + self.h0)
        return pos, vel, acc, c, w, lat

    def trajectory(self, dt_ns: int, duration_s: float) -> Trajectory:
        n = round(duration_s * 1e9) // dt_ns + 1
        t = np.arange(n, dtype=np.int64) * dt_ns * 1e-9
        pos, vel, acc, c, w, _ = self.state(t)
        return Trajectory(0, dt_ns, pos, vel, acc, c, w, (self.lat0, self.lon0, self.h0))

    def body(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Oracle ω_B, f_B at any times, straight from nav.earth."""
        _, vel, acc, c, w, lat = self.state(t)
        h = np.full(len(lat), self.h0)
        wl = SPHERE.omega_l(vel, lat, h)
        fl = specific_force_l(SPHERE, acc, vel, lat, h)
        return w + np.einsum("nji,nj->ni", c, wl), np.einsum("nji,nj->ni", c, fl)

    def frame_integrals(self, n_frames: int, frame_s: float = 0.01) -> np.ndarray:
        """(n, 6) ∫ω_B, ∫f_B over each frame by 8-point Gauss–Legendre (error ≪ 1e-18)."""
        x, wgt = np.polynomial.legendre.leggauss(8)
        t = (np.arange(n_frames)[:, None] + 0.5 * (1 + x[None, :])) * frame_s
        wb, fb = self.body(t.ravel())
        sig = np.concatenate([wb, fb], 1).reshape(n_frames, 8, 6)
        return 0.5 * frame_s * np.einsum("j,njc->nc", wgt, sig)

    def max_d1(self, duration_s: float) -> np.ndarray:
        """max |d/dt| of ω_B, f_B from a dense central difference (5 % margin)."""
        h, t = 1e-4, np.arange(0.0, duration_s, 1e-3)
        d1 = (np.concatenate(self.body(t + h), 1) - np.concatenate(self.body(t - h), 1)) / (2 * h)
        return 1.05 * np.abs(d1).max(0)

    def max_d4(self, duration_s: float) -> np.ndarray:
        """max |d⁴/dt⁴| of ω_B (first 3) and f_B (last 3) from a dense 4th difference (h = 2 ms)."""
        h = 2e-3
        t = np.arange(0.0, duration_s, 1e-3)
        vals = [np.concatenate(self.body(t + k * h), 1) for k in (-2, -1, 0, 1, 2)]
        d4 = (vals[0] - 4 * vals[1] + 6 * vals[2] - 4 * vals[3] + vals[4]) / h**4
        return 1.05 * np.abs(d4).max(0)  # 5 % for the sampling of the maximum

def car_loop() -> CarRoute:
    """The route of the built-in ``car-loop`` scene, as ``hilnav sim render car-loop`` drives it."""
    return car_route_of(load_scene("car-loop").scene)



CIRCLE = Circle()
DUR = 20.0


@pytest.fixture(scope="module")
def oracle():
    n = round(DUR / 0.01)
    return CIRCLE.frame_integrals(n), CIRCLE.max_d4(DUR)


def _imu(dt_ns: int, **kw):
    """Ideal IMU over the first DUR s of the circle (the grid runs a little past DUR)."""
    imu = ideal_imu(CIRCLE.trajectory(dt_ns, DUR + 0.02), **kw)
    n = round(DUR / 0.01)
    imu.dtheta, imu.dv, imu.t_frame_ns = imu.dtheta[:n], imu.dv[:n], imu.t_frame_ns[:n]
    imu.rate, imu.accel, imu.t_ctrl_ns = imu.rate[: 6 * n], imu.accel[: 6 * n], imu.t_ctrl_ns[: 6 * n]
    return imu


# --------------------------------------------------------------------------- position, signals
def test_geodetic_sphere_matches_closed_form():
    tr = CIRCLE.trajectory(2_500_000, DUR)
    g = geodetic(tr)
    lat = CIRCLE.state(tr.t_ns * 1e-9)[5]
    assert np.abs(g.lat - lat).max() < 1e-15
    assert np.all(g.h == CIRCLE.h0)

    # λ(t) = λ0 + ∫ V_E/((R+h) cos φ) dt by composite 16-point Gauss–Legendre on 0.5 s panels
    x, wgt = np.polynomial.legendre.leggauss(16)
    for k in (400, 4000, len(tr) - 1):
        t_end = k * 2.5e-3
        edges = np.linspace(0.0, t_end, max(2, round(t_end / 0.5) + 1))
        a, b = edges[:-1, None], edges[1:, None]
        t = (0.5 * (a + b) + 0.5 * (b - a) * x).ravel()
        _, vel, _, _, _, la = CIRCLE.state(t)
        f = (vel[:, 0] / ((R_EARTH + CIRCLE.h0) * np.cos(la))).reshape(len(a), -1)
        ref = CIRCLE.lon0 + np.sum(0.5 * (b - a) * (f @ wgt)[:, None])
        assert g.lon[k] == pytest.approx(ref, abs=1e-15)


def test_geodetic_wgs84_matches_ode_solver():
    route = CarRoute((Straight(25.0, duration_s=60.0, grade_rad=0.05), Turn(-1.0, 0.2), Stop()),
                     lat_rad=60 * DEG, lon_rad=0.0, h_m=500.0)
    tr = car_trajectory(route, dt_ns=5_000_000)
    g = geodetic(tr, WGS84)
    pieces = compile_route(route)

    def rhs(tt, y):  # the route's analytic velocity; y = (φ, λ, h)
        p = evaluate(pieces, np.array([tt * 1e9]))
        ct, st = math.cos(p.th[0]), math.sin(p.th[0])
        v = p.v[0] * np.array([ct * math.sin(p.psi[0]), ct * math.cos(p.psi[0]), st])
        return WGS84.position_rates(v, y[0], y[2])

    idx = np.arange(0, len(tr), 500)
    t = tr.t_ns[idx] * 1e-9
    sol = solve_ivp(rhs, (0, t[-1]), [60 * DEG, 0.0, 500.0], method="DOP853", rtol=1e-13, atol=1e-16,
                    t_eval=t, max_step=0.5)
    assert np.abs(sol.y[2] - g.h[idx]).max() < 1e-8
    assert np.abs(sol.y[0] - g.lat[idx]).max() < 1e-14
    assert np.abs(sol.y[1] - g.lon[idx]).max() < 1e-14


@pytest.mark.parametrize("earth", [SPHERE, WGS84])
def test_numba_signals_equal_nav_earth(earth):
    tr = car_trajectory(car_loop(), dt_ns=100_000_000)
    g = geodetic(tr, earth)
    w, f = body_signals(tr, g, earth)
    w2, f2 = body_signals_reference(tr, g, earth)
    assert np.abs(w - w2).max() < 1e-17 and np.abs(f - f2).max() < 1e-14


# --------------------------------------------------------------------------- increments
@pytest.mark.parametrize("dt_ns", [2_500_000, 1_666_667, 1_000_000])
def test_increments_match_gauss_legendre(oracle, dt_ns):
    """|Δ − ∫| ≤ T·dt⁴·max|f⁽⁴⁾|/24 per frame (cubic-interpolation remainder, |∏(u−u_i)| ≤ 1)."""
    ref, d4 = oracle
    imu = _imu(dt_ns)
    got = np.concatenate([imu.dtheta, imu.dv], 1)
    assert got.shape == ref.shape
    dt = dt_ns * 1e-9
    bound = 0.01 * dt**4 * d4 / 24
    err = np.abs(got - ref).max(0)
    assert np.all(err <= bound), (err, bound)
    assert np.all(err[:3] > 0)  # the motion is hard enough to show the quadrature error


def test_increments_converge_with_internal_rate(oracle):
    """600 → 1200 → 2400 Hz internal (non-aligned ns grids): 4th-order convergence to the oracle."""
    ref, _ = oracle
    errs = []
    for dt_ns in (1_666_667, 833_333, 416_667):
        imu = _imu(dt_ns)
        errs.append(np.abs(np.concatenate([imu.dtheta, imu.dv], 1) - ref).max())
    assert errs[0] / errs[1] > 12 and errs[1] / errs[2] > 12, errs


def _cut(tr: Trajectory, a: int, b: int) -> Trajectory:
    return Trajectory(tr.t0_ns + a * tr.dt_ns, tr.dt_ns, tr.pos_enu_m[a:b], tr.vel_enu_mps[a:b],
                      tr.acc_enu_mps2[a:b], tr.c_bl[a:b], tr.omega_bl_b[a:b], tr.origin)


def test_chunks_match_one_run(oracle):
    """Two chunks sharing a boundary sample (on a frame boundary) give the whole run's outputs."""
    _, d4 = oracle
    tr = CIRCLE.trajectory(2_500_000, 4.0)
    whole_geo = geodetic(tr)
    whole = ideal_imu(tr)
    cut = 800  # 2.0 s
    g1 = geodetic(_cut(tr, 0, cut + 1))
    g2 = geodetic(_cut(tr, cut, len(tr)), start=(g1.lat[-1], g1.lon[-1]))
    assert np.abs(np.concatenate([g1.lat, g2.lat[1:]]) - whole_geo.lat).max() < 1e-16
    assert np.abs(np.concatenate([g1.lon, g2.lon[1:]]) - whole_geo.lon).max() < 1e-16
    i1 = ideal_imu(_cut(tr, 0, cut + 1), geo=g1)
    i2 = ideal_imu(_cut(tr, cut, len(tr)), geo=g2)
    assert np.array_equal(np.concatenate([i1.t_frame_ns, i2.t_frame_ns]), whole.t_frame_ns)
    both = np.concatenate([np.concatenate([i1.dtheta, i2.dtheta]), np.concatenate([i1.dv, i2.dv])], 1)
    ref = np.concatenate([whole.dtheta, whole.dv], 1)
    # only the frames at the cut differ, by at most twice the quadrature remainder
    assert np.all(np.abs(both - ref).max(0) <= 2 * 0.01 * 2.5e-3**4 * d4 / 24)
    assert np.array_equal(both[:190], ref[:190]) and np.array_equal(both[210:], ref[210:])
    with pytest.raises(HilnavError, match="start"):
        geodetic(tr, start=(2.0, 0.0))


def test_windows_are_additive():
    tr = CIRCLE.trajectory(1_666_667, 2.1)
    g = geodetic(tr)
    w, _ = body_signals(tr, g, SPHERE)
    b = np.arange(0, 200 * FRAME + 1, FRAME, dtype=np.int64)
    parts = integrate_windows(w, tr.dt_ns, b)
    whole = integrate_windows(w, tr.dt_ns, b[[0, -1]])
    assert np.abs(parts.sum(0) - whole[0]).max() < 1e-15
    with pytest.raises(HilnavError, match="bounds"):
        integrate_windows(w, tr.dt_ns, np.array([0, 10**12]))


def test_control_samples_times_and_values(oracle):
    _, d4 = oracle
    dt_ns = 2_500_000  # control instants fall between internal samples
    imu = _imu(dt_ns)
    n = len(imu.t_frame_ns)
    assert imu.t_ctrl_ns.shape == (6 * n,) and imu.rate.shape == (6 * n, 3)
    assert np.array_equal(imu.t_ctrl_ns[5::6], imu.t_frame_ns)
    assert set(np.unique(np.diff(imu.t_ctrl_ns))) == {1_666_666, 1_666_667}
    k = np.arange(1, 6 * n + 1)
    assert np.all(np.abs(imu.t_ctrl_ns - k * 1e9 / 600) <= 0.5)
    wb, fb = CIRCLE.body(imu.t_ctrl_ns * 1e-9)
    bound = (dt_ns * 1e-9) ** 4 * d4 / 24  # interpolation remainder
    assert np.all(np.abs(imu.rate - wb).max(0) <= bound[:3])
    assert np.all(np.abs(imu.accel - fb).max(0) <= bound[3:])


def test_control_samples_agree_with_increments(oracle):
    """Simpson over the 7 control samples of a frame (incl. the previous frame's last) ≈ Δθ, Δv:
    |S − Δ| ≤ T h⁴ M4/180 (Simpson) + T dt⁴ M4/24 (interpolation, twice) + 0.5 ns·max|ḟ|·T."""
    _, d4 = oracle
    imu = _imu(1_000_000)
    h = 1 / 600
    r = imu.rate.reshape(-1, 6, 3)
    a = imu.accel.reshape(-1, 6, 3)
    wsimp = np.array([1, 4, 2, 4, 2, 4, 1]) * h / 3
    for x, inc, m4, fdot in ((r, imu.dtheta, d4[:3], 3.0), (a, imu.dv, d4[3:], 30.0)):
        pts = np.concatenate([x[:-1, 5:6], x[1:]], axis=1)  # frames 1 … N−1
        s = np.einsum("j,njc->nc", wsimp, pts)
        bound = 0.01 * (h**4 * m4 / 180 + 2 * 1e-12 * m4 / 24) + 0.5e-9 * fdot * 0.01
        assert np.all(np.abs(s - inc[1:]).max(0) <= bound)
    # and the plain rectangle sum differs only at first order, ≤ T·h/2·max|ω̇| (not a different signal)
    rect = r.sum(1) * h
    assert np.all(np.abs(rect - imu.dtheta).max(0) <= 0.01 * h / 2 * CIRCLE.max_d1(DUR)[:3])


# --------------------------------------------------------------------------- closed-form readings
@pytest.mark.parametrize("heading", [0.0, 0.7, -2.5])
def test_static_reads_earth_rate_and_gravity(heading):
    lat = 55 * DEG
    tr = static_trajectory(StaticScene(lat, 0.5, 120.0, duration_s=3.0, heading_rad=heading), dt_ns=2_500_000)
    imu = ideal_imu(tr)
    # level: X right, Y forward; north = (−sinψ, cosψ) in body X/Y
    exp_w = np.array([-U * math.cos(lat) * math.sin(heading), U * math.cos(lat) * math.cos(heading),
                      U * math.sin(lat)])
    assert np.abs(imu.rate - exp_w).max() < 1e-19
    assert np.abs(imu.dtheta - exp_w * 0.01).max() < 1e-20
    assert np.abs(imu.accel - [0, 0, G0]).max() < 1e-14
    assert np.abs(imu.dv - [0, 0, G0 * 0.01]).max() < 1e-15
    assert np.all(imu.lat == lat) and np.all(imu.vel_enu == 0)
    off = ideal_imu(tr, earth_rate=False)
    assert np.all(off.rate == 0) and np.all(off.dtheta == 0)
    assert np.abs(off.accel - [0, 0, G0]).max() < 1e-14


def test_static_tilted_reads_rotated_vectors():
    lat = -33 * DEG
    c = euler_to_dcm(1.1, 0.05, -0.08)
    tr = static_trajectory(StaticScene(lat, 0.0, 0.0, duration_s=1.0, heading_rad=1.1, pitch_rad=0.05,
                                       roll_rad=-0.08), dt_ns=5_000_000)
    imu = ideal_imu(tr)
    assert np.abs(imu.rate - c.T @ [0, U * math.cos(lat), U * math.sin(lat)]).max() < 1e-19
    assert np.abs(imu.accel - c.T @ [0, 0, G0]).max() < 1e-14


def _drive(*segs, heading=0.0, lat=45 * DEG, h=100.0, dt_ns=2_500_000):
    route = CarRoute(tuple(segs), lat_rad=lat, lon_rad=0.0, h_m=h, heading_rad=heading)
    return car_trajectory(route, dt_ns=dt_ns)


def test_turn_yaw_rate_on_z():
    """In a steady turn ω_Z = −ψ̇ + U sinφ + V_E tanφ/(R+h) (ψ̇ > 0 right; nose-left is +Z)."""
    tr = _drive(Straight(15.0, duration_s=5.0), Turn(-3.0, 0.25, ramp_s=2.0), Stop())
    imu = ideal_imu(tr)
    g = geodetic(tr)
    idx = np.flatnonzero(np.abs(tr.extra["yaw_rate_radps"] + 0.25) < 1e-15)
    assert len(idx) > 1000
    lat, ve = g.lat[idx], tr.vel_enu_mps[idx, 0]
    exp = 0.25 + U * np.sin(lat) + ve * np.tan(lat) / (R_EARTH + 100.0)
    w, _ = body_signals(tr, g, SPHERE)
    assert np.abs(w[idx, 2] - exp).max() < 1e-16
    # the 600 Hz samples inside the hold (control instants between grid points) read the same
    t_hold = (tr.t_ns[idx[0]] + 10**9, tr.t_ns[idx[-1]] - 10**9)
    sel = (imu.t_ctrl_ns > t_hold[0]) & (imu.t_ctrl_ns < t_hold[1])
    assert sel.sum() > 4000
    ref = np.interp(imu.t_ctrl_ns[sel], tr.t_ns, w[:, 2])  # only the transport term varies, slowly
    # linear interpolation of V_E tanφ/(R+h) errs by ≤ dt²/8 · v r² tanφ/(R+h) (V_E = v sin ψ)
    dt = tr.dt_ns * 1e-9
    assert np.abs(imu.rate[sel, 2] - ref).max() < dt**2 / 8 * 15 * 0.25**2 / (R_EARTH + 100) + 1e-16


def test_coriolis_east_moving_car():
    """Heading east at 20 m/s, 45°N: f_Up = g − 2U cosφ V_E − V_E²/(R+h),
    f_N = (2U sinφ + V_E tanφ/(R+h)) V_E."""
    lat, h, v = 45 * DEG, 100.0, 20.0
    tr = _drive(Straight(v, duration_s=20.0), heading=math.pi / 2, lat=lat, h=h)
    imu = ideal_imu(tr)
    f = imu.accel[imu.t_ctrl_ns > 22 * 10**9]  # cruise: the blend to 20 m/s takes π·20/3 s = 20.9 s
    assert len(f) > 6000
    assert np.abs(imu.lat - lat).max() < 1e-15
    fu = G0 - 2 * U * math.cos(lat) * v - v * v / (R_EARTH + h)
    fn = (2 * U * math.sin(lat) + v * math.tan(lat) / (R_EARTH + h)) * v
    assert np.abs(f[:, 2] - fu).max() < 1e-14  # a few ulp of g
    assert np.abs(f[:, 0] + fn).max() < 1e-15  # body X (right wing) points South
    assert np.abs(f[:, 1]).max() < 1e-15


# --------------------------------------------------------------------------- GNSS
def test_gnss_lever_arm_in_a_turn():
    r, v, arm = 0.2, 15.0, np.array([0.5, 2.0, 1.5])
    tr = _drive(Straight(v, duration_s=2.0), Turn(+4.0, r, ramp_s=2.0), Stop(), h=300.0)
    plain = ideal_gnss(tr, rate_hz=20)
    ant = ideal_gnss(tr, rate_hz=20, lever_arm_b=arm)
    yaw = np.interp(ant.t_ns, tr.t_ns, tr.extra["yaw_rate_radps"])
    hold = np.flatnonzero(np.abs(yaw - r) < 1e-15)
    assert len(hold) > 200
    # body ω = (0, 0, −r), v_B = (0, v, 0): antenna v_B + ω×l = (r l_y, v − r l_x, 0) — on an
    # Earth so large that the transport-rate terms (~|l|·v/R) vanish
    flat = dataclasses.replace(SPHERE, radius_m=1e15)
    speed = np.linalg.norm(ideal_gnss(tr, rate_hz=20, lever_arm_b=arm, earth=flat).vel_enu[hold], axis=1)
    assert np.abs(speed - math.hypot(r * arm[1], v - r * arm[0])).max() < 1e-12
    assert np.abs(ant.h - plain.h - arm[2]).max() < 1e-12
    # independent: the antenna's lat/lon, differenced, give its velocity. Bound: central-difference
    # error h²|r⃛|/6 on the antenna circle, plus |l|·v/R from mapping the offset at the CG's latitude
    dt, k = 0.05, hold[1:-1]
    rm = R_EARTH + plain.h[k]
    ve = (ant.lon[k + 1] - ant.lon[k - 1]) / (2 * dt) * rm * np.cos(plain.lat[k])
    vn = (ant.lat[k + 1] - ant.lat[k - 1]) / (2 * dt) * rm
    rho = math.hypot(v / r - arm[0], arm[1])  # antenna circle radius
    bound = dt**2 * rho * r**3 / 6 + np.linalg.norm(arm) * v / R_EARTH
    assert np.abs(np.stack([ve, vn], 1) - ant.vel_enu[k, :2]).max() < bound


def test_gnss_time_tags_and_values():
    tr = CIRCLE.trajectory(2_500_000, 10.0)
    g = ideal_gnss(tr, rate_hz=10, utc_start="2026-01-01T00:00:00.037Z", leap_seconds=18)
    start = dtm.datetime(2026, 1, 1, tzinfo=dtm.UTC) - dtm.datetime(1980, 1, 6, tzinfo=dtm.UTC)
    gps_t0_ns = (round(start.total_seconds()) + 18) * 10**9 + 37_000_000
    assert g.t_ns.dtype == np.int64 and g.gps_ns.dtype == np.int64
    assert g.t_ns[0] == 63_000_000 and np.all(np.diff(g.t_ns) == 100_000_000)
    assert np.array_equal(g.gps_ns - g.t_ns, np.full(len(g.t_ns), gps_t0_ns))
    assert np.all(g.gps_ns % 100_000_000 == 0)
    assert g.gps_week[0] == gps_t0_ns // (604_800 * 10**9)
    assert g.tow_ns[0] == (gps_t0_ns + 63_000_000) % (604_800 * 10**9)
    assert len(g.t_ns) == 100  # epochs 0.063 … 9.963 s
    _, vel, _, _, _, lat = CIRCLE.state(g.t_ns * 1e-9)
    assert np.abs(g.lat - lat).max() < 1e-15  # Hermite between samples: dt⁴|φ⁗|/384 ~ 1e-21
    assert np.abs(g.vel_enu - vel).max() < 1e-13  # dt⁴ v r⁴/384 ~ 1e-14
    assert np.all(g.h == CIRCLE.h0)
    with pytest.raises(HilnavError, match=r"allowed: \[1, 2, 4, 5, 8, 10, 16, 20\]"):
        ideal_gnss(tr, rate_hz=3)
    with pytest.raises(HilnavError, match="ISO-8601"):
        ideal_gnss(tr, utc_start="yesterday")
    with pytest.raises(HilnavError, match="lever_arm_b"):
        ideal_gnss(tr, lever_arm_b=[1.0, 2.0])


# --------------------------------------------------------------------------- mounting, errors
def test_mount_rotation():
    tr = CIRCLE.trajectory(2_500_000, 2.0)
    base = ideal_imu(tr)
    swap = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    m = swap @ rotvec_to_dcm(np.array([0.01, -0.02, 0.3]))
    got = ideal_imu(tr, mount=m)
    assert np.abs(got.dtheta - base.dtheta @ m.T).max() < 1e-17
    assert np.abs(got.accel - base.accel @ m.T).max() < 1e-14
    # the IMU attitude maps IMU-axis vectors to the same ENU vectors
    mid = np.einsum("nij,nj->ni", got.c_imu_l[1:], got.dv)
    ref = np.einsum("nij,nj->ni", base.c_bl[1:], base.dv)
    assert np.abs(mid - ref).max() < 1e-15
    for bad, match in ((np.diag([1.0, 1.0, -1.0]), "proper rotation"), (np.eye(3) * 1.1, "proper rotation"),
                       (np.eye(2), "3×3")):
        with pytest.raises(HilnavError, match=match):
            ideal_imu(tr, mount=bad)


def test_bad_imu_arguments():
    tr = CIRCLE.trajectory(10_000_000, 0.02)
    with pytest.raises(HilnavError, match="at least 4"):
        ideal_imu(tr)
    tr = CIRCLE.trajectory(2_500_000, 0.2)
    with pytest.raises(HilnavError, match="frame_dt_ns"):
        ideal_imu(tr, frame_dt_ns=0)
    with pytest.raises(HilnavError, match="control_sub"):
        ideal_imu(tr, control_sub=0)
    with pytest.raises(HilnavError, match="shorter than a frame"):
        ideal_imu(tr, frame_dt_ns=10**9)


def test_truth_at_frame_boundaries():
    tr = CIRCLE.trajectory(1_666_667, 2.0)  # boundaries fall between samples: interpolated truth
    imu = ideal_imu(tr)
    assert imu.t_truth_ns[0] == 0 and np.array_equal(imu.t_truth_ns[1:], imu.t_frame_ns)
    _, vel, _, c, _, lat = CIRCLE.state(imu.t_truth_ns * 1e-9)
    assert np.abs(imu.lat - lat).max() < 1e-15
    assert np.abs(imu.vel_enu - vel).max() < 1e-12
    assert np.linalg.norm(attitude_error(imu.c_bl, c), axis=1).max() < 1e-11


def test_gnss_lever_arm_velocity_is_the_derivative_of_the_antenna_position():
    """Review issue 4 minor: the antenna's velocity includes the transport-rate terms
    ω_EL × d − ρ(d) × v (the antenna's own ENU). Independent check: its lat/lon/h differenced
    with a 5-point stencil over the 20 Hz epochs (truncation ~1e-8, rounding ~5e-8 m/s) at 70°N,
    30 m/s, in a steady turn; the old v + C(ω × l) alone is off by ~1e-4 m/s (the test can fail)."""
    r, v, arm = 0.1, 30.0, np.array([3.0, 5.0, 4.0])
    tr = _drive(Straight(v, duration_s=2.0), Turn(+5.0, r, ramp_s=2.0), Stop(), lat=70 * DEG, h=300.0,
                heading=0.6)
    ant = ideal_gnss(tr, rate_hz=20, lever_arm_b=arm)
    yaw = np.interp(ant.t_ns, tr.t_ns, tr.extra["yaw_rate_radps"])
    k = np.flatnonzero(np.abs(yaw - r) < 1e-15)
    k = k[(k >= k[0] + 2) & (k <= k[-1] - 2)]
    assert len(k) > 300

    def d5(x: np.ndarray) -> np.ndarray:
        return (x[k - 2] - 8 * x[k - 1] + 8 * x[k + 1] - x[k + 2]) / (12 * 0.05)

    rr = R_EARTH + ant.h[k]
    ref = np.stack([d5(ant.lon) * rr * np.cos(ant.lat[k]), d5(ant.lat) * rr, d5(ant.h)], 1)
    # left: the first-order offset mapping's own error, ~|Ċ l|·|l|/R·(2 + tan φ) (= 2.4e-6 here)
    bound = r * np.linalg.norm(arm) ** 2 / R_EARTH * (2 + math.tan(70 * DEG))
    assert np.abs(ref - ant.vel_enu[k]).max() < bound, (np.abs(ref - ant.vel_enu[k]).max(), bound)
    plain = ideal_gnss(tr, rate_hz=20)
    tru = truth_at(tr, geodetic(tr), plain.t_ns)
    old = plain.vel_enu + np.einsum("nij,nj->ni", tru.c_bl, np.cross(tru.omega_bl_b, arm))
    assert np.abs(ref - old[k]).max() > 1e-5


# --------------------------------------------------------------------------- closure through the free INS
def _closure(imu, earth=SPHERE):
    from nav.strapdown import InsState, run_free_ins

    init = InsState(imu.lat[0], imu.lon[0], imu.h[0], imu.vel_enu[0], imu.c_imu_l[0])
    sol = run_free_ins(imu.dtheta, imu.dv, init, dt_ns=imu.frame_dt_ns, earth=earth, algorithm="two-sample")
    dv = np.abs(sol.v_enu - imu.vel_enu).max()
    da = np.linalg.norm(attitude_error(sol.c_bl, imu.c_imu_l), axis=1).max()
    return dv, da


def test_closure_car_loop_one_hour():
    """S1 on the built-in car loop (1 h, internal 100 Hz): |δV| < 0.01 m/s, |Φ| < 1e-5 rad."""
    imu = ideal_imu(car_trajectory(car_loop(), dt_ns=10_000_000))
    dv, da = _closure(imu)
    assert dv < 0.01 and da < 1e-5, (dv, da)


@pytest.mark.parametrize("earth", [SPHERE, WGS84])
def test_closure_short_route_tight(earth):
    """A 5-min route with turns, a hill and a mounted IMU at 400 Hz internal: much tighter.
    On WGS-84 too; and an INS on the other Earth model is visibly off (the test can fail)."""
    tr = _drive(Straight(15.0, duration_s=60.0), Turn(1.5, 0.3),
                Straight(20.0, duration_s=30.0, grade_rad=0.04), Turn(-2.0, 0.2),
                Straight(10.0, duration_s=30.0, grade_rad=0.0), Turn(1.0, 0.1),
                Stop(duration_s=20.0), dt_ns=2_500_000)
    m = rotvec_to_dcm(np.array([0.02, 0.3, -1.2]))
    imu = ideal_imu(tr, mount=m, earth=earth)
    dv, da = _closure(imu, earth)
    # measured 5.8e-6 m/s, 6.0e-9 rad (mostly the two-sample INS at 100 Hz); regression bound
    assert dv < 1e-5 and da < 1e-8, (dv, da)
    other = WGS84 if earth is SPHERE else SPHERE
    assert _closure(imu, other)[0] > 0.1


def test_closure_static_ten_minutes():
    sc = StaticScene(55 * DEG, 0.6, 150.0, duration_s=600.0, heading_rad=0.4, pitch_rad=0.01)
    tr = static_trajectory(sc, dt_ns=10_000_000)
    dv, da = _closure(ideal_imu(tr))
    # measured 1.5e-10 m/s, 3.2e-12 rad: the INS's own rounding on exact Earth-rate increments
    assert dv < 1e-9 and da < 1e-11, (dv, da)


def test_static_route_segment_keeps_position():
    tr = _drive(Static(30.0), dt_ns=10_000_000)
    g = ideal_gnss(tr, rate_hz=1)
    assert np.all(g.lat == 45 * DEG) and np.all(g.vel_enu == 0)


@pytest.mark.parametrize("earth", [SPHERE, WGS84], ids=["sphere", "wgs84"])
def test_geodetic_resumed_in_pieces_is_bit_identical(earth):
    """Each piece continues from the previous piece's carry (chunked render)."""
    from sim.trajectory import slice_trajectory as _slice

    traj = car_trajectory(car_loop(), dt_ns=10_000_000)  # ~1 h at 100 Hz
    whole = geodetic(traj, earth)
    cuts = [0, 1, 2, 777, 20_000, 20_001, 150_000, len(traj)]
    parts: list[Geodetic] = []
    carry = None
    for a, b in itertools.pairwise(cuts):
        g = geodetic(_slice(traj, a, b), earth, resume=carry)
        parts.append(g)
        carry = g.carry
    for k in ("lat", "lon", "h", "lat_rate", "lon_rate"):
        assert np.array_equal(np.concatenate([getattr(p, k) for p in parts]), getattr(whole, k)), k
    assert carry == whole.carry


def test_compiled_dcm_to_quat_gives_the_same_bits_as_nav_frames():
    rng = np.random.default_rng(1)
    phi = rng.normal(size=(20_000, 3)) * rng.choice([1e-9, 0.1, 1.0, 3.0], size=(20_000, 1))
    phi[:500] *= 3.1415 / np.linalg.norm(phi[:500], axis=1, keepdims=True)  # near π: the other branches
    c = rotvec_to_dcm(phi)
    a, b = dcm_to_quat(c), dcm_to_quat_fast(c)
    assert np.array_equal(a.view(np.uint64), b.view(np.uint64))
    assert np.all(b[:, 0] >= 0)


# ------------------------------------------------------------------- control steps (review issue 4 #2)
class ControlSteps:
    """Vertical motion whose acceleration a_j is held over each 10 ms frame (a digital pilot's
    controls, jumping on the frame boundaries), pitching at a constant rate w about body X.

    Sample k holds the right limit (the flight's convention: the derivative with the new
    controls). Exact f_B = C_L^B (0, 0, a_j + g) per frame, integrated by Gauss–Legendre.
    """

    dt_ns, per_frame, n_frames, w = 2_500_000, 4, 120, 0.3

    def __init__(self) -> None:
        rng = np.random.default_rng(4)
        self.a = rng.uniform(-2.0, 2.0, self.n_frames + 1)  # per frame (and one after the end)
        n = self.n_frames * self.per_frame + 1
        k = np.arange(n)
        j = k // self.per_frame
        tau = (k - j * self.per_frame) * self.dt_ns * 1e-9  # time into the frame
        aj = self.a[np.minimum(j, self.n_frames)]
        t_frame = FRAME * 1e-9
        v_start = np.concatenate([[0.0], np.cumsum(self.a * t_frame)])  # velocity at frame starts
        z_start = np.concatenate([[0.0], np.cumsum(v_start[:-1] * t_frame + 0.5 * self.a * t_frame**2)])
        jj = np.minimum(j, self.n_frames)
        vz = v_start[jj] + aj * tau
        z = z_start[jj] + v_start[jj] * tau + 0.5 * aj * tau**2
        t = k * self.dt_ns * 1e-9
        zero = np.zeros(n)
        self.traj = Trajectory(
            t0_ns=0, dt_ns=self.dt_ns, pos_enu_m=np.column_stack([zero, zero, z]),
            vel_enu_mps=np.column_stack([zero, zero, vz]), acc_enu_mps2=np.column_stack([zero, zero, aj]),
            c_bl=rotvec_to_dcm(np.column_stack([self.w * t, zero, zero])),
            omega_bl_b=np.column_stack([np.full(n, self.w), zero, zero]), origin=(0.9, 0.3, 100.0),
        )

    def f_b(self, t: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Specific force in B at times t (s) in frames j (the frame's own, left-side value)."""
        c = rotvec_to_dcm(np.column_stack([self.w * t, 0 * t, 0 * t]))
        up = np.zeros((len(t), 3))
        up[:, 2] = self.a[j] + G0
        return np.einsum("nji,nj->ni", c, up)

    def exact_dv(self) -> np.ndarray:
        x, wq = np.polynomial.legendre.leggauss(8)
        T = FRAME * 1e-9
        j = np.repeat(np.arange(self.n_frames), len(x))
        t = (j + 0.5 + 0.5 * np.tile(x, self.n_frames)) * T
        f = self.f_b(t, j) * np.tile(wq, self.n_frames)[:, None] * 0.5 * T
        return f.reshape(self.n_frames, len(x), 3).sum(axis=1)


def test_dv_across_control_steps_is_exact_to_quadrature_level():
    """Jumps of dV/dt on frame boundaries: Δv by parts (v_B differences + the continuous ω × v_B
    + C(g up) integral) is exact to ~1e-12; the plain cubic across the jumps is off ~1e-5 m/s
    per frame (the review's 400 Hz closure defect), so the test can fail."""
    m = ControlSteps()
    exact = m.exact_dv()
    broken = ideal_imu(m.traj, earth_rate=False, breaks=(m.per_frame, 0))
    plain = ideal_imu(m.traj, earth_rate=False)
    assert len(broken.dv) == m.n_frames
    assert np.abs(broken.dv - exact).max() < 1e-11, np.abs(broken.dv - exact).max()
    assert np.abs(plain.dv - exact).max() > 1e-5
    assert np.abs(broken.dtheta[:, 0] - m.w * FRAME * 1e-9).max() < 1e-15


def test_dtheta_across_rate_kinks_on_the_control_steps_is_exact():
    """A roll whose angular acceleration is held over each 10 ms frame (the autopilot's aileron
    and the wind both change on the frame boundaries only): ω is piecewise linear with kinks
    there. Δθ on stencils broken at the control steps is exact to rounding; the global cubic
    across the kinks is off by ~1e-7 rad per frame (the attitude closure error it caused)."""
    dt_ns, per, nf = 2_500_000, 4, 120
    rng = np.random.default_rng(11)
    alpha = rng.uniform(-2.0, 2.0, nf + 1)  # rad/s² per frame
    T = FRAME * 1e-9
    w0 = np.concatenate([[0.05], 0.05 + np.cumsum(alpha * T)])  # ω at the frame starts
    phi0 = np.concatenate([[0.0], np.cumsum(w0[:-1] * T + 0.5 * alpha * T**2)])
    k = np.arange(nf * per + 1)
    j = np.minimum(k // per, nf)
    tau = (k - j * per) * dt_ns * 1e-9
    w = w0[j] + alpha[j] * tau
    phi = phi0[j] + w0[j] * tau + 0.5 * alpha[j] * tau**2
    zero, z3 = np.zeros(len(k)), np.zeros((len(k), 3))
    traj = Trajectory(t0_ns=0, dt_ns=dt_ns, pos_enu_m=z3, vel_enu_mps=z3, acc_enu_mps2=z3,
                      c_bl=rotvec_to_dcm(np.column_stack([phi, zero, zero])),
                      omega_bl_b=np.column_stack([w, zero, zero]), origin=(0.9, 0.3, 100.0))  # fmt: skip
    exact = w0[:nf] * T + 0.5 * alpha[:nf] * T**2
    broken = ideal_imu(traj, earth_rate=False, breaks=(per, 0))
    plain = ideal_imu(traj, earth_rate=False)
    assert np.abs(broken.dtheta[:, 0] - exact).max() < 1e-16
    assert np.abs(plain.dtheta[:, 0] - exact).max() > 1e-8


@pytest.mark.parametrize(("per", "acc_tol"), [(4, 1e-8), (2, 1e-8), (1, 1e-4)])
def test_control_samples_at_two_and_one_internal_steps_per_frame(per: int, acc_tol: float) -> None:
    """At 200 Hz (2 steps per 10 ms frame) and 100 Hz (1) the one-sided stencils of dV/dt had
    2 and 1 nodes: the 600 Hz accelerometer samples were a linear extrapolation and a constant
    (all six of a frame equal), the gyro samples likewise although ω is continuous (15 °/h
    error on the 200 Hz cross-country). Now ω uses the continuous broken stencils, and f_B with
    fewer than 3 steps per frame comes by parts (dv_B/dt of v_B's Hermite polynomial through its
    values and the known slopes f_B − g, plus the continuous rest g): measured 3.7e-12
    (one-sided, 4 steps) / 3.2e-9 / 1.3e-5 m/s² at 4/2/1 steps per frame on a pitching vertical
    motion with per-frame acceleration jumps (one-sided at 2 and 1: ~3e-5 / 3.5e-2; the plain
    derivative of v_B's Lagrange polynomial 4.4e-6 / 5.8e-3), and a kinked ω is sampled exactly."""

    class Coarse(ControlSteps):
        dt_ns, per_frame = FRAME // per, per

    m = Coarse()
    imu = ideal_imu(m.traj, earth_rate=False, breaks=(per, 0))
    t = imu.t_ctrl_ns
    ref = m.f_b(t * 1e-9, (t - 1) // FRAME)
    assert np.abs(imu.accel - ref).max() < acc_tol
    within = imu.accel[:, 2].reshape(-1, 6)  # the six samples of each frame differ (not a constant)
    assert np.all(np.ptp(within, axis=1) > 0)
    # a roll whose ω is piecewise linear with kinks on the frame boundaries: sampled exactly
    rng = np.random.default_rng(5)
    nf, T = 40, FRAME * 1e-9
    alpha = rng.uniform(-2.0, 2.0, nf + 1)
    w0 = np.concatenate([[0.05], 0.05 + np.cumsum(alpha * T)])
    phi0 = np.concatenate([[0.0], np.cumsum(w0[:-1] * T + 0.5 * alpha * T**2)])
    k = np.arange(nf * per + 1)
    j = np.minimum(k // per, nf)
    tau = (k - j * per) * (FRAME // per) * 1e-9
    zero, z3 = np.zeros(len(k)), np.zeros((len(k), 3))
    traj = Trajectory(t0_ns=0, dt_ns=FRAME // per, pos_enu_m=z3, vel_enu_mps=z3, acc_enu_mps2=z3,
                      c_bl=rotvec_to_dcm(np.column_stack([phi0[j] + w0[j] * tau + 0.5 * alpha[j] * tau**2,
                                                          zero, zero])),
                      omega_bl_b=np.column_stack([w0[j] + alpha[j] * tau, zero, zero]),
                      origin=(0.9, 0.3, 100.0))  # fmt: skip
    roll = ideal_imu(traj, earth_rate=False, breaks=(per, 0))
    tq = roll.t_ctrl_ns
    jq = (tq - 1) // FRAME  # the frame a sample closes or lies in (left limit on the boundary)
    exact = w0[jq] + alpha[jq] * (tq - jq * FRAME) * 1e-9
    assert np.abs(roll.rate[:, 0] - exact).max() < 1e-15


def test_accel_samples_take_the_frame_they_close():
    """600 Hz accelerometer samples never mix two frames' controls: the one on a frame end is
    that frame's left limit, the others are the frame's own (smooth) specific force."""
    m = ControlSteps()
    imu = ideal_imu(m.traj, earth_rate=False, breaks=(m.per_frame, 0))
    t = imu.t_ctrl_ns
    j = (t - 1) // FRAME  # the frame each sample belongs to (the end belongs to its frame)
    ref = m.f_b(t * 1e-9, j)
    assert np.abs(imu.accel - ref).max() < 1e-6  # a cubic of the smooth C(t)ᵀ up within the frame
    ends = t % FRAME == 0
    assert np.abs(imu.accel[ends] - ref[ends]).max() < 1e-6
    plain = ideal_imu(m.traj, earth_rate=False)
    assert np.abs(plain.accel - ref).max() > 0.1  # across the jumps: off by a fraction of a_j


def test_increments_need_four_samples():
    m = ControlSteps()
    short = dataclasses.replace(m.traj, pos_enu_m=m.traj.pos_enu_m[:3], vel_enu_mps=m.traj.vel_enu_mps[:3],
                                acc_enu_mps2=m.traj.acc_enu_mps2[:3], c_bl=m.traj.c_bl[:3],
                                omega_bl_b=m.traj.omega_bl_b[:3])  # fmt: skip
    geo = geodetic(short, SPHERE)
    for fn in (imu_increments, imu_increments_split):
        with pytest.raises(HilnavError, match="at least 4 trajectory samples, got 3"):
            fn(short, geo, SPHERE, np.array([0, FRAME // 4]), np.array([1]), breaks=(4, 0))


def test_breaks_need_a_positive_period():
    m = ControlSteps()
    with pytest.raises(HilnavError, match="breaks"):
        ideal_imu(m.traj, breaks=(0, 0))


def test_render_shortcuts_give_the_same_bits_as_the_general_paths():
    """The render's fast paths equal the general ones bit for bit: `_locate_all` (stepping from the
    previous offset) == `_locate` per offset, sorted or not, up to the last sample; the split
    increments == imu_increments' columns (with breaks); truth_at(views=True) == its gathered
    copies; dcm_to_quat_fast of a strided view == of a contiguous copy."""
    from sim import ideal_sensors as ids
    from sim import increments as inc

    rng = np.random.default_rng(4)
    dt, n = 2_500_000, 801
    for offs in (np.sort(rng.integers(0, (n - 1) * dt + 1, 500)), rng.integers(0, (n - 1) * dt + 1, 500),
                 np.arange(0, (n - 1) * dt + 1, 1_666_667), np.array([0, (n - 1) * dt, 3, 3, (n - 1) * dt])):
        for every, phase in ((0, 0), (4, 1), (6, 5), (1, 0)):
            ks, ss, rs = inc._locate_all(offs.astype(np.int64), dt, n, every, phase)
            ref = [inc._locate(int(o), dt, n) for o in offs]
            assert ks.tolist() == [k for k, _ in ref] and ss.tolist() == [s for _, s in ref]
            assert rs.tolist() == [(k + phase) % every if every else 0 for k, _ in ref]
    tr = CIRCLE.trajectory(dt, 2.0)
    geo = geodetic(tr)
    bounds = np.arange(0, 199, dtype=np.int64) * FRAME + 3 * dt
    q = np.arange(1, 6 * 198 + 1, dtype=np.int64)
    t_ctrl = 3 * dt + (2 * q * FRAME + 6) // 12
    for br in (None, (4, 1), (4, 0)):
        inc, ctrl = ids.imu_increments(tr, geo, SPHERE, bounds, t_ctrl, br)
        split = ids.imu_increments_split(tr, geo, SPHERE, bounds, t_ctrl, br)
        for got, want in zip(split, (inc[:, :3], inc[:, 3:], ctrl[:, :3], ctrl[:, 3:]), strict=True):
            assert got.flags.c_contiguous and np.array_equal(got, want)
    t = np.arange(5, 700, 4, dtype=np.int64) * dt
    a, b = truth_at(tr, geo, t), truth_at(tr, geo, t, views=True)
    for f in dataclasses.fields(a):
        assert np.array_equal(getattr(a, f.name), getattr(b, f.name)), f.name
    assert np.shares_memory(b.c_bl, tr.c_bl) and not np.shares_memory(a.c_bl, tr.c_bl)
    assert np.array_equal(dcm_to_quat_fast(b.c_bl), dcm_to_quat_fast(np.ascontiguousarray(b.c_bl)))


def test_sample_kernel_equals_the_term_by_term_reference():
    """_sample's unrolled 2-, 3- and 4-node sums give the bits of the plain loop (v = w0·f0; v +=
    w1·f1; …), here in Python from the same node and weight functions, for breaks that leave
    segments of 2, 3 and 4+ nodes (JUMP and CONTINUOUS) and times on and between samples."""
    from sim import increments as inc
    from sim import sampling as smp

    rng = np.random.default_rng(9)
    dt, n = 5_000_000, 60
    f = rng.normal(size=(n, 6))
    t = np.concatenate([np.sort(rng.integers(0, (n - 1) * dt + 1, 300)), np.arange(0, (n - 1) * dt + 1, dt)])
    for every, phase, kind in ((2, 0, inc.JUMP), (2, 1, inc.CONTINUOUS), (3, 2, inc.JUMP), (0, 0, 0),
                               (5, 0, inc.CONTINUOUS), (1, 0, inc.JUMP)):
        got = smp._sample(f, dt, t, every, phase, kind)
        for q, off in enumerate(t):
            k, s = inc._locate(int(off), dt, n)
            if every > 0 and s == 0.0 and k > 0 and (k + phase) % every == 0:
                k, s = k - 1, 1.0
            j0, mm = inc._nodes(k, n, every, phase, kind)
            w = inc._basis_m(mm, k - j0 + s)
            for c in range(6):
                v = w[0] * f[j0, c]
                for i in range(1, mm):
                    v += w[i] * f[j0 + i, c]
                assert got[q, c] == v, (every, kind, q, c)
