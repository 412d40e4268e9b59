"""The speed/accuracy choices a user makes, measured side by side in one run → docs/tradeoffs.md.

    python -m bench.tradeoffs [--quick] [--json] [--no-write]

Sections (each a table, a PNG of error against cost in docs/, and a recommended default):

1. simulator: integrator (euler, rk2, rk4) × internal rate, per scene type (car, aircraft):
   error = largest difference of the ideal Δθ / Δv increments from an rk4 render at 4 kHz (the
   reference), cost = render CPU time per simulated second;
2. strapdown: algorithm (first-order, two-sample) × IMU rate on an analytic 3 °/s climbing turn:
   error = largest |δv| of the free INS against the exact motion, cost = CPU ns per step;
3. identification: T_c × window on a car drive with HG1700-class noise and a stepping gyro bias:
   error = RMS window-bias error against the realised window means, cost = identification time;
4. replay timing: sleep-only against sleep + spin: send-time error p99/max against CPU;
5. recording: truth channels on/off and MCAP compression: file size against render time.

Costs are medians of ``runs`` repeats (1 with --quick, 3 otherwise); errors are deterministic.
"""

# ruff: noqa: E501  (the page's sentences and table specs read better unwrapped)
from __future__ import annotations

import argparse
import json
import math
import re
import statistics
import tempfile
import time
from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np

DOCS = Path(__file__).resolve().parent.parent / "docs"
DPH = math.pi / 180 / 3600


def _cpu(fn, runs: int) -> tuple[float, float, Any]:
    """Medians over runs of (process CPU s, wall s) and the last result."""
    cpu, wall, out = [], [], None
    for _ in range(runs):
        c, w = time.process_time(), time.perf_counter()
        out = fn()
        cpu.append(time.process_time() - c)
        wall.append(time.perf_counter() - w)
    return statistics.median(cpu), statistics.median(wall), out


# ------------------------------------------------------------------ 1. simulator
def _scene_text(name: str, rate: int, integrator: str, duration_s: float = 120.0) -> str:
    """A scene with another integrator and rate: the built-in Cessna pattern (its truth has the
    ideal increments by default), or for "car" an identification drive with turns every 20 s."""
    if name == "car":
        from identify.drive_plan import scene_toml

        t = scene_toml(duration_s, static_s=10.0, turn_every_s=20.0, ideal_imu_truth=True)
    else:
        t = (files("sim") / "data" / "scenes" / f"{name}.toml").read_text(encoding="utf-8")
    t = re.sub(r"(\[integration\][^\[]*?)rate_hz\s*=\s*\d+", rf"\g<1>rate_hz = {rate}", t, count=1, flags=re.S)
    t = re.sub(r'integrator\s*=\s*"[a-z0-9]+"', f'integrator = "{integrator}"', t, count=1)
    return t


def simulator(tmp: Path, quick: bool, runs: int) -> dict[str, Any]:
    from daq.recording_reader import RecordingReader
    from sim.render import render_scene
    from sim.scene import load_scene

    # the pattern's first 90 s in both modes: at 95.7 s the pilot takes a threshold decision (a
    # mode switch at the step that crosses it), whose time differs by a fraction of a step between
    # rates, so from then on every setting differs from the 4-kHz reference by the same ~1.3e-4 rad
    # per frame whatever its integrator: that measures the event's timing, not the integration
    scenes = {"car": ("car", 300.0 if not quick else 120.0), "aircraft": ("cessna-pattern", 90.0)}
    combos = [("euler", 400), ("rk2", 200), ("rk2", 400), ("rk4", 100), ("rk4", 200), ("rk4", 400), ("rk4", 1000)]
    if quick:
        combos = [("euler", 400), ("rk2", 400), ("rk4", 200), ("rk4", 400), ("rk4", 1000)]
    out: dict[str, Any] = {}
    for kind, (name, dur) in scenes.items():
        def render(integ: str, rate: int, n_runs: int, name: str = name, dur: float = dur) -> tuple[float, dict]:
            sp = tmp / f"{name}-{integ}-{rate}.toml"
            sp.write_text(_scene_text(name, rate, integ, dur))
            rec = tmp / f"{name}-{integ}-{rate}.mcap"
            scene = load_scene(sp)

            def go():
                rec.unlink(missing_ok=True)
                return render_scene(scene, rec, duration_s=dur)

            render_scene(scene, rec, duration_s=2.0)  # compile this integrator's kernels first
            cpu, _, _ = _cpu(go, n_runs)
            return cpu, RecordingReader(rec).read_truth("ideal_imu")

        _, ref = render("rk4", 4000, 1)
        rows = []
        for integ, rate in combos:
            cpu, ide = render(integ, rate, runs)
            n = min(len(ide["t_ns"]), len(ref["t_ns"]))
            rows.append({"integrator": integ, "rate_hz": rate,
                         "dtheta_err_rad": float(np.abs(ide["dtheta_rad"][:n] - ref["dtheta_rad"][:n]).max()),
                         "dv_err_mps": float(np.abs(ide["dv_mps"][:n] - ref["dv_mps"][:n]).max()),
                         "cpu_s_per_sim_s": cpu / dur, "cpu_ms_per_sim_s": cpu / dur * 1e3})  # fmt: skip
        out[kind] = {"scene": name, "duration_s": dur, "rows": rows}
    return out


