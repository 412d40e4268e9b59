"""Replay daemon API: the end of a session (on_end release/hold), ports released on daemon shutdown
(SIGTERM and SIGKILL), frames the stale-reader flush discarded in status and /metrics, and
commands whose responses show their own effect. Real uvicorn on 127.0.0.1 driven with httpx, a
real scheduler process per session, real ptys."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from prometheus_client.parser import text_string_to_metric_families
from test_replay_api_helpers import REPO, client, daemon_server, render_with_can, wait_for

TOKEN = "t0ken-for-the-tests-0123456789"
OUTPUTS = [{"name": "imu", "kind": "pty"}, {"name": "gnss", "kind": "pty"}]


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return render_with_can(tmp_path_factory.mktemp("rec"), 4.0)


@pytest.fixture
def served(tmp_path: Path, rec: Path):
    with daemon_server(tmp_path / "data") as (d, url), client(url) as c:
        (d.recordings / "a.mcap").write_bytes(rec.read_bytes())
        yield d, url, c


def _alive(pid: int) -> bool:
    """The process runs (a zombie waiting for its reaper has ended)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _metrics(c) -> dict:
    return {f.name: f for f in text_string_to_metric_families(c.get("/metrics").text)}


def _sample(fams: dict, name: str, **labels: str) -> float:
    (v,) = [s.value for s in fams[name].samples if s.labels == labels]
    return v


def test_a_finished_session_releases_its_ports_and_keeps_its_history(served) -> None:
    d, _url, c = served
    # nobody reads the IMU port: what piles up unread is discarded by the stale-reader flush
    s = c.post("/sessions", json={"recording": "a.mcap", "outputs": OUTPUTS, "rate": 2.0,
                                  "autostart": True}).json()
    sid, link = s["id"], s["ports"]["imu"]
    assert s["request"].get("on_end") is None and s["live"] is True and Path(link).is_symlink()
    pid = s["status"]["pid"]
    row = wait_for(lambda: (x := c.get(f"/sessions/{sid}").json())["live"] is False and x, timeout=30)
    assert row["state"] == "finished"
    assert not Path(link).exists() and not (d.runs / sid).exists()
    wait_for(lambda: not _alive(pid), timeout=10)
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
    s = c.post("/sessions", json={"recording": "a.mcap", "outputs": OUTPUTS, "fast": True,
                                  "on_end": "hold", "autostart": True}).json()
    sid, link = s["id"], s["ports"]["imu"]
    wait_for(lambda: c.get(f"/sessions/{sid}").json()["state"] == "finished", timeout=30)
    time.sleep(1.0)  # several poller periods
    row = c.get(f"/sessions/{sid}").json()
    assert row["live"] is True and Path(link).is_symlink() and _alive(row["status"]["pid"])
    r = c.post(f"/sessions/{sid}/start")
    assert r.status_code == 409 and "it is finished" in r.json()["detail"]
    assert c.delete(f"/sessions/{sid}").status_code == 204
    assert not Path(link).exists() and not (d.runs / sid).exists()
    wait_for(lambda: not _alive(row["status"]["pid"]), timeout=10)


def test_commands_over_http_answer_with_their_own_effect(served) -> None:
    _d, url, c = served
    s = c.post("/sessions", json={"recording": "a.mcap", "outputs": OUTPUTS, "loop": True,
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
            held = c.post("/sessions", json={"recording": "a.mcap", "outputs": OUTPUTS, "fast": True,
                                             "on_end": "hold", "autostart": True}).json()
            running = c.post("/sessions", json={"recording": "a.mcap", "outputs": OUTPUTS[:1],
                                                "loop": True, "autostart": True}).json()
            wait_for(lambda: c.get(f"/sessions/{held['id']}").json()["state"] == "finished", timeout=30)
            pids = [c.get(f"/sessions/{x['id']}").json()["status"]["pid"] for x in (held, running)]
        links = [Path(held["ports"]["imu"]), Path(held["ports"]["gnss"]), Path(running["ports"]["imu"])]
        assert all(x.is_symlink() for x in links) and all(_alive(x) for x in pids)
        p.send_signal(sig)
        p.communicate(timeout=30)
        wait_for(lambda: not any(_alive(x) for x in pids), timeout=15)
        wait_for(lambda: not any(x.exists() for x in links), timeout=5)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate(timeout=10)
