"""nav.frames: the seed's conventions and round trips between attitude representations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nav.constants import DEG
from nav.frames import (
    attitude_error,
    dcm_to_euler,
    dcm_to_quat,
    dcm_to_rotvec,
    euler_to_dcm,
    orthogonality_error,
    orthonormalize,
    quat_conj,
    quat_mul,
    quat_to_dcm,
    quat_to_rotvec,
    rotvec_to_dcm,
    rotvec_to_quat,
    skew,
)

E, N, U = np.eye(3)
RIGHT, FWD, BODY_UP = np.eye(3)
rng = np.random.default_rng(np.random.SeedSequence(20261214).spawn(1)[0])


def _random_rotvecs(n: int, max_angle: float = math.pi) -> np.ndarray:
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis * rng.uniform(0.0, max_angle, size=(n, 1))


# ---- sign conventions (docs/method.md §1) -------------------------------------------------------------


def test_heading_90_points_forward_east():
    c = euler_to_dcm(90 * DEG, 0.0, 0.0)
    np.testing.assert_allclose(c @ FWD, E, atol=1e-15)
    np.testing.assert_allclose(c @ RIGHT, -N, atol=1e-15)  # right wing points South
    np.testing.assert_allclose(c @ BODY_UP, U, atol=1e-15)


def test_heading_is_clockwise_from_north():
    c = euler_to_dcm(45 * DEG, 0.0, 0.0)
    fwd = c @ FWD
    assert fwd[0] > 0 and fwd[1] > 0  # north-east
    np.testing.assert_allclose(fwd, [math.sqrt(0.5), math.sqrt(0.5), 0.0], atol=1e-15)


def test_pitch_up_raises_the_nose():
    c = euler_to_dcm(0.0, 10 * DEG, 0.0)
    np.testing.assert_allclose(c @ FWD, [0.0, math.cos(10 * DEG), math.sin(10 * DEG)], atol=1e-15)


def test_roll_right_lowers_the_right_wing():
    c = euler_to_dcm(0.0, 0.0, 10 * DEG)
    wing = c @ RIGHT
    assert wing[2] < 0
    np.testing.assert_allclose(wing, [math.cos(10 * DEG), 0.0, -math.sin(10 * DEG)], atol=1e-15)


def test_euler_inverse_formulas_of_method_md():
    psi, theta, gamma = 123 * DEG, -20 * DEG, 35 * DEG
    c = euler_to_dcm(psi, theta, gamma)
    assert math.atan2(c[0, 1], c[1, 1]) == pytest.approx(psi)
    assert math.asin(c[2, 1]) == pytest.approx(theta)
    assert math.atan2(-c[2, 0], c[2, 2]) == pytest.approx(gamma)


# ---- round trips -------------------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(
    psi=st.floats(0.0, 2 * math.pi, exclude_max=True),
    theta=st.floats(-89.0 * DEG, 89.0 * DEG),
    gamma=st.floats(-math.pi, math.pi, exclude_min=True),
)
def test_euler_dcm_round_trip(psi, theta, gamma):
    c = euler_to_dcm(psi, theta, gamma)
    assert orthogonality_error(c) < 1e-14
    assert np.linalg.det(c) == pytest.approx(1.0, abs=1e-14)
    back = dcm_to_euler(c)
    np.testing.assert_allclose(euler_to_dcm(*back), c, atol=1e-13)
    assert abs(math.remainder(back[0] - psi, 2 * math.pi)) < 1e-9
    assert back[1] == pytest.approx(theta, abs=1e-9)
    assert abs(math.remainder(back[2] - gamma, 2 * math.pi)) < 1e-9


@pytest.mark.parametrize("theta", [90 * DEG, -90 * DEG, 90 * DEG - 1e-9])
def test_euler_near_gimbal_lock_reproduces_the_dcm(theta):
    """At pitch ±90° heading and roll are not separable; the DCM must still round-trip."""
    c = euler_to_dcm(30 * DEG, theta, 20 * DEG)
    back = dcm_to_euler(c)
    assert back[1] == pytest.approx(theta, abs=1e-7)
    np.testing.assert_allclose(euler_to_dcm(*back), c, atol=1e-7)


def test_quaternion_dcm_round_trip_all_branches():
    phi = np.concatenate([_random_rotvecs(2000), np.diag([math.pi] * 3), np.diag([math.pi - 1e-9] * 3)])
    c = rotvec_to_dcm(phi)
    q = dcm_to_quat(c)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(quat_to_dcm(q), c, atol=1e-14)
    # the same rotation as the quaternion built directly (q and −q are one rotation)
    np.testing.assert_allclose(np.abs(np.sum(rotvec_to_quat(phi) * q, axis=1)), 1.0, atol=1e-12)


def test_rotvec_round_trip_small_and_large():
    phi = np.concatenate([
        _random_rotvecs(1000, math.pi - 1e-6),
        _random_rotvecs(100, 1e-9),  # ≈ 0: series branches
        _random_rotvecs(100, 1e-4) * 1.0,
        np.zeros((1, 3)),
    ])
    np.testing.assert_allclose(quat_to_rotvec(rotvec_to_quat(phi)), phi, atol=1e-12)
    np.testing.assert_allclose(dcm_to_rotvec(rotvec_to_dcm(phi)), phi, atol=1e-9)


def test_rotvec_near_pi_keeps_the_axis():
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    for angle in (math.pi - 1e-7, math.pi):
        back = dcm_to_rotvec(rotvec_to_dcm(angle * axis))
        assert np.linalg.norm(back) == pytest.approx(angle, abs=1e-7)
        assert abs(abs(back @ axis) / np.linalg.norm(back) - 1.0) < 1e-12  # ±axis: same rotation at π


def test_rotvec_to_dcm_matches_series_near_zero():
    phi = np.array([3e-5, -2e-5, 1e-5])
    k = skew(phi)
    expected = np.eye(3) + k + k @ k / 2 + k @ k @ k / 6
    np.testing.assert_allclose(rotvec_to_dcm(phi), expected, atol=1e-18)


def test_quaternion_product_composes_rotations():
    a, b = _random_rotvecs(50), _random_rotvecs(50)
    qa, qb = rotvec_to_quat(a), rotvec_to_quat(b)
    np.testing.assert_allclose(quat_to_dcm(quat_mul(qa, qb)), rotvec_to_dcm(a) @ rotvec_to_dcm(b), atol=1e-13)
    ident = quat_mul(qa, quat_conj(qa))
    np.testing.assert_allclose(ident, np.tile([1.0, 0, 0, 0], (50, 1)), atol=1e-15)


def test_quaternion_rotates_vectors_like_its_dcm():
    q = rotvec_to_quat(np.array([0.3, -1.1, 0.7]))
    v = np.array([0.2, 0.5, -0.9])
    qv = quat_mul(quat_mul(q, np.r_[0.0, v]), quat_conj(q))
    np.testing.assert_allclose(qv[1:], quat_to_dcm(q) @ v, atol=1e-15)
    assert abs(qv[0]) < 1e-15


def test_skew_is_the_cross_product():
    a, b = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", skew(a), b), np.cross(a, b), atol=1e-15)
    np.testing.assert_array_equal(skew(a), -np.swapaxes(skew(a), -1, -2))
    np.testing.assert_array_equal(skew([1.0, 2.0, 3.0]), [[0, -3, 2], [3, 0, -1], [-2, 1, 0]])


def test_orthonormalize_finds_the_nearest_rotation():
    c = rotvec_to_dcm(np.array([0.4, 0.2, -0.3]))
    noisy = c + 1e-6 * rng.normal(size=(3, 3))
    r = orthonormalize(noisy)
    assert orthogonality_error(r) < 1e-14
    assert np.abs(r - c).max() < 3e-6
    # the nearest one: no other rotation nearby is closer in the Frobenius norm
    for _ in range(20):
        other = r @ rotvec_to_dcm(1e-7 * rng.normal(size=3))
        assert np.linalg.norm(noisy - other) >= np.linalg.norm(noisy - r) - 1e-15
    with pytest.raises(ValueError, match="reflection"):
        orthonormalize(np.diag([1.0, 1.0, -1.0]))


def test_attitude_error_sign_is_the_seeds():
    """Ĉ = (I − [Φ×]) C: a small Φ about Up gives back +Φ."""
    c = euler_to_dcm(10 * DEG, 5 * DEG, -3 * DEG)
    phi = np.array([1e-6, -2e-6, 3e-6])
    c_est = rotvec_to_dcm(-phi) @ c
    np.testing.assert_allclose(attitude_error(c_est, c), phi, atol=1e-15)
