"""The closed loop's pieces: a car drive served by the replay engine, recorded by the logger.

    render (``hilnav sim render``) → serve (:class:`replay.session.Session`: IMU serial and GNSS on
    pseudo-terminals, the IMU's CAN frames on the virtual CAN adapter) → record (a real
    ``hilnav daq record`` process on those ports) → compare (the wire bytes) → identify

Used by ``hilnav demo`` and the end-to-end test; everything goes through the real ports.

Faster than real time. A session at rate r sends the recording's time line r times faster, so the
logger's host clock (the times it stores) runs r times faster than the IMU's and the GNSS
receiver's own clocks — which the decoder would (rightly) refuse as a 100 000 ppm drift.
:func:`retime` writes a copy of the logged recording with every time stretched back by r about the
first piece, so it is the recording a real-time replay would have produced, up to the host's
receive-time jitter divided by r. The wire bytes are not touched.
"""

from __future__ import annotations

import contextlib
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


def _sources(rec_path: Path) -> dict[str, str]:
    """Rendered source name → kind."""
    from daq.recording_reader import RecordingReader

    return {n: s.kind for n, s in RecordingReader(rec_path).sources.items()}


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
    from daq.recording_reader import RecordingReader
    from replay.session import OutputSpec, Session, SessionConfig

    recording, logged = Path(recording), Path(logged)
    work = Path(work_dir) if work_dir is not None else logged.with_name(logged.stem + "_ports")
    work.mkdir(parents=True, exist_ok=True)
    rec = RecordingReader(recording)
    kinds = {n: s.kind for n, s in rec.sources.items()}
    imu = next((n for n, k in kinds.items() if k == "imu-serial"), None)
    gnss = next((n for n, k in kinds.items() if k.startswith("gnss")), None)
    can = next((n for n, k in kinds.items() if k == "can"), None)
    if imu is None or gnss is None:
        raise HilnavError(f"{recording}: needs an imu-serial and a GNSS source to serve, has {kinds}")
    outputs = [OutputSpec(name="imu", kind="pty"), OutputSpec(name="gnss", kind="pty")]
    mapping = {imu: "imu", gnss: "gnss"}
    if can is not None:
        outputs.append(OutputSpec(name="can", kind="slcan-pty"))
        mapping[can] = "can"
    cfg = SessionConfig(recording=recording, outputs=outputs, mapping=mapping, run_dir=work, rate=rate)
    profile = rec.sources[imu].settings.get("profile", "hg1700-ag58")
    proto = {"gnss-nmea": "nmea", "gnss-ubx": "ubx"}.get(kinds[gnss], "mixed")
    logged.unlink(missing_ok=True)
    events: list[dict] = []
    with Session(cfg, on_event=events.append) as s:
        args = [
            "-o", str(logged), "--quiet", "--note", f"closed loop: {recording.name} served at rate {rate:g}",
            "--serial", f"{imu}={s.ports['imu']}@921600:profile={profile}",
            "--gnss", f"{gnss}={s.ports['gnss']}@115200:proto={proto}",
        ]  # fmt: skip
        if can is not None:
            dbc = rec.sources[can].settings.get("dbc", "hg1700")
            args += ["--can", f"{can}=slcan:{s.ports['can']}@1000000:sleep_after_open=0,dbc={dbc}"]
        logger = subprocess.Popen(
            [sys.executable, "-m", "daq.record_cli", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            t_end = time.monotonic() + 60.0
            while True:  # the logger has opened every port (the CAN client its channel)
                if logger.poll() is not None:
                    err = logger.stderr.read()[-500:] if logger.stderr else ""
                    raise HilnavError(f"the logger exited early ({logger.returncode}): {err}")
                st = s.status(fresh=True)
                ready = logged.exists() and (can is None or st["outputs"].get("can", {}).get("channel_open"))
                if ready:
                    break
                if time.monotonic() > t_end:
                    raise HilnavError("the logger did not open the ports within 60 s")
                time.sleep(0.05)
            time.sleep(0.3)  # the logger's reader threads start right after its file header
            progress(f"serve: {recording.name} at {rate:g}× real time on {', '.join(s.ports.values())}")
            t0 = time.monotonic()
            s.start()
            if not s.wait(timeout_s):
                raise HilnavError(f"the replay session did not finish within {timeout_s:g} s")
            wall = time.monotonic() - t0
            status = s.status(fresh=True)
            time.sleep(0.5)  # the last reads reach the logger's file
            logger.send_signal(signal.SIGINT)
            _, err = logger.communicate(timeout=60)
            if logger.returncode != 0:
                raise HilnavError(f"the logger failed ({logger.returncode}): {err[-500:]}")
        finally:
            if logger.poll() is None:
                logger.terminate()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    logger.communicate(timeout=10)
                if logger.poll() is None:
                    logger.kill()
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
    (see the module doc); sources, settings, metadata and events are kept."""
    from daq.recording_reader import RecordingReader
    from daq.recording_writer import RecordingWriter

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

    def stretch(t: np.ndarray) -> np.ndarray:
        rel = np.asarray(t, np.int64) - t0
        return t0 + np.rint(rel.astype(np.float64) * rate).astype(np.int64)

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
        for e in r.events():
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
#: ARW 0.125 °/√h, accelerometer bias (3, −2, 0) mm/s², VRW 0.065 ft/s/√h, GNSS delay 0.1 s
HG1700_CLASS: dict[str, Any] = {
    "gyro_bias_sigma_deg_per_h": 1.0,
    "arw_deg_per_sqrt_h": 0.125,
    "accel_bias_mps2": (0.003, -0.002, 0.0),
    "vrw_ft_per_s_per_sqrt_h": 0.065,
    "gnss_delay_s": 0.1,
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
