"""`hilnav identify run|report`: sensor-error statistics from a car-test recording."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from nav.exceptions import HilnavError


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", metavar="REC", help="hilnav recording (.mcap) of a GNSS-aided car test")
    p.add_argument(
        "--tc", type=float, default=50.0, metavar="S", help="loop time constant T_c, s (default 50)"
    )
    p.add_argument(
        "--window",
        type=float,
        default=300.0,
        metavar="S",
        help="wave-model window Δt, s (default 300, ≥ 6 T_c)",
    )
    p.add_argument(
        "--model",
        choices=("wave", "continuous", "both"),
        default="both",
        help="gyro bias model(s) to fit and write (default both; the active one: wave)",
    )
    p.add_argument(
        "--mc",
        type=int,
        default=0,
        metavar="N",
        help="Monte Carlo runs for the noise floor (default 0: floor from the covariance)",
    )
    p.add_argument(
        "--mc-mode",
        choices=("full", "linear"),
        default="full",
        help="Monte Carlo floor: full (the whole pipeline on synthetic drives along the recording's "
        "route; default) or linear (the loops' linear error model; ~150x cheaper, gyro noise only)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the Monte Carlo streams")
    p.add_argument(
        "--delay", type=float, default=None, metavar="S", help="use this GNSS delay instead of estimating it"
    )
    p.add_argument(
        "--earth", choices=("sphere", "wgs84"), default=None, help="Earth model (default: the recording's)"
    )
    p.add_argument(
        "--lever-arm",
        type=float,
        nargs=3,
        default=None,
        metavar=("X", "Y", "Z"),
        help="antenna lever arm in body axes, m (default: the recording's)",
    )
    p.add_argument("--imu-source", default=None, help="IMU source name (when the recording has several)")
    p.add_argument("--gnss-source", default=None, help="GNSS source name (when the recording has several)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("identify", help="identify sensor-error statistics from a car-test recording")
    s = p.add_subparsers(dest="identify_command", metavar="IDENTIFY_COMMAND")
    r = s.add_parser("run", help="identify and write an error-model file (loads in `hilnav sim render`)")
    _common(r)
    r.add_argument("-o", "--out", required=True, metavar="ERRORS.toml", help="error-model file to write")
    r.add_argument("--json", action="store_true", help="print the results as one JSON object")
    r.set_defaults(func=_run)
    rep = s.add_parser("report", help="identify and write an HTML report with plots")
    _common(rep)
    rep.add_argument("-o", "--out", required=True, metavar="DIR", help="report folder (index.html + PNGs)")
    rep.set_defaults(func=_report)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _identify(args: argparse.Namespace):
    from identify.pipeline import Settings, identify
    from identify.progress import Progress
    from identify.streams import load_inputs
    from nav.earth import SPHERE, WGS84

    earth = None if args.earth is None else (SPHERE if args.earth == "sphere" else WGS84)
    settings = Settings(
        t_c_s=args.tc,
        window_s=args.window,
        model=args.model,
        mc_runs=args.mc,
        mc_mode=args.mc_mode,
        seed=args.seed,
        delay_s=args.delay,
    )
    inp = load_inputs(
        args.recording,
        imu_source=args.imu_source,
        gnss_source=args.gnss_source,
        earth=earth,
        lever_arm_b_m=args.lever_arm,
    )
    enabled = not args.quiet and sys.stderr.isatty()
    with Progress(total=5 + args.mc, enabled=enabled, desc="identify") as bar:
        return identify(inp, settings, progress=bar.update)


def _run(args: argparse.Namespace) -> int:
    from identify.output import summary, to_error_model
    from sim.errors import save_error_model

    idn = _identify(args)
    out = Path(args.out)
    if out.is_dir():
        raise HilnavError(f"{out}: is a directory; give the error-model file to write")
    model = to_error_model(idn, name=out.stem)
    save_error_model(model, out)
    if args.json:
        print(json.dumps(summary(idn), allow_nan=False, default=_nan_free))
    else:
        s = summary(idn)
        gb = ", ".join(f"{x:+.3f}" for x in s["gyro_bias_deg_per_h"] if x is not None)
        print(
            f"identified {args.recording}: gyro bias [{gb}] °/h, delay {s['gnss_delay_s']:.3f} s; wrote {out}"
        )
        print(f"sources: IMU {s['imu_source']}, GNSS {s['gnss_source']} ({s['gnss_source_reason']})")
    return 0


def _nan_free(o):  # numpy scalars
    return float(o)


def _report(args: argparse.Namespace) -> int:
    from identify.report import write_report

    idn = _identify(args)
    page = write_report(idn, args.out)
    print(f"wrote {page}")
    return 0
