"""IMU device profiles: LSB weights of the HG1700-style serial messages and the IMU→body axis mapping.

Scale factors (protocols.md §1.1, §1.3). Control message (0x01, 600 Hz, i16): rate LSB
2⁻²⁰·600 rad/s, acceleration LSB 2⁻¹⁴·600 ft/s². Inertial message (0x02, 100 Hz, i32):
Δθ LSB 2⁻³³ rad, Δv LSB 2⁻²⁷ ft/s (AG58, HG4930 per Honeywell's async manual) or 2⁻²⁶ ft/s
(AG62). ft→m is 0.3048 exactly (``nav.constants.FT``); other constants (1/3.2808, the US
survey foot) are off by hundreds of Δv counts per frame. The HG4930 Δv weight here is the
IMU's own serial output per Honeywell's manual (2⁻²⁷ ft/s); NovAtel's 2⁻²⁹ m/s for HG4930
AN01/AN04 (protocols.md §1.3) is the scaling of NovAtel's re-encoded logs, not of the IMU wire.

Line: every built-in profile is the HG4930-family asynchronous layout, whose link is RS-422 at
**1 Mbit/s, 8N1** (Honeywell's HG4930 "Standard" xA51 async manual; the HG1120 uses the same
link). ``line_rate_bps``/``line_format`` carry it, and the logger (``daq.sources``), the render's
recording metadata and the replay read the line rate from the profile unless told otherwise (a
scene's ``[outputs.imu_serial] baud``, a logger spec's ``@BAUD``). The seed's 921 600 baud was a
PC-UART habit, not the device's rate.

Axes: the codec always carries the IMU's *native* axes. A profile's ``axes`` says which
signed body axis each native axis measures, e.g. ``("+y", "-x", "+z")``: native X = body Y,
native Y = −body X, native Z = body Z (body = X right wing, Y forward, Z up).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from nav.constants import FT
from nav.exceptions import HilnavError

__all__ = [
    "PROFILES",
    "AxisMap",
    "ImuProfile",
    "get_profile",
    "profile_from_config",
    "quantize_with_carry",
]

_AXIS_NAMES = ("x", "y", "z")


@dataclass(frozen=True)
class AxisMap:
    """Signed permutation between the IMU's native axes and the body frame.

    ``perm[i]`` is the body axis index measured by native axis i, ``sign[i]`` its sign:
    ``native[..., i] = sign[i] * body[..., perm[i]]``.
    """

    perm: tuple[int, int, int] = (0, 1, 2)
    sign: tuple[int, int, int] = (1, 1, 1)

    @classmethod
    def from_spec(cls, spec: Sequence[str], where: str = "axes") -> AxisMap:
        """Parse ``("+y", "-x", "+z")`` (one signed body axis per native axis)."""
        if isinstance(spec, str) or len(spec) != 3:
            raise HilnavError(f"{where}: expected 3 signed axes like ['+x', '+y', '+z'], got {spec!r}")
        perm: list[int] = []
        sign: list[int] = []
        for i, s in enumerate(spec):
            t = str(s).strip().lower()
            if len(t) != 2 or t[0] not in "+-" or t[1] not in _AXIS_NAMES:
                raise HilnavError(f"{where}[{i}]: {s!r} is not one of +x, -x, +y, -y, +z, -z")
            perm.append(_AXIS_NAMES.index(t[1]))
            sign.append(1 if t[0] == "+" else -1)
        if sorted(perm) != [0, 1, 2]:
            raise HilnavError(f"{where}: {list(spec)!r} must name each of x, y, z exactly once")
        return cls(tuple(perm), tuple(sign))  # type: ignore[arg-type]

    def spec(self) -> tuple[str, str, str]:
        """The inverse of :meth:`from_spec`."""
        pairs = zip(self.perm, self.sign, strict=True)
        return tuple(("+" if s > 0 else "-") + _AXIS_NAMES[p] for p, s in pairs)  # type: ignore[return-value]

    def matrix(self) -> np.ndarray:
        """C_B^IMU (3×3): native = C @ body."""
        c = np.zeros((3, 3))
        c[np.arange(3), list(self.perm)] = self.sign
        return c

    def to_native(self, body: np.ndarray) -> np.ndarray:
        """Body-frame vectors (..., 3) → native IMU axes (..., 3)."""
        b = np.asarray(body, dtype=float)
        return b[..., list(self.perm)] * np.asarray(self.sign, dtype=float)

    def to_body(self, native: np.ndarray) -> np.ndarray:
        """Native IMU axes (..., 3) → body frame (..., 3)."""
        n = np.asarray(native, dtype=float)
        out = np.empty_like(n)
        out[..., list(self.perm)] = n * np.asarray(self.sign, dtype=float)
        return out


@dataclass(frozen=True)
class ImuProfile:
    """LSB weights (SI) and rates of one HG1700-style device; frame counts are per message."""

    name: str
    rate_lsb_rad_s: float  #: control-message angular rate, rad/s per LSB (i16)
    accel_lsb_mps2: float  #: control-message acceleration, m/s² per LSB (i16)
    dtheta_lsb_rad: float  #: inertial-message delta angle, rad per LSB (i32)
    dv_lsb_mps: float  #: inertial-message delta velocity, m/s per LSB (i32)
    frame_rate_hz: int = 600  #: message slots per second (control + inertial)
    inertial_every: int = 6  #: every 6th slot (index 5, 11, …) is an inertial 0x02 message
    axes: AxisMap = field(default_factory=AxisMap)
    description: str = ""
    line_rate_bps: int = 1_000_000  #: serial line rate, bit/s (HG4930 async: RS-422 1 Mbit/s)
    line_format: str = "8N1"  #: data bits, parity, stop bits of the async link
    line: str = "RS-422 asynchronous"  #: electrical interface of the link

    def __post_init__(self) -> None:
        if not (isinstance(self.line_rate_bps, int) and self.line_rate_bps > 0):
            raise HilnavError(f"IMU profile {self.name!r}: line_rate_bps must be a positive integer bit/s, "
                              f"got {self.line_rate_bps!r}")
        if self.frame_wire_bits_per_s() > self.line_rate_bps:
            raise HilnavError(
                f"IMU profile {self.name!r}: {self.frame_wire_bits_per_s()} bit/s of messages do not fit "
                f"a {self.line_rate_bps} bit/s line"
            )

    def frame_wire_bits_per_s(self) -> int:
        """Bits per second the 0x01/0x02 message pattern puts on the wire (10 bits per 8N1 byte)."""
        per_byte = 1 + int(self.line_format[0]) + (self.line_format[1] != "N") + int(self.line_format[2])
        per_cycle = (self.inertial_every - 1) * CONTROL_BYTES + INERTIAL_BYTES
        return per_cycle * per_byte * self.frame_rate_hz // self.inertial_every

    @property
    def frame_dt_ns(self) -> int:
        """Nominal spacing of message starts, ns (1/600 s is not an integer: use :meth:`frame_time_ns`)."""
        return round(1_000_000_000 / self.frame_rate_hz)

    def frame_time_ns(self, k: np.ndarray | int, t0_ns: int = 0) -> np.ndarray:
        """Exact integer schedule t0 + floor(k·1e9/rate) ns of slot index k (no float accumulation)."""
        k = np.asarray(k, dtype=np.int64)
        return t0_ns + (k * 1_000_000_000) // self.frame_rate_hz

    @property
    def inertial_rate_hz(self) -> float:
        return self.frame_rate_hz / self.inertial_every


#: message lengths of the HG4930 async layout (0x01 control, 0x02 inertial), bytes
CONTROL_BYTES = 20
INERTIAL_BYTES = 44

_CONTROL_RATE = 2.0**-20 * 600.0
_CONTROL_ACCEL = 2.0**-14 * 600.0 * FT

PROFILES: dict[str, ImuProfile] = {
    "hg1700-ag58": ImuProfile(
        "hg1700-ag58",
        _CONTROL_RATE,
        _CONTROL_ACCEL,
        2.0**-33,
        2.0**-27 * FT,
        description="HG1700-AG11/AG58 increments (2^-33 rad, 2^-27 ft/s), HG4930 async layout",
    ),
    "hg1700-ag62": ImuProfile(
        "hg1700-ag62",
        _CONTROL_RATE,
        _CONTROL_ACCEL,
        2.0**-33,
        2.0**-26 * FT,
        description="HG1700-AG17/AG62 increments (2^-33 rad, 2^-26 ft/s), HG4930 async layout",
    ),
    "hg4930": ImuProfile(
        "hg4930",
        _CONTROL_RATE,
        _CONTROL_ACCEL,
        2.0**-33,
        2.0**-27 * FT,
        description="HG4930 standard async (Honeywell manual: 2^-33 rad, 2^-27 ft/s)",
    ),
}


def get_profile(profile: str | ImuProfile) -> ImuProfile:
    """Built-in profile by name (or pass an :class:`ImuProfile` through)."""
    if isinstance(profile, ImuProfile):
        return profile
    try:
        return PROFILES[str(profile).strip().lower()]
    except KeyError:
        raise HilnavError(
            f"unknown IMU profile {profile!r}; allowed: {', '.join(sorted(PROFILES))}"
        ) from None


def profile_from_config(cfg: Mapping[str, Any], where: str = "imu") -> ImuProfile:
    """Profile from a config table ``{profile = "hg1700-ag58", axes = ["+y", "-x", "+z"]}``
    (optional ``line_rate_bps``: another line rate than the device family's).

    ``where`` names the file/table for error messages.
    """
    allowed = {"profile", "axes", "line_rate_bps"}
    extra = set(cfg) - allowed
    if extra:
        raise HilnavError(f"{where}: unknown key(s) {sorted(extra)}; allowed: {sorted(allowed)}")
    if "profile" not in cfg:
        raise HilnavError(f"{where}.profile: missing; allowed: {', '.join(sorted(PROFILES))}")
    try:
        prof = get_profile(cfg["profile"])
    except HilnavError as e:
        raise HilnavError(f"{where}.profile: {e}") from None
    if "axes" in cfg:
        prof = replace(prof, axes=AxisMap.from_spec(cfg["axes"], where=f"{where}.axes"))
    if "line_rate_bps" in cfg:
        rate = cfg["line_rate_bps"]
        if isinstance(rate, bool) or not isinstance(rate, int) or rate <= 0:
            raise HilnavError(f"{where}.line_rate_bps: expected a positive integer bit/s, got {rate!r}")
        try:
            prof = replace(prof, line_rate_bps=rate)
        except HilnavError as e:
            raise HilnavError(f"{where}.line_rate_bps: {e}") from None
    return prof


def quantize_with_carry(
    x: np.ndarray, lsb: float, residual: np.ndarray | float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Quantise increments (e.g. Δθ rad, Δv m/s, along axis 0) to integer LSB counts, carrying the residual.

    The running sum of the returned counts equals round(residual + running sum of x/lsb)
    at every sample, so the error never accumulates and there is no truncation bias. The
    integer parts are summed exactly in int64, only the fractional parts in float64.
    Returns ``(counts int64 like x, residual)``; pass ``residual`` to the next call when
    quantising a long series block by block (the result is then identical to one call).
    Residuals lie in [−½, ½] LSB.
    """
    y = np.asarray(x, dtype=np.float64) / lsb
    if not np.all(np.isfinite(y)):
        bad = int(np.flatnonzero(~np.isfinite(y.reshape(len(y), -1)).all(axis=-1))[0]) if y.ndim else 0
        raise HilnavError(f"quantize_with_carry: non-finite value at index {bad}")
    r0 = np.broadcast_to(np.asarray(residual, dtype=np.float64), y.shape[1:])
    if len(y) == 0:
        return np.zeros(y.shape, dtype=np.int64), np.array(r0, dtype=np.float64)
    n = np.floor(y)
    f = y - n
    fs = r0 + np.cumsum(f, axis=0)
    rs = np.rint(fs)
    prev = np.concatenate([np.zeros_like(rs[:1]), rs[:-1]], axis=0)
    counts = n.astype(np.int64) + (rs - prev).astype(np.int64)
    return counts, fs[-1] - rs[-1]
