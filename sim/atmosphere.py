"""ICAO / ISA standard atmosphere (troposphere and lower stratosphere, −5 km … 20 km) and airspeeds.

Altitude h is geometric height above mean sea level, m; it is converted to geopotential
height H = R₀h/(R₀ + h) (R₀ = 6 356 766 m) before the ISA layer formulas.

Indicated airspeed is taken as **calibrated airspeed (CAS)** from the compressible
(subsonic, isentropic) pitot relations, with no instrument or position error:

    q_c = p·((1 + 0.2 M²)^3.5 − 1),   CAS = a₀·sqrt(5·((q_c/p₀ + 1)^(2/7) − 1))

At C172 speeds below 3 km CAS exceeds the incompressible V_TAS·sqrt(ρ/ρ₀) (= EAS) by < 0.2 %.
The numpy functions validate their input and raise HilnavError; the ``*_scalar`` numba
functions are for the flight kernel and clip h into the valid range instead.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from nav.exceptions import HilnavError

T0_K = 288.15  #: sea-level temperature, K
P0_PA = 101_325.0  #: sea-level pressure, Pa
RHO0_KGM3 = 1.225  #: sea-level density, kg/m³
LAPSE_K_PER_M = 0.0065  #: tropospheric lapse rate, K/m
R_AIR = 287.05287  #: specific gas constant of dry air, J/(kg·K)
G_ISA = 9.80665  #: ISA standard gravity, m/s²
GAMMA_AIR = 1.4  #: ratio of specific heats
A0_MPS = math.sqrt(GAMMA_AIR * R_AIR * T0_K)  #: sea-level speed of sound, m/s (340.294)
R_GEOPOT_M = 6_356_766.0  #: Earth radius used for geopotential height, m
H_TROPOPAUSE_M = 11_000.0  #: geopotential, m
T_TROPOPAUSE_K = T0_K - LAPSE_K_PER_M * H_TROPOPAUSE_M
P_TROPOPAUSE_PA = P0_PA * (T_TROPOPAUSE_K / T0_K) ** (G_ISA / (LAPSE_K_PER_M * R_AIR))
H_MIN_M = -5_000.0  #: lowest valid geometric altitude, m
H_MAX_M = 20_000.0  #: highest valid geometric altitude, m

_EXP_TROP = G_ISA / (LAPSE_K_PER_M * R_AIR)


class Isa(NamedTuple):
    """ISA state: temperature K, pressure Pa, density kg/m³, speed of sound m/s."""

    temperature_k: np.ndarray
    pressure_pa: np.ndarray
    density_kgm3: np.ndarray
    sound_speed_mps: np.ndarray


def _check_alt(h_m: np.ndarray, what: str = "altitude") -> np.ndarray:
    h = np.asarray(h_m, dtype=float)
    if not np.all(np.isfinite(h)):
        raise HilnavError(f"atmosphere: {what} contains NaN or inf")
    if np.any(h < H_MIN_M) or np.any(h > H_MAX_M):
        bad = float(h.flat[int(np.argmax((h < H_MIN_M) | (h > H_MAX_M)))])
        raise HilnavError(
            f"atmosphere: {what} {bad:.1f} m outside the ISA model range [{H_MIN_M:.0f}, {H_MAX_M:.0f}] m"
        )
    return h


def isa(h_m: np.ndarray | float) -> Isa:
    """ISA at geometric altitude h (m, MSL); vectorised."""
    h = _check_alt(h_m)
    hg = R_GEOPOT_M * h / (R_GEOPOT_M + h)
    trop = hg <= H_TROPOPAUSE_M
    t = np.where(trop, T0_K - LAPSE_K_PER_M * hg, T_TROPOPAUSE_K)
    p = np.where(
        trop,
        P0_PA * (np.maximum(t, 1.0) / T0_K) ** _EXP_TROP,
        P_TROPOPAUSE_PA * np.exp(-G_ISA * (hg - H_TROPOPAUSE_M) / (R_AIR * T_TROPOPAUSE_K)),
    )
    rho = p / (R_AIR * t)
    a = np.sqrt(GAMMA_AIR * R_AIR * t)
    return Isa(t, p, rho, a)


def _check_speed(v: np.ndarray, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if not np.all(np.isfinite(v)) or np.any(v < 0.0):
        raise HilnavError(f"atmosphere: {what} must be finite and >= 0 m/s")
    return v


def cas_from_tas(tas_mps: np.ndarray | float, h_m: np.ndarray | float) -> np.ndarray:
    """Calibrated (≈ indicated) airspeed, m/s, from true airspeed at altitude h (subsonic)."""
    tas = _check_speed(tas_mps, "true airspeed")
    s = isa(h_m)
    mach = tas / s.sound_speed_mps
    if np.any(mach >= 1.0):
        raise HilnavError("atmosphere: true airspeed is supersonic; only subsonic CAS is modelled")
    qc = s.pressure_pa * ((1.0 + 0.2 * mach**2) ** 3.5 - 1.0)
    return A0_MPS * np.sqrt(5.0 * ((qc / P0_PA + 1.0) ** (2.0 / 7.0) - 1.0))


def tas_from_cas(cas_mps: np.ndarray | float, h_m: np.ndarray | float) -> np.ndarray:
    """True airspeed, m/s, from calibrated airspeed at altitude h (exact inverse of cas_from_tas)."""
    cas = _check_speed(cas_mps, "calibrated airspeed")
    s = isa(h_m)
    qc = P0_PA * ((1.0 + 0.2 * (cas / A0_MPS) ** 2) ** 3.5 - 1.0)
    mach = np.sqrt(5.0 * ((qc / s.pressure_pa + 1.0) ** (2.0 / 7.0) - 1.0))
    if np.any(mach >= 1.0):
        raise HilnavError("atmosphere: calibrated airspeed gives a supersonic true airspeed")
    return mach * s.sound_speed_mps


def eas_from_tas(tas_mps: np.ndarray | float, h_m: np.ndarray | float) -> np.ndarray:
    """Equivalent airspeed V_TAS·sqrt(ρ/ρ₀), m/s (the seed's incompressible IAS)."""
    tas = _check_speed(tas_mps, "true airspeed")
    return tas * np.sqrt(isa(h_m).density_kgm3 / RHO0_KGM3)


@njit(cache=True, error_model="numpy")
def isa_scalar(h_m: float) -> tuple[float, float, float, float]:
    """(T K, p Pa, ρ kg/m³, a m/s) at geometric altitude h (m), h clipped to [−5, 20] km."""
    h = min(max(h_m, H_MIN_M), H_MAX_M)
    hg = R_GEOPOT_M * h / (R_GEOPOT_M + h)
    if hg <= H_TROPOPAUSE_M:
        t = T0_K - LAPSE_K_PER_M * hg
        p = P0_PA * (t / T0_K) ** _EXP_TROP
    else:
        t = T_TROPOPAUSE_K
        p = P_TROPOPAUSE_PA * math.exp(-G_ISA * (hg - H_TROPOPAUSE_M) / (R_AIR * T_TROPOPAUSE_K))
    return t, p, p / (R_AIR * t), math.sqrt(GAMMA_AIR * R_AIR * t)


@njit(cache=True, error_model="numpy")
def isa_temperature_scalar(h_m: float) -> float:
    """ISA temperature, K, at geometric altitude h (m), clipped as :func:`isa_scalar` (no power
    law: with a density known to rounding, p = ρ·R·T gives the pressure for the price of a division)."""
    h = min(max(h_m, H_MIN_M), H_MAX_M)
    hg = R_GEOPOT_M * h / (R_GEOPOT_M + h)
    return T0_K - LAPSE_K_PER_M * hg if hg <= H_TROPOPAUSE_M else T_TROPOPAUSE_K


@njit(cache=True, error_model="numpy")
def cas_scalar(tas_mps: float, p_pa: float, a_mps: float) -> float:
    """CAS, m/s, from TAS and the local static pressure and speed of sound (subsonic)."""
    mach = tas_mps / a_mps
    y = 1.0 + 0.2 * mach * mach
    qc = p_pa * (y * y * y * math.sqrt(y) - 1.0)  # y^3.5 without a power law
    return A0_MPS * math.sqrt(5.0 * ((qc / P0_PA + 1.0) ** (2.0 / 7.0) - 1.0))


@njit(cache=True, error_model="numpy")
def dln_density_dh_scalar(h_m: float) -> float:
    """d(ln ρ)/dh, 1/m, at geometric altitude h (clipped to [−5, 20] km)."""
    h = min(max(h_m, H_MIN_M), H_MAX_M)
    hg = R_GEOPOT_M * h / (R_GEOPOT_M + h)
    dhg_dh = (R_GEOPOT_M / (R_GEOPOT_M + h)) ** 2
    if hg <= H_TROPOPAUSE_M:
        t = T0_K - LAPSE_K_PER_M * hg
        return -(_EXP_TROP - 1.0) * LAPSE_K_PER_M / t * dhg_dh
    return -G_ISA / (R_AIR * T_TROPOPAUSE_K) * dhg_dh


@njit(cache=True, error_model="numpy")
def dln_density_dh2_scalar(h_m: float) -> float:
    """d²(ln ρ)/dh², 1/m², at geometric altitude h; 0 outside [−5, 20] km (where ρ is held).

    With :func:`dln_density_dh_scalar` this gives ρ(h + Δ) = ρ(h)·(1 + a₁Δ + (a₁² + a₂)Δ²/2)
    + O(Δ³) (a₁ = d ln ρ/dh, a₂ = d² ln ρ/dh²) within a layer."""
    if h_m < H_MIN_M or h_m > H_MAX_M:
        return 0.0
    r = R_GEOPOT_M / (R_GEOPOT_M + h_m)
    hg = R_GEOPOT_M * h_m / (R_GEOPOT_M + h_m)
    g1 = r * r  # dH/dh
    g2 = -2.0 * r * r * r / R_GEOPOT_M  # d²H/dh²
    if hg <= H_TROPOPAUSE_M:
        t = T0_K - LAPSE_K_PER_M * hg
        c = (_EXP_TROP - 1.0) * LAPSE_K_PER_M / t  # d ln ρ/dH = −c
        return -c * (LAPSE_K_PER_M / t) * g1 * g1 - c * g2
    return -G_ISA / (R_AIR * T_TROPOPAUSE_K) * g2
