"""The identifier (identify/): loops, gains, regression, delay, noise, outputs — validated on car
drives rendered by `sim` with known errors, against the realised errors in the truth channels
(method checks S4–S7, S10, S11 and the reference figures)."""

from __future__ import annotations

import json
import math
import re
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from daq.recording_reader import RecordingReader
from hilnav.cli import main
from identify.align import initial_state
from identify.drive_plan import error_model_toml, scene_toml
from identify.loop import run_aided_ins, triple_pole_gains
from identify.noise import loop_arw_interval
from identify.output import summary, to_error_model
from identify.pipeline import Settings, identify
from identify.streams import fill_imu_gaps, load_inputs
from nav.constants import DEG
from nav.earth import SPHERE
from nav.exceptions import HilnavError
from nav.frames import euler_to_dcm
from nav.strapdown import InsState
from sim.errors import load_error_model, save_error_model
from sim.render import render_scene
from sim.scene import load_scene

DPH = DEG / 3600.0


def _render(tmp: Path, name: str, duration: float, *, em: dict | None = None, **scene) -> Path:
    emp = tmp / f"{name}-em.toml"
    emp.write_text(error_model_toml(**(em or {})))
    sp = tmp / f"{name}.toml"
    sp.write_text(scene_toml(duration, error_model=str(emp), **scene))
    out = tmp / f"{name}.mcap"
    render_scene(load_scene(sp), out)
    return out


def _truth(path: Path) -> tuple[np.ndarray, np.ndarray]:
    e = RecordingReader(path).read_truth("imu_errors")
    return e["gyro_bias_radps"], e["accel_bias_mps2"]


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """20 min, constant biases, no noise, no GNSS delay: (path, identification)."""
    tmp = tmp_path_factory.mktemp("clean")
    p = _render(tmp, "clean", 1200.0)
    return p, identify(load_inputs(p))


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    """30 min, HG1700 noise (ARW 0.125 °/√h, VRW 0.065 ft/s/√h), GNSS τ = 0.1 s, σ_v = 0.05 m/s."""
    tmp = tmp_path_factory.mktemp("noisy")
    em = dict(
        arw_deg_per_sqrt_h=0.125, vrw_ft_per_s_per_sqrt_h=0.065, gnss_delay_s=0.1, gnss_vel_sigma_mps=0.05
    )
    p = _render(tmp, "noisy", 1800.0, em=em, seed=7, static_s=300.0)
    return p, identify(load_inputs(p))


# ---- gains, loops ---------------------------------------------------------------------------


def test_triple_pole_gains_and_stability_limits():
    g = triple_pole_gains(50.0, 6_371_000.0, 9.81)
    assert g.k1 == pytest.approx(0.06)
    assert g.k2 == pytest.approx(1.222e-4, rel=1e-3)
    assert g.k3 == pytest.approx(8.155e-7, rel=1e-3)
    roots = np.roots(g.polynomial())
    assert np.allclose(roots, -1.0 / 50.0, atol=2e-4)  # a triple root is sensitive: ~ eps^(1/3)
    with pytest.raises(HilnavError, match="too long"):
        triple_pole_gains(1500.0, 6_371_000.0, 9.81)
    with pytest.raises(HilnavError, match="positive"):
        triple_pole_gains(0.0, 6_371_000.0, 9.81)


def _static_run(
    seconds: float,
    bias_b_dph=(0.0, 0.0, 0.0),
    arw_deg_sqrt_h: float = 0.0,
    seed: int = 1,
    heading_deg: float = 0.0,
    t_c: float = 50.0,
):
    """The aided INS on an ideal static IMU at 55° N (sphere), GNSS velocity 0 at 10 Hz."""
    dt = 0.01
    n = round(seconds / dt)
    lat = math.radians(55.0)
    c = euler_to_dcm(math.radians(heading_deg), 0.0, 0.0)
    w_l = np.array([0.0, SPHERE.rate_radps * math.cos(lat), SPHERE.rate_radps * math.sin(lat)])
    w_b = c.T @ w_l + np.asarray(bias_b_dph) * DPH
    f_b = c.T @ np.array([0.0, 0.0, SPHERE.g_mps2])
    rng = np.random.default_rng(seed)
    dth = np.tile(w_b * dt, (n, 1)) + rng.standard_normal((n, 3)) * arw_deg_sqrt_h * DEG / 60.0 * math.sqrt(
        dt
    )
    dv = np.tile(f_b * dt, (n, 1))
    t = (np.arange(n, dtype=np.int64) + 1) * 10_000_000
    gt = np.arange(1, round(seconds * 10) + 1, dtype=np.int64) * 100_000_000
    m = len(gt)
    init = InsState(lat=lat, lon=0.6, h=100.0, v_enu=np.zeros(3), c_bl=c)
    gains = triple_pole_gains(t_c, SPHERE.radius_m, SPHERE.g_mps2)
    return run_aided_ins(
        t,
        dth,
        dv,
        dt,
        gt,
        np.zeros((m, 3)),
        np.full(m, lat),
        np.full(m, 0.6),
        np.full(m, 100.0),
        init,
        gains,
        earth=SPHERE,
    )


