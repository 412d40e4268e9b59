"""Car routes from waypoints (sim.kinematic.plan_waypoints, scene ``[[waypoints]]``/``[drive]``):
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
from sim.kinematic import (
    DriveLimits,
    Waypoint,
    WaypointRoute,
    car_trajectory,
    compile_route,
    evaluate,
    geodetic_to_local_en,
    plan_waypoints,
)
from sim.scene import SCENE_DIR, load_scene, waypoint_route_of

DT_NS = 5_000_000
LIM = DriveLimits(speed_mps=14.0, lat_accel_mps2=2.5, accel_mps2=1.2, decel_mps2=2.0,
                  yaw_accel_radps2=12 * DEG, max_yaw_rate_radps=25 * DEG, stop_turn_speed_mps=4.0)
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


def _still_runs_s(v: np.ndarray) -> list[float]:
    """Lengths (s) of the runs of zero speed."""
    still = np.concatenate([[0], (v == 0).astype(int), [0]])
    edges = np.flatnonzero(np.diff(still))
    return list((edges[1::2] - edges[::2] - 1) * DT_NS * 1e-9)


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
    from sim.render import car_route_of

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
    sc = load_scene("car-waypoints").scene
    plan = plan_waypoints(waypoint_route_of(sc))
    assert 540 <= plan.duration_s <= sc.scene.duration_s <= 660
    assert {math.copysign(1, c.angle_rad) for c in plan.corners} == {-1.0, 1.0}
    assert sc.drive is not None and sc.drive.close
    from sim.render import render_scene

    s = render_scene("car-waypoints", tmp_path / "wp.mcap", duration_s=5.0)
    assert (tmp_path / "wp.mcap").stat().st_size > 10_000 and "car" in s.one_line()


def test_latlon_waypoints_match_the_local_ones_and_land_on_their_coordinates(tmp_path: Path):
    """lat/lon points convert on the scene's Earth model at the start; the GNSS truth of the car
    standing on a straight-through stop point lands on that point's lat/lon within the tangent-plane
    approximation's d² tan φ / R."""
    from sim.ideal_sensors import geodetic
    from sim.render import car_route_of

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
    d = math.hypot(*target[1])
    bound = d**2 * (1 + math.tan(lat0)) / float(rn)
    err_n = (g.lat[k] - geo[1][0]) * float(rm)
    err_e = (g.lon[k] - geo[1][1]) * float(rn) * math.cos(lat0)
    assert math.hypot(err_n, err_e) < bound, (err_n, err_e, bound)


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
         r"waypoints\[2\]: the fillets need [0-9.]+ m of the 3\.2 m leg even at 1 m/s"),
        (_points("e_m = 0\nn_m = 0", "e_m = 0\nn_m = 500", "e_m = 5\nn_m = 0"),
         r"key 'waypoints\[1\]': corner of \+179\.4° is too sharp \(allowed \|turn\| <= 170°\)"),
        (_points("e_m = 0\nn_m = 0", "e_m = 0\nn_m = 500\nspeed_mps = 75", "e_m = 9\nn_m = 900"),
         r"key 'waypoints\[1\]\.speed_mps': Input should be less than or equal to 60 \(got 75\)"),
        (_points("e_m = 0\nn_m = 0", "e_m = 0\nn_m = 500\nstop_s = -1", "e_m = 9\nn_m = 900"),
         r"key 'waypoints\[1\]\.stop_s': Input should be greater than or equal to 0"),
        (_points("e_m = 0\nn_m = 0", "e_m = 0\nspeeed = 3\nn_m = 500"),
         r"unknown key 'waypoints\[1\]\.speeed' \(allowed keys: e_m, n_m, lat_deg, lon_deg, speed_mps, "
         r"stop_s\)"),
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
    sc = load_scene(p).scene  # an agreeing heading is fine; 0 is the default (= not given)
    assert sc.with_overrides(seed=3).initial.heading_deg == 90.0
    p.write_text(HEAD + east + TAIL)
    assert load_scene(p).scene.with_overrides(seed=3).scene.seed == 3  # dumped and re-validated
    p.write_text(HEAD.replace("h_m = 520.0", "h_m = 520.0\npitch_deg = 2.0") + OK_PTS + TAIL)
    with pytest.raises(HilnavError, match=r"key 'initial\.pitch_deg': a waypoint route is level"):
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
    either plans — and then drives on its polyline, ends on its last point, within the limits —
    or is refused with a HilnavError naming a waypoint (never another exception)."""
    rng = np.random.default_rng(20261214)
    lim = DriveLimits()
    planned = refused = 0
    for _ in range(40):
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
        role = np.array(plan.segment_role)[tr.extra["segment"]]
        d = _dist_to_polyline(tr.pos_enu_m[:, :2], plan.points_en_m)
        assert d[role != "turn"].max(initial=0.0) < 1e-4
        assert np.linalg.norm(tr.pos_enu_m[-1, :2] - plan.points_en_m[-1]) < 1e-3
        v, r = tr.extra["speed_mps"], tr.extra["yaw_rate_radps"]
        assert np.abs(v * r).max() <= lim.lat_accel_mps2 * (1 + 1e-12)
        assert np.abs(np.diff(r)).max() <= lim.yaw_accel_radps2 * 0.02 * (1 + 1e-9)
        assert all(leg.cruise_m >= 0 and leg.v_peak > 0 for leg in plan.legs)
    assert planned >= 20 and refused >= 3, (planned, refused)
