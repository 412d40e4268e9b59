"""Free strapdown INS in the local-level ENU frame, driven by IMU increments.

Inputs per IMU interval k (from t_{k-1} to t_k, both in body axes B = X right wing, Y fwd, Z up):
Δθ_k = ∫ω_B dt (rad) and Δv_k = ∫f_B dt (m/s), the plain (non-rotated) integrals an IMU outputs.

Algorithms (``algorithm=``):

- ``"first-order"``: φ = Δθ; Δv rotated with the attitude at the start of the interval, no
  rotation or sculling compensation; frame rate ω_L, gravity and Coriolis at the start of the
  interval; Euler position update. The missing rotation compensation ½Δθ×Δv costs O(dt²) per
  step; coning drift ∝ dt².
- ``"two-sample"`` (Savage 1998, Parts 1–2, with the previous interval as the second sample,
  so the update runs at the IMU rate): coning φ = Δθ + (1/12) Δθ_{k−1}×Δθ_k; rotation + sculling
  Δv' = Δv + Δv_rot + (1/12)(Δθ_{k−1}×Δv_k + Δv_{k−1}×Δθ_k), Δv_rot = ½φ×Δv + (1/6)φ×(φ×Δv)
  (Savage's closed form (1−cos φ)/φ², (1 − sin φ/φ)/φ² for the two coefficients); the
  specific-force increment is taken into L through C_B^L(t_{k−1}) and the half
  navigation-frame rotation (I − ½[ζ×]),
  ζ = ω_L·dt; ω_L, gravity and Coriolis at the interval mid-point, extrapolated from the previous
  step's change; trapezoidal position update at the mid-point latitude/height.
  Coning drift ∝ dt⁴ (classical coning), sculling rectification error ∝ dt⁴. The first
  interval of a run has no predecessor and runs without the coning/sculling cross terms
  (unless ``InsState.memory`` from a previous run is given).

Attitude is propagated as the quaternion q_B^L (normalised each step) or as C_B^L
(``attitude="dcm"``, re-orthonormalised each step):
C_B^L(k) = exp(−[ζ×]) · C_B^L(k−1) · exp([φ×]).

Earth: ``nav.earth.Earth`` (WGS-84 radii and normal gravity by default; the sphere on request).
The mechanisation is latitude/longitude based: it is undefined at the poles, and a run whose
latitude reaches ±90° stops with a HilnavError naming the sample.

The per-step update :func:`ins_step` is a reusable numba function on a flat state vector
(layout below), so that an aided INS can apply feedback between steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from nav.constants import NS_PER_S
from nav.earth import WGS84, Earth, gravity_scalar, radii_scalar
from nav.exceptions import HilnavError
from nav.frames import dcm_to_quat, orthogonality_error, quat_to_dcm

# ---- state-vector layout (float64) -----------------------------------------------------------
LAT, LON, HGT = 0, 1, 2  #: rad, rad, m
VEL = 3  #: 3..5  v_E, v_N, v_U in m/s
QUAT = 6  #: 6..9  q_B^L scalar first (attitude="quaternion")
DCM = 10  #: 10..18 C_B^L row-major (attitude="dcm"; refreshed from q at outputs otherwise)
DTH_PREV = 19  #: 19..21 previous Δθ, rad
DV_PREV = 22  #: 22..24 previous Δv, m/s
DVEL_PREV = 25  #: 25..27 previous step's change of v_ENU, m/s
DLAT_PREV = 28  #: previous step's change of latitude, rad
DHGT_PREV = 29  #: previous step's change of height, m
HAS_PREV = 30  #: 1.0 once a previous interval exists
STATE_SIZE = 31

ALGORITHMS = {"first-order": 0, "two-sample": 1}
ATTITUDES = {"quaternion": 0, "dcm": 1}

_HALF_PI = 0.5 * math.pi
#: a free solution beyond these has diverged (e.g. the free vertical channel, unstable with
#: height-dependent WGS-84 gravity: e-folding time √(a/2g) ≈ 570 s); the run stops with an error
MAX_ABS_HEIGHT_M = 1.0e6
MAX_SPEED_MPS = 2.0e4


@njit(cache=True, inline="always")
def _rodrigues(x: float, y: float, z: float) -> tuple[float, float]:
    """Coefficients (sin a / a, (1 − cos a)/a²) of exp([φ×]) = I + s1[φ×] + s2[φ×]²."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-6:
        return (1.0 - a2 / 6.0 * (1.0 - a2 / 20.0 * (1.0 - a2 / 42.0)),
                0.5 - a2 / 24.0 * (1.0 - a2 / 30.0 * (1.0 - a2 / 56.0)))
    a = math.sqrt(a2)
    return math.sin(a) / a, (1.0 - math.cos(a)) / a2


