"""nav.earth: radii, gravity, the ENU frame rate ω_L and the ideal-sensor formulas (docs/method.md §6)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nav.constants import DEG, G0, OMEGA_EARTH, R_EARTH
from nav.earth import SPHERE, WGS84, Earth, gyro_rate_b, specific_force_l
from nav.exceptions import HilnavError
from nav.frames import euler_to_dcm


def test_wgs84_radii_known_values():
    rm, rn = WGS84.radii(np.array([0.0, math.pi / 2]))
    assert rn[0] == pytest.approx(6_378_137.0, abs=1e-6)  # a
    assert rm[0] == pytest.approx(6_335_439.327, abs=1e-3)  # a(1 − e²)
    assert rm[1] == pytest.approx(6_399_593.626, abs=1e-3)  # a/√(1 − e²) at the pole
    assert rn[1] == pytest.approx(rm[1], abs=1e-6)
    rm45, rn45 = WGS84.radii(45 * DEG)
    assert rm45 == pytest.approx(6_367_381.816, abs=1e-3)
    assert rn45 == pytest.approx(6_388_838.290, abs=1e-3)


def test_wgs84_normal_gravity_known_values():
    g = WGS84.gravity(np.array([0.0, 45 * DEG, math.pi / 2]), 0.0)
    np.testing.assert_allclose(g, [9.7803253359, 9.8061977695, 9.8321849378], atol=1e-9)
    # free-air gradient at the equator, NIMA TR8350.2: −(2γ_e/a)(1 + f + m) = −3.0877e-6 s⁻²
    # (+3γ_e h/a² = +0.0007e-6 at h = 1 km); the old first-order −2γ/a = −3.067e-6 would fail
    assert (WGS84.gravity(0.0, 1000.0) - g[0]) / 1000.0 == pytest.approx(-3.0870e-6, rel=2e-4)
    # the numba twin used by compiled loops agrees with the vectorised form
    from nav.earth import gravity_scalar, radii_scalar

    for lat, h in ((0.0, 0.0), (0.7, 3000.0), (-1.2, -400.0), (1.5, 12_000.0)):
        assert gravity_scalar(1, 0.0, lat, h) == pytest.approx(float(WGS84.gravity(lat, h)), rel=1e-15)
        rm, rn = WGS84.radii(lat)
        assert radii_scalar(1, 0.0, lat) == pytest.approx((float(rm), float(rn)), rel=1e-15)


def test_sphere_defaults():
    rm, rn = SPHERE.radii(np.array([0.3, -1.2]))
    np.testing.assert_array_equal(rm, R_EARTH)
    np.testing.assert_array_equal(rn, R_EARTH)
    np.testing.assert_array_equal(SPHERE.gravity(np.array([0.1, 1.4]), np.array([0.0, 1e4])), G0)
    assert SPHERE.code == 0 and WGS84.code == 1


def test_omega_l_formula_of_method_md():
    """ω_L = (−V_N/(R+h), U cos φ + V_E/(R+h), U sin φ + V_E tan φ/(R+h))."""
    lat, h, v = 55 * DEG, 1200.0, np.array([40.0, -25.0, 3.0])
    r = R_EARTH + h
    expected = [-v[1] / r, OMEGA_EARTH * math.cos(lat) + v[0] / r,
                OMEGA_EARTH * math.sin(lat) + v[0] * math.tan(lat) / r]
    np.testing.assert_allclose(SPHERE.omega_l(v, lat, h), expected, rtol=1e-15, atol=1e-20)


def test_position_rates():
    lat, h, v = -30 * DEG, 500.0, np.array([10.0, 20.0, -1.0])
    rates = SPHERE.position_rates(v, lat, h)
    np.testing.assert_allclose(rates, [20.0 / (R_EARTH + h), 10.0 / ((R_EARTH + h) * math.cos(lat)), -1.0])


def test_specific_force_components_of_method_md():
    """f_E, f_N, f_Up rebuilt from the glyphs in §1.4, with Ω the absolute rates of L."""
    lat, h = 40 * DEG, 300.0
    v = np.array([50.0, 30.0, 4.0])
    a = np.array([0.3, -0.2, 0.1])
    om = SPHERE.omega_l(v, lat, h)
    u = OMEGA_EARTH
    fe = a[0] + (u * math.cos(lat) + om[1]) * v[2] - (u * math.sin(lat) + om[2]) * v[1]
    fn = a[1] + (u * math.sin(lat) + om[2]) * v[0] - om[0] * v[2]
    fu = a[2] + om[0] * v[1] - (u * math.cos(lat) + om[1]) * v[0] + G0
    np.testing.assert_allclose(specific_force_l(SPHERE, a, v, lat, h), [fe, fn, fu], rtol=1e-13)


def test_static_sensor_outputs():
    """At rest, level, heading 0: gyros read (0, U cos φ, U sin φ) and accelerometers (0, 0, g)."""
    lat = 55 * DEG
    c = euler_to_dcm(0.0, 0.0, 0.0)
    w = gyro_rate_b(c, np.zeros(3), SPHERE.omega_l(np.zeros(3), lat, 0.0))
    np.testing.assert_allclose(w, [0.0, OMEGA_EARTH * math.cos(lat), OMEGA_EARTH * math.sin(lat)], atol=1e-20)
    f = specific_force_l(SPHERE, np.zeros(3), np.zeros(3), lat, 0.0)
    np.testing.assert_allclose(f, [0.0, 0.0, G0])
    # heading 90°: north-pointing Earth rate appears on the (now north-pointing) right wing axis, negated
    c90 = euler_to_dcm(90 * DEG, 0.0, 0.0)
    w90 = gyro_rate_b(c90, np.zeros(3), SPHERE.omega_l(np.zeros(3), lat, 0.0))
    np.testing.assert_allclose(w90, [-OMEGA_EARTH * math.cos(lat), 0.0, OMEGA_EARTH * math.sin(lat)],
                               atol=1e-20)


def test_vectorised_shapes():
    lat = np.linspace(-1, 1, 7)
    v = np.ones((7, 3))
    assert SPHERE.omega_l(v, lat, 0.0).shape == (7, 3)
    assert WGS84.omega_l(v, lat, np.zeros(7)).shape == (7, 3)
    assert specific_force_l(WGS84, v, v, lat, 0.0).shape == (7, 3)


@pytest.mark.parametrize("kw", [dict(kind="ellipsoid"), dict(radius_m=0.0), dict(g_mps2=-1.0),
                                dict(rate_radps=-1e-5)])
def test_bad_earth_parameters(kw):
    with pytest.raises(HilnavError):
        Earth(**kw)
