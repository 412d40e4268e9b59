"""`hilnav batch`: Monte Carlo renders over seeds and identification over many recordings, on a local
process pool or a Dask cluster (``--scheduler tcp://HOST:8786``, optional extra ``hilnav[dask]``).

    hilnav batch render SCENE --seeds 1-100 -o dir/ [--duration S] [--scheduler tcp://…] [--workers N]
    hilnav batch identify dir/*.mcap [-o summary/] [--tc S] [--window S] [--mc N] [--mc-mode M]
        [--json] [--scheduler …]
"""

from __future__ import annotations

import argparse
import json
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("batch", help="renders over seeds, identification over recordings (local or Dask)")
    bs = p.add_subparsers(dest="batch_command", metavar="BATCH_COMMAND")
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument("--scheduler", metavar="ADDRESS",
                       help="Dask scheduler, e.g. tcp://host:8786 (default: local processes)")  # fmt: skip
        q.add_argument("--workers", type=int, default=None, help="local pool size (default: CPUs, at most 8)")
        q.add_argument("--quiet", action="store_true", help="no progress lines")

    r = bs.add_parser("render", help="render a scene once per seed")
    r.add_argument("scene", metavar="SCENE", help="built-in scene name or scene TOML")
    r.add_argument("--seeds", required=True, help="seeds: N, N-M, or a comma list of those")
    r.add_argument("-o", "--out", required=True, metavar="DIR", help="folder for the recordings")
    r.add_argument("--duration", type=float, default=None, metavar="S", help="override the duration, s")
    r.add_argument("--json", action="store_true", help="print one JSON object with every job's summary")
    common(r)
    r.set_defaults(func=run_render)

    i = bs.add_parser("identify", help="identify each recording; summary table and histograms")
    i.add_argument("recordings", nargs="+", metavar="REC", help="recordings (.mcap)")
    i.add_argument("-o", "--out", default="batch-identify", metavar="DIR",
                   help="folder for summary.json and histogram PNGs (default: ./batch-identify)")  # fmt: skip
    i.add_argument("--tc", type=float, default=50.0, metavar="S", help="loop time constant, s (default 50)")
    i.add_argument("--window", type=float, default=300.0, metavar="S", help="window, s (default 300)")
    i.add_argument("--mc", type=int, default=0, metavar="N", help="Monte Carlo runs of the noise floor")
    i.add_argument("--mc-mode", choices=("full", "linear"), default="full",
                   help="Monte Carlo floor: full pipeline (default) or linear model")  # fmt: skip
    i.add_argument("--seed", type=int, default=0, help="seed of the Monte Carlo streams")
    i.add_argument("--json", action="store_true", help="print the summary as JSON")
    common(i)
    i.set_defaults(func=run_identify)


def _progress(quiet: bool, what: str):
    if quiet:
        return None

    def show(done: int, total: int) -> None:
        print(f"\r{what}: {done}/{total}", end="\n" if done == total else "", file=sys.stderr, flush=True)

    return show


def run_render(args: argparse.Namespace) -> int:
    from nav.exceptions import HilnavError
    from sim.batch import open_executor, parse_seeds, render_seeds

    seeds = parse_seeds(args.seeds)
    with open_executor(args.scheduler, workers=args.workers) as ex:
        res = render_seeds(args.scene, seeds, args.out, executor=ex, duration_s=args.duration,
                           progress=_progress(args.quiet, f"render {args.scene}"))  # fmt: skip
    failed = [r for r in res if "error" in r]
    if args.json:
        print(json.dumps({"scene": args.scene, "jobs": res}))
    else:
        wall = [r["wall_s"] for r in res if "wall_s" in r]
        print(f"rendered {len(res) - len(failed)} of {len(res)} seeds of {args.scene} into {args.out}"
              + (f" (median {sorted(wall)[len(wall) // 2]:.1f} s per render)" if wall else ""))  # fmt: skip
    if failed:
        first = failed[0]
        raise HilnavError(f"{len(failed)} render(s) failed, first: seed {first['seed']}: {first['error']}")
    return 0


def run_identify(args: argparse.Namespace) -> int:
    from pathlib import Path

    from identify.batch import format_table, histograms, identify_many, table
    from identify.pipeline import Settings
    from nav.exceptions import HilnavError
    from sim.batch import open_executor

    settings = Settings(
        t_c_s=args.tc, window_s=args.window, mc_runs=args.mc, mc_mode=args.mc_mode, seed=args.seed
    )
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise HilnavError(f"-o {args.out!r}: cannot create the folder ({exc.strerror})") from None
    with open_executor(args.scheduler, workers=args.workers) as ex:
        res = identify_many(args.recordings, settings, executor=ex,
                            progress=_progress(args.quiet, "identify"))  # fmt: skip
    failed = [r for r in res if "error" in r]
    t = table(res)
    pngs = histograms(t, out)
    doc = {"settings": settings.as_dict(), "recordings": len(res), "failed": [
        {"recording": r["recording"], "error": r["error"]} for r in failed],
        "parameters": t, "histograms": [str(p) for p in pngs]}  # fmt: skip
    (out / "summary.json").write_text(json.dumps(doc, indent=1, default=str))
    if args.json:
        print(json.dumps(doc, default=str))
    else:
        print(format_table(t, len(res), len(failed)))
        for r in failed:
            print(f"failed: {r['recording']}: {r['error']}")
        print(f"histograms and summary.json in {out}")
    if len(failed) == len(res):
        raise HilnavError(f"no recording could be identified; first: {failed[0]['error']}")
    return 0
