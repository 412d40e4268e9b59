"""Shared parts of the replay API and page tests (no tests here): a real uvicorn server on 127.0.0.1
in a thread, and small real recordings rendered by the CLI."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import uvicorn

REPO = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def serve_app(app: object) -> Iterator[str]:
    """Run ``app`` on the real uvicorn server at 127.0.0.1:<free port>; yield its base URL."""
    config = uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning", lifespan="off")
    server = uvicorn.Server(config)
    t = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    t.start()
    t0 = time.monotonic()
    while not server.started:
        if time.monotonic() - t0 > 10 or not t.is_alive():
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.02)
    port = server.servers[0].sockets[0].getsockname()[1]
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        t.join(10)


@contextlib.contextmanager
def daemon_server(data_dir: Path, token: str | None = None, **kw: object) -> Iterator[tuple[object, str]]:
    from replay.api import create_app
    from replay.daemon import Daemon

    d = Daemon(data_dir, **kw)  # type: ignore[arg-type]
    try:
        with serve_app(create_app(d, token=token)) as url:
            yield d, url
    finally:
        d.close()


def render(scene: str | Path, out: Path, duration_s: float) -> Path:
    """A real recording, rendered by `hilnav sim render` in a subprocess (as the jobs do)."""
    subprocess.run([sys.executable, "-m", "hilnav", "sim", "render", str(scene), "-o", str(out),
                    "--duration", str(duration_s), "--quiet"], check=True, capture_output=True, cwd=REPO)
    return out


def render_with_can(tmp: Path, duration_s: float = 6.0) -> Path:
    """The built-in Cessna pattern with a CAN output added (IMU serial + CAN + NMEA + UBX)."""
    scene = tmp / "cessna-can.toml"
    scene.write_text((REPO / "sim/data/scenes/cessna-pattern.toml").read_text() + "\n[outputs.imu_can]\n")
    return render(scene, tmp / "cessna-can.mcap", duration_s)


def wait_for(pred, timeout: float = 20.0, every: float = 0.1):
    t0 = time.monotonic()
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"condition not met within {timeout} s")
        time.sleep(every)


class SSEReader(threading.Thread):
    """Reads a server-sent-event stream with httpx in a thread: the data of each ``event`` kind
    message, until ``stop(data)`` is true. ``ready`` is set once the response headers arrived."""

    def __init__(self, url: str, event: str, stop, params: dict | None = None) -> None:
        super().__init__(daemon=True)
        self.url, self.event, self.stop, self.params = url, event, stop, params
        self.got: list[dict] = []
        self.content_type = ""
        self.ready = threading.Event()

    def run(self) -> None:
        with httpx.stream("GET", self.url, params=self.params, timeout=30) as r:
            self.content_type = r.headers["content-type"]
            self.ready.set()
            event = None
            for line in r.iter_lines():
                if line.startswith("event:"):
                    event = line.split(":", 1)[1].strip()
                elif line.startswith("data:") and event == self.event:
                    msg = json.loads(line.split(":", 1)[1])
                    self.got.append(msg)
                    if self.stop(msg):
                        return


def client(url: str, token: str | None = None) -> httpx.Client:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    return httpx.Client(base_url=url, headers=headers, timeout=30)
