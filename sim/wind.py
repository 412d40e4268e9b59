"""Wind: mean wind (optional log-law shear) + a 3-axis random process, exactly discretised.

W^L(t) = W̄(h) + w(t), ENU, m/s; the aircraft sees V_TAS = V − W (docs/method.md §5).

Turbulence options (``turbulence``):

- ``"none"``: mean wind only (w ≡ 0, nothing random is drawn).
- ``"gauss_markov"``: each ENU axis first-order Gauss–Markov, R(τ) = σ² e^{−|τ|/τ_c},
  discretised exactly: x_{k+1} = a x_k + σ sqrt(1 − a²) η_k, a = e^{−T/τ_c}.
- ``"dryden"``: MIL-F-8785C Dryden forms with the frozen-field time constants τ = L/V
  (V = true airspeed, floored at 5 m/s):
  H_u = σ_u sqrt(τ_u) / (1 + τ_u s), H_v,w = σ sqrt(τ) (1 + √3 τ s)/(1 + τ s)²,
  driven by unit-intensity white noise (equivalent to the σ sqrt(L/(πV)) form driven by
  intensity π). u is an exact AR(1); v and w are the 2-state canonical realisation sampled
  exactly: with the states scaled to unit stationary variance, Φ = e^{−x}[[1+x, x],[−x, 1−x]]
  (x = T/τ) and Q_d = I − Φ Φᵀ (= ∫ e^{As} B Bᵀ e^{Aᵀs} ds for a stationary start), and
  the output is y = σ (s₁ + √3 s₂)/2. τ and σ are recomputed every step (slowly varying V, h);
  the scaled states keep unit variance through such changes. Low altitude (h < 1000 ft AGL):
  L_w = h, L_u = L_v = h/(0.177 + 0.000823 h)^1.2, σ_w = 0.1·W20,
  σ_u = σ_v = σ_w/(0.177 + 0.000823 h)^0.4 (h in ft, floored at 10 ft); above 2000 ft
  isotropic σ_high with L = 1750 ft; linear blend in between. Axes: u along the mean wind
  (toward which it blows; North when there is no mean wind), v horizontal to its right, w up.

Random streams: each turbulence axis has its own named stream (``wind/u``, ``wind/v``,
``wind/w``) derived from the scene's master seed (sim.errors.streams: SHA-256 spawn keys,
SFC64, the compiled ziggurat), so adding or removing any other random component never changes
the wind realisation (and vice versa). The flight draws one row of normals per 10 ms control
step (sim.flight steps the wind there).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from numba import njit
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from nav.constants import FT, KNOT
from nav.exceptions import HilnavError
from sim.errors.streams import Stream

#: Dryden intensities: (W20 wind at 20 ft in m/s, σ above 2000 ft in m/s)
DRYDEN_INTENSITY = {
    "light": (15.0 * KNOT, 5.0 * FT),
    "moderate": (30.0 * KNOT, 10.0 * FT),
    "severe": (45.0 * KNOT, 21.0 * FT),
}
V_MIN_TURB_MPS = 5.0  #: floor of the airspeed in τ = L/V (on the ground the field is frozen)
H_REF_SHEAR_M = 20.0 * FT
H_MAX_SHEAR_M = 1000.0 * FT
N_NORMALS = 5  #: normals per step: u, v1, v2, w1, w2

# slots of the wind parameter vector
(
    W_KIND,
    W_MEAN_E,
    W_MEAN_N,
    W_SHEAR,
    W_Z0,
    W_SIG_E,
    W_SIG_N,
    W_SIG_U,
    W_TAU_E,
    W_TAU_N,
    W_TAU_U,
    W_W20,
    W_SIGHI,
    W_DIR_E,
    W_DIR_N,
) = range(15)
N_WPARAMS = 15
KIND_NONE, KIND_GM, KIND_DRYDEN = 0, 1, 2


_Pos = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
_NonNeg = Annotated[float, Field(ge=0.0, le=20.0, allow_inf_nan=False)]


class WindModel(BaseModel):
    """Wind configuration (what a scene's ``[wind]`` table maps onto); SI units in the keys."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    mean_speed_mps: float = Field(0.0, ge=0.0, le=60.0, allow_inf_nan=False)
    mean_from_deg: float = Field(0.0, ge=0.0, lt=360.0, allow_inf_nan=False)
    shear: bool = False
    roughness_m: float = Field(0.15 * FT, gt=0.0, lt=6.0)
    turbulence: Literal["none", "gauss_markov", "dryden"] = "none"
    gm_sigma_mps: tuple[_NonNeg, _NonNeg, _NonNeg] = (1.0, 1.0, 1.0)
    gm_tau_s: tuple[_Pos, _Pos, _Pos] = (20.0, 20.0, 20.0)
    dryden_intensity: Literal["light", "moderate", "severe"] = "light"
    dryden_w20_mps: float | None = Field(None, ge=0.0, le=60.0)
    dryden_sigma_high_mps: float | None = Field(None, ge=0.0, le=20.0)

    @property
    def random(self) -> bool:
        return self.turbulence != "none"

    def params(self) -> np.ndarray:
        """Pack into the float64 vector read by :func:`wind_step` (slots W_*)."""
        p = np.zeros(N_WPARAMS)
        p[W_KIND] = {"none": KIND_NONE, "gauss_markov": KIND_GM, "dryden": KIND_DRYDEN}[self.turbulence]
        to = math.radians(self.mean_from_deg) + math.pi  # direction the air moves toward
        p[W_MEAN_E], p[W_MEAN_N] = self.mean_speed_mps * math.sin(to), self.mean_speed_mps * math.cos(to)
        p[W_SHEAR], p[W_Z0] = float(self.shear), self.roughness_m
        p[W_SIG_E : W_SIG_U + 1] = self.gm_sigma_mps
        p[W_TAU_E : W_TAU_U + 1] = self.gm_tau_s
        w20, sig_hi = DRYDEN_INTENSITY[self.dryden_intensity]
        p[W_W20] = w20 if self.dryden_w20_mps is None else self.dryden_w20_mps
        p[W_SIGHI] = sig_hi if self.dryden_sigma_high_mps is None else self.dryden_sigma_high_mps
        if self.mean_speed_mps > 0.0:
            p[W_DIR_E], p[W_DIR_N] = math.sin(to), math.cos(to)
        else:
            p[W_DIR_E], p[W_DIR_N] = 0.0, 1.0
        return p


def wind_from_dict(data: dict, source: str = "<dict>") -> WindModel:
    """Validate a ``[wind]`` mapping; HilnavError names the source and key."""
    try:
        return WindModel.model_validate(data)
    except ValidationError as exc:
        e = exc.errors()[0]
        raise HilnavError(f"{source}: key 'wind.{'.'.join(map(str, e['loc']))}': {e['msg']}") from None


class WindNoise:
    """Draws the unit normals of the three turbulence streams in blocks (rows = control steps).

    Each axis is the named stream ``wind/u|v|w`` (:class:`sim.errors.streams.Stream`: SFC64
    and numpy's ziggurat, compiled; numpy's ``Generator(SFC64(sim.errors.streams.stream_seed(...)))`` is the
    oracle), ≈ 2.5 ns a draw against ≈ 15 ns through numpy's Generator."""

    def __init__(self, seed: int) -> None:
        self._streams = [Stream(seed, f"wind/{ax}") for ax in "uvw"]
        self._buf = np.empty(0)

    def draw(self, n: int) -> np.ndarray:
        """(n, 5) normals: column 0 from wind/u, 1–2 from wind/v, 3–4 from wind/w (row-major
        pairs: row i takes draws 2i, 2i+1 of its stream)."""
        out = np.empty((n, N_NORMALS))
        if len(self._buf) < 2 * n:
            self._buf = np.empty(2 * n)
        u, v, w = self._streams
        out[:, 0] = u.normals(n, self._buf)
        out[:, 1:3] = v.normals(2 * n, self._buf).reshape(n, 2)
        out[:, 3:5] = w.normals(2 * n, self._buf).reshape(n, 2)
        return out


@njit(cache=True, error_model="numpy")
def _dryden_low(h_ft: float, sw_fts: float) -> tuple[float, float, float, float]:
    d = 0.177 + 0.000823 * h_ft
    return sw_fts / d**0.4, sw_fts, h_ft / d**1.2, h_ft


@njit(cache=True, error_model="numpy")
def dryden_scales(wp: np.ndarray, agl_m: float) -> tuple[float, float, float, float]:
    """(σ_uv, σ_w m/s, L_uv, L_w m) of the Dryden model at height agl_m above ground."""
    h = max(agl_m / FT, 10.0)
    sw_low = 0.1 * wp[W_W20] / FT  # ft/s
    sig_hi, l_hi = wp[W_SIGHI] / FT, 1750.0
    if h <= 1000.0:
        su, sw, lu, lw = _dryden_low(h, sw_low)
    elif h >= 2000.0:
        su, sw, lu, lw = sig_hi, sig_hi, l_hi, l_hi
    else:
        f = (h - 1000.0) / 1000.0
        su0, sw0, lu0, lw0 = _dryden_low(1000.0, sw_low)
        su, sw = su0 + f * (sig_hi - su0), sw0 + f * (sig_hi - sw0)
        lu, lw = lu0 + f * (l_hi - lu0), lw0 + f * (l_hi - lw0)
    return su * FT, sw * FT, lu * FT, lw * FT


@njit(cache=True, error_model="numpy")
def _ar1(s: float, x: float, eta: float) -> float:
    a = math.exp(-x)
    return a * s + math.sqrt(-math.expm1(-2.0 * x)) * eta


@njit(cache=True, error_model="numpy")
def _dryden2(ws: np.ndarray, i: int, x: float, e1: float, e2: float) -> None:
    """Advance the unit-variance 2-state Dryden v/w filter at ws[i:i+2] by x = T/τ, exactly."""
    e = math.exp(-x)
    e2x = e * e
    s1, s2 = ws[i], ws[i + 1]
    q11 = -math.expm1(-2.0 * x) - e2x * (2.0 * x + 2.0 * x * x)
    q12 = 2.0 * e2x * x * x
    q22 = -math.expm1(-2.0 * x) + e2x * (2.0 * x - 2.0 * x * x)
    l11 = math.sqrt(max(q11, 0.0))
    l21 = q12 / l11 if l11 > 0.0 else 0.0
    l22 = math.sqrt(max(q22 - l21 * l21, 0.0))
    ws[i] = e * ((1.0 + x) * s1 + x * s2) + l11 * e1
    ws[i + 1] = e * (-x * s1 + (1.0 - x) * s2) + l21 * e1 + l22 * e2


@njit(cache=True, error_model="numpy")
def mean_wind(wp: np.ndarray, agl_m: float) -> tuple[float, float]:
    """Mean wind (E, N) m/s at height agl_m (log-law shear if enabled)."""
    if wp[W_SHEAR] > 0.5:
        z0 = wp[W_Z0]
        h = min(max(agl_m, z0), H_MAX_SHEAR_M)
        f = math.log(h / z0) / math.log(H_REF_SHEAR_M / z0)
        return wp[W_MEAN_E] * f, wp[W_MEAN_N] * f
    return wp[W_MEAN_E], wp[W_MEAN_N]


@njit(cache=True, error_model="numpy")
def wind_init(wp: np.ndarray, ws: np.ndarray, eta: np.ndarray) -> None:
    """Stationary start of the scaled turbulence states ws[0:5] from 5 unit normals."""
    for i in range(N_NORMALS):
        ws[i] = eta[i] if wp[W_KIND] != KIND_NONE else 0.0


@njit(cache=True, error_model="numpy")
def wind_step(
    wp: np.ndarray, ws: np.ndarray, tas_mps: float, agl_m: float, dt: float, eta: np.ndarray, out: np.ndarray
) -> None:
    """Write W^L at the current state into out[0:3] (ENU, m/s), then advance ws by dt (s)."""
    me, mn = mean_wind(wp, agl_m)
    kind = wp[W_KIND]
    if kind == KIND_GM:
        out[0] = me + wp[W_SIG_E] * ws[0]
        out[1] = mn + wp[W_SIG_N] * ws[1]
        out[2] = wp[W_SIG_U] * ws[3]
        ws[0] = _ar1(ws[0], dt / wp[W_TAU_E], eta[0])
        ws[1] = _ar1(ws[1], dt / wp[W_TAU_N], eta[1])
        ws[3] = _ar1(ws[3], dt / wp[W_TAU_U], eta[3])
    elif kind == KIND_DRYDEN:
        su, sw, lu, lw = dryden_scales(wp, agl_m)
        u = su * ws[0]
        v = su * 0.5 * (ws[1] + math.sqrt(3.0) * ws[2])
        w = sw * 0.5 * (ws[3] + math.sqrt(3.0) * ws[4])
        de, dn = wp[W_DIR_E], wp[W_DIR_N]
        out[0] = me + u * de + v * dn
        out[1] = mn + u * dn - v * de
        out[2] = w
        vv = max(tas_mps, V_MIN_TURB_MPS)
        ws[0] = _ar1(ws[0], dt * vv / lu, eta[0])
        _dryden2(ws, 1, dt * vv / lu, eta[1], eta[2])
        _dryden2(ws, 3, dt * vv / lw, eta[3], eta[4])
    else:
        out[0], out[1], out[2] = me, mn, 0.0


@njit(cache=True, error_model="numpy")
def _series(wp: np.ndarray, tas: np.ndarray, agl: np.ndarray, dt: float, eta: np.ndarray) -> np.ndarray:
    n = len(tas)
    out = np.empty((n, 3))
    ws = np.zeros(N_NORMALS)
    wind_init(wp, ws, eta[0])
    for k in range(n):
        wind_step(wp, ws, tas[k], agl[k], dt, eta[k + 1], out[k])
    return out


def generate_wind(
    model: WindModel, n: int, dt_s: float, tas_mps: float | np.ndarray, agl_m: float | np.ndarray, seed: int
) -> np.ndarray:
    """(n, 3) ENU wind, m/s, at t_k = k·dt_s along a given TAS/AGL history (scalars broadcast).

    The same numba step the flight kernel uses; row 0 is a stationary draw.
    """
    if n < 1 or not (dt_s > 0 and math.isfinite(dt_s)):
        raise HilnavError(f"generate_wind: need n >= 1 and dt_s > 0, got n={n}, dt_s={dt_s}")
    tas = np.broadcast_to(np.asarray(tas_mps, float), (n,)).copy()
    agl = np.broadcast_to(np.asarray(agl_m, float), (n,)).copy()
    if not (np.all(np.isfinite(tas)) and np.all(np.isfinite(agl))):
        raise HilnavError("generate_wind: tas_mps / agl_m contain NaN or inf")
    eta = WindNoise(seed).draw(n + 1) if model.random else np.zeros((n + 1, N_NORMALS))
    return _series(model.params(), tas, agl, float(dt_s), eta)
