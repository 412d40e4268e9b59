"""The error-model file: built-in profile, SI accessors, strict validation, save → load round trip."""

from __future__ import annotations

import math

import pytest

from nav.constants import DEG_PER_SQRT_H, FT
from nav.exceptions import HilnavError
from sim.errors.model_file import (
    builtin_profiles,
    error_model_from_dict,
    error_model_to_dict,
    load_error_model,
    save_error_model,
)

FULL = {
    "schema": "hilnav-error-model/1",
    "name": "everything",
    "description": "all terms",
    "gyro": {
        "model": "continuous",
        "arw_deg_per_sqrt_h": [0.1, 0.12, 0.125],
        "wave": {"bias_sigma_deg_per_h": 1.0, "step_interval_s": 300.0, "step_mean_deg_per_h": -0.02,
                 "step_sigma_deg_per_h": 0.3, "random_phase": True},
        "continuous": {"bias_sigma_deg_per_h": 1.0, "trend_sigma_deg_per_h_per_h": 0.3,
                       "gm_sigma_deg_per_h": 0.3, "tau_cor_s": 600.0},
        "bias_instability": {"sigma_deg_per_h": 0.05, "tau_cor_s": 3600.0},
        "rate_random_walk": {"rrw_deg_per_h_per_sqrt_h": 0.01},
        "scale_factor": {"sigma_ppm": 150.0},
        "non_orthogonality": {"sigma_mrad": 0.1},
        "misalignment": {"sigma_mrad": [0.2, 0.2, 0.5]},
        "g_sensitivity": {"sigma_deg_per_h_per_g": 0.5},
        "saturation": {"max_deg_per_s": 1000.0},
        "quantization": {"dtheta_lsb_rad": 2.0**-33, "rate_lsb_rad_per_s": 2.0**-20 * 600, "carry": True},
    },
    "accel": {
        "bias_mps2": [0.001, -0.002, 0.0005],
        "vrw_m_per_s_per_sqrt_s": 3.3e-4,
        "bias_instability": {"sigma_mps2": 1e-4, "tau_cor_s": 1000.0},
        "random_walk": {"rw_m_per_s2_per_sqrt_s": 1e-6},
        "scale_factor": {"sigma_ppm": 300.0},
        "non_orthogonality": {"sigma_mrad": 0.1},
        "misalignment": {"sigma_mrad": 0.2},
        "saturation": {"max_mps2": 490.0},
        "quantization": {"dv_lsb_ft_per_s": 2.0**-27, "accel_lsb_mps2": 0.0111621},
    },
    "gnss": {
        "delay_s": 0.1,
        "vel_sigma_mps": [0.05, 0.05, 0.1],
        "position": {"sigma_m": [1.5, 1.5, 3.0], "tau_cor_s": 100.0},
        "outages": [{"start_s": 600.0, "end_s": 660.0}, {"start_s": 1200.0, "end_s": 1230.5}],
    },
    "provenance": {
        "recording": "car-2026-12-01.mcap",
        "recording_sha256": "ab" * 32,
        "created_utc": "2026-12-14T13:00:00Z",
        "tool": "hilnav identify 0.1.0",
        "settings": {"t_c_s": 50.0, "window_s": 300, "loop": "pi3", "noise_floor_corrected": True},
        "notes": "synthetic",
    },
    "uncertainty": {
        "gyro": {"wave": {"step_sigma_deg_per_h": [0.05, 0.06, 0.2]}, "arw_deg_per_sqrt_h": 0.004},
        "accel": {"bias_mps2": [1e-4, 1e-4, 3e-4]},
        "gnss": {"delay_s": 0.002},
    },
}


def _err(data: dict, match: str) -> str:
    with pytest.raises(HilnavError, match=match) as ei:
        error_model_from_dict(data, "my.toml")
    msg = str(ei.value)
    assert msg.startswith("my.toml: ") and "\n" not in msg
    return msg


def test_builtin_profile_has_method_defaults() -> None:
    assert "hg1700-ag58" in builtin_profiles()
    m = load_error_model("hg1700-ag58")
    assert m.gyro.model == "wave"
    assert m.gyro.wave is not None and m.gyro.wave.step_interval_s == 300.0
    assert m.gyro.wave.bias_sigma_deg_per_h == (1.0, 1.0, 1.0)
    assert m.gyro.continuous is not None and m.gyro.continuous.tau_cor_s == 600.0
    # 0.125 °/√h = 3.636e-5 rad/√s; 0.065 ft/s/√h = 3.302e-4 m/s/√s (docs/method.md §7)
    arw = m.gyro.arw_rad_per_sqrt_s()
    assert arw is not None and arw[0] == pytest.approx(3.636e-5, rel=1e-3)
    vrw = m.accel.vrw_si()
    assert vrw is not None and vrw[2] == pytest.approx(3.302e-4, rel=1e-3)
    assert m.accel.bias_sigma_mps2 == (0.003, 0.003, 0.003)
    assert m.gnss is not None and m.gnss.delay_s == 0.1 and m.gnss.vel_sigma_mps == (0.05, 0.05, 0.05)
    # absent terms stay absent
    assert m.gyro.scale_factor is None and m.gyro.quantization is None and m.accel.bias_instability is None


