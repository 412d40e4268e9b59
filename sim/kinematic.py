"""Kinematic scenes: a car driving a route of segments, and a vehicle at rest → `Trajectory`.

A route from waypoints (:class:`WaypointRoute`, :func:`plan_waypoints`) is compiled into such
segments: fillet corners with yaw-rate ramps, speed changes and stops within route-wide limits;
a run of small corners (a densely sampled curve) is driven as one constant-yaw-rate arc.

A route is a list of segments (:class:`Static`, :class:`Straight`, :class:`Turn`, :class:`Stop`)
compiled into *pieces*: intervals on which speed v, yaw rate ψ̇ and road grade ϑ each blend
from a start to an end value with the raised cosine σ(τ) = (1 − cos πτ)/2, τ ∈ [0, 1]. So v,
ψ̇ and ϑ are C¹ (their derivatives start and end at zero): the acceleration and the body
rates are continuous, and all of them are analytic (no finite differences):

    V   = v (cosϑ sinψ, cosϑ cosψ, sinϑ)                     ENU, m/s
    dV/dt = v̇ u + v (∂u/∂ψ ψ̇ + ∂u/∂ϑ ϑ̇)                       analytic, m/s²
    C_B^L = R_Up(−ψ) R_X(ϑ)                                    level car on a road grade, no roll
    ω_{B−L} = (ϑ̇, −ψ̇ sinϑ, −ψ̇ cosϑ)                           so that dC/dt = C [ω×]

ψ is the closed-form integral of ψ̇ (so C and ω agree exactly); position is the integral of V
by 3-point Gauss–Legendre quadrature of the analytic V on each step (6th order).
Heading is clockwise from North, so a right turn (ψ̇ > 0) has ω_Z < 0 (nose left is +Z).
Angles in rad, speeds m/s, times s (segment data) and integer ns (the grid).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from nav.constants import DEG
from nav.earth import SPHERE, Earth
from nav.exceptions import HilnavError
from nav.frames import euler_to_dcm
from sim.autopilot import wrap_pi
from sim.trajectory import Trajectory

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


@dataclass(frozen=True)
class StaticScene:
    """A vehicle at rest at (lat, lon, h) with the attitude (heading, pitch, roll) for ``duration_s``."""

    lat_rad: float
    lon_rad: float
    h_m: float
    duration_s: float
    heading_rad: float = 0.0
    pitch_rad: float = 0.0
    roll_rad: float = 0.0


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


def _positive(value: float | None, what: str, where: str, *, zero_ok: bool = False) -> float:
    if value is None or not math.isfinite(value) or value < 0 or (value == 0 and not zero_ok):
        rel = ">= 0" if zero_ok else "> 0"
        raise HilnavError(f"{where}: {what} must be a finite number {rel}, got {value!r}")
    return float(value)


def _speed(value: float | None, where: str, what: str = "speed_mps", low: float = MIN_SPEED_MPS) -> float:
    """A speed in [low, MAX_SPEED_MPS] m/s (low = 0: > 0; the planner's short legs may peak lower
    than the MIN_SPEED_MPS that inputs need)."""
    v = _positive(value, what, where)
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
            d = _positive(s.duration_s, "duration_s", where)
            if state["v"] != 0.0:
                raise HilnavError(f"{where}: vehicle is moving ({state['v']} m/s); insert a Stop first")
            add(d, 0.0, 0.0, state["th"], i)
        elif isinstance(s, Stop):
            speed_to(0.0, _positive(s.decel_mps2, "decel_mps2", where), i)
            add(_positive(s.duration_s, "duration_s", where, zero_ok=True), 0.0, 0.0, state["th"], i)
        elif isinstance(s, Straight):
            v = _speed(s.speed_mps, where, low=0.0)
            speed_to(v, _positive(s.accel_mps2, "accel_mps2", where), i)
            if s.grade_rad is not None and s.grade_rad != state["th"]:
                if not (math.isfinite(s.grade_rad) and abs(s.grade_rad) <= 0.3):
                    raise HilnavError(f"{where}: grade_rad must be within ±0.3 rad, got {s.grade_rad!r}")
                add(_positive(s.grade_ramp_s, "grade_ramp_s", where), v, 0.0, float(s.grade_rad), i)
            if (s.duration_s is None) == (s.length_m is None):
                raise HilnavError(f"{where}: give exactly one of duration_s, length_m")
            if s.duration_s is not None:
                d = _positive(s.duration_s, "duration_s", where, zero_ok=True)
            else:
                d = _positive(s.length_m, "length_m", where) / v
            add(d, v, 0.0, state["th"], i)
        elif isinstance(s, Turn):
            if s.speed_mps is not None:
                acc = _positive(s.accel_mps2, "accel_mps2", where)
                speed_to(_speed(s.speed_mps, where, low=0.0), acc, i)
            v = state["v"]
            if v <= 0.0:
                raise HilnavError(f"{where}: a car cannot turn at rest; give speed_mps or drive first")
            r = _positive(s.yaw_rate_radps, "yaw_rate_radps", where)
            if r > MAX_YAW_RATE_RADPS:
                raise HilnavError(f"{where}: yaw_rate_radps must be <= π/3 rad/s (60 °/s), got {r}")
            ramp = _positive(s.ramp_s, "ramp_s", where)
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
def _piece_eval(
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


@njit(cache=True)
def _car_kernel(
    start: np.ndarray, dur: np.ndarray, v_a: np.ndarray, v_b: np.ndarray, r_a: np.ndarray,
    r_b: np.ndarray, th_a: np.ndarray, th_b: np.ndarray, psi0: np.ndarray, segs: np.ndarray,
    dt_ns: int, k0: int, n: int, pos0: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sample the pieces on grid points k0 … k0+n−1 (position pos0 at k0): pos, vel, acc, C_B^L,
    ω_{B−L}, (v, ψ, ψ̇, ϑ), segment, and the position at k0+n (the next span's pos0)."""
    pos = np.zeros((n + 1, 3))
    pos[0, 0], pos[0, 1], pos[0, 2] = pos0[0], pos0[1], pos0[2]
    vel = np.empty((n, 3))
    acc = np.empty((n, 3))
    cbl = np.zeros((n, 3, 3))
    om = np.empty((n, 3))
    prof = np.empty((n, 4))
    seg = np.empty(n, dtype=np.int64)
    npc = start.shape[0]
    dt = dt_ns * 1e-9
    gx = (0.5 * (1.0 - math.sqrt(0.6)), 0.5, 0.5 * (1.0 + math.sqrt(0.6)))
    gw = (5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0)
    p = 0
    for i in range(n):
        k = k0 + i
        t = float(k * dt_ns)
        while p < npc - 1 and k * dt_ns >= start[p + 1]:
            p += 1
        v, a, psi, r, th, thd = _piece_eval(t, p, start, dur, v_a, v_b, r_a, r_b, th_a, th_b, psi0)
        ct, st, sp, cp = math.cos(th), math.sin(th), math.sin(psi), math.cos(psi)
        vel[i, 0], vel[i, 1], vel[i, 2] = v * ct * sp, v * ct * cp, v * st
        acc[i, 0] = a * ct * sp + v * (-st * thd * sp + ct * cp * r)
        acc[i, 1] = a * ct * cp + v * (-st * thd * cp - ct * sp * r)
        acc[i, 2] = a * st + v * ct * thd
        om[i, 0], om[i, 1], om[i, 2] = thd, -r * st, -r * ct
        cbl[i, 0, 0], cbl[i, 0, 1], cbl[i, 0, 2] = cp, sp * ct, -sp * st  # R_Up(−ψ) R_X(ϑ)
        cbl[i, 1, 0], cbl[i, 1, 1], cbl[i, 1, 2] = -sp, cp * ct, -cp * st
        cbl[i, 2, 1], cbl[i, 2, 2] = st, ct
        prof[i, 0], prof[i, 1], prof[i, 2], prof[i, 3] = v, psi, r, th
        seg[i] = segs[p]
        # position: 3-point Gauss–Legendre of the analytic velocity over the step (6th order)
        e = 0.0
        nn = 0.0
        u = 0.0
        q = p
        for j in range(3):
            tj = t + gx[j] * dt_ns
            while q < npc - 1 and tj >= start[q + 1]:
                q += 1
            vj, _, psij, _, thj, _ = _piece_eval(tj, q, start, dur, v_a, v_b, r_a, r_b, th_a, th_b, psi0)
            cj = math.cos(thj)
            e += gw[j] * vj * cj * math.sin(psij)
            nn += gw[j] * vj * cj * math.cos(psij)
            u += gw[j] * vj * math.sin(thj)
        pos[i + 1, 0] = pos[i, 0] + dt * e
        pos[i + 1, 1] = pos[i, 1] + dt * nn
        pos[i + 1, 2] = pos[i, 2] + dt * u
    return pos[:n], vel, acc, cbl, om, prof, seg, pos[n]


