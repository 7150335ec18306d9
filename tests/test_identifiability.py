"""What the measurements resolve: the greedy choice against the noise, with physical scales."""

from __future__ import annotations

import numpy as np
import pytest

import robokin
from robokin.calibration.identifiability import (
    RESOLVE,
    physical_scales,
    poorly_told_apart,
    resolvable,
    select,
)
from robokin.calibration.parameters import DHEntry, FrameAxis, Named, Placement, expand

REACH = 0.9  # [m]


def _orthonormal(m: int, k: int, seed: int) -> np.ndarray:
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(m, k)))
    return q


def _near_copy(outside: float) -> np.ndarray:
    """Weighted Jacobian (residuals over σ) of three parameters: a length ``a`` and an angle
    ``b`` well seen, and ``c`` (an angle) that repeats ``a`` but for a part ``outside`` long
    (per radian) that ``a`` and ``b`` cannot explain."""
    u = _orthonormal(60, 3, 1)
    a, b = 400.0 * u[:, 0], 300.0 * u[:, 1]
    c = 0.5 * a + outside * u[:, 2]
    return np.column_stack([a, b, c])


def test_a_direction_below_the_noise_is_dropped_and_one_above_is_kept() -> None:
    names, order, scales = ["a", "b", "c"], [0, 1, 2], [REACH, 1.0, 1.0]
    # c's own effect, given a and b, is 0.5 / σ per radian: a whole radian moves the fit by
    # half a noise unit, which no measurement resolves
    low = resolvable(_near_copy(0.5 * RESOLVE), names, order, scales)
    assert low.kept == (0, 1)
    ((k, dropped),) = low.dropped
    assert k == 2 and dropped.absorbed_by == ("a",)
    assert dropped.sentence() == "c: absorbed by a (to within the measurements' noise)"
    # twice the threshold: kept, and the exact test alone keeps both cases
    assert resolvable(_near_copy(2.0 * RESOLVE), names, order, scales).kept == (0, 1, 2)
    assert select(_near_copy(0.5 * RESOLVE), names, order).kept == (0, 1, 2)


def test_the_threshold_follows_the_noise() -> None:
    names, order, scales = ["a", "b", "c"], [0, 1, 2], [REACH, 1.0, 1.0]
    J = _near_copy(2.0 * RESOLVE)  # residuals over σ: resolved
    assert resolvable(J, names, order, scales).kept == (0, 1, 2)
    # the same poses measured four times as noisily: the residuals over 4σ
    assert resolvable(J / 4.0, names, order, scales).kept == (0, 1)


def test_physical_scales_not_column_norms_decide() -> None:
    # a length whose column is 1000 times shorter than the others' is still fully
    # independent (select keeps it at unit length); whether the noise hides it depends on
    # how far it can plausibly move: across the reach of a big arm it is seen, of a tiny one not
    u = _orthonormal(60, 2, 2)
    J = np.column_stack([3000.0 * u[:, 0], 3.0 * u[:, 1]])
    names, order = ["world.x", "joint2.d"], [0, 1]
    assert select(J, names, order).kept == (0, 1)
    # 3 / m over the noise: across a reach of 5 m that is 15 noise units (seen), of 0.1 m 0.3
    assert resolvable(J, names, order, [5.0, 5.0]).kept == (0, 1)
    tiny = resolvable(J, names, order, [0.1, 0.1])
    assert tiny.kept == (0,)
    ((_, d),) = tiny.dropped
    assert d.sentence() == "joint2.d: its effect on the measurements is below their noise"
    assert d.to_dict()["reason"] == "its effect on the measurements is below their noise"


def test_physical_scales_of_every_kind() -> None:
    table = robokin.load_table("anthropomorphic")
    kinds = [Named("l2"), DHEntry(2, "a"), DHEntry(2, "alpha"), DHEntry(1, "theta"),
             FrameAxis("world", "z"), FrameAxis("world", "yaw"), FrameAxis("marker", "x"),
             Placement("joint2", "y"), Placement("joint2", "pitch")]  # fmt: skip
    assert physical_scales(kinds, table, REACH) == [REACH, REACH, 1, 1, REACH, 1, REACH, REACH, 1]


def test_a_named_angle_and_a_prismatic_offset_get_their_own_scales() -> None:
    angled = robokin.parse_table(
        'name = "t"\nconvention = "standard"\n[parameters]\nbend = 0.1\nl = 0.5\n'
        '[[joints]]\ntype = "revolute"\na = "l"\nalpha = "bend"\nd = 0.0\ntheta = 0.0\n'
        "limits = [-3.0, 3.0]\n"
        '[[joints]]\ntype = "prismatic"\na = 0.0\nalpha = 0.0\nd = 0.0\ntheta = 0.0\n'
        "limits = [0.0, 0.5]\n"
    )
    kinds, _ = expand(["bend", "l", "offsets"], angled)
    assert [k.label for k in kinds] == ["bend", "l", "joint1.theta", "joint2.d"]
    assert physical_scales(kinds, angled, REACH) == [1.0, REACH, 1.0, REACH]


def test_poorly_told_apart_names_only_the_parameters_involved() -> None:
    u = _orthonormal(40, 4, 3)
    J = np.column_stack([u[:, 0], u[:, 1], u[:, 2], u[:, 2] + 1e-6 * u[:, 3]])
    assert poorly_told_apart(J, ["p", "q", "r", "s"], 1e4) == ["r", "s"]
    assert poorly_told_apart(J[:, :3], ["p", "q", "r"], 1e4) == []


@pytest.mark.parametrize("threshold", [1.0, RESOLVE, 100.0])
def test_an_exactly_redundant_column_is_dropped_whatever_the_threshold(threshold: float) -> None:
    u = _orthonormal(30, 2, 4)
    J = 1e6 * np.column_stack([u[:, 0], u[:, 1], u[:, 0] - 2.0 * u[:, 1]])
    chosen = resolvable(J, ["a", "b", "c"], [0, 1, 2], [1.0, 1.0, 1.0], threshold)
    assert chosen.kept == (0, 1)
    ((_, d),) = chosen.dropped
    assert d.sentence() == "c: absorbed by b and a"  # exact: no noise qualifier
