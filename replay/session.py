"""A replay session: the controller handle of one scheduler process.

:class:`Session` validates the request (:func:`validate`), starts the session's own process (a
fresh interpreter running :func:`replay.scheduler.main`, joined by a socket pair), which creates
the ports at once so readers can attach before :meth:`Session.start`. Each command goes over the
socket with its own id (``("#", id, command)``); the process answers with the status snapshot it
takes right after handling it, tagged with that id, and the command returns that snapshot (a
periodic snapshot already on its way does not count). Snapshots also come a few times a second,
and each event-log entry is handed to ``on_event`` (from the controller's reader thread) as
``{"t_ns", "recording_s", "kind", "output", "detail"}``.

When the session ends (finished, stopped, error), ``config.on_end`` decides what happens to the
ports: ``"release"`` (default) ends the process, which closes them (a reader sees the link hang up
and the symlink vanish; the last status and the event log stay readable here); ``"hold"`` keeps
them open and silent until :meth:`Session.close`.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from nav.exceptions import HilnavError
from replay.config import (
    FAULT_KINDS,
    FaultSpec,
    OutputSpec,
    ReplayConfigError,
    SessionConfig,
    config_error,
)
from replay.plan import validate

__all__ = [
    "FAULT_KINDS",
    "CommandError",
    "FaultSpec",
    "OutputSpec",
    "ReplayConfigError",
    "Session",
    "SessionConfig",
    "config_error",
    "validate",
]

FINAL_STATES = ("finished", "stopped", "error")
#: how long a command waits for its acknowledgement (start first waits for the recording's first
#: block, up to 10 s on a loaded host)
COMMAND_TIMEOUT_S = 15.0


class CommandError(HilnavError):
    """A command the session's process did not take: it has ended, or did not answer in time."""


