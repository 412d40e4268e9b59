"""Background jobs of the daemon: render a scene or identify a recording, in a worker process.

`replay` never imports `sim` or `identify`: a job runs the hilnav command line in a subprocess
(``python -m hilnav sim render …``, ``python -m hilnav identify run …``). Its standard error is a
pseudo-terminal, so the command draws its progress bar as on a terminal; the runner parses
``done/total`` (or ``NN %``) from it as the job's progress and keeps the last line as its
message. Jobs run one at a time (``max_workers``) in submission order; state goes
``queued → running → succeeded | failed | cancelled`` and every change is written to the store.

A kind is a :class:`JobKind`: a pydantic request model and a function that turns a request into
the command line and the files it will produce. Adding a kind is one entry in :data:`KINDS`.
"""

from __future__ import annotations

import contextlib
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import pydantic

from replay.security import RecordingName, resolve_in
from replay.store import Store

PROGRESS_RE = re.compile(rb"(\d+)\s*/\s*(\d+)\s+\w+|(\d+(?:\.\d+)?)\s*%")
SCENE_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
TAIL_BYTES = 4000


class RenderJob(pydantic.BaseModel):
    """Render a built-in scene into the data directory's recordings."""

    model_config = pydantic.ConfigDict(extra="forbid")
    kind: Literal["render"] = "render"
    scene: str = pydantic.Field(description="built-in scene name (`hilnav sim scenes`), e.g. cessna-pattern")
    out: RecordingName = pydantic.Field(description="recording name to create, e.g. pattern.mcap")
    seed: int | None = pydantic.Field(None, ge=0, le=2**63 - 1)
    duration_s: float | None = pydantic.Field(None, gt=0, le=36_000)
    overwrite: bool = False

    @pydantic.field_validator("scene")
    @classmethod
    def _scene(cls, v: str) -> str:
        if not SCENE_RE.fullmatch(v):
            raise ValueError("scene must be a built-in scene name (letters, digits, '-', '_'); "
                             "see `hilnav sim scenes`")
        return v


class IdentifyJob(pydantic.BaseModel):
    """Identify the sensor-error statistics of a recording (``hilnav identify run``)."""

    model_config = pydantic.ConfigDict(extra="forbid")
    kind: Literal["identify"] = "identify"
    recording: RecordingName = pydantic.Field(description="recording name in the data directory")


JobRequest = RenderJob | IdentifyJob


@dataclass
class Plan:
    argv: list[str]
    outputs: dict[str, Path]  # name -> path the command writes (removed if the job fails)
    result: dict[str, Any]


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "hilnav", *args]


def _plan_render(req: RenderJob, recordings: Path, work: Path, jid: str) -> Plan:
    out = resolve_in(recordings, req.out)
    if out.exists() and not req.overwrite:
        raise FileExistsError(f"recording {req.out!r} exists; delete it first or set overwrite: true")
    argv = _cli("sim", "render", req.scene, "-o", str(out))
    if req.seed is not None:
        argv += ["--seed", str(req.seed)]
    if req.duration_s is not None:
        argv += ["--duration", repr(float(req.duration_s))]
    return Plan(argv, {}, {"recording": req.out})  # render writes OUT.part and renames: nothing half-done


def _plan_identify(req: IdentifyJob, recordings: Path, work: Path, jid: str) -> Plan:
    rec = resolve_in(recordings, req.recording)
    if not rec.is_file():
        raise LookupError(f"recording {req.recording!r} not found; GET /recordings lists them")
    out = work / f"{jid}-identified.toml"
    return Plan(_cli("identify", "run", str(rec), "-o", str(out)), {"model": out},
                {"recording": req.recording, "model": str(out)})


@dataclass
class JobKind:
    model: type[pydantic.BaseModel]
    plan: Callable[[Any, Path, Path, str], Plan]


KINDS: dict[str, JobKind] = {
    "render": JobKind(RenderJob, _plan_render),
    "identify": JobKind(IdentifyJob, _plan_identify),
}


def explain_failure(argv: list[str], rc: int, tail: str) -> str:
    """One line for a failed command: the CLI's own error line, or what is missing."""
    lines = [ln.strip() for ln in tail.replace("\r", "\n").splitlines() if ln.strip()]
    cmd = " ".join(["hilnav", *argv[3:5]])
    m = re.search(r"invalid choice: '([^']+)'", tail)
    if m:
        return (f"`{cmd}`: this hilnav has no `{m.group(1)}` command (not installed in this build); "
                "install a hilnav that has it")
    errs = [ln for ln in lines if "error" in ln.lower()]
    last = errs[-1] if errs else (lines[-1] if lines else "no output")
    if rc < 0:
        return f"`{cmd}` was killed by signal {-rc}: {last}"
    return f"`{cmd}` exited {rc}: {last}"


