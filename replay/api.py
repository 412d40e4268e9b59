"""The replay daemon's HTTP control API (FastAPI; OpenAPI at ``/docs`` and ``/openapi.json``).

Every handler is a thin call into :class:`replay.daemon.Daemon`. Errors are mapped once, here:
pydantic validation → 422, :class:`~nav.exceptions.HilnavError` (a bad recording, a session
config that does not fit) → 400, unknown ids and names → 404, a command the current state does
not allow and name clashes → 409, an upload over the limit → 413, a missing or wrong token → 401.
Each body is ``{"detail": "<what was wrong and how to fix it>"}`` (validation errors add
``errors``: the list pydantic gave). Blocking handlers are plain ``def`` (run in the thread pool)
so the event loop only moves bytes.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import secrets
from pathlib import Path
from typing import Annotated, Any, Literal

import pydantic
from fastapi import Body, FastAPI, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse, Response
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from sse_starlette.sse import EventSourceResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from nav.exceptions import HilnavError
from nav.version import __version__
from replay.api_metrics import registry_for
from replay.config import FaultSpec, OutputSpec, SessionConfig
from replay.daemon import DEFAULT_ON_END, Daemon, StateError
from replay.jobs import IdentifyJob, RenderJob
from replay.security import RecordingName, host_ok, token_ok

log = logging.getLogger("hilnav.replay.api")
STATIC = Path(__file__).with_name("static")
TOKEN_COOKIE = "hilnav_replay_token"
UPLOAD_CHUNK = 1 << 20


#: a session request: SessionConfig's fields (kept in step with it), the recording by its name in
#: the data directory instead of a path, no run_dir (the daemon makes one per session), autostart
SessionRequest = pydantic.create_model(
    "SessionRequest",
    __config__=pydantic.ConfigDict(extra="forbid"),
    __doc__="A session: which recording, which ports, which source goes where, how to pace it.",
    recording=(RecordingName,
               pydantic.Field(description="recording name in the data directory (GET /recordings)")),
    autostart=(bool, pydantic.Field(False, description="start at once (else POST .../start)")),
    **{k: (f.annotation, f) for k, f in SessionConfig.model_fields.items()
       if k not in ("recording", "run_dir", "on_end")},
    on_end=(Literal["release", "hold"], pydantic.Field(
        DEFAULT_ON_END, description="at the end (finished, stopped, failed): release the ports (the "
        "session's process exits, a reader sees the link hang up; status and events stay) or hold them "
        "open and silent until DELETE")),
)


class SeekRequest(pydantic.BaseModel):
    model_config = pydantic.ConfigDict(extra="forbid")
    t_s: float = pydantic.Field(ge=0, description="recording time to continue from, s")


class FaultsRequest(pydantic.BaseModel):
    model_config = pydantic.ConfigDict(extra="forbid")
    faults: list[FaultSpec] = pydantic.Field(description="the complete live fault set (replaces the old one)")


JobBody = Annotated[RenderJob | IdentifyJob, pydantic.Field(discriminator="kind")]


class ErrorBody(pydantic.BaseModel):
    """Every error response: what was wrong and how to fix it."""
    detail: str = pydantic.Field(description="what was wrong and how to fix it")
    errors: list[dict[str, Any]] | None = pydantic.Field(
        None, description="validation errors (422 only): the field path, message and type of each")


_WHY = {
    400: "the request is well-formed but cannot be carried out (a bad recording, a session that "
         "does not fit, a seek outside the recording)",
    401: "missing or wrong bearer token (a daemon with a token)",
    403: "a cross-site request (an Origin naming another site)",
    404: "no such recording, session or job",
    409: "the current state does not allow it, or the name is taken",
    413: "the upload is over the daemon's limit",
    421: "a Host header that is not a loopback name (a daemon without a token)",
    422: "the request does not match the schema (the message names each field)",
}
#: responses any operation can give (the guard and the token check run before every handler)
COMMON_ERRORS = (401, 403, 421, 422)


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The documented error responses of an operation: ``codes`` and the common ones."""
    return {c: {"model": ErrorBody, "description": _WHY[c]} for c in sorted({*codes, *COMMON_ERRORS})}


