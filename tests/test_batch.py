"""Batched kinematics (both backends) against Pinocchio, and its DH-entry derivatives."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from batch_checks import BACKENDS, check_derivatives, pinocchio_frames, positions
from dh_reference import BUILTINS, PROPERTY, Arm, arm_toml, arms, random_arm, random_q
from hypothesis import given
from hypothesis import strategies as st

import robokin.kinematics.batch as batch
from robokin.errors import RobokinError
from robokin.kinematics.batch import fk_batch, positions_and_jacobian
from robokin.model.tables import BUILTIN_ARMS, load_table, parse_table

PUMA = Path(__file__).resolve().parents[1] / "data" / "puma560.toml"


def _table_and_q(arm: Arm, seed: int, count: int):
    return parse_table(arm_toml(arm)), random_q(arm, np.random.default_rng(seed), count)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("name", [*BUILTIN_ARMS, "puma560"])
def test_builtin_arms_and_the_puma_agree_with_pinocchio(name: str, backend: str) -> None:
    table = load_table(PUMA if name == "puma560" else name)
    lower, upper = table.limits()
    Q = np.random.default_rng(3).uniform(lower, upper, size=(100, table.n))
    frames = fk_batch(table, Q, frames=True, backend=backend)
    tools = fk_batch(table, Q, backend=backend)
    assert frames.shape == (100, table.n + 2, 4, 4) and tools.shape == (100, 4, 4)
    for k, q in enumerate(Q):
        np.testing.assert_allclose(frames[k], pinocchio_frames(table, q), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(tools, frames[:, -1])


@PROPERTY
@given(arms(), st.integers(0, 2**32 - 1))
def test_random_batches_agree_with_pinocchio(arm: Arm, seed: int) -> None:
    table, Q = _table_and_q(arm, seed, 4)
    reference = np.stack([pinocchio_frames(table, q) for q in Q])
    for backend in BACKENDS:
        frames = fk_batch(table, Q, frames=True, backend=backend)
        np.testing.assert_allclose(frames, reference, rtol=0, atol=1e-12, err_msg=backend)
        tools = fk_batch(table, Q, backend=backend)
        np.testing.assert_allclose(tools, frames[:, -1], rtol=0, atol=1e-15, err_msg=backend)


def test_chunks_do_not_change_the_result(monkeypatch: pytest.MonkeyPatch) -> None:
    arm = random_arm(np.random.default_rng(8), 4, "modified", base_pitch=None, tool_pitch=None)
    table, Q = _table_and_q(arm, 9, 23)
    whole = (
        fk_batch(table, Q, frames=True, backend="numpy"),
        positions_and_jacobian(table, Q, backend="numpy"),
    )
    monkeypatch.setattr(batch, "CHUNK", 5)  # 23 = 4 full chunks and a partial one
    np.testing.assert_array_equal(fk_batch(table, Q, frames=True, backend="numpy"), whole[0])
    chunked = positions_and_jacobian(table, Q, backend="numpy")
    for part, reference in zip(chunked, whole[1], strict=True):
        np.testing.assert_array_equal(part, reference)


def test_bad_shapes_are_refused() -> None:
    table = load_table("rrrr")
    for Q in (np.zeros(4), np.zeros((3, 3)), np.zeros((2, 4, 1))):
        with pytest.raises(RobokinError, match=r"\(N, 4\)"):
            fk_batch(table, Q)
        with pytest.raises(RobokinError):
            positions_and_jacobian(table, Q)
    assert fk_batch(table, np.zeros((0, 4))).shape == (0, 4, 4)
    with pytest.raises(RobokinError, match="backend"):
        fk_batch(table, np.zeros((1, 4)), backend="fortran")


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("case", ["anthropomorphic", "prp", "standard", "modified"])
def test_dh_entry_derivatives_match_finite_differences(case: str, backend: str) -> None:
    rng = np.random.default_rng(13)
    if case in BUILTINS:
        spec = BUILTINS[case]
        table = load_table(case)
    else:
        spec = random_arm(rng, 5, case, base_pitch=math.pi / 2, tool_pitch=-math.pi / 2)
        table = parse_table(arm_toml(spec))
    check_derivatives(table, random_q(spec, rng, 8), backend)


@pytest.mark.parametrize("backend", BACKENDS)
def test_rows_override_and_contraction(backend: str) -> None:
    table = load_table("rrrr")
    Q = random_q(BUILTINS["rrrr"], np.random.default_rng(17), 6)
    longer = table.with_parameters({"l3": 1.1})
    p, J_dh, _ = positions_and_jacobian(table, Q, rows=longer.rows(), backend=backend)
    np.testing.assert_allclose(p, positions(longer, Q), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(J_dh, positions_and_jacobian(longer, Q, backend=backend)[1])
    # contracting with dDH/dparam gives the parameter Jacobian: here d p / d (l2, l3)
    contract = np.zeros((4, 4, 2))
    contract[1, 0, 0] = 1.0  # a_2 = l2
    contract[2, 0, 1] = 1.0  # a_3 = l3
    _, J_params, _ = positions_and_jacobian(table, Q, contract=contract, backend=backend)
    assert J_params.shape == (6, 3, 2)
    np.testing.assert_allclose(
        J_params,
        np.einsum("nxik,ikp->nxp", positions_and_jacobian(table, Q, backend=backend)[1], contract),
        atol=1e-15,
    )
    h = 1e-6
    for j, name in enumerate(("l2", "l3")):
        value = table.params[name]
        plus = positions(table.with_parameters({name: value + h}), Q)
        minus = positions(table.with_parameters({name: value - h}), Q)
        np.testing.assert_allclose(J_params[:, :, j], (plus - minus) / (2 * h), atol=1e-8)
