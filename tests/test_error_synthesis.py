"""Synthesis: one realisation at both IMU rates, ideal pass-through, determinism and named
streams, the aircraft-extension terms, and GNSS delay/noise/outages.

Statistical checks use Z = 4.5 standard errors (two-sided false alarm ≈ 7e-6 each).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nav.constants import DEG, DEG_PER_H, G0, R_EARTH
from nav.exceptions import HilnavError
from sim.errors.gnss import GnssErrorStream, synthesize_gnss
from sim.errors.model_file import error_model_from_dict, load_error_model
from sim.errors.streams import Stream, stream, stream_key
from sim.errors.synthesis import ImuErrorStream, synthesize_imu
from sim.errors.ziggurat import _R as ZIGGURAT_R

Z = 4.5
SUB = 6
DT_HI = 0.01 / SUB

ALL_GYRO = {
    "model": "wave",
    "arw_deg_per_sqrt_h": 0.125,
    "wave": {"bias_sigma_deg_per_h": 1.0, "step_interval_s": 1.0, "step_sigma_deg_per_h": 0.3},
    "bias_instability": {"sigma_deg_per_h": 0.05, "tau_cor_s": 60.0},
    "rate_random_walk": {"rrw_deg_per_h_per_sqrt_h": 0.5},
    "scale_factor": {"sigma_ppm": 150.0},
    "non_orthogonality": {"sigma_mrad": 0.1},
    "misalignment": {"sigma_mrad": 0.2},
    "g_sensitivity": {"sigma_deg_per_h_per_g": 1.0},
}
ALL_ACCEL = {
    "bias_sigma_mps2": 0.003,
    "vrw_ft_per_s_per_sqrt_h": 0.065,
    "bias_instability": {"sigma_mps2": 1e-4, "tau_cor_s": 0.05},  # τ < 20 frames → high-rate path
    "random_walk": {"rw_m_per_s2_per_sqrt_s": 1e-5},
    "scale_factor": {"sigma_ppm": 300.0},
    "non_orthogonality": {"sigma_mrad": 0.1},
    "misalignment": {"sigma_mrad": 0.2},
}


def _ideal(n: int, seed: int = 0):
    """A smooth manoeuvring ideal stream whose increments are exactly the sums of its samples."""
    t = (np.arange(n * SUB) + 0.5) * DT_HI
    rate = np.column_stack([0.3 * np.sin(0.7 * t), 0.2 * np.cos(0.3 * t), 0.1 + 0.05 * np.sin(t)])
    acc = np.column_stack([0.5 * np.sin(0.2 * t), 2.0 * np.cos(0.1 * t), G0 + 0.3 * np.sin(0.5 * t)])
    dth = rate.reshape(n, SUB, 3).sum(axis=1) * DT_HI
    dv = acc.reshape(n, SUB, 3).sum(axis=1) * DT_HI
    return dth, dv, rate, acc


def _model(gyro=None, accel=None, gnss=None):
    d = {}
    if gyro is not None:
        d["gyro"] = gyro
    if accel is not None:
        d["accel"] = accel
    if gnss is not None:
        d["gnss"] = gnss
    return error_model_from_dict(d)


def test_both_rates_carry_the_same_realisation() -> None:
    dth, dv, rate, acc = _ideal(3000)
    out = synthesize_imu(_model(ALL_GYRO, ALL_ACCEL), dth, dv, rate, acc, seed=42)
    # the ideal increments are the sums of the ideal samples, all terms are linear in the
    # signal: so the corrupted increments are the sums of the corrupted samples — except that a
    # fast Gauss–Markov (the accel bias instability, τ < 20 frames) adds its exact integral to
    # the increment where its samples are midpoint values: that difference, and only it, remains
    fast = synthesize_imu(_model(None, {"bias_instability": ALL_ACCEL["bias_instability"]}), dth, dv,
                          rate, acc, seed=42)  # fmt: skip
    fast_gap = fast.dv - fast.accel.reshape(-1, SUB, 3).sum(axis=1) * DT_HI
    assert np.abs(fast_gap).max() > 1e-9  # the exact integral is not the midpoint rule
    for inc, hi, gap in ((out.dtheta, out.rate, 0.0), (out.dv, out.accel, fast_gap)):
        summed = hi.reshape(-1, SUB, 3).sum(axis=1) * DT_HI
        assert np.allclose(inc - gap, summed, rtol=1e-12, atol=1e-16)
        assert not np.allclose(inc, (dth if inc is out.dtheta else dv), rtol=1e-9, atol=0)
    # truth: increment error / frame = mean of the additive rate error + the linear terms
    mat = out.truth["gyro_matrix"]
    gs = out.truth["gyro_g_sensitivity_radps_per_mps2"]
    additive = out.truth["gyro_white_radps"] + out.truth["gyro_bias_radps"]
    assert np.allclose(out.dtheta, dth @ mat.T + dv @ gs.T + additive * 0.01, rtol=1e-12, atol=1e-16)
    assert np.allclose(out.truth["gyro_dtheta_error_rad"], out.dtheta - dth, rtol=0, atol=1e-18)
    bias = sum(out.truth[f"gyro_{k}_radps"] for k in ("wave", "bias_instability", "rate_random_walk"))
    assert np.allclose(out.truth["gyro_bias_radps"], bias, rtol=0, atol=1e-18)
    assert out.t_ns.dtype == np.int64 and out.t_ns[1] - out.t_ns[0] == 10_000_000


def test_increments_only_and_odd_base_rate() -> None:
    """Without high-rate samples the process is still defined at the base rate; sub = 4 works."""
    dth, dv, rate, acc = _ideal(600)
    m = _model({"arw_deg_per_sqrt_h": 0.125, "rate_random_walk": {"rrw_deg_per_h_per_sqrt_h": 1.0}})
    a = synthesize_imu(m, dth, dv, rate, acc, seed=9)
    b = synthesize_imu(m, dth, dv, seed=9)
    assert b.rate is None and b.accel is None
    assert np.array_equal(a.dtheta, b.dtheta)
    c = synthesize_imu(m, dth, dv, rate[: 600 * 4], acc[: 600 * 4], sub=4, seed=9)
    assert c.rate is not None and c.rate.shape == (2400, 3)


def test_no_terms_or_zero_parameters_give_the_ideal_stream_bit_identical() -> None:
    dth, dv, rate, acc = _ideal(500)
    zero = _model(
        {
            "model": "continuous",
            "arw_deg_per_sqrt_h": 0.0,
            "continuous": {},
            "wave": {"bias_sigma_deg_per_h": 0.0, "step_interval_s": 300.0},
            "bias_instability": {"sigma_deg_per_h": 0.0, "tau_cor_s": 10.0},
            "rate_random_walk": {"rrw_deg_per_h_per_sqrt_h": 0.0},
            "scale_factor": {"sigma_ppm": 0.0},
            "non_orthogonality": {"sigma_mrad": 0.0},
            "misalignment": {"sigma_mrad": 0.0},
            "g_sensitivity": {"sigma_deg_per_h_per_g": 0.0},
            "saturation": {"max_deg_per_s": 1e4},
        },
        {"bias_mps2": 0.0, "vrw_m_per_s_per_sqrt_s": 0.0, "saturation": {"max_mps2": 1e4}},
    )
    for model in (_model(), zero):
        out = synthesize_imu(model, dth, dv, rate, acc, seed=1)
        for got, want in ((out.dtheta, dth), (out.dv, dv), (out.rate, rate), (out.accel, acc)):
            assert got is not want and np.array_equal(got, want)
        assert not out.truth


def test_determinism_and_seed_dependence() -> None:
    dth, dv, rate, acc = _ideal(400)
    m = _model(ALL_GYRO, ALL_ACCEL)
    a = synthesize_imu(m, dth, dv, rate, acc, seed=5)
    b = synthesize_imu(m, dth, dv, rate, acc, seed=5)
    c = synthesize_imu(m, dth, dv, rate, acc, seed=6)
    assert np.array_equal(a.rate, b.rate) and np.array_equal(a.dv, b.dv)
    assert a.truth.keys() == b.truth.keys()
    assert all(np.array_equal(a.truth[k], b.truth[k]) for k in a.truth)
    assert not np.any(a.truth["gyro_white_radps"] == c.truth["gyro_white_radps"])
    assert not np.array_equal(a.truth["gyro_matrix"], c.truth["gyro_matrix"])


def test_parallel_triads_give_the_same_result() -> None:
    d = _ideal(34_000)  # 204 000 high-rate samples: above PARALLEL_MIN_SAMPLES
    m = _model(ALL_GYRO, ALL_ACCEL)
    a = synthesize_imu(m, *d, seed=13, threads=1)
    b = synthesize_imu(m, *d, seed=13, threads=2)
    for x, y in ((a.dtheta, b.dtheta), (a.dv, b.dv), (a.rate, b.rate), (a.accel, b.accel)):
        assert np.array_equal(x, y)
    assert a.truth.keys() == b.truth.keys() and all(np.array_equal(a.truth[k], b.truth[k]) for k in a.truth)


def test_toggling_one_term_leaves_the_others_unchanged() -> None:
    dth, dv, rate, acc = _ideal(400)
    base_g = {"model": "wave", "arw_deg_per_sqrt_h": 0.125, "wave": ALL_GYRO["wave"]}
    a = synthesize_imu(_model(base_g, {"vrw_ft_per_s_per_sqrt_h": 0.065}), dth, dv, rate, acc, seed=3)
    b = synthesize_imu(_model(ALL_GYRO, ALL_ACCEL), dth, dv, rate, acc, seed=3)
    for k in ("gyro_white_radps", "gyro_wave_radps", "accel_white_mps2"):
        assert np.array_equal(a.truth[k], b.truth[k]), k
    # a different axis σ scales only its own axis
    g2 = {**base_g, "arw_deg_per_sqrt_h": [0.125, 0.25, 0.125]}
    c = synthesize_imu(_model(g2), dth, dv, rate, acc, seed=3)
    w_a, w_c = a.truth["gyro_white_radps"], c.truth["gyro_white_radps"]
    assert np.array_equal(w_a[:, [0, 2]], w_c[:, [0, 2]])
    assert np.allclose(w_c[:, 1], 2 * w_a[:, 1], rtol=1e-15, atol=0)


def test_longer_record_extends_the_same_realisation() -> None:
    d_short, d_long = _ideal(400), _ideal(700)
    m = _model(ALL_GYRO, ALL_ACCEL)
    a = synthesize_imu(m, *d_short, seed=21)
    b = synthesize_imu(m, *d_long, seed=21)
    for k, v in a.truth.items():
        w = b.truth[k]
        assert np.array_equal(v, w[: len(v)] if v.shape[0] == 400 else w), k
    assert np.array_equal(a.rate, b.rate[: len(a.rate)])


def test_stream_keys_are_stable() -> None:
    # documented in docs/error-model.md: SHA-256 of the name, 4 little-endian uint32 words
    assert stream_key("gyro/x/white") == stream_key("gyro/x/white")
    assert stream_key("gyro/x/white") != stream_key("gyro/y/white")
    import hashlib

    d = hashlib.sha256(b"gyro/x/white").digest()
    assert stream_key("gyro/x/white")[0] == int.from_bytes(d[:4], "little")


def test_linear_map_statistics() -> None:
    """Scale factor, non-orthogonality, misalignment: random constants with the file's σ."""
    dth, dv, _, _ = _ideal(2)
    m = _model(
        {
            "scale_factor": {"sigma_ppm": [100.0, 200.0, 300.0]},
            "non_orthogonality": {"sigma_mrad": 0.1},
            "misalignment": {"sigma_mrad": 0.5},
        }
    )
    mats = np.array([synthesize_imu(m, dth, dv, seed=s).truth["gyro_matrix"] for s in range(600)])
    sf = np.diagonal(mats, axis1=1, axis2=2) - 1
    se = Z * np.sqrt(2 / 599)
    assert np.all(np.abs(sf.std(axis=0, ddof=1) / np.array([100e-6, 200e-6, 300e-6]) - 1) < se)
    sym = 0.5 * (mats + mats.transpose(0, 2, 1))
    skw = 0.5 * (mats - mats.transpose(0, 2, 1))
    assert abs(sym[:, 0, 1].std(ddof=1) / 0.1e-3 - 1) < se
    assert abs(skw[:, 0, 1].std(ddof=1) / 0.5e-3 - 1) < se  # −[μ×]_xy = μ_z


