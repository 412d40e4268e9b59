"""Earth model: radii, gravity, and the absolute rate of the ENU frame ω_L.

WGS-84 by default (meridian/prime-vertical radii, Somigliana normal gravity with latitude and
height, the Earth's rotation): the Earth a navigation computer under test assumes. The sphere
(the seed's: R = 6 371 000 m, constant g = 9.81 m/s²) stays as an explicit option
(``Earth(kind="sphere")`` / ``SPHERE``) for reproducing the seed's figures and for analytic tests.
Angles in rad, heights (above the ellipsoid) in m, velocities ENU in m/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numba import njit

from nav.constants import (
    G0,
    OMEGA_EARTH,
    R_EARTH,
    WGS84_A,
    WGS84_E2,
    WGS84_F,
    WGS84_GAMMA_E,
    WGS84_K,
    WGS84_M,
)
from nav.exceptions import HilnavError

#: NIMA TR8350.2 eq. (4-3): γ_h = γ(φ)[1 − (2/a)(1 + f + m − 2f sin²φ) h + (3/a²) h²]
_FREE_AIR_1 = 2.0 / WGS84_A
_FREE_AIR_2 = 3.0 / (WGS84_A * WGS84_A)


@njit(cache=True, inline="always")
def radii_scalar(code: int, radius: float, lat: float) -> tuple[float, float]:
    """(R_M, R_N) in m for one latitude; code 0 = sphere of ``radius``, 1 = WGS-84.

    The scalar (numba) twin of :meth:`Earth.radii`, for compiled loops.
    """
    if code == 0:
        return radius, radius
    s = math.sin(lat)
    w2 = 1.0 - WGS84_E2 * s * s
    w = math.sqrt(w2)
    return WGS84_A * (1.0 - WGS84_E2) / (w2 * w), WGS84_A / w


@njit(cache=True, inline="always")
def gravity_scalar(code: int, g: float, lat: float, h: float) -> float:
    """Plumb-bob gravity magnitude in m/s²; code 0 = constant ``g``, 1 = WGS-84 normal gravity
    with the second-order height term. The scalar (numba) twin of :meth:`Earth.gravity`."""
    if code == 0:
        return g
    s2 = math.sin(lat) ** 2
    g0 = WGS84_GAMMA_E * (1.0 + WGS84_K * s2) / math.sqrt(1.0 - WGS84_E2 * s2)
    return g0 * (1.0 - _FREE_AIR_1 * (1.0 + WGS84_F + WGS84_M - 2.0 * WGS84_F * s2) * h + _FREE_AIR_2 * h * h)


@dataclass(frozen=True)
class Earth:
    """Earth model parameters.

    kind: ``"wgs84"`` (the default: meridian/prime-vertical radii and Somigliana normal gravity
    with a free-air term; ``radius_m``/``g_mps2`` unused) or ``"sphere"`` (radius ``radius_m``,
    gravity ``g_mps2``: the seed's model, an explicit option for analytic tests).
    """

    kind: Literal["sphere", "wgs84"] = "wgs84"
    radius_m: float = R_EARTH
    g_mps2: float = G0
    rate_radps: float = OMEGA_EARTH

    def __post_init__(self) -> None:
        if self.kind not in ("sphere", "wgs84"):
            raise HilnavError(f"earth model kind {self.kind!r} unknown; allowed: 'sphere', 'wgs84'")
        if not (self.radius_m > 0 and self.g_mps2 > 0 and self.rate_radps >= 0):
            raise HilnavError("earth model needs radius_m > 0, g_mps2 > 0, rate_radps >= 0")

    @property
    def code(self) -> int:
        """0 for the sphere, 1 for WGS-84 (the integer numba kernels take)."""
        return 0 if self.kind == "sphere" else 1

    def radii(self, lat: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(R_M meridian, R_N prime vertical) radii of curvature in m."""
        lat = np.asarray(lat, dtype=float)
        if self.kind == "sphere":
            r = np.full_like(lat, self.radius_m)
            return r, r.copy()
        s2 = np.sin(lat) ** 2
        w = np.sqrt(1.0 - WGS84_E2 * s2)
        rn = WGS84_A / w
        rm = WGS84_A * (1.0 - WGS84_E2) / w**3
        return rm, rn

    def gravity(self, lat: np.ndarray | float, h: np.ndarray | float) -> np.ndarray:
        """Magnitude of gravity (plumb-bob, pointing down) in m/s²; WGS-84: Somigliana normal
        gravity with the second-order free-air reduction (valid in the atmosphere, |h| ≲ 20 km)."""
        lat = np.asarray(lat, dtype=float)
        h = np.asarray(h, dtype=float)
        if self.kind == "sphere":
            return np.full(np.broadcast(lat, h).shape, self.g_mps2)
        s2 = np.sin(lat) ** 2
        g0 = WGS84_GAMMA_E * (1.0 + WGS84_K * s2) / np.sqrt(1.0 - WGS84_E2 * s2)
        # second-order free-air reduction, NIMA TR8350.2 eq. (4-3) (as gravity_scalar)
        return g0 * (
            1.0 - _FREE_AIR_1 * (1.0 + WGS84_F + WGS84_M - 2.0 * WGS84_F * s2) * h + _FREE_AIR_2 * h * h
        )

    def omega_ie_l(self, lat: np.ndarray | float) -> np.ndarray:
        """Earth rate in ENU, rad/s: (0, U cos φ, U sin φ); shape (..., 3)."""
        lat = np.asarray(lat, dtype=float)
        u = self.rate_radps
        return np.stack([np.zeros_like(lat), u * np.cos(lat), u * np.sin(lat)], axis=-1)

    def omega_el_l(self, v_enu: np.ndarray, lat: np.ndarray | float, h: np.ndarray | float) -> np.ndarray:
        """Transport rate ω_EL in ENU, rad/s: (−V_N/(R_M+h), V_E/(R_N+h), V_E tan φ/(R_N+h))."""
        v = np.asarray(v_enu, dtype=float)
        lat = np.asarray(lat, dtype=float)
        h = np.asarray(h, dtype=float)
        rm, rn = self.radii(lat)
        ve, vn = v[..., 0], v[..., 1]
        return np.stack([-vn / (rm + h), ve / (rn + h), ve * np.tan(lat) / (rn + h)], axis=-1)

    def omega_l(self, v_enu: np.ndarray, lat: np.ndarray | float, h: np.ndarray | float) -> np.ndarray:
        """Absolute rate of the ENU frame ω_L = Ω_ie + ω_EL in ENU, rad/s (docs/method.md §6)."""
        return self.omega_ie_l(lat) + self.omega_el_l(v_enu, lat, h)

    def position_rates(
        self, v_enu: np.ndarray, lat: np.ndarray | float, h: np.ndarray | float
    ) -> np.ndarray:
        """(dφ/dt, dλ/dt, dh/dt) in rad/s, rad/s, m/s from ENU velocity."""
        v = np.asarray(v_enu, dtype=float)
        lat = np.asarray(lat, dtype=float)
        h = np.asarray(h, dtype=float)
        rm, rn = self.radii(lat)
        return np.stack(
            [v[..., 1] / (rm + h), v[..., 0] / ((rn + h) * np.cos(lat)), v[..., 2]], axis=-1
        )


#: the seed's spherical Earth (R = 6 371 km, g = 9.81 m/s²): an explicit option, not the default
SPHERE = Earth(kind="sphere")
#: WGS-84 (the default Earth everywhere)
WGS84 = Earth(kind="wgs84")


def specific_force_l(
    earth: Earth, dv_dt: np.ndarray, v_enu: np.ndarray, lat: np.ndarray | float, h: np.ndarray | float
) -> np.ndarray:
    """Ideal specific force in ENU, m/s²: f = dV/dt + (2Ω_ie + ω_EL) × V + (0, 0, g).

    ``dv_dt`` is the analytic derivative of the ENU velocity relative to Earth (docs/method.md §6).
    """
    v = np.asarray(v_enu, dtype=float)
    w = 2.0 * earth.omega_ie_l(lat) + earth.omega_el_l(v, lat, h)
    f = np.asarray(dv_dt, dtype=float) + np.cross(w, v)
    f[..., 2] += earth.gravity(lat, h)
    return f


def gyro_rate_b(
    c_bl: np.ndarray, omega_bl_b: np.ndarray, omega_l: np.ndarray
) -> np.ndarray:
    """Ideal gyro output ω_B = ω_{B−L} + C_L^B ω_L in body axes, rad/s (docs/method.md §6).

    ``c_bl``: C_B^L, shape (..., 3, 3); ``omega_bl_b``: body rate relative to L in B;
    ``omega_l``: absolute rate of L in L.
    """
    return np.asarray(omega_bl_b, dtype=float) + np.einsum("...ji,...j->...i", c_bl, omega_l)
