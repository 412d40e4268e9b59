"""`hilnav identify report`: an HTML page (jinja2) with PNG plots (matplotlib, Agg).

Plots: window bias estimates per axis with the wave steps and the constant fit; the
continuous model's trend; Allan deviation with the fitted white-noise asymptote and 68 %
confidence band; the INS − GNSS mismatch and the delay fit; the feedback signals with the fitted
model and the residuals. A table of every parameter with its standard error and the
observability verdicts.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from jinja2 import Environment, select_autoescape
from scipy.signal import butter, sosfiltfilt

from identify.output import DPH, summary
from identify.pipeline import Identification
from nav.constants import NS_PER_S
from nav.exceptions import HilnavError

_PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>hilnav identify: {{ s.recording }}</title>
<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:collapse}
td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}th{background:#eee}.bad{color:#b00}
img{max-width:100%}</style></head><body>
<h1>Sensor-error identification</h1>
<p>Recording <code>{{ s.recording }}</code> (SHA-256 <code>{{ s.recording_sha256[:16] }}…</code>),
{{ "%.0f"|format(s.duration_s) }} s; T<sub>c</sub> = {{ s.settings.t_c_s }} s,
window {{ s.settings.window_s }} s,
{{ s.passes }} loop passes, condition number {{ "%.3g"|format(s.condition_number) }}.</p>
<h2>Parameters</h2>
<table><tr><th>parameter</th><th>value</th><th>standard error</th><th>unit</th></tr>
{% for name, p in s.observability.parameters.items() %}
<tr><td style="text-align:left">{{ name }}</td><td>{{ "%.5g"|format(p.value) }}</td>
<td>{{ "%.3g"|format(p.se) }}</td><td>{{ p.unit }}</td></tr>{% endfor %}
<tr><td style="text-align:left">GNSS delay</td><td>{{ "%.4f"|format(s.gnss_delay_s) }}</td>
<td>{{ "%.2g"|format(s.gnss_delay_se_s or 0) }}</td><td>s</td></tr>
<tr><td style="text-align:left">GNSS velocity noise</td>
<td>{{ "%.4f"|format(s.gnss_vel_sigma_mps or 0) }}</td>
<td></td><td>m/s</td></tr>
{% if s.arw_deg_per_sqrt_h %}<tr><td style="text-align:left">ARW x, y, z</td>
<td>{{ s.arw_deg_per_sqrt_h|map("round", 4)|join(", ") }}</td><td>Allan 68 % CI</td>
<td>°/√h</td></tr>
<tr><td style="text-align:left">VRW x, y, z</td>
<td>{{ s.vrw_m_per_s_per_sqrt_h|map("round", 4)|join(", ") }}</td>
<td></td><td>m/s/√h</td></tr>{% endif %}
<tr><td style="text-align:left">ARW from the loop residual</td>
<td>{{ "%.4f"|format(s.arw_from_loop_residual_deg_per_sqrt_h) }}</td><td>cross-check</td><td>°/√h</td></tr>
</table>
<h2>Observability</h2><ul>
{% for g in ["gyro_xy", "gyro_z", "accel", "azimuth"] %}{% if g in s.observability %}
<li>{{ g }}: {% if s.observability[g].observable %}observable{% else %}<span class="bad">
{{ s.observability[g].reason }}</span>{% endif %}</li>{% endif %}{% endfor %}
{% if s.wave %}<li>wave σ[c] x, y: {% for ok in s.wave.step_sigma_identifiable %}{% if ok %}identifiable
{% else %}<span class="bad">not identifiable from the noise (upper bound
{{ "%.3f"|format(s.wave.step_sigma_upper_bound_deg_per_h[loop.index0]) }} °/h)</span>{% endif %}
{% if not loop.last %}; {% endif %}{% endfor %}</li>{% endif %}
{% if s.continuous %}<li>τ<sub>COR</sub>: {{ s.continuous.tau_cor_s|map("round", 0)|join(", ") }} s
({{ s.continuous.tau_cor_flag|join(", ") }})</li>{% endif %}
{% for n in s.notes %}<li>{{ n }}</li>{% endfor %}</ul>
{% for img, title in plots %}<h2>{{ title }}</h2><img src="{{ img }}" alt="{{ title }}">{% endfor %}
</body></html>
"""


