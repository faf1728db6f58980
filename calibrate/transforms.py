"""Rigid transforms and the paper's Euler-angle convention (Santos et al. 2020, eq. 10-11).

Notation: ``a_from_b`` maps points of frame ``b`` into frame ``a`` — the paper's
ᵃTᵦ. Homogeneous matrices are (..., 4, 4); rotations (..., 3, 3); every
function is vectorised over leading dimensions. Translations in metres, angles
in radians unless a name ends in ``_deg``.

The paper's RPY (eq. 10) is ``M = rotz(φ) · roty(θ) · rotx(ψ)`` — note that φ
is the angle about **z** and ψ the angle about **x** (ROS calls these yaw and
roll). Angles are returned as ``(φ, θ, ψ)`` in that order, the paper's order.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

GIMBAL_EPS = 1e-12
"""|cos θ| below which eq. 11 is treated as gimbal lock (θ = ±π/2)."""


def rot_x(angle_rad: npt.ArrayLike) -> Array:
    """(..., 3, 3) rotation about x by ``angle_rad``."""
    a = np.asarray(angle_rad, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2
    )


def rot_y(angle_rad: npt.ArrayLike) -> Array:
    """(..., 3, 3) rotation about y by ``angle_rad``."""
    a = np.asarray(angle_rad, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2
    )


def rot_z(angle_rad: npt.ArrayLike) -> Array:
    """(..., 3, 3) rotation about z by ``angle_rad``."""
    a = np.asarray(angle_rad, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2
    )


def rpy_matrix(phi_rad: npt.ArrayLike, theta_rad: npt.ArrayLike, psi_rad: npt.ArrayLike) -> Array:
    """Paper eq. 10: ``RPY(φ, θ, ψ) = rotz(φ) · roty(θ) · rotx(ψ)``, shape (..., 3, 3).

    Written out element by element as in eq. 10 (one allocation, no matrix
    products), which is what the vectorised Monte Carlo spends its time on.
    """
    phi, theta, psi = np.broadcast_arrays(
        np.asarray(phi_rad, dtype=np.float64),
        np.asarray(theta_rad, dtype=np.float64),
        np.asarray(psi_rad, dtype=np.float64),
    )
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    out = np.empty((*phi.shape, 3, 3))
    out[..., 0, 0] = cf * ct
    out[..., 0, 1] = cf * sp * st - cp * sf
    out[..., 0, 2] = sf * sp + cf * cp * st
    out[..., 1, 0] = ct * sf
    out[..., 1, 1] = cf * cp + sf * sp * st
    out[..., 1, 2] = cp * sf * st - cf * sp
    out[..., 2, 0] = -st
    out[..., 2, 1] = ct * sp
    out[..., 2, 2] = cp * ct
    return out


def rpy_angles(rotation: npt.ArrayLike) -> Array:
    """Paper eq. 11, ``E(M)``: (..., 3, 3) rotations -> (..., 3) angles ``(φ, θ, ψ)`` in radians.

    φ = atan2(r21, r11), θ = atan2(−r31, √(r32² + r33²)), ψ = atan2(r32, r33);
    θ ∈ [−π/2, π/2]. At gimbal lock (θ = ±π/2) the paper's convention applies:
    ψ = 0 and φ = atan2(−r12, r22).
    """
    m = np.asarray(rotation, dtype=np.float64)
    r11, r21, r31 = m[..., 0, 0], m[..., 1, 0], m[..., 2, 0]
    r12, r22 = m[..., 0, 1], m[..., 1, 1]
    r32, r33 = m[..., 2, 1], m[..., 2, 2]
    cos_theta = np.sqrt(r32 * r32 + r33 * r33)
    theta = np.arctan2(-r31, cos_theta)
    locked = cos_theta < GIMBAL_EPS
    phi = np.where(locked, np.arctan2(-r12, r22), np.arctan2(r21, r11))
    psi = np.where(locked, 0.0, np.arctan2(r32, r33))
    return np.stack([phi, theta, psi], axis=-1)


def homogeneous(rotation: npt.ArrayLike, t_m: npt.ArrayLike) -> Array:
    """(..., 4, 4) transform from (..., 3, 3) rotation and (..., 3) translation in metres."""
    r = np.asarray(rotation, dtype=np.float64)
    t = np.asarray(t_m, dtype=np.float64)
    shape = np.broadcast_shapes(r.shape[:-2], t.shape[:-1])
    out = np.zeros((*shape, 4, 4))
    out[..., :3, :3] = r
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def invert(a_from_b: npt.ArrayLike) -> Array:
    """(..., 4, 4) inverse of rigid transforms: ``b_from_a`` (uses Rᵀ, exact for rotations)."""
    m = np.asarray(a_from_b, dtype=np.float64)
    r_t = np.swapaxes(m[..., :3, :3], -1, -2)
    t = m[..., :3, 3]
    return homogeneous(r_t, -np.einsum("...ij,...j->...i", r_t, t))


def apply(a_from_b: npt.ArrayLike, points_b: npt.ArrayLike) -> Array:
    """(N, 3) points of frame b mapped into frame a by a (4, 4) transform."""
    m = np.asarray(a_from_b, dtype=np.float64)
    p = np.asarray(points_b, dtype=np.float64)
    return p @ m[:3, :3].T + m[:3, 3]


def from_xyz_rpy(
    x_m: float, y_m: float, z_m: float, phi_rad: float, theta_rad: float, psi_rad: float
) -> Array:
    """(4, 4) transform from the paper's ``{x, y, z, φ, θ, ψ}`` notation (eq. 17)."""
    return homogeneous(rpy_matrix(phi_rad, theta_rad, psi_rad), [x_m, y_m, z_m])


