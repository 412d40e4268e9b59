"""Car routes from waypoints (sim.waypoints.plan_waypoints, scene ``[[waypoints]]``/``[drive]``):
the path follows the polyline and the planned fillets, the limits hold, stops stand still,
turns of both signs, ideal closure through the free INS, and bad files give named errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from nav.constants import DEG
from nav.earth import SPHERE, WGS84
from nav.exceptions import HilnavError
from nav.frames import attitude_error
from sim.kinematic import car_trajectory
from sim.scene import SCENE_DIR, load_scene
from sim.speed_profile import (
    MAX_SPEED_MPS,
    MAX_YAW_RATE_RADPS,
    MIN_SPEED_MPS,
    CarRoute,
    Straight,
    compile_route,
    evaluate,
)
from sim.vehicles.car import waypoint_route_of
from sim.waypoints import (
    STOP_SNAP_M,
    DriveLimits,
    Waypoint,
    WaypointRoute,
    geodetic_to_local_en,
    latlon_landing_error_m,
    plan_waypoints,
)

DT_NS = 5_000_000
LIM = DriveLimits(speed_mps=14.0, lat_accel_mps2=2.5, accel_mps2=1.2, decel_mps2=2.0,
                  yaw_accel_radps2=12 * DEG, max_yaw_rate_radps=25 * DEG, stop_turn_speed_mps=4.0,
                  max_cut_m=40.0)  # wide corners: the fit of short legs, not the cut, slows node 1
#: an open route: right and left corners, a slowed corner (short legs), a stop on a straight,
#: a stop at a corner, speed changes, a gentle bend, a dwell at the start and at the end
POINTS = (
    Waypoint(0.0, 0.0, speed_mps=18.0, stop_s=8.0),
    Waypoint(0.0, 600.0),  # right, 90°
    Waypoint(180.0, 630.0, speed_mps=12.0),  # left (a short leg: the corners before it slowed)
    Waypoint(330.0, 900.0),  # right
    Waypoint(600.0, 900.0, stop_s=6.0),  # stop on the straight (collinear)
    Waypoint(900.0, 900.0, stop_s=4.0, speed_mps=16.0),  # stop, then a right corner from rest
    Waypoint(900.0, 400.0),  # right
    Waypoint(500.0, 380.0, stop_s=5.0),  # gentle bend end: the route's end
)
ROUTE = WaypointRoute(POINTS, lat_rad=52 * DEG, lon_rad=13 * DEG, h_m=40.0, limits=LIM)


@pytest.fixture(scope="module")
def plan():
    return plan_waypoints(ROUTE)


@pytest.fixture(scope="module")
def traj(plan):
    return car_trajectory(plan.route, dt_ns=DT_NS)


def _dist_to_polyline(p: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Horizontal distance of points p (N, 2) to the polyline through xy (M, 2)."""
    a, b = xy[:-1], xy[1:]
    ab = b - a
    t = np.clip(np.einsum("nmk,mk->nm", p[:, None, :] - a[None], ab) / np.einsum("mk,mk->m", ab, ab), 0, 1)
    near = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(p[:, None, :] - near, axis=-1).min(axis=1)