def test_g_sensitivity_is_proportional_to_specific_force() -> None:
    dth, dv, rate, acc = _ideal(100)
    m = _model({"g_sensitivity": {"sigma_deg_per_h_per_g": 2.0}})
    o1 = synthesize_imu(m, dth, dv, rate, acc, seed=4)
    o2 = synthesize_imu(m, dth, 2 * dv, rate, 2 * acc, seed=4)
    assert np.allclose(o2.rate - rate, 2 * (o1.rate - rate), rtol=1e-9, atol=1e-20)
    gs = o1.truth["gyro_g_sensitivity_radps_per_mps2"]
    assert np.allclose(o1.rate - rate, acc @ gs.T, rtol=1e-9, atol=1e-20)
    assert 0.05 * DEG_PER_H / G0 < np.abs(gs).max() < 20 * DEG_PER_H / G0


def test_saturation_clips_samples_and_increments_consistently() -> None:
    dth, dv, rate, acc = _ideal(300)
    rate[:, 0] = np.linspace(-2, 2, len(rate))  # rad/s through the ±1 rad/s limit
    dth = rate.reshape(-1, SUB, 3).sum(axis=1) * DT_HI
    out = synthesize_imu(_model({"saturation": {"max_deg_per_s": 1 / DEG}}), dth, dv, rate, acc)
    assert np.abs(out.rate[:, 0]).max() == pytest.approx(1.0)
    assert np.allclose(out.dtheta, out.rate.reshape(-1, SUB, 3).sum(axis=1) * DT_HI, rtol=1e-13, atol=0)
    assert np.array_equal(out.rate[:, 1:], rate[:, 1:])


