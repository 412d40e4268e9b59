"""Session configuration models: outputs, faults, the session request, and the config error.

These are the pydantic models a replay session is made from (the daemon's API accepts them as JSON;
``hilnav replay play`` builds them from its options). :func:`replay.plan.validate` checks them
against a recording; :class:`replay.session.Session` runs them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import pydantic

from nav.exceptions import HilnavError

OutputKind = Literal["pty", "serial", "can", "slcan-pty"]
FaultKind = Literal[
    "drop",
    "corrupt_checksum",
    "split",
    "delay",
    "duplicate",
    "status_fail",
    "stuck_axis",
    "saturate_axis",
    "gnss_outage",
    "position_jump",
]
FAULT_KINDS: tuple[str, ...] = FaultKind.__args__  # type: ignore[attr-defined]
#: fault kinds that only make sense on an IMU (HG1700-style serial) stream
IMU_FAULTS = ("status_fail", "stuck_axis", "saturate_axis")
#: fault kinds that only make sense on a GNSS (NMEA/UBX) stream
GNSS_FAULTS = ("gnss_outage", "position_jump")


def default_run_dir() -> Path:
    """Where default pty links are made: ``$XDG_RUNTIME_DIR/hilnav-replay`` or ``/tmp/hilnav-replay``."""
    import os
    import tempfile

    return Path(os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()) / "hilnav-replay"


class ReplayConfigError(HilnavError):
    """A session request that cannot run; the message says what to fix."""


class OutputSpec(pydantic.BaseModel):
    """One port the session sends to."""

    model_config = pydantic.ConfigDict(extra="forbid")

    name: str = pydantic.Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")  # e.g. "imu", "gnss", "can0"
    kind: OutputKind
    #: pty: symlink path (default <run_dir>/<name>); serial: device or pyserial URL; can:
    #: "<python-can interface>:<channel>" e.g. "socketcan:can0"; slcan-pty: symlink path of the
    #: virtual CAN adapter (default <run_dir>/<name>)
    target: str | None = None
    baud: int | None = pydantic.Field(default=None, gt=0)  # serial line rate (default: the source's)
    bitrate: int | None = pydantic.Field(default=None, gt=0)  # CAN bit rate (default 1 Mbit/s)
    pace_bytes: bool = False  # pty: pace byte by byte at the configured baud


class FaultSpec(pydantic.BaseModel):
    """One fault: scheduled (``at_s`` [+ ``duration_s``]) or random per frame (``probability``, seeded)."""

    # the schema says what the validator below checks: at_s or probability is given (not null)
    model_config = pydantic.ConfigDict(extra="forbid", json_schema_extra={"anyOf": [
        {"required": ["at_s"], "properties": {"at_s": {"type": "number"}}},
        {"required": ["probability"], "properties": {"probability": {"type": "number"}}},
    ]})

    output: str
    kind: FaultKind
    at_s: float | None = pydantic.Field(default=None, ge=0)  # recording time, s
    duration_s: float | None = pydantic.Field(default=None, ge=0)
    probability: float | None = pydantic.Field(default=None, ge=0, le=1)
    seed: int = 0
    params: dict[str, float | int | str] = {}

    @pydantic.model_validator(mode="after")
    def _when(self) -> FaultSpec:
        if self.at_s is None and self.probability is None:
            raise ValueError(
                f"fault {self.kind} on {self.output!r}: give at_s (a recording time) or probability"
            )
        return self


class SessionConfig(pydantic.BaseModel):
    """A replay session: which recording, where each source goes, how it is paced, which faults."""

    model_config = pydantic.ConfigDict(extra="forbid")

    recording: Path
    outputs: list[OutputSpec] = pydantic.Field(min_length=1)
    #: recording source name -> output name (default: see replay.plan.default_mapping)
    mapping: dict[str, str] = {}
    rate: float = pydantic.Field(default=1.0, gt=0, le=1000)  # 1.0 = real time
    fast: bool = False  # as fast as possible
    loop: bool = False
    start_s: float = pydantic.Field(default=0.0, ge=0)
    timing: Literal["spin", "sleep"] = "spin"
    powerup: bool = False  # IMU power-up pattern at session start
    powerup_s: float = pydantic.Field(default=0.4, ge=0, le=10)  # how long the pattern lasts
    faults: list[FaultSpec] = []
    run_dir: Path | None = None  # where default pty links are made (default: default_run_dir())
    spin_us: int = pydantic.Field(default=300, ge=0, le=20_000)  # spin this long before a deadline
    max_load: float = pydantic.Field(default=0.8, gt=0, le=1.0)  # refuse a line/bus above this load
    stale_s: float = pydantic.Field(default=0.5, gt=0, le=60)  # unread this long: reader is gone
    realtime: bool = True  # try SCHED_FIFO + mlockall (reported in status)
    #: when the session ends (finished, stopped or failed): "release" ends its process and closes
    #: its ports (a reader sees the link hang up and vanish, as when gpsfake exits); "hold" keeps the
    #: ports open and silent until the session is closed/deleted (the reader never sees EIO). The
    #: daemon's API and `hilnav replay play` default to "release"; a Session made in Python holds
    #: its ports until Session.close() unless told otherwise
    on_end: Literal["release", "hold"] = "hold"

    @pydantic.model_validator(mode="after")
    def _unique(self) -> SessionConfig:
        names = [o.name for o in self.outputs]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"output name(s) {', '.join(dup)} used twice; give each output its own name")
        for f in self.faults:
            if f.output not in names:
                raise ValueError(f"fault {f.kind} names output {f.output!r}; outputs are {', '.join(names)}")
        return self


def config_error(exc: pydantic.ValidationError, what: str = "session") -> ReplayConfigError:
    """One readable line from a pydantic error: field path and message per problem."""
    parts = []
    for e in exc.errors():
        loc = ".".join(str(x) for x in e.get("loc", ()))
        msg = str(e.get("msg", "")).removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    return ReplayConfigError(f"bad {what} config: " + "; ".join(parts))
