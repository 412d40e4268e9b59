"""The scripted pilot: a schedule of phases, each naming autopilot modes, targets and when it ends.

A schedule is plain data — a list of :class:`Phase` (or of dicts with the same keys, as a
scene TOML carries them as ``[[pilot.phases]]`` tables). Keys carry their units (the pilot's
units: kt, ft, ft/min, deg); :func:`compile_schedule` converts them to SI for the kernel.

Phase keys:

- ``name``: free text (reported in the trajectory's ``extra["phase"]`` as the index).
- ``elevator``: how the elevator is flown —
  ``"fixed"`` (hold ``elevator_deg``; LaRCsim sign, + = nose-down),
  ``"pitch"`` (hold pitch ``pitch_deg``),
  ``"altitude"`` (hold/capture ``alt_ft`` MSL, vertical speed limited by the gains' ``vs_max``),
  ``"vs"`` (hold vertical speed ``vs_fpm``),
  ``"ias"`` (speed on pitch: hold ``ias_kt`` with the elevator — climbs at full throttle),
  ``"flare"`` (sink rate ∝ wheel height: vs_cmd = −AGL/``flare_tau_s`` + ``vs_fpm``, with
  ``vs_fpm`` the small touchdown sink, e.g. −60).
- ``throttle``: a lever position 0…1, or ``"ias"`` (autothrottle holds ``ias_kt``).
- ``lateral``: ``"wings_level"``, ``"bank"`` (hold ``bank_deg``, + = right wing down),
  ``"heading"`` (turn to and hold ``heading_deg``, bank limited to ``bank_max_deg``),
  ``"ground"`` (wheels on the runway: rudder/nose-wheel steer to ``heading_deg``, wings level).
  ``heading_deg`` omitted (None) means: hold the heading the phase starts with.
- ``brake``: main-wheel brake 0…1.
- ``until``: a list of conditions; the phase ends when ANY holds, and the next starts. Each is
  ``"QUANTITY OP VALUE"`` (e.g. ``"ias_kt >= 55"``) or ``{quantity=…, op=…, value=…}``, with
  OP ``>=`` or ``<=`` and QUANTITY one of :data:`QUANTITIES`. If the LAST phase has an
  ``until``, the flight ends when it holds; otherwise it lasts to the end of the run.

Quantities: ``t_phase_s`` (time in this phase), ``t_s`` (since the start), ``ias_kt``,
``alt_ft`` (MSL of the CG), ``agl_ft`` (height of the lowest wheel above the runway plane),
``vs_fpm``, ``heading_err_deg`` (|heading_deg − ψ|), ``on_ground`` (1 when any wheel touches),
``gs_kt`` (ground speed), ``pitch_deg``, ``bank_deg``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from nav.constants import DEG, FT, KNOT
from nav.exceptions import HilnavError

ELEVATOR_MODES = ("fixed", "pitch", "altitude", "vs", "ias", "flare")
LATERAL_MODES = ("wings_level", "bank", "heading", "ground")
QUANTITIES = (
    "t_phase_s",
    "t_s",
    "ias_kt",
    "alt_ft",
    "agl_ft",
    "vs_fpm",
    "heading_err_deg",
    "on_ground",
    "gs_kt",
    "pitch_deg",
    "bank_deg",
)
_Q_SCALE = (1.0, 1.0, KNOT, FT, FT, FT / 60.0, DEG, 1.0, KNOT, DEG, DEG)
OPS = (">=", "<=")
MAX_CONDITIONS = 4
FPM = FT / 60.0

# slots of a compiled phase row (SI)
(
    PF_ELEV,
    PF_THR_MODE,
    PF_THR,
    PF_LAT,
    PF_IAS,
    PF_ALT,
    PF_VS,
    PF_PITCH,
    PF_HDG,
    PF_BANK,
    PF_ELEV_DEG,
    PF_BRAKE,
    PF_FLARE_TAU,
    PF_BANK_MAX,
) = range(14)
N_PF = 14
(EM_FIXED, EM_PITCH, EM_ALT, EM_VS, EM_IAS, EM_FLARE) = range(6)
(LM_LEVEL, LM_BANK, LM_HEADING, LM_GROUND) = range(4)
(Q_TPHASE, Q_T, Q_IAS, Q_ALT, Q_AGL, Q_VS, Q_HDG_ERR, Q_GROUND, Q_GS, Q_PITCH, Q_BANK) = range(11)
N_Q = 11


@dataclass(frozen=True)
class Condition:
    """``quantity op value`` in the pilot's units (see module docstring)."""

    quantity: str
    op: str
    value: float

    @classmethod
    def parse(cls, c: Any, where: str) -> Condition:
        if isinstance(c, Condition):
            cond = c
        elif isinstance(c, str):
            parts = c.split()
            if len(parts) != 3:
                raise HilnavError(f"{where}: condition {c!r} is not 'QUANTITY OP VALUE'")
            try:
                cond = cls(parts[0], parts[1], float(parts[2]))
            except ValueError:
                raise HilnavError(f"{where}: condition {c!r}: value is not a number") from None
        elif isinstance(c, dict) and set(c) == {"quantity", "op", "value"}:
            cond = cls(str(c["quantity"]), str(c["op"]), c["value"])
        else:
            raise HilnavError(f"{where}: condition {c!r} must be a string or {{quantity, op, value}}")
        if cond.quantity not in QUANTITIES:
            raise HilnavError(
                f"{where}: unknown quantity {cond.quantity!r}; allowed: {', '.join(QUANTITIES)}"
            )
        if cond.op not in OPS:
            raise HilnavError(f"{where}: unknown operator {cond.op!r}; allowed: >=, <=")
        if not isinstance(cond.value, int | float) or not math.isfinite(cond.value):
            raise HilnavError(f"{where}: condition value must be a finite number, got {cond.value!r}")
        return cond