def _plots(idn: Identification, out: Path) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made: list[tuple[str, str]] = []

    def save(fig, name: str, title: str) -> None:
        fig.tight_layout()
        fig.savefig(out / name, dpi=90)
        plt.close(fig)
        made.append((name, title))

    w = idn.settings.window_s
    edges = idn.window_start_s
    fig, axs = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for i, ax in enumerate(axs):
        b = idn.window_bias[:, i] / DPH
        se = idn.window_se[:, i] / DPH
        xs = np.append(edges, edges[-1] + w)
        ax.step(xs, np.append(b, b[-1]), where="post", label="window bias (wave steps)")
        ax.fill_between(
            xs,
            np.append(b - se, b[-1] - se[-1]),
            np.append(b + se, b[-1] + se[-1]),
            step="post",
            alpha=0.25,
            label="± 1 standard error",
        )
        c = idn.fit.value(f"gyro_{'xy'[i]}")
        ax.axhline(c / DPH, color="k", lw=0.8, ls="--", label="constant fit")
        ax.set_ylabel(f"gyro {'XY'[i]} bias, °/h")
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=8)
    axs[1].set_xlabel("time, s")
    save(fig, "wave.png", "Gyro bias estimates per window (wave model)")
    if idn.continuous is not None:
        c = idn.continuous
        fig, axs = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
        for i, ax in enumerate(axs):
            ax.plot(c.series_t_s, c.series[:, i] / DPH, label="window biases")
            ax.plot(
                c.series_t_s,
                (c.bias0[i] + c.trend[i] * c.series_t_s) / DPH,
                "k",
                lw=0.8,
                label="trend δω₀ + δω_t·t",
            )
            ax.set_ylabel(f"{'XY'[i]}, °/h")
            ax.grid(alpha=0.3)
        axs[0].legend(fontsize=8)
        axs[1].set_xlabel("time, s")
        save(fig, "continuous.png", "Continuous model: trend")
    if idn.allan is not None:
        al = idn.allan
        fig, axs = plt.subplots(1, 2, figsize=(10, 4))
        for ax, dev, ci, coef, unit, sc in (
            (axs[0], al.gyro_adev, al.gyro_ci, al.arw_rad_per_sqrt_s, "°/h", DPH),
            (axs[1], al.accel_adev, al.accel_ci, al.vrw_m_per_s_per_sqrt_s, "m/s²", 1.0),
        ):
            for i in range(3):
                ax.loglog(al.taus_s, dev[:, i] / sc, label="xyz"[i])
                ax.fill_between(al.taus_s, ci[:, i, 0] / sc, ci[:, i, 1] / sc, alpha=0.2)
                ax.loglog(al.taus_s, coef[i] / np.sqrt(al.taus_s) / sc, "k:", lw=0.7)
            ax.set_xlabel("τ, s")
            ax.set_ylabel(f"Allan deviation, {unit}")
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=8)
        save(fig, "allan.png", "Allan deviation of the static segment (dotted: white-noise asymptote)")
    log = idn.log
    t = (log.epoch_t_ns - log.t_ns[0]) / NS_PER_S
    ok = np.isfinite(log.mismatch).all(1)
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    axs[0].plot(t[ok], log.mismatch[ok, 0], lw=0.5, label="E")
    axs[0].plot(t[ok], log.mismatch[ok, 1], lw=0.5, label="N")
    axs[0].set_xlabel("time, s")
    axs[0].set_ylabel("INS − GNSS velocity, m/s")
    axs[0].legend(fontsize=8)
    axs[0].grid(alpha=0.3)
    if ok.sum() > 100:
        fs = 1.0 / float(np.median(np.diff(t[ok])))
        sos = butter(2, 1.0 / idn.settings.t_c_s, btype="highpass", fs=fs, output="sos")
        mh = sosfiltfilt(sos, log.mismatch[ok], axis=0)
        ah = sosfiltfilt(sos, log.epoch_accel[ok], axis=0)
        # the loops ran compensating τ̂: add τ̂·ã back to show the mismatch an uncompensated run sees
        tau = idn.delay_s
        axs[1].plot(ah.ravel(), (mh + tau * ah).ravel(), ",", alpha=0.3)
        x = np.linspace(ah.min(), ah.max(), 2)
        axs[1].plot(x, tau * x, "r", label=f"delay τ̂ = {tau * 1e3:.1f} ms")
        axs[1].set_xlabel("high-passed INS acceleration, m/s²")
        axs[1].set_ylabel("high-passed mismatch + τ̂·a, m/s")
        axs[1].legend(fontsize=8)
        axs[1].grid(alpha=0.3)
    save(fig, "mismatch.png", "Mismatch and the delay fit")
    fig, axs = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    ts = log.t_s
    for i, ax in enumerate(axs):
        ax.plot(ts, log.nu[:, i] / DPH, lw=0.6, label=f"ν_{'EN'[i]}")
        ax.plot(ts, idn.fit.fitted[:, i] / DPH, lw=0.8, label="fitted model")
        ax.plot(ts, idn.fit.residual[:, i] / DPH, lw=0.5, label="residual")
        ax.set_ylabel("°/h")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axs[1].set_xlabel("time, s")
    save(fig, "feedback.png", "Feedback signals, fitted model and residuals")
    return made


def write_report(idn: Identification, out_dir: str | Path) -> Path:
    """Write ``out_dir/index.html`` and its PNGs; returns the page's path."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise HilnavError(f"cannot create report folder {out}: {exc.strerror}") from None
    plots = _plots(idn, out)
    env = Environment(autoescape=select_autoescape(default=True, default_for_string=True))
    page = env.from_string(_PAGE).render(s=summary(idn), plots=plots)
    p = out / "index.html"
    p.write_text(page, encoding="utf-8")
    return p
