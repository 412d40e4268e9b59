"""A replay session: the controller handle of one scheduler process.

:class:`Session` validates the request (:func:`validate`), starts the session's own process (a
fresh interpreter running :func:`replay.scheduler.main`, joined by a socket pair), which creates
the ports at once so readers can attach before :meth:`Session.start`; commands go over the socket,
status snapshots come back a few times a second and after every command, and each event-log
entry is handed to ``on_event`` (from the controller's reader thread) as
``{"t_ns", "recording_s", "kind", "output", "detail"}``.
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
    "FaultSpec",
    "OutputSpec",
    "ReplayConfigError",
    "Session",
    "SessionConfig",
    "config_error",
    "validate",
]

FINAL_STATES = ("finished", "stopped", "error")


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
        self._seq = 0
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
        self._command(("status",))

    # ------------------------------------------------------------------ plumbing
    def _alive(self) -> bool:
        return self._proc.poll() is None

    def _kill(self) -> None:
        with contextlib.suppress(Exception):
            self._proc.kill()
            self._proc.wait(5)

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
                    self._seq += 1
                    self._cv.notify_all()
            elif kind == "event":
                self.events.append(msg[1])
                if len(self.events) > 10_000:
                    del self.events[:1000]
                if self.on_event is not None:
                    with contextlib.suppress(Exception):
                        self.on_event(msg[1])
            elif kind == "closed":
                break
        with self._cv:
            if self._status.get("state") not in FINAL_STATES:
                self._status = {**self._status, "state": "stopped"}
            self._closed = True
            self._seq += 1
            self._cv.notify_all()

    def _command(self, msg: tuple, wait_s: float = 5.0) -> dict[str, Any]:
        with self._cv:
            seq = self._seq
        if self._closed:
            return self.status()
        with self._lock:
            try:
                self._conn.send(msg)
            except (BrokenPipeError, OSError):
                return self.status()
        t_end = time.monotonic() + wait_s
        with self._cv:
            while self._seq == seq and not self._closed:
                left = t_end - time.monotonic()
                if left <= 0:
                    break
                self._cv.wait(left)
            return dict(self._status)

    # ------------------------------------------------------------------ the interface
    def start(self) -> None:
        self._command(("start",))

    def pause(self) -> None:
        self._command(("pause",))

    def resume(self) -> None:
        self._command(("resume",))

    def stop(self) -> None:
        self._command(("stop",))

    def seek(self, t_s: float) -> None:
        if not (t_s >= 0):
            raise ReplayConfigError(f"seek: time {t_s!r} must be a recording time ≥ 0 s")
        self._command(("seek", float(t_s)))

    def set_faults(self, faults: list[FaultSpec]) -> None:
        """Replace the live fault set (validated against the outputs first)."""
        names = {o.name for o in self.config.outputs}
        for f in faults:
            if f.output not in names:
                raise ReplayConfigError(
                    f"fault {f.kind} names output {f.output!r}; outputs are {', '.join(sorted(names))}"
                )
        validate(self.config.model_copy(update={"faults": list(faults)}))
        self.config = self.config.model_copy(update={"faults": list(faults)})
        self._command(("faults", [f.model_dump(mode="json") for f in faults]))

    def status(self, fresh: bool = False) -> dict[str, Any]:
        """The latest snapshot (``fresh``: ask the process for a new one first)."""
        if fresh and not self._closed:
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