# ------------------------------------------------------------------ 2. strapdown
def strapdown(quick: bool, runs: int) -> dict[str, Any]:
    from nav.constants import DEG, NS_PER_S
    from nav.motion import ClimbingTurn, reference
    from nav.strapdown import run_free_ins

    minutes = 2.0 if quick else 10.0
    rows = []
    for rate in (50, 100, 200, 400):
        dt_ns = NS_PER_S // rate
        n = round(minutes * 60 * rate)
        ref = reference(ClimbingTurn(lat0=45.0 * DEG), n, dt_ns, order=4, truth_every=rate)
        for alg in ("first-order", "two-sample"):
            run_free_ins(ref.dtheta[:10], ref.dv[:10], ref.init, dt_ns=dt_ns, algorithm=alg)  # compile
            cpu, _, sol = _cpu(lambda a=alg, d=dt_ns, r=ref, k=rate: run_free_ins(
                r.dtheta, r.dv, r.init, dt_ns=d, algorithm=a, decimate=k), runs)  # fmt: skip
            dv = float(np.abs(sol.v_enu - ref.v_enu).max())
            rows.append({"algorithm": alg, "rate_hz": rate, "v_err_mps": dv, "ns_per_step": cpu / n * 1e9,
                         "cpu_s_per_hour": cpu / n * rate * 3600})  # fmt: skip
    return {"minutes": minutes, "rows": rows}


# ------------------------------------------------------------------ 3. identification
def identification(tmp: Path, quick: bool, runs: int) -> dict[str, Any]:
    from daq.recording_reader import RecordingReader
    from identify.drive_plan import error_model_toml, scene_toml
    from identify.pipeline import Settings, identify
    from identify.streams import load_inputs
    from sim.render import render_scene
    from sim.scene import load_scene

    minutes = 40.0 if quick else 90.0
    em = tmp / "em.toml"
    em.write_text(error_model_toml(arw_deg_per_sqrt_h=0.125, vrw_ft_per_s_per_sqrt_h=0.065, gnss_delay_s=0.1,
                                   gnss_vel_sigma_mps=0.05, step_interval_s=300.0, step_sigma_deg_per_h=0.3))  # fmt: skip
    sp = tmp / "drive.toml"
    sp.write_text(scene_toml(minutes * 60, error_model=str(em), seed=3, static_s=300.0))
    rec = tmp / "drive.mcap"
    render_scene(load_scene(sp), rec)
    inp = load_inputs(rec)
    e = RecordingReader(rec).read_truth("imu_errors")
    gb = e["gyro_bias_radps"][:, :2]
    t = (e["t_ns"] - e["t_ns"][0]) / 1e9
    pairs = [(20.0, 150.0), (20.0, 300.0), (50.0, 300.0), (50.0, 600.0), (100.0, 600.0)]
    rows = []
    for tc, win in pairs:
        s = Settings(t_c_s=tc, window_s=win)
        _, wall, idn = _cpu(lambda s=s: identify(inp, s), runs)
        true_w = np.array([gb[(t >= a) & (t < a + win)].mean(0) for a in idn.window_start_s])
        we = (idn.window_bias - true_w)[1:-1]
        const = np.array([idn.fit.value("gyro_x"), idn.fit.value("gyro_y")])
        rows.append({"t_c_s": tc, "window_s": win, "windows": len(idn.window_start_s),
                     "window_err_deg_per_h": float(np.sqrt(np.mean(we**2)) / DPH) if len(we) else math.nan,
                     "const_err_deg_per_h": float(np.sqrt(np.mean((const - gb.mean(0)) ** 2)) / DPH),
                     "wall_s": wall})  # fmt: skip
    return {"minutes": minutes, "rows": rows}


