"""Render a scene into a recording: wire bytes with scheduled int-ns times, truth, attachments.

Pipeline (docs/scenes.md, "What render writes"), every stage chunk by chunk (``integration.chunk_s``,
default 60 s), so memory is bounded by the chunk, not by the scene's length:

    per chunk:  vehicle samples (sim.vehicles.source: the scene's vehicle kind, whatever it is)
                  ─▶ geodetic position (sim.geodetic.geodetic, resumed from its carry)
                  ─▶ ideal IMU (Δθ/Δv per 10 ms, 600 Hz samples) and GNSS (sim.ideal_sensors)
                  ─▶ errors (sim.errors.ImuErrorStream / GnssErrorStream)   only if a model is named
                  ─▶ wire encoders (daq.hg1700, daq.can_profile, daq.nmea, daq.ubx)
                  ─▶ daq.recording.RecordingWriter blocks (+ truth channels)

A :class:`TrajectoryBuffer` holds the trajectory samples the current chunk's windows need
(stencil margin, GNSS delay) and drops the rest. Chunks end on 10 ms frame boundaries that are
also GNSS epochs, so every frame and epoch is computed by exactly one chunk, from the samples
around it; the vehicle run, geodetic integration, error streams and encoders carry their
state (slot counters, quantisation residuals, random streams), so the bytes do not depend on
``chunk_s`` (tested). Only what the scene names is computed (no GNSS section → no GNSS; no
error model → ideal).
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
from sim.scene import (
    LoadedScene,
    Scene,
    load_error_models,
    load_scene,
    stream_int,
)
from sim.trajectory import Trajectory, concat_trajectories, slice_trajectory
from sim.vehicles.source import MARGIN_STEPS, VehicleSource, vehicle_source

#: IMU inertial frame (Δθ/Δv) period and control samples per frame (600 Hz)
FRAME_DT_NS = 10_000_000
CONTROL_SUB = 6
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


class TrajectoryBuffer:
    """The samples [lo, hi) of the vehicle trajectory, with their geodetic position, that the
    chunks still need: filled from a :class:`VehicleSource`, trimmed behind the chunks.

    ``window(t_a, t_b)`` returns exactly the slice a whole-scene trajectory would give (same
    indices, clamped to the scene's ``n_total`` samples), so chunked results do not depend on
    where the pieces were cut. The geodetic integration resumes from its carry (bit-identical).
    """

    def __init__(self, src: VehicleSource, earth: Any) -> None:
        self.src, self.earth = src, earth
        self.n, self.dt = src.n_total, src.dt_ns
        self.lo = 0
        self.traj: Trajectory | None = None  # without extras: those stay in their pieces (below)
        self.geo: Any = None
        #: the vehicle's extra arrays (α, IAS, controls …; read only at the 10 Hz vehicle truth) as
        #: (first sample index, arrays) per piece taken from the source: not concatenated per chunk
        self.extras: list[tuple[int, dict[str, np.ndarray]]] = []

    @property
    def hi(self) -> int:
        return self.lo + (0 if self.traj is None else len(self.traj))

    @property
    def t0_ns(self) -> int:
        return 0  # the vehicle sources start at t = 0 (the scene clock)

    def indices(self, t_a: int, t_b: int) -> tuple[int, int]:
        """Sample range [k0, k1] of the window around [t_a, t_b] (ns on the trajectory clock)."""
        dt = self.dt
        k0 = max(0, t_a // dt - MARGIN_STEPS // 2)
        k1 = min(self.n - 1, -(-t_b // dt) + MARGIN_STEPS // 2)
        if k1 - k0 < 3:
            k0 = max(0, k1 - 3)
        return k0, k1

    def need(self, t_a: int, t_b: int, timer: _Timer) -> None:
        """Make the window around [t_a, t_b] available; drop samples before it."""
        from sim.geodetic import Geodetic, geodetic

        k0, k1 = self.indices(t_a, t_b)
        if k1 >= self.hi:
            with timer("trajectory"):
                new = self.src.take(k1 + 1 - self.hi)
            with timer("geodetic"):
                g = geodetic(new, self.earth, resume=None if self.geo is None else self.geo.carry)
            if new.extra:
                self.extras.append((self.hi, new.extra))
                new = slice_trajectory(new, 0, len(new), extra=False)
            if self.traj is None:
                self.traj, self.geo = new, g
            else:
                cut = max(0, min(k0, self.hi) - self.lo)
                kept = slice_trajectory(self.traj, cut, len(self.traj))
                self.traj = concat_trajectories([kept, new])
                self.geo = Geodetic(*(np.concatenate([x[cut:], y]) for x, y in (
                    (self.geo.lat, g.lat), (self.geo.lon, g.lon), (self.geo.h, g.h),
                    (self.geo.lat_rate, g.lat_rate), (self.geo.lon_rate, g.lon_rate))), g.carry)
                self.lo += cut
                while len(self.extras) > 1 and self.extras[1][0] <= self.lo:  # pieces wholly behind
                    self.extras.pop(0)
        assert self.lo <= k0 and k1 < self.hi, (self.lo, k0, k1, self.hi)

    def window(self, t_a: int, t_b: int) -> _Window:
        from sim.geodetic import Geodetic

        k0, k1 = self.indices(t_a, t_b)
        i0, i1 = k0 - self.lo, k1 + 1 - self.lo
        assert self.traj is not None and i0 >= 0 and i1 <= len(self.traj)
        sub = slice_trajectory(self.traj, i0, i1)
        g = self.geo
        geo = Geodetic(g.lat[i0:i1], g.lon[i0:i1], g.h[i0:i1], g.lat_rate[i0:i1], g.lon_rate[i0:i1])
        return _Window(sub, geo, sub.t0_ns)

    @property
    def has_extra(self) -> bool:
        """Does the vehicle model hand out extra arrays (a vehicle truth channel)?"""
        return bool(self.extras)

    def extra_at(self, k: np.ndarray) -> dict[str, np.ndarray]:
        """The vehicle model's extra arrays at absolute sample indices k (inside the buffer)."""
        assert self.traj is not None and self.extras
        k = np.asarray(k, dtype=np.int64)
        s_last, last = self.extras[-1]
        if len(k) == 0 or k[0] >= s_last:  # all in the newest piece: one gather per array
            return {name: a[k - s_last] for name, a in last.items()}
        starts = np.array([s for s, _ in self.extras], dtype=np.int64)
        piece = np.searchsorted(starts, k, side="right") - 1
        sel = [(j, piece == j) for j in range(len(self.extras))]
        sel = [(j, m, k[m] - self.extras[j][0]) for j, m in sel if m.any()]
        out: dict[str, np.ndarray] = {}
        for name, a in self.extras[0][1].items():
            r = np.empty((len(k), *a.shape[1:]), dtype=a.dtype)
            for j, m, idx in sel:
                r[m] = self.extras[j][1][name][idx]
            out[name] = r
        return out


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
    """Render a scene (loaded, validated, or a name/path) into the MCAP recording ``out``.

    Every stage runs chunk by chunk (memory bounded by ``chunk_s``, not by the scene's length).
    """
    from daq.recording import RecordingWriter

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

    earth = _earth(scene)
    chunks = plan_chunks(scene, chunk_s)
    say(f"{scene.vehicle.kind} scene, {scene.scene.duration_s:g} s at {scene.integration.rate_hz} Hz, "
        f"{len(chunks)} chunks …")
    pipe = _Pipeline(scene, TrajectoryBuffer(vehicle_source(scene), earth), earth, timer,
                     loaded.origin if loaded else "scene")
    tmp = out.with_name(out.name + ".part")
    try:
        with RecordingWriter(tmp, metadata=pipe.metadata(), flush_interval_s=30.0, block_s=BLOCK_S,
                             compression=scene.outputs.compression, fsync=False) as w:
            pipe.open(w, loaded)
            bar = _Progress(len(chunks), enabled=progress)
            for ch in chunks:
                pipe.write_chunk(w, ch)
                if ch.t1_ns % round(BLOCK_S * 1e9) == 0:  # a chunk of whole blocks (the default 60 s):
                    with timer("write"):
                        w.cut_blocks()  # end them now, so no rows wait to be joined with the next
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
    """One chunk's IMU outputs in the IMU's native axes (what the wire carries, before quantisation)."""

    dtheta: np.ndarray  # (N, 3) rad per 10 ms frame
    dv: np.ndarray  # (N, 3) m/s
    rate: np.ndarray  # (6N, 3) rad/s at control_times_ns
    accel: np.ndarray  # (6N, 3) m/s²


#: random constants of the IMU error realisation (stored once, as metadata), not per-frame signals
_IMU_CONSTANTS = ("gyro_matrix", "accel_matrix", "gyro_g_sensitivity_radps_per_mps2")


class _Pipeline:
    """The render's stages, run chunk by chunk, and the state carried between chunks."""

    def __init__(self, scene: Scene, buf: TrajectoryBuffer, earth: Any, timer: _Timer,
                 where: str = "scene") -> None:
        self.scene, self.buf, self.earth, self.timer = scene, buf, earth, timer
        self.frames: dict[str, int] = {}
        self.nbytes: dict[str, int] = {}
        from sim.ideal_sensors import utc_to_unix_ns

        self.t_utc0_ns = utc_to_unix_ns(scene.scene.start_utc)
        self.mount = _mount(scene)
        self.control_every = buf.src.control_every  # the vehicle's control updates (0: none)
        s, o, t = scene.sensors, scene.outputs, scene.outputs.truth
        #: the error stages run only for a consumer: a wire output or the truth's error channels
        self.imu_measured = bool(o.imu_serial or o.imu_can or (t and t.errors))
        self.gnss_measured = bool(o.nmea or o.ubx or (t and t.errors))
        self.imu_model, self.gnss_model = load_error_models(scene, where)
        self.imu_stream: Any = None
        if self.imu_model is not None:
            from sim.errors.synthesis import ImuErrorStream

            self.imu_stream = ImuErrorStream(
                self.imu_model, seed=stream_int(scene.scene.seed, s.imu.stream),  # type: ignore[union-attr]
                frame_dt_ns=FRAME_DT_NS, sub=CONTROL_SUB, t0_ns=0,
                gyro_model=s.imu.gyro_model, source=s.imu.error_model,  # type: ignore[union-attr]
            )
        self.gnss_stream: Any = None
        gm = self.gnss_model
        if s.gnss is not None and ((gm is not None and gm.gnss is not None) or s.gnss.outages):
            from sim.errors.gnss import GnssErrorStream
            from sim.errors.model_file import ErrorModel

            no_delay = ErrorModel() if gm is None or gm.gnss is None else gm.model_copy(
                update={"gnss": gm.gnss.model_copy(update={"delay_s": 0.0})})  # fmt: skip
            events = [(e.start_s, e.start_s + e.duration_s) for e in s.gnss.outages]  # scene outage events
            self.gnss_stream = GnssErrorStream(no_delay, seed=stream_int(scene.scene.seed, s.gnss.stream),
                                               outages=events, t_ref_ns=0, earth=earth)
        self.constants_written = False
        o = scene.outputs
        from daq.imu_profile import get_profile

        self.profile = get_profile(o.imu_serial.profile if o.imu_serial else "hg1700-ag58")
        if self.imu_model is not None and (o.imu_serial or o.imu_can):  # saturation within the i16 fields
            from sim.errors.wire_range import check_wire_range

            check_wire_range(self.imu_model, self.profile, s.imu.error_model)  # type: ignore[union-attr,arg-type]
        self.serial_enc = None
        if o.imu_serial:
            from daq.hg1700 import Hg1700Encoder

            self.serial_enc = Hg1700Encoder(self.profile, first_slot=0, carry=True)
        self.can = _load_can_profile(o.imu_can.dbc) if o.imu_can else None
        self.can_residual = np.zeros((2, 3))
        pos_sigma = gm.gnss.position if gm is not None and gm.gnss is not None else None
        self.gst_sigma = (0.0, 0.0, 0.0) if pos_sigma is None else tuple(pos_sigma.sigma_m)  # GST = truth σ
        self.geoid = scene.environment.geoid_model
        c = np.eye(3) if self.mount is None else self.mount
        ct = (self.profile.axes.matrix() @ c).T  # body → IMU mount → native axes
        self.c_native_t: np.ndarray | None = None if np.array_equal(ct, np.eye(3)) else ct
        self._ctrl_pattern: np.ndarray | None = None

    # ---------------------------------------------------------------- per-chunk stages
    def ideal_imu(self, ch: Chunk) -> ImuStreams:
        """Ideal Δθ, Δv over frames [f0, f1) and the control samples, native IMU axes.

        Uses only the samples around the chunk (stencil margin), so the values do not depend
        on where the chunks are cut.
        """
        from sim.ideal_sensors import imu_increments_split

        win = self.buf.window(ch.t0_ns, ch.t1_ns)
        rel = -win.off_ns
        bounds = rel + np.arange(ch.f0, ch.f1 + 1, dtype=np.int64) * FRAME_DT_NS
        breaks = None
        if self.control_every:  # the vehicle's control updates: samples k ≡ 0 (mod every)
            breaks = (self.control_every, win.off_ns // win.traj.dt_ns)
        dth, dv, rate, acc = imu_increments_split(win.traj, win.geo, self.earth, bounds,
                                                  rel + self.control_times(ch), breaks)
        ct = self.c_native_t
        if ct is None:  # native axes = body axes (no mount, identity axis map): no rotation
            return ImuStreams(dth, dv, rate, acc)
        return ImuStreams(dth @ ct, dv @ ct, rate @ ct, acc @ ct)

    def control_times(self, ch: Chunk) -> np.ndarray:
        """`control_times_ns` of the chunk's frames: f0·10 ms + the pattern of frames [0, f1 − f0)
        (round(q·10 ms/6) shifts by whole frames: 6·f0·10 ms/6 is whole ns), made once per length."""
        n = ch.f1 - ch.f0
        if self._ctrl_pattern is None or len(self._ctrl_pattern) < CONTROL_SUB * n:
            self._ctrl_pattern = control_times_ns(0, n)
        return self._ctrl_pattern[: CONTROL_SUB * n] + ch.f0 * FRAME_DT_NS

    def imu_errors(self, ideal: ImuStreams, ch: Chunk) -> tuple[ImuStreams, dict[str, np.ndarray]]:
        if self.imu_stream is None:
            return ideal, {}
        out = self.imu_stream.apply(ideal.dtheta, ideal.dv, ideal.rate, ideal.accel, first_frame=ch.f0)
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
        t0, tau = self.buf.t0_ns, self.gnss_delay_ns
        a, b = max(t0, t0 + ch.t0_ns - tau), t0 + ch.t1_ns - tau
        if b <= a:
            return _empty_gnss()
        win = self.buf.window(a, b)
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
        if self.gnss_stream is None or len(gn.t_ns) == 0:
            return gn, {}
        pos = np.column_stack([gn.lat, gn.lon, gn.h])
        out = self.gnss_stream.apply(gn.t_ns, pos, gn.vel_enu)
        truth = {k: v for k, v in out.truth.items() if np.ndim(v) >= 1}
        truth["valid"] = out.valid.astype(np.uint8)
        meas = _take_gnss(_gnss(gn.t_ns, gn.gps_ns, out.pos_lla, out.vel_enu), out.valid)
        return meas, truth

    def receiver_fields(self, meas: Any, truth: dict[str, np.ndarray]) -> dict[str, Any]:
        """What the receiver prints beside its fix, per output epoch: MSL height and geoid
        separation (EGM96 at the reported position), satellite count, HDOP, PDOP and the 1-σ
        E/N/Up position error (GST, UBX hAcc/vAcc) — from the error model's constellation when it
        has one (the σ then is the noise applied), else the stated constants of ``[sensors.gnss]``."""
        from nav.geoid import undulation_for

        g = self.scene.sensors.gnss
        assert g is not None
        sep = undulation_for(self.geoid, meas.lat, meas.lon)
        out: dict[str, Any] = {"geoid_sep_m": sep, "h_msl_m": meas.h - sep, "num_sv": g.num_sv,
                               "hdop": g.hdop, "pdop": g.pdop, "sigma_enu_m": self.gst_sigma}
        if "num_sv" in truth:
            keep = truth["valid"].astype(bool)
            out.update(num_sv=truth["num_sv"][keep], hdop=truth["hdop"][keep], pdop=truth["pdop"][keep],
                       sigma_enu_m=truth["pos_sigma_enu_m"][keep])
        return out

    # ---------------------------------------------------------------- recording
    def metadata(self) -> dict[str, str]:
        from nav.version import __version__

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
            "geoid": s.environment.geoid_model,
            "heights": "truth h_m above the ellipsoid (earth = sphere: the sphere); wire heights above MSL "
                       "(the geoid)",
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
                "profile": p.name, "baud": o.imu_serial.baud or p.line_rate_bps, "line": p.line,
                "line_format": p.line_format, "axes": list(p.axes.spec()),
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
        given = loaded.scene.scene if loaded else None
        if given and (s.scene.seed, s.scene.duration_s) != (given.seed, given.duration_s):
            # --seed/--duration changed what was rendered: the text as given would not reproduce it
            w.attach(f"scene-effective/{name}", _scene_toml(s).encode("utf-8"), "application/toml")
        seen = set()
        for sensor in (s.sensors.imu, s.sensors.gnss):
            if sensor is not None and sensor.error_model and sensor.error_model not in seen:
                seen.add(sensor.error_model)
                path = _error_model_path(sensor.error_model)
                w.attach(f"error-model/{path.name}", path.read_bytes(), "application/toml")
        w.set_metadata("scene", {"name": s.scene.name, "json": s.model_dump_json()})

    def write_chunk(self, w: Any, ch: Chunk) -> None:
        """All stages of one chunk: trajectory → ideal IMU → errors → wire; GNSS likewise; truth."""
        o, s = self.scene.outputs, self.scene.sensors
        tau = self.gnss_delay_ns if s.gnss is not None else 0
        self.buf.need(max(0, ch.t0_ns - tau), ch.t1_ns, self.timer)
        ideal = meas = None
        imu_truth: dict[str, np.ndarray] = {}
        if s.imu is not None:
            with self.timer("ideal_imu"):
                ideal = self.ideal_imu(ch)
            if self.imu_measured:
                with self.timer("imu_errors"):
                    meas, imu_truth = self.imu_errors(ideal, ch)
            if not self.constants_written:
                consts = {k: v for k, v in imu_truth.items() if k in _IMU_CONSTANTS and np.shape(v) == (3, 3)}
                if consts:
                    w.set_metadata("imu_error_constants", {k: repr(v.tolist()) for k, v in consts.items()})
                self.constants_written = True
            f0, f1 = ch.f0, ch.f1
            t_ctrl = self.control_times(ch)
            t_frame = (np.arange(f0, f1, dtype=np.int64) + 1) * FRAME_DT_NS
            if o.imu_serial:
                with self.timer("encode_serial"):
                    data, offsets = self.serial_enc.encode(  # type: ignore[union-attr]
                        meas.rate, meas.accel, meas.dtheta, meas.dv)
                with self.timer("write"):
                    w.write_frames(o.imu_serial.source, data, offsets, t_ctrl)
                self._count(o.imu_serial.source, len(offsets), len(data))
            if o.imu_can:
                with self.timer("encode_can"):
                    t_ns, arb, dlc, payload, flags = self.encode_can(ch, meas, t_frame, t_ctrl)
                with self.timer("write"):
                    w.write_can(o.imu_can.source, t_ns, arb, dlc, payload, flags)
                self._count(o.imu_can.source, len(t_ns), int(dlc.sum()))
        gnss_ideal = None
        gnss_truth: dict[str, np.ndarray] = {}
        if s.gnss is not None:
            with self.timer("ideal_gnss"):
                gnss_ideal = self.ideal_gnss(ch)
            part = gnss_ideal
            if self.gnss_measured:
                with self.timer("gnss_errors"):
                    part, gnss_truth = self.gnss_errors(gnss_ideal)
            leap = self.scene.scene.leap_seconds
            if len(part.t_ns) and (o.nmea or o.ubx):
                rx = self.receiver_fields(part, gnss_truth)
                if o.nmea:
                    with self.timer("encode_nmea"):
                        data, offsets, t_ns = _encode_nmea(part, o.nmea, self.buf.t0_ns, leap, rx)
                    with self.timer("write"):
                        w.write_frames(o.nmea.source, data, offsets, t_ns)
                    self._count(o.nmea.source, len(offsets), len(data))
                if o.ubx:
                    with self.timer("encode_ubx"):
                        data, offsets, t_ns = _encode_ubx(part, self.buf.t0_ns, leap, o.ubx.baud, rx)
                    with self.timer("write"):
                        w.write_frames(o.ubx.source, data, offsets, t_ns)
                    self._count(o.ubx.source, len(offsets), len(data))
        if o.truth:
            with self.timer("truth"):
                self.write_truth(w, ch, ideal, imu_truth, gnss_ideal, gnss_truth)

    def encode_can(self, ch: Chunk, m: ImuStreams, t_frame: np.ndarray,
                   t_ctrl: np.ndarray) -> tuple[np.ndarray, ...]:
        """Inertial cycles at each frame end (+ control frames), spaced by one frame time on the bus."""
        assert self.can is not None
        cfg = self.scene.outputs.imu_can
        assert cfg is not None
        f0 = ch.f0
        k = len(self.can.inertial_messages)
        gap = -(-135 * 1_000_000_000 // cfg.bitrate)  # ≤ 135 bits per 8-byte frame with stuffing
        t = (t_frame[:, None] + np.arange(k, dtype=np.int64) * gap).reshape(-1)
        fr = self.can.encode_inertial(m.dtheta, m.dv, first_cycle=f0, residual=self.can_residual, t_ns=t)
        if cfg.control:
            from daq.can_profile import CanFrames

            kc = len(self.can.control_messages)
            tc = (t_ctrl[:, None] + (np.arange(kc, dtype=np.int64) + k) * gap).reshape(-1)
            cf = self.can.encode_control(m.rate, m.accel, first_slot=6 * f0, t_ns=tc)
            both = CanFrames.concat([fr, cf])
            fr = both.take(np.argsort(both.t_ns, kind="stable"))
        flags = np.where(fr.is_extended, 1, 0).astype(np.uint8)
        return fr.t_ns, fr.arb_id, fr.dlc, fr.data, flags  # type: ignore[return-value]

    def write_truth(self, w: Any, ch: Chunk, ideal: ImuStreams | None, imu_truth: dict[str, np.ndarray],
                    gnss_ideal: Any, gnss_truth: dict[str, np.ndarray]) -> None:
        from sim.sampling import dcm_to_quat_fast, truth_at

        cfg = self.scene.outputs.truth
        assert cfg is not None
        t0 = self.buf.t0_ns
        if cfg.trajectory:
            period = 1_000_000_000 // cfg.rate_hz
            j0 = -(-ch.t0_ns // period)
            j1 = (ch.t1_ns - (0 if ch.last else 1)) // period
            t_rel = np.arange(j0, j1 + 1, dtype=np.int64) * period
            if len(t_rel):
                win = self.buf.window(t0 + int(t_rel[0]), t0 + int(t_rel[-1]))
                tr = truth_at(win.traj, win.geo, t0 + t_rel, views=True)
                w.write_truth("trajectory", t_rel, lat_rad=tr.lat, lon_rad=tr.lon, h_m=tr.h,
                              pos_enu_m=tr.pos_enu_m, vel_enu_mps=tr.vel_enu,
                              q_bl=dcm_to_quat_fast(tr.c_bl),
                              omega_bl_b_radps=tr.omega_bl_b)
                if self.buf.has_extra:  # the vehicle model's own values (α, β, IAS, controls, phase …)
                    tv = t_rel[t_rel % VEHICLE_TRUTH_NS == 0]
                    dt = self.buf.dt
                    k = np.minimum((tv + dt // 2) // dt, self.buf.n - 1)
                    if len(tv):
                        w.write_truth("vehicle", tv, **self.buf.extra_at(k))
        t_frame = (np.arange(ch.f0, ch.f1, dtype=np.int64) + 1) * FRAME_DT_NS
        if cfg.ideal_imu and ideal is not None:
            w.write_truth("ideal_imu", t_frame, dtheta_rad=ideal.dtheta, dv_mps=ideal.dv)
        if cfg.errors and imu_truth and ideal is not None:
            n = len(ideal.dtheta)
            per_frame = {k: v for k, v in imu_truth.items()
                         if k not in _IMU_CONSTANTS and np.ndim(v) >= 1 and len(v) == n}
            if per_frame:
                w.write_truth("imu_errors", t_frame, **per_frame)
        if gnss_ideal is not None and len(gnss_ideal.t_ns) and (cfg.errors or cfg.trajectory):
            gi = gnss_ideal
            from nav.geoid import undulation_for

            arrays = {"gps_ns": gi.gps_ns, "lat_rad": gi.lat, "lon_rad": gi.lon, "h_m": gi.h,
                      "geoid_sep_m": undulation_for(self.geoid, gi.lat, gi.lon), "vel_enu_mps": gi.vel_enu}
            if cfg.errors:
                arrays.update({k: v for k, v in gnss_truth.items() if len(v) == len(gi.t_ns)})
            w.write_truth("gnss", gi.t_ns - t0, **arrays)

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
                 rx: dict[str, Any]) -> tuple[bytes, np.ndarray, np.ndarray]:
    from daq.nmea import nmea_sentences

    sig = rx["sigma_enu_m"]
    data, off = nmea_sentences(gn.gps_ns, gn.lat, gn.lon, rx["h_msl_m"], gn.vel_enu,
                               which=tuple(cfg.sentences),
                               talker=cfg.talker, leap_s=leap_s, num_sv=rx["num_sv"], hdop=rx["hdop"],
                               geoid_sep_m=rx["geoid_sep_m"], sigma_enu_m=sig,
                               rms_m=np.sqrt(np.sum(np.square(sig), axis=-1)))
    t = _wire_times(gn.t_ns - t0_ns, off, len(data), len(cfg.sentences), cfg.baud)
    return data, off, t


def _encode_ubx(gn: Any, t0_ns: int, leap_s: int, baud: int,
                rx: dict[str, Any]) -> tuple[bytes, np.ndarray, np.ndarray]:
    from daq.ubx import ubx_nav_pvt

    sig = np.broadcast_to(rx["sigma_enu_m"], (len(gn.t_ns), 3))
    data, off = ubx_nav_pvt(gn.gps_ns, gn.lat, gn.lon, gn.h, gn.vel_enu, h_msl_m=rx["h_msl_m"],
                            leap_s=leap_s,
                            num_sv=rx["num_sv"], pdop=rx["pdop"], h_acc_m=np.hypot(sig[:, 0], sig[:, 1]),
                            v_acc_m=sig[:, 2])
    return data, off, _wire_times(gn.t_ns - t0_ns, off, len(data), 1, baud)


# =========================================================================== small helpers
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
