"""`hilnav demo`: the main job on embedded defaults.

Until the replay daemon exists it runs the most complete chain that works and says
which steps it ran. Each step is a function here; the README describes the chain.
"""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the main job on embedded defaults")
    p.add_argument("--out", default="out", help="output folder (default: ./out)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run every step that exists so far, in pipeline order; print what each showed."""
    steps = [step_strapdown]
    for step in steps:
        step(args.out)
    return 0


def step_strapdown(out: str) -> None:
    """Free strapdown INS on an analytic flight: ideal closure and the Schuler response."""
    print("demo: strapdown step not built yet")
