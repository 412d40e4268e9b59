"""`hilnav replay serve`: the replay daemon (control API, status page) on uvicorn.

With ``--main-job`` it also does what ``make run`` shows: the built-in Cessna 172P pattern
(rendered on first use into the data directory by a render job, with a CAN output added so the
CAN adapter has traffic) served looping on a pty for the IMU, one for GNSS and a virtual CAN
adapter (slcan on a pty), printing where to connect and the page's URL; it runs until Ctrl-C.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import resource
import socket
import sys
import threading
import time
from pathlib import Path

from nav.exceptions import HilnavError

DEFAULT_PORT = 8470
MAIN_SCENE = "cessna-pattern"
MAIN_RECORDING = "cessna-pattern-can.mcap"


def default_data_dir() -> Path:
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "hilnav" / "replay"


def register_serve(s: argparse._SubParsersAction) -> None:
    sv = s.add_parser(
        "serve", help="run the replay daemon: HTTP control API, status page, sessions, jobs",
        description="The replay daemon. Binds 127.0.0.1 by default; any other --host needs a bearer "
        "token ($HILNAV_REPLAY_TOKEN or --token-file), then required on every request.",
    )
    sv.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    sv.add_argument("--port", type=int, default=DEFAULT_PORT,
                    help=f"TCP port (default {DEFAULT_PORT}; 0: any free port)")
    sv.add_argument("--data-dir", default=None, metavar="DIR",
                    help="recordings, session runs and history "
                    f"(default $HILNAV_REPLAY_DATA or {default_data_dir()})")
    sv.add_argument("--token-file", default=None, metavar="FILE", help="bearer token, first line (mode 600)")
    sv.add_argument("--upload-limit-mb", type=float, default=4096, metavar="MB",
                    help="largest accepted recording upload (default 4096 MB)")
    sv.add_argument("--main-job", action="store_true",
                    help="also serve the built-in Cessna pattern looping on imu/gnss ptys and a virtual "
                    "CAN adapter (rendered on first use)")
    sv.add_argument("--main-job-duration", type=float, default=None, metavar="S",
                    help="render only the first S seconds of the pattern (a quick look; default: all 20 min)")
    sv.add_argument("--log-level", default="warning", choices=("debug", "info", "warning", "error"))
    sv.set_defaults(func=serve)


def realtime_report() -> str:
    """What this machine permits for the best timing (SCHED_FIFO, memory locking, isolated CPUs)."""
    parts = []
    rtprio = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
    root = os.geteuid() == 0
    parts.append("SCHED_FIFO permitted" if root or rtprio > 0 else
                 "SCHED_FIFO not permitted (RLIMIT_RTPRIO 0; see deploy/README.md)")
    memlock = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
    parts.append("memory locking permitted" if root or memlock == resource.RLIM_INFINITY else
                 f"memory locking limited to {memlock // 1024} KiB (LimitMEMLOCK=infinity in the unit)")
    try:
        iso = Path("/sys/devices/system/cpu/isolated").read_text().strip()
    except OSError:
        iso = ""
    parts.append(f"isolated CPUs {iso}" if iso else "no isolated CPUs")
    return "; ".join(parts)


def serve(args: argparse.Namespace) -> int:
    import uvicorn

    from replay.api import create_app
    from replay.daemon import Daemon
    from replay.security import check_bind, load_token

    token = load_token(args.token_file)
    check_bind(args.host, token)
    if not 0 <= args.port <= 65535:
        raise HilnavError(f"--port {args.port}: must be 0..65535")
    if args.upload_limit_mb <= 0:
        raise HilnavError(f"--upload-limit-mb {args.upload_limit_mb:g}: must be > 0")
    data_dir = Path(args.data_dir or os.environ.get("HILNAV_REPLAY_DATA") or default_data_dir())
    daemon = Daemon(data_dir, upload_limit=int(args.upload_limit_mb * 1024 * 1024))
    app = create_app(daemon, token=token)
    config = uvicorn.Config(app, host=args.host, port=args.port, log_level=args.log_level,
                            access_log=args.log_level in ("debug", "info"), lifespan="off")
    server = uvicorn.Server(config)

    def announce() -> None:
        while not server.started:
            if server.should_exit:
                return
            time.sleep(0.05)
        port = server.servers[0].sockets[0].getsockname()[1]
        host = f"[{args.host}]" if ":" in args.host else args.host
        url = f"http://{host}:{port}/"
        print(f"hilnav replay daemon {url} (API docs {url}docs), data {daemon.data_dir}", flush=True)
        print(f"timing: {realtime_report()}", flush=True)
        if args.main_job:
            try:
                main_job(daemon, url, args.main_job_duration)
            except Exception as exc:  # report and keep serving: the API is still useful
                print(f"hilnav: error: main job: {exc}", file=sys.stderr, flush=True)

    sock = socket.socket(socket.AF_INET6 if ":" in args.host else socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((args.host, args.port))
    except OSError as exc:
        sock.close()
        daemon.close()
        raise HilnavError(f"--host {args.host} --port {args.port}: cannot listen there ({exc.strerror}); "
                          "is another daemon running? pick another --port (0: any free one)") from None
    threading.Thread(target=announce, name="announce", daemon=True).start()
    try:
        server.run(sockets=[sock])
    except KeyboardInterrupt:
        pass
    finally:
        daemon.close()
    if not server.started:
        raise HilnavError(f"could not serve on {args.host}:{args.port}; see the messages above")
    print("hilnav replay daemon stopped; sessions closed, history kept in "
          f"{daemon.data_dir / 'replay.sqlite'}", flush=True)
    return 0


def _builtin_scene_text(name: str) -> str:
    """A built-in scene file's text, located without importing the sim package (replay must not)."""
    spec = importlib.util.find_spec("sim")
    if spec is None or not spec.submodule_search_locations:
        raise HilnavError("the sim package is not installed: cannot render the built-in pattern")
    path = Path(next(iter(spec.submodule_search_locations))) / "data" / "scenes" / f"{name}.toml"
    return path.read_text()