def test_s4_step_response_95_percent_at_6_3_tc_without_overshoot_and_s5_sign():
    log = _static_run(900.0, bias_b_dph=(1.0, 0.0, 0.0))
    nu_e = log.nu[:, 0] / DPH
    t = log.t_s
    # S5: +1 °/h on X_B at heading 0 → ν_E → +1 °/h (u added to the frame rate)
    assert nu_e[-1] == pytest.approx(1.0, abs=2e-3)
    assert abs(log.nu[-1, 1]) / DPH < 2e-3
    t95 = t[np.argmax(nu_e >= 0.95)]
    assert t95 == pytest.approx(6.3 * 50.0, abs=5.0)  # 1 − e^{−x}(1 + x + x²/2) = 0.95 at x = 6.30
    x = t / 50.0
    assert np.max(np.abs(nu_e - (1 - np.exp(-x) * (1 + x + x * x / 2)))) < 0.01
    assert nu_e.max() < 1.002  # no overshoot (triple pole)


def test_s5_heading_90_puts_the_x_gyro_on_the_north_channel():
    log = _static_run(900.0, bias_b_dph=(1.0, 0.0, 0.0), heading_deg=90.0)
    # heading 90°: X_B points South → ε = C δω_B = (0, −1, 0) °/h
    assert log.nu[-1, 1] / DPH == pytest.approx(-1.0, abs=3e-3)
    assert abs(log.nu[-1, 0]) / DPH < 3e-3


def test_s10_noise_propagation_std_nu():
    # 10 000 s: ~70 correlation times of ν, so the sample std is good to ~10 %
    log = _static_run(10000.0, arw_deg_sqrt_h=0.125, seed=1)
    nu = log.nu[log.t_s > 400.0] / DPH
    expect = 0.125 * 60.0 * math.sqrt(3.0 / (16.0 * 50.0))  # ARW·√(3/(16 T_c)) in °/h: 0.46
    assert expect == pytest.approx(0.459, abs=0.002)
    assert np.sqrt(np.mean(nu.var(0))) == pytest.approx(expect, rel=0.15)


def test_fill_imu_gaps_restores_a_dropped_frame():
    t = (np.arange(10, dtype=np.int64) + 1) * 10_000_000
    th = np.tile([1e-4, 2e-4, 3e-4], (10, 1))
    keep = np.ones(10, bool)
    keep[4] = False
    t2, th2, _dv2, filled = fill_imu_gaps(t[keep], th[keep], th[keep], 0.01)
    assert filled == 1 and np.array_equal(t2, t) and np.allclose(th2, th)
    with pytest.raises(HilnavError, match="IMU gap"):
        fill_imu_gaps(np.array([10, 20, 2_000_000_000], np.int64) * 1, th[:3], th[:3], 1e-8)


# ---- regression on rendered drives (S6, S7, S11, §2.14) --------------------------------------


def test_s6_noise_free_constant_biases(clean):
    path, idn = clean
    gb, ab = _truth(path)
    b = gb.mean(0)
    f = idn.fit
    for i, ax in enumerate("xyz"):
        assert abs(f.value(f"gyro_{ax}") - b[i]) / DPH < 0.02, ax  # §2.14: within 0.02 °/h
    assert abs(f.value("gyro_z") - b[2]) / DPH < 0.01  # ε_U within 0.01 °/h
    for i, ax in enumerate("xy"):
        assert f.value(f"accel_{ax}") == pytest.approx(ab[0, i], rel=0.05)
    # azimuth: the initial heading's error against the scene's true heading 0
    init = initial_state(idn.inputs)
    psi_hat = math.atan2(init.c_bl[0, 1], init.c_bl[1, 1])
    s = summary(idn)
    assert abs(s["azimuth_error0_deg"] - math.degrees(psi_hat)) < 0.01
    assert abs(s["gnss_delay_s"]) < 0.005
    assert all(f.observable.values())


