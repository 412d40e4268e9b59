"""Render a scene into a recording: wire bytes with scheduled int-ns times, truth, attachments.

Pipeline (docs/scenes.md, "What render writes"):

    scene ─▶ vehicle trajectory (sim.flight | sim.kinematic)          internal rate, flat Earth
          ─▶ per time chunk (``integration.chunk_s``, default 60 s):
               ideal IMU (Δθ/Δv per 10 ms, 600 Hz samples) and GNSS (sim.ideal_sensors)
               ─▶ errors (sim.errors, named seed streams)          only if an error model is named
               ─▶ wire encoders (daq.hg1700, daq.can_profile, daq.nmea, daq.ubx)
               ─▶ daq.recording.RecordingWriter blocks (+ truth channels)

Chunks end on 10 ms frame boundaries that are also GNSS epochs, so every frame and epoch is
computed by exactly one chunk, from the trajectory samples around it (stencil margin); the
encoders carry their slot counters and quantisation residuals, so the bytes do not depend on
``chunk_s``. The trajectory, its geodetic position and the IMU/GNSS error realisations are
computed for the whole scene first (those parts have no resumable API yet); ideal sensors,
encoding, truth and writing go chunk by chunk. Only what the scene names is computed (no
GNSS section → no GNSS; no error model → ideal).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from nav.constants import DEG
from nav.exceptions import HilnavError
from sim.scene import CessnaVehicle, LoadedScene, Scene, load_scene, start_utc_ns, stream_int
from sim.trajectory import Trajectory

#: IMU inertial frame (Δθ/Δv) period and control samples per frame (600 Hz)
FRAME_DT_NS = 10_000_000
CONTROL_SUB = 6
#: internal steps beyond the scene's end and around each chunk (the cubic stencils reach ±2)
MARGIN_STEPS = 4
#: time span of one recording block, s: each block costs ~40 µs to encode and index whatever its
#: size, so 10 s blocks (a 600 Hz serial stream: ~240 kB, under the writer's 1 MiB block limit)
#: halve the write cost of 2 s blocks (measured 1.1 → 0.57 s CPU per hour of the cross-country
#: scene), while a replay still reads small pieces
BLOCK_S = 10.0
#: period of the 'vehicle' truth channel (for viewing: α, IAS, controls …), ns — 10 Hz
VEHICLE_TRUTH_NS = 100_000_000


@dataclass
class RenderSummary:
    """What a render produced (also printed by ``hilnav sim render``)."""

    path: str
    scene: str
    seed: int
    duration_s: float
    wall_s: float = 0.0
    cpu_s: float = 0.0  #: process CPU time (less sensitive to other load on a shared machine)
    frames: dict[str, int] = field(default_factory=dict)  #: per source: frames / sentences written
    bytes: dict[str, int] = field(default_factory=dict)
    stage_s: dict[str, float] = field(default_factory=dict)  #: wall time per pipeline stage
    stage_cpu_s: dict[str, float] = field(default_factory=dict)  #: main-thread CPU time per stage

    @property
    def x_realtime(self) -> float:
        return self.duration_s / self.wall_s if self.wall_s > 0 else math.inf

    def one_line(self) -> str:
        srcs = ", ".join(f"{k} {v} frames" for k, v in self.frames.items()) or "no wire sources"
        return (
            f"rendered {self.scene} ({self.duration_s:g} s, seed {self.seed}) to {self.path}: {srcs}; "
            f"{self.wall_s:.2f} s wall ({self.x_realtime:.0f}x real time)"
        )


# =========================================================================== vehicle → Trajectory
def vehicle_trajectory(scene: Scene) -> Trajectory:
    """The vehicle's trajectory at the internal rate over the whole scene (flat Earth)."""
    kind = scene.vehicle.kind
    if kind == "static":
        from sim.kinematic import static_trajectory

        st = static_of(scene)
        return static_trajectory(replace(st, duration_s=_span_ns(scene) / 1e9), dt_ns=scene.dt_ns)
    if kind == "car":
        from sim.kinematic import car_trajectory

        traj = car_trajectory(car_route_of(scene), dt_ns=scene.dt_ns)
        return _fit_duration(traj, scene, "car route")
    return flight_trajectory(scene)


def _span_ns(scene: Scene) -> int:
    """Trajectory span needed: the scene plus a few internal steps (interpolation stencils)."""
    return scene.duration_ns + MARGIN_STEPS * scene.dt_ns


def static_of(scene: Scene) -> Any:
    """``[initial]`` → :class:`sim.kinematic.StaticScene`."""
    from sim.kinematic import StaticScene

    i = scene.initial
    return StaticScene(
        lat_rad=i.lat_deg * DEG,
        lon_rad=i.lon_deg * DEG,
        h_m=i.h_m,
        duration_s=scene.scene.duration_s,
        heading_rad=i.heading_deg * DEG,
        pitch_rad=i.pitch_deg * DEG,
        roll_rad=i.roll_deg * DEG,
    )


