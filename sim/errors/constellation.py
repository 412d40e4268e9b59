"""GNSS satellite visibility and dilution of precision: a seeded GPS-like constellation.

The model (error-model file ``[gnss.constellation]``, :class:`sim.errors.model_file.Constellation`):
``planes`` orbital planes (ascending nodes spaced 360°/planes) of ``per_plane`` satellites on
circular orbits of semi-major axis 26 559.7 km (a 12-sidereal-hour period, the GPS orbit) at
``inclination_deg``; slots spaced evenly along each plane, neighbouring planes offset by
360°/(planes·per_plane). The seed rotates the whole pattern (one uniform node angle and one
uniform argument of latitude, the named stream ``gnss/constellation``) and moves each
satellite off its slot by up to ±``slot_jitter_deg`` (uniform), so that each seed flies another
geometry. A satellite is visible at an epoch when its elevation above the receiver's local
horizon (WGS-84 geodetic up) is at least ``elevation_mask_deg``. With the visible satellites' unit
line-of-sight vectors e_i (ENU) the geometry matrix has rows (−e_i, 1); Q = (GᵀG)⁻¹ gives
EDOP = √Q_EE, NDOP = √Q_NN, VDOP = √Q_UU, HDOP = √(Q_EE + Q_NN), PDOP = √(HDOP² + VDOP²).
Fewer than 4 visible satellites: no fix (DOPs are +inf).

``sim.errors.gnss`` evaluates the geometry at the first epoch of each second and holds it for that
second's epochs. The GNSS position noise the error model applies is σ_axis · DOP_axis(t) / ref_dop_axis
(``ref_dop_enu``: the geometry the model's ``[gnss.position] sigma_m`` refers to), so the
satellite count, the DOPs and the GST σ a receiver prints describe the noise actually in the
fix (``sim.errors.gnss``). Earth rotation enters the receiver-to-satellite geometry (the
satellites are propagated in inertial space, the receiver rotates with the Earth); time is the
scene's clock (ns since its start), so the geometry depends only on the seed and the trajectory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from nav.constants import DEG, OMEGA_EARTH, WGS84_A, WGS84_E2
from sim.errors.streams import Stream

#: GPS: semi-major axis, m (IS-GPS-200 nominal), and Earth's gravitational constant, m³/s²
GPS_A_M = 26_559_700.0
GM_EARTH = 3.986005e14


@dataclass(frozen=True)
class Dops:
    """Per-epoch visibility and DOPs: num_sv (M,) int; edop, ndop, vdop, hdop, pdop (M,)."""

    num_sv: np.ndarray
    edop: np.ndarray
    ndop: np.ndarray
    vdop: np.ndarray
    hdop: np.ndarray
    pdop: np.ndarray


class ConstellationGeometry:
    """The seeded satellites of one run; :meth:`dops` at epochs and receiver positions."""

    def __init__(self, cfg: object, seed: int) -> None:
        planes, per = int(cfg.planes), int(cfg.per_plane)  # type: ignore[attr-defined]
        st = Stream(seed, "gnss/constellation")
        raan0, u0 = 2 * np.pi * st.uniform(), 2 * np.pi * st.uniform()
        jit = float(cfg.slot_jitter_deg) * DEG  # type: ignore[attr-defined]
        n = planes * per
        p = np.repeat(np.arange(planes), per)
        s = np.tile(np.arange(per), planes)
        self.raan = raan0 + 2 * np.pi * p / planes
        jitter = np.array([(2.0 * st.uniform() - 1.0) * jit for _ in range(n)])
        self.u0 = u0 + 2 * np.pi * s / per + 2 * np.pi * p / n + jitter
        self.inc = float(cfg.inclination_deg) * DEG  # type: ignore[attr-defined]
        self.rate = np.sqrt(GM_EARTH / GPS_A_M**3)  # rad/s along the orbit
        self.sin_mask = np.sin(float(cfg.elevation_mask_deg) * DEG)  # type: ignore[attr-defined]

    def satellites_ecef(self, t_s: np.ndarray) -> np.ndarray:
        """Satellite positions in ECEF (M, n, 3), m, at times t_s (M,) s."""
        u = self.u0[None, :] + self.rate * t_s[:, None]
        om = self.raan[None, :] - OMEGA_EARTH * t_s[:, None]  # the node in the rotating frame
        cu, su, co, so = np.cos(u), np.sin(u), np.cos(om), np.sin(om)
        ci, si = np.cos(self.inc), np.sin(self.inc)
        return GPS_A_M * np.stack([cu * co - su * ci * so, cu * so + su * ci * co, su * si], axis=-1)

    def dops(self, t_ns: np.ndarray, lat: np.ndarray, lon: np.ndarray, h: np.ndarray) -> Dops:
        """Visibility and DOPs at epochs t_ns (M,) of receivers at geodetic lat, lon (rad), h (m)."""
        t_s = np.asarray(t_ns, dtype=np.int64) * 1e-9
        out = np.empty((len(t_s), 6))
        _dop_kernel(t_s, np.asarray(lat, float), np.asarray(lon, float), np.asarray(h, float), self.u0,
                    self.raan, self.rate, self.inc, self.sin_mask, out)
        return Dops(out[:, 0].astype(np.int64), out[:, 1], out[:, 2], out[:, 3], out[:, 4], out[:, 5])


@njit(cache=True, fastmath=False)
def _dop_kernel(t_s: np.ndarray, lat: np.ndarray, lon: np.ndarray, h: np.ndarray, u0: np.ndarray,
                raan: np.ndarray, rate: float, inc: float, sin_mask: float, out: np.ndarray) -> None:
    """Per epoch: (number visible, EDOP, NDOP, VDOP, HDOP, PDOP) into ``out`` (M, 6); the same
    geometry as :meth:`ConstellationGeometry.satellites_ecef`, one epoch at a time."""
    ci, si = math.cos(inc), math.sin(inc)
    cu0, su0, cn0, sn0 = np.cos(u0), np.sin(u0), np.cos(raan), np.sin(raan)
    a = np.empty((4, 4))
    for k in range(t_s.shape[0]):
        # u = u0 + rate·t, node = raan − Ω·t by the angle-addition formulas: 4 sines per epoch,
        # not 4 per satellite
        cr, sr = math.cos(rate * t_s[k]), math.sin(rate * t_s[k])
        ce, se = math.cos(OMEGA_EARTH * t_s[k]), math.sin(OMEGA_EARTH * t_s[k])
        sl, cl, so, co = math.sin(lat[k]), math.cos(lat[k]), math.sin(lon[k]), math.cos(lon[k])
        rn = WGS84_A / math.sqrt(1.0 - WGS84_E2 * sl * sl)
        rx, ry, rz = (rn + h[k]) * cl * co, (rn + h[k]) * cl * so, (rn * (1.0 - WGS84_E2) + h[k]) * sl
        a[:, :] = 0.0
        nvis = 0
        for j in range(u0.shape[0]):
            cu, su = cu0[j] * cr - su0[j] * sr, su0[j] * cr + cu0[j] * sr
            cw, sw = cn0[j] * ce + sn0[j] * se, sn0[j] * ce - cn0[j] * se
            dx = GPS_A_M * (cu * cw - su * ci * sw) - rx
            dy = GPS_A_M * (cu * sw + su * ci * cw) - ry
            dz = GPS_A_M * (su * si) - rz
            inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
            dx, dy, dz = dx * inv, dy * inv, dz * inv
            up = cl * co * dx + cl * so * dy + sl * dz
            if up < sin_mask:
                continue
            nvis += 1
            g0 = so * dx - co * dy  # −e
            g1 = sl * co * dx + sl * so * dy - cl * dz  # −n
            g = (g0, g1, -up, 1.0)
            for r in range(4):
                for c in range(4):
                    a[r, c] += g[r] * g[c]
        out[k, 0] = nvis
        if nvis < 4:
            for i in range(1, 6):
                out[k, i] = math.inf
            continue
        q = np.linalg.inv(a)
        out[k, 1], out[k, 2], out[k, 3] = math.sqrt(q[0, 0]), math.sqrt(q[1, 1]), math.sqrt(q[2, 2])
        out[k, 4] = math.sqrt(q[0, 0] + q[1, 1])
        out[k, 5] = math.sqrt(q[0, 0] + q[1, 1] + q[2, 2])
