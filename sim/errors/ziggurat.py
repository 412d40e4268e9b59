"""Compiled standard normals, bit-identical to ``numpy.random.Generator(SFC64(...)).standard_normal``.

The bit generator is SFC64 (state: four uint64 words a, b, c, counter, exactly numpy's
``SFC64.state["state"]["state"]``); the transform is numpy's 256-layer ziggurat with numpy's own
tables (the copy numba ships in ``numba.np.random._constants``, which reproduces numpy's
``Generator`` bit for bit). So numpy is the test oracle, while the compiled loop keeps the state
in registers and applies the sign without a branch: ≈ 2.5 ns per draw on the 2-core VM against
≈ 14 ns for numpy's ``standard_normal`` (PCG64 or SFC64, float64; ≈ 12 ns for float32).
Kernels that fuse the draws with their own arithmetic call :func:`fill` on a small block
buffer; the state array is advanced in place, so consecutive calls continue one sequence.
"""

from __future__ import annotations

import math

import numpy as np
from numba import float64, int64, njit, uint64
from numba.np.random._constants import (
    fi_double,
    ki_double,
    wi_double,
    ziggurat_nor_inv_r,
    ziggurat_nor_r,
)

_KI = np.ascontiguousarray(ki_double, dtype=np.int64)  # all < 2^52: exact as int64
_WI = np.ascontiguousarray(wi_double, dtype=np.float64)
_FI = np.ascontiguousarray(fi_double, dtype=np.float64)
_R = float(ziggurat_nor_r)
_INV_R = float(ziggurat_nor_inv_r)


@njit(inline="always")
def _next(s: np.ndarray) -> np.uint64:
    tmp = s[0] + s[1] + s[3]
    s[3] += uint64(1)
    s[0] = s[1] ^ (s[1] >> uint64(11))
    s[1] = s[2] + (s[2] << uint64(3))
    s[2] = ((s[2] << uint64(24)) | (s[2] >> uint64(40))) + tmp
    return tmp


@njit(inline="always")
def _next_double(s: np.ndarray) -> float:
    return float64(_next(s) >> uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True, nogil=True)
def _slow(s: np.ndarray, idx: int, rabs: int, x: float) -> float:
    """The rare branches of numpy's ``random_standard_normal`` after a fast-path miss (≈ 0.7 %)."""
    while True:
        if idx == 0:  # the tail beyond r
            while True:
                xx = -_INV_R * math.log1p(-_next_double(s))
                yy = -math.log1p(-_next_double(s))
                if yy + yy > xx * xx:
                    return -(_R + xx) if (rabs >> 8) & 1 else _R + xx
        elif (_FI[idx - 1] - _FI[idx]) * _next_double(s) + _FI[idx] < math.exp(-0.5 * x * x):
            return x
        r = _next(s)
        idx = int64(r & uint64(0xFF))
        r >>= uint64(8)
        rabs = int64((r >> uint64(1)) & uint64(0x000FFFFFFFFFFFFF))
        x = float64(rabs) * _WI[idx]
        if r & uint64(1):
            x = -x
        if rabs < _KI[idx]:
            return x


@njit(cache=True, nogil=True)
def fill(s: np.ndarray, out: np.ndarray, m: int) -> None:
    """out[:m] ← the next m standard normals of the SFC64 state s (uint64[4], advanced in place)."""
    ki, wi = _KI, _WI
    a0, a1, a2, a3 = s[0], s[1], s[2], s[3]
    for i in range(m):
        tmp = a0 + a1 + a3
        a3 += uint64(1)
        a0 = a1 ^ (a1 >> uint64(11))
        a1 = a2 + (a2 << uint64(3))
        a2 = ((a2 << uint64(24)) | (a2 >> uint64(40))) + tmp
        idx = int64(tmp & uint64(0xFF))
        r = tmp >> uint64(8)
        rabs = int64((r >> uint64(1)) & uint64(0x000FFFFFFFFFFFFF))
        # the sign as a factor ±1.0 (exact), not a branch: half of all branches on it mispredict
        x = float64(rabs) * wi[idx] * (1.0 - 2.0 * float64(r & uint64(1)))
        if rabs >= ki[idx]:
            s[0], s[1], s[2], s[3] = a0, a1, a2, a3
            x = _slow(s, idx, rabs, x)
            a0, a1, a2, a3 = s[0], s[1], s[2], s[3]
        out[i] = x
    s[0], s[1], s[2], s[3] = a0, a1, a2, a3


@njit(cache=True, nogil=True)
def uniform(s: np.ndarray) -> float:
    """One uniform double in [0, 1) — numpy's ``Generator.random()`` on SFC64."""
    return _next_double(s)