@njit(cache=True, inline="always")
def _rotation_coefficients(x: float, y: float, z: float) -> tuple[float, float]:
    """((1 − cos a)/a², (1 − sin a / a)/a²): Δv_rot = c1 φ×Δv + c2 φ×(φ×Δv) (Savage 1998, Part 2)."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-4:
        return (0.5 - a2 / 24.0 * (1.0 - a2 / 30.0 * (1.0 - a2 / 56.0)),
                (1.0 - a2 / 20.0 * (1.0 - a2 / 42.0 * (1.0 - a2 / 72.0))) / 6.0)
    a = math.sqrt(a2)
    return (1.0 - math.cos(a)) / a2, (1.0 - math.sin(a) / a) / a2


@njit(cache=True, inline="always")
def _half_angle(x: float, y: float, z: float) -> tuple[float, float]:
    """(cos(a/2), sin(a/2)/a) of the rotation vector φ = (x, y, z): q = (c, k·φ)."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-6:
        return (1.0 - a2 / 8.0 * (1.0 - a2 / 48.0 * (1.0 - a2 / 120.0)),
                0.5 * (1.0 - a2 / 24.0 * (1.0 - a2 / 80.0 * (1.0 - a2 / 168.0))))
    a = math.sqrt(a2)
    return math.cos(0.5 * a), math.sin(0.5 * a) / a


