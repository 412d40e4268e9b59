"""GNSS-velocity-aided strapdown INS with proportional + integral feedback (the correction loops).

The INS is :func:`nav.strapdown.ins_step` (ENU, two-sample), run at the IMU rate. After each
step the GNSS velocity mismatch z = (V̂ − Ṽ_G)_h, held between epochs, feeds back:

- velocity damping  V̂_h ← V̂_h − k1·z·dt;
- frame-rate correction  u_h = k2·ζ + ν, ζ = ẑ × z = (−z_N, z_E), applied as an extra rotation of
  the computed frame: C ← exp(−[u·dt ×]) C (so u is *added* to the frame rate ω_L);
- integral  ν ← ν + k3·ζ·dt  — ν are the feedback signals that converge to the horizontal gyro
  error C·δω_B (with this sign convention; an additive gyro correction would converge to −δω_B).

Gains by the triple-pole design from one time constant T_c (:func:`triple_pole_gains`).
Vertical channel: V̂_Up := Ṽ_G,Up when the GNSS gives it, otherwise a second-order loop on the
GNSS height; latitude/longitude are reset to the GNSS position at every epoch.

Each GNSS epoch is applied at its time of validity t_e = t_tag − τ̂ (delay compensation): the
mismatch is taken against the INS velocity interpolated to t_e inside the IMU step containing it.
The antenna lever arm l (body axes) is removed: Ṽ_G,IMU = V_G − Ĉ(ω̃ × l).

Logged at 1–10 Hz (every ``decimate`` IMU steps; means over the interval unless said):
ν at the interval end, Ĉ, the horizontal specific force f̂_h = (Ĉ f̃)_h, the mismatch z, the INS
acceleration, latitude, gravity, and per epoch the mismatch m and the INS acceleration a
(for the delay estimator).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from nav.constants import NS_PER_S
from nav.earth import Earth, gravity_scalar, radii_scalar
from nav.exceptions import HilnavError
from nav.strapdown import HGT, LAT, LON, QUAT, VEL, InsState, initial_state_vector, ins_step

#: longest time a GNSS mismatch is held before the loops open (no correction), s
MAX_HOLD_S = 1.0
#: vertical loop natural frequency when the GNSS gives no vertical velocity, rad/s
VERTICAL_OMEGA = 0.1


@dataclass(frozen=True)
class Gains:
    """Loop gains: k1 (1/s), k2 (1/m), k3 (1/(m·s)), from T_c (s) and the Earth's R, g."""

    t_c_s: float
    k1: float
    k2: float
    k3: float
    radius_m: float
    g_mps2: float

    def polynomial(self) -> np.ndarray:
        """Coefficients of P(s) = s³ + k1 s² + g(1/R + k2) s + g k3 (highest first)."""
        g, r = self.g_mps2, self.radius_m
        return np.array([1.0, self.k1, g * (1.0 / r + self.k2), g * self.k3])


def triple_pole_gains(t_c_s: float, radius_m: float, g_mps2: float) -> Gains:
    """k1 = 3a, k2 = 3a²/g − 1/R, k3 = a³/g with a = 1/T_c: all three poles of each horizontal
    channel at −a, so ν = a³/(s + a)³ {ε_eq}. Checks the Routh–Hurwitz conditions and k2 ≥ 0
    (T_c ≤ √3/ω_s ≈ 1390 s)."""
    if not (isinstance(t_c_s, int | float) and math.isfinite(t_c_s) and t_c_s > 0):
        raise HilnavError(f"loop time constant T_c must be a positive number of seconds, got {t_c_s!r}")
    a = 1.0 / float(t_c_s)
    k1 = 3.0 * a
    k2 = 3.0 * a * a / g_mps2 - 1.0 / radius_m
    k3 = a**3 / g_mps2
    t_max = math.sqrt(3.0) / math.sqrt(g_mps2 / radius_m)
    if k2 < 0.0:
        raise HilnavError(
            f"T_c = {t_c_s:g} s is too long for the triple-pole design: k2 = 3a²/g − 1/R < 0 "
            f"(T_c must be ≤ √3/ω_s = {t_max:.0f} s)"
        )
    # Routh–Hurwitz for s³ + k1 s² + g(1/R + k2) s + g k3
    c1 = g_mps2 * (1.0 / radius_m + k2)
    if not (k1 > 0 and k3 > 0 and c1 > 0 and k1 * c1 > g_mps2 * k3):
        raise HilnavError(f"loop gains for T_c = {t_c_s:g} s are not stable (Routh–Hurwitz)")
    return Gains(float(t_c_s), k1, k2, k3, radius_m, g_mps2)


