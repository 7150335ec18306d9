"""Rotations and rigid transforms as numpy arrays.

A pose is a 4×4 homogeneous matrix; ``T_a_b`` is the pose of frame b expressed in frame a,
so ``T_a_c = T_a_b @ T_b_c``.  Roll-pitch-yaw follows URDF: ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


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
