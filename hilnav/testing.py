"""Real peers for tests and benchmarks (not product code), no hardware needed.

- :class:`PtyLink`: a raw pseudo-terminal pair with a stable symlink path; ``reopen()`` closes it
  (the reader sees EIO, as with an unplugged USB adapter) and makes a fresh pty behind the same
  symlink.
- ``python -m hilnav.testing serial-writer``: a separate process that feeds frames (bytes +
  offsets from an ``.npz``) through a pty at a byte rate on an absolute schedule (or at the
  frames' own ``due_ns`` times), optionally splitting frames across writes and dropping the pty
  mid-run, and saves every frame's send time (CLOCK_MONOTONIC ns).
- ``python -m hilnav.testing slcan-peer``: a separate process that plays a USB-CAN adapter speaking
  the slcan (LAWICEL) ASCII protocol on the pty master: answers ``C``/``S8``/``O``/``V``…, and
  once opened sends frames as ``t``/``T`` lines at a frame rate (or at their ``due_ns`` times),
  saving their send times.
- :func:`logged_car_recording`: a rendered car drive played through those peers into a real
  ``hilnav daq record`` process — a logged recording with read-time jitter, split reads and a
  dropped frame, for tests of the decoders and the identifier.
- :func:`hg1700_traffic`, :func:`can_traffic`: deterministic test traffic (seeded).

Peers print ``ready <path>`` on stdout when the port exists and start sending when ``--go-file``
appears (serial) or when the logger opens the channel (slcan ``O``).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import select
import signal
import subprocess
import sys
import termios
import time
import tty
from pathlib import Path

import numpy as np

NS = 1_000_000_000


# --------------------------------------------------------------------------- pty


class PtyLink:
    """A raw pty pair whose slave is reachable at ``link`` (a symlink, replaced atomically)."""

    def __init__(self, link: str | Path):
        self.link = Path(link)
        self.master = -1
        self.slave = -1
        self.open()

    def open(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave, termios.TCSANOW)
        attrs = termios.tcgetattr(self.slave)
        attrs[3] &= ~termios.ECHO
        termios.tcsetattr(self.slave, termios.TCSANOW, attrs)
        tmp = self.link.with_name(self.link.name + f".tmp{os.getpid()}")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        os.symlink(os.ttyname(self.slave), tmp)
        os.replace(tmp, self.link)

    def close(self) -> None:
        for fd in (self.master, self.slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master = self.slave = -1

    def reopen(self, gap_s: float = 0.0) -> None:
        """Drop the pty (readers get EIO), wait ``gap_s``, then a new pty behind the same link."""
        self.close()
        with contextlib.suppress(FileNotFoundError):
            self.link.unlink()
        time.sleep(gap_s)
        self.open()

    def write_all(self, data: bytes | memoryview) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self.master, view)
            view = view[n:]

    def unlink(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.link.unlink()


# --------------------------------------------------------------------------- traffic


def hg1700_traffic(n_frames: int, seed: int = 1, profile: str = "hg1700-ag58") -> tuple[bytes, np.ndarray]:
    """``n_frames`` HG1700-style slots (5×0x01 + 1×0x02 per 10 ms) of random motion, encoded with
    :class:`daq.hg1700.Hg1700Encoder`: wire bytes and int64 frame offsets."""
    from daq.hg1700 import Hg1700Encoder, inertial_mask

    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
    m = int(inertial_mask(0, n_frames).sum())
    rate = rng.normal(0.0, 0.5, size=(n_frames, 3))  # rad/s
    accel = rng.normal(0.0, 5.0, size=(n_frames, 3)) + np.array([0.0, 0.0, 9.81])  # m/s²
    dtheta = rng.normal(0.0, 0.5, size=(m, 3)) * 0.01  # rad per 10 ms frame
    dv = (rng.normal(0.0, 5.0, size=(m, 3)) + np.array([0.0, 0.0, 9.81])) * 0.01  # m/s per frame
    return Hg1700Encoder(profile).encode(rate, accel, dtheta, dv)


def nmea_traffic(
    n_epochs: int, rate_hz: int = 10, t0_gps_ns: int = 1_400_000_000 * NS
) -> tuple[bytes, np.ndarray]:
    """GGA + RMC sentences for ``n_epochs`` epochs of a straight drive (``daq.nmea``): bytes and offsets."""
    from daq.nmea import nmea_sentences

    k = np.arange(n_epochs, dtype=np.int64)
    t = t0_gps_ns + k * (NS // rate_hz)
    lat = np.radians(55.75) + k * 1e-8
    lon = np.radians(37.62) + k * 2e-8
    vel = np.tile([8.0, 12.0, 0.0], (n_epochs, 1))
    return nmea_sentences(t, lat, lon, np.full(n_epochs, 150.0), vel, which=("GGA", "RMC"))


def gnss_mixed_traffic(n_epochs: int, rate_hz: int = 10, t0_gps_ns: int = 1_400_000_000 * NS) -> bytes:
    """A u-blox-like mixed stream: per epoch GGA + RMC (``daq.nmea``) then UBX NAV-PVT (``daq.ubx``)."""
    from daq.ubx import ubx_nav_pvt

    nm, nm_off = nmea_traffic(n_epochs, rate_hz, t0_gps_ns)
    k = np.arange(n_epochs, dtype=np.int64)
    t = t0_gps_ns + k * (NS // rate_hz)
    vel = np.tile([8.0, 12.0, 0.0], (n_epochs, 1))
    ub, ub_off = ubx_nav_pvt(
        t, np.radians(55.75) + k * 1e-8, np.radians(37.62) + k * 2e-8, np.full(n_epochs, 165.0), vel
    )
    nm_end = np.append(nm_off[2::2], len(nm))  # two sentences per epoch
    ub_end = np.append(ub_off[1:], len(ub))
    out = bytearray()
    for i in range(n_epochs):
        out += nm[nm_off[2 * i] : nm_end[i]]
        out += ub[ub_off[i] : ub_end[i]]
    return bytes(out)


def can_traffic(
    n_frames: int,
    seed: int = 2,
    *,
    ids: tuple[int, ...] = (0x120, 0x121, 0x122, 0x123),
    extended_every: int = 0,
) -> dict[str, np.ndarray]:
    """Deterministic CAN frames: arb_id cycling over ``ids``, dlc 8, random data; flags bit0 = extended."""
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
    arb = np.asarray(ids, dtype=np.uint32)[np.arange(n_frames) % len(ids)]
    flags = np.zeros(n_frames, dtype=np.uint8)
    if extended_every:
        ext = np.arange(n_frames) % extended_every == extended_every - 1
        arb = arb.copy()
        arb[ext] = 0x18FF0000 | (np.arange(n_frames)[ext] & 0xFFFF)
        flags[ext] = 1
    return {
        "arb_id": arb,
        "dlc": np.full(n_frames, 8, dtype=np.uint8),
        "data": rng.integers(0, 256, size=(n_frames, 8), dtype=np.uint8),
        "flags": flags,
    }


def slcan_lines(arb_id: np.ndarray, dlc: np.ndarray, data: np.ndarray, flags: np.ndarray) -> list[bytes]:
    """slcan (LAWICEL) receive lines for the frames: ``tIIILDD..\\r`` / ``TIIIIIIIILDD..\\r``."""
    out = []
    for i in range(len(arb_id)):
        n = int(dlc[i])
        payload = bytes(data[i, :n]).hex().upper()
        if flags[i] & 1:
            out.append(f"T{int(arb_id[i]):08X}{n}{payload}\r".encode())
        else:
            out.append(f"t{int(arb_id[i]):03X}{n}{payload}\r".encode())
    return out


# --------------------------------------------------------------------------- serial writer


def _wait_go(go_file: str | None, timeout_s: float = 60.0) -> None:
    if not go_file:
        return
    t_end = time.monotonic() + timeout_s
    while not os.path.exists(go_file):
        if time.monotonic() > t_end:
            raise SystemExit(f"hilnav.testing: no go file {go_file} after {timeout_s} s")
        time.sleep(0.005)


def serial_writer(args: argparse.Namespace) -> int:
    """Feed frames through a pty at ``rate_bps`` bytes/s; save per-frame send times."""
    z = np.load(args.frames)
    data = z["data"].tobytes()
    offsets = z["offsets"].astype(np.int64)
    n = offsets.size
    ends = np.append(offsets[1:], len(data))
    link = PtyLink(args.link)
    print(f"ready {args.link}", flush=True)
    _wait_go(args.go_file)
    if "due_ns" in z.files:  # the device's own schedule (e.g. a render's piece times), ns after the go
        due = np.asarray(z["due_ns"], dtype=np.int64)
    else:  # frame k is due when its last byte would have left a UART at rate_bps (integer ns)
        due = np.asarray(ends, dtype=np.int64) * NS // int(args.rate_bps)
    split_every = int(args.split_every)
    sent = np.full(n, -1, dtype=np.int64)
    drop_at = int(args.drop_after_s * NS) if args.drop_after_s else None
    quiet_ns = int(args.quiet_before_drop_s * NS)
    t0 = time.monotonic_ns()
    k = 0
    paused_ns = 0
    dropped = False
    try:
        while k < n:
            now = time.monotonic_ns() - t0 - paused_ns
            if drop_at is not None and not dropped and now >= drop_at - quiet_ns and now < drop_at:
                time.sleep(max(0.0, (drop_at - now) / NS))  # the device falls silent, then is unplugged
                continue
            if drop_at is not None and not dropped and now >= drop_at:
                dropped = True
                t_drop = time.monotonic_ns()
                link.reopen(args.drop_gap_s)
                time.sleep(args.resume_after_s)
                paused_ns += time.monotonic_ns() - t_drop
                print(f"reopened {k}", flush=True)
                continue
            j = int(np.searchsorted(due, now, side="right"))
            if j > k and split_every:  # frame by frame, every split_every-th in two writes 0.3 ms apart
                for q in range(k, j):
                    sent[q] = time.monotonic_ns()
                    a, b = int(offsets[q]), int(ends[q])
                    if q % split_every == split_every - 1 and b - a > 1:
                        link.write_all(memoryview(data)[a : (a + b) // 2])
                        time.sleep(0.0003)
                        a = (a + b) // 2
                    link.write_all(memoryview(data)[a:b])
                k = j
            elif j > k:
                sent[k:j] = time.monotonic_ns()  # stamped before the write: no reader can precede it
                link.write_all(memoryview(data)[offsets[k] : ends[j - 1]])
                k = j
            else:
                time.sleep(max(0.0, min(0.002, (int(due[k]) - now) / NS)))
        np.savez(args.sent, sent_mono_ns=sent, n_sent=np.int64(n))
        print(f"sent {n}", flush=True)
        time.sleep(args.linger_s)
    finally:
        np.savez(args.sent, sent_mono_ns=sent, n_sent=np.int64((sent >= 0).sum()))
        link.close()
        link.unlink()
    print(f"done {int((sent >= 0).sum())}", flush=True)
    return 0


# --------------------------------------------------------------------------- slcan peer


def slcan_peer(args: argparse.Namespace) -> int:
    """Act as an slcan USB-CAN adapter on a pty: answer commands, send frames once opened."""
    z = np.load(args.frames)
    lines = slcan_lines(z["arb_id"], z["dlc"], z["data"], z["flags"])
    n = len(lines)
    link = PtyLink(args.link)
    print(f"ready {args.link}", flush=True)
    sent = np.full(n, -1, dtype=np.int64)
    commands: list[str] = []
    rx = bytearray()
    opened = False
    t_open = 0
    k = 0
    t_end_idle = None
    period_ns = NS / float(args.rate_fps)
    due = None
    if "due_ns" in z.files:  # each frame's own send time (ns after the open), instead of a frame rate
        due = np.asarray(z["due_ns"], dtype=np.int64)
    group = max(1, int(args.group))
    try:
        while True:
            now = time.monotonic_ns()
            if opened and k < n:
                due_k = t_open + (int(due[k]) if due is not None else int(k * period_ns))
                timeout = max(0.0, (due_k - now) / NS) if due_k > now else 0.0
            else:
                timeout = 0.05
            r, _, _ = select.select([link.master], [], [], min(timeout, 0.05))
            if r:
                try:
                    chunk = os.read(link.master, 4096)
                except OSError:
                    chunk = b""
                rx += chunk
                while b"\r" in rx:
                    line, _, rest = bytes(rx).partition(b"\r")
                    rx = bytearray(rest)
                    cmd = line.decode(errors="replace")
                    commands.append(cmd)
                    reply = b"\r"
                    if cmd.startswith("O") or cmd.startswith("L"):
                        _wait_go(args.go_file)
                        if not opened:
                            opened = True
                            done_ns = int(due[k]) if due is not None and k < n else int(k * period_ns)
                            t_open = time.monotonic_ns() + int(args.start_delay_s * NS) - done_ns
                    elif cmd.startswith("C"):
                        opened = False
                    elif cmd.startswith("V"):
                        reply = b"V1013\r"
                    elif cmd.startswith("N"):
                        reply = b"NA123\r"
                    elif cmd.startswith("F"):
                        reply = b"F00\r"
                    link.write_all(reply)
            now = time.monotonic_ns()
            if opened and k < n:
                if due is not None:
                    j = max(k, int(np.searchsorted(due, now - t_open, side="right")))
                else:
                    j = min(n, max(k, int((now - t_open) // period_ns) + 1))
                j = min(j, k + group * 64)
                if j > k:
                    sent[k:j] = time.monotonic_ns()  # stamped before the write
                    link.write_all(b"".join(lines[k:j]))
                    k = j
            if k >= n:
                if t_end_idle is None:
                    np.savez(args.sent, sent_mono_ns=sent, n_sent=np.int64(n))
                    print(f"sent {n}", flush=True)
                    t_end_idle = time.monotonic() + args.linger_s
                elif time.monotonic() > t_end_idle:
                    break
    finally:
        np.savez(args.sent, sent_mono_ns=sent, n_sent=np.int64((sent >= 0).sum()))
        Path(args.sent).with_suffix(".cmds.txt").write_text("\n".join(commands))
        link.close()
        link.unlink()
    print(f"done {k}", flush=True)
    return 0


# --------------------------------------------------------------------------- logged drive


def logged_car_recording(
    out_path: str | Path,
    scene: str = "car-loop",
    duration_s: float = 6.0,
    drop_frame: bool = True,
    *,
    rate: float = 1.0,
    timeout_s: float = 60.0,
) -> Path:
    """A logged recording of a rendered car drive: ``hilnav sim render SCENE`` for ``duration_s``,
    then its IMU wire bytes played through a pty by a ``serial-writer`` peer on the render's own
    schedule (every 7th frame split across two writes, and — with ``drop_frame`` — the inertial
    frame in the middle of the drive left out), its GNSS bytes through another pty, and its CAN
    IMU frames (if the render has a CAN source) through an ``slcan-peer`` pty, all into a real
    ``hilnav daq record`` process (started by :mod:`hilnav.closed_loop`, as the closed loop does).
    Plays ``rate`` × real time (``duration_s / rate`` + ~2 s); at ``rate`` ≠ 1 the logger's host
    clock is compressed by ``rate``: :func:`hilnav.closed_loop.retime` the result to identify it.

    Returns the logged recording's path; beside it ``<stem>.rendered.mcap`` (the render) and
    ``<stem>.json`` (``rendered``, ``dropped_inertial_frame`` — index among the render's inertial
    frames, or null — the source names and ``rate``).
    """
    import json

    from daq.recording import RecordingReader
    from hilnav.closed_loop import DriveSources, LoggerProcess, logger_argv

    out = Path(out_path)
    work = out.with_name(out.stem + "_peers")
    work.mkdir(parents=True, exist_ok=True)
    rendered = out.with_name(out.stem + ".rendered.mcap")
    r = subprocess.run(
        [sys.executable, "-m", "hilnav", "sim", "render", scene, "-o", str(rendered),
         "--duration", str(duration_s), "--quiet"],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )  # fmt: skip
    if r.returncode != 0:
        raise RuntimeError(f"render of {scene} failed: {r.stderr[-500:]}")
    rec = RecordingReader(rendered)
    src = DriveSources.of(rendered)

    def due(t_ns: np.ndarray) -> np.ndarray:  # the render's times on a clock ``rate`` × faster
        return np.asarray(t_ns, np.int64) if rate == 1.0 else np.rint(t_ns / rate).astype(np.int64)

    data, off, t = rec.read_bytes(src.imu)
    ends = np.append(off[1:], len(data))
    keep = np.ones(len(off), bool)
    dropped = None
    if drop_frame:  # the render starts at slot 0: message 6f + 5 is inertial frame f
        dropped = int(len(off) // 12)
        keep[6 * dropped + 5] = False
    sel = np.flatnonzero(keep)
    imu_data = b"".join(data[int(off[i]) : int(ends[i])] for i in sel)
    imu_off = np.concatenate([[0], np.cumsum((ends - off)[sel])[:-1]]).astype(np.int64)
    np.savez(work / "imu.npz", data=np.frombuffer(imu_data, np.uint8), offsets=imu_off, due_ns=due(t[sel]))
    gd, goff, gt = rec.read_bytes(src.gnss)
    np.savez(work / "gnss.npz", data=np.frombuffer(gd, np.uint8), offsets=goff, due_ns=due(gt))
    go = work / "go"
    go.unlink(missing_ok=True)
    peers: list[subprocess.Popen] = []
    linger = ["--linger-s", str(timeout_s)]
    try:
        peers.append(
            start_peer(["serial-writer", "--link", str(work / "ttyIMU"), "--frames", str(work / "imu.npz"),
                        "--sent", str(work / "imu_sent.npz"), "--go-file", str(go), "--split-every", "7",
                        *linger])
        )  # fmt: skip
        peers.append(
            start_peer(["serial-writer", "--link", str(work / "ttyGNSS"), "--frames", str(work / "gnss.npz"),
                        "--sent", str(work / "gnss_sent.npz"), "--go-file", str(go), *linger])
        )  # fmt: skip
        if src.can is not None:
            c = rec.read_can(src.can)
            np.savez(work / "can.npz", arb_id=c["arb_id"], dlc=c["dlc"], data=c["data"][:, :8],
                     flags=c["flags"] & 1, due_ns=due(c["t_ns"]))  # fmt: skip
            peers.append(
                start_peer(["slcan-peer", "--link", str(work / "ttyCAN"), "--frames", str(work / "can.npz"),
                            "--sent", str(work / "can_sent.npz"), "--go-file", str(go),
                            "--start-delay-s", "0", *linger])
            )  # fmt: skip
        note = f"logged_car_recording of {scene} ({duration_s} s, rate {rate:g})"
        argv = logger_argv(out, src, imu_port=str(work / "ttyIMU"), gnss_port=str(work / "ttyGNSS"),
                           can_port=str(work / "ttyCAN"), note=note)  # fmt: skip
        with LoggerProcess(argv, out) as logger:
            logger.wait_ready(timeout_s)
            go.touch()
            for peer in peers:
                assert peer.stdout is not None
                r_, _, _ = select.select([peer.stdout], [], [], timeout_s)
                line = peer.stdout.readline() if r_ else ""
                if not line.startswith("sent"):
                    raise RuntimeError(f"test peer did not finish sending: {line!r}")
            time.sleep(0.3)  # the last reads reach the file
            logger.stop(timeout_s)
    finally:
        for proc in peers:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.communicate(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.communicate()
    out.with_name(out.stem + ".json").write_text(
        json.dumps(
            {
                "rendered": str(rendered),
                "dropped_inertial_frame": dropped,
                "imu": src.imu,
                "gnss": src.gnss,
                "can": src.can,
                "scene": scene,
                "duration_s": duration_s,
                "rate": rate,
            }
        )
    )
    return out


# --------------------------------------------------------------------------- process helpers


def start_peer(
    argv: list[str], *, cwd: str | Path | None = None, timeout_s: float = 20.0
) -> subprocess.Popen:
    """Start ``python -m hilnav.testing ARGV`` and wait for its ``ready`` line."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "hilnav.testing", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
    )
    assert proc.stdout is not None
    r, _, _ = select.select([proc.stdout], [], [], timeout_s)
    line = proc.stdout.readline() if r else ""
    if not line.startswith("ready"):
        proc.kill()
        err = proc.stderr.read() if proc.stderr else ""
        raise RuntimeError(f"test peer {argv[0]} did not start: {line!r} {err[-500:]}")
    return proc


