"""nav.fast_atan.atan2_fast against math.atan2 / numpy.arctan2 (the oracle)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from nav.fast_atan import atan2_fast


@njit(cache=True)
def _many(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    out = np.empty(len(y))
    for i in range(len(y)):
        out[i] = atan2_fast(y[i], x[i])
    return out


def test_matches_libm_to_an_ulp_of_pi_over_16_decades() -> None:
    rng = np.random.default_rng(7)
    n = 400_000
    y = rng.standard_normal(n) * 10.0 ** rng.uniform(-8, 8, n)
    x = rng.standard_normal(n) * 10.0 ** rng.uniform(-8, 8, n)
    got, ref = _many(y, x), np.arctan2(y, x)
    assert np.abs(got - ref).max() <= np.spacing(np.pi)
    small = np.abs(ref) < 1e-3  # small angles: relative accuracy, not just absolute
    assert small.sum() > 1000
    assert np.max(np.abs(got[small] - ref[small]) / np.abs(ref[small])) < 4e-16


def test_every_branch_boundary_and_axis() -> None:
    # the reduction switches at |y/x| = 0.66 and tan(3π/8): probe just around them
    r = np.array([0.66, 2.41421356237309504880, 1.0])
    ratios = np.concatenate([r * (1 + e) for e in (-1e-15, 0.0, 1e-15)])
    for s_y in (1.0, -1.0):
        for s_x in (1.0, -1.0):
            got = _many(s_y * ratios, s_x * np.ones_like(ratios))
            ref = np.arctan2(s_y * ratios, s_x * np.ones_like(ratios))
            assert np.abs(got - ref).max() <= np.spacing(np.pi)
    for y, x in [(0.0, 0.0), (-0.0, 0.0), (0.0, -0.0), (-0.0, -0.0), (0.0, -1.0), (-0.0, -1.0),
                 (1.0, 0.0), (-1.0, 0.0), (1e-300, 1.0), (1.0, -1e-300), (-5.0, -5.0)]:
        got, ref = atan2_fast(y, x), math.atan2(y, x)
        assert got == ref and math.copysign(1.0, got) == math.copysign(1.0, ref), (y, x)
