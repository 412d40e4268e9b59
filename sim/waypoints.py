"""Route geometry from waypoints: corners, arcs and stops planned within route-wide limits.

A :class:`WaypointRoute` (points, per-point speeds and stops, :class:`DriveLimits`) is planned
(:func:`plan_waypoints`) into fillet corners with yaw-rate ramps, speed changes and stops, and
compiled (:func:`waypoint_route`) into the segments of a :class:`sim.speed_profile.CarRoute`; a
run of small corners (a densely sampled curve) is driven as one constant-yaw-rate arc.
"""

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from nav.constants import DEG
from nav.earth import WGS84, Earth
from nav.exceptions import HilnavError
from sim.autopilot import wrap_pi
from sim.speed_profile import (
    MAX_YAW_RATE_RADPS,
    MIN_SPEED_MPS,
    CarRoute,
    Segment,
    Static,
    Stop,
    Straight,
    Turn,
    check_positive,
    check_speed,
    compile_route,
)

#: corner speed floor of the fitting search, m/s: a corner that does not fit even this slowly is an error
MIN_CORNER_SPEED_MPS = 1.0
#: a short leg whose peak speed would exceed its end speeds by less than this holds the higher end speed, m/s
MIN_SPEED_BUMP_MPS = 0.5
#: sharpest corner a waypoint route takes (a reversal has no fillet), rad
MAX_CORNER_RAD = 170.0 * DEG
#: a stop on a bend gentler than this is a stop on the point: the bend is taken at a creep speed
#: right after pulling away, and the car stands within STOP_SNAP_M before the point, rad
STOP_BEND_RAD = 1.0 * DEG
#: how far before the point the car may stand at a gentle-bend stop (the creep corner's tangent
#: plus its launch), m
STOP_SNAP_M = 0.05
#: lat/lon waypoints: largest predicted landing error (tangent-plane mapping) accepted, m
MAX_LATLON_ERROR_M = 1.0
#: the corner-speed fit may refit each leg this many times (plus 20) before it gives up with an error
FIT_ROUNDS_PER_LEG = 50


@dataclass(frozen=True)
class Waypoint:
    """A route point: local ENU east/north of the start in m; ``speed_mps`` = cruise speed of the
    leg leaving this point (kept for the following legs until another point sets one; None =
    keep); ``stop_s`` = come to rest here and stand that long (None = drive through);
    ``corner_speed_mps`` caps the speed of the corner (or drive-through) at this point."""

    e_m: float
    n_m: float
    speed_mps: float | None = None
    stop_s: float | None = None
    corner_speed_mps: float | None = None


@dataclass(frozen=True)
class DriveLimits:
    """Route-wide driving limits of a waypoint route (SI).

    ``speed_mps`` is the cruise speed until a waypoint sets another; ``lat_accel_mps2`` bounds
    v·ψ̇ (so a corner at speed v has radius ≥ v²/lat_accel); ``accel_mps2``/``decel_mps2`` the
    peak longitudinal acceleration/braking; ``yaw_accel_radps2`` the peak |ψ̈| of the turn-entry
    and -exit ramps (the yaw rate is continuous); ``max_yaw_rate_radps`` caps ψ̇ at low speed;
    ``stop_turn_speed_mps`` is the speed of a corner taken from a stop; ``max_cut_m`` the largest
    distance of a corner's apex from its waypoint (corners are slowed until they pass that close);
    ``close`` drives back to the first point (and stands there for its ``stop_s`` again).
    """

    speed_mps: float = 15.0
    lat_accel_mps2: float = 2.0
    accel_mps2: float = 1.5
    decel_mps2: float = 2.0
    yaw_accel_radps2: float = 10.0 * DEG
    max_yaw_rate_radps: float = 30.0 * DEG
    stop_turn_speed_mps: float = 5.0
    max_cut_m: float = 5.0
    close: bool = False


@dataclass(frozen=True)
class WaypointRoute:
    """Waypoints (the first is the start, at rest, heading along the first leg) at (lat, lon, h)."""

    waypoints: tuple[Waypoint, ...]
    lat_rad: float
    lon_rad: float
    h_m: float = 0.0
    limits: DriveLimits = DriveLimits()


@dataclass(frozen=True)
class Corner:
    """The fillet at a waypoint, driven at constant ``speed_mps``: yaw rate ramps 0 → ±``yaw_rate_radps``
    over ``ramp_s``, holds ``hold_s``, ramps back (raised cosine, clothoid-like), turning by ``angle_rad``.

    Symmetric about the corner's bisector: it leaves the incoming leg ``tangent_m`` before the
    waypoint and joins the outgoing leg ``tangent_m`` after it; its midpoint (apex, at
    ``apex_en_m`` ENU m) passes ``apex_m`` from the waypoint; ``radius_m`` = v/ψ̇ on the hold
    (the tightest curvature).

    A merged arc (a run of small corners, e.g. a sampled curve) has ``nodes`` = the run's nodes
    (``node`` = its first), its fillet is about ``vertex_en_m`` (where the run's first and last
    legs meet), ``angle_rad`` is the run's total turn, and ``apex_m`` is the farthest any point
    of the run lies from the driven path (≤ max_cut_m). A plain corner has ``nodes`` = ().
    """

    node: int
    angle_rad: float
    speed_mps: float
    yaw_rate_radps: float
    ramp_s: float
    hold_s: float
    tangent_m: float
    apex_m: float
    apex_en_m: tuple[float, float]
    nodes: tuple[int, ...] = ()
    vertex_en_m: tuple[float, float] | None = None

    @property
    def radius_m(self) -> float:
        return self.speed_mps / self.yaw_rate_radps


