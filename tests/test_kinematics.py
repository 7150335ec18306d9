"""Pinocchio kinematics of the generated URDF against DH products and SPEC §2's closed forms."""

from __future__ import annotations

import math
import sys

import numpy as np
import pinocchio as pin
import pytest
from dh_reference import (
    BUILTINS,
    PROPERTY,
    Arm,
    arm_toml,
    arms,
    random_arm,
    random_q,
    reference_frames,
)
from hypothesis import given
from hypothesis import strategies as st

import robokin
from robokin.errors import RobokinError
from robokin.kinematics.reference import (
    build_model,
    check_q,
    dh_frames,
    fk,
    fk_loop,
    frame_names,
    frame_placements,
    jacobian,
    limit_violations,
)
from robokin.model.tables import BUILTIN_ARMS, load_table, parse_table

CONFIGURATIONS = 200


def anthropomorphic_closed_form(q: np.ndarray, l1: float, l2: float, l3: float) -> np.ndarray:
    """SPEC §2, typed in: T_3^0 of the anthropomorphic arm."""
    c1, s1 = math.cos(q[0]), math.sin(q[0])
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    c23, s23 = math.cos(q[1] + q[2]), math.sin(q[1] + q[2])
    T = np.eye(4)
    T[:3, :3] = [[c1 * c23, -c1 * s23, s1], [s1 * c23, -s1 * s23, -c1], [s23, c23, 0.0]]
    T[:3, 3] = [c1 * (l3 * c23 + l2 * c2), s1 * (l3 * c23 + l2 * c2), l3 * s23 + l2 * s2 + l1]
    return T


def rrrr_closed_form(q: np.ndarray, l1: float, l2: float, l3: float, l4: float) -> np.ndarray:
    """SPEC §2, typed in: T_4^0 of the rrrr arm."""
    c1, s1 = math.cos(q[0]), math.sin(q[0])
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    c23, s23 = math.cos(q[1] + q[2]), math.sin(q[1] + q[2])
    c234, s234 = math.cos(q[1] + q[2] + q[3]), math.sin(q[1] + q[2] + q[3])
    r = l4 * c234 + l3 * c23 + l2 * c2
    T = np.eye(4)
    T[:3, :3] = [[c1 * c234, -c1 * s234, s1], [s1 * c234, -s1 * s234, -c1], [s234, c234, 0.0]]
    T[:3, 3] = [c1 * r, s1 * r, l4 * s234 + l3 * s23 + l2 * s2 + l1]
    return T


CLOSED_FORMS = {
    "anthropomorphic": lambda q: anthropomorphic_closed_form(q, 2.0, 2.0, 2.0),
    "rrrr": lambda q: rrrr_closed_form(q, 0.4, 1.0, 0.8, 0.3),
}


def expected_bodies(n: int, base: bool) -> set[str]:
    names = {"base_link", "tool0"} | {f"link{i}" for i in range(1, n + 1)}
    names |= {f"frame{i}" for i in range(0 if base else 1, n + 1)}
    return names


@pytest.mark.parametrize("name", BUILTIN_ARMS)
def test_builtin_frames_are_the_dh_product(name: str) -> None:
    table, spec = load_table(name), BUILTINS[name]
    rng = np.random.default_rng(20261214)
    worst = 0.0
    for q in random_q(spec, rng, CONFIGURATIONS):
        placements = frame_placements(table, q)
        assert set(placements) == expected_bodies(spec.n, base=False)
        for frame, T in reference_frames(spec, q).items():
            worst = max(worst, float(np.abs(placements[frame] - T).max()))
    assert worst <= 1e-12


@pytest.mark.parametrize("name", sorted(CLOSED_FORMS))
def test_builtin_tool_pose_is_the_closed_form(name: str) -> None:
    table = load_table(name)
    rng = np.random.default_rng(7)
    for q in random_q(BUILTINS[name], rng, CONFIGURATIONS):
        np.testing.assert_allclose(fk(table, q), CLOSED_FORMS[name](q), rtol=0, atol=1e-12)


