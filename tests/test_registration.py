"""The set-up's closed-form start (robokin/calibration/registration.py): its alternation runs on
the samples' moments; here it is held to the same alternation done point by point, on noisy
points of several markers, where a wrong moment would move the fixed point."""

from __future__ import annotations

import numpy as np
import pytest

from robokin.calibration.registration import kabsch, register
from robokin.model.spatial import Array, rpy_to_matrix, transform


def _pointwise(
    tool: Array, measured: Array, fit_world: bool, fit_markers: bool
) -> tuple[Array, Array]:
    """The alternation of Kabsch registration and marker means on every point."""
    R, p = tool[:, :3, :3], tool[:, :3, 3]
    world, markers = np.eye(4), np.zeros((measured.shape[1], 3))
    for _ in range(200 if fit_markers else 1):
        predicted = p[:, None, :] + np.einsum("nij,kj->nki", R, markers)
        if fit_world:
            world = kabsch(predicted.reshape(-1, 3), measured.reshape(-1, 3))
        if not fit_markers:
            break
        R_w, t_w = world[:3, :3], world[:3, 3]
        new = np.zeros_like(markers)
        for n in range(len(tool)):
            for k in range(measured.shape[1]):
                new[k] += (R_w @ R[n]).T @ (measured[n, k] - t_w - R_w @ p[n])
        new /= len(tool)
        change = np.abs(new - markers).max()
        markers = new
        if change <= 1e-13 or not fit_world:
            break
    return world, markers


@pytest.mark.parametrize(("fit_world", "fit_markers"), [(True, True), (True, False), (False, True)])
def test_the_moments_give_the_pointwise_alternations_fixed_point(
    fit_world: bool, fit_markers: bool
) -> None:
    rng = np.random.default_rng(5)
    N, K = 300, 3
    tool = np.array([transform(rpy_to_matrix(rng.uniform(-3, 3, 3)), rng.normal(0.4, 0.3, 3))
                     for _ in range(N)])  # fmt: skip
    markers = rng.normal(0.0, 0.05, (K, 3))
    world = transform(rpy_to_matrix([0.3, -1.1, 2.5]), [1.2, -0.4, 0.7])
    points = tool[:, None, :3, 3] + np.einsum("nij,kj->nki", tool[:, :3, :3], markers)
    measured = points @ world[:3, :3].T + world[:3, 3] + rng.normal(0.0, 2e-3, (N, K, 3))
    found = register(tool, measured, np.zeros((K, 3)), fit_world=fit_world,
                     fit_markers=fit_markers)  # fmt: skip
    want_world, want_markers = _pointwise(tool, measured, fit_world, fit_markers)
    np.testing.assert_allclose(found.world, want_world, atol=1e-12)
    np.testing.assert_allclose(found.markers, want_markers, atol=1e-12)
    if fit_world and fit_markers:  # and it is the truth, to the noise
        np.testing.assert_allclose(found.world, world, atol=2e-3)
        np.testing.assert_allclose(found.markers, markers, atol=2e-3)
    predicted = tool[:, None, :3, 3] + np.einsum("nij,kj->nki", tool[:, :3, :3], found.markers)
    predicted = predicted @ found.world[:3, :3].T + found.world[:3, 3]
    rms = np.sqrt(np.mean(np.sum((predicted - measured) ** 2, axis=2)))
    assert found.rms == pytest.approx(rms, rel=1e-12)
