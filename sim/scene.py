"""Scene files: the TOML that says what to simulate and what to write into the recording.

A scene names only what it needs (docs/scenes.md): a vehicle (``cessna`` with an aircraft
data file, ``car`` with a route, ``static``), its initial state, a pilot schedule (Cessna),
the environment (Earth model, wind), the sensors with their error-model file (absent →
ideal) and the outputs (IMU serial and/or CAN profile, NMEA sentences and/or UBX NAV-PVT,
GNSS rate, truth channels). Nothing that is not named is computed.

Validation is pydantic with ``extra="forbid"`` everywhere: every bad value becomes a
:class:`nav.exceptions.HilnavError` naming the file, the key path and the allowed values.
Units are SI unless the key name says otherwise (``…_deg``, ``…_kias``, ``…_ft``).
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import BaseModel, Field, ValidationError, field_validator, model_validator

from nav.exceptions import HilnavError
from sim.vehicles import KINDS, vehicle_kind
from sim.vehicles.base import Strict
from sim.vehicles.car import Drive, RouteSegment, WaypointSpec
from sim.vehicles.cessna import Pilot

SCENE_DIR = Path(__file__).parent / "data" / "scenes"

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


_Strict = Strict


# --------------------------------------------------------------------------- scene header
class SceneHeader(_Strict):
    """``[scene]``: name, duration, master seed and the GPS/UTC start time."""

    name: str = ""
    description: str = ""
    duration_s: float = Field(gt=0, le=48 * 3600)
    seed: int = Field(default=0, ge=0, lt=2**63)
    start_utc: str = "2026-01-01T00:00:00Z"  #: UTC time of t = 0 (ISO 8601)
    leap_seconds: int = Field(default=18, ge=0, le=100)  #: GPS − UTC, s

    @field_validator("start_utc")
    @classmethod
    def _iso(cls, v: str) -> str:
        from sim.ideal_sensors import utc_to_unix_ns

        utc_to_unix_ns(v)  # HilnavError is a ValueError: pydantic reports it under the key
        return v


class Integration(_Strict):
    """``[integration]``: internal rate and scheme of the vehicle model (any rate works for the
    IMU: the ideal sensors integrate/interpolate the internal samples over 10 ms frames and
    1/600 s control samples); the step must be a whole number of ns."""

    rate_hz: int = Field(default=400, ge=100, le=20_000)
    integrator: Literal["rk4", "rk2", "euler"] = "rk4"
    chunk_s: float = Field(default=60.0, gt=0, le=3600)  #: render chunk length (memory bound)

    @field_validator("rate_hz")
    @classmethod
    def _multiple(cls, v: int) -> int:
        if 1_000_000_000 % v:
            raise ValueError("must divide 1 s into whole ns, e.g. 100, 200, 400, 500, 800, 1000, 2000 Hz")
        return v


# --------------------------------------------------------------------------- vehicles
#: ``[vehicle]``: one table model per registered vehicle kind (sim.vehicles), told apart by ``kind``
Vehicle = Annotated[Union[tuple(k.vehicle_model for k in KINDS.values())], Field(discriminator="kind")]  # type: ignore[valid-type]  # noqa: UP007


class Initial(_Strict):
    """``[initial]``: position of the flat-Earth origin and the vehicle's initial state."""

    lat_deg: float = Field(ge=-89.9, le=89.9)
    lon_deg: float = Field(ge=-180, le=180)
    h_m: float = Field(default=0.0, ge=-500, le=20_000)
    heading_deg: float = Field(default=0.0, ge=-360, le=360)
    speed_mps: float = Field(default=0.0, ge=0, le=120)  #: car/static: 0; Cessna: > 0 → airborne trim (IAS)
    agl_m: float = Field(default=0.0, ge=0, le=5000)  #: Cessna airborne start: height above the origin
    pitch_deg: float = Field(default=0.0, ge=-30, le=30)  #: static scene / car road grade
    roll_deg: float = Field(default=0.0, ge=-60, le=60)  #: static scene only


# --------------------------------------------------------------------------- environment
def _wind_model() -> Any:
    from sim.wind import WindModel

    return WindModel