def save_frames(path: str | Path, data: bytes, offsets: np.ndarray) -> None:
    np.savez(path, data=np.frombuffer(data, dtype=np.uint8), offsets=np.asarray(offsets, dtype=np.int64))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hilnav.testing")
    sub = p.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("serial-writer")
    w.add_argument("--link", required=True)
    w.add_argument("--frames", required=True, help=".npz with data (uint8) and offsets (int64)")
    w.add_argument("--rate-bps", type=float, default=100_000.0, help="byte rate, B/s")
    w.add_argument("--sent", required=True, help=".npz to write send times to")
    w.add_argument("--go-file")
    w.add_argument(
        "--drop-after-s", type=float, default=0.0, help="drop the pty after this many s (0: never)"
    )
    w.add_argument("--drop-gap-s", type=float, default=0.3, help="how long no pty exists")
    w.add_argument("--resume-after-s", type=float, default=1.0, help="wait after re-creating before sending")
    w.add_argument(
        "--quiet-before-drop-s", type=float, default=0.0, help="send nothing this long before the drop"
    )
    w.add_argument("--linger-s", type=float, default=0.5)
    w.add_argument(
        "--split-every",
        type=int,
        default=0,
        help="write frame by frame, every N-th in two writes 0.3 ms apart (0: whole bursts)",
    )
    w.set_defaults(func=serial_writer)
    s = sub.add_parser("slcan-peer")
    s.add_argument("--link", required=True)
    s.add_argument("--frames", required=True, help=".npz with arb_id, dlc, data (N,8), flags")
    s.add_argument("--rate-fps", type=float, default=1000.0)
    s.add_argument("--group", type=int, default=1)
    s.add_argument("--sent", required=True)
    s.add_argument("--start-delay-s", type=float, default=0.05)
    s.add_argument("--go-file", help="after the open command, also wait for this file before sending")
    s.add_argument("--linger-s", type=float, default=1.0)
    s.set_defaults(func=slcan_peer)
    args = p.parse_args(argv)
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(0))  # run the finally: save send times
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