def test_s6_window_biases_noise_free(clean):
    path, idn = clean
    gb, _ = _truth(path)
    assert np.max(np.abs(idn.window_bias[1:] - gb.mean(0)[:2])) / DPH < 0.02


def test_s6_straight_drive_flags_the_accelerometers_unobservable(tmp_path):
    p = _render(tmp_path, "straight", 900.0, turns=False)
    idn = identify(load_inputs(p))
    s = summary(idn)
    assert s["accel_bias_mps2"] is None and s["accel_bias_se_mps2"] is None
    assert "turn" in s["accel_bias_reason"]
    assert s["observability"]["accel"]["observable"] is False
    gb, _ = _truth(p)
    # the horizontal gyros stay observable
    assert s["gyro_bias_deg_per_h"][0] == pytest.approx(gb.mean(0)[0] / DPH, abs=0.05)


@pytest.mark.slow
def test_s7_delay_within_5_ms_with_gnss_noise_over_30_min(tmp_path):
    em = dict(gnss_delay_s=0.1, gnss_vel_sigma_mps=0.05)
    p = _render(tmp_path, "s7", 1800.0, em=em, seed=7, static_s=300.0)
    idn = identify(load_inputs(p))
    assert idn.delay_s == pytest.approx(0.1, abs=0.005)  # S7: within ±5 ms
    assert idn.delay.vel_sigma_mps == pytest.approx(0.05, rel=0.05)
    # after compensation the results match the τ = 0 case: the biases as without delay
    gb, ab = _truth(p)
    for i, ax in enumerate("xy"):
        assert abs(idn.fit.value(f"gyro_{ax}") - gb.mean(0)[i]) / DPH < 0.02
        assert idn.fit.value(f"accel_{ax}") == pytest.approx(ab[0, i], rel=0.05)
    # the vertical gyro is weakly observable: GNSS noise alone moves it by its standard error
    assert abs(idn.fit.value("gyro_z") - gb.mean(0)[2]) < 3.0 * idn.fit.std("gyro_z")


def test_hg1700_noise_every_estimate_within_3_standard_errors(noisy):
    path, idn = noisy
    assert abs(idn.delay_s - 0.1) < 3.0 * idn.delay.delay_se_s
    assert idn.delay.vel_sigma_mps == pytest.approx(0.05, rel=0.1)
    gb, ab = _truth(path)
    f = idn.fit
    for i, ax in enumerate("xyz"):
        err = f.value(f"gyro_{ax}") - gb.mean(0)[i]
        assert abs(err) < 3.0 * f.std(f"gyro_{ax}"), (ax, err / DPH, f.std(f"gyro_{ax}") / DPH)
    for i, ax in enumerate("xy"):
        err = f.value(f"accel_{ax}") - ab[0, i]
        assert abs(err) < 3.0 * f.std(f"accel_{ax}"), (ax, err, f.std(f"accel_{ax}"))
    # standard errors at the HG1700 level are realistic, not vanishing
    assert 0.02 < f.std("gyro_x") / DPH < 1.0


def test_allan_arw_vrw_on_the_static_start(noisy):
    _, idn = noisy
    al = idn.allan
    assert al is not None and al.duration_s > 250
    assert np.allclose(al.arw_deg_per_sqrt_h, 0.125, rtol=0.12)
    assert np.all(al.arw_ci[:, 0] < al.arw_rad_per_sqrt_s) and np.all(al.arw_rad_per_sqrt_s < al.arw_ci[:, 1])
    assert np.allclose(al.vrw_ft_per_s_per_sqrt_h, 0.065, rtol=0.15)
    # loop-residual cross-check: unbiased but resting on few equivalent degrees of freedom (the
    # residual is correlated over ~3 T_c), so one drive's value scatters by ~20 %: the Allan ARW
    # must lie inside the loop estimate's 99.7 % chi-square interval
    lo, hi = loop_arw_interval(idn.fit.noise_psd_residual, idn.fit.noise_psd_dof, ci=0.997)
    assert lo < np.mean(al.arw_rad_per_sqrt_s[:2]) < hi, (lo, hi, al.arw_rad_per_sqrt_s)
    assert 0.5 < idn.arw_from_loop_rad_per_sqrt_s / np.mean(al.arw_rad_per_sqrt_s[:2]) < 1.2