class Environment(_Strict):
    """``[environment]``: Earth model; ``[environment.wind]`` (Cessna only): a sim.wind.WindModel."""

    #: WGS-84 by default; "sphere" (R = 6 371 km, g = 9.81) only to reproduce the seed's figures
    earth: Literal["sphere", "wgs84"] = "wgs84"
    #: heights above MSL on the wire (and [initial] h_m) through this geoid; absent: "egm96" on
    #: WGS-84, "none" (N = 0) on the sphere (nav.geoid)
    geoid: Literal["egm96", "none"] | None = None
    earth_rate: bool = True  #: False only for debugging (gyros then read no Earth rate)
    wind: _wind_model() | None = None  # type: ignore[valid-type]

    @property
    def geoid_model(self) -> str:
        """The geoid in use: ``geoid``, or by default "egm96" on WGS-84 and "none" on the sphere."""
        return self.geoid or ("egm96" if self.earth == "wgs84" else "none")

    @model_validator(mode="after")
    def _geoid_fits_the_earth(self) -> Environment:
        if self.geoid == "egm96" and self.earth != "wgs84":
            raise ValueError("geoid 'egm96' is referred to the WGS-84 ellipsoid: use earth = 'wgs84', "
                             "or geoid = 'none' on the sphere")
        return self


# --------------------------------------------------------------------------- sensors
class ImuSensor(_Strict):
    error_model: str | None = None  #: built-in name or path; absent → ideal
    #: the gyro bias model to simulate, overriding the error model's gyro.model (absent: the file's)
    gyro_model: Literal["wave", "continuous", "none"] | None = None
    mount_deg: Vec3 | None = None  #: IMU mounting (heading, pitch, roll) of the IMU frame in B
    stream: str = "imu"

    @model_validator(mode="after")
    def _gyro_model_needs_a_file(self) -> ImuSensor:
        if self.gyro_model is not None and not self.error_model:
            raise ValueError("gyro_model needs error_model (the file that holds the gyro model's table)")
        return self


class GnssOutage(_Strict):
    """``[[sensors.gnss.outages]]``: no GNSS fix for duration_s from start_s (s after the scene start)."""

    start_s: Annotated[float, Field(ge=0, le=1e7, allow_inf_nan=False)]
    duration_s: Annotated[float, Field(gt=0, le=1e7, allow_inf_nan=False)]


class GnssSensor(_Strict):
    rate_hz: int = Field(default=10, gt=0, le=20)
    error_model: str | None = None  #: built-in name or path (its [gnss] part); absent → ideal
    lever_arm_b_m: Vec3 | None = None  #: antenna position in B relative to the IMU, m
    stream: str = "gnss"
    #: outage events (with or without an error model; they add to the model's [[gnss.outages]])
    outages: list[GnssOutage] = Field(default_factory=list)
    #: stated receiver status when the error model has no [gnss.constellation] (which varies them)
    num_sv: int = Field(default=10, ge=4, le=64)
    hdop: float = Field(default=0.9, gt=0, le=50)
    pdop: float = Field(default=1.5, gt=0, le=50)

    @field_validator("rate_hz")
    @classmethod
    def _grid(cls, v: int) -> int:
        if 1_000_000_000 % v:
            raise ValueError("must give an integer-ns period: one of 1, 2, 4, 5, 8, 10, 16, 20 Hz")
        return v


class Sensors(_Strict):
    imu: ImuSensor | None = None
    gnss: GnssSensor | None = None


# --------------------------------------------------------------------------- outputs
class ImuSerialOut(_Strict):
    profile: Literal["hg1700-ag58", "hg1700-ag62", "hg4930"] = "hg1700-ag58"
    source: str = "imu"
    #: line rate, bit/s; absent: the profile's (daq.imu_profile: 1 Mbit/s RS-422 for the HG4930 async link)
    baud: int | None = Field(default=None, gt=0)


class ImuCanOut(_Strict):
    dbc: str = "hg1700"  #: built-in DBC name or path
    source: str = "imu_can"
    bitrate: int = Field(default=1_000_000, ge=10_000, le=1_000_000)
    control: bool = False  #: also send the 600 Hz rate/acceleration frames


