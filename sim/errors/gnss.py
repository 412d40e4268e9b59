"""GNSS receiver errors (method.md §1.5 d, §2.12): delay, velocity noise, position noise, outages.

    V_G(t) = V(t − τ) + w,   w white per epoch, σ per E/N/Up axis
    P_G(t) = P(t − τ) + p,   p first-order Gauss–Markov per E/N/Up axis (σ, τ_COR), exact AR(1)
                             with the actual epoch spacing, stationary start
Outages are time intervals [start, end) from the start of the run (scene events): epochs inside
are flagged ``valid = False`` (``GnssSynthesis.kept()`` drops them). Position noise in metres
is mapped onto latitude/longitude with the Earth model's radii of curvature.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy.interpolate import CubicHermiteSpline

from nav.earth import SPHERE, Earth
from nav.exceptions import HilnavError
from sim.errors.model_file import ErrorModel, Outage
from sim.errors.streams import check_seed, normals

GNSS_AXES = ("e", "n", "u")


@dataclass
class GnssSynthesis:
    """Corrupted GNSS epochs: t_ns (M,) int64, pos_lla (M, 3) rad/rad/m, vel_enu (M, 3) m/s,
    valid (M,) bool (False inside an outage); truth: realised ``pos_noise_enu_m``,
    ``vel_noise_enu_mps`` (M, 3) and ``delay_s`` (scalar array)."""

    t_ns: np.ndarray
    pos_lla: np.ndarray
    vel_enu: np.ndarray
    valid: np.ndarray
    truth: dict[str, np.ndarray] = field(default_factory=dict)

    def kept(self) -> GnssSynthesis:
        """Only the epochs outside outages."""
        v = self.valid
        truth = {k: (a[v] if a.ndim and len(a) == len(v) else a) for k, a in self.truth.items()}
        return GnssSynthesis(self.t_ns[v], self.pos_lla[v], self.vel_enu[v], v[v], truth)


@njit(cache=True, nogil=True)
def _gm_irregular(eta: np.ndarray, t_s: np.ndarray, sigma: float, tau: float) -> np.ndarray:
    out = np.empty_like(eta)
    out[0] = sigma * eta[0]
    for k in range(1, len(eta)):
        dt = t_s[k] - t_s[k - 1]
        a = np.exp(-dt / tau)
        out[k] = a * out[k - 1] + sigma * np.sqrt(-np.expm1(-2.0 * dt / tau)) * eta[k]
    return out


def as_outages(outages: Sequence[Outage | tuple[float, float]], where: str = "outages") -> list[Outage]:
    """Outage models from models or (start_s, end_s) pairs; HilnavError names the bad entry."""
    out = []
    for i, o in enumerate(outages):
        if not isinstance(o, Outage):
            try:
                o = Outage(start_s=o[0], end_s=o[1])  # type: ignore[index]
            except Exception:
                raise HilnavError(
                    f"GNSS {where}[{i}]: expected (start_s, end_s) with 0 <= start < end, got {o!r}"
                ) from None
        out.append(o)
    return out


def outage_mask(
    t_ns: np.ndarray, outages: Sequence[Outage | tuple[float, float]], t_ref_ns: int
) -> np.ndarray:
    """True where an epoch lies inside any outage [start, end) (seconds after t_ref_ns)."""
    inside = np.zeros(len(t_ns), dtype=bool)
    for o in as_outages(outages):
        a = t_ref_ns + round(o.start_s * 1e9)
        b = t_ref_ns + round(o.end_s * 1e9)
        inside |= (t_ns >= a) & (t_ns < b)
    return inside


def _delayed(
    t_ns: np.ndarray, q_ns: np.ndarray, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray | None, earth: Earth
) -> tuple[np.ndarray, np.ndarray]:
    """pos, vel at the query times q by cubic Hermite interpolation on the epochs (derivatives:
    position rates from vel; acc for vel if given, else linear interpolation holding the ends)."""
    ts = (t_ns - t_ns[0]) / 1e9
    qs = (q_ns - t_ns[0]) / 1e9
    if len(ts) < 2:
        return pos.copy(), vel.copy()
    lon = np.unwrap(pos[:, 1])
    p = np.column_stack([pos[:, 0], lon, pos[:, 2]])
    rates = earth.position_rates(vel, pos[:, 0], pos[:, 2])
    p_q = CubicHermiteSpline(ts, p, rates, axis=0, extrapolate=True)(qs)
    p_q[:, 1] = (p_q[:, 1] + np.pi) % (2 * np.pi) - np.pi
    if acc is not None:
        v_q = CubicHermiteSpline(ts, vel, acc, axis=0, extrapolate=True)(qs)
    else:
        v_q = np.column_stack([np.interp(qs, ts, vel[:, i]) for i in range(3)])
    return p_q, v_q


def _arr(name: str, a: np.ndarray | None, n: int) -> np.ndarray | None:
    if a is None:
        return None
    a = np.asarray(a, dtype=np.float64)
    if a.shape != (n, 3):
        raise HilnavError(f"synthesize_gnss: {name} has shape {a.shape}, expected ({n}, 3)")
    if not np.all(np.isfinite(a)):
        raise HilnavError(f"synthesize_gnss: {name} has a non-finite value")
    return a


def synthesize_gnss(
    model: ErrorModel,
    t_ns: np.ndarray,
    pos_lla: np.ndarray,
    vel_enu: np.ndarray,
    *,
    seed: int = 0,
    accel_enu: np.ndarray | None = None,
    dense: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None] | None = None,
    outages: Sequence[Outage | tuple[float, float]] = (),
    t_ref_ns: int | None = None,
    earth: Earth = SPHERE,
) -> GnssSynthesis:
    """Corrupt ideal GNSS epochs with the model's [gnss] section (absent → ideal).

    t_ns (M,) int epoch times, strictly increasing; pos_lla (M, 3) latitude rad, longitude rad,
    height m; vel_enu (M, 3) m/s; accel_enu (M, 3) m/s² improves the delayed velocity (Hermite).
    The delayed truth is cubic-Hermite interpolated from ``dense`` = (t_ns, pos_lla, vel_enu,
    accel_enu or None), a truth denser than the epochs (e.g. 100 Hz), if given, else from the
    epochs themselves; before the first sample the first interval's cubic extrapolates (for
    τ ≪ the sample spacing this is a first-order extrapolation). ``outages`` (scene events)
    add to the file's; times are seconds after ``t_ref_ns`` (default t_ns[0]).
    """
    check_seed(seed)
    t = np.asarray(t_ns)
    if t.ndim != 1 or len(t) == 0 or not np.issubdtype(t.dtype, np.integer):
        raise HilnavError("synthesize_gnss: t_ns must be a non-empty 1-D array of integer ns")
    t = t.astype(np.int64)
    if np.any(np.diff(t) <= 0):
        raise HilnavError(
            f"synthesize_gnss: t_ns not strictly increasing at index {int(np.argmax(np.diff(t) <= 0))}"
        )
    n = len(t)
    pos = _arr("pos_lla", pos_lla, n)
    vel = _arr("vel_enu", vel_enu, n)
    acc = _arr("accel_enu", accel_enu, n)
    assert pos is not None and vel is not None
    cfg = model.gnss
    truth: dict[str, np.ndarray] = {}
    all_outages = [*(cfg.outages if cfg is not None else []), *as_outages(outages)]
    valid = ~outage_mask(t, all_outages, int(t[0]) if t_ref_ns is None else int(t_ref_ns))
    if cfg is None:
        return GnssSynthesis(t, pos.copy(), vel.copy(), valid, truth)

    out_pos, out_vel = pos, vel
    if cfg.delay_s > 0:
        q = t - round(cfg.delay_s * 1e9)
        if dense is None:
            out_pos, out_vel = _delayed(t, q, pos, vel, acc, earth)
        else:
            td = np.asarray(dense[0])
            if (
                td.ndim != 1
                or len(td) < 2
                or not np.issubdtype(td.dtype, np.integer)
                or np.any(np.diff(td) <= 0)
            ):
                raise HilnavError("synthesize_gnss: dense t_ns must be >= 2 strictly increasing integer ns")
            m = len(td)
            dp, dv = _arr("dense pos_lla", dense[1], m), _arr("dense vel_enu", dense[2], m)
            assert dp is not None and dv is not None
            out_pos, out_vel = _delayed(
                td.astype(np.int64), q, dp, dv, _arr("dense accel_enu", dense[3], m), earth
            )
        truth["delay_s"] = np.array(cfg.delay_s)
    if cfg.vel_sigma_mps is not None and any(cfg.vel_sigma_mps):
        w = np.column_stack(
            [
                s * normals(seed, f"gnss/{a}/velocity", n)
                for a, s in zip(GNSS_AXES, cfg.vel_sigma_mps, strict=True)
            ]
        )
        out_vel = out_vel + w
        truth["vel_noise_enu_mps"] = w
    if cfg.position is not None and any(cfg.position.sigma_m):
        ts = (t - t[0]) / 1e9
        p = np.column_stack(
            [
                _gm_irregular(normals(seed, f"gnss/{a}/position", n), ts, s, cfg.position.tau_cor_s)
                for a, s in zip(GNSS_AXES, cfg.position.sigma_m, strict=True)
            ]
        )
        rm, rn = earth.radii(out_pos[:, 0])
        h = out_pos[:, 2]
        dlla = np.column_stack([p[:, 1] / (rm + h), p[:, 0] / ((rn + h) * np.cos(out_pos[:, 0])), p[:, 2]])
        out_pos = out_pos + dlla
        truth["pos_noise_enu_m"] = p
    return GnssSynthesis(
        t,
        out_pos.copy() if out_pos is pos else out_pos,
        out_vel.copy() if out_vel is vel else out_vel,
        valid,
        truth,
    )
