"""Landing gear: wheels (and the tail skid) as contact points on a flat runway plane z = 0.

Each contact point is a vertical spring-damper (compression below the runway plane; the damper
fades in over the first DAMP_RAMP_M = 1 cm, so the force is continuous at touch), with
rolling/brake friction along the wheel's heading and side friction across it, both saturating
above ``friction_speed_mps``; the nose wheel steers with the rudder. The contact points are
generic: the C172 has a fourth, the tail skid (no brake, no steering).

Static friction (issue 4: friction saturating with slip speed is viscous near rest, so any
steady side load made a braked aircraft creep): each contact point also has an anchor on the
runway, tied to it by a horizontal tyre spring/damper (``gear.tyre_stiffness_n_per_m`` /
``tyre_damping_n_s_per_m``) whose force is capped by the same friction limits; the anchor is set
on touching, dragged along when the cap is reached, and blended in below V_STICK·
``friction_speed_mps`` of wheel speed (the sliding model alone above it). Anchors are held over a
step like the controls and moved after it (:func:`update_anchors`); they live in the run's
control vector after the five controls (sim.flight_state).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sim.aero import V_AERO_MIN
from sim.aircraft import (
    P_DR_MAX,
    P_GEAR_REACH,
    P_MU_BRAKE,
    P_MU_ROLL,
    P_MU_SIDE,
    P_MU_V0,
    P_NWHEELS,
    P_STEER_MAX,
    P_TYRE_C,
    P_TYRE_K,
    P_WHEEL0,
    WHEEL_STRIDE,
)
from sim.flight_state import X_ANC0, X_BRAKE, X_DR

V_STICK = 2.0  #: static friction fades out between rest and V_STICK·friction_speed_mps
#: the gear damper fades in over this compression (m): a full damper force at first touch would
#: jump from 0 to c·v_sink (≈ 4 kN at 1 m/s), inside the integrator's and the sensors' stencils
#: (the ideal closure's largest single error at 400 Hz); ≪ the static compressions (≈ 5.5 cm),
#: so the gear modes at rest are unchanged
DAMP_RAMP_M = 0.01


@njit(cache=True, error_model="numpy", inline="always")
def normal_force(k: float, c: float, d: float, vz: float) -> float:
    """Wheel normal force, N: spring k·d plus damper −c·v_z faded in over the first DAMP_RAMP_M
    of compression d > 0 (m; v_z the contact point's vertical speed, m/s), never pulling."""
    return max(k * d - c * vz * min(d * (1.0 / DAMP_RAMP_M), 1.0), 0.0)


@njit(cache=True, error_model="numpy", inline="always")
def wheel_heading(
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
def rolling_mu(p: np.ndarray, o: int, u: np.ndarray) -> float:
    """Friction coefficient along a wheel's heading: rolling, plus braking if the wheel brakes."""
    return p[P_MU_ROLL] + (p[P_MU_BRAKE] * u[X_BRAKE] if p[o + 6] > 0.5 else 0.0)


@njit(cache=True, error_model="numpy")
def sat(x: float) -> float:
    return x / math.sqrt(1.0 + x * x)


@njit(cache=True, error_model="numpy", fastmath=True, inline="always")
def add_gear(
    x: np.ndarray, u: np.ndarray, p: np.ndarray,
    fx: float, fy: float, fz: float, mx: float, my: float, mz: float,
) -> tuple[float, float, float, float, float, float, float]:
    """The gear's forces and moments (body axes, about the CG) added to the sums fx … mz, wheel by
    wheel; returns the sums and the on-ground flag (1.0: a wheel is below the runway plane)."""
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = x[6], x[7], x[8], x[9], x[10], x[11], x[12], x[13], x[14]
    wx, wy, wz = x[15], x[16], x[17]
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
        nrm = normal_force(p[o + 3], p[o + 4], -zw, vwz)
        dlx, dly = wheel_heading(p, o, u, c00, c01, c10, c11)
        latx, laty = dly, -dlx
        vr = vwx * dlx + vwy * dly
        vl = vwx * latx + vwy * laty
        mu = rolling_mu(p, o, u)
        fr = -mu * nrm * sat(vr / p[P_MU_V0])
        fl = -p[P_MU_SIDE] * nrm * sat(vl / p[P_MU_V0])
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
    return fx, fy, fz, mx, my, mz, ground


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
        nrm = normal_force(p[o + 3], p[o + 4], -zw, vwz)
        dlx, dly = wheel_heading(p, o, u, c00, c01, c10, c11)
        latx, laty = dly, -dlx
        mu = rolling_mu(p, o, u)
        kt = p[P_TYRE_K]
        lr, ll = mu * nrm / kt, p[P_MU_SIDE] * nrm / kt
        ex, ey = cx - u[ia], cy - u[ia + 1]
        er = min(max(ex * dlx + ey * dly, -lr), lr)
        el = min(max(ex * latx + ey * laty, -ll), ll)
        u[ia] = cx - (er * dlx + el * latx)
        u[ia + 1] = cy - (er * dly + el * laty)


@njit(cache=True, error_model="numpy")
def beta_ground(x: np.ndarray, w: np.ndarray, tas: float, p: np.ndarray) -> tuple[float, float, float]:
    """Sideslip β (rad), on-ground flag (any wheel below the runway plane) and the height of
    the lowest wheel above the runway plane (m) at state x."""
    bx = x[6] * (x[3] - w[0]) + x[9] * (x[4] - w[1]) + x[12] * (x[5] - w[2])
    beta = math.asin(min(max(bx / tas, -1.0), 1.0)) if tas > V_AERO_MIN else 0.0
    zmin = 1e300
    for i in range(int(p[P_NWHEELS])):
        o = P_WHEEL0 + i * WHEEL_STRIDE
        zmin = min(zmin, x[2] + x[12] * p[o] + x[13] * p[o + 1] + x[14] * p[o + 2])
    return beta, 1.0 if zmin < 0.0 else 0.0, zmin