@dataclass(frozen=True)
class Leg:
    """The straight from node ``node`` to ``node + 1``: ``start_m``/``end_m`` = distances from its
    first point where the straight part starts (previous corner's exit) and ends (next corner's
    entry or the stop point); speed ``v_start`` → peak ``v_peak`` (cruise ``cruise_m``) → ``v_end``."""

    node: int
    length_m: float
    start_m: float
    end_m: float
    v_start: float
    v_peak: float
    v_end: float
    cruise_m: float


@dataclass(frozen=True)
class WaypointPlan:
    """A waypoint route compiled into segments: ``route`` (a :class:`CarRoute`) plus the geometry.

    ``points_en_m`` are the nodes (n + 1 for a closed route, the last = the first); ``corners``
    the fillets (turning nodes only; a merged arc once, for all nodes of its run); ``legs`` one per
    pair of nodes, except inside a merged arc (none; the legs either side run to its vertex,
    ``length_m`` measured from/to it); ``segment_node[s]`` and
    ``segment_role[s]`` say which node route segment s comes from ("static", "leg", "brake",
    "stop", "launch", "turn").
    """

    route: CarRoute
    points_en_m: np.ndarray
    corners: tuple[Corner, ...]
    legs: tuple[Leg, ...]
    segment_node: tuple[int, ...]
    segment_role: tuple[str, ...]

    @property
    def duration_s(self) -> float:
        return compile_route(self.route).duration_ns * 1e-9


def geodetic_to_local_en(lat_rad: float, lon_rad: float, lat0_rad: float, lon0_rad: float, h0_m: float,
                         earth: Earth = WGS84) -> tuple[float, float]:
    """(east, north) m of (lat, lon) from the start (lat0, lon0, h0) on the tangent plane at the
    start: n = Δφ (R_M + h0), e = Δλ (R_N + h0) cos φ0 with the Earth model's radii at φ0 (WGS-84
    default). First order only: the route is driven in these ENU metres and its lat/lon (GNSS
    truth) follows from integrating the track, so where the car reaches a point depends on the
    path (`latlon_landing_error_m`)."""
    rm, rn = earth.radii(lat0_rad)
    dlon = wrap_pi(lon_rad - lon0_rad)
    e = dlon * (float(rn) + h0_m) * math.cos(lat0_rad)
    return float(e), float((lat_rad - lat0_rad) * (float(rm) + h0_m))


def latlon_landing_error_m(points_en_m: np.ndarray, lat0_rad: float, h0_m: float = 0.0,
                           earth: Earth = WGS84) -> np.ndarray:
    """Predicted east offset (m) of the car's lat/lon from each point's own lat/lon when it reaches
    the point along the polyline ``points_en_m`` (N, 2; ENU m from the start; first order).

    Driving de east at north offset n from the start happens at latitude φ0 + n/R, where a metre
    east is 1/((R_N + h) cos φ) of longitude, not the start's 1/((R_N + h) cos φ0): each piece adds
    de·n·tanφ0/R. Summed over the legs (trapezoid, exact on straight legs): tanφ0/R · ∫n de — path
    dependent (around a closed loop: the enclosed area · tanφ0/R)."""
    xy = np.asarray(points_en_m, dtype=float)
    _, rn = earth.radii(lat0_rad)
    seg = 0.5 * (xy[1:, 1] + xy[:-1, 1]) * np.diff(xy[:, 0])
    return np.abs(np.concatenate([[0.0], np.cumsum(seg)])) * math.tan(lat0_rad) / (float(rn) + h0_m)


_GL_X, _GL_W = np.polynomial.legendre.leggauss(16)


@njit(cache=True)
def _turn_heading(t: float, r: float, ramp: float, hold: float) -> float:
    """Heading change (rad, ≥ 0) at time t from the start of a turn with peak rate r, as `evaluate`."""
    if t < ramp:
        tau = t / ramp
        return r * ramp * 0.5 * (tau - math.sin(math.pi * tau) / math.pi)
    if t < ramp + hold:
        return r * ramp * 0.5 + r * (t - ramp)
    tau = min((t - ramp - hold) / ramp, 1.0)
    return r * ramp * 0.5 + r * hold + r * ramp * (tau - 0.5 * (tau - math.sin(math.pi * tau) / math.pi))


