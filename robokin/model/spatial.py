"""Rotations and rigid transforms as numpy arrays.

A pose is a 4×4 homogeneous matrix; ``T_a_b`` is the pose of frame b expressed in frame a,
so ``T_a_c = T_a_b @ T_b_c``.  Roll-pitch-yaw follows URDF: ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]  # masks
IntArray = NDArray[np.integer]  # indices


def rot_x(angle: float) -> Array:
    """Rotation about x by ``angle`` [rad]."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> Array:
    """Rotation about y by ``angle`` [rad]."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> Array:
    """Rotation about z by ``angle`` [rad]."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def transform(rotation: ArrayLike | None = None, translation: ArrayLike | None = None) -> Array:
    """The 4×4 pose with the given rotation (3×3) and translation (3,) [m]."""
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = rotation
    if translation is not None:
        T[:3, 3] = translation
    return T


def skew(v: ArrayLike) -> Array:
    """The matrix ``S(v)`` with ``S(v) @ w == cross(v, w)``."""
    x, y, z = np.asarray(v, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def axis_angle(axis: ArrayLike, angle: float) -> Array:
    """The rotation by ``angle`` [rad] about the unit ``axis`` (Rodrigues)."""
    K = skew(axis)
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K


def rpy_to_matrix(rpy: ArrayLike) -> Array:
    """URDF roll-pitch-yaw [rad] to a rotation matrix: ``Rz(y) Ry(p) Rx(r)``."""
    roll, pitch, yaw = np.asarray(rpy, dtype=float)
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def matrix_to_rpy(R: ArrayLike) -> tuple[float, float, float]:
    """Roll-pitch-yaw [rad] of a rotation matrix, exact at gimbal lock.

    Pitch comes from the third row; yaw from the first column (0 where the first column is
    exactly vertical, i.e. at pitch = ±π/2, where only roll - yaw or roll + yaw is defined);
    roll is then read off what is left after undoing yaw and pitch, so that the three angles
    reproduce ``R`` to rounding whatever yaw was chosen.  Yaw is taken from the first column
    however short its horizontal part: forcing yaw = 0 below a threshold ε would leave an
    error of about ε in the reconstruction near gimbal lock.
    """
    R = np.asarray(R, dtype=float)
    horizontal = math.hypot(R[0, 0], R[1, 0])
    pitch = math.atan2(-R[2, 0], horizontal)
    yaw = math.atan2(R[1, 0], R[0, 0]) if horizontal > 0.0 else 0.0
    rest = rot_y(pitch).T @ rot_z(yaw).T @ R  # == Rx(roll)
    roll = math.atan2(rest[2, 1], rest[1, 1])
    return roll, pitch, yaw


def invert(T: ArrayLike) -> Array:
    """Inverse of a rigid 4×4 pose."""
    T = np.asarray(T, dtype=float)
    R, p = T[:3, :3], T[:3, 3]
    return transform(R.T, -R.T @ p)


def rpy_to_matrices(rpy: ArrayLike) -> Array:
    """Roll-pitch-yaw ``(N, 3)`` [rad] to rotations ``(N, 3, 3)``, as :func:`rpy_to_matrix`."""
    rpy = np.asarray(rpy, dtype=float)
    cr, sr = np.cos(rpy[:, 0]), np.sin(rpy[:, 0])
    cp, sp = np.cos(rpy[:, 1]), np.sin(rpy[:, 1])
    cy, sy = np.cos(rpy[:, 2]), np.sin(rpy[:, 2])
    R = np.empty((len(rpy), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = -sp, cp * sr, cp * cr
    return R


def matrices_to_rpy(R: ArrayLike) -> Array:
    """Roll-pitch-yaw ``(N, 3)`` [rad] of rotations ``(N, 3, 3)``, as :func:`matrix_to_rpy`."""
    R = np.asarray(R, dtype=float)
    horizontal = np.hypot(R[:, 0, 0], R[:, 1, 0])
    pitch = np.arctan2(-R[:, 2, 0], horizontal)
    yaw = np.where(horizontal > 0.0, np.arctan2(R[:, 1, 0], R[:, 0, 0]), 0.0)
    M = rpy_to_matrices(np.column_stack([np.zeros_like(yaw), pitch, yaw]))  # Rz(yaw) Ry(pitch)
    rest = np.einsum("nki,nkj->nij", M, R)  # == Rx(roll)
    roll = np.arctan2(rest[:, 2, 1], rest[:, 1, 1])
    return np.column_stack([roll, pitch, yaw])


def rotation_log(R: ArrayLike) -> Array:
    """Rotation vectors ``(N, 3)`` [rad] of rotations ``(N, 3, 3)`` (angles in [0, π])."""
    R = np.asarray(R, dtype=float)
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1)
    s = 0.5 * np.linalg.norm(w, axis=1)  # sin(angle)
    c = np.clip(0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0), -1.0, 1.0)  # cos(angle)
    angle = np.arctan2(s, c)
    small = s < 1e-8
    # angle / (2 sin angle), with its limit 1/2 (+ angle²/12) near zero
    factor = np.where(small, 0.5 + angle**2 / 12.0, angle / (2.0 * np.where(small, 1.0, s)))
    out = w * factor[:, None]
    near_pi = (c < -0.99) & ~small
    for k in np.flatnonzero((c < 0.0) & small | near_pi):
        out[k] = _log_near_pi(R[k], angle[k])
    return out


def _log_near_pi(R: Array, angle: float) -> Array:
    """The rotation vector of one rotation whose angle is near π (from the symmetric part)."""
    B = (R + R.T) / 2.0 - math.cos(angle) * np.eye(3)  # = (1 - cos) u uᵀ
    k = int(np.argmax(np.diag(B)))
    u = B[k] / math.sqrt(B[k, k])
    skew_part = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if float(skew_part @ u) < 0.0:
        u = -u
    return angle * u / np.linalg.norm(u)


def log_jacobian_inverse(phi: ArrayLike) -> Array:
    """``(N, 3, 3)``: d log(exp(δ^) R) / d δ at rotation vectors ``phi`` ``(N, 3)`` of R.

    The inverse of SO(3)'s left Jacobian: ``I − ½ Φ + (1/θ² − (1 + cos θ)/(2θ sin θ)) Φ²``
    with ``Φ = S(phi)``, θ = ‖phi‖ (its series near zero).
    """
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi, axis=1)
    small = theta < 1e-4
    t = np.where(small, 1.0, theta)
    coef = np.where(
        small, 1.0 / 12.0 + theta**2 / 720.0, 1.0 / t**2 - (1.0 + np.cos(t)) / (2.0 * t * np.sin(t))
    )
    P = np.zeros((len(phi), 3, 3))
    P[:, 0, 1], P[:, 0, 2], P[:, 1, 2] = -phi[:, 2], phi[:, 1], -phi[:, 0]
    P[:, 1, 0], P[:, 2, 0], P[:, 2, 1] = phi[:, 2], -phi[:, 1], phi[:, 0]
    return np.eye(3) - 0.5 * P + coef[:, None, None] * (P @ P)
