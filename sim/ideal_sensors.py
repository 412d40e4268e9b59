"""Ideal sensor outputs from a `Trajectory` (docs/method.md §6): IMU increments, 600 Hz samples, GNSS.

The stages, all at the trajectory's internal rate (samples t_k = t0 + k·dt): the trajectory on
the Earth model with the Earth-rate and transport terms (sim.geodetic: latitude/longitude, ω_B,
f_B), the increments Δθ, Δv over the IMU frames (sim.increments: piecewise-cubic integrals), the
control samples (sim.sampling), and the GNSS fixes at their epochs (:func:`ideal_gnss`).

IMU frames: frame j covers (t0 + j·F, t0 + (j+1)·F], F = ``frame_dt_ns`` (10 ms); its time tag
``t_frame_ns`` is the END of the window. Control samples: ``control_sub`` per frame at
t0 + round(q·F/control_sub), q = 1 … control_sub·N, so the last one of each frame falls on the
frame end (the inertial message carries the rates of that instant). Outputs are in the IMU's
axes: x_IMU = C_B^IMU x_B with the optional mounting rotation ``mount`` = C_B^IMU.

Chunked processing: the stencils become one-sided at a chunk's ends (still 4th order, so chunks
differ from one long run only at the quadrature-error level, in the frames next to the cut; a
margin of ≥ 2 samples beyond the windows makes them identical); pass
``geodetic(..., start=previous chunk's last lat/lon)`` so that position carries over.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from daq.gps_time import DEFAULT_LEAP_S, gps_week_tow, utc_to_gps_ns
from nav.earth import WGS84, Earth
from nav.exceptions import HilnavError
from nav.frames import orthogonality_error
from sim.geodetic import Geodetic, _body_signals, geodetic
from sim.increments import _OMEGA_SMOOTH, CONTINUOUS, _breaks, _window_integrals, _window_integrals_to
from sim.sampling import _sample, _sample_rates_by_parts, truth_at
from sim.trajectory import Trajectory


# --------------------------------------------------------------------------- IMU
@dataclass
class IdealImu:
    """Ideal IMU outputs (IMU axes) and truth at the frame boundaries.

    t_frame_ns (N,): end of each frame window (int ns); dtheta (N,3) rad = ∫ω dt, dv (N,3) m/s = ∫f dt
    t_ctrl_ns (sub·N,): control sample times; rate (sub·N,3) rad/s; accel (sub·N,3) m/s² (specific force)
    t_truth_ns, lat, lon, h, vel_enu, c_bl: N+1 boundaries; index 0 = start of frame 0, index j+1 =
    t_frame_ns[j]. c_bl is the BODY attitude C_B^L; ``c_imu_l`` the IMU's, C_B^L (C_B^IMU)ᵀ.
    """

    frame_dt_ns: int
    t_frame_ns: np.ndarray
    dtheta: np.ndarray
    dv: np.ndarray
    t_ctrl_ns: np.ndarray
    rate: np.ndarray
    accel: np.ndarray
    t_truth_ns: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    vel_enu: np.ndarray
    c_bl: np.ndarray
    mount: np.ndarray
    earth: Earth

    @property
    def c_imu_l(self) -> np.ndarray:
        """C_IMU^L at the frame boundaries (N+1, 3, 3)."""
        return self.c_bl @ self.mount.T


def check_mount(mount: np.ndarray | None) -> np.ndarray:
    """C_B^IMU as a (3,3) rotation; identity if None; HilnavError if not a proper rotation."""
    if mount is None:
        return np.eye(3)
    m = np.asarray(mount, dtype=float)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise HilnavError(f"IMU mount C_B^IMU must be a finite 3×3 matrix, got shape {m.shape}")
    if orthogonality_error(m) > 1e-9 or np.linalg.det(m) < 0:
        raise HilnavError("IMU mount C_B^IMU must be a proper rotation (orthonormal, det +1)")
    return m


def _need_four(traj: Trajectory) -> None:
    if len(traj) < 4:  # the cubic stencils index 4 samples (numba would wrap a −1 index)
        raise HilnavError(f"imu_increments needs at least 4 trajectory samples, got {len(traj)}")


def imu_increments(
    traj: Trajectory, geo: Geodetic, earth: Earth, bounds_ns: np.ndarray, t_ctrl_ns: np.ndarray,
    breaks: tuple[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(Δθ|Δv per window (nw, 6), ω_B|f_B at the control times (nc, 6)), body axes, from the
    trajectory's samples; ``bounds_ns``/``t_ctrl_ns`` ns offsets from its first sample.

    ``breaks`` = (every, phase): the vehicle's inputs (controls) change at the samples k with
    (k + phase) % every == 0, where dV/dt jumps and ω, V, C have kinks. Then Δv is taken by parts
    so that dV/dt never enters: with v_B = C_L^B V and dC_B^L/dt = C_B^L [ω_{B−L}×],
    C_L^B dV/dt = dv_B/dt + ω_{B−L} × v_B, hence

        ∫ f_B dt = v_B(t_b) − v_B(t_a) + ∫ (ω_{B−L} × v_B + C_L^B ((2Ω_ie + ω_EL) × V + g up)) dt,

    whose integrand is continuous: any jump of the forces (controls, the wind, both held over a
    control step) is only a kink in it; its stencils stop at the breaks (kind CONTINUOUS: 4th
    order again inside each control span). Δθ = ∫ω_B on the same broken stencils: ω is
    continuous with kinks at the breaks only (sim.flight steps the wind there too; when the wind
    stepped every internal step, its kinks made the global stencils the better choice — now the
    broken ones cut the 400 Hz pattern's attitude closure error 15-fold, docs/scenes.md). The
    control samples: ω_B on the same broken stencils, f_B on one-sided ones or, with fewer than
    4 samples per control step, by parts (:func:`_sample_rates_by_parts`); a sample on a break
    is the left limit (the frame it ends).
    """
    dtn = int(traj.dt_ns)
    _need_four(traj)
    if breaks is None:
        sig = _body_signals(traj, geo, earth)
        return _window_integrals(sig, dtn, bounds_ns), _sample(sig, dtn, t_ctrl_ns)
    every, phase = _breaks(breaks)
    sig = _body_signals(traj, geo, earth, 12)
    inc = np.empty((len(bounds_ns) - 1, 6))  # column views: numba reads them in place (no copies)
    inc[:, :3] = _window_integrals(sig[:, :3], dtn, bounds_ns, every, phase, CONTINUOUS)
    inc[:, 3:] = _window_integrals(sig[:, 9:], dtn, bounds_ns, every, phase, CONTINUOUS)
    vb = _sample(sig[:, 6:9], dtn, bounds_ns, every, phase, CONTINUOUS)
    inc[:, 3:] += vb[1:] - vb[:-1]
    ctrl = np.empty((len(t_ctrl_ns), 6))
    _sample_rates_by_parts(sig, dtn, t_ctrl_ns, every, phase, ctrl[:, :3], ctrl[:, 3:])
    return inc, ctrl