def main_job(daemon: object, url: str, duration_s: float | None = None) -> dict:
    """Render (first use) and serve the Cessna pattern looping on imu/gnss ptys and an slcan adapter.

    The ports are at stable paths, ``<data dir>/ports/{imu,gnss,can}``.
    """
    from replay.daemon import Daemon

    assert isinstance(daemon, Daemon)
    if duration_s is not None and not 0 < duration_s <= 36_000:
        raise HilnavError(f"--main-job-duration {duration_s:g}: must be in (0, 36000] s")
    name = MAIN_RECORDING if duration_s is None else MAIN_RECORDING.replace(".mcap", f"-{duration_s:g}s.mcap")
    rec = daemon.recordings / name
    if not rec.is_file():
        scene_dir = daemon.data_dir / "scenes"
        scene_dir.mkdir(exist_ok=True)
        scene = scene_dir / f"{MAIN_SCENE}-can.toml"
        text = _builtin_scene_text(MAIN_SCENE)
        if "[outputs.imu_can]" not in text:
            text += "\n# added by hilnav replay serve --main-job: the IMU on CAN too\n[outputs.imu_can]\n"
        scene.write_text(text)
        print(f"main job: rendering the {MAIN_SCENE} scene into {rec} (first use, a few minutes) …",
              flush=True)
        job = daemon.jobs.submit_scene_file(scene, name, duration_s)
        last = -1.0
        while True:
            j = daemon.store.job(job["id"]) or {}
            if j.get("state") in ("succeeded", "failed", "cancelled"):
                break
            p = j.get("progress") or 0.0
            if p >= last + 0.1:
                print(f"main job: render {p:4.0%}", flush=True)
                last = p
            time.sleep(0.5)
        if j["state"] != "succeeded":
            raise HilnavError(f"render job {j['state']}: {j.get('error')}")
    ports_dir = daemon.data_dir / "ports"
    ports_dir.mkdir(exist_ok=True)
    session = daemon.create_session({
        "recording": name,
        "outputs": [{"name": "imu", "kind": "pty", "target": str(ports_dir / "imu")},
                    {"name": "gnss", "kind": "pty", "target": str(ports_dir / "gnss")},
                    {"name": "can", "kind": "slcan-pty", "target": str(ports_dir / "can")}],
        "loop": True,
        "autostart": True,
    })
    ports = session["ports"]
    print(f"main job: session {session['id']} serving {name} looping at real time; connect to", flush=True)
    for name, path in ports.items():
        how = {"imu": "HG1700-style serial frames, e.g. `python -m serial.tools.miniterm` or your INS",
               "gnss": "NMEA/UBX, e.g. `gpsd -N -n " + str(path) + "`",
               "can": "slcan: python-can `can.Bus(interface='slcan', channel='" + str(path) + "')`",
               }.get(name, "")
        print(f"  {name:5s} {path}   {how}", flush=True)
    print(f"  status page {url}  (Ctrl-C stops)", flush=True)
    return session