def test_s11_gyrocompass_azimuth_error_is_found_once_the_car_turns(clean):
    path, idn0 = clean
    # a static gyrocompass with ε_E = 1 °/h at 55° N would leave Φ_U = ε_E/(U cos φ)
    phi = (1.0 * DPH) / (SPHERE.rate_radps * math.cos(math.radians(55.0)))
    assert math.degrees(phi) == pytest.approx(6.6, abs=0.05)
    idn = identify(idn0.inputs, Settings(heading_offset_deg=math.degrees(phi)))
    s, s0 = summary(idn), summary(idn0)
    assert s["azimuth_error0_deg"] - s0["azimuth_error0_deg"] == pytest.approx(math.degrees(phi), abs=0.01)
    gb, _ = _truth(path)
    for i in range(3):
        assert abs(s["gyro_bias_deg_per_h"][i] - gb.mean(0)[i] / DPH) < 0.02
    assert idn.passes >= 2  # the heading was corrected and the loops rerun (Picard)


# ---- outputs, command line -------------------------------------------------------------------


def test_error_model_file_round_trip_into_a_cessna_render(clean, tmp_path):
    _path, idn = clean
    out = tmp_path / "errors.toml"
    save_error_model(to_error_model(idn), out)
    m = load_error_model(out)
    assert m.provenance.recording_sha256 == idn.inputs.sha256
    assert m.provenance.settings["t_c_s"] == 50.0
    assert m.gyro.wave is not None and m.gyro.continuous is not None
    assert m.accel.bias_mps2[0] == pytest.approx(idn.fit.value("accel_x"))
    scene = (Path(__file__).parent.parent / "sim/data/scenes/cessna-pattern.toml").read_text()
    scene = re.sub(r'error_model\s*=\s*"[^"]*"', f'error_model = "{out}"', scene)
    sp = tmp_path / "cessna.toml"
    sp.write_text(scene)
    assert main(["sim", "render", str(sp), "-o", str(tmp_path / "c.mcap"), "--duration", "5", "--quiet"]) == 0
    r = RecordingReader(tmp_path / "c.mcap")
    assert r.metadata["recording"]["imu_error_model"] in ("errors", str(out))


def test_cli_run_json(clean, tmp_path, capsys):
    path, _ = clean
    out = tmp_path / "e.toml"
    assert main(["identify", "run", str(path), "-o", str(out), "--json", "--quiet"]) == 0
    d = json.loads(capsys.readouterr().out)
    for k in (
        "gyro_bias_deg_per_h",
        "gyro_bias_se_deg_per_h",
        "accel_bias_mps2",
        "accel_bias_se_mps2",
        "azimuth_error0_deg",
        "gnss_delay_s",
        "gnss_vel_sigma_mps",
        "window_start_s",
        "window_gyro_bias_deg_per_h",
        "wave",
        "continuous",
        "arw_deg_per_sqrt_h",
        "vrw_m_per_s_per_sqrt_h",
        "observability",
    ):
        assert k in d, k
    assert len(d["gyro_bias_deg_per_h"]) == 3 and len(d["window_gyro_bias_deg_per_h"][0]) == 2
    assert len(d["window_start_s"]) == len(d["window_gyro_bias_deg_per_h"])
    assert load_error_model(out).gyro.model == "wave"
    rep = tmp_path / "rep"
    assert main(["identify", "report", str(path), "-o", str(rep), "--quiet"]) == 0
    assert "wave.png" in (rep / "index.html").read_text()


def test_cli_bad_input_exit_2(tmp_path, capsys):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a recording at all")
    assert main(["identify", "run", str(junk), "-o", str(tmp_path / "o.toml")]) == 2
    assert "not an MCAP" in capsys.readouterr().err
    short = _render(tmp_path, "short", 200.0)
    assert main(["identify", "run", str(short), "-o", str(tmp_path / "o.toml")]) == 2
    assert "too short" in capsys.readouterr().err
    # a standing car: no motion, the heading cannot be initialised
    st = tmp_path / "stand.mcap"
    render_scene(load_scene("static"), st, duration_s=600.0)
    assert main(["identify", "run", str(st), "-o", str(tmp_path / "o.toml")]) == 2
    assert "no motion" in capsys.readouterr().err
    assert not (tmp_path / "o.toml").exists()


