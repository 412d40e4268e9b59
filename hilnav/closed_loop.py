"""The closed loop's pieces: a car drive served by the replay engine, recorded by the logger.

    render (``hilnav sim render``) → serve (:class:`replay.session.Session`: IMU serial and GNSS on
    pseudo-terminals, the IMU's CAN frames on the virtual CAN adapter) → record (a real
    ``hilnav daq record`` process on those ports) → compare (the wire bytes) → identify

Used by ``hilnav demo`` and the end-to-end test; everything goes through the real ports.
The logger's start-up (:class:`DriveSources`, :func:`logger_argv`, :class:`LoggerProcess`) is also
the one the test peers' logged drive (``hilnav.testing.logged_car_recording``) uses.

Faster than real time. A session at rate r sends the recording's time line r times faster, so the
logger's host clock (the times it stores) runs r times faster than the IMU's and the GNSS
receiver's own clocks — which the decoder would (rightly) refuse as a 100 000 ppm drift.
:func:`retime` writes a copy of the logged recording with every time stretched back by r about the
first piece (exact integer ns), so it is the recording a real-time replay would have produced —
except that the host's receive-time jitter is stretched by r as well (a 0.2-ms scheduling delay at
rate 2.5 reads as 0.5 ms), so a faster replay exercises the decoder's time fit with more jitter,
never less. The wire bytes are not touched.
"""

from __future__ import annotations

import contextlib
import math
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nav.exceptions import HilnavError

NS = 1_000_000_000


@dataclass
class Served:
    """What one serve-and-record run gave."""

    logged: Path  #: the logger's recording (host clock, compressed by ``rate``)
    rate: float
    wall_s: float  #: from the session's start to its end
    status: dict[str, Any]  #: the session's final status (per output: frames, unsent, late, …)
    sources: dict[str, str] = field(default_factory=dict)  #: rendered source → output name
    logger_stderr: str = ""
    events: list[dict] = field(default_factory=list)  #: the session's event log


@dataclass(frozen=True)
class DriveSources:
    """A rendered drive's sources as the logger records them: the IMU serial source and its
    profile, the GNSS source and its protocol, the CAN IMU source (if any) and its DBC."""

    imu: str
    profile: str
    gnss: str
    proto: str
    can: str | None = None
    dbc: str | None = None

    @classmethod
    def of(cls, recording: str | Path) -> DriveSources:
        from daq.recording_reader import RecordingReader

        srcs = RecordingReader(recording).sources
        kinds = {n: s.kind for n, s in srcs.items()}
        imu = next((n for n, k in kinds.items() if k == "imu-serial"), None)
        gnss = next((n for n, k in kinds.items() if k.startswith("gnss")), None)
        can = next((n for n, k in kinds.items() if k == "can"), None)
        if imu is None or gnss is None:
            raise HilnavError(f"{recording}: needs an imu-serial and a GNSS source, has {kinds}")
        return cls(
            imu=imu,
            profile=str(srcs[imu].settings.get("profile", "hg1700-ag58")),
            gnss=gnss,
            proto={"gnss-nmea": "nmea", "gnss-ubx": "ubx"}.get(kinds[gnss], "mixed"),
            can=can,
            dbc=None if can is None else str(srcs[can].settings.get("dbc", "hg1700")),
        )


def logger_argv(
    out: str | Path,
    src: DriveSources,
    *,
    imu_port: str,
    gnss_port: str,
    can_port: str | None = None,
    note: str = "",
) -> list[str]:
    """The ``hilnav daq record`` command line (``python -m daq.record_cli``) recording ``src``'s
    sources from these ports into ``out``: the IMU serial at 921600 baud with its profile, the GNSS
    at 115200 with its protocol, the CAN IMU (when ``src`` has one and ``can_port`` is given) as an
    slcan adapter at 1 Mbit/s with its DBC."""
    args = [sys.executable, "-m", "daq.record_cli", "-o", str(out), "--quiet", "--note", note,
            "--serial", f"{src.imu}={imu_port}@921600:profile={src.profile}",
            "--gnss", f"{src.gnss}={gnss_port}@115200:proto={src.proto}"]  # fmt: skip
    if src.can is not None and can_port is not None:
        args += ["--can", f"{src.can}=slcan:{can_port}@1000000:sleep_after_open=0,dbc={src.dbc}"]
    return args