@njit(cache=True)
def _quat_left_rotate(s: np.ndarray, ax: float, ay: float, az: float) -> None:
    """q ← exp(½·a) ⊗ q: rotate the computed frame by the small vector a (rad) in L."""
    a2 = ax * ax + ay * ay + az * az
    if a2 == 0.0:
        return
    a = math.sqrt(a2)
    c = math.cos(0.5 * a)
    k = math.sin(0.5 * a) / a
    lw, lx, ly, lz = c, k * ax, k * ay, k * az
    qw, qx, qy, qz = s[QUAT], s[QUAT + 1], s[QUAT + 2], s[QUAT + 3]
    nw = lw * qw - lx * qx - ly * qy - lz * qz
    nx = lw * qx + lx * qw + ly * qz - lz * qy
    ny = lw * qy - lx * qz + ly * qw + lz * qx
    nz = lw * qz + lx * qy - ly * qx + lz * qw
    inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    s[QUAT], s[QUAT + 1], s[QUAT + 2], s[QUAT + 3] = nw * inv, nx * inv, ny * inv, nz * inv


@njit(cache=True)
def _dcm(s: np.ndarray, c: np.ndarray) -> None:
    w, x, y, z = s[QUAT], s[QUAT + 1], s[QUAT + 2], s[QUAT + 3]
    c[0] = 1.0 - 2.0 * (y * y + z * z)
    c[1] = 2.0 * (x * y - w * z)
    c[2] = 2.0 * (x * z + w * y)
    c[3] = 2.0 * (x * y + w * z)
    c[4] = 1.0 - 2.0 * (x * x + z * z)
    c[5] = 2.0 * (y * z - w * x)
    c[6] = 2.0 * (x * z - w * y)
    c[7] = 2.0 * (y * z + w * x)
    c[8] = 1.0 - 2.0 * (x * x + y * y)