@njit(cache=True)
def _turn_displacement(v: float, r: float, ramp: float, hold: float, t_end: float,
                       glx: np.ndarray, glw: np.ndarray) -> tuple[float, float]:
    """(forward, right) m travelled from a turn's start to t_end: 16-point Gauss–Legendre on cells
    of ≤ 0.5 rad heading change per ramp/hold phase (the heading is analytic on each: ~1e-16 relative)."""
    edges = (0.0, ramp, ramp + hold, 2.0 * ramp + hold)
    fwd = 0.0
    right = 0.0
    for s in range(3):
        a = edges[s]
        b = min(edges[s + 1], t_end)
        if b <= a:
            continue
        m = max(1, math.ceil(r * (b - a) / 0.5))
        h = (b - a) / m
        for c in range(m):
            lo = a + (b - a) * c / m
            for q in range(glx.shape[0]):
                phi = _turn_heading(lo + 0.5 * h * (glx[q] + 1.0), r, ramp, hold)
                w = 0.5 * h * glw[q]
                fwd += w * math.cos(phi)
                right += w * math.sin(phi)
    return v * fwd, v * right


def _corner_shape(a: float, v: float, lim: DriveLimits,
                  rho: float = 0.0) -> tuple[float, float, float, float, float, float]:
    """(peak rate, ramp, hold, tangent, apex forward, apex right) of a right turn by a > 0 at speed v:
    peak rate min(a_lat/v, max rate, v/rho if rho > 0 m), ramps at the yaw-acceleration limit (a turn
    too small for two full ramps peaks lower, no hold); the apex relative to the vertex, in the
    incoming leg's frame."""
    r = min(lim.lat_accel_mps2 / v, lim.max_yaw_rate_radps, v / rho if rho > 0.0 else math.inf)
    ramp = r * math.pi / (2.0 * lim.yaw_accel_radps2)  # peak ψ̈ of a raised cosine: r π / (2 T)
    if r * ramp > a:  # two ramps alone turn r·ramp: lower the peak so that they turn exactly `a`
        r = math.sqrt(2.0 * lim.yaw_accel_radps2 * a / math.pi)
        ramp = a / r
        hold = 0.0
    else:
        hold = a / r - ramp
    total = 2 * ramp + hold
    dx, dy = _turn_displacement(v, r, ramp, hold, total, _GL_X, _GL_W)
    # D = tangent · (u_in + u_out), u_in + u_out = (1 + cos a, sin a) in (forward, right)
    tangent = (dx * (1.0 + math.cos(a)) + dy * math.sin(a)) / ((1.0 + math.cos(a)) ** 2 + math.sin(a) ** 2)
    hx, hy = _turn_displacement(v, r, ramp, hold, total / 2, _GL_X, _GL_W)
    return r, ramp, hold, tangent, hx - tangent, hy


def _corner(node: int, angle: float, v: float, lim: DriveLimits, vertex_en: np.ndarray,
            bearing_in: float, rho: float = 0.0) -> Corner:
    """The fillet for turning by ``angle`` at speed v at ``vertex_en`` (ENU m), coming in on
    ``bearing_in`` (`_corner_shape`; a left turn mirrors the right one)."""
    r, ramp, hold, tangent, fwd, right = _corner_shape(abs(angle), v, lim, rho)
    right = math.copysign(right, angle)
    sb, cb = math.sin(bearing_in), math.cos(bearing_in)  # forward (sin, cos), right (cos, −sin) in E, N
    apex = (float(vertex_en[0] + fwd * sb + right * cb), float(vertex_en[1] + fwd * cb - right * sb))
    return Corner(node, angle, v, r, ramp, hold, tangent, float(math.hypot(fwd, right)), apex)


def _apex(a: float, v: float, lim: DriveLimits) -> float:
    *_, fwd, right = _corner_shape(a, v, lim)
    return math.hypot(fwd, right)


def _largest_speed(ok: Callable[[float], bool], lo: float, hi: float) -> float:
    """The largest v in [lo, hi] with ok(v) (ok monotone: true below some speed; ok(lo) holds)."""
    if ok(hi):
        return hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-7 * hi:
            break
    return lo


def _speed_dist(v0: float, v1: float, acc: float) -> float:
    """Distance of a raised-cosine speed change v0 → v1 at peak acceleration acc: π|v1² − v0²|/(4 acc)."""
    return math.pi * abs(v1 * v1 - v0 * v0) / (4.0 * acc)


def _m(x: float) -> str:
    """A distance for a message: three significant digits below 100 m (0.02, 3.16, 35.1), else whole m."""
    return f"{x:.3g}" if abs(x) < 100 else f"{x:.0f}"