class LoggerProcess:
    """A running ``hilnav daq record`` process (a context manager that never leaves it behind).

    ``wait_ready`` returns once the recording's file exists (and ``ready()`` holds), plus the
    moment its reader threads need; ``stop`` ends it as Ctrl-C would and returns its stderr."""

    def __init__(self, argv: list[str], out: str | Path):
        self.out = Path(out)
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def wait_ready(self, timeout_s: float = 60.0, ready=lambda: True) -> None:
        t_end = time.monotonic() + timeout_s
        while not (self.out.exists() and ready()):
            if self.proc.poll() is not None:
                err = self.proc.stderr.read()[-500:] if self.proc.stderr else ""
                raise HilnavError(f"the logger exited early ({self.proc.returncode}): {err}")
            if time.monotonic() > t_end:
                raise HilnavError(f"the logger did not open its ports within {timeout_s:g} s")
            time.sleep(0.01)
        time.sleep(0.3)  # the logger's reader threads start right after its file header

    def stop(self, timeout_s: float = 60.0) -> str:
        self.proc.send_signal(signal.SIGINT)
        _, err = self.proc.communicate(timeout=timeout_s)
        if self.proc.returncode != 0:
            raise HilnavError(f"the logger failed ({self.proc.returncode}): {err[-500:]}")
        return err

    def __enter__(self) -> LoggerProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.communicate(timeout=10)
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.communicate()


def serve_and_record(
    recording: str | Path,
    logged: str | Path,
    *,
    rate: float = 4.0,
    work_dir: str | Path | None = None,
    timeout_s: float = 300.0,
    progress=print,
) -> Served:
    """Serve ``recording`` (a render with an ``imu-serial``, a ``gnss-*`` and optionally a ``can``
    source) at ``rate`` × real time over two ptys and the virtual CAN adapter, into a real
    ``hilnav daq record`` process writing ``logged``."""
    from replay.session import OutputSpec, Session, SessionConfig

    recording, logged = Path(recording), Path(logged)
    work = Path(work_dir) if work_dir is not None else logged.with_name(logged.stem + "_ports")
    work.mkdir(parents=True, exist_ok=True)
    src = DriveSources.of(recording)
    outputs = [OutputSpec(name="imu", kind="pty"), OutputSpec(name="gnss", kind="pty")]
    mapping = {src.imu: "imu", src.gnss: "gnss"}
    if src.can is not None:
        outputs.append(OutputSpec(name="can", kind="slcan-pty"))
        mapping[src.can] = "can"
    cfg = SessionConfig(recording=recording, outputs=outputs, mapping=mapping, run_dir=work, rate=rate)
    logged.unlink(missing_ok=True)
    events: list[dict] = []
    with Session(cfg, on_event=events.append) as s:
        argv = logger_argv(logged, src, imu_port=s.ports["imu"], gnss_port=s.ports["gnss"],
                           can_port=s.ports.get("can"),
                           note=f"closed loop: {recording.name} served at rate {rate:g}")  # fmt: skip
        with LoggerProcess(argv, logged) as logger:

            def can_open() -> bool:  # the logger's CAN client has opened its channel
                return src.can is None or bool(
                    s.status(fresh=True)["outputs"].get("can", {}).get("channel_open")
                )

            logger.wait_ready(60.0, can_open)
            progress(f"serve: {recording.name} at {rate:g}× real time on {', '.join(s.ports.values())}")
            t0 = time.monotonic()
            s.start()
            if not s.wait(timeout_s):
                raise HilnavError(f"the replay session did not finish within {timeout_s:g} s")
            wall = time.monotonic() - t0
            status = s.status(fresh=True)
            time.sleep(0.5)  # the last reads reach the logger's file
            err = logger.stop()
    if status.get("state") != "finished":
        state, why = status.get("state"), status.get("error")
        raise HilnavError(f"the replay session ended {state!r}, not finished: {why}")
    return Served(logged, rate, wall, status, mapping, err, events)