def test_settings_refuse_a_window_shorter_than_6_tc():
    with pytest.raises(HilnavError, match="6 T_c"):
        Settings(t_c_s=100.0, window_s=300.0)


# ---- wave model, Monte Carlo floor -----------------------------------------------------------


@pytest.mark.slow
def test_wave_model_steps_noise_free_and_monte_carlo_floor(tmp_path, noisy):
    em = dict(step_interval_s=300.0, step_sigma_deg_per_h=0.3, step_mean_deg_per_h=0.05)
    p = _render(tmp_path, "wave", 3000.0, em=em, seed=11)
    idn = identify(load_inputs(p))
    gb, _ = _truth(p)
    e = RecordingReader(p).read_truth("imu_errors")
    t = (e["t_ns"] - e["t_ns"][0]) / 1e9
    true_w = np.array([gb[(t >= a + 1) & (t < a + 299), :2].mean(0) for a in idn.window_start_s])
    err = (idn.window_bias - true_w)[1:-1] / DPH  # first/last windows: transient and short tail
    assert np.sqrt(np.mean(err**2)) < 0.03
    steps = np.diff(true_w, axis=0)
    w = idn.wave
    assert np.allclose(w.step_mean, steps.mean(0), atol=0.03 * DPH)
    assert np.allclose(np.sqrt(w.step_var_raw), steps.std(0, ddof=1), atol=0.03 * DPH)
    # the linear Monte Carlo floor of the noisy drive on a process pool agrees with the covariance
    # floor (both rest on the same linear loop model; the full mode has tests/test_identify_mc.py)
    _, nz = noisy
    with ProcessPoolExecutor(max_workers=2) as ex:
        idm = identify(nz.inputs, Settings(mc_runs=40, seed=5, mc_mode="linear"), executor=ex)
    assert idm.wave.floor_source == "monte-carlo"
    ratio = idm.floor.step_var / nz.wave.floor_var
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    # the estimator is unbiased within its Monte Carlo spread
    assert np.all(np.abs(idm.floor.window_mean_err) < 4 * idm.floor.window_err_std / math.sqrt(40))


def test_report_html_with_plots(noisy, tmp_path):
    from identify.report import write_report

    _, idn = noisy
    page = write_report(idn, tmp_path / "rep")
    html = page.read_text()
    for png in ("wave.png", "continuous.png", "allan.png", "mismatch.png", "feedback.png"):
        assert (tmp_path / "rep" / png).stat().st_size > 5000, png
        assert png in html
    assert "gyro_x" in html and "observable" in html


def test_gnss_outage_longer_than_2_s_is_refused_with_its_time(tmp_path, capsys):
    emp = tmp_path / "em.toml"
    emp.write_text(error_model_toml())
    sp = tmp_path / "gap.toml"
    sp.write_text(
        scene_toml(700.0, error_model=str(emp))
        + "\n[[sensors.gnss.outages]]\nstart_s = 400\nduration_s = 10\n"
    )
    p = tmp_path / "gap.mcap"
    render_scene(load_scene(sp), p)
    assert main(["identify", "run", str(p), "-o", str(tmp_path / "o.toml")]) == 2
    err = capsys.readouterr().err
    assert "GNSS gap of 10.1 s at t = 399.9 s" in err  # the last epoch before the outage


#: the logged drive is played this many times faster than real time (and re-timed before decoding)
LOGGED_RATE = 2.5


