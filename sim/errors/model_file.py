"""The error-model file: a strict pydantic schema, TOML load and save (docs/error-model.md).

Units are named in every key (device units allowed at this edge; the accessors convert to SI).
Per-axis values are a scalar (same for x, y, z) or a 3-list; GNSS per-axis values are E, N, Up.
A term table that is absent is not computed at all; unknown keys are errors.
"""

from __future__ import annotations

import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import tomli_w
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator

from nav.constants import DEG_PER_SQRT_H, FT
from nav.exceptions import HilnavError

SCHEMA = "hilnav-error-model/1"
#: directory of the built-in profiles (``<name>.toml``)
BUILTIN_DIR = Path(__file__).resolve().parent.parent / "data" / "error-models"


def _axis3(nonneg: bool):
    def check(v: Any) -> tuple[float, float, float]:
        if isinstance(v, bool):
            raise ValueError("expected a number or a list of 3 numbers (x, y, z)")
        if isinstance(v, int | float):
            vals = [v, v, v]
        elif isinstance(v, list | tuple):
            if len(v) != 3:
                raise ValueError(f"expected a number or a list of 3 numbers (x, y, z), got {len(v)} values")
            vals = list(v)
        else:
            raise ValueError(f"expected a number or a list of 3 numbers (x, y, z), got {type(v).__name__}")
        out = []
        for i, x in enumerate(vals):
            if isinstance(x, bool) or not isinstance(x, int | float):
                raise ValueError(f"axis {i}: expected a number, got {type(x).__name__}")
            if not math.isfinite(x):
                raise ValueError(f"axis {i}: must be finite, got {x}")
            if nonneg and x < 0:
                raise ValueError(f"axis {i}: must be >= 0 (a standard deviation), got {x}")
            out.append(float(x))
        return (out[0], out[1], out[2])

    return BeforeValidator(check)


