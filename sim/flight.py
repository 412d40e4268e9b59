"""6-DOF rigid-body flight over a flat, non-rotating Earth (method.md §1.3), numba-compiled.

State x (18): r^L (E, N, Up from the runway origin, m), V^L (m/s), C_B^L (9, row-major),
ω (body rate relative to L in B, rad/s). Equations:

    dr/dt = V,   m dV/dt = C_B^L (F_aero + T + R_gear)^B + m (0, 0, −g),
    dC/dt = C [ω×] (Poisson),   J dω/dt = M^B − ω × J ω,

with V_TAS = V − W entering α = atan2(−v_Z, v_Y), β = asin(v_X/V) (v = C_L^B V_TAS).
Aero: the linear-derivative model of sim/aircraft.py (usual p/q/r derivatives, mapped
p = ω_YB, q = ω_XB, r = −ω_ZB; M^B = (M, L, −N)); lift ⟂ V_TAS in the symmetry plane,
drag along −V_TAS, side force along e_S (method.md). The α̇ terms are exact: α̇ depends on
the lift, which depends on α̇; the linear loop is solved in closed form,
α̇ = α̇₀/(1 + q̄S(c̄/2V)C_L^α̇/(m V_c)), α̇₀ the kinematic α̇ from all other forces (the wind is
held over a control step, so dW/dt does not enter). Thrust along +Y_B through the CG:
T = δT·lapse(σ)·min(T_static, η(V)·P_max/V), lapse = (σ − 0.12)/0.88. Gear: each wheel a
vertical spring-damper at its contact point (compression below the runway plane z = 0; the
damper fades in over the first DAMP_RAMP_M = 1 cm, so the force is continuous at touch), with
rolling/brake friction along the wheel's heading and side friction across it, both saturating
above ``friction_speed_mps``; the nose wheel steers with the rudder. The contact points are
generic: the C172 has a fourth, the tail skid (no brake, no steering).

Issue 4 (a parked C172 flipped over in a 5 m/s breeze), causes and fixes:

- Tail-first flow. With a tailwind on the ground α = atan2(−v_Z, v_Y) sits near ±180° and
  jumps sign with every gust; the linear terms then gave C_m^α·α ≈ ±5.6 (≈ 4.4 kN·m at 8 m/s,
  more than the 3.7 kN·m that lifts the nose wheel). The α terms of lift and pitch now use an
  effective α: α itself for |α| ≤ α_lin (``aero.alpha_linear_max_deg``, 20°; in-flight results
  unchanged), ±α_lin beyond, and in tail-first flow (|α| > 180° − α_lin) the mirror
  sign(α)(180° − |α|) — bounded, continuous, 2π-periodic. It is faded by cos²β = V_c²/V²
  (α is undefined in a sideways flow: a crosswind threw the nose down by 5°), the control
  surfaces work reversed in tail-first flow (factor cos α/cos α_lin clipped to [−1, 1]), and
  the α̇ terms apply inside the linear range only.
- No static friction. Friction saturating with slip speed is viscous near rest, so any
  steady side load made a braked aircraft creep (it turned 90° into a 10 m/s crosswind in
  10 min). Each contact point now also has an anchor on the runway, tied to it by a
  horizontal tyre spring/damper (``gear.tyre_stiffness_n_per_m`` / ``tyre_damping_n_s_per_m``)
  whose force is capped by the same friction limits; the anchor is set on touching, dragged
  along when the cap is reached, and blended in below V_STICK·``friction_speed_mps`` of wheel
  speed (the sliding model alone above it). Anchors are held over a step like the controls and
  moved after it (:func:`update_anchors`); they live in the run's control vector after the
  five controls (a 5-element vector, as trim and the linearisations use, has none).
- No tail contact: a tail skid was added to sim/data/aircraft/c172p.toml.

Checked and not a cause: the gear modes (:func:`gear_modes`: heave 1.9 Hz ζ 0.63, pitch 0.66 Hz
ζ 0.77, roll 1.26 Hz ζ 0.26 with brakes on: the nose gear is not under-damped); the Dryden
scales at ~1 m (sim.wind already floors the height at 10 ft).

Integration: RK4 (default), RK2 (midpoint) or Euler at the internal rate, dt = 1/rate_hz s; the
stored samples must fall on whole ns (store_every/rate_hz; the render stores every step, so its
rate must divide 10⁹ ns; 600 Hz works stored every 3rd or 6th step). After every step C is
re-orthonormalised once with C ← C (3I − CᵀC)/2 (applied every step the drift it removes is
~1e-16, so one pass leaves ‖CᵀC − I‖ at rounding level). The controls and the wind are computed
at the control steps (every ctrl_every internal steps, 10 ms) and held until the next
(zero-order hold), so the forces jump only there and at gear contact — the breaks the ideal
sensors integrate by parts across (sim.ideal_sensors.imu_increments); the Dryden filters are
discretised exactly for the 10 ms step. (A wind stepped at every internal step put its jumps
inside the sensors' stencils, and drawing and filtering it cost 15 % of a 400 Hz flight.) Air
density: the ISA is evaluated exactly at every control step (k ≡ 0 mod ctrl_every; z_c, ρ_c, a₁
= d ln ρ/dh, a₂ = d² ln ρ/dh² there); at the other steps ρ = ρ_c·(1 + a₁Δ + (a₁² + a₂)Δ²/2), Δ
= z − z_c (relative error ≈ (a₁³ + 3a₁a₂)Δ³/6 ≈ 3e-13·(Δ/1 m)³: < 1e-16 for the 5 cm a 5 m/s
climb covers in a 10 ms control step), and the RK stages follow the stage altitude to first
order, ρ·(1 + a·δz) with a = a₁ + a₂Δ. ``FlightRun(..., exact_density=True)`` evaluates the ISA
every step instead (tests bound the difference).

Resumable: :class:`FlightRun` carries every state between calls (rigid body, autopilot,
pilot, wind filters and random streams, the ISA expansion point), so a flight rendered in
pieces is bit-identical to one :func:`simulate_flight` call.

Output contract (Trajectory at the internal rate, or every ``store_every`` steps): sample k
holds the state x_k and, for acc_enu_mps2, the state derivative f(x_k, u_k, W_k) — i.e. the
first RK stage of step k (the analytic dV/dt of the force model, not a finite difference);
omega_bl_b is the state ω_k. c_bl and vel are the integrals of ω and acc under the same
integrator (with the stage derivatives in between). ``extra``: alpha_rad, beta_rad, tas_mps,
ias_mps (CAS), alpha_dot_rps, throttle, elevator_rad, aileron_rad, rudder_rad, brake,
on_ground (0/1), phase (index into the schedule), wind_enu_mps (N, 3), alt_msl_m.
The pilot and autopilot run at ``control_rate_hz`` (100 Hz): controls are held between updates.

Numba cache caveat: ``_run`` compiles in the njit functions and ``P_*``/``PF_*``/``Q_*``
constants of sim.aircraft, sim.autopilot, sim.pilot, sim.wind, sim.atmosphere and nav.fast_atan, but numba's
on-disk cache is invalidated only when THIS file changes. After editing kernel code or slot
constants in those modules, delete ``sim/__pycache__/flight.*.nbi|nbc`` (or touch this file).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.optimize import least_squares

from nav.constants import G0, NS_PER_S
from nav.exceptions import HilnavError
from nav.fast_atan import atan2_fast
from nav.frames import dcm_to_euler, euler_to_dcm
from sim.aircraft import (
    MAX_WHEELS,
    P_ALPHA_LIN,
    P_B,
    P_C,
    P_CD0,
    P_CDB,
    P_CDDE,
    P_CDK,
    P_CL0,
    P_CLA,
    P_CLAD,
    P_CLDE,
    P_CLMAX,
    P_CLMIN,
    P_CLQ,
    P_CM0,
    P_CMA,
    P_CMAD,
    P_CMDE,
    P_CMQ,
    P_CNB,
    P_CNDA,
    P_CNDR,
    P_CNP,
    P_CNR,
    P_CRB,
    P_CRDA,
    P_CRDR,
    P_CRP,
    P_CRR,
    P_CYB,
    P_CYDR,
    P_CYP,
    P_CYR,
    P_DR_MAX,
    P_ETA,
    P_ETA_V,
    P_GEAR_REACH,
    P_JX,
    P_JY,
    P_JYZ,
    P_JZ,
    P_MASS,
    P_MU_BRAKE,
    P_MU_ROLL,
    P_MU_SIDE,
    P_MU_V0,
    P_NETA,
    P_NWHEELS,
    P_PMAX,
    P_S,
    P_SEC_ALPHA_LIN,
    P_STEER_MAX,
    P_TSTATIC,
    P_TYRE_C,
    P_TYRE_K,
    P_WHEEL0,
    WHEEL_STRIDE,
    Aircraft,
)
from sim.atmosphere import (
    GAMMA_AIR,
    R_AIR,
    RHO0_KGM3,
    cas_scalar,
    dln_density_dh2_scalar,
    dln_density_dh_scalar,
    isa_scalar,
    isa_temperature_scalar,
    tas_from_cas,
)
from sim.autopilot import (
    AP_CRASH,
    AP_DONE,
    AP_ENTRY,
    AP_FX,
    AP_HDG,
    AP_K0,
    AP_PHASE,
    AP_U,
    N_AP,
    AutopilotGains,
    autopilot_step,
    euler_and_rates,
    wrap_pi,
)
from sim.pilot import (
    MAX_CONDITIONS,
    N_PF,
    N_Q,
    Q_AGL,
    Q_ALT,
    Q_BANK,
    Q_GROUND,
    Q_GS,
    Q_HDG_ERR,
    Q_IAS,
    Q_PITCH,
    Q_T,
    Q_TPHASE,
    Q_VS,
    compile_schedule,
)
from sim.trajectory import Trajectory
from sim.wind import N_NORMALS, WindModel, WindNoise, wind_init, wind_step

INTEGRATORS = {"euler": 0, "rk2": 1, "rk4": 2}
N_STATE = 18
(X_THR, X_DE, X_DA, X_DR, X_BRAKE) = range(5)
#: the run's control vector continues with the static-friction anchors, 3 slots per wheel
#: (E, N of the anchor in m, set flag); a 5-element control vector means no anchors
X_ANC0 = 5
N_U = X_ANC0 + 3 * MAX_WHEELS
V_STICK = 2.0  #: static friction fades out between rest and V_STICK·friction_speed_mps
# aux outputs of the derivative
(A_ALPHA, A_BETA, A_TAS, A_GROUND, A_ALPHADOT) = range(5)
N_AUX = 5
# run state carried between steps besides x, ap, u and the wind: the last exact ISA evaluation
(R_RHO, R_A1, R_A2, R_Z) = range(4)
N_RS = 4
EXTRA_NAMES = (
    "alpha_rad",
    "beta_rad",
    "tas_mps",
    "ias_mps",
    "alpha_dot_rps",
    "throttle",
    "elevator_rad",
    "aileron_rad",
    "rudder_rad",
    "brake",
    "on_ground",
    "phase",
    "alt_msl_m",
)
N_EX = len(EXTRA_NAMES)
V_AERO_MIN = 0.1  #: below this airspeed (m/s) aerodynamic forces are zero
CHUNK = 1 << 16
#: the gear damper fades in over this compression (m): a full damper force at first touch would
#: jump from 0 to c·v_sink (≈ 4 kN at 1 m/s), inside the integrator's and the sensors' stencils
#: (the ideal closure's largest single error at 400 Hz); ≪ the static compressions (≈ 5.5 cm),
#: so the gear modes at rest are unchanged
DAMP_RAMP_M = 0.01
CRASH_FRACTION = 0.25  #: CG below this fraction of its gear height = the airframe hit the ground


@njit(cache=True, error_model="numpy", inline="always")
def _thrust(p: np.ndarray, thr: float, v: float, rho: float) -> float:
    if thr <= 0.0:
        return 0.0
    n = int(p[P_NETA])
    if v <= p[P_ETA_V]:
        eta = p[P_ETA]
    elif v >= p[P_ETA_V + n - 1]:
        eta = p[P_ETA + n - 1]
    else:
        i = 0
        while p[P_ETA_V + i + 1] < v:
            i += 1
        f = (v - p[P_ETA_V + i]) / (p[P_ETA_V + i + 1] - p[P_ETA_V + i])
        eta = p[P_ETA + i] + f * (p[P_ETA + i + 1] - p[P_ETA + i])
    lapse = max((rho / RHO0_KGM3 - 0.12) / 0.88, 0.0)
    return thr * lapse * min(p[P_TSTATIC], eta * p[P_PMAX] / max(v, 1.0))


@njit(cache=True, error_model="numpy", inline="always")
def _normal_force(k: float, c: float, d: float, vz: float) -> float:
    """Wheel normal force, N: spring k·d plus damper −c·v_z faded in over the first DAMP_RAMP_M
    of compression d > 0 (m; v_z the contact point's vertical speed, m/s), never pulling."""
    return max(k * d - c * vz * min(d * (1.0 / DAMP_RAMP_M), 1.0), 0.0)


@njit(cache=True, error_model="numpy", inline="always")
def _wheel_heading(
    p: np.ndarray, o: int, u: np.ndarray, c00: float, c01: float, c10: float, c11: float
) -> tuple[float, float]:
    """Unit (E, N) direction a wheel rolls in: body +Y, turned by the rudder's nose-wheel
    steering if the wheel steers, projected on the runway plane (north when it points straight
    up or down)."""
    if p[o + 5] > 0.5:
        s = u[X_DR] / p[P_DR_MAX] * p[P_STEER_MAX]
        dbx, dby = -math.sin(s), math.cos(s)
    else:
        dbx, dby = 0.0, 1.0
    dlx = c00 * dbx + c01 * dby
    dly = c10 * dbx + c11 * dby
    hn = math.sqrt(dlx * dlx + dly * dly)
    if hn < 1e-9:
        return 0.0, 1.0
    return dlx / hn, dly / hn


@njit(cache=True, error_model="numpy", inline="always")
def _rolling_mu(p: np.ndarray, o: int, u: np.ndarray) -> float:
    """Friction coefficient along a wheel's heading: rolling, plus braking if the wheel brakes."""
    return p[P_MU_ROLL] + (p[P_MU_BRAKE] * u[X_BRAKE] if p[o + 6] > 0.5 else 0.0)


@njit(cache=True, error_model="numpy")
def _sat(x: float) -> float:
    return x / math.sqrt(1.0 + x * x)


@njit(cache=True, error_model="numpy", fastmath=True)
def deriv(
    x: np.ndarray, u: np.ndarray, w: np.ndarray, rho: float, p: np.ndarray, dx: np.ndarray, aux: np.ndarray
) -> None:
    """dx = f(x, u, W) (see module docstring); aux = (α, β, V_TAS, on-ground, α̇)."""
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = x[6], x[7], x[8], x[9], x[10], x[11], x[12], x[13], x[14]
    wx, wy, wz = x[15], x[16], x[17]
    vx, vy, vz = x[3] - w[0], x[4] - w[1], x[5] - w[2]
    bx = c00 * vx + c10 * vy + c20 * vz
    by = c01 * vx + c11 * vy + c21 * vz
    bz = c02 * vx + c12 * vy + c22 * vz
    v2 = bx * bx + by * by + bz * bz
    v = math.sqrt(v2)
    m = p[P_MASS]
    fx, fy, fz = 0.0, _thrust(p, u[X_THR], v, rho), 0.0
    mx, my, mz = 0.0, 0.0, 0.0
    alpha, beta, kad, vc, sa, ca, qsc2v, fad = 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0
    de, da, dr = u[X_DE], u[X_DA], u[X_DR]
    if v > V_AERO_MIN:
        vc = math.sqrt(by * by + bz * bz)
        if vc > 1e-9:
            ivc = 1.0 / vc
            sa, ca = -bz * ivc, by * ivc
        alpha = atan2_fast(-bz, by)  # libm's atan2 cost ~20 % of an RK4 step (nav.fast_atan)
        beta = atan2_fast(bx, vc)  # = asin(v_X/V)
        # effective α of the linear derivatives: α itself up to α_lin, held at ±α_lin, and in
        # reversed flow (|α| > π − α_lin) mirrored, sign(α)(π − |α|): bounded by α_lin,
        # 2π-periodic and continuous (raw α jumps ±π → ∓π with a tailwind on the ground)
        alin = p[P_ALPHA_LIN]
        aabs = abs(alpha)
        if aabs <= alin:
            ae, fad = alpha, 1.0
        elif aabs <= math.pi - alin:
            ae, fad = math.copysign(alin, alpha), 0.0
        else:
            ae, fad = math.copysign(math.pi - aabs, alpha), 0.0
        # α is undefined in a sideways flow (V_c → 0): its terms fade with cos²β = V_c²/V²;
        # control surfaces work reversed in tail-first flow: factor cos α/cos α_lin in [−1, 1]
        iv = 1.0 / v
        ae *= (by * by + bz * bz) / v2
        if aabs > alin:  # (inside the linear range the factor is 1)
            fsurf = min(max(ca * p[P_SEC_ALPHA_LIN], -1.0), 1.0) if vc > 1e-9 else 0.0
            de, da, dr = de * fsurf, da * fsurf, dr * fsurf
        sb, cb = bx * iv, vc * iv
        qs = 0.5 * rho * v2 * p[P_S]
        qsc2v = 0.25 * rho * v * p[P_S] * p[P_C]  # q̄S·c̄/(2V)
        qsb2v = 0.25 * rho * v * p[P_S] * p[P_B]  # q̄S·b/(2V)
        pr, qr, rr = wy, wx, -wz
        cl = min(max(p[P_CL0] + p[P_CLA] * ae + p[P_CLDE] * de, p[P_CLMIN]), p[P_CLMAX])
        lift = qs * cl + qsc2v * p[P_CLQ] * qr
        drag = qs * (p[P_CD0] + p[P_CDK] * cl * cl + p[P_CDDE] * abs(u[X_DE]) + p[P_CDB] * abs(beta))
        side = qs * (p[P_CYB] * beta + p[P_CYDR] * dr) + qsb2v * (p[P_CYP] * pr + p[P_CYR] * rr)
        l_roll = qs * p[P_B] * (p[P_CRB] * beta + p[P_CRDA] * da + p[P_CRDR] * dr) + qsb2v * p[P_B] * (
            p[P_CRP] * pr + p[P_CRR] * rr
        )
        m_pitch = qs * p[P_C] * (p[P_CM0] + p[P_CMA] * ae + p[P_CMDE] * de) + qsc2v * p[P_C] * p[P_CMQ] * qr
        n_yaw = qs * p[P_B] * (p[P_CNB] * beta + p[P_CNDA] * da + p[P_CNDR] * dr) + qsb2v * p[P_B] * (
            p[P_CNP] * pr + p[P_CNR] * rr
        )
        dv = drag * iv
        fx += -dv * bx + side * cb
        fy += -dv * by + lift * sa - side * ca * sb
        fz += -dv * bz + lift * ca + side * sa * sb
        mx += m_pitch
        my += l_roll
        mz -= n_yaw
        kad = qsc2v * p[P_CLAD] * fad
    # ---- landing gear ----
    ground = 0.0
    nw = int(p[P_NWHEELS]) if x[2] < p[P_GEAR_REACH] else 0  # CG higher than any wheel reaches
    for i in range(nw):
        o = P_WHEEL0 + i * WHEEL_STRIDE
        px, py, pz = p[o], p[o + 1], p[o + 2]
        zw = x[2] + c20 * px + c21 * py + c22 * pz
        if zw >= 0.0:
            continue
        ground = 1.0
        ox, oy, oz = wy * pz - wz * py, wz * px - wx * pz, wx * py - wy * px
        vwx = x[3] + c00 * ox + c01 * oy + c02 * oz
        vwy = x[4] + c10 * ox + c11 * oy + c12 * oz
        vwz = x[5] + c20 * ox + c21 * oy + c22 * oz
        nrm = _normal_force(p[o + 3], p[o + 4], -zw, vwz)
        dlx, dly = _wheel_heading(p, o, u, c00, c01, c10, c11)
        latx, laty = dly, -dlx
        vr = vwx * dlx + vwy * dly
        vl = vwx * latx + vwy * laty
        mu = _rolling_mu(p, o, u)
        fr = -mu * nrm * _sat(vr / p[P_MU_V0])
        fl = -p[P_MU_SIDE] * nrm * _sat(vl / p[P_MU_V0])
        ia = X_ANC0 + 3 * i
        if u.shape[0] > ia + 2 and u[ia + 2] > 0.5:
            # static friction: tyre spring/damper to the anchor, capped by the friction limits,
            # blended in below V_STICK·v0 of wheel speed (above it: the sliding model alone)
            sw = 1.0 - math.sqrt(vwx * vwx + vwy * vwy) / (V_STICK * p[P_MU_V0])
            if sw > 0.0:
                ex = x[0] + c00 * px + c01 * py + c02 * pz - u[ia]
                ey = x[1] + c10 * px + c11 * py + c12 * pz - u[ia + 1]
                kt, ct = p[P_TYRE_K], p[P_TYRE_C]
                lr, ll = mu * nrm, p[P_MU_SIDE] * nrm
                sr = min(max(-(kt * (ex * dlx + ey * dly) + ct * vr), -lr), lr)
                sl = min(max(-(kt * (ex * latx + ey * laty) + ct * vl), -ll), ll)
                fr += sw * (sr - fr)
                fl += sw * (sl - fl)
        gx, gy, gz = fr * dlx + fl * latx, fr * dly + fl * laty, nrm
        gbx = c00 * gx + c10 * gy + c20 * gz
        gby = c01 * gx + c11 * gy + c21 * gz
        gbz = c02 * gx + c12 * gy + c22 * gz
        fx += gbx
        fy += gby
        fz += gbz
        mx += py * gbz - pz * gby
        my += pz * gbx - px * gbz
        mz += px * gby - py * gbx
    im = 1.0 / m
    ax = (c00 * fx + c01 * fy + c02 * fz) * im
    ay = (c10 * fx + c11 * fy + c12 * fz) * im
    az = (c20 * fx + c21 * fy + c22 * fz) * im - G0
    alphadot = 0.0
    if vc > 1e-6:
        dby = c01 * ax + c11 * ay + c21 * az - (wz * bx - wx * bz)
        dbz = c02 * ax + c12 * ay + c22 * az - (wx * by - wy * bx)
        # α̇ = α̇₀/(1 + kad/(m V_c)), α̇₀ = (−v̇_Z v_Y + v_Z v̇_Y)/V_c², in one division
        alphadot = (-dbz * by + bz * dby) / (vc * vc + kad * vc * im)
        dl = kad * alphadot * im
        ax += (c01 * sa + c02 * ca) * dl
        ay += (c11 * sa + c12 * ca) * dl
        az += (c21 * sa + c22 * ca) * dl
        mx += qsc2v * p[P_C] * p[P_CMAD] * alphadot * fad
    jx, jy, jz, jyz = p[P_JX], p[P_JY], p[P_JZ], p[P_JYZ]
    hx, hy, hz = jx * wx, jy * wy + jyz * wz, jyz * wy + jz * wz
    tx = mx - (wy * hz - wz * hy)
    ty = my - (wz * hx - wx * hz)
    tz = mz - (wx * hy - wy * hx)
    det = jy * jz - jyz * jyz
    dx[0], dx[1], dx[2] = x[3], x[4], x[5]
    dx[3], dx[4], dx[5] = ax, ay, az
    dx[6], dx[7], dx[8] = c01 * wz - c02 * wy, -c00 * wz + c02 * wx, c00 * wy - c01 * wx
    dx[9], dx[10], dx[11] = c11 * wz - c12 * wy, -c10 * wz + c12 * wx, c10 * wy - c11 * wx
    dx[12], dx[13], dx[14] = c21 * wz - c22 * wy, -c20 * wz + c22 * wx, c20 * wy - c21 * wx
    idet = 1.0 / det
    dx[15] = tx / jx
    dx[16] = (jz * ty - jyz * tz) * idet
    dx[17] = (jy * tz - jyz * ty) * idet
    aux[A_ALPHA], aux[A_BETA], aux[A_TAS], aux[A_GROUND], aux[A_ALPHADOT] = alpha, beta, v, ground, alphadot


#: the same function, inlined (numba IR) into the RK stages: a call with seven array
#: arguments costs ~20 % of a stage
_deriv_inline = njit(cache=True, error_model="numpy", fastmath=True, inline="always")(deriv.py_func)


@njit(cache=True, error_model="numpy", fastmath=True, inline="always")
def orthonormalize_state(x: np.ndarray) -> None:
    """C ← C (3I − CᵀC)/2 on x[6:15] in place (once: applied every step, the residual is ~1 ulp)."""
    for _ in range(1):
        c = x[6:15]
        s00 = c[0] * c[0] + c[3] * c[3] + c[6] * c[6]
        s11 = c[1] * c[1] + c[4] * c[4] + c[7] * c[7]
        s22 = c[2] * c[2] + c[5] * c[5] + c[8] * c[8]
        s01 = c[0] * c[1] + c[3] * c[4] + c[6] * c[7]
        s02 = c[0] * c[2] + c[3] * c[5] + c[6] * c[8]
        s12 = c[1] * c[2] + c[4] * c[5] + c[7] * c[8]
        m00, m11, m22 = 1.5 - 0.5 * s00, 1.5 - 0.5 * s11, 1.5 - 0.5 * s22
        m01, m02, m12 = -0.5 * s01, -0.5 * s02, -0.5 * s12
        for r in range(3):
            a0, a1, a2 = c[3 * r], c[3 * r + 1], c[3 * r + 2]
            c[3 * r] = a0 * m00 + a1 * m01 + a2 * m02
            c[3 * r + 1] = a0 * m01 + a1 * m11 + a2 * m12
            c[3 * r + 2] = a0 * m02 + a1 * m12 + a2 * m22


@njit(cache=True, error_model="numpy", fastmath=True, inline="always")
def _step(
    x: np.ndarray,
    k1: np.ndarray,
    u: np.ndarray,
    w: np.ndarray,
    rho: float,
    p: np.ndarray,
    dt: float,
    integ: int,
    krho: float,
    xt: np.ndarray,
    k2: np.ndarray,
    k3: np.ndarray,
    aux: np.ndarray,
) -> None:
    """Advance x by dt given k1 = f(x) (integ 0 Euler, 1 RK2 midpoint, 2 RK4), then orthonormalise.

    The density at a stage is ρ·(1 + krho·Δz), krho = d ln ρ/dh at the step start (so the
    step stays high-order in altitude without an ISA power law per stage). k2, k3: scratch
    (RK4 keeps k1 + 2k2 + 2k3 in k2 and k4 in k3)."""
    n = N_STATE
    if integ == 0:
        for i in range(n):
            x[i] += dt * k1[i]
    else:
        # stage 2 (midpoint), shared by RK2 and RK4; three inlined copies of deriv in all
        for i in range(n):
            xt[i] = x[i] + 0.5 * dt * k1[i]
        _deriv_inline(xt, u, w, rho * (1.0 + krho * (xt[2] - x[2])), p, k2, aux)
        if integ == 1:
            for i in range(n):
                x[i] += dt * k2[i]
        else:
            for i in range(n):
                xt[i] = x[i] + 0.5 * dt * k2[i]
            _deriv_inline(xt, u, w, rho * (1.0 + krho * (xt[2] - x[2])), p, k3, aux)
            for i in range(n):
                xt[i] = x[i] + dt * k3[i]
                k2[i] = k1[i] + 2.0 * k2[i] + 2.0 * k3[i]
            _deriv_inline(xt, u, w, rho * (1.0 + krho * (xt[2] - x[2])), p, k3, aux)  # k4
            h6 = dt / 6.0
            for i in range(n):
                x[i] += h6 * (k2[i] + k3[i])
    orthonormalize_state(x)


@njit(cache=True, error_model="numpy")
def update_anchors(x: np.ndarray, u: np.ndarray, p: np.ndarray) -> None:
    """Move the static-friction anchors u[X_ANC0:] (per wheel E, N m and a set flag) after a
    step: cleared off the ground, set at the contact point on touching, and otherwise dragged
    along so that the tyre spring never stretches beyond its friction limit (μN/k per axis)."""
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = x[6], x[7], x[8], x[9], x[10], x[11], x[12], x[13], x[14]
    wx, wy, wz = x[15], x[16], x[17]
    airborne = x[2] >= p[P_GEAR_REACH]  # no wheel can touch: clear the flags only
    for i in range(int(p[P_NWHEELS])):
        o = P_WHEEL0 + i * WHEEL_STRIDE
        ia = X_ANC0 + 3 * i
        if airborne:
            u[ia + 2] = 0.0
            continue
        px, py, pz = p[o], p[o + 1], p[o + 2]
        zw = x[2] + c20 * px + c21 * py + c22 * pz
        if zw >= 0.0:
            u[ia], u[ia + 1], u[ia + 2] = 0.0, 0.0, 0.0
            continue
        cx = x[0] + c00 * px + c01 * py + c02 * pz
        cy = x[1] + c10 * px + c11 * py + c12 * pz
        if u[ia + 2] < 0.5:
            u[ia], u[ia + 1], u[ia + 2] = cx, cy, 1.0
            continue
        vwz = x[5] + c20 * (wy * pz - wz * py) + c21 * (wz * px - wx * pz) + c22 * (wx * py - wy * px)
        nrm = _normal_force(p[o + 3], p[o + 4], -zw, vwz)
        dlx, dly = _wheel_heading(p, o, u, c00, c01, c10, c11)
        latx, laty = dly, -dlx
        mu = _rolling_mu(p, o, u)
        kt = p[P_TYRE_K]
        lr, ll = mu * nrm / kt, p[P_MU_SIDE] * nrm / kt
        ex, ey = cx - u[ia], cy - u[ia + 1]
        er = min(max(ex * dlx + ey * dly, -lr), lr)
        el = min(max(ex * latx + ey * laty, -ll), ll)
        u[ia] = cx - (er * dlx + el * latx)
        u[ia + 1] = cy - (er * dly + el * laty)


@njit(cache=True, error_model="numpy")
def _beta_ground(x: np.ndarray, w: np.ndarray, tas: float, p: np.ndarray) -> tuple[float, float, float]:
    """Sideslip β (rad), on-ground flag (any wheel below the runway plane) and the height of
    the lowest wheel above the runway plane (m) at state x."""
    bx = x[6] * (x[3] - w[0]) + x[9] * (x[4] - w[1]) + x[12] * (x[5] - w[2])
    beta = math.asin(min(max(bx / tas, -1.0), 1.0)) if tas > V_AERO_MIN else 0.0
    zmin = 1e300
    for i in range(int(p[P_NWHEELS])):
        o = P_WHEEL0 + i * WHEEL_STRIDE
        zmin = min(zmin, x[2] + x[12] * p[o] + x[13] * p[o + 1] + x[14] * p[o + 2])
    return beta, 1.0 if zmin < 0.0 else 0.0, zmin


@njit(cache=True, error_model="numpy")
def _run(
    x: np.ndarray,
    ap: np.ndarray,
    wcur: np.ndarray,
    ws: np.ndarray,
    rs: np.ndarray,
    k_start: int,
    n_visits: int,
    i_base: int,
    store_every: int,
    dt: float,
    integ: int,
    h0: float,
    p: np.ndarray,
    pf: np.ndarray,
    cq: np.ndarray,
    cop: np.ndarray,
    cv: np.ndarray,
    g: np.ndarray,
    wp: np.ndarray,
    use_wind: bool,
    eta: np.ndarray,
    o_pos: np.ndarray,
    o_vel: np.ndarray,
    o_acc: np.ndarray,
    o_c: np.ndarray,
    o_w: np.ndarray,
    o_ex: np.ndarray,
    o_wind: np.ndarray,
    fixed_u: bool,
    u: np.ndarray,
    ctrl_every: int,
    crash_h: float,
    exact_rho: bool,
) -> int:
    """Visit steps k_start … k_start+n_visits−1: store each k ≡ 0 (mod store_every) at output
    row k//store_every − i_base, then step. Returns visits done (fewer when the flight ends).

    Every ``ctrl_every`` steps (k ≡ 0): the ISA is evaluated exactly (rs = ρ, d ln ρ/dh,
    d² ln ρ/dh², z there) and the pilot and autopilot run (controls held in between).
    In between, ρ follows z to second order in ln ρ (see module docstring) — or, with
    ``exact_rho``, the ISA is evaluated at every step (the reference for tests)."""
    k1, k2, k3 = np.empty(N_STATE), np.empty(N_STATE), np.empty(N_STATE)
    xt, aux, q = np.empty(N_STATE), np.empty(N_AUX), np.empty(N_Q)
    n_ph = pf.shape[0]
    kc = k_start % ctrl_every
    ks = k_start % store_every
    ie = 0  # next row of eta: one per control step
    for j in range(n_visits):
        k = k_start + j
        h = h0 + x[2]
        ctrl = kc == 0
        store = ks == 0
        pr, a = 0.0, 1.0
        if ctrl or exact_rho:
            _, pr, rho, a = isa_scalar(h)
            rs[R_RHO], rs[R_Z] = rho, x[2]
            rs[R_A1], rs[R_A2] = dln_density_dh_scalar(h), dln_density_dh2_scalar(h)
            krho = rs[R_A1]
        else:
            dz = x[2] - rs[R_Z]
            a1 = rs[R_A1]
            rho = rs[R_RHO] * (1.0 + dz * (a1 + 0.5 * (a1 * a1 + rs[R_A2]) * dz))
            krho = a1 + rs[R_A2] * dz
            if store:  # for the stored IAS: p = ρ R T from the expanded ρ (two power laws saved)
                t_k = isa_temperature_scalar(h)
                pr, a = rho * R_AIR * t_k, math.sqrt(GAMMA_AIR * R_AIR * t_k)
        if use_wind and ctrl:  # held over the control step, like the controls (one break set)
            vx, vy, vz = x[3] - wcur[0], x[4] - wcur[1], x[5] - wcur[2]
            wind_step(wp, ws, math.sqrt(vx * vx + vy * vy + vz * vz), x[2], dt * ctrl_every, eta[ie], wcur)
            ie += 1
        vx, vy, vz = x[3] - wcur[0], x[4] - wcur[1], x[5] - wcur[2]
        tas = math.sqrt(vx * vx + vy * vy + vz * vz)
        ctrl_ap = ctrl and not fixed_u
        ias = cas_scalar(tas, pr, a) if (store or ctrl_ap) else 0.0
        if ctrl_ap:
            beta, ground, gear_agl = _beta_ground(x, wcur, tas, p)
            ph = int(ap[AP_PHASE])
            psi, theta, gam, _, _ = euler_and_rates(x)
            q[Q_TPHASE] = (k - ap[AP_K0]) * dt
            q[Q_T] = k * dt
            q[Q_IAS], q[Q_ALT], q[Q_AGL], q[Q_VS] = ias, h, gear_agl, x[5]
            q[Q_HDG_ERR] = abs(wrap_pi(ap[AP_HDG] - psi))
            q[Q_GROUND] = ground
            q[Q_GS] = math.sqrt(x[3] * x[3] + x[4] * x[4])
            q[Q_PITCH], q[Q_BANK] = theta, gam
            fired = False
            for c in range(MAX_CONDITIONS):
                qi = cq[ph, c]
                if qi < 0:
                    continue
                if (cop[ph, c] == 0 and q[qi] >= cv[ph, c]) or (cop[ph, c] == 1 and q[qi] <= cv[ph, c]):
                    fired = True
            if fired:
                if ph + 1 < n_ph:
                    ap[AP_PHASE] = ph + 1
                    ap[AP_K0] = k
                    ap[AP_ENTRY] = 1.0
                else:
                    ap[AP_DONE] = 1.0
            autopilot_step(x, ias, beta, h, gear_agl, pf[int(ap[AP_PHASE])], g, p, ap, dt * ctrl_every, u)
        _deriv_inline(x, u, wcur, rho, p, k1, aux)
        # lateral specific force f_X^B (m/s²) for the autopilot's turn coordinator (next step)
        ap[AP_FX] = x[6] * k1[3] + x[9] * k1[4] + x[12] * (k1[5] + G0)
        if store:
            i = k // store_every - i_base
            o_pos[i, 0], o_pos[i, 1], o_pos[i, 2] = x[0], x[1], x[2]
            o_vel[i, 0], o_vel[i, 1], o_vel[i, 2] = x[3], x[4], x[5]
            o_acc[i, 0], o_acc[i, 1], o_acc[i, 2] = k1[3], k1[4], k1[5]
            for r in range(3):
                for cc in range(3):
                    o_c[i, r, cc] = x[6 + 3 * r + cc]
            o_w[i, 0], o_w[i, 1], o_w[i, 2] = x[15], x[16], x[17]
            o_ex[0, i], o_ex[1, i], o_ex[2, i] = aux[A_ALPHA], aux[A_BETA], aux[A_TAS]
            o_ex[3, i], o_ex[4, i] = ias, aux[A_ALPHADOT]
            for cc in range(5):
                o_ex[5 + cc, i] = u[cc]
            o_ex[10, i], o_ex[11, i], o_ex[12, i] = aux[A_GROUND], ap[AP_PHASE], h
            o_wind[i, 0], o_wind[i, 1], o_wind[i, 2] = wcur[0], wcur[1], wcur[2]
        if x[2] < crash_h:
            ap[AP_CRASH] = 1.0
        if ap[AP_DONE] > 0.5 or ap[AP_CRASH] > 0.5:
            return j + 1
        _step(x, k1, u, wcur, rho, p, dt, integ, krho, xt, k2, k3, aux)
        update_anchors(x, u, p)
        kc += 1
        if kc == ctrl_every:
            kc = 0
        ks += 1
        if ks == store_every:
            ks = 0
    return n_visits


# --------------------------------------------------------------------------------------------
# Python API
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class InitialState:
    """Initial state: r^L (m, from the runway origin), V^L (m/s), C_B^L, ω (rad/s), controls.

    controls = (throttle 0…1, δE, δA, δR rad, brake 0…1): the commands the autopilot starts
    from (bumpless), or the fixed controls of an open-loop run.
    """

    pos_enu_m: tuple[float, float, float]
    vel_enu_mps: tuple[float, float, float]
    c_bl: np.ndarray
    omega_bl_b: tuple[float, float, float] = (0.0, 0.0, 0.0)
    controls: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def vector(self) -> np.ndarray:
        c = np.asarray(self.c_bl, float)
        if c.shape != (3, 3) or not np.all(np.isfinite(c)):
            raise HilnavError(f"initial state c_bl must be a finite 3×3 matrix, got shape {c.shape}")
        if np.max(np.abs(c.T @ c - np.eye(3))) > 1e-6 or np.linalg.det(c) < 0:
            raise HilnavError("initial state c_bl is not a rotation matrix (orthonormal, det +1)")
        x = np.concatenate([self.pos_enu_m, self.vel_enu_mps, c.ravel(), self.omega_bl_b]).astype(float)
        if x.shape != (N_STATE,) or not np.all(np.isfinite(x)):
            raise HilnavError("initial state: pos/vel/omega must be finite 3-vectors")
        return x


@dataclass(frozen=True)
class Trim:
    """A steady wings-level trim: angles rad, speeds m/s, δE rad (LaRCsim sign), throttle 0…1."""

    alpha: float
    elevator: float
    throttle: float
    pitch: float
    flight_path: float
    tas: float
    ias: float
    alt_msl: float
    climb_rate: float
    residual: float


def _trim_state(tas: float, gam_fp: float, alpha: float, heading: float, agl: float) -> np.ndarray:
    c = euler_to_dcm(heading, gam_fp + alpha, 0.0)
    v = tas * np.array(
        [math.sin(heading) * math.cos(gam_fp), math.cos(heading) * math.cos(gam_fp), math.sin(gam_fp)]
    )
    return np.concatenate([[0.0, 0.0, agl], v, c.ravel(), [0.0, 0.0, 0.0]])


def trim(
    aircraft: Aircraft,
    ias_mps: float,
    alt_msl_m: float,
    *,
    flight_path_rad: float = 0.0,
    throttle: float | None = None,
    heading_rad: float = 0.0,
) -> Trim:
    """Steady straight wings-level flight at IAS (CAS) and altitude: solve (α, δE, δT) for a
    given flight-path angle, or (α, δE, flight path) for a given throttle (e.g. 1.0 → climb)."""
    if not (10.0 < ias_mps < 150.0):
        raise HilnavError(f"trim: ias_mps {ias_mps} outside (10, 150) m/s")
    tas = float(tas_from_cas(ias_mps, alt_msl_m))
    _, _, rho, _ = isa_scalar(alt_msl_m)
    p = aircraft.params()
    w = np.zeros(3)
    dx, aux = np.empty(N_STATE), np.empty(N_AUX)

    def res(z: np.ndarray) -> np.ndarray:
        alpha, de, third = z
        thr, gfp = (third, flight_path_rad) if throttle is None else (throttle, third)
        x = _trim_state(tas, gfp, alpha, heading_rad, 1e4)
        u = np.array([thr, de, 0.0, 0.0, 0.0])
        deriv(x, u, w, rho, p, dx, aux)
        along = np.array(
            [math.sin(heading_rad) * math.cos(gfp), math.cos(heading_rad) * math.cos(gfp), math.sin(gfp)]
        )
        up_perp = np.array(
            [-math.sin(heading_rad) * math.sin(gfp), -math.cos(heading_rad) * math.sin(gfp), math.cos(gfp)]
        )
        a = dx[3:6]
        return np.array([a @ along, a @ up_perp, dx[15] * 10.0])

    z0 = np.array([0.05, -0.05, 0.6 if throttle is None else 0.0])
    sol = least_squares(res, z0, method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14)
    alpha, de, third = sol.x
    thr, gfp = (third, flight_path_rad) if throttle is None else (throttle, third)
    r = float(np.max(np.abs(sol.fun)))
    if r > 1e-6 or not (0.0 <= thr <= 1.0) or not (-0.2 < alpha < 0.35):
        raise HilnavError(
            f"trim: no steady flight at {ias_mps / 0.514444:.0f} KIAS, {alt_msl_m:.0f} m "
            f"(throttle {thr:.2f}, α {math.degrees(alpha):.1f}°, residual {r:.1e})"
        )
    return Trim(
        float(alpha),
        float(de),
        float(thr),
        float(alpha + gfp),
        float(gfp),
        tas,
        ias_mps,
        alt_msl_m,
        tas * math.sin(gfp),
        r,
    )


def state_from_trim(t: Trim, agl_m: float, heading_rad: float = 0.0) -> InitialState:
    """The airborne initial state of a trim at height agl_m above the runway origin."""
    x = _trim_state(t.tas, t.flight_path, t.alpha, heading_rad, agl_m)
    return InitialState(
        (0.0, 0.0, agl_m),
        tuple(x[3:6]),
        x[6:15].reshape(3, 3),
        (0.0, 0.0, 0.0),
        (t.throttle, t.elevator, 0.0, 0.0, 0.0),
    )


def on_runway(aircraft: Aircraft, heading_rad: float = 0.0, h0_m: float = 0.0) -> InitialState:
    """At rest on the runway (brakes on): static equilibrium height and pitch on the gear."""
    p = aircraft.params()
    _, _, rho, _ = isa_scalar(h0_m)
    dx, aux = np.empty(N_STATE), np.empty(N_AUX)
    u = np.array([0.0, 0.0, 0.0, 0.0, 1.0])
    w = np.zeros(3)

    def res(z: np.ndarray) -> np.ndarray:
        c = euler_to_dcm(heading_rad, z[1], 0.0)
        x = np.concatenate([[0.0, 0.0, z[0]], [0.0, 0.0, 0.0], c.ravel(), [0.0, 0.0, 0.0]])
        deriv(x, u, w, rho, p, dx, aux)
        return np.array([dx[5], dx[15]])

    zmin = -min(p[P_WHEEL0 + i * WHEEL_STRIDE + 2] for i in range(int(p[P_NWHEELS])))
    sol = least_squares(
        res, np.array([zmin - 0.05, 0.0]), bounds=([0.0, -0.3], [zmin + 1.0, 0.3]), xtol=1e-15, ftol=1e-15
    )
    if np.max(np.abs(sol.fun)) > 1e-8:
        raise HilnavError("on_runway: no static equilibrium on the gear (check the [gear] table)")
    c = euler_to_dcm(heading_rad, sol.x[1], 0.0)
    return InitialState(
        (0.0, 0.0, float(sol.x[0])), (0.0, 0.0, 0.0), c, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0, 1.0)
    )


