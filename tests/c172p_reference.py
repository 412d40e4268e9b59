"""An independent level-flight trim of JSBSim's c172p from JSBSim's own data, for the flight-model tests.

Transcribed from JSBSim's ``aircraft/c172p/c172p.xml`` (JSBSim-Team/jsbsim; flaps up, no ground
effect, stall hysteresis off): the C_L(α) table ``CLwbh``, C_D = ``CDo`` 0.027 + ``CDwbh``(α),
``CLDe`` 0.43, the pitching moment ``Cmo`` 0.1 + ``Cmalpha`` −1.8·α + ``Cmde`` −1.122·δe about
the aerodynamic reference point (AERORP x 43.2 in, z 59.4 in), the propeller at x −37.7 in,
z 26.6 in thrusting along the body x axis, the mass balance (empty 1500 lb at x 41, z 36.5 in;
point masses at the seats, baggage, wing tanks). Wing area 174 ft², chord 4.9 ft.

Level flight (γ = 0, pitch = α, no rates) at true airspeed V and density ρ: the body-axis force
balance and the pitching moment about the CG give (α, δe, T) — what the project's trim must
reproduce within the issue-13 tolerances. Nothing here uses sim.aero or sim.rigid_body.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import fsolve

IN, LB, FT = 0.0254, 0.45359237, 0.3048
S_M2, CBAR_M = 174 * FT**2, 4.9 * FT
G = 9.81  # the flight model's gravity (nav.constants.G0)
A_CL = [-0.09, 0, 0.09, 0.1, 0.12, 0.14, 0.16, 0.17, 0.19, 0.21, 0.24, 0.26, 0.28, 0.3, 0.32, 0.34, 0.36]
CL_TAB = [-0.22, 0.25, 0.73, 0.83, 0.92, 1.02, 1.08, 1.13, 1.19, 1.25, 1.35, 1.44, 1.47, 1.43, 1.38, 1.3,
          1.15]
A_CD = np.radians(np.arange(-5.0, 21.0))  # the table's rows, every degree from −5° to 20°
CD_TAB = [0.00407143, 0.0013424, 8.96747e-05, 0.000313268, 0.00201318, 0.0051894, 0.00993967, 0.0162201,
          0.0240308, 0.0333717, 0.0442427, 0.056644, 0.0705754, 0.086037, 0.096239, 0.106859, 0.118034,
          0.129765, 0.142366, 0.156452, 0.172732, 0.178209, 0.171598, 0.161786, 0.147493, 0.109678]
ARP_IN = (43.2, 59.4)  # x aft, z up
PROP_IN = (-37.7, 26.6)
EMPTY = (1500.0, 41.0, 36.5)  # lb, x in, z in
#: JSBSim's point-mass locations (x, z in; the y offsets do not enter the pitch balance)
STATIONS_IN = {"pilot": (36.0, 24.0), "copilot": (36.0, 24.0), "rear_left": (70.0, 24.0),
               "rear_right": (70.0, 24.0), "baggage": (95.0, 24.0), "fuel_left": (56.0, 59.4),
               "fuel_right": (56.0, 59.4)}


def mass_and_cg(loading_lb: dict[str, float]) -> tuple[float, float, float]:
    """(mass kg, CG x in, CG z in) of the empty aircraft plus ``loading_lb`` (station → lb)."""
    w, x, z = EMPTY[0], EMPTY[0] * EMPTY[1], EMPTY[0] * EMPTY[2]
    for k, lb in loading_lb.items():
        sx, sz = STATIONS_IN[k]
        w, x, z = w + lb, x + lb * sx, z + lb * sz
    return w * LB, x / w, z / w


def level_trim(v_tas: float, rho: float, loading_lb: dict[str, float]) -> tuple[float, float, float]:
    """(α rad, δe rad with δe > 0 trailing edge down, thrust N) of level flight."""
    mass, cgx, cgz = mass_and_cg(loading_lb)
    q = 0.5 * rho * v_tas**2
    # CG-relative arms in body axes (x forward, z down) from the structural (x aft, z up) frame
    ax_, az_ = -(ARP_IN[0] - cgx) * IN, -(ARP_IN[1] - cgz) * IN
    pz = -(PROP_IN[1] - cgz) * IN

    def res(z: np.ndarray) -> list[float]:
        a, de, t = z
        lift = q * S_M2 * (np.interp(a, A_CL, CL_TAB) + 0.43 * de)
        drag = q * S_M2 * (0.027 + np.interp(a, A_CD, CD_TAB))
        fx_a = lift * math.sin(a) - drag * math.cos(a)
        fz_a = -lift * math.cos(a) - drag * math.sin(a)
        w = mass * G
        m_cg = q * S_M2 * CBAR_M * (0.1 - 1.8 * a - 1.122 * de) + (az_ * fx_a - ax_ * fz_a) + pz * t
        return [(fx_a + t - w * math.sin(a)) / w, (fz_a + w * math.cos(a)) / w, m_cg / (q * S_M2 * CBAR_M)]

    a, de, t = fsolve(res, [0.05, 0.0, 1000.0], xtol=1e-13)
    return float(a), float(de), float(t)