def car_trajectory(
    route: CarRoute, *, dt_ns: int = DEFAULT_DT_NS, t0_ns: int = 0, k0: int = 0, k1: int | None = None,
    pos0_m: np.ndarray | None = None,
) -> Trajectory:
    """Sample the route on t_k = t0 + k·dt_ns, k = k0 … k1−1 (default all: k1 = ⌊duration/dt⌋ + 1).

    A span k0 > 0 needs the position at k0: ``pos0_m`` (ENU m, e.g. :class:`CarRun`'s carry),
    else it is integrated from the start (O(k0), nothing stored). Spans are bit-identical to
    the same samples of one whole run. ``extra`` holds speed_mps, heading_rad, yaw_rate_radps,
    grade_rad and segment (index).
    """
    run = CarRun(route, dt_ns=dt_ns, t0_ns=t0_ns)
    k1 = run.n_samples if k1 is None else int(k1)
    k0 = int(k0)
    if not 0 <= k0 <= k1 <= run.n_samples:
        raise HilnavError(f"car trajectory: need 0 <= k0 <= k1 <= {run.n_samples} samples, got {k0}, {k1}")
    if k0 > 0:
        if pos0_m is None:
            run._skip(k0)
        else:
            run.seek(k0, pos0_m)
    return run.advance(k1 - k0)