@njit(cache=True)
def ins_step(
    s: np.ndarray,
    dthx: float, dthy: float, dthz: float,
    dvx: float, dvy: float, dvz: float,
    dt: float, code: int, radius: float, g: float, rate: float, algorithm: int, attitude: int,
) -> None:
    """Advance the state vector ``s`` (layout in the module) by one IMU interval, in place.

    Δθ (rad) and Δv (m/s) in body axes; dt in s; Earth (code 0 sphere / 1 WGS-84, radius m,
    g m/s², rate rad/s); algorithm 0 first-order / 1 two-sample; attitude 0 quaternion / 1 DCM.
    """
    lat, lon, h = s[LAT], s[LON], s[HGT]
    ve, vn, vu = s[VEL], s[VEL + 1], s[VEL + 2]
    two = algorithm == 1
    # -- navigation quantities: at the mid-point (extrapolated) or at the start ----------------
    if two:
        lat_m = lat + 0.5 * s[DLAT_PREV]
        h_m = h + 0.5 * s[DHGT_PREV]
        ve_m = ve + 0.5 * s[DVEL_PREV]
        vn_m = vn + 0.5 * s[DVEL_PREV + 1]
        vu_m = vu + 0.5 * s[DVEL_PREV + 2]
    else:
        lat_m, h_m, ve_m, vn_m, vu_m = lat, h, ve, vn, vu
    rm, rn = radii_scalar(code, radius, lat_m)
    slat, clat = math.sin(lat_m), math.cos(lat_m)
    wie_n, wie_u = rate * clat, rate * slat
    wel_e = -vn_m / (rm + h_m)
    wel_n = ve_m / (rn + h_m)
    wel_u = wel_n * slat / clat
    # ζ = ω_L dt, rotation of L over the interval
    ze, zn, zu = wel_e * dt, (wie_n + wel_n) * dt, (wie_u + wel_u) * dt
    # -- body increments: coning and sculling/rotation compensation ---------------------------
    if two and s[HAS_PREV] > 0.0:
        px, py, pz = s[DTH_PREV], s[DTH_PREV + 1], s[DTH_PREV + 2]
        ux, uy, uz = s[DV_PREV], s[DV_PREV + 1], s[DV_PREV + 2]
        phx = dthx + (py * dthz - pz * dthy) / 12.0
        phy = dthy + (pz * dthx - px * dthz) / 12.0
        phz = dthz + (px * dthy - py * dthx) / 12.0
        scx = (py * dvz - pz * dvy + uy * dthz - uz * dthy) / 12.0
        scy = (pz * dvx - px * dvz + uz * dthx - ux * dthz) / 12.0
        scz = (px * dvy - py * dvx + ux * dthy - uy * dthx) / 12.0
    else:
        phx, phy, phz = dthx, dthy, dthz
        scx = scy = scz = 0.0
    if two:  # rotation compensation (Savage: exact for a constant rate) + sculling
        r1, r2 = _rotation_coefficients(phx, phy, phz)
        cx_ = phy * dvz - phz * dvy
        cy_ = phz * dvx - phx * dvz
        cz_ = phx * dvy - phy * dvx
        bx = dvx + r1 * cx_ + r2 * (phy * cz_ - phz * cy_) + scx
        by = dvy + r1 * cy_ + r2 * (phz * cx_ - phx * cz_) + scy
        bz = dvz + r1 * cz_ + r2 * (phx * cy_ - phy * cx_) + scz
    else:
        bx, by, bz = dvx, dvy, dvz
    # -- Δv_B into L(k−1) with the attitude at the start of the interval ----------------------
    if attitude == 0:
        qw, qx, qy, qz = s[QUAT], s[QUAT + 1], s[QUAT + 2], s[QUAT + 3]
        tx = 2.0 * (qy * bz - qz * by)
        ty = 2.0 * (qz * bx - qx * bz)
        tz = 2.0 * (qx * by - qy * bx)
        le = bx + qw * tx + (qy * tz - qz * ty)
        ln = by + qw * ty + (qz * tx - qx * tz)
        lu = bz + qw * tz + (qx * ty - qy * tx)
    else:
        le = s[DCM] * bx + s[DCM + 1] * by + s[DCM + 2] * bz
        ln = s[DCM + 3] * bx + s[DCM + 4] * by + s[DCM + 5] * bz
        lu = s[DCM + 6] * bx + s[DCM + 7] * by + s[DCM + 8] * bz
    if two:  # half of the L-frame rotation: (I − ½[ζ×])
        le, ln, lu = (le - 0.5 * (zn * lu - zu * ln),
                      ln - 0.5 * (zu * le - ze * lu),
                      lu - 0.5 * (ze * ln - zn * le))
    # -- gravity and Coriolis: g_L − (2Ω_ie + ω_EL) × v ---------------------------------------
    cx, cy, cz = wel_e, 2.0 * wie_n + wel_n, 2.0 * wie_u + wel_u
    gm = gravity_scalar(code, g, lat_m, h_m)
    ae = -(cy * vu_m - cz * vn_m)
    an = -(cz * ve_m - cx * vu_m)
    au = -(cx * vn_m - cy * ve_m) - gm
    dve, dvn, dvu = le + ae * dt, ln + an * dt, lu + au * dt
    ve1, vn1, vu1 = ve + dve, vn + dvn, vu + dvu
    # -- position ------------------------------------------------------------------------------
    if two:
        vae, van, vau = 0.5 * (ve + ve1), 0.5 * (vn + vn1), 0.5 * (vu + vu1)
        hm2 = h + 0.5 * vau * dt
        rm2, _ = radii_scalar(code, radius, lat_m)
        dlat = van * dt / (rm2 + hm2)
        latm2 = lat + 0.5 * dlat
        rm2, rn2 = radii_scalar(code, radius, latm2)
        dlat = van * dt / (rm2 + hm2)
        latm2 = lat + 0.5 * dlat
        dlon = vae * dt / ((rn2 + hm2) * math.cos(latm2))
        dh = vau * dt
    else:
        dlat = vn * dt / (rm + h)
        dlon = ve * dt / ((rn + h) * clat)
        dh = vu * dt
    lon1 = lon + dlon
    if lon1 > math.pi:
        lon1 -= 2.0 * math.pi
    elif lon1 <= -math.pi:
        lon1 += 2.0 * math.pi
    # -- attitude: C(k) = exp(−[ζ×]) C(k−1) exp([φ×]) ------------------------------------------
    if attitude == 0:
        c, k = _half_angle(phx, phy, phz)
        rw, rx, ry, rz = c, k * phx, k * phy, k * phz
        # q ⊗ r
        aw = qw * rw - qx * rx - qy * ry - qz * rz
        ax = qw * rx + qx * rw + qy * rz - qz * ry
        ay = qw * ry - qx * rz + qy * rw + qz * rx
        az = qw * rz + qx * ry - qy * rx + qz * rw
        c, k = _half_angle(ze, zn, zu)
        lw, lx, ly, lz = c, -k * ze, -k * zn, -k * zu
        # l ⊗ a
        nw = lw * aw - lx * ax - ly * ay - lz * az
        nx = lw * ax + lx * aw + ly * az - lz * ay
        ny = lw * ay - lx * az + ly * aw + lz * ax
        nz = lw * az + lx * ay - ly * ax + lz * aw
        inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        s[QUAT], s[QUAT + 1], s[QUAT + 2], s[QUAT + 3] = nw * inv, nx * inv, ny * inv, nz * inv
    else:
        _dcm_update(s, phx, phy, phz, ze, zn, zu)
    # -- store ---------------------------------------------------------------------------------
    s[LAT], s[LON], s[HGT] = lat + dlat, lon1, h + dh
    s[VEL], s[VEL + 1], s[VEL + 2] = ve1, vn1, vu1
    s[DTH_PREV], s[DTH_PREV + 1], s[DTH_PREV + 2] = dthx, dthy, dthz
    s[DV_PREV], s[DV_PREV + 1], s[DV_PREV + 2] = dvx, dvy, dvz
    s[DVEL_PREV], s[DVEL_PREV + 1], s[DVEL_PREV + 2] = dve, dvn, dvu
    s[DLAT_PREV], s[DHGT_PREV] = dlat, dh
    s[HAS_PREV] = 1.0


