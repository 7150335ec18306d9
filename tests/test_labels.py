"""Honest warnings and right labels of a calibration (docs/calibration.md, "Warnings of a
calibration").

Every label and warning is checked through the command line where it is a command-line
behaviour (what is printed, the exit status, the one stderr line), on a small mobile
manipulator: a prismatic torso between the root ``base_footprint`` and the arm's
``base_link``, a head on a branch of its own, a revolute–revolute–prismatic–revolute arm and
a gripper finger past ``tool0``.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from robokin.calibration.advice import outside_training_range, poorly_determined, quantity
from robokin.calibration.pipeline import calibrate
from robokin.calibration.result import CalibrationResult, ParameterEstimate
from robokin.calibration.simulation import simulate
from robokin.cli import main
from robokin.errors import MeasurementError, TableError
from robokin.io.measurements import Measurements, measurements_csv, read_measurements
from robokin.model.dh import Table
from robokin.model.spatial import rpy_to_matrix, transform
from robokin.model.tables import dump_table, load_table, parse_table
from robokin.model.vocabulary import DEFAULT_TOLERANCE_ANGLE, DEFAULT_TOLERANCE_LENGTH
from robokin.urdf.arm import UrdfArm, load_urdf_arm
from robokin.urdf.write import to_urdf

ROOT = Path(__file__).resolve().parents[1]
WORLD = transform(rpy_to_matrix([0.0, 0.0, 0.5]), [1.0, 0.2, 0.3])
MARKER = np.array([[0.03, 0.0, 0.05]])

MOBILE = """<?xml version="1.0"?>
<robot name="mobile">
  <link name="base_footprint"/>
  <link name="torso"/>
  <link name="base_link"/>
  <link name="head"/>
  <link name="a"/>
  <link name="b"/>
  <link name="c"/>
  <link name="d"/>
  <link name="tool0"/>
  <link name="finger"/>
  <joint name="torso_joint" type="prismatic">
    <parent link="base_footprint"/>
    <child link="torso"/>
    <origin xyz="0 0 0.4" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="0.3" effort="10" velocity="1"/>
  </joint>
  <joint name="mount" type="fixed">
    <parent link="torso"/>
    <child link="base_link"/>
    <origin xyz="0.1 0 0.2" rpy="0 0 0"/>
  </joint>
  <joint name="head_joint" type="revolute">
    <parent link="torso"/>
    <child link="head"/>
    <origin xyz="0 0 0.5" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="10" velocity="1"/>
  </joint>
  <joint name="arm_1_joint" type="revolute">
    <parent link="base_link"/>
    <child link="a"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <joint name="arm_2_joint" type="revolute">
    <parent link="a"/>
    <child link="b"/>
    <origin xyz="0 0.1 0.2" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="10" velocity="1"/>
  </joint>
  <joint name="arm_3_joint" type="prismatic">
    <parent link="b"/>
    <child link="c"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="0.3" effort="10" velocity="1"/>
  </joint>
  <joint name="arm_4_joint" type="revolute">
    <parent link="c"/>
    <child link="d"/>
    <origin xyz="0.1 0 0.05" rpy="0 0.3 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <joint name="flange" type="fixed">
    <parent link="d"/>
    <child link="tool0"/>
    <origin xyz="0.05 0.02 0.1" rpy="0 0 0"/>
  </joint>
  <joint name="finger_joint" type="prismatic">
    <parent link="tool0"/>
    <child link="finger"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" effort="10" velocity="1"/>
  </joint>