@dataclass(frozen=True)
class Phase:
    """One phase of the scripted flight (units in the names; see the module docstring)."""

    name: str = "phase"
    elevator: str = "altitude"
    throttle: float | str = "ias"
    lateral: str = "heading"
    ias_kt: float = 100.0
    alt_ft: float = 3000.0
    vs_fpm: float = 0.0
    pitch_deg: float = 0.0
    heading_deg: float | None = None
    bank_deg: float = 0.0
    bank_max_deg: float = 25.0
    elevator_deg: float = 0.0
    brake: float = 0.0
    flare_tau_s: float = 3.0
    until: tuple[Condition, ...] = field(default_factory=tuple)


def _phase(item: Any, i: int) -> Phase:
    if isinstance(item, Phase):
        d = {f.name: getattr(item, f.name) for f in fields(Phase)}
    elif isinstance(item, dict):
        d = dict(item)
    else:
        raise HilnavError(f"pilot phase {i}: must be a table/dict or Phase, got {type(item).__name__}")
    where = f"pilot phase {i} ({d.get('name', 'phase')!r})"
    known = {f.name for f in fields(Phase)}
    extra = set(d) - known
    if extra:
        raise HilnavError(f"{where}: unknown key(s) {sorted(extra)}; allowed: {sorted(known)}")
    until = d.get("until", ())
    if isinstance(until, str | dict | Condition):
        until = [until]
    d["until"] = tuple(Condition.parse(c, where) for c in until)
    if len(d["until"]) > MAX_CONDITIONS:
        raise HilnavError(f"{where}: at most {MAX_CONDITIONS} 'until' conditions")
    ph = Phase(**d)
    if ph.elevator not in ELEVATOR_MODES:
        raise HilnavError(f"{where}: elevator {ph.elevator!r}; allowed: {', '.join(ELEVATOR_MODES)}")
    if ph.lateral not in LATERAL_MODES:
        raise HilnavError(f"{where}: lateral {ph.lateral!r}; allowed: {', '.join(LATERAL_MODES)}")
    if isinstance(ph.throttle, str):
        if ph.throttle != "ias":
            raise HilnavError(f"{where}: throttle {ph.throttle!r}; allowed: a number 0..1 or 'ias'")
    elif not 0.0 <= ph.throttle <= 1.0:
        raise HilnavError(f"{where}: throttle {ph.throttle} outside 0..1")
    for key in ("ias_kt", "alt_ft", "vs_fpm", "pitch_deg", "heading_deg", "bank_deg", "elevator_deg"):
        v = getattr(ph, key)
        if key == "heading_deg" and v is None:
            continue
        if not isinstance(v, int | float) or not math.isfinite(v):
            raise HilnavError(f"{where}: {key} must be a finite number, got {v!r}")
    checks = {
        "brake": (0.0, 1.0),
        "bank_max_deg": (1.0, 75.0),
        "bank_deg": (-75.0, 75.0),
        "flare_tau_s": (0.3, 30.0),
        "pitch_deg": (-30.0, 30.0),
        "ias_kt": (20.0, 200.0),
    }
    for key, (lo, hi) in checks.items():
        v = getattr(ph, key)
        if not lo <= v <= hi:
            raise HilnavError(f"{where}: {key} = {v} outside [{lo}, {hi}]")
    return ph


def parse_schedule(items: list[Any]) -> list[Phase]:
    """Validate a schedule (Phase objects or dicts); HilnavError names the phase and key."""
    if not isinstance(items, list | tuple) or not items:
        raise HilnavError("pilot schedule must be a non-empty list of phases")
    return [_phase(it, i) for i, it in enumerate(items)]