def _check_waypoints(wr: WaypointRoute) -> None:
    """The values plan_waypoints needs, keyed ``drive.…`` / ``waypoints[i].…`` (SI names)."""
    lim, pts = wr.limits, wr.waypoints
    for name in ("lat_accel_mps2", "accel_mps2", "decel_mps2", "yaw_accel_radps2",
                 "max_yaw_rate_radps", "max_cut_m"):
        check_positive(getattr(lim, name), name, "drive")
    for name in ("speed_mps", "stop_turn_speed_mps"):
        check_speed(getattr(lim, name), "drive", name)
    if lim.max_yaw_rate_radps > MAX_YAW_RATE_RADPS:
        raise HilnavError(f"drive: max_yaw_rate_radps must be <= π/3 rad/s (60 °/s), "
                          f"got {lim.max_yaw_rate_radps}")
    n = len(pts)
    need = 3 if lim.close else 2
    if n < need:
        what = " for a closed route" if lim.close else ""
        raise HilnavError(f"waypoints: need at least {need} points{what}, got {n}")
    for i, p in enumerate(pts):
        for f in ("e_m", "n_m"):
            if not math.isfinite(getattr(p, f)):
                raise HilnavError(f"waypoints[{i}].{f}: must be finite, got {getattr(p, f)!r}")
        for f in ("speed_mps", "corner_speed_mps"):
            if getattr(p, f) is not None:
                check_speed(getattr(p, f), f"waypoints[{i}]", f)
        if p.stop_s is not None:
            check_positive(p.stop_s, "stop_s", f"waypoints[{i}]", zero_ok=True)
    if pts[0].e_m != 0.0 or pts[0].n_m != 0.0:
        raise HilnavError(f"waypoints[0]: the first point is the start ([initial]): e_m = n_m = 0, "
                          f"got ({pts[0].e_m}, {pts[0].n_m})")
    if not lim.close and pts[-1].speed_mps is not None:
        raise HilnavError(f"waypoints[{n - 1}].speed_mps: the last point of an open route has no leg after")
    for i in (0, n - 1) if not lim.close else (0,):
        if pts[i].corner_speed_mps is not None:
            raise HilnavError(f"waypoints[{i}].corner_speed_mps: the route starts/ends at rest there "
                              "(no corner)")
    if lim.close and pts[-1].e_m == 0.0 and pts[-1].n_m == 0.0:
        raise HilnavError(f"waypoints[{n - 1}]: repeats the start; with drive.close = true leave it out")


#: consecutive same-sign corners with less than this much straight between their fillets (at the
#: slower one's speed; overlapping fillets: negative) form a run that is driven as one arc, s
MERGE_GAP_S = 1.0
#: sample spacing of the driven path when a merged arc is checked against its points, m
ARC_STEP_M = 0.5


def _dist_to_path(q: np.ndarray, path: np.ndarray, block_elems: int = 250_000) -> np.ndarray:
    """Distance (m) of points q (K, 2) to the polyline ``path`` (N, 2), in blocks of points so
    that the (points × segments) temporaries stay under ``block_elems`` pairs (a 10 km curve
    sampled every 10 m against its 0.5-m path needed 3 GB in one piece)."""
    a, ab = path[:-1], np.diff(path, axis=0)
    den = np.maximum(np.einsum("nk,nk->n", ab, ab), 1e-300)
    out = np.empty(len(q))
    step = max(1, block_elems // max(len(a), 1))
    for i in range(0, len(q), step):
        qb = q[i : i + step]
        t = np.clip(np.einsum("qnk,nk->qn", qb[:, None, :] - a[None], ab) / den, 0.0, 1.0)
        near = a[None] + t[..., None] * ab[None]
        out[i : i + step] = np.linalg.norm(qb[:, None, :] - near, axis=-1).min(axis=1)
    return out


def _turn_path(c: Corner, bearing_in: float, vertex_en: np.ndarray) -> np.ndarray:
    """ENU points (N, 2) m of corner c's fillet about ``vertex_en``, entry to exit, ≤ ARC_STEP_M apart."""
    total = 2.0 * c.ramp_s + c.hold_s
    n = max(16, math.ceil(c.speed_mps * total / ARC_STEP_M)) + 1
    v, r = c.speed_mps, c.yaw_rate_radps
    fr = np.array([_turn_displacement(v, r, c.ramp_s, c.hold_s, float(t), _GL_X, _GL_W)
                   for t in np.linspace(0.0, total, n)])
    u = np.array([math.sin(bearing_in), math.cos(bearing_in)])
    right = math.copysign(1.0, c.angle_rad) * np.array([u[1], -u[0]])
    return vertex_en - c.tangent_m * u + fr[:, :1] * u + fr[:, 1:] * right


def _fit_radius(q: np.ndarray, vertex: np.ndarray, u_in: np.ndarray, u_out: np.ndarray, a: float,
                rho_max: float) -> float:
    """Radius (m, ≤ rho_max) of the circle tangent to both legs' lines (meeting at ``vertex`` at a
    turn of ``a`` rad) that passes closest (minimax) to the points q (K, 2): a grid, then a finer one."""
    sgn = math.copysign(1.0, a)
    w = sgn * (np.array([u_in[1], -u_in[0]]) + np.array([u_out[1], -u_out[0]]))
    w /= np.linalg.norm(w)
    k = 1.0 / math.cos(0.5 * abs(a))

    def dev(rho: np.ndarray) -> np.ndarray:
        c = vertex + (k * rho)[:, None] * w
        return np.abs(np.linalg.norm(q[None] - c[:, None], axis=-1) - rho[:, None]).max(axis=1)

    grid = np.geomspace(1e-3 * rho_max, rho_max, 400)
    i = int(np.argmin(dev(grid)))
    fine = np.linspace(grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)], 400)
    return float(fine[int(np.argmin(dev(fine)))])