def to_xyz_rpy(a_from_b: npt.ArrayLike) -> Array:
    """(..., 6) ``{x, y, z, φ, θ, ψ}`` of (..., 4, 4) transforms (metres, radians)."""
    m = np.asarray(a_from_b, dtype=np.float64)
    return np.concatenate([m[..., :3, 3], rpy_angles(m[..., :3, :3])], axis=-1)


def rotation_angle_rad(rotation_a: npt.ArrayLike, rotation_b: npt.ArrayLike) -> Array:
    """Geodesic angle (radians) between rotations: the angle of ``Aᵀ·B``, shape (...)."""
    a = np.asarray(rotation_a, dtype=np.float64)
    b = np.asarray(rotation_b, dtype=np.float64)
    rel = np.swapaxes(a, -1, -2) @ b
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.asarray(np.arccos(np.clip(cos, -1.0, 1.0)), dtype=np.float64)


def quat_xyzw_from_matrix(rotation: npt.ArrayLike) -> Array:
    """(..., 4) unit quaternions ``(x, y, z, w)`` of (..., 3, 3) rotations, ``w >= 0``.

    Shepperd's method (branch on the largest of w², x², y², z²), vectorised.
    """
    m = np.asarray(rotation, dtype=np.float64)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([tr, m00, m11, m22], axis=-1)
    best = np.argmax(cand, axis=-1)
    q = np.empty((*m.shape[:-2], 4))
    # w largest
    s = np.sqrt(np.maximum(1.0 + tr, 1e-300)) * 2.0
    qw = np.stack(
        [
            (m[..., 2, 1] - m[..., 1, 2]) / s,
            (m[..., 0, 2] - m[..., 2, 0]) / s,
            (m[..., 1, 0] - m[..., 0, 1]) / s,
            0.25 * s,
        ],
        axis=-1,
    )
    s = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 1e-300)) * 2.0
    qx = np.stack(
        [
            0.25 * s,
            (m[..., 0, 1] + m[..., 1, 0]) / s,
            (m[..., 0, 2] + m[..., 2, 0]) / s,
            (m[..., 2, 1] - m[..., 1, 2]) / s,
        ],
        axis=-1,
    )
    s = np.sqrt(np.maximum(1.0 - m00 + m11 - m22, 1e-300)) * 2.0
    qy = np.stack(
        [
            (m[..., 0, 1] + m[..., 1, 0]) / s,
            0.25 * s,
            (m[..., 1, 2] + m[..., 2, 1]) / s,
            (m[..., 0, 2] - m[..., 2, 0]) / s,
        ],
        axis=-1,
    )
    s = np.sqrt(np.maximum(1.0 - m00 - m11 + m22, 1e-300)) * 2.0
    qz = np.stack(
        [
            (m[..., 0, 2] + m[..., 2, 0]) / s,
            (m[..., 1, 2] + m[..., 2, 1]) / s,
            0.25 * s,
            (m[..., 1, 0] - m[..., 0, 1]) / s,
        ],
        axis=-1,
    )
    q = np.where((best == 0)[..., None], qw, q)
    q = np.where((best == 1)[..., None], qx, q)
    q = np.where((best == 2)[..., None], qy, q)
    q = np.where((best == 3)[..., None], qz, q)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.asarray(np.where(q[..., 3:4] < 0.0, -q, q), dtype=np.float64)


def matrix_from_quat_xyzw(quat_xyzw: npt.ArrayLike) -> Array:
    """(..., 3, 3) rotations of (..., 4) quaternions ``(x, y, z, w)`` (normalised first)."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def project_to_rotation(matrix: npt.ArrayLike) -> Array:
    """(..., 3, 3) nearest rotation (Frobenius) to (..., 3, 3) matrices: ``U·diag(1,1,d)·Vᵀ``.

    ``d = sign(det(U·Vᵀ))`` keeps the result a proper rotation (det = +1) even
    when the nearest orthogonal matrix would be a reflection.
    """
    m = np.asarray(matrix, dtype=np.float64)
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    d = np.where(d == 0.0, 1.0, d)
    u = u.copy()
    u[..., :, 2] *= d[..., None]
    return np.asarray(u @ vt, dtype=np.float64)