def test_white_noise_level_at_both_rates() -> None:
    """σ per 600 Hz sample = ARW/√T_hi and per frame increment = ARW·√frame_dt."""
    m = load_error_model("hg1700-ag58")
    n = 60_000
    dth, dv, rate, acc = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n * SUB, 3)), np.zeros((n * SUB, 3))
    out = synthesize_imu(m, dth, dv, rate, acc, seed=8)
    arw = 0.125 * DEG / 60
    w = out.truth["gyro_white_radps"] * 0.01
    assert np.all(np.abs(w.std(axis=0) / (arw * np.sqrt(0.01)) - 1) < Z * np.sqrt(1 / (2 * n)))
    hi = out.rate - (out.rate.reshape(n, SUB, 3).mean(axis=1) - out.truth["gyro_white_radps"]).repeat(SUB, 0)
    assert np.all(np.abs(hi.std(axis=0) / (arw / np.sqrt(DT_HI)) - 1) < 0.01)
    # the accelerometer constant bias is a constant
    b = out.truth["accel_bias_constant_mps2"]
    assert np.all(b == b[0]) and np.all(np.abs(b[0]) < 5 * 0.003)


def test_bad_arrays_raise_hilnav_error() -> None:
    dth, dv, rate, acc = _ideal(10)
    m = load_error_model("hg1700-ag58")
    with pytest.raises(HilnavError, match=r"rate_samples has shape \(59, 3\), expected \(60, 3\)"):
        synthesize_imu(m, dth, dv, rate[:-1], acc)
    dv[3, 1] = np.nan
    with pytest.raises(HilnavError, match="dv has a non-finite value at row 3"):
        synthesize_imu(m, dth, dv)
    with pytest.raises(HilnavError, match="seed"):
        synthesize_imu(m, dth, np.zeros((10, 3)), seed=-1)
    with pytest.raises(HilnavError, match="sub"):
        synthesize_imu(m, dth, np.zeros((10, 3)), sub=0)