def test_scalar_or_three_list_per_axis() -> None:
    m = error_model_from_dict({"gyro": {"arw_deg_per_sqrt_h": 0.2}})
    assert m.gyro.arw_deg_per_sqrt_h == (0.2, 0.2, 0.2)
    m = error_model_from_dict({"gyro": {"arw_deg_per_sqrt_h": [0.1, 0.2, 0.3]}})
    assert m.gyro.arw_deg_per_sqrt_h == (0.1, 0.2, 0.3)
    assert m.gyro.arw_rad_per_sqrt_s()[1] == pytest.approx(0.2 * DEG_PER_SQRT_H)


def test_units_alternatives_convert_to_si() -> None:
    m = error_model_from_dict({"accel": {"vrw_ft_per_s_per_sqrt_h": 0.065}})
    assert m.accel.vrw_si()[0] == pytest.approx(0.065 * FT / 60.0, rel=1e-15)
    q = error_model_from_dict({"accel": {"quantization": {"dv_lsb_ft_per_s": 2.0**-27}}}).accel.quantization
    assert q is not None and q.dv_lsb_si() == 2.0**-27 * FT


@pytest.mark.parametrize("src", ["hg1700-ag58", "full"])
def test_save_loads_back_identically(tmp_path, src: str) -> None:
    m = load_error_model(src) if src != "full" else error_model_from_dict(FULL)
    p = tmp_path / "m.toml"
    save_error_model(m, p)
    back = load_error_model(p)
    assert back == m
    assert error_model_to_dict(back) == error_model_to_dict(m)
    # saving again gives the same bytes
    p2 = tmp_path / "m2.toml"
    save_error_model(back, p2)
    assert p2.read_bytes() == p.read_bytes()


def test_full_file_keeps_provenance_and_uncertainty() -> None:
    m = error_model_from_dict(FULL)
    assert m.provenance is not None and m.provenance.settings["window_s"] == 300
    assert m.uncertainty["gyro"]["wave"]["step_sigma_deg_per_h"] == [0.05, 0.06, 0.2]
    assert m.gnss is not None and m.gnss.outages[1].end_s == 1230.5


def test_negative_sigma_names_key_and_rule() -> None:
    msg = _err({"gyro": {"arw_deg_per_sqrt_h": [0.1, -0.1, 0.1]}}, "gyro.arw_deg_per_sqrt_h")
    assert "axis 1" in msg and ">= 0" in msg


def test_step_interval_must_be_positive() -> None:
    wave = {"bias_sigma_deg_per_h": 1, "step_interval_s": 0}
    msg = _err({"gyro": {"wave": wave}}, "gyro.wave.step_interval_s")
    assert "greater than 0" in msg


def test_wrong_axis_count() -> None:
    msg = _err({"accel": {"bias_sigma_mps2": [1, 2]}}, "accel.bias_sigma_mps2")
    assert "3 numbers" in msg and "got 2" in msg


def test_unknown_key_lists_allowed() -> None:
    wave = {"bias_sigma_deg_per_h": 1, "step_interval_s": 1, "dt_s": 3}
    msg = _err({"gyro": {"wave": wave}}, "gyro.wave.dt_s")
    assert "unknown key" in msg and "step_interval_s" in msg
    _err({"gyroscope": {}}, "gyroscope: unknown key")


def test_active_model_needs_its_table() -> None:
    _err({"gyro": {"model": "continuous"}}, "no \\[gyro.continuous\\] table")
    _err({"gyro": {"model": "kalman"}}, "gyro.model.*'wave', 'continuous' or 'none'")


def test_exclusive_alternatives() -> None:
    _err({"accel": {"bias_mps2": 0.001, "bias_sigma_mps2": 0.003}}, "not both")
    _err({"accel": {"vrw_m_per_s_per_sqrt_s": 1e-4, "vrw_ft_per_s_per_sqrt_h": 0.06}}, "not both")


def test_outage_order_and_non_finite() -> None:
    _err({"gnss": {"outages": [{"start_s": 10, "end_s": 5}]}}, "gnss.outages.0.*must be > start_s")
    _err({"gyro": {"arw_deg_per_sqrt_h": math.inf}}, "finite")


def test_uncertainty_must_mirror_given_values() -> None:
    _err({"uncertainty": {"gyro": {"arw_deg_per_sqrt_h": 0.01}}}, "not given in this file")
    gyro = {"arw_deg_per_sqrt_h": 0.1}
    _err({"gyro": gyro, "uncertainty": {"gyro": {"arw_dps": 0.01}}}, "no such value key")
    _err({"gyro": gyro, "uncertainty": {"gyro": {"arw_deg_per_sqrt_h": -1}}}, ">= 0")


def test_load_errors_name_the_file(tmp_path) -> None:
    with pytest.raises(HilnavError, match=r"no such file or built-in profile; built-in: .*hg1700-ag58"):
        load_error_model("hg9999")
    bad = tmp_path / "bad.toml"
    bad.write_text("[gyro\narw = 1\n")
    with pytest.raises(HilnavError, match=r"bad\.toml: invalid TOML"):
        load_error_model(bad)
    neg = tmp_path / "neg.toml"
    neg.write_text('[gyro]\nmodel = "wave"\n[gyro.wave]\nbias_sigma_deg_per_h = 1\nstep_interval_s = -3\n')
    pat = r"neg\.toml: gyro\.wave\.step_interval_s: .*greater than 0 \(got -3\)"
    with pytest.raises(HilnavError, match=pat):
        load_error_model(neg)
