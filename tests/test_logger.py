"""The logger end to end with real parts: writer processes → ptys / slcan-over-pty → logger process → MCAP.

Peers are separate processes (``python -m hilnav.testing``): an HG1700-style byte feeder and an
slcan adapter emulator on pty masters; the logger is ``python -m daq.record_cli`` (the same
handler as ``hilnav daq record``) with python-can's real ``slcan`` interface on the slave side.
Send times (CLOCK_MONOTONIC, stamped before each write) are compared with the recorded
receive times through the host-clock mapping stored in the recording.
"""

from __future__ import annotations

import contextlib
import io
import os
import resource
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from daq.gnss_stream import split_gnss
from daq.hg1700 import decode_buffer
from daq.logger import Logger, status_stream
from daq.record_cli import main as record_main
from daq.recording import RecordingReader
from daq.source_specs import parse_serial_spec
from hilnav.testing import PtyLink, can_traffic, gnss_mixed_traffic, hg1700_traffic, save_frames, start_peer
from nav.exceptions import HilnavError

NS = 1_000_000_000
REPO = Path(__file__).resolve().parents[1]


def logger_proc(args: list[str], **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "daq.record_cli", *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def wait_for(path: Path, proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    """Until the logger created its file (all sources are open by then) or died."""
    t_end = time.monotonic() + timeout_s
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError(f"logger exited early ({proc.returncode}): {proc.stderr.read()}")
        assert time.monotonic() < t_end, "logger did not start"
        time.sleep(0.01)
    time.sleep(0.2)  # reader threads start right after the file's header is written


def finish_peer(proc: subprocess.Popen, timeout_s: float = 30.0) -> str:
    out, err = proc.communicate(timeout=timeout_s)
    assert proc.returncode == 0, err
    return out


def stop_peer(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()  # the peer saves its send times on SIGTERM
    proc.communicate(timeout=10)


def serial_writer(
    tmp_path: Path, link: str, frames: str, rate_bps: int, sent: str, go: Path, *extra: str
) -> subprocess.Popen:
    """A ``serial-writer`` peer: feeds tmp_path/frames to the pty tmp_path/link at rate_bps once
    ``go`` exists, saving its send times to tmp_path/sent; ``extra`` are further peer options."""
    return start_peer(
        [
            "serial-writer",
            "--link",
            str(tmp_path / link),
            "--frames",
            str(tmp_path / frames),
            "--rate-bps",
            str(rate_bps),
            "--sent",
            str(tmp_path / sent),
            "--go-file",
            str(go),
            *extra,
        ]
    )


def mono_of(reader: RecordingReader, utc_ns: np.ndarray) -> np.ndarray:
    """Recorded host times (UTC ns) back to CLOCK_MONOTONIC via the mapping in the recording."""
    hc = reader.metadata["host_clock"]
    return np.asarray(utc_ns, np.int64) - (int(hc["t0_utc_ns"]) - int(hc["t0_mono_ns"]))


def frame_receive_times(
    data_len: int, frame_off: np.ndarray, chunk_offsets: np.ndarray, chunk_t: np.ndarray
) -> np.ndarray:
    """Receive time of each frame = time of the read that delivered its last byte."""
    ends = np.append(frame_off[1:], data_len) - 1
    idx = np.searchsorted(chunk_offsets, ends, side="right") - 1
    return chunk_t[idx]


def test_three_sources_across_processes_sigint_finishes_file(tmp_path):
    """IMU bytes over a pty, CAN over slcan-on-pty, GNSS NMEA over a pty: one logger, one clock, Ctrl-C."""
    imu, imu_off = hg1700_traffic(6000)  # 10 s of slots, sent at 100 kB/s ≈ 1.4 s
    save_frames(tmp_path / "imu.npz", imu, imu_off)
    gps = gnss_mixed_traffic(40)  # GGA + RMC + UBX NAV-PVT per 10 Hz epoch, as a u-blox receiver sends
    gps_off = np.array([piece.offset for piece in split_gnss(gps)[0]], dtype=np.int64)
    assert gps_off.size == 120
    save_frames(tmp_path / "gps.npz", gps, gps_off)
    cf = can_traffic(2000, extended_every=5)
    np.savez(tmp_path / "can.npz", **cf)
    go = tmp_path / "go"
    out = tmp_path / "drive.mcap"
    w_imu = serial_writer(tmp_path, "ttyIMU", "imu.npz", 100000, "imu_sent.npz", go, "--linger-s", "60")
    w_gps = serial_writer(tmp_path, "ttyGPS", "gps.npz", 11520, "gps_sent.npz", go, "--linger-s", "60")
    w_can = start_peer(
        [
            "slcan-peer",
            "--link",
            str(tmp_path / "ttyCAN"),
            "--frames",
            str(tmp_path / "can.npz"),
            "--rate-fps",
            "2000",
            "--sent",
            str(tmp_path / "can_sent.npz"),
            "--go-file",
            str(go),
            "--linger-s",
            "60",
        ]
    )
    lg = logger_proc(
        [
            "-o",
            str(out),
            "--note",
            "test drive 1",
            "--serial",
            f"imu={tmp_path / 'ttyIMU'}@1000000:profile=hg1700-ag58",
            "--can",
            f"imu_can=slcan:{tmp_path / 'ttyCAN'}@1000000:sleep_after_open=0",
            "--gnss",
            f"gps={tmp_path / 'ttyGPS'}@115200:proto=mixed",
        ]
    )
    try:
        wait_for(out, lg)
        go.touch()
        assert w_imu.stdout.readline().startswith("sent 6000")  # the peers stay until told to go
        assert w_gps.stdout.readline().startswith("sent 120")
        assert w_can.stdout.readline().startswith("sent 2000")  # all CAN frames are on the wire
        time.sleep(1.0)
        lg.send_signal(signal.SIGINT)
        _, err = lg.communicate(timeout=20)
    finally:
        for p in (w_imu, w_gps, w_can, lg):
            if p.poll() is None:
                p.kill()
                p.communicate()
    for p in (w_imu, w_gps, w_can):
        stop_peer(p)
    assert lg.returncode == 0, err
    assert "stopped (signal SIGINT)" in err
    summary = {
        ln.split(":")[1].strip(): ln for ln in err.splitlines() if ln.count(":") >= 2 and "kind=" in ln
    }
    assert (
        "frames=6000 checksum_errors=0 gaps=0 resyncs=0" in summary["imu"]
    )  # the status decoders saw it all
    assert "frames=120 checksum_errors=0" in summary["gps"] and "frames=2000" in summary["imu_can"]
    assert "bytes=16000" in summary["imu_can"]  # CAN payload bytes: 2000 frames × 8

    r = RecordingReader(out)  # a finished file: opens without recovery
    assert set(r.sources) == {"imu", "imu_can", "gps"}
    assert r.sources["imu"].kind == "imu-serial" and r.sources["imu"].settings["baud_bps"] == 1_000_000
    assert r.sources["imu"].settings["profile"] == "hg1700-ag58"
    assert r.sources["gps"].kind == "gnss-mixed" and r.sources["imu_can"].kind == "can"
    assert r.metadata["recording"]["note"] == "test drive 1"
    hc = r.metadata["host_clock"]
    assert abs(int(hc["t0_utc_ns"]) - time.time_ns()) < 600 * NS

    # IMU: every frame intact, in order, read times monotonic and never before the send time
    data, ch_off, ch_t = r.read_bytes("imu")
    assert data == imu
    assert np.all(np.diff(ch_t) >= 0) and np.all(np.diff(ch_off) > 0)
    frames, st = decode_buffer(data)
    assert len(frames) == 6000 and st.checksum_errors == 0 and st.counter_gaps == 0 and st.resyncs == 0
    sent = np.load(tmp_path / "imu_sent.npz")["sent_mono_ns"]
    rx = mono_of(r, frame_receive_times(len(data), imu_off, ch_off, ch_t))
    lat = rx - sent
    assert lat.min() >= -int(hc["uncertainty_ns"]) - 1, "a frame was stamped before it was sent"
    assert np.median(lat) < 0.2 * NS

    gdata, _, g_t = r.read_bytes("gps")
    assert gdata == gps and np.all(np.diff(g_t) >= 0)

    # CAN over slcan: ids, extended flags and data as sent, per-frame host times
    c = r.read_can("imu_can")
    n = c["arb_id"].size
    assert n == 2000
    assert np.array_equal(c["arb_id"], cf["arb_id"])
    assert np.array_equal(c["data"], cf["data"]) and np.array_equal(c["dlc"], cf["dlc"])
    assert np.array_equal(c["flags"] & 1, cf["flags"])
    assert np.all(np.diff(c["t_ns"]) >= 0)
    csent = np.load(tmp_path / "can_sent.npz")["sent_mono_ns"]
    clat = mono_of(r, c["t_ns"]) - csent
    assert clat.min() >= -int(hc["uncertainty_ns"]) - 1 and np.median(clat) < 0.2 * NS
    assert np.all(
        c["hw_t_ns"] == -1
    )  # slcan has no time stamp of its own (the adapter's ms counter is not one)
    assert not [e for e in r.events() if e.kind == "source-lost"]


def test_sigkill_loses_at_most_the_last_second(tmp_path):
    """SIGKILL mid-run: the recovered file holds every frame sent more than ~1 s before the kill."""
    from daq.recover import recover

    imu, imu_off = hg1700_traffic(30000)  # ≈ 7 s at 100 kB/s: still sending when the logger dies
    save_frames(tmp_path / "imu.npz", imu, imu_off)
    go = tmp_path / "go"
    out = tmp_path / "killed.mcap"
    w = serial_writer(tmp_path, "ttyIMU", "imu.npz", 100000, "sent.npz", go)
    lg = logger_proc(["-o", str(out), "--quiet", "--serial", f"imu={tmp_path / 'ttyIMU'}@1000000"])
    try:
        wait_for(out, lg)
        go.touch()
        time.sleep(2.6)
        t_kill = time.monotonic_ns()
        lg.kill()
        lg.communicate(timeout=10)
    finally:
        if lg.poll() is None:
            lg.kill()
        stop_peer(w)
    sent = np.load(tmp_path / "sent.npz")["sent_mono_ns"]
    fixed = tmp_path / "fixed.mcap"
    recover(out, fixed)
    r = RecordingReader(fixed)
    data = r.read_bytes("imu")[0]
    assert len(data) > 0 and data == imu[: len(data)]  # an intact prefix: nothing torn or reordered
    frames, st = decode_buffer(data)
    n_kept = len(frames)
    # flush period 1 s; 0.25 s allowance for the reader's own latency and scheduling on a shared VM
    must_have = int(np.count_nonzero((sent >= 0) & (sent < t_kill - int(1.25 * NS))))
    assert must_have > 3000
    assert n_kept >= must_have, f"kept {n_kept} frames, but {must_have} were sent > 1.25 s before the kill"
    assert st.checksum_errors == 0


def test_pty_dropped_and_replugged_then_sigterm(tmp_path):
    """The IMU's pty vanishes mid-run (EIO) and comes back: events, nothing lost, SIGTERM → exit 0."""
    imu, imu_off = hg1700_traffic(6000)
    save_frames(tmp_path / "imu.npz", imu, imu_off)
    go = tmp_path / "go"
    out = tmp_path / "replug.mcap"
    w = serial_writer(
        tmp_path, "ttyIMU", "imu.npz", 100000, "sent.npz", go,
        "--drop-after-s", "0.7", "--quiet-before-drop-s", "0.2",
        "--drop-gap-s", "0.3", "--resume-after-s", "1.2",
    )  # fmt: skip
    lg = logger_proc(["-o", str(out), "--serial", f"imu={tmp_path / 'ttyIMU'}@1000000"])
    try:
        wait_for(out, lg)
        go.touch()
        peer_out = w.stdout.readline()
        assert peer_out.startswith("reopened")
        assert w.stdout.readline().startswith("sent 6000")
        time.sleep(0.3)
        lg.send_signal(signal.SIGTERM)
        _, err = lg.communicate(timeout=20)
    finally:
        for p in (w, lg):
            if p.poll() is None:
                p.kill()
                p.communicate()
    assert lg.returncode == 0, err
    assert "stopped (signal SIGTERM)" in err and "losses=1 reopens=1" in err
    k_drop = int(peer_out.split("reopened ")[1].split()[0])  # frames sent before the pty vanished
    assert 500 < k_drop < 6000
    r = RecordingReader(out)
    ev = [(e.kind, e.source) for e in r.events() if e.kind.startswith("source-")]
    assert ev == [("source-lost", "imu"), ("source-reopened", "imu")]
    lost_t, reopen_t = (e.t_ns for e in r.events() if e.kind.startswith("source-"))
    data, ch_off, ch_t = r.read_bytes("imu")
    assert data == imu  # before the loss and after the re-plug, byte for byte
    cut = int(imu_off[k_drop])
    i_cut = int(np.searchsorted(ch_off, cut))
    assert ch_off[i_cut] == cut  # the first read after the re-plug starts at the first re-sent frame
    assert ch_t[i_cut - 1] <= lost_t < reopen_t <= ch_t[i_cut]
    frames, st = decode_buffer(data)
    assert len(frames) == 6000 and st.checksum_errors == 0


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--serial", "imu=/dev/null@92160O"], "bad baud rate '92160O'"),
        (["--can", "c=nosuchcan:can0@500000"], "unknown CAN interface 'nosuchcan'"),
        (["--serial", "imu=/dev/null@921600:profile=hg1800"], "unknown profile 'hg1800'"),
        (["--serial", "imu=/nonexistent/ttyUSB9@921600"], "cannot open --serial"),
        (["--gnss", "g=/nonexistent/ttyACM9@115200", "--serial", "imu=loop://"], "cannot open --gnss"),
        (["--serial", "a=loop://", "--serial", "a=loop://"], "used twice: a"),
        ([], "no sources given"),
        (["--serial", "a=loop://", "--duration", "-1"], "--duration must be > 0"),
    ],
)
def test_bad_input_is_one_line_before_anything_is_recorded(tmp_path, capsys, args, needle):
    out = tmp_path / "x.mcap"
    assert record_main(["-o", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hilnav: error: ") and needle in err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_existing_output_is_not_overwritten(tmp_path, capsys):
    out = tmp_path / "x.mcap"
    out.write_bytes(b"precious")
    assert record_main(["-o", str(out), "--serial", "a=loop://"]) == 2
    assert "output file exists" in capsys.readouterr().err
    assert out.read_bytes() == b"precious"


def _feeder(
    link: PtyLink, data: bytes, stop: threading.Event, chunk: int = 4096, pause_s: float = 0.0
) -> None:
    i = 0
    while not stop.is_set() and i < len(data):
        link.write_all(data[i : i + chunk])
        i += chunk
        if pause_s:
            time.sleep(pause_s)


def test_status_line_on_a_tty_counts_errors_and_duration_stops(tmp_path):
    """Status on a real TTY (a pty): per-source frames/s, B/s, checksum errors, gaps; --duration stops."""
    imu, off = hg1700_traffic(3000)
    buf = bytearray(imu)
    for k in (100, 700, 1300):  # corrupt one byte inside three frames
        buf[int(off[k]) + 5] ^= 0xFF
    link = PtyLink(tmp_path / "ttyIMU")
    m, s = os.openpty()
    tty_out = os.fdopen(s, "w")
    stop = threading.Event()
    try:
        assert status_stream(False, tty_out) is tty_out
        assert status_stream(True, tty_out) is None
        assert status_stream(False, io.StringIO()) is None
        lg = Logger(
            tmp_path / "s.mcap",
            [parse_serial_spec(f"imu={link.link}@1000000")],
            duration_s=2.6,
            status=status_stream(False, tty_out),
        )
        th = threading.Thread(target=_feeder, args=(link, bytes(buf), stop, 720, 0.01), daemon=True)

        def start_feeding(_lg: Logger) -> None:  # after the port is open (opening flushes its input)
            if th.ident is None:
                th.start()

        lg.on_tick = start_feeding
        t0 = time.monotonic()
        res = lg.run()
        elapsed = time.monotonic() - t0
        screen = os.read(m, 65536).decode()
    finally:
        stop.set()
        link.close()
        tty_out.close()
        os.close(m)
    assert res.stop_reason == "duration" and 2.5 < elapsed < 6
    lines = [x for x in screen.split("\r") if x.strip()]
    assert len(lines) >= 1 and "imu " in lines[-1] and "fr/s" in lines[-1] and "B/s" in lines[-1]
    last = lines[-1]
    assert "ck 3" in last and "gap 3" in last
    assert res.sources["imu"]["checksum_errors"] == 3 and res.sources["imu"]["frames"] == 2997
    r = RecordingReader(tmp_path / "s.mcap")
    assert bytes(r.read_bytes("imu")[0]) == bytes(buf)  # corrupt bytes are stored as they arrived
    assert any(e.kind == "decode-errors" and "checksum" in e.text for e in r.events())


def _can_mount_tmpfs(path: Path) -> bool:
    if os.geteuid() != 0:
        return False
    return (
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=320k", "tmpfs", str(path)], capture_output=True
        ).returncode
        == 0
    )


def test_disk_full_is_a_clear_error_and_the_file_stays_readable(tmp_path):
    """ENOSPC on a small tmpfs (EFBIG from RLIMIT_FSIZE if mounting is not allowed): exit 2, readable file."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    mounted = _can_mount_tmpfs(mnt)
    imu, _ = hg1700_traffic(60000)  # 1.44 MB: several times the space available
    link = PtyLink(tmp_path / "ttyIMU")
    out = mnt / "full.mcap"
    stop = threading.Event()

    def limit() -> None:  # fallback only: the kernel's file-size limit gives EFBIG like a full disk
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, 300_000))

    lg = logger_proc(
        ["-o", str(out), "--quiet", "--serial", f"imu={link.link}@1000000"],
        preexec_fn=None if mounted else limit,
    )
    try:
        wait_for(out, lg)
        th = threading.Thread(target=_feeder, args=(link, imu, stop, 1440, 0.004), daemon=True)
        th.start()
        _, err = lg.communicate(timeout=40)
        stop.set()
        assert lg.returncode == 2, err
        assert err.startswith("hilnav: error: ") and "disk full" in err and err.count("\n") == 1
        # the writer ended the file validly: no pointer to `log recover` for a file that needs none
        assert "hilnav log recover" not in err and "readable up to the last flush" in err
        r = RecordingReader(out)  # readable as it is, up to the last flush
        data = r.read_bytes("imu")[0]
        assert 50_000 < len(data) < len(imu) and data == imu[: len(data)]
    finally:
        stop.set()
        if lg.poll() is None:
            lg.kill()
            lg.communicate()
        link.close()
        if mounted:
            with contextlib.suppress(Exception):
                subprocess.run(["umount", str(mnt)], check=False)


def test_logger_rejects_missing_folder(tmp_path):
    with pytest.raises(HilnavError, match="does not exist"):
        Logger(tmp_path / "no" / "x.mcap", [parse_serial_spec("a=loop://")])


def test_hilnav_console_script_records_a_pyserial_url_for_a_duration(tmp_path):
    """`hilnav daq record` (the installed script) with a socket:// pyserial URL source and --duration."""
    import shutil
    import socket

    exe = shutil.which("hilnav", path=str(Path(sys.executable).parent))
    assert exe is not None
    imu, _ = hg1700_traffic(1200)
    srv = socket.create_server(("127.0.0.1", 0))
    port = srv.getsockname()[1]

    def serve() -> None:
        conn, _ = srv.accept()
        with conn:
            time.sleep(0.5)  # pyserial's open discards what is already waiting (reset_input_buffer)
            for i in range(0, len(imu), 1440):
                conn.sendall(imu[i : i + 1440])
                time.sleep(0.01)
            time.sleep(5)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    out = tmp_path / "url.mcap"
    res = subprocess.run(
        [
            exe,
            "daq",
            "record",
            "-o",
            str(out),
            "--duration",
            "2",
            "--note",
            "url",
            "--serial",
            f"imu=socket://127.0.0.1:{port}@1000000",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    srv.close()
    assert res.returncode == 0, res.stderr
    assert "stopped (duration)" in res.stderr and "frames=1200 checksum_errors=0" in res.stderr
    r = RecordingReader(out)
    assert r.read_bytes("imu")[0] == imu
    assert r.sources["imu"].settings["port"] == f"socket://127.0.0.1:{port}"
    assert "daq record" in r.metadata["recording"]["command"]
    bad = subprocess.run(
        [exe, "daq", "record", "-o", str(tmp_path / "b.mcap"), "--serial", "imu=loop://@fast"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and bad.stderr.startswith("hilnav: error: ") and bad.stderr.count("\n") == 1


def test_virtual_can_through_the_logger_keeps_python_cans_time_stamp(tmp_path):
    """In-process python-can virtual bus: frames, host times and python-can's own time stamps in the file."""
    import can

    from daq.source_specs import parse_can_spec

    chan = f"lg{time.monotonic_ns()}"
    lg = Logger(tmp_path / "v.mcap", [parse_can_spec(f"v=virtual:{chan}")], duration_s=1.5)
    tx = can.Bus(interface="virtual", channel=chan, preserve_timestamps=True)
    stamps = 1_750_000_000.0 + np.arange(500) * 0.001

    def send(_lg: Logger) -> None:
        if _lg.on_tick is None:
            return
        _lg.on_tick = None
        for i in range(500):
            tx.send(
                can.Message(
                    arbitration_id=0x7A0 + i % 4,
                    data=i.to_bytes(2, "big"),
                    is_extended_id=False,
                    timestamp=float(stamps[i]),
                )
            )
        for _ in range(3):  # a disturbed bus: error frames are stored, flagged and reported
            tx.send(can.Message(arbitration_id=0x4, is_error_frame=True, data=b"\x00\x04", timestamp=1.0))

    lg.on_tick = send
    try:
        lg.run()
    finally:
        tx.shutdown()
    r = RecordingReader(tmp_path / "v.mcap")
    c = r.read_can("v")
    assert c["arb_id"][:500].tolist() == [0x7A0 + i % 4 for i in range(500)]
    assert np.array_equal(c["dlc"][:500], np.full(500, 2))
    assert np.array_equal(c["data"][:500, 0].astype(int) * 256 + c["data"][:500, 1], np.arange(500))
    assert np.max(np.abs(c["hw_t_ns"][:500] - np.round(stamps * 1e9).astype(np.int64))) < 1000
    assert c["arb_id"].size == 503 and np.all(c["flags"][500:] & 4) and not np.any(c["flags"][:500] & 4)
    ev = [e for e in r.events() if e.kind == "bus-errors"]
    assert len(ev) == 1 and "+3 CAN error frames" in ev[0].text
    assert np.all(np.diff(c["t_ns"]) >= 0) and np.all(c["flags"] & 8)


def test_readers_keep_reading_while_the_writer_is_stalled(tmp_path):
    """A slow disk (here: the writer thread held for 0.6 s) must not stop the port readers —
    a UART's 4 KiB kernel buffer would overflow in ~40 ms at 1 Mbaud."""
    imu, _ = hg1700_traffic(6000)
    link = PtyLink(tmp_path / "ttyIMU")
    lg = Logger(tmp_path / "stall.mcap", [parse_serial_spec(f"imu={link.link}@1000000")], duration_s=2.6)
    seen: dict[str, int] = {}
    stop = threading.Event()

    def stall(_lg: Logger) -> None:
        if "before" in seen:
            return
        src = _lg.sources[0]
        th = threading.Thread(target=_feeder, args=(link, imu, stop, 1440, 0.005), daemon=True)
        with _lg._lock:  # the writer thread cannot apply anything now
            seen["before"] = src.stats.bytes
            th.start()
            time.sleep(0.6)
            seen["during"] = src.stats.bytes
        th.join(10)

    lg.on_tick = stall
    try:
        lg.run()
    finally:
        stop.set()
        link.close()
    assert seen["during"] - seen["before"] > 50_000  # read on while the writer waited
    assert RecordingReader(tmp_path / "stall.mcap").read_bytes("imu")[0] == imu


def _virtual_logger(tmp_path: Path, send_frames, duration_s: float = 1.5):
    import can

    from daq.source_specs import parse_can_spec

    chan = f"lg{time.monotonic_ns()}"
    lg = Logger(tmp_path / "v.mcap", [parse_can_spec(f"v=virtual:{chan}")], duration_s=duration_s)
    tx = can.Bus(interface="virtual", channel=chan)

    def tick(_lg: Logger) -> None:
        if _lg.on_tick is None:
            return
        _lg.on_tick = None
        send_frames(_lg, tx)

    lg.on_tick = tick
    try:
        res = lg.run()
    finally:
        tx.shutdown()
    return res, RecordingReader(tmp_path / "v.mcap")


def test_frames_no_can_frame_can_be_are_dropped_and_reported_and_the_rest_kept(tmp_path):
    """Review issue 3 #1/#2: a standard id 0x800 (python-can passes it unchecked) used to stop the logger
    and lose what followed; CAN FD payloads were cut to 8 bytes. Now: dropped + event, FD stored whole."""
    import can

    fd64 = bytes(range(64))
    fd12 = bytes(range(100, 112))
    bad = {50: (0x800, False), 60: (1 << 29, True)}

    def send(_lg: Logger, tx) -> None:
        for i in range(100):
            if i in bad:
                aid, ext = bad[i]
                tx.send(can.Message(arbitration_id=aid, is_extended_id=ext, data=b"\x01"))
            elif i == 70:
                tx.send(can.Message(arbitration_id=0x123, is_extended_id=False, is_fd=True, data=fd64))
            elif i == 71:
                tx.send(
                    can.Message(
                        arbitration_id=0x18DA00F1, is_fd=True, bitrate_switch=True, data=fd12,
                        is_extended_id=True,
                    )
                )
            else:
                tx.send(can.Message(arbitration_id=0x100 + i, is_extended_id=False, data=bytes([i])))

    res, r = _virtual_logger(tmp_path, send)
    assert res.stop_reason == "duration" and res.sources["v"]["dropped"] == 2
    c = r.read_can("v")
    keep = [i for i in range(100) if i not in bad]
    assert c["arb_id"].size == 98 and c["data"].shape == (98, 64)
    plain = [k for k, i in enumerate(keep) if i not in (70, 71)]
    assert c["arb_id"][plain].tolist() == [0x100 + i for i in keep if i not in (70, 71)]
    assert c["data"][plain, 0].tolist() == [i for i in keep if i not in (70, 71)]
    assert not c["data"][plain, 1:].any() and np.all(c["dlc"][plain] == 1)
    k70, k71 = keep.index(70), keep.index(71)
    assert bytes(c["data"][k70]) == fd64 and c["dlc"][k70] == 64 and c["flags"][k70] & 16
    assert bytes(c["data"][k71, :12]) == fd12 and not c["data"][k71, 12:].any() and c["dlc"][k71] == 12
    assert c["flags"][k71] & (16 | 32 | 1) == 16 | 32 | 1 and not np.any(c["flags"][plain] & 16)
    ev = [e for e in r.events() if e.kind == "frames-dropped"]
    text = " ".join(e.text for e in ev)
    assert sum(int(e.text.split(": ")[1].split()[0]) for e in ev) == 2
    assert "0x800 standard" in text and "0x20000000 extended" in text


def test_a_write_the_writer_refuses_is_an_event_and_the_queue_goes_on(tmp_path):
    """Only a failing disk stops the logger: anything else the writer refuses becomes `write-refused`."""
    import can

    def send(lg: Logger, tx) -> None:
        for i in range(10):
            tx.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=bytes([i])))
        time.sleep(0.15)
        lg.on_can(  # a batch the writer refuses (bad dlc), queued between good frames
            "v",
            {
                "t_ns": np.array([lg.clock.now_ns()]),
                "hw_t_ns": np.array([-1]),
                "arb_id": np.array([1], np.uint32),
                "dlc": np.array([9], np.uint8),
                "data": np.zeros((1, 8), np.uint8),
                "flags": np.array([8], np.uint8),
            },
        )
        for i in range(10, 20):
            tx.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=bytes([i])))

    res, r = _virtual_logger(tmp_path, send)
    assert res.stop_reason == "duration"
    c = r.read_can("v")
    assert c["data"][:, 0].tolist() == list(range(20))
    ev = [e for e in r.events() if e.kind == "write-refused"]
    assert len(ev) == 1 and "dlc must be in 0..8" in ev[0].text
