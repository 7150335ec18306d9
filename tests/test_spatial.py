"""Rotations, roll-pitch-yaw (exact at gimbal lock) and the skew helper."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from dh_reference import GIMBAL_PITCHES, PROPERTY, Rx, Ry, Rz, xyz_rpy
from hypothesis import given
from hypothesis import strategies as st

from robokin.model.spatial import (
    invert,
    matrix_to_rpy,
    rot_x,
    rot_y,
    rot_z,
    rpy_to_matrix,
    skew,
    transform,
)

PI = math.pi
angles = st.floats(-PI, PI, allow_nan=False)
vectors = st.lists(st.floats(-10, 10, allow_nan=False), min_size=3, max_size=3).map(np.array)
# pitch exactly at gimbal lock, a hair away from it (where a threshold would bite), or anywhere
near_lock = st.builds(
    lambda lock, tiny, sign: lock - math.copysign(tiny, lock) * sign,
    st.sampled_from(GIMBAL_PITCHES),
    st.sampled_from([0.0, 1e-300, 1e-17, 1e-16, 1e-15, 1e-13, 1e-11, 1e-10, 1e-9, 1e-8, 1e-6]),
    st.sampled_from([1.0, -1.0]),
)
pitches = st.one_of(near_lock, st.floats(-PI / 2, PI / 2, allow_nan=False))


@st.composite
def rotations(draw: st.DrawFn) -> np.ndarray:
    """Any rotation: from a random unit quaternion, or from rpy near gimbal lock."""
    if draw(st.booleans()):
        q = np.array(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)))
        norm = np.linalg.norm(q)
        if norm < 1e-3:
            q, norm = np.array([1.0, 0.0, 0.0, 0.0]), 1.0
        w, x, y, z = q / norm
        return np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
    return xyz_rpy((0, 0, 0), (draw(angles), draw(pitches), draw(angles)))[:3, :3]


def _signed_permutations() -> list[np.ndarray]:
    """The 24 rotations of the cube: exact 0/±1 entries, 8 of them at gimbal lock."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            R = np.zeros((3, 3))
            for row, (col, sign) in enumerate(zip(perm, signs, strict=True)):
                R[row, col] = sign
            if np.linalg.det(R) > 0:
                out.append(R)
    return out


def test_elementary_rotations_match_the_textbook() -> None:
    for t in (-2.5, -PI / 2, 0.0, 0.3, PI):
        np.testing.assert_allclose(rot_x(t), Rx(t)[:3, :3], atol=0, rtol=0)
        np.testing.assert_allclose(rot_y(t), Ry(t)[:3, :3], atol=0, rtol=0)
        np.testing.assert_allclose(rot_z(t), Rz(t)[:3, :3], atol=0, rtol=0)
    # a positive angle turns y towards z, z towards x and x towards y (right-handed)
    np.testing.assert_allclose(rot_x(PI / 2) @ [0, 1, 0], [0, 0, 1], atol=1e-16)
    np.testing.assert_allclose(rot_y(PI / 2) @ [0, 0, 1], [1, 0, 0], atol=1e-16)
    np.testing.assert_allclose(rot_z(PI / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-16)


@PROPERTY
@given(angles, pitches, angles)
def test_rpy_to_matrix_is_urdf_fixed_axis_xyz(roll: float, pitch: float, yaw: float) -> None:
    expected = Rz(yaw)[:3, :3] @ Ry(pitch)[:3, :3] @ Rx(roll)[:3, :3]
    np.testing.assert_allclose(rpy_to_matrix([roll, pitch, yaw]), expected, atol=1e-15)


@PROPERTY
@given(angles, pitches, angles)
def test_matrix_to_rpy_reproduces_the_rotation_at_and_near_gimbal_lock(
    roll: float, pitch: float, yaw: float
) -> None:
    R = rpy_to_matrix([roll, pitch, yaw])
    r, p, y = matrix_to_rpy(R)
    np.testing.assert_allclose(rpy_to_matrix([r, p, y]), R, rtol=0, atol=2e-15)
    assert -PI <= r <= PI and -PI / 2 <= p <= PI / 2 and -PI <= y <= PI
    if abs(abs(pitch) - PI / 2) > 1e-6:  # away from the lock the angles are unique
        assert math.isclose(p, pitch, abs_tol=1e-12)


@PROPERTY
@given(rotations())
def test_matrix_to_rpy_of_any_rotation(R: np.ndarray) -> None:
    np.testing.assert_allclose(rpy_to_matrix(matrix_to_rpy(R)), R, rtol=0, atol=3e-15)


@pytest.mark.parametrize("R", _signed_permutations(), ids=lambda R: str(R.astype(int).tolist()))
def test_matrix_to_rpy_of_exact_axis_permutations(R: np.ndarray) -> None:
    # exact zeros (and -0.0) in the first column are the hardest gimbal-lock inputs
    np.testing.assert_allclose(rpy_to_matrix(matrix_to_rpy(R)), R, rtol=0, atol=1e-15)
    np.testing.assert_allclose(rpy_to_matrix(matrix_to_rpy(R + 0.0 * -R)), R, atol=1e-15)


@PROPERTY
@given(rotations(), vectors, vectors)
def test_rotation_preserves_the_cross_product(R: np.ndarray, a: np.ndarray, b: np.ndarray) -> None:
    # R (a × b) = (R a) × (R b) for any proper rotation
    scale = 1.0 + np.linalg.norm(a) * np.linalg.norm(b)
    np.testing.assert_allclose(R @ np.cross(a, b), np.cross(R @ a, R @ b), atol=1e-13 * scale)


@PROPERTY
@given(rotations(), vectors, vectors)
def test_skew_is_the_cross_product_and_rotates_covariantly(
    R: np.ndarray, a: np.ndarray, b: np.ndarray
) -> None:
    S = skew(a)
    np.testing.assert_allclose(S @ b, np.cross(a, b), atol=1e-13 * (1 + np.abs(a).max()))
    np.testing.assert_array_equal(S, -S.T)
    # R S(a) Rᵀ = S(R a)
    np.testing.assert_allclose(R @ S @ R.T, skew(R @ a), atol=1e-13 * (1 + np.abs(a).max()))


@PROPERTY
@given(rotations())
def test_rotations_are_proper(R: np.ndarray) -> None:
    for M in (R, rpy_to_matrix(matrix_to_rpy(R))):
        np.testing.assert_allclose(M.T @ M, np.eye(3), atol=1e-14)
        assert np.linalg.det(M) == pytest.approx(1.0, abs=1e-14)


@PROPERTY
@given(rotations(), vectors)
def test_transform_and_invert(R: np.ndarray, p: np.ndarray) -> None:
    T = transform(R, p)
    assert T.shape == (4, 4)
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    np.testing.assert_array_equal(T[:3, :3], R)
    np.testing.assert_array_equal(T[:3, 3], p)
    np.testing.assert_allclose(invert(T) @ T, np.eye(4), atol=1e-13)
    np.testing.assert_allclose(T @ invert(T), np.eye(4), atol=1e-13)
    np.testing.assert_array_equal(transform(), np.eye(4))