@njit(cache=True, inline="always")
def _dcm_update(s: np.ndarray, phx: float, phy: float, phz: float, ze: float, zn: float, zu: float) -> None:
    """C ← exp(−[ζ×]) C exp([φ×]), then one step of C ← C − ½C(CᵀC − I)."""
    s1, s2 = _rodrigues(phx, phy, phz)
    xx, yy, zz = phx * phx, phy * phy, phz * phz
    xy, xz, yz = phx * phy, phx * phz, phy * phz
    # E = exp([φ×])
    e00, e01, e02 = 1.0 - s2 * (yy + zz), -s1 * phz + s2 * xy, s1 * phy + s2 * xz
    e10, e11, e12 = s1 * phz + s2 * xy, 1.0 - s2 * (xx + zz), -s1 * phx + s2 * yz
    e20, e21, e22 = -s1 * phy + s2 * xz, s1 * phx + s2 * yz, 1.0 - s2 * (xx + yy)
    t1, t2 = _rodrigues(ze, zn, zu)
    t1 = -t1  # exp(−[ζ×])
    xx, yy, zz = ze * ze, zn * zn, zu * zu
    xy, xz, yz = ze * zn, ze * zu, zn * zu
    l00, l01, l02 = 1.0 - t2 * (yy + zz), -t1 * zu + t2 * xy, t1 * zn + t2 * xz
    l10, l11, l12 = t1 * zu + t2 * xy, 1.0 - t2 * (xx + zz), -t1 * ze + t2 * yz
    l20, l21, l22 = -t1 * zn + t2 * xz, t1 * ze + t2 * yz, 1.0 - t2 * (xx + yy)
    c00, c01, c02 = s[DCM], s[DCM + 1], s[DCM + 2]
    c10, c11, c12 = s[DCM + 3], s[DCM + 4], s[DCM + 5]
    c20, c21, c22 = s[DCM + 6], s[DCM + 7], s[DCM + 8]
    # A = C E
    a00, a01, a02 = (c00 * e00 + c01 * e10 + c02 * e20, c00 * e01 + c01 * e11 + c02 * e21,
                     c00 * e02 + c01 * e12 + c02 * e22)
    a10, a11, a12 = (c10 * e00 + c11 * e10 + c12 * e20, c10 * e01 + c11 * e11 + c12 * e21,
                     c10 * e02 + c11 * e12 + c12 * e22)
    a20, a21, a22 = (c20 * e00 + c21 * e10 + c22 * e20, c20 * e01 + c21 * e11 + c22 * e21,
                     c20 * e02 + c21 * e12 + c22 * e22)
    # B = L A
    b00, b01, b02 = (l00 * a00 + l01 * a10 + l02 * a20, l00 * a01 + l01 * a11 + l02 * a21,
                     l00 * a02 + l01 * a12 + l02 * a22)
    b10, b11, b12 = (l10 * a00 + l11 * a10 + l12 * a20, l10 * a01 + l11 * a11 + l12 * a21,
                     l10 * a02 + l11 * a12 + l12 * a22)
    b20, b21, b22 = (l20 * a00 + l21 * a10 + l22 * a20, l20 * a01 + l21 * a11 + l22 * a21,
                     l20 * a02 + l21 * a12 + l22 * a22)
    # orthonormalisation: C ← B − ½ B (BᵀB − I), with S = BᵀB − I symmetric
    s00 = b00 * b00 + b10 * b10 + b20 * b20 - 1.0
    s11 = b01 * b01 + b11 * b11 + b21 * b21 - 1.0
    s22 = b02 * b02 + b12 * b12 + b22 * b22 - 1.0
    s01 = b00 * b01 + b10 * b11 + b20 * b21
    s02 = b00 * b02 + b10 * b12 + b20 * b22
    s12 = b01 * b02 + b11 * b12 + b21 * b22
    s[DCM] = b00 - 0.5 * (b00 * s00 + b01 * s01 + b02 * s02)
    s[DCM + 1] = b01 - 0.5 * (b00 * s01 + b01 * s11 + b02 * s12)
    s[DCM + 2] = b02 - 0.5 * (b00 * s02 + b01 * s12 + b02 * s22)
    s[DCM + 3] = b10 - 0.5 * (b10 * s00 + b11 * s01 + b12 * s02)
    s[DCM + 4] = b11 - 0.5 * (b10 * s01 + b11 * s11 + b12 * s12)
    s[DCM + 5] = b12 - 0.5 * (b10 * s02 + b11 * s12 + b12 * s22)
    s[DCM + 6] = b20 - 0.5 * (b20 * s00 + b21 * s01 + b22 * s02)
    s[DCM + 7] = b21 - 0.5 * (b20 * s01 + b21 * s11 + b22 * s12)
    s[DCM + 8] = b22 - 0.5 * (b20 * s02 + b21 * s12 + b22 * s22)


