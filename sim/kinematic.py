"""Kinematic scenes: a car driving a route of segments, and a vehicle at rest → `Trajectory`.

A route from waypoints (:class:`WaypointRoute`, :func:`plan_waypoints`) is compiled into such
segments: fillet corners with yaw-rate ramps, speed changes and stops within route-wide limits.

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

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from nav.constants import DEG
from nav.earth import SPHERE, Earth
from nav.exceptions import HilnavError
from nav.frames import euler_to_dcm
from sim.trajectory import Trajectory

#: default internal rate of kinematic scenes: 400 Hz (2.5 ms, four steps per 10 ms IMU frame)
DEFAULT_DT_NS = 2_500_000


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


def compile_route(route: CarRoute) -> Pieces:
    """Turn the segment list into pieces; bad segments raise HilnavError naming index and field."""
    # (dur_ns, v_a, v_b, peak yaw rate, kind 0 none/1 ramp-in/2 hold/3 ramp-out, th_a, th_b, segment)
    rows: list[tuple[int, float, float, float, int, float, float, int]] = []
    state = {"v": 0.0, "th": float(route.grade_rad)}
    if not route.segments:
        raise HilnavError("car route: no segments")
    if abs(route.grade_rad) > 0.3 or not math.isfinite(route.grade_rad):
        raise HilnavError(f"car route: grade_rad must be within ±0.3 rad, got {route.grade_rad!r}")

    def add(dur_s: float, v_b: float, r: float, th_b: float, i: int, ramp_r: int = 0) -> None:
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
            v = _positive(s.speed_mps, "speed_mps", where)
            if v > 70.0:
                raise HilnavError(f"{where}: speed_mps must be <= 70 m/s, got {v}")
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
                speed_to(_positive(s.speed_mps, "speed_mps", where), acc, i)
            v = state["v"]
            if v <= 0.0:
                raise HilnavError(f"{where}: a car cannot turn at rest; give speed_mps or drive first")
            r = _positive(s.yaw_rate_radps, "yaw_rate_radps", where)
            if r > math.pi / 3:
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


def car_loop() -> CarRoute:
    """The route of the built-in ``car-loop`` scene (sim/data/scenes/car-loop.toml: its
    ``[initial]`` and ``[[route]]``, as ``hilnav sim render car-loop`` drives it)."""
    from sim.render import car_route_of
    from sim.scene import load_scene

    return car_route_of(load_scene("car-loop").scene)  # type: ignore[no-any-return]


def closing_blocks_route(
    lat_rad: float = 55.0 * DEG, lon_rad: float = 37.0 * DEG, h_m: float = 150.0, heading_rad: float = 0.0
) -> CarRoute:
    """A synthetic ≈ 1 h test route that closes on itself (not a built-in scene; see `car_loop`).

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


@dataclass(frozen=True)
class Waypoint:
    """A route point: local ENU east/north of the start in m; ``speed_mps`` = cruise speed of the
    leg leaving this point (kept for the following legs until another point sets one; None =
    keep); ``stop_s`` = come to rest here and stand that long (None = drive through)."""

    e_m: float
    n_m: float
    speed_mps: float | None = None
    stop_s: float | None = None


