"""The flight: a Cessna 172P (or any aircraft file) flown by the scripted pilot and autopilot
through the wind, numba-compiled, resumable in pieces (:class:`FlightRun`).

The model is split along its concepts: the state and control layouts (sim.flight_state), the
aerodynamics (sim.aero), engine and propeller (sim.propulsion), the landing gear (sim.gear), the
equations of motion and their integrators (sim.rigid_body), trim and linear modes (sim.trim);
this module runs the loop that couples them with the ISA (sim.atmosphere), the pilot
(sim.pilot), the autopilot (sim.autopilot) and the Dryden wind (sim.wind).

Checked and not a cause of issue 4 (a parked C172 flipped over in a 5 m/s breeze; the causes
and fixes are in sim.aero and sim.gear): the gear modes (:func:`sim.trim.gear_modes`: heave
1.9 Hz ζ 0.63, pitch 0.66 Hz ζ 0.77, roll 1.26 Hz ζ 0.26 with brakes on: the nose gear is not
under-damped); the Dryden scales at ~1 m (sim.wind already floors the height at 10 ft).

Integration: RK4 (default), RK2 (midpoint) or Euler at the internal rate, dt = 1/rate_hz s; the
stored samples must fall on whole ns (store_every/rate_hz; the render stores every step, so its
rate must divide 10⁹ ns; 600 Hz works stored every 3rd or 6th step). After every step C is
re-orthonormalised once with C ← C (3I − CᵀC)/2 (applied every step the drift it removes is
~1e-16, so one pass leaves ‖CᵀC − I‖ at rounding level). The controls and the wind are computed
at the control steps (every ctrl_every internal steps, 10 ms) and held until the next
(zero-order hold), so the forces jump only there and at gear contact — the breaks the ideal
sensors integrate by parts across (sim.ideal_sensors.imu_increments); the Dryden filters are
discretised exactly for the 10 ms step. (A wind stepped at every internal step put its jumps
inside the sensors' stencils, and drawing and filtering it cost 15 % of a 400 Hz flight.) Air
density: the ISA is evaluated exactly at every control step (k ≡ 0 mod ctrl_every; z_c, ρ_c, a₁
= d ln ρ/dh, a₂ = d² ln ρ/dh² there); at the other steps ρ = ρ_c·(1 + a₁Δ + (a₁² + a₂)Δ²/2), Δ
= z − z_c (relative error ≈ (a₁³ + 3a₁a₂)Δ³/6 ≈ 3e-13·(Δ/1 m)³: < 1e-16 for the 5 cm a 5 m/s
climb covers in a 10 ms control step), and the RK stages follow the stage altitude to first
order, ρ·(1 + a·δz) with a = a₁ + a₂Δ. ``FlightRun(..., exact_density=True)`` evaluates the ISA
every step instead (tests bound the difference).

Resumable: :class:`FlightRun` carries every state between calls (rigid body, autopilot,
pilot, wind filters and random streams, the ISA expansion point), so a flight rendered in
pieces is bit-identical to one :func:`simulate_flight` call.

Output contract (Trajectory at the internal rate, or every ``store_every`` steps): sample k
holds the state x_k and, for acc_enu_mps2, the state derivative f(x_k, u_k, W_k) — i.e. the
first RK stage of step k (the analytic dV/dt of the force model, not a finite difference);
omega_bl_b is the state ω_k. c_bl and vel are the integrals of ω and acc under the same
integrator (with the stage derivatives in between). ``extra``: alpha_rad, beta_rad, tas_mps,
ias_mps (CAS), alpha_dot_rps, throttle, elevator_rad, aileron_rad, rudder_rad, brake,
on_ground (0/1), phase (index into the schedule), wind_enu_mps (N, 3), alt_msl_m.
The pilot and autopilot run at ``control_rate_hz`` (100 Hz): controls are held between updates.

Numba cache caveat: ``_run`` compiles in the njit functions and ``P_*``/``PF_*``/``Q_*``
constants of sim.aircraft, sim.flight_state, sim.aero, sim.propulsion, sim.gear, sim.rigid_body,
sim.autopilot, sim.pilot, sim.wind, sim.atmosphere and nav.fast_atan, but numba's on-disk cache
is invalidated only when THIS file changes (and sim.rigid_body's, sim.trim's, when theirs do).
After editing kernel code or slot constants in those modules, delete
``sim/__pycache__/{flight,rigid_body,gear,aero,propulsion}.*.nbi|nbc`` (or touch the files).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from nav.constants import G0, NS_PER_S
from nav.exceptions import HilnavError
from sim.aircraft import (
    P_NWHEELS,
    P_WHEEL0,
    WHEEL_STRIDE,
    Aircraft,
)
from sim.atmosphere import (
    GAMMA_AIR,
    R_AIR,
    cas_scalar,
    dln_density_dh2_scalar,
    dln_density_dh_scalar,
    isa_scalar,
    isa_temperature_scalar,
)
from sim.autopilot import (
    AP_CRASH,
    AP_DONE,
    AP_ENTRY,
    AP_FX,
    AP_HDG,
    AP_K0,
    AP_PHASE,
    AP_U,
    N_AP,
    AutopilotGains,
    autopilot_step,
    euler_and_rates,
    wrap_pi,
)
from sim.flight_state import (
    A_ALPHA,
    A_ALPHADOT,
    A_BETA,
    A_GROUND,
    A_TAS,
    N_AUX,
    N_STATE,
    N_U,
)
from sim.gear import beta_ground, update_anchors
from sim.pilot import (
    MAX_CONDITIONS,
    N_PF,
    N_Q,
    Q_AGL,
    Q_ALT,
    Q_BANK,
    Q_GROUND,
    Q_GS,
    Q_HDG_ERR,
    Q_IAS,
    Q_PITCH,
    Q_T,
    Q_TPHASE,
    Q_VS,
    compile_schedule,
)
from sim.rigid_body import deriv_inline, step
from sim.trajectory import Trajectory
from sim.trim import InitialState
from sim.wind import N_NORMALS, WindModel, WindNoise, wind_init, wind_step

INTEGRATORS = {"euler": 0, "rk2": 1, "rk4": 2}
# run state carried between steps besides x, ap, u and the wind: the last exact ISA evaluation
(R_RHO, R_A1, R_A2, R_Z) = range(4)
N_RS = 4
EXTRA_NAMES = (
    "alpha_rad",
    "beta_rad",
    "tas_mps",
    "ias_mps",
    "alpha_dot_rps",
    "throttle",
    "elevator_rad",
    "aileron_rad",
    "rudder_rad",
    "brake",
    "on_ground",
    "phase",
    "alt_msl_m",
)
N_EX = len(EXTRA_NAMES)
CHUNK = 1 << 16
CRASH_FRACTION = 0.25  #: CG below this fraction of its gear height = the airframe hit the ground


@njit(cache=True, error_model="numpy")
def _run(
    x: np.ndarray,
    ap: np.ndarray,
    wcur: np.ndarray,
    ws: np.ndarray,
    rs: np.ndarray,
    k_start: int,
    n_visits: int,
    i_base: int,
    store_every: int,
    dt: float,
    integ: int,
    h0: float,
    p: np.ndarray,
    pf: np.ndarray,
    cq: np.ndarray,
    cop: np.ndarray,
    cv: np.ndarray,
    g: np.ndarray,
    wp: np.ndarray,
    use_wind: bool,
    eta: np.ndarray,
    o_pos: np.ndarray,
    o_vel: np.ndarray,
    o_acc: np.ndarray,
    o_c: np.ndarray,
    o_w: np.ndarray,
    o_ex: np.ndarray,
    o_wind: np.ndarray,
    fixed_u: bool,
    u: np.ndarray,
    ctrl_every: int,
    crash_h: float,
    exact_rho: bool,
) -> int:
    """Visit steps k_start … k_start+n_visits−1: store each k ≡ 0 (mod store_every) at output
    row k//store_every − i_base, then step. Returns visits done (fewer when the flight ends).

    Every ``ctrl_every`` steps (k ≡ 0): the ISA is evaluated exactly (rs = ρ, d ln ρ/dh,
    d² ln ρ/dh², z there) and the pilot and autopilot run (controls held in between).
    In between, ρ follows z to second order in ln ρ (see module docstring) — or, with
    ``exact_rho``, the ISA is evaluated at every step (the reference for tests)."""
    k1, k2, k3 = np.empty(N_STATE), np.empty(N_STATE), np.empty(N_STATE)
    xt, aux, q = np.empty(N_STATE), np.empty(N_AUX), np.empty(N_Q)
    n_ph = pf.shape[0]
    kc = k_start % ctrl_every
    ks = k_start % store_every
    ie = 0  # next row of eta: one per control step
    for j in range(n_visits):
        k = k_start + j
        h = h0 + x[2]
        ctrl = kc == 0
        store = ks == 0
        pr, a = 0.0, 1.0
        if ctrl or exact_rho:
            _, pr, rho, a = isa_scalar(h)
            rs[R_RHO], rs[R_Z] = rho, x[2]
            rs[R_A1], rs[R_A2] = dln_density_dh_scalar(h), dln_density_dh2_scalar(h)
            krho = rs[R_A1]
        else:
            dz = x[2] - rs[R_Z]
            a1 = rs[R_A1]
            rho = rs[R_RHO] * (1.0 + dz * (a1 + 0.5 * (a1 * a1 + rs[R_A2]) * dz))
            krho = a1 + rs[R_A2] * dz
            if store:  # for the stored IAS: p = ρ R T from the expanded ρ (two power laws saved)
                t_k = isa_temperature_scalar(h)
                pr, a = rho * R_AIR * t_k, math.sqrt(GAMMA_AIR * R_AIR * t_k)
        if use_wind and ctrl:  # held over the control step, like the controls (one break set)
            vx, vy, vz = x[3] - wcur[0], x[4] - wcur[1], x[5] - wcur[2]
            wind_step(wp, ws, math.sqrt(vx * vx + vy * vy + vz * vz), x[2], dt * ctrl_every, eta[ie], wcur)
            ie += 1
        vx, vy, vz = x[3] - wcur[0], x[4] - wcur[1], x[5] - wcur[2]
        tas = math.sqrt(vx * vx + vy * vy + vz * vz)
        ctrl_ap = ctrl and not fixed_u
        ias = cas_scalar(tas, pr, a) if (store or ctrl_ap) else 0.0
        if ctrl_ap:
            beta, ground, gear_agl = beta_ground(x, wcur, tas, p)
            ph = int(ap[AP_PHASE])
            psi, theta, gam, _, _ = euler_and_rates(x)
            q[Q_TPHASE] = (k - ap[AP_K0]) * dt
            q[Q_T] = k * dt
            q[Q_IAS], q[Q_ALT], q[Q_AGL], q[Q_VS] = ias, h, gear_agl, x[5]
            q[Q_HDG_ERR] = abs(wrap_pi(ap[AP_HDG] - psi))
            q[Q_GROUND] = ground
            q[Q_GS] = math.sqrt(x[3] * x[3] + x[4] * x[4])
            q[Q_PITCH], q[Q_BANK] = theta, gam
            fired = False
            for c in range(MAX_CONDITIONS):
                qi = cq[ph, c]
                if qi < 0:
                    continue
                if (cop[ph, c] == 0 and q[qi] >= cv[ph, c]) or (cop[ph, c] == 1 and q[qi] <= cv[ph, c]):
                    fired = True
            if fired:
                if ph + 1 < n_ph:
                    ap[AP_PHASE] = ph + 1
                    ap[AP_K0] = k
                    ap[AP_ENTRY] = 1.0
                else:
                    ap[AP_DONE] = 1.0
            autopilot_step(x, ias, beta, h, gear_agl, pf[int(ap[AP_PHASE])], g, p, ap, dt * ctrl_every, u)
        deriv_inline(x, u, wcur, rho, p, k1, aux)
        # lateral specific force f_X^B (m/s²) for the autopilot's turn coordinator (next step)
        ap[AP_FX] = x[6] * k1[3] + x[9] * k1[4] + x[12] * (k1[5] + G0)
        if store:
            i = k // store_every - i_base
            o_pos[i, 0], o_pos[i, 1], o_pos[i, 2] = x[0], x[1], x[2]
            o_vel[i, 0], o_vel[i, 1], o_vel[i, 2] = x[3], x[4], x[5]
            o_acc[i, 0], o_acc[i, 1], o_acc[i, 2] = k1[3], k1[4], k1[5]
            for r in range(3):
                for cc in range(3):
                    o_c[i, r, cc] = x[6 + 3 * r + cc]
            o_w[i, 0], o_w[i, 1], o_w[i, 2] = x[15], x[16], x[17]
            o_ex[0, i], o_ex[1, i], o_ex[2, i] = aux[A_ALPHA], aux[A_BETA], aux[A_TAS]
            o_ex[3, i], o_ex[4, i] = ias, aux[A_ALPHADOT]
            for cc in range(5):
                o_ex[5 + cc, i] = u[cc]
            o_ex[10, i], o_ex[11, i], o_ex[12, i] = aux[A_GROUND], ap[AP_PHASE], h
            o_wind[i, 0], o_wind[i, 1], o_wind[i, 2] = wcur[0], wcur[1], wcur[2]
        if x[2] < crash_h:
            ap[AP_CRASH] = 1.0
        if ap[AP_DONE] > 0.5 or ap[AP_CRASH] > 0.5:
            return j + 1
        step(x, k1, u, wcur, rho, p, dt, integ, krho, xt, k2, k3, aux)
        update_anchors(x, u, p)
        kc += 1
        if kc == ctrl_every:
            kc = 0
        ks += 1
        if ks == store_every:
            ks = 0
    return n_visits


# --------------------------------------------------------------------------------------------
# Python API
# --------------------------------------------------------------------------------------------


def _phase_name(schedule: list, i: int) -> str:
    item = schedule[i]
    return str(item.get("name", "phase") if isinstance(item, dict) else getattr(item, "name", "phase"))


def _check_rate(rate_hz: float) -> None:
    if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and 10 <= rate_hz <= 10_000):
        raise HilnavError(f"rate_hz must be within 10..10000 Hz, got {rate_hz}")


def _whole_ns(rate_hz: float, every: int = 1) -> int | None:
    """every/rate_hz in ns when that is a whole number of ns, else None."""
    ns = round(every * NS_PER_S / rate_hz)
    return int(ns) if abs(ns * rate_hz - every * NS_PER_S) <= 1e-6 * every else None


class FlightRun:
    """A flight in progress, flown in pieces: :meth:`advance` returns the next samples.

    Same arguments as :func:`simulate_flight` (without ``duration_s``). The object carries the
    whole state between calls — rigid body, autopilot integrators and rate-limiter memory,
    pilot phase and its timer, the wind filter states and their random streams, the last exact
    ISA evaluation — so concatenating the pieces is bit-identical to one long run, whatever
    the piece sizes. Memory is bounded by the largest piece.

    ``samples_done`` counts samples handed out; ``finished`` turns True when the last phase's
    ``until`` held (the last piece may then be short, later ones are empty). Flying into the
    ground or a diverging state raises HilnavError (and every later call raises it again).
    Store-index bookkeeping: piece m visits the steps up to that of its last sample; the
    store_every − 1 steps after it are flown at the start of the next piece.
    ``exact_density=True`` evaluates the ISA at every step instead of its second-order
    expansion between control steps (slower; the reference the tests bound the expansion by).
    """

    def __init__(
        self,
        aircraft: Aircraft,
        initial_state: InitialState,
        pilot_schedule: list | None,
        wind: WindModel | None = None,
        *,
        rate_hz: float = 400.0,
        integrator: str = "rk4",
        seed: int = 0,
        gains: AutopilotGains | None = None,
        store_every: int = 1,
        control_rate_hz: float = 100.0,
        t0_ns: int = 0,
        origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
        exact_density: bool = False,
    ) -> None:
        if integrator not in INTEGRATORS:
            raise HilnavError(f"integrator {integrator!r}; allowed: {', '.join(INTEGRATORS)}")
        if not (isinstance(store_every, int) and store_every >= 1):
            raise HilnavError(f"store_every must be an integer >= 1, got {store_every!r}")
        _check_rate(rate_hz)
        #: ns between stored samples (the Trajectory's grid): must be whole; the internal step
        #: itself need not be (600 Hz flown with dt = 1/600 s, stored every 6th step = 10 ms)
        sample_ns = _whole_ns(rate_hz, store_every)
        if sample_ns is None:
            raise HilnavError(
                f"rate_hz {rate_hz} with store_every {store_every}: the stored samples would not fall on "
                "whole nanoseconds; use a rate that divides 1 s into whole ns (100, 200, 400, 500, 800, "
                "1000, 2000 Hz) or a store_every that makes store_every/rate_hz whole ns (600 Hz: 3, 6)"
            )
        self.sample_dt_ns = sample_ns
        #: the internal step in ns, or None when it is not a whole number of ns
        self.dt_ns = _whole_ns(rate_hz)
        if not (math.isfinite(control_rate_hz) and control_rate_hz > 0):
            raise HilnavError(f"control_rate_hz must be > 0, got {control_rate_hz}")
        ratio = rate_hz / control_rate_hz
        if ratio > 1.0 and abs(ratio - round(ratio)) > 1e-9 * ratio:
            # a rounded spacing would move the controls and the gusts off their grid (250 Hz:
            # every 8 ms instead of 10), and the ideal sensors' breaks with them
            raise HilnavError(
                f"rate_hz {rate_hz} is not a whole multiple of control_rate_hz {control_rate_hz} (the "
                "pilot, autopilot and wind step every control period); use e.g. 100, 200, 400, 500, 800, "
                "1000, 2000 Hz"
            )
        self._ctrl_every = max(1, round(ratio))  # every step when rate_hz ≤ control_rate_hz
        self.store_every = store_every
        self.t0_ns = int(t0_ns)
        self.origin = tuple(float(o) for o in origin)
        self._dt = 1.0 / float(rate_hz)  # = dt_ns/1e9 bit for bit when dt_ns is whole (both round 1/rate)
        self._integ = INTEGRATORS[integrator]
        self._schedule = None if pilot_schedule is None else list(pilot_schedule)
        self._p = p = aircraft.params()
        self._x = initial_state.vector()
        self._u = np.zeros(N_U)  # controls, then the static-friction anchors
        self._u[:5] = np.asarray(initial_state.controls, float)
        self._fixed_u = pilot_schedule is None
        if self._fixed_u:
            self._pf, self._cv = np.zeros((1, N_PF)), np.zeros((1, MAX_CONDITIONS))
            self._cq = np.full((1, MAX_CONDITIONS), -1, dtype=np.int64)
            self._cop = np.zeros((1, MAX_CONDITIONS), dtype=np.int64)
        else:
            self._pf, self._cq, self._cop, self._cv = compile_schedule(self._schedule)
        self._g = (gains or AutopilotGains()).array()
        self._ap = np.zeros(N_AP)
        self._ap[AP_U : AP_U + 5] = self._u[:5]
        self._ap[AP_ENTRY] = 1.0
        self._ap[AP_HDG] = euler_and_rates(self._x)[0]
        self._use_wind = wind is not None
        self._wp = (wind or WindModel()).params()
        self._ws, self._wcur = np.zeros(N_NORMALS), np.zeros(3)
        self._noise = WindNoise(seed) if (wind is not None and wind.random) else None
        if self._use_wind:
            wind_init(self._wp, self._ws, self._noise.draw(1)[0] if self._noise else np.zeros(N_NORMALS))
        self._rs = np.zeros(N_RS)
        self._exact_rho = bool(exact_density)
        self._h0 = float(origin[2])
        self._crash_h = CRASH_FRACTION * -min(
            p[P_WHEEL0 + i * WHEEL_STRIDE + 2] for i in range(int(p[P_NWHEELS]))
        )
        self._k = 0  # next step to visit
        self.samples_done = 0
        self.finished = False
        self._error: str | None = None

    @property
    def t_next_ns(self) -> int:
        """Time stamp of the next sample :meth:`advance` returns, ns."""
        return self.t0_ns + self.samples_done * self.sample_dt_ns

    @property
    def phase(self) -> int:
        """Index of the pilot phase being flown."""
        return int(self._ap[AP_PHASE])

    def advance(self, n: int) -> Trajectory:
        """Fly on and return the next n samples (fewer if the flight ends, 0 once finished)."""
        if self._error:
            raise HilnavError(self._error)
        if not (isinstance(n, int | np.integer) and n >= 0):
            raise HilnavError(f"advance: n must be an integer >= 0, got {n!r}")
        n = 0 if self.finished else int(n)
        se, i_base = self.store_every, self.samples_done
        o_pos, o_vel, o_acc = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
        o_c, o_w, o_ex, o_wind = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((N_EX, n)), np.zeros((n, 3))
        # visit up to (and including) the step of the last sample; the se−1 steps after it
        # belong to the next piece
        k_end = (i_base + n - 1) * se + 1 if n else self._k
        zeros_eta = np.zeros((1, N_NORMALS))
        n_keep = n
        while self._k < k_end:
            m = min(CHUNK, k_end - self._k)
            ce = self._ctrl_every  # the wind steps at the control steps k ≡ 0 (mod ce) among k … k+m−1
            n_ctrl = (self._k + m - 1) // ce - (self._k - 1) // ce
            eta = self._noise.draw(n_ctrl) if self._noise else zeros_eta
            # fmt: off
            done = _run(self._x, self._ap, self._wcur, self._ws, self._rs, self._k, m, i_base, se, self._dt,
                        self._integ, self._h0, self._p, self._pf, self._cq, self._cop, self._cv, self._g,
                        self._wp, self._use_wind, eta, o_pos, o_vel, o_acc, o_c, o_w, o_ex, o_wind,
                        self._fixed_u, self._u, self._ctrl_every, self._crash_h, self._exact_rho)
            # fmt: on
            if not np.all(np.isfinite(self._x)):
                t_s = (self._k + done) * self._dt
                self._error = f"flight diverged (non-finite state) near t = {t_s:.2f} s"
                raise HilnavError(self._error)
            self._k += done
            if self._ap[AP_CRASH] > 0.5:
                ph = self.phase
                name = "" if self._fixed_u else f" in pilot phase {ph} ({_phase_name(self._schedule, ph)!r})"
                t_s = (self._k - 1) * self._dt
                self._error = f"flight: the aircraft hit the ground at t = {t_s:.2f} s{name}"
                raise HilnavError(self._error)
            if self._ap[AP_DONE] > 0.5:
                self.finished = True
                n_keep = (self._k - 1) // se - i_base + 1
                if n_keep and not np.all(np.isfinite(o_acc[n_keep - 1])):  # its step was not flown
                    t_s = (self._k - 1) * self._dt
                    self._error = f"flight diverged (non-finite state) near t = {t_s:.2f} s"
                    raise HilnavError(self._error)
                break

        def cut(a: np.ndarray) -> np.ndarray:  # copy only when the flight ended early
            return a[:n_keep].copy() if n_keep < n else a

        ex = {name: cut(o_ex[i]) for i, name in enumerate(EXTRA_NAMES)}
        ex["on_ground"] = ex["on_ground"].astype(np.uint8)
        ex["phase"] = ex["phase"].astype(np.int16)
        ex["wind_enu_mps"] = cut(o_wind)
        t0 = self.t_next_ns
        self.samples_done += n_keep
        # trusted: the state was checked finite after every kernel call above, and a NaN in any
        # stored sample (x_k or f(x_k)) propagates into the state by the next step
        return Trajectory.trusted(
            t0_ns=t0, dt_ns=self.sample_dt_ns, pos_enu_m=cut(o_pos), vel_enu_mps=cut(o_vel),
            acc_enu_mps2=cut(o_acc), c_bl=cut(o_c), omega_bl_b=cut(o_w), origin=self.origin, extra=ex,
        )


def simulate_flight(
    aircraft: Aircraft,
    initial_state: InitialState,
    pilot_schedule: list | None,
    wind: WindModel | None = None,
    *,
    duration_s: float = 60.0,
    **run: Any,
) -> Trajectory:
    """Fly the aircraft from initial_state under the scripted pilot (or with the initial
    controls held fixed if pilot_schedule is None) through the wind, for duration_s.

    Returns a Trajectory at rate_hz (every ``store_every``-th step), ending early when the
    last phase's ``until`` holds. origin = (lat0 rad, lon0 rad, h0 m MSL of the runway).
    ``seed``: the scene's master seed; the wind uses its named streams wind/u, wind/v, wind/w.
    The pilot and autopilot run every round(rate_hz/control_rate_hz) steps, i.e. at
    ``control_rate_hz`` when it divides rate_hz (a digital autopilot: controls held between
    updates; every step if rate_hz is lower), so the flown path does not depend on the
    internal rate beyond the integration error. One :class:`FlightRun` advanced once; ``run``:
    its keywords (rate_hz 400, integrator "rk4", seed 0, gains, store_every 1, control_rate_hz 100,
    t0_ns 0, origin (0, 0, 0), exact_density False).
    """
    flight = FlightRun(aircraft, initial_state, pilot_schedule, wind, **run)
    if not (math.isfinite(duration_s) and 0 < duration_s <= 100 * 3600):
        raise HilnavError(f"duration_s must be in (0, 360000] s, got {duration_s}")
    n_samples = round(duration_s * NS_PER_S) // flight.sample_dt_ns
    return flight.advance(n_samples + 1)