@njit(cache=True, inline="always")
def _refresh_dcm(s: np.ndarray) -> None:
    """Write C_B^L from the quaternion into the DCM slots."""
    w, x, y, z = s[QUAT], s[QUAT + 1], s[QUAT + 2], s[QUAT + 3]
    s[DCM] = 1.0 - 2.0 * (y * y + z * z)
    s[DCM + 1] = 2.0 * (x * y - w * z)
    s[DCM + 2] = 2.0 * (x * z + w * y)
    s[DCM + 3] = 2.0 * (x * y + w * z)
    s[DCM + 4] = 1.0 - 2.0 * (x * x + z * z)
    s[DCM + 5] = 2.0 * (y * z - w * x)
    s[DCM + 6] = 2.0 * (x * z - w * y)
    s[DCM + 7] = 2.0 * (y * z + w * x)
    s[DCM + 8] = 1.0 - 2.0 * (x * x + y * y)


@njit(cache=True)
def _write(s: np.ndarray, attitude: int, row: int, pos: np.ndarray, vel: np.ndarray, dcm: np.ndarray) -> None:
    if attitude == 0:
        _refresh_dcm(s)
    pos[row, 0], pos[row, 1], pos[row, 2] = s[LAT], s[LON], s[HGT]
    vel[row, 0], vel[row, 1], vel[row, 2] = s[VEL], s[VEL + 1], s[VEL + 2]
    for i in range(9):
        dcm[row, i] = s[DCM + i]