@dataclass(frozen=True)
class DriveLimits:
    """Route-wide driving limits of a waypoint route (SI).

    ``speed_mps`` is the cruise speed until a waypoint sets another; ``lat_accel_mps2`` bounds
    v·ψ̇ (so a corner at speed v has radius ≥ v²/lat_accel); ``accel_mps2``/``decel_mps2`` the
    peak longitudinal acceleration/braking; ``yaw_accel_radps2`` the peak |ψ̈| of the turn-entry
    and -exit ramps (the yaw rate is continuous); ``max_yaw_rate_radps`` caps ψ̇ at low speed;
    ``stop_turn_speed_mps`` is the speed of a corner taken from a stop; ``close`` drives back to
    the first point (and stands there for its ``stop_s`` again).
    """

    speed_mps: float = 15.0
    lat_accel_mps2: float = 2.0
    accel_mps2: float = 1.5
    decel_mps2: float = 2.0
    yaw_accel_radps2: float = 10.0 * DEG
    max_yaw_rate_radps: float = 30.0 * DEG
    stop_turn_speed_mps: float = 5.0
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
    the fillets (turning nodes only); ``legs`` one per pair of nodes; ``segment_node[s]`` and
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
    default). First order: the route's ENU track maps back to (lat, lon) along the way, so a point
    d m east lands ≈ d² tan φ0 / (2R) off (0.5 m at 2 km, 55° N)."""
    rm, rn = earth.radii(lat0_rad)
    dlon = (lon_rad - lon0_rad + math.pi) % (2 * math.pi) - math.pi
    e = dlon * (float(rn) + h0_m) * math.cos(lat0_rad)
    return float(e), float((lat_rad - lat0_rad) * (float(rm) + h0_m))


_GL_X, _GL_W = np.polynomial.legendre.leggauss(16)


def _turn_heading(t: np.ndarray, r: float, ramp: float, hold: float) -> np.ndarray:
    """Heading change (rad, ≥ 0) at time t from the start of a turn with peak rate r, as `evaluate`."""
    out = np.empty_like(t)
    a = t < ramp
    tau = t[a] / ramp
    out[a] = r * ramp * 0.5 * (tau - np.sin(np.pi * tau) / np.pi)
    b = ~a & (t < ramp + hold)
    out[b] = r * ramp * 0.5 + r * (t[b] - ramp)
    c = ~a & ~b
    tau = np.minimum((t[c] - ramp - hold) / ramp, 1.0)
    out[c] = r * ramp * 0.5 + r * hold + r * ramp * (tau - 0.5 * (tau - np.sin(np.pi * tau) / np.pi))
    return out


def _turn_displacement(v: float, r: float, ramp: float, hold: float, t_end: float) -> np.ndarray:
    """(forward, right) m travelled from a turn's start to t_end (Gauss–Legendre, ≤ 0.05 rad per cell)."""
    edges = [0.0, ramp, ramp + hold, 2 * ramp + hold]
    out = np.zeros(2)
    for a, b_edge in itertools.pairwise(edges):
        b = min(b_edge, t_end)
        if b <= a:
            continue
        m = max(1, math.ceil(r * (b - a) / 0.05))
        lo = a + (b - a) * np.arange(m) / m
        h = (b - a) / m
        t = (lo[:, None] + 0.5 * h * (_GL_X[None, :] + 1.0)).ravel()
        phi = _turn_heading(t, r, ramp, hold)
        w = np.tile(0.5 * h * _GL_W, m)
        out += v * np.array([w @ np.cos(phi), w @ np.sin(phi)])
    return out


def _corner(node: int, angle: float, v: float, lim: DriveLimits, vertex_en: np.ndarray,
            bearing_in: float) -> Corner:
    """The fillet for turning by ``angle`` at speed v at ``vertex_en`` (ENU m), coming in on
    ``bearing_in``: peak rate min(a_lat/v, max rate), ramps at the yaw-acceleration limit (a turn
    too small for two full ramps peaks lower, no hold)."""
    a = abs(angle)
    r = min(lim.lat_accel_mps2 / v, lim.max_yaw_rate_radps)
    ramp = r * math.pi / (2.0 * lim.yaw_accel_radps2)  # peak ψ̈ of a raised cosine: r π / (2 T)
    if r * ramp > a:  # two ramps alone turn r·ramp: lower the peak so that they turn exactly `a`
        r = math.sqrt(2.0 * lim.yaw_accel_radps2 * a / math.pi)
        ramp = a / r
        hold = 0.0
    else:
        hold = a / r - ramp
    total = 2 * ramp + hold
    d = _turn_displacement(v, r, ramp, hold, total)
    w = np.array([1.0 + math.cos(a), math.sin(a)])  # D = tangent · (u_in + u_out)
    tangent = float(d @ w / (w @ w))
    fwd, right = _turn_displacement(v, r, ramp, hold, total / 2) - np.array([tangent, 0.0])
    right = math.copysign(right, angle)  # a left turn mirrors the right one
    sb, cb = math.sin(bearing_in), math.cos(bearing_in)  # forward (sin, cos), right (cos, −sin) in E, N
    apex = (float(vertex_en[0] + fwd * sb + right * cb), float(vertex_en[1] + fwd * cb - right * sb))
    return Corner(node, angle, v, r, ramp, hold, tangent, float(math.hypot(fwd, right)), apex)