class CarRun:
    """A route sampled in consecutive spans: :meth:`advance` returns the next n samples.

    The position (the only integrated state) is carried from span to span, so concatenated
    spans are bit-identical to one whole run. ``n_samples`` = ⌊duration/dt⌋ + 1 grid points;
    ``samples_done`` counts those handed out; ``pos_m`` is the position at the next sample.
    """

    def __init__(self, route: CarRoute, *, dt_ns: int = DEFAULT_DT_NS, t0_ns: int = 0) -> None:
        if not isinstance(dt_ns, int | np.integer) or dt_ns <= 0:
            raise HilnavError(f"car trajectory: dt_ns must be a positive integer, got {dt_ns!r}")
        self.route, self.dt_ns, self.t0_ns = route, int(dt_ns), int(t0_ns)
        self.pieces = pieces = compile_route(route)
        self.n_samples = pieces.duration_ns // dt_ns + 1
        if self.n_samples < 2:
            raise HilnavError(f"car route lasts {pieces.duration_ns} ns, shorter than one step of {dt_ns} ns")
        self.samples_done = 0
        self.pos_m = np.zeros(3)

    def seek(self, k: int, pos_m: np.ndarray) -> None:
        """Continue at sample k with the position pos_m there (ENU m, from an earlier run)."""
        self.samples_done, self.pos_m = int(k), np.array(pos_m, dtype=float).reshape(3)

    def _skip(self, k: int) -> None:
        while self.samples_done < k:  # integrate without keeping the samples
            self.advance(min(k - self.samples_done, 1 << 16))

    def advance(self, n: int) -> Trajectory:
        """The next n samples (fewer at the end of the route)."""
        k0 = self.samples_done
        n = max(0, min(int(n), self.n_samples - k0))
        pc = self.pieces
        pos, vel, acc, c_bl, omega, prof, seg, nxt = _car_kernel(
            pc.start_ns, pc.dur_ns, pc.v_a, pc.v_b, pc.r_a, pc.r_b, pc.th_a, pc.th_b, pc.psi0, pc.seg,
            self.dt_ns, k0, n, self.pos_m,
        )
        self.samples_done, self.pos_m = k0 + n, nxt
        r = self.route
        return Trajectory(
            t0_ns=self.t0_ns + k0 * self.dt_ns,
            dt_ns=self.dt_ns,
            pos_enu_m=pos,
            vel_enu_mps=vel,
            acc_enu_mps2=acc,
            c_bl=c_bl,
            omega_bl_b=omega,
            origin=(float(r.lat_rad), float(r.lon_rad), float(r.h_m)),
            extra={
                "speed_mps": prof[:, 0],
                "heading_rad": prof[:, 1],
                "yaw_rate_radps": prof[:, 2],
                "grade_rad": prof[:, 3],
                "segment": seg,
            },
        )


