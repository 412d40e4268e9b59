"""Speed profile of a car route: segments compiled into pieces of speed, yaw rate and grade.

A route is a list of segments (:class:`Static`, :class:`Straight`, :class:`Turn`, :class:`Stop`)
compiled into *pieces*: intervals on which speed v, yaw rate ψ̇ and road grade ϑ each blend
from a start to an end value with the raised cosine σ(τ) = (1 − cos πτ)/2, τ ∈ [0, 1]. So v,
ψ̇ and ϑ are C¹ (their derivatives start and end at zero): the acceleration and the body
rates are continuous, and all of them are analytic (no finite differences). ψ is the
closed-form integral of ψ̇. A route from waypoints (sim.waypoints) is compiled into such
segments; the car's trajectory along the pieces is sim.kinematic's.
Angles in rad, speeds m/s, times s (segment data) and integer ns (the grid).
"""

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from nav.constants import DEG
from nav.exceptions import HilnavError

#: default internal rate of kinematic scenes: 400 Hz (2.5 ms, four steps per 10 ms IMU frame)
DEFAULT_DT_NS = 2_500_000
#: speed limits of any car route (segments and waypoints; the scene schema uses the same), m/s
MIN_SPEED_MPS, MAX_SPEED_MPS = 0.1, 60.0
#: yaw-rate cap of any car route, rad/s (60 °/s)
MAX_YAW_RATE_RADPS = math.pi / 3
#: longest car route compile_route accepts, s (≈ 11.6 days; the ns grid holds it with room)
MAX_ROUTE_S = 1e6


@dataclass(frozen=True)
class Static:
    """Stand still (the vehicle must already be at rest) for ``duration_s`` s."""

    duration_s: float


@dataclass(frozen=True)
class Straight:
    """Drive straight: blend to ``speed_mps`` (peak acceleration ``accel_mps2``), then to the road
    grade ``grade_rad`` over ``grade_ramp_s`` s, then cruise for ``duration_s`` s or ``length_m`` m.

    The grade (pitch of the road, + uphill) persists into the following segments.
    """

    speed_mps: float
    duration_s: float | None = None
    length_m: float | None = None
    accel_mps2: float = 1.5
    grade_rad: float | None = None
    grade_ramp_s: float = 5.0


@dataclass(frozen=True)
class Turn:
    """Turn by ``angle_rad`` (+ right/clockwise, − left) at peak yaw rate ``yaw_rate_radps`` (> 0),
    ramping the yaw rate in and out over ``ramp_s`` s each; keeps the speed (or first blends to
    ``speed_mps`` if given). Needs a moving vehicle. A turn shorter than yaw_rate · ramp_s gets
    shorter ramps (|angle|/yaw_rate each) and no hold."""

    angle_rad: float
    yaw_rate_radps: float = 0.2
    speed_mps: float | None = None
    ramp_s: float = 2.0
    accel_mps2: float = 1.5


@dataclass(frozen=True)
class Stop:
    """Brake to rest (peak deceleration ``decel_mps2``), then stand still for ``duration_s`` s."""

    duration_s: float = 0.0
    decel_mps2: float = 1.5


Segment = Static | Straight | Turn | Stop


@dataclass(frozen=True)
class CarRoute:
    """A car route: start point and heading, then the segments in order (starts at rest)."""

    segments: tuple[Segment, ...]
    lat_rad: float
    lon_rad: float
    h_m: float = 0.0
    heading_rad: float = 0.0
    grade_rad: float = 0.0  #: initial road grade



# --------------------------------------------------------------------------- pieces
@dataclass
class Pieces:
    """Compiled profile: piece p spans [start_ns[p], start_ns[p] + dur_ns[p]) relative to t0.

    On it v, ψ̇, ϑ blend from ``*_a`` to ``*_b`` by σ(τ); ``psi0``/``seg`` are the heading at its
    start and the index of the route segment it came from.
    """

    start_ns: np.ndarray
    dur_ns: np.ndarray
    v_a: np.ndarray
    v_b: np.ndarray
    r_a: np.ndarray
    r_b: np.ndarray
    th_a: np.ndarray
    th_b: np.ndarray
    psi0: np.ndarray
    seg: np.ndarray

    @property
    def duration_ns(self) -> int:
        return int(self.start_ns[-1] + self.dur_ns[-1]) if len(self.start_ns) else 0


