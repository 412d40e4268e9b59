"""Aircraft data model: pydantic-validated TOML (geometry, mass, inertia, thrust, aero, surfaces, gear).

Mass properties: with a ``[balance]`` table (the c172p's) the mass, CG and inertia follow from
the empty aircraft plus the stations' point masses of the loading (:class:`Balance`,
:meth:`Aircraft.with_loading`), and the kernel gets the aerodynamic reference point and the
thrust point as CG-relative arms (``P_RA_X``, ``P_RT_X``); without one, ``[mass]`` gives them
directly and forces act through the CG.

Another aircraft is a new TOML file, not new code (``sim/data/aircraft/c172p.toml`` is the
reference, with a comment per key). Units are SI, named in the keys (``_m2``, ``_kg``,
``_kgm2``, ``_n_per_m``), except control-surface limits, which are in degrees (``_deg``).

Aerodynamic derivatives are per rad in the usual aero axes (x forward, y right, z down;
p, q, r roll/pitch/yaw rates); rate terms are normalised by b/(2V) for p and r, by c̄/(2V)
for q and α̇. sim/aero.py maps them onto the seed's body axes (X right wing, Y forward,
Z up) with p = ω_YB, q = ω_XB, r = −ω_ZB; moments (L roll right-wing-down +, M pitch
nose-up +, N yaw nose-right +) become M^B = (M, L, −N). Inertia: J^B = [[I_yy, 0, 0],
[0, I_xx, I_xz], [0, I_xz, I_zz]]. Surface signs are LaRCsim's: δE > 0 nose-down,
δA > 0 right-wing-up, δR > 0 nose-left.

:func:`Aircraft.params` packs everything into one float64 vector for the numba kernel;
the ``P_*`` indices below name its slots.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from nav.constants import DEG
from nav.exceptions import HilnavError

DATA_DIR = Path(__file__).parent / "data" / "aircraft"

Pos = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Fin = Annotated[float, Field(allow_inf_nan=False)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Geometry(_Model):
    wing_area_m2: Pos
    span_m: Pos
    chord_m: Pos


class MassProps(_Model):
    """Mass and inertia about the CG (as flown: with a ``[balance]`` table, of the loading)."""

    mass_kg: Pos
    ixx_roll_kgm2: Pos
    iyy_pitch_kgm2: Pos
    izz_yaw_kgm2: Pos
    ixz_kgm2: Fin = 0.0


Vec3 = tuple[Fin, Fin, Fin]


class Station(_Model):
    """A point mass of the loading (pilot, passenger, fuel, baggage) at its structural position."""

    name: str
    position_m: Vec3  #: structural frame: x aft of the datum, y right, z up, m
    mass_kg: NonNeg = 0.0  #: the default loading
    max_kg: Pos = 1e6  #: a loading above it is refused (seat, tank, compartment limit)


class Balance(_Model):
    """``[balance]``: the weight-and-balance of the aircraft (as a POH's, or JSBSim's mass_balance).

    Positions are in the aircraft's structural frame (x aft of the datum, y right, z up, m). The
    empty aircraft's mass, CG and inertia about that CG, plus the stations' point masses, give the
    flown mass, CG and inertia (parallel-axis theorem). The aerodynamic coefficients hold about
    ``aero_reference_m``; thrust acts forward along the body axis through ``thrust_point_m``. The
    gear's ``position_b_m`` are measured from the CG of the *default* loading."""

    empty_mass_kg: Pos
    empty_cg_m: Vec3
    empty_ixx_roll_kgm2: Pos  #: about the empty CG
    empty_iyy_pitch_kgm2: Pos
    empty_izz_yaw_kgm2: Pos
    empty_ixz_kgm2: Fin = 0.0
    aero_reference_m: Vec3
    thrust_point_m: Vec3
    stations: list[Station] = Field(default_factory=list)

    def flown(self, loading: dict[str, float] | None = None) -> tuple[MassProps, np.ndarray]:
        """(mass properties about the CG, CG in the structural frame m) of ``loading`` (station
        name → kg; absent stations keep their default). HilnavError names a bad station."""
        load = {st.name: st.mass_kg for st in self.stations}
        for k, v in (loading or {}).items():
            if k not in load:
                raise HilnavError(f"loading: unknown station {k!r}; allowed: {', '.join(load)}")
            st = next(s for s in self.stations if s.name == k)
            if not (math.isfinite(v) and 0.0 <= v <= st.max_kg):
                raise HilnavError(f"loading: {k} = {v} kg outside [0, {st.max_kg:g}] kg")
            load[k] = float(v)
        pts = [(self.empty_mass_kg, np.array(self.empty_cg_m))]
        pts += [(load[st.name], np.array(st.position_m)) for st in self.stations]
        m = sum(w for w, _ in pts)
        cg = sum(w * r for w, r in pts) / m
        # structural axes: x aft, y right, z up; J_s about the CG (I_xx about x: roll, I_yy: pitch)
        j = np.array([[self.empty_ixx_roll_kgm2, 0.0, -self.empty_ixz_kgm2],
                      [0.0, self.empty_iyy_pitch_kgm2, 0.0],
                      [-self.empty_ixz_kgm2, 0.0, self.empty_izz_yaw_kgm2]])
        for w, r in pts:
            d = r - cg
            j += w * (float(d @ d) * np.eye(3) - np.outer(d, d))
        # structural (x aft, z up) and aero (x fwd, z down) axes share I_xx, I_yy, I_zz, I_xz
        return MassProps(mass_kg=m, ixx_roll_kgm2=j[0, 0], iyy_pitch_kgm2=j[1, 1], izz_yaw_kgm2=j[2, 2],
                         ixz_kgm2=-j[0, 2]), cg