NmeaName = Literal["GGA", "RMC", "VTG", "GST", "ZDA"]


class NmeaOut(_Strict):
    sentences: Annotated[list[NmeaName], Field(min_length=1)] = Field(
        default_factory=lambda: ["GGA", "RMC"]
    )
    talker: Literal["GP", "GN", "GL", "GA"] = "GP"
    source: str = "gnss"
    baud: int = Field(default=115_200, gt=0)


class UbxOut(_Strict):
    messages: Annotated[list[Literal["NAV-PVT"]], Field(min_length=1)] = Field(
        default_factory=lambda: ["NAV-PVT"]
    )
    source: str = "gnss_ubx"
    baud: int = Field(default=115_200, gt=0)


class TruthOut(_Strict):
    rate_hz: int = Field(default=100, gt=0, le=1000)

    @field_validator("rate_hz")
    @classmethod
    def _on_the_vehicle_grid(cls, v: int) -> int:
        # whole-ns period, and every 100 ms (the 10 Hz vehicle truth) on a truth sample
        if 1_000_000_000 % v or v % 10:
            ok = ", ".join(str(r) for r in range(10, 1001, 10) if 1_000_000_000 % r == 0)
            raise ValueError(f"must be a multiple of 10 Hz with a whole-ns period: {ok} Hz")
        return v
    trajectory: bool = True  #: position/velocity/attitude (+ lat/lon/h) at ``rate_hz``
    ideal_imu: bool = True  #: ideal Δθ/Δv per 10 ms frame
    errors: bool = True  #: realised error signals (if an error model is named)


class Outputs(_Strict):
    compression: Literal["lz4", "zstd", "none"] = "none"  #: MCAP chunk compression (none: fastest render)
    imu_serial: ImuSerialOut | None = None
    imu_can: ImuCanOut | None = None
    nmea: NmeaOut | None = None
    ubx: UbxOut | None = None
    truth: TruthOut | None = None


# --------------------------------------------------------------------------- the scene
class Scene(_Strict):
    """A validated scene file (see docs/scenes.md)."""

    scene: SceneHeader
    vehicle: Vehicle
    initial: Initial
    integration: Integration = Field(default_factory=Integration)
    pilot: Pilot | None = None
    route: list[RouteSegment] | None = None
    waypoints: list[WaypointSpec] | None = None
    drive: Drive | None = None
    environment: Environment = Field(default_factory=Environment)
    sensors: Sensors = Field(default_factory=Sensors)
    outputs: Outputs = Field(default_factory=Outputs)

    @model_validator(mode="after")
    def _consistent(self) -> Scene:
        kind = self.vehicle.kind
        for other in KINDS.values():  # another kind's sections are errors, whatever the kinds are
            for path, label in other.sections.items() if other.kind != kind else ():
                value: Any = self
                for part in path.split("."):
                    value = getattr(value, part)
                if value:
                    raise ValueError(f"{label} is only for vehicle {other.kind!r}, not {kind!r}")
        vehicle_kind(kind).check(self)  # what the kind needs, and its parts' own checks
        o = self.outputs
        if (o.imu_serial or o.imu_can) and self.sensors.imu is None:
            raise ValueError("outputs.imu_serial/imu_can need a [sensors.imu] section")
        if (o.nmea or o.ubx) and self.sensors.gnss is None:
            raise ValueError("outputs.nmea/ubx need a [sensors.gnss] section")
        t, imu, gnss = o.truth, self.sensors.imu, self.sensors.gnss
        imu_truth = bool(t and imu and (t.ideal_imu or (t.errors and imu.error_model)))
        if imu is not None and not (o.imu_serial or o.imu_can or imu_truth):
            raise ValueError(
                "sensors.imu is named but no output or truth channel uses it: add [outputs.imu_serial]/"
                "[outputs.imu_can] or [outputs.truth] (ideal_imu = true), or remove it"
            )
        if gnss is not None and not (o.nmea or o.ubx or (t and (t.trajectory or t.errors))):
            raise ValueError(
                "sensors.gnss is named but no output or truth channel uses it: add [outputs.nmea]/"
                "[outputs.ubx] or [outputs.truth], or remove it"
            )
        if o.imu_serial and o.imu_can and o.imu_serial.source == o.imu_can.source:
            raise ValueError("outputs.imu_serial.source and outputs.imu_can.source must differ")
        if o.nmea and o.ubx and o.nmea.source == o.ubx.source:
            raise ValueError("outputs.nmea.source and outputs.ubx.source must differ")
        return self

    # ---- derived values
    @property
    def duration_ns(self) -> int:
        return round(self.scene.duration_s * 1e9)

    @property
    def dt_ns(self) -> int:
        return 1_000_000_000 // self.integration.rate_hz

    def with_overrides(self, *, seed: int | None = None, duration_s: float | None = None) -> Scene:
        """A copy with the command line's ``--seed`` / ``--duration`` applied (re-validated)."""
        data = self.model_dump(exclude_unset=True)  # keeps what the file gave (model_fields_set)
        if seed is not None:
            data["scene"]["seed"] = seed
        if duration_s is not None:
            data["scene"]["duration_s"] = duration_s
        return _validate(data, "command line")


