"""Identification over many recordings (`hilnav batch identify`): one job per recording on an
executor (:func:`sim.batch.open_executor`: a local process pool or a Dask cluster), then a summary
per parameter (mean, spread, extremes) and a histogram PNG per parameter.

Each job identifies one recording with the same :class:`identify.pipeline.Settings` (the Monte
Carlo floor's seed is part of them), so the numbers do not depend on where a job ran.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from identify.pipeline import Settings
from nav.exceptions import HilnavError
from sim.batch import InlineExecutor, map_jobs

#: scalar parameters of the summary (name → (JSON key, index or None, unit))
PARAMETERS: dict[str, tuple[str, int | None, str]] = {
    "gyro_bias_x": ("gyro_bias_deg_per_h", 0, "°/h"),
    "gyro_bias_y": ("gyro_bias_deg_per_h", 1, "°/h"),
    "gyro_bias_z": ("gyro_bias_deg_per_h", 2, "°/h"),
    "accel_bias_x": ("accel_bias_mps2", 0, "m/s²"),
    "accel_bias_y": ("accel_bias_mps2", 1, "m/s²"),
    "azimuth_error0": ("azimuth_error0_deg", None, "°"),
    "gnss_delay": ("gnss_delay_s", None, "s"),
    "arw_x": ("arw_deg_per_sqrt_h", 0, "°/√h"),
    "arw_y": ("arw_deg_per_sqrt_h", 1, "°/√h"),
    "arw_z": ("arw_deg_per_sqrt_h", 2, "°/√h"),
}


def identify_job(args: tuple[str, dict]) -> dict[str, Any]:
    """Identify one recording (in a worker): its JSON summary, or ``{"error": …}``."""
    from identify.output import summary
    from identify.pipeline import identify
    from identify.streams import load_inputs

    path, settings = args
    try:  # the Monte Carlo floor runs inside this job: no nested process pool in a worker
        s = summary(identify(load_inputs(path), Settings(**settings), executor=InlineExecutor()))
    except HilnavError as exc:
        return {"recording": path, "error": str(exc)}
    return s


def identify_many(
    paths: Sequence[str | Path],
    settings: Settings = Settings(),
    *,
    executor: Executor,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """One identification per recording, in the order given."""
    if not paths:
        raise HilnavError("no recordings to identify")
    missing = [str(p) for p in paths if not Path(p).is_file()]
    if missing:
        raise HilnavError(f"no such recording: {', '.join(missing[:5])}" + (" …" if len(missing) > 5 else ""))
    d = {k: v for k, v in asdict(settings).items()}
    jobs = [(str(Path(p).resolve()), d) for p in paths]
    return map_jobs(executor, identify_job, jobs, progress)


def _value(s: dict, key: str, idx: int | None) -> float:
    v = s.get(key)
    if v is not None and idx is not None:
        v = v[idx] if len(v) > idx else None
    return float(v) if v is not None and math.isfinite(float(v)) else math.nan


def table(results: Sequence[dict]) -> dict[str, dict[str, Any]]:
    """Per parameter: n (recordings that gave it), mean, spread (sample std; None under 2), min, max,
    unit, values."""
    ok = [r for r in results if "error" not in r]
    out: dict[str, dict[str, Any]] = {}
    for name, (key, idx, unit) in PARAMETERS.items():
        v = np.array([_value(r, key, idx) for r in ok])
        v = v[np.isfinite(v)]
        if v.size == 0:
            continue
        out[name] = {
            "n": int(v.size),
            "mean": float(v.mean()),
            "spread": float(v.std(ddof=1)) if v.size > 1 else None,
            "min": float(v.min()),
            "max": float(v.max()),
            "unit": unit,
            "values": v.tolist(),
        }
    return out


def format_table(t: dict[str, dict[str, Any]], n_total: int, n_failed: int) -> str:
    lines = [f"{n_total} recordings, {n_total - n_failed} identified, {n_failed} failed",
             f"{'parameter':<16}{'n':>5}{'mean':>14}{'spread':>14}{'min':>14}{'max':>14}  unit"]  # fmt: skip
    for name, r in t.items():
        spread = "—" if r["spread"] is None else f"{r['spread']:.3g}"
        lines.append(f"{name:<16}{r['n']:>5}{r['mean']:>14.5g}{spread:>14}{r['min']:>14.5g}"
                     f"{r['max']:>14.5g}  {r['unit']}")  # fmt: skip
    return "\n".join(lines)


def histograms(t: dict[str, dict[str, Any]], out_dir: str | Path) -> list[Path]:
    """One histogram PNG per parameter (``<out_dir>/hist_<parameter>.png``) with mean ± spread."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, r in t.items():
        v = np.asarray(r["values"])
        fig, ax = plt.subplots(figsize=(5, 3.2))
        ax.hist(v, bins=max(5, min(40, int(np.sqrt(v.size)) + 1)), color="#4878a8")
        ax.axvline(r["mean"], color="k", lw=1)
        if r["spread"] is not None:
            for sgn in (-1, 1):
                ax.axvline(r["mean"] + sgn * r["spread"], color="k", lw=0.8, ls="--")
        ax.set_xlabel(f"{name}, {r['unit']}")
        ax.set_ylabel("recordings")
        spread = "—" if r["spread"] is None else f"{r['spread']:.3g}"
        ax.set_title(f"{name}: mean {r['mean']:.4g}, spread {spread} (n = {r['n']})", fontsize=9)
        fig.tight_layout()
        p = out / f"hist_{name}.png"
        fig.savefig(p, dpi=80)
        plt.close(fig)
        paths.append(p)
    return paths
