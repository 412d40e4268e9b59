"""The car-test logger: many sources, one host clock, one recording, a live status line.

:class:`Logger` opens every source first (any failure is a one-line HilnavError before a file
exists), then creates the recording, records the clock mapping and source settings as metadata,
and runs one reader thread per source. Readers queue their reads, CAN batches and events; one
writer thread applies them to the recording every 10 ms, so no reader ever waits for the disk.
The main thread is the monitor: about once a second it queues a flush (so a killed logger loses
at most ~1 s), drains the copies the readers queued and decodes them with the streaming
decoders (status counters only — off the recording path), and redraws the one-line status.
SIGINT/SIGTERM, ``duration_s`` or a fatal recording error (disk full) stop it; the file is
then finished (or, after a write error, left readable up to the last flush).
"""

from __future__ import annotations

import collections
import inspect
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from daq.clock import HostClock
from daq.source_specs import CanSpec, SerialSpec
from daq.sources import CanSource, Source, make_source
from nav.exceptions import HilnavError

STATUS_PERIOD_S = 1.0
#: the writer thread applies queued reads/batches/events this often (s)
WRITE_PERIOD_S = 0.01


# --------------------------------------------------------------------------- status decoders


class _StreamCounters:
    """Per-source decode counters for the status line (frames, checksum errors, gaps, resyncs)."""

    def __init__(self, kind: str, profile: str | None):
        self.kind = kind
        self.frames = 0
        self.checksum_errors = 0
        self.gaps = 0
        self.resyncs = 0
        self._decoder: Any = None
        self._gnss: Any = None
        self.available = False
        try:
            if kind == "imu-serial":
                from daq.hg1700 import Hg1700Decoder

                self._decoder = Hg1700Decoder(profile or "hg1700-ag58")
                self.available = True
            elif kind.startswith("gnss"):
                self._gnss = _gnss_splitter()
                self.available = self._gnss is not None
        except (ImportError, HilnavError):
            self.available = False

    def feed(self, data: bytes) -> None:
        if self._decoder is not None:
            self._decoder.feed(data)
            st = self._decoder.stats
            self.frames = st.frames
            self.checksum_errors = st.checksum_errors
            self.gaps = st.counter_gaps
            self.resyncs = st.resyncs
        elif self._gnss is not None:
            self._gnss.feed(data)
            st = self._gnss.stats
            self.frames = st.nmea + st.ubx
            self.checksum_errors = st.nmea_bad + st.ubx_bad_checksum + st.ubx_bad_length
            self.resyncs = st.resyncs


def _gnss_splitter() -> Any:
    """The streaming NMEA/UBX splitter (``daq.gnss_stream``)."""
    from daq.gnss_stream import GnssSplitter

    return GnssSplitter()


@dataclass
class _Rates:
    t: float = 0.0
    bytes: int = 0
    frames: int = 0
    bps: float = 0.0
    fps: float = 0.0


@dataclass
class LoggerResult:
    """What a run recorded: per-source totals and why it stopped."""

    path: Path
    duration_s: float
    stop_reason: str
    sources: dict[str, dict[str, int | str]] = field(default_factory=dict)


