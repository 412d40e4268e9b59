"""The operator page in a real headless browser: Debian's chromium driven by playwright, against
the real daemon on 127.0.0.1. A session is created from the page's form, then clicked through
start, pause, a fault toggle, resume and stop; each click is checked on the page AND on the server.

Skips when /usr/bin/chromium is absent, except in CI (CI=true), where that is a failure.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest
from test_replay_api_helpers import client, daemon_server, render_with_can, wait_for

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
SCREENSHOT = os.environ.get("HILNAV_PAGE_SCREENSHOT")  # a path: save a screenshot there (development)


def _browser_or_skip():
    if not Path(CHROMIUM).exists():
        if os.environ.get("CI") == "true":
            pytest.fail(f"{CHROMIUM} is missing in CI: .ci/run must install Debian's chromium")
        pytest.skip(f"{CHROMIUM} not installed (apt-get install chromium)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        if os.environ.get("CI") == "true":
            raise
        pytest.skip("playwright is not installed (it is in the test extra: pip install -e '.[test]')")
    return sync_playwright


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return render_with_can(tmp_path_factory.mktemp("rec"), 4.0)


def test_operator_clicks_a_session_through_start_pause_fault_stop(tmp_path: Path, rec: Path) -> None:
    sync_playwright = _browser_or_skip()
    profile = tempfile.mkdtemp(prefix="hilnav-chromium-")
    try:
        with daemon_server(tmp_path / "data") as (d, url), client(url) as c, sync_playwright() as pw:
            (d.recordings / "pattern.mcap").write_bytes(rec.read_bytes())
            ctx = pw.chromium.launch_persistent_context(profile, executable_path=CHROMIUM, headless=True,
                                                        args=ARGS, viewport={"width": 1280, "height": 1000})
            page = ctx.new_page()
            page.set_default_timeout(10_000)
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url + "/")
            page.wait_for_selector("#live.online", timeout=10_000)  # the SSE stream is open
            page.wait_for_selector("#new-recording option[value='pattern.mcap']", state="attached")
            page.check("input[name='out-can']")
            page.check("#new-loop")
            page.fill("#new-rate", "1")
            page.click("#create")
            page.wait_for_selector("#message:text('created')")
            page.wait_for_selector("#detail:not([hidden])")
            page.wait_for_selector("#d-state:text('ready')")
            sessions = c.get("/sessions").json()
            assert len(sessions) == 1
            sid = sessions[0]["id"]
            assert sessions[0]["request"]["loop"] is True
            assert set(sessions[0]["ports"]) == {"imu", "gnss", "can"}
            assert page.inner_text("#d-id") == sid
            assert page.inner_text("#sessions tbody").count(sid) == 1

            page.click("#btn-start")
            page.wait_for_selector("#d-state:text('running')")
            assert c.get(f"/sessions/{sid}").json()["state"] == "running"
            # live status: counters per output grow and the plots get drawn
            wait_for(lambda: int(page.inner_text("#counters tr[data-output='imu'] td:nth-child(2)")
                                 .replace(",", "") or 0) > 300, timeout=15)
            assert page.locator("#counters tbody tr").count() == 3
            wait_for(lambda: page.evaluate("""() => {
                const c = document.getElementById('plot-rate'), x = c.getContext('2d');
                const px = x.getImageData(48, 4, c.width - 52, c.height - 26).data;
                let n = 0; for (let i = 0; i < px.length; i += 4) if (px[i + 3] && px[i] < 120) n++;
                return n > 50; }"""), timeout=10)  # a coloured frame-rate line, not only the grid

            page.click("#btn-pause")
            page.wait_for_selector("#d-state:text('paused')")
            assert c.get(f"/sessions/{sid}").json()["state"] == "paused"
            assert page.is_disabled("#btn-pause") and page.is_enabled("#btn-resume")
            page.fill("#seek-t", "2.5")
            page.click("#btn-seek")
            page.wait_for_selector("#d-position:text('2.5 /')")
            assert c.get(f"/sessions/{sid}").json()["status"]["position_s"] == 2.5

            page.fill("#fault-p", "0.5")
            page.check("#fault-imu-drop")
            page.wait_for_selector("#message:text('drop on imu on')")
            s = c.get(f"/sessions/{sid}").json()
            assert s["faults"] == [{"output": "imu", "kind": "drop", "probability": 0.5, "seed": 1,
                                    "at_s": None, "duration_s": None, "params": {}}]
            page.click("#btn-resume")
            page.wait_for_selector("#d-state:text('running')")
            wait_for(lambda: c.get(f"/sessions/{sid}").json()["status"]["outputs"]["imu"]
                     ["faults_injected"] > 10, timeout=15)
            wait_for(lambda: int(page.inner_text("#counters tr[data-output='imu'] td:nth-child(9)")
                                 .replace(",", "") or 0) > 10, timeout=10)  # the page shows them too
            if SCREENSHOT:
                page.screenshot(path=SCREENSHOT, full_page=True)

            page.click("#btn-stop")
            page.wait_for_selector("#d-state:text('stopped')")
            assert c.get(f"/sessions/{sid}").json()["state"] == "stopped"
            assert page.is_disabled("#btn-start") and page.is_disabled("#btn-stop")
            page.wait_for_selector(f"#sessions tr[data-id='{sid}'] .badge.stopped")
            # the session releases its ports once stopped (on_end "release", the default): its process
            # closes them and exits, which takes a moment after the state shows
            wait_for(lambda: c.get(f"/sessions/{sid}").json()["live"] is False, timeout=15)
            # a refused command is shown with the daemon's reason
            page.evaluate("command('start')")  # what the (disabled) Start button would send
            page.wait_for_selector("#message.error")
            assert "no longer live" in page.inner_text("#message")
            # a job from the page: its failure (an unknown scene) is shown with the command's reason
            page.fill("#job-scene", "no-such-scene")
            page.fill("#job-out", "x.mcap")
            page.click("#render")
            page.wait_for_selector("#jobs .badge.failed", timeout=30_000)
            assert "no-such-scene" in page.inner_text("#message")
            assert [j["state"] for j in c.get("/jobs").json()] == ["failed"]
            events = page.inner_text("#d-events")
            assert "paused" in events and "stopped" in events
            assert errors == []
            ctx.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)
