"""Autopilot: the seed's control laws (docs/method.md §4) with trim terms, turns and the pilot's modes.

Seed laws, in LaRCsim surface signs (δE > 0 nose-down, δA > 0 right-wing-up, δR > 0 nose-left):

    δA = δA⁰ + K_A¹ (γ − γ_ref) + K_A² dγ/dt                roll hold (δA⁰ integral trim term);
                                                            γ_ref from the heading loop
    δE = δE⁰ + K_E¹ (ϑ − ϑ_cmd) + K_E² dϑ/dt                pitch hold (δE⁰ = integral trim term)
    ϑ_cmd = ϑ⁰ + K_vs (vs_cmd − vs),  vs_cmd = K_h (h_ref − h)  (altitude hold; ϑ⁰ integral trim)
    δT = δT⁰ − K_T (V_IAS − V_IAS^ref)                      IAS hold (δT⁰ integral trim)

With ϑ⁰ fixed and vs feedback off, the pitch and altitude laws compose to the seed's
δE = K_E¹ϑ + K_E²ϑ̇ + K_E³(h − h^ORD) with K_E³ = K_E¹·K_vs·K_h. Added for a scripted flight:
vertical-speed hold, speed-on-pitch (climb at full throttle), flare (vs_cmd ∝ AGL), heading
hold via γ_ref = K_ψ (ψ_ref − ψ) + ∫K_ψⁱ(ψ_ref − ψ) (bank-limited; the integral runs within
±psi_i_band_rad of the heading, so a turn does not wind it up), a coordinating rudder δR = δR⁰ − K_β β whose
integral term δR⁰ drives the lateral specific force f_X (the "ball") to zero,
and on the ground rudder/nose-wheel steering δR = K_g (ψ − ψ_ref) + K_gd r. dϑ/dt and dγ/dt
are the exact Euler-angle rates from the body rates. The laws run at the control rate
(sim.flight: 100 Hz, controls held in between); integrators use that control step; every phase
change is bumpless (integrators re-initialised so the commands are continuous); surfaces and
throttle are then clipped to their limits and rate-limited (aircraft ``[surfaces]``).
Gains are per rad (angles), per m/s (speeds) and per m (heights); tuned in simulation on the
C172 model (tests/test_autopilot.py).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from nav.exceptions import HilnavError
from nav.fast_atan import atan2_fast
from sim.aircraft import P_DA_MAX, P_DE_MAX, P_DE_MIN, P_DR_MAX, P_SURF_RATE, P_THR_RATE
from sim.pilot import (
    EM_ALT,
    EM_FIXED,
    EM_FLARE,
    EM_IAS,
    EM_PITCH,
    EM_VS,
    LM_BANK,
    LM_GROUND,
    LM_HEADING,
    PF_ALT,
    PF_BANK,
    PF_BANK_MAX,
    PF_BRAKE,
    PF_ELEV,
    PF_ELEV_DEG,
    PF_FLARE_TAU,
    PF_HDG,
    PF_IAS,
    PF_LAT,
    PF_PITCH,
    PF_THR,
    PF_THR_MODE,
    PF_VS,
)

# fmt: off
GAIN_NAMES = (
    "k_theta", "k_q", "k_theta_i", "k_h", "vs_max_mps", "k_vs", "k_vs_i", "k_spd", "k_spd_i",
    "k_t", "k_t_i", "k_a1", "k_a2", "k_psi", "k_beta", "k_g", "k_gd", "theta_min_rad", "theta_max_rad",
    "k_flare", "k_ay_i", "k_a_i", "roll_i_band_rad", "k_psi_i", "psi_i_band_rad",
)
(G_KTH, G_KQ, G_KTHI, G_KH, G_VSMAX, G_KVS, G_KVSI, G_KSPD, G_KSPDI, G_KT, G_KTI, G_KA1, G_KA2, G_KPSI,
 G_KBETA, G_KG, G_KGD, G_THMIN, G_THMAX, G_KFLARE, G_KAYI, G_KAI, G_ROLLBAND, G_KPSII,
 G_PSIBAND) = range(len(GAIN_NAMES))

# autopilot/pilot state vector slots
(AP_PHASE, AP_K0, AP_DE_I, AP_TH_I, AP_THR_I, AP_U, _u1, _u2, _u3, _u4, AP_ENTRY, AP_DONE,
 AP_HDG, AP_DR_I, AP_FX, AP_CRASH, AP_DA_I, AP_PSI_I) = range(18)
N_AP = 18
(U_THR, U_DE, U_DA, U_DR, U_BRAKE) = range(5)
# fmt: on


class AutopilotGains(BaseModel):
    """Autopilot gains (SI: per rad, per m/s, per m, per s); defaults tuned for the C172P."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    k_theta: float = Field(1.5, ge=0.0)  # δE rad per rad pitch error
    k_q: float = Field(0.35, ge=0.0)  # δE rad per rad/s pitch rate
    k_theta_i: float = Field(0.8, ge=0.0)  # δE⁰ rate, 1/s per rad pitch error
    k_h: float = Field(0.15, ge=0.0)  # vs_cmd per m altitude error, 1/s
    vs_max_mps: float = Field(3.0, gt=0.0)  # altitude-hold vertical-speed limit
    k_vs: float = Field(0.025, ge=0.0)  # ϑ_cmd rad per m/s vertical-speed error
    k_vs_i: float = Field(0.01, ge=0.0)  # ϑ⁰ rate per m/s vs error, rad/(m/s·s)
    k_spd: float = Field(0.02, ge=0.0)  # ϑ_cmd rad per m/s IAS error (speed on pitch)
    k_spd_i: float = Field(0.004, ge=0.0)
    k_t: float = Field(0.08, ge=0.0)  # throttle per m/s IAS error
    k_t_i: float = Field(0.02, ge=0.0)  # per (m/s·s)
    k_a1: float = Field(1.0, ge=0.0)  # δA rad per rad roll error
    k_a2: float = Field(0.15, ge=0.0)  # δA rad per rad/s roll rate
    k_psi: float = Field(1.2, ge=0.0)  # γ_ref rad per rad heading error
    k_beta: float = Field(2.0, ge=0.0)  # δR rad per rad sideslip
    k_g: float = Field(3.0, ge=0.0)  # ground steering δR per rad heading error
    k_gd: float = Field(1.0, ge=0.0)  # ground steering δR per rad/s yaw rate
    theta_min_rad: float = Field(-0.26, lt=0.0)
    theta_max_rad: float = Field(0.35, gt=0.0)
    k_flare: float = Field(0.08, ge=0.0)  # ϑ_cmd rad per m/s vs error in the flare
    k_ay_i: float = Field(0.05, ge=0.0)  # δR rate per m/s² lateral specific force (ball), rad/(m/s²·s)
    k_a_i: float = Field(0.3, ge=0.0)  # δA⁰ rate per rad roll error, 1/s (no steady bank error)
    roll_i_band_rad: float = Field(0.052, gt=0.0)  # the roll integral runs only within ±3° of the bank
    k_psi_i: float = Field(0.05, ge=0.0)  # γ_ref integral rate per rad heading error, 1/s
    psi_i_band_rad: float = Field(0.087, gt=0.0)  # the heading integral runs only within ±5°

    def array(self) -> np.ndarray:
        return np.array([getattr(self, n) for n in GAIN_NAMES], dtype=float)