def check_positive(value: float | None, what: str, where: str, *, zero_ok: bool = False) -> float:
    if value is None or not math.isfinite(value) or value < 0 or (value == 0 and not zero_ok):
        rel = ">= 0" if zero_ok else "> 0"
        raise HilnavError(f"{where}: {what} must be a finite number {rel}, got {value!r}")
    return float(value)


def check_speed(value: float | None, where: str, what: str = "speed_mps",
                low: float = MIN_SPEED_MPS) -> float:
    """A speed in [low, MAX_SPEED_MPS] m/s (low = 0: > 0; the planner's short legs may peak lower
    than the MIN_SPEED_MPS that inputs need)."""
    v = check_positive(value, what, where)
    if not low <= v <= MAX_SPEED_MPS:
        rel = f"within [{low:g}, {MAX_SPEED_MPS:g}]" if low else f"<= {MAX_SPEED_MPS:g}"
        raise HilnavError(f"{where}: {what} must be {rel} m/s, got {v:g}")
    return v


def compile_route(route: CarRoute) -> Pieces:
    """Turn the segment list into pieces; bad segments raise HilnavError naming index and field."""
    # (dur_ns, v_a, v_b, peak yaw rate, kind 0 none/1 ramp-in/2 hold/3 ramp-out, th_a, th_b, segment)
    rows: list[tuple[int, float, float, float, int, float, float, int]] = []
    state = {"v": 0.0, "th": float(route.grade_rad), "t": 0.0}
    if not route.segments:
        raise HilnavError("car route: no segments")
    if abs(route.grade_rad) > 0.3 or not math.isfinite(route.grade_rad):
        raise HilnavError(f"car route: grade_rad must be within ±0.3 rad, got {route.grade_rad!r}")

    def add(dur_s: float, v_b: float, r: float, th_b: float, i: int, ramp_r: int = 0) -> None:
        state["t"] += dur_s
        if state["t"] > MAX_ROUTE_S:
            raise HilnavError(f"car route segment {i}: the route would last more than {MAX_ROUTE_S:g} s "
                              f"(> {state['t']:.3g} s here); raise the speeds or shorten it")
        n = round(dur_s * 1e9)
        if n <= 0:
            return
        rows.append((n, state["v"], v_b, r, ramp_r, state["th"], th_b, i))
        state["v"], state["th"] = v_b, th_b

    def speed_to(v1: float, acc: float, i: int) -> None:
        dv = v1 - state["v"]
        if dv != 0.0:
            add(math.pi * abs(dv) / (2.0 * acc), v1, 0.0, state["th"], i)

    for i, s in enumerate(route.segments):
        where = f"car route segment {i} ({type(s).__name__})"
        if isinstance(s, Static):
            d = check_positive(s.duration_s, "duration_s", where)
            if state["v"] != 0.0:
                raise HilnavError(f"{where}: vehicle is moving ({state['v']} m/s); insert a Stop first")
            add(d, 0.0, 0.0, state["th"], i)
        elif isinstance(s, Stop):
            speed_to(0.0, check_positive(s.decel_mps2, "decel_mps2", where), i)
            add(check_positive(s.duration_s, "duration_s", where, zero_ok=True), 0.0, 0.0, state["th"], i)
        elif isinstance(s, Straight):
            v = check_speed(s.speed_mps, where, low=0.0)
            speed_to(v, check_positive(s.accel_mps2, "accel_mps2", where), i)
            if s.grade_rad is not None and s.grade_rad != state["th"]:
                if not (math.isfinite(s.grade_rad) and abs(s.grade_rad) <= 0.3):
                    raise HilnavError(f"{where}: grade_rad must be within ±0.3 rad, got {s.grade_rad!r}")
                add(check_positive(s.grade_ramp_s, "grade_ramp_s", where), v, 0.0, float(s.grade_rad), i)
            if (s.duration_s is None) == (s.length_m is None):
                raise HilnavError(f"{where}: give exactly one of duration_s, length_m")
            if s.duration_s is not None:
                d = check_positive(s.duration_s, "duration_s", where, zero_ok=True)
            else:
                d = check_positive(s.length_m, "length_m", where) / v
            add(d, v, 0.0, state["th"], i)
        elif isinstance(s, Turn):
            if s.speed_mps is not None:
                acc = check_positive(s.accel_mps2, "accel_mps2", where)
                speed_to(check_speed(s.speed_mps, where, low=0.0), acc, i)
            v = state["v"]
            if v <= 0.0:
                raise HilnavError(f"{where}: a car cannot turn at rest; give speed_mps or drive first")
            r = check_positive(s.yaw_rate_radps, "yaw_rate_radps", where)
            if r > MAX_YAW_RATE_RADPS:
                raise HilnavError(f"{where}: yaw_rate_radps must be <= π/3 rad/s (60 °/s), got {r}")
            ramp = check_positive(s.ramp_s, "ramp_s", where)
            ang = float(s.angle_rad)
            if not math.isfinite(ang) or ang == 0.0:
                raise HilnavError(f"{where}: angle_rad must be finite and non-zero, got {s.angle_rad!r}")
            ramp = min(ramp, abs(ang) / r)  # a short turn: ramps only, still peaking at r
            hold = abs(ang) / r - ramp
            sr = math.copysign(r, ang)
            add(ramp, v, sr, state["th"], i, ramp_r=1)  # yaw rate 0 → ±r
            add(hold, v, sr, state["th"], i, ramp_r=2)  # hold ±r
            add(ramp, v, sr, state["th"], i, ramp_r=3)  # ±r → 0
        else:
            raise HilnavError(f"{where}: unknown segment type; allowed: Static, Straight, Turn, Stop")
    if not rows:
        raise HilnavError("car route: all segments have zero duration")

    dur = np.array([r[0] for r in rows], dtype=np.int64)
    start = np.concatenate([[0], np.cumsum(dur)[:-1]]).astype(np.int64)
    r_peak = np.array([r[3] for r in rows])
    kind = np.array([r[4] for r in rows])
    r_a = np.where(kind == 1, 0.0, r_peak)
    r_b = np.where(kind == 3, 0.0, r_peak)
    # exact heading at each piece start: ∫ψ̇ over a piece = T (r_a + r_b)/2 for the raised cosine
    inc = dur * 1e-9 * 0.5 * (r_a + r_b)
    psi0 = route.heading_rad + np.concatenate([[0.0], np.cumsum(inc)[:-1]])
    return Pieces(
        start_ns=start,
        dur_ns=dur,
        v_a=np.array([r[1] for r in rows]),
        v_b=np.array([r[2] for r in rows]),
        r_a=r_a,
        r_b=r_b,
        th_a=np.array([r[5] for r in rows]),
        th_b=np.array([r[6] for r in rows]),
        psi0=psi0,
        seg=np.array([r[7] for r in rows], dtype=np.int64),
    )