# ------------------------------------------------------------------------------------ GNSS
def _track(n: int, hz: int = 10):
    t_ns = np.arange(n, dtype=np.int64) * (1_000_000_000 // hz)
    ts = t_ns / 1e9
    vel = np.column_stack([np.full(n, 30.0), 10.0 + 0.5 * ts, np.full(n, 1.0)])  # ENU m/s, a_N = 0.5
    acc = np.tile([0.0, 0.5, 0.0], (n, 1))
    lat0, lon0, h0 = 55 * DEG, 37 * DEG, 200.0
    north = 10.0 * ts + 0.25 * ts**2
    h = h0 + ts
    lat = lat0 + north / (R_EARTH + h0)  # small track: sphere radius ± h is below 1e-4 rel
    lon = lon0 + 30.0 * ts / ((R_EARTH + h0) * np.cos(lat0))
    return t_ns, np.column_stack([lat, lon, h]), vel, acc


def test_gnss_delay_interpolates_the_truth() -> None:
    t_ns, pos, vel, acc = _track(200)
    gn = synthesize_gnss(_model(gnss={"delay_s": 0.1}), t_ns, pos, vel, accel_enu=acc, seed=1)
    assert np.allclose(gn.vel_enu[:, 1], vel[:, 1] - 0.05, rtol=0, atol=1e-9)  # a_N·τ
    assert np.allclose(gn.vel_enu[:, [0, 2]], vel[:, [0, 2]], rtol=0, atol=1e-12)
    dn = (gn.pos_lla[:, 0] - pos[:, 0]) * (R_EARTH + 200.0)
    expect = -(vel[:, 1] * 0.1 - 0.5 * 0.5 * 0.01)  # N(t−τ) − N(t)
    assert np.allclose(dn[1:], expect[1:], rtol=0, atol=2e-3)
    assert np.allclose(gn.pos_lla[:, 2], pos[:, 2] - 0.1, atol=1e-9)
    # from a denser truth (100 Hz) at the 10 Hz epochs: the same answer
    td, pd, vd, ad = _track(2000, hz=100)
    gd = synthesize_gnss(_model(gnss={"delay_s": 0.1}), t_ns, pos, vel, dense=(td, pd, vd, ad), seed=1)
    assert np.allclose(gd.vel_enu, gn.vel_enu, rtol=0, atol=1e-9)
    assert np.allclose(gd.pos_lla[1:, 2], gn.pos_lla[1:, 2], atol=1e-9)


def test_gnss_noise_statistics() -> None:
    n = 20_000
    t_ns, pos, vel, _ = _track(n, hz=10)
    pos[:] = pos[0]
    vel[:] = 0.0
    m = _model(
        gnss={"vel_sigma_mps": [0.05, 0.05, 0.1], "position": {"sigma_m": [1.5, 1.5, 3.0], "tau_cor_s": 1.0}}
    )
    gn = synthesize_gnss(m, t_ns, pos, vel, seed=12)
    w = gn.truth["vel_noise_enu_mps"]
    assert np.all(np.abs(w.std(axis=0) / np.array([0.05, 0.05, 0.1]) - 1) < Z * np.sqrt(1 / (2 * n)))
    assert np.allclose(gn.vel_enu, w)
    p = gn.truth["pos_noise_enu_m"]
    rho = np.exp(-0.1 / 1.0)
    # GM with τ = 10 epochs: effective sample size n(1−ρ²)/(1+ρ²) for the variance
    neff = n * (1 - rho**2) / (1 + rho**2)
    assert np.all(np.abs(p.var(axis=0) / np.array([1.5, 1.5, 3.0]) ** 2 - 1) < Z * np.sqrt(2 / neff))
    lag1 = np.array([np.corrcoef(p[1:, i], p[:-1, i])[0, 1] for i in range(3)])
    # standard error of the lag-1 autocorrelation of an AR(1): √((1 − ρ²)/n) (Bartlett; checked
    # by Monte Carlo: 0.00305 for n = 2·10⁴, ρ = e^{−0.1}); the former (1 − ρ²)/√n was 2.4× too small
    assert np.all(np.abs(lag1 - rho) < Z * np.sqrt((1 - rho**2) / n))
    assert np.allclose(gn.pos_lla[:, 2] - pos[:, 2], p[:, 2])


def test_gnss_outages_flag_and_drop_epochs() -> None:
    t_ns, pos, vel, _ = _track(100)  # 10 s at 10 Hz
    m = _model(gnss={"vel_sigma_mps": 0.05, "outages": [{"start_s": 2.0, "end_s": 3.0}]})
    gn = synthesize_gnss(m, t_ns, pos, vel, seed=1, outages=[(7.05, 8.0)])
    ts = t_ns / 1e9
    expect_out = ((ts >= 2.0) & (ts < 3.0)) | ((ts >= 7.05) & (ts < 8.0))
    assert np.array_equal(~gn.valid, expect_out)
    kept = gn.kept()
    assert len(kept.t_ns) == 100 - 10 - 9 and np.all(kept.valid)
    assert np.array_equal(kept.vel_enu, gn.vel_enu[gn.valid])
    assert kept.truth["vel_noise_enu_mps"].shape == (len(kept.t_ns), 3)
    ideal = synthesize_gnss(_model(), t_ns, pos, vel)
    assert np.array_equal(ideal.pos_lla, pos) and np.array_equal(ideal.vel_enu, vel) and ideal.valid.all()
    with pytest.raises(HilnavError, match=r"outages\[0\]"):
        synthesize_gnss(m, t_ns, pos, vel, outages=[(5.0, 4.0)])
    with pytest.raises(HilnavError, match="strictly increasing"):
        synthesize_gnss(m, t_ns[::-1].copy(), pos, vel)


# ------------------------------------------------------------------ end to end through render
@pytest.mark.parametrize("profile", ["hg1700-ag58", "hg1700-ag58-aircraft"])
def test_recorded_error_truth_matches_the_wire(tmp_path, profile: str) -> None:
    """Render a static scene, decode the HG1700 bytes: decoded Δθ − ideal Δθ equals the recorded
    gyro_dtheta_error_rad — exactly when the model quantises to the wire LSB itself, else within
    the codec's quantisation (≤ 1 LSB per frame, ≤ ½ LSB accumulated: carry)."""
    from daq.hg1700 import decode_buffer
    from daq.recording_reader import RecordingReader
    from sim.render import render_scene
    from sim.scene import SCENE_DIR

    text = (SCENE_DIR / "static.toml").read_text()
    assert 'error_model = "hg1700-ag58"' in text
    scene = tmp_path / "static.toml"
    scene.write_text(text.replace('error_model = "hg1700-ag58"', f'error_model = "{profile}"'))
    out = tmp_path / "rec.mcap"
    render_scene(scene, out, duration_s=5.0)
    r = RecordingReader(out)
    data, _, _ = r.read_bytes("imu")
    frames, _ = decode_buffer(data, "hg1700-ag58")
    dth = frames.dtheta_rad[frames.is_inertial & ~frames.powerup]
    ideal, err = r.read_truth("ideal_imu"), r.read_truth("imu_errors")
    assert len(dth) == len(ideal["dtheta_rad"]) == 500
    d = (dth - ideal["dtheta_rad"]) - err["gyro_dtheta_error_rad"]
    lsb = 2.0**-33
    if profile.endswith("aircraft"):
        assert np.abs(d).max() <= 1e-6 * lsb
    else:
        assert np.abs(d).max() <= lsb * (1 + 1e-6)
        assert np.abs(np.cumsum(d, axis=0)).max() <= 0.5 * lsb * (1 + 1e-6)
    assert np.abs(err["gyro_white_radps"]).max() > 0  # the errors are really there


# ------------------------------------------------------------------ the random streams
def test_stream_normals_are_numpy_sfc64_bit_for_bit() -> None:
    """The compiled draws equal numpy's Generator(SFC64).standard_normal / .random (the oracle),
    including the rare ziggurat branches (wedges and the tail beyond r), in any split."""
    ref = stream(77, "gyro/x/white")
    s = Stream(77, "gyro/x/white")
    want = ref.standard_normal(1_000_000)
    got = np.concatenate([s.normals(k) for k in (1, 999, 300_000, 699_000)])
    assert np.array_equal(got, want)
    assert np.count_nonzero(np.abs(want) > ZIGGURAT_R) > 50  # the tail branch was exercised
    assert np.array_equal(s.state, ref.bit_generator.state["state"]["state"])  # same place in the stream
    assert s.uniform() == ref.random()
    assert np.array_equal(s.normals(10), ref.standard_normal(10))
    assert not np.array_equal(Stream(78, "gyro/x/white").normals(10), want[:10])


# ------------------------------------------------------------------ chunked = whole
CHUNK_GYRO = {
    **ALL_GYRO,
    "wave": {**ALL_GYRO["wave"], "random_phase": True, "step_interval_s": 0.37},
    "saturation": {"max_deg_per_s": 15.0},  # the ideal rate (0.3 rad/s) clips
    "quantization": {"dtheta_lsb_rad": 2.0**-33, "rate_lsb_rad_per_s": 2.0**-20 * 600},
}
CHUNK_ACCEL = {**ALL_ACCEL, "quantization": {"dv_lsb_ft_per_s": 2.0**-27, "accel_lsb_mps2": 0.0111621}}
CONT_GYRO = {
    "model": "continuous",
    "continuous": {
        "bias_sigma_deg_per_h": 1.0,
        "trend_sigma_deg_per_h_per_h": 3.0,
        "gm_sigma_deg_per_h": 0.5,
        "tau_cor_s": 0.02,  # < 20 frames: at the high rate
    },
    "bias_instability": {"sigma_deg_per_h": 0.3, "tau_cor_s": 5.0},  # on the frame grid
    "arw_deg_per_sqrt_h": 0.1,
}
N_CHUNK = 240
_splits = st.lists(st.integers(1, N_CHUNK - 1), max_size=6).map(lambda v: sorted(set(v)))


def _chunked(stream_obj: ImuErrorStream, d, cuts: list[int], with_hi: bool):
    bounds = [0, *cuts, N_CHUNK]
    outs = []
    for a, b in itertools.pairwise(bounds):
        hi = (d[2][a * SUB : b * SUB], d[3][a * SUB : b * SUB]) if with_hi else (None, None)
        outs.append(stream_obj.apply(d[0][a:b], d[1][a:b], *hi, first_frame=a))
    return outs


def _assert_concatenation_equals(outs, whole) -> None:
    for name in ("dtheta", "dv", "rate", "accel", "t_ns"):
        parts = [getattr(o, name) for o in outs]
        w = getattr(whole, name)
        if w is None:
            assert all(p is None for p in parts)
        else:
            assert np.array_equal(np.concatenate(parts), w), name
    assert all(o.truth.keys() == whole.truth.keys() for o in outs)
    for k, w in whole.truth.items():
        if k.endswith("matrix") or k.endswith("per_mps2"):  # random constants: in every chunk
            assert all(np.array_equal(o.truth[k], w) for o in outs), k
        else:
            assert np.array_equal(np.concatenate([o.truth[k] for o in outs]), w), k


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cuts=_splits, variant=st.sampled_from(["wave", "continuous", "increments"]))
def test_chunked_imu_stream_is_bit_identical_to_one_call(cuts: list[int], variant: str) -> None:
    d = _ideal(N_CHUNK)
    gyro = CONT_GYRO if variant == "continuous" else CHUNK_GYRO
    model = _model(gyro, CHUNK_ACCEL)
    with_hi = variant != "increments"
    whole = ImuErrorStream(model, seed=31, t0_ns=5_000).apply(*(d if with_hi else d[:2]))
    outs = _chunked(ImuErrorStream(model, seed=31, t0_ns=5_000), d, cuts, with_hi)
    _assert_concatenation_equals(outs, whole)
    one = synthesize_imu(model, *(d if with_hi else d[:2]), seed=31, t0_ns=5_000)  # the thin wrapper
    _assert_concatenation_equals([one], whole)