@njit(cache=True)
def _run(
    s: np.ndarray, dtheta: np.ndarray, dv: np.ndarray, dt: float,
    code: int, radius: float, g: float, rate: float, algorithm: int, attitude: int, decimate: int,
    pos: np.ndarray, vel: np.ndarray, dcm: np.ndarray,
) -> int:
    """Run all increments; write every ``decimate``-th state. Returns −1, or the first index at
    which the state left the domain (|lat| ≥ 90°, |h| > MAX_ABS_HEIGHT_M, speed > MAX_SPEED_MPS,
    or not finite)."""
    _write(s, attitude, 0, pos, vel, dcm)
    row = 1
    count = 0
    for k in range(dtheta.shape[0]):
        ins_step(s, dtheta[k, 0], dtheta[k, 1], dtheta[k, 2], dv[k, 0], dv[k, 1], dv[k, 2],
                 dt, code, radius, g, rate, algorithm, attitude)
        lat = s[LAT]
        speed2 = s[VEL] * s[VEL] + s[VEL + 1] * s[VEL + 1] + s[VEL + 2] * s[VEL + 2]
        if not (abs(lat) < _HALF_PI and abs(s[HGT]) <= MAX_ABS_HEIGHT_M
                and speed2 <= MAX_SPEED_MPS * MAX_SPEED_MPS):  # NaN fails every comparison
            return k
        count += 1
        if count == decimate:
            count = 0
            _write(s, attitude, row, pos, vel, dcm)
            row += 1
    if attitude == 0:
        _refresh_dcm(s)
    return -1


# ---- Python API --------------------------------------------------------------------------------


@dataclass
class InsState:
    """Navigation state: lat, lon (rad), h (m), v_enu (3,) m/s, c_bl = C_B^L (3, 3).

    ``memory`` carries the algorithm's previous-interval values (set in ``InsSolution.final``)
    so that a run can be continued in chunks with identical results; leave it None to start.
    """

    lat: float
    lon: float
    h: float
    v_enu: np.ndarray
    c_bl: np.ndarray
    memory: np.ndarray | None = field(default=None, repr=False)


@dataclass
class InsSolution:
    """States at sample index 0 (initial) and at the end of every ``decimate``-th interval.

    index: (M,) int64 sample index; t_ns: (M,) int64 or None (when dt_s was given);
    lat, lon (rad), h (m): (M,); v_enu: (M, 3) m/s; c_bl: (M, 3, 3); final: InsState after
    the last interval (with memory, for continuing).
    """

    index: np.ndarray
    t_ns: np.ndarray | None
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    v_enu: np.ndarray
    c_bl: np.ndarray
    final: InsState