class Logger:
    """Record ``specs`` into ``path`` until stopped.

    specs: parsed :class:`SerialSpec` / :class:`CanSpec` values (see ``daq.sources``).
    duration_s: stop after this many seconds of recording (None: until a signal).
    status: stream for the one-line status (None: no status line); redrawn ~1 Hz.
    """

    def __init__(
        self,
        path: str | Path,
        specs: Sequence[SerialSpec | CanSpec],
        *,
        note: str | None = None,
        duration_s: float | None = None,
        status: TextIO | None = None,
        flush_interval_s: float = 1.0,
        overwrite: bool = False,
        argv: Sequence[str] | None = None,
        backoff_s: tuple[float, float] = (0.05, 2.0),
    ):
        if not specs:
            raise HilnavError("no sources given: add at least one --serial, --can or --gnss")
        names = [s.name for s in specs]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise HilnavError(f"source name(s) used twice: {', '.join(dup)}")
        if duration_s is not None and not duration_s > 0:
            raise HilnavError(f"--duration must be > 0 seconds, not {duration_s}")
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise HilnavError(f"{self.path}: output file exists (use --overwrite to replace it)")
        if not self.path.parent.is_dir():
            raise HilnavError(f"{self.path}: folder {self.path.parent} does not exist")
        self.specs = list(specs)
        self.note = note
        self.duration_s = duration_s
        self.status = status
        self.flush_interval_s = flush_interval_s
        self.argv = list(argv) if argv is not None else None
        self.backoff_s = backoff_s
        self.stop_event = threading.Event()
        self.stop_reason = ""
        self._lock = threading.Lock()
        self._ops: collections.deque[tuple[str, Callable[[Any], None]]] = collections.deque()
        self.refused_writes = 0
        self._writer_stop = threading.Event()
        self._writer_thread: threading.Thread | None = None
        self._writer: Any = None
        self._can_hw_time = False
        self._fatal: BaseException | None = None
        self.sources: list[Source] = []
        self.clock: HostClock | None = None
        self._counters: dict[str, _StreamCounters] = {}
        self._bus_errors: dict[str, tuple[int, int]] = {}
        self._rates: dict[str, _Rates] = {}
        self._status_width = 0
        self.on_tick: Callable[[Logger], None] | None = None

    # ----------------------------------------------------------------- sink (reader threads)

    def on_bytes(self, source: str, data: bytes, t_ns: int) -> None:
        self._write(source, lambda w: w.write_bytes(source, data, t_ns))

    def on_can(self, source: str, batch: dict[str, np.ndarray]) -> None:
        def put(w: Any) -> None:
            extra = {"hw_t_ns": batch["hw_t_ns"]} if self._can_hw_time else {}
            w.write_can(
                source, batch["t_ns"], batch["arb_id"], batch["dlc"], batch["data"], batch["flags"], **extra
            )

        self._write(source, put)

    def on_event(self, source: str, t_ns: int, kind: str, text: str) -> None:
        self._write(source, lambda w: w.write_event(source, t_ns, kind, text))

    def _write(self, source: str, op: Callable[[Any], None]) -> None:
        """Queue a recording operation for the writer thread (readers never wait for the disk)."""
        if self._fatal is None:
            self._ops.append((source, op))

    def _apply_pending(self) -> None:
        """Apply the queued operations in order.

        Only a failing disk (OSError, or the writer marked stopped by one) ends the recording; an
        operation the writer refuses (bad input it names in a HilnavError, or any other error) is
        recorded as a ``write-refused`` event and the rest of the queue is written.
        """
        ops = self._ops
        with self._lock:
            while ops:
                source, op = ops.popleft()
                w = self._writer
                if self._fatal is not None or w is None:
                    continue
                try:
                    op(w)
                except BaseException as exc:
                    broken = getattr(w, "_broken", None)  # the writer stops itself on a disk error
                    if isinstance(exc, OSError | KeyboardInterrupt | SystemExit) or broken:
                        self._fatal = exc  # disk full, I/O error: stop everything, keep what is flushed
                        self.stop_reason = "write-error"
                        self.stop_event.set()
                        continue
                    self.refused_writes += 1
                    text = f"{source}: the writer refused a write: {' '.join(str(exc).split())[:300]}"
                    try:
                        w.write_event(source, self.clock.now_ns() if self.clock else 0, "write-refused", text)
                    except BaseException as exc2:  # only a broken disk gets here
                        self._fatal = exc2
                        self.stop_reason = "write-error"
                        self.stop_event.set()

    def _writer_loop(self) -> None:
        """The one thread that touches the recording: applies queued operations every WRITE_PERIOD_S.

        A flush (fsync) can take tens of ms on a slow disk; a UART's kernel buffer (4 KiB) holds
        only ~40 ms at 1 Mbaud, so the reader threads must never be the ones waiting for it.
        """
        while not self._writer_stop.wait(WRITE_PERIOD_S):
            self._apply_pending()
        self._apply_pending()

    # ----------------------------------------------------------------- run

    def open_sources(self) -> None:
        """Open every source (before the file exists); close them all if one fails."""
        self.clock = HostClock.start()
        self.sources = [make_source(s, self.clock, backoff_s=self.backoff_s) for s in self.specs]
        opened: list[Source] = []
        try:
            for src in self.sources:
                src.open_checked()
                opened.append(src)
        except BaseException:
            for src in opened:
                src._close_quietly()
            raise

    def _create_recording(self) -> None:
        from daq.recording import RecordingWriter
        from nav.version import __version__

        assert self.clock is not None
        meta = {"producer": "hilnav daq record", "software_version": __version__}
        if self.note:
            meta["note"] = self.note
        if self.argv is not None:
            meta["command"] = " ".join(self.argv)
        for src in self.sources:  # decoders first (imports, numba): readers start as soon as the file exists
            self._counters[src.name] = _StreamCounters(src.kind, getattr(src.spec, "profile", None))
            self._rates[src.name] = _Rates(t=time.monotonic())
        if self.path.exists():
            self.path.unlink()
        try:
            self._writer = RecordingWriter(self.path, metadata=meta, flush_interval_s=self.flush_interval_s)
            # python-can's own (hardware/driver) time stamp is kept when the writer has a column for it
            self._can_hw_time = "hw_t_ns" in inspect.signature(self._writer.write_can).parameters
            self._writer.set_metadata("host_clock", self.clock.metadata())
            for src in self.sources:
                self._writer.add_source(src.name, src.kind, settings=src.settings())
            for src in self.sources:
                for text in src.warnings():
                    self._writer.write_event(src.name, self.clock.now_ns(), "setup-warning", text)
            self._writer.flush()
        except OSError as exc:
            raise HilnavError(f"{self.path}: cannot create the recording: {exc.strerror or exc}") from None

    def run(self) -> LoggerResult:
        """Open (unless :meth:`open_sources` ran), record until stopped, finish the file.

        Raises HilnavError on bad input or a write error.
        """
        if self.clock is None:
            self.open_sources()
        try:
            self._create_recording()
        except BaseException:
            for src in self.sources:
                src._close_quietly()
            raise
        old_handlers = self._install_signals()
        t_start = time.monotonic()
        self._writer_thread = threading.Thread(target=self._writer_loop, name="daq-writer", daemon=True)
        self._writer_thread.start()
        try:
            for src in self.sources:
                src.thread = threading.Thread(
                    target=src.run, args=(self.stop_event, self), name=f"daq-{src.name}", daemon=True
                )
                src.thread.start()
            next_tick = t_start + STATUS_PERIOD_S
            while not self.stop_event.is_set():
                now = time.monotonic()
                wait = next_tick - now
                if self.duration_s is not None:
                    wait = min(wait, t_start + self.duration_s - now)
                if wait > 0 and self.stop_event.wait(wait):
                    break
                now = time.monotonic()
                if self.duration_s is not None and now - t_start >= self.duration_s:
                    self.stop_reason = "duration"
                    break
                if now >= next_tick:
                    next_tick += STATUS_PERIOD_S * max(1, int((now - next_tick) / STATUS_PERIOD_S) + 1)
                    self._tick()
        finally:
            if not self.stop_reason:
                self.stop_reason = "signal"
            self.stop_event.set()
            for src in self.sources:
                if src.thread is not None:
                    src.thread.join(timeout=5.0)
            self._restore_signals(old_handlers)
            self._check_counters()
            self._writer_stop.set()
            self._writer_thread.join(timeout=60.0)
            self._end_status()
            self._finish()
        return LoggerResult(
            path=self.path,
            duration_s=time.monotonic() - t_start,
            stop_reason=self.stop_reason,
            sources={s.name: self._source_summary(s) for s in self.sources},
        )

    def stop(self, reason: str = "requested") -> None:
        """Ask the logger to stop (thread-safe)."""
        if not self.stop_reason:
            self.stop_reason = reason
        self.stop_event.set()

    def _finish(self) -> None:
        with self._lock:
            writer, self._writer = self._writer, None
            fatal = self._fatal
        if writer is None:
            return
        if fatal is None:
            try:
                writer.close()
                return
            except BaseException as exc:
                fatal = exc
        # after a write error: the file is readable up to the last successful flush
        try:
            writer.close()
        except BaseException:
            pass
        msg = (
            fatal.strerror if isinstance(fatal, OSError) and fatal.strerror else " ".join(str(fatal).split())
        )
        from daq.recording_reader import check_mcap_file

        try:  # the writer ends the file validly after a disk error; point at recover only if it could not
            check_mcap_file(self.path)
            hint = "the file was closed and is readable up to the last flush"
        except HilnavError:
            hint = f"the file is unfinished — run `hilnav log recover {self.path}`"
        raise HilnavError(f"{self.path}: recording stopped by a write error ({msg}); {hint}")

    # ----------------------------------------------------------------- signals

    def _install_signals(self) -> dict[int, Any]:
        if threading.current_thread() is not threading.main_thread():
            return {}
        old: dict[int, Any] = {}

        def handler(signum: int, frame: Any) -> None:
            self.stop("signal " + signal.Signals(signum).name)

        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, handler)
        return old

    @staticmethod
    def _restore_signals(old: dict[int, Any]) -> None:
        for sig, h in old.items():
            signal.signal(sig, h)

    # ----------------------------------------------------------------- monitor

    def _drain_monitors(self) -> None:
        for src in self.sources:
            counters = self._counters.get(src.name)
            q = src.monitor
            items = []
            while q:
                items.append(q.popleft())
            if counters is None or isinstance(src, CanSource) or not items or not counters.available:
                continue
            try:
                counters.feed(b"".join(items))  # one vectorised decode per tick, not one per read
            except Exception:  # a decoder bug must never touch the recording
                counters.available = False

    def _check_counters(self) -> None:
        """Decode what the readers queued; record decode and bus errors found since the last check."""
        before = {n: (c.checksum_errors, c.resyncs, c.gaps) for n, c in self._counters.items()}
        self._drain_monitors()
        assert self.clock is not None
        for name, c in self._counters.items():
            d = (c.checksum_errors - before[name][0], c.resyncs - before[name][1], c.gaps - before[name][2])
            if any(d):
                self.on_event(
                    name,
                    self.clock.now_ns(),
                    "decode-errors",
                    f"{name}: +{d[0]} checksum errors, +{d[1]} resyncs, +{d[2]} counter gaps",
                )
        for src in self.sources:  # CAN error frames / malformed adapter lines since the last tick
            seen = self._bus_errors.get(src.name, (0, 0))
            now_seen = (src.stats.error_frames, src.stats.malformed)
            if now_seen != seen:
                self._bus_errors[src.name] = now_seen
                self.on_event(
                    src.name,
                    self.clock.now_ns(),
                    "bus-errors",
                    f"{src.name}: +{now_seen[0] - seen[0]} CAN error frames, "
                    f"+{now_seen[1] - seen[1]} malformed adapter lines",
                )

    def _tick(self) -> None:
        self._write("", lambda w: w.flush())  # ~1 Hz, so a killed logger loses at most about a second
        self._check_counters()
        self._update_rates()
        if self.status is not None:
            self._draw_status()
        if self.on_tick is not None:
            self.on_tick(self)

    def _update_rates(self) -> None:
        now = time.monotonic()
        for src in self.sources:
            r = self._rates[src.name]
            frames = src.stats.frames if isinstance(src, CanSource) else self._counters[src.name].frames
            dt = now - r.t
            if dt > 0:
                r.bps = (src.stats.bytes - r.bytes) / dt
                r.fps = (frames - r.frames) / dt
            r.t, r.bytes, r.frames = now, src.stats.bytes, frames

    def status_line(self) -> str:
        """The one-line status: per source state, frames/s, B/s, checksum errors, gaps, resyncs."""
        parts = []
        for src in self.sources:
            r = self._rates[src.name]
            c = self._counters[src.name]
            state = "" if src.stats.state == "ok" else f" {src.stats.state.upper()}"
            if isinstance(src, CanSource):
                nbad = src.stats.malformed + src.stats.dropped
                bad = f" bad {nbad}" if nbad else ""
                parts.append(
                    f"{src.name}{state} {r.fps:.0f} fr/s {_si(r.bps)}B/s err {src.stats.error_frames}{bad}"
                )
            else:
                fr = f"{r.fps:.0f} fr/s " if c.available else ""
                gap = f" gap {c.gaps}" if src.kind == "imu-serial" else ""
                ck = f" ck {c.checksum_errors}{gap} rs {c.resyncs}" if c.available else ""
                parts.append(f"{src.name}{state} {fr}{_si(r.bps)}B/s{ck}")
            if src.stats.losses:
                parts[-1] += f" lost {src.stats.losses}"
        return " | ".join(parts)

    def _draw_status(self) -> None:
        assert self.status is not None
        line = self.status_line()
        try:  # one line: never wrap on a narrow terminal
            width = os.get_terminal_size(self.status.fileno()).columns - 1
            if width > 10 and len(line) > width:
                line = line[: width - 1] + "…"
        except (OSError, ValueError, AttributeError):
            pass
        pad = max(0, self._status_width - len(line))
        self._status_width = len(line)
        self.status.write("\r" + line + " " * pad)
        self.status.flush()

    def _end_status(self) -> None:
        if self.status is not None:  # the final totals, then end the line
            self._update_rates()
            self._draw_status()
            self.status.write("\n")
            self.status.flush()

    def _source_summary(self, src: Source) -> dict[str, int | str]:
        c = self._counters.get(src.name)
        out: dict[str, int | str] = {
            "kind": src.kind,
            "bytes": src.stats.bytes,
            "reads": src.stats.reads,
            "losses": src.stats.losses,
            "reopens": src.stats.reopens,
        }
        if isinstance(src, CanSource):
            out["frames"] = src.stats.frames
            out["error_frames"] = src.stats.error_frames
            out["malformed"] = src.stats.malformed
            out["dropped"] = src.stats.dropped
        elif c is not None and c.available:
            out.update(frames=c.frames, checksum_errors=c.checksum_errors, gaps=c.gaps, resyncs=c.resyncs)
        return out


def _si(x: float) -> str:
    for unit, k in (("M", 1e6), ("k", 1e3)):
        if abs(x) >= k:
            return f"{x / k:.1f} {unit}"
    return f"{x:.0f} "


def status_stream(quiet: bool, stream: TextIO | None = None) -> TextIO | None:
    """stderr for the status line if it is a TTY and not ``quiet``; else None."""
    s = stream if stream is not None else sys.stderr
    if quiet:
        return None
    try:
        return s if s.isatty() else None
    except (AttributeError, ValueError):
        return None