def test_closed_form_holds_at_the_limits_and_zero() -> None:
    table = load_table("anthropomorphic")
    for q in ([0, 0, 0], [math.pi, -math.pi, math.pi], [-math.pi / 2, math.pi / 2, 0]):
        np.testing.assert_allclose(
            fk(table, q), CLOSED_FORMS["anthropomorphic"](np.array(q, float)), atol=1e-12
        )
    # at q = 0 the arm stretches out along x0 at height l1: [l2 + l3, 0, l1]
    np.testing.assert_allclose(fk(table, [0, 0, 0])[:3, 3], [4.0, 0.0, 2.0], atol=1e-15)


def test_ur5_tool0_at_zero_is_the_published_one() -> None:
    # the UR5's published position of tool0 at q = 0 (docs/calibration.md, "Calibrating a real arm")
    T = fk(load_table("ur5"), np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [-0.81725, -0.19145, -0.005491], rtol=0, atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)


@PROPERTY
@given(arms(), st.integers(0, 2**32 - 1))
def test_random_tables_round_trip_through_the_urdf(arm: Arm, seed: int) -> None:
    table = parse_table(arm_toml(arm))
    for q in random_q(arm, np.random.default_rng(seed), 3):
        placements = frame_placements(table, q)
        assert set(placements) == expected_bodies(arm.n, base=arm.base is not None)
        for frame, T in reference_frames(arm, q).items():
            np.testing.assert_allclose(placements[frame], T, rtol=0, atol=1e-12, err_msg=frame)


def test_fk_api_and_dh_frames_agree() -> None:
    arm = random_arm(
        np.random.default_rng(3), 5, "modified", base_pitch=math.pi / 2, tool_pitch=None
    )
    table = parse_table(arm_toml(arm))
    Q = random_q(arm, np.random.default_rng(4), 6)
    assert frame_names(table) == [
        "frame0",
        "frame1",
        "frame2",
        "frame3",
        "frame4",
        "frame5",
        "tool0",
    ]
    for q in Q:
        frames = dh_frames(table, q)
        assert [name for name, _ in frames] == frame_names(table)
        expected = reference_frames(arm, q)
        for name, T in frames:
            np.testing.assert_allclose(T, expected[name], atol=1e-12)
        np.testing.assert_allclose(robokin.fk(table, q), expected["tool0"], atol=1e-12)
    np.testing.assert_allclose(fk_loop(table, Q), [fk(table, q) for q in Q], atol=0)


def test_build_model_follows_the_contract() -> None:
    table = load_table("prp")
    model = build_model(table)
    assert isinstance(model, pin.Model)
    assert model.nq == model.nv == 3
    assert list(model.names)[1:] == ["joint1", "joint2", "joint3"]
    lower, upper = table.limits()
    np.testing.assert_array_equal(model.lowerPositionLimit, lower)
    np.testing.assert_array_equal(model.upperPositionLimit, upper)
    for name in ("base_link", "frame1", "frame2", "frame3", "tool0"):
        assert model.existFrame(name)
    # a copy: editing it must not change what robokin computes next
    model.jointPlacements[1] = pin.SE3(np.eye(3), np.array([5.0, 0.0, 0.0]))
    np.testing.assert_allclose(
        fk(table, [0.1, 0.2, 0.3]),
        reference_frames(BUILTINS["prp"], [0.1, 0.2, 0.3])["tool0"],
        atol=1e-12,
    )


