"""``robokin dh``: DH tables recovered from URDFs reproduce the URDF's frames."""

from __future__ import annotations

import math
import re
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from dh_reference import PROPERTY, Arm, arm_toml, arms, random_arm
from hypothesis import given
from hypothesis import strategies as st

from robokin.cli import main
from robokin.kinematics.reference import fk, frame_placements
from robokin.model.tables import BUILTIN_ARMS, load_table, parse_table
from robokin.urdf.examples import EXAMPLE_ROBOTS, robots_folder
from robokin.urdf.read import read_chain
from robokin.urdf.to_dh import urdf_to_table
from robokin.urdf.write import to_urdf


def _well_conditioned(arm: Arm) -> bool:
    """No nearly-zero lengths or nearly-parallel axes: those have no accurate DH form."""
    for row in arm.rows:
        if any(0.0 < abs(v) < 1e-6 for v in (row.a, row.d)):
            return False
        if 1e-12 < abs(math.sin(row.alpha)) < 1e-3:
            return False
    return True


def _recover(table_text: str, convention: str, folder: Path, **kwargs: str):
    path = folder / "arm.urdf"
    path.write_text(to_urdf(parse_table(table_text)))
    return urdf_to_table(path, convention=convention, **kwargs)


def _axes(table, q) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each joint's axis in base_link, from Pinocchio: (a point on it, its direction)."""
    placements = frame_placements(table, q)
    return [(placements[f"link{i}"][:3, 3], placements[f"link{i}"][:3, 2])
            for i in range(1, table.n + 1)]  # fmt: skip


def _assert_same_axes(first, second) -> None:
    for (p1, u1), (p2, u2) in zip(first, second, strict=True):
        np.testing.assert_allclose(u2, u1, atol=1e-9)
        assert np.linalg.norm(np.cross(p2 - p1, u1)) < 1e-9  # p2 lies on the first axis


@PROPERTY
@given(arms().filter(_well_conditioned), st.sampled_from(("standard", "modified")),
       st.integers(0, 2**32 - 1))  # fmt: skip
def test_table_urdf_table_urdf_keeps_tool0_and_joint_axes(arm: Arm, convention: str, seed: int):
    original = parse_table(arm_toml(arm))
    with tempfile.TemporaryDirectory() as folder:
        recovered = _recover(arm_toml(arm), convention, Path(folder))
    table = recovered.table
    assert table.convention == convention and table.n == original.n
    assert [j.type for j in table.joints] == [j.type for j in original.joints]
    np.testing.assert_array_equal(table.limits()[0], original.limits()[0])
    np.testing.assert_array_equal(table.limits()[1], original.limits()[1])
    assert recovered.max_error < 1e-9
    rng = np.random.default_rng(seed)
    lower, upper = original.limits()
    for q in rng.uniform(lower, upper, size=(3, original.n)):
        np.testing.assert_allclose(fk(table, q), fk(original, q), atol=1e-9)
        _assert_same_axes(_axes(original, q), _axes(table, q))