def _merge_runs(xy: np.ndarray, length: np.ndarray, bearing: np.ndarray, vleg: list[float],
                angle: list[float], stop: list[bool], cap: list[float],
                lim: DriveLimits) -> list[tuple[int, int, np.ndarray, float, float, float]]:
    """Runs of small corners to drive as one arc: (first node, last node, vertex ENU m, total turn
    rad, radius m, speed m/s) for each run of ≥ 2 consecutive same-sign, non-stop corners whose
    fillets leave < MERGE_GAP_S of straight between them, that turns ≤ MAX_CORNER_RAD in all, and
    whose arc (the circle tangent to the run's first and last legs fitted to its points, at
    v ≤ √(lat_accel·R), ramps at the yaw-acceleration limit) starts and ends on those legs' lines
    after the previous and before the next point, and passes within max_cut_m of every point of
    the run, at its speed and at the floor speed."""
    m = len(length)

    def free(k: int) -> bool:
        return 0 < k < m and angle[k] != 0.0 and not stop[k]

    v0 = [min(vleg[k - 1], vleg[k], cap[k]) if free(k) else 0.0 for k in range(m + 1)]
    tan = [_corner_shape(abs(angle[k]), v0[k], lim)[3] if free(k) else 0.0 for k in range(m + 1)]
    runs, k = [], 1
    while k < m:
        k1 = k
        while (free(k1) and free(k1 + 1) and angle[k1] * angle[k1 + 1] > 0
               and length[k1] - tan[k1] - tan[k1 + 1] < MERGE_GAP_S * min(v0[k1], v0[k1 + 1])):
            k1 += 1
        if k1 > k:
            runs.append((k, k1))
        k = k1 + 1
    out = []
    for k0, k1 in runs:
        a = float(sum(angle[k0:k1 + 1]))
        if abs(a) > MAX_CORNER_RAD:
            continue
        b_in, b_out = float(bearing[k0 - 1]), float(bearing[k1])
        u_in = np.array([math.sin(b_in), math.cos(b_in)])
        u_out = np.array([math.sin(b_out), math.cos(b_out)])
        det = u_in[0] * u_out[1] - u_in[1] * u_out[0]
        d = xy[k1] - xy[k0]
        s = (d[0] * u_out[1] - d[1] * u_out[0]) / det  # xy[k0] + s u_in = vertex = xy[k1] − t u_out
        t = (u_in[0] * d[1] - u_in[1] * d[0]) / det
        if not (s > 0.0 and t > 0.0):
            continue
        vertex = xy[k0] + s * u_in
        room_in, room_out = float(length[k0 - 1] + s), float(length[k1] + t)
        q = xy[k0:k1 + 1]
        rho = _fit_radius(q, vertex, u_in, u_out, a, min(room_in, room_out) / math.tan(0.5 * abs(a)))
        v = min(*vleg[k0 - 1:k1 + 1], *cap[k0:k1 + 1], math.sqrt(lim.lat_accel_mps2 * rho),
                lim.max_yaw_rate_radps * rho)
        ok = v >= MIN_SPEED_MPS
        # next to a stop (or the route's start and end, at rest) the arc's ONE speed must leave
        # room to brake to it (launch from it) on the short leg; else the fit would slow the whole
        # arc to a crawl (twice the time of braking corner by corner along the curve): keep corners
        at_rest_after = k1 + 1 >= m or stop[k1 + 1]
        at_rest_before = k0 - 1 <= 0 or stop[k0 - 1]
        for u in (v, min(MIN_CORNER_SPEED_MPS, v)) if ok else ():
            c = _corner(k0, a, u, lim, vertex, b_in, rho)
            if c.tangent_m > min(room_in, room_out):
                ok = False
                break
            if u == v and (
                (at_rest_after and room_out - c.tangent_m < v * v / (2.0 * lim.decel_mps2))
                or (at_rest_before and room_in - c.tangent_m < v * v / (2.0 * lim.accel_mps2))
            ):
                ok = False
                break
            path = np.vstack([xy[k0 - 1], _turn_path(c, b_in, vertex), xy[k1 + 1]])
            if _dist_to_path(q, path).max() > lim.max_cut_m:
                ok = False
                break
        if ok:
            out.append((k0, k1, vertex, a, rho, v))
    return out


