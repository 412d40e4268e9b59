"""`hilnav demo`: the whole closed loop on embedded defaults, into one HTML report.

    1. render a synthetic car test drive with HG1700-class errors (parameters printed)
    2. serve it with the replay engine faster than real time — IMU serial and GNSS on
       pseudo-terminals, the IMU's CAN frames on the virtual CAN adapter — into a real
       ``hilnav daq record`` process; check the recorded wire bytes against the served ones
    3. identify the error statistics from that recording; identified against true values
    4. render the Cessna 172P pattern with the identified error model
    5. navigate a free INS on its decoded wire bytes against truth and GNSS
    6. write ``<out>/report/index.html`` (plots beside it, and ``report.json``: the same numbers
       for other tools) and print where it is

The pieces of steps 1–3 are :mod:`hilnav.closed_loop` (shared with the end-to-end test).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from nav.exceptions import HilnavError

DEMO_SCENE = "cessna-pattern"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="the closed loop on embedded defaults: car test → serve → record → identify → aircraft → INS",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("--out", default="out/demo", help="output folder (default: ./out/demo)")
    p.add_argument("--drive-s", type=float, default=480.0, help="car drive length, s (default 480)")
    p.add_argument("--rate", type=float, default=2.5, help="replay rate × real time (default 2.5)")
    p.add_argument("--flight-s", type=float, default=None, help="render only this much of the pattern, s")
    p.add_argument("--seed", type=int, default=3, help="seed of the car drive's errors (default 3)")
    p.set_defaults(func=run)


def _check(args: argparse.Namespace) -> None:
    if not (args.drive_s >= 180.0):
        raise HilnavError(f"--drive-s {args.drive_s:g}: the drive needs ≥ 180 s (a static start and turns)")
    if not (0.1 <= args.rate <= 10.0):
        raise HilnavError(f"--rate {args.rate:g}: give a replay rate between 0.1 and 10")
    if args.flight_s is not None and not (args.flight_s >= 60.0):
        raise HilnavError(f"--flight-s {args.flight_s:g}: render at least 60 s of the pattern")


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise HilnavError(f"--out {args.out!r}: cannot create the output folder ({exc.strerror})") from None
    _check(args)
    t_all = time.perf_counter()
    report: dict[str, Any] = {"out": str(out), "args": vars(args) | {"func": None}}
    drive = step_drive(out, args, report)
    logged = step_serve(out, drive, args, report)
    model = step_identify(out, drive, logged, args, report)
    flight = step_aircraft(out, model, args, report)
    step_navigate(out, flight, report)
    report["wall_s"] = time.perf_counter() - t_all
    page = write_report(out / "report", report)
    text = json.dumps(report, indent=1, default=_plain)
    (out / "report" / "report.json").write_text(text, encoding="utf-8")
    print(f"demo: done in {report['wall_s']:.0f} s; report: {page.resolve()}")
    return 0


def _plain(x: Any) -> Any:
    """numpy scalars and paths for the JSON copy of the report."""
    return x.item() if hasattr(x, "item") else str(x)


def _say(msg: str) -> None:
    print(msg, flush=True)


def step_drive(out: Path, args: argparse.Namespace, report: dict) -> Path:
    """1. The car test drive with HG1700-class errors."""
    from hilnav.closed_loop import HG1700_CLASS, render_drive

    t = time.perf_counter()
    params = ", ".join(f"{k} = {v}" for k, v in HG1700_CLASS.items())
    _say(f"[1/6] render: a {args.drive_s:g}-s car test drive (static start, 90° turns) with HG1700-class "
         f"errors: {params}")  # fmt: skip
    static_s = 120.0 if args.drive_s >= 400 else 60.0  # ≥ 60 s for the Allan ARW/VRW
    rec, em_text = render_drive(out / "drive", duration_s=args.drive_s, seed=args.seed, static_s=static_s)
    report["drive"] = {"path": str(rec), "error_model": em_text, "params": dict(HG1700_CLASS),
                       "wall_s": time.perf_counter() - t}  # fmt: skip
    _say(f"      {rec} in {time.perf_counter() - t:.0f} s")
    return rec


def step_serve(out: Path, drive: Path, args: argparse.Namespace, report: dict) -> Path:
    """2. Serve → record → compare the wire bytes."""
    from hilnav.closed_loop import compare, retime, serve_and_record

    _say(f"[2/6] serve and record: replay at {args.rate:g}× real time over ptys and the virtual CAN "
         f"adapter into `hilnav daq record` (~{args.drive_s / args.rate:.0f} s)")  # fmt: skip
    served = serve_and_record(drive, out / "drive" / "logged.mcap", rate=args.rate,
                              progress=lambda s: _say("      " + s))  # fmt: skip
    cmp = compare(drive, served.logged)
    rows = []
    for src, out_name in served.sources.items():
        o = served.status["outputs"][out_name]
        rows.append({"source": src, "output": out_name, "served": cmp.served[src], "logged": cmp.logged[src],
                     "equal": cmp.equal[src], "frames": o["frames"], "unsent": o["unsent"],
                     "unsent_bytes": o.get("unsent_bytes", 0), "late": o["late"],
                     "p99_us": (o.get("send_err_us") or {}).get("p99")})  # fmt: skip
        _say(f"      {src} → {out_name}: served {cmp.served[src]}, logged {cmp.logged[src]} "
             f"({'byte for byte' if cmp.equal[src] else 'DIFFERENT'}), unsent {o['unsent']} frames, "
             f"{o.get('unsent_bytes', 0)} bytes")  # fmt: skip
    report["serve"] = {"rows": rows, "wall_s": served.wall_s, "rate": args.rate, "ok": cmp.ok}
    if not cmp.ok:
        _say("      warning: the recording differs from the served stream (a loaded host: lower --rate)")
    return retime(served.logged, out / "drive" / "logged-realtime.mcap", args.rate)


def step_identify(out: Path, drive: Path, logged: Path, args: argparse.Namespace, report: dict) -> Path:
    """3. Identify from the logged recording; against the truth."""
    from hilnav.closed_loop import HG1700_CLASS, true_errors
    from identify.output import summary, to_error_model
    from identify.pipeline import Settings, identify
    from identify.report import write_report as identify_report
    from identify.streams import load_inputs
    from sim.errors import save_error_model

    t = time.perf_counter()
    settings = Settings(t_c_s=10.0, window_s=60.0)
    _say(f"[3/6] identify: T_c {settings.t_c_s:g} s, window {settings.window_s:g} s, from {logged.name}")
    idn = identify(load_inputs(logged), settings)
    s = summary(idn)
    model = out / "identified-errors.toml"
    save_error_model(to_error_model(idn, name="demo-identified"), model)
    identify_report(idn, out / "report" / "identify")
    truth = true_errors(drive)
    rows = []
    for i, ax in enumerate("xyz"):
        rows.append(_row(f"gyro bias {ax}", s["gyro_bias_deg_per_h"][i], s["gyro_bias_se_deg_per_h"][i],
                         truth["gyro_bias_deg_per_h"][i], "°/h"))  # fmt: skip
    for i, ax in enumerate("xy"):
        rows.append(_row(f"accel bias {ax}", s["accel_bias_mps2"][i], s["accel_bias_se_mps2"][i],
                         truth["accel_bias_mps2"][i], "m/s²"))  # fmt: skip
    true = HG1700_CLASS
    rows.append(_row("GNSS delay", s["gnss_delay_s"], s["gnss_delay_se_s"], true["gnss_delay_s"], "s"))
    rows.append(_row("GNSS velocity noise", s["gnss_vel_sigma_mps"], None, true["gnss_vel_sigma_mps"], "m/s"))
    if s.get("arw_deg_per_sqrt_h"):
        arw = float(np.mean(s["arw_deg_per_sqrt_h"]))
        rows.append(_row("ARW (mean of axes)", arw, None, true["arw_deg_per_sqrt_h"], "°/√h"))
    for r in rows:
        _say(f"      {r['name']:<20} identified {r['value_s']:>12} ± {r['se_s']:<10} true {r['truth_s']:>12} "
             f"{r['unit']}  {r['verdict']}")  # fmt: skip
    report["identify"] = {"rows": rows, "model": str(model), "wall_s": time.perf_counter() - t,
                          "notes": s.get("notes", [])}  # fmt: skip
    return model


def _row(name: str, value: float | None, se: float | None, truth: float, unit: str) -> dict:
    def fmt(x: float | None) -> str:
        return "—" if x is None or not np.isfinite(x) else f"{x:.4g}"

    if value is None:
        verdict = "not observable on this drive"
    elif se is None or not se:
        verdict = f"{abs(value - truth) / abs(truth) * 100:.0f} % off" if truth else ""
    else:
        k = abs(value - truth) / se
        verdict = f"{k:.1f} σ" + (" (outside 3 σ)" if k > 3 else "")
    return {"name": name, "value": value, "se": se, "truth": truth, "unit": unit, "verdict": verdict,
            "value_s": fmt(value), "se_s": fmt(se), "truth_s": fmt(truth)}  # fmt: skip


def step_aircraft(out: Path, model: Path, args: argparse.Namespace, report: dict) -> Path:
    """4. The Cessna 172P pattern rendered with the identified error model."""
    import re
    from importlib.resources import files

    from sim.render import render_scene

    t = time.perf_counter()
    text = (files("sim") / "data" / "scenes" / f"{DEMO_SCENE}.toml").read_text(encoding="utf-8")
    text, n = re.subn(r'error_model\s*=\s*"[^"]*"', f'error_model = "{model.resolve()}"', text)
    if n == 0:
        raise HilnavError(f"the built-in {DEMO_SCENE} scene names no error model to replace")
    scene = out / f"{DEMO_SCENE}-identified.toml"
    scene.write_text(text, encoding="utf-8")
    rec = out / f"{DEMO_SCENE}-identified.mcap"
    rec.unlink(missing_ok=True)
    what = f"the first {args.flight_s:g} s of " if args.flight_s else ""
    _say(f"[4/6] render: {what}the Cessna 172P pattern with the identified error model (a few minutes)")
    summary = render_scene(str(scene), rec, duration_s=args.flight_s)
    _say("      " + summary.one_line())
    report["aircraft"] = {"path": str(rec), "line": summary.one_line(), "wall_s": time.perf_counter() - t}
    return rec


def step_navigate(out: Path, flight: Path, report: dict) -> None:
    """5. Free INS (two-sample) on the decoded wire bytes from the true initial state, against the
    trajectory truth; the GNSS fixes against the same truth."""
    from daq.decode import decode_gnss, gnss_sources
    from daq.hg1700 import decode_buffer
    from daq.imu_profile import get_profile
    from daq.recording import RecordingReader
    from identify.streams import earth_from_metadata
    from nav.earth import SPHERE
    from nav.frames import attitude_error, quat_to_dcm
    from nav.strapdown import InsState, run_free_ins

    _say("[5/6] navigate: free INS on the aircraft's decoded IMU bytes vs. truth and GNSS")
    rec = RecordingReader(flight)
    earth = earth_from_metadata(rec.metadata) or SPHERE
    profile = get_profile(rec.sources["imu"].settings["profile"])
    data, _, _ = rec.read_bytes("imu")
    frames, _ = decode_buffer(data, profile)
    inertial = frames.is_inertial
    dtheta = frames.to_body(frames.dtheta_rad[inertial])
    dv = frames.to_body(frames.dv_mps[inertial])
    truth = rec.read_truth("trajectory")  # row k is the end of IMU frame k (row 0: the start)
    init = InsState(float(truth["lat_rad"][0]), float(truth["lon_rad"][0]), float(truth["h_m"][0]),
                    truth["vel_enu_mps"][0].copy(), quat_to_dcm(truth["q_bl"][0]))  # fmt: skip
    sol = run_free_ins(dtheta, dv, init, dt_ns=10_000_000, earth=earth, decimate=10)
    k = sol.index
    t_s = truth["t_ns"][k] / 1e9
    rm, rn = earth.radii(truth["lat_rad"][k])
    lat_k, h_k = truth["lat_rad"][k], truth["h_m"][k]
    d_north = (sol.lat - lat_k) * (rm + h_k)
    d_east = (sol.lon - truth["lon_rad"][k]) * (rn + h_k) * np.cos(lat_k)
    ins_h = np.hypot(d_north, d_east)
    ins_dv = np.linalg.norm(sol.v_enu - truth["vel_enu_mps"][k], axis=1)
    att = np.degrees(np.linalg.norm(attitude_error(sol.c_bl, quat_to_dcm(truth["q_bl"][k])), axis=1))
    g = decode_gnss(rec, gnss_sources(rec)[0])
    ok = g.valid
    tg = g.t_ns[ok]
    lat_t = np.interp(tg, truth["t_ns"], truth["lat_rad"])
    lon_t = np.interp(tg, truth["t_ns"], truth["lon_rad"])
    rmg, rng = earth.radii(lat_t)
    gnss_h = np.hypot((g.lat_rad[ok] - lat_t) * rmg, (g.lon_rad[ok] - lon_t) * rng * np.cos(lat_t))
    marks = [m for m in (60.0, 300.0, 600.0, float(t_s[-1])) if m <= t_s[-1]]
    cells = []
    for m in marks:
        j = int(np.searchsorted(t_s, m))
        j = min(j, len(t_s) - 1)
        cells.append({"t_min": t_s[j] / 60, "pos_m": float(ins_h[j]), "vel_mps": float(ins_dv[j]),
                      "att_deg": float(att[j])})  # fmt: skip
        _say(f"      {t_s[j] / 60:5.1f} min: INS position error {ins_h[j]:8.1f} m, "
             f"velocity {ins_dv[j]:6.2f} m/s, attitude {att[j]:.3f}°")  # fmt: skip
    _say(f"      GNSS horizontal error: median {np.median(gnss_h):.2f} m, max {gnss_h.max():.2f} m "
         f"({ok.sum()} fixes)")  # fmt: skip
    plot = _plot_navigation(out / "report", t_s, ins_h, ins_dv, att, (tg - truth["t_ns"][0]) / 1e9, gnss_h)
    report["navigate"] = {"cells": cells, "gnss_median_m": float(np.median(gnss_h)),
                          "gnss_max_m": float(gnss_h.max()), "plot": plot}  # fmt: skip


def _plot_navigation(out: Path, t_s, ins_h, ins_dv, att, tg_s, gnss_h) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    ax[0].semilogy(t_s / 60, np.maximum(ins_h, 1e-3), label="free INS (identified errors)")
    ax[0].semilogy(tg_s / 60, np.maximum(gnss_h, 1e-3), ".", ms=1, label="GNSS fixes")
    ax[0].set_ylabel("horizontal position error, m")
    ax[0].legend()
    ax[1].plot(t_s / 60, ins_dv)
    ax[1].set_ylabel("|velocity error|, m/s")
    ax[2].plot(t_s / 60, att)
    ax[2].set_ylabel("attitude error, °")
    ax[2].set_xlabel("time, min")
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.suptitle("Cessna 172P pattern: free INS on the rendered wire bytes vs. truth")
    fig.tight_layout()
    name = "navigation.png"
    fig.savefig(out / name, dpi=90)
    plt.close(fig)
    return name


_PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>hilnav demo: the closed loop</title>
<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:collapse}
td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}th{background:#eee}.bad{color:#b00}
img{max-width:100%}td:first-child{text-align:left}</style></head><body>
<h1>The closed loop: car test → identified errors → aircraft sensor streams → navigation</h1>
<p>Everything below ran in one <code>hilnav demo</code> ({{ "%.0f"|format(r.wall_s) }} s),
into <code>{{ r.out }}</code>.</p>
<h2>1. Car test drive</h2>
<p><code>{{ r.drive.path }}</code>: {{ r.args.drive_s }} s, seed {{ r.args.seed }}, HG1700-class errors:</p>
<pre>{{ r.drive.error_model }}</pre>
<h2>2. Served and recorded</h2>
<p>Replay at {{ r.serve.rate }}× real time ({{ "%.1f"|format(r.serve.wall_s) }} s)
into <code>hilnav daq record</code>:
{% if r.serve.ok %}the recording equals the served stream byte for byte{% else %}
<span class="bad">the recording differs from the served stream</span>{% endif %}.</p>
<table><tr><th>source</th><th>output</th><th>served (bytes / CAN frames)</th><th>logged</th><th>equal</th>
<th>pieces sent</th><th>unsent frames</th><th>unsent bytes</th>
<th>late &gt; 500 µs</th><th>send-time error p99, µs</th></tr>
{% for x in r.serve.rows %}<tr><td>{{ x.source }}</td><td>{{ x.output }}</td><td>{{ x.served }}</td>
<td>{{ x.logged }}</td><td>{{ "yes" if x.equal else "NO" }}</td><td>{{ x.frames }}</td>
<td>{{ x.unsent }}</td><td>{{ x.unsent_bytes }}</td>
<td>{{ x.late }}</td><td>{{ x.p99_us }}</td></tr>{% endfor %}</table>
<h2>3. Identified against true</h2>
<table><tr><th>parameter</th><th>identified</th><th>standard error</th><th>true</th><th>unit</th>
<th></th></tr>
{% for x in r.identify.rows %}<tr><td>{{ x.name }}</td><td>{{ x.value_s }}</td><td>{{ x.se_s }}</td>
<td>{{ x.truth_s }}</td><td>{{ x.unit }}</td><td>{{ x.verdict }}</td></tr>{% endfor %}</table>
<p>True gyro biases are the realised ones averaged over the drive; the full identification report with its
plots: <a href="identify/index.html">identify/index.html</a>.
Error model written: <code>{{ r.identify.model }}</code>.</p>
{% if r.identify.notes %}<ul>{% for n in r.identify.notes %}<li>{{ n }}</li>{% endfor %}</ul>{% endif %}
<h2>4. Aircraft render with the identified model</h2><p>{{ r.aircraft.line }}</p>
<h2>5. Free INS against truth and GNSS</h2>
<table><tr><th>time, min</th><th>horizontal position error, m</th><th>|velocity error|, m/s</th>
<th>attitude error, °</th></tr>{% for c in r.navigate.cells %}<tr><td>{{ "%.1f"|format(c.t_min) }}</td>
<td>{{ "%.1f"|format(c.pos_m) }}</td><td>{{ "%.3f"|format(c.vel_mps) }}</td>
<td>{{ "%.4f"|format(c.att_deg) }}</td>
</tr>{% endfor %}</table>
<p>GNSS horizontal error: median {{ "%.2f"|format(r.navigate.gnss_median_m) }} m,
max {{ "%.2f"|format(r.navigate.gnss_max_m) }} m.</p>
<img src="{{ r.navigate.plot }}" alt="navigation errors">
</body></html>
"""


def write_report(out_dir: Path, report: dict) -> Path:
    """6. ``out_dir/index.html``."""
    from jinja2 import Environment, select_autoescape

    out_dir.mkdir(parents=True, exist_ok=True)
    env = Environment(autoescape=select_autoescape(default=True, default_for_string=True))
    page = out_dir / "index.html"
    page.write_text(env.from_string(_PAGE).render(r=report), encoding="utf-8")
    _say(f"[6/6] report: {page}")
    return page