def compile_schedule(items: list[Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(phase rows (n, N_PF) SI, condition quantity codes (n, 4) (−1 = none), op codes, values SI)."""
    phases = parse_schedule(items)
    n = len(phases)
    pf = np.zeros((n, N_PF))
    cq = np.full((n, MAX_CONDITIONS), -1, dtype=np.int64)
    cop = np.zeros((n, MAX_CONDITIONS), dtype=np.int64)
    cv = np.zeros((n, MAX_CONDITIONS))
    for i, ph in enumerate(phases):
        r = pf[i]
        r[PF_ELEV] = ELEVATOR_MODES.index(ph.elevator)
        r[PF_THR_MODE] = 1.0 if ph.throttle == "ias" else 0.0
        r[PF_THR] = 0.0 if ph.throttle == "ias" else float(ph.throttle)
        r[PF_LAT] = LATERAL_MODES.index(ph.lateral)
        r[PF_IAS], r[PF_ALT], r[PF_VS] = ph.ias_kt * KNOT, ph.alt_ft * FT, ph.vs_fpm * FPM
        r[PF_PITCH], r[PF_BANK] = ph.pitch_deg * DEG, ph.bank_deg * DEG
        r[PF_HDG] = math.nan if ph.heading_deg is None else ph.heading_deg * DEG
        r[PF_ELEV_DEG], r[PF_BRAKE], r[PF_FLARE_TAU] = ph.elevator_deg * DEG, ph.brake, ph.flare_tau_s
        r[PF_BANK_MAX] = ph.bank_max_deg * DEG
        for j, c in enumerate(ph.until):
            q = QUANTITIES.index(c.quantity)
            cq[i, j], cop[i, j], cv[i, j] = q, OPS.index(c.op), float(c.value) * _Q_SCALE[q]
    return pf, cq, cop, cv


def pattern_flight(
    cruise_alt_ft: float = 3000.0,
    cruise_ias_kt: float = 100.0,
    cruise_s: float = 300.0,
    runway_heading_deg: float = 0.0,
    cruise_heading_deg: float = 90.0,
) -> list[Phase]:
    """A whole flight from brake release to full stop: take-off roll, rotate, climb at Vy,
    turn, level off, cruise on autopilot, turn back, descend, flare, land, brake.

    Written as the plain dicts a scene TOML carries (``[[pilot.phases]]``)."""
    rw, cr, back = runway_heading_deg, cruise_heading_deg, (cruise_heading_deg + 180.0) % 360.0
    alt, ias = cruise_alt_ft, cruise_ias_kt
    # fmt: off
    phases = [
        dict(name="take-off roll", elevator="fixed", elevator_deg=0.0, throttle=1.0, lateral="ground",
             heading_deg=rw, until=["ias_kt >= 55"]),
        dict(name="rotate", elevator="fixed", elevator_deg=-20.0, throttle=1.0, lateral="ground",
             heading_deg=rw, until=["pitch_deg >= 7", "agl_ft >= 3"]),
        dict(name="lift-off", elevator="pitch", pitch_deg=8.0, throttle=1.0, lateral="ground",
             heading_deg=rw, until=["agl_ft >= 30"]),
        dict(name="initial climb", elevator="pitch", pitch_deg=8.0, throttle=1.0, lateral="heading",
             heading_deg=rw, until=["agl_ft >= 300"]),
        dict(name="climb", elevator="ias", ias_kt=74.0, throttle=1.0, lateral="heading", heading_deg=cr,
             bank_max_deg=20.0, until=[f"alt_ft >= {alt - 100.0}"]),
        dict(name="level off", elevator="altitude", alt_ft=alt, throttle="ias", ias_kt=ias,
             lateral="heading", heading_deg=cr, until=["t_phase_s >= 60"]),
        dict(name="cruise", elevator="altitude", alt_ft=alt, throttle="ias", ias_kt=ias,
             lateral="heading", heading_deg=cr, until=[f"t_phase_s >= {cruise_s}"]),
        dict(name="turn back", elevator="altitude", alt_ft=alt, throttle="ias", ias_kt=80.0,
             lateral="heading", heading_deg=back, until=["t_phase_s >= 60"]),
        dict(name="descent", elevator="vs", vs_fpm=-500.0, throttle="ias", ias_kt=70.0,
             lateral="heading", heading_deg=back, until=["agl_ft <= 40"]),
        dict(name="flare", elevator="flare", vs_fpm=-60.0, flare_tau_s=4.0, throttle=0.0,
             lateral="wings_level", until=["on_ground >= 1"]),
        dict(name="landing roll", elevator="fixed", elevator_deg=-10.0, throttle=0.0, lateral="ground",
             until=["t_phase_s >= 2"]),
        dict(name="braking", elevator="fixed", elevator_deg=-10.0, throttle=0.0, lateral="ground",
             brake=1.0, until=["gs_kt <= 0.5"]),
    ]
    # fmt: on
    return parse_schedule(phases)
