"""``robokin convert``: standard ↔ modified DH keeps tool0 and every joint axis."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from dh_reference import PROPERTY, Arm, arm_toml, arms, random_arm
from hypothesis import given
from hypothesis import strategies as st

from robokin.cli import main
from robokin.errors import TableError
from robokin.kinematics.reference import fk, frame_placements
from robokin.model.convert import convert
from robokin.model.dh import Table
from robokin.model.spatial import rot_x, transform
from robokin.model.tables import BUILTIN_ARMS, dump_table, load_table, parse_table

OTHER = {"standard": "modified", "modified": "standard"}


def _assert_same_motion(first: Table, second: Table, Q: np.ndarray) -> None:
    """Same tool0 pose and same joint axes (link i's z axis is joint i's) at every q."""
    for q in Q:
        np.testing.assert_allclose(fk(second, q), fk(first, q), atol=1e-12)
        a, b = frame_placements(first, q), frame_placements(second, q)
        for i in range(1, first.n + 1):
            np.testing.assert_allclose(b[f"link{i}"][:3, 2], a[f"link{i}"][:3, 2], atol=1e-12)
            offset = b[f"link{i}"][:3, 3] - a[f"link{i}"][:3, 3]
            assert np.linalg.norm(np.cross(offset, a[f"link{i}"][:3, 2])) < 1e-12


def _random_q(table: Table, rng: np.random.Generator, count: int = 4) -> np.ndarray:
    lower, upper = table.limits()
    return rng.uniform(lower, upper, size=(count, table.n))


@PROPERTY
@given(arms(), st.integers(0, 2**32 - 1))
def test_conversion_keeps_tool0_and_joint_axes(arm: Arm, seed: int) -> None:
    table = parse_table(arm_toml(arm))
    converted, _ = convert(table, OTHER[table.convention])
    assert converted.convention == OTHER[table.convention]
    # Written out and read back, as the command does.
    converted = parse_table(dump_table(converted))
    rng = np.random.default_rng(seed)
    _assert_same_motion(table, converted, _random_q(table, rng))
    back, _ = convert(converted, table.convention)
    _assert_same_motion(table, back, _random_q(table, rng))


@pytest.mark.parametrize("seed", range(16))
def test_conversion_of_seeded_random_arms_with_base_and_tool(seed: int) -> None:
    """Every joint count, convention and joint type, with random base and tool offsets (the
    hypothesis strategy above rarely draws a tool after a nonzero last a)."""
    rng = np.random.default_rng(seed)
    arm = random_arm(rng, n=seed % 7 + 1, convention=("standard", "modified")[seed % 2],
                     base_pitch=None, tool_pitch=None)  # fmt: skip
    table = parse_table(arm_toml(arm))
    converted, _ = convert(table, OTHER[table.convention])
    _assert_same_motion(table, parse_table(dump_table(converted)), _random_q(table, rng))


@pytest.mark.parametrize("arm", BUILTIN_ARMS)
def test_standard_frame_i_is_modified_frame_i_then_x_screw(arm: str) -> None:
    """T_i^0 (standard) = T_i^0 (modified) · Tx(a_i) Rx(alpha_i); T_N^0 and tool0 agree when
    the last row has a = alpha = 0 (prp) and otherwise the tool takes the X screw."""
    table = load_table(arm)
    modified, _ = convert(table, "modified")
    rows = table.rows()
    for q in _random_q(table, np.random.default_rng(3)):
        std, mod = frame_placements(table, q), frame_placements(modified, q)
        for i, row in enumerate(rows, start=1):
            screw = transform(rot_x(row.alpha), (row.a, 0.0, 0.0))
            np.testing.assert_allclose(mod[f"frame{i}"] @ screw, std[f"frame{i}"], atol=1e-12)
        np.testing.assert_allclose(mod["tool0"], std["tool0"], atol=1e-12)
        if rows[-1].a == 0.0 and rows[-1].alpha == 0.0:
            np.testing.assert_allclose(mod[f"frame{table.n}"], std[f"frame{table.n}"], atol=1e-12)
    assert (modified.tool is None) == (rows[-1].a == 0.0 and rows[-1].alpha == 0.0)


def test_named_parameters_stay_named() -> None:
    """A converted table still follows its parameters: the calibration can fit it."""
    tool = '[tool]\nxyz = ["l4 / 2", 0.1, "l1"]\nrpy = [0.3, 0.0, 0.0]\n\n[parameters]'
    text = Path(load_table("rrrr").source).read_text().replace("[parameters]", tool)
    table = parse_table(text)
    converted, notes = convert(table, "modified")
    assert notes == []
    assert converted.tool is not None and converted.tool.xyz[0].names == {"l4"}
    changed = {"l1": 0.55, "l2": 1.2, "l3": 0.6, "l4": 0.45}
    q = np.array([0.4, -1.0, 0.7, 1.9])
    np.testing.assert_allclose(
        fk(converted.with_parameters(changed), q), fk(table.with_parameters(changed), q), atol=1e-12
    )
    assert not np.allclose(fk(table.with_parameters(changed), q), fk(table, q))


def test_modified_to_standard_moves_the_first_x_screw_into_the_base() -> None:
    text = """name = "m"
convention = "modified"
[parameters]
a0 = 0.25
[base]
xyz = [0.1, 0.2, 0.3]
rpy = [0.4, 0.5, 0.6]
[[joints]]
type = "revolute"
a = "a0"
alpha = "pi / 3"
d = 0.2
theta = 0.1
limits = [-1.0, 1.0]
"""
    table = parse_table(text)
    converted, _ = convert(table, "standard")
    assert converted.joints[0].a.evaluate() == 0.0 and converted.joints[0].alpha.evaluate() == 0.0
    assert converted.base is not None and "a0" in converted.base.xyz[0].names
    _assert_same_motion(table, converted, np.array([[-0.9], [0.0], [0.8]]))


def test_cli_convert(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "anthropomorphic_modified.toml"
    assert main(["convert", "anthropomorphic", "--to", "modified", "-o", str(out)]) == 0
    assert "modified DH" in capsys.readouterr().out
    table = load_table(out)
    assert table.convention == "modified" and table.params == {"l1": 2.0, "l2": 2.0, "l3": 2.0}
    q = np.array([0.3, 1.2, -0.5])
    np.testing.assert_allclose(fk(table, q), fk(load_table("anthropomorphic"), q), atol=1e-12)
    # Bad input: one line, status 2, nothing written.
    bad = tmp_path / "bad.toml"
    bad.write_text('convention = "sideways"\n')
    assert main(["convert", str(bad), "--to", "standard", "-o", str(tmp_path / "x.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"robokin: error: {bad}:1:")
    assert not (tmp_path / "x.toml").exists()


def test_an_unknown_convention_is_a_table_error_naming_the_argument() -> None:
    with pytest.raises(TableError, match=r'^to must be "standard" or "modified"') as info:
        convert(load_table("prp"), "craig")
    assert (info.value.value, info.value.arguments) == ("craig", ("to",))