@njit(cache=True)
def _aided_run(
    s,
    dth,
    dv,
    t_ns,
    dt,
    code,
    radius,
    g,
    rate,
    ge_t,
    ge_vel,
    ge_lat,
    ge_lon,
    ge_h,
    lever,
    k1,
    k2,
    k3,
    max_hold_ns,
    dec,
    wv,
    lt,
    lnu,
    lc,
    lfh,
    lz,
    la,
    llat,
    lg,
    lv,
    laid,
    em,
    ea,
):  # pragma: no cover - compiled
    n = dth.shape[0]
    m = ge_t.shape[0]
    cmat = np.zeros(9)
    e = 0  # next epoch
    nu_e = 0.0
    nu_n = 0.0
    z_e = 0.0
    z_n = 0.0
    z_h = 0.0
    has_vu = False
    last_ns = np.int64(-(1 << 62))
    row = 0
    cnt = 0
    acc_c = np.zeros(9)
    acc_fe = 0.0
    acc_fn = 0.0
    acc_ze = 0.0
    acc_zn = 0.0
    acc_lat = 0.0
    acc_g = 0.0
    acc_aid = 0.0
    v0e = s[VEL]
    v0n = s[VEL + 1]
    # row 0: the initial state
    _dcm(s, cmat)
    lt[0] = t_ns[0] - np.int64(round(dt * 1e9))
    for i in range(9):
        lc[0, i] = cmat[i]
    llat[0] = s[LAT]
    lg[0] = gravity_scalar(code, g, s[LAT], s[HGT])
    lv[0, 0], lv[0, 1], lv[0, 2] = s[VEL], s[VEL + 1], s[VEL + 2]
    row = 1
    t_prev = lt[0]
    for k in range(n):
        vpe, vpn, _vpu = s[VEL], s[VEL + 1], s[VEL + 2]
        ins_step(
            s, dth[k, 0], dth[k, 1], dth[k, 2], dv[k, 0], dv[k, 1], dv[k, 2], dt, code, radius, g, rate, 1, 0
        )
        tk = t_ns[k]
        _dcm(s, cmat)
        # -- GNSS epochs valid inside (t_prev, tk] ------------------------------------------
        while e < m and ge_t[e] <= tk:
            if ge_t[e] > t_prev:
                frac = (ge_t[e] - t_prev) / (tk - t_prev)
                vie = vpe + frac * (s[VEL] - vpe)
                vin = vpn + frac * (s[VEL + 1] - vpn)
                # lever arm: antenna velocity − Ĉ(ω̃ × l)
                wx, wy, wz = dth[k, 0] / dt, dth[k, 1] / dt, dth[k, 2] / dt
                rx = wy * lever[2] - wz * lever[1]
                ry = wz * lever[0] - wx * lever[2]
                rz = wx * lever[1] - wy * lever[0]
                ge = ge_vel[e, 0] - (cmat[0] * rx + cmat[1] * ry + cmat[2] * rz)
                gn = ge_vel[e, 1] - (cmat[3] * rx + cmat[4] * ry + cmat[5] * rz)
                gu = ge_vel[e, 2] - (cmat[6] * rx + cmat[7] * ry + cmat[8] * rz)
                z_e = vie - ge
                z_n = vin - gn
                em[e, 0], em[e, 1] = z_e, z_n
                ea[e, 0] = (s[VEL] - vpe) / dt
                ea[e, 1] = (s[VEL + 1] - vpn) / dt
                lag = (tk - ge_t[e]) / 1e9
                rm, rn = radii_scalar(code, radius, ge_lat[e])
                s[LAT] = ge_lat[e] + gn * lag / (rm + ge_h[e])
                s[LON] = ge_lon[e] + ge * lag / ((rn + ge_h[e]) * math.cos(ge_lat[e]))
                if math.isfinite(gu):
                    has_vu = True
                    s[VEL + 2] = gu
                    s[HGT] = ge_h[e] + gu * lag
                else:
                    has_vu = False
                    z_h = s[HGT] - ge_h[e]
                last_ns = ge_t[e]
            e += 1
        aided = tk - last_ns <= max_hold_ns
        if aided:
            s[VEL] -= k1 * z_e * dt
            s[VEL + 1] -= k1 * z_n * dt
            if not has_vu:
                s[HGT] -= 1.4 * wv * z_h * dt
                s[VEL + 2] -= wv * wv * z_h * dt
            ze_ = -z_n
            zn_ = z_e
            ue = k2 * ze_ + nu_e
            un = k2 * zn_ + nu_n
            nu_e += k3 * ze_ * dt
            nu_n += k3 * zn_ * dt
            _quat_left_rotate(s, -ue * dt, -un * dt, 0.0)
        # -- logging --------------------------------------------------------------------------
        for i in range(9):
            acc_c[i] += cmat[i]
        acc_fe += (cmat[0] * dv[k, 0] + cmat[1] * dv[k, 1] + cmat[2] * dv[k, 2]) / dt
        acc_fn += (cmat[3] * dv[k, 0] + cmat[4] * dv[k, 1] + cmat[5] * dv[k, 2]) / dt
        acc_ze += z_e if aided else 0.0
        acc_zn += z_n if aided else 0.0
        acc_lat += s[LAT]
        acc_g += gravity_scalar(code, g, s[LAT], s[HGT])
        acc_aid += 1.0 if aided else 0.0
        cnt += 1
        t_prev = tk
        if cnt == dec:
            inv = 1.0 / cnt
            lt[row] = tk
            lnu[row, 0], lnu[row, 1] = nu_e, nu_n
            for i in range(9):
                lc[row, i] = acc_c[i] * inv
                acc_c[i] = 0.0
            lfh[row, 0], lfh[row, 1] = acc_fe * inv, acc_fn * inv
            lz[row, 0], lz[row, 1] = acc_ze * inv, acc_zn * inv
            tspan = (tk - lt[row - 1]) / 1e9
            la[row, 0] = (s[VEL] - v0e) / tspan
            la[row, 1] = (s[VEL + 1] - v0n) / tspan
            v0e, v0n = s[VEL], s[VEL + 1]
            llat[row] = acc_lat * inv
            lg[row] = acc_g * inv
            lv[row, 0], lv[row, 1], lv[row, 2] = s[VEL], s[VEL + 1], s[VEL + 2]
            laid[row] = acc_aid * inv > 0.999
            acc_fe = acc_fn = acc_ze = acc_zn = acc_lat = acc_g = acc_aid = 0.0
            cnt = 0
            row += 1
            if not (math.isfinite(s[VEL]) and abs(s[VEL]) < 1e4 and abs(s[VEL + 1]) < 1e4):
                return k
    return -1


@dataclass
class LoopLog:
    """The loops' log at the logging rate (row 0 = the initial state at t0).

    t_ns (L,) int64 interval ends; nu (L, 2) feedback signals ν_E, ν_N in rad/s (at the interval
    end); c_bl (L, 3, 3) mean Ĉ over the interval; f_h (L, 2) mean horizontal specific force
    (Ĉ f̃)_h, m/s²; z (L, 2) mean mismatch, m/s; accel (L, 2) INS acceleration, m/s²; lat (L,)
    rad; g (L,) m/s²; v_enu (L, 3) at the interval end; aided (L,) bool (GNSS within the hold
    time over the whole interval). Per GNSS epoch: epoch_t_ns (M,) time of validity (tag − τ̂),
    mismatch (M, 2) m = V̂ − Ṽ_G and epoch_accel (M, 2) the INS acceleration, NaN for epochs
    outside the run.
    """

    t_ns: np.ndarray
    nu: np.ndarray
    c_bl: np.ndarray
    f_h: np.ndarray
    z: np.ndarray
    accel: np.ndarray
    lat: np.ndarray
    g: np.ndarray
    v_enu: np.ndarray
    aided: np.ndarray
    epoch_t_ns: np.ndarray
    mismatch: np.ndarray
    epoch_accel: np.ndarray
    gains: Gains
    decimate: int
    dt_s: float

    @property
    def t_s(self) -> np.ndarray:
        """Seconds since t0 (row 0)."""
        return (self.t_ns - self.t_ns[0]) / NS_PER_S