@dataclass
class Comparison:
    """Served against logged, per source: equal wire bytes / frames and the counts."""

    equal: dict[str, bool]
    served: dict[str, int]  #: bytes (serial) or frames (CAN) served
    logged: dict[str, int]

    @property
    def ok(self) -> bool:
        return all(self.equal.values())


def compare(rendered: str | Path, logged: str | Path) -> Comparison:
    """The logged wire bytes (and CAN frames) against the rendered ones, source by source."""
    from daq.recording_reader import RecordingReader

    a, b = RecordingReader(rendered), RecordingReader(logged)
    equal, served, got = {}, {}, {}
    for name, src in a.sources.items():
        if name not in b.sources:
            equal[name], served[name], got[name] = False, -1, 0
            continue
        if src.kind == "can":
            x, y = a.read_can(name), b.read_can(name)
            served[name], got[name] = len(x["arb_id"]), len(y["arb_id"])
            equal[name] = served[name] == got[name] and all(
                np.array_equal(x[k], y[k]) for k in ("arb_id", "dlc", "data")
            )
        else:
            x_data, _, _ = a.read_bytes(name)
            y_data, _, _ = b.read_bytes(name)
            served[name], got[name] = len(x_data), len(y_data)
            equal[name] = x_data == y_data
    return Comparison(equal, served, got)


