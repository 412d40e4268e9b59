"""Trim and linear modes of the aircraft: steady wings-level flight, at rest on the runway, and the
modes of their linearisations (short period, phugoid; gear heave/pitch/roll), all from the same
derivative function the integrator uses (sim.rigid_body.deriv)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from nav.constants import DEG
from nav.exceptions import HilnavError
from nav.frames import dcm_to_euler, euler_to_dcm
from sim.aircraft import (
    P_NWHEELS,
    P_WHEEL0,
    WHEEL_STRIDE,
    Aircraft,
)
from sim.atmosphere import (
    isa_scalar,
    tas_from_cas,
)
from sim.flight_state import N_AUX, N_STATE
from sim.rigid_body import deriv


@dataclass(frozen=True)
class InitialState:
    """Initial state: r^L (m, from the runway origin), V^L (m/s), C_B^L, ω (rad/s), controls.

    controls = (throttle 0…1, δE, δA, δR rad, brake 0…1): the commands the autopilot starts
    from (bumpless), or the fixed controls of an open-loop run.
    """

    pos_enu_m: tuple[float, float, float]
    vel_enu_mps: tuple[float, float, float]
    c_bl: np.ndarray
    omega_bl_b: tuple[float, float, float] = (0.0, 0.0, 0.0)
    controls: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def vector(self) -> np.ndarray:
        c = np.asarray(self.c_bl, float)
        if c.shape != (3, 3) or not np.all(np.isfinite(c)):
            raise HilnavError(f"initial state c_bl must be a finite 3×3 matrix, got shape {c.shape}")
        if np.max(np.abs(c.T @ c - np.eye(3))) > 1e-6 or np.linalg.det(c) < 0:
            raise HilnavError("initial state c_bl is not a rotation matrix (orthonormal, det +1)")
        x = np.concatenate([self.pos_enu_m, self.vel_enu_mps, c.ravel(), self.omega_bl_b]).astype(float)
        if x.shape != (N_STATE,) or not np.all(np.isfinite(x)):
            raise HilnavError("initial state: pos/vel/omega must be finite 3-vectors")
        return x


@dataclass(frozen=True)
class Trim:
    """A steady wings-level trim: angles rad, speeds m/s, δE rad (LaRCsim sign), throttle 0…1."""

    alpha: float
    elevator: float
    throttle: float
    pitch: float
    flight_path: float
    tas: float
    ias: float
    alt_msl: float
    climb_rate: float
    residual: float


def _trim_state(tas: float, gam_fp: float, alpha: float, heading: float, agl: float) -> np.ndarray:
    c = euler_to_dcm(heading, gam_fp + alpha, 0.0)
    v = tas * np.array(
        [math.sin(heading) * math.cos(gam_fp), math.cos(heading) * math.cos(gam_fp), math.sin(gam_fp)]
    )
    return np.concatenate([[0.0, 0.0, agl], v, c.ravel(), [0.0, 0.0, 0.0]])


def trim(
    aircraft: Aircraft,
    ias_mps: float,
    alt_msl_m: float,
    *,
    flight_path_rad: float = 0.0,
    throttle: float | None = None,
    heading_rad: float = 0.0,
) -> Trim:
    """Steady straight wings-level flight at IAS (CAS) and altitude: solve (α, δE, δT) for a
    given flight-path angle, or (α, δE, flight path) for a given throttle (e.g. 1.0 → climb)."""
    if not (10.0 < ias_mps < 150.0):
        raise HilnavError(f"trim: ias_mps {ias_mps} outside (10, 150) m/s")
    tas = float(tas_from_cas(ias_mps, alt_msl_m))
    _, _, rho, _ = isa_scalar(alt_msl_m)
    p = aircraft.params()
    w = np.zeros(3)
    dx, aux = np.empty(N_STATE), np.empty(N_AUX)

    def res(z: np.ndarray) -> np.ndarray:
        alpha, de, third = z
        thr, gfp = (third, flight_path_rad) if throttle is None else (throttle, third)
        x = _trim_state(tas, gfp, alpha, heading_rad, 1e4)
        u = np.array([thr, de, 0.0, 0.0, 0.0])
        deriv(x, u, w, rho, p, dx, aux)
        along = np.array(
            [math.sin(heading_rad) * math.cos(gfp), math.cos(heading_rad) * math.cos(gfp), math.sin(gfp)]
        )
        up_perp = np.array(
            [-math.sin(heading_rad) * math.sin(gfp), -math.cos(heading_rad) * math.sin(gfp), math.cos(gfp)]
        )
        a = dx[3:6]
        return np.array([a @ along, a @ up_perp, dx[15] * 10.0])

    z0 = np.array([0.05, -0.05, 0.6 if throttle is None else 0.0])
    sol = least_squares(res, z0, method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14)
    alpha, de, third = sol.x
    thr, gfp = (third, flight_path_rad) if throttle is None else (throttle, third)
    r = float(np.max(np.abs(sol.fun)))
    de_min, de_max = aircraft.surfaces.elevator_min_deg * DEG, aircraft.surfaces.elevator_max_deg * DEG
    if r <= 1e-6 and not (de_min <= de <= de_max):
        side = "full nose-up" if de < de_min else "full nose-down"
        raise HilnavError(
            f"trim: not trimmable at {ias_mps / 0.514444:.0f} KIAS, {alt_msl_m:.0f} m: it needs elevator "
            f"{math.degrees(de):.1f}°, beyond the {side} stop "
            f"({aircraft.surfaces.elevator_min_deg:g}…{aircraft.surfaces.elevator_max_deg:g}°)"
        )
    if r > 1e-6 or not (0.0 <= thr <= 1.0) or not (-0.2 < alpha < 0.35):
        raise HilnavError(
            f"trim: no steady flight at {ias_mps / 0.514444:.0f} KIAS, {alt_msl_m:.0f} m "
            f"(throttle {thr:.2f}, α {math.degrees(alpha):.1f}°, residual {r:.1e})"
        )
    return Trim(
        float(alpha),
        float(de),
        float(thr),
        float(alpha + gfp),
        float(gfp),
        tas,
        ias_mps,
        alt_msl_m,
        tas * math.sin(gfp),
        r,
    )


def state_from_trim(t: Trim, agl_m: float, heading_rad: float = 0.0) -> InitialState:
    """The airborne initial state of a trim at height agl_m above the runway origin."""
    x = _trim_state(t.tas, t.flight_path, t.alpha, heading_rad, agl_m)
    return InitialState(
        (0.0, 0.0, agl_m),
        tuple(x[3:6]),
        x[6:15].reshape(3, 3),
        (0.0, 0.0, 0.0),
        (t.throttle, t.elevator, 0.0, 0.0, 0.0),
    )


def on_runway(aircraft: Aircraft, heading_rad: float = 0.0, h0_m: float = 0.0) -> InitialState:
    """At rest on the runway (brakes on): static equilibrium height and pitch on the gear."""
    p = aircraft.params()
    _, _, rho, _ = isa_scalar(h0_m)
    dx, aux = np.empty(N_STATE), np.empty(N_AUX)
    u = np.array([0.0, 0.0, 0.0, 0.0, 1.0])
    w = np.zeros(3)

    def res(z: np.ndarray) -> np.ndarray:
        c = euler_to_dcm(heading_rad, z[1], 0.0)
        x = np.concatenate([[0.0, 0.0, z[0]], [0.0, 0.0, 0.0], c.ravel(), [0.0, 0.0, 0.0]])
        deriv(x, u, w, rho, p, dx, aux)
        return np.array([dx[5], dx[15]])

    zmin = -min(p[P_WHEEL0 + i * WHEEL_STRIDE + 2] for i in range(int(p[P_NWHEELS])))
    sol = least_squares(
        res, np.array([zmin - 0.05, 0.0]), bounds=([0.0, -0.3], [zmin + 1.0, 0.3]), xtol=1e-15, ftol=1e-15
    )
    if np.max(np.abs(sol.fun)) > 1e-8:
        raise HilnavError("on_runway: no static equilibrium on the gear (check the [gear] table)")
    c = euler_to_dcm(heading_rad, sol.x[1], 0.0)
    return InitialState(
        (0.0, 0.0, float(sol.x[0])), (0.0, 0.0, 0.0), c, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0, 1.0)
    )


@dataclass(frozen=True)
class Mode:
    """One oscillatory mode of a linearisation: eigenvalue, natural frequency, damping, period."""

    eigenvalue: complex
    omega_n_rps: float
    damping: float
    period_s: float


def longitudinal_modes(aircraft: Aircraft, t: Trim) -> tuple[Mode, Mode]:
    """(short period, phugoid) of the longitudinal linearisation about a wings-level trim.

    States (V_N, V_Up, ϑ, ω_X) at heading 0 with density frozen; central differences of the
    same derivative function the integrator uses (α̇ terms included)."""
    p = aircraft.params()
    _, _, rho, _ = isa_scalar(t.alt_msl)
    x0 = state_from_trim(t, 1e4).vector()
    u = np.array([t.throttle, t.elevator, 0.0, 0.0, 0.0])
    w, dx, aux = np.zeros(3), np.empty(N_STATE), np.empty(N_AUX)

    def f(z: np.ndarray) -> np.ndarray:
        x = x0.copy()
        x[4] += z[0]
        x[5] += z[1]
        x[6:15] = euler_to_dcm(0.0, t.pitch + z[2], 0.0).ravel()
        x[15] = z[3]
        deriv(x, u, w, rho, p, dx, aux)
        return np.array([dx[4], dx[5], x[15], dx[15]])

    jac = np.empty((4, 4))
    for i, h in enumerate((1e-4, 1e-4, 1e-6, 1e-6)):
        e = np.zeros(4)
        e[i] = h
        jac[:, i] = (f(e) - f(-e)) / (2.0 * h)
    lam = np.linalg.eigvals(jac)
    osc = sorted([z for z in lam if z.imag > 1e-9], key=lambda z: -abs(z))
    if len(osc) != 2:
        raise HilnavError(f"longitudinal_modes: expected two oscillatory modes, eigenvalues {lam}")
    modes = tuple(Mode(complex(z), abs(z), -z.real / abs(z), 2.0 * math.pi / z.imag) for z in osc)
    return modes[0], modes[1]


def gear_modes(aircraft: Aircraft, heading_rad: float = 0.0, brake: float = 1.0) -> dict[str, Mode]:
    """Oscillatory modes of the aircraft standing on its gear (no wind, controls neutral).

    Linearisation about :func:`on_runway` of the same derivative function the integrator
    uses, by central differences, in the states (height, pitch, roll, V^L, ω^B): springs,
    dampers and the (slip-saturating) tyre friction. Each complex pair is named after the
    coordinate that dominates its eigenvector, angles weighted by 1 m/rad (about the gear's arms):
    ``"heave"``, ``"pitch"`` or ``"roll"`` (a name seen twice gets a ``"2"`` suffix)."""
    p = aircraft.params()
    x0 = on_runway(aircraft, heading_rad).vector()
    psi, th0, ga0 = (float(v) for v in dcm_to_euler(x0[6:15].reshape(3, 3)))
    u = np.array([0.0, 0.0, 0.0, 0.0, brake])
    w, dx, aux = np.zeros(3), np.empty(N_STATE), np.empty(N_AUX)
    _, _, rho, _ = isa_scalar(0.0)

    def f(z: np.ndarray) -> np.ndarray:
        x = x0.copy()
        x[2] += z[0]
        c = euler_to_dcm(psi, th0 + z[1], ga0 + z[2])
        x[6:15] = c.ravel()
        x[3:6] += z[3:6]
        x[15:18] = z[6:9]
        deriv(x, u, w, rho, p, dx, aux)
        eps = 1e-7  # Euler-angle rates from Ċ
        e1 = dcm_to_euler(c + eps * dx[6:15].reshape(3, 3))
        rates = (np.array([e1[1], e1[2]]) - np.array([th0 + z[1], ga0 + z[2]])) / eps
        return np.concatenate([[dx[2]], rates, dx[3:6], dx[15:18]])

    jac = np.empty((9, 9))
    for i in range(9):
        e = np.zeros(9)
        e[i] = 1e-6
        jac[:, i] = (f(e) - f(-e)) / 2e-6
    lam, vec = np.linalg.eig(jac)
    modes: dict[str, Mode] = {}
    for k in np.argsort(-np.abs(lam)):
        z = lam[k]
        if z.imag <= 1e-6:
            continue
        name = ("heave", "pitch", "roll")[int(np.argmax(np.abs(vec[:3, k])))]
        name = name if name not in modes else name + "2"
        modes[name] = Mode(complex(z), abs(z), -z.real / abs(z), 2.0 * math.pi / z.imag)
    return modes
