"""The replay daemon's state: recordings, live sessions, jobs and history in one data directory.

Layout of the data directory::

    recordings/   *.mcap the API lists, uploads into and sessions play
    runs/<id>/    one folder per session: its default pty links (``imu``, ``gnss``, ``can``)
    jobs/         working folder of render/identify jobs
    scenes/       scene files the daemon writes (the main job's pattern with a CAN output)
    replay.sqlite sessions, jobs and event logs (:mod:`replay.store`)

:class:`Daemon` is what the HTTP layer (:mod:`replay.api`) calls; it has no HTTP in it. Each live
session is a :class:`replay.session.Session` whose scheduler runs in its own process; a poller
thread takes status snapshots a few times a second, keeps the latest in the store and fans them
out, with every event-log entry, to the server-sent-event subscribers (:class:`Broadcast`).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from nav.exceptions import HilnavError
from replay.jobs import JobRunner
from replay.security import check_name, resolve_in
from replay.store import Store

DEFAULT_UPLOAD_LIMIT = 4 * 1024**3  # 4 GiB: a 10 h recording of the full rig fits
STATUS_PERIOD_S = 0.25
STORE_PERIOD_S = 2.0
#: what a daemon session does with its ports at the end unless the request says: release them (a
#: long-running daemon keeps no idle process or pty per finished run; "hold" on request)
DEFAULT_ON_END = "release"


class StateError(RuntimeError):
    """A request that the session's (or job's) current state does not allow (HTTP 409)."""


class Broadcast:
    """Fan-out of JSON messages from daemon threads to asyncio subscribers (SSE streams)."""

    def __init__(self, maxsize: int = 256) -> None:
        self._subs: set[tuple[asyncio.AbstractEventLoop, asyncio.Queue]] = set()
        self._lock = threading.Lock()
        self.maxsize = maxsize

    def subscribe(self) -> tuple[asyncio.AbstractEventLoop, asyncio.Queue]:
        sub = (asyncio.get_running_loop(), asyncio.Queue(self.maxsize))
        with self._lock:
            self._subs.add(sub)
        return sub

    def unsubscribe(self, sub: tuple[asyncio.AbstractEventLoop, asyncio.Queue]) -> None:
        with self._lock:
            self._subs.discard(sub)

    def publish(self, msg: dict) -> None:
        with self._lock:
            subs = list(self._subs)
        for loop, q in subs:
            with contextlib.suppress(RuntimeError):  # the loop is closing
                loop.call_soon_threadsafe(self._put, q, msg)

    @staticmethod
    def _put(q: asyncio.Queue, msg: dict) -> None:
        if q.full():  # a slow client loses the oldest message, never stalls the daemon
            with contextlib.suppress(asyncio.QueueEmpty):
                q.get_nowait()
        q.put_nowait(msg)


# session states in which each command is allowed
ALLOWED = {
    "start": ("ready",),
    "pause": ("running",),
    "resume": ("paused",),
    "stop": ("ready", "running", "paused"),
    "seek": ("ready", "running", "paused"),
    "faults": ("ready", "running", "paused"),
}


class Daemon:
    """Everything the control API does, on one data directory."""

    def __init__(self, data_dir: str | os.PathLike, *, upload_limit: int = DEFAULT_UPLOAD_LIMIT) -> None:
        self.data_dir = Path(data_dir).resolve()
        self.recordings = self.data_dir / "recordings"
        self.runs = self.data_dir / "runs"
        for d in (self.data_dir, self.recordings, self.runs):
            try:
                d.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise HilnavError(f"--data-dir {str(d)!r}: cannot create it ({exc.strerror})") from None
        self.upload_limit = upload_limit
        self.store = Store(self.data_dir / "replay.sqlite")
        for stale in self.runs.iterdir():  # no session is live at start: a killed daemon's port folders
            shutil.rmtree(stale, ignore_errors=True)
        self.broadcast = Broadcast()
        self.jobs = JobRunner(self.store, self.recordings, self.data_dir / "jobs",
                              on_change=self._job_changed)
        self.live: dict[str, Any] = {}  # id -> replay.session.Session
        self._recording_of: dict[str, Path] = {}  # id -> recording path of a live session
        self._faults: dict[str, list] = {}  # id -> the live fault set (JSON) of a live session
        self._cmd_locks: dict[str, threading.Lock] = {}
        self.latest: dict[str, dict] = {}  # id -> latest status snapshot
        self._lock = threading.RLock()
        self._info_cache: dict[str, tuple[tuple[int, int], dict]] = {}
        self._stop = threading.Event()
        self._stored_at: dict[str, float] = {}
        self.started_at = time.time()
        self._poller = threading.Thread(target=self._poll, name="status-poller", daemon=True)
        self._poller.start()

    def close(self) -> None:
        """Stop every live session (their ports are removed), the jobs and the poller."""
        self._stop.set()
        self._poller.join(2)
        with self._lock:
            live = list(self.live.items())
        for sid, s in live:
            with contextlib.suppress(Exception):
                s.close()
            self._record_status(sid, s, force=True)
        self.jobs.close()
        self.store.close()

    # ------------------------------------------------------------------ recordings
    def recording_path(self, name: str) -> Path:
        return resolve_in(self.recordings, name)

    def _existing(self, name: str) -> Path:
        p = self.recording_path(name)
        if not p.is_file():
            raise LookupError(f"recording {name!r} not found; GET /recordings lists them")
        return p

    def recording_summary(self, name: str, *, decode: bool = False) -> dict:
        """A recording's summary (cached by size and mtime): per source its kind, blocks, pieces or
        frames, bytes, span and rate, read block by block (memory stays bounded for a 10 h file);
        with ``decode`` also the full ``hilnav log info`` report (codecs, gaps) under ``info``."""
        p = self._existing(name)
        st = p.stat()
        key = (st.st_size, st.st_mtime_ns)
        ck = f"{name}:{decode}"
        hit = self._info_cache.get(ck)
        if hit and hit[0] == key:
            return hit[1]
        summary = {"name": name, "bytes": st.st_size, "modified": st.st_mtime, **scan_recording(p)}
        if decode:
            from daq.log_info import recording_info

            info = recording_info(p, decode=True)
            info["file"] = name
            summary["info"] = info
        self._info_cache[ck] = (key, summary)
        return summary

    def list_recordings(self) -> list[dict]:
        out = []
        for p in sorted(self.recordings.glob("*.mcap")):
            try:
                check_name(p.name)
                out.append(self.recording_summary(p.name))
            except HilnavError as exc:  # a damaged file someone copied in: listed, with why
                out.append({"name": p.name, "bytes": p.stat().st_size, "error": str(exc)})
        return out

    def validate_upload(self, tmp: Path, name: str) -> dict:
        """Check an uploaded file is a finished hilnav recording with sources, every block read and
        checked (CRCs, columns); HilnavError naming why."""
        try:
            info = scan_recording(tmp)
        except HilnavError as exc:
            raise HilnavError(str(exc).replace(str(tmp), f"upload {name!r}")) from None
        if not info["sources"]:
            raise HilnavError(f"upload {name!r}: a hilnav recording with no serial or CAN sources: "
                              "nothing to replay")
        return info

    def delete_recording(self, name: str) -> None:
        p = self._existing(name)
        with self._lock:
            users = [sid for sid, s in self.live.items()
                     if self.latest.get(sid, {}).get("state") in ("ready", "running", "paused")
                     and self._recording_of.get(sid) == p]
        if users:
            raise StateError(f"recording {name!r} is used by live session(s) {', '.join(users)}; "
                             "stop or delete them first")
        p.unlink()
        self._info_cache = {k: v for k, v in self._info_cache.items() if not k.startswith(name + ":")}

    # ------------------------------------------------------------------ sessions
    def create_session(self, request: dict) -> dict:
        """Build and validate a session (ports are created, readers can attach); not started."""
        from replay.config import SessionConfig
        from replay.session import Session

        req = dict(request)
        autostart = bool(req.pop("autostart", False))
        name = req.pop("recording")
        path = self._existing(name)
        sid = uuid.uuid4().hex[:12]
        run_dir = self.runs / sid
        run_dir.mkdir(parents=True)
        try:
            config = SessionConfig(recording=path, run_dir=run_dir, **{"on_end": DEFAULT_ON_END, **req})
            session = Session(config, on_event=lambda e, sid=sid: self._on_event(sid, e))  # validates
            plan = session.plan
        except BaseException:
            shutil.rmtree(run_dir, ignore_errors=True)
            raise
        st = session.status()
        plan = _jsonable(plan)  # with fault_kinds per output (replay.plan has the rule)
        self.store.add_session(sid, name, {"recording": name, **request}, dict(session.ports),
                               plan, st.get("state", "ready"))
        self.store.add_event("session", sid, "created", detail={"ports": dict(session.ports)})
        with self._lock:
            self.live[sid] = session
            self._recording_of[sid] = path
            self._faults[sid] = list(req.get("faults") or [])
            self.latest[sid] = st
        self._record_status(sid, session, force=True)
        if autostart:
            self.command(sid, "start")
        return self.get_session(sid)

    def _session_row(self, sid: str) -> dict:
        row = self.store.session(sid)
        if row is None:
            raise LookupError(f"session {sid!r} not found; GET /sessions lists them")
        return row

    def get_session(self, sid: str) -> dict:
        row = self._session_row(sid)
        with self._lock:
            if sid in self.latest:
                row["status"] = self.latest[sid]
                row["state"] = self.latest[sid].get("state", row["state"])
            row["live"] = sid in self.live
            row["faults"] = self._faults.get(sid, row["request"].get("faults", []))
        return row

    def list_sessions(self) -> list[dict]:
        rows = self.store.sessions()
        with self._lock:
            for r in rows:
                if r["id"] in self.latest:
                    r["status"] = self.latest[r["id"]]
                    r["state"] = r["status"].get("state", r["state"])
                r["live"] = r["id"] in self.live
        return rows

    def _live(self, sid: str) -> Any:
        with self._lock:
            s = self.live.get(sid)
        if s is None or getattr(s, "released", False):
            row = self._session_row(sid)
            raise StateError(f"session {sid!r} is {row['state']} and no longer live (its ports are "
                             "released; history only); create a new session to play again")
        return s

    def command(self, sid: str, cmd: str, *, t_s: float | None = None, faults: list | None = None) -> dict:
        """start/pause/resume/stop/seek/faults on a live session, checked against its state; one
        command at a time per session, returning once the session shows its effect."""
        s = self._live(sid)
        with self._lock:
            lock = self._cmd_locks.setdefault(sid, threading.Lock())
        with lock:
            return self._command(sid, s, cmd, t_s, faults)

    def _command(self, sid: str, s: Any, cmd: str, t_s: float | None, faults: list | None) -> dict:
        from replay.session import CommandError

        state = s.status().get("state")
        if state not in ALLOWED[cmd]:
            raise StateError(f"cannot {cmd} session {sid!r}: it is {state}; {cmd} needs "
                             f"{' or '.join(ALLOWED[cmd])}")
        try:
            if cmd == "seek":
                dur = self.latest.get(sid, {}).get("duration_s")
                if t_s is None or t_s < 0 or (dur is not None and t_s > dur):
                    raise HilnavError(f"seek t_s={t_s}: must be within 0 .. {dur} s of the recording")
                s.seek(t_s)
            elif cmd == "faults":
                s.set_faults(faults or [])
                shown = [_jsonable(f) for f in faults or []]
                with self._lock:
                    self._faults[sid] = shown
                self.store.add_event("session", sid, "faults_set", detail={"faults": shown})
            else:  # returns once the process acknowledged it: the snapshot shows its effect
                getattr(s, cmd)()
        except CommandError as exc:
            raise StateError(f"session {sid!r}: {exc}") from None
        self._record_status(sid, s, force=True)
        return self.get_session(sid)

    def delete_session(self, sid: str) -> None:
        self._session_row(sid)
        with self._lock:
            s = self.live.pop(sid, None)
            self._recording_of.pop(sid, None)
            self._faults.pop(sid, None)
        if s is not None:
            try:
                s.close()
            finally:
                self._record_status(sid, s, force=True)
        with self._lock:
            self.latest.pop(sid, None)  # a released session's counters leave /metrics too
            self._cmd_locks.pop(sid, None)
        self.store.add_event("session", sid, "deleted")
        self.store.delete_session(sid)
        shutil.rmtree(self.runs / sid, ignore_errors=True)

    def events(
        self, owner: str, oid: str, after: int = 0, limit: int = 1000, newest: bool = False
    ) -> list[dict]:
        if owner == "session":
            self._session_row(oid)
        elif self.store.job(oid) is None:
            raise LookupError(f"job {oid!r} not found; GET /jobs lists them")
        return self.store.events(owner, oid, after, limit, newest=newest)

    # ------------------------------------------------------------------ status plumbing
    def _on_event(self, sid: str, e: dict) -> None:
        detail = e.get("detail")
        seq = self.store.add_event("session", sid, str(e.get("kind", "event")), t_ns=e.get("t_ns"),
                                   recording_s=e.get("recording_s"), output=e.get("output"),
                                   detail=detail if isinstance(detail, dict) else {"message": detail})
        self.broadcast.publish({"type": "event", "session": sid, "seq": seq, **_jsonable(e)})

    def _job_changed(self, job: dict) -> None:
        self.broadcast.publish({"type": "job", "job": job})

    def _record_status(self, sid: str, s: Any, *, force: bool = False) -> dict | None:
        try:
            st = _jsonable(s.status())
        except Exception as exc:  # a session whose process died: its last snapshot stays
            st = {**self.latest.get(sid, {}), "errors": [*self.latest.get(sid, {}).get("errors", []),
                                                        f"status unavailable: {exc}"]}
        with self._lock:
            prev = self.latest.get(sid, {}).get("state")
            self.latest[sid] = st
        now = time.monotonic()
        if force or st.get("state") != prev or now - self._stored_at.get(sid, 0.0) >= STORE_PERIOD_S:
            self.store.update_session(sid, state=st.get("state"), status=st)
            self._stored_at[sid] = now
        self.broadcast.publish({"type": "status", "session": sid, "status": st})
        return st

    def _poll(self) -> None:
        while not self._stop.wait(STATUS_PERIOD_S):
            with self._lock:
                live = list(self.live.items())
            for sid, s in live:
                with contextlib.suppress(Exception):
                    self._record_status(sid, s)
                if getattr(s, "released", False):
                    self._retire(sid, s)

    def _retire(self, sid: str, s: Any) -> None:
        """A session that ended with on_end="release": its process and ports are gone; it leaves
        the live set (status, events and counters stay: store, /sessions, /metrics until DELETE)."""
        with self._lock:
            if self.live.get(sid) is not s:
                return
            del self.live[sid]
            self._recording_of.pop(sid, None)
            self._cmd_locks.pop(sid, None)
        with contextlib.suppress(Exception):
            s.close()
        self._record_status(sid, s, force=True)
        shutil.rmtree(self.runs / sid, ignore_errors=True)


def scan_recording(path: Path) -> dict[str, Any]:
    """Per-source counts, bytes and time span of a recording, read block by block (CRC-checked)."""
    from daq.recording_reader import RecordingReader

    r = RecordingReader(path)
    acc: dict[str, dict[str, Any]] = {
        n: {"kind": src.kind, "settings": src.settings, "blocks": 0, "count": 0, "data_bytes": 0,
            "first_ns": None, "last_ns": None}
        for n, src in r.sources.items()
    }
    for blk in r.iter_blocks():
        a = acc[blk.source]
        t = blk.t_ns
        if t.size == 0:
            continue
        a["blocks"] += 1
        a["count"] += int(t.size)
        a["data_bytes"] += int(blk.arrays["data"].size) if blk.block == "bytes" else int(t.size) * 8
        a["first_ns"] = int(t[0]) if a["first_ns"] is None else min(a["first_ns"], int(t[0]))
        a["last_ns"] = int(t[-1]) if a["last_ns"] is None else max(a["last_ns"], int(t[-1]))
    sources = {}
    for n, a in acc.items():
        span = (a["last_ns"] - a["first_ns"]) / 1e9 if a["first_ns"] is not None else 0.0
        count = a.pop("count")
        what = "frames" if a["kind"] == "can" else "pieces"
        sources[n] = {**a, what: count, "duration_s": span,
                      f"{what}_per_s": (count - 1) / span if span > 0 and count > 1 else None}
    return {
        "duration_s": max((s["duration_s"] for s in sources.values()), default=0.0),
        "sources": sources,
        "metadata": r.metadata.get("recording", {}),
    }


def _jsonable(obj: Any) -> Any:
    """pydantic models, paths and numpy scalars as plain JSON types."""
    if hasattr(obj, "model_dump"):
        return obj.model_dump(mode="json")
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "item") and callable(obj.item):
        return obj.item()
    return obj