def _phase_name(schedule: list, i: int) -> str:
    item = schedule[i]
    return str(item.get("name", "phase") if isinstance(item, dict) else getattr(item, "name", "phase"))


def _check_rate(rate_hz: float) -> None:
    if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and 10 <= rate_hz <= 10_000):
        raise HilnavError(f"rate_hz must be within 10..10000 Hz, got {rate_hz}")


def _whole_ns(rate_hz: float, every: int = 1) -> int | None:
    """every/rate_hz in ns when that is a whole number of ns, else None."""
    ns = round(every * NS_PER_S / rate_hz)
    return int(ns) if abs(ns * rate_hz - every * NS_PER_S) <= 1e-6 * every else None


class FlightRun:
    """A flight in progress, flown in pieces: :meth:`advance` returns the next samples.

    Same arguments as :func:`simulate_flight` (without ``duration_s``). The object carries the
    whole state between calls — rigid body, autopilot integrators and rate-limiter memory,
    pilot phase and its timer, the wind filter states and their random streams, the last exact
    ISA evaluation — so concatenating the pieces is bit-identical to one long run, whatever
    the piece sizes. Memory is bounded by the largest piece.

    ``samples_done`` counts samples handed out; ``finished`` turns True when the last phase's
    ``until`` held (the last piece may then be short, later ones are empty). Flying into the
    ground or a diverging state raises HilnavError (and every later call raises it again).
    Store-index bookkeeping: piece m visits the steps up to that of its last sample; the
    store_every − 1 steps after it are flown at the start of the next piece.
    ``exact_density=True`` evaluates the ISA at every step instead of its second-order
    expansion between control steps (slower; the reference the tests bound the expansion by).
    """

    def __init__(
        self,
        aircraft: Aircraft,
        initial_state: InitialState,
        pilot_schedule: list | None,
        wind: WindModel | None = None,
        *,
        rate_hz: float = 400.0,
        integrator: str = "rk4",
        seed: int = 0,
        gains: AutopilotGains | None = None,
        store_every: int = 1,
        control_rate_hz: float = 100.0,
        t0_ns: int = 0,
        origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
        exact_density: bool = False,
    ) -> None:
        if integrator not in INTEGRATORS:
            raise HilnavError(f"integrator {integrator!r}; allowed: {', '.join(INTEGRATORS)}")
        if not (isinstance(store_every, int) and store_every >= 1):
            raise HilnavError(f"store_every must be an integer >= 1, got {store_every!r}")
        _check_rate(rate_hz)
        #: ns between stored samples (the Trajectory's grid): must be whole; the internal step
        #: itself need not be (600 Hz flown with dt = 1/600 s, stored every 6th step = 10 ms)
        sample_ns = _whole_ns(rate_hz, store_every)
        if sample_ns is None:
            raise HilnavError(
                f"rate_hz {rate_hz} with store_every {store_every}: the stored samples would not fall on "
                "whole nanoseconds; use a rate that divides 1 s into whole ns (100, 200, 400, 500, 800, "
                "1000, 2000 Hz) or a store_every that makes store_every/rate_hz whole ns (600 Hz: 3, 6)"
            )
        self.sample_dt_ns = sample_ns
        #: the internal step in ns, or None when it is not a whole number of ns
        self.dt_ns = _whole_ns(rate_hz)
        if not (math.isfinite(control_rate_hz) and control_rate_hz > 0):
            raise HilnavError(f"control_rate_hz must be > 0, got {control_rate_hz}")
        ratio = rate_hz / control_rate_hz
        if ratio > 1.0 and abs(ratio - round(ratio)) > 1e-9 * ratio:
            # a rounded spacing would move the controls and the gusts off their grid (250 Hz:
            # every 8 ms instead of 10), and the ideal sensors' breaks with them
            raise HilnavError(
                f"rate_hz {rate_hz} is not a whole multiple of control_rate_hz {control_rate_hz} (the "
                "pilot, autopilot and wind step every control period); use e.g. 100, 200, 400, 500, 800, "
                "1000, 2000 Hz"
            )
        self._ctrl_every = max(1, round(ratio))  # every step when rate_hz ≤ control_rate_hz
        self.store_every = store_every
        self.t0_ns = int(t0_ns)
        self.origin = tuple(float(o) for o in origin)
        self._dt = 1.0 / float(rate_hz)  # = dt_ns/1e9 bit for bit when dt_ns is whole (both round 1/rate)
        self._integ = INTEGRATORS[integrator]
        self._schedule = None if pilot_schedule is None else list(pilot_schedule)
        self._p = p = aircraft.params()
        self._x = initial_state.vector()
        self._u = np.zeros(N_U)  # controls, then the static-friction anchors
        self._u[:5] = np.asarray(initial_state.controls, float)
        self._fixed_u = pilot_schedule is None
        if self._fixed_u:
            self._pf, self._cv = np.zeros((1, N_PF)), np.zeros((1, MAX_CONDITIONS))
            self._cq = np.full((1, MAX_CONDITIONS), -1, dtype=np.int64)
            self._cop = np.zeros((1, MAX_CONDITIONS), dtype=np.int64)
        else:
            self._pf, self._cq, self._cop, self._cv = compile_schedule(self._schedule)
        self._g = (gains or AutopilotGains()).array()
        self._ap = np.zeros(N_AP)
        self._ap[AP_U : AP_U + 5] = self._u[:5]
        self._ap[AP_ENTRY] = 1.0
        self._ap[AP_HDG] = euler_and_rates(self._x)[0]
        self._use_wind = wind is not None
        self._wp = (wind or WindModel()).params()
        self._ws, self._wcur = np.zeros(N_NORMALS), np.zeros(3)
        self._noise = WindNoise(seed) if (wind is not None and wind.random) else None
        if self._use_wind:
            wind_init(self._wp, self._ws, self._noise.draw(1)[0] if self._noise else np.zeros(N_NORMALS))
        self._rs = np.zeros(N_RS)
        self._exact_rho = bool(exact_density)
        self._h0 = float(origin[2])
        self._crash_h = CRASH_FRACTION * -min(
            p[P_WHEEL0 + i * WHEEL_STRIDE + 2] for i in range(int(p[P_NWHEELS]))
        )
        self._k = 0  # next step to visit
        self.samples_done = 0
        self.finished = False
        self._error: str | None = None

    @property
    def t_next_ns(self) -> int:
        """Time stamp of the next sample :meth:`advance` returns, ns."""
        return self.t0_ns + self.samples_done * self.sample_dt_ns

    @property
    def phase(self) -> int:
        """Index of the pilot phase being flown."""
        return int(self._ap[AP_PHASE])

    def advance(self, n: int) -> Trajectory:
        """Fly on and return the next n samples (fewer if the flight ends, 0 once finished)."""
        if self._error:
            raise HilnavError(self._error)
        if not (isinstance(n, int | np.integer) and n >= 0):
            raise HilnavError(f"advance: n must be an integer >= 0, got {n!r}")
        n = 0 if self.finished else int(n)
        se, i_base = self.store_every, self.samples_done
        o_pos, o_vel, o_acc = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
        o_c, o_w, o_ex, o_wind = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((N_EX, n)), np.zeros((n, 3))
        # visit up to (and including) the step of the last sample; the se−1 steps after it
        # belong to the next piece
        k_end = (i_base + n - 1) * se + 1 if n else self._k
        zeros_eta = np.zeros((1, N_NORMALS))
        n_keep = n
        while self._k < k_end:
            m = min(CHUNK, k_end - self._k)
            ce = self._ctrl_every  # the wind steps at the control steps k ≡ 0 (mod ce) among k … k+m−1
            n_ctrl = (self._k + m - 1) // ce - (self._k - 1) // ce
            eta = self._noise.draw(n_ctrl) if self._noise else zeros_eta
            # fmt: off
            done = _run(self._x, self._ap, self._wcur, self._ws, self._rs, self._k, m, i_base, se, self._dt,
                        self._integ, self._h0, self._p, self._pf, self._cq, self._cop, self._cv, self._g,
                        self._wp, self._use_wind, eta, o_pos, o_vel, o_acc, o_c, o_w, o_ex, o_wind,
                        self._fixed_u, self._u, self._ctrl_every, self._crash_h, self._exact_rho)
            # fmt: on
            if not np.all(np.isfinite(self._x)):
                t_s = (self._k + done) * self._dt
                self._error = f"flight diverged (non-finite state) near t = {t_s:.2f} s"
                raise HilnavError(self._error)
            self._k += done
            if self._ap[AP_CRASH] > 0.5:
                ph = self.phase
                name = "" if self._fixed_u else f" in pilot phase {ph} ({_phase_name(self._schedule, ph)!r})"
                t_s = (self._k - 1) * self._dt
                self._error = f"flight: the aircraft hit the ground at t = {t_s:.2f} s{name}"
                raise HilnavError(self._error)
            if self._ap[AP_DONE] > 0.5:
                self.finished = True
                n_keep = (self._k - 1) // se - i_base + 1
                if n_keep and not np.all(np.isfinite(o_acc[n_keep - 1])):  # its step was not flown
                    t_s = (self._k - 1) * self._dt
                    self._error = f"flight diverged (non-finite state) near t = {t_s:.2f} s"
                    raise HilnavError(self._error)
                break

        def cut(a: np.ndarray) -> np.ndarray:  # copy only when the flight ended early
            return a[:n_keep].copy() if n_keep < n else a

        ex = {name: cut(o_ex[i]) for i, name in enumerate(EXTRA_NAMES)}
        ex["on_ground"] = ex["on_ground"].astype(np.uint8)
        ex["phase"] = ex["phase"].astype(np.int16)
        ex["wind_enu_mps"] = cut(o_wind)
        t0 = self.t_next_ns
        self.samples_done += n_keep
        # trusted: the state was checked finite after every kernel call above, and a NaN in any
        # stored sample (x_k or f(x_k)) propagates into the state by the next step
        return Trajectory.trusted(
            t0_ns=t0, dt_ns=self.sample_dt_ns, pos_enu_m=cut(o_pos), vel_enu_mps=cut(o_vel),
            acc_enu_mps2=cut(o_acc), c_bl=cut(o_c), omega_bl_b=cut(o_w), origin=self.origin, extra=ex,
        )


