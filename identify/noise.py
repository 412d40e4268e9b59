"""White-noise parameters: ARW and VRW by Allan deviation on a static segment (allantools).

The static segment is the longest stretch where the GNSS speed stays below
:data:`STATIC_SPEED_MPS`, the specific force's magnitude stays within :data:`STATIC_SF_MPS2` of
its still value and the gyros see no rotation beyond :data:`STATIC_RATE_RADPS` (1-s means; for a
noisier IMU both bounds widen to six robust sigmas of its own 1-s noise on the slow seconds); it
must last :data:`MIN_STATIC_S`. On it, the overlapping Allan deviation of each gyro
rate and accelerometer output (Δθ/dt, Δv/dt at the IMU rate) is computed; the white-noise
coefficient is read on the τ^(−½) asymptote, N = σ_A(τ)·√τ at τ = 1 s, with the χ²
confidence interval of allantools (Greenhalgh's equivalent degrees of freedom). The full curves
are kept for the report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import allantools
import numpy as np
from scipy.stats import chi2

from identify.streams import IdentInputs
from nav.constants import DEG_PER_SQRT_H, NS_PER_S

STATIC_SPEED_MPS = 0.3
STATIC_RATE_RADPS = math.radians(0.05)
STATIC_SF_MPS2 = 0.02
MIN_STATIC_S = 60.0
#: τ at which the white-noise coefficient is read, s
TAU_WHITE_S = 1.0
FT_PER_S_PER_SQRT_H = 0.3048 / 60.0  #: 1 ft/s/√h in m/s/√s


@dataclass
class AllanResult:
    """Allan deviation curves and white-noise coefficients of one static segment."""

    start_s: float
    duration_s: float
    taus_s: np.ndarray
    gyro_adev: np.ndarray  #: (K, 3) rad/s
    accel_adev: np.ndarray  #: (K, 3) m/s²
    gyro_ci: np.ndarray  #: (K, 3, 2) rad/s lower/upper (68 %)
    accel_ci: np.ndarray
    arw_rad_per_sqrt_s: np.ndarray  #: (3,)
    arw_ci: np.ndarray  #: (3, 2)
    vrw_m_per_s_per_sqrt_s: np.ndarray
    vrw_ci: np.ndarray

    @property
    def arw_deg_per_sqrt_h(self) -> np.ndarray:
        return self.arw_rad_per_sqrt_s / DEG_PER_SQRT_H

    @property
    def vrw_ft_per_s_per_sqrt_h(self) -> np.ndarray:
        return self.vrw_m_per_s_per_sqrt_s / FT_PER_S_PER_SQRT_H


def static_segment(inp: IdentInputs) -> tuple[int, int] | None:
    """(first, end) IMU indices of the longest static stretch ≥ MIN_STATIC_S, or None."""
    per = max(1, round(1.0 / inp.dt_s))
    n = len(inp.imu_t_ns) // per
    if n < 2:
        return None
    rate = inp.dtheta[: n * per].reshape(n, per, 3).sum(1) / (per * inp.dt_s)
    f = inp.dv[: n * per].reshape(n, per, 3).sum(1) / (per * inp.dt_s)
    t_mid = inp.imu_t_ns[: n * per : per] + round(0.5 * per * inp.dt_s * NS_PER_S)
    speed = np.hypot(inp.gnss_vel[:, 0], inp.gnss_vel[:, 1])
    sp = np.interp(t_mid, inp.gnss_t_ns, speed)
    slow = sp < STATIC_SPEED_MPS
    if slow.sum() * per * inp.dt_s < MIN_STATIC_S:
        return None
    # still: the specific force's magnitude and the rate near their values on the slow seconds,
    # within fixed bounds or, for a noisier IMU, within 6 robust sigmas of the sensors' own 1-s
    # noise there (MAD), so white noise alone never breaks a static stretch into pieces
    fn = np.linalg.norm(f, axis=1)
    fdev = np.abs(fn - np.median(fn[slow]))
    f_thr = max(STATIC_SF_MPS2, 6.0 * 1.4826 * float(np.median(fdev[slow])))
    still = slow & (fdev < f_thr)
    # the Earth rate is constant on a still car: require the rate to stay near the still median
    if still.any():
        ref = np.median(rate[still], axis=0)
        rate_dev = np.linalg.norm(rate - ref, axis=1)
        # the norm of three axes' noise: its median is ~1.54 sigma, so 4 medians ~ 6 sigma
        r_thr = max(STATIC_RATE_RADPS, 4.0 * float(np.median(rate_dev[still])))
        still &= rate_dev < r_thr
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(int), [0]])))
    if len(edges) == 0:
        return None
    starts, ends = edges[::2], edges[1::2]
    k = int(np.argmax(ends - starts))
    # leave 3 s at either end (the car starting or stopping)
    a, b = (starts[k] + 3) * per, (ends[k] - 3) * per
    if (b - a) * inp.dt_s < MIN_STATIC_S:
        return None
    return int(a), int(b)


def _adev(x: np.ndarray, rate: float, taus: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t2, ad, _, _n = allantools.oadev(x, rate=rate, data_type="freq", taus=taus)
    ci = np.empty((len(t2), 2))
    for i, (tau, dev) in enumerate(zip(t2, ad, strict=True)):
        edf = allantools.edf_greenhall(
            alpha=0, d=2, m=round(tau * rate), N=len(x), overlapping=True, modified=False
        )
        lo, hi = allantools.confidence_interval(dev=dev, edf=edf, ci=0.683)
        ci[i] = lo, hi
    return t2, ad, ci


def allan(inp: IdentInputs, seg: tuple[int, int]) -> AllanResult:
    """Allan deviations on the IMU indices seg = (first, end)."""
    a, b = seg
    rate = 1.0 / inp.dt_s
    w = inp.dtheta[a:b] / inp.dt_s
    f = inp.dv[a:b] / inp.dt_s
    dur = (b - a) * inp.dt_s
    taus = np.unique(np.round(np.logspace(0, math.log10(dur / 9.0 * rate), 24)).astype(int)) / rate
    gyro, acc, gci, aci = [], [], [], []
    t2 = taus
    for i in range(3):
        t2, d, c = _adev(w[:, i], rate, taus)
        gyro.append(d)
        gci.append(c)
        _t2a, d, c = _adev(f[:, i], rate, taus)
        acc.append(d)
        aci.append(c)
    gyro_a = np.stack(gyro, 1)
    acc_a = np.stack(acc, 1)
    gci_a = np.stack(gci, 1)
    aci_a = np.stack(aci, 1)
    j = int(np.argmin(np.abs(np.log(t2 / TAU_WHITE_S))))
    sq = math.sqrt(t2[j])
    return AllanResult(
        start_s=float((inp.imu_t_ns[a] - inp.imu_t_ns[0]) / NS_PER_S),
        duration_s=dur,
        taus_s=t2,
        gyro_adev=gyro_a,
        accel_adev=acc_a,
        gyro_ci=gci_a,
        accel_ci=aci_a,
        arw_rad_per_sqrt_s=gyro_a[j] * sq,
        arw_ci=gci_a[j] * sq,
        vrw_m_per_s_per_sqrt_s=acc_a[j] * sq,
        vrw_ci=aci_a[j] * sq,
    )


def loop_arw_interval(psd_rad2_per_s: float, dof: float, ci: float = 0.683) -> tuple[float, float]:
    """Confidence interval (rad/√s) of the ARW from the loop residual: N̂ ≈ N·χ²_ν/ν with ν the
    residual's equivalent degrees of freedom (``Fit.noise_psd_dof``), so N lies in
    [ν N̂/χ²_ν(1 − α/2), ν N̂/χ²_ν(α/2)] with probability ``ci``."""
    if not (psd_rad2_per_s > 0 and math.isfinite(dof) and dof > 0):
        return (math.nan, math.nan)
    lo_q, hi_q = chi2.ppf([0.5 + 0.5 * ci, 0.5 - 0.5 * ci], dof)
    return (math.sqrt(dof * psd_rad2_per_s / lo_q), math.sqrt(dof * psd_rad2_per_s / hi_q))
