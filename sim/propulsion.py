"""Engine and propeller: thrust along the body Y axis (through the thrust point: sim.rigid_body).

T = δT·lapse(σ)·min(T_static, η(V)·P_max/V), lapse = (σ − 0.12)/0.88 (the piston engine's
power lapse with density ratio σ = ρ/ρ₀), η(V) the propeller efficiency interpolated in the
aircraft's table (``thrust.eta``/``eta_v_mps``), T_static the static thrust; zero at zero throttle.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sim.aircraft import (
    P_ETA,
    P_ETA_V,
    P_NETA,
    P_PMAX,
    P_TSTATIC,
)
from sim.atmosphere import RHO0_KGM3


@njit(cache=True, error_model="numpy", inline="always")
def thrust_n(p: np.ndarray, thr: float, v: float, rho: float) -> float:
    """Thrust along +Y_B (N) at throttle thr (0…1), true airspeed v (m/s) and density rho (kg/m³)."""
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