def simulate_flight(
    aircraft: Aircraft,
    initial_state: InitialState,
    pilot_schedule: list | None,
    wind: WindModel | None = None,
    *,
    rate_hz: float = 400.0,
    integrator: str = "rk4",
    duration_s: float = 60.0,
    seed: int = 0,
    gains: AutopilotGains | None = None,
    store_every: int = 1,
    control_rate_hz: float = 100.0,
    t0_ns: int = 0,
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Trajectory:
    """Fly the aircraft from initial_state under the scripted pilot (or with the initial
    controls held fixed if pilot_schedule is None) through the wind, for duration_s.

    Returns a Trajectory at rate_hz (every ``store_every``-th step), ending early when the
    last phase's ``until`` holds. origin = (lat0 rad, lon0 rad, h0 m MSL of the runway).
    ``seed``: the scene's master seed; the wind uses its named streams wind/u, wind/v, wind/w.
    The pilot and autopilot run every round(rate_hz/control_rate_hz) steps, i.e. at
    ``control_rate_hz`` when it divides rate_hz (a digital autopilot: controls held between
    updates; every step if rate_hz is lower), so the flown path does not depend on the
    internal rate beyond the integration error. One :class:`FlightRun` advanced once.
    """
    run = FlightRun(
        aircraft, initial_state, pilot_schedule, wind, rate_hz=rate_hz, integrator=integrator, seed=seed,
        gains=gains, store_every=store_every, control_rate_hz=control_rate_hz, t0_ns=t0_ns, origin=origin,
    )  # fmt: skip
    if not (math.isfinite(duration_s) and 0 < duration_s <= 100 * 3600):
        raise HilnavError(f"duration_s must be in (0, 360000] s, got {duration_s}")
    n_samples = round(duration_s * NS_PER_S) // run.sample_dt_ns
    return run.advance(n_samples + 1)


@dataclass(frozen=True)
class Mode:
    """One oscillatory mode of a linearisation: eigenvalue, natural frequency, damping, period."""

    eigenvalue: complex
    omega_n_rps: float
    damping: float
    period_s: float


def longitudinal_modes(aircraft: Aircraft, t: Trim) -> tuple[Mode, Mode]:
    """(short period, phugoid) of the longitudinal linearisation about a wings-level trim.

    States (V_N, V_Up, ϑ, ω_X) at heading 0 with density frozen; central differences of the
    same derivative function the integrator uses (α̇ terms included)."""
    p = aircraft.params()
    _, _, rho, _ = isa_scalar(t.alt_msl)
    x0 = state_from_trim(t, 1e4).vector()
    u = np.array([t.throttle, t.elevator, 0.0, 0.0, 0.0])
    w, dx, aux = np.zeros(3), np.empty(N_STATE), np.empty(N_AUX)

    def f(z: np.ndarray) -> np.ndarray:
        x = x0.copy()
        x[4] += z[0]
        x[5] += z[1]
        x[6:15] = euler_to_dcm(0.0, t.pitch + z[2], 0.0).ravel()
        x[15] = z[3]
        deriv(x, u, w, rho, p, dx, aux)
        return np.array([dx[4], dx[5], x[15], dx[15]])

    jac = np.empty((4, 4))
    for i, h in enumerate((1e-4, 1e-4, 1e-6, 1e-6)):
        e = np.zeros(4)
        e[i] = h
        jac[:, i] = (f(e) - f(-e)) / (2.0 * h)
    lam = np.linalg.eigvals(jac)
    osc = sorted([z for z in lam if z.imag > 1e-9], key=lambda z: -abs(z))
    if len(osc) != 2:
        raise HilnavError(f"longitudinal_modes: expected two oscillatory modes, eigenvalues {lam}")
    modes = tuple(Mode(complex(z), abs(z), -z.real / abs(z), 2.0 * math.pi / z.imag) for z in osc)
    return modes[0], modes[1]


def gear_modes(aircraft: Aircraft, heading_rad: float = 0.0, brake: float = 1.0) -> dict[str, Mode]:
    """Oscillatory modes of the aircraft standing on its gear (no wind, controls neutral).

    Linearisation about :func:`on_runway` of the same derivative function the integrator
    uses, by central differences, in the states (height, pitch, roll, V^L, ω^B): springs,
    dampers and the (slip-saturating) tyre friction. Each complex pair is named after the
    coordinate that dominates its eigenvector, angles weighted by 1 m/rad (about the gear's arms):
    ``"heave"``, ``"pitch"`` or ``"roll"`` (a name seen twice gets a ``"2"`` suffix)."""
    p = aircraft.params()
    x0 = on_runway(aircraft, heading_rad).vector()
    psi, th0, ga0 = (float(v) for v in dcm_to_euler(x0[6:15].reshape(3, 3)))
    u = np.array([0.0, 0.0, 0.0, 0.0, brake])
    w, dx, aux = np.zeros(3), np.empty(N_STATE), np.empty(N_AUX)
    _, _, rho, _ = isa_scalar(0.0)

    def f(z: np.ndarray) -> np.ndarray:
        x = x0.copy()
        x[2] += z[0]
        c = euler_to_dcm(psi, th0 + z[1], ga0 + z[2])
        x[6:15] = c.ravel()
        x[3:6] += z[3:6]
        x[15:18] = z[6:9]
        deriv(x, u, w, rho, p, dx, aux)
        eps = 1e-7  # Euler-angle rates from Ċ
        e1 = dcm_to_euler(c + eps * dx[6:15].reshape(3, 3))
        rates = (np.array([e1[1], e1[2]]) - np.array([th0 + z[1], ga0 + z[2]])) / eps
        return np.concatenate([[dx[2]], rates, dx[3:6], dx[15:18]])

    jac = np.empty((9, 9))
    for i in range(9):
        e = np.zeros(9)
        e[i] = 1e-6
        jac[:, i] = (f(e) - f(-e)) / 2e-6
    lam, vec = np.linalg.eig(jac)
    modes: dict[str, Mode] = {}
    for k in np.argsort(-np.abs(lam)):
        z = lam[k]
        if z.imag <= 1e-6:
            continue
        name = ("heave", "pitch", "roll")[int(np.argmax(np.abs(vec[:3, k])))]
        name = name if name not in modes else name + "2"
        modes[name] = Mode(complex(z), abs(z), -z.real / abs(z), 2.0 * math.pi / z.imag)
    return modes