def _increments(name: str, a: object) -> np.ndarray:
    try:
        arr = np.ascontiguousarray(a, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise HilnavError(f"{name}: not a numeric array ({exc})") from None
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise HilnavError(f"{name} has shape {arr.shape}, expected (N, 3)")
    return arr


def _first_bad(arr: np.ndarray) -> int:
    """Index of the first row holding NaN or inf, or −1."""
    ok = np.isfinite(arr).all(axis=1)
    if ok.all():
        return -1
    return int(np.argmin(ok))


def _state_vector(init: InsState, attitude: int, earth: Earth) -> np.ndarray:
    try:
        lat, lon, h = float(init.lat), float(init.lon), float(init.h)
        v = np.asarray(init.v_enu, dtype=np.float64)
        c = np.asarray(init.c_bl, dtype=np.float64)
    except (TypeError, ValueError, AttributeError) as exc:
        raise HilnavError(f"initial state: not numeric ({exc})") from None
    if not all(math.isfinite(x) for x in (lat, lon, h)):
        raise HilnavError(f"initial state: lat/lon/h must be finite, got {lat}, {lon}, {h}")
    if not abs(lat) < _HALF_PI:
        raise HilnavError(f"initial state: latitude {lat} rad outside (−π/2, π/2); ENU mechanisation "
                          "is undefined at the poles")
    if not -0.5 * earth.radius_m < h < 1e8:
        raise HilnavError(f"initial state: height {h} m out of range")
    if v.shape != (3,) or not np.isfinite(v).all():
        raise HilnavError(f"initial state: v_enu must be 3 finite values, got shape {v.shape}")
    if c.shape != (3, 3) or not np.isfinite(c).all():
        raise HilnavError(f"initial state: c_bl must be a finite (3, 3) matrix, got shape {c.shape}")
    if orthogonality_error(c) > 1e-6 or np.linalg.det(c) <= 0:
        raise HilnavError("initial state: c_bl is not a rotation matrix (‖CᵀC − I‖ > 1e-6 or det ≤ 0)")
    s = np.zeros(STATE_SIZE)
    s[LAT], s[LON], s[HGT] = lat, math.remainder(lon, 2.0 * math.pi), h
    s[VEL:VEL + 3] = v
    q = dcm_to_quat(c)
    s[QUAT:QUAT + 4] = q
    s[DCM:DCM + 9] = quat_to_dcm(q).ravel()  # exactly orthonormal start
    if init.memory is not None:
        mem = np.asarray(init.memory, dtype=np.float64)
        if mem.shape != (STATE_SIZE - DTH_PREV,):
            raise HilnavError(f"initial state: memory has shape {mem.shape}, expected "
                              f"({STATE_SIZE - DTH_PREV},)")
        s[DTH_PREV:] = mem
        if attitude == 1:  # keep the propagated DCM bit-exact when continuing
            s[DCM:DCM + 9] = c.ravel()
    return s


def initial_state_vector(
    init: InsState, *, earth: Earth = WGS84, attitude: str = "quaternion"
) -> np.ndarray:
    """Validated flat state vector (layout in the module) for driving :func:`ins_step` directly,
    e.g. from an aided INS's own numba loop."""
    if attitude not in ATTITUDES:
        raise HilnavError(f"attitude {attitude!r} unknown; allowed: {', '.join(ATTITUDES)}")
    return _state_vector(init, ATTITUDES[attitude], earth)


def state_from_vector(s: np.ndarray, *, attitude: str = "quaternion") -> InsState:
    """InsState (with memory) from a flat state vector advanced by :func:`ins_step`."""
    s = np.asarray(s, dtype=np.float64)
    if s.shape != (STATE_SIZE,):
        raise HilnavError(f"state vector has shape {s.shape}, expected ({STATE_SIZE},)")
    if attitude not in ATTITUDES:
        raise HilnavError(f"attitude {attitude!r} unknown; allowed: {', '.join(ATTITUDES)}")
    c = quat_to_dcm(s[QUAT:QUAT + 4]) if attitude == "quaternion" else s[DCM:DCM + 9].reshape(3, 3).copy()
    return InsState(lat=float(s[LAT]), lon=float(s[LON]), h=float(s[HGT]), v_enu=s[VEL:VEL + 3].copy(),
                    c_bl=c, memory=s[DTH_PREV:].copy())


def run_free_ins(
    dtheta: np.ndarray,
    dv: np.ndarray,
    init: InsState,
    *,
    dt_s: float | None = None,
    dt_ns: int | None = None,
    t0_ns: int = 0,
    earth: Earth = WGS84,
    algorithm: str = "two-sample",
    attitude: str = "quaternion",
    decimate: int = 1,
) -> InsSolution:
    """Free INS on increments Δθ (N, 3) rad and Δv (N, 3) m/s in body axes, one per interval.

    Give the interval as ``dt_ns`` (int ns, preferred; then ``t_ns`` is filled from ``t0_ns``)
    or ``dt_s``. Returns the initial state and the state after every ``decimate``-th interval.
    Bad input raises HilnavError (empty input, NaN/inf with the first bad sample index, shapes,
    unknown algorithm/attitude, an initial attitude that is not a rotation).
    """
    th = _increments("dtheta", dtheta)
    dvb = _increments("dv", dv)
    if th.shape[0] != dvb.shape[0]:
        raise HilnavError(f"dtheta has {th.shape[0]} samples but dv has {dvb.shape[0]}")
    n = th.shape[0]
    if n == 0:
        raise HilnavError("no increments: dtheta and dv have 0 samples")
    for name, arr in (("dtheta", th), ("dv", dvb)):
        bad = _first_bad(arr)
        if bad >= 0:
            raise HilnavError(f"{name} sample {bad} is not finite: {arr[bad].tolist()}")
    if (dt_s is None) == (dt_ns is None):
        raise HilnavError("give exactly one of dt_s and dt_ns")
    if dt_ns is not None:
        if isinstance(dt_ns, bool) or not isinstance(dt_ns, int | np.integer) or dt_ns <= 0:
            raise HilnavError(f"dt_ns must be a positive integer, got {dt_ns!r}")
        dt = int(dt_ns) / NS_PER_S
    else:
        dt = float(dt_s)  # type: ignore[arg-type]
        if not (math.isfinite(dt) and dt > 0):
            raise HilnavError(f"dt_s must be a positive finite number, got {dt_s!r}")
    if isinstance(t0_ns, bool) or not isinstance(t0_ns, int | np.integer):
        raise HilnavError(f"t0_ns must be an integer (ns), got {t0_ns!r}")
    if not isinstance(earth, Earth):
        raise HilnavError(f"earth must be a nav.earth.Earth, got {type(earth).__name__}")
    if algorithm not in ALGORITHMS:
        raise HilnavError(f"algorithm {algorithm!r} unknown; allowed: {', '.join(ALGORITHMS)}")
    if attitude not in ATTITUDES:
        raise HilnavError(f"attitude {attitude!r} unknown; allowed: {', '.join(ATTITUDES)}")
    if isinstance(decimate, bool) or not isinstance(decimate, int | np.integer) or decimate < 1:
        raise HilnavError(f"decimate must be an integer ≥ 1, got {decimate!r}")
    alg, att, dec = ALGORITHMS[algorithm], ATTITUDES[attitude], int(decimate)
    s = _state_vector(init, att, earth)
    m = 1 + n // dec
    pos = np.empty((m, 3))
    vel = np.empty((m, 3))
    dcm = np.empty((m, 9))
    bad = _run(s, th, dvb, dt, earth.code, earth.radius_m, earth.g_mps2, earth.rate_radps,
               alg, att, dec, pos, vel, dcm)
    if bad >= 0:
        lat, h, speed = float(s[LAT]), float(s[HGT]), float(np.linalg.norm(s[VEL:VEL + 3]))
        if math.isfinite(lat) and abs(lat) >= _HALF_PI:
            why = (f"latitude reached ±90° ({math.degrees(lat):.6f}°): "
                   "the ENU mechanisation cannot cross a pole")
        else:
            why = (f"the solution diverged (height {h:.4g} m, speed {speed:.4g} m/s; limits ±"
                   f"{MAX_ABS_HEIGHT_M:g} m, {MAX_SPEED_MPS:g} m/s)")
            if earth.kind == "wgs84":
                why += ("; the free vertical channel is unstable with WGS-84 gravity (e-folding ≈ 570 s): "
                        "aid the height or use the spherical Earth with constant g")
        raise HilnavError(f"INS state left the domain at sample {bad}: {why}")
    index = np.arange(m, dtype=np.int64) * dec
    t_ns = None if dt_ns is None else np.int64(t0_ns) + index * np.int64(dt_ns)
    final = InsState(lat=float(s[LAT]), lon=float(s[LON]), h=float(s[HGT]), v_enu=s[VEL:VEL + 3].copy(),
                     c_bl=s[DCM:DCM + 9].reshape(3, 3).copy(), memory=s[DTH_PREV:].copy())
    return InsSolution(index=index, t_ns=t_ns, lat=pos[:, 0].copy(), lon=pos[:, 1].copy(),
                       h=pos[:, 2].copy(), v_enu=vel, c_bl=dcm.reshape(m, 3, 3), final=final)
