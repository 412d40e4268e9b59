"""`hilnav daq record`: argument parsing and the handler (the logger lives in ``daq.logger``).

    hilnav daq record -o drive.mcap --serial imu=/dev/ttyUSB0@1M:profile=hg1700-ag58 \\
        --can imu_can=slcan:/dev/ttyACM1@1000000 --gnss gps=/dev/ttyACM0@115200:proto=mixed \\
        [--note TEXT] [--duration S] [--quiet] [--overwrite]

Source syntax is documented in ``daq.sources``. Exit status 0 after a clean stop (Ctrl-C,
SIGTERM, --duration); 2 with one ``hilnav: error: …`` line for bad input or a write error.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from nav.exceptions import HilnavError

DESCRIPTION = "Record serial (IMU), CAN and GNSS sources into one MCAP recording, on one host clock."
SOURCE_HELP = (
    "sources: --serial NAME=PORT[@BAUD[:profile=P,format=8N1,rtscts=0]]  "
    "--gnss NAME=PORT[@BAUD[:proto=nmea|ubx|mixed]]  "
    "--can NAME=INTERFACE:CHANNEL[@BITRATE[:KEY=VALUE,...]] "
    "(python-can bus keywords, e.g. sleep_after_open=0). "
    "PORT is a device or any pyserial URL (loop://, spy://..., socket://host:port). "
    "Serial, GNSS and slcan sources also take read_interval_ms=MS (shortest time between reads, "
    "default 1). Details: docs/logger.md."
)


def add_record_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--output", required=True, help="recording to write (.mcap)")
    p.add_argument(
        "--serial",
        action="append",
        default=[],
        metavar="NAME=PORT@BAUD[:OPTS]",
        help="IMU serial source (repeatable)",
    )
    p.add_argument(
        "--can",
        action="append",
        default=[],
        metavar="NAME=IFACE:CHANNEL@BITRATE[:OPTS]",
        help="CAN source via python-can (repeatable)",
    )
    p.add_argument(
        "--gnss",
        action="append",
        default=[],
        metavar="NAME=PORT@BAUD[:OPTS]",
        help="GNSS serial source, NMEA and/or UBX (repeatable)",
    )
    p.add_argument("--note", help="free-text note stored in the recording's metadata")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.set_defaults(func=run)


def register_record(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``record`` to the ``hilnav daq`` sub-parsers."""
    p = sub.add_parser(
        "record",
        help="record serial/CAN/GNSS sources into an MCAP recording",
        description=DESCRIPTION,
        epilog=SOURCE_HELP,
    )
    add_record_arguments(p)
    return p


def specs_from_args(args: argparse.Namespace) -> list:
    from daq.source_specs import parse_can_spec, parse_serial_spec

    specs: list = [parse_serial_spec(t) for t in args.serial]
    specs += [parse_can_spec(t) for t in args.can]
    specs += [parse_serial_spec(t, gnss=True) for t in args.gnss]
    return specs


def run(args: argparse.Namespace) -> int:
    """Handler: parse sources, record, print a one-line summary per source to stderr."""
    from daq.logger import Logger, status_stream

    specs = specs_from_args(args)
    logger = Logger(
        args.output,
        specs,
        note=args.note,
        duration_s=args.duration,
        status=status_stream(args.quiet),
        overwrite=args.overwrite,
        argv=getattr(args, "argv", None) or ["hilnav", *sys.argv[1:]],
    )
    logger.open_sources()  # every port opens (or fails with one line) before the file exists
    for src in logger.sources:
        for text in src.warnings():
            print(f"hilnav: warning: {text}", file=sys.stderr)
    if not args.quiet:
        print(f"hilnav: recording {len(specs)} source(s) to {args.output} (Ctrl-C to stop)", file=sys.stderr)
    result = logger.run()
    if not args.quiet:
        for name, s in result.sources.items():
            items = " ".join(f"{k}={v}" for k, v in s.items())
            print(f"hilnav: {name}: {items}", file=sys.stderr)
        print(
            f"hilnav: stopped ({result.stop_reason}) after {result.duration_s:.1f} s; wrote {result.path}",
            file=sys.stderr,
        )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry (``python -m daq.record_cli ...``), same behaviour as ``hilnav daq record``."""
    p = argparse.ArgumentParser(prog="hilnav daq record", description=DESCRIPTION, epilog=SOURCE_HELP)
    add_record_arguments(p)
    args = p.parse_args(argv)
    args.argv = ["hilnav", "daq", "record", *(sys.argv[1:] if argv is None else argv)]
    try:
        return int(args.func(args) or 0)
    except HilnavError as exc:
        print(f"hilnav: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
