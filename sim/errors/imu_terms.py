"""IMU error terms shared by gyros and accelerometers, each exactly discretised.

Random processes (per axis, driven by standard normals η of a named stream):
  white noise with root PSD N:      w_n = N/√T · η_n
  first-order Gauss–Markov (σ, τ):  x_0 = σ η_0, x_{n+1} = e^{−T/τ} x_n + σ √(1 − e^{−2T/τ}) η_{n+1}
  random walk with root PSD K:      x_0 = 0,     x_{n+1} = x_n + K √T η_{n+1}
Random constants (from the datasheet, aircraft extension): scale factor, non-orthogonality,
misalignment (one 3×3 map acting on the ideal body-axis signal), g-sensitivity.
Output stage: saturation, quantisation to the output LSB with the residual carried over.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from daq.imu_profile import quantize_with_carry  # the codec's helper: one definition of the carry
from nav.frames import skew

__all__ = [
    "g_sensitivity",
    "gauss_markov",
    "linear_map",
    "quantize",
    "quantize_with_carry",
    "random_walk",
    "saturate",
    "white",
]


def white(eta: np.ndarray, root_psd: float, dt_s: float) -> np.ndarray:
    """White noise of root PSD ``root_psd`` (unit·√s) sampled every ``dt_s``: σ = root_psd/√dt (in place)."""
    eta *= root_psd / np.sqrt(dt_s)
    return eta


def gauss_markov(eta: np.ndarray, sigma: float, tau_s: float, dt_s: float) -> np.ndarray:
    """Stationary first-order Gauss–Markov sequence, exact AR(1) discretisation (finite for any τ, T)."""
    a = float(np.exp(-dt_s / tau_s))
    b = sigma * float(np.sqrt(-np.expm1(-2.0 * dt_s / tau_s)))
    out = np.empty_like(eta)
    out[0] = sigma * eta[0]
    if len(eta) > 1:
        out[1:] = lfilter([b], [1.0, -a], eta[1:], zi=[a * out[0]])[0]
    return out


def random_walk(eta: np.ndarray, root_psd: float, dt_s: float) -> np.ndarray:
    """Random walk starting at 0 with increments of σ = root_psd·√dt (Allan slope +½)."""
    out = np.empty_like(eta)
    out[0] = 0.0
    np.cumsum(eta[1:], out=out[1:])
    out[1:] *= root_psd * np.sqrt(dt_s)
    return out


def linear_map(
    eta_sf: np.ndarray | None,
    sf_sigma_ppm: np.ndarray | None,
    eta_no: np.ndarray | None,
    no_sigma_mrad: np.ndarray | None,
    eta_ma: np.ndarray | None,
    ma_sigma_mrad: np.ndarray | None,
) -> np.ndarray:
    """The 3×3 map sensor ← body: I + diag(s) + N − [μ×].

    s: scale-factor errors (ppm·1e-6); N symmetric with N_yz = n_x, N_zx = n_y, N_xy = n_z
    (non-orthogonality, rad); μ: mounting misalignment rotation vector (rad), so a small
    rotation of the triad. Any of the three may be absent (None).
    """
    m = np.eye(3)
    if eta_sf is not None and sf_sigma_ppm is not None:
        m += np.diag(eta_sf * sf_sigma_ppm * 1e-6)
    if eta_no is not None and no_sigma_mrad is not None:
        n = eta_no * no_sigma_mrad * 1e-3
        m += np.array([[0.0, n[2], n[1]], [n[2], 0.0, n[0]], [n[1], n[0], 0.0]])
    if eta_ma is not None and ma_sigma_mrad is not None:
        m -= skew(eta_ma * ma_sigma_mrad * 1e-3)
    return m


def g_sensitivity(eta9: np.ndarray, sigma_rows: np.ndarray) -> np.ndarray:
    """3×3 g-sensitivity matrix G (rad/s per m/s²): row i ~ N(0, σ_i²) element-wise."""
    return eta9.reshape(3, 3) * sigma_rows[:, None]


def saturate(rate: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray]:
    """Clip samples to ±limit; return (clipped, clipped − unclipped) — the excess removed."""
    clipped = np.clip(rate, -limit, limit)
    return clipped, clipped - rate


def quantize(x: np.ndarray, lsb: float, carry: bool = True) -> np.ndarray:
    """x quantised to multiples of lsb (in x's unit, axis 0 = time): with the residual carried
    (``daq.imu_profile.quantize_with_carry``), or per-sample round-to-nearest."""
    if carry:
        return quantize_with_carry(x, lsb)[0] * lsb
    return np.floor(x / lsb + 0.5) * lsb