def _speed_dist(v0: float, v1: float, acc: float) -> float:
    """Distance of a raised-cosine speed change v0 → v1 at peak acceleration acc: π|v1² − v0²|/(4 acc)."""
    return math.pi * abs(v1 * v1 - v0 * v0) / (4.0 * acc)


def _check_waypoints(wr: WaypointRoute) -> None:
    """The values plan_waypoints needs, keyed ``drive.…`` / ``waypoints[i].…`` (SI names)."""
    lim, pts = wr.limits, wr.waypoints
    for name in ("speed_mps", "lat_accel_mps2", "accel_mps2", "decel_mps2", "yaw_accel_radps2",
                 "max_yaw_rate_radps", "stop_turn_speed_mps"):
        _positive(getattr(lim, name), name, "drive")
    if lim.max_yaw_rate_radps > math.pi / 3:
        raise HilnavError(f"drive: max_yaw_rate_radps must be <= π/3 rad/s, got {lim.max_yaw_rate_radps}")
    if lim.speed_mps > 70.0:
        raise HilnavError(f"drive: speed_mps must be <= 70 m/s, got {lim.speed_mps}")
    n = len(pts)
    need = 3 if lim.close else 2
    if n < need:
        what = " for a closed route" if lim.close else ""
        raise HilnavError(f"waypoints: need at least {need} points{what}, got {n}")
    for i, p in enumerate(pts):
        for f in ("e_m", "n_m"):
            if not math.isfinite(getattr(p, f)):
                raise HilnavError(f"waypoints[{i}].{f}: must be finite, got {getattr(p, f)!r}")
        if p.speed_mps is not None:
            _positive(p.speed_mps, "speed_mps", f"waypoints[{i}]")
            if p.speed_mps > 70.0:
                raise HilnavError(f"waypoints[{i}].speed_mps: must be <= 70 m/s, got {p.speed_mps}")
        if p.stop_s is not None:
            _positive(p.stop_s, "stop_s", f"waypoints[{i}]", zero_ok=True)
    if pts[0].e_m != 0.0 or pts[0].n_m != 0.0:
        raise HilnavError(f"waypoints[0]: the first point is the start ([initial]): e_m = n_m = 0, "
                          f"got ({pts[0].e_m}, {pts[0].n_m})")
    if not lim.close and pts[-1].speed_mps is not None:
        raise HilnavError(f"waypoints[{n - 1}].speed_mps: the last point of an open route has no leg after")
    if lim.close and pts[-1].e_m == 0.0 and pts[-1].n_m == 0.0:
        raise HilnavError(f"waypoints[{n - 1}]: repeats the start; with drive.close = true leave it out")


