"""The `hilnav` command line: one entry point, sub-commands per package.

Each package that has commands provides ``<package>/cli.py`` with
``register(subparsers)``; handlers import their heavy modules lazily so that
``hilnav --help`` stays fast. Bad input raises :class:`nav.exceptions.HilnavError`,
which is printed as one line (``hilnav: error: ...``) with exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from hilnav import __version__
from nav.exceptions import HilnavError

#: packages whose ``cli.register`` adds sub-commands, in help order
COMMAND_MODULES = ("hilnav.demo", "daq.cli", "sim.cli", "identify.cli", "replay.cli", "hilnav.batch_cli")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hilnav", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"hilnav {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # that package has no commands yet
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        result = args.func(args)
    except HilnavError as exc:
        print(f"hilnav: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a file or device the user named: still one line, never a traceback
        where = f" {exc.filename!r}" if exc.filename else ""
        print(f"hilnav: error:{where} {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hilnav: interrupted", file=sys.stderr)
        return 130
    return int(result or 0)
