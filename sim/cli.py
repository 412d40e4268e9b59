"""`hilnav sim render|scenes|check`: render a scene into a recording, list and validate scenes."""

from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="simulate: render scenes into recordings")
    s = p.add_subparsers(dest="sim_command", metavar="SIM_COMMAND")

    r = s.add_parser("render", help="render SCENE (built-in name or .toml) into an MCAP recording")
    r.add_argument("scene", metavar="SCENE")
    r.add_argument("-o", "--out", required=True, metavar="OUT.mcap", help="recording to write")
    r.add_argument("--seed", type=int, default=None, help="override the scene's master seed")
    r.add_argument("--duration", type=float, default=None, metavar="S", help="override duration, s")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_render)

    ls = s.add_parser("scenes", help="list the built-in scenes")
    ls.set_defaults(func=_scenes)

    c = s.add_parser("check", help="validate SCENE and print what it would compute")
    c.add_argument("scene", metavar="SCENE")
    c.set_defaults(func=_check)

    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _render(args: argparse.Namespace) -> int:
    from sim.render import render_scene
    from sim.scene import load_scene

    loaded = load_scene(args.scene)
    progress = not args.quiet and sys.stderr.isatty()
    summary = render_scene(
        loaded, args.out, seed=args.seed, duration_s=args.duration, progress=progress
    )
    print(summary.one_line())
    return 0


def _scenes(args: argparse.Namespace) -> int:
    from sim.scene import builtin_scenes

    for name, desc in builtin_scenes().items():
        print(f"{name:22s} {desc}")
    return 0


def _check(args: argparse.Namespace) -> int:
    from sim.scene import load_error_models, load_scene

    loaded = load_scene(args.scene)
    sc = loaded.scene
    o = sc.outputs
    load_error_models(sc, loaded.origin)  # an unknown model: named with the scene file and key
    from daq.imu_profile import get_profile
    from sim.errors.scene_models import check_scene_error_models

    # the error models load, validate and fit the wire as the render will use them
    profile = get_profile(o.imu_serial.profile if o.imu_serial else "hg1700-ag58")
    check_scene_error_models(sc.sensors, imu_profile=profile if (o.imu_serial or o.imu_can) else None)
    parts = [
        f"{sc.vehicle.kind}",
        f"{sc.scene.duration_s:g} s",
        f"{sc.integration.rate_hz} Hz {sc.integration.integrator}",
        f"wind {sc.environment.wind.turbulence if sc.environment.wind else 'none'}",
        f"imu {(sc.sensors.imu.error_model or 'ideal') if sc.sensors.imu else '-'}",
        f"gnss {f'{sc.sensors.gnss.rate_hz:g} Hz' if sc.sensors.gnss else '-'}",
        "outputs " + (",".join(k for k, v in o.model_dump().items() if isinstance(v, dict)) or "none"),
    ]
    print(f"{loaded.origin}: ok ({'; '.join(parts)})")
    return 0