def plan_waypoints(wr: WaypointRoute) -> WaypointPlan:
    """Compile a waypoint route into :class:`Straight`/:class:`Turn`/:class:`Stop`/:class:`Static`
    segments (so `compile_route`, the kernel and the chunking are those of any segment route).

    Corner speeds start at min(speed of the legs either side, the point's ``corner_speed_mps``) —
    from a stop ``stop_turn_speed_mps`` — lowered until the apex passes within ``max_cut_m`` of the
    point, then, leg by leg, lowered (the faster end first, by bisection, down to
    MIN_CORNER_SPEED_MPS) until every leg holds its corners' tangents plus the speed changes; a
    stop waypoint without a corner stops on the point, one with a corner stops before the fillet
    (tangent + launch distance; a bend under STOP_BEND_RAD is crept round, within STOP_SNAP_M of
    the point). Bad input raises HilnavError keyed ``waypoints[i]``, ``waypoints[i].field`` or
    ``drive.field``.

    First, runs of small corners (`_merge_runs`: same sign, no stops, fillets leaving less than
    MERGE_GAP_S of straight between them) become one arc each: a turn by the run's total angle
    about the vertex of its first and last legs, at the radius R fitted to its points and the speed
    min(legs, corner_speed_mps caps, √(lat_accel R), max_yaw_rate R) — kept only where it passes
    every point of the run within max_cut_m. If the arcs then do not fit with their neighbours,
    the route is planned corner by corner instead.
    """
    lim, pts = wr.limits, wr.waypoints
    _check_waypoints(wr)
    n = len(pts)
    idx = [*range(n), 0] if lim.close else list(range(n))  # node → waypoint index
    m = len(idx) - 1  # legs
    xy = np.array([[pts[i].e_m, pts[i].n_m] for i in idx])
    seg_vec = np.diff(xy, axis=0)
    length = np.hypot(seg_vec[:, 0], seg_vec[:, 1])
    for j in range(m):
        if length[j] < 1e-3:
            raise HilnavError(f"waypoints[{idx[j + 1]}]: the same point as waypoints[{idx[j]}] "
                              f"({length[j]:.3g} m apart; consecutive points must differ)")
    bearing = np.arctan2(seg_vec[:, 0], seg_vec[:, 1])  # clockwise from north
    vleg, v = [], lim.speed_mps
    for j in range(m):
        v = pts[idx[j]].speed_mps or v
        vleg.append(v)
    angle = [0.0] * (m + 1)
    stop = [False] * (m + 1)
    for k in range(1, m):
        d = wrap_pi(float(bearing[k] - bearing[k - 1]))
        if abs(d) > MAX_CORNER_RAD:
            raise HilnavError(f"waypoints[{idx[k]}]: corner of {math.degrees(d):+.1f}° is too sharp "
                              f"(allowed |turn| <= {math.degrees(MAX_CORNER_RAD):.0f}°)")
        angle[k] = d if abs(d) > 1e-9 else 0.0
        stop[k] = pts[idx[k]].stop_s is not None
    cap = [(pts[i].corner_speed_mps or math.inf) for i in idx]
    runs = _merge_runs(xy, length, bearing, vleg, angle, stop, cap, lim)
    if runs:  # drive each run as one arc: its nodes collapse into one about the legs' vertex
        first = {r[0]: r for r in runs}
        keep, k = [], 0
        while k <= m:
            keep.append(k)
            k = first[k][1] + 1 if k in first else k + 1
        xy_r = np.array([first[k][2] if k in first else xy[k] for k in keep])
        leg_of = [keep[j + 1] - 1 for j in range(len(keep) - 1)]  # reduced leg → original leg
        seg_r = np.diff(xy_r, axis=0)
        b_r = bearing[leg_of]
        if np.all(seg_r[:, 0] * np.sin(b_r) + seg_r[:, 1] * np.cos(b_r) > 1e-3):  # arcs in order
            try:
                return _solve(wr, [idx[k] for k in keep], keep, xy, xy_r, b_r, [vleg[j] for j in leg_of],
                              [sum(angle[k:first[k][1] + 1]) if k in first else angle[k] for k in keep],
                              [stop[k] for k in keep], [cap[k] for k in keep],
                              {j: first[k] for j, k in enumerate(keep) if k in first})
            except HilnavError:
                pass  # the arcs do not fit with their neighbours: drive the runs corner by corner
    return _solve(wr, idx, list(range(m + 1)), xy, xy, bearing, vleg, angle, stop, cap, {})