def structural_to_body(d: np.ndarray) -> np.ndarray:
    """A structural-frame offset (x aft, y right, z up) in the body axes (X right wing, Y fwd, Z up)."""
    return np.array([d[1], -d[0], d[2]])


class Propulsion(_Model):
    power_max_w: Pos
    static_thrust_n: Pos
    efficiency_vs_tas: list[tuple[NonNeg, Annotated[float, Field(gt=0.0, le=1.0)]]]

    @field_validator("efficiency_vs_tas")
    @classmethod
    def _table(cls, v: list[tuple[float, float]]) -> list[tuple[float, float]]:
        if not 2 <= len(v) <= MAX_ETA_POINTS:
            raise ValueError(f"needs 2..{MAX_ETA_POINTS} [tas_mps, eta] rows, got {len(v)}")
        tas = [r[0] for r in v]
        if any(b <= a for a, b in itertools.pairwise(tas)):
            raise ValueError("TAS column must increase strictly")
        return v


class Lift(_Model):
    zero: Fin
    alpha: Pos
    alpha_dot: Fin = 0.0
    q: Fin = 0.0
    de: Fin = 0.0
    max: Pos = 1.5
    min: Annotated[float, Field(lt=0.0)] = -1.0


class Drag(_Model):
    zero: Pos
    k: NonNeg
    de: NonNeg = 0.0
    beta: NonNeg = 0.0


class Side(_Model):
    beta: Fin
    p: Fin = 0.0
    r: Fin = 0.0
    dr: Fin = 0.0


class Roll(_Model):
    beta: Fin
    p: Fin
    r: Fin = 0.0
    da: Fin
    dr: Fin = 0.0


class Pitch(_Model):
    zero: Fin = 0.0
    alpha: Fin
    alpha_dot: Fin = 0.0
    q: Fin
    de: Fin


class Yaw(_Model):
    beta: Fin
    p: Fin = 0.0
    r: Fin
    da: Fin = 0.0
    dr: Fin


class Aero(_Model):
    #: |α| up to which the linear derivatives are used as they are (see sim/aero.py: beyond
    #: it the α terms see a bounded, 2π-periodic effective α; reversed flow is mirrored)
    alpha_linear_max_deg: Annotated[float, Field(gt=0.0, lt=90.0)] = 20.0
    lift: Lift
    drag: Drag
    side: Side
    roll: Roll
    pitch: Pitch
    yaw: Yaw


