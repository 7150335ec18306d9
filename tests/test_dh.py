"""DH rows and products: robokin.model.dh against the SPEC §1 formulas written out in the test."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from dh_reference import (
    BUILTINS,
    PROPERTY,
    Arm,
    Row,
    Rz,
    Tz,
    arm_toml,
    arms,
    dh_A,
    random_q,
    reference_frames,
)
from hypothesis import given
from hypothesis import strategies as st

from robokin.kinematics.batch import fk_batch
from robokin.model.dh import Table, default_radius, dh_matrix, motion, split
from robokin.model.tables import load_table, parse_table

seeds = st.integers(0, 2**32 - 1)


@PROPERTY
@given(arms(), seeds)
def test_each_dh_matrix_and_its_split_match_the_formula(arm: Arm, seed: int) -> None:
    table = parse_table(arm_toml(arm))
    rng = np.random.default_rng(seed)
    for row, expected, q in zip(table.rows(), arm.rows, random_q(arm, rng, 1)[0], strict=True):
        A = dh_A(expected, q, arm.convention)
        np.testing.assert_allclose(dh_matrix(row, q, table.convention), A, rtol=0, atol=1e-14)
        # A_i = P_i M_i(q) S_i, with P_i = I (standard) or S_i = I (modified)
        P, S = split(row, table.convention)
        np.testing.assert_allclose(P @ motion(row, q) @ S, A, rtol=0, atol=1e-14)
        identity = P if table.convention == "standard" else S
        np.testing.assert_array_equal(identity, np.eye(4))


def dh_chain(table: Table, q: np.ndarray) -> list[np.ndarray]:
    """``[T_base_frame0, …, T_base_frameN, T_base_tool0]`` by direct DH products."""
    frames = [table.base_matrix()]
    for row, qi in zip(table.rows(), q, strict=True):
        frames.append(frames[-1] @ dh_matrix(row, float(qi), table.convention))
    return [*frames, frames[-1] @ table.tool_matrix()]


@PROPERTY
@given(arms(), seeds)
def test_chain_is_the_dh_product(arm: Arm, seed: int) -> None:
    table = parse_table(arm_toml(arm))
    q = random_q(arm, np.random.default_rng(seed), 1)[0]
    frames = dh_chain(table, q)
    expected = reference_frames(arm, q)
    names = ["frame0", *(f"frame{i}" for i in range(1, arm.n + 1)), "tool0"]
    expected.setdefault("frame0", np.eye(4))
    assert len(frames) == arm.n + 2
    batched = fk_batch(table, q[None], frames=True)[0]
    for name, T, B in zip(names, frames, batched, strict=True):
        np.testing.assert_allclose(T, expected[name], rtol=0, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(B, expected[name], rtol=0, atol=1e-12, err_msg=name)


def test_motion_is_about_or_along_z() -> None:
    arm = Arm(
        "m", "standard", (Row("revolute", 0, 0, 0, 0, -1, 1), Row("prismatic", 0, 0, 0, 0, -1, 1))
    )
    revolute, prismatic = parse_table(arm_toml(arm)).rows()
    np.testing.assert_allclose(motion(revolute, 0.7), Rz(0.7), rtol=0, atol=0)
    np.testing.assert_allclose(motion(prismatic, 0.7), Tz(0.7), rtol=0, atol=0)


def test_the_joint_variable_adds_to_theta_or_d() -> None:
    # theta = q + offset for a revolute row, d = q + offset for a prismatic one
    table = load_table("prp")
    rows = table.rows()
    T = dh_matrix(rows[0], 0.25, "standard")  # prismatic: slides 0.25 along z0
    assert T[2, 3] == pytest.approx(0.25, abs=1e-16)
    np.testing.assert_allclose(T[:2, 3], [0.4, 0.3], atol=1e-15)  # a = 0.5 at atan(3/4)
    T = dh_matrix(rows[1], math.pi / 2, "standard")  # revolute: x1 turns to y0
    np.testing.assert_allclose(T[:3, 0], [0, 1, 0], atol=1e-15)
    assert T[2, 3] == pytest.approx(0.2, abs=1e-16)


def test_default_radius_follows_the_segments() -> None:
    rows = load_table("anthropomorphic").rows()
    assert default_radius(rows) == pytest.approx(0.05 * 2.0)
    assert default_radius(load_table("prp").rows()) == pytest.approx(0.02)  # the floor


def test_table_edits_return_new_tables() -> None:
    table = load_table("rrrr")
    edited = table.with_joint_field(2, "a", 0.9)
    assert edited.rows()[2].a == 0.9 and table.rows()[2].a == 0.8
    moved = table.with_offset_xyz("tool", 2, 0.05)
    assert moved.tool_matrix()[2, 3] == 0.05 and table.tool is None
    lower, upper = table.limits()
    np.testing.assert_array_equal(lower, [-math.pi] * 4)
    np.testing.assert_array_equal(upper, [math.pi] * 4)
    q = np.array([0.1, -0.2, 0.3, -0.4])
    rows = BUILTINS["rrrr"].rows
    longer = Arm("rrrr", "standard", (*rows[:3], replace(rows[3], a=0.5)))
    np.testing.assert_allclose(
        dh_chain(table.with_parameters({"l4": 0.5}), q)[-1],
        reference_frames(longer, q)["tool0"],
        rtol=0,
        atol=1e-14,
    )