def gains_from_dict(data: dict, source: str = "<dict>") -> AutopilotGains:
    """Validate an ``[autopilot]`` mapping; HilnavError names the source and key."""
    try:
        return AutopilotGains.model_validate(data)
    except ValidationError as exc:
        e = exc.errors()[0]
        raise HilnavError(f"{source}: key 'autopilot.{'.'.join(map(str, e['loc']))}': {e['msg']}") from None


@njit(cache=True, error_model="numpy")
def wrap_pi(a: float) -> float:
    """Angle wrapped into [−π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True, error_model="numpy")
def euler_and_rates(x: np.ndarray) -> tuple[float, float, float, float, float]:
    """(ψ, ϑ, γ, dϑ/dt, dγ/dt) from the state's C_B^L (x[6:15], row-major) and ω (x[15:18])."""
    c01, c11, c20, c21, c22 = x[7], x[10], x[12], x[13], x[14]
    wx, wy, wz = x[15], x[16], x[17]
    psi = atan2_fast(c01, c11)  # nav.fast_atan: libm's atan2/asin dominated this per-step helper
    s2 = max(1.0 - c21 * c21, 0.0)
    theta = atan2_fast(min(max(c21, -1.0), 1.0), math.sqrt(s2))  # = asin(c21)
    gam = atan2_fast(-c20, c22)
    cth = math.sqrt(max(s2, 1e-12))
    dc21 = -c20 * wz + c22 * wx
    dc20 = c21 * wz - c22 * wy
    dc22 = c20 * wy - c21 * wx
    thetadot = dc21 / cth
    gamdot = (-dc20 * c22 + c20 * dc22) / max(c20 * c20 + c22 * c22, 1e-12)
    return psi, theta, gam, thetadot, gamdot


