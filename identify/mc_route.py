"""A recording's drive rebuilt as a smooth car route, and its ideal sensors, for the Monte Carlo floor.

The full-pipeline noise floor (:mod:`identify.montecarlo`) reruns the identification on synthetic
data "on the same route". The route comes from what every recording gives, rendered or logged: the
aided INS's own history as the identification logged it (:class:`identify.loop.LoopLog`, 1–10 Hz) —

- heading ψ: of the body's forward axis in the logged attitude Ĉ (the log holds interval means;
  they are put back on the knots by interpolating the unwrapped heading from the intervals'
  midpoints);
- speed v: the horizontal speed of the INS velocity at the knots;
- yaw rate ψ̇: central differences of ψ over the knots. ψ is then rebuilt as the exact integral
  of ψ̇ (so the rebuilt heading stays within one knot's difference of the logged one, no drift).

The knots become the pieces of :mod:`sim.speed_profile` — v and ψ̇ blend from knot to knot by
½(1 − cos πτ), ψ integrated in closed form — and :class:`sim.kinematic.CarRun` samples them into
a :class:`sim.trajectory.Trajectory` at the IMU's increment interval, whose ideal increments
(:func:`sim.ideal_sensors.imu_increments`: Earth rate, transport rate, Coriolis, gravity on the
recording's Earth model) and GNSS truth (:func:`sim.sampling.truth_at`, at the recording's own GNSS
epochs) are what the synthetic runs corrupt. The INS history is smooth at the knots' spacing
(the loops damp the GNSS noise into it with T_c), so no further smoothing is applied; whatever
recorded sensor error is left in it becomes part of the *motion* of the synthetic car, not an
error of its sensors.

Reproduced: the route's heading and speed history (turns, accelerations, stops, the static
start), its duration, latitude and Earth model, the IMU schedule (nominal, gap-free) and the
GNSS epochs (their tags, which of them give a vertical velocity). Not reproduced: road grade,
pitch and roll (the synthetic car is level, at the mean GNSS height), sideslip (the velocity is
along the car's forward axis), the IMU mounting, the antenna lever arm (the synthetic antenna is
at the IMU), GNSS position noise, dropped IMU frames and GNSS gaps. None of these enters the
window biases' estimation noise more than marginally: what does — the heading history through
the regressors, the turns through the manoeuvre terms, T_c, the windows, the noise levels — is
kept.

Everything here is small and picklable (:class:`McRoute`: a few arrays per knot), so the floor's
workers receive the route by value and rebuild the ideal sensors themselves
(:func:`ideal_sensors`, cached per process).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from identify.loop import LoopLog
from identify.streams import IdentInputs
from nav.constants import NS_PER_S
from nav.earth import Earth
from nav.exceptions import HilnavError
from sim.geodetic import geodetic
from sim.ideal_sensors import imu_increments
from sim.kinematic import CarRun
from sim.sampling import truth_at
from sim.speed_profile import CarRoute, Pieces

#: the route runs this long before the first increment and after the last (held speed and yaw
#: rate), so that delayed GNSS epochs near the ends still fall inside it
MARGIN_S = 2.0


@dataclass(frozen=True)
class McRoute:
    """A recorded drive as car pieces (relative to ``t0_ns``), the IMU schedule and the GNSS epochs."""

    t0_ns: int  #: start of the route (a margin before the first increment's interval)
    pieces: Pieces
    lat_rad: float
    lon_rad: float
    h_m: float
    earth: Earth
    imu_start_ns: int  #: start of the first increment's interval
    imu_dt_ns: int
    imu_n: int
    gnss_t_ns: np.ndarray  #: (M,) int64 epoch tags (as recorded, before the delay)
    gnss_has_up: np.ndarray  #: (M,) bool: the epoch gives a vertical velocity

    @property
    def duration_s(self) -> float:
        return self.imu_n * self.imu_dt_ns / NS_PER_S

    def digest(self) -> str:
        """A content hash (the per-process cache key of :func:`ideal_sensors`)."""
        h = hashlib.sha256()
        p = self.pieces
        for a in (p.start_ns, p.dur_ns, p.v_a, p.v_b, p.r_a, p.r_b, p.th_a, p.th_b, p.psi0, self.gnss_t_ns,
                  self.gnss_has_up):  # fmt: skip
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(repr((self.t0_ns, self.lat_rad, self.lon_rad, self.h_m, self.earth, self.imu_start_ns,
                       self.imu_dt_ns, self.imu_n)).encode())  # fmt: skip
        return h.hexdigest()


def _pieces(t_rel_ns: np.ndarray, v: np.ndarray, r: np.ndarray, psi0: float, end_ns: int) -> Pieces:
    """Pieces between consecutive knots (times relative to the route start, the first knot after a
    margin piece from 0), plus a closing piece to ``end_ns``; ψ integrated exactly."""
    dur = np.diff(t_rel_ns)
    start = t_rel_ns[:-1]
    va, vb, ra, rb = v[:-1], v[1:], r[:-1], r[1:]
    # margin before the first knot and after the last: speed and yaw rate held
    head = int(t_rel_ns[0])
    tail = int(end_ns - t_rel_ns[-1])
    start = np.concatenate([[0], start, [t_rel_ns[-1]]]).astype(np.int64)
    dur = np.concatenate([[head], dur, [tail]]).astype(np.int64)
    va = np.concatenate([[v[0]], va, [v[-1]]])
    vb = np.concatenate([[v[0]], vb, [v[-1]]])
    ra = np.concatenate([[r[0]], ra, [r[-1]]])
    rb = np.concatenate([[r[0]], rb, [r[-1]]])
    dpsi = 0.5 * (ra + rb) * dur / NS_PER_S  # ∫ψ̇ over each piece (∫σ = T/2)
    psi = psi0 - dpsi[0] + np.concatenate([[0.0], np.cumsum(dpsi[:-1])])
    zero = np.zeros(len(start))
    return Pieces(start, dur, va, vb, ra, rb, zero, zero.copy(), psi, np.arange(len(start), dtype=np.int64))


def route_from_log(log: LoopLog, inp: IdentInputs, *, margin_s: float = MARGIN_S) -> McRoute:
    """The route of the drive ``inp`` as the aided INS logged it (``log``: a run over all of ``inp``)."""
    t = np.asarray(log.t_ns, np.int64)
    if len(t) < 3:
        raise HilnavError("the loops' log is too short to rebuild the route for the Monte Carlo floor")
    dt_ns = round(inp.dt_s * NS_PER_S)
    margin = max(1, round(margin_s * NS_PER_S / dt_ns)) * dt_ns
    c = log.c_bl
    psi_rows = np.unwrap(np.arctan2(c[:, 0, 1], c[:, 1, 1]))
    # row 0 is the initial state at t[0]; rows k ≥ 1 are means over (t[k−1], t[k]]
    t_rel = (t - t[0]).astype(float)
    t_mid = t_rel.copy()
    t_mid[1:] = 0.5 * (t_rel[1:] + t_rel[:-1])
    psi = np.interp(t_rel, t_mid, psi_rows)
    # the last knot lies half an interval after the last midpoint: extrapolate (a drive may end in a turn)
    psi[-1] = psi_rows[-1] + (psi_rows[-1] - psi_rows[-2]) * (t_rel[-1] - t_mid[-1]) / (t_mid[-1] - t_mid[-2])
    v = np.hypot(log.v_enu[:, 0], log.v_enu[:, 1])
    r = np.gradient(psi, t_rel / NS_PER_S)
    imu_end = int(t[0]) + len(inp.imu_t_ns) * dt_ns
    t0 = int(t[0]) - margin
    end_rel = imu_end + margin - t0
    pieces = _pieces(t - t0, v, r, float(psi[0]), end_rel)
    gt = (inp.gnss_t_ns - inp.gnss_t_ns[0]) / NS_PER_S
    lat0 = float(np.interp((t[0] - inp.gnss_t_ns[0]) / NS_PER_S, gt, inp.gnss_lat))
    lon0 = float(np.interp((t[0] - inp.gnss_t_ns[0]) / NS_PER_S, gt, inp.gnss_lon))
    keep = (inp.gnss_t_ns >= t[0] - margin // 2) & (inp.gnss_t_ns <= imu_end + margin // 2)
    return McRoute(
        t0_ns=t0,
        pieces=pieces,
        lat_rad=lat0,
        lon_rad=lon0,
        h_m=float(np.mean(inp.gnss_h)),
        earth=inp.earth,
        imu_start_ns=int(t[0]),
        imu_dt_ns=int(dt_ns),
        imu_n=len(inp.imu_t_ns),
        gnss_t_ns=np.asarray(inp.gnss_t_ns[keep], np.int64),
        gnss_has_up=np.isfinite(inp.gnss_vel[keep, 2]),
    )


@dataclass
class IdealSensors:
    """Ideal body-axis increments on the route's IMU schedule, and the GNSS truth of the route's
    epochs delayed by ``delay_s`` (the epochs whose validity time t_tag − τ falls inside the route)."""

    imu_t_ns: np.ndarray  #: (N,) end of each increment's interval
    dtheta: np.ndarray  #: (N, 3) rad
    dv: np.ndarray  #: (N, 3) m/s
    delay_s: float
    gnss_keep: np.ndarray  #: (M,) bool: which of the route's epochs have truth here
    gnss_lat: np.ndarray
    gnss_lon: np.ndarray
    gnss_h: np.ndarray
    gnss_vel: np.ndarray  #: (M', 3) ENU m/s at t_tag − τ


_CACHE: dict[tuple[str, float], IdealSensors] = {}


def ideal_sensors(route: McRoute, delay_s: float = 0.0) -> IdealSensors:
    """The route sampled at the increment interval (:class:`sim.kinematic.CarRun`), its ideal
    increments (:func:`sim.ideal_sensors.imu_increments`) and the GNSS truth V(t_tag − τ)
    (:func:`sim.sampling.truth_at`); the last result is kept per process (the trajectory itself is
    not: a worker holds only the increments)."""
    key = (route.digest(), float(delay_s))
    hit = _CACHE.get(key)
    if hit is not None:
        return hit
    car = CarRoute((), route.lat_rad, route.lon_rad, route.h_m)
    run = CarRun(car, dt_ns=route.imu_dt_ns, t0_ns=route.t0_ns, pieces=route.pieces)
    traj = run.advance(run.n_samples)
    geo = geodetic(traj, route.earth)
    off = route.imu_start_ns - route.t0_ns
    bounds = off + np.arange(route.imu_n + 1, dtype=np.int64) * np.int64(route.imu_dt_ns)
    inc, _ = imu_increments(traj, geo, route.earth, bounds, bounds[-1:].copy())
    t_valid = route.gnss_t_ns - np.int64(round(delay_s * NS_PER_S))
    keep = (t_valid >= traj.t0_ns) & (t_valid <= traj.t0_ns + (len(traj) - 1) * traj.dt_ns)
    tr = truth_at(traj, geo, t_valid[keep])
    out = IdealSensors(
        imu_t_ns=route.t0_ns + bounds[1:],
        dtheta=np.ascontiguousarray(inc[:, :3]),
        dv=np.ascontiguousarray(inc[:, 3:]),
        delay_s=float(delay_s),
        gnss_keep=keep,
        gnss_lat=np.array(tr.lat),
        gnss_lon=np.array(tr.lon),
        gnss_h=np.array(tr.h),
        gnss_vel=np.array(tr.vel_enu, float),
    )
    _CACHE.clear()
    _CACHE[key] = out
    return out