def plan_waypoints(wr: WaypointRoute) -> WaypointPlan:
    """Compile a waypoint route into :class:`Straight`/:class:`Turn`/:class:`Stop`/:class:`Static`
    segments (so `compile_route`, the kernel and the chunking are those of any segment route).

    Corners are fillets at the corner speed min(speed of the legs either side) — from a stop
    ``stop_turn_speed_mps`` — lowered (×0.97 steps, the faster end of a leg first, down to
    MIN_CORNER_SPEED_MPS) until every leg holds its corners' tangents plus the speed changes; a
    stop waypoint without a corner stops on the point, one with a corner stops before the fillet
    (tangent + launch distance). Bad input raises HilnavError keyed ``waypoints[i]``,
    ``waypoints[i].field`` or ``drive.field``.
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
        d = float((bearing[k] - bearing[k - 1] + math.pi) % (2 * math.pi) - math.pi)
        if abs(d) > MAX_CORNER_RAD:
            raise HilnavError(f"waypoints[{idx[k]}]: corner of {math.degrees(d):+.1f}° is too sharp "
                              f"(allowed |turn| <= {math.degrees(MAX_CORNER_RAD):.0f}°)")
        angle[k] = d if abs(d) > 1e-9 else 0.0
        stop[k] = pts[idx[k]].stop_s is not None
    vc = [0.0] * (m + 1)
    for k in range(1, m):
        vc[k] = min(vleg[k - 1], vleg[k])
        if stop[k]:
            vc[k] = min(vc[k], lim.stop_turn_speed_mps) if angle[k] else 0.0
    floor = [min(MIN_CORNER_SPEED_MPS, x) for x in vc]
    corners: dict[int, Corner] = {}

    def corner(k: int) -> Corner | None:
        if not angle[k]:
            return None
        c = corners.get(k)
        if c is None or c.speed_mps != vc[k]:
            c = corners[k] = _corner(k, angle[k], vc[k], lim, xy[k], float(bearing[k - 1]))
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

    for _ in range(100_000):
        bad = next((j for j in range(m) if shortfall(j) > 1e-9), None)
        if bad is None:
            break
        ends = [k for k in (bad, bad + 1) if 0 < k < m and vc[k] > floor[k]]
        if not ends:
            a, b, va, vb = offsets(bad)
            turning = [k for k in (bad, bad + 1) if 0 < k < m and angle[k]]
            if turning:
                k = max(turning, key=lambda q: corners[q].tangent_m)
                raise HilnavError(
                    f"waypoints[{idx[k]}]: the corner of {math.degrees(angle[k]):+.1f}° does not fit between "
                    f"waypoints[{idx[bad]}] and waypoints[{idx[bad + 1]}]: the fillets need {a + b:.1f} m "
                    f"of the {length[bad]:.1f} m leg even at {MIN_CORNER_SPEED_MPS:g} m/s; move the points "
                    "apart or raise drive.yaw_accel_dps2"
                )
            raise HilnavError(
                f"waypoints[{idx[bad + 1]}]: {length[bad]:.2f} m from waypoints[{idx[bad]}] is too short to "
                f"change speed from {va:g} to {vb:g} m/s; move the points apart"
            )
        top = max(vc[k] for k in ends)  # slow the faster end first: it shrinks both the fillet and
        for k in ends:  # the speed change; equal speeds slow together
            if vc[k] == top:
                vc[k] = max(floor[k], vc[k] * 0.97)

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
                put(Straight(vc[j], duration_s=0.0, accel_mps2=lim.accel_mps2), j, "launch")
            put(Turn(c.angle_rad, c.yaw_rate_radps, ramp_s=c.ramp_s), j, "turn")
        a, b, va, vb = offsets(j)
        span = float(length[j]) - a - b
        ka, kd = math.pi / (4 * lim.accel_mps2), math.pi / (4 * lim.decel_mps2)
        vp = math.sqrt(max((span + ka * va * va + kd * vb * vb) / (ka + kd), 0.0))
        vp = max(min(vp, vleg[j]), va, vb)
        if 0.0 < max(va, vb) and vp - max(va, vb) < MIN_SPEED_BUMP_MPS:  # no speed-up-and-brake blip
            vp = max(va, vb)
        cruise = max(span - ka * (vp * vp - va * va) - kd * (vp * vp - vb * vb), 0.0)
        legs.append(Leg(j, float(length[j]), a, float(length[j]) - b, va, vp, vb, cruise))
        put(Straight(vp, duration_s=cruise / vp, accel_mps2=lim.accel_mps2), j, "leg")
        if vb == 0.0:
            dwell = pts[idx[j + 1]].stop_s or 0.0
            put(Stop(duration_s=dwell, decel_mps2=lim.decel_mps2), j + 1, "stop")
        elif vb < vp:
            put(Straight(vb, duration_s=0.0, accel_mps2=lim.decel_mps2), j, "brake")
    out = tuple(c for k in range(1, m) if (c := corner(k)) is not None)
    route = CarRoute(segments=tuple(segs), lat_rad=wr.lat_rad, lon_rad=wr.lon_rad, h_m=wr.h_m,
                     heading_rad=float(bearing[0]))
    return WaypointPlan(route, xy, out, tuple(legs), tuple(seg_node), tuple(role))


def waypoint_route(wr: WaypointRoute) -> CarRoute:
    """The :class:`CarRoute` a waypoint route drives (`plan_waypoints(wr).route`)."""
    return plan_waypoints(wr).route
