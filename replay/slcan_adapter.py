"""The virtual CAN adapter: an slcan (LAWICEL) USB-CAN adapter served on a pseudo-terminal.

On machines without SocketCAN the session plays a USB-CAN adapter: it creates a pty with a stable
symlink and speaks slcan on the master side, so any slcan client — python-can's
``can.Bus(interface="slcan", channel=LINK)``, ``slcand``, a navigation computer's own driver —
opens the slave and receives the recording's CAN frames as ``t``/``T``/``d``/``D`` lines.

Commands answered (CR-terminated): ``C`` close, ``O``/``L`` open (normal / listen-only), ``S0``–``S8``
and ``s`` bit rate, ``Y`` data bit rate, ``V``/``v`` version, ``N`` serial number, ``F`` status flags,
``Z`` time stamps, an empty line; frames the client transmits are acknowledged (``z``/``Z``) and
counted. Frames are only sent while the channel is open: before ``O`` (or after ``C``) they count as
unsent, as on a real adapter.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np

from daq.recording_format import CAN_EXTENDED, CAN_FD, CAN_FD_LENGTHS, CAN_REMOTE
from replay.outputs import PtyPort

SLCAN_BITRATES = {
    "S0": 10_000,
    "S1": 20_000,
    "S2": 50_000,
    "S3": 100_000,
    "S4": 125_000,
    "S5": 250_000,
    "S6": 500_000,
    "S7": 800_000,
    "S8": 1_000_000,
}
_FD_CODE = {n: i for i, n in enumerate(CAN_FD_LENGTHS)}


def slcan_line(arb_id: int, dlc: int, data: bytes, flags: int) -> bytes:
    """The slcan receive line of one frame (``dlc``: payload length in bytes)."""
    ext = flags & CAN_EXTENDED
    ident = f"{arb_id:08X}" if ext else f"{arb_id:03X}"
    if flags & CAN_FD:
        letter = "D" if ext else "d"
        return f"{letter}{ident}{_FD_CODE.get(dlc, 15):X}{data[:dlc].hex().upper()}\r".encode()
    if flags & CAN_REMOTE:
        return f"{'R' if ext else 'r'}{ident}{dlc}\r".encode()
    return f"{'T' if ext else 't'}{ident}{dlc}{data[:dlc].hex().upper()}\r".encode()


def slcan_lines(arb_id: np.ndarray, dlc: np.ndarray, data: np.ndarray, flags: np.ndarray) -> list[bytes]:
    """slcan lines for arrays of frames (``data`` (N, 8) or (N, 64))."""
    raw = data.tobytes()
    w = data.shape[1] if data.ndim == 2 else 8
    return [
        slcan_line(int(a), int(n), raw[i * w : i * w + w], int(f))
        for i, (a, n, f) in enumerate(zip(arb_id.tolist(), dlc.tolist(), flags.tolist(), strict=True))
    ]


class SlcanAdapter(PtyPort):
    """A pty that behaves as an slcan USB-CAN adapter (see the module docstring)."""

    kind = "slcan-pty"

    def __init__(self, name: str, link: str | Path, bitrate: int = 1_000_000, stale_s: float = 0.5) -> None:
        super().__init__(name, link, stale_s)
        self.bitrate = bitrate
        self.client_bitrate: int | None = None
        self.opened = False
        self.listen_only = False
        self.client_frames = 0
        self.commands = 0
        self._rx = bytearray()

    def _reply(self, data: bytes) -> None:
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(self.master, data)

    def _command(self, cmd: bytes) -> None:
        self.commands += 1
        c = cmd[:1]
        reply = b"\r"
        if c in (b"O", b"L"):
            self.opened, self.listen_only = True, c == b"L"
            self._last_empty = self._now
            self._set_connected(True, f"channel opened ({cmd.decode(errors='replace')})")
        elif c == b"C":
            if self.opened:
                self._set_connected(False, "channel closed (C)")
            self.opened = False
        elif c == b"S":
            rate = SLCAN_BITRATES.get(cmd.decode(errors="replace"))
            if rate is None:
                reply = b"\a"
            else:
                self.client_bitrate = rate
                if rate != self.bitrate:
                    self.events.append(
                        ("warning", f"client set {rate} bit/s; this bus replays at {self.bitrate} bit/s")
                    )
        elif c in (b"V", b"v"):
            reply = b"V1013\r" if c == b"V" else b"vSTM32\r"
        elif c == b"N":
            reply = b"NHILN\r"
        elif c == b"F":
            reply = b"F00\r"
        elif c in (b"t", b"r", b"d", b"b"):
            self.client_frames += 1
            reply = b"z\r"
        elif c in (b"T", b"R", b"D", b"B"):
            self.client_frames += 1
            reply = b"Z\r"
        elif c in (b"", b"Z", b"s", b"Y", b"M", b"m", b"X", b"W", b"Q"):
            reply = b"\r"
        else:
            reply = b"\a"
        self._reply(reply)

    _now = 0

    def poll(self, now_ns: int) -> None:
        self._now = now_ns
        while True:
            try:
                chunk = os.read(self.master, 4096)
            except (BlockingIOError, OSError):
                break
            if not chunk:
                break
            self._rx += chunk
        while True:
            i = self._rx.find(b"\r")
            if i < 0:
                break
            cmd = bytes(self._rx[:i])
            del self._rx[: i + 1]
            self._command(cmd.strip(b"\n"))
        if len(self._rx) > 4096:
            self._rx.clear()
        if self.opened:  # a stalled client loses frames (counted) but the channel stays open
            super().poll(now_ns)

    def write(self, data: bytes, now_ns: int, first: bool = True) -> bool:
        if not self.opened:
            self.unsent_bytes += len(data)
            return False
        return super().write(data, now_ns, first)