def _loc(loc: tuple | list) -> str:
    return ".".join(str(p) for p in loc) or "request"


def _error_text(e: dict) -> str:
    """One validation error as what to fix."""
    kind = e.get("type", "")
    ctx = e.get("ctx") or {}
    msg = str(e.get("msg", "invalid")).removeprefix("Value error, ")
    if kind == "missing":
        return "required field missing"
    if kind == "extra_forbidden":
        return "unknown field; remove it"
    if kind == "union_tag_not_found":
        return f"a {ctx.get('discriminator', 'kind')} field is required, telling which request this is"
    if kind == "union_tag_invalid":
        return f"{ctx.get('discriminator', 'kind')} must be one of {ctx.get('expected_tags', '?')}"
    if kind in ("model_attributes_type", "dict_type", "model_type"):
        return "must be a JSON object"
    return msg


def _validation_message(errors: list[dict]) -> str:
    parts = []
    for e in errors[:8]:
        loc = tuple(e.get("loc", ()))
        if loc == ("body",) and (isinstance(e.get("input"), (bytes, str)) or e.get("type") == "missing"):
            return ("invalid request: the body must be a JSON object sent with 'Content-Type: "
                    "application/json' — see /docs for the schema")
        got = e.get("input")
        shown = "" if e.get("type") == "missing" else f" (got {json.dumps(got, default=str)[:60]})"
        parts.append(f"{_loc(loc)}: {_error_text(e)}{shown}")
    more = f"; and {len(errors) - 8} more" if len(errors) > 8 else ""
    return "invalid request: " + "; ".join(parts) + more + " — see /docs for the schema"


def _check_targets(daemon: Daemon, outputs: list[OutputSpec]) -> None:
    """A pty link never replaces a file that is not a link, nor lands among the recordings."""
    for o in outputs:
        if o.kind in ("pty", "slcan-pty") and o.target:
            p = Path(o.target)
            if not p.is_absolute():
                raise HilnavError(f"output {o.name!r}: target {o.target!r} must be an absolute path "
                                  "(or leave it out for <run dir>/<name>)")
            if not p.parent.is_dir():
                raise HilnavError(f"output {o.name!r}: target {o.target!r}: folder {str(p.parent)!r} "
                                  "does not exist; the daemon makes links, not folders — create it first")
            if p.exists() and not p.is_symlink():
                raise HilnavError(f"output {o.name!r}: target {o.target!r} exists and is not a symlink; "
                                  "the daemon only replaces its own links — pick a free path")
            with contextlib.suppress(OSError):
                if p.parent.resolve() == daemon.recordings:
                    raise HilnavError(f"output {o.name!r}: target {o.target!r} is in the recordings "
                                      "folder; put port links elsewhere")