def test_chunked_stream_really_carries_state() -> None:
    """The carried state matters: a fresh stream per chunk gives a different realisation, and a
    chunk out of order is refused; saturation clipped and quantisation happened in the test model."""
    d = _ideal(N_CHUNK)
    model = _model(CHUNK_GYRO, CHUNK_ACCEL)
    whole = ImuErrorStream(model, seed=31).apply(*d)
    lim, lsb = 15.0 * DEG, 2.0**-20 * 600
    assert np.abs(np.abs(whole.rate[:, 0]).max() - lim) <= lsb  # clipped, then quantised with carry
    assert np.count_nonzero(np.abs(whole.rate[:, 0]) >= lim - lsb) > 100
    fresh = ImuErrorStream(model, seed=31).apply(d[0][120:], d[1][120:], d[2][720:], d[3][720:])
    assert not np.array_equal(fresh.rate, whole.rate[720:])
    s = ImuErrorStream(model, seed=31)
    s.apply(d[0][:100], d[1][:100], d[2][:600], d[3][:600])
    with pytest.raises(HilnavError, match="expected first_frame = 100, got 120"):
        s.apply(d[0][120:], d[1][120:], d[2][720:], d[3][720:], first_frame=120)


def _dense_track(n_epochs: int):
    t_ns, pos, vel, acc = _track(n_epochs)
    dense = _track(10 * n_epochs, hz=100)
    return t_ns, pos, vel, acc, dense


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cuts=st.lists(st.integers(1, 149), max_size=5).map(lambda v: sorted(set(v))), use_dense=st.booleans())
def test_chunked_gnss_stream_is_bit_identical_to_one_call(cuts: list[int], use_dense: bool) -> None:
    """Delay (Hermite from the epochs or a 100 Hz truth), velocity noise, Gauss–Markov position
    noise and outages: chunk by chunk = one call; each chunk's dense truth only continues the last."""
    t_ns, pos, vel, acc, (td, pd, vd, ad) = _dense_track(150)
    model = _model(
        gnss={
            "delay_s": 0.25,
            "vel_sigma_mps": [0.05, 0.05, 0.1],
            "position": {"sigma_m": [1.5, 1.5, 3.0], "tau_cor_s": 2.0},
            "outages": [{"start_s": 3.0, "end_s": 4.5}],
        }
    )
    kw = {"seed": 4, "outages": [(10.0, 11.0)], "t_ref_ns": 0}
    whole_dense = (td, pd, vd, ad) if use_dense else None
    whole = GnssErrorStream(model, **kw).apply(t_ns, pos, vel, accel_enu=acc, dense=whole_dense)
    s = GnssErrorStream(model, **kw)
    bounds = [0, *cuts, 150]
    outs, d0 = [], 0
    for a, b in itertools.pairwise(bounds):
        dense = None
        if use_dense:  # the 100 Hz samples up to this chunk's last epoch, each given once
            d1 = int(np.searchsorted(td, t_ns[b - 1], side="right"))
            dense, d0 = (td[d0:d1], pd[d0:d1], vd[d0:d1], ad[d0:d1]), d1
        outs.append(s.apply(t_ns[a:b], pos[a:b], vel[a:b], accel_enu=acc[a:b], dense=dense))
    for name in ("t_ns", "pos_lla", "vel_enu", "valid"):
        assert np.array_equal(np.concatenate([getattr(o, name) for o in outs]), getattr(whole, name)), name
    for k in ("vel_noise_enu_mps", "pos_noise_enu_m"):
        assert np.array_equal(np.concatenate([o.truth[k] for o in outs]), whole.truth[k]), k
    assert (~whole.valid).sum() == 15 + 10
    # the delay is really applied: N velocity lags by a_N·τ
    v_n = whole.vel_enu[:, 1] - whole.truth["vel_noise_enu_mps"][:, 1]
    assert np.allclose(v_n, vel[:, 1] - 0.125, rtol=0, atol=1e-9)