@pytest.mark.parametrize("seed", range(14))
def test_seeded_random_arms_with_base_and_tool_round_trip(seed: int, tmp_path: Path) -> None:
    """Every joint count and both conventions (in and out), with random base and tool."""
    rng = np.random.default_rng(100 + seed)
    arm = random_arm(rng, n=seed % 7 + 1, convention=("standard", "modified")[seed % 2],
                     base_pitch=None, tool_pitch=None)  # fmt: skip
    assert _well_conditioned(arm)
    original = parse_table(arm_toml(arm))
    recovered = _recover(arm_toml(arm), ("standard", "modified")[seed // 7], tmp_path)
    lower, upper = original.limits()
    for q in rng.uniform(lower, upper, size=(3, original.n)):
        np.testing.assert_allclose(fk(recovered.table, q), fk(original, q), atol=1e-9)
        _assert_same_axes(_axes(original, q), _axes(recovered.table, q))


@pytest.mark.parametrize("arm", BUILTIN_ARMS)
def test_builtin_arms_come_back_row_for_row(arm: str, tmp_path: Path) -> None:
    """Their tables already follow the documented choices, so recovery returns them."""
    original = load_table(arm)
    recovered = _recover(Path(original.source).read_text(), "standard", tmp_path).table
    assert recovered.base is None and recovered.tool is None
    for mine, theirs in zip(recovered.rows(), original.rows(), strict=True):
        for key in ("type", "a", "alpha", "d", "theta", "lower", "upper"):
            assert getattr(mine, key) == pytest.approx(getattr(theirs, key), abs=1e-12), key


def test_degenerate_axes_are_reported(tmp_path: Path) -> None:
    text = Path(load_table("anthropomorphic").source).read_text()
    notes = _recover(text, "standard", tmp_path).notes
    assert any("joints 1 and 2" in n and "intersecting" in n for n in notes)
    assert any("joints 2 and 3" in n and "parallel" in n for n in notes)
    assert not any("joints 1 and 2" in n and "parallel" in n for n in notes)


# ---------------------------------------------------------------------------- real robots


def _robot(relative: str) -> Path:
    return robots_folder() / relative  # example-robot-data is one of robokin's dependencies


ROBOTS = {
    "ur5": ("ur_description/urdf/ur5_robot.urdf", None, None, "tool0"),
    "panda": ("panda_description/urdf/panda.urdf", None, "panda_hand_tcp", "panda_hand_tcp"),
}


@pytest.mark.parametrize("convention", ["standard", "modified"])
@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_real_robot_tip_is_reproduced(robot: str, convention: str) -> None:
    relative, base, tip, tip_frame = ROBOTS[robot]
    path = _robot(relative)
    recovered = urdf_to_table(path, base=base, tip=tip, convention=convention)
    table = recovered.table
    model = pin.buildModelFromUrdf(str(path))  # kinematics only: meshes are not needed
    data = model.createData()
    names = [j.name for j in recovered.chain.joints]
    assert table.n == len(names) == (6 if robot == "ur5" else 7)
    base_frame = model.getFrameId(recovered.chain.base)
    rng = np.random.default_rng(7)
    lower, upper = table.limits()
    for _ in range(20):
        q = rng.uniform(np.maximum(lower, -math.pi), np.minimum(upper, math.pi))
        full = pin.neutral(model)
        for name, value in zip(names, q, strict=True):
            joint = model.joints[model.getJointId(name)]
            if joint.nq == 2:  # continuous: cos, sin
                full[joint.idx_q : joint.idx_q + 2] = math.cos(value), math.sin(value)
            else:
                full[joint.idx_q] = value
        pin.framesForwardKinematics(model, data, full)
        expected = data.oMf[base_frame].inverse() * data.oMf[model.getFrameId(tip_frame)]
        np.testing.assert_allclose(fk(table, q), expected.homogeneous, atol=1e-9)
    # The URDF's limits carry over.
    for name, lo, hi in zip(names, lower, upper, strict=True):
        joint_id = model.getJointId(name)
        idx = model.joints[joint_id].idx_q
        assert (lo, hi) == (model.lowerPositionLimit[idx], model.upperPositionLimit[idx])


def test_panda_modified_table_is_frankas(tmp_path: Path) -> None:
    """Franka's published Craig parameters, which the documented choices reproduce; the
    flange offset (0.107 m) lands in d7, since frame 7 goes to the tip's foot on axis 7."""
    table = urdf_to_table(_robot(ROBOTS["panda"][0]), tip="panda_link8",
                          convention="modified").table  # fmt: skip
    rows = table.rows()
    half = math.pi / 2
    assert [r.a for r in rows] == pytest.approx([0, 0, 0, 0.0825, -0.0825, 0, 0.088], abs=1e-12)
    assert [r.alpha for r in rows] == pytest.approx(
        [0, -half, half, half, -half, half, half], abs=1e-12
    )
    assert [r.d for r in rows] == pytest.approx([0.333, 0, 0.316, 0, 0.384, 0, 0.107], abs=1e-12)
    assert [r.theta for r in rows] == [0.0] * 7
    assert table.base is None and table.tool is None


# ---------------------------------------------------------------------------- the command


def test_cli_writes_a_loadable_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    urdf = tmp_path / "rrrr.urdf"
    urdf.write_text(to_urdf(load_table("rrrr")))
    out = tmp_path / "rrrr_modified.toml"
    assert main(["dh", str(urdf), "--convention", "modified", "-o", str(out)]) == 0
    captured = capsys.readouterr()
    assert "parallel axes" in captured.err and captured.err.startswith("robokin: warning:")
    assert "4 joints" in captured.out
    table = load_table(out)
    assert table.convention == "modified"
    q = np.array([0.3, -0.7, 1.1, 0.4])
    np.testing.assert_allclose(fk(table, q), fk(load_table("rrrr"), q), atol=1e-12)


def test_base_and_tip_choose_a_sub_chain(tmp_path: Path) -> None:
    urdf = tmp_path / "rrrr.urdf"
    urdf.write_text(to_urdf(load_table("rrrr")))
    chain = read_chain(urdf, base="link1", tip="frame3")
    assert [j.name for j in chain.joints] == ["joint2", "joint3"]
    table = urdf_to_table(urdf, base="link1", tip="frame3").table
    full = frame_placements(load_table("rrrr"), [0.2, 0.5, -0.4, 0.0])
    expected = np.linalg.inv(full["link1"]) @ full["frame3"]
    np.testing.assert_allclose(fk(table, [0.5, -0.4]), expected, atol=1e-12)


_ODD_AXES = """<?xml version="1.0"?>
<robot name="odd">
  <link name="root"/><link name="l1"/><link name="l1b"/><link name="l2"/><link name="l3"/>
  <link name="hand"/>
  <joint name="spin" type="continuous">
    <parent link="root"/><child link="l1"/>
    <origin xyz="0.1 -0.2 0.3" rpy="0.4 -0.5 0.6"/><axis xyz="0 1 0"/>
  </joint>
  <joint name="bracket" type="fixed">
    <parent link="l1"/><child link="l1b"/><origin xyz="0.2 0 0.05" rpy="0 1.2 0"/>
  </joint>
  <joint name="slide" type="prismatic">
    <parent link="l1b"/><child link="l2"/>
    <origin xyz="0 0.3 0" rpy="0.7 0 0"/><axis xyz="2 2 0"/>
    <limit lower="-0.1" upper="0.4" effort="30" velocity="0.5"/>
  </joint>
  <joint name="bend" type="revolute">
    <parent link="l2"/><child link="l3"/>
    <origin xyz="0.25 0 0" rpy="0 0 0"/><axis xyz="0 0 -1"/>
    <limit lower="-1.0" upper="2.0" effort="0" velocity="1"/>
  </joint>
  <joint name="flange" type="fixed">
    <parent link="l3"/><child link="hand"/><origin xyz="0 0.1 0.2" rpy="0.3 0.2 0.1"/>
  </joint>
</robot>
"""


@pytest.mark.parametrize("convention", ["standard", "modified"])
def test_any_origins_and_axes(tmp_path: Path, convention: str) -> None:
    """Continuous, prismatic along an unnormalised axis, a reversed axis, fixed joints."""
    path = tmp_path / "odd.urdf"
    path.write_text(_ODD_AXES)
    recovered = urdf_to_table(path, convention=convention)
    table = recovered.table
    assert recovered.chain.tip == "hand" and table.base is not None and table.tool is not None
    assert [j.type for j in table.joints] == ["revolute", "prismatic", "revolute"]
    assert any("spin is continuous" in n for n in recovered.notes)
    assert table.joints[1].effort.evaluate() == 30.0 and table.joints[2].effort is None
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    for q in np.random.default_rng(4).uniform([-3, -0.1, -1], [3, 0.4, 2], size=(10, 3)):
        full = np.array([math.cos(q[0]), math.sin(q[0]), q[1], q[2]])  # continuous: cos, sin
        pin.framesForwardKinematics(model, data, full)
        expected = data.oMf[model.getFrameId("hand")].homogeneous
        np.testing.assert_allclose(fk(table, q), expected, atol=1e-12)


_BAD_JOINT = """<?xml version="1.0"?>
<robot name="bad">
  <link name="a"/>
  <link name="b"/>
  <joint name="free" type="floating">
    <parent link="a"/>
    <child link="b"/>
  </joint>
</robot>
"""


@pytest.mark.parametrize(
    ("text", "args", "message"),
    [
        (_BAD_JOINT, [], ":5: joint 'free' is floating"),
        ("<robot name='x'><link name='a'>\n</robot>", [], ":2: malformed XML"),
        (_BAD_JOINT.replace("floating", "revolute").replace("<child", "<origin xyz='0 one 0'/>"
                                                            "\n    <child"),
         [], ":7: joint 'free': <origin> xyz='0 one 0' is not three numbers"),
        (_BAD_JOINT.replace("floating", "revolute").replace('<child link="b"/>',
                                                            "<child link='b'/><limit lower='x'/>"),
         [], ":7: cannot parse the URDF: could not convert string to float: 'x'"),
        (_BAD_JOINT.replace("floating", "revolute"), ["--tip", "nope"], "--tip: no link 'nope'"),
        (_BAD_JOINT.replace("floating", "fixed"), [], "no moving joint below 'a'"),
        (_BAD_JOINT.replace("floating", "revolute"), ["--base", "b", "--tip", "a"],
         "is not below --base"),
    ],
)  # fmt: skip
def test_bad_urdfs_end_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                     text: str, args: list[str], message: str) -> None:  # fmt: skip
    path = tmp_path / "bad.urdf"
    path.write_text(text)
    out = tmp_path / "out.toml"
    assert main(["dh", str(path), *args, "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("robokin: error: ") and message in err[0], err
    assert not out.exists()


# ---------------------------------------------------------------------------- malformed


_TWO_JOINTS = """<?xml version="1.0"?>
<robot name="two">
  <link name="a"/>
  <link name="b"/>
  <link name="c"/>
  <joint name="j1" type="revolute">
    <parent link="a"/>
    <child link="b"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="b"/>
    <child link="c"/>
    <origin xyz="0.2 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
</robot>
"""


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ('rpy="0 0 0"/>\n    <axis xyz="0 1 0"', 'rpy="0 0 0 1"/>\n    <axis xyz="0 1 0"',
         ":16: joint 'j2': <origin> rpy='0 0 0 1' has 4 numbers; a URDF vector has 3"),
        ('xyz="0.2 0 0.1"', 'xyz="0.2 0"',
         ":16: joint 'j2': <origin> xyz='0.2 0' has 2 numbers"),
        ('axis xyz="0 1 0"', 'axis xyz="0 1"', ":17: joint 'j2': <axis> xyz='0 1' has 2 numbers"),
        ('axis xyz="0 1 0"', 'axis xyz="0 1 0 0"', ":17: joint 'j2': <axis> xyz='0 1 0 0' has 4"),
        ('axis xyz="0 1 0"', 'axis xyz="0 0 0"', ":17: joint 'j2': <axis> xyz='0 0 0' is zero"),
        ('rpy="0 0 0"/>\n    <axis xyz="0 1 0"', 'rpy="1e999 0 0"/>\n    <axis xyz="0 1 0"',
         ":16: joint 'j2': <origin> rpy='1e999 0 0' is not finite"),
        ('xyz="0.2 0 0.1"', 'xyz="nan 0 0.1"', ":16: joint 'j2': <origin> xyz='nan 0 0.1' is not"),
        ('<link name="c"/>', '<link name="c"><visual><origin xyz="0 0 inf"/></visual></link>',
         ":5: link 'c': <origin> xyz='0 0 inf' is not finite"),
        ('<parent link="b"/>', '<parent link="bb"/>',
         ":14: joint 'j2': its parent link 'bb' is not a <link> of the file"),
        ('<child link="c"/>', '<child link="cc"/>',
         ":15: joint 'j2': its child link 'cc' is not a <link> of the file"),
        ('    <parent link="b"/>\n', "", ":13: joint 'j2' has no <parent link=...>"),
        ('<child link="c"/>', '<child link="b"/>',
         ":13: joint 'j2': link 'b' already hangs from joint 'j1'"),
        ('<link name="c"/>', '<link name="c"/>\n  <link name="orphan"/>',
         ":6: link 'orphan' is not connected to the tree of 'a'"),
        ('<link name="c"/>', '<link name="c"/>\n  <link name="o1"/><link name="o2"/>\n'
         '  <joint name="jo" type="fixed"><parent link="o1"/><child link="o2"/></joint>',
         ":6: link 'o1' is not connected to the tree of 'a'"),
        ('<parent link="a"/>', '<parent link="c"/>', "form a cycle"),
        ('name="two"', 'name=""', ":2: the <robot> has no name; give the table one with --name"),
        ('name="two"', 'name="  "', ":2: the <robot> has no name"),
        (' name="two"', "", ":2: the <robot> has no name"),
        ('name="j2"', 'name="j1"', ":13: joint 'j1' is defined twice (first on line 6)"),
        ('<link name="c"/>', '<link name="c"/><link name="c"/>', ":5: link 'c' is defined twice"),
        ('<link name="c"/>', '<link name=" "/><link name="c"/>', ":5: a <link> has no name"),
        ('type="revolute">\n    <parent link="b"', 'type="hinge">\n    <parent link="b"',
         ":13: joint 'j2' has type 'hinge'"),
    ],
)  # fmt: skip
def test_malformed_urdfs_are_refused_with_file_line_and_element(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], old: str, new: str, message: str
) -> None:
    assert old in _TWO_JOINTS
    path = tmp_path / "bad.urdf"
    path.write_text(_TWO_JOINTS.replace(old, new, 1))
    out = tmp_path / "out.toml"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing from numpy or trimesh on the way
        assert main(["dh", str(path), "-o", str(out)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"robokin: error: {path}:"), err
    assert message in err[0], err
    assert not out.exists() and captured.out == ""


def test_the_unchanged_file_of_those_is_read(tmp_path: Path) -> None:
    path = tmp_path / "two.urdf"
    path.write_text(_TWO_JOINTS)
    recovered = urdf_to_table(path)
    assert recovered.table.name == "two" and recovered.table.n == 2


def test_a_nameless_robot_is_read_when_the_table_is_named(tmp_path: Path) -> None:
    path = tmp_path / "nameless.urdf"
    path.write_text(_TWO_JOINTS.replace('name="two"', 'name=""'))
    out = tmp_path / "t.toml"
    assert main(["dh", str(path), "--name", "given", "-o", str(out)]) == 0
    assert load_table(out).name == "given"


def test_nearly_intersecting_axes_keep_their_tiny_distance(tmp_path: Path) -> None:
    """Axes 6.4e-10 m apart (a real robot's, romeo's) are not snapped to intersecting: the
    table keeps a = 6.4e-10 m, so the tip a metre away is right to far below 1e-9 m."""
    # axis z, then axis y 6.4e-10 m away along their common normal x
    text = _TWO_JOINTS.replace('xyz="0.2 0 0.1"', 'xyz="6.4e-10 0 0.3"')
    text = text.replace(
        "</robot>",
        """  <link name="tip"/>
  <joint name="flange" type="fixed">
    <parent link="c"/><child link="tip"/><origin xyz="0.9 0.4 0.2" rpy="0.3 0.2 0.1"/>
  </joint>
</robot>""",
    )
    path = tmp_path / "near.urdf"
    path.write_text(text)
    for convention in ("standard", "modified"):
        recovered = urdf_to_table(path, convention=convention)
        assert recovered.max_error < 1e-12, recovered.max_error
        rows = recovered.table.rows()
        a_1 = rows[0].a if convention == "standard" else rows[1].a
        assert abs(a_1) == pytest.approx(6.4e-10, rel=1e-6), rows
        assert not any("intersecting" in note for note in recovered.notes)
        model = pin.buildModelFromUrdf(str(path))
        data = model.createData()
        for q in np.random.default_rng(5).uniform(-1, 1, size=(10, 2)):
            pin.framesForwardKinematics(model, data, q)
            expected = data.oMf[model.getFrameId("tip")].homogeneous
            np.testing.assert_allclose(fk(recovered.table, q), expected, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------- --example


@pytest.mark.parametrize("name", sorted(EXAMPLE_ROBOTS))
def test_every_example_robot_converts_to_1e_9(
    tmp_path: Path, name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / f"{name}.toml"
    assert main(["dh", "--example", name, "-o", str(out)]) == 0
    summary = capsys.readouterr().out
    relative, tip = EXAMPLE_ROBOTS[name]
    assert (robots_folder() / relative).is_file()
    error = float(re.search(r"to ([0-9.e+-]+) m$", summary.strip()).group(1))
    assert error < 1e-9, summary
    if tip is not None:
        assert f"to {tip};" in summary
    table = load_table(out)
    assert table.n >= 6


def test_example_is_the_shipped_file(tmp_path: Path) -> None:
    by_name, by_file = tmp_path / "a.toml", tmp_path / "b.toml"
    assert main(["dh", "--example", "panda", "--convention", "modified", "-o", str(by_name)]) == 0
    file = str(_robot(ROBOTS["panda"][0]))
    assert main(["dh", file, "--tip", "panda_link8", "--convention", "modified",
                 "-o", str(by_file)]) == 0  # fmt: skip
    assert by_name.read_text() == by_file.read_text()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ([], "give either FILE.urdf or --example ROBOT"),
        (["x.urdf", "--example", "ur5"], "give either FILE.urdf or --example ROBOT"),
        (["--example", "nope"], "argument --example: invalid choice: 'nope'"),
    ],
)
def test_example_usage_errors(capsys: pytest.CaptureFixture[str], args: list[str],
                              message: str) -> None:  # fmt: skip
    assert main(["dh", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


@pytest.mark.parametrize("arm", ["ur5", "anthropomorphic", "prp"])
def test_dh_of_a_table_writes_that_table(tmp_path: Path, capsys, arm: str) -> None:
    # every command takes every model kind: a built-in arm (or a table file) is written as it is
    import robokin

    out, modified = tmp_path / "t.toml", tmp_path / "m.toml"
    assert main(["dh", arm, "-o", str(out)]) == 0
    assert capsys.readouterr().out == f"{out}: {robokin.load_table(arm).n} joints, standard DH" \
        f" of {arm}\n"  # fmt: skip
    assert main(["dh", str(out), "--convention", "modified", "--name", "mine", "-o",
                 str(modified)]) == 0  # fmt: skip
    assert "(converted by robokin convert's rules)" in capsys.readouterr().out
    original, written, converted = (robokin.load_table(a) for a in (arm, out, modified))
    assert (written.convention, converted.convention, converted.name) == (
        "standard", "modified", "mine")  # fmt: skip
    Q = np.random.default_rng(3).uniform(-1, 1, size=(10, original.n))
    for table in (written, converted):
        np.testing.assert_allclose(robokin.fk_batch(table, Q), robokin.fk_batch(original, Q),
                                   atol=1e-12)  # fmt: skip
    assert main(["dh", arm]) == 0  # standard output: the same text as the file
    assert capsys.readouterr().out == out.read_text()


def test_dh_of_a_table_refuses_the_chain_options(tmp_path: Path, capsys) -> None:
    out = tmp_path / "t.toml"
    assert main(["dh", "ur5", "--tip", "tool0", "-o", str(out)]) == 2
    assert (
        capsys.readouterr().err == "robokin: error: --tip is for URDF models; ur5 is a DH table\n"
    )
    assert not out.exists()