def car_route_of(scene: Scene) -> Any:
    """``[initial]`` + ``route`` → :class:`sim.kinematic.CarRoute` (SI, rad)."""
    from sim import kinematic as k

    segs: list[Any] = []
    for s in scene.route or []:
        opt: dict[str, Any] = {}
        if s.segment == "static":
            segs.append(k.Static(duration_s=s.duration_s))
        elif s.segment == "straight":
            if s.accel_mps2 is not None:
                opt["accel_mps2"] = s.accel_mps2
            if s.grade_pct is not None:
                opt["grade_rad"] = math.atan(s.grade_pct / 100.0)
            segs.append(k.Straight(s.speed_mps, duration_s=s.duration_s, length_m=s.length_m, **opt))
        elif s.segment == "turn":
            if s.ramp_s is not None:
                opt["ramp_s"] = s.ramp_s
            if s.accel_mps2 is not None:
                opt["accel_mps2"] = s.accel_mps2
            segs.append(
                k.Turn(s.angle_deg * DEG, s.yaw_rate_dps * DEG, speed_mps=s.speed_mps, **opt)  # type: ignore[operator]
            )
        else:
            if s.accel_mps2 is not None:
                opt["decel_mps2"] = s.accel_mps2
            segs.append(k.Stop(duration_s=s.duration_s or 0.0, **opt))
    i = scene.initial
    return k.CarRoute(
        segments=tuple(segs),
        lat_rad=i.lat_deg * DEG,
        lon_rad=i.lon_deg * DEG,
        h_m=i.h_m,
        heading_rad=i.heading_deg * DEG,
        grade_rad=i.pitch_deg * DEG,
    )


def flight_trajectory(scene: Scene) -> Trajectory:
    """The Cessna's 6-DOF flight under the scripted pilot (sim.flight), origin at the runway."""
    from sim import flight
    from sim.aircraft import load_aircraft

    v, i, p = scene.vehicle, scene.initial, scene.pilot
    assert isinstance(v, CessnaVehicle) and p is not None
    ac = load_aircraft(v.aircraft)
    hdg = i.heading_deg * DEG
    if i.speed_mps > 0:  # airborne start: trimmed straight and level at that IAS
        tr = flight.trim(ac, i.speed_mps, i.h_m + i.agl_m, heading_rad=hdg)
        init = flight.state_from_trim(tr, i.agl_m, heading_rad=hdg)
    else:
        init = flight.on_runway(ac, heading_rad=hdg, h0_m=i.h_m)
    traj = flight.simulate_flight(
        ac, init, list(p.phases), scene.environment.wind,
        rate_hz=scene.integration.rate_hz, integrator=scene.integration.integrator,
        duration_s=_span_ns(scene) / 1e9, seed=scene.scene.seed, gains=p.gains,
        origin=(i.lat_deg * DEG, i.lon_deg * DEG, i.h_m),
    )
    return _fit_duration(traj, scene, "the flight (its last phase's 'until' held)")