# ------------------------------------------------------------------ 4. replay timing
def replay_timing(tmp: Path, quick: bool, runs: int) -> dict[str, Any]:
    from hilnav.testing_replay import start_reader, write_replay_recording
    from replay.session import OutputSpec, Session, SessionConfig

    dur = 5.0 if quick else 20.0
    rec = tmp / "replay.mcap"
    write_replay_recording(rec, dur, can_hz=600.0)
    rows = []
    for timing in ("sleep", "spin"):
        p99, mx, cpu = [], [], []
        for _ in range(runs):
            cfg = SessionConfig(recording=rec, run_dir=tmp / "run", timing=timing,
                                outputs=[OutputSpec(name="imu", kind="pty"), OutputSpec(name="gnss", kind="pty"),
                                         OutputSpec(name="can", kind="slcan-pty")])  # fmt: skip
            with Session(cfg) as s:
                readers = [start_reader(["pty-reader", "--port", s.ports[o], "--out", str(tmp / f"{o}.npz"),
                                         "--idle-s", "2"]) for o in ("imu", "gnss")]  # fmt: skip
                readers.append(start_reader(["can-reader", "--port", s.ports["can"], "--out", str(tmp / "can.npz"),
                                             "--idle-s", "2"]))  # fmt: skip
                time.sleep(0.3)
                s.start()
                s.wait(dur * 3 + 30)
                st = s.status(fresh=True)
            for r in readers:
                r.communicate(timeout=30)
            p99.append(max(o["send_err_us"]["p99"] for o in st["outputs"].values()))
            mx.append(max(o["send_err_us"]["max"] for o in st["outputs"].values()))
            cpu.append(st.get("cpu_percent", math.nan))
        rows.append({"timing": timing, "send_err_p99_us": statistics.median(p99), "send_err_max_us": statistics.median(mx),
                     "cpu_percent": statistics.median(cpu)})  # fmt: skip
    return {"duration_s": dur, "rows": rows}


# ------------------------------------------------------------------ 5. truth and compression
def load_scene_text(tmp: Path, text: str):
    from sim.scene import load_scene

    p = tmp / "scene.toml"
    p.write_text(text)
    return load_scene(p)


def recording(tmp: Path, quick: bool, runs: int) -> dict[str, Any]:
    from identify.drive_plan import scene_toml
    from sim.render import render_scene
    from sim.scene import load_scene

    dur = 120.0 if quick else 600.0
    base = scene_toml(dur, static_s=10.0, turn_every_s=20.0, imu_can=True, ideal_imu_truth=True)
    base = base.replace("[outputs.truth]\nrate_hz = 10\ntrajectory = false", "[outputs.truth]\nrate_hz = 100\ntrajectory = true")
    rows = []
    for truth in (True, False):
        for comp in ("none", "lz4", "zstd"):
            t = base
            if not truth:
                t = re.sub(r"\[outputs\.truth\][^\[]*", "", t, flags=re.S)
            t = re.sub(r"(\[outputs\.imu_serial\])", f'[outputs]\ncompression = "{comp}"\n\n\\1', t, count=1)
            render_scene(load_scene_text(tmp, t), tmp / "warm.mcap", duration_s=2.0)
            sp = tmp / f"car-{truth}-{comp}.toml"
            sp.write_text(t)
            rec = tmp / f"car-{truth}-{comp}.mcap"
            scene = load_scene(sp)

            def go(scene=scene, rec=rec):
                rec.unlink(missing_ok=True)
                return render_scene(scene, rec, duration_s=dur)

            cpu, wall, _ = _cpu(go, runs)
            rows.append({"truth": "on" if truth else "off", "compression": comp, "mb_per_hour": rec.stat().st_size / dur * 3600 / 1e6,
                         "cpu_s_per_sim_s": cpu / dur, "cpu_ms_per_sim_s": cpu / dur * 1e3,
                         "wall_ms_per_sim_s": wall / dur * 1e3})  # fmt: skip
    return {"duration_s": dur, "rows": rows}