@dataclass
class Profile:
    """Analytic profile values at given times (arrays of the same length)."""

    v: np.ndarray  #: speed along the road, m/s
    a: np.ndarray  #: dv/dt, m/s²
    psi: np.ndarray  #: heading, rad (unwrapped)
    r: np.ndarray  #: dψ/dt, rad/s
    th: np.ndarray  #: road grade ϑ, rad
    thd: np.ndarray  #: dϑ/dt, rad/s
    seg: np.ndarray  #: route segment index


def evaluate(pieces: Pieces, t_rel_ns: np.ndarray) -> Profile:
    """Evaluate the profile at times t − t0 in ns (float or int; clamped to the route's span).

    Vectorised numpy; `car_trajectory` uses a numba kernel with the same formulas (tests compare).
    """
    t = np.clip(np.asarray(t_rel_ns, dtype=float), 0.0, float(pieces.duration_ns))
    p = np.clip(np.searchsorted(pieces.start_ns, t, side="right") - 1, 0, len(pieces.start_ns) - 1)
    big_t = pieces.dur_ns[p] * 1e-9
    tau = np.clip((t - pieces.start_ns[p]) / pieces.dur_ns[p], 0.0, 1.0)
    c, s = np.cos(np.pi * tau), np.sin(np.pi * tau)
    sig = 0.5 * (1.0 - c)
    dsig = 0.5 * np.pi * s / big_t  # dσ/dt
    isig = 0.5 * (tau - s / np.pi) * big_t  # ∫σ dt from the piece start
    dv = pieces.v_b[p] - pieces.v_a[p]
    dr = pieces.r_b[p] - pieces.r_a[p]
    dth = pieces.th_b[p] - pieces.th_a[p]
    return Profile(
        v=pieces.v_a[p] + dv * sig,
        a=dv * dsig,
        psi=pieces.psi0[p] + pieces.r_a[p] * tau * big_t + dr * isig,
        r=pieces.r_a[p] + dr * sig,
        th=pieces.th_a[p] + dth * sig,
        thd=dth * dsig,
        seg=pieces.seg[p],
    )


