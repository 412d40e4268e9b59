"""Real peers for the replay tests and benchmark (not product code).

- :func:`write_replay_recording`: a synthetic recording (HG1700 IMU at 600 Hz, NMEA GGA+RMC at
  10 Hz, CAN frames at a rate) written with the real :class:`daq.recording.RecordingWriter`.
- ``python -m hilnav.testing_replay pty-reader``: an independent reader PROCESS on a pty (or any
  serial device): every raw read is stamped on CLOCK_MONOTONIC and saved (bytes, read offsets,
  read times); optionally it closes the port for a while and re-opens it (a reader that
  disconnects and comes back).
- ``python -m hilnav.testing_replay can-reader``: python-can's own ``slcan`` client on the virtual
  CAN adapter; each received frame is stamped on CLOCK_MONOTONIC when ``recv`` returns it
  (``recv_t``) and when its line's first byte was read from the pty (``raw_t``).
- :func:`arrivals`: for pieces of known sizes, the time the read that completed each one arrived.

Readers print ``ready`` once the port is open and stop when the port hangs up (the session closed
it), after ``--idle-s`` without data (after the first byte) or after ``--max-s``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import select
import sys
import termios
import time
import tty
from pathlib import Path

import numpy as np

from hilnav.testing import can_traffic, hg1700_traffic, nmea_traffic

NS = 1_000_000_000


def write_replay_recording(
    path: str | Path,
    duration_s: float,
    *,
    imu: bool = True,
    gnss: bool = True,
    can_hz: float = 0.0,
    block_s: float = 1.0,
    can_ids: tuple[int, ...] = (0x120, 0x121, 0x122, 0x123),
) -> dict[str, tuple]:
    """Write a synthetic recording; returns what was written per source (for byte-for-byte checks).

    imu: (data, offsets, t_ns) of 600 Hz HG1700 slots; gnss: NMEA GGA+RMC, one piece per sentence
    pair at 10 Hz; can: frame arrays + t_ns at ``can_hz`` (offset by 1/3 period from the IMU).
    """
    from daq.recording import RecordingWriter

    out: dict[str, tuple] = {}
    n_imu = round(duration_s * 600)
    n_gnss = round(duration_s * 10)
    with RecordingWriter(
        path, block_s=block_s, fsync=False, autoflush=False, metadata={"producer": "hilnav.testing_replay"}
    ) as w:
        if imu:
            w.add_source(
                "imu", "imu-serial", settings={"baud": 921600, "frame_rate_hz": 600, "profile": "hg1700-ag58"}
            )
            data, offs = hg1700_traffic(n_imu)
            t = (np.arange(n_imu, dtype=np.int64) * NS) // 600 + NS // 600
            w.write_frames("imu", data, offs, t)
            out["imu"] = (data, np.asarray(offs, np.int64), t)
        if gnss:
            w.add_source("gnss", "gnss-nmea", settings={"baud": 115200, "rate_hz": 10})
            data, offs = nmea_traffic(n_gnss)
            offs = np.asarray(offs, np.int64)[0::2]  # one piece per epoch (GGA + RMC)
            t = np.arange(n_gnss, dtype=np.int64) * (NS // 10) + NS // 10
            w.write_frames("gnss", data, offs, t)
            out["gnss"] = (data, offs, t)
        if can_hz > 0:
            n_can = round(duration_s * can_hz)
            w.add_source("can", "can", settings={"bitrate_bps": 1_000_000})
            fr = can_traffic(n_can, ids=can_ids)
            t = (np.arange(n_can, dtype=np.int64) * NS) // int(can_hz) + NS // (3 * int(can_hz)) + NS // 600
            w.write_can("can", t, fr["arb_id"], fr["dlc"], fr["data"], fr["flags"])
            out["can"] = (fr, t)
    return out


def arrivals(read_offsets: np.ndarray, read_t: np.ndarray, piece_ends: np.ndarray) -> np.ndarray:
    """Arrival time of each piece: the stamp of the read whose bytes include the piece's last byte.

    ``read_offsets``: start offset of each read in the concatenated stream; ``piece_ends``: end
    offset (exclusive) of each piece in the same stream.
    """
    k = np.searchsorted(read_offsets, np.asarray(piece_ends) - 1, side="right") - 1
    return np.asarray(read_t)[k]


def _open_raw(path: str) -> int:
    fd = os.open(path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
    if os.isatty(fd):
        tty.setraw(fd, termios.TCSANOW)
    return fd


def _realtime(args: argparse.Namespace) -> None:
    """--rt: run the receiver SCHED_FIFO (priority 40, below a session's scheduler) when permitted,
    so a loaded host does not add its scheduling delay to what the receiver measures."""
    if getattr(args, "rt", False):
        with contextlib.suppress(PermissionError, OSError):
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(40))


def pty_reader(args: argparse.Namespace) -> int:
    """Read a port until idle; save data (uint8), read offsets and read times (CLOCK_MONOTONIC ns)."""
    _realtime(args)
    chunks: list[bytes] = []
    t_reads: list[int] = []
    offs: list[int] = []
    gaps: list[tuple[int, int]] = []  # (closed at, reopened at) monotonic ns
    total = 0
    fd = _open_raw(args.port)
    print("ready", flush=True)
    t0 = time.monotonic()
    last_data = None
    closed_done = args.close_after_bytes <= 0
    try:
        while True:
            r, _, _ = select.select([fd], [], [], 0.05)
            now = time.monotonic()
            if r:
                try:
                    b = os.read(fd, 65536)
                except BlockingIOError:
                    b = b""
                except OSError:  # the port went away (EIO: the session closed its pty)
                    break
                if not b:  # readable but empty: end of file (hang-up)
                    break
                tn = time.monotonic_ns()
                if b:
                    offs.append(total)
                    t_reads.append(tn)
                    chunks.append(b)
                    total += len(b)
                    last_data = now
                    if not closed_done and total >= args.close_after_bytes:
                        closed_done = True
                        t_close = time.monotonic_ns()
                        os.close(fd)
                        time.sleep(args.closed_s)
                        fd = _open_raw(args.port)
                        gaps.append((t_close, time.monotonic_ns()))
                        last_data = time.monotonic()
            if last_data is not None and now - last_data > args.idle_s:
                break
            if now - t0 > args.max_s:
                break
    finally:
        os.close(fd)
        np.savez(
            args.out,
            data=np.frombuffer(b"".join(chunks), np.uint8),
            read_offsets=np.array(offs, np.int64),
            read_t=np.array(t_reads, np.int64),
            gaps=np.array(gaps, np.int64).reshape(-1, 2),
        )
    print(f"done {total}", flush=True)
    return 0


class _StampedSerial:
    """python-can's serial object, observed: each frame line's first byte is stamped on
    CLOCK_MONOTONIC when the client's own ``read(1)`` returns it. The client reads the same bytes
    with the same calls as without the wrapper; while it waits for the next frame it sits in that
    ``read``, so the stamp is when the line became readable on the pty (not when ``recv`` returned)."""

    _FRAME = frozenset(b"tTrRdD")

    def __init__(self, ser: object) -> None:
        object.__setattr__(self, "_ser", ser)
        object.__setattr__(self, "frame_t", [])
        object.__setattr__(self, "_at_start", True)

    def read(self, size: int = 1) -> bytes:
        b = self._ser.read(size)  # type: ignore[attr-defined]
        if b:
            if self._at_start and b[0] in self._FRAME:
                self.frame_t.append(time.monotonic_ns())
            object.__setattr__(self, "_at_start", b[-1] in (13, 7))
        return b

    def __getattr__(self, name: str) -> object:
        return getattr(self._ser, name)

    def __setattr__(self, name: str, value: object) -> None:
        setattr(self._ser, name, value)


def can_reader(args: argparse.Namespace) -> int:
    """python-can's slcan client on ``--port``: save arb_id, dlc, data, extended, recv time."""
    import can

    _realtime(args)
    bus = can.Bus(interface="slcan", channel=args.port, bitrate=args.bitrate, sleep_after_open=0)
    stamped = _StampedSerial(bus.serialPortOrig)
    bus.serialPortOrig = stamped
    arb, dlc, data, ext, t = [], [], [], [], []
    print("ready", flush=True)
    t0 = time.monotonic()
    last = None
    try:
        while True:
            try:
                msg = bus.recv(timeout=0.05)
            except can.CanOperationError:  # the adapter went away (the session closed its pty)
                break
            now = time.monotonic()
            if msg is not None:
                t.append(time.monotonic_ns())
                arb.append(msg.arbitration_id)
                dlc.append(msg.dlc)
                data.append(bytes(msg.data).ljust(8, b"\0")[:8])
                ext.append(msg.is_extended_id)
                last = now
            if last is not None and now - last > args.idle_s:
                break
            if now - t0 > args.max_s:
                break
    finally:
        with contextlib.suppress(Exception):
            bus.shutdown()
        np.savez(
            args.out,
            arb_id=np.array(arb, np.uint32),
            dlc=np.array(dlc, np.uint8),
            data=np.frombuffer(b"".join(data), np.uint8).reshape(-1, 8),
            extended=np.array(ext, bool),
            recv_t=np.array(t, np.int64),
            raw_t=np.array(stamped.frame_t[: len(t)], np.int64),
        )
    print(f"done {len(t)}", flush=True)
    return 0


def process_running(pid: int) -> bool:
    """True while process ``pid`` runs (a zombie waiting for its reaper has ended)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def start_reader(argv: list[str], timeout_s: float = 30.0) -> object:
    """Start ``python -m hilnav.testing_replay ARGV`` and wait for ``ready``."""
    import subprocess

    proc = subprocess.Popen(
        [sys.executable, "-m", "hilnav.testing_replay", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    r, _, _ = select.select([proc.stdout], [], [], timeout_s)
    line = proc.stdout.readline() if r else ""
    if not line.startswith("ready"):
        proc.kill()
        raise RuntimeError(f"reader {argv[0]} did not start: {line!r} {proc.stderr.read()[-800:]}")
    return proc


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hilnav.testing_replay")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("pty-reader")
    r.add_argument("--port", required=True)
    r.add_argument("--out", required=True)
    r.add_argument("--idle-s", type=float, default=10.0, help="stop after this long without data")
    r.add_argument("--max-s", type=float, default=120.0)
    r.add_argument("--close-after-bytes", type=int, default=0, help="close the port after N bytes …")
    r.add_argument("--closed-s", type=float, default=1.0, help="… for this long, then re-open it")
    r.add_argument("--rt", action="store_true", help="SCHED_FIFO 40 when permitted")
    r.set_defaults(func=pty_reader)
    c = sub.add_parser("can-reader")
    c.add_argument("--port", required=True)
    c.add_argument("--out", required=True)
    c.add_argument("--bitrate", type=int, default=1_000_000)
    c.add_argument("--idle-s", type=float, default=10.0, help="stop after this long without frames")
    c.add_argument("--max-s", type=float, default=120.0)
    c.add_argument("--rt", action="store_true", help="SCHED_FIFO 40 when permitted")
    c.set_defaults(func=can_reader)
    args = p.parse_args(argv)
    import signal

    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(0))
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
