"""The calibration's residual kernels (robokin.kinematics.batch.PointResiduals, tool_positions)
against the general step chain and fk_batch, on both backends; the factor of [J | r] by blocks and
from the Gram against the Gram of the whole Jacobian."""

from __future__ import annotations

import numpy as np
import pytest

import robokin
from robokin.calibration import residuals
from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.parameters import expand
from robokin.calibration.residuals import Residuals, fit_data
from robokin.calibration.simulation import simulate
from robokin.kinematics import batch

CASES = [
    ("anthropomorphic", ["l1", "l2", "l3", "base.z", "tool.x"]),
    ("prp", ["parameters", "joint2.alpha", "tool.y"]),
    ("ur5", ["dh"]),
]


def _arm(name: str) -> robokin.Table:
    table = robokin.load_table(name)
    if name == "anthropomorphic":  # a base and a tool with rotations, the tool translated
        text = robokin.model.tables.dump_table(table) + (
            "\n[base]\nxyz = [0.1, 0.2, 0.3]\nrpy = [0.1, 0.2, 0.3]\n"
            "[tool]\nxyz = [0.05, 0.0, 0.1]\nrpy = [0.0, 0.4, 0.0]\n"
        )
        table = robokin.parse_table(text)
    return table


def _setup(arm: str, names: list[str], n: int = 3000):
    table = _arm(arm)
    m = simulate(table, n, 0.001, seed=2)
    kinds, _ = expand(names, table)
    model = ParameterModel(table, kinds)
    v = model.start() + np.random.default_rng(3).normal(0.0, 0.01, len(kinds))
    return model, fit_data(m), v


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize(("arm", "names"), CASES)
def test_the_kernels_give_the_step_chains_residuals_and_normal_equations(
    arm: str, names: list[str], backend: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(batch.BACKEND_ENV, backend)
    model, data, v = _setup(arm, names)
    fast, general = Residuals(model, data, 2.0, 1.0), Residuals(model, data, 2.0, 1.0, True)
    point = fast._dh(v)
    assert point is not None  # the kernels take this case
    r, J = general.both(v)
    A = np.column_stack([J, r])
    out = np.empty((len(data.q), 3))
    G = point.gram(out)
    np.testing.assert_allclose(G, A.T @ A, rtol=1e-11, atol=1e-9)
    np.testing.assert_allclose(out.ravel(), r, atol=1e-12)
    r2, J2 = point.evaluate()
    np.testing.assert_allclose(r2.ravel(), r, atol=1e-12)
    np.testing.assert_allclose(J2.reshape(-1, J.shape[1]), J, atol=1e-11)
    # the tool positions alone are fk_batch's translations
    table = model.table_at(v)
    p = batch.tool_positions(table, data.q, trig=data.memo.get("trig"))
    np.testing.assert_allclose(p, batch.fk_batch(table, data.q)[:, :3, 3], atol=1e-12)


@pytest.mark.parametrize("gram", [True, False])
@pytest.mark.parametrize(("arm", "names"), CASES)
def test_the_factor_of_j_and_r_has_their_gram(
    arm: str, names: list[str], gram: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    if not gram:  # every factor by QR blocks, as for an ill-conditioned fit
        monkeypatch.setattr(residuals, "GRAM_CONDITION", 1.0)
    model, data, v = _setup(arm, names, n=9000)  # several blocks of factored
    r, J = Residuals(model, data, 1.0, 1.0, general=True).both(v)
    A = np.column_stack([J, r])
    out, R = Residuals(model, data, 1.0, 1.0).factored(v)
    np.testing.assert_allclose(out.ravel(), r, atol=1e-12)
    assert np.allclose(R, np.triu(R))
    np.testing.assert_allclose(R.T @ R, A.T @ A, rtol=1e-10, atol=1e-8)
    # over some samples only (the inliers of a robust fit): always by blocks
    keep = np.random.default_rng(1).uniform(size=len(data.q)) < 0.7
    A_kept = A.reshape(len(data.q), 3, -1)[keep].reshape(-1, A.shape[1])
    _, R_kept = Residuals(model, data, 1.0, 1.0).factored(v, keep)
    np.testing.assert_allclose(R_kept.T @ R_kept, A_kept.T @ A_kept, rtol=1e-10, atol=1e-8)