def _jacobian_by_differences(table, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    J = np.empty((6, table.n))
    for j in range(table.n):
        step = np.zeros(table.n)
        step[j] = h
        plus, minus = fk(table, q + step), fk(table, q - step)
        J[:3, j] = (plus[:3, 3] - minus[:3, 3]) / (2 * h)
        # dR/dq · Rᵀ = S(ω): the angular velocity per unit joint speed
        W = (plus[:3, :3] - minus[:3, :3]) / (2 * h) @ fk(table, q)[:3, :3].T
        J[3:, j] = [W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]
        J[3:, j] /= 2
    return J


@pytest.mark.parametrize("name", [*BUILTIN_ARMS, "random-standard", "random-modified"])
def test_jacobian_matches_finite_differences(name: str) -> None:
    rng = np.random.default_rng(11)
    if name in BUILTINS:
        spec, table = BUILTINS[name], load_table(name)
    else:
        convention = name.split("-")[1]
        spec = random_arm(rng, 6, convention, base_pitch=-math.pi / 2, tool_pitch=None)
        table = parse_table(arm_toml(spec))
    for q in random_q(spec, rng, 10):
        J = jacobian(table, q)
        assert J.shape == (6, table.n)
        np.testing.assert_allclose(J, _jacobian_by_differences(table, q), rtol=0, atol=1e-7)


def test_jacobian_columns_of_the_prp_arm() -> None:
    # a prismatic joint moves tool0 along its axis and does not turn it
    table = load_table("prp")
    q = np.array([0.3, 0.7, 0.2])
    J = jacobian(table, q)
    np.testing.assert_allclose(J[:3, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(J[3:, 0], 0, atol=1e-15)
    np.testing.assert_allclose(J[:3, 2], fk(table, q)[:3, 2], atol=1e-15)  # along z2
    np.testing.assert_allclose(J[3:, 1], [0, 0, 1], atol=1e-15)  # joint 2 turns about z1 = z0


@pytest.mark.parametrize(
    ("q", "message"),
    [
        ([0.0, 0.0], "expected 3 joint values, got 2"),
        ([0.0, 0.0, 0.0, 0.0], "got 4"),
        (["a", 0.0, 0.0], "must be numbers"),
        ([float("nan"), 0.0, 0.0], "finite"),
        ([float("inf"), 0.0, 0.0], "finite"),
    ],
)
def test_bad_joint_values_are_refused(q: list, message: str) -> None:
    table = load_table("anthropomorphic")
    for function in (check_q, fk, frame_placements, jacobian):
        with pytest.raises(RobokinError, match=message):
            function(table, q)


def test_limit_violations_are_plain_sentences() -> None:
    table = load_table("prp")
    assert limit_violations(table, [0.5, 0.0, 0.25]) == []
    assert limit_violations(table, [0.0, -math.pi, 0.5]) == []  # the limits themselves are in
    (sentence,) = limit_violations(table, [1.5, 0.0, 0.25])
    assert sentence == "q1 = 1.5 is outside joint1's limits [0.0, 1.0]"
    assert len(limit_violations(table, [-0.1, 4.0, 0.6])) == 3


def test_fk_takes_names_and_paths_and_warns_about_limits(tmp_path) -> None:
    table = load_table("anthropomorphic")
    q = [0.3, 0.5, -0.4]
    path = tmp_path / "arm.toml"
    with open(table.source) as source:  # the built-in arm's own file
        path.write_text(source.read())
    expected = fk(table, q)
    np.testing.assert_array_equal(fk("anthropomorphic", q), expected)
    np.testing.assert_array_equal(fk(path, q), expected)
    np.testing.assert_array_equal(fk(str(path), q), expected)
    with pytest.warns(UserWarning, match=r"q2 = 4\.0 is outside joint2's limits"):
        fk(table, [0.0, 4.0, 0.0])


def test_fk_from_several_threads_agrees_with_one() -> None:
    import concurrent.futures

    table = load_table("ur5")
    Q = random_q(BUILTINS["ur5"], np.random.default_rng(21), 400)
    expected = np.array([fk(table, q) for q in Q])

    def run(rows: np.ndarray) -> np.ndarray:
        return np.array([fk(table, q) for q in rows])

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads often, so that shared state would show
    try:
        with concurrent.futures.ThreadPoolExecutor(4) as pool:
            parts = list(pool.map(run, np.array_split(Q, 8)))
    finally:
        sys.setswitchinterval(interval)
    np.testing.assert_array_equal(np.concatenate(parts), expected)


def test_dir_of_the_package_shows_the_api_only() -> None:
    names = dir(robokin)
    assert names == sorted(robokin.__all__)
    assert {"fk", "calibrate", "load_table", "ik"} <= set(names)
    assert not {"annotations", "importlib", "Any"} & set(names)
