"""atan2 for the compiled hot loops: Cephes' rational approximation with one division.

``math.atan2`` (libm) measured 24.6 ns per call inside a numba loop here; the 6-DOF derivative
needs two per evaluation (α and β), eight per RK4 step — ~20 % of a 400 Hz flight step. This
one reduces (|y|, |x|) to t ∈ [−0.414, 0.66] with a single division (atan t = base − atan of the
complement, Cephes atan.c: base 0, π/4 or π/2), evaluates Cephes' degree-4/5 rational
approximation in t² (relative error ~1e-16 on the reduced range), and restores the quadrant.
Tests bound it against ``math.atan2`` to a few ulp of π, including the axes, ±0 and ∞-free
extremes; atan2(±0, +0) = ±0 and atan2(±0, −0 or x < 0) = ±π as in C99.
"""

from __future__ import annotations

import math

from numba import njit

_P0, _P1, _P2, _P3, _P4 = (
    -8.750608600031904122785e-1,
    -1.615753718733365076637e1,
    -7.500855792314704667340e1,
    -1.228866684490136173410e2,
    -6.485021904942025371773e1,
)
_Q0, _Q1, _Q2, _Q3, _Q4 = (
    2.485846490142306297962e1,
    1.650270098316988542046e2,
    4.328810604912902668951e2,
    4.853903996359136964868e2,
    1.945506571482613964425e2,
)
_T3P8 = 2.41421356237309504880  # tan(3π/8)
_MOREBITS = 6.123233995736765886130e-17  # π/2 − fl(π/2)


@njit(cache=True, inline="always")
def atan2_fast(y: float, x: float) -> float:
    """atan2(y, x) in rad, (−π, π], to a few ulp of math.atan2 (finite inputs)."""
    a, b = abs(y), abs(x)
    if a > _T3P8 * b:  # steep: atan(a/b) = π/2 − atan(b/a)
        t, base, extra = -b / a, 0.5 * math.pi, _MOREBITS
    elif a <= 0.66 * b:
        if b == 0.0:  # both zero
            base = math.pi if math.copysign(1.0, x) < 0.0 else 0.0
            return math.copysign(base, y)
        t, base, extra = a / b, 0.0, 0.0
    else:  # atan(a/b) = π/4 + atan((a − b)/(a + b))
        t, base, extra = (a - b) / (a + b), 0.25 * math.pi, 0.5 * _MOREBITS
    z = t * t
    p = (((_P0 * z + _P1) * z + _P2) * z + _P3) * z + _P4
    q = ((((z + _Q0) * z + _Q1) * z + _Q2) * z + _Q3) * z + _Q4
    r = base + (t * (z * p / q) + t + extra)
    if math.copysign(1.0, x) < 0.0:
        r = math.pi - r
    return math.copysign(r, y)