class Surfaces(_Model):
    elevator_min_deg: Annotated[float, Field(lt=0.0, ge=-60.0)]
    elevator_max_deg: Annotated[float, Field(gt=0.0, le=60.0)]
    aileron_max_deg: Annotated[float, Field(gt=0.0, le=60.0)]
    rudder_max_deg: Annotated[float, Field(gt=0.0, le=60.0)]
    rate_deg_per_s: Pos = 60.0
    throttle_rate_per_s: Pos = 0.5
    nosewheel_max_deg: NonNeg = 0.0


class Wheel(_Model):
    """One gear contact point (a wheel, or a skid: ``braked = false``, not steerable)."""

    name: str
    position_b_m: tuple[Fin, Fin, Fin]
    spring_n_per_m: Pos
    damper_n_s_per_m: NonNeg
    steerable: bool = False
    braked: bool = False


class Gear(_Model):
    rolling_friction: NonNeg = 0.02
    side_friction: NonNeg = 0.8
    brake_friction: NonNeg = 0.5
    friction_speed_mps: Pos = 0.1
    #: static friction (stiction): each contact point is held to an anchor on the runway by a
    #: horizontal tyre spring/damper, capped by the friction limits (the anchor slides beyond)
    tyre_stiffness_n_per_m: Pos = 100_000.0
    tyre_damping_n_s_per_m: NonNeg = 5_000.0
    wheels: list[Wheel]

    @field_validator("wheels")
    @classmethod
    def _wheels(cls, v: list[Wheel]) -> list[Wheel]:
        if not 3 <= len(v) <= MAX_WHEELS:
            raise ValueError(f"needs 3..{MAX_WHEELS} wheels, got {len(v)}")
        return v