@pytest.mark.slow
def test_logged_recording_through_ptys_matches_its_render(tmp_path):
    """A rendered drive played through ptys into a real `hilnav daq record` (receive-time jitter,
    reads that split frames, one dropped inertial frame): the identification agrees with the one
    of the render itself. A 2-min drive (T_c = 10 s, 60-s windows) played at 2.5 × real time and
    re-timed (hilnav.closed_loop.retime), as the closed loop does: the host's receive jitter is
    stretched by 2.5 on the recording's time line, so the decoder's time fit gets more, not less."""
    from hilnav.closed_loop import retime
    from hilnav.testing import logged_car_recording

    (tmp_path / "em.toml").write_text(error_model_toml(gnss_delay_s=0.1))
    sp = tmp_path / "drive.toml"
    sp.write_text(
        scene_toml(
            120.0, error_model=str(tmp_path / "em.toml"), static_s=20.0, turn_every_s=25.0, speed_mps=10.0
        )
    )
    fast = logged_car_recording(
        tmp_path / "logged.mcap", scene=str(sp), duration_s=120.0, rate=LOGGED_RATE, timeout_s=200.0
    )
    meta = json.loads((tmp_path / "logged.json").read_text())
    assert meta["dropped_inertial_frame"] is not None and meta["rate"] == LOGGED_RATE
    logged = retime(fast, tmp_path / "logged-retimed.mcap", LOGGED_RATE)
    s = Settings(t_c_s=10.0, window_s=60.0)
    rendered_inp = load_inputs(meta["rendered"])
    logged_inp = load_inputs(logged)
    assert rendered_inp.imu_filled == 0 and logged_inp.imu_filled == 1  # the dropped frame, filled
    a, b = identify(rendered_inp, s), identify(logged_inp, s)
    for ax in "xy":
        # only the receive times and one filled 10-ms frame differ
        assert abs(a.fit.value(f"gyro_{ax}") - b.fit.value(f"gyro_{ax}")) / DPH < 0.01
        assert b.fit.value(f"accel_{ax}") == pytest.approx(a.fit.value(f"accel_{ax}"), rel=0.01)
    assert abs(a.delay_s - 0.1) < 0.005  # S7 on the render
    # the logged delay also holds the GNSS-vs-IMU clock mapping of the logged chain (lower
    # envelopes of their read times, daq.decode): measured 1.7 ms on an idle machine, 5.4 ms
    # with the whole test suite running beside it, in real time
    print(f"logged - rendered delay: {(b.delay_s - a.delay_s) * 1e3:.2f} ms")
    assert abs(b.delay_s - a.delay_s) < 0.010
    gb, ab = _truth(Path(meta["rendered"]))
    for i, ax in enumerate("xy"):
        assert abs(b.fit.value(f"gyro_{ax}") - gb.mean(0)[i]) < 3.0 * b.fit.std(f"gyro_{ax}")
        assert b.fit.value(f"accel_{ax}") == pytest.approx(ab[0, i], rel=0.05)


@pytest.mark.slow
def test_reference_experiment_2_14_exact_biases_on_ideal_increments(tmp_path):
    """The method's reference experiment: level car at 55° N, 20 Hz GNSS, T_c = 50 s, 40 min,
    b = (1, −0.7, 0.8) °/h, δf = (0.003, −0.002) m/s², azimuth error 0.5°, no noise — the exact
    biases added to the render's ideal increments (truth channel ideal_imu); then the same with a
    GNSS delay of 0.1 s, uncompensated (the accelerometer estimate goes wrong) and compensated."""
    b = np.array([1.0, -0.7, 0.8]) * DPH
    df = np.array([0.003, -0.002, 0.0])

    def drive(name: str, delay: float):
        (tmp_path / f"{name}-em.toml").write_text(
            error_model_toml(
                gyro_bias_sigma_deg_per_h=0.0, accel_bias_mps2=(0.0, 0.0, 0.0), gnss_delay_s=delay
            )
        )
        sp = tmp_path / f"{name}.toml"
        sp.write_text(
            scene_toml(
                2400.0,
                gnss_rate_hz=20,
                ideal_imu_truth=True,
                static_s=0.0,
                error_model=str(tmp_path / f"{name}-em.toml"),
            )
        )
        p = tmp_path / f"{name}.mcap"
        render_scene(load_scene(sp), p)
        inp = load_inputs(p)
        ide = RecordingReader(p).read_truth("ideal_imu")
        assert np.array_equal(ide["t_ns"], inp.imu_t_ns)  # the decoded frames are the truth's frames
        inp.dtheta = ide["dtheta_rad"] + b * inp.dt_s
        inp.dv = ide["dv_mps"] + df * inp.dt_s
        return inp

    inp = drive("ref", 0.0)
    init = initial_state(inp)
    psi0 = math.degrees(math.atan2(init.c_bl[0, 1], init.c_bl[1, 1]))  # the course-based start's error
    s = summary(identify(inp, Settings(heading_offset_deg=0.5)))
    for i, tol in enumerate((0.02, 0.02, 0.01)):  # ε_U within 0.01 °/h
        assert abs(s["gyro_bias_deg_per_h"][i] - b[i] / DPH) < tol
    for i in range(2):
        assert s["accel_bias_mps2"][i] == pytest.approx(df[i], rel=0.05)
    assert s["azimuth_error0_deg"] == pytest.approx(0.5 + psi0, abs=0.01)
    inp = drive("delay", 0.1)
    unc = identify(inp, Settings(delay_s=0.0))  # delay left uncompensated
    comp = identify(inp)
    assert comp.delay_s == pytest.approx(0.1, abs=0.005)
    err_unc = abs(unc.fit.value("accel_y") - df[1])
    err_comp = abs(comp.fit.value("accel_y") - df[1])
    assert err_unc > 0.2 * abs(df[1]) and err_comp < 0.05 * abs(df[1])  # §2.14: −0.00293 uncompensated
    for i, ax in enumerate("xy"):
        assert abs(comp.fit.value(f"gyro_{ax}") - b[i]) / DPH < 0.02