# --------------------------------------------------------------------------- error models
def load_error_models(scene: Scene, where: str = "scene") -> tuple[Any, Any]:
    """(IMU, GNSS) error models the scene's ``sensors.*.error_model`` names (None where absent);
    a model that does not load raises HilnavError naming the scene file and the key."""
    from sim.errors.model_file import load_error_model

    out = []
    for key, sensor in (("imu", scene.sensors.imu), ("gnss", scene.sensors.gnss)):
        model = None
        if sensor is not None and sensor.error_model:
            try:
                model = load_error_model(sensor.error_model)
            except HilnavError as exc:
                raise HilnavError(f"scene file {where!r}: key 'sensors.{key}.error_model': {exc}") from None
        out.append(model)
    return out[0], out[1]


# --------------------------------------------------------------------------- seeds
def stream_int(master: int, name: str) -> int:
    """The named stream of the master seed (:func:`sim.errors.streams.stream_seed`: SHA-256 key,
    stable across runs and Python versions) as one 63-bit integer seed (for APIs that take
    ``seed: int``)."""
    from sim.errors.streams import stream_seed

    return int(stream_seed(master, name).generate_state(1, np.uint64)[0] >> np.uint64(1))


# --------------------------------------------------------------------------- loading
class LoadedScene:
    """A scene plus where it came from (file name and text, for the recording's attachment)."""

    def __init__(self, scene: Scene, origin: str, text: str) -> None:
        self.scene = scene
        self.origin = origin
        self.text = text


def builtin_scenes() -> dict[str, str]:
    """Built-in scene names → their one-line descriptions."""
    out = {}
    for p in sorted(SCENE_DIR.glob("*.toml")):
        with p.open("rb") as f:
            out[p.stem] = tomllib.load(f).get("scene", {}).get("description", "")
    return out