def _fit_duration(traj: Trajectory, scene: Scene, what: str) -> Trajectory:
    """Cut a trajectory to the scene's duration, or hold its last state if it ends early."""
    n = -(-_span_ns(scene) // traj.dt_ns) + 1
    if len(traj) >= n:
        return _slice(traj, 0, n)
    # the route ends before the scene: stand still at the end (vehicle must be at rest)
    if np.linalg.norm(traj.vel_enu_mps[-1]) > 1e-9:
        raise HilnavError(
            f"{what} lasts {traj.t_ns[-1] / 1e9:.1f} s, shorter than scene.duration_s "
            f"{scene.scene.duration_s:g} s, and does not end at rest; add a 'stop' segment or shorten "
            "the scene"
        )
    pad = n - len(traj)

    def hold(a: np.ndarray) -> np.ndarray:
        return np.concatenate([a, np.repeat(a[-1:], pad, axis=0)])

    zero = np.zeros((pad, 3))
    return Trajectory(
        t0_ns=traj.t0_ns,
        dt_ns=traj.dt_ns,
        pos_enu_m=hold(traj.pos_enu_m),
        vel_enu_mps=np.concatenate([traj.vel_enu_mps, zero]),
        acc_enu_mps2=np.concatenate([traj.acc_enu_mps2, zero]),
        c_bl=hold(traj.c_bl),
        omega_bl_b=np.concatenate([traj.omega_bl_b, zero]),
        origin=traj.origin,
        extra={k: hold(v) for k, v in traj.extra.items()},
    )


def _slice(traj: Trajectory, k0: int, k1: int) -> Trajectory:
    """Samples k0 … k1−1 of a trajectory (views, no copies)."""
    return Trajectory(
        t0_ns=traj.t0_ns + k0 * traj.dt_ns,
        dt_ns=traj.dt_ns,
        pos_enu_m=traj.pos_enu_m[k0:k1],
        vel_enu_mps=traj.vel_enu_mps[k0:k1],
        acc_enu_mps2=traj.acc_enu_mps2[k0:k1],
        c_bl=traj.c_bl[k0:k1],
        omega_bl_b=traj.omega_bl_b[k0:k1],
        origin=traj.origin,
        extra={k: v[k0:k1] for k, v in traj.extra.items()},
    )


# =========================================================================== chunks
@dataclass(frozen=True)
class Chunk:
    """IMU frames [f0, f1) of the scene, i.e. times [t0_ns, t1_ns) (ns from the scene start)."""

    index: int
    f0: int
    f1: int
    last: bool

    @property
    def t0_ns(self) -> int:
        return self.f0 * FRAME_DT_NS

    @property
    def t1_ns(self) -> int:
        return self.f1 * FRAME_DT_NS


def plan_chunks(scene: Scene, chunk_s: float | None = None) -> list[Chunk]:
    """Split the scene into chunks on 10 ms frame boundaries that are also GNSS epochs."""
    n_frames = scene.duration_ns // FRAME_DT_NS
    if n_frames < 1:
        raise HilnavError(f"scene.duration_s {scene.scene.duration_s:g} s is shorter than one 10 ms frame")
    step_ns = FRAME_DT_NS
    if scene.sensors.gnss is not None:
        step_ns = math.lcm(step_ns, 1_000_000_000 // scene.sensors.gnss.rate_hz)
    want = round((chunk_s or scene.integration.chunk_s) * 1e9)
    fpc = max(step_ns, want // step_ns * step_ns) // FRAME_DT_NS
    starts = range(0, n_frames, fpc)
    return [Chunk(i, f0, min(f0 + fpc, n_frames), f0 + fpc >= n_frames) for i, f0 in enumerate(starts)]


def _earth(scene: Scene) -> Any:
    from nav.earth import SPHERE, WGS84

    e = WGS84 if scene.environment.earth == "wgs84" else SPHERE
    return e if scene.environment.earth_rate else replace(e, rate_radps=0.0)


def _mount(scene: Scene) -> np.ndarray | None:
    """C_B^IMU from ``sensors.imu.mount_deg`` = (heading, pitch, roll) of the IMU axes in B."""
    imu = scene.sensors.imu
    if imu is None or imu.mount_deg is None:
        return None
    from nav.frames import euler_to_dcm

    h, p, r = (np.asarray(imu.mount_deg) * DEG).tolist()
    return euler_to_dcm(np.float64(h), np.float64(p), np.float64(r)).T


@dataclass
class _Window:
    """A trajectory slice around [t_a, t_b] with the stencil margin, and its geodetic slice."""

    traj: Trajectory
    geo: Any
    off_ns: int  # time of the slice's first sample (trajectory clock)


def _window(traj: Trajectory, geo: Any, t_a: int, t_b: int) -> _Window:
    from sim.ideal_sensors import Geodetic

    dt = traj.dt_ns
    k0 = max(0, (t_a - traj.t0_ns) // dt - MARGIN_STEPS // 2)
    k1 = min(len(traj) - 1, -(-(t_b - traj.t0_ns) // dt) + MARGIN_STEPS // 2)
    if k1 - k0 < 3:
        k0 = max(0, k1 - 3)
    sub = _slice(traj, k0, k1 + 1)
    g = Geodetic(geo.lat[k0 : k1 + 1], geo.lon[k0 : k1 + 1], geo.h[k0 : k1 + 1],
                 geo.lat_rate[k0 : k1 + 1], geo.lon_rate[k0 : k1 + 1])
    return _Window(sub, g, sub.t0_ns)


def control_times_ns(f0: int, f1: int) -> np.ndarray:
    """600 Hz control-sample times of frames [f0, f1): round(q·10 ms/6), q = 6·f0+1 … 6·f1 (ns).

    The last sample of each frame falls on the frame's end, where its inertial message goes out.
    """
    q = np.arange(CONTROL_SUB * f0 + 1, CONTROL_SUB * f1 + 1, dtype=np.int64)
    return (2 * q * FRAME_DT_NS + CONTROL_SUB) // (2 * CONTROL_SUB)


# =========================================================================== the render
def render_scene(
    scene_or_name: LoadedScene | Scene | str | Path,
    out: str | Path,
    *,
    seed: int | None = None,
    duration_s: float | None = None,
    chunk_s: float | None = None,
    progress: bool = False,
) -> RenderSummary:
    """Render a scene (loaded, validated, or a name/path) into the MCAP recording ``out``."""
    from daq.recording import RecordingWriter
    from sim.ideal_sensors import geodetic

    loaded = scene_or_name if isinstance(scene_or_name, LoadedScene) else None
    if isinstance(scene_or_name, str | Path):
        loaded = load_scene(scene_or_name)
    scene = loaded.scene if loaded else scene_or_name
    if not isinstance(scene, Scene):
        raise HilnavError(f"render_scene: expected a scene, got {type(scene).__name__}")
    scene = scene.with_overrides(seed=seed, duration_s=duration_s)
    out = Path(out)
    if out.is_dir():
        raise HilnavError(f"output {str(out)!r} is a directory; give a file name like out.mcap")
    if not out.parent.is_dir():
        raise HilnavError(f"output folder {str(out.parent)!r} does not exist")
    summary = RenderSummary(str(out), scene.scene.name or "scene", scene.scene.seed, scene.scene.duration_s)
    t_start, c_start = time.perf_counter(), time.process_time()
    timer = _Timer(summary.stage_s, summary.stage_cpu_s)


    def say(msg: str) -> None:
        if progress:
            print(f"render: {msg}", file=sys.stderr, flush=True)

    say(f"{scene.vehicle.kind} trajectory, {scene.scene.duration_s:g} s at {scene.integration.rate_hz} Hz …")
    with timer("trajectory"):
        traj = vehicle_trajectory(scene)
    earth = _earth(scene)
    with timer("geodetic"):
        geo = geodetic(traj, earth)
    chunks = plan_chunks(scene, chunk_s)
    pipe = _Pipeline(scene, traj, geo, earth, timer)
    say("ideal sensors and errors …")
    pipe.prepare(chunks)
    tmp = out.with_name(out.name + ".part")
    try:
        with RecordingWriter(tmp, metadata=pipe.metadata(), flush_interval_s=30.0, block_s=BLOCK_S,
                             compression=scene.outputs.compression) as w:
            pipe.open(w, loaded)
            bar = _Progress(len(chunks), enabled=progress)
            for ch in chunks:
                pipe.write_chunk(w, ch)
                bar.update(ch.index + 1)
            bar.close()
            pipe.close(w)
        tmp.replace(out)  # never leave a half-written file under the requested name
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    summary.frames = dict(pipe.frames)
    summary.bytes = dict(pipe.nbytes)
    summary.wall_s = time.perf_counter() - t_start
    summary.cpu_s = time.process_time() - c_start
    return summary


class _Timer:
    """Accumulates wall and main-thread CPU time per named stage (for the benchmark's profile)."""

    def __init__(self, acc: dict[str, float], cpu: dict[str, float]) -> None:
        self.acc, self.cpu = acc, cpu
        self._stack: list[tuple[str, float, float]] = []
        self._name = ""

    def __call__(self, name: str) -> _Timer:
        self._name = name
        return self

    def __enter__(self) -> None:
        self._stack.append((self._name, time.perf_counter(), time.thread_time()))

    def __exit__(self, *exc: object) -> None:
        name, t, c = self._stack.pop()
        self.acc[name] = self.acc.get(name, 0.0) + time.perf_counter() - t
        self.cpu[name] = self.cpu.get(name, 0.0) + time.thread_time() - c


class _Progress:
    """A one-line progress bar on stderr (only when asked, i.e. on a TTY)."""

    def __init__(self, total: int, *, enabled: bool) -> None:
        self.total, self.enabled, self.t0 = total, enabled and total > 1, time.perf_counter()

    def update(self, done: int) -> None:
        if not self.enabled:
            return
        w = 30
        fill = w * done // self.total
        el = time.perf_counter() - self.t0
        eta = el / done * (self.total - done)
        bar = "#" * fill + "." * (w - fill)
        sys.stderr.write(f"\rrender [{bar}] {done}/{self.total} chunks, ETA {eta:4.0f} s")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


@dataclass
class ImuStreams:
    """Whole-scene IMU outputs in the IMU's native axes (what the wire carries, before quantisation)."""

    dtheta: np.ndarray  # (N, 3) rad per 10 ms frame
    dv: np.ndarray  # (N, 3) m/s
    rate: np.ndarray  # (6N, 3) rad/s at control_times_ns
    accel: np.ndarray  # (6N, 3) m/s²


class _Pipeline:
    """The render's stages and the state carried between chunks."""

    def __init__(self, scene: Scene, traj: Trajectory, geo: Any, earth: Any, timer: _Timer) -> None:
        self.scene, self.traj, self.geo, self.earth, self.timer = scene, traj, geo, earth, timer
        self.frames: dict[str, int] = {}
        self.nbytes: dict[str, int] = {}
        self.t_utc0_ns = start_utc_ns(scene.scene.start_utc)
        self.mount = _mount(scene)
        s = scene.sensors
        self.imu_model = _load_model(s.imu.error_model) if s.imu else None
        self.gnss_model = _load_model(s.gnss.error_model) if s.gnss else None
        self.ideal: ImuStreams | None = None
        self.meas: ImuStreams | None = None
        self.imu_truth: dict[str, np.ndarray] = {}
        self.gnss_ideal: Any = None
        self.gnss_meas: Any = None
        self.gnss_truth: dict[str, np.ndarray] = {}
        o = scene.outputs
        from daq.imu_profile import get_profile

        self.profile = get_profile(o.imu_serial.profile if o.imu_serial else "hg1700-ag58")
        self.serial_enc = None
        if o.imu_serial:
            from daq.hg1700 import Hg1700Encoder

            self.serial_enc = Hg1700Encoder(self.profile, first_slot=0, carry=True)
        self.can = _load_can_profile(o.imu_can.dbc) if o.imu_can else None
        self.can_residual = np.zeros((2, 3))
        gm = self.gnss_model
        pos_sigma = gm.gnss.position if gm is not None and gm.gnss is not None else None
        self.gst_sigma = (0.0, 0.0, 0.0) if pos_sigma is None else tuple(pos_sigma.sigma_m)  # GST = truth σ

    # ---------------------------------------------------------------- whole-scene stages
    def prepare(self, chunks: list[Chunk]) -> None:
        """Ideal IMU chunk by chunk, then the error realisation and GNSS over the whole scene."""
        s = self.scene
        n = chunks[-1].f1
        if s.sensors.imu is not None:
            ideal = ImuStreams(np.empty((n, 3)), np.empty((n, 3)), np.empty((6 * n, 3)), np.empty((6 * n, 3)))
            with self.timer("ideal_imu"):
                for ch in chunks:
                    dth, dv, rate, acc = self.ideal_imu(ch)
                    ideal.dtheta[ch.f0 : ch.f1], ideal.dv[ch.f0 : ch.f1] = dth, dv
                    ideal.rate[6 * ch.f0 : 6 * ch.f1], ideal.accel[6 * ch.f0 : 6 * ch.f1] = rate, acc
            self.ideal = ideal
            with self.timer("imu_errors"):
                self.meas, self.imu_truth = self.imu_errors(ideal)
            if self.meas is not ideal:  # only the ideal increments are written as truth: free the rest
                self.ideal = ImuStreams(ideal.dtheta, ideal.dv, ideal.rate[:0], ideal.accel[:0])
        if s.sensors.gnss is not None:
            with self.timer("ideal_gnss"):
                self.gnss_ideal = _concat_gnss([self.ideal_gnss(ch) for ch in chunks])
            with self.timer("gnss_errors"):
                self.gnss_meas, self.gnss_truth = self.gnss_errors(self.gnss_ideal)

    def ideal_imu(self, ch: Chunk) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Ideal Δθ, Δv over frames [f0, f1) and the control samples, native IMU axes.

        Uses only the samples around the chunk (stencil margin), so the values do not depend
        on where the chunks are cut.
        """
        from sim.ideal_sensors import body_signals, integrate_windows, sample_signal

        t0 = self.traj.t0_ns
        win = _window(self.traj, self.geo, t0 + ch.t0_ns, t0 + ch.t1_ns)
        w_b, f_b = body_signals(win.traj, win.geo, self.earth)
        sig = np.concatenate([w_b, f_b], axis=1)
        rel = t0 - win.off_ns
        bounds = rel + np.arange(ch.f0, ch.f1 + 1, dtype=np.int64) * FRAME_DT_NS
        inc = integrate_windows(sig, win.traj.dt_ns, bounds)
        ctrl = sample_signal(sig, win.traj.dt_ns, rel + control_times_ns(ch.f0, ch.f1))
        c = np.eye(3) if self.mount is None else self.mount
        c = self.profile.axes.matrix() @ c  # body → IMU mount → native axes
        ct = c.T
        return inc[:, :3] @ ct, inc[:, 3:] @ ct, ctrl[:, :3] @ ct, ctrl[:, 3:] @ ct

    def imu_errors(self, ideal: ImuStreams) -> tuple[ImuStreams, dict[str, np.ndarray]]:
        if self.imu_model is None:
            return ideal, {}
        from sim.errors.synthesis import synthesize_imu

        s = self.scene
        out = synthesize_imu(
            self.imu_model, ideal.dtheta, ideal.dv, ideal.rate, ideal.accel,
            frame_dt_ns=FRAME_DT_NS, sub=CONTROL_SUB,
            seed=stream_int(s.scene.seed, s.sensors.imu.stream),  # type: ignore[union-attr]
            t0_ns=0,
        )
        assert out.rate is not None and out.accel is not None
        return ImuStreams(out.dtheta, out.dv, out.rate, out.accel), dict(out.truth)

    @property
    def gnss_delay_ns(self) -> int:
        m = self.gnss_model
        return 0 if m is None or m.gnss is None else round(m.gnss.delay_s * 1e9)

    def ideal_gnss(self, ch: Chunk) -> Any:
        """GNSS epochs tagged in [t0, t1) of the chunk, holding the antenna's truth at tag − τ.

        The receiver's delay τ is applied here exactly (the truth is evaluated at tag − τ on
        the trajectory, not interpolated between epochs); epochs with tag < τ are not output.
        ``t_ns`` of the result is the tag on the scene clock, ``gps_ns`` the same instant as GPS time.
        """
        from sim.ideal_sensors import IdealGnss, ideal_gnss

        g = self.scene.sensors.gnss
        assert g is not None
        t0, tau = self.traj.t0_ns, self.gnss_delay_ns
        a, b = max(t0, t0 + ch.t0_ns - tau), t0 + ch.t1_ns - tau
        if b <= a:
            return _empty_gnss()
        win = _window(self.traj, self.geo, a, b)
        out = ideal_gnss(
            win.traj, rate_hz=g.rate_hz,
            lever_arm_b=None if g.lever_arm_b_m is None else np.asarray(g.lever_arm_b_m),
            utc_start=self.t_utc0_ns + (win.off_ns - t0) + tau, leap_seconds=self.scene.scene.leap_seconds,
            earth=self.earth, geo=win.geo,
        )
        tag = out.t_ns + tau
        rel = tag - t0
        keep = (rel >= ch.t0_ns) & ((rel < ch.t1_ns) | (ch.last & (rel <= ch.t1_ns))) & (out.t_ns >= t0)
        return IdealGnss(t_ns=tag[keep], gps_ns=out.gps_ns[keep], lat=out.lat[keep], lon=out.lon[keep],
                         h=out.h[keep], vel_enu=out.vel_enu[keep])

    def gnss_errors(self, gn: Any) -> tuple[Any, dict[str, np.ndarray]]:
        """Noise and outages of the model's [gnss] section (its delay is already in the epochs)."""
        m = self.gnss_model
        if m is None or m.gnss is None or len(gn.t_ns) == 0:
            return gn, {}
        from sim.errors.gnss import synthesize_gnss

        s = self.scene
        no_delay = m.model_copy(update={"gnss": m.gnss.model_copy(update={"delay_s": 0.0})})
        pos = np.column_stack([gn.lat, gn.lon, gn.h])
        out = synthesize_gnss(no_delay, gn.t_ns, pos, gn.vel_enu,
                              seed=stream_int(s.scene.seed, s.sensors.gnss.stream),  # type: ignore[union-attr]
                              t_ref_ns=self.traj.t0_ns, earth=self.earth)
        truth = {k: v for k, v in out.truth.items() if np.ndim(v) >= 1}
        truth["valid"] = out.valid.astype(np.uint8)
        v = out.valid
        meas = _take_gnss(_gnss(gn.t_ns, gn.gps_ns, out.pos_lla, out.vel_enu), v)
        return meas, truth

    # ---------------------------------------------------------------- recording
    def metadata(self) -> dict[str, str]:
        from hilnav import __version__

        s = self.scene
        return {
            "producer": "hilnav sim render",
            "software_version": __version__,
            "scene": s.scene.name,
            "seed": str(s.scene.seed),
            "duration_s": repr(s.scene.duration_s),
            "start_utc": s.scene.start_utc,
            "start_utc_ns": str(self.t_utc0_ns),
            "leap_seconds": str(s.scene.leap_seconds),
            "vehicle": s.vehicle.kind,
            "integration": f"{s.integration.rate_hz} Hz {s.integration.integrator}",
            "earth": s.environment.earth + ("" if s.environment.earth_rate else " (no Earth rate)"),
            "imu_profile": s.outputs.imu_serial.profile if s.outputs.imu_serial else "-",
            "imu_error_model": (s.sensors.imu.error_model or "ideal") if s.sensors.imu else "none",
            "gnss_error_model": (s.sensors.gnss.error_model or "ideal") if s.sensors.gnss else "none",
            "time_base": "t_ns = ns since the scene start (start_utc_ns on the UTC clock)",
        }

    def open(self, w: Any, loaded: LoadedScene | None) -> None:
        s, o = self.scene, self.scene.outputs
        if o.imu_serial:
            p = self.profile
            w.add_source(o.imu_serial.source, "imu-serial", settings={
                "profile": p.name, "baud": o.imu_serial.baud, "axes": list(p.axes.spec()),
                "frame_rate_hz": p.frame_rate_hz, "inertial_rate_hz": p.inertial_rate_hz,
                "mount_deg": s.sensors.imu.mount_deg if s.sensors.imu else None,
            })
        if o.imu_can:
            w.add_source(o.imu_can.source, "can", settings={
                "dbc": o.imu_can.dbc, "bitrate": o.imu_can.bitrate, "control_frames": o.imu_can.control,
                "axes": list(self.profile.axes.spec()),
            })
        g = s.sensors.gnss
        if o.nmea and g:
            w.add_source(o.nmea.source, "gnss-nmea", settings={
                "sentences": list(o.nmea.sentences), "talker": o.nmea.talker, "rate_hz": g.rate_hz,
                "baud": o.nmea.baud, "leap_seconds": s.scene.leap_seconds,
            })
        if o.ubx and g:
            w.add_source(o.ubx.source, "gnss-ubx", settings={
                "messages": list(o.ubx.messages), "rate_hz": g.rate_hz, "leap_seconds": s.scene.leap_seconds,
            })
        name = Path(loaded.origin).name if loaded else f"{s.scene.name or 'scene'}.toml"
        text = loaded.text if loaded else _scene_toml(s)
        w.attach(f"scene/{name}", text.encode("utf-8"), "application/toml")
        seen = set()
        for sensor in (s.sensors.imu, s.sensors.gnss):
            if sensor is not None and sensor.error_model and sensor.error_model not in seen:
                seen.add(sensor.error_model)
                path = _error_model_path(sensor.error_model)
                w.attach(f"error-model/{path.name}", path.read_bytes(), "application/toml")
        w.set_metadata("scene", {"name": s.scene.name, "json": s.model_dump_json()})
        consts = {k: v for k, v in self.imu_truth.items() if np.ndim(v) == 2 and v.shape == (3, 3)}
        if consts:
            w.set_metadata("imu_error_constants", {k: repr(v.tolist()) for k, v in consts.items()})

    def write_chunk(self, w: Any, ch: Chunk) -> None:
        o = self.scene.outputs
        if self.meas is not None:
            m = self.meas
            f0, f1 = ch.f0, ch.f1
            t_ctrl = control_times_ns(f0, f1)
            t_frame = (np.arange(f0, f1, dtype=np.int64) + 1) * FRAME_DT_NS
            if o.imu_serial:
                with self.timer("encode_serial"):
                    data, offsets = self.serial_enc.encode(  # type: ignore[union-attr]
                        m.rate[6 * f0 : 6 * f1], m.accel[6 * f0 : 6 * f1], m.dtheta[f0:f1], m.dv[f0:f1])
                with self.timer("write"):
                    w.write_frames(o.imu_serial.source, data, offsets, t_ctrl)
                self._count(o.imu_serial.source, len(offsets), len(data))
            if o.imu_can:
                with self.timer("encode_can"):
                    t_ns, arb, dlc, payload, flags = self.encode_can(ch, t_frame, t_ctrl)
                with self.timer("write"):
                    w.write_can(o.imu_can.source, t_ns, arb, dlc, payload, flags)
                self._count(o.imu_can.source, len(t_ns), int(dlc.sum()))
        if self.gnss_meas is not None and (o.nmea or o.ubx):
            gn = self.gnss_meas
            rel = gn.t_ns - self.traj.t0_ns
            sel = (rel >= ch.t0_ns) & ((rel < ch.t1_ns) | (ch.last & (rel <= ch.t1_ns)))
            part = _take_gnss(gn, sel)
            leap = self.scene.scene.leap_seconds
            if len(part.t_ns):
                if o.nmea:
                    with self.timer("encode_nmea"):
                        data, offsets, t_ns = _encode_nmea(part, o.nmea, self.traj.t0_ns, leap,
                                                           self.gst_sigma)
                    with self.timer("write"):
                        w.write_frames(o.nmea.source, data, offsets, t_ns)
                    self._count(o.nmea.source, len(offsets), len(data))
                if o.ubx:
                    with self.timer("encode_ubx"):
                        data, offsets, t_ns = _encode_ubx(part, self.traj.t0_ns, leap, o.ubx.baud)
                    with self.timer("write"):
                        w.write_frames(o.ubx.source, data, offsets, t_ns)
                    self._count(o.ubx.source, len(offsets), len(data))
        if o.truth:
            with self.timer("truth"):
                self.write_truth(w, ch)

    def encode_can(self, ch: Chunk, t_frame: np.ndarray, t_ctrl: np.ndarray) -> tuple[np.ndarray, ...]:
        """Inertial cycles at each frame end (+ control frames), spaced by one frame time on the bus."""
        assert self.meas is not None and self.can is not None
        cfg = self.scene.outputs.imu_can
        assert cfg is not None
        m, f0, f1 = self.meas, ch.f0, ch.f1
        k = len(self.can.inertial_messages)
        gap = -(-135 * 1_000_000_000 // cfg.bitrate)  # ≤ 135 bits per 8-byte frame with stuffing
        t = (t_frame[:, None] + np.arange(k, dtype=np.int64) * gap).reshape(-1)
        fr = self.can.encode_inertial(m.dtheta[f0:f1], m.dv[f0:f1], first_cycle=f0,
                                      residual=self.can_residual, t_ns=t)
        if cfg.control:
            from daq.can_profile import CanFrames

            kc = len(self.can.control_messages)
            tc = (t_ctrl[:, None] + (np.arange(kc, dtype=np.int64) + k) * gap).reshape(-1)
            cf = self.can.encode_control(m.rate[6 * f0 : 6 * f1], m.accel[6 * f0 : 6 * f1],
                                         first_slot=6 * f0, t_ns=tc)
            both = CanFrames.concat([fr, cf])
            fr = both.take(np.argsort(both.t_ns, kind="stable"))
        flags = np.where(fr.is_extended, 1, 0).astype(np.uint8)
        return fr.t_ns, fr.arb_id, fr.dlc, fr.data, flags  # type: ignore[return-value]

    def write_truth(self, w: Any, ch: Chunk) -> None:
        from nav.frames import dcm_to_quat
        from sim.ideal_sensors import truth_at

        cfg = self.scene.outputs.truth
        assert cfg is not None
        t0 = self.traj.t0_ns
        if cfg.trajectory:
            period = 1_000_000_000 // cfg.rate_hz
            j0 = -(-ch.t0_ns // period)
            j1 = (ch.t1_ns - (0 if ch.last else 1)) // period
            t_rel = np.arange(j0, j1 + 1, dtype=np.int64) * period
            if len(t_rel):
                win = _window(self.traj, self.geo, t0 + int(t_rel[0]), t0 + int(t_rel[-1]))
                tr = truth_at(win.traj, win.geo, t0 + t_rel)
                w.write_truth("trajectory", t_rel, lat_rad=tr.lat, lon_rad=tr.lon, h_m=tr.h,
                              pos_enu_m=tr.pos_enu_m, vel_enu_mps=tr.vel_enu, q_bl=dcm_to_quat(tr.c_bl),
                              omega_bl_b_radps=tr.omega_bl_b)
                if self.traj.extra:  # the vehicle model's own values (α, β, IAS, controls, phase …)
                    tv = t_rel[t_rel % VEHICLE_TRUTH_NS == 0]
                    dt = self.traj.dt_ns
                    k = np.minimum((tv + dt // 2) // dt, len(self.traj) - 1)
                    extra = {n: np.asarray(a)[k] for n, a in self.traj.extra.items()}
                    if len(tv):
                        w.write_truth("vehicle", tv, **extra)
        f0, f1 = ch.f0, ch.f1
        t_frame = (np.arange(f0, f1, dtype=np.int64) + 1) * FRAME_DT_NS
        if cfg.ideal_imu and self.ideal is not None:
            ideal = self.ideal
            w.write_truth("ideal_imu", t_frame, dtheta_rad=ideal.dtheta[f0:f1], dv_mps=ideal.dv[f0:f1])
        if cfg.errors and self.imu_truth and self.ideal is not None:
            n = len(self.ideal.dtheta)
            per_frame = {k: v[f0:f1] for k, v in self.imu_truth.items() if np.ndim(v) >= 1 and len(v) == n}
            if per_frame:
                w.write_truth("imu_errors", t_frame, **per_frame)
        if self.gnss_ideal is not None and (cfg.errors or cfg.trajectory):
            gi = self.gnss_ideal
            rel = gi.t_ns - t0
            sel = (rel >= ch.t0_ns) & ((rel < ch.t1_ns) | (ch.last & (rel <= ch.t1_ns)))
            if sel.any():
                arrays = {"gps_ns": gi.gps_ns[sel], "lat_rad": gi.lat[sel], "lon_rad": gi.lon[sel],
                          "h_m": gi.h[sel], "vel_enu_mps": gi.vel_enu[sel]}
                if cfg.errors:
                    idx = np.flatnonzero(sel)
                    arrays.update({k: v[idx] for k, v in self.gnss_truth.items() if len(v) == len(gi.t_ns)})
                w.write_truth("gnss", rel[sel], **arrays)

    def close(self, w: Any) -> None:
        w.set_metadata("render", {k: str(v) for k, v in self.frames.items()})

    def _count(self, source: str, n: int, nb: int) -> None:
        self.frames[source] = self.frames.get(source, 0) + n
        self.nbytes[source] = self.nbytes.get(source, 0) + nb


# =========================================================================== GNSS helpers
def _take_gnss(g: Any, sel: np.ndarray) -> Any:
    from sim.ideal_sensors import IdealGnss

    return IdealGnss(t_ns=g.t_ns[sel], gps_ns=g.gps_ns[sel], lat=g.lat[sel], lon=g.lon[sel], h=g.h[sel],
                     vel_enu=g.vel_enu[sel])


def _concat_gnss(parts: list[Any]) -> Any:
    from sim.ideal_sensors import IdealGnss

    return IdealGnss(*(np.concatenate([getattr(p, k) for p in parts])
                       for k in ("t_ns", "gps_ns", "lat", "lon", "h", "vel_enu")))


def _gnss(t_ns: np.ndarray, gps_ns: np.ndarray, pos_lla: np.ndarray, vel: np.ndarray) -> Any:
    from sim.ideal_sensors import IdealGnss

    return IdealGnss(t_ns=t_ns, gps_ns=gps_ns, lat=pos_lla[:, 0], lon=pos_lla[:, 1], h=pos_lla[:, 2],
                     vel_enu=vel)


def _empty_gnss() -> Any:
    z = np.zeros(0, np.int64)
    return _gnss(z, z, np.zeros((0, 3)), np.zeros((0, 3)))


def _wire_times(tag_ns: np.ndarray, offsets: np.ndarray, n_bytes: int, per_epoch: int,
                baud: int) -> np.ndarray:
    """Send time of each sentence/frame: its epoch tag + the serial time of the bytes before it
    in the epoch's burst (10 bits per byte), so a burst leaves the receiver back to back."""
    n = len(tag_ns)
    first = offsets[::per_epoch]
    start_in_epoch = offsets - np.repeat(first, per_epoch)
    return np.repeat(tag_ns, per_epoch) + (start_in_epoch * 10 * 1_000_000_000) // baud if n else offsets


def _encode_nmea(gn: Any, cfg: Any, t0_ns: int, leap_s: int,
                 sigma_enu_m: Any) -> tuple[bytes, np.ndarray, np.ndarray]:
    from daq.nmea import nmea_sentences

    data, off = nmea_sentences(gn.gps_ns, gn.lat, gn.lon, gn.h, gn.vel_enu, which=tuple(cfg.sentences),
                               talker=cfg.talker, leap_s=leap_s, sigma_enu_m=sigma_enu_m)
    t = _wire_times(gn.t_ns - t0_ns, off, len(data), len(cfg.sentences), cfg.baud)
    return data, off, t


def _encode_ubx(gn: Any, t0_ns: int, leap_s: int, baud: int) -> tuple[bytes, np.ndarray, np.ndarray]:
    from daq.ubx import ubx_nav_pvt

    data, off = ubx_nav_pvt(gn.gps_ns, gn.lat, gn.lon, gn.h, gn.vel_enu, leap_s=leap_s)
    return data, off, _wire_times(gn.t_ns - t0_ns, off, len(data), 1, baud)


# =========================================================================== small helpers
def _load_model(name: str | None) -> Any:
    if not name:
        return None
    from sim.errors.model_file import load_error_model

    return load_error_model(name)


def _error_model_path(name: str) -> Path:
    from sim.errors.model_file import BUILTIN_DIR

    p = Path(name)
    return p if p.is_file() else BUILTIN_DIR / f"{name}.toml"


def _load_can_profile(dbc: str) -> Any:
    from daq.can_profile import CanProfile

    return CanProfile(None if dbc == "hg1700" else dbc)


def _scene_toml(scene: Scene) -> str:
    import tomli_w

    return tomli_w.dumps(scene.model_dump(exclude_none=True))