def test_can_imu_source_identifies_like_the_serial_one(tmp_path):
    p = _render(tmp_path, "can", 700.0, imu_can=True)
    a = summary(identify(load_inputs(p, imu_source="imu")))
    b = summary(identify(load_inputs(p, imu_source="imu_can")))
    assert a["gyro_bias_deg_per_h"] == pytest.approx(b["gyro_bias_deg_per_h"], abs=1e-3)
    assert a["accel_bias_mps2"] == pytest.approx(b["accel_bias_mps2"], rel=1e-3)


N_REAL = 16


@pytest.mark.slow
def test_hg1700_noise_estimator_unbiased_and_standard_errors_match_the_spread(tmp_path):
    """Sixteen noise realisations (ARW 0.125 °/√h, seeded) on one drive's ideal increments with exact
    biases: the mean error is within its Monte Carlo spread and the reported standard errors
    match the spread of the estimates."""
    (tmp_path / "s.toml").write_text(scene_toml(1800.0, ideal_imu_truth=True, static_s=300.0))
    p = tmp_path / "r.mcap"
    render_scene(load_scene(tmp_path / "s.toml"), p)
    base = load_inputs(p)
    ide = RecordingReader(p).read_truth("ideal_imu")
    b = np.array([1.0, -0.7, 0.8]) * DPH
    df = np.array([0.003, -0.002, 0.0])
    arw = 0.125 * DEG / 60.0
    est, se = [], []
    for k in range(N_REAL):
        rng = np.random.default_rng(1000 + k)
        base.dtheta = ide["dtheta_rad"] + b * 0.01 + rng.standard_normal(ide["dtheta_rad"].shape) * arw * 0.1
        base.dv = ide["dv_mps"] + df * 0.01
        f = identify(base).fit
        names = ("gyro_x", "gyro_y", "accel_x", "accel_y")
        est.append([f.value(n) for n in names])
        se.append([f.std(n) for n in names])
    est, se = np.array(est), np.array(se)
    truth = np.array([b[0], b[1], df[0], df[1]])
    spread = est.std(0, ddof=1)
    assert np.all(np.abs(est.mean(0) - truth) < 3.0 * spread / math.sqrt(len(est))), (
        est.mean(0) - truth
    ) / spread
    ratio = se.mean(0) / spread
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio


def test_no_gnss_and_foreign_mcap_are_refused(tmp_path, capsys):
    text = scene_toml(600.0)
    text = text.replace("[sensors.gnss]\nrate_hz = 10\n", "").replace(
        '[outputs.nmea]\nsentences = ["GGA", "RMC", "ZDA"]\n', ""
    )
    sp = tmp_path / "nognss.toml"
    sp.write_text(text)
    p = tmp_path / "nognss.mcap"
    render_scene(load_scene(sp), p)
    assert main(["identify", "run", str(p), "-o", str(tmp_path / "o.toml")]) == 2
    assert "GNSS" in capsys.readouterr().err
    from mcap.writer import Writer

    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    assert main(["identify", "report", str(foreign), "-o", str(tmp_path / "rep")]) == 2
    assert "not a hilnav recording" in capsys.readouterr().err