def _dist_to_line(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance of point q to the infinite line through a and b (2-D)."""
    u = (b - a) / np.linalg.norm(b - a)
    w = q - a
    return float(abs(w[0] * u[1] - w[1] * u[0]))


def _straights(plan) -> np.ndarray:
    """The polyline the straights lie on: the points, each merged arc's run replaced by its vertex."""
    out, k, arcs = [], 0, {c.node: c for c in plan.corners if c.nodes}
    while k < len(plan.points_en_m):
        if k in arcs:
            out.append(arcs[k].vertex_en_m)
            k = arcs[k].nodes[-1] + 1
        else:
            out.append(plan.points_en_m[k])
            k += 1
    return np.array(out, dtype=float)


def _roles(plan, traj) -> np.ndarray:
    return np.array(plan.segment_role)[traj.extra["segment"]]


def test_plan_has_both_turn_signs_a_slowed_corner_and_stops(plan, traj):
    signs = {math.copysign(1, c.angle_rad) for c in plan.corners}
    assert signs == {-1.0, 1.0}
    r = traj.extra["yaw_rate_radps"]
    assert r.max() > 0.05 and r.min() < -0.05
    # right turn ψ̇ > 0 ⇒ ω_Z = −ψ̇ (level road): the sign convention of the segment routes
    assert np.allclose(traj.omega_bl_b[:, 2], -r, atol=1e-15)
    by_node = {c.node: c for c in plan.corners}
    assert set(by_node) == {1, 2, 3, 5, 6}  # node 4 is collinear: no corner
    # the 182-m leg between waypoints 1 and 2 cannot hold both fillets at 18 and 12 m/s: the faster
    # corner is slowed to fit, the slower one keeps its speed
    assert by_node[1].speed_mps < 18.0 * 0.95 and by_node[2].speed_mps == 12.0
    leg = plan.legs[1]
    assert leg.start_m + (leg.length_m - leg.end_m) + math.pi * (leg.v_peak**2 - leg.v_end**2) / (
        4 * LIM.decel_mps2) <= leg.length_m + 1e-6
    assert by_node[5].speed_mps == LIM.stop_turn_speed_mps  # a corner taken from a stop
    assert plan.route.heading_rad == 0.0  # starts along the first leg (north)
    assert plan.legs[0].v_peak == 18.0 and plan.legs[4].v_peak <= 12.0 and plan.legs[5].v_peak == 16.0


def test_path_follows_the_polyline_and_the_planned_fillets(plan, traj):
    """On the straights the car is on the polyline (< 10 µm); in each corner its closest approach
    to the waypoint is the planned apex distance (< 1 mm), reached at the planned apex point, and
    it leaves/joins the legs at the planned tangent points, heading along the legs."""
    p = traj.pos_enu_m[:, :2]
    xy = plan.points_en_m
    d = _dist_to_polyline(p, xy)
    role = _roles(plan, traj)
    turn = role == "turn"
    assert d[~turn].max() < 1e-5, d[~turn].max()  # measured 4e-8 m
    assert np.abs(traj.pos_enu_m[:, 2]).max() == 0.0  # level
    seg = traj.extra["segment"]
    for c in plan.corners:
        s = next(i for i, (n, r) in enumerate(zip(plan.segment_node, plan.segment_role, strict=True))
                 if n == c.node and r == "turn")
        idx = np.flatnonzero(seg == s)
        dv = np.linalg.norm(p[idx] - xy[c.node], axis=1)
        step = c.speed_mps * DT_NS * 1e-9
        assert dv.min() == pytest.approx(c.apex_m, abs=1e-3)
        assert np.linalg.norm(p[idx[np.argmin(dv)]] - c.apex_en_m) < step
        # symmetric about the bisector: at the apex it is apex·cos(Δψ/2) from both legs' lines (the
        # sample nearest the apex is off it along the path: the two distances move oppositely to
        # first order, so their mean is exact to second order)
        k = idx[np.argmin(dv)]
        from_in = _dist_to_line(p[k], xy[c.node - 1], xy[c.node])
        from_out = _dist_to_line(p[k], xy[c.node], xy[c.node + 1])
        assert (from_in + from_out) / 2 == pytest.approx(c.apex_m * math.cos(c.angle_rad / 2), abs=1e-4)
        assert d[idx].max() <= c.apex_m * math.cos(c.angle_rad / 2) + 1e-3  # the bulge is at the apex
        # tangent points: first/last turn samples are tangent_m from the vertex on the legs
        assert dv[0] == pytest.approx(c.tangent_m, abs=step + 1e-3)
        assert dv[-1] == pytest.approx(c.tangent_m, abs=step + 1e-3)
        b_in = math.atan2(*(xy[c.node] - xy[c.node - 1]))
        b_out = math.atan2(*(xy[c.node + 1] - xy[c.node]))
        psi = traj.extra["heading_rad"]
        assert (psi[idx[0] - 1] - b_in + math.pi) % (2 * math.pi) - math.pi == pytest.approx(0, abs=1e-9)
        after = idx[-1] + 1
        assert (psi[after] - b_out + math.pi) % (2 * math.pi) - math.pi == pytest.approx(0, abs=1e-9)
        # a pure circular fillet at the hold's radius bounds the apex from below; the ramps
        # (the clothoid-like entry) push it out by less than their length
        arc = c.radius_m * (1 / math.cos(c.angle_rad / 2) - 1)
        assert arc * 0.999 <= c.apex_m <= arc + c.speed_mps * c.ramp_s
    # the route ends on the last point, at rest
    assert np.linalg.norm(p[-1] - xy[-1]) < 1e-3 and np.all(traj.vel_enu_mps[-1] == 0)


def test_yaw_rate_is_continuous_and_within_the_limits(plan, traj):
    v, r = traj.extra["speed_mps"], traj.extra["yaw_rate_radps"]
    dt = DT_NS * 1e-9
    # continuous: no step larger than the yaw-acceleration limit allows (a jump would be ~0.1 rad/s)
    assert np.abs(np.diff(r)).max() <= LIM.yaw_accel_radps2 * dt * (1 + 1e-9)
    assert np.abs(r).max() <= LIM.max_yaw_rate_radps * (1 + 1e-12)
    # |ψ̇| ≤ a_lat / v (R ≥ v²/a_lat), and the limit is used (not merely respected by crawling)
    lat = np.abs(v * r)
    assert lat.max() <= LIM.lat_accel_mps2 * (1 + 1e-12)
    assert lat.max() > 0.99 * LIM.lat_accel_mps2
    # lateral acceleration of the trajectory itself: acc ⟂ velocity
    moving = v > 0.1
    u = traj.vel_enu_mps[moving] / v[moving, None]
    a = traj.acc_enu_mps2[moving]
    a_perp = np.linalg.norm(a - np.sum(a * u, axis=1)[:, None] * u, axis=1)
    assert a_perp.max() <= LIM.lat_accel_mps2 * (1 + 1e-9)
    # ψ̈ reaches its limit in the ramps (clothoid-like entries at the stated rate)
    assert np.abs(np.diff(r)).max() > 0.99 * LIM.yaw_accel_radps2 * dt


def test_speed_profile_respects_the_acceleration_limits(plan, traj):
    pr = evaluate(compile_route(plan.route), traj.t_ns - traj.t0_ns)
    assert pr.a.max() <= LIM.accel_mps2 * (1 + 1e-9)
    assert pr.a.min() >= -LIM.decel_mps2 * (1 + 1e-9)
    assert pr.a.max() > 0.99 * LIM.accel_mps2 and pr.a.min() < -0.99 * LIM.decel_mps2
    # no speed-up-and-brake blips: the short leg between waypoints 1 and 2 holds its entry speed
    leg = plan.legs[1]
    assert leg.v_peak == leg.v_start > leg.v_end and leg.cruise_m > 0
    # never above the cruise speed of the leg being driven (18, 18, 12, 12, 12, 16, 16 m/s)
    seg = traj.extra["segment"]
    node = np.array(plan.segment_node)[seg]
    vleg = np.array([18.0, 18.0, 12.0, 12.0, 12.0, 16.0, 16.0, 16.0])
    assert np.all(traj.extra["speed_mps"] <= vleg[node] + 1e-12)
    # corners are driven at their constant corner speed
    for c in plan.corners:
        s = next(i for i, (n, r) in enumerate(zip(plan.segment_node, plan.segment_role, strict=True))
                 if n == c.node and r == "turn")
        assert np.all(traj.extra["speed_mps"][seg == s] == c.speed_mps)


def test_stops_stand_still_for_their_dwell(plan, traj):
    v = traj.extra["speed_mps"]
    dt = DT_NS * 1e-9
    p = traj.pos_enu_m[:, :2]
    xy = plan.points_en_m
    # runs of zero speed: the start (8 s), the straight stop (6 s), the corner stop (4 s), the end (5 s)
    assert _still_runs_s(v) == pytest.approx([8.0, 6.0, 4.0, 5.0], abs=1.01 * dt)
    starts = np.flatnonzero(np.diff(np.concatenate([[0], (v == 0).astype(int)])) == 1)
    assert np.all(traj.vel_enu_mps[v == 0] == 0) and np.all(traj.omega_bl_b[v == 0] == 0)
    # where: the start; on waypoint 4 (no corner there); before waypoint 5's fillet on the leg
    # (its tangent plus the distance to reach the corner speed from rest); on the last point
    c5 = next(c for c in plan.corners if c.node == 5)
    launch = math.pi * c5.speed_mps**2 / (4 * LIM.accel_mps2)
    where = [p[s] for s in starts]
    assert np.linalg.norm(where[0]) == 0.0
    assert np.linalg.norm(where[1] - xy[4]) < 1e-3
    assert np.linalg.norm(where[2] - xy[5]) == pytest.approx(c5.tangent_m + launch, abs=1e-3)
    assert _dist_to_polyline(where[2][None], xy[4:6])[0] < 1e-3
    assert np.linalg.norm(where[3] - xy[-1]) < 1e-3


def test_closed_route_returns_to_the_start_and_stands_again():
    pts = (Waypoint(0, 0, stop_s=3.0), Waypoint(0, 300), Waypoint(-250, 320), Waypoint(-200, 60))
    plan = plan_waypoints(WaypointRoute(pts, 0.7, 0.2, limits=DriveLimits(close=True)))
    tr = car_trajectory(plan.route, dt_ns=DT_NS)
    assert len(plan.legs) == 4 and {c.node for c in plan.corners} == {1, 2, 3}  # the closing corner
    assert np.linalg.norm(tr.pos_enu_m[-1]) < 1e-3
    assert _still_runs_s(tr.extra["speed_mps"]) == pytest.approx([3.0, 3.0], abs=1.01 * DT_NS * 1e-9)


def _still_runs_s(v: np.ndarray, dt_ns: int = DT_NS) -> list[float]:
    """Lengths (s) of the runs of zero speed."""
    still = np.concatenate([[0], (v == 0).astype(int), [0]])
    edges = np.flatnonzero(np.diff(still))
    return list((edges[1::2] - edges[::2] - 1) * dt_ns * 1e-9)


# --------------------------------------------------------------------------- closure through the free INS
def _closure(imu, earth):
    from nav.strapdown import InsState, run_free_ins

    init = InsState(imu.lat[0], imu.lon[0], imu.h[0], imu.vel_enu[0], imu.c_imu_l[0])
    sol = run_free_ins(imu.dtheta, imu.dv, init, dt_ns=imu.frame_dt_ns, earth=earth, algorithm="two-sample")
    dv = np.abs(sol.v_enu - imu.vel_enu).max()
    da = np.linalg.norm(attitude_error(sol.c_bl, imu.c_imu_l), axis=1).max()
    return dv, da


def test_closure_of_the_builtin_waypoint_scene():
    """The built-in car-waypoints route (10 min, WGS-84, 400 Hz internal) through the free INS:
    at least as tight as the segment routes' (test_ideal_sensors: 1e-5 m/s, 1e-8 rad), and the
    other Earth model is visibly off (the test can fail)."""
    from sim.ideal_sensors import ideal_imu
    from sim.vehicles.car import car_route_of

    sc = load_scene("car-waypoints").scene
    tr = car_trajectory(car_route_of(sc), dt_ns=sc.dt_ns)
    imu = ideal_imu(tr, earth=WGS84)
    dv, da = _closure(imu, WGS84)
    # measured 5.4e-7 m/s, 4.5e-10 rad (no mounting rotation here); regression bound
    assert dv < 2e-6 and da < 2e-9, (dv, da)
    assert _closure(imu, SPHERE)[0] > 0.1
    assert np.linalg.norm(tr.pos_enu_m[-1]) < 1e-3  # the loop closes on its start


# --------------------------------------------------------------------------- scene files
BASE = (SCENE_DIR / "car-waypoints.toml").read_text()
HEAD = BASE.split("[drive]")[0]
TAIL = "[integration]" + BASE.split("[integration]")[1]


def _scene(tmp_path: Path, body: str, name: str = "wp.toml") -> Path:
    p = tmp_path / name
    p.write_text(HEAD + body + "\n" + TAIL)
    return p


def _points(*pts: str) -> str:
    return "".join(f"[[waypoints]]\n{p}\n" for p in pts)


def test_builtin_waypoint_scene(tmp_path: Path):
    """The built-in route: its length and duration, corners of both signs passing within the
    default max_cut_m of their junctions (the trajectory's closest approach), two stops where
    asked, closure on the start in ENU; its lat/lon ends where latlon_landing_error_m predicts."""
    from sim.geodetic import geodetic

    sc = load_scene("car-waypoints").scene
    wr = waypoint_route_of(sc)
    plan = plan_waypoints(wr)
    assert 540 <= plan.duration_s <= sc.scene.duration_s <= 660
    assert sum(leg.length_m for leg in plan.legs) == pytest.approx(6384.4, abs=0.1)
    assert sc.drive is not None and sc.drive.close and wr.limits.max_cut_m == 5.0
    assert {math.copysign(1, c.angle_rad) for c in plan.corners} == {-1.0, 1.0}
    assert {c.node for c in plan.corners} == {1, 2, 3, 4, 7, 8, 9}  # 5, 6 straight on
    tr = car_trajectory(plan.route, dt_ns=10_000_000)
    p = tr.pos_enu_m[:, :2]
    for c in plan.corners:
        closest = np.linalg.norm(p - plan.points_en_m[c.node], axis=1).min()
        assert closest <= 5.0 + 1e-3 and closest == pytest.approx(c.apex_m, abs=1e-3)
    v = tr.extra["speed_mps"]
    assert _still_runs_s(v, 10_000_000) == pytest.approx([60.0, 10.0, 10.0, 60.0], abs=0.011)
    assert np.linalg.norm(tr.pos_enu_m[-1]) < 1e-3  # the loop closes on its start in ENU
    # its GNSS truth does not close: tan φ0 / R times the enclosed area (≈ 0.4 m), as predicted
    g = geodetic(tr, WGS84)
    rm, rn = (float(x) for x in WGS84.radii(wr.lat_rad))
    off_e = (g.lon[-1] - g.lon[0]) * (rn + wr.h_m) * math.cos(wr.lat_rad)
    pred = latlon_landing_error_m(plan.points_en_m, wr.lat_rad, wr.h_m, WGS84)[-1]
    assert 0.3 < pred < 0.5 and abs(off_e) == pytest.approx(pred, rel=0.01)
    assert abs((g.lat[-1] - g.lat[0]) * rm) < 1e-3
    from sim.render import render_scene

    s = render_scene("car-waypoints", tmp_path / "wp.mcap", duration_s=5.0)
    assert (tmp_path / "wp.mcap").stat().st_size > 10_000 and "car" in s.one_line()


def test_latlon_waypoints_match_the_local_ones_and_land_on_their_coordinates(tmp_path: Path):
    """lat/lon points convert on the scene's Earth model at the start; the GNSS truth of the car
    standing on a straight-through stop point lands off that point's lat/lon by the path-dependent
    tan φ0 / R · ∫ n de of latlon_landing_error_m (1500 m north, then 900 m east: 0.235 m east)."""
    from sim.geodetic import geodetic
    from sim.vehicles.car import car_route_of

    lat0, lon0, h0 = 48.0 * DEG, 11.0 * DEG, 520.0
    rm, rn = WGS84.radii(lat0)
    target = [(0.0, 1500.0), (900.0, 1500.0), (1800.0, 1500.0)]  # E, N m; the middle one a stop
    geo = [(lat0 + n / (float(rm) + h0), lon0 + e / ((float(rn) + h0) * math.cos(lat0))) for e, n in target]
    pts = _points("e_m = 0\nn_m = 0", *(f"lat_deg = {la / DEG!r}\nlon_deg = {lo / DEG!r}" for la, lo in geo))
    pts = pts.replace(f"lon_deg = {geo[1][1] / DEG!r}", f"lon_deg = {geo[1][1] / DEG!r}\nstop_s = 10", 1)
    sc = load_scene(_scene(tmp_path, "[drive]\nspeed_mps = 15\n" + pts)).scene
    wr = waypoint_route_of(sc)
    got = np.array([(w.e_m, w.n_m) for w in wr.waypoints[1:]])
    assert np.abs(got - np.array(target)).max() < 1e-6
    assert geodetic_to_local_en(*geo[0], lat0, lon0, h0, WGS84) == pytest.approx(target[0], abs=1e-9)
    tr = car_trajectory(car_route_of(sc), dt_ns=sc.dt_ns)
    g = geodetic(tr, WGS84)
    k = np.flatnonzero(tr.extra["speed_mps"] == 0)
    k = k[k > len(tr) // 4][0]  # standing on the middle point
    assert np.linalg.norm(tr.pos_enu_m[k, :2] - target[1]) < 1e-3
    pred = latlon_landing_error_m(np.array([(0.0, 0.0), *target]), lat0, h0, WGS84)[2]
    assert pred == pytest.approx(1500 * 900 * math.tan(lat0) / (float(rn) + h0), rel=1e-12)
    err_n = (g.lat[k] - geo[1][0]) * (float(rm) + h0)
    err_e = (g.lon[k] - geo[1][1]) * (float(rn) + h0) * math.cos(lat0)
    # north: second order only (R_M grows 15 m over the 1.5 km: n² R_M' / (2 R²) = 1.8 mm)
    assert abs(err_n) < 2.5e-3 and err_e == pytest.approx(pred, rel=0.01), (err_n, err_e, pred)


def test_latlon_points_too_far_across_the_pole_or_landing_off_are_refused(tmp_path: Path):
    lat0, lon0 = 48.0, 11.0
    dlat = 3000.0 / 6_371_000 / DEG  # ≈ 3 km north
    dlon = 3000.0 / (6_371_000 * math.cos(lat0 * DEG)) / DEG
    cases = [  # (points after the start, expected message)
        ((f"lat_deg = {lat0 + 0.3}\nlon_deg = {lon0}",),
         r"key 'waypoints\[1\]': lat/lon is 33\.\d km from the start, farther than the tangent-plane "
         r"mapping's 20 km"),
        ((f"lat_deg = {lat0}\nlon_deg = {lon0 + 179.0 - 360.0}",),
         r"key 'waypoints\[1\]': lat/lon is across the pole"),
        # 3 km north then 3 km east: the car reaches the corner point ≈ 1.56 m east of its lat/lon
        (("e_m = 0\nn_m = 3000", f"lat_deg = {lat0 + dlat}\nlon_deg = {lon0 + dlon}"),
         r"key 'waypoints\[2\]': the car would reach this lat/lon point ≈ 1\.5\d m east/west of its "
         r"coordinates \(.*\), more than 1 m"),
    ]
    for pts, match in cases:
        with pytest.raises(HilnavError, match=match):
            load_scene(_scene(tmp_path, _points("e_m = 0\nn_m = 0", *pts)))
    # the same 3 km leg east given at 1 km north lands 0.52 m off: accepted
    one = 1000.0 / 6_371_000 / DEG
    ok = _points("e_m = 0\nn_m = 0", "e_m = 0\nn_m = 1000",
                 f"lat_deg = {lat0 + one}\nlon_deg = {lon0 + dlon}")
    assert len(load_scene(_scene(tmp_path, ok)).scene.waypoints) == 3


OK_PTS = _points("e_m = 0\nn_m = 0", "e_m = 0\nn_m = 800", "e_m = 600\nn_m = 800")


@pytest.mark.parametrize(
    ("body", "match"),
    [
        (_points("e_m = 0\nn_m = 0"), r"key 'waypoints': need at least 2 points, got 1"),
        ("[drive]\nclose = true\n" + _points("e_m = 0\nn_m = 0", "e_m = 0\nn_m = 50"),
         r"need at least 3 points for a closed route"),
        (_points("e_m = 0\nn_m = 0", "e_m = 0\nn_m = 500", "e_m = 0\nn_m = 500", "e_m = 9\nn_m = 700"),
         r"key 'waypoints\[2\]': the same point as waypoints\[1\]"),
        (_points("e_m = 0\nn_m = 0", "e_m = 0\nn_m = 500", "e_m = 3\nn_m = 501", "e_m = 3\nn_m = 900"),
         r"key 'waypoints\[1\]': the corner of \+71\.6° does not fit between waypoints\[1\] and "
         r"waypoints\[2\]: the fillets need [0-9.]+ m of the 3\.16 m leg even at 1 m/s; move the points "
         r"apart or raise drive\.yaw_accel_dps2$"),
        (_points("e_m = 0\nn_m = 0", "e_m = 0\nn_m = 500", "e_m = 87\nn_m = 8"),  # a hairpin
         r"key 'waypoints\[1\]': the corner of \+170\.0° passes 23 m from the point even at 1 m/s \(the yaw "
         r"rate is capped there by drive\.max_yaw_rate_dps\), more than drive\.max_cut_m = 5: raise "
         r"drive\.max_cut_m or split the corner"),
        ("[drive]\nspeed_mps = 1e-9\n" + OK_PTS,
         r"key 'drive\.speed_mps': Input should be greater than or equal to 0\.1"),
        (_points("e_m = 0\nn_m = 0", "e_m = 0\nn_m = 500\ncorner_speed_mps = 0.01", "e_m = 9\nn_m = 900"),
         r"key 'waypoints\[1\]\.corner_speed_mps': Input should be greater than or equal to 0\.1"),
        (_points("e_m = 0\nn_m = 0\ncorner_speed_mps = 3", "e_m = 0\nn_m = 500"),
         r"key 'waypoints\[0\]\.corner_speed_mps': the route starts/ends at rest there"),
        ("[drive]\nmax_cut_m = 0\n" + OK_PTS, r"key 'drive\.max_cut_m': Input should be greater than 0"),
        (_points("e_m = 0\nn_m = 0", "e_m = 0\nn_m = 500", "e_m = 5\nn_m = 0"),
         r"key 'waypoints\[1\]': corner of \+179\.4° is too sharp \(allowed \|turn\| <= 170°\)"),
        (_points("e_m = 0\nn_m = 0", "e_m = 0\nn_m = 500\nspeed_mps = 75", "e_m = 9\nn_m = 900"),
         r"key 'waypoints\[1\]\.speed_mps': Input should be less than or equal to 60 \(got 75\)"),
        (_points("e_m = 0\nn_m = 0", "e_m = 0\nn_m = 500\nstop_s = -1", "e_m = 9\nn_m = 900"),
         r"key 'waypoints\[1\]\.stop_s': Input should be greater than or equal to 0"),
        (_points("e_m = 0\nn_m = 0", "e_m = 0\nspeeed = 3\nn_m = 500"),
         r"unknown key 'waypoints\[1\]\.speeed' \(allowed keys: e_m, n_m, lat_deg, lon_deg, speed_mps, "
         r"stop_s, corner_speed_mps\)"),
        (_points("e_m = 0\nn_m = 0", "e_m = 0\nlat_deg = 48.1"),
         r"key 'waypoints\[1\]': give the point as e_m and n_m, or as lat_deg and lon_deg"),
        (_points("e_m = 10\nn_m = 0", "e_m = 0\nn_m = 500"),
         r"key 'waypoints\[0\]': the first point is the start"),
        (_points("lat_deg = 48.001\nlon_deg = 11.0", "e_m = 0\nn_m = 500"),
         r"key 'waypoints\[0\]': the first point is the start: it must be \[initial\] lat_deg/lon_deg "
         r"\(111\.\d\d m"),
        (_points("e_m = 0\nn_m = 0", "e_m = 0\nn_m = 500\nspeed_mps = 5"),
         r"key 'waypoints\[1\]\.speed_mps': the last point of an open route has no leg after"),
        ("[drive]\nclose = true\n" + OK_PTS + _points("e_m = 0\nn_m = 0"),
         r"key 'waypoints\[3\]': repeats the start; with drive.close = true leave it out"),
        ("[drive]\nlat_accel_mps2 = 0\n" + OK_PTS,
         r"key 'drive\.lat_accel_mps2': Input should be greater than 0"),
        ("[drive]\nclosed = true\n" + OK_PTS,
         r"unknown key 'drive\.closed' \(allowed keys: speed_mps, lat_accel"),
        ('route = [{ segment = "static", duration_s = 5 }]\n[drive]\nspeed_mps = 10\n',
         r"\[drive\] is for a \[\[waypoints\]\] route"),
        ("", r"vehicle 'car' needs a \[\[route\]\] of segments or \[\[waypoints\]\]"),
        ('route = [{ segment = "static", duration_s = 5 }]\n' + OK_PTS,
         r"give the car route as \[\[route\]\] segments or as \[\[waypoints\]\], not both"),
    ],
)
def test_bad_waypoint_files_name_the_key(tmp_path: Path, body: str, match: str):
    if body.startswith("route ="):  # a top-level key must precede the tables
        p = tmp_path / "wp.toml"
        p.write_text(body.split("\n")[0] + "\n" + HEAD + body.split("\n", 1)[1] + "\n" + TAIL)
    else:
        p = _scene(tmp_path, body)
    with pytest.raises(HilnavError) as ei:
        load_scene(p)
    msg = str(ei.value)
    assert msg.startswith(f"scene file {str(p)!r}: ") and "\n" not in msg
    assert __import__("re").search(match, msg), msg


def test_initial_heading_and_pitch_must_fit_a_waypoint_route(tmp_path: Path):
    head = HEAD.replace("h_m = 520.0", "h_m = 520.0\nheading_deg = 90.0")
    p = tmp_path / "wp.toml"
    p.write_text(head + OK_PTS + TAIL)
    with pytest.raises(HilnavError, match=r"key 'initial\.heading_deg': a waypoint route starts along "
                       r"its first leg \(bearing 0\.00°\), got 90\.0"):
        load_scene(p)
    east = _points("e_m = 0\nn_m = 0", "e_m = 800\nn_m = 0", "e_m = 800\nn_m = 600")
    p.write_text(HEAD.replace("h_m = 520.0", "h_m = 520.0\nheading_deg = 90.0") + east + TAIL)
    sc = load_scene(p).scene  # an agreeing heading is fine
    assert sc.with_overrides(seed=3).initial.heading_deg == 90.0
    # a given 0 is a heading like any other (north), not "absent": it disagrees with an east-bound route
    p.write_text(HEAD.replace("h_m = 520.0", "h_m = 520.0\nheading_deg = 0") + east + TAIL)
    with pytest.raises(HilnavError, match=r"key 'initial\.heading_deg': .*\(bearing 90\.00°\), got 0\.0"):
        load_scene(p)
    # absent: along the first leg, also after --seed/--duration (the override re-validates only what
    # the file gave: the fields set survive the round trip)
    p.write_text(HEAD + east + TAIL)
    sc = load_scene(p).scene
    again = sc.with_overrides(seed=3, duration_s=100.0)
    assert again.scene.seed == 3 and again.scene.duration_s == 100.0
    assert "heading_deg" not in again.initial.model_fields_set
    assert again.initial.model_fields_set == sc.initial.model_fields_set
    assert again.waypoints[1].model_fields_set == {"e_m", "n_m"}
    for key, value, what in (("pitch_deg", 2.0, "is level"), ("speed_mps", 12.0, "starts at rest"),
                             ("roll_deg", 5.0, "has no roll")):
        p.write_text(HEAD.replace("h_m = 520.0", f"h_m = 520.0\n{key} = {value}") + OK_PTS + TAIL)
        with pytest.raises(HilnavError, match=rf"key 'initial\.{key}': a waypoint route {what}: must be 0"):
            load_scene(p)


def test_waypoints_only_for_the_car(tmp_path: Path):
    p = tmp_path / "wp.toml"
    p.write_text(HEAD.replace('kind = "car"', 'kind = "static"') + OK_PTS + TAIL)
    with pytest.raises(HilnavError, match=r"\[\[waypoints\]\] is only for vehicle 'car', not 'static'"):
        load_scene(p)


def test_python_api_errors():
    with pytest.raises(HilnavError, match=r"drive: yaw_accel_radps2 must be a finite number > 0"):
        plan_waypoints(WaypointRoute(POINTS, 0.9, 0.1, limits=DriveLimits(yaw_accel_radps2=0.0)))
    with pytest.raises(HilnavError, match=r"waypoints\[1\]\.n_m: must be finite"):
        plan_waypoints(WaypointRoute((Waypoint(0, 0), Waypoint(0, float("nan"))), 0.9, 0.1))


def test_random_routes_plan_or_refuse_by_name():
    """Seeded random polylines (2–8 points, 30–600 m steps, random speeds, stops, closing): each
    either plans — and then drives on its polyline, passes each corner within max_cut_m (its
    planned apex), stands on each stop point (or before its corner's fillet), ends on its last
    point, within the limits — or is refused with a HilnavError naming a waypoint (never another
    exception)."""
    rng = np.random.default_rng(20261214)
    lim = DriveLimits()
    planned = refused = 0
    for _ in range(60):
        n = int(rng.integers(2, 9))
        close = n >= 3 and bool(rng.random() < 0.3)
        xy = np.vstack([[0.0, 0.0], np.cumsum(rng.normal(0, 1, (n - 1, 2)) * rng.choice([30, 200, 600]), 0)])
        pts = []
        for i, (e, nn) in enumerate(xy):
            fast = rng.random() < 0.3 and (close or i < n - 1)
            pts.append(Waypoint(float(e), float(nn), speed_mps=float(rng.uniform(3, 25)) if fast else None,
                                stop_s=float(rng.uniform(0, 5)) if rng.random() < 0.2 else None))
        try:
            plan = plan_waypoints(WaypointRoute(tuple(pts), 0.8, 0.1, limits=DriveLimits(close=close)))
        except HilnavError as exc:
            assert str(exc).startswith("waypoints["), str(exc)
            refused += 1
            continue
        planned += 1
        tr = car_trajectory(plan.route, dt_ns=20_000_000)
        p = tr.pos_enu_m[:, :2]
        role = np.array(plan.segment_role)[tr.extra["segment"]]
        d = _dist_to_polyline(p, _straights(plan))
        assert d[role != "turn"].max(initial=0.0) < 1e-4
        assert np.linalg.norm(p[-1] - plan.points_en_m[-1]) < 1e-3
        v, r = tr.extra["speed_mps"], tr.extra["yaw_rate_radps"]
        assert np.abs(v * r).max() <= lim.lat_accel_mps2 * (1 + 1e-12)
        assert np.abs(np.diff(r)).max() <= lim.yaw_accel_radps2 * 0.02 * (1 + 1e-9)
        assert all(leg.cruise_m >= 0 and leg.v_peak > 0 for leg in plan.legs)
        by_node = {c.node: c for c in plan.corners}
        for c in plan.corners:
            for k in c.nodes or (c.node,):  # a merged arc: every point of its run
                closest = np.linalg.norm(p - plan.points_en_m[k], axis=1).min()
                assert c.apex_m <= lim.max_cut_m * (1 + 1e-9) and closest <= c.apex_m + c.speed_mps * 0.02
        # stops: at the end of each Stop segment (at rest after its braking and dwell) the car stands on
        # its point (a bend under 1°: within STOP_SNAP_M), or tangent + launch before its corner
        seg = tr.extra["segment"]
        stops = [i for i, rl in enumerate(plan.segment_role) if rl == "stop"]
        m = len(plan.points_en_m) - 1
        assert [plan.segment_node[i] for i in stops] == [
            k for k in range(1, m + 1) if k == m or pts[k % len(pts)].stop_s is not None]
        for i in stops:
            k, here = plan.segment_node[i], np.flatnonzero(seg == i)
            if not len(here):
                continue
            gap = float(np.linalg.norm(p[here[-1]] - plan.points_en_m[k]))
            c = by_node.get(k)
            if c is None or abs(c.angle_rad) < 1 * DEG:
                assert gap <= (STOP_SNAP_M if c else 0.0) + 1e-3, (k, gap)
            else:
                assert gap == pytest.approx(c.tangent_m + math.pi * c.speed_mps**2 / (4 * lim.accel_mps2),
                                            abs=1e-3)
    assert planned >= 20 and refused >= 3, (planned, refused)


# --------------------------------------------------------------------------- review fixes (issue 4 item 4)
def _plan(pts, **kw):
    return plan_waypoints(WaypointRoute(tuple(pts), 0.8, 0.1, limits=DriveLimits(**kw)))


def _apex_from_track(plan, node: int) -> float:
    tr = car_trajectory(plan.route, dt_ns=2_000_000)
    return float(np.linalg.norm(tr.pos_enu_m[:, :2] - plan.points_en_m[node], axis=1).min())


def test_corners_pass_within_max_cut_m_of_their_points():
    """A 90° junction at 15 m/s would pass 47 m off its point: the corner is slowed until its apex
    is max_cut_m (5 m default) off; a wider max_cut_m keeps more speed; corner_speed_mps caps it."""
    pts = [Waypoint(0, 0), Waypoint(0, 500), Waypoint(500, 500)]
    plan = _plan(pts)
    (c,) = plan.corners
    assert c.apex_m == pytest.approx(5.0, abs=1e-5) and 3.0 < c.speed_mps < 5.0
    assert _apex_from_track(plan, 1) == pytest.approx(c.apex_m, abs=1e-3)
    wide = _plan(pts, max_cut_m=30.0).corners[0]
    assert wide.apex_m == pytest.approx(30.0, abs=1e-4) and wide.speed_mps > 2 * c.speed_mps
    free = _plan(pts, max_cut_m=1000.0).corners[0]
    assert free.speed_mps == 15.0 and free.apex_m > 45.0  # the old behaviour, now opt-in
    capped = _plan([pts[0], Waypoint(0, 500, corner_speed_mps=2.5), pts[2]]).corners[0]
    assert capped.speed_mps == 2.5 and capped.apex_m < 5.0
    # a hairpin cannot pass within 5 m at any speed down to the floor: refused, naming the point
    with pytest.raises(HilnavError, match=r"^waypoints\[1\]: the corner of \+150\.0° passes 6\.5 m from the "
                       r"point even at 1 m/s \(the yaw rate is capped there by "
                       r"drive\.max_yaw_rate_radps\), more than drive\.max_cut_m = 5: raise"):
        _plan([pts[0], pts[1], Waypoint(500 * math.sin(150 * DEG), 500 + 500 * math.cos(150 * DEG))])
    hair = _plan([pts[0], pts[1], Waypoint(500 * math.sin(150 * DEG), 500 + 500 * math.cos(150 * DEG))],
                 max_cut_m=15.0)
    assert hair.corners[0].apex_m <= 15.0 + 1e-6 and _apex_from_track(hair, 1) <= 15.0 + 1e-3


def test_a_leg_filled_exactly_by_a_stop_corner_plans():
    """From the start to a stop at a corner whose tangent plus launch fill the leg exactly (and a
    hair more or less): no zero-speed straight (was ZeroDivisionError), the car stops at once."""
    probe = _plan([Waypoint(0, 0), Waypoint(0, 300, stop_s=2), Waypoint(300, 300)])
    fill = 300.0 - probe.legs[0].end_m  # tangent + launch before waypoint 1
    for n in (fill, float(np.nextafter(fill, 0)), fill - 1e-10, fill + 1e-10):
        plan = _plan([Waypoint(0, 0), Waypoint(0, n, stop_s=2), Waypoint(300, n)])
        assert plan.corners[0].speed_mps == probe.corners[0].speed_mps
        tr = car_trajectory(plan.route, dt_ns=DT_NS)
        assert np.linalg.norm(tr.pos_enu_m[-1, :2] - [300, n]) < 1e-3
        if n <= fill:  # no "leg" straight before the stop (its span is <= 0)
            assert plan.segment_role[:2] == ("stop", "launch")


def test_tiny_speeds_and_endless_routes_are_refused_by_name(tmp_path: Path):
    with pytest.raises(HilnavError, match=r"^drive: speed_mps must be within \[0\.1, 60\] m/s, got 1e-09"):
        _plan([Waypoint(0, 0), Waypoint(0, 1000)], speed_mps=1e-9)
    with pytest.raises(HilnavError, match=r"^waypoints\[1\]: speed_mps must be within \[0\.1, 60\] m/s"):
        _plan([Waypoint(0, 0), Waypoint(0, 500, speed_mps=0.05), Waypoint(9, 900)])
    with pytest.raises(HilnavError, match=r"^car route segment 0: the route would last more than 1e\+06 s"):
        compile_route(CarRoute((Straight(0.001, length_m=1e4),), 0.8, 0.1))
    body = 'route = [{ segment = "straight", speed_mps = 0.01, duration_s = 5 }]\n'  # HEAD has no points
    p = tmp_path / "r.toml"
    p.write_text(body + HEAD + TAIL)
    with pytest.raises(HilnavError, match=r"key 'route\[0\]\.speed_mps': Input should be greater than or "
                       r"equal to 0\.1"):
        load_scene(p)


def test_limits_agree_between_the_file_and_the_api():
    from sim.scene import Drive, RouteSegment, WaypointSpec

    def bounds(model, name):
        meta = {type(m).__name__: m for m in model.model_fields[name].metadata}
        lo = meta.get("Ge") or meta.get("Gt")
        return (getattr(lo, "ge", None) or getattr(lo, "gt", None)), meta["Le"].le

    for model, name in ((Drive, "speed_mps"), (WaypointSpec, "speed_mps"), (WaypointSpec, "corner_speed_mps"),
                        (RouteSegment, "speed_mps")):
        assert bounds(model, name) == (MIN_SPEED_MPS, MAX_SPEED_MPS), (model, name)
    for model, name in ((Drive, "max_yaw_rate_dps"), (RouteSegment, "yaw_rate_dps")):
        assert bounds(model, name)[1] * DEG == pytest.approx(MAX_YAW_RATE_RADPS, rel=1e-12)
    _plan([Waypoint(0, 0), Waypoint(0, 500)], speed_mps=60.0, max_yaw_rate_radps=MAX_YAW_RATE_RADPS)
    with pytest.raises(HilnavError, match=r"^drive: speed_mps must be within \[0\.1, 60\] m/s, got 60\.5"):
        _plan([Waypoint(0, 0), Waypoint(0, 500)], speed_mps=60.5)


def test_messages_give_the_true_floor_short_lengths_and_a_binding_yaw_rate_cap():
    # a 0.5 m/s leg: its corners' floor is 0.5 m/s, and the message says so; 2 cm is "0.02 m"
    with pytest.raises(HilnavError, match=r"the fillets need [0-9.]+ m of the 3\.16 m leg even at 0\.5 m/s; "
                       r"move the points apart or raise drive\.yaw_accel_radps2$"):
        _plan([Waypoint(0, 0), Waypoint(0, 100, speed_mps=0.5), Waypoint(3, 101), Waypoint(3, 200)])
    with pytest.raises(HilnavError, match=r"^waypoints\[3\]: the corner of -\d+\.\d° does not fit between "
                       r"waypoints\[3\] and waypoints\[0\]: the fillets need [0-9.]+ m of the 0\.02 m leg"):
        _plan([Waypoint(0, 0), Waypoint(0, 300), Waypoint(-250, 320), Waypoint(-0.02, 0.0)], close=True)
    # with a low yaw-rate cap the hold binds at the floor: the message names the cap
    with pytest.raises(HilnavError, match=r"even at 1 m/s; move the points apart or raise "
                       r"drive\.max_yaw_rate_radps \(it binds there\) or drive\.yaw_accel_radps2$"):
        _plan([Waypoint(0, 0), Waypoint(0, 100), Waypoint(5, 105), Waypoint(5, 300)],
              max_yaw_rate_radps=5 * DEG, yaw_accel_radps2=60 * DEG, max_cut_m=50.0)


@pytest.mark.parametrize(("offset_m", "near"), [(0.0, True), (1e-4, True), (0.05, True), (20.0, False)])
def test_a_stop_on_a_gentle_bend_stops_on_the_point(offset_m: float, near: bool):
    """A stop at a point 500 m up a 1-km straight, the point offset sideways: a bend under 1°
    (STOP_BEND_RAD) is crept round right after pulling away, so the car stands within STOP_SNAP_M
    of the point (it used to stand 13 m early, as at a corner); a real corner (4.6°) stops before
    its fillet (tangent + launch)."""
    plan = _plan([Waypoint(0, 0), Waypoint(offset_m, 500, stop_s=5), Waypoint(0, 1000)])
    tr = car_trajectory(plan.route, dt_ns=DT_NS)
    v = tr.extra["speed_mps"]
    k = np.flatnonzero(v == 0)
    k = k[k > 10][0]
    gap = float(np.linalg.norm(tr.pos_enu_m[k, :2] - [offset_m, 500]))
    assert _dist_to_polyline(tr.pos_enu_m[:, :2], plan.points_en_m).max() < 1e-3 + (0 if near else 1.0)
    if near:
        assert gap <= STOP_SNAP_M + 1e-6, gap
    else:
        c = plan.corners[0]
        assert gap == pytest.approx(c.tangent_m + math.pi * c.speed_mps**2 / (4 * 1.5), abs=1e-3)
        assert c.speed_mps == 5.0 and c.apex_m <= 5.0 + 1e-6  # stop_turn_speed_mps
    assert np.linalg.norm(tr.pos_enu_m[-1, :2] - [0, 1000]) < 1e-3


def _sampled_arc(R: float, ds: float) -> list[Waypoint]:
    """300 m north, a right quarter circle of radius R sampled every ds m, then 300 m east."""
    th = np.arange(int(0.5 * math.pi * R / ds) + 1) * ds / R
    return [Waypoint(0, 0), *[Waypoint(R - R * math.cos(t), 300 + R * math.sin(t)) for t in th],
            Waypoint(R + 300, 300 + R)]


def test_densely_sampled_curves_drive_as_one_arc():
    """A quarter circle of R = 200 m sampled every 10 m (a recorded track) at 15 m/s (a circle
    takes 1.1 m/s² laterally): its 32 small corners merge into ONE arc about the vertex of the
    first and last legs, fitted to the points, driven at 15 m/s with the yaw rate held at v/R
    (no pulsing), passing every sample point within 10 cm (max_cut_m = 5 m)."""
    R = 200.0
    plan = _plan(_sampled_arc(R, 10.0))
    (c,) = plan.corners
    assert c.nodes == tuple(range(1, 33)) and c.node == 1
    assert c.speed_mps == 15.0 and c.radius_m == pytest.approx(R, rel=2e-3)
    assert c.angle_rad == pytest.approx(0.5 * math.pi, abs=1e-3) and c.apex_m < 0.1
    assert plan.segment_role == ("leg", "turn", "leg", "stop") and plan.segment_node == (0, 1, 1, 33)
    tr = car_trajectory(plan.route, dt_ns=10_000_000)
    role = _roles(plan, tr)
    v, r = tr.extra["speed_mps"], tr.extra["yaw_rate_radps"]
    assert np.all(v[role == "turn"] == 15.0)
    t = (np.arange(len(v)) * tr.dt_ns) * 1e-9
    t_in = t[role == "turn"][0]
    hold = (role == "turn") & (t > t_in + c.ramp_s + 0.02) & (t < t_in + c.ramp_s + c.hold_s - 0.02)
    assert hold.sum() > 1500  # 20 s of constant yaw rate
    assert r[hold].min() == pytest.approx(15.0 / R, rel=2e-3) and r[hold].max() - r[hold].min() < 1e-12
    assert np.abs(v * r).max() <= 2.0
    p = tr.pos_enu_m[:, :2]
    closest = np.array([np.linalg.norm(p - q, axis=1).min() for q in plan.points_en_m])
    assert closest[1:33].max() <= c.apex_m + 15.0 * 0.01
    assert np.linalg.norm(p[-1] - plan.points_en_m[-1]) < 1e-3
    # the straights lie on the first and last legs' lines (through the vertex)
    assert _dist_to_polyline(p[role != "turn"], _straights(plan)).max() < 1e-4
    # a tighter curve (R = 60 m every 3 m): one arc at the speed lat_accel allows, √(2 · 60) m/s;
    # its 1.6-s ramps (18 m) shift the path inwards by about (v T)²/(24 R) = 0.22 m
    (t,) = _plan(_sampled_arc(60.0, 3.0)).corners
    assert len(t.nodes) == 32 and t.speed_mps == pytest.approx(math.sqrt(2.0 * 60.0), rel=2e-3)
    assert t.speed_mps * t.yaw_rate_radps <= 2.0 * (1 + 1e-12)
    assert t.apex_m < 1.5 * (t.speed_mps * t.ramp_s) ** 2 / (24 * 60.0)


def _track(parts: list[tuple[float, float, float]], ds: float) -> list[Waypoint]:
    """Waypoints from the start heading north: parts (length m, radius m or 0 = straight, sign),
    arcs sampled every ds m (the points exactly on the circle)."""
    p, psi, out = np.zeros(2), 0.0, [Waypoint(0.0, 0.0)]
    for length, radius, sgn in parts:
        if radius == 0.0:
            p = p + length * np.array([math.sin(psi), math.cos(psi)])
            out.append(Waypoint(float(p[0]), float(p[1])))
            continue
        n = max(1, round(length / ds))
        dth = length / radius / n
        for _ in range(n):
            mid = psi + sgn * 0.5 * dth
            p = p + 2 * radius * math.sin(0.5 * dth) * np.array([math.sin(mid), math.cos(mid)])
            psi += sgn * dth
            out.append(Waypoint(float(p[0]), float(p[1])))
    return out


def test_random_sampled_curves_drive_within_max_cut_m_and_the_limits():
    """Seeded sampled tracks (one arc of either sign, R 40–400 m, 20–150°, points every 2–15 m, or
    an S of two such arcs with 0–80 m between): each plans, passes every point within max_cut_m,
    keeps v·ψ̇ and ψ̈ within the limits and ends on its last point; a single arc is merged
    (the fitted radius is the track's to 1 %), driven at min(15, √(lat_accel R)) m/s."""
    rng = np.random.default_rng(7)
    lim = DriveLimits()
    arcs = 0
    for case in range(12):
        ds = float(rng.uniform(2, 15))
        sgn = float(rng.choice([-1.0, 1.0]))
        arc = [(float(rng.uniform(40, 400)), sgn, float(rng.uniform(20, 150)) * DEG)]
        if case % 3 == 2:
            arc.append((float(rng.uniform(40, 400)), -arc[0][1], float(rng.uniform(20, 90)) * DEG))
        parts = [(150.0, 0.0, 0.0), (arc[0][2] * arc[0][0], arc[0][0], arc[0][1])]
        if len(arc) == 2:
            parts += [(float(rng.uniform(0, 80)), 0.0, 0.0), (arc[1][2] * arc[1][0], arc[1][0], arc[1][1])]
        parts = [q for q in parts if q[0] > 0.0] + [(150.0, 0.0, 0.0)]
        plan = _plan(_track(parts, ds))
        tr = car_trajectory(plan.route, dt_ns=20_000_000)
        p, v, r = tr.pos_enu_m[:, :2], tr.extra["speed_mps"], tr.extra["yaw_rate_radps"]
        closest = np.array([np.linalg.norm(p - q, axis=1).min() for q in plan.points_en_m])
        assert closest.max() <= lim.max_cut_m + v.max() * 0.02, case
        assert np.abs(v * r).max() <= lim.lat_accel_mps2 * (1 + 1e-12)
        assert np.abs(np.diff(r)).max() <= lim.yaw_accel_radps2 * 0.02 * (1 + 1e-9)
        assert np.linalg.norm(p[-1] - plan.points_en_m[-1]) < 1e-3
        merged = [c for c in plan.corners if c.nodes]
        arcs += len(merged)
        for c in merged:
            assert c.apex_m <= lim.max_cut_m
            assert all(closest[k] <= c.apex_m + c.speed_mps * 0.02 for k in c.nodes)
        if len(arc) == 1:
            (c,) = plan.corners
            radius, sgn = arc[0][0], arc[0][1]
            assert c.nodes and c.radius_m == pytest.approx(radius, rel=1e-2), case
            v_arc = min(15.0, math.sqrt(lim.lat_accel_mps2 * c.radius_m))
            assert c.speed_mps == pytest.approx(v_arc, rel=1e-9)
            assert math.copysign(1.0, c.angle_rad) == sgn
    assert arcs >= 10, arcs


def test_a_run_no_arc_fits_is_driven_corner_by_corner(monkeypatch):
    """Two same-sign corners 61 m apart at 15 m/s (fillets overlap) whose points sit 10 and 60 m
    from the legs' vertex: no circle tangent to both legs passes within max_cut_m of both, so the
    planner falls back to two plain corners — the same plan as with merging switched off."""
    import sim.waypoints as kin

    pts = [Waypoint(0, 0), Waypoint(0, 310), Waypoint(60, 320), Waypoint(400, 320)]
    plan = _plan(pts)
    assert len(plan.corners) == 2 and all(not c.nodes for c in plan.corners)
    assert _plan(pts, max_cut_m=40.0).corners[0].nodes == (1, 2)  # a wide cut lets the arc fit
    # a densely sampled 200° curve (R = 100 m, every 5 m) turns more than MAX_CORNER_RAD in all: no
    # vertex to fit one arc about, so (a documented limitation) it keeps its small, slow corners
    loop = _plan(_track([(150.0, 0.0, 0.0), (200 * DEG * 100.0, 100.0, 1.0), (150.0, 0.0, 0.0)], 5.0))
    assert len(loop.corners) == 71 and not any(c.nodes for c in loop.corners)
    assert max(c.speed_mps for c in loop.corners) < 5.0
    monkeypatch.setattr(kin, "MERGE_GAP_S", -math.inf)
    assert _plan(pts).corners == plan.corners


def test_a_fit_that_does_not_settle_is_an_error(monkeypatch):
    """The fit loop never hands out a plan it did not finish: out of rounds, it raises. The
    serpentine's 30-m legs cannot hold two 90° fillets at the speed the 5-m cut allows a lone
    90° corner (4.2 m/s): the fit slows them further; with no rounds allowed the planner refuses."""
    import sim.waypoints as kin

    xy = [(0, 0), (0, 30), (30, 30), (30, 60), (0, 60), (0, 90), (30, 90), (30, 120)]
    pts = [Waypoint(float(e), float(n), speed_mps=25.0 if i == 0 else None) for i, (e, n) in enumerate(xy)]
    lone = _plan([Waypoint(0, 0), Waypoint(0, 300), Waypoint(300, 300)]).corners[0]
    plan = _plan(pts)
    assert len(plan.corners) == 6 and max(c.speed_mps for c in plan.corners) < 0.9 * lone.speed_mps
    assert all(c.apex_m < 0.9 * lone.apex_m for c in plan.corners)
    monkeypatch.setattr(kin, "FIT_ROUNDS_PER_LEG", 0)
    with pytest.raises(HilnavError, match=r"^waypoints: the corner speeds did not settle in 0 leg fits"):
        _plan(pts)


def test_a_stop_next_to_a_sampled_curve_keeps_its_corners():
    """Next to a stop the merged arc's one speed had to brake within the short leg to it, and the
    fit slowed the whole 157-m arc to 2 m/s (218 s against 112 s corner by corner, review of
    session 2). Such a run now keeps its corners, which brake along the curve: the plan equals
    the one without merging; without the stop the same curve still merges."""
    import sim.waypoints as kin

    pts = _sampled_arc(200.0, 10.0)
    for k in (32, 28, 24):
        with_stop = list(pts)
        with_stop[k] = Waypoint(pts[k].e_m, pts[k].n_m, stop_s=0.0)
        merged = _plan(with_stop)
        old, kin.MERGE_GAP_S = kin.MERGE_GAP_S, -math.inf
        try:
            unmerged = _plan(with_stop)
        finally:
            kin.MERGE_GAP_S = old
        assert all(not c.nodes for c in merged.corners)
        assert merged.duration_s == unmerged.duration_s
    assert len(_plan(pts).corners) == 1


def test_distance_to_the_path_in_blocks_equals_one_piece():
    from sim.waypoints import _dist_to_path

    rng = np.random.default_rng(3)
    path = np.cumsum(rng.normal(size=(400, 2)), axis=0)
    q = rng.normal(scale=10.0, size=(57, 2))
    whole = _dist_to_path(q, path, block_elems=10**9)
    assert np.array_equal(_dist_to_path(q, path, block_elems=1000), whole)  # 2 points per block
    assert np.array_equal(_dist_to_path(q, path, block_elems=1), whole)