def static_trajectory(scene: StaticScene, *, dt_ns: int = DEFAULT_DT_NS, t0_ns: int = 0) -> Trajectory:
    """A vehicle at rest: zero velocity, acceleration and relative rate, constant C_B^L."""
    where = "static scene"
    d = _positive(scene.duration_s, "duration_s", where)
    if not isinstance(dt_ns, int | np.integer) or dt_ns <= 0:
        raise HilnavError(f"{where}: dt_ns must be a positive integer, got {dt_ns!r}")
    if not (math.isfinite(scene.lat_rad) and abs(scene.lat_rad) < math.pi / 2):
        raise HilnavError(f"{where}: lat_rad must be within (−π/2, π/2), got {scene.lat_rad!r}")
    n = round(d * 1e9) // dt_ns + 1
    if n < 2:
        raise HilnavError(f"{where}: duration_s {d} is shorter than one step of {dt_ns} ns")
    c = euler_to_dcm(scene.heading_rad, scene.pitch_rad, scene.roll_rad)
    z = np.zeros((n, 3))
    return Trajectory(
        t0_ns=int(t0_ns),
        dt_ns=int(dt_ns),
        pos_enu_m=z,
        vel_enu_mps=z.copy(),
        acc_enu_mps2=z.copy(),
        c_bl=np.broadcast_to(c, (n, 3, 3)).copy(),
        omega_bl_b=z.copy(),
        origin=(float(scene.lat_rad), float(scene.lon_rad), float(scene.h_m)),
    )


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


# --------------------------------------------------------------------------- waypoint routes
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
                         earth: Earth = SPHERE) -> tuple[float, float]:
    """(east, north) m of (lat, lon) from the start (lat0, lon0, h0) on the tangent plane at the
    start: n = Δφ (R_M + h0), e = Δλ (R_N + h0) cos φ0 with the Earth model's radii at φ0 (sphere
    default). First order only: the route is driven in these ENU metres and its lat/lon (GNSS
    truth) follows from integrating the track, so where the car reaches a point depends on the
    path (`latlon_landing_error_m`)."""
    rm, rn = earth.radii(lat0_rad)
    dlon = wrap_pi(lon_rad - lon0_rad)
    e = dlon * (float(rn) + h0_m) * math.cos(lat0_rad)
    return float(e), float((lat_rad - lat0_rad) * (float(rm) + h0_m))


def latlon_landing_error_m(points_en_m: np.ndarray, lat0_rad: float, h0_m: float = 0.0,
                           earth: Earth = SPHERE) -> np.ndarray:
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
        _positive(getattr(lim, name), name, "drive")
    for name in ("speed_mps", "stop_turn_speed_mps"):
        _speed(getattr(lim, name), "drive", name)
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
                _speed(getattr(p, f), f"waypoints[{i}]", f)
        if p.stop_s is not None:
            _positive(p.stop_s, "stop_s", f"waypoints[{i}]", zero_ok=True)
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
