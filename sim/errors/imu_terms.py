"""IMU error terms shared by gyros and accelerometers, each exactly discretised.

Random processes (per axis, driven by standard normals η of a named stream):
  white noise with root PSD N:      w_n = N/√T · η_n
  first-order Gauss–Markov (σ, τ):  x_0 = σ η_0, x_{n+1} = e^{−T/τ} x_n + σ √(1 − e^{−2T/τ}) η_{n+1}
                                    (and jointly with its integral: :func:`ou_pair_coefficients`)
  random walk with root PSD K:      x_0 = 0,     x_{n+1} = x_n + K √T η_{n+1}
Random constants (from the datasheet, aircraft extension): scale factor, non-orthogonality,
misalignment (one 3×3 map acting on the ideal signal in the sensor's native axes), g-sensitivity.
Output stage: saturation, quantisation to the output LSB with the residual carried over.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.signal import lfilter

from daq.imu_profile import quantize_with_carry  # the codec's helper: one definition of the carry
from nav.frames import skew

__all__ = [
    "ar1_coefficients",
    "ar1_continue",
    "ar1_irregular",
    "g_sensitivity",
    "gauss_markov",
    "linear_map",
    "ou_pair_coefficients",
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
    a, b = ar1_coefficients(sigma, tau_s, dt_s)
    out = np.empty_like(eta)
    out[0] = sigma * eta[0]
    if len(eta) > 1:
        out[1:] = lfilter([b], [1.0, -a], eta[1:], zi=[a * out[0]])[0]
    return out


def ar1_coefficients(sigma: float, tau_s: float, dt_s: float) -> tuple[float, float]:
    """(a, b) of the exact AR(1) x_{n+1} = a·x_n + b·η_{n+1} of a Gauss–Markov (σ, τ) sampled every dt."""
    return float(np.exp(-dt_s / tau_s)), sigma * float(np.sqrt(-np.expm1(-2.0 * dt_s / tau_s)))


@njit(cache=True, nogil=True)
def ar1_irregular(
    eta: np.ndarray,
    dt_s: np.ndarray,
    sigma: float,
    tau_s: float,
    x_prev: float,
    started: bool,
    out: np.ndarray,
) -> float:
    """Gauss–Markov (σ, τ) at irregular times: x_0 = σ·η_0 (if not started, else from x_prev),
    x_k = a_k·x_{k−1} + σ·√(1 − a_k²)·η_k, a_k = e^{−dt_k/τ} (dt_k s since the previous time) —
    :func:`ar1_coefficients` per step. Returns the last x (the state)."""
    x = x_prev
    for k in range(len(eta)):
        if k == 0 and not started:
            x = sigma * eta[0]
        else:
            d = dt_s[k]
            x = np.exp(-d / tau_s) * x + sigma * np.sqrt(-np.expm1(-2.0 * d / tau_s)) * eta[k]
        out[k] = x
    return x


#: below this h/τ the integral's variance uses its Taylor series (the closed form cancels)
_SERIES_BELOW = 0.1


def _ou_integral_f(x: float) -> float:
    """f(x) = x − e − e²/2 with e = 1 − e^{−x} (x = h/τ): the integral's noise variance / (2σ²τ²).

    f(x) = Σ_{n≥3} (−1)^n (2 − 2^{n−1}) x^n / n!  (= x³/3 − x⁴/4 + 7x⁵/60 − …) for small x.
    """
    if x >= _SERIES_BELOW:
        e = -float(np.expm1(-x))
        return x - e - 0.5 * e * e
    total, term = 0.0, 0.5 * x * x  # term = x^n / n! at n = 2
    for n in range(3, 30):
        term *= x / n
        total += (-1) ** n * (2.0 - 2.0 ** (n - 1)) * term
    return total


def ou_pair_coefficients(sigma: float, tau_s: float, h_s: float) -> tuple[float, float, float, float, float]:
    """Exact joint step of a Gauss–Markov x (σ, τ) and its integral over one step of h seconds.

    dx = −x/τ·dt + √(2σ²/τ)·dW. Given x_0, the pair (x_h, I = ∫_0^h x dt) is Gaussian:
        x_h = a·x_0 + l11·η_1,    I = c·x_0 + l21·η_1 + l22·η_2,
    a = e^{−h/τ}, c = τ(1 − a); noise covariance V11 = σ²(1 − a²), V12 = σ²τ(1 − a)²,
    V22 = 2σ²τ²·f(h/τ), f(x) = x − e − e²/2, e = 1 − e^{−x} (a Taylor series for h/τ < 0.1,
    where the closed form cancels); (l11, l21, l22) is its Cholesky factor. Stationary check:
    c²σ² + V22 = σ²·2τ²(h/τ − 1 + e^{−h/τ}). Returns (a, c, l11, l21, l22); finite for any τ, h > 0.
    """
    x = h_s / tau_s
    a = float(np.exp(-x))
    e = -float(np.expm1(-x))  # 1 − a, accurate for small x
    c = tau_s * e
    l11 = sigma * float(np.sqrt(-np.expm1(-2.0 * x)))
    v12 = sigma * sigma * tau_s * e * e
    if x >= _SERIES_BELOW:  # τ²·f(x) as τ·(h − τ(e + e²/2)): finite even when τ² underflows
        v22 = 2.0 * sigma * sigma * tau_s * (h_s - tau_s * (e + 0.5 * e * e))
    else:
        v22 = 2.0 * sigma * sigma * tau_s * tau_s * _ou_integral_f(x)
    l21 = v12 / l11 if l11 > 0 else 0.0
    l22 = float(np.sqrt(max(v22 - l21 * l21, 0.0)))
    return a, c, l11, l21, l22


@njit(cache=True, nogil=True)
def ar1_continue(eta: np.ndarray, a: float, b: float, x_prev: float, out: np.ndarray) -> float:
    """out[i] = x_i, x_i = a·x_{i−1} + b·η_i from x_{−1} = x_prev; returns the last x (the state).

    Gauss–Markov: (a, b) from :func:`ar1_coefficients`; random walk: a = 1, b = K·√T.
    """
    x = x_prev
    for i in range(eta.shape[0]):
        x = a * x + b * eta[i]
        out[i] = x
    return x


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


@njit(cache=True, nogil=True)
def apply_linear(x: np.ndarray, a: np.ndarray, f: np.ndarray, g: np.ndarray) -> np.ndarray:
    """y_j = A·x_j (+ G·f_j if f has rows): the linear terms on (n, 3) samples, fused."""
    n = x.shape[0]
    out = np.empty((n, 3))
    has_f = f.shape[0] > 0
    for j in range(n):
        for r in range(3):
            v = a[r, 0] * x[j, 0] + a[r, 1] * x[j, 1] + a[r, 2] * x[j, 2]
            if has_f:
                v += g[r, 0] * f[j, 0] + g[r, 1] * f[j, 1] + g[r, 2] * f[j, 2]
            out[j, r] = v
    return out


def saturate(rate: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray]:
    """Clip samples to ±limit; return (clipped, clipped − unclipped) — the excess removed."""
    clipped = np.clip(rate, -limit, limit)
    return clipped, clipped - rate


@njit(cache=True, nogil=True)
def _carry(x: np.ndarray, lsb: float, out: np.ndarray, resid: np.ndarray, qmax: float) -> None:
    n, m = x.shape
    r = resid.copy()
    for i in range(n):  # columns innermost: their independent carry chains overlap
        for c in range(m):
            v = x[i, c] / lsb + r[c]
            q = min(max(np.rint(v), -qmax), qmax)
            out[i, c] = q * lsb
            r[c] = v - q
    resid[:] = r


def quantize(
    x: np.ndarray, lsb: float, carry: bool = True, resid: np.ndarray | None = None, qmax: float = np.inf
) -> np.ndarray:
    """x (axis 0 = time) quantised to multiples of lsb, in x's unit.

    carry: the residual (in LSB) is carried to the next sample, c_i = rint(x_i/lsb + r_i), so
    the running sum never drifts more than ½ LSB from the unquantised one — the same counts as
    the codec's ``daq.imu_profile.quantize_with_carry`` (the test oracle) except at exact ties
    (docs/error-model.md), fused for the bulk path; else per-sample round-to-nearest. ``resid``
    (one float per column, in LSB) is the residual carried in from a previous block and is
    updated in place (default: start at 0). ``qmax``: counts are clamped to ±qmax (saturation;
    give x already clipped to ±qmax·lsb, so the clamp only settles a tie and r stays in [−½, ½]).
    """
    a = np.asarray(x, dtype=np.float64)
    if not carry:
        return np.clip(np.rint(a / lsb), -qmax, qmax) * lsb
    a2 = np.ascontiguousarray(a.reshape(len(a), -1))
    out = np.empty_like(a2)
    r = np.zeros(a2.shape[1]) if resid is None else resid
    _carry(a2, float(lsb), out, r, float(qmax))
    return out.reshape(a.shape)