@njit(cache=True)
def piece_eval(
    t: float, p: int, start: np.ndarray, dur: np.ndarray, v_a: np.ndarray, v_b: np.ndarray,
    r_a: np.ndarray, r_b: np.ndarray, th_a: np.ndarray, th_b: np.ndarray, psi0: np.ndarray,
) -> tuple[float, float, float, float, float, float]:
    """(v, v̇, ψ, ψ̇, ϑ, ϑ̇) on piece p at t (ns from the route start); as `evaluate`."""
    big_t = dur[p] * 1e-9
    tau = min(max((t - start[p]) / dur[p], 0.0), 1.0)
    c, s = math.cos(math.pi * tau), math.sin(math.pi * tau)
    sig = 0.5 * (1.0 - c)
    dsig = 0.5 * math.pi * s / big_t
    isig = 0.5 * (tau - s / math.pi) * big_t
    dv, dr, dth = v_b[p] - v_a[p], r_b[p] - r_a[p], th_b[p] - th_a[p]
    return (v_a[p] + dv * sig, dv * dsig, psi0[p] + r_a[p] * tau * big_t + dr * isig,
            r_a[p] + dr * sig, th_a[p] + dth * sig, dth * dsig)



def closing_blocks_route(
    lat_rad: float = 55.0 * DEG, lon_rad: float = 37.0 * DEG, h_m: float = 150.0, heading_rad: float = 0.0
) -> CarRoute:
    """A synthetic ≈ 1 h test route that closes on itself (not a built-in scene;
    the built-in ``car-loop``'s route is ``sim.vehicles.car.car_route_of(load_scene('car-loop').scene)``).

    5 min static, then four identical blocks, each with net heading change +90°: a 320 s straight
    at 15 m/s, a chicane of turns of both signs at 0.1–0.3 rad/s, a hill (grade ±3 %, net climb
    zero by antisymmetry), a stop. Rotating a block's displacement by 90° four times sums to
    zero, so the loop returns to its start (up to the quadrature error of the position).
    """
    g = 0.03
    block: list[Segment] = [
        Straight(15.0, duration_s=320.0),
        Turn(-90 * DEG, 0.2, ramp_s=2.0),
        Straight(15.0, duration_s=40.0),
        Turn(+90 * DEG, 0.3, ramp_s=2.0),
        Straight(12.0, duration_s=60.0, accel_mps2=1.0),
        Turn(-45 * DEG, 0.1, ramp_s=3.0),
        Straight(12.0, duration_s=30.0),
        Turn(+45 * DEG, 0.15, ramp_s=2.0),
        Straight(12.0, duration_s=30.0, grade_rad=g, grade_ramp_s=10.0),
        Straight(12.0, duration_s=30.0, grade_rad=-g, grade_ramp_s=20.0),
        Straight(12.0, duration_s=20.0, grade_rad=0.0, grade_ramp_s=10.0),
        Turn(+90 * DEG, 0.25, ramp_s=2.0),
        Straight(18.0, duration_s=150.0, accel_mps2=1.0),
        Turn(-30 * DEG, 0.12, ramp_s=2.0),
        Turn(+30 * DEG, 0.12, ramp_s=2.0),
        Stop(duration_s=15.0, decel_mps2=2.0),
    ]
    return CarRoute(
        segments=(Static(300.0), *block * 4),
        lat_rad=lat_rad,
        lon_rad=lon_rad,
        h_m=h_m,
        heading_rad=heading_rad,
    )

