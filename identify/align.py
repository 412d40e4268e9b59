"""Initial state of the aided INS: level from the accelerometers, heading from the GNSS course.

Pitch and roll come from the mean specific force over the first ``level_s`` seconds (the
static start when there is one). The heading comes from the GNSS course over ground on the
first straight above ``min_speed_mps`` (course steady within ``straight_tol_deg`` over
``straight_s``), carried back to the start by the gyros' yaw increments (Up component of
C·ω̃ minus the Earth rate), so the INS starts at the first IMU frame. A static gyrocompass is
not used: with a 1 °/h gyro it leaves ≈ 6.6° of azimuth error at 55° N.
"""

from __future__ import annotations

import math

import numpy as np

from identify.streams import IdentInputs
from nav.constants import NS_PER_S
from nav.exceptions import HilnavError
from nav.frames import euler_to_dcm
from nav.strapdown import InsState

MIN_SPEED_MPS = 5.0
STRAIGHT_S = 3.0
STRAIGHT_TOL_DEG = 0.5


def level(dv: np.ndarray, dt_s: float) -> tuple[float, float]:
    """(pitch, roll) in rad from mean body specific force Δv/dt: f_B = (−g cosϑ sinγ, g sinϑ, g cosϑ cosγ)."""
    f = np.mean(dv, axis=0) / dt_s
    pitch = math.atan2(f[1], math.hypot(f[0], f[2]))
    roll = math.atan2(-f[0], f[2])
    return pitch, roll


def _is_straight(t_ns: np.ndarray, course: np.ndarray, tol_rad: float) -> bool:
    """A straight: the course's least-squares trend over the segment turns less than ``tol_rad`` and
    what is left about the trend is noise (rms < 2 tol), not a slalom. The trend, not the peak-to-peak
    course, because GNSS velocity noise alone (0.05 m/s at 10 m/s: 0.3 deg per epoch) spreads the
    epochs' courses over degrees; the mean course of a straight is still good to σ/√N."""
    t = (t_ns - t_ns[0]) / NS_PER_S
    a = np.vstack([np.ones_like(t), t]).T
    coef, *_ = np.linalg.lstsq(a, course, rcond=None)
    resid = course - a @ coef
    return bool(abs(coef[1]) * (t[-1] - t[0]) < tol_rad and np.sqrt(np.mean(resid**2)) < 2.0 * tol_rad)


def first_straight(
    t_ns: np.ndarray,
    vel: np.ndarray,
    *,
    min_speed_mps: float = MIN_SPEED_MPS,
    straight_s: float = STRAIGHT_S,
    tol_deg: float = STRAIGHT_TOL_DEG,
) -> tuple[int, float]:
    """(epoch index at the middle of the first straight, course in rad clockwise from North)."""
    speed = np.hypot(vel[:, 0], vel[:, 1])
    course = np.unwrap(np.arctan2(vel[:, 0], vel[:, 1]))
    fast = speed > min_speed_mps
    span = round(straight_s * NS_PER_S)
    j = 0
    n = len(t_ns)
    while j < n:
        if not fast[j]:
            j += 1
            continue
        k = int(np.searchsorted(t_ns, t_ns[j] + span))
        if k >= n:
            break
        seg = slice(j, k + 1)
        if fast[seg].all() and _is_straight(t_ns[seg], course[seg], math.radians(tol_deg)):
            mid = (j + k) // 2
            return mid, math.remainder(float(np.mean(course[seg])), math.tau)  # in (-π, π]
        j += 1
    raise HilnavError(
        f"no motion: the GNSS speed never stays above {min_speed_mps:g} m/s on a straight "
        f"for {straight_s:g} s, "
        "so the heading cannot be initialised from the course; nothing can be identified (drive the car)"
    )


def initial_state(
    inp: IdentInputs,
    *,
    heading_correction_rad: float = 0.0,
    level_s: float = 1.0,
    straight: tuple[int, float] | None = None,
) -> InsState:
    """The INS state at the start of the first increment (inp.imu_t_ns[0] − dt); ``straight`` is
    :func:`first_straight`'s result when already known."""
    dt_ns = round(inp.dt_s * NS_PER_S)
    t0 = int(inp.imu_t_ns[0]) - dt_ns
    g_speed = np.hypot(inp.gnss_vel[:, 0], inp.gnss_vel[:, 1])
    # level over the static start (up to 60 s) if the car stands, else the first level_s
    i0 = int(np.searchsorted(inp.gnss_t_ns, t0))
    still = 0
    while i0 + still < len(g_speed) and g_speed[i0 + still] < 0.2:
        still += 1
    t_lvl = level_s
    if still > 1:
        t_lvl = max(level_s, min(60.0, (inp.gnss_t_ns[i0 + still - 1] - t0) / NS_PER_S))
    nl = max(1, round(t_lvl / inp.dt_s))
    pitch, roll = level(inp.dv[:nl], inp.dt_s)
    k, course = straight if straight is not None else first_straight(inp.gnss_t_ns, inp.gnss_vel)
    tk = int(inp.gnss_t_ns[k])
    c0 = euler_to_dcm(0.0, pitch, roll)
    n_imu = int(np.searchsorted(inp.imu_t_ns, tk))
    lat0 = float(inp.gnss_lat[min(i0, len(inp.gnss_lat) - 1)])
    # heading rate = −(ω_Up − U sin φ): carry the course back to t0 with the yaw increments
    yaw = (
        float(np.sum(inp.dtheta[:n_imu] @ c0[2]))
        - inp.earth.rate_radps * math.sin(lat0) * (tk - t0) / NS_PER_S
    )
    psi0 = course + yaw - heading_correction_rad
    c = euler_to_dcm(psi0, pitch, roll)
    # position and velocity at t0 from the GNSS (interpolated)
    gt = (inp.gnss_t_ns - t0) / NS_PER_S
    v = np.array([np.interp(0.0, gt, inp.gnss_vel[:, i]) for i in range(2)] + [0.0])
    if np.isfinite(inp.gnss_vel[:, 2]).all():
        v[2] = np.interp(0.0, gt, inp.gnss_vel[:, 2])
    lat = float(np.interp(0.0, gt, inp.gnss_lat))
    lon = float(np.interp(0.0, gt, inp.gnss_lon))
    h = float(np.interp(0.0, gt, inp.gnss_h))
    return InsState(lat=lat, lon=lon, h=h, v_enu=v, c_bl=c)
