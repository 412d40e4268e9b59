"""Command-line of the daq package: ``hilnav log info|export|recover|view`` and ``hilnav daq …``.

Each group has a tuple of registrar functions ``f(subparsers)``; a new command is one more
entry (the logger's ``hilnav daq record`` goes into ``DAQ_COMMANDS``). Handlers import their
modules lazily so ``hilnav --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _register_info(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="per-source counts, rates, time span, errors, gaps, events, metadata")
    p.add_argument("file", help="recording (.mcap)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--no-decode", action="store_true", help="raw statistics only (skip the codecs)")
    _can_profile_args(p)
    p.set_defaults(func=_info)


def _can_profile_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dbc", default=None, help="DBC for CAN sources (default: as the source names)")
    p.add_argument("--mapping", default=None, help="field-mapping TOML (daq.can_profile.load_mapping)")


def _register_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="export sources and truth to npz/csv, CAN to BLF/ASC")
    p.add_argument("file", help="recording (.mcap)")
    p.add_argument("-o", "--out", default=None, help="output folder (default: FILE without .mcap)")
    p.add_argument("--format", default="npz", choices=["npz", "csv", "blf", "asc"], help="default: npz")
    _can_profile_args(p)
    p.set_defaults(func=_export)


def _register_recover(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("recover", help="rebuild a finished recording from one whose writer was killed")
    p.add_argument("file", help="damaged recording (.mcap)")
    p.add_argument("-o", "--out", default=None, help="output (default: FILE with .recovered.mcap)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.set_defaults(func=_recover)


def _register_view(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="copy a recording adding Foxglove channels (GNSS fixes, truth pose, IMU)")
    p.add_argument("file", help="recording (.mcap)")
    p.add_argument("-o", "--out", default=None, help="output (default: FILE with .view.mcap)")
    p.add_argument("--rate", type=float, default=10.0, help="viewing rate, Hz (default 10)")
    p.set_defaults(func=_view)


def _register_record(sub: argparse._SubParsersAction) -> None:
    from daq.record_cli import register_record

    register_record(sub)


LOG_COMMANDS = (_register_info, _register_export, _register_recover, _register_view)
DAQ_COMMANDS: tuple = (_register_record,)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``log`` and ``daq`` command groups to the ``hilnav`` parser."""
    log = subparsers.add_parser("log", help="inspect, export and recover recordings")
    log_sub = log.add_subparsers(dest="log_command", metavar="COMMAND")
    for f in LOG_COMMANDS:
        f(log_sub)
    if DAQ_COMMANDS:
        daq = subparsers.add_parser("daq", help="acquisition: record serial/CAN/GNSS sources")
        daq_sub = daq.add_subparsers(dest="daq_command", metavar="COMMAND")
        for f in DAQ_COMMANDS:
            f(daq_sub)


def _info(args: argparse.Namespace) -> int:
    from daq.log_info import format_info, recording_info

    info = recording_info(args.file, decode=not args.no_decode, dbc=args.dbc, mapping=args.mapping)
    print(json.dumps(info, default=str) if args.json else format_info(info))
    return 0


def _export(args: argparse.Namespace) -> int:
    from daq.export import export

    out = args.out or str(Path(args.file).with_suffix(""))
    files = export(args.file, out, args.format, dbc=args.dbc, mapping=args.mapping)
    for p in files:
        print(p)
    print(f"hilnav: exported {len(files)} files to {out}", file=sys.stderr)
    return 0


def _recover(args: argparse.Namespace) -> int:
    from daq.recording_format import META_HILNAV
    from daq.recover import recover

    src = Path(args.file)
    out = Path(args.out) if args.out else src.with_name(src.stem + ".recovered.mcap")
    rep = recover(src, out)
    if args.json:
        print(json.dumps({"output": str(out), **rep.as_dict()}))
        return 0
    span = (
        f"{rep.start_ns} .. {rep.end_ns} ns ({(rep.end_ns - rep.start_ns) / 1e9:.3f} s)"
        if rep.start_ns is not None
        else "no messages"
    )
    print(f"recovered {rep.messages} messages in {rep.chunks - rep.bad_chunks} chunks, {span}")
    for t, n in rep.topics.items():
        print(f"  {t}: {n} messages")
    print(f"  metadata records {rep.metadata}, attachments {rep.attachments}")
    if rep.finished:
        print("input was a finished file: nothing lost")
    else:
        print(
            f"lost: {rep.lost_tail_bytes} bytes after the last intact record at offset {rep.intact_bytes} "
            f"({rep.stop_reason})"
        )
    if rep.bad_chunks or rep.orphan_messages or rep.bad_attachments:
        print(
            f"lost: {rep.bad_chunks} corrupt chunks ({rep.lost_chunk_bytes} bytes), "
            f"{rep.orphan_messages} messages without channel, {rep.bad_attachments} corrupt attachments"
        )
    print(f"wrote {out}")
    if META_HILNAV not in _metadata_names(out):
        print(
            f"hilnav: warning: no '{META_HILNAV}' metadata survived; {out} is a plain MCAP file",
            file=sys.stderr,
        )
    return 0


def _view(args: argparse.Namespace) -> int:
    from daq.view import add_viewing_channels

    src = Path(args.file)
    out = Path(args.out) if args.out else src.with_name(src.stem + ".view.mcap")
    added = add_viewing_channels(src, out, args.rate)
    print(f"wrote {out} with viewing channels: {', '.join('/decoded/' + a for a in added) or 'none'}")
    return 0


def _metadata_names(path: Path) -> set[str]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return {m.name for m in make_reader(f).iter_metadata()}
