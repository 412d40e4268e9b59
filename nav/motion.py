"""Analytic reference motions with exact IMU increments, for tests and benchmarks.

A :class:`Motion` gives, as vectorised functions of time t (s since its start), the ENU
velocity relative to Earth and its analytic derivative, the height, C_B^L and the body rate
relative to L, ω_{B−L} (dC_B^L/dt = C_B^L [ω_{B−L}×]). :func:`reference` turns it into

- truth on the sample grid t_k = t0 + k·dt: latitude/longitude (from φ̇ = V_N/(R_M+h),
  λ̇ = V_E/((R_N+h) cos φ), integrated by Gauss–Legendre quadrature, so that the truth obeys
  the spherical- or WGS-84-Earth ENU INS equations), h, v_ENU, C_B^L;
- exact increments Δθ_k = ∫ω_B dt, Δv_k = ∫f_B dt over each interval (body axes, non-rotated
  integrals, as an IMU outputs them), with ω_B = ω_{B−L} + C_L^B ω_L and
  f_B = C_L^B (dV/dt + (2Ω_ie + ω_EL)×V + g·up)  (docs/method.md §6).

Motions: :class:`Stationary`, :class:`ClimbingTurn` (steady coordinated turn with constant
flight-path angle; S1), :class:`Oscillation` (classical coning, sculling, or both).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from nav.constants import DEG, NS_PER_S
from nav.earth import WGS84, Earth, gyro_rate_b, specific_force_l
from nav.exceptions import HilnavError
from nav.frames import euler_to_dcm, quat_to_dcm
from nav.strapdown import InsState


def euler_body_rate(
    psi: np.ndarray, theta: np.ndarray, gamma: np.ndarray,
    dpsi: np.ndarray, dtheta: np.ndarray, dgamma: np.ndarray,
) -> np.ndarray:
    """ω_{B−L} in B (rad/s) for C_B^L = R_Up(−ψ) R_X(ϑ) R_Y(γ) with Euler rates (rad/s); (..., 3)."""
    psi, theta, gamma, dpsi, dtheta, dgamma = np.broadcast_arrays(
        *(np.asarray(a, float) for a in (psi, theta, gamma, dpsi, dtheta, dgamma)))
    zero = np.zeros_like(psi)
    ry_t = np.swapaxes(euler_to_dcm(zero, zero, gamma), -1, -2)
    m_t = ry_t @ np.swapaxes(euler_to_dcm(zero, theta, zero), -1, -2)
    return (-dpsi[..., None] * m_t[..., :, 2] + dtheta[..., None] * ry_t[..., :, 0]
            + dgamma[..., None] * np.array([0.0, 1.0, 0.0]))


class Motion:
    """Analytic motion starting at (lat0, lon0) rad, height h(0) m; subclasses define the functions."""

    lat0: float
    lon0: float
    #: True when the vehicle stands still and its attitude is constant (increments are constant)
    static: bool = False

    def kinematics(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(v_ENU (n, 3) m/s, dV/dt (n, 3) m/s², h (n,) m) at times t (n,) s."""
        raise NotImplementedError

    def attitude(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(C_B^L (n, 3, 3), ω_{B−L} in B (n, 3) rad/s) at times t (n,) s."""
        raise NotImplementedError


@dataclass
class _Posed(Motion):
    """Start (lat0, lon0 rad; h0 m) and base attitude (heading, pitch, roll; rad) of a motion."""

    lat0: float = 45.0 * DEG
    lon0: float = 0.0
    h0: float = 0.0
    heading: float = 0.0
    pitch: float = 0.0
    roll: float = 0.0


@dataclass
class Stationary(_Posed):
    """Vehicle at rest at (lat0, lon0, h0) with constant heading/pitch/roll (rad)."""

    static: bool = True

    def kinematics(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, float)
        z = np.zeros((t.size, 3))
        return z, z.copy(), np.full(t.size, self.h0)

    def attitude(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, float)
        c = euler_to_dcm(self.heading, self.pitch, self.roll)
        return np.broadcast_to(c, (t.size, 3, 3)).copy(), np.zeros((t.size, 3))


@dataclass
class ClimbingTurn(Motion):
    """Steady coordinated turn: speed V (m/s), flight-path angle (rad), heading rate ψ̇ (rad/s,
    > 0 turns right), initial heading (rad); pitch = flight-path angle + alpha; the bank angle
    atan(V ψ̇ cos γ / g) puts the lift along the body Z axis in a flat turn. ψ̇ = 0 flies straight."""

    lat0: float = 45.0 * DEG
    lon0: float = 10.0 * DEG
    h0: float = 500.0
    speed: float = 60.0
    climb: float = 1.0 * DEG
    turn_rate: float = 3.0 * DEG
    heading0: float = 0.0
    alpha: float = 2.0 * DEG
    g: float = 9.81

    @property
    def bank(self) -> float:
        return math.atan2(self.speed * self.turn_rate * math.cos(self.climb), self.g)

    def kinematics(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, float)
        psi = self.heading0 + self.turn_rate * t
        vh = self.speed * math.cos(self.climb)
        sp, cp = np.sin(psi), np.cos(psi)
        v = np.stack([vh * sp, vh * cp, np.full_like(t, self.speed * math.sin(self.climb))], -1)
        a = np.stack([vh * self.turn_rate * cp, -vh * self.turn_rate * sp, np.zeros_like(t)], -1)
        return v, a, self.h0 + self.speed * math.sin(self.climb) * t

    def attitude(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, float)
        psi = self.heading0 + self.turn_rate * t
        theta = self.climb + self.alpha
        m = euler_to_dcm(0.0, theta, self.bank)  # C_B^L = R_Up(−ψ) M with M constant
        cp, sp = np.cos(psi)[:, None], np.sin(psi)[:, None]
        up = np.broadcast_to(m[2], (t.size, 3))
        c = np.stack([cp * m[0] + sp * m[1], -sp * m[0] + cp * m[1], up], axis=1)
        w = euler_body_rate(0.0, theta, self.bank, self.turn_rate, 0.0, 0.0)
        return c, np.broadcast_to(w, (t.size, 3)).copy()


@dataclass
class Oscillation(_Posed):
    """Vehicle at (lat0, lon0, h0) with a base attitude (heading, pitch, roll; rad) and

    - classical coning: C_B^L = C0 · K(t), K the rotation by ``cone_angle`` (rad) about an axis
      turning in the body XY plane at ``cone_hz``; ω = Ω(−sin α sin Ωt, sin α cos Ωt, −(1 − cos α)),
      so the body drifts about Z at −Ω(1 − cos α);
    - sculling: a roll oscillation γ_s(t) = ``roll_amp`` sin(2π ``scull_hz`` t) about body Y
      (after the cone) together with an in-phase linear acceleration
      ``accel_amp`` sin(2π ``scull_hz`` t) (m/s²) along ENU direction ``accel_dir``; its
      velocity is −A/Ω cos Ωt (zero mean), so the vehicle oscillates about its start;
    - a steady roll (spin about body Y) at ``roll_rate`` rad/s, added to the roll oscillation.
    """

    cone_angle: float = 0.0
    cone_hz: float = 0.0
    roll_amp: float = 0.0
    accel_amp: float = 0.0
    scull_hz: float = 0.0
    accel_dir: tuple[float, float, float] = (1.0, 0.0, 0.0)
    roll_rate: float = 0.0
    _dir: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        d = np.asarray(self.accel_dir, float)
        if d.shape != (3,) or not np.linalg.norm(d) > 0:
            raise HilnavError(f"Oscillation accel_dir must be a non-zero 3-vector, got {self.accel_dir}")
        self._dir = d / np.linalg.norm(d)

    def kinematics(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, float)
        if self.accel_amp == 0.0 or self.scull_hz == 0.0:
            z = np.zeros((t.size, 3))
            return z, z.copy(), np.full(t.size, self.h0)
        om = 2.0 * math.pi * self.scull_hz
        a = (self.accel_amp * np.sin(om * t))[:, None] * self._dir
        v = (-self.accel_amp / om * np.cos(om * t))[:, None] * self._dir
        h = self.h0 - self.accel_amp / om**2 * np.sin(om * t) * self._dir[2]
        return v, a, h

    def attitude(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, float)
        c = np.broadcast_to(euler_to_dcm(self.heading, self.pitch, self.roll), (t.size, 3, 3))
        w = np.zeros((t.size, 3))
        if self.cone_angle != 0.0 and self.cone_hz != 0.0:
            om = 2.0 * math.pi * self.cone_hz
            al = self.cone_angle
            sh = math.sin(0.5 * al)
            q = np.stack([np.full_like(t, math.cos(0.5 * al)), sh * np.cos(om * t), sh * np.sin(om * t),
                          np.zeros_like(t)], -1)
            c = c @ quat_to_dcm(q)
            w = np.stack([-om * math.sin(al) * np.sin(om * t), om * math.sin(al) * np.cos(om * t),
                          np.full_like(t, -om * (1.0 - math.cos(al)))], -1)
        if (self.roll_amp != 0.0 and self.scull_hz != 0.0) or self.roll_rate != 0.0:
            om = 2.0 * math.pi * self.scull_hz
            gam = self.roll_amp * np.sin(om * t) + self.roll_rate * t
            r = euler_to_dcm(np.zeros_like(gam), np.zeros_like(gam), gam)
            c = c @ r
            w = np.einsum("nji,nj->ni", r, w)
            w[:, 1] += self.roll_amp * om * np.cos(om * t) + self.roll_rate
        return np.ascontiguousarray(c), w


def coning(half_angle: float = 1.0 * DEG, freq_hz: float = 1.0, **kw: float) -> Oscillation:
    """Classical coning (half-angle rad, frequency Hz) of a vehicle at rest."""
    return Oscillation(cone_angle=half_angle, cone_hz=freq_hz, **kw)  # type: ignore[arg-type]


def sculling(roll_amp: float = 1.0 * DEG, accel_amp: float = 1.0, freq_hz: float = 5.0,
             **kw: float) -> Oscillation:
    """Sculling: roll oscillation about body Y with in-phase acceleration along East (heading 0:
    body X); rectified body-Z specific force ½·A·roll_amp."""
    return Oscillation(roll_amp=roll_amp, accel_amp=accel_amp, scull_hz=freq_hz, **kw)  # type: ignore[arg-type]


def coning_sculling(**kw: float) -> Oscillation:
    """Coning (1°, 1 Hz) plus sculling (1°, 1 m/s², 5 Hz) at once; keywords override."""
    p: dict[str, float] = dict(cone_angle=1.0 * DEG, cone_hz=1.0, roll_amp=1.0 * DEG, accel_amp=1.0,
                               scull_hz=5.0)
    p.update(kw)
    return Oscillation(**p)  # type: ignore[arg-type]


@dataclass
class Reference:
    """Exact increments and truth for a sampled motion.

    dtheta, dv: (N, 3) rad, m/s per interval k (t_k → t_{k+1}); truth rows at sample indices
    ``index`` (every ``truth_every``-th sample, 0 and N included): t_ns, lat, lon (rad, lon in
    (−π, π]), h (m), v_enu (m/s), c_bl.
    """

    dt_ns: int
    t0_ns: int
    dtheta: np.ndarray
    dv: np.ndarray
    index: np.ndarray
    t_ns: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    v_enu: np.ndarray
    c_bl: np.ndarray

    @property
    def init(self) -> InsState:
        """True state at sample 0, to initialise an INS."""
        return InsState(lat=float(self.lat[0]), lon=float(self.lon[0]), h=float(self.h[0]),
                        v_enu=self.v_enu[0].copy(), c_bl=self.c_bl[0].copy())


def _wrap(lon: np.ndarray) -> np.ndarray:
    return np.pi - np.mod(np.pi - lon, 2.0 * np.pi)


def reference(
    motion: Motion,
    n: int,
    dt_ns: int,
    *,
    earth: Earth = WGS84,
    t0_ns: int = 0,
    order: int = 6,
    truth_every: int = 1,
    chunk: int = 20_000,
) -> Reference:
    """Sample ``motion`` over n intervals of dt_ns: exact increments (order-point Gauss–Legendre
    per interval) and truth every ``truth_every`` samples (sample n always included)."""
    if n < 1 or dt_ns <= 0 or order < 1 or truth_every < 1:
        raise HilnavError(f"reference: need n ≥ 1, dt_ns > 0, order ≥ 1, truth_every ≥ 1; got "
                          f"{n}, {dt_ns}, {order}, {truth_every}")
    dt = dt_ns / NS_PER_S
    u, w = np.polynomial.legendre.leggauss(order)
    x, w = 0.5 * (u + 1.0), 0.5 * w  # nodes in (0, 1), weights summing to 1
    idx = np.unique(np.r_[np.arange(0, n + 1, truth_every), n]).astype(np.int64)
    tt = idx * dt_ns / NS_PER_S

    if motion.static:
        c, _ = motion.attitude(np.zeros(1))
        v, _, h = motion.kinematics(np.zeros(1))
        lat = np.full(n + 1, motion.lat0)
        wb = np.einsum("ji,j->i", c[0], earth.omega_ie_l(motion.lat0))
        fb = np.einsum("ji,j->i", c[0], np.array([0.0, 0.0, float(earth.gravity(motion.lat0, h[0]))]))
        dtheta = np.tile(wb * dt, (n, 1))
        dvel = np.tile(fb * dt, (n, 1))
        lon = np.full(n + 1, _wrap(np.asarray(motion.lon0)))
    else:
        lat = _latitude(motion, n, dt, x, w, earth, chunk)
        dtheta = np.empty((n, 3))
        dvel = np.empty((n, 3))
        dlon = np.empty(n)
        for k0 in range(0, n, chunk):
            k1 = min(n, k0 + chunk)
            k = np.arange(k0, k1)
            tn = ((k * dt_ns)[:, None] + x[None, :] * dt_ns).ravel() / NS_PER_S
            v, a, hn = motion.kinematics(tn)
            phi = _lat_nodes(motion, lat, k, x, dt, earth)
            c, wbl = motion.attitude(tn)
            wl = earth.omega_l(v, phi, hn)
            wb = gyro_rate_b(c, wbl, wl)
            fb = np.einsum("nji,nj->ni", c, specific_force_l(earth, a, v, phi, hn))
            m = k1 - k0
            dtheta[k0:k1] = dt * np.einsum("j,mji->mi", w, wb.reshape(m, order, 3))
            dvel[k0:k1] = dt * np.einsum("j,mji->mi", w, fb.reshape(m, order, 3))
            rates = earth.position_rates(v, phi, hn)
            dlon[k0:k1] = dt * (rates[:, 1].reshape(m, order) @ w)
        lon = _wrap(motion.lon0 + np.r_[0.0, np.cumsum(dlon)])
    v, _, h = motion.kinematics(tt)
    c, _ = motion.attitude(tt)
    return Reference(dt_ns=int(dt_ns), t0_ns=int(t0_ns), dtheta=dtheta, dv=dvel, index=idx,
                     t_ns=np.int64(t0_ns) + idx * np.int64(dt_ns), lat=lat[idx], lon=lon[idx], h=h,
                     v_enu=v, c_bl=c)


def _latitude(motion: Motion, n: int, dt: float, x: np.ndarray, w: np.ndarray, earth: Earth,
              chunk: int) -> np.ndarray:
    """Latitude on the grid (n + 1,) from ∫ V_N/(R_M(φ)+h) dt; fixed-point iterations for WGS-84."""
    lat = np.full(n + 1, motion.lat0)
    for _ in range(1 if earth.kind == "sphere" else 3):
        dlat = np.empty(n)
        for k0 in range(0, n, chunk):
            k1 = min(n, k0 + chunk)
            k = np.arange(k0, k1)
            tn = ((k[:, None] + x[None, :]) * dt).ravel()
            v, _, hn = motion.kinematics(tn)
            phi = (lat[k][:, None] + x[None, :] * (lat[k + 1] - lat[k])[:, None]).ravel()
            rm, _ = earth.radii(phi)
            dlat[k0:k1] = dt * ((v[:, 1] / (rm + hn)).reshape(k1 - k0, x.size) @ w)
        lat = motion.lat0 + np.r_[0.0, np.cumsum(dlat)]
    return lat


def _lat_nodes(motion: Motion, lat: np.ndarray, k: np.ndarray, x: np.ndarray, dt: float,
               earth: Earth) -> np.ndarray:
    """Latitude at the quadrature nodes by cubic Hermite interpolation with exact φ̇ at the ends."""
    te = np.r_[k, k[-1] + 1] * dt
    v, _, h = motion.kinematics(te)
    lt = lat[np.r_[k, k[-1] + 1]]
    rm, _ = earth.radii(lt)
    d = v[:, 1] / (rm + h) * dt
    p0, p1, d0, d1 = lt[:-1, None], lt[1:, None], d[:-1, None], d[1:, None]
    s = x[None, :]
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    return (h00 * p0 + h10 * d0 + h01 * p1 + h11 * d1).ravel()
