"""sim.speed_profile and sim.kinematic: car route profiles (smooth, analytic, self-consistent), the
built-in loop, static scene."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nav.constants import DEG
from nav.exceptions import HilnavError
from nav.frames import dcm_to_euler, euler_to_dcm, orthogonality_error, rotvec_to_dcm
from sim.kinematic import CarRun, StaticScene, car_trajectory, static_trajectory
from sim.scene import load_scene
from sim.speed_profile import (
    CarRoute,
    Static,
    Stop,
    Straight,
    Turn,
    closing_blocks_route,
    compile_route,
    evaluate,
)
from sim.vehicles.car import car_route_of

LAT = 45.0 * DEG

def car_loop() -> CarRoute:
    """The route of the built-in ``car-loop`` scene, as ``hilnav sim render car-loop`` drives it."""
    return car_route_of(load_scene("car-loop").scene)



def _route(*segs, heading=0.0, grade=0.0) -> CarRoute:
    return CarRoute(segments=tuple(segs), lat_rad=LAT, lon_rad=0.3, h_m=100.0, heading_rad=heading,
                    grade_rad=grade)


SHORT = _route(
    Static(5.0),
    Straight(12.0, duration_s=10.0, accel_mps2=2.0),
    Turn(+90 * DEG, 0.3, ramp_s=2.0),
    Straight(15.0, duration_s=5.0, grade_rad=0.05, grade_ramp_s=4.0),
    Turn(-60 * DEG, 0.15, ramp_s=1.0),
    Straight(15.0, length_m=60.0, grade_rad=0.0, grade_ramp_s=3.0),
    Stop(duration_s=3.0),
)


@pytest.fixture(scope="module")
def short_traj():
    return car_trajectory(SHORT, dt_ns=2_000_000)


def test_grid_and_shapes(short_traj):
    tr = short_traj
    pieces = compile_route(SHORT)
    assert len(tr) == pieces.duration_ns // 2_000_000 + 1
    assert tr.t_ns.dtype == np.int64 and tr.t_ns[1] - tr.t_ns[0] == 2_000_000
    assert tr.origin == (LAT, 0.3, 100.0)
    assert float(np.max(orthogonality_error(tr.c_bl))) < 1e-14


def test_kernel_matches_vectorised_profile(short_traj):
    """The numba sampler and the numpy `evaluate` give the same profile and kinematics."""
    tr = short_traj
    pr = evaluate(compile_route(SHORT), tr.t_ns - tr.t0_ns)
    e = tr.extra
    for key, ref in (("speed_mps", pr.v), ("heading_rad", pr.psi), ("yaw_rate_radps", pr.r),
                     ("grade_rad", pr.th)):
        assert np.abs(e[key] - ref).max() < 1e-12, key
    assert np.array_equal(e["segment"], pr.seg)
    ct, st = np.cos(pr.th), np.sin(pr.th)
    assert np.abs(tr.omega_bl_b - np.stack([pr.thd, -pr.r * st, -pr.r * ct], -1)).max() < 1e-14
    assert np.abs(tr.c_bl - euler_to_dcm(pr.psi, pr.th, 0 * pr.th)).max() < 1e-12


def test_acceleration_is_the_derivative_of_velocity(short_traj):
    """Analytic dV/dt against a 4th-order central difference of the analytic velocity."""
    tr = short_traj
    h = 1e-3  # s, evaluate the profile off-grid
    pieces = compile_route(SHORT)
    t = tr.t_ns[2:-2].astype(float)
    v = [evaluate(pieces, t + k * h * 1e9) for k in (-2, -1, 1, 2)]
    def vel(p):
        return p.v[:, None] * np.stack(
            [np.cos(p.th) * np.sin(p.psi), np.cos(p.th) * np.cos(p.psi), np.sin(p.th)], -1)
    fd = (vel(v[0]) - 8 * vel(v[1]) + 8 * vel(v[2]) - vel(v[3])) / (12 * h)
    err = np.abs(fd - tr.acc_enu_mps2[2:-2])
    # away from piece boundaries (where the jerk jumps) the difference is ~h⁴·v⁽⁵⁾
    assert np.percentile(err, 99) < 1e-8
    # a stencil straddling a jerk jump ΔJ errs by ≤ h·ΔJ/6; the largest jump of SHORT is v ψ̈ = 3.53 m/s³
    assert err.max() <= h * 3.6 / 6


def test_attitude_integrates_the_body_rate(short_traj):
    """C_{k+1} = C_k exp([∫ω dt ×]) with ω the analytic body rate (Simpson on half steps)."""
    tr = short_traj
    pieces = compile_route(SHORT)
    dt = tr.dt_ns * 1e-9
    mid = evaluate(pieces, tr.t_ns[:-1] + tr.dt_ns / 2)
    w_mid = np.stack([mid.thd, -mid.r * np.sin(mid.th), -mid.r * np.cos(mid.th)], -1)
    theta = dt / 6 * (tr.omega_bl_b[:-1] + 4 * w_mid + tr.omega_bl_b[1:])
    pred = tr.c_bl[:-1] @ rotvec_to_dcm(theta)  # exact: ω keeps its direction within each step here
    err = np.abs(pred - tr.c_bl[1:]).max(axis=(1, 2))
    assert np.percentile(err, 99) < 1e-13
    # Simpson on a step holding a piece boundary (ψ̈ jumps by ≤ 0.236 rad/s²) errs by ≤ Δψ̈·dt²/12
    assert err.max() < 0.236 * dt**2 / 12


def test_position_integrates_velocity(short_traj):
    tr = short_traj
    dt = tr.dt_ns * 1e-9
    # Hermite-corrected trapezoid with the analytic acceleration, 4th order
    d = 0.5 * dt * (tr.vel_enu_mps[:-1] + tr.vel_enu_mps[1:]) + dt * dt / 12 * (
        tr.acc_enu_mps2[:-1] - tr.acc_enu_mps2[1:])
    assert np.abs(np.diff(tr.pos_enu_m, axis=0) - d).max() < 1e-9


def test_profiles_are_continuous(short_traj):
    """v, ψ̇ are C¹: acceleration and body rate change by at most (max jerk)·dt between samples.

    Largest jerk of SHORT: v ψ̈ in the −60° turn, 15 · 0.15 π/(2·1 s) = 3.53 m/s³ (< 5); a jump
    in acceleration would be of order 1 m/s², 100× the bound. Largest yaw acceleration: r π/(2·ramp)
    = 0.236 rad/s² in both turns.
    """
    tr = short_traj
    dt = tr.dt_ns * 1e-9
    assert np.linalg.norm(np.diff(tr.acc_enu_mps2, axis=0), axis=1).max() < 5.0 * dt
    yaw_acc_max = 0.3 * math.pi / (2 * 2.0)
    assert np.linalg.norm(np.diff(tr.omega_bl_b, axis=0), axis=1).max() <= yaw_acc_max * dt * 1.01


def test_turn_heading_speed_and_sign(short_traj):
    tr = short_traj
    e = tr.extra
    seg = e["segment"]
    after_first_turn = np.flatnonzero(seg == 3)[0]
    assert e["heading_rad"][after_first_turn] == pytest.approx(90 * DEG, abs=1e-9)
    assert e["heading_rad"][-1] == pytest.approx(30 * DEG, abs=1e-9)
    in_turn = seg == 2
    assert np.all(e["yaw_rate_radps"][in_turn] >= 0)
    assert e["yaw_rate_radps"][in_turn].max() == pytest.approx(0.3)
    # right turn: ω_Z = −ψ̇ (nose left is +Z); level road here
    assert np.allclose(tr.omega_bl_b[in_turn, 2], -e["yaw_rate_radps"][in_turn], atol=1e-15)
    # velocity along the body forward axis, no side slip
    fwd = tr.c_bl[:, :, 1]
    assert np.allclose(tr.vel_enu_mps, fwd * e["speed_mps"][:, None], atol=1e-12)
    psi = dcm_to_euler(tr.c_bl)[:, 0]
    assert np.allclose(np.unwrap(psi), e["heading_rad"], atol=1e-12)


def test_short_turn_shortens_its_ramps():
    tr = car_trajectory(_route(Straight(10.0, duration_s=1.0), Turn(-10 * DEG, 0.3, ramp_s=2.0), Stop()),
                        dt_ns=1_000_000)
    e = tr.extra
    assert e["heading_rad"][-1] == pytest.approx(-10 * DEG, abs=1e-9)
    assert e["yaw_rate_radps"].min() == pytest.approx(-0.3, abs=1e-6)  # peak reached, no hold
    assert np.sum(e["yaw_rate_radps"] < 0) * 1e-3 == pytest.approx(2 * 10 * DEG / 0.3, abs=2e-3)


def test_grade_and_length(short_traj):
    tr = short_traj
    e = tr.extra
    seg = e["segment"]
    on_grade = (seg == 3) & (np.abs(e["grade_rad"] - 0.05) < 1e-15)
    assert on_grade.sum() > 100
    assert np.allclose(tr.vel_enu_mps[on_grade, 2], 15 * math.sin(0.05), atol=1e-12)
    assert np.allclose(dcm_to_euler(tr.c_bl[on_grade])[:, 1], 0.05, atol=1e-12)
    # the cruise of Straight(length_m=60) after its grade ramp covers 60 m
    cruise = np.flatnonzero((seg == 5) & (e["grade_rad"] == 0.0) & (e["speed_mps"] == 15.0))
    s = np.cumsum(np.linalg.norm(np.diff(tr.pos_enu_m, axis=0), axis=1))
    assert s[cruise[-1] - 1] - s[cruise[0] - 1] == pytest.approx(60.0 - 15 * 0.002, abs=0.05)


def test_stop_and_static_are_at_rest(short_traj):
    tr = short_traj
    seg = tr.extra["segment"]
    for s in (0,):
        idx = seg == s
        assert np.all(tr.vel_enu_mps[idx] == 0) and np.all(tr.acc_enu_mps2[idx] == 0)
    tail = np.flatnonzero(seg == 6)[-int(2.9 / 0.002):]
    assert np.all(tr.vel_enu_mps[tail] == 0.0) and np.all(tr.omega_bl_b[tail] == 0.0)


def test_closing_blocks_route_shape_and_closure():
    route = closing_blocks_route()
    tr = car_trajectory(route, dt_ns=10_000_000)
    e = tr.extra
    dur = (len(tr) - 1) * tr.dt_ns * 1e-9
    assert 3300 < dur < 3900
    # ≥ 5 min static at the start
    moving = np.flatnonzero(e["speed_mps"] > 0)
    assert moving[0] * tr.dt_ns * 1e-9 >= 300.0
    # turns of both signs with peak yaw rates 0.1–0.3 rad/s
    r = e["yaw_rate_radps"]
    assert r.max() == pytest.approx(0.3) and r.min() == pytest.approx(-0.2)
    turns = [s for s in route.segments if isinstance(s, Turn)]
    assert all(0.1 <= t.yaw_rate_radps <= 0.3 for t in turns)
    assert sum(t.angle_rad > 0 for t in turns) >= 8 and sum(t.angle_rad < 0 for t in turns) >= 8
    # long straights: runs of zero yaw rate at speed ≥ 300 s
    straight = (r == 0) & (e["speed_mps"] > 0)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], straight.astype(int), [0]])))
    runs = (edges[1::2] - edges[::2]) * tr.dt_ns * 1e-9
    assert np.sum(runs >= 300.0) >= 4
    # closes back on the start: position, heading, height
    assert np.linalg.norm(tr.pos_enu_m[-1]) < 1e-3
    assert e["heading_rad"][-1] == pytest.approx(2 * math.pi, abs=1e-8)
    assert np.abs(tr.pos_enu_m[:, 2]).max() > 5.0  # the hill exists
    assert np.all(tr.vel_enu_mps[-1] == 0)


def test_static_scene():
    sc = StaticScene(lat_rad=0.9, lon_rad=-2.0, h_m=50.0, duration_s=2.0, heading_rad=1.0,
                     pitch_rad=0.02, roll_rad=-0.01)
    tr = static_trajectory(sc, dt_ns=10_000_000)
    assert len(tr) == 201
    assert np.all(tr.vel_enu_mps == 0) and np.all(tr.omega_bl_b == 0) and np.all(tr.pos_enu_m == 0)
    assert np.array_equal(tr.c_bl[0], euler_to_dcm(1.0, 0.02, -0.01))
    assert np.array_equal(tr.c_bl[-1], tr.c_bl[0])
    with pytest.raises(HilnavError, match="duration_s"):
        static_trajectory(StaticScene(0.9, 0.0, 0.0, duration_s=-1.0))
    with pytest.raises(HilnavError, match="lat_rad"):
        static_trajectory(StaticScene(2.0, 0.0, 0.0, duration_s=1.0))


@pytest.mark.parametrize(
    ("segs", "match"),
    [
        ((Straight(10.0, duration_s=5.0), Static(5.0)), r"segment 1 \(Static\).*moving"),
        ((Turn(90 * DEG, 0.2),), r"segment 0 \(Turn\).*at rest"),
        ((Straight(10.0, duration_s=1.0), Turn(1.0, 1.1)), r"segment 1 \(Turn\): yaw_rate_radps.*60"),
        ((Straight(10.0, duration_s=1.0), Turn(0.0, 0.2)), r"segment 1 \(Turn\): angle_rad"),
        ((Straight(10.0, duration_s=1.0), Turn(1.0, -0.2)), r"segment 1 \(Turn\): yaw_rate_radps"),
        ((Straight(10.0, duration_s=1.0, length_m=5.0),), r"segment 0 \(Straight\).*exactly one"),
        ((Straight(10.0, accel_mps2=0.0, duration_s=1.0),), r"segment 0 \(Straight\): accel_mps2"),
        ((Straight(float("nan"), duration_s=1.0),), r"speed_mps"),
        ((Straight(10.0, duration_s=1.0, grade_rad=0.5),), r"grade_rad"),
        ((Static(-3.0),), r"segment 0 \(Static\): duration_s"),
        (("drive",), r"unknown segment type"),
        ((), r"no segments"),
    ],
)
def test_bad_routes_name_the_segment(segs, match):
    with pytest.raises(HilnavError, match=match):
        car_trajectory(_route(*segs), dt_ns=10_000_000)


def test_bad_dt():
    with pytest.raises(HilnavError, match="dt_ns"):
        car_trajectory(SHORT, dt_ns=0)
    with pytest.raises(HilnavError, match="dt_ns"):
        car_trajectory(SHORT, dt_ns=2.5e6)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- spans (chunked render)
def _same(a, b) -> None:
    assert a.t0_ns == b.t0_ns and a.dt_ns == b.dt_ns and len(a) == len(b)
    for k in ("pos_enu_m", "vel_enu_mps", "acc_enu_mps2", "c_bl", "omega_bl_b"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert a.extra.keys() == b.extra.keys()
    for k in a.extra:
        assert np.array_equal(a.extra[k], b.extra[k]), k


def _cat(parts):
    from sim.trajectory import Trajectory

    f = parts[0]
    cols = ("pos_enu_m", "vel_enu_mps", "acc_enu_mps2", "c_bl", "omega_bl_b")
    extra = {k: np.concatenate([p.extra[k] for p in parts]) for k in f.extra}
    return Trajectory(f.t0_ns, f.dt_ns, *(np.concatenate([getattr(p, k) for p in parts]) for k in cols),
                      origin=f.origin, extra=extra)


def test_spans_with_carried_position_are_bit_identical_to_one_run(short_traj):
    run = CarRun(SHORT, dt_ns=2_000_000, t0_ns=0)
    assert run.n_samples == len(short_traj)
    rng = np.random.default_rng(3)
    parts = []
    while run.samples_done < run.n_samples:
        parts.append(run.advance(int(rng.integers(1, 4000))))
    assert len(parts) > 3
    assert len(run.advance(10)) == 0  # past the end: empty
    _same(_cat(parts), short_traj)
    # one span [k0, k1) from a carried position, and the same span integrated from the start
    k0, k1 = 7_001, 9_500
    pos0 = short_traj.pos_enu_m[k0]
    a = car_trajectory(SHORT, dt_ns=2_000_000, k0=k0, k1=k1, pos0_m=pos0)
    b = car_trajectory(SHORT, dt_ns=2_000_000, k0=k0, k1=k1)
    whole = short_traj
    from sim.trajectory import slice_trajectory as _slice

    _same(a, _slice(whole, k0, k1))
    _same(b, _slice(whole, k0, k1))
    assert a.t0_ns == k0 * 2_000_000
    with pytest.raises(HilnavError, match="k0 <= k1"):
        car_trajectory(SHORT, dt_ns=2_000_000, k0=10, k1=5)


def test_car_loop_is_the_builtin_scenes_route():
    """car_loop() is what `hilnav sim render car-loop` drives (review issue 4 gap)."""
    from sim.scene import load_scene
    from sim.vehicles.source import vehicle_source

    sc = load_scene("car-loop").scene
    route = car_loop()
    assert len(route.segments) == len(sc.route or []) > 40
    assert route.lat_rad == pytest.approx(sc.initial.lat_deg * DEG) and route.h_m == sc.initial.h_m
    tr = car_trajectory(route, dt_ns=sc.dt_ns)
    src = vehicle_source(sc).take(20_000)
    for k in ("pos_enu_m", "vel_enu_mps", "c_bl", "omega_bl_b"):
        assert np.array_equal(getattr(tr, k)[:20_000], getattr(src, k)), k
    assert (len(tr) - 1) * tr.dt_ns * 1e-9 == pytest.approx(sc.scene.duration_s, abs=15.0)
