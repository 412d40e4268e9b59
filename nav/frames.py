"""Frames and rotations in the seed's conventions — the one place they are defined.

- L: local level ENU (x East, y North, z Up).
- B: body, X right wing, Y forward (longitudinal axis), Z up.
- C_B^L (``c_bl``) maps body vectors to ENU: v_L = C_B^L v_B.
- Euler angles: heading ψ clockwise from North, pitch ϑ nose-up positive, roll γ right wing
  down positive; C_B^L = R_Up(−ψ) · R_X(ϑ) · R_Y(γ), R_a(θ) the right-handed active rotation.
- Quaternions: scalar first, Hamilton product, q = q_B^L with v_L = q ⊗ v_B ⊗ q*.
- Rotation vectors: axis·angle (rad), the body-frame increment convention of strapdown.

Every function accepts leading batch dimensions (..., 3) / (..., 3, 3) / (..., 4).
"""

from __future__ import annotations

import numpy as np

from nav.exceptions import HilnavError


def skew(v: np.ndarray) -> np.ndarray:
    """[v×], shape (..., 3, 3), so that skew(a) @ b = a × b."""
    v = np.asarray(v, dtype=float)
    z = np.zeros_like(v[..., 0])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2
    )


def _rx(a: np.ndarray) -> np.ndarray:
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _ry(a: np.ndarray) -> np.ndarray:
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rz(a: np.ndarray) -> np.ndarray:
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def euler_to_dcm(heading: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """C_B^L from heading ψ, pitch ϑ, roll γ (rad)."""
    psi, theta, gamma = np.broadcast_arrays(
        np.asarray(heading, float), np.asarray(pitch, float), np.asarray(roll, float)
    )
    return _rz(-psi) @ _rx(theta) @ _ry(gamma)


def dcm_to_euler(c_bl: np.ndarray) -> np.ndarray:
    """(ψ, ϑ, γ) in rad from C_B^L; ψ in [0, 2π), shape (..., 3)."""
    c = np.asarray(c_bl, dtype=float)
    psi = np.mod(np.arctan2(c[..., 0, 1], c[..., 1, 1]), 2.0 * np.pi)
    theta = np.arcsin(np.clip(c[..., 2, 1], -1.0, 1.0))
    gamma = np.arctan2(-c[..., 2, 0], c[..., 2, 2])
    return np.stack([psi, theta, gamma], axis=-1)


def quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product p ⊗ q (scalar first)."""
    p = np.asarray(p, float)
    q = np.asarray(q, float)
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion)."""
    q = np.array(q, dtype=float)
    q[..., 1:] *= -1.0
    return q


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with non-negative scalar part."""
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_to_dcm(q: np.ndarray) -> np.ndarray:
    """C_B^L from q_B^L (normalised first)."""
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def dcm_to_quat(c_bl: np.ndarray) -> np.ndarray:
    """q_B^L from C_B^L (Shepperd's method, robust for all angles), scalar part ≥ 0."""
    c = np.asarray(c_bl, float)
    shape = c.shape[:-2]
    c = c.reshape(-1, 3, 3)
    tr = np.trace(c, axis1=1, axis2=2)
    diag = np.stack([c[:, 0, 0], c[:, 1, 1], c[:, 2, 2]], axis=1)
    choice = np.argmax(np.concatenate([tr[:, None], diag], axis=1), axis=1)
    q = np.empty((c.shape[0], 4))
    for k in range(4):
        m = choice == k
        if not np.any(m):
            continue
        a = c[m]
        if k == 0:
            s = 2.0 * np.sqrt(1.0 + tr[m])
            q[m] = np.stack(
                [0.25 * s, (a[:, 2, 1] - a[:, 1, 2]) / s, (a[:, 0, 2] - a[:, 2, 0]) / s,
                 (a[:, 1, 0] - a[:, 0, 1]) / s], axis=1)
        elif k == 1:
            s = 2.0 * np.sqrt(1.0 + a[:, 0, 0] - a[:, 1, 1] - a[:, 2, 2])
            q[m] = np.stack(
                [(a[:, 2, 1] - a[:, 1, 2]) / s, 0.25 * s, (a[:, 0, 1] + a[:, 1, 0]) / s,
                 (a[:, 0, 2] + a[:, 2, 0]) / s], axis=1)
        elif k == 2:
            s = 2.0 * np.sqrt(1.0 - a[:, 0, 0] + a[:, 1, 1] - a[:, 2, 2])
            q[m] = np.stack(
                [(a[:, 0, 2] - a[:, 2, 0]) / s, (a[:, 0, 1] + a[:, 1, 0]) / s, 0.25 * s,
                 (a[:, 1, 2] + a[:, 2, 1]) / s], axis=1)
        else:
            s = 2.0 * np.sqrt(1.0 - a[:, 0, 0] - a[:, 1, 1] + a[:, 2, 2])
            q[m] = np.stack(
                [(a[:, 1, 0] - a[:, 0, 1]) / s, (a[:, 0, 2] + a[:, 2, 0]) / s,
                 (a[:, 1, 2] + a[:, 2, 1]) / s, 0.25 * s], axis=1)
    return quat_normalize(q).reshape(*shape, 4)


def rotvec_to_quat(phi: np.ndarray) -> np.ndarray:
    """Quaternion of the rotation vector φ (rad); exact, series near zero."""
    phi = np.asarray(phi, float)
    a = np.linalg.norm(phi, axis=-1)
    half = 0.5 * a
    small = a < 1e-4
    safe = np.where(small, 1.0, a)
    k = np.where(small, 0.5 - a * a / 48.0, np.sin(half) / safe)
    return np.concatenate([np.cos(half)[..., None], phi * k[..., None]], axis=-1)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vector (rad, angle in [0, π]) of a quaternion."""
    q = quat_normalize(q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    a = 2.0 * np.arctan2(s, q[..., 0])
    small = s < 1e-8
    k = np.where(small, 2.0 / np.maximum(q[..., 0], 1e-300), a / np.where(small, 1.0, s))
    return v * k[..., None]


def rotvec_to_dcm(phi: np.ndarray) -> np.ndarray:
    """exp([φ×]) by Rodrigues' formula, with Taylor coefficients near zero."""
    phi = np.asarray(phi, float)
    a2 = np.sum(phi * phi, axis=-1)
    a = np.sqrt(a2)
    small = a < 1e-4
    safe = np.where(small, 1.0, a)
    s1 = np.where(small, 1.0 - a2 / 6.0 + a2 * a2 / 120.0, np.sin(a) / safe)
    s2 = np.where(small, 0.5 - a2 / 24.0 + a2 * a2 / 720.0, (1.0 - np.cos(a)) / (safe * safe))
    k = skew(phi)
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + s1[..., None, None] * k + s2[..., None, None] * (k @ k)


def dcm_to_rotvec(c: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (via the quaternion, robust near π)."""
    return quat_to_rotvec(dcm_to_quat(c))


def orthonormalize(c: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix C (CᵀC)^{-1/2}, via SVD (polar decomposition)."""
    u, _, vt = np.linalg.svd(np.asarray(c, float))
    r = u @ vt
    det = np.linalg.det(r)
    if np.any(det < 0):
        raise HilnavError("orthonormalize: matrix is a reflection (det < 0), not a rotation")
    return r


def orthogonality_error(c: np.ndarray) -> np.ndarray:
    """‖CᵀC − I‖ (Frobenius) for each matrix."""
    c = np.asarray(c, float)
    e = np.swapaxes(c, -1, -2) @ c - np.eye(3)
    return np.sqrt(np.sum(e * e, axis=(-1, -2)))


def attitude_error(c_est: np.ndarray, c_true: np.ndarray) -> np.ndarray:
    """Small-angle attitude error Φ (rad, in L) with C_est = exp(−[Φ×]) C_true; shape (..., 3).

    Uses the seed's sign: Ĉ = (I − [Φ×]) C (docs/method.md §1).
    """
    d = np.asarray(c_true, float) @ np.swapaxes(np.asarray(c_est, float), -1, -2)
    return dcm_to_rotvec(d)