def test_gnss_stream_refuses_truth_that_ends_too_early_and_reordered_epochs() -> None:
    t_ns, pos, vel, _, (td, pd, vd, ad) = _dense_track(50)
    model = _model(gnss={"delay_s": 0.1, "vel_sigma_mps": 0.05})
    s = GnssErrorStream(model, seed=1)
    with pytest.raises(HilnavError, match="delayed truth is needed up to"):
        s.apply(t_ns, pos, vel, dense=(td[:300], pd[:300], vd[:300], ad[:300]))
    s = GnssErrorStream(model, seed=1)
    s.apply(t_ns[:20], pos[:20], vel[:20])
    with pytest.raises(HilnavError, match="strictly increasing"):
        s.apply(t_ns[10:], pos[10:], vel[10:])
    with pytest.raises(HilnavError, match="dense truth with every chunk or with none"):
        s.apply(t_ns[20:], pos[20:], vel[20:], dense=(td, pd, vd, ad))


@pytest.mark.parametrize("use_dense", [False, True])
def test_gnss_stream_accepts_empty_chunks_and_repeated_dense_samples(use_dense: bool) -> None:
    t_ns, pos, vel, acc, (td, pd, vd, ad) = _dense_track(60)
    pos_noise = {"sigma_m": 1.0, "tau_cor_s": 3.0}
    model = _model(gnss={"delay_s": 0.15, "vel_sigma_mps": 0.05, "position": pos_noise})
    whole = GnssErrorStream(model, seed=2).apply(
        t_ns, pos, vel, accel_enu=acc, dense=(td, pd, vd, ad) if use_dense else None
    )
    s = GnssErrorStream(model, seed=2)
    e3 = np.empty((0, 3))
    outs = []
    for a, b in ((0, 25), (25, 25), (25, 60)):
        dense = None
        if use_dense:  # overlapping: each chunk repeats the previous chunk's last 5 samples
            d1 = int(np.searchsorted(td, t_ns[b - 1], side="right")) if b > a else 0
            d0 = max(0, int(np.searchsorted(td, t_ns[a - 1], side="right")) - 5) if a else 0
            dense = (td[d0:d1], pd[d0:d1], vd[d0:d1], ad[d0:d1]) if b > a else (td[:0], e3, e3, e3)
        a_chunk = acc[a:b] if b > a else None  # an empty chunk may leave out accel_enu
        outs.append(s.apply(t_ns[a:b], pos[a:b], vel[a:b], accel_enu=a_chunk, dense=dense))
    assert len(outs[1].t_ns) == 0 and outs[1].truth["pos_noise_enu_m"].shape == (0, 3)
    for name in ("t_ns", "pos_lla", "vel_enu", "valid"):
        assert np.array_equal(np.concatenate([getattr(o, name) for o in outs]), getattr(whole, name)), name
