"""Equations of motion: 6-DOF rigid body over a flat, non-rotating Earth (docs/method.md §4), numba-compiled.

State x (sim.flight_state): r^L, V^L, C_B^L, ω. Equations:

    dr/dt = V,   m dV/dt = C_B^L (F_aero + T + R_gear)^B + m (0, 0, −g),
    dC/dt = C [ω×] (Poisson),   J dω/dt = M^B − ω × J ω,

with the forces of sim.aero, sim.propulsion and sim.gear; the aerodynamic forces act at the
aerodynamic reference point and the thrust along the body axis through the thrust point, both
CG-relative (sim.aircraft's [balance]: M += r_a × F_a + r_t × T). The α̇ terms are exact: α̇ depends on
the lift, which depends on α̇; the linear loop is solved in closed form,
α̇ = α̇₀/(1 + q̄S(c̄/2V)C_L^α̇/(m V_c)), α̇₀ the kinematic α̇ from all other forces (the wind is
held over a control step, so dW/dt does not enter).

Integration (:func:`step`): RK4, RK2 (midpoint) or Euler; after every step C is
re-orthonormalised once with C ← C (3I − CᵀC)/2 (applied every step the drift it removes is
~1e-16, so one pass leaves ‖CᵀC − I‖ at rounding level).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from nav.constants import G0
from sim.aero import add_aero
from sim.aircraft import (
    P_C,
    P_CMAD,
    P_JX,
    P_JY,
    P_JYZ,
    P_JZ,
    P_MASS,
    P_RA_X,
    P_RT_X,
)
from sim.flight_state import A_ALPHA, A_ALPHADOT, A_BETA, A_GROUND, A_TAS, N_STATE, X_THR
from sim.gear import add_gear
from sim.propulsion import thrust_n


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
    fx, fy, fz, mx, my, mz, alpha, beta, kad, vc, sa, ca, qsc2v, fad = add_aero(
        p, u, bx, by, bz, v, v2, rho, wx, wy, wz, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    )
    # the coefficients hold about the aerodynamic reference point r_a (CG-relative): M += r_a × F_a
    rax, ray, raz = p[P_RA_X], p[P_RA_X + 1], p[P_RA_X + 2]
    mx += ray * fz - raz * fy
    my += raz * fx - rax * fz
    mz += rax * fy - ray * fx
    # thrust T along +Y_B through the thrust point r_t: M += r_t × (0, T, 0)
    thrust = thrust_n(p, u[X_THR], v, rho)
    fy += thrust
    mx -= p[P_RT_X + 2] * thrust
    mz += p[P_RT_X] * thrust
    fx, fy, fz, mx, my, mz, ground = add_gear(x, u, p, fx, fy, fz, mx, my, mz)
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
        mx += qsc2v * p[P_C] * p[P_CMAD] * alphadot * fad + m * dl * (ray * ca - raz * sa)  # + r_a × ΔL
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
deriv_inline = njit(cache=True, error_model="numpy", fastmath=True, inline="always")(deriv.py_func)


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
def step(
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
        deriv_inline(xt, u, w, rho * (1.0 + krho * (xt[2] - x[2])), p, k2, aux)
        if integ == 1:
            for i in range(n):
                x[i] += dt * k2[i]
        else:
            for i in range(n):
                xt[i] = x[i] + 0.5 * dt * k2[i]
            deriv_inline(xt, u, w, rho * (1.0 + krho * (xt[2] - x[2])), p, k3, aux)
            for i in range(n):
                xt[i] = x[i] + dt * k3[i]
                k2[i] = k1[i] + 2.0 * k2[i] + 2.0 * k3[i]
            deriv_inline(xt, u, w, rho * (1.0 + krho * (xt[2] - x[2])), p, k3, aux)  # k4
            h6 = dt / 6.0
            for i in range(n):
                x[i] += h6 * (k2[i] + k3[i])
    orthonormalize_state(x)