class Session:
    """One replay session (see the module docstring). Use as a context manager or call close()."""

    def __init__(
        self,
        config: SessionConfig,
        on_event: Callable[[dict], None] | None = None,
        *,
        send_log: str | None = None,
        ready_timeout_s: float = 60.0,
    ) -> None:
        self.config = config
        self.plan = validate(config)
        self.on_event = on_event
        self.ports: dict[str, str] = {}
        self.devices: dict[str, str] = {}
        self._status: dict[str, Any] = {"state": "ready", "outputs": {}}
        self._next_id = 0  # the last command id sent
        self._acked = 0  # the last command id the process acknowledged
        self._releasing = False
        #: True once the session ended with on_end="release" and its process and ports are gone
        self.released = False
        self._cv = threading.Condition()
        self._lock = threading.Lock()
        self._closed = False
        self.events: list[dict] = []  # the session's event log (also given to on_event)
        # the session's process is a fresh interpreter (python -m replay.scheduler) joined by a
        # socket pair: nothing of the caller (its __main__, threads, event loop) is inherited
        a, b = socket.socketpair()
        parent = Connection(a.detach())
        self._conn = parent
        child_fd = b.detach()
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "replay.scheduler", str(child_fd)],
                pass_fds=(child_fd,),
                stdin=subprocess.DEVNULL,
                close_fds=True,
            )
        finally:
            os.close(child_fd)
        parent.send((config.model_dump(mode="json"), self.plan, send_log))
        if not parent.poll(ready_timeout_s):
            self._kill()
            raise ReplayConfigError(f"replay process did not start within {ready_timeout_s:g} s")
        try:
            msg = parent.recv()
        except EOFError:
            self._kill()
            raise ReplayConfigError("replay process exited while opening its ports") from None
        if msg[0] != "ready":
            self._kill()
            raise ReplayConfigError(f"cannot open the outputs: {msg[1]}")
        self.ports, self.devices = msg[1], msg[2]
        self._reader = threading.Thread(target=self._read_loop, name="replay-session-reader", daemon=True)
        self._reader.start()
        self.status(fresh=True)

    # ------------------------------------------------------------------ plumbing
    def _alive(self) -> bool:
        return self._proc.poll() is None

    def _kill(self) -> None:
        with contextlib.suppress(Exception):
            self._proc.kill()
            self._proc.wait(5)

    def _send(self, msg: tuple) -> bool:
        with self._lock:
            try:
                self._conn.send(msg)
            except (BrokenPipeError, OSError):
                return False
        return True

    def _read_loop(self) -> None:
        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):
                break
            kind = msg[0]
            if kind == "status":
                with self._cv:
                    self._status = msg[1]
                    if len(msg) > 2 and msg[2] is not None:
                        self._acked = max(self._acked, int(msg[2]))
                    self._cv.notify_all()
                if (self.config.on_end == "release" and msg[1].get("state") in FINAL_STATES
                        and not self._releasing):
                    self._releasing = True  # the process closes its ports and exits; status stays
                    self._send(("close",))
            elif kind == "event":
                self._event(msg[1])
            elif kind == "closed":
                break
        with self._cv:
            if self._status.get("state") not in FINAL_STATES:
                self._status = {**self._status, "state": "stopped"}
            self._closed = True
            self._cv.notify_all()
        if self._releasing:
            with contextlib.suppress(subprocess.TimeoutExpired):
                self._proc.wait(10)
            if self._alive():
                self._kill()
            self._event({"t_ns": time.time_ns(), "recording_s": self._status.get("position_s"),
                         "kind": "ports-released", "output": None,
                         "detail": f"session {self._status.get('state')}, on_end=release: ports "
                                   f"{', '.join(self.ports.values())} closed, process ended"})
            self.released = True  # after the event: whoever sees this flag finds the event logged

    def _event(self, e: dict) -> None:
        self.events.append(e)
        if len(self.events) > 10_000:
            del self.events[:1000]
        if self.on_event is not None:
            with contextlib.suppress(Exception):
                self.on_event(e)

    def _command(self, msg: tuple, timeout_s: float | None = None) -> dict[str, Any]:
        """Send a command with its own id; return the snapshot the process sent after handling it
        (not any snapshot that happened to be on its way). CommandError if the process ended first
        or did not answer within ``timeout_s``."""
        what = msg[0]
        if timeout_s is None:
            timeout_s = COMMAND_TIMEOUT_S
        with self._cv:
            if self._closed:
                raise CommandError(f"cannot {what}: the session has ended ({self._status.get('state')}) "
                                   "and its process is gone")
        with self._lock:  # ids leave in the order they were given: an ack covers every earlier id
            self._next_id += 1
            cid = self._next_id
            try:
                self._conn.send(("#", cid, msg))
            except (BrokenPipeError, OSError):
                raise CommandError(f"cannot {what}: the session's process has ended") from None
        t_end = time.monotonic() + timeout_s
        with self._cv:
            while self._acked < cid:
                if self._closed:
                    raise CommandError(f"{what}: the session's process ended before it took the command "
                                       f"(state {self._status.get('state')})")
                left = t_end - time.monotonic()
                if left <= 0:
                    raise CommandError(f"{what}: the session's process did not acknowledge within "
                                       f"{timeout_s:g} s (an overloaded host?); it is "
                                       f"{self._status.get('state')} — check its status and try again")
                self._cv.wait(left)
            st = dict(self._status)
        st["ports"] = dict(self.ports)
        return st

    # ------------------------------------------------------------------ the interface
    def start(self) -> dict[str, Any]:
        """Start sending; returns the status right after the process started."""
        return self._command(("start",))

    def pause(self) -> dict[str, Any]:
        return self._command(("pause",))

    def resume(self) -> dict[str, Any]:
        return self._command(("resume",))

    def stop(self) -> dict[str, Any]:
        return self._command(("stop",))

    def seek(self, t_s: float) -> dict[str, Any]:
        if not (t_s >= 0):
            raise ReplayConfigError(f"seek: time {t_s!r} must be a recording time ≥ 0 s")
        return self._command(("seek", float(t_s)))

    def set_faults(self, faults: list[FaultSpec]) -> dict[str, Any]:
        """Replace the live fault set (validated against the outputs first)."""
        names = {o.name for o in self.config.outputs}
        for f in faults:
            if f.output not in names:
                raise ReplayConfigError(
                    f"fault {f.kind} names output {f.output!r}; outputs are {', '.join(sorted(names))}"
                )
        validate(self.config.model_copy(update={"faults": list(faults)}))
        self.config = self.config.model_copy(update={"faults": list(faults)})
        return self._command(("faults", [f.model_dump(mode="json") for f in faults]))

    def status(self, fresh: bool = False) -> dict[str, Any]:
        """The latest snapshot (``fresh``: ask the process for a new one first; the latest if it
        has ended or does not answer in 2 s)."""
        if fresh and not self._closed:
            with contextlib.suppress(CommandError):
                return self._command(("status",), 2.0)
        with self._cv:
            st = dict(self._status)
        st["ports"] = dict(self.ports)
        return st

    @property
    def state(self) -> str:
        return str(self.status().get("state"))

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the session is finished, stopped or failed; True if it is."""
        t_end = None if timeout is None else time.monotonic() + timeout
        with self._cv:
            while self._status.get("state") not in FINAL_STATES and not self._closed:
                left = None if t_end is None else t_end - time.monotonic()
                if left is not None and left <= 0:
                    return False
                self._cv.wait(0.5 if left is None else min(left, 0.5))
            return True

    def close(self) -> None:
        """Stop, remove the ports, end the process."""
        if self._alive():
            with self._lock, contextlib.suppress(BrokenPipeError, OSError):
                self._conn.send(("close",))
            with contextlib.suppress(subprocess.TimeoutExpired):
                self._proc.wait(10)
        if self._alive():
            self._kill()
        self._reader.join(2)
        with contextlib.suppress(Exception):
            self._conn.close()
        self._closed = True

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            if self._alive():
                self.close()
