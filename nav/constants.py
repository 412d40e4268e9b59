"""Physical constants and unit conversions (SI inside; device units only at the edges)."""

from __future__ import annotations

import math

#: Earth radius of the seed's spherical Earth, m
R_EARTH = 6_371_000.0
#: Earth rotation rate, rad/s
OMEGA_EARTH = 7.292115e-5
#: constant gravity of the seed's model, m/s² (the simulator and the INS use the same value)
G0 = 9.81

#: WGS-84 ellipsoid
WGS84_A = 6_378_137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
#: Somigliana normal-gravity constants (WGS-84)
WGS84_GAMMA_E = 9.7803253359
WGS84_K = 0.00193185265241
WGS84_M = 0.00344978650684

FT = 0.3048  #: m per international foot, exact
KNOT = 1852.0 / 3600.0  #: m/s per knot, exact
LBF = 4.4482216152605  #: N per pound-force
LB = 0.45359237  #: kg per pound, exact
SLUG_FT2 = 1.3558179483314004  #: kg·m² per slug·ft²

DEG = math.pi / 180.0  #: rad per degree
DEG_PER_H = DEG / 3600.0  #: rad/s per °/h
DEG_PER_SQRT_H = DEG / 60.0  #: rad/√s per °/√h (ARW)
MG = G0 * 1e-3  #: m/s² per milli-g (with the model's g)

NS_PER_S = 1_000_000_000
