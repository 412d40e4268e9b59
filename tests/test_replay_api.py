"""Replay daemon API: security, history store, recordings, jobs, metrics, SSE, error cases.

Every HTTP test runs the real uvicorn server on 127.0.0.1 (a free port) driven with httpx;
recordings are real MCAP files rendered by `hilnav sim render`.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families
from test_replay_api_helpers import REPO, SSEReader, client, daemon_server, render, wait_for

from nav.exceptions import HilnavError
from replay import security
from replay.store import Store

TOKEN = "t0ken-for-the-tests-0123456789"


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return render("cessna-pattern", tmp_path_factory.mktemp("rec") / "pattern.mcap", 4.0)


# --------------------------------------------------------------------------- security


@pytest.mark.parametrize("name", ["../x.mcap", "/etc/passwd", "a/b.mcap", ".hidden.mcap", "x.txt",
                                  "a..b.mcap", "x" * 130 + ".mcap", "", "x.mcap/", "nul\x00.mcap", "é.mcap"])
def test_names_that_would_escape_or_are_odd_are_refused(tmp_path: Path, name: str) -> None:
    with pytest.raises(HilnavError, match="not allowed"):
        security.resolve_in(tmp_path, name)


def test_a_symlinked_recording_leading_out_of_the_data_dir_is_refused(tmp_path: Path) -> None:
    (tmp_path / "data").mkdir()
    (tmp_path / "outside.mcap").write_bytes(b"x")
    (tmp_path / "data" / "link.mcap").symlink_to(tmp_path / "outside.mcap")
    with pytest.raises(HilnavError, match="outside the data directory"):
        security.resolve_in(tmp_path / "data", "link.mcap")
    ok = security.resolve_in(tmp_path / "data", "ok-1.2_x.mcap")
    assert ok == (tmp_path / "data/ok-1.2_x.mcap").resolve()


def test_non_loopback_bind_needs_a_token_and_tokens_are_checked(tmp_path: Path) -> None:
    for host in ("127.0.0.1", "127.5.0.1", "::1", "localhost"):
        security.check_bind(host, None)
    for host in ("0.0.0.0", "192.0.2.10", "::"):
        with pytest.raises(HilnavError, match=r"not a loopback address.*HILNAV_REPLAY_TOKEN"):
            security.check_bind(host, None)
        security.check_bind(host, TOKEN)
    assert security.load_token(env={}) is None
    assert security.load_token(env={security.TOKEN_ENV: f" {TOKEN}\n"}) == TOKEN
    with pytest.raises(HilnavError, match="at least 16"):
        security.load_token(env={security.TOKEN_ENV: "short"})
    f = tmp_path / "token"
    f.write_text(TOKEN + "\n")
    f.chmod(0o644)
    with pytest.raises(HilnavError, match="chmod 600"):
        security.load_token(f)
    f.chmod(0o600)
    assert security.load_token(f, env={}) == TOKEN
    assert security.token_ok(TOKEN, f"Bearer {TOKEN}", None)
    assert security.token_ok(TOKEN, None, TOKEN)
    assert not security.token_ok(TOKEN, f"Bearer {TOKEN}x", None)
    assert not security.token_ok(TOKEN, f"Basic {TOKEN}", None)
    assert not security.token_ok(TOKEN, None, None)


def test_serve_refuses_a_non_loopback_address_without_token(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != security.TOKEN_ENV}
    r = subprocess.run([sys.executable, "-m", "hilnav", "replay", "serve", "--host", "0.0.0.0",
                        "--data-dir", str(tmp_path)], capture_output=True, text=True, timeout=60, env=env,
                       cwd=REPO)
    assert r.returncode == 2
    assert "not a loopback address" in r.stderr and "HILNAV_REPLAY_TOKEN" in r.stderr
    assert "Traceback" not in r.stderr


def test_serve_on_a_port_in_use_says_so_in_one_line(tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        argv = [sys.executable, "-m", "hilnav", "replay", "serve", "--port", str(port),
                "--data-dir", str(tmp_path)]
        r = subprocess.run(argv, capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"hilnav: error: --host 127.0.0.1 --port {port}: cannot listen there (Address already in use); "
        "is another daemon running? pick another --port (0: any free one)"]


def test_every_request_needs_the_token_when_one_is_set(tmp_path: Path) -> None:
    with daemon_server(tmp_path, token=TOKEN) as (_d, url):
        for path in ("/health", "/recordings", "/sessions", "/metrics", "/docs", "/openapi.json", "/",
                     "/static/app.js", "/events", "/nope"):
            r = httpx.get(url + path, timeout=10)
            assert r.status_code == 401, path
            assert "Bearer" in r.json()["detail"] and r.headers["www-authenticate"] == "Bearer"
        r = httpx.get(url + "/health", headers={"Authorization": "Bearer wrong-token-wrong-token"})
        assert r.status_code == 401
        with client(url, TOKEN) as c:
            assert c.get("/health").json()["auth"] is True
            assert c.post("/sessions", json={}).status_code == 422  # authorised, then validated
        # the page's first load with ?token= sets a same-site cookie that later requests carry
        with httpx.Client(base_url=url, timeout=10) as c:
            assert c.get("/", params={"token": TOKEN}).status_code == 200
            assert c.cookies.get("hilnav_replay_token") == TOKEN
            assert c.get("/sessions").status_code == 200


# --------------------------------------------------------------------------- store


def test_store_closes_what_a_dead_daemon_left_live(tmp_path: Path) -> None:
    s = Store(tmp_path / "h.sqlite")
    s.add_session("s1", "a.mcap", {"recording": "a.mcap"}, {"imu": "/x"}, {}, "running")
    s.add_session("s2", "a.mcap", {"recording": "a.mcap"}, {}, {}, "finished")
    s.add_job("j1", "render", {"scene": "x"})
    s.update_job("j1", state="running", progress=0.25)
    s.add_event("session", "s1", "fault", recording_s=1.5, output="imu", detail={"kind": "drop"})
    s.close()
    s = Store(tmp_path / "h.sqlite")
    assert s.session("s1")["state"] == "stopped"
    assert s.session("s2")["state"] == "finished"
    assert s.job("j1")["state"] == "failed" and "restarted" in s.job("j1")["error"]
    ev = s.events("session", "s1")
    assert [e["kind"] for e in ev] == ["fault", "state"]
    assert [e["kind"] for e in s.events("session", "s1", limit=1, newest=True)] == ["state"]
    assert [e["kind"] for e in s.events("session", "s1", limit=1)] == ["fault"]
    assert s.events("session", "s1", after=ev[0]["seq"]) == ev[1:]
    assert ev[0]["recording_s"] == 1.5 and ev[0]["output"] == "imu" and ev[0]["detail"] == {"kind": "drop"}
    assert ev[1]["detail"]["message"] == "stopped" and "restarted" in ev[1]["detail"]["reason"]
    s.delete_session("s2")
    assert s.session("s2") is None and [r["id"] for r in s.sessions()] == ["s1"]
    with pytest.raises(KeyError):
        s.update_job("j1", nonsense=1)


# --------------------------------------------------------------------------- recordings


def test_recordings_upload_list_show_delete(tmp_path: Path, rec: Path) -> None:
    with daemon_server(tmp_path / "data", upload_limit=rec.stat().st_size + 10) as (d, url), client(url) as c:
        assert c.get("/recordings").json() == []
        r = c.put("/recordings/pattern.mcap", content=rec.read_bytes())
        assert r.status_code == 201, r.text
        s = r.json()
        assert s["name"] == "pattern.mcap" and s["bytes"] == rec.stat().st_size
        assert set(s["sources"]) == {"imu", "gnss", "gnss_ubx"}
        assert s["sources"]["imu"]["pieces"] == 2400 and s["duration_s"] == pytest.approx(4.0, abs=0.01)
        assert (d.recordings / "pattern.mcap").read_bytes() == rec.read_bytes()
        assert [x["name"] for x in c.get("/recordings").json()] == ["pattern.mcap"]
        full = c.get("/recordings/pattern.mcap", params={"decode": True}).json()
        assert full["info"]["sources"]["imu"]["decoded"]["checksum_errors"] == 0
        assert full["info"]["sources"]["imu"]["decoded"]["frames"] == 2400
        # again: a clash, unless asked to overwrite
        r = c.put("/recordings/pattern.mcap", content=rec.read_bytes())
        assert r.status_code == 409 and "overwrite=true" in r.json()["detail"]
        assert c.put("/recordings/pattern.mcap", params={"overwrite": True},
                     content=rec.read_bytes()).status_code == 201
        assert c.delete("/recordings/pattern.mcap").status_code == 204
        assert c.get("/recordings").json() == []
        r = c.delete("/recordings/pattern.mcap")
        assert r.status_code == 404 and "GET /recordings" in r.json()["detail"]
        assert sorted(os.listdir(d.recordings)) == []  # no temporary upload left behind


def test_bad_uploads_are_refused_with_why_and_leave_nothing(tmp_path: Path, rec: Path) -> None:
    data = rec.read_bytes()
    mid = len(data) // 2
    flipped = data[:mid] + bytes([data[mid] ^ 0xFF]) + data[mid + 1:]  # one bit pattern in a chunk
    with daemon_server(tmp_path / "data", upload_limit=len(data) + 10) as (d, url), client(url) as c:
        cases = [
            ("junk.mcap", b"hello, not a recording" * 10, 400, "not an MCAP file"),
            ("cut.mcap", data[: len(data) // 2], 400, "not finished"),
            ("flipped.mcap", flipped, 400, "crc validation failed"),
            ("empty.mcap", b"", 400, "empty"),
            ("big.mcap", data + b"x" * 100, 413, "over the limit"),
        ]
        for name, body, status, words in cases:
            r = c.put(f"/recordings/{name}", content=body)
            assert r.status_code == status, (name, r.text)
            assert words in r.json()["detail"], (name, r.json())
            assert str(d.recordings) not in r.json()["detail"]  # the upload's name, not the temp path
        # streamed without a Content-Length: the limit still holds while reading
        def chunks():
            for i in range(0, len(data) + 100, 65536):
                yield (data + b"x" * 100)[i:i + 65536]
        r = c.put("/recordings/stream.mcap", content=chunks())
        assert r.status_code == 413
        for name in ("..%2F..%2Fetc%2Fpasswd", "a.txt", ".x.mcap", "..mcap"):
            r = c.put(f"/recordings/{name}", content=data)
            assert r.status_code in (404, 422), (name, r.status_code)
            assert r.json()["detail"]
        r = c.get("/recordings/..%2Fsecret.mcap")
        assert r.status_code in (404, 422) and r.status_code != 200
        assert os.listdir(d.recordings) == []


def test_a_damaged_file_in_the_data_dir_is_listed_with_its_error(tmp_path: Path, rec: Path) -> None:
    with daemon_server(tmp_path / "data") as (d, url), client(url) as c:
        (d.recordings / "torn.mcap").write_bytes(rec.read_bytes()[:5000])
        (d.recordings / "good.mcap").write_bytes(rec.read_bytes())
        lst = {x["name"]: x for x in c.get("/recordings").json()}
        assert "not finished" in lst["torn.mcap"]["error"] and "error" not in lst["good.mcap"]
        r = c.get("/recordings/torn.mcap")
        assert r.status_code == 400 and "hilnav log recover" in r.json()["detail"]


# --------------------------------------------------------------------------- jobs


def test_render_job_runs_in_a_worker_with_progress_and_history_survives_restart(tmp_path: Path) -> None:
    data = tmp_path / "data"
    with daemon_server(data) as (_d, url), client(url) as c:
        r = c.post("/jobs", json={"kind": "render", "scene": "cessna-pattern", "out": "p.mcap",
                                  "duration_s": 61})
        assert r.status_code == 202, r.text
        jid = r.json()["id"]
        job = wait_for(lambda: (j := c.get(f"/jobs/{jid}").json())["state"] in ("succeeded", "failed") and j,
                       timeout=120, every=0.3)
        assert job["state"] == "succeeded", job
        assert job["progress"] == 1.0 and job["result"]["recording"] == "p.mcap"
        assert "rendered cessna-pattern (61 s" in job["result"]["output"]
        ev = c.get(f"/jobs/{jid}/events").json()
        progress = [e["detail"]["progress"] for e in ev if e["kind"] == "progress"]
        assert progress == [0.5, 1.0]  # 2 chunks of 60 s, parsed from the command's progress bar
        states = [e["detail"]["state"] for e in ev if e["kind"] == "state"]
        assert states == ["queued", "running", "succeeded"]
        s = c.get("/recordings/p.mcap").json()
        assert s["duration_s"] == pytest.approx(61, abs=0.01)
        # the same output again: refused before it runs
        r = c.post("/jobs", json={"kind": "render", "scene": "cessna-pattern", "out": "p.mcap"})
        assert r.status_code == 409
    with daemon_server(data) as (_d, url), client(url) as c:  # a new daemon on the same data directory
        jobs = c.get("/jobs").json()
        assert [j["id"] for j in jobs] == [jid] and jobs[0]["state"] == "succeeded"
        assert len(c.get(f"/jobs/{jid}/events").json()) == len(ev)


def test_failing_jobs_say_why(tmp_path: Path, rec: Path) -> None:
    with daemon_server(tmp_path / "data") as (d, url), client(url) as c:
        (d.recordings / "pattern.mcap").write_bytes(rec.read_bytes())
        ident = c.post("/jobs", json={"kind": "identify", "recording": "pattern.mcap"}).json()
        unknown = c.post("/jobs", json={"kind": "render", "scene": "no-such-scene", "out": "x.mcap"}).json()
        done = {}
        for j in (ident, unknown):
            done[j["id"]] = wait_for(lambda j=j: (x := c.get(f"/jobs/{j['id']}").json())["state"]
                                     not in ("queued", "running") and x, timeout=60, every=0.2)
        ji, ju = done[ident["id"]], done[unknown["id"]]
        assert ji["state"] == "failed"
        # the identifier's own one-line reason reaches the job (a 4-s pattern is too short to identify)
        assert "`hilnav identify run` exited 2" in ji["error"], ji["error"]
        assert "too short for the window" in ji["error"], ji["error"]
        assert ju["state"] == "failed" and "no-such-scene" in ju["error"] and "exited 2" in ju["error"]
        assert not (d.recordings / "x.mcap").exists()
        r = c.post("/jobs", json={"kind": "identify", "recording": "missing.mcap"})
        assert r.status_code == 404 and "GET /recordings" in r.json()["detail"]
        for body, words in (({"kind": "render", "scene": "../x", "out": "a.mcap"}, "built-in scene"),
                            ({"kind": "render", "scene": "static", "out": "../a.mcap"}, "not allowed"),
                            ({"kind": "cook"}, "kind"),
                            ({"kind": "render", "scene": "static", "out": "a.mcap", "duration_s": -1},
                             "duration_s"),
                            ({"kind": "render", "scene": "static", "out": "a.mcap", "extra": 1}, "extra")):
            r = c.post("/jobs", json=body)
            assert r.status_code == 422, body
            assert words in r.json()["detail"], (body, r.json()["detail"])
        r = c.post(f"/jobs/{ident['id']}/cancel")
        assert r.status_code == 409 and "only a queued or running job" in r.json()["detail"]
        assert c.get("/jobs/nope").status_code == 404


def test_a_running_job_can_be_cancelled_and_leaves_no_file(tmp_path: Path) -> None:
    with daemon_server(tmp_path / "data") as (d, url), client(url) as c:
        j = c.post("/jobs", json={"kind": "render", "scene": "cessna-pattern", "out": "long.mcap",
                                  "duration_s": 3600}).json()
        wait_for(lambda: c.get(f"/jobs/{j['id']}").json()["state"] == "running", timeout=30)
        assert c.post(f"/jobs/{j['id']}/cancel").status_code == 200
        x = wait_for(lambda: (x := c.get(f"/jobs/{j['id']}").json())["state"] != "running" and x, timeout=30)
        assert x["state"] == "cancelled"
        assert sorted(p.name for p in d.recordings.iterdir()) == []  # not even the .part


# --------------------------------------------------------------------------- metrics, SSE


def test_metrics_parse_as_prometheus_text(tmp_path: Path, rec: Path) -> None:
    with daemon_server(tmp_path / "data") as (d, url), client(url) as c:
        (d.recordings / "a.mcap").write_bytes(rec.read_bytes())
        r = c.get("/metrics")
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
        fams = {f.name: f for f in text_string_to_metric_families(r.text)}
        assert fams["hilnav_replay_recordings"].samples[0].value == 1
        states = {s.labels["state"]: s.value for s in fams["hilnav_replay_sessions"].samples}
        assert states == dict.fromkeys(("ready", "running", "paused", "stopped", "finished", "error"), 0)
        assert "hilnav_replay_jobs" in fams


def test_sse_streams_job_changes(tmp_path: Path, rec: Path) -> None:
    with daemon_server(tmp_path / "data") as (d, url), client(url) as c:
        (d.recordings / "a.mcap").write_bytes(rec.read_bytes())
        t = SSEReader(url + "/events", "job", lambda m: m["job"]["state"] == "failed")
        t.start()
        assert t.ready.wait(10) and t.content_type.startswith("text/event-stream")
        jid = c.post("/jobs", json={"kind": "identify", "recording": "a.mcap"}).json()["id"]
        t.join(30)
        assert not t.is_alive()
        got = [m["job"] for m in t.got]
        assert [j["id"] for j in got] == [jid] * len(got)
        assert got[0]["state"] == "queued" and got[-1]["state"] == "failed"
        assert "running" in [j["state"] for j in got]
        r = c.get("/events", params={"session": "nope"})
        assert r.status_code == 404


# --------------------------------------------------------------------------- no request gives a 500


# what schemathesis (tests/test_replay_api_schema.py) does not send: bodies that are not JSON or
# have no content type, path values that try to escape or carry NUL bytes, garbage query values
BAD_VALUES = ["nope", "..%2F..%2Fetc", "x" * 300, "%00", "-1"]
BAD_BODIES: list = [None, "not json", "{\"truncated\": ", 12]


def test_malformed_requests_get_a_4xx_saying_what_to_fix(tmp_path: Path, rec: Path) -> None:
    """Every path and method of the schema with each bad path value, raw body and query value: a
    4xx whose detail is a sentence, never a 500."""
    with daemon_server(tmp_path / "data") as (d, url), client(url) as c:
        (d.recordings / "a.mcap").write_bytes(rec.read_bytes())
        schema = c.get("/openapi.json").json()
        n = 0
        details: set[str] = set()
        for path, methods in schema["paths"].items():
            if path == "/events":
                continue  # a stream, tested in the SSE tests
            for method, op in methods.items():
                for value in BAD_VALUES if "{" in path else [None]:
                    p = path
                    for prm in op.get("parameters", []):
                        if prm["in"] == "path":
                            p = p.replace("{" + prm["name"] + "}", value)
                    for body in BAD_BODIES if method in ("post", "put") else [None]:
                        kw = {"content": body} if isinstance(body, str) else (
                            {"json": body} if body is not None else {})
                        r = c.request(method.upper(), p, params={"after": "x", "limit": 0,
                                                                  "decode": "maybe"} if body else None, **kw)
                        n += 1
                        assert r.status_code < 500, (method, p, body, r.text)
                        if r.status_code >= 400:
                            detail = r.json()["detail"]
                            assert isinstance(detail, str) and len(detail) > 25, (method, p, body, detail)
                            details.add(detail.split(":")[0])
        assert n > 100
        assert c.get("/nope").json()["detail"].startswith("no such endpoint GET /nope")
        r = c.delete("/health")
        assert r.status_code == 405 and "not allowed" in r.json()["detail"]
        # spot checks of what the messages say
        r = c.post("/sessions", content="not json", headers={"Content-Type": "application/json"})
        assert r.status_code == 422 and "JSON" in r.json()["detail"] and "/docs" in r.json()["detail"]
        r = c.get("/recordings/..%2Fetc%2Fpasswd")
        assert r.status_code in (404, 422)
        r = c.get("/recordings/a..b.mcap")
        assert r.status_code == 422 and "is not allowed: use one file name" in r.json()["detail"]
        r = c.get("/sessions/x/events", params={"limit": 0})
        assert r.status_code == 422 and "limit" in r.json()["detail"]


def test_without_a_token_only_this_machine_may_ask(tmp_path: Path) -> None:
    """DNS rebinding (a foreign Host) and other sites' pages (a foreign Origin) are refused."""
    for h in ("127.0.0.1:8470", "localhost", "LOCALHOST:1", "[::1]:8470", "127.1.2.3"):
        assert security.host_ok(h), h
    for h in ("evil.example", "evil.example:8470", "10.0.0.1:80", "[2001:db8::1]:80", "", "127.0.0.1.evil"):
        assert not security.host_ok(h), h
    with daemon_server(tmp_path / "data") as (_d, url), client(url) as c:
        r = c.get("/health", headers={"Host": "evil.example:8470"})
        assert r.status_code == 421 and "not a loopback name" in r.json()["detail"]
        r = c.post("/jobs", json={"kind": "render", "scene": "static", "out": "a.mcap"},
                   headers={"Origin": "http://evil.example"})
        assert r.status_code == 403 and "cross-site" in r.json()["detail"]
        assert c.get("/jobs").json() == []
        assert c.get("/health", headers={"Origin": "null"}).status_code == 403  # a sandboxed frame
        assert c.get("/health", headers={"Origin": url}).status_code == 200
        # a form-style body is not taken as JSON (no cross-site 'simple request' can act)
        r = c.post("/jobs", content=b'{"kind": "render", "scene": "static", "out": "a.mcap"}',
                   headers={"Content-Type": "text/plain"})
        assert r.status_code == 422 and "Content-Type: application/json" in r.json()["detail"]
        assert c.get("/jobs").json() == []


def test_api_docs_work_offline(tmp_path: Path) -> None:
    with daemon_server(tmp_path / "data") as (_d, url), client(url) as c:
        page = c.get("/docs").text
        assert "cdn" not in page.lower() and "/static-offline-docs/swagger-ui-bundle.js" in page
        js = c.get("/static-offline-docs/swagger-ui-bundle.js")
        assert js.status_code == 200 and len(js.content) > 100_000
        assert c.get("/openapi.json").json()["info"]["title"] == "hilnav replay daemon"
