"""The heading initialisation's straight finder (identify.align.first_straight) on noisy GNSS velocity."""

from __future__ import annotations

import math

import numpy as np
import pytest

from identify.align import first_straight
from nav.exceptions import HilnavError

NS = 1_000_000_000


def _off_deg(course_rad: float, want_deg: float) -> float:
    assert -math.pi < course_rad <= math.pi  # wrapped, whatever the standing epochs' courses were
    return abs(math.remainder(math.degrees(course_rad) - want_deg, 360.0))


def _track(course_deg: np.ndarray, speed: float, sigma: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    n = course_deg.size
    t = np.arange(n, dtype=np.int64) * (NS // 10)  # 10 Hz epochs
    c = np.radians(course_deg)
    vel = np.zeros((n, 3))
    vel[:, 0], vel[:, 1] = speed * np.sin(c), speed * np.cos(c)
    vel[:, :2] += np.random.default_rng(seed).normal(0.0, sigma, (n, 2))
    return t, vel


@pytest.mark.parametrize("seed", range(5))
def test_a_straight_with_receiver_velocity_noise_is_found_and_its_course_is_the_mean(seed: int) -> None:
    # 10 s standing, then 10 m/s on a 37 deg course with 0.05 m/s velocity noise per axis
    # (0.3 deg of course noise per epoch: the old peak-to-peak test needed < 0.5 deg over 3 s and failed)
    t, vel = _track(np.full(200, 37.0), 10.0, 0.05, seed)
    vel[:100] = np.random.default_rng(seed + 100).normal(0.0, 0.05, (100, 3))
    k, course = first_straight(t, vel)
    assert 100 <= k <= 140
    assert _off_deg(course, 37.0) < 0.15  # σ/√31 ≈ 0.05 deg


def test_a_steady_turn_or_a_slalom_is_not_a_straight() -> None:
    turn = 2.0 * np.arange(300) / 10.0  # 2 deg/s: 6 deg over the 3 s window
    t, vel = _track(turn, 10.0, 0.0, 0)
    with pytest.raises(HilnavError, match="no motion"):
        first_straight(t, vel)
    slalom = 5.0 * np.sin(2 * np.pi * np.arange(300) / 10.0 / 2.0)  # ±5 deg weave, 2 s period
    t, vel = _track(slalom, 10.0, 0.0, 0)
    with pytest.raises(HilnavError, match="no motion"):
        first_straight(t, vel)


def test_a_turn_then_a_straight_starts_on_the_straight() -> None:
    course = np.concatenate([2.0 * np.arange(100) / 10.0, np.full(100, 20.0)])  # 10 s turn to 20 deg
    t, vel = _track(course, 12.0, 0.05, 3)
    k, c = first_straight(t, vel)
    assert k >= 100 and _off_deg(c, 20.0) < 0.15
