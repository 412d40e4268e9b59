"""The trajectory that every scene (Cessna 6-DOF, car, static) hands to the ideal-sensor stage.

Samples at the scene's internal rate on an integer-ns time grid t_k = t0_ns + k·dt_ns.
Position is the flat-Earth displacement from the origin in the local ENU frame (the seed's
flat, non-rotating-Earth model); `sim.ideal_sensors` maps it onto latitude/longitude on
the scene's Earth model (WGS-84 by default, or the sphere) and adds Earth rate, transport rate
and Coriolis terms (docs/method.md §6).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nav.exceptions import HilnavError


@dataclass
class Trajectory:
    """Kinematic truth at the internal rate (SI units, frames of nav.frames).

    pos_enu_m:   (N, 3) displacement from the origin, E/N/Up, m
    vel_enu_mps: (N, 3) velocity relative to Earth, ENU, m/s
    acc_enu_mps2:(N, 3) analytic dV/dt (not a finite difference), ENU, m/s²
    c_bl:        (N, 3, 3) C_B^L, body (X right wing, Y fwd, Z up) to ENU
    omega_bl_b:  (N, 3) body rate relative to L in B, rad/s (dC/dt = C [ω×])
    origin:      (lat0 rad, lon0 rad, h0 m) of the flat-Earth origin
    extra:       optional named (N, ...) arrays a scene wants to keep as truth (α, β, IAS, ...)
    """

    t0_ns: int
    dt_ns: int
    pos_enu_m: np.ndarray
    vel_enu_mps: np.ndarray
    acc_enu_mps2: np.ndarray
    c_bl: np.ndarray
    omega_bl_b: np.ndarray
    origin: tuple[float, float, float]
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.pos_enu_m)
        if self.dt_ns <= 0:
            raise HilnavError(f"trajectory dt_ns must be > 0, got {self.dt_ns}")
        shapes = {
            "pos_enu_m": (n, 3),
            "vel_enu_mps": (n, 3),
            "acc_enu_mps2": (n, 3),
            "c_bl": (n, 3, 3),
            "omega_bl_b": (n, 3),
        }
        for name, shape in shapes.items():
            a = getattr(self, name)
            if a.shape != shape:
                raise HilnavError(f"trajectory {name} has shape {a.shape}, expected {shape}")
            if not np.all(np.isfinite(a)):
                raise HilnavError(f"trajectory {name} contains NaN or inf")

    @classmethod
    def trusted(cls, **fields: object) -> Trajectory:
        """A Trajectory from arrays already known to be valid (shapes and finite values), without
        the checks of ``__post_init__`` (whose finite-value scan costs ~60 ns per sample: 6 % of a
        200 Hz flight step). For producers that guarantee it (sim.flight checks its state after
        every kernel call: a NaN anywhere in a chunk reaches the state and is refused) and for
        views/concatenations of validated trajectories."""
        t = cls.__new__(cls)
        t.__dict__.update({"extra": {}, **fields})
        return t

    def __len__(self) -> int:
        return len(self.pos_enu_m)

    @property
    def t_ns(self) -> np.ndarray:
        """Sample times, int64 ns (computed from integers, never accumulated)."""
        return self.t0_ns + np.arange(len(self), dtype=np.int64) * np.int64(self.dt_ns)


# ------------------------------------------------------------------ pieces of a trajectory
def slice_trajectory(traj: Trajectory, k0: int, k1: int, extra: bool = True) -> Trajectory:
    """Samples k0 … k1−1 of a trajectory (views, no copies); ``extra=False`` leaves out the extras."""
    return Trajectory.trusted(
        t0_ns=traj.t0_ns + k0 * traj.dt_ns,
        dt_ns=traj.dt_ns,
        pos_enu_m=traj.pos_enu_m[k0:k1],
        vel_enu_mps=traj.vel_enu_mps[k0:k1],
        acc_enu_mps2=traj.acc_enu_mps2[k0:k1],
        c_bl=traj.c_bl[k0:k1],
        omega_bl_b=traj.omega_bl_b[k0:k1],
        origin=traj.origin,
        extra={k: v[k0:k1] for k, v in traj.extra.items()} if extra else {},
    )


def hold_at_rest(end: Trajectory, n: int) -> Trajectory:
    """n samples after ``end`` (one sample) at rest: position, attitude and extras held."""
    def rep(a: np.ndarray) -> np.ndarray:
        return np.repeat(a[-1:], n, axis=0)

    zero = np.zeros((n, 3))
    return Trajectory.trusted(
        t0_ns=end.t0_ns + end.dt_ns, dt_ns=end.dt_ns, pos_enu_m=rep(end.pos_enu_m), vel_enu_mps=zero,
        acc_enu_mps2=zero.copy(), c_bl=rep(end.c_bl), omega_bl_b=zero.copy(), origin=end.origin,
        extra={k: rep(v) for k, v in end.extra.items()},
    )


def concat_trajectories(parts: list[Trajectory]) -> Trajectory:
    """Consecutive pieces of one trajectory joined (empty pieces skipped; one piece: itself)."""
    parts = [p for p in parts if len(p)] or parts[:1]
    if len(parts) == 1:
        return parts[0]
    f = parts[0]

    def cat(k: str) -> np.ndarray:
        return np.concatenate([getattr(p, k) for p in parts])

    return Trajectory.trusted(
        t0_ns=f.t0_ns, dt_ns=f.dt_ns, pos_enu_m=cat("pos_enu_m"), vel_enu_mps=cat("vel_enu_mps"),
        acc_enu_mps2=cat("acc_enu_mps2"), c_bl=cat("c_bl"), omega_bl_b=cat("omega_bl_b"), origin=f.origin,
        extra={k: np.concatenate([p.extra[k] for p in parts]) for k in f.extra},
    )
