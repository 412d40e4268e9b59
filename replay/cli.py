"""`hilnav replay play|serve`: serve a recording's wire bytes in real time over serial/pty and CAN.

``play`` (this module's :func:`_play`, owned by the replay-engine side) runs one session without an
API, like gpsfake: it prints the port paths it created, then serves until the recording ends (or
forever with ``--loop``) or Ctrl-C.

Part B (the daemon): add the ``serve`` sub-command in :func:`register`, next to ``play`` (a
``s.add_parser("serve", ...)`` with its own handler), keeping the lazy imports.
"""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="replay recordings in real time over serial/pty and CAN")
    s = p.add_subparsers(dest="replay_command", metavar="REPLAY_COMMAND")

    pl = s.add_parser(
        "play",
        help="serve REC once (no API): ptys / serial ports / CAN at the recorded times",
        description="Serve a recording's serial and CAN streams at their recorded times. PORT forms: "
        "'pty' (a pseudo-terminal with a stable link), 'pty:/path/link', '/dev/ttyX@1000000' or any "
        "pyserial URL with @BAUD; CAN: 'slcan-pty' (a virtual CAN adapter speaking slcan on a pty), "
        "'slcan-pty:/path/link', 'socketcan:can0' or any '<python-can interface>:<channel>'.",
    )
    pl.add_argument("recording", metavar="REC", help="hilnav recording (.mcap)")
    pl.add_argument("--imu", metavar="PORT", help="output for the IMU serial source(s)")
    pl.add_argument("--gnss", metavar="PORT", help="output for the GNSS source(s) (NMEA/UBX)")
    pl.add_argument("--can", metavar="PORT", help="output for the CAN source(s)")
    pl.add_argument(
        "--map", action="append", default=[], metavar="SOURCE=OUTPUT",
        help="send recording source SOURCE to output OUTPUT (imu, gnss or can); repeatable",
    )
    pl.add_argument("--rate", type=float, default=1.0, help="rate factor (1.0 = real time)")
    pl.add_argument("--fast", action="store_true", help="as fast as possible (no pacing)")
    pl.add_argument("--loop", action="store_true", help="start again at the end, forever")
    pl.add_argument("--hold", action="store_true",
                    help="at the end keep the ports open (silent) until Ctrl-C, so a reader never sees "
                    "the link hang up (default: exit at the end, like gpsfake)")
    pl.add_argument("--start", type=float, default=0.0, metavar="S", help="start at recording time S")
    pl.add_argument("--timing", choices=("spin", "sleep"), default="spin", help="pacing mode")
    pl.add_argument("--pace-bytes", action="store_true", help="ptys: pace byte by byte at the baud")
    pl.add_argument("--powerup", action="store_true", help="IMU power-up pattern at the start")
    pl.add_argument(
        "--fault", action="append", default=[], metavar="SPEC",
        help="OUTPUT:KIND[@AT_S[+DURATION_S]][~PROBABILITY][,key=value...] e.g. imu:drop@5+1, "
        "gnss:position_jump@10+5,north_m=50, imu:corrupt_checksum~0.01,seed=3; repeatable",
    )
    pl.add_argument("--run-dir", metavar="DIR", help="where default pty links are made")
    pl.add_argument("--wait", type=float, default=0.0, metavar="S", help="wait S seconds before starting")
    pl.add_argument("--status-every", type=float, default=0.0, metavar="S",
                    help="print a status line every S seconds (0: only at the end)")
    pl.set_defaults(func=_play)

    from replay.daemon_cli import register_serve  # part B: the daemon

    register_serve(s)

    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _play(args: argparse.Namespace) -> int:
    from replay.play import play

    return play(args)