def run_aided_ins(
    imu_t_ns: np.ndarray,
    dtheta: np.ndarray,
    dv: np.ndarray,
    dt_s: float,
    gnss_t_ns: np.ndarray,
    gnss_vel_enu: np.ndarray,
    gnss_lat: np.ndarray,
    gnss_lon: np.ndarray,
    gnss_h: np.ndarray,
    init: InsState,
    gains: Gains,
    *,
    earth: Earth,
    delay_s: float = 0.0,
    lever_arm_b_m: np.ndarray | None = None,
    log_rate_hz: float = 10.0,
) -> LoopLog:
    """Run the corrected INS over every IMU increment (body axes, one per ``dt_s``, ending at
    ``imu_t_ns``) with the GNSS epochs (tags ``gnss_t_ns`` on the same clock, valid epochs only)
    applied at tag − ``delay_s``. ``init`` is the state at imu_t_ns[0] − dt."""
    n = len(imu_t_ns)
    dec = round(1.0 / (log_rate_hz * dt_s))
    if dec < 1 or abs(dec * dt_s * log_rate_hz - 1.0) > 1e-6:
        raise HilnavError(f"log rate {log_rate_hz:g} Hz must divide the IMU rate {1 / dt_s:g} Hz")
    s = initial_state_vector(init, earth=earth, attitude="quaternion")
    tau_ns = round(delay_s * NS_PER_S)
    ge_t = np.ascontiguousarray(gnss_t_ns, np.int64) - np.int64(tau_ns)
    lever = np.zeros(3) if lever_arm_b_m is None else np.asarray(lever_arm_b_m, float).reshape(3)
    rows = 1 + n // dec
    lt = np.zeros(rows, np.int64)
    lnu = np.zeros((rows, 2))
    lc = np.zeros((rows, 9))
    lfh = np.zeros((rows, 2))
    lz = np.zeros((rows, 2))
    la = np.zeros((rows, 2))
    llat = np.zeros(rows)
    lg = np.zeros(rows)
    lv = np.zeros((rows, 3))
    laid = np.zeros(rows, np.bool_)
    m = len(ge_t)
    em = np.full((m, 2), np.nan)
    ea = np.full((m, 2), np.nan)
    bad = _aided_run(
        s,
        np.ascontiguousarray(dtheta, float),
        np.ascontiguousarray(dv, float),
        np.ascontiguousarray(imu_t_ns, np.int64),
        float(dt_s),
        earth.code,
        earth.radius_m,
        earth.g_mps2,
        earth.rate_radps,
        ge_t,
        np.ascontiguousarray(gnss_vel_enu, float),
        np.ascontiguousarray(gnss_lat, float),
        np.ascontiguousarray(gnss_lon, float),
        np.ascontiguousarray(gnss_h, float),
        lever,
        gains.k1,
        gains.k2,
        gains.k3,
        np.int64(MAX_HOLD_S * NS_PER_S),
        int(dec),
        VERTICAL_OMEGA,
        lt,
        lnu,
        lc,
        lfh,
        lz,
        la,
        llat,
        lg,
        lv,
        laid,
        em,
        ea,
    )
    if bad >= 0:
        raise HilnavError(
            f"the aided INS diverged at IMU frame {bad} (t = {(imu_t_ns[bad] - imu_t_ns[0]) / 1e9:.1f} s): "
            "the IMU and GNSS streams do not describe the same motion (axes, units or clock?)"
        )
    used = n // dec + 1
    return LoopLog(
        t_ns=lt[:used],
        nu=lnu[:used],
        c_bl=lc[:used].reshape(-1, 3, 3),
        f_h=lfh[:used],
        z=lz[:used],
        accel=la[:used],
        lat=llat[:used],
        g=lg[:used],
        v_enu=lv[:used],
        aided=laid[:used],
        epoch_t_ns=ge_t,
        mismatch=em,
        epoch_accel=ea,
        gains=gains,
        decimate=int(dec),
        dt_s=float(dt_s),
    )
