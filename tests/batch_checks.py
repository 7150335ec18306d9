"""What the batched-kinematics tests share (tests/test_batch.py, tests/test_batch_backends.py):
Pinocchio's frames as the reference, and the finite-difference check of the derivatives."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from robokin.kinematics.batch import fk_batch, positions_and_jacobian
from robokin.kinematics.reference import frame_names, frame_placements
from robokin.model.dh import DH_FIELDS, Table

BACKENDS = ("numpy", "numba")


def pinocchio_frames(table: Table, q: ArrayLike) -> np.ndarray:
    """``(n + 2, 4, 4)``: DH frame 0 (``frame0``, or ``base_link`` without a base), frames
    1…n and tool0, as Pinocchio places them."""
    placements = frame_placements(table, q)
    first = "frame0" if table.base is not None else "base_link"
    return np.stack(
        [placements[first]] + [placements[n] for n in frame_names(table)[-table.n - 1 :]]
    )


def positions(table: Table, Q: np.ndarray) -> np.ndarray:
    """``(N, 3)`` tool0 positions [m] by the numpy backend (held to Pinocchio by the tests)."""
    return fk_batch(table, Q, backend="numpy")[:, :3, 3]


def check_derivatives(table: Table, Q: np.ndarray, backend: str) -> None:
    """``positions_and_jacobian`` on ``backend``: its positions are the numpy backend's, its
    derivatives by every DH entry and tool translation are central differences of them, and a
    contraction (dense or sparse) is ``J_dh`` times the matrix."""
    p, J_dh, J_tool = positions_and_jacobian(table, Q, backend=backend)
    np.testing.assert_allclose(p, positions(table, Q), rtol=0, atol=1e-12)
    assert J_dh.shape == (len(Q), 3, table.n, 4) and J_tool.shape == (len(Q), 3, 3)
    h = 1e-6
    for i, row in enumerate(table.rows()):
        for k, entry in enumerate(DH_FIELDS):
            value = getattr(row, entry)
            plus = positions(table.with_joint_field(i, entry, value + h), Q)
            minus = positions(table.with_joint_field(i, entry, value - h), Q)
            numeric = (plus - minus) / (2 * h)
            where = f"{backend}: joint {i + 1} {entry}"
            np.testing.assert_allclose(J_dh[:, :, i, k], numeric, rtol=0, atol=1e-8, err_msg=where)
    tool = table.tool_matrix()[:3, 3]
    for axis in range(3):
        plus = positions(table.with_offset_xyz("tool", axis, tool[axis] + h), Q)
        minus = positions(table.with_offset_xyz("tool", axis, tool[axis] - h), Q)
        np.testing.assert_allclose(J_tool[:, :, axis], (plus - minus) / (2 * h), atol=1e-8)
    rng = np.random.default_rng(1)
    dense = rng.normal(size=(table.n, 4, 3))
    sparse = np.zeros((table.n, 4, 2))
    sparse[0, 3, 0], sparse[-1, 0, 1], sparse[0, 2, 1] = 1.0, -2.5, 0.5
    for contract in (dense, sparse):
        _, J_p, J_tool_c = positions_and_jacobian(table, Q, contract=contract, backend=backend)
        expected = np.einsum("nxie,iep->nxp", J_dh, contract)
        np.testing.assert_allclose(J_p, expected, rtol=0, atol=1e-13)
        np.testing.assert_array_equal(J_tool_c, J_tool)