def imu_increments_split(
    traj: Trajectory, geo: Geodetic, earth: Earth, bounds_ns: np.ndarray, t_ctrl_ns: np.ndarray,
    breaks: tuple[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`imu_increments` as four C-contiguous (n, 3) arrays (Δθ rad, Δv m/s, ω_B rad/s, f_B m/s²),
    the same values, each computed into its own array (no column copies afterwards)."""
    dtn = int(traj.dt_ns)
    _need_four(traj)
    if breaks is None:
        inc, ctrl = imu_increments(traj, geo, earth, bounds_ns, t_ctrl_ns)
        c = np.ascontiguousarray
        return c(inc[:, :3]), c(inc[:, 3:]), c(ctrl[:, :3]), c(ctrl[:, 3:])
    every, phase = _breaks(breaks)
    sig = _body_signals(traj, geo, earth, 12)
    nw = len(bounds_ns) - 1
    dth, dv = np.empty((nw, 3)), np.empty((nw, 3))
    _window_integrals_to(sig, _OMEGA_SMOOTH, dtn, bounds_ns, every, phase, CONTINUOUS, dth, dv)
    vb = _sample(sig[:, 6:9], dtn, bounds_ns, every, phase, CONTINUOUS)
    dv += vb[1:] - vb[:-1]
    rate, acc = np.empty((len(t_ctrl_ns), 3)), np.empty((len(t_ctrl_ns), 3))
    _sample_rates_by_parts(sig, dtn, t_ctrl_ns, every, phase, rate, acc)
    return dth, dv, rate, acc


def ideal_imu(
    traj: Trajectory,
    *,
    earth: Earth = WGS84,
    frame_dt_ns: int = 10_000_000,
    control_sub: int = 6,
    mount: np.ndarray | None = None,
    earth_rate: bool = True,
    geo: Geodetic | None = None,
    breaks: tuple[int, int] | None = None,
) -> IdealImu:
    """Ideal Δθ, Δv per frame and ``control_sub`` rate/acceleration samples per frame.

    ``earth_rate=False`` drops Ω_ie everywhere (gyros and Coriolis; debugging only). ``geo``
    reuses a `geodetic` result computed with the same ``earth``. Needs ≥ 4 internal samples.
    ``breaks`` = (every, phase): samples where the vehicle's inputs change (`imu_increments`).
    """
    if not isinstance(frame_dt_ns, int | np.integer) or frame_dt_ns <= 0:
        raise HilnavError(f"ideal_imu: frame_dt_ns must be a positive integer, got {frame_dt_ns!r}")
    if not isinstance(control_sub, int | np.integer) or control_sub < 1:
        raise HilnavError(f"ideal_imu: control_sub must be an integer >= 1, got {control_sub!r}")
    if len(traj) < 4:
        raise HilnavError(f"ideal_imu: trajectory has {len(traj)} samples, needs at least 4")
    m = check_mount(mount)
    if not earth_rate:
        earth = dataclasses.replace(earth, rate_radps=0.0)
        geo = None
    if geo is None:
        geo = geodetic(traj, earth)
    span = (len(traj) - 1) * traj.dt_ns
    nf = span // frame_dt_ns
    if nf < 1:
        raise HilnavError(f"ideal_imu: trajectory span {span} ns is shorter than a frame ({frame_dt_ns} ns)")
    bounds = np.arange(nf + 1, dtype=np.int64) * np.int64(frame_dt_ns)
    q = np.arange(1, control_sub * nf + 1, dtype=np.int64)
    t_ctrl = (2 * q * np.int64(frame_dt_ns) + control_sub) // (2 * control_sub)
    inc, ctrl = imu_increments(traj, geo, earth, bounds, t_ctrl, breaks)
    truth = truth_at(traj, geo, traj.t0_ns + bounds)
    def axes(x: np.ndarray) -> np.ndarray:  # body → IMU axes (a plain copy without a mount)
        x = np.ascontiguousarray(x)
        return x if mount is None else x @ m.T

    return IdealImu(
        frame_dt_ns=int(frame_dt_ns),
        t_frame_ns=traj.t0_ns + bounds[1:],
        dtheta=axes(inc[:, :3]),
        dv=axes(inc[:, 3:]),
        t_ctrl_ns=traj.t0_ns + t_ctrl,
        rate=axes(ctrl[:, :3]),
        accel=axes(ctrl[:, 3:]),
        t_truth_ns=truth.t_ns,
        lat=truth.lat,
        lon=truth.lon,
        h=truth.h,
        vel_enu=truth.vel_enu,
        c_bl=truth.c_bl,
        mount=m,
        earth=earth,
    )


# --------------------------------------------------------------------------- GNSS
@dataclass
class IdealGnss:
    """Ideal GNSS antenna position/velocity at the epochs.

    t_ns: epoch times on the trajectory's clock (int ns); gps_ns: the same instants as GPS time
    (ns since 1980-01-06T00:00:00, no leap seconds); lat, lon (rad), h (m), vel_enu (m/s).
    """

    t_ns: np.ndarray
    gps_ns: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    vel_enu: np.ndarray

    @property
    def gps_week(self) -> np.ndarray:
        return gps_week_tow(self.gps_ns)[0]

    @property
    def tow_ns(self) -> np.ndarray:
        """Time of week, ns."""
        return gps_week_tow(self.gps_ns)[1]


def utc_to_unix_ns(utc: str | int) -> int:
    """ISO-8601 UTC text (``2026-01-01T00:00:00Z``) or int ns since the Unix epoch → int ns
    (also the scene's ``start_utc`` check); HilnavError (a ValueError) for anything else."""
    if isinstance(utc, int | np.integer):
        return int(utc)
    try:
        t = np.datetime64(str(utc).strip().rstrip("Zz"), "ns")
    except ValueError:
        t = np.datetime64("NaT")
    if np.isnat(t):
        raise HilnavError(f"{utc!r} is not an ISO-8601 UTC time such as 2026-01-01T00:00:00Z")
    return int(t.astype(np.int64))


def ideal_gnss(
    traj: Trajectory,
    *,
    rate_hz: int = 10,
    lever_arm_b: np.ndarray | None = None,
    utc_start: str | int = "2026-01-01T00:00:00Z",
    leap_seconds: int = DEFAULT_LEAP_S,
    earth: Earth = WGS84,
    geo: Geodetic | None = None,
) -> IdealGnss:
    """GNSS epochs on the GPS-time grid (multiples of 1/rate_hz s of GPS time) inside the trajectory.

    The trajectory's t0_ns is the instant ``utc_start`` (UTC); GPS = UTC + ``leap_seconds``.
    With ``lever_arm_b`` = l (m, body axes) the antenna is at r + d, d = C_B^L l (lat/lon/h moved
    by d to first order in d/R), and its velocity is the Earth-relative one in the ANTENNA's
    local ENU, as a receiver reports it. Relative to Earth, in the vehicle's L (which turns by
    ω_EL): d/dt|_E d = Ċ l + ω_EL × d = C (ω_{B−L} × l) + ω_EL × d; the antenna's ENU is L
    turned by ρ(d) = ω_EL's formula with V → d, (−d_N/(R_M+h), d_E/(R_N+h), d_E tan φ/(R_N+h)), so

        v_a = u + ω_EL × d − ρ(d) × u,   u = v + C (ω_{B−L} × l)     (first order in d/R)

    — the time derivative of the antenna's lat/lon/h to that order (tested by differencing them;
    what is left, ~|Ċ l|·|d|/R, is the first-order position mapping's own error).
    """
    allowed = [r for r in range(1, 21) if 1_000_000_000 % r == 0]
    if not isinstance(rate_hz, int | np.integer) or rate_hz not in allowed:
        raise HilnavError(f"ideal_gnss: rate_hz {rate_hz!r} not allowed; allowed: {allowed}")
    if not isinstance(leap_seconds, int | np.integer) or not 0 <= leap_seconds <= 100:
        raise HilnavError(f"ideal_gnss: leap_seconds must be an integer in 0…100, got {leap_seconds!r}")
    if geo is None:
        geo = geodetic(traj, earth)
    period = 1_000_000_000 // int(rate_hz)
    offset = int(utc_to_gps_ns(utc_to_unix_ns(utc_start), int(leap_seconds)))
    gps0 = offset  # GPS time of t0
    gps_end = offset + (len(traj) - 1) * traj.dt_ns
    first = -(-gps0 // period) * period
    ne = (gps_end - first) // period + 1 if gps_end >= first else 0
    gps = first + np.arange(ne, dtype=np.int64) * np.int64(period)
    t = gps - offset + traj.t0_ns
    tr = truth_at(traj, geo, t)
    lat, lon, h, vel = tr.lat, tr.lon, tr.h, tr.vel_enu
    if lever_arm_b is not None:
        arm = np.asarray(lever_arm_b, dtype=float)
        if arm.shape != (3,) or not np.all(np.isfinite(arm)):
            raise HilnavError(f"ideal_gnss: lever_arm_b must be 3 finite numbers (m), got {lever_arm_b!r}")
        d = tr.c_bl @ arm
        w_el, rho = earth.omega_el_l(vel, lat, h), earth.omega_el_l(d, lat, h)
        v_l = vel + np.einsum("nij,nj->ni", tr.c_bl, np.cross(tr.omega_bl_b, arm))  # v + Ċ l
        vel = v_l + np.cross(w_el, d) - np.cross(rho, v_l)
        rm, rn = earth.radii(lat)
        lat, lon, h = lat + d[:, 1] / (rm + h), lon + d[:, 0] / ((rn + h) * np.cos(lat)), h + d[:, 2]
    return IdealGnss(t_ns=t, gps_ns=gps, lat=lat, lon=lon, h=h, vel_enu=vel)
