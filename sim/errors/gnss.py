"""GNSS receiver errors (docs/method.md §7): delay, velocity noise, position noise, outages.

    V_G(t) = V(t − τ) + w,   w white per epoch, σ per E/N/Up axis
    P_G(t) = P(t − τ) + p,   p first-order Gauss–Markov per E/N/Up axis (σ, τ_COR), exact AR(1)
                             with the actual epoch spacing, stationary start
Outages are time intervals [start, end) from the start of the run (scene events): epochs inside
are flagged ``valid = False`` (``GnssSynthesis.kept()`` drops them). With ``[gnss.constellation]``
(:mod:`sim.errors.constellation`) each epoch also gets its satellite count and DOPs (truth
``num_sv``, ``hdop``, ``vdop``, ``pdop``), the position noise is scaled per axis by
DOP_axis/ref_dop_axis (truth ``pos_sigma_enu_m`` = the scaled σ), and an epoch with fewer than four
satellites in view is not a fix (``valid = False``). Position noise in metres
is mapped onto latitude/longitude with the Earth model's radii of curvature.

:class:`GnssErrorStream` applies the model to consecutive chunks of epochs with the state
carried (noise streams, the Gauss–Markov value and epoch time, the tail of the truth that the
delay interpolates from), so the output does not depend on where the chunks are cut;
:func:`synthesize_gnss` is one chunk.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from nav.earth import WGS84, Earth
from nav.exceptions import HilnavError
from sim.errors.arrays import rows3
from sim.errors.constellation import Dops
from sim.errors.imu_terms import ar1_irregular
from sim.errors.model_file import ErrorModel, Outage
from sim.errors.streams import Stream, check_seed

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


def _wrap(x: np.ndarray) -> np.ndarray:
    return (x + np.pi) % (2 * np.pi) - np.pi


def _hermite(
    t_ns: np.ndarray, p: np.ndarray, dp: np.ndarray, q_ns: np.ndarray, lon: int | None
) -> np.ndarray:
    """Cubic Hermite interpolation of p (m, k) with derivatives dp (per second) at the query times.

    Each query uses only the two samples around it (local times from integer ns, so the value
    does not depend on which other samples are present); before the first sample a first-order
    extrapolation p_0 + dp_0·(q − t_0). Column ``lon`` is a longitude: unwrapped per interval,
    the result wrapped to [−π, π). Queries after the last sample are the caller's error.
    """
    m = len(t_ns)
    i = np.searchsorted(t_ns, q_ns, side="right") - 1
    before = i < 0
    out = np.empty((len(q_ns), p.shape[1]))
    if m >= 2:
        i = np.clip(i, 0, m - 2)
        h = ((t_ns[i + 1] - t_ns[i]) / 1e9)[:, None]
        u = ((q_ns - t_ns[i]) / 1e9)[:, None] / h
        p0, p1 = p[i], p[i + 1].copy()
        if lon is not None:
            p1[:, lon] = p0[:, lon] + _wrap(p1[:, lon] - p0[:, lon])
        v = 1.0 - u
        out[:] = (
            (1 + 2 * u) * v * v * p0
            + u * v * v * h * dp[i]
            + u * u * (3 - 2 * u) * p1
            - u * u * v * h * dp[i + 1]
        )
    else:
        out[:] = p[0]  # every query is at the one sample (checked by the caller) or before it
    if before.any():
        s = ((q_ns[before] - t_ns[0]) / 1e9)[:, None]
        out[before] = p[0] + s * dp[0]
    if lon is not None:
        out[:, lon] = _wrap(out[:, lon])
    return out


def _linear(t_ns: np.ndarray, p: np.ndarray, q_ns: np.ndarray) -> np.ndarray:
    """Linear interpolation between the two samples around each query, holding the first value before."""
    m = len(t_ns)
    i = np.searchsorted(t_ns, q_ns, side="right") - 1
    before = i < 0
    if m < 2:
        return np.repeat(p[:1], len(q_ns), axis=0)
    i = np.clip(i, 0, m - 2)
    u = (((q_ns - t_ns[i]) / 1e9) / ((t_ns[i + 1] - t_ns[i]) / 1e9))[:, None]
    out = p[i] + (p[i + 1] - p[i]) * u
    out[before] = p[0]
    return out


def _arr(where: str, name: str, a: np.ndarray | None, n: int) -> np.ndarray | None:
    return rows3(where, name, a, n)


def _times(where: str, name: str, t: np.ndarray, allow_empty: bool) -> np.ndarray:
    t = np.asarray(t)
    if allow_empty and t.ndim == 1 and len(t) == 0:
        return t.astype(np.int64)
    if t.ndim != 1 or len(t) == 0 or not np.issubdtype(t.dtype, np.integer):
        raise HilnavError(
            f"{where}: {name} must be a {'' if allow_empty else 'non-empty '}1-D array of integer ns"
        )
    t = t.astype(np.int64)
    if np.any(np.diff(t) <= 0):
        raise HilnavError(
            f"{where}: {name} not strictly increasing at index {int(np.argmax(np.diff(t) <= 0))}"
        )
    return t


class GnssErrorStream:
    """The model's [gnss] section applied to consecutive chunks of ideal epochs (absent → ideal).

    ``apply(t_ns, pos_lla, vel_enu, accel_enu=None, dense=None)`` per chunk, epochs strictly
    increasing across chunks. The delayed truth at t − τ comes from ``dense`` = (t_ns, pos_lla,
    vel_enu, accel_enu or None), a truth denser than the epochs (e.g. 100 Hz), if given, else from
    the epochs themselves; the stream keeps the tail it still needs, so a chunk's ``dense`` need
    only continue the previous one's (repeated samples are fine, gaps are not) and must reach
    the chunk's last epoch − τ. Every chunk must give ``dense``, or none. ``outages`` (scene
    events) add to the file's; times are seconds after ``t_ref_ns`` (default: the first epoch).
    """

    def __init__(
        self,
        model: ErrorModel,
        *,
        seed: int = 0,
        outages: Sequence[Outage | tuple[float, float]] = (),
        t_ref_ns: int | None = None,
        earth: Earth = WGS84,
        where: str = "GnssErrorStream.apply",
    ) -> None:
        check_seed(seed)
        self.cfg = cfg = model.gnss
        self.earth, self.where = earth, where
        self.outages = [*(cfg.outages if cfg is not None else []), *as_outages(outages)]
        self.t_ref_ns = None if t_ref_ns is None else int(t_ref_ns)
        self.last_t: int | None = None
        self.delay_ns = 0 if cfg is None or cfg.delay_s <= 0 else round(cfg.delay_s * 1e9)
        self.vel = []
        if cfg is not None and cfg.vel_sigma_mps is not None and any(cfg.vel_sigma_mps):
            self.vel = [
                (s, Stream(seed, f"gnss/{a}/velocity"))
                for a, s in zip(GNSS_AXES, cfg.vel_sigma_mps, strict=True)
            ]
        self.pos = []
        if cfg is not None and cfg.position is not None and any(cfg.position.sigma_m):
            self.pos = [
                (s, Stream(seed, f"gnss/{a}/position"))
                for a, s in zip(GNSS_AXES, cfg.position.sigma_m, strict=True)
            ]
        self.pos_x = np.zeros(3)
        self.geometry = None
        if cfg is not None and cfg.constellation is not None:
            from sim.errors.constellation import ConstellationGeometry

            self.geometry = ConstellationGeometry(cfg.constellation, seed)
            self.ref_dop = np.array(cfg.constellation.ref_dop_enu, dtype=float)
        #: (second index, num_sv, edop, ndop, vdop, hdop, pdop) of the last second evaluated
        self.dop_carry: np.ndarray | None = None
        self.hist: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None] | None = None
        self.dense_mode: bool | None = None

    def _source(
        self, t: np.ndarray, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray | None, dense: tuple | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """The truth the delay interpolates from: the kept tail, then this chunk's samples."""
        w = self.where
        if self.dense_mode is not None and self.dense_mode != (dense is not None):
            raise HilnavError(f"{w}: give dense truth with every chunk or with none")
        self.dense_mode = dense is not None
        if dense is not None:
            td = _times(w, "dense t_ns", dense[0], allow_empty=True)
            m = len(td)
            dp, dv = _arr(w, "dense pos_lla", dense[1], m), _arr(w, "dense vel_enu", dense[2], m)
            assert dp is not None and dv is not None
            t, pos, vel, acc = td, dp, dv, _arr(w, "dense accel_enu", dense[3], m)
        h = self.hist
        if h is None or len(h[0]) == 0:
            return t, pos, vel, acc
        if len(t) == 0:
            return h
        if (h[3] is None) != (acc is None):
            raise HilnavError(f"{w}: give accel_enu with every chunk or with none")
        k = int(np.searchsorted(h[0], t[0]))  # the kept samples before this chunk's (repeats dropped)
        t = np.concatenate([h[0][:k], t])
        pos, vel = np.concatenate([h[1][:k], pos]), np.concatenate([h[2][:k], vel])
        acc = None if acc is None or h[3] is None else np.concatenate([h[3][:k], acc])
        return t, pos, vel, acc

    def _dops_per_second(self, t: np.ndarray, pos: np.ndarray) -> Dops:
        """The geometry at the first epoch of each second of the run's clock, held for that second
        (the satellites move < 0.01° a second as seen from the receiver; evaluating every 10 Hz
        epoch cost 6 % of a render); carried across chunks, so the cut does not matter."""
        n = len(t)
        sec = t // 1_000_000_000
        cols = np.empty((n, 6))
        if n == 0:
            return Dops(np.zeros(0, np.int64), *(np.zeros(0) for _ in range(5)))
        carried = self.dop_carry is not None and sec[0] == self.dop_carry[0]
        starts = np.concatenate([[True], sec[1:] != sec[:-1]])  # a new second begins here
        gid = np.cumsum(starts) - 1  # each epoch's second, 0 = the chunk's first
        first = np.flatnonzero(starts)[1:] if carried else np.flatnonzero(starts)
        assert self.geometry is not None
        d = self.geometry.dops(t[first], pos[first, 0], pos[first, 1], pos[first, 2])
        vals = np.column_stack([d.num_sv, d.edop, d.ndop, d.vdop, d.hdop, d.pdop])
        if carried:
            assert self.dop_carry is not None
            vals = np.vstack([self.dop_carry[1:], vals])
        cols[:] = vals[gid]
        self.dop_carry = np.concatenate([[sec[-1]], cols[-1]])
        return Dops(cols[:, 0].astype(np.int64), cols[:, 1], cols[:, 2], cols[:, 3], cols[:, 4], cols[:, 5])

    def apply(
        self,
        t_ns: np.ndarray,
        pos_lla: np.ndarray,
        vel_enu: np.ndarray,
        *,
        accel_enu: np.ndarray | None = None,
        dense: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None] | None = None,
    ) -> GnssSynthesis:
        """Corrupt the next chunk of epochs: t_ns (M,) int ns; pos_lla (M, 3) rad, rad, m;
        vel_enu (M, 3) m/s; accel_enu (M, 3) m/s² (improves the delayed velocity)."""
        w = self.where
        t = _times(w, "t_ns", t_ns, allow_empty=True)
        n = len(t)
        if n and self.last_t is not None and t[0] <= self.last_t:
            raise HilnavError(
                f"{w}: t_ns not strictly increasing at index 0 (after the previous chunk's last epoch)"
            )
        pos = _arr(w, "pos_lla", pos_lla, n)
        vel = _arr(w, "vel_enu", vel_enu, n)
        acc = _arr(w, "accel_enu", accel_enu, n)
        assert pos is not None and vel is not None
        if n and self.t_ref_ns is None:
            self.t_ref_ns = int(t[0])
        valid = ~outage_mask(t, self.outages, 0 if self.t_ref_ns is None else self.t_ref_ns)
        cfg = self.cfg
        truth: dict[str, np.ndarray] = {}
        if cfg is None:
            if n:
                self.last_t = int(t[-1])
            return GnssSynthesis(t, pos.copy(), vel.copy(), valid, truth)

        out_pos, out_vel = pos, vel
        if self.delay_ns > 0:
            ts, ps, vs, as_ = self._source(t, pos, vel, acc, dense)
            q = t - self.delay_ns
            if n and (len(ts) == 0 or q[-1] > ts[-1]):
                end = "no samples" if len(ts) == 0 else f"ends at {int(ts[-1])} ns"
                raise HilnavError(
                    f"{w}: the delayed truth is needed up to {int(q[-1])} ns, but the truth {end}"
                )
            if n:
                rates = self.earth.position_rates(vs, ps[:, 0], ps[:, 2])
                out_pos = _hermite(ts, ps, rates, q, lon=1)
                out_vel = _linear(ts, vs, q) if as_ is None else _hermite(ts, vs, as_, q, lon=None)
                keep = max(0, int(np.searchsorted(ts, q[-1], side="right")) - 1)
            else:
                keep = 0
            self.hist = (ts[keep:], ps[keep:], vs[keep:], None if as_ is None else as_[keep:])
            truth["delay_s"] = np.array(cfg.delay_s)
        if self.vel:
            wn = np.column_stack([s * st.normals(n) for s, st in self.vel]) if n else np.zeros((0, 3))
            out_vel = out_vel + wn
            truth["vel_noise_enu_mps"] = wn
        scale = None
        if self.geometry is not None:  # visibility and DOPs at the receiver's (delayed) truth
            d = self._dops_per_second(t, out_pos)
            fix = d.num_sv >= 4
            valid &= fix  # fewer than 4 satellites: no fix, the epoch is not output
            scale = np.ones((n, 3))
            scale[fix] = np.column_stack([d.edop, d.ndop, d.vdop])[fix] / self.ref_dop
            truth.update(num_sv=d.num_sv, hdop=d.hdop, vdop=d.vdop, pdop=d.pdop)
            sig = np.zeros(3) if cfg.position is None else np.array(cfg.position.sigma_m)
            truth["pos_sigma_enu_m"] = sig * scale
        if self.pos:
            assert cfg.position is not None
            p = np.empty((n, 3))
            if n:
                started = self.last_t is not None
                dt = np.diff(t, prepend=t[0] if self.last_t is None else self.last_t) / 1e9
                tau = cfg.position.tau_cor_s
                for i, (s, st) in enumerate(self.pos):
                    x = float(self.pos_x[i])
                    self.pos_x[i] = ar1_irregular(st.normals(n), dt, s, tau, x, started, p[:, i])
                if scale is not None:  # σ·DOP/DOP_ref: the noise the printed σ and DOPs describe
                    p *= scale
            rm, rn = self.earth.radii(out_pos[:, 0])
            h = out_pos[:, 2]
            dlla = np.column_stack(
                [p[:, 1] / (rm + h), p[:, 0] / ((rn + h) * np.cos(out_pos[:, 0])), p[:, 2]]
            )
            out_pos = out_pos + dlla
            truth["pos_noise_enu_m"] = p
        if n:
            self.last_t = int(t[-1])
        return GnssSynthesis(
            t,
            out_pos.copy() if out_pos is pos else out_pos,
            out_vel.copy() if out_vel is vel else out_vel,
            valid,
            truth,
        )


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
    earth: Earth = WGS84,
) -> GnssSynthesis:
    """Corrupt ideal GNSS epochs with the model's [gnss] section (absent → ideal); one chunk of
    :class:`GnssErrorStream`.

    t_ns (M,) int epoch times, strictly increasing; pos_lla (M, 3) latitude rad, longitude rad,
    height m; vel_enu (M, 3) m/s; accel_enu (M, 3) m/s² improves the delayed velocity (Hermite).
    The delayed truth is cubic-Hermite interpolated between the two samples around t − τ of
    ``dense`` = (t_ns, pos_lla, vel_enu, accel_enu or None), a truth denser than the epochs
    (e.g. 100 Hz; it must reach t_ns[-1] − τ), if given, else of the epochs themselves; before the
    first sample it extrapolates to first order from that sample (position rates; velocity with
    accel_enu, else held). ``outages`` (scene events) add to the file's; times are seconds after
    ``t_ref_ns`` (default t_ns[0]).
    """
    where = "synthesize_gnss"
    _times(where, "t_ns", t_ns, allow_empty=False)
    s = GnssErrorStream(model, seed=seed, outages=outages, t_ref_ns=t_ref_ns, earth=earth, where=where)
    return s.apply(t_ns, pos_lla, vel_enu, accel_enu=accel_enu, dense=dense)
