"""Closed-form start values for the measuring set-up: instrument frame and markers.

The instrument frame (``world``) is the rigid registration of the nominal model's predicted
points onto the measured ones (Kabsch / Horn: the SVD of their cross-covariance), so that a
tracker anywhere, turned by any angle, is a fine start.  A marker's offset in ``tool0`` then
follows linearly from the tool frames; registration and marker steps alternate until they
agree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robokin.model.spatial import Array, transform

_ROUNDS = 200  # alternations of registration and marker steps at most
_TOLERANCE = 1e-13  # [m] change of the markers at which they agree


@dataclass(frozen=True)
class Registration:
    """``world`` (4×4, base_link in the instrument frame), marker offsets ``(K, 3)`` in
    tool0 [m], marker 1's rotation in tool0 (3×3, or None) and the RMS of the remaining
    3-D position errors [m]."""

    world: Array
    markers: Array
    marker_rotation: Array | None
    rms: float


def kabsch(source: Array, target: Array) -> Array:
    """The rigid 4×4 ``T`` minimising ``Σ‖T·source_k − target_k‖²`` (points ``(M, 3)``)."""
    cs, ct = source.mean(axis=0), target.mean(axis=0)
    H = (source - cs).T @ (target - ct)
    U, _, Vt = np.linalg.svd(H)
    flip = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, flip]) @ U.T
    return transform(R, ct - R @ cs)


def mean_rotation(rotations: Array) -> Array:
    """The rotation nearest (in the chordal sense) to a set of rotations ``(M, 3, 3)``."""
    U, _, Vt = np.linalg.svd(rotations.sum(axis=0))
    return U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0]) @ Vt


def register(
    tool: Array,
    measured: Array,
    markers: Array,
    *,
    fit_world: bool,
    fit_markers: bool,
    rotations: Array | None = None,
) -> Registration:
    """Start values from the nominal tool0 poses ``tool`` ``(N, 4, 4)`` and the measured
    points ``measured`` ``(N, K, 3)`` [m], from the nominal marker offsets ``markers``
    ``(K, 3)``.  ``rotations`` ``(N, 3, 3)``: measured orientations of marker 1, if any.
    """
    R_tool, p_tool = tool[:, :3, :3], tool[:, :3, 3]
    world = np.eye(4)
    markers = np.array(markers, dtype=float)
    for _ in range(_ROUNDS if fit_markers else 1):
        predicted = p_tool[:, None, :] + np.einsum("nij,kj->nki", R_tool, markers)
        if fit_world:
            world = kabsch(predicted.reshape(-1, 3), measured.reshape(-1, 3))
        if not fit_markers:
            break
        # R_w (p + R_tool m) + t_w = x  ⇒  m = mean over samples of (R_w R_tool)ᵀ (x − t_w − R_w p)
        R = np.einsum("ij,njk->nik", world[:3, :3], R_tool)
        rest = measured - world[:3, 3] - (p_tool @ world[:3, :3].T)[:, None, :]
        new = np.einsum("nji,nkj->ki", R, rest) / len(tool)
        change = float(np.abs(new - markers).max())
        markers = new
        if change <= _TOLERANCE or not fit_world:
            break
    predicted = p_tool[:, None, :] + np.einsum("nij,kj->nki", R_tool, markers)
    predicted = predicted @ world[:3, :3].T + world[:3, 3]
    rms = float(np.sqrt(np.mean(np.sum((predicted - measured) ** 2, axis=2))))
    marker_rotation = None
    if rotations is not None and fit_markers:
        R = np.einsum("ij,njk->nik", world[:3, :3], R_tool)
        marker_rotation = mean_rotation(np.einsum("nji,njk->nik", R, rotations))
    return Registration(world, markers, marker_rotation, rms)