# ------------------------------------------------------------------ plots, page
def _plot(name: str, title: str, series: list[tuple[str, list[float], list[float], list[str]]],
          xlabel: str, ylabel: str, logx: bool = True, logy: bool = True) -> str:  # fmt: skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for label, x, y, notes in series:
        ax.plot(x, y, "o", label=label)
        for xi, yi, n in zip(x, y, notes, strict=True):
            ax.annotate(n, (xi, yi), fontsize=7, xytext=(3, 3), textcoords="offset points")
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fn = f"tradeoffs_{name}.png"
    fig.savefig(DOCS / fn, dpi=80)
    plt.close(fig)
    return fn


def _table(rows: list[dict], cols: list[tuple[str, str, str]]) -> str:
    head = "| " + " | ".join(h for h, _, _ in cols) + " |\n|" + "---|" * len(cols) + "\n"
    body = "".join("| " + " | ".join(format(r[k], f) if isinstance(r[k], float) else str(r[k])
                                     for _, k, f in cols) + " |\n" for r in rows)  # fmt: skip
    return head + body


def _floor(x: float, tiny: float = 1e-18) -> float:
    return max(x, tiny)


def page(res: dict[str, Any], quick: bool) -> str:
    """docs/tradeoffs.md from one run's results (and its PNGs)."""
    md = ["# Speed and accuracy: the choices and what they cost\n",
          "Generated by `python -m bench.tradeoffs" + (" --quick" if quick else "") + "` on "
          f"{res['host']} ({res['date']}); every number below was measured in that one run, side by side. "
          "Costs are process CPU times (" + ("one run each, --quick" if res["runs"] == 1 else f"medians of {res['runs']} runs")
          + "), so other load on the machine moves them less than wall time; errors are "
          "deterministic. Regenerate after changing any of the code measured.\n"]  # fmt: skip
    # 1. simulator
    md.append("## 1. Simulator: integrator and internal rate, per scene type\n")
    md.append("Error: the largest difference of the ideal Δθ (rad) / Δv (m/s) per 10-ms frame from the same scene "
              "rendered with rk4 at 4 kHz; cost: render CPU seconds per simulated second (the whole render: "
              "vehicle, sensors, errors, encoding, file). The HG1700's Δθ quantum is 1.1e-7 rad "
              "(2⁻²³ rad), its Δv quantum 2.4e-4 m/s: differences far below those are invisible on the wire.\n")  # fmt: skip
    series = []
    for kind, sec in res["simulator"].items():
        rows = sec["rows"]
        what = "an identification car drive, 90° turns every 20 s" if sec["scene"] == "car" else f"`{sec['scene']}`"
        md.append(f"**{kind}** ({what}, first {sec['duration_s']:g} s)\n")
        if sec["scene"] != "car":
            md.append("Only the first 90 s: at 95.7 s the pilot takes a threshold decision at the step that "
                      "crosses it; its time differs by a fraction of a step between rates, and from then on "
                      "every setting differs from the reference by the same ~1.3e-4 rad per frame, which "
                      "measures that event's timing, not the integrator.\n")
        md.append(_table(rows, [("integrator", "integrator", ""), ("rate, Hz", "rate_hz", ""),
                                ("max Δθ error, rad", "dtheta_err_rad", ".2e"), ("max Δv error, m/s", "dv_err_mps", ".2e"),
                                ("CPU ms / sim s", "cpu_ms_per_sim_s", ".2f")]))  # fmt: skip
        ok = [r for r in rows if r["dtheta_err_rad"] < 1.1e-9 and r["dv_err_mps"] < 2.4e-6]
        if ok:
            best = min(ok, key=lambda r: r["cpu_s_per_sim_s"])
            md.append(f"\nRecommended for {kind} scenes: **{best['integrator']} at {best['rate_hz']} Hz** — the cheapest "
                      "setting whose increments stay within 1 % of the HG1700's Δθ/Δv quanta of the 4-kHz reference "
                      f"({best['dtheta_err_rad']:.1e} rad, {best['dv_err_mps']:.1e} m/s at "
                      f"{best['cpu_s_per_sim_s'] * 1e3:.2f} ms CPU per simulated s).\n")  # fmt: skip
        else:
            best = min(rows, key=lambda r: r["dtheta_err_rad"])
            md.append(f"\nNo measured setting stays within 1 % of a Δθ quantum of the 4-kHz reference on {kind} scenes; "
                      f"the most accurate is **{best['integrator']} at {best['rate_hz']} Hz** ({best['dtheta_err_rad']:.1e} rad, "
                      f"{best['dv_err_mps']:.1e} m/s, {best['cpu_s_per_sim_s'] * 1e3:.2f} ms CPU per simulated s), "
                      "recommended: the cost of a higher rate is small against the whole render.\n")  # fmt: skip
        by_rate: dict[int, set] = {}
        for r in rows:
            by_rate.setdefault(r["rate_hz"], set()).add((r["dtheta_err_rad"], r["dv_err_mps"]))
        same = [k for k, v in by_rate.items() if len(v) == 1 and sum(r["rate_hz"] == k for r in rows) > 1]
        if same:
            md.append(f"On {kind} scenes every integrator gives the same increments at {', '.join(map(str, same))} Hz: "
                      "the choice of integrator does not matter there, only the rate.\n")  # fmt: skip
        series.append((kind, [r["cpu_s_per_sim_s"] for r in rows], [_floor(r["dtheta_err_rad"]) for r in rows],
                       [f"{r['integrator']}@{r['rate_hz']}" for r in rows]))  # fmt: skip
    md.append(f"![simulator]({_plot('simulator', 'simulator: Δθ error vs render cost', series, 'CPU s per simulated s', 'max Δθ error, rad')})\n")
    # 2. strapdown
    sd = res["strapdown"]
    md.append("## 2. Strapdown: algorithm and IMU rate\n")
    md.append(f"Free INS on the exact increments of a 3 °/s climbing turn at 45° N over {sd['minutes']:g} min: the "
              "largest velocity error against the exact motion, and the CPU cost per step (numba kernel).\n")  # fmt: skip
    md.append(_table(sd["rows"], [("algorithm", "algorithm", ""), ("rate, Hz", "rate_hz", ""),
                                  ("max abs δv, m/s", "v_err_mps", ".2e"), ("ns / step", "ns_per_step", ".0f"),
                                  ("CPU s per hour of data", "cpu_s_per_hour", ".3f")]))  # fmt: skip
    ok = [r for r in sd["rows"] if r["v_err_mps"] < 1e-3]
    best = min(ok, key=lambda r: r["cpu_s_per_hour"]) if ok else min(sd["rows"], key=lambda r: r["v_err_mps"])
    md.append(f"\nRecommended: **{best['algorithm']} at the IMU's own rate** (here {best['rate_hz']} Hz is the "
              f"cheapest below 1 mm/s: {best['v_err_mps']:.1e} m/s). Both algorithms cost about the same per step, "
              "so the two-sample algorithm's far smaller error comes free; the rate is the IMU's (100 Hz for the "
              "HG1700), not a choice.\n")  # fmt: skip
    series = []
    for alg in ("first-order", "two-sample"):
        rr = [r for r in sd["rows"] if r["algorithm"] == alg]
        series.append((alg, [r["cpu_s_per_hour"] for r in rr], [_floor(r["v_err_mps"]) for r in rr],
                       [f"{r['rate_hz']} Hz" for r in rr]))  # fmt: skip
    md.append(f"![strapdown]({_plot('strapdown', 'strapdown: velocity error vs cost', series, 'CPU s per hour of IMU data', 'max abs δv, m/s')})\n")
    # 3. identification
    ide = res["identification"]
    md.append("## 3. Identification: loop time constant T_c and window\n")
    md.append(f"One {ide['minutes']:g}-min car drive (5-min static start, HG1700-class ARW/VRW, GNSS velocity noise "
              "0.05 m/s and 0.1 s delay, a gyro bias stepping every 300 s by 0.3 °/h); error: RMS over the inner "
              "windows of the window-bias estimate against the realised window means (X, Y); the constant-bias "
              "error beside it; cost: identification wall time. A window must be ≥ 6 T_c.\n")  # fmt: skip
    md.append(_table(ide["rows"], [("T_c, s", "t_c_s", ".0f"), ("window, s", "window_s", ".0f"),
                                   ("windows", "windows", ""), ("window-bias error, °/h", "window_err_deg_per_h", ".3f"),
                                   ("constant-bias error, °/h", "const_err_deg_per_h", ".4f"),
                                   ("time, s", "wall_s", ".2f")]))  # fmt: skip
    fin = [r for r in ide["rows"] if math.isfinite(r["window_err_deg_per_h"])]
    best = min(fin, key=lambda r: r["window_err_deg_per_h"]) if fin else ide["rows"][0]
    md.append(f"\nRecommended: **T_c = {best['t_c_s']:g} s, window {best['window_s']:g} s** on this drive (the smallest "
              f"window-bias error, {best['window_err_deg_per_h']:.3f} °/h). A shorter T_c follows bias steps faster "
              "but lets more GNSS noise through; a longer window averages noise but smears steps. The cost is "
              "small either way (seconds per hour of drive). Drives much shorter than an hour need T_c ≈ 10 s and "
              "60-s windows (the end-to-end test uses those on a 2-min drive).\n")  # fmt: skip
    series = [("T_c × window", [r["wall_s"] for r in fin], [r["window_err_deg_per_h"] for r in fin],
               [f"{r['t_c_s']:g}/{r['window_s']:g}" for r in fin])]  # fmt: skip
    md.append(f"![identification]({_plot('identification', 'identification: window-bias error vs time', series, 'identification wall time, s', 'window-bias error, °/h', logx=False)})\n")
    # 4. replay
    rp = res["replay"]
    md.append("## 4. Replay timing: sleep-only against sleep + spin\n")
    md.append(f"A {rp['duration_s']:g}-s session (600 Hz HG1700 serial, 10 Hz NMEA, 600 Hz CAN on the virtual adapter) "
              "to real reader processes; send-time error (the send's actual time minus its deadline, worst output) and "
              "the session process's CPU share.\n")  # fmt: skip
    md.append(_table(rp["rows"], [("timing", "timing", ""), ("send error p99, µs", "send_err_p99_us", ".0f"),
                                  ("send error max, µs", "send_err_max_us", ".0f"),
                                  ("CPU, % of one core", "cpu_percent", ".1f")]))  # fmt: skip
    sl, sp_ = (next(r for r in rp["rows"] if r["timing"] == k) for k in ("sleep", "spin"))
    if sp_["send_err_p99_us"] < sl["send_err_p99_us"]:
        md.append(f"\nRecommended: **spin** (the default) for a navigation computer under test — p99 "
                  f"{sp_['send_err_p99_us']:.0f} µs against {sl['send_err_p99_us']:.0f} µs sleeping, for "
                  f"{sp_['cpu_percent'] - sl['cpu_percent']:+.1f} % of a core; **sleep** where CPU matters more than "
                  "timing (long unattended loops, a DUT that only logs).\n")  # fmt: skip
    else:
        md.append(f"\nIn this run spinning did **not** help: p99 {sp_['send_err_p99_us']:.0f} µs against "
                  f"{sl['send_err_p99_us']:.0f} µs sleeping, for {sp_['cpu_percent'] - sl['cpu_percent']:+.1f} % of a "
                  "core — the host's own stalls (a shared, loaded VM) set the tail, and a spinning process that is "
                  "preempted is as late as a sleeping one. Recommended: **spin** on a quiet or real-time host "
                  "(its margin adapts to the measured wake-up lateness), **sleep** on a loaded shared host and "
                  "wherever CPU matters more than timing.\n")  # fmt: skip
    md.append("The maxima are set by the host, not by the mode.\n")
    series = [(r["timing"], [r["cpu_percent"]], [r["send_err_p99_us"]], [r["timing"]]) for r in rp["rows"]]
    md.append(f"![replay]({_plot('replay', 'replay: send-time error p99 vs CPU', series, 'CPU, % of one core', 'send-time error p99, µs', logx=False)})\n")
    # 5. recording
    rc = res["recording"]
    md.append("## 5. Recordings: truth channels and compression\n")
    md.append(f"A {rc['duration_s']:g}-s car drive (turns every 20 s; IMU serial and CAN, NMEA), rendered "
              "with the truth channels (trajectory, ideal increments, realised errors at 100 Hz) on and off, and each "
              "MCAP compression.\n")  # fmt: skip
    md.append(_table(rc["rows"], [("truth", "truth", ""), ("compression", "compression", ""),
                                  ("MB per hour", "mb_per_hour", ".1f"), ("CPU ms / sim s", "cpu_ms_per_sim_s", ".2f"),
                                  ("wall ms / sim s", "wall_ms_per_sim_s", ".2f")]))  # fmt: skip
    smallest = min(rc["rows"], key=lambda r: r["mb_per_hour"])
    fastest = min(rc["rows"], key=lambda r: r["cpu_s_per_sim_s"])
    fastest = {**fastest, "truth": fastest["truth"] == "on"}
    md.append(f"\nRecommended: **truth on, compression none** for renders that tests, identification checks and "
              "the demo compare against (the truth is what makes a render checkable; no compression is the "
              f"fastest to write and to replay); **truth off, {smallest['compression']}** for archives and for "
              f"recordings that go to a rig ({smallest['mb_per_hour']:.0f} MB per hour, the smallest measured). "
              f"Fastest measured: truth {'on' if fastest['truth'] else 'off'}, {fastest['compression']}.\n")  # fmt: skip
    series = []
    for truth in (True, False):
        rr = [r for r in rc["rows"] if r["truth"] == ("on" if truth else "off")]
        series.append((f"truth {'on' if truth else 'off'}", [r["cpu_s_per_sim_s"] for r in rr],
                       [r["mb_per_hour"] for r in rr], [r["compression"] for r in rr]))  # fmt: skip
    md.append(f"![recording]({_plot('recording', 'recordings: size vs render cost', series, 'CPU s per simulated s', 'MB per hour', logx=False, logy=False)})\n")
    md.append("## Defaults per scene type\n")
    md.append("| scene type | simulator | strapdown | identification | replay | recording |\n|---|---|---|---|---|---|\n"
              "| car drive (identification) | see §1, car | two-sample at the IMU rate | see §3 | spin | truth on, "
              "none (tests); truth off, compressed (archive) |\n"
              "| aircraft (Cessna 172P) | see §1, aircraft | two-sample at the IMU rate | — | spin | truth on, none |\n"
              "| static | the car's (a static scene is the car model at rest) | two-sample | Allan only | spin "
              "| truth on, none |\n")  # fmt: skip
    md.append("## Not measured yet\n")
    md.append("- why the aircraft's increment error falls only about as 1/rate with rk4 (not as 1/rate⁴): something "
              "other than the integrator's order limits it there; not investigated yet;\n")
    md.append("- the simulator's error in the *trajectory* (position, attitude) rather than in the increments, and "
              "wind/turbulence scenes;\n- the strapdown algorithms under coning and sculling vibration (the climbing "
              "turn has neither) and the DCM attitude option;\n- identification Monte Carlo runs (the floor's cost "
              "per 100 runs is in `python -m bench.identify`);\n- replay over real serial adapters and SocketCAN, and "
              "at rate factors above 1 (`python -m bench.replay` has the receiver-side figures);\n- compression "
              "levels other than the defaults, and reading speed of compressed recordings.\n")  # fmt: skip
    return "\n".join(md)


