"""Replay sessions: what happens to the ports at the end (on_end release/hold), commands that
return their own acknowledgement (pause/seek/resume under a storm of status requests, a process
that does not answer), and frames discarded by the stale-reader flush counted per output.

Real parts: the session's own scheduler process, real ptys read through their links by readers in
this process (threads doing plain os.read, as a navigation computer would).
"""

from __future__ import annotations

import errno
import os
import select
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import replay.session as session_mod
from daq.hg1700 import decode_buffer
from hilnav.testing_replay import process_running, write_replay_recording
from replay.outputs import SETTLE_NS
from replay.session import CommandError, OutputSpec, Session, SessionConfig

NS = 1_000_000_000


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("rec") / "s.mcap"
    return path, write_replay_recording(path, 3.0, gnss=False)


class LinkReader(threading.Thread):
    """Opens a pty link and reads until the port hangs up (EIO / end of file) or ``stop``; with
    ``pause_after``, stops reading (fd kept open) after that many bytes for ``pause_s``."""

    def __init__(self, link: str, pause_after: int = 0, pause_s: float = 0.0) -> None:
        super().__init__(daemon=True)
        self.fd = os.open(link, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        self.data = bytearray()
        self.hangup: str | None = None  # "EIO" or "EOF" once the other side closed
        self.pause_after, self.pause_s = pause_after, pause_s
        self.stop = threading.Event()
        self.t_hangup = 0.0

    def run(self) -> None:
        paused = False
        while not self.stop.is_set():
            if self.pause_after and not paused and len(self.data) >= self.pause_after:
                paused = True
                time.sleep(self.pause_s)  # not reading, port still open: a reader that stalled
            r, _, _ = select.select([self.fd], [], [], 0.05)
            if not r:
                continue
            try:
                chunk = os.read(self.fd, 512 if self.pause_after and not paused else 65536)
            except BlockingIOError:
                continue
            except OSError as exc:
                self.hangup = errno.errorcode.get(exc.errno or 0, str(exc.errno))
                self.t_hangup = time.monotonic()
                return
            if not chunk:
                self.hangup = "EOF"
                self.t_hangup = time.monotonic()
                return
            self.data += chunk

    def close(self) -> None:
        self.stop.set()
        self.join(5)
        os.close(self.fd)


def _play_to_end(s: Session) -> tuple[LinkReader, int]:
    """A reader on the session's imu link, the session started and played to its end; (reader,
    the session process's pid)."""
    reader = LinkReader(s.ports["imu"])
    reader.start()
    pid = s.status(fresh=True)["pid"]
    s.start()
    assert s.wait(20)
    return reader, pid


def test_release_at_the_end_hangs_up_the_reader_and_ends_the_process(rec, tmp_path):
    path, src = rec
    cfg = SessionConfig(recording=path, outputs=[OutputSpec(name="imu", kind="pty")], run_dir=tmp_path,
                        rate=3.0, on_end="release")  # the daemon's and play's default
    events: list[dict] = []
    with Session(cfg, on_event=events.append) as s:
        link = s.ports["imu"]
        reader, pid = _play_to_end(s)
        reader.join(10)
        assert reader.hangup in ("EIO", "EOF"), reader.hangup  # the link hung up on its own
        assert not Path(link).exists()  # and is gone
        t0 = time.monotonic()
        while (process_running(pid) or not s.released) and time.monotonic() - t0 < 10:
            time.sleep(0.05)
        assert not process_running(pid) and s.released
        st = s.status()  # the last status stays readable
        assert st["state"] == "finished" and st["outputs"]["imu"]["frames"] == src["imu"][1].size
        with pytest.raises(CommandError, match="has ended"):
            s.seek(1.0)
        assert s.status(fresh=True)["state"] == "finished"  # no process to ask: the last snapshot
    reader.close()
    assert bytes(reader.data) == src["imu"][0]  # everything was delivered before the hang-up
    kinds = [e["kind"] for e in events]
    assert kinds[-1] == "ports-released" and link in events[-1]["detail"]


def test_hold_keeps_the_ports_open_and_silent_until_close(rec, tmp_path):
    path, src = rec
    cfg = SessionConfig(recording=path, outputs=[OutputSpec(name="imu", kind="pty")], run_dir=tmp_path,
                        rate=3.0, on_end="hold")
    s = Session(cfg)
    link = s.ports["imu"]
    reader, pid = _play_to_end(s)
    time.sleep(1.0)  # well past the end: the reader has seen neither a hang-up nor new bytes
    n = len(reader.data)
    assert reader.hangup is None and reader.is_alive()
    assert Path(link).is_symlink() and process_running(pid) and not s.released
    assert s.status(fresh=True)["state"] == "finished"  # the process still answers
    time.sleep(0.3)
    assert len(reader.data) == n == len(src["imu"][0])
    s.close()  # now the ports go
    reader.join(10)
    assert reader.hangup in ("EIO", "EOF") and not Path(link).exists()
    reader.close()


def test_commands_return_their_own_acknowledgement_under_a_status_storm(rec, tmp_path):
    """pause/seek/resume back to back while another thread asks for fresh snapshots as fast as it
    can: each command returns the snapshot taken after it (a snapshot that was on its way, such as
    the storm's, would show the state before)."""
    path, _src = rec
    cfg = SessionConfig(recording=path, outputs=[OutputSpec(name="imu", kind="pty")], run_dir=tmp_path,
                        loop=True)
    with Session(cfg) as s:
        s.start()
        stop = threading.Event()
        storm = {"n": 0}

        def hammer() -> None:
            while not stop.is_set():
                s.status(fresh=True)
                storm["n"] += 1

        threads = [threading.Thread(target=hammer, daemon=True) for _ in range(2)]
        for t in threads:
            t.start()
        try:
            targets = np.round(np.linspace(0.1, 2.9, 25), 3)
            for k, t_s in enumerate(targets):
                st = s.pause()
                assert st["state"] == "paused", (k, st["state"])
                p = st["position_s"]
                st = s.seek(float(t_s))
                assert st["state"] == "paused" and st["position_s"] == pytest.approx(t_s, abs=1e-6), (k, st)
                st = s.resume()
                assert st["state"] == "running", (k, st["state"])
                assert p >= 0
            st = s.stop()
            assert st["state"] == "stopped"
        finally:
            stop.set()
            for t in threads:
                t.join(5)
        assert storm["n"] > 50  # the storm did overlap the commands


def test_a_command_the_process_does_not_answer_is_a_clear_error(rec, tmp_path, monkeypatch):
    path, _src = rec
    cfg = SessionConfig(recording=path, outputs=[OutputSpec(name="imu", kind="pty")], run_dir=tmp_path,
                        loop=True, realtime=False)
    with Session(cfg) as s:
        s.start()
        pid = s.status(fresh=True)["pid"]
        monkeypatch.setattr(session_mod, "COMMAND_TIMEOUT_S", 0.5)
        os.kill(pid, signal.SIGSTOP)  # a process that cannot answer (an overloaded host, a debugger)
        try:
            t0 = time.monotonic()
            with pytest.raises(CommandError, match=r"pause: .* did not acknowledge within 0.5 s.*check its"):
                s.pause()
            assert time.monotonic() - t0 < 2.0
        finally:
            os.kill(pid, signal.SIGCONT)
        # the command was delivered: it takes effect late, and the next command gets its own answer
        monkeypatch.setattr(session_mod, "COMMAND_TIMEOUT_S", 15.0)
        st = s.status(fresh=True)
        assert st["state"] == "paused"
        assert s.resume()["state"] == "running"


def test_frames_discarded_by_the_stale_reader_flush_are_counted(rec, tmp_path):
    """A reader that stops reading for 1.5 s (port kept open): what the flush discarded is counted
    as frames (unsent, unsent_flushed) and bytes, and agrees with what the reader did not get."""
    path, src = rec
    data, offs, _t = src["imu"]
    cfg = SessionConfig(recording=path, outputs=[OutputSpec(name="imu", kind="pty")], run_dir=tmp_path)
    with Session(cfg) as s:
        reader = LinkReader(s.ports["imu"], pause_after=8000, pause_s=1.5)
        reader.start()
        s.start()
        assert s.wait(20)
        st = s.status()["outputs"]["imu"]
    reader.join(10)
    reader.close()
    got = bytes(reader.data)
    _frames, stats = decode_buffer(got)
    n_got = int(stats.frames)
    missing_bytes = len(data) - len(got)
    # 1.5 s at 600 Hz is 900 frames; the line discipline's 4 KiB queue and the pty's buffer keep
    # some of them for the reader when it comes back
    assert st["unsent_flushed"] > 300 and st["unsent"] >= st["unsent_flushed"]
    assert st["frames"] == offs.size  # all were written; the flush discarded some unread
    # bytes: within what was written in the kernel's hand-over window (SETTLE_NS at 14.4 kB/s,
    # where reading and not reading look alike to the writer; see test_replay_peers)
    window = 14_400 * SETTLE_NS / NS
    assert abs(st["unsent_bytes"] - missing_bytes) <= window + 44, (st, missing_bytes)
    # frames: the same bytes counted as frames (20-44 B, 24 B on average), within that window
    # and the frames the cuts split (which the reader cannot decode either)
    assert abs((offs.size - st["unsent"]) - n_got) <= window / 20 + 4, (offs.size, st["unsent"], n_got)
    assert abs(st["unsent_flushed"] - st["unsent_bytes"] / 24) <= window / 20 + 4


def test_play_exits_at_the_end_or_holds_the_ports_until_a_signal(rec, tmp_path):
    import subprocess
    import sys

    path, _src = rec
    base = [sys.executable, "-m", "hilnav", "replay", "play", str(path), "--rate", "4",
            "--imu", f"pty:{tmp_path / 'imu'}"]
    done = subprocess.run(base, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "finished" in done.stdout.splitlines()[-1] and not (tmp_path / "imu").exists()
    p = subprocess.Popen([*base, "--hold"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = []
        while not lines or "holding the ports open" not in lines[-1]:
            line = p.stdout.readline()  # type: ignore[union-attr]
            assert line, (lines, p.stderr.read())  # type: ignore[union-attr]
            lines.append(line)
        assert "finished" in lines[-2]
        time.sleep(0.5)
        assert (tmp_path / "imu").is_symlink() and p.poll() is None  # still there, still running
        p.send_signal(signal.SIGTERM)
        _out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert not (tmp_path / "imu").exists()


class SlowReader(LinkReader):
    """Reads ``chunk`` bytes every ``every_s``: a reader slower than a fast-forwarded stream."""

    def __init__(self, link: str, chunk: int, every_s: float) -> None:
        super().__init__(link)
        self.chunk, self.every_s = chunk, every_s

    def run(self) -> None:
        while not self.stop.is_set():
            time.sleep(self.every_s)
            try:
                chunk = os.read(self.fd, self.chunk)
            except BlockingIOError:
                continue
            except OSError as exc:
                self.hangup = errno.errorcode.get(exc.errno or 0, str(exc.errno))
                return
            if not chunk:
                self.hangup = "EOF"
                return
            self.data += chunk


def _play_to_release(cfg: SessionConfig, make_reader) -> tuple[dict, bytes]:
    """Play ``cfg`` (on_end="release") to its end with ``make_reader(link)`` on its imu link, until
    the ports are released: (the imu output's final status, the bytes the reader got)."""
    with Session(cfg) as s:
        reader = make_reader(s.ports["imu"])
        reader.start()
        s.start()
        assert s.wait(60)
        t0 = time.monotonic()
        while not s.released and time.monotonic() - t0 < 60:
            time.sleep(0.05)
        assert s.released
        st = s.status()["outputs"]["imu"]
    reader.join(10)
    reader.close()
    return st, bytes(reader.data)


@pytest.mark.parametrize("chunk,every_s", [(512, 0.004), (1024, 0.1)])
def test_release_waits_for_a_slow_reader_and_counts_what_it_never_read(rec, tmp_path, chunk, every_s):
    """At 3x the stream is 43 kB/s; a reader taking 512 B every 4 ms (128 kB/s) keeps up, one taking
    1 KiB every 100 ms (10 kB/s) falls behind. At the end the session waits while the reader is seen
    reading, then releases the ports: every byte was either received, in order, or counted."""
    path, src = rec
    data = src["imu"][0]
    n = src["imu"][1].size
    cfg = SessionConfig(recording=path, outputs=[OutputSpec(name="imu", kind="pty")], run_dir=tmp_path,
                        rate=3.0, on_end="release")
    st, got = _play_to_release(cfg, lambda link: SlowReader(link, chunk, every_s))
    # every frame was written or refused (a full pty), and the refused ones are counted
    assert st["frames"] + st["unsent"] - st["unsent_flushed"] == n, st
    if every_s < 0.01:  # it keeps up: all of it, nothing counted
        assert got == data and st["unsent"] == 0 and st["unsent_bytes"] == 0, st
    else:
        missing = len(data) - len(got)
        assert missing > 20_000 and st["unsent_flushed"] > 0
        # nothing vanished uncounted; the count can exceed what is missing, because on a pty a
        # reader slower than the stream keeps the 4 KiB queue full and looks like one that stopped
        assert st["unsent_bytes"] >= missing - 44, (st, missing)
        assert data.startswith(got[:4096])  # what it got first is the stream's start, unaltered


def test_fast_session_counts_every_byte_a_stalled_reader_never_got(rec, tmp_path):
    """As fast as possible, a reader that stalls for 1.5 s (fd open) after 8 kB: the session waits
    stale_s for room, then drops what is queued — read out through its own end of the pty, so the
    count is exact — and at the end (release) discards the rest the same way. Every byte of the
    stream is either received, in order, or counted: nothing more, nothing less."""
    path, src = rec
    data, offs, _t = src["imu"]
    cfg = SessionConfig(recording=path, outputs=[OutputSpec(name="imu", kind="pty")], run_dir=tmp_path,
                        fast=True, on_end="release", stale_s=0.3)
    st, got = _play_to_release(cfg, lambda link: LinkReader(link, pause_after=8000, pause_s=1.5))
    assert st["unsent_bytes"] > 0 and len(got) >= 8000
    assert len(got) + st["unsent_bytes"] == len(data), (len(got), st["unsent_bytes"], len(data))
    # frames: each is received whole, or counted (a frame cut by a drop counts once, and the
    # reader cannot decode it either)
    _f, stats = decode_buffer(got)
    assert int(stats.frames) + st["unsent"] >= offs.size
    assert int(stats.frames) + st["unsent"] <= offs.size + 2