def create_app(daemon: Daemon, *, token: str | None = None) -> FastAPI:
    """The FastAPI application serving ``daemon``; with ``token`` every request must carry it."""
    app = FastAPIOffline(  # /docs and /redoc with their files served here: no CDN, works offline
        title="hilnav replay daemon",
        version=__version__,
        description="Real-time replay of hilnav recordings over serial and CAN: recordings, sessions, "
        "jobs, metrics and live status. Every error body is {\"detail\": \"what to fix\"}.",
    )
    app.state.daemon = daemon
    registry = registry_for(daemon)

    # ------------------------------------------------------------------ errors
    def err(status: int, msg: str, **extra: Any) -> JSONResponse:
        return JSONResponse({"detail": msg, **extra}, status_code=status)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [{k: v for k, v in e.items() if k in ("loc", "msg", "type")} for e in exc.errors()]
        return err(422, _validation_message(list(exc.errors())),
                   errors=json.loads(json.dumps(errors, default=str)))

    @app.exception_handler(pydantic.ValidationError)
    async def _pydantic(request: Request, exc: pydantic.ValidationError) -> JSONResponse:
        return err(422, _validation_message(list(exc.errors())))

    @app.exception_handler(HilnavError)
    async def _hilnav(request: Request, exc: HilnavError) -> JSONResponse:
        return err(400, str(exc))

    @app.exception_handler(LookupError)
    async def _lookup(request: Request, exc: LookupError) -> JSONResponse:
        return err(404, str(exc.args[0]) if exc.args else "not found")

    @app.exception_handler(StateError)
    async def _state(request: Request, exc: StateError) -> JSONResponse:
        return err(409, str(exc))

    @app.exception_handler(FileExistsError)
    async def _exists(request: Request, exc: FileExistsError) -> JSONResponse:
        return err(409, str(exc))

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        msg = exc.detail
        if exc.status_code == 404 and msg == "Not Found":
            msg = f"no such endpoint {request.method} {request.url.path}; the API is listed at /docs"
        elif exc.status_code == 405:
            msg = f"{request.method} is not allowed on {request.url.path}; the API is listed at /docs"
        return JSONResponse({"detail": str(msg)}, status_code=exc.status_code, headers=exc.headers)

    @app.exception_handler(Exception)
    async def _bug(request: Request, exc: Exception) -> JSONResponse:  # a bug: say so, never hide it
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return err(500, f"internal error ({type(exc).__name__}: {exc}); "
                        "this is a hilnav bug, please report it")

    # ------------------------------------------------------------------ host/origin, token
    @app.middleware("http")
    async def _guard(request: Request, call_next: Any) -> Response:
        """Without a token the API is for this machine only: a Host or Origin naming another
        machine (DNS rebinding, another site's page in the operator's browser) is refused."""
        if not token:
            host = request.headers.get("host", "")
            origin = request.headers.get("origin")
            if not host_ok(host):
                return JSONResponse({"detail": f"Host {host!r} is not a loopback name; without a token the "
                                               "daemon answers only to localhost/127.0.0.1/[::1]"},
                                    status_code=421)
            if origin is not None and not host_ok(origin.split("://", 1)[-1]):  # "null" too
                return JSONResponse({"detail": f"cross-site request from {origin!r} refused; use the "
                                               "daemon's own page or a client that is not a browser"},
                                    status_code=403)
        return await call_next(request)

    if token:
        @app.middleware("http")
        async def _auth(request: Request, call_next: Any) -> Response:
            q = request.query_params.get("token")
            ok = token_ok(token, request.headers.get("authorization"), q) or token_ok(
                token, None, request.cookies.get(TOKEN_COOKIE))
            if not ok:
                return JSONResponse(
                    {"detail": "missing or wrong bearer token: send 'Authorization: Bearer <token>' "
                               "(the daemon's $HILNAV_REPLAY_TOKEN or --token-file)"},
                    status_code=401, headers={"WWW-Authenticate": "Bearer"})
            response = await call_next(request)
            if q is not None:  # the page's first load: later same-site requests carry the cookie
                response.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="strict")
            return response

    # ------------------------------------------------------------------ health, metrics
    @app.get("/health", tags=["daemon"], responses=errors())
    def health() -> dict:
        """Liveness and a few counts."""
        with daemon._lock:
            live = len(daemon.live)
        return {"status": "ok", "version": __version__, "data_dir": str(daemon.data_dir),
                "uptime_s": round(__import__("time").time() - daemon.started_at, 3),
                "live_sessions": live, "auth": bool(token), "upload_limit_bytes": daemon.upload_limit}

    @app.get("/metrics", tags=["daemon"], response_class=PlainTextResponse, responses=errors())
    def metrics() -> Response:
        """Sessions, outputs and jobs in the Prometheus text format."""
        return Response(generate_latest(registry), media_type=CONTENT_TYPE_LATEST)

    # ------------------------------------------------------------------ recordings
    @app.get("/recordings", tags=["recordings"], responses=errors())
    def list_recordings() -> list[dict]:
        """Recordings in the data directory with their `hilnav log info` summaries."""
        return daemon.list_recordings()

    @app.get("/recordings/{name}", tags=["recordings"], responses=errors(400, 404))
    def show_recording(name: RecordingName, decode: bool = Query(
            False, description="add the full `hilnav log info` report with the codecs (reads the whole file)")
                       ) -> dict:
        """One recording's summary; with decode, the full `hilnav log info` report under `info`."""
        return daemon.recording_summary(name, decode=decode)

    @app.put("/recordings/{name}", tags=["recordings"], status_code=201, responses=errors(400, 409, 413),
             openapi_extra={
        "requestBody": {"required": True, "content": {"application/octet-stream": {
            "schema": {"type": "string", "format": "binary"}}}}})
    async def upload_recording(name: RecordingName, request: Request,
                               overwrite: bool = Query(False, description="replace an existing recording"),
                               ) -> JSONResponse:
        """Upload a recording as the raw request body (`curl -T rec.mcap URL/recordings/rec.mcap`).

        Size-limited; validated as a finished hilnav recording with sources before it is accepted.
        """
        dest = daemon.recording_path(name)
        if dest.exists() and not overwrite:
            raise FileExistsError(f"recording {name!r} exists; DELETE it first or add ?overwrite=true")
        limit = daemon.upload_limit
        cl = request.headers.get("content-length")
        if cl is not None and cl.isdigit() and int(cl) > limit:
            return err(413, f"upload of {int(cl)} bytes is over the limit of {limit} bytes "
                            "(the daemon's --upload-limit-mb)")
        tmp = daemon.recordings / f".upload-{secrets.token_hex(6)}.part"
        size = 0
        try:
            with open(tmp, "wb") as f:
                async for chunk in request.stream():
                    size += len(chunk)
                    if size > limit:
                        return err(413, f"upload is over the limit of {limit} bytes "
                                        "(the daemon's --upload-limit-mb); nothing was stored")
                    f.write(chunk)
            if size == 0:
                return err(400, f"upload {name!r} is empty: send the recording file as the request body")
            await asyncio.to_thread(daemon.validate_upload, tmp, name)
            os.replace(tmp, dest)
        finally:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        summary = await asyncio.to_thread(daemon.recording_summary, name)
        return JSONResponse(summary, status_code=201)

    @app.delete("/recordings/{name}", tags=["recordings"], status_code=204, responses=errors(404, 409))
    def delete_recording(name: RecordingName) -> Response:
        """Delete a recording (refused while a live session plays it)."""
        daemon.delete_recording(name)
        return Response(status_code=204)

    # ------------------------------------------------------------------ sessions
    @app.post("/sessions", tags=["sessions"], status_code=201, responses=errors(400, 404))
    def create_session(req: SessionRequest) -> dict:  # type: ignore[valid-type]
        """Create a session: validates the mapping and line/bus loads, creates the ports (not started)."""
        _check_targets(daemon, req.outputs)  # type: ignore[attr-defined]
        return daemon.create_session(req.model_dump(mode="json", exclude_unset=True))  # type: ignore[attr-defined]

    @app.get("/sessions", tags=["sessions"], responses=errors())
    def list_sessions() -> list[dict]:
        """Sessions, newest first, live ones with their current status; history survives restarts."""
        return daemon.list_sessions()

    @app.get("/sessions/{sid}", tags=["sessions"], responses=errors(404))
    def show_session(sid: str) -> dict:
        """State, position; per output frames, bytes, unsent, late, send-time error p50/p99/max, faults;
        errors."""
        return daemon.get_session(sid)

    def _cmd(name: str, doc: str) -> None:
        def handler(sid: str) -> dict:
            return daemon.command(sid, name)

        handler.__doc__ = doc
        handler.__name__ = f"{name}_session"
        app.post(f"/sessions/{{sid}}/{name}", tags=["sessions"], responses=errors(404, 409))(handler)

    _cmd("start", "Start sending (from the session's start_s).")
    _cmd("pause", "Pause: the outputs stay open, nothing is sent.")
    _cmd("resume", "Resume a paused session where it paused.")
    _cmd("stop", "Stop for good; the ports are then released (on_end=release) or kept until DELETE (hold).")

    @app.post("/sessions/{sid}/seek", tags=["sessions"], responses=errors(400, 404, 409))
    def seek_session(sid: str, req: SeekRequest) -> dict:
        """Continue from recording time t_s."""
        return daemon.command(sid, "seek", t_s=req.t_s)

    @app.put("/sessions/{sid}/faults", tags=["sessions"], responses=errors(400, 404, 409))
    def set_faults(sid: str, req: FaultsRequest) -> dict:
        """Replace the session's live fault set (the page's fault toggles)."""
        return daemon.command(sid, "faults", faults=req.faults)

    @app.delete("/sessions/{sid}", tags=["sessions"], status_code=204, responses=errors(404))
    def delete_session(sid: str) -> Response:
        """Stop a session, remove its ports and hide it from lists (its events stay in the history)."""
        daemon.delete_session(sid)
        return Response(status_code=204)

    @app.get("/sessions/{sid}/events", tags=["sessions"], responses=errors(404))
    def session_events(sid: str, after: int = Query(0, ge=0, description="only events after this seq"),
                       limit: int = Query(1000, ge=1, le=10_000),
                       newest: bool = Query(False, description="the newest `limit` events, not the first"),
                       ) -> list[dict]:
        """The session's event log (state changes, faults injected, errors, readers), oldest first."""
        return daemon.events("session", sid, after, limit, newest)

    # ------------------------------------------------------------------ jobs
    @app.post("/jobs", tags=["jobs"], status_code=202, responses=errors(400, 404, 409))
    def submit_job(req: Annotated[JobBody, Body()]) -> dict:
        """Render a built-in scene into a recording, or identify a recording, in a worker process."""
        return daemon.jobs.submit(req)

    @app.get("/jobs", tags=["jobs"], responses=errors())
    def list_jobs() -> list[dict]:
        return daemon.store.jobs()

    @app.get("/jobs/{jid}", tags=["jobs"], responses=errors(404))
    def show_job(jid: str) -> dict:
        """State, progress (0..1), last progress line, result or error."""
        job = daemon.store.job(jid)
        if job is None:
            raise LookupError(f"job {jid!r} not found; GET /jobs lists them")
        return job

    @app.post("/jobs/{jid}/cancel", tags=["jobs"], responses=errors(404, 409))
    def cancel_job(jid: str) -> dict:
        try:
            return daemon.jobs.cancel(jid)
        except RuntimeError as exc:
            raise StateError(str(exc)) from None

    @app.get("/jobs/{jid}/events", tags=["jobs"], responses=errors(404))
    def job_events(jid: str) -> list[dict]:
        return daemon.events("job", jid)

    # ------------------------------------------------------------------ live status (SSE)
    @app.get("/events", tags=["daemon"], responses=errors(404))
    async def events(request: Request, session: str | None = Query(None, description="only this session")
                     ) -> EventSourceResponse:
        """Server-sent events: `status` snapshots of live sessions (a few per second), `event`
        (session event-log entries) and `job` (job changes). Starts with the current snapshots."""
        if session is not None:
            await asyncio.to_thread(daemon._session_row, session)
        sub = daemon.broadcast.subscribe()

        async def gen():
            try:
                with daemon._lock:
                    first = [(sid, st) for sid, st in daemon.latest.items() if session in (None, sid)]
                for sid, st in first:
                    yield {"event": "status", "data": json.dumps({"type": "status", "session": sid,
                                                                  "status": st}, default=str)}
                q = sub[1]
                while True:
                    msg = await q.get()
                    if session is not None and msg.get("session") != session:
                        continue
                    yield {"event": msg["type"], "data": json.dumps(msg, default=str)}
            finally:
                daemon.broadcast.unsubscribe(sub)

        return EventSourceResponse(gen(), ping=10)

    # ------------------------------------------------------------------ the page
    @app.get("/", include_in_schema=False)
    def page() -> FileResponse:
        return FileResponse(STATIC / "index.html", media_type="text/html")

    if STATIC.is_dir():
        app.mount("/static", StaticFiles(directory=STATIC), name="static")
    return app