def main(argv: list[str] | None = None) -> int:
    import os
    import socket

    p = argparse.ArgumentParser(prog="python -m bench.tradeoffs", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="shorter scenes and drives, one run per cost")
    p.add_argument("--json", action="store_true", help="print the results as one JSON object")
    p.add_argument("--no-write", action="store_true", help="do not rewrite docs/tradeoffs.md and its PNGs")
    p.add_argument("--only", help="comma list of sections (simulator,strapdown,identification,replay,recording)")
    a = p.parse_args(argv)
    runs = 1 if a.quick else 3
    only = set((a.only or "simulator,strapdown,identification,replay,recording").split(","))
    res: dict[str, Any] = {"host": f"{socket.gethostname()}, {os.cpu_count()} CPUs", "runs": runs,
                           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="hilnav-tradeoffs-") as d:
        tmp = Path(d)
        steps = {"strapdown": lambda: strapdown(a.quick, runs),
                 "simulator": lambda: simulator(tmp, a.quick, runs),
                 "identification": lambda: identification(tmp, a.quick, runs),
                 "replay": lambda: replay_timing(tmp, a.quick, runs),
                 "recording": lambda: recording(tmp, a.quick, runs)}  # fmt: skip
        for name, fn in steps.items():
            if name in only:
                t = time.perf_counter()
                res[name] = fn()
                print(f"tradeoffs: {name} in {time.perf_counter() - t:.0f} s", file=__import__("sys").stderr)
    if a.json:
        print(json.dumps(res))
    if not a.no_write and only == {"simulator", "strapdown", "identification", "replay", "recording"}:
        (DOCS / "tradeoffs.md").write_text(page(res, a.quick), encoding="utf-8")
        print(f"wrote {DOCS / 'tradeoffs.md'}", file=__import__("sys").stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
