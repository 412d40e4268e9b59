"""Replay daemon API with real sessions: the real uvicorn server on 127.0.0.1 driven with httpx,
a real scheduler process per session serving real ptys, a reader on the pty checking the bytes
against the recording, SSE read by httpx streaming, /metrics parsed by prometheus-client, the
history after a restart, `hilnav replay serve` as a subprocess; the end of a session (on_end
release/hold), ports released on daemon shutdown (SIGTERM and SIGKILL), frames the stale-reader
flush discarded in status and /metrics, commands whose responses show their own effect."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families
from test_replay_api_helpers import REPO, SSEReader, client, daemon_server, render_with_can, wait_for

from daq.recording import RecordingReader
from hilnav.testing_replay import process_running

TOKEN = "t0ken-for-the-tests-0123456789"
OUTPUTS = [
    {"name": "imu", "kind": "pty"},
    {"name": "gnss", "kind": "pty"},
    {"name": "can", "kind": "slcan-pty"},
]


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return render_with_can(tmp_path_factory.mktemp("rec"), 4.0)


@pytest.fixture
def served(tmp_path: Path, rec: Path):
    with daemon_server(tmp_path / "data") as (d, url), client(url) as c:
        (d.recordings / "a.mcap").write_bytes(rec.read_bytes())
        yield d, url, c


class PtyReader(threading.Thread):
    """Reads everything a pty link delivers (opened before start, like a navigation computer)."""

    def __init__(self, link: str) -> None:
        super().__init__(daemon=True)
        self.fd = os.open(link, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        self.data = bytearray()
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            r, _, _ = select.select([self.fd], [], [], 0.05)
            if r:
                try:
                    self.data += os.read(self.fd, 65536)
                except OSError:
                    break

    def close(self) -> None:
        self.done.set()
        self.join(2)
        os.close(self.fd)


def test_session_lifecycle_over_http_with_a_reader_checking_the_bytes(served, rec: Path) -> None:
    # real time: the 4 s recording cannot finish between the commands even on a loaded machine
    d, _url, c = served
    r = c.post("/sessions", json={"recording": "a.mcap", "outputs": OUTPUTS, "rate": 1.0})
    assert r.status_code == 201, r.text
    s = r.json()
    sid = s["id"]
    assert s["state"] == "ready" and s["live"] is True
    assert set(s["ports"]) == {"imu", "gnss", "can"}
    assert s["plan"]["mapping"] == {"imu": "imu", "gnss": "gnss", "gnss_ubx": "gnss", "imu_can": "can"}
    assert s["plan"]["source_kinds"]["imu_can"] == "can"
    fk = s["plan"]["fault_kinds"]
    assert "stuck_axis" in fk["imu"] and "gnss_outage" not in fk["imu"] and "gnss_outage" in fk["gnss"]
    assert "split" not in fk["can"] and "drop" in fk["can"] and "stuck_axis" not in fk["can"]
    assert Path(s["ports"]["imu"]).is_symlink() and Path(s["ports"]["imu"]).parent == d.runs / sid
    reader = PtyReader(s["ports"]["imu"])
    reader.start()
    assert c.post(f"/sessions/{sid}/start").json()["state"] == "running"
    r = c.post(f"/sessions/{sid}/start")
    assert r.status_code == 409 and "it is running; start needs ready" in r.json()["detail"]
    assert c.post(f"/sessions/{sid}/pause").json()["state"] == "paused"
    for cmd in ("pause", "start"):
        assert c.post(f"/sessions/{sid}/{cmd}").status_code == 409
    assert c.post(f"/sessions/{sid}/resume").json()["state"] == "running"
    assert c.post(f"/sessions/{sid}/resume").status_code == 409
    assert c.get(f"/sessions/{sid}").json()["live"] is True
    done = wait_for(lambda: (x := c.get(f"/sessions/{sid}").json())["state"] == "finished" and x, timeout=30)
    time.sleep(0.3)
    reader.close()
    data, _off, _t = RecordingReader(rec).read_bytes("imu")
    assert bytes(reader.data) == data  # every byte, in order, none lost across pause/resume
    imu = done["status"]["outputs"]["imu"]
    assert imu["frames"] == 2400 and imu["bytes"] == len(data) and imu["unsent"] == 0
    assert set(imu["send_err_us"]) >= {"p50", "p99", "max"}
    assert c.post(f"/sessions/{sid}/stop").status_code == 409  # finished: nothing to stop
    kinds = [(e["kind"], e["detail"].get("message")) for e in c.get(f"/sessions/{sid}/events").json()]
    assert ("created", None) in kinds
    states = [m for k, m in kinds if k == "state"]
    assert states[:3] == ["running", "paused", "running"] and states[-1] == "finished"
    assert c.delete(f"/sessions/{sid}").status_code == 204
    assert not Path(s["ports"]["imu"]).exists() and not (d.runs / sid).exists()
    assert c.get(f"/sessions/{sid}").status_code == 404
    assert c.get("/sessions").json() == []


def test_session_requests_that_cannot_run_get_4xx_saying_what_to_fix(served, tmp_path: Path) -> None:
    d, _url, c = served
    base = {"recording": "a.mcap", "outputs": OUTPUTS}
    regular = tmp_path / "not-a-link"
    regular.write_text("precious")
    cases = [
        ({**base, "recording": "missing.mcap"}, 404, "not found"),
        ({**base, "recording": "../a.mcap"}, 422, "not allowed"),
        ({**base, "outputs": []}, 422, "outputs"),
        ({**base, "outputs": [{"name": "imu", "kind": "telnet"}]}, 422, "outputs.0.kind"),
        (
            {**base, "outputs": [{"name": "imu", "kind": "pty"}, {"name": "imu", "kind": "pty"}]},
            422,
            "used twice",
        ),
        ({**base, "rate": 0}, 422, "rate"),
        ({**base, "start_s": 100}, 400, "after the end of the recording"),
        ({**base, "mapping": {"imu": "nowhere"}}, 400, "no output 'nowhere'"),
        ({**base, "mapping": {"nope": "imu"}}, 400, "no source 'nope'"),
        ({**base, "mapping": {"imu_can": "imu"}}, 400, "is CAN but output 'imu' is pty"),
        (
            {**base, "outputs": [{"name": "imu", "kind": "serial", "target": "loop://", "baud": 9600}]},
            400,
            "above 80 %",
        ),
        (
            {**base, "faults": [{"output": "gnss", "kind": "stuck_axis", "probability": 0.1}]},
            400,
            "carries no HG1700-style IMU serial stream",
        ),
        ({**base, "faults": [{"output": "imu", "kind": "drop"}]}, 422, "give at_s"),
        ({**base, "outputs": [{"name": "imu", "kind": "pty", "target": str(regular)}]}, 400, "not a symlink"),
        ({**base, "outputs": [{"name": "imu", "kind": "pty", "target": "rel/link"}]}, 400, "absolute path"),
        ({**base, "outputs": [{"name": "imu", "kind": "pty", "target": str(tmp_path / "no/such/link")}]}, 400,
         "create it first"),
        ({**base, "run_dir": "/tmp"}, 422, "run_dir"),
        ({**base, "surprise": 1}, 422, "surprise"),
    ]
    for body, status, words in cases:
        r = c.post("/sessions", json=body)
        assert r.status_code == status, (body, r.status_code, r.text)
        assert words in r.json()["detail"], (body, r.json()["detail"])
    assert regular.read_text() == "precious"
    assert c.get("/sessions").json() == [] and os.listdir(d.runs) == []  # nothing half-made left
    s = c.post("/sessions", json=base).json()
    sid = s["id"]
    for body, status, words in (
        ({"t_s": 99}, 400, "within 0 .."),
        ({"t_s": -1}, 422, "t_s"),
        ({}, 422, "t_s: required field missing"),
    ):
        r = c.post(f"/sessions/{sid}/seek", json=body)
        assert r.status_code == status and words in r.json()["detail"], (body, r.text)
    r = c.put(
        f"/sessions/{sid}/faults", json={"faults": [{"output": "radio", "kind": "drop", "probability": 1}]}
    )
    assert r.status_code == 400 and "names output 'radio'" in r.json()["detail"]
    r = c.put(
        f"/sessions/{sid}/faults", json={"faults": [{"output": "imu", "kind": "gnss_outage", "at_s": 1}]}
    )
    assert r.status_code == 400 and "carries no GNSS stream" in r.json()["detail"]
    r = c.delete("/recordings/a.mcap")
    assert r.status_code == 409 and sid in r.json()["detail"]
    for path in ("/sessions/nope", "/sessions/nope/events"):
        r = c.get(path)
        assert r.status_code == 404 and "GET /sessions" in r.json()["detail"]
    assert c.post("/sessions/nope/start").status_code == 404
    assert c.delete("/sessions/nope").status_code == 404


def test_faults_toggled_live_are_counted_and_logged(served) -> None:
    _d, _url, c = served
    s = c.post(
        "/sessions",
        json={"recording": "a.mcap", "outputs": OUTPUTS, "rate": 4.0, "autostart": True, "loop": True},
    ).json()
    sid = s["id"]
    assert s["state"] == "running"
    r = c.put(
        f"/sessions/{sid}/faults",
        json={"faults": [{"output": "imu", "kind": "drop", "probability": 0.5, "seed": 3}]},
    )
    assert r.status_code == 200 and r.json()["faults"][0]["kind"] == "drop"
    wait_for(lambda: c.get(f"/sessions/{sid}").json()["status"]["outputs"]["imu"]["faults_injected"] > 20)
    assert c.put(f"/sessions/{sid}/faults", json={"faults": []}).json()["faults"] == []
    st = c.post(f"/sessions/{sid}/stop").json()
    assert st["state"] == "stopped"
    # 50 % drops at 4x log more than one page (1000) of events: page through them as a client does
    ev: list[dict] = []
    while page := c.get(f"/sessions/{sid}/events", params={"after": ev[-1]["seq"] if ev else 0}).json():
        ev += page
    assert len(ev) > 20 and [e["seq"] for e in ev] == sorted({e["seq"] for e in ev})
    assert [e["detail"]["faults"] for e in ev if e["kind"] == "faults_set"][-1] == []
    assert any(e["kind"] not in ("state", "created", "faults_set") and e["output"] == "imu" for e in ev)


def test_sse_metrics_and_history_after_a_restart(tmp_path: Path, rec: Path) -> None:
    data = tmp_path / "data"
    with daemon_server(data) as (d, url), client(url) as c:
        (d.recordings / "a.mcap").write_bytes(rec.read_bytes())
        done_sid = c.post("/sessions", json={"recording": "a.mcap", "outputs": OUTPUTS, "fast": True}).json()[
            "id"
        ]
        live_sid = c.post("/sessions", json={"recording": "a.mcap", "outputs": OUTPUTS, "loop": True}).json()[
            "id"
        ]
        t = SSEReader(url + "/events", "status", lambda m: m["status"]["state"] == "finished",
                      params={"session": done_sid})
        t.start()
        assert t.ready.wait(10)
        assert c.post(f"/sessions/{done_sid}/start").status_code == 200
        assert c.post(f"/sessions/{live_sid}/start").status_code == 200
        t.join(30)
        assert {m["session"] for m in t.got} == {done_sid}
        statuses = [m["status"] for m in t.got]
        assert not t.is_alive() and statuses[0]["state"] == "ready" and statuses[-1]["state"] == "finished"
        assert "running" in [s["state"] for s in statuses]
        final = c.get(f"/sessions/{done_sid}").json()["status"]
        fams = {f.name: f for f in text_string_to_metric_families(c.get("/metrics").text)}
        frames = {
            (s.labels["session"], s.labels["output"]): s.value
            for s in fams["hilnav_replay_frames_sent"].samples
        }
        for out in ("imu", "gnss"):
            assert frames[(done_sid, out)] == final["outputs"][out]["frames"] > 0
        states = {s.labels["state"]: s.value for s in fams["hilnav_replay_sessions"].samples}
        assert states["finished"] == 1 and states["running"] == 1
        p99 = [
            s
            for s in fams["hilnav_replay_send_error_us"].samples
            if s.labels == {"session": done_sid, "output": "imu", "quantile": "0.99"}
        ]
        assert p99 and p99[0].value == final["outputs"]["imu"]["send_err_us"]["p99"]
        n_events = len(c.get(f"/sessions/{done_sid}/events").json())
    # a new daemon on the same data directory: the history is there, the live one was closed
    with daemon_server(data) as (d, url), client(url) as c:
        rows = {s["id"]: s for s in c.get("/sessions").json()}
        assert set(rows) == {done_sid, live_sid}
        assert rows[done_sid]["state"] == "finished" and rows[done_sid]["live"] is False
        assert rows[done_sid]["status"]["outputs"]["imu"]["frames"] == final["outputs"]["imu"]["frames"]
        assert rows[live_sid]["state"] == "stopped"
        assert len(c.get(f"/sessions/{done_sid}/events").json()) >= n_events
        r = c.post(f"/sessions/{done_sid}/start")
        assert r.status_code == 409 and "no longer live" in r.json()["detail"]


def test_hilnav_replay_serve_prints_its_url_needs_its_token_and_keeps_history(
    tmp_path: Path, rec: Path
) -> None:
    data = tmp_path / "data"
    (data / "recordings").mkdir(parents=True)
    (data / "recordings" / "a.mcap").write_bytes(rec.read_bytes())
    env = {**os.environ, "HILNAV_REPLAY_TOKEN": TOKEN}

    def start() -> tuple[subprocess.Popen, str]:
        p = subprocess.Popen(
            [sys.executable, "-m", "hilnav", "replay", "serve", "--port", "0", "--data-dir", str(data)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            cwd=REPO,
        )
        line = p.stdout.readline()  # type: ignore[union-attr]
        assert line.startswith("hilnav replay daemon http://127.0.0.1:"), line
        return p, line.split()[3]

    p, url = start()
    try:
        assert "timing:" in p.stdout.readline()  # type: ignore[union-attr]
        assert httpx.get(url + "health").status_code == 401
        with client(url, TOKEN) as c:
            s = c.post(
                "/sessions",
                json={"recording": "a.mcap", "outputs": OUTPUTS[:2], "fast": True, "autostart": True},
            ).json()
            wait_for(lambda: c.get(f"/sessions/{s['id']}").json()["state"] == "finished", timeout=30)
    finally:
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    assert "stopped; sessions closed, history kept" in out and "Traceback" not in err
    assert not Path(s["ports"]["imu"]).exists()  # ports removed on shutdown
    p, url = start()
    try:
        with client(url, TOKEN) as c:
            assert [(x["id"], x["state"]) for x in c.get("/sessions").json()] == [(s["id"], "finished")]
    finally:
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=30)


@pytest.mark.slow
def test_main_job_serves_the_pattern_on_stable_ports_until_ctrl_c(tmp_path: Path) -> None:
    """`hilnav replay serve --main-job` (what `make run` runs), with a short pattern: it renders on
    first use through a job, prints where to connect, serves imu/gnss ptys and the slcan adapter."""
    import can

    data = tmp_path / "data"
    argv = [sys.executable, "-m", "hilnav", "replay", "serve", "--main-job", "--main-job-duration", "5",
            "--port", "0", "--data-dir", str(data)]

    def start() -> tuple[subprocess.Popen, list[str]]:
        p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        lines: list[str] = []
        while not lines or "status page" not in lines[-1]:
            line = p.stdout.readline()  # type: ignore[union-attr]
            assert line, (lines, p.stderr.read())  # type: ignore[union-attr]
            lines.append(line)
        return p, lines

    p, lines = start()
    try:
        text = "".join(lines)
        assert "rendering the cessna-pattern scene" in text and "looping at real time" in text
        ports = {ln.split()[0]: ln.split()[1] for ln in lines if ln.startswith("  ") and "/ports/" in ln}
        assert ports == {n: str(data.resolve() / "ports" / n) for n in ("imu", "gnss", "can")}
        url = lines[0].split()[3]
        assert lines[-1].split()[2] == url
        reader = PtyReader(ports["imu"])
        reader.start()
        greader = PtyReader(ports["gnss"])
        greader.start()
        bus = can.Bus(interface="slcan", channel=ports["can"], bitrate=1_000_000)
        try:
            ids = set()
            t_end = time.monotonic() + 1.5
            while time.monotonic() < t_end:
                m = bus.recv(0.2)
                if m is not None:
                    ids.add(m.arbitration_id)
        finally:
            bus.shutdown()
        reader.close()
        greader.close()
        assert ids == {0x123, 0x124, 0x125, 0x126}
        served = RecordingReader(data / "recordings" / "cessna-pattern-can-5s.mcap")
        data_imu, _o, _t = served.read_bytes("imu")
        got = bytes(reader.data)
        assert len(got) > 15_000 and got[:44] in data_imu  # whole frames of the recording, from "now"
        assert b"$GPGGA," in bytes(greader.data)
    finally:
        p.send_signal(signal.SIGINT)
        _out, err = p.communicate(timeout=30)
    assert p.returncode == 0 and "Traceback" not in err, err
    assert not Path(ports["imu"]).exists()
    p, lines = start()  # the second time the recording is there: no render
    p.send_signal(signal.SIGINT)
    p.communicate(timeout=30)
    assert not any("rendering" in ln for ln in lines)


# --------------------------------------------------------------------------- the end of a session

PTY_OUTPUTS = OUTPUTS[:2]


def _metrics(c) -> dict:
    return {f.name: f for f in text_string_to_metric_families(c.get("/metrics").text)}


def _sample(fams: dict, name: str, **labels: str) -> float:
    (v,) = [s.value for s in fams[name].samples if s.labels == labels]
    return v


def test_a_finished_session_releases_its_ports_and_keeps_its_history(served) -> None:
    d, _url, c = served
    # nobody reads the IMU port: what piles up unread is discarded by the stale-reader flush
    s = c.post("/sessions", json={"recording": "a.mcap", "outputs": PTY_OUTPUTS, "rate": 2.0,
                                  "autostart": True}).json()
    sid, link = s["id"], s["ports"]["imu"]
    assert s["request"].get("on_end") is None and s["live"] is True and Path(link).is_symlink()
    pid = s["status"]["pid"]
    row = wait_for(lambda: (x := c.get(f"/sessions/{sid}").json())["live"] is False and x, timeout=30)
    assert row["state"] == "finished"
    assert not Path(link).exists() and not (d.runs / sid).exists()
    wait_for(lambda: not process_running(pid), timeout=10)
    imu = row["status"]["outputs"]["imu"]
    assert imu["frames"] == 2400 and imu["unsent_flushed"] > 100 and imu["unsent"] == imu["unsent_flushed"]
    assert imu["unsent_bytes"] > 24 * imu["unsent_flushed"] * 0.5
    ev = c.get(f"/sessions/{sid}/events").json()
    assert ev[-1]["kind"] == "ports-released" and link in ev[-1]["detail"]["message"]
    assert [e["detail"]["message"] for e in ev if e["kind"] == "state"][-1] == "finished"
    # the counters stay in /metrics until the session is deleted
    fams = _metrics(c)
    assert _sample(fams, "hilnav_replay_unsent_frames", session=sid, output="imu") == imu["unsent"]
    assert _sample(fams, "hilnav_replay_unsent_bytes", session=sid, output="imu") == imu["unsent_bytes"]
    assert _sample(fams, "hilnav_replay_frames_sent", session=sid, output="imu") == 2400
    assert _sample(fams, "hilnav_replay_sessions", state="finished") == 1
    assert [x["live"] for x in c.get("/sessions").json()] == [False]
    for cmd in ("start", "stop", "pause"):
        r = c.post(f"/sessions/{sid}/{cmd}")
        assert r.status_code == 409 and "no longer live" in r.json()["detail"], r.text
    assert c.delete(f"/sessions/{sid}").status_code == 204
    assert _metrics(c)["hilnav_replay_frames_sent"].samples == []


def test_hold_keeps_the_ports_until_delete(served) -> None:
    d, _url, c = served
    s = c.post("/sessions", json={"recording": "a.mcap", "outputs": PTY_OUTPUTS, "fast": True,
                                  "on_end": "hold", "autostart": True}).json()
    sid, link = s["id"], s["ports"]["imu"]
    wait_for(lambda: c.get(f"/sessions/{sid}").json()["state"] == "finished", timeout=30)
    time.sleep(1.0)  # several poller periods
    row = c.get(f"/sessions/{sid}").json()
    assert row["live"] is True and Path(link).is_symlink() and process_running(row["status"]["pid"])
    r = c.post(f"/sessions/{sid}/start")
    assert r.status_code == 409 and "it is finished" in r.json()["detail"]
    assert c.delete(f"/sessions/{sid}").status_code == 204
    assert not Path(link).exists() and not (d.runs / sid).exists()
    wait_for(lambda: not process_running(row["status"]["pid"]), timeout=10)


def test_commands_over_http_answer_with_their_own_effect(served) -> None:
    _d, url, c = served
    s = c.post("/sessions", json={"recording": "a.mcap", "outputs": PTY_OUTPUTS, "loop": True,
                                  "autostart": True}).json()
    sid = s["id"]
    stop = threading.Event()
    n = {"get": 0}

    def poll() -> None:  # another client reading the session all the time
        with client(url) as c2:
            while not stop.is_set():
                c2.get(f"/sessions/{sid}")
                n["get"] += 1

    t = threading.Thread(target=poll, daemon=True)
    t.start()
    try:
        for k, t_s in enumerate((0.5, 3.25, 1.0, 2.0, 0.05, 3.9, 1.5, 2.5)):
            r = c.post(f"/sessions/{sid}/pause").json()
            assert r["state"] == "paused", (k, r["state"])
            r = c.post(f"/sessions/{sid}/seek", json={"t_s": t_s}).json()
            assert r["state"] == "paused" and r["status"]["position_s"] == pytest.approx(t_s, abs=1e-6), k
            r = c.post(f"/sessions/{sid}/resume").json()
            assert r["state"] == "running", (k, r["state"])
    finally:
        stop.set()
        t.join(10)
    assert n["get"] > 5
    assert c.post(f"/sessions/{sid}/stop").json()["state"] == "stopped"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_daemon_shutdown_releases_held_ports(tmp_path: Path, rec: Path, sig: signal.Signals) -> None:
    """Held and running sessions lose their ports when the daemon goes, even killed with SIGKILL
    (each session's process sees its control socket close)."""
    data = tmp_path / "data"
    (data / "recordings").mkdir(parents=True)
    (data / "recordings" / "a.mcap").write_bytes(rec.read_bytes())
    p = subprocess.Popen([sys.executable, "-m", "hilnav", "replay", "serve", "--port", "0",
                          "--data-dir", str(data)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, cwd=REPO, env={**os.environ, "HILNAV_REPLAY_TOKEN": TOKEN})
    try:
        line = p.stdout.readline()  # type: ignore[union-attr]
        url = line.split()[3]
        with client(url, TOKEN) as c:
            held = c.post("/sessions", json={"recording": "a.mcap", "outputs": PTY_OUTPUTS, "fast": True,
                                             "on_end": "hold", "autostart": True}).json()
            running = c.post("/sessions", json={"recording": "a.mcap", "outputs": PTY_OUTPUTS[:1],
                                                "loop": True, "autostart": True}).json()
            wait_for(lambda: c.get(f"/sessions/{held['id']}").json()["state"] == "finished", timeout=30)
            pids = [c.get(f"/sessions/{x['id']}").json()["status"]["pid"] for x in (held, running)]
        links = [Path(held["ports"]["imu"]), Path(held["ports"]["gnss"]), Path(running["ports"]["imu"])]
        assert all(x.is_symlink() for x in links) and all(process_running(x) for x in pids)
        p.send_signal(sig)
        p.communicate(timeout=30)
        wait_for(lambda: not any(process_running(x) for x in pids), timeout=15)
        wait_for(lambda: not any(x.exists() for x in links), timeout=5)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate(timeout=10)