def resolve_scene_path(name_or_path: str | Path) -> Path:
    """A path to an existing file, or a built-in scene name → its file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or "/" in str(name_or_path):
        if not p.is_file():
            raise HilnavError(f"scene file {str(p)!r} not found")
        return p
    q = SCENE_DIR / f"{name_or_path}.toml"
    if not q.is_file():
        allowed = ", ".join(builtin_scenes()) or "none"
        raise HilnavError(
            f"unknown scene {str(name_or_path)!r}; built-in scenes: {allowed} (or a .toml path)"
        )
    return q


def load_scene(name_or_path: str | Path) -> LoadedScene:
    """Load and validate a scene file (path or built-in name)."""
    path = resolve_scene_path(name_or_path)
    try:
        text = path.read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except UnicodeDecodeError as exc:
        raise HilnavError(f"scene file {str(path)!r}: not UTF-8 text ({exc.reason})") from None
    except tomllib.TOMLDecodeError as exc:
        raise HilnavError(f"scene file {str(path)!r}: invalid TOML: {exc}") from None
    except OSError as exc:
        raise HilnavError(f"scene file {str(path)!r}: cannot read ({exc.strerror})") from None
    return LoadedScene(_validate(data, str(path)), str(path), text)


def merge_edit(data: dict[str, Any], edit: dict[str, Any]) -> None:
    """Apply nested key edits to scene data in place: dicts merge key by key, ``None`` removes a key."""
    for k, v in edit.items():
        if v is None:
            data.pop(k, None)
        elif isinstance(v, dict) and isinstance(data.get(k), dict):
            merge_edit(data[k], v)
        else:
            data[k] = v


def _validate(data: dict[str, Any], where: str) -> Scene:
    try:
        return Scene.model_validate(data)
    except ValidationError as exc:
        raise HilnavError(f"scene file {where!r}: {_first_error(exc)}") from None


def _first_error(exc: ValidationError) -> str:
    """One line naming the key path and what is allowed."""
    errors = exc.errors()
    err = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])  # typos first
    raw = list(err["loc"])
    loc = [p for p in raw if not _is_union_tag(p)]
    key = _key_path(loc)
    typ = err["type"]
    if typ == "extra_forbidden":
        allowed = _allowed_keys(raw[:-1])
        hint = f" (allowed keys: {', '.join(allowed)})" if allowed else ""
        return f"unknown key {key!r}{hint}"
    if typ == "missing":
        return _short_vector(errors) or f"missing key {key!r}"
    if typ == "union_tag_invalid":
        ctx = err.get("ctx", {})
        disc = str(ctx.get("discriminator", "kind")).strip("'")
        full = f"{key}.{disc}" if key else disc
        return f"key {full!r}: {ctx.get('tag')!r} not allowed (allowed: {ctx.get('expected_tags', '')})"
    msg = err["msg"].removeprefix("Value error, ")
    if not key:
        return msg
    phase = re.match(r"pilot phase (\d+) (.*)", msg) if key == "pilot.phases" else None
    if phase:  # sim.pilot.parse_schedule names the phase: key it, never echo the schedule
        return f"key 'pilot.phases[{phase[1]}]' {phase[2]}"
    got = err.get("input")
    return f"key {key!r}: {msg}" + ("" if isinstance(got, dict | list) else f" (got {got!r})")


def _short_vector(errors: list[Any]) -> str | None:
    """'key needs N values' for a fixed-length list given too few items (pydantic reports the
    missing positions as 'missing key …[i]'), else None."""
    miss = [e["loc"] for e in errors if e["type"] == "missing" and e["loc"] and isinstance(e["loc"][-1], int)]
    if not miss:
        return None
    parent = miss[0][:-1]
    n = max(loc[-1] for loc in miss if loc[:-1] == parent) + 1
    key = _key_path([p for p in parent if not _is_union_tag(p)])
    return f"key {key!r} needs {n} values (got {miss[0][-1]})"


def _is_union_tag(p: object) -> bool:
    return isinstance(p, str) and p in {"cessna", "car", "static"}


def _key_path(loc: list) -> str:
    out = ""
    for p in loc:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def _allowed_keys(loc: list) -> list[str]:
    """Field names of the model at ``loc`` (for 'unknown key' messages)."""
    models: list[Any] = [Scene]
    for p in loc:
        if isinstance(p, int):
            continue
        if _is_union_tag(p):  # pick the member of a tagged union
            models = [m for m in models if p in _tags(m)] or models
            continue
        model = models[0]
        field = model.model_fields.get(p)
        if field is None:
            return []
        models = _models_of(field.annotation)
        if not models:
            return []
    return list(models[0].model_fields) if len(models) == 1 else []


def _tags(model: Any) -> tuple[str, ...]:
    for name in ("kind",):
        f = model.model_fields.get(name)
        if f is not None and getattr(f.annotation, "__args__", None):
            return tuple(f.annotation.__args__)
    return ()


def _models_of(ann: Any) -> list[Any]:
    """The BaseModels inside an annotation like ``X | None``, ``list[X]`` or ``A | B``."""
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return [ann]
    out: list[Any] = []
    for a in getattr(ann, "__args__", ()) or ():
        out += _models_of(a)
    return out