#: per-axis standard deviation (>= 0): scalar or [x, y, z]
Sigma3 = Annotated[tuple[float, float, float], _axis3(True)]
#: per-axis signed value: scalar or [x, y, z]
Value3 = Annotated[tuple[float, float, float], _axis3(False)]
#: finite and > 0 (a limit, an LSB, a time)
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
PosSeconds = Positive
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
#: longest time a key may give (s, ≈ 116 days): times become int64 ns, so they must stay far below 9.2e9 s
MAX_SECONDS = 1e7
RunSeconds = Annotated[float, Field(ge=0, le=MAX_SECONDS, allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# ----------------------------------------------------------------------------------- gyro terms
class GyroWave(_Strict):
    """Wave model (docs/method.md §7): piecewise-constant bias with steps every Δt."""

    bias_sigma_deg_per_h: Sigma3  #: run-to-run σ of δω_BIAS(0)
    #: Δt between impulses (≤ MAX_SECONDS)
    step_interval_s: Annotated[float, Field(gt=0, le=MAX_SECONDS, allow_inf_nan=False)]
    step_mean_deg_per_h: Value3 = (0.0, 0.0, 0.0)  #: M[c]
    step_sigma_deg_per_h: Sigma3 = (0.0, 0.0, 0.0)  #: σ[c]
    random_phase: bool = False  #: grid phase ~ U(0, Δt] instead of steps at kΔt


class GyroContinuous(_Strict):
    """Continuous model (docs/method.md §7): δω_0 + δω_t·t + Gauss–Markov δω̃."""

    bias_sigma_deg_per_h: Sigma3 = (0.0, 0.0, 0.0)  #: σ of the random constant δω_0
    trend_sigma_deg_per_h_per_h: Sigma3 = (0.0, 0.0, 0.0)  #: σ of the random slope δω_t
    gm_sigma_deg_per_h: Sigma3 = (0.0, 0.0, 0.0)  #: stationary σ of δω̃
    tau_cor_s: PosSeconds = 600.0  #: correlation time of δω̃


class GyroBiasInstability(_Strict):
    """Bias instability as first-order Gauss–Markov (stationary start)."""

    sigma_deg_per_h: Sigma3
    tau_cor_s: PosSeconds


class GyroRateRandomWalk(_Strict):
    """Rate random walk K: bias random walk with PSD K², starts at 0."""

    rrw_deg_per_h_per_sqrt_h: Sigma3


class GyroGSensitivity(_Strict):
    """g-sensitivity: δω = G·f_B, every element of row i of G ~ N(0, σ_i²)."""

    sigma_deg_per_h_per_g: Sigma3


class GyroSaturation(_Strict):
    max_deg_per_s: Positive


class GyroQuantization(_Strict):
    """Output LSBs; residual carried to the next sample (no truncation bias) unless carry = false."""

    dtheta_lsb_rad: Positive | None = None
    rate_lsb_rad_per_s: Positive | None = None
    carry: bool = True


class ScaleFactor(_Strict):
    """Scale-factor error, random constant per axis."""

    sigma_ppm: Sigma3


class NonOrthogonality(_Strict):
    """Symmetric cross-coupling of the sensor axes; the three values are the yz, zx, xy pairs."""

    sigma_mrad: Sigma3


class Misalignment(_Strict):
    """Mounting misalignment: small rotation of the sensor triad about body x, y, z."""

    sigma_mrad: Sigma3


class Gyro(_Strict):
    model: Literal["wave", "continuous", "none"] = "none"  #: which bias model is active
    arw_deg_per_sqrt_h: Sigma3 | None = None  #: white rate noise root PSD (σ_P[w])
    wave: GyroWave | None = None
    continuous: GyroContinuous | None = None
    bias_instability: GyroBiasInstability | None = None
    rate_random_walk: GyroRateRandomWalk | None = None
    scale_factor: ScaleFactor | None = None
    non_orthogonality: NonOrthogonality | None = None
    misalignment: Misalignment | None = None
    g_sensitivity: GyroGSensitivity | None = None
    saturation: GyroSaturation | None = None
    quantization: GyroQuantization | None = None

    @model_validator(mode="after")
    def _active_present(self) -> Gyro:
        if self.model != "none" and getattr(self, self.model) is None:
            raise ValueError(f"model = '{self.model}' but there is no [gyro.{self.model}] table")
        return self

    # SI accessors
    def arw_rad_per_sqrt_s(self) -> np.ndarray | None:
        return None if self.arw_deg_per_sqrt_h is None else np.array(self.arw_deg_per_sqrt_h) * DEG_PER_SQRT_H


# ---------------------------------------------------------------------------------- accel terms
class AccelBiasInstability(_Strict):
    sigma_mps2: Sigma3
    tau_cor_s: PosSeconds


class AccelRandomWalk(_Strict):
    """Acceleration (bias) random walk: PSD q², q in m/s²/√s, starts at 0 (the accelerometer's
    counterpart of the gyro's rate random walk)."""

    rw_m_per_s2_per_sqrt_s: Sigma3


class AccelSaturation(_Strict):
    max_mps2: Positive


class AccelQuantization(_Strict):
    dv_lsb_m_per_s: Positive | None = None
    dv_lsb_ft_per_s: Positive | None = None
    accel_lsb_mps2: Positive | None = None
    carry: bool = True

    @model_validator(mode="after")
    def _one_unit(self) -> AccelQuantization:
        if self.dv_lsb_m_per_s is not None and self.dv_lsb_ft_per_s is not None:
            raise ValueError("give dv_lsb_m_per_s or dv_lsb_ft_per_s, not both")
        return self

    def dv_lsb_si(self) -> float | None:
        if self.dv_lsb_ft_per_s is not None:
            return self.dv_lsb_ft_per_s * FT
        return self.dv_lsb_m_per_s


class Accel(_Strict):
    bias_mps2: Value3 | None = None  #: identified constant bias
    bias_sigma_mps2: Sigma3 | None = None  #: random constant bias ~ N(0, σ²)
    vrw_m_per_s_per_sqrt_s: Sigma3 | None = None  #: white acceleration noise root PSD
    vrw_ft_per_s_per_sqrt_h: Sigma3 | None = None  #: the same in datasheet units
    bias_instability: AccelBiasInstability | None = None
    random_walk: AccelRandomWalk | None = None
    scale_factor: ScaleFactor | None = None
    non_orthogonality: NonOrthogonality | None = None
    misalignment: Misalignment | None = None
    saturation: AccelSaturation | None = None
    quantization: AccelQuantization | None = None

    @model_validator(mode="after")
    def _exclusive(self) -> Accel:
        if self.bias_mps2 is not None and self.bias_sigma_mps2 is not None:
            raise ValueError("give bias_mps2 (identified value) or bias_sigma_mps2 (random), not both")
        if self.vrw_m_per_s_per_sqrt_s is not None and self.vrw_ft_per_s_per_sqrt_h is not None:
            raise ValueError("give vrw_m_per_s_per_sqrt_s or vrw_ft_per_s_per_sqrt_h, not both")
        return self

    def vrw_si(self) -> np.ndarray | None:
        """VRW in m/s/√s."""
        if self.vrw_ft_per_s_per_sqrt_h is not None:
            return np.array(self.vrw_ft_per_s_per_sqrt_h) * FT / 60.0
        if self.vrw_m_per_s_per_sqrt_s is not None:
            return np.array(self.vrw_m_per_s_per_sqrt_s)
        return None


# ------------------------------------------------------------------------------------------ GNSS
class Outage(_Strict):
    """A GNSS outage [start_s, end_s) in seconds from the start of the run (a scene event)."""

    start_s: RunSeconds
    end_s: RunSeconds

    @model_validator(mode="after")
    def _order(self) -> Outage:
        if not self.end_s > self.start_s:
            raise ValueError(f"end_s ({self.end_s}) must be > start_s ({self.start_s})")
        return self


class GnssPosition(_Strict):
    """Position noise: first-order Gauss–Markov per E, N, Up axis (stationary start)."""

    sigma_m: Sigma3
    tau_cor_s: PosSeconds


class Constellation(_Strict):
    """``[gnss.constellation]``: a seeded GPS-like constellation (sim.errors.constellation) whose
    visibility and DOPs give the satellite count, HDOP/VDOP/PDOP and the GST σ per epoch; the
    position noise σ scales by DOP_axis / ref_dop_axis."""

    planes: Annotated[int, Field(ge=1, le=12)] = 6
    per_plane: Annotated[int, Field(ge=1, le=12)] = 5
    inclination_deg: Annotated[float, Field(ge=0, le=180, allow_inf_nan=False)] = 55.0
    elevation_mask_deg: Annotated[float, Field(ge=0, le=60, allow_inf_nan=False)] = 10.0
    slot_jitter_deg: Annotated[float, Field(ge=0, le=30, allow_inf_nan=False)] = 10.0
    #: the E, N, Up DOPs at which ``[gnss.position] sigma_m`` holds
    ref_dop_enu: tuple[Positive, Positive, Positive] = (0.6, 0.7, 1.6)


class Gnss(_Strict):
    delay_s: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] = 0.0  #: V_G(t) = V(t − τ)
    vel_sigma_mps: Sigma3 | None = None  #: white velocity noise per epoch, E, N, Up
    position: GnssPosition | None = None
    constellation: Constellation | None = None
    outages: list[Outage] = Field(default_factory=list)


# --------------------------------------------------------------------------- provenance, file
Scalar = str | bool | int | float


def _scalars(v: Any) -> Any:
    """A table of scalars (string, boolean, number), one message naming the bad key."""
    if not isinstance(v, dict):
        raise ValueError(f"expected a table of scalars, got {type(v).__name__}")
    for k, x in v.items():
        if not isinstance(x, str | bool | int | float):
            kind = {dict: "a table", list: "an array"}.get(type(x), type(x).__name__)
            raise ValueError(f"{k}: expected a string, boolean or number, got {kind}")
    return v


class Provenance(_Strict):
    recording: str | None = None  #: path or name of the recording the values were identified from
    recording_sha256: str | None = None
    created_utc: str | None = None
    tool: str | None = None  #: program and version that wrote the file
    #: identification settings (T_c, Δt, …): a table of scalars
    settings: Annotated[dict[str, Scalar], BeforeValidator(_scalars)] = Field(default_factory=dict)
    notes: str | None = None


class ErrorModel(_Strict):
    """A whole error-model file (sections gyro, accel, gnss; provenance and uncertainty optional)."""

    schema_: Literal["hilnav-error-model/1"] = Field(SCHEMA, alias="schema")
    name: str = ""
    description: str = ""
    gyro: Gyro = Field(default_factory=Gyro)
    accel: Accel = Field(default_factory=Accel)
    gnss: Gnss | None = None
    provenance: Provenance | None = None
    #: standard errors mirroring the value keys (same path, same axis shape, >= 0)
    uncertainty: dict[str, Any] = Field(default_factory=dict)

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    @model_validator(mode="after")
    def _check_uncertainty(self) -> ErrorModel:
        _check_mirror(self.uncertainty, self, ("uncertainty",))
        return self


def _check_mirror(unc: Any, target: Any, path: tuple[str, ...]) -> None:
    where = ".".join(path)
    if not isinstance(unc, dict):
        raise ValueError(f"{where}: expected a table")
    for key, val in unc.items():
        p = (*path, key)
        here = ".".join(p)
        if isinstance(target, BaseModel):
            if key not in type(target).model_fields:
                raise ValueError(f"{here}: no such value key to give an uncertainty for")
            sub = getattr(target, key)
        else:
            raise ValueError(f"{here}: no such value key to give an uncertainty for")
        if sub is None:
            raise ValueError(f"{here}: the value {'.'.join(p[1:])} is not given in this file")
        if isinstance(val, dict):
            _check_mirror(val, sub, p)
            continue
        if isinstance(sub, tuple):
            try:
                _axis3(True).func(val)
            except ValueError as e:
                raise ValueError(f"{here}: {e}") from None
        elif isinstance(sub, int | float) and not isinstance(sub, bool):
            if isinstance(val, bool) or not isinstance(val, int | float) or not val >= 0 or math.isinf(val):
                raise ValueError(f"{here}: expected a finite number >= 0, got {val!r}")
        else:
            raise ValueError(f"{here}: {'.'.join(p[1:])} is not a numeric value")


# ------------------------------------------------------------------------------- load and save
def _allowed_keys(loc: tuple[Any, ...]) -> list[str] | None:
    cls: Any = ErrorModel
    for part in loc:
        if isinstance(part, int):
            continue
        fields = cls.model_fields
        name = next((n for n, f in fields.items() if (f.alias or n) == part), None)
        if name is None:
            return None
        cls = _model_in(fields[name].annotation)
        if cls is None:
            return None
    return sorted((f.alias or n) for n, f in cls.model_fields.items())


def _model_in(ann: Any) -> Any:
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann
    if typing.get_origin(ann) in (typing.Union, types.UnionType, list):
        for a in typing.get_args(ann):
            m = _model_in(a)
            if m is not None:
                return m
    return None


def _format_error(err: dict[str, Any], src: str) -> str:
    loc = tuple(err["loc"])
    path = ".".join(str(x) for x in loc)
    msg = str(err["msg"]).removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        allowed = _allowed_keys(loc[:-1])
        msg = "unknown key" + (f"; allowed: {', '.join(allowed)}" if allowed else "")
    elif "got" not in msg and err["type"] != "missing" and not isinstance(err.get("input"), dict | list):
        msg += f" (got {err.get('input')!r})"
    return f"{src}: {path}: {msg}" if path else f"{src}: {msg}"


def error_model_from_dict(data: dict[str, Any], source: str = "<error model>") -> ErrorModel:
    """Validate a parsed TOML table; HilnavError names the source, the key path and the rule."""
    try:
        return ErrorModel.model_validate(data)
    except ValidationError as e:
        errs = sorted(e.errors(), key=lambda x: x["type"] != "extra_forbidden")  # unknown keys first
        first = _format_error(errs[0], source)
        more = f" (+{len(errs) - 1} more)" if len(errs) > 1 else ""
        raise HilnavError(first + more) from None


def builtin_profiles() -> list[str]:
    """Names of the built-in profiles."""
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.toml"))


def load_error_model(src: str | Path) -> ErrorModel:
    """Load an error model from a TOML path or a built-in profile name (e.g. ``"hg1700-ag58"``)."""
    path = Path(src)
    if not path.suffix and not path.exists():
        cand = BUILTIN_DIR / f"{src}.toml"
        if not cand.exists():
            known = ", ".join(builtin_profiles())
            raise HilnavError(f"error model {src!r}: no such file or built-in profile; built-in: {known}")
        path = cand
    try:
        text = path.read_bytes()
    except OSError as e:
        raise HilnavError(f"error model {str(path)!r}: cannot read ({e.strerror})") from None
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except UnicodeDecodeError:
        raise HilnavError(f"{path}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as e:
        raise HilnavError(f"{path}: invalid TOML: {e}") from None
    return error_model_from_dict(data, str(path))


def _plain(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items() if x is not None and x != [] and x != {}}
    if isinstance(v, tuple):  # a per-axis value: equal axes written as one scalar
        vals = [_plain(x) for x in v]
        if len(vals) == 3 and all(isinstance(x, float) for x in vals) and vals[0] == vals[1] == vals[2]:
            return vals[0]
        return vals
    if isinstance(v, list):
        return [_plain(x) for x in v]
    return v


def error_model_to_dict(model: ErrorModel) -> dict[str, Any]:
    """The TOML table of a model (absent terms omitted, equal axes written as a scalar)."""
    return _plain(model.model_dump(by_alias=True, exclude_none=True))


def save_error_model(model: ErrorModel, path: str | Path) -> None:
    """Write the model as TOML; ``load_error_model(path) == model``."""
    data = error_model_to_dict(model)
    head = {k: data.pop(k) for k in ("schema", "name", "description") if k in data}
    Path(path).write_text(tomli_w.dumps({**head, **data}), encoding="utf-8")


__all__ = [
    "BUILTIN_DIR",
    "SCHEMA",
    "Accel",
    "ErrorModel",
    "Gnss",
    "Gyro",
    "Outage",
    "Provenance",
    "builtin_profiles",
    "error_model_from_dict",
    "error_model_to_dict",
    "load_error_model",
    "save_error_model",
]