def _solve(wr: WaypointRoute, idx: list[int], orig: list[int], xy_pts: np.ndarray, xy: np.ndarray,
           bearing: np.ndarray, vleg: list[float], angle: list[float], stop: list[bool], cap: list[float],
           arcs: dict[int, tuple[int, int, np.ndarray, float, float, float]]) -> WaypointPlan:
    """Corner speeds, fit and segments of the node list (merged arcs collapsed: node j is waypoint
    idx[j], original node orig[j], at xy[j]; arcs[j] = its `_merge_runs` entry; legs along
    ``bearing``); `plan_waypoints` documents it."""
    lim, pts = wr.limits, wr.waypoints
    m = len(xy) - 1
    seg_vec = np.diff(xy, axis=0)
    length = np.hypot(seg_vec[:, 0], seg_vec[:, 1])
    vc = [0.0] * (m + 1)
    floor = [0.0] * (m + 1)
    rho = [0.0] * (m + 1)
    for k in range(1, m):
        a = abs(angle[k])
        if k in arcs:  # checked against its points by _merge_runs at its speed and the floor
            rho[k], vc[k] = arcs[k][4], arcs[k][5]
            floor[k] = min(MIN_CORNER_SPEED_MPS, vc[k])
            continue
        vc[k] = min(vleg[k - 1], vleg[k], cap[k])
        if stop[k] and not a:
            vc[k] = 0.0
        elif stop[k] and a < STOP_BEND_RAD:  # creep round: stand within STOP_SNAP_M of the point

            def near(u: float, a: float = a) -> bool:
                return _corner_shape(a, u, lim)[3] + _speed_dist(0.0, u, lim.accel_mps2) <= STOP_SNAP_M

            vc[k] = _largest_speed(near, MIN_SPEED_MPS, min(vc[k], lim.stop_turn_speed_mps))
        elif stop[k]:
            vc[k] = min(vc[k], lim.stop_turn_speed_mps)
        floor[k] = min(MIN_CORNER_SPEED_MPS, vc[k])
        if a:
            cut = _apex(a, floor[k], lim)
            if cut > lim.max_cut_m:
                capped = lim.lat_accel_mps2 / floor[k] > lim.max_yaw_rate_radps
                why = " (the yaw rate is capped there by drive.max_yaw_rate_radps)" if capped else ""
                raise HilnavError(
                    f"waypoints[{idx[k]}]: the corner of {math.degrees(angle[k]):+.1f}° passes {_m(cut)} m "
                    f"from the point even at {floor[k]:g} m/s{why}, more than drive.max_cut_m = "
                    f"{lim.max_cut_m:g}: raise drive.max_cut_m or split the corner with another waypoint")
            vc[k] = _largest_speed(lambda u, a=a: _apex(a, u, lim) <= lim.max_cut_m, floor[k], vc[k])
    corners: dict[int, Corner] = {}

    def corner(k: int) -> Corner | None:
        if not angle[k]:
            return None
        c = corners.get(k)
        if c is None or c.speed_mps != vc[k]:
            c = _corner(orig[k], angle[k], vc[k], lim, xy[k], float(bearing[k - 1]), rho[k])
            if k in arcs:  # apex_m: the farthest point of the run from the driven path
                k0, k1 = arcs[k][:2]
                arc = _turn_path(c, float(bearing[k - 1]), xy[k])
                path = np.vstack([xy_pts[k0 - 1], arc, xy_pts[k1 + 1]])
                cut = float(_dist_to_path(xy_pts[k0:k1 + 1], path).max())
                c = replace(c, apex_m=cut, nodes=tuple(range(k0, k1 + 1)),
                            vertex_en_m=(float(xy[k][0]), float(xy[k][1])))
            corners[k] = c
        return c

    def offsets(j: int) -> tuple[float, float, float, float]:
        """(start offset, end offset, start speed, end speed) of leg j."""
        ca, cb = corner(j), corner(j + 1)
        a = ca.tangent_m if ca else 0.0
        b = cb.tangent_m if cb else 0.0
        if cb and stop[j + 1]:
            b += _speed_dist(0.0, vc[j + 1], lim.accel_mps2)
        va = 0.0 if j == 0 else vc[j]
        vb = 0.0 if j + 1 == m or stop[j + 1] else vc[j + 1]
        return a, b, va, vb

    def shortfall(j: int) -> float:
        a, b, va, vb = offsets(j)
        acc = lim.accel_mps2 if vb > va else lim.decel_mps2
        return a + b + _speed_dist(va, vb, acc) - float(length[j])

    def refuse(j: int) -> HilnavError:
        a, b, va, vb = offsets(j)
        turning = [k for k in (j, j + 1) if 0 < k < m and angle[k]]
        if turning:
            k = max(turning, key=lambda q: corners[q].tangent_m)
            c = corners[k]
            capped = c.yaw_rate_radps >= lim.max_yaw_rate_radps and c.hold_s > 0
            why = "raise drive.max_yaw_rate_radps (it binds there) or drive.yaw_accel_radps2" if capped else \
                "raise drive.yaw_accel_radps2"
            return HilnavError(
                f"waypoints[{idx[k]}]: the corner of {math.degrees(angle[k]):+.1f}° does not fit between "
                f"waypoints[{idx[j]}] and waypoints[{idx[j + 1]}]: the fillets need {_m(a + b)} m "
                f"of the {_m(length[j])} m leg even at {c.speed_mps:g} m/s; move the points apart or {why}")
        return HilnavError(
            f"waypoints[{idx[j + 1]}]: {_m(length[j])} m from waypoints[{idx[j]}] is too short to "
            f"change speed from {va:g} to {vb:g} m/s; move the points apart")

    def fit(j: int) -> None:
        """Lower leg j's free end speeds to the highest common level L (each end min(own, L), not
        below its floor) at which the leg holds its corners and speed changes."""
        ends = [k for k in (j, j + 1) if 0 < k < m and vc[k] > floor[k]]
        old = {k: vc[k] for k in ends}

        def holds(level: float) -> bool:
            for k in ends:
                vc[k] = max(floor[k], min(old[k], level))
            return shortfall(j) <= 1e-9

        if not ends or not holds(0.0):
            raise refuse(j)
        holds(_largest_speed(holds, 0.0, max(old.values())))

    queue, queued = deque(range(m)), set(range(m))
    budget = total = FIT_ROUNDS_PER_LEG * (m + 20)
    while queue:
        budget -= 1
        if budget < 0:
            raise HilnavError(f"waypoints: the corner speeds did not settle in {total} leg fits "
                              "(legs much shorter than their corners?); move the points apart")
        j = queue.popleft()
        queued.discard(j)
        if shortfall(j) > 1e-9:
            fit(j)
            for q in (j - 1, j + 1):
                if 0 <= q < m and q not in queued:
                    queue.append(q)
                    queued.add(q)
    bad = next((j for j in range(m) if shortfall(j) > 1e-9), None)
    if bad is not None:  # cannot happen after the queue empties; never hand out an infeasible plan
        raise refuse(bad)

    segs: list[Segment] = []
    seg_node: list[int] = []
    role: list[str] = []

    def put(s: Segment, node: int, what: str) -> None:
        segs.append(s)
        seg_node.append(node)
        role.append(what)

    dwell0 = pts[0].stop_s or 0.0
    if dwell0 > 0:
        put(Static(dwell0), 0, "static")
    legs: list[Leg] = []
    for j in range(m):
        c = corner(j) if j > 0 else None
        if c is not None:
            if stop[j]:
                put(Straight(vc[j], duration_s=0.0, accel_mps2=lim.accel_mps2), orig[j], "launch")
            put(Turn(c.angle_rad, c.yaw_rate_radps, ramp_s=c.ramp_s), orig[j], "turn")
        a, b, va, vb = offsets(j)
        span = max(float(length[j]) - a - b, 0.0)
        ka, kd = math.pi / (4 * lim.accel_mps2), math.pi / (4 * lim.decel_mps2)
        vp = math.sqrt(max((span + ka * va * va + kd * vb * vb) / (ka + kd), 0.0))
        vp = max(min(vp, vleg[j]), va, vb)
        if 0.0 < max(va, vb) and vp - max(va, vb) < MIN_SPEED_BUMP_MPS:  # no speed-up-and-brake blip
            vp = max(va, vb)
        cruise = max(span - ka * (vp * vp - va * va) - kd * (vp * vp - vb * vb), 0.0)
        legs.append(Leg(orig[j], float(length[j]), a, float(length[j]) - b, va, vp, vb, cruise))
        if vp > 0.0:  # (a leg from a stop to a stop filled by the corner's tangent and launch: none)
            put(Straight(vp, duration_s=cruise / vp, accel_mps2=lim.accel_mps2), orig[j], "leg")
        if vb == 0.0:
            dwell = pts[idx[j + 1]].stop_s or 0.0
            put(Stop(duration_s=dwell, decel_mps2=lim.decel_mps2), orig[j + 1], "stop")
        elif vb < vp:
            put(Straight(vb, duration_s=0.0, accel_mps2=lim.decel_mps2), orig[j], "brake")
    out = tuple(c for k in range(1, m) if (c := corner(k)) is not None)
    for c in out:
        if c.nodes and c.apex_m > lim.max_cut_m:  # (the fit slowed it; plan_waypoints falls back)
            raise HilnavError(f"waypoints[{idx[orig.index(c.node)]}]: the arc passes {_m(c.apex_m)} m from "
                              f"a point of its run, more than drive.max_cut_m = {lim.max_cut_m:g}")
    route = CarRoute(segments=tuple(segs), lat_rad=wr.lat_rad, lon_rad=wr.lon_rad, h_m=wr.h_m,
                     heading_rad=float(bearing[0]))
    return WaypointPlan(route, xy_pts, out, tuple(legs), tuple(seg_node), tuple(role))


def waypoint_route(wr: WaypointRoute) -> CarRoute:
    """The :class:`CarRoute` a waypoint route drives (`plan_waypoints(wr).route`)."""
    return plan_waypoints(wr).route