def retime(logged: str | Path, out: str | Path, rate: float) -> Path:
    """A copy of ``logged`` with every stored time stretched by ``rate`` about the first piece
    (see the module doc); sources, settings, metadata and events are kept, the wire bytes untouched.

    Exact in integer ns: ``rate`` is taken as the fraction p/q nearest to it (q ≤ 1000, so 2.5 is
    5/2 exactly) and a time t becomes t0 + round((t − t0)·p/q) with ties away from zero — no float
    rounding, whatever the recording's length or epoch."""
    from fractions import Fraction

    from daq.recording_reader import RecordingReader
    from daq.recording_writer import RecordingWriter

    if not (math.isfinite(rate) and rate > 0):
        raise HilnavError(f"retime: the rate must be a positive number, got {rate!r}")
    frac = Fraction(rate).limit_denominator(1000)
    p, q = frac.numerator, frac.denominator
    if p == 0:
        raise HilnavError(f"retime: rate {rate!r} is too small (it rounds to 0 at q ≤ 1000)")
    r = RecordingReader(logged)
    out = Path(out)
    out.unlink(missing_ok=True)
    data = {}
    t0 = None
    for name, src in r.sources.items():
        data[name] = r.read_can(name) if src.kind == "can" else r.read_bytes(name)
        t = data[name]["t_ns"] if src.kind == "can" else data[name][2]
        if len(t):
            t0 = int(t[0]) if t0 is None else min(t0, int(t[0]))
    if t0 is None:
        raise HilnavError(f"{logged}: nothing was recorded")
    times = [d["t_ns"] if r.sources[n].kind == "can" else d[2] for n, d in data.items()]
    events = r.events()
    span = max([int(np.abs(np.asarray(t, np.int64) - t0).max()) for t in times if len(t)]
               + [abs(int(e.t_ns) - t0) for e in events])  # fmt: skip
    if 2 * span * p + q >= 2**63:
        raise HilnavError(f"retime: {span / NS:.0f} s × {frac} does not fit 64-bit integer ns")

    def stretch(t: np.ndarray) -> np.ndarray:
        rel = (np.asarray(t, np.int64) - t0) * p
        # round(rel / q), half away from zero, in integers: ⌊(2|rel| + q) / 2q⌋ with rel's sign
        return t0 + np.sign(rel) * ((2 * np.abs(rel) + q) // (2 * q))

    meta = {k: v for k, v in r.metadata.items() if not k.startswith("hilnav")}
    with RecordingWriter(out, fsync=False) as w:
        for k, v in meta.items():
            w.set_metadata(k, {**v, **({"retimed_rate": f"{rate:g}"} if k == "recording" else {})})
        if "recording" not in meta:
            w.set_metadata("recording", {"retimed_rate": f"{rate:g}"})
        for name, src in r.sources.items():
            w.add_source(name, src.kind, settings=src.settings)
            if src.kind == "can":
                c = data[name]
                if len(c["t_ns"]):
                    w.write_can(name, stretch(c["t_ns"]), c["arb_id"], c["dlc"], c["data"], c["flags"])
            else:
                d, off, t = data[name]
                if len(t):
                    w.write_frames(name, d, off, stretch(t))
        for e in events:
            w.write_event(e.source, int(stretch(np.array([e.t_ns]))[0]), e.kind, e.text)
    return out


def render_drive(
    out_dir: str | Path,
    *,
    duration_s: float = 120.0,
    seed: int = 3,
    errors: dict[str, Any] | None = None,
    timeout_s: float = 600.0,
    **scene: Any,
) -> tuple[Path, str]:
    """Render an identification car drive (``identify.drive_plan``: static start, 90° turns of both
    signs; IMU serial + CAN, NMEA) with HG1700-class errors through ``hilnav sim render``.
    Returns (recording, the error-model text)."""
    from identify.drive_plan import error_model_toml, scene_toml

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    em_text = error_model_toml(**{**HG1700_CLASS, **(errors or {})})
    em = out / "drive-errors.toml"
    em.write_text(em_text)
    opts = {"static_s": 20.0, "turn_every_s": 25.0, "speed_mps": 10.0, **scene}
    sp = out / "drive.toml"
    sp.write_text(scene_toml(duration_s, seed=seed, error_model=str(em.resolve()), imu_can=True, **opts))
    rec = out / "drive.mcap"
    rec.unlink(missing_ok=True)
    r = subprocess.run(
        [sys.executable, "-m", "hilnav", "sim", "render", str(sp), "-o", str(rec), "--quiet"],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    if r.returncode != 0:
        raise HilnavError(f"render of the car drive failed: {r.stderr.strip()[-500:]}")
    return rec, em_text


#: the error parameters of the loop's car drive: HG1700-class gyro bias (1 °/h σ, drawn per axis),
#: ARW 0.125 °/√h, accelerometer bias (3, −2, 0) mm/s², VRW 0.065 ft/s/√h, and a receiver's
#: GNSS velocity: 0.1 s delay, 0.05 m/s white noise per axis and epoch
HG1700_CLASS: dict[str, Any] = {
    "gyro_bias_sigma_deg_per_h": 1.0,
    "arw_deg_per_sqrt_h": 0.125,
    "accel_bias_mps2": (0.003, -0.002, 0.0),
    "vrw_ft_per_s_per_sqrt_h": 0.065,
    "gnss_delay_s": 0.1,
    "gnss_vel_sigma_mps": 0.05,
}


def identify_json(recording: str | Path, out_toml: str | Path, *, t_c_s: float, window_s: float) -> dict:
    """``hilnav identify run REC -o OUT --json`` in a subprocess; its JSON summary."""
    import json

    r = subprocess.run(
        [sys.executable, "-m", "hilnav", "identify", "run", str(recording), "-o", str(out_toml), "--json",
         "--quiet", "--tc", f"{t_c_s:g}", "--window", f"{window_s:g}"],
        capture_output=True,
        text=True,
        timeout=600,
    )  # fmt: skip
    if r.returncode != 0:
        raise HilnavError(f"identification of {recording} failed: {r.stderr.strip()[-500:]}")
    return json.loads(r.stdout)


def true_errors(rendered: str | Path) -> dict[str, np.ndarray]:
    """The realised errors of a render (truth channel ``imu_errors``): gyro bias averaged over
    the drive (°/h), accelerometer bias (m/s²)."""
    from daq.recording_reader import RecordingReader

    e = RecordingReader(rendered).read_truth("imu_errors")
    dph = np.pi / 180.0 / 3600.0
    return {
        "gyro_bias_deg_per_h": e["gyro_bias_radps"].mean(0) / dph,
        "accel_bias_mps2": e["accel_bias_mps2"][0],
    }
