"""Aerodynamics: the linear-derivative force and moment model of the aircraft data (sim.aircraft).

The usual p/q/r derivatives are mapped onto the body axes (X right wing, Y forward, Z up) with
p = ω_YB, q = ω_XB, r = −ω_ZB, and M^B = (M, L, −N); lift ⟂ V_TAS in the symmetry plane, drag
along −V_TAS, side force along e_S, with α = atan2(−v_Z, v_Y), β = asin(v_X/V) of the
air-relative velocity v = C_L^B (V − W).

Tail-first flow (issue 4: a parked C172 flipped over in a 5 m/s breeze): with a tailwind on the
ground α sits near ±180° and jumps sign with every gust, and the linear terms gave C_m^α·α ≈ ±5.6.
The α terms of lift and pitch use an effective α: α itself for |α| ≤ α_lin
(``aero.alpha_linear_max_deg``, 20°; in-flight results unchanged), ±α_lin beyond, and in
tail-first flow (|α| > 180° − α_lin) the mirror sign(α)(180° − |α|) — bounded, continuous,
2π-periodic. It is faded by cos²β = V_c²/V² (α is undefined in a sideways flow), the control
surfaces work reversed in tail-first flow (factor cos α/cos α_lin clipped to [−1, 1]), and the α̇
terms apply inside the linear range only (the α̇ loop itself is closed in sim.rigid_body).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from nav.fast_atan import atan2_fast
from sim.aircraft import (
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
    P_S,
    P_SEC_ALPHA_LIN,
)
from sim.flight_state import X_DA, X_DE, X_DR

V_AERO_MIN = 0.1  #: below this airspeed (m/s) aerodynamic forces are zero


@njit(cache=True, error_model="numpy", fastmath=True, inline="always")
def add_aero(
    p: np.ndarray, u: np.ndarray, bx: float, by: float, bz: float, v: float, v2: float, rho: float,
    wx: float, wy: float, wz: float,
    fx: float, fy: float, fz: float, mx: float, my: float, mz: float,
) -> tuple[float, float, float, float, float, float, float, float, float, float, float, float, float, float]:
    """The aerodynamic forces and moments (body axes, about the CG) added to the sums fx … mz.

    (bx, by, bz) = v^B, the air-relative velocity in body axes, v = |v^B|, v2 = v², ω = (wx, wy, wz).
    Returns the sums and what the α̇ terms need: (fx, fy, fz, mx, my, mz, α, β, kad, V_c, sin α,
    cos α, q̄S·c̄/(2V), fad) with kad = q̄S·c̄/(2V)·C_L^α̇·fad, fad = 1 inside the linear α range."""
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
        # the polar is in the wing-body C_L (of α), as JSBSim's C_D(α): the elevator's lift has its
        # own drag term C_D^δE |δE|
        clw = min(max(p[P_CL0] + p[P_CLA] * ae, p[P_CLMIN]), p[P_CLMAX])
        drag = qs * (p[P_CD0] + p[P_CDK] * clw * clw + p[P_CDDE] * abs(u[X_DE]) + p[P_CDB] * abs(beta))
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
    return fx, fy, fz, mx, my, mz, alpha, beta, kad, vc, sa, ca, qsc2v, fad