class JobRunner:
    """Runs submitted jobs in worker subprocesses, one at a time, recording them in ``store``."""

    def __init__(self, store: Store, recordings: Path, work: Path,
                 on_change: Callable[[dict], None] | None = None, max_workers: int = 1) -> None:
        self.store, self.recordings, self.work = store, recordings, work
        self.on_change = on_change
        self._q: queue.Queue[tuple[str, Plan] | None] = queue.Queue()
        self._procs: dict[str, subprocess.Popen] = {}
        self._cancelled: set[str] = set()
        self._lock = threading.Lock()
        self._threads = [threading.Thread(target=self._worker, name=f"job-worker-{i}", daemon=True)
                         for i in range(max_workers)]
        for t in self._threads:
            t.start()

    # ------------------------------------------------------------------ API
    def submit(self, req: pydantic.BaseModel) -> dict:
        """Queue a job request (a model of :data:`KINDS`); its plan is checked now (names, files)."""
        kind = KINDS[req.kind]  # type: ignore[attr-defined]
        jid = uuid.uuid4().hex[:12]
        plan = kind.plan(req, self.recordings, self.work, jid)
        return self._enqueue(jid, req.kind, req.model_dump(), plan)  # type: ignore[attr-defined]

    def submit_scene_file(self, scene: Path, out: str, duration_s: float | None = None) -> dict:
        """Render a scene FILE the daemon wrote itself (the API only takes built-in scene names)."""
        dest = resolve_in(self.recordings, out)
        argv = _cli("sim", "render", str(scene), "-o", str(dest))
        if duration_s is not None:
            argv += ["--duration", repr(float(duration_s))]
        req = {"scene_file": str(scene), "out": out, "duration_s": duration_s}
        return self._enqueue(uuid.uuid4().hex[:12], "render", req, Plan(argv, {}, {"recording": out}))

    def _enqueue(self, jid: str, kind: str, request: dict, plan: Plan) -> dict:
        self.store.add_job(jid, kind, request)
        self.store.add_event("job", jid, "state", detail={"state": "queued", "argv": plan.argv[1:]})
        self._q.put((jid, plan))
        self._changed(jid)
        return self.store.job(jid) or {}

    def cancel(self, jid: str) -> dict:
        job = self.store.job(jid)
        if job is None:
            raise LookupError(f"job {jid!r} not found; GET /jobs lists them")
        if job["state"] not in ("queued", "running"):
            raise RuntimeError(f"job {jid!r} is {job['state']}; "
                               "only a queued or running job can be cancelled")
        with self._lock:
            self._cancelled.add(jid)
            proc = self._procs.get(jid)
        if proc is not None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGINT)  # the CLI cleans up its partial output on Ctrl-C
        else:
            self._finish(jid, "cancelled", error="cancelled before it started")
        return self.store.job(jid) or {}

    def close(self, timeout: float = 5.0) -> None:
        with self._lock:
            procs = list(self._procs.items())
            self._cancelled.update(j for j, _ in procs)
        for _, p in procs:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGINT)
        for _ in self._threads:
            self._q.put(None)
        for _, p in procs:
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.kill()

    # ------------------------------------------------------------------ worker
    def _changed(self, jid: str) -> None:
        if self.on_change:
            job = self.store.job(jid)
            if job:
                self.on_change(job)

    def _finish(self, jid: str, state: str, *, error: str | None = None, result: dict | None = None) -> None:
        fields: dict[str, Any] = {"state": state, "error": error}
        if result is not None:
            fields["result"] = result
        if state == "succeeded":
            fields["progress"] = 1.0
        self.store.update_job(jid, **fields)
        self.store.add_event("job", jid, "state", detail={"state": state, "error": error})
        self._changed(jid)

    def _worker(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            jid, plan = item
            with self._lock:
                if jid in self._cancelled:
                    continue
            try:
                self._run(jid, plan)
            except Exception as exc:  # the worker must survive anything one job does
                self._finish(jid, "failed", error=f"job runner: {type(exc).__name__}: {exc}")

    def _run(self, jid: str, plan: Plan) -> None:
        self.work.mkdir(parents=True, exist_ok=True)
        master, slave = os.openpty()
        try:
            proc = subprocess.Popen(plan.argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                    stderr=slave, cwd=self.work, start_new_session=True,
                                    env={**os.environ, "COLUMNS": "100"})
        finally:
            os.close(slave)
        with self._lock:
            self._procs[jid] = proc
        self.store.update_job(jid, state="running", progress=0.0)
        self.store.add_event("job", jid, "state", detail={"state": "running", "pid": proc.pid})
        self._changed(jid)
        out_chunks: list[bytes] = []
        reader = threading.Thread(target=lambda: out_chunks.append(proc.stdout.read()), daemon=True)  # type: ignore[union-attr]
        reader.start()
        tail = b""
        last_progress = -1.0
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:  # EIO: the child closed its side
                chunk = b""
            if not chunk:
                break
            tail = (tail + chunk)[-TAIL_BYTES:]
            prog = self._progress(tail)
            line = tail.replace(b"\r", b"\n").rstrip().rsplit(b"\n", 1)[-1].decode(errors="replace")
            if prog is not None and prog > last_progress + 0.005:
                last_progress = prog
                self.store.update_job(jid, progress=prog, message=line[-300:])
                self.store.add_event("job", jid, "progress", detail={"progress": prog})
                self._changed(jid)
        os.close(master)
        rc = proc.wait()
        reader.join(5)
        stdout = b"".join(out_chunks).decode(errors="replace")
        with self._lock:
            self._procs.pop(jid, None)
            cancelled = jid in self._cancelled
        text = tail.decode(errors="replace") + "\n" + stdout
        if rc == 0 and not cancelled:
            summary = stdout.strip().splitlines()[-1] if stdout.strip() else ""
            self.store.update_job(jid, message=summary[-500:])
            self._finish(jid, "succeeded", result={**plan.result, "output": summary})
            return
        for p in plan.outputs.values():
            with contextlib.suppress(OSError):
                p.unlink()
        if cancelled:
            self._finish(jid, "cancelled", error="cancelled by request")
        else:
            self._finish(jid, "failed", error=explain_failure(plan.argv, rc, text))

    @staticmethod
    def _progress(tail: bytes) -> float | None:
        """The last ``done/total`` or ``NN %`` in the output, as a fraction."""
        last = None
        for m in PROGRESS_RE.finditer(tail):
            last = m
        if last is None:
            return None
        if last.group(3) is not None:
            return min(float(last.group(3)) / 100.0, 1.0)
        done, total = int(last.group(1)), int(last.group(2))
        return min(done / total, 1.0) if total > 0 else None
