"""Kinematic car and vehicle at rest: a route's speed profile (sim.speed_profile) → `Trajectory`.

Along the pieces of the profile (v, ψ, ψ̇, ϑ, ϑ̇ analytic), the car is a point on the road with

    V   = v (cosϑ sinψ, cosϑ cosψ, sinϑ)                     ENU, m/s
    dV/dt = v̇ u + v (∂u/∂ψ ψ̇ + ∂u/∂ϑ ϑ̇)                       analytic, m/s²
    C_B^L = R_Up(−ψ) R_X(ϑ)                                    level car on a road grade, no roll
    ω_{B−L} = (ϑ̇, −ψ̇ sinϑ, −ψ̇ cosϑ)                           so that dC/dt = C [ω×]

ψ is the closed-form integral of ψ̇ (so C and ω agree exactly); position is the integral of V
by 3-point Gauss–Legendre quadrature of the analytic V on each step (6th order).
Heading is clockwise from North, so a right turn (ψ̇ > 0) has ω_Z < 0 (nose left is +Z).
:class:`CarRun` samples the route in consecutive pieces (bit-identical to one whole run).
"""

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from nav.exceptions import HilnavError
from nav.frames import euler_to_dcm
from sim.speed_profile import DEFAULT_DT_NS, CarRoute, Pieces, check_positive, compile_route, piece_eval
from sim.trajectory import Trajectory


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
        v, a, psi, r, th, thd = piece_eval(t, p, start, dur, v_a, v_b, r_a, r_b, th_a, th_b, psi0)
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
            vj, _, psij, _, thj, _ = piece_eval(tj, q, start, dur, v_a, v_b, r_a, r_b, th_a, th_b, psi0)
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

    def __init__(
        self, route: CarRoute, *, dt_ns: int = DEFAULT_DT_NS, t0_ns: int = 0, pieces: Pieces | None = None
    ) -> None:
        """``pieces``: an already compiled profile (e.g. one fitted to a recorded drive) used instead
        of compiling ``route``'s segments; ``route`` then gives only the start point."""
        if not isinstance(dt_ns, int | np.integer) or dt_ns <= 0:
            raise HilnavError(f"car trajectory: dt_ns must be a positive integer, got {dt_ns!r}")
        self.route, self.dt_ns, self.t0_ns = route, int(dt_ns), int(t0_ns)
        self.pieces = pieces = compile_route(route) if pieces is None else pieces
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
    d = check_positive(scene.duration_s, "duration_s", where)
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