@njit(cache=True, error_model="numpy")
def _clip(v: float, lo: float, hi: float) -> float:
    return min(max(v, lo), hi)


@njit(cache=True, error_model="numpy")
def _rate(v: float, prev: float, dmax: float) -> float:
    return _clip(v, prev - dmax, prev + dmax)


@njit(cache=True, error_model="numpy")
def autopilot_step(
    x: np.ndarray,
    ias: float,
    beta: float,
    h_msl: float,
    agl: float,
    pf: np.ndarray,
    g: np.ndarray,
    p: np.ndarray,
    ap: np.ndarray,
    dt: float,
    u: np.ndarray,
) -> None:
    """Controls u = (throttle 0…1, δE, δA, δR rad, brake 0…1) for this step; updates ap."""
    psi, theta, gam, thetadot, gamdot = euler_and_rates(x)
    vs = x[5]
    r_yaw = -x[17]
    entry = ap[AP_ENTRY] > 0.5
    if entry:  # heading target: the phase's, or (NaN) the heading the phase starts with
        ap[AP_HDG] = psi if math.isnan(pf[PF_HDG]) else pf[PF_HDG]
    hdg_ref = ap[AP_HDG]
    # ---- elevator ----
    emode = int(pf[PF_ELEV])
    if emode == EM_FIXED:
        de = pf[PF_ELEV_DEG]
    else:
        if emode == EM_PITCH:
            theta_cmd = pf[PF_PITCH]
        elif emode == EM_IAS:
            err = ias - pf[PF_IAS]
            if entry:
                ap[AP_TH_I] = theta - g[G_KSPD] * err
            theta_cmd = ap[AP_TH_I] + g[G_KSPD] * err
            ap[AP_TH_I] = _clip(ap[AP_TH_I] + g[G_KSPDI] * err * dt, g[G_THMIN], g[G_THMAX])
        else:
            if emode == EM_ALT:
                vs_cmd = _clip(g[G_KH] * (pf[PF_ALT] - h_msl), -g[G_VSMAX], g[G_VSMAX])
            elif emode == EM_VS:
                vs_cmd = pf[PF_VS]
            else:  # flare
                vs_cmd = -max(agl, 0.0) / pf[PF_FLARE_TAU] + pf[PF_VS]
            err = vs_cmd - vs
            kvs = g[G_KFLARE] if emode == EM_FLARE else g[G_KVS]
            if entry:
                ap[AP_TH_I] = theta - kvs * err
            theta_cmd = ap[AP_TH_I] + kvs * err
            ap[AP_TH_I] = _clip(ap[AP_TH_I] + g[G_KVSI] * err * dt, g[G_THMIN], g[G_THMAX])
        theta_cmd = _clip(theta_cmd, g[G_THMIN], g[G_THMAX])
        e = theta - theta_cmd
        if entry:
            ap[AP_DE_I] = ap[AP_U + U_DE] - g[G_KTH] * e - g[G_KQ] * thetadot
        de = ap[AP_DE_I] + g[G_KTH] * e + g[G_KQ] * thetadot
        ap[AP_DE_I] = _clip(ap[AP_DE_I] + g[G_KTHI] * e * dt, p[P_DE_MIN], p[P_DE_MAX])
    # ---- throttle ----
    if pf[PF_THR_MODE] > 0.5:
        err = ias - pf[PF_IAS]
        if entry:
            ap[AP_THR_I] = ap[AP_U + U_THR] + g[G_KT] * err
        thr = ap[AP_THR_I] - g[G_KT] * err
        ap[AP_THR_I] = _clip(ap[AP_THR_I] - g[G_KTI] * err * dt, -0.2, 1.2)
    else:
        thr = pf[PF_THR]
    # ---- lateral ----
    lmode = int(pf[PF_LAT])
    if entry:
        ap[AP_PSI_I] = 0.0
    if lmode == LM_BANK:
        gam_ref = pf[PF_BANK]
    elif lmode == LM_HEADING:
        dpsi = wrap_pi(hdg_ref - psi)
        gam_ref = _clip(g[G_KPSI] * dpsi + ap[AP_PSI_I], -pf[PF_BANK_MAX], pf[PF_BANK_MAX])
        if abs(dpsi) < g[G_PSIBAND]:  # integral only near the heading (no wind-up in a turn)
            ap[AP_PSI_I] = _clip(ap[AP_PSI_I] + g[G_KPSII] * dpsi * dt, -0.1, 0.1)
    else:
        gam_ref = 0.0
    e_roll = gam - gam_ref
    # δA⁰ carries over phase changes (the aileron trim of the flight condition; a new bank
    # target acts through the proportional term, the surface rate limit keeps it smooth)
    if lmode == LM_GROUND:
        ap[AP_DA_I] = 0.0
    da = ap[AP_DA_I] + g[G_KA1] * e_roll + g[G_KA2] * gamdot
    if lmode != LM_GROUND and abs(e_roll) < g[G_ROLLBAND]:
        # δA⁰: the aileron a steady bank needs (roll due to yaw rate, sideslip); only near the
        # commanded bank, so a roll into a turn does not wind it up
        ap[AP_DA_I] = _clip(ap[AP_DA_I] + g[G_KAI] * e_roll * dt, -p[P_DA_MAX], p[P_DA_MAX])
    if lmode == LM_GROUND:
        dr = g[G_KG] * wrap_pi(psi - hdg_ref) + g[G_KGD] * r_yaw
        ap[AP_DR_I] = dr + g[G_KBETA] * beta  # tracks, for a bumpless lift-off
    else:
        if entry:
            ap[AP_DR_I] = ap[AP_U + U_DR] + g[G_KBETA] * beta
        dr = ap[AP_DR_I] - g[G_KBETA] * beta
        # slow integral that centres the ball: steady lateral specific force f_X → 0
        ap[AP_DR_I] = _clip(ap[AP_DR_I] + g[G_KAYI] * ap[AP_FX] * dt, -p[P_DR_MAX], p[P_DR_MAX])
    # ---- limits and rates ----
    ds = p[P_SURF_RATE] * dt
    u[U_THR] = _rate(_clip(thr, 0.0, 1.0), ap[AP_U + U_THR], p[P_THR_RATE] * dt)
    u[U_DE] = _rate(_clip(de, p[P_DE_MIN], p[P_DE_MAX]), ap[AP_U + U_DE], ds)
    u[U_DA] = _rate(_clip(da, -p[P_DA_MAX], p[P_DA_MAX]), ap[AP_U + U_DA], ds)
    u[U_DR] = _rate(_clip(dr, -p[P_DR_MAX], p[P_DR_MAX]), ap[AP_U + U_DR], ds)
    u[U_BRAKE] = pf[PF_BRAKE]
    for i in range(5):
        ap[AP_U + i] = u[i]
    ap[AP_ENTRY] = 0.0