class Aircraft(_Model):
    """One aircraft: all data the 6-DOF kernel needs (see module docstring for axes/signs)."""

    name: str
    source: str = ""
    geometry: Geometry
    #: as flown; computed from ``balance`` and the loading when the file has a [balance] table
    mass: MassProps
    balance: Balance | None = None
    loading: dict[str, float] = Field(default_factory=dict)  #: station → kg (absent: the defaults)
    propulsion: Propulsion
    aero: Aero
    surfaces: Surfaces
    gear: Gear

    @model_validator(mode="before")
    @classmethod
    def _mass_from_balance(cls, data: object) -> object:
        if isinstance(data, dict) and data.get("balance") is not None and data.get("mass") is None:
            bal = data["balance"]
            bal = bal if isinstance(bal, Balance) else Balance.model_validate(bal)
            try:
                mass, _ = bal.flown(data.get("loading"))
            except HilnavError as exc:
                raise ValueError(str(exc)) from None
            data = {**data, "balance": bal, "mass": mass}
        return data

    @model_validator(mode="after")
    def _inertia(self) -> Aircraft:
        m = self.mass
        if m.ixx_roll_kgm2 * m.izz_yaw_kgm2 - m.ixz_kgm2**2 <= 0.0:
            raise ValueError("mass: inertia tensor is not positive definite (I_xz too large)")
        return self

    def with_loading(self, loading: dict[str, float]) -> Aircraft:
        """A copy with another loading (station → kg; the others keep their default): mass, CG and
        inertia from the weight-and-balance (needs a [balance] table)."""
        if self.balance is None:
            raise HilnavError(f"aircraft {self.name!r} has no [balance] table: its loading cannot change")
        data = self.model_dump()
        data.update(mass=None, loading={**self.loading, **loading})
        return aircraft_from_dict(data, f"aircraft {self.name!r}")

    def cg_m(self) -> np.ndarray | None:
        """The flown CG in the structural frame, m (None without a [balance] table)."""
        return None if self.balance is None else self.balance.flown(self.loading)[1]

    def offsets_b_m(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(aero reference point, thrust point, default-loading CG) relative to the flown CG in body
        axes, m: zeros without a [balance] table (forces through the CG, the gear as given)."""
        if self.balance is None:
            z = np.zeros(3)
            return z, z.copy(), z.copy()
        b = self.balance
        cg = b.flown(self.loading)[1]
        cg0 = b.flown(None)[1]
        return (structural_to_body(np.array(b.aero_reference_m) - cg),
                structural_to_body(np.array(b.thrust_point_m) - cg), structural_to_body(cg0 - cg))

    def with_mass(self, mass_kg: float) -> Aircraft:
        """A copy at another mass (inertia and CG unchanged; ``with_loading`` moves them too)."""
        if not (math.isfinite(mass_kg) and mass_kg > 0):
            raise HilnavError(f"aircraft mass must be > 0 kg, got {mass_kg}")
        return self.model_copy(update={"mass": self.mass.model_copy(update={"mass_kg": float(mass_kg)})})

    def params(self) -> np.ndarray:
        """Pack into the float64 parameter vector of the flight kernel (slots P_*)."""
        p = np.zeros(N_PARAMS)
        g, m, a, s, gr = self.geometry, self.mass, self.aero, self.surfaces, self.gear
        p[P_S], p[P_B], p[P_C] = g.wing_area_m2, g.span_m, g.chord_m
        p[P_MASS] = m.mass_kg
        # J^B in the seed's axes: X = pitch axis, Y = roll axis, Z = up (yaw)
        p[P_JX], p[P_JY], p[P_JZ], p[P_JYZ] = m.iyy_pitch_kgm2, m.ixx_roll_kgm2, m.izz_yaw_kgm2, m.ixz_kgm2
        p[P_PMAX], p[P_TSTATIC] = self.propulsion.power_max_w, self.propulsion.static_thrust_n
        tab = self.propulsion.efficiency_vs_tas
        p[P_NETA] = len(tab)
        for i, (v, eta) in enumerate(tab):
            p[P_ETA_V + i], p[P_ETA + i] = v, eta
        vals = [
            a.lift.zero,
            a.lift.alpha,
            a.lift.alpha_dot,
            a.lift.q,
            a.lift.de,
            a.lift.max,
            a.lift.min,
            a.drag.zero,
            a.drag.k,
            a.drag.de,
            a.drag.beta,
            a.side.beta,
            a.side.p,
            a.side.r,
            a.side.dr,
            a.roll.beta,
            a.roll.p,
            a.roll.r,
            a.roll.da,
            a.roll.dr,
            a.pitch.zero,
            a.pitch.alpha,
            a.pitch.alpha_dot,
            a.pitch.q,
            a.pitch.de,
            a.yaw.beta,
            a.yaw.p,
            a.yaw.r,
            a.yaw.da,
            a.yaw.dr,
        ]
        p[P_CL0 : P_CL0 + len(vals)] = vals
        p[P_DE_MIN], p[P_DE_MAX] = s.elevator_min_deg * DEG, s.elevator_max_deg * DEG
        p[P_DA_MAX], p[P_DR_MAX] = s.aileron_max_deg * DEG, s.rudder_max_deg * DEG
        p[P_SURF_RATE], p[P_THR_RATE] = s.rate_deg_per_s * DEG, s.throttle_rate_per_s
        p[P_STEER_MAX] = s.nosewheel_max_deg * DEG
        p[P_MU_ROLL], p[P_MU_SIDE], p[P_MU_BRAKE], p[P_MU_V0] = (
            gr.rolling_friction,
            gr.side_friction,
            gr.brake_friction,
            gr.friction_speed_mps,
        )
        r_aero, r_thrust, r_cg0 = self.offsets_b_m()
        p[P_RA_X : P_RA_X + 3] = r_aero
        p[P_RT_X : P_RT_X + 3] = r_thrust
        p[P_NWHEELS] = len(gr.wheels)
        for i, w in enumerate(gr.wheels):
            o = P_WHEEL0 + i * WHEEL_STRIDE
            p[o : o + 3] = np.array(w.position_b_m) + r_cg0  # measured from the default loading's CG
            p[o + 3], p[o + 4] = w.spring_n_per_m, w.damper_n_s_per_m
            p[o + 5], p[o + 6] = float(w.steerable), float(w.braked)
        reach = max(math.sqrt(sum(c * c for c in np.array(w.position_b_m) + r_cg0)) for w in gr.wheels)
        p[P_GEAR_REACH] = reach * (1.0 + 1e-9) + 1e-6
        p[P_ALPHA_LIN] = a.alpha_linear_max_deg * DEG
        p[P_SEC_ALPHA_LIN] = 1.0 / math.cos(p[P_ALPHA_LIN])
        p[P_TYRE_K], p[P_TYRE_C] = gr.tyre_stiffness_n_per_m, gr.tyre_damping_n_s_per_m
        return p


MAX_ETA_POINTS = 8
MAX_WHEELS = 4
WHEEL_STRIDE = 7

# parameter-vector slots (read by the flight kernels: sim.aero, sim.propulsion, sim.gear, sim.rigid_body)
P_S, P_B, P_C, P_MASS, P_JX, P_JY, P_JZ, P_JYZ = range(8)
P_PMAX, P_TSTATIC, P_NETA = 8, 9, 10
P_ETA_V = 11
P_ETA = P_ETA_V + MAX_ETA_POINTS
_A0 = P_ETA + MAX_ETA_POINTS
(
    P_CL0,
    P_CLA,
    P_CLAD,
    P_CLQ,
    P_CLDE,
    P_CLMAX,
    P_CLMIN,
    P_CD0,
    P_CDK,
    P_CDDE,
    P_CDB,
    P_CYB,
    P_CYP,
    P_CYR,
    P_CYDR,
    P_CRB,
    P_CRP,
    P_CRR,
    P_CRDA,
    P_CRDR,
    P_CM0,
    P_CMA,
    P_CMAD,
    P_CMQ,
    P_CMDE,
    P_CNB,
    P_CNP,
    P_CNR,
    P_CNDA,
    P_CNDR,
) = range(_A0, _A0 + 30)
P_DE_MIN, P_DE_MAX, P_DA_MAX, P_DR_MAX, P_SURF_RATE, P_THR_RATE, P_STEER_MAX = range(_A0 + 30, _A0 + 37)
P_MU_ROLL, P_MU_SIDE, P_MU_BRAKE, P_MU_V0, P_NWHEELS = range(_A0 + 37, _A0 + 42)
P_WHEEL0 = _A0 + 42
#: max distance of a wheel contact point from the CG (m), slightly enlarged: with the CG higher
#: than this above the runway plane no wheel can touch, so the kernel skips the gear
P_GEAR_REACH = P_WHEEL0 + MAX_WHEELS * WHEEL_STRIDE
#: |α| limit of the linear aero model, rad (aero.alpha_linear_max_deg)
P_ALPHA_LIN = P_GEAR_REACH + 1
#: horizontal tyre spring (N/m) and damper (N·s/m) of the static-friction anchors
P_TYRE_K, P_TYRE_C = P_ALPHA_LIN + 1, P_ALPHA_LIN + 2
P_SEC_ALPHA_LIN = P_TYRE_C + 1  #: 1/cos(α_lin)
#: aerodynamic reference point and thrust point relative to the CG, body axes, m ([balance])
P_RA_X = P_SEC_ALPHA_LIN + 1
P_RT_X = P_RA_X + 3
N_PARAMS = P_RT_X + 3


def _loc(err: dict) -> str:
    return ".".join(str(x) for x in err["loc"])


def aircraft_from_dict(data: dict, source: str = "<dict>") -> Aircraft:
    """Validate a mapping (as read from TOML); HilnavError names the source and the key."""
    try:
        return Aircraft.model_validate(data)
    except ValidationError as exc:
        e = exc.errors()[0]
        raise HilnavError(f"{source}: key '{_loc(e) or '<root>'}': {e['msg']}") from None


def load_aircraft(path: str | Path = "c172p") -> Aircraft:
    """Load an aircraft TOML; a bare name (``"c172p"``) means sim/data/aircraft/<name>.toml."""
    p = Path(path)
    if p.suffix != ".toml" and not p.exists():
        p = DATA_DIR / f"{p.name}.toml"
    try:
        with open(p, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        builtin = ", ".join(sorted(q.stem for q in DATA_DIR.glob("*.toml")))
        raise HilnavError(
            f"aircraft file not found: {p} (built-in aircraft: {builtin}; or a path to a TOML file)"
        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise HilnavError(f"{p}: not valid TOML: {exc}") from None
    return aircraft_from_dict(data, str(p))