</robot>
"""
ARM_JOINTS = ["arm_1_joint", "arm_2_joint", "arm_3_joint", "arm_4_joint"]


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    status = main(list(argv))
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def _warnings(err: str) -> list[str]:
    return [
        line.removeprefix("robokin: warning: ")
        for line in err.splitlines()
        if line.startswith("robokin: warning: ")
    ]


@pytest.fixture
def mobile(tmp_path: Path) -> Path:
    path = tmp_path / "mobile.urdf"
    path.write_text(MOBILE)
    return path


def _uniform(arm: Table | UrdfArm, n: int, seed: int, shrink: float = 1.0) -> np.ndarray:
    lower, upper = arm.limits()
    middle, half = (lower + upper) / 2, (upper - lower) / 2 * shrink
    return np.random.default_rng(seed).uniform(middle - half, middle + half, (n, arm.n))


def _write(
    path: Path,
    m: Measurements,
    arm: Table | UrdfArm,
    header: list[str] | None = None,
    comments: int = 0,
) -> Path:
    """The measurements as a CSV, its joint columns headed by ``header`` (default q1 … qN),
    after ``comments`` comment lines."""
    lines = measurements_csv(m, arm).splitlines()
    if header is not None:
        names = lines[0].split(",")
        names[1 : 1 + arm.n] = header
        lines[0] = ",".join(names)
    path.write_text("".join(f"# comment {k}\n" for k in range(comments)) + "\n".join(lines))
    return path


# ------------------------------------------------------------------------------ labels


def test_urdf_offsets_print_in_their_joints_units_and_world_names_the_chain_base(
    mobile: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    arm = load_urdf_arm(mobile, tip="tool0")  # from the root, base_footprint
    truth = {"arm_2_joint.offset": 0.004, "arm_3_joint.offset": 0.003}
    m = simulate(
        arm, 40, 2e-4, truth, seed=1, world=WORLD, markers=MARKER, poses=_uniform(arm, 40, 1)
    )
    csv = _write(tmp_path / "m.csv", m, arm)
    status, out, err = _run(
        capsys,
        "calibrate",
        str(mobile),
        str(csv),
        "--tip",
        "tool0",
        "--params",
        "offsets,world,marker",
        "--out-dir",
        str(tmp_path / "o"),
    )
    assert status == 0, err
    printed = dict(re.findall(r"^  (\w+)\.offset += (.*)$", out, re.MULTILINE))
    assert {"arm_2_joint", "arm_3_joint"} <= set(printed), out
    kinds = {j.name: j.type for j in arm.joints}
    for joint, text in printed.items():
        if kinds[joint] == "revolute":
            assert re.fullmatch(r"-?\d\.\d{6} rad ± [\d.]+ mrad .*", text), text
        else:
            assert re.fullmatch(r"-?\d\.\d{6} m ± [\d.]+ (mm|µm) .*", text), text
    assert re.search(r"^  arm_2_joint\.offset += 0\.00[34]\d+ rad", out, re.MULTILINE), out
    assert "  world (base_footprint in the instrument frame): xyz [" in out
    assert "base_link in the instrument frame" not in out


def test_a_dh_table_world_line_names_base_link(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = str(ROOT / "data" / "measurements.csv")
    status, out, err = _run(
        capsys,
        "calibrate",
        "anthropomorphic",
        data,
        "--params",
        "parameters,world",
        "--out-dir",
        str(tmp_path / "o"),
    )
    assert status == 0, err
    assert "  world (base_link in the instrument frame): xyz [" in out


def test_limit_warnings_name_the_column_and_the_line(
    mobile: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    arm = load_urdf_arm(mobile, base="base_link", tip="tool0")
    Q = _uniform(arm, 30, 2)
    Q[6, 1] = 2.25  # arm_2_joint's limits are [-2, 2]; sample 6 is the file's line 3 + 1 + 6
    m = simulate(arm, 30, 2e-4, seed=2, world=WORLD, markers=MARKER, poses=Q)
    csv = _write(tmp_path / "m.csv", m, arm, ARM_JOINTS, comments=3)
    assert csv.read_text().splitlines()[10].startswith("6,")
    status, _, err = _run(
        capsys,
        "calibrate",
        str(mobile),
        str(csv),
        "--base",
        "base_link",
        "--tip",
        "tool0",
        "--params",
        "world,marker",
        "--out-dir",
        str(tmp_path / "o"),
    )
    assert status == 0, err
    (limits,) = [w for w in _warnings(err) if "outside the limits" in w]
    assert "1 of 30 samples" in limits and "first: line 11, arm_2_joint = 2.25 rad" in limits
    assert "q2" not in limits and "sample 6" not in limits


def test_the_units_hint_never_suggests_the_unit_given(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lines = (ROOT / "data" / "measurements.csv").read_text().splitlines()
    header = lines[0].split(",")
    xyz = [header.index(c) for c in "xyz"]
    rows = []
    for line in lines[1:]:
        cells = line.split(",")
        for k in xyz:
            cells[k] = repr(float(cells[k]) * 1e6)  # micrometres
        rows.append(",".join(cells))
    csv = tmp_path / "um.csv"
    csv.write_text("\n".join([lines[0], *rows]) + "\n")
    out_dir = tmp_path / "o"
    status, _, err = _run(
        capsys, "calibrate", "anthropomorphic", str(csv), "--units", "mm", "--out-dir", str(out_dir)
    )
    assert status == 2 and err.count("\n") == 1, err
    assert "--units mm is given: check the units of the file" in err
    assert "millimetres" not in err and "(--units mm)" not in err
    status, _, err = _run(
        capsys, "calibrate", "anthropomorphic", str(csv), "--out-dir", str(out_dir)
    )
    assert status == 2 and "are they in millimetres? (--units mm)" in err, err
    assert err.startswith(f"robokin: error: {csv}: "), err  # the file whose units they are
    # in millimetres and degrees, but only --units mm given: the registration stays far off
    csv = tmp_path / "deg.csv"
    status, _, err = _run(
        capsys,
        "simulate",
        "anthropomorphic",
        "-n",
        "50",
        "--noise",
        "0.5",
        "--units",
        "mm",
        "--angles",
        "deg",
        "--world",
        "1000,200,300,0,0,30",
        "-o",
        str(csv),
    )
    assert status == 0, err
    status, _, err = _run(
        capsys,
        "calibrate",
        "anthropomorphic",
        str(csv),
        "--params",
        "parameters,world",
        "--units",
        "mm",
        "--out-dir",
        str(out_dir),
    )
    assert status == 2 and err.count("\n") == 1, err
    assert "registered onto the model" in err and "(mm?)" not in err
    assert "--units mm is given: check the units of the file and --angles (deg?)" in err
    assert not out_dir.exists()


def test_a_table_made_by_robokin_dh_keeps_the_urdf_joint_names(
    mobile: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    toml = tmp_path / "mobile.toml"
    status, _, err = _run(
        capsys, "dh", str(mobile), "--base", "base_link", "--tip", "tool0", "-o", str(toml)
    )
    assert status == 0, err
    table = load_table(toml)
    assert table.own_names == tuple(ARM_JOINTS)
    # the measurement file a URDF user has, headed by the URDF's joint names, fits the table
    m = simulate(table, 30, 2e-4, seed=3, world=WORLD, markers=MARKER, poses=_uniform(table, 30, 3))
    csv = _write(tmp_path / "m.csv", m, table, ARM_JOINTS[::-1])  # in any order
    swapped = read_measurements(csv, table)
    np.testing.assert_array_equal(swapped.q, m.q[:, ::-1])
    _write(csv, m, table, ARM_JOINTS)
    np.testing.assert_array_equal(read_measurements(csv, table).q, m.q)
    status, out, err = _run(
        capsys,
        "calibrate",
        str(toml),
        str(csv),
        "--params",
        "world,marker",
        "--out-dir",
        str(tmp_path / "o"),
    )
    assert status == 0, err
    assert "RMS 3-D position error" in out
    # q1 … qN still work, and a names column beside its qK is refused as two columns
    _write(csv, m, table)
    np.testing.assert_array_equal(read_measurements(csv, table).q, m.q)
    csv.write_text("q1,arm_1_joint,q2,q3,q4,x,y,z\n0,0,0,0,0,1,2,3\n")
    with pytest.raises(MeasurementError, match="two columns, q1 and arm_1_joint"):
        read_measurements(csv, table)


def test_joint_names_in_a_table_round_trip_and_leave_the_urdf_unchanged() -> None:
    prp = load_table("prp")
    text = dump_table(prp).replace(
        'type = "prismatic"\n', 'type = "prismatic"\nname = "slide"\n', 1
    )
    named = parse_table(text)
    assert named.own_names == ("slide", None, None)
    assert parse_table(dump_table(named)) == named
    assert to_urdf(named) == to_urdf(prp) == (ROOT / "urdf" / "prp.urdf").read_text()
    for bad, why in (
        ('"q2"', "joint 2's column"),
        ('"x"', "measurement column"),
        ('""', "non-empty"),
        ("3", "non-empty string"),
    ):
        with pytest.raises(TableError, match=why):
            parse_table(text.replace('name = "slide"', f"name = {bad}"))
    twice = text.replace('type = "revolute"\n', 'type = "revolute"\nname = "slide"\n', 1)
    with pytest.raises(TableError, match="joint 2: name 'slide' is joint 1's too") as info:
        parse_table(twice)
    assert info.value.line is not None
    assert parse_table(text.replace('name = "slide"', 'name = "q1"')).own_names[0] == "q1"


def test_calibrate_help_lists_the_placement_group(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = _run(capsys, "calibrate", "--help")
    assert status == 0
    params = re.split(r"--params [A-Z]+ ", " ".join(out.split()))[-1].split("--fix")[0]
    assert "placement" in params and "offsets" in params
    assert "--allow-duplicate-markers" in out


# ---------------------------------------------------------------------------- warnings


def test_poorly_determined_parameters_are_named(
    mobile: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    arm = load_urdf_arm(mobile, tip="tool0")
    m = simulate(arm, 15, 2e-3, seed=1, world=WORLD, markers=MARKER, poses=_uniform(arm, 15, 1))
    csv = _write(tmp_path / "few.csv", m, arm)
    out_dir = tmp_path / "o"
    status, _, err = _run(
        capsys,
        "calibrate",
        str(mobile),
        str(csv),
        "--tip",
        "tool0",
        "--params",
        "placement,world,marker",
        "--out-dir",
        str(out_dir),
    )
    assert status == 0, err
    warned = {w.split()[2] for w in _warnings(err) if w.startswith("poorly determined: ")}
    data = json.loads((out_dir / "calibration.json").read_text())
    expected = set()
    for name, p in data["params"].items():
        if name.startswith(("world.", "marker.")):
            continue
        tol = (
            DEFAULT_TOLERANCE_ANGLE
            if name.endswith(("roll", "pitch", "yaw"))
            else DEFAULT_TOLERANCE_LENGTH
        )
        half = (p["ci95"][1] - p["ci95"][0]) / 2
        if half > 10 * tol or abs(p["estimate"] - p["nominal"]) > 10 * tol:
            expected.add(name)
    assert expected and warned == expected, (warned, expected)


def _result(tmp_path: Path) -> CalibrationResult:
    table = load_table("anthropomorphic")
    m = simulate(table, 60, 1e-3, seed=4, poses=_uniform(table, 60, 4))
    return calibrate(table, m, ["l1", "l2", "joint2.theta"])


def test_poorly_determined_judges_half_widths_and_distances_in_tolerances(tmp_path: Path) -> None:
    result = _result(tmp_path)
    assert poorly_determined(result) == []

    def with_param(name: str, nominal: float, estimate: float, half: float) -> CalibrationResult:
        p = ParameterEstimate(name, nominal, estimate, half / 2, (estimate - half, estimate + half))
        return dataclasses.replace(result, params=(*result.params, p))

    assert poorly_determined(with_param("joint3.a", 2.0, 2.0, 0.0105)) == [
        "poorly determined: joint3.a (± 10.5 mm, 10.5 tolerances of 1 mm)"
    ]
    assert poorly_determined(with_param("joint3.a", 2.0, 2.0, 0.0095)) == []
    (far,) = poorly_determined(with_param("joint3.theta", 0.0, 0.02, 0.001))
    assert far == "poorly determined: joint3.theta (20 mrad from nominal, 20 tolerances of 1 mrad)"
    assert poorly_determined(with_param("l1", 2.0, 2.02, 0.001))  # l1 is a length (d of row 1)
    assert poorly_determined(with_param("world.x", 0.0, 5.0, 3.0)) == []  # the set-up: never
    wide = with_param("joint3.a", 2.0, 2.0, 0.0105)
    assert (
        poorly_determined(dataclasses.replace(wide, prior={"length": 0.002, "angle": 1e-3})) == []
    )


def test_quantity_of_a_name_follows_the_model(mobile: Path) -> None:
    arm = load_urdf_arm(mobile, tip="tool0")
    assert quantity("arm_2_joint.offset", arm) == "angle"
    assert quantity("arm_3_joint.offset", arm) == "length"
    assert quantity("torso_joint.offset", arm) == "length"
    prp = load_table("prp")
    # l1 is in a length (a of row 1) and in an angle (atan(l1 / l2)): neither
    names = ("l1", "l3", "joint1.theta", "joint1.d")
    assert [quantity(n, prp) for n in names] == [None, "length", "angle", "length"]


def _anthropomorphic_files(
    tmp_path: Path, train_l: float, validate_l: float, validate_q: np.ndarray | None = None
) -> tuple[Path, Path]:
    table = load_table("anthropomorphic")
    Q = _uniform(table, 80, 5, shrink=0.3)
    train = simulate(
        table, 80, 1e-3, {"l1": train_l, "l2": train_l, "l3": train_l}, seed=5, poses=Q
    )
    Qv = _uniform(table, 40, 6, shrink=0.3) if validate_q is None else validate_q
    check = simulate(
        table,
        len(Qv),
        1e-3,
        {"l1": validate_l, "l2": validate_l, "l3": validate_l},
        seed=6,
        poses=Qv,
    )
    return _write(tmp_path / "train.csv", train, table), _write(
        tmp_path / "check.csv", check, table
    )


def test_a_validation_made_worse_says_keep_the_nominal_model(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # trained on an arm 5 cm longer per link, validated on the nominal one
    train, check = _anthropomorphic_files(tmp_path, 2.05, 2.0)
    status, _, err = _run(
        capsys,
        "calibrate",
        "anthropomorphic",
        str(train),
        "--validate",
        str(check),
        "--out-dir",
        str(tmp_path / "o"),
    )
    assert status == 0, err
    (worse,) = [w for w in _warnings(err) if "worse" in w]
    assert worse.startswith("the calibration makes the held-out poses worse (")
    assert worse.endswith("RMS 3-D on the validation file): keep the nominal model")
    # validated on the arm that was measured: better, no such warning
    train, check = _anthropomorphic_files(tmp_path, 2.05, 2.05)
    status, _, err = _run(
        capsys,
        "calibrate",
        "anthropomorphic",
        str(train),
        "--validate",
        str(check),
        "--out-dir",
        str(tmp_path / "o"),
    )
    assert status == 0 and not [w for w in _warnings(err) if "worse" in w], err


def test_validation_poses_outside_the_training_range_are_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = load_table("anthropomorphic")
    Qv = _uniform(table, 40, 6, shrink=0.2)
    Qv[3, 1] = 1.5  # training poses keep every joint within ±0.3 π
    Qv[7, 1] = -1.2
    train, check = _anthropomorphic_files(tmp_path, 2.0, 2.0, Qv)
    status, _, err = _run(
        capsys,
        "calibrate",
        "anthropomorphic",
        str(train),
        "--validate",
        str(check),
        "--out-dir",
        str(tmp_path / "o"),
    )
    assert status == 0, err
    (outside,) = [w for w in _warnings(err) if "outside the training" in w]
    q_train = read_measurements(train, table).q
    by = 1.5 - q_train[:, 1].max()
    assert outside.startswith(
        "2 of 40 validation poses are outside the training poses' joint"
        f" range (q2 by up to {by:.3g} rad)"
    )
    # the library function on its own: nothing outside, nothing said
    m = read_measurements(train, table)
    assert outside_training_range(m, m, table) is None
    # a revolute joint trained over a whole turn is seen at every angle; the others are not
    q = np.zeros((2, 3))
    q[:, 0] = [-3.2, 3.2]
    beyond = Measurements(
        np.arange(2), q + np.array([[4.0, 0.0, 0.0], [0.0, 0.0, 0.1]]), np.zeros((2, 3))
    )
    said = outside_training_range(Measurements(np.arange(2), q, np.zeros((2, 3))), beyond, table)
    assert said == (
        "1 of 2 validation poses are outside the training poses' joint range"
        " (q3 by up to 0.1 rad): there the calibration is extrapolated"
    )


def test_two_marker_columns_of_one_point_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = load_table("anthropomorphic")
    Q = _uniform(table, 50, 7)
    for markers, same in ((np.zeros((2, 3)), True), (np.array([[0, 0, 0], [0.03, 0, 0]]), False)):
        m = simulate(table, 50, 5e-4, seed=7, markers=markers, poses=Q)
        csv = _write(tmp_path / "two.csv", m, table)
        out_dir = tmp_path / ("same" if same else "apart")
        argv = [
            "calibrate",
            "anthropomorphic",
            str(csv),
            "--params",
            "parameters,marker",
            "--out-dir",
            str(out_dir),
        ]
        status, _, err = _run(capsys, *argv)
        if not same:
            assert status == 0, err
            continue
        assert status == 2 and err.count("\n") == 1, err
        assert err.startswith(f"robokin: error: {csv}:1: markers 1 and 2 (x1, y1, z1 and x2,")
        assert "same point" in err and "(--allow-duplicate-markers fits them anyway)" in err
        assert not out_dir.exists()
        status, _, err = _run(capsys, *argv, "--allow-duplicate-markers")
        assert status == 0, err
        with pytest.raises(MeasurementError, match="same point"):
            read_measurements(csv, table)
        assert read_measurements(csv, table, allow_duplicate_markers=True).n_markers == 2


def test_moving_joints_left_outside_the_chain_are_warned_about(
    mobile: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    arm = load_urdf_arm(mobile, base="base_link", tip="tool0")
    m = simulate(arm, 30, 2e-4, seed=8, world=WORLD, markers=MARKER, poses=_uniform(arm, 30, 8))
    lines = _write(tmp_path / "m.csv", m, arm, ARM_JOINTS).read_text().splitlines()
    lines = [lines[0] + ",head_joint,extra", *(line + ",0.1,7" for line in lines[1:])]
    csv = tmp_path / "m.csv"
    csv.write_text("\n".join(lines) + "\n")
    status, _, err = _run(
        capsys,
        "calibrate",
        str(mobile),
        str(csv),
        "--base",
        "base_link",
        "--tip",
        "tool0",
        "--params",
        "world,marker",
        "--out-dir",
        str(tmp_path / "o"),
    )
    assert status == 0, err
    warnings = _warnings(err)
    chain = "outside the chain base_link → tool0"
    assert (
        f"{csv}: column head_joint: joint head_joint moves but is {chain}; its values are"
        " not used (the fit takes it as still)" in warnings
    )
    assert [
        w
        for w in warnings
        if w.startswith(
            f"joint torso_joint moves but is between the root base_footprint and the base, {chain}"
        )
    ]
    assert [
        w
        for w in warnings
        if w.startswith(f"joint finger_joint moves but is past the tip, {chain}")
    ]
    assert "head_joint" not in "".join(line for line in err.splitlines() if "info:" in line)
    assert "robokin: info: " in err and "extra" in err  # other columns: still a note


def test_points_in_another_frame_are_hinted(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = load_table("anthropomorphic")
    Q = _uniform(table, 60, 9)
    hint = "the points look like they are in another frame ("
    for shift, said in ((0.2, True), (0.0, False)):
        world = transform(None, [shift, 0.0, 0.0])
        m = simulate(table, 60, 1e-3, seed=9, world=world, poses=Q)
        csv = _write(tmp_path / "m.csv", m, table)
        status, _, err = _run(
            capsys, "calibrate", "anthropomorphic", str(csv), "--out-dir", str(tmp_path / "o")
        )
        assert status == 0, err
        found = [w for w in _warnings(err) if w.startswith(hint)]
        assert bool(found) == said, err
        if said:
            assert found[0].endswith("once moved rigidly onto them): add world to --params")
    # fitting world, it is not said
    status, _, err = _run(
        capsys,
        "calibrate",
        "anthropomorphic",
        str(csv),
        "--params",
        "parameters,world",
        "--out-dir",
        str(tmp_path / "o"),
    )
    assert status == 0 and hint not in err


def test_the_parallel_axes_warning_advises_placement_only_where_it_is_not_fitted(
    caplog: pytest.LogCaptureFixture,
) -> None:
    from robokin.calibration.chain_model import ParameterModel
    from robokin.calibration.parameters import DHEntry, Placement
    from robokin.calibration.problem import warn_parallel_axes

    ur5 = load_table("ur5")
    d = [DHEntry(2, "d"), DHEntry(3, "d")]
    for kinds, advice in (
        (d, "(--params placement, not dh)"),
        ([*d, Placement("joint3", "x")], "(--fix joint2.d,joint3.d)"),
    ):
        caplog.clear()
        warn_parallel_axes(ParameterModel(ur5, kinds, 1, False))
        (record,) = caplog.records
        message = record.getMessage()
        assert message.startswith("joints 2–3 and 3–4 have parallel axes") and advice in message
        if advice.startswith("(--fix"):
            assert "--params placement" not in message


def test_robokin_dh_leaves_out_a_joint_name_that_would_be_taken_for_another_column(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    urdf = tmp_path / "odd.urdf"
    urdf.write_text(MOBILE.replace('"arm_4_joint"', '"yaw"').replace('"arm_2_joint"', '"q1"'))
    toml = tmp_path / "odd.toml"
    status, _, err = _run(capsys, "dh", str(urdf), "--base", "base_link", "--tip", "tool0",
                          "-o", str(toml))  # fmt: skip
    assert status == 0, err
    assert load_table(toml).own_names == ("arm_1_joint", None, "arm_3_joint", None)
    notes = [w for w in _warnings(err) if "not kept as the row's name" in w]
    assert len(notes) == 2 and notes[1].startswith("joint 4 (yaw): not kept"), notes


def test_a_half_width_beyond_a_radian_prints_in_radians(tmp_path: Path) -> None:
    from robokin.cli.calibrate import summary

    result = _result(tmp_path)
    wide = ParameterEstimate("joint3.theta", 0.0, 1.3, 0.9, (1.3 - 1.82, 1.3 + 1.82))
    narrow = ParameterEstimate("joint3.alpha", 0.0, 0.1, 0.2, (0.1 - 0.958, 0.1 + 0.958))
    text = summary(dataclasses.replace(result, params=(*result.params, wide, narrow)))
    assert "  joint3.theta = 1.300000 rad ± 1.82 rad  (nominal 0)" in text, text
    assert "  joint3.alpha = 0.100000 rad ± 958 mrad  (nominal 0)" in text, text
