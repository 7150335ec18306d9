"""Mimic joints in a URDF chain: a follower moves as ``multiplier · q_leader + offset``.

The arm is a construction robot's kind: a lifting column of two prismatic stages, the second
following the first at half its stroke plus 2 cm, then a six-axis arm with a parallel
follower in the middle (about a skew axis, multiplier −1).  Its chain is held to Pinocchio
(``mimic=True``) and yourdfpy, which model mimic joints themselves; simulated, calibrated and
written back, the file predicts what the fit did; ``robokin dh`` says why it has no table,
and a follower whose leader is outside the chain is one located error.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pinocchio as pin
import pybullet_data
import pytest
import yourdfpy
from lxml import etree

from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.parameters import expand
from robokin.calibration.residuals import Residuals, fit_data
from robokin.calibration.simulation import perturb_placement, simulate
from robokin.cli import main
from robokin.errors import MeasurementError, TableError
from robokin.inverse.arm import arm_from_urdf
from robokin.inverse.solve import ik
from robokin.io.measurements import read_measurements
from robokin.kinematics.chain_kernels import chain_kinematics
from robokin.kinematics.serial import evaluate
from robokin.model.spatial import rpy_to_matrix, transform
from robokin.urdf.arm import load_urdf_arm
from robokin.urdf.examples import robots_folder
from robokin.urdf.read import joint_motion, read_chain
from robokin.urdf.to_dh import urdf_to_table

WORLD = transform(rpy_to_matrix([0.0, 0.0, 0.4]), [2.0, -0.5, 0.1])
MARKER = np.array([0.02, 0.03, 0.06])

LIFT = """<?xml version="1.0"?>
<robot name="lift">
  <link name="base_link"/>
  <link name="column1"/>
  <link name="column2"/>
  <link name="l1"/>
  <link name="l2"/>
  <link name="l3"/>
  <link name="l3b"/>
  <link name="l4"/>
  <link name="l5"/>
  <link name="l6"/>
  <link name="tool0"/>
  <joint name="stage1" type="prismatic">
    <parent link="base_link"/>
    <child link="column1"/>
    <origin xyz="0.1 0 0.4" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="0.6" effort="100" velocity="0.2"/>
  </joint>
  <joint name="stage2" type="prismatic">
    <parent link="column1"/>
    <child link="column2"/>
    <origin xyz="0 0.02 0.3" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="0.4" effort="100" velocity="0.2"/>
    <mimic joint="stage1" multiplier="0.5" offset="0.02"/>
  </joint>
  <joint name="j1" type="revolute">
    <parent link="column2"/>
    <child link="l1"/>
    <origin xyz="0 0 0.2" rpy="0 0 0.3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/>
    <child link="l2"/>
    <origin xyz="0.05 0 0.15" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="10" velocity="1"/>
  </joint>
  <joint name="j3" type="revolute">
    <parent link="l2"/>
    <child link="l3"/>
    <origin xyz="0.4 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="10" velocity="1"/>
  </joint>
  <joint name="parallel" type="revolute">
    <parent link="l3"/>
    <child link="l3b"/>
    <origin xyz="0.1 0.03 0.01" rpy="0 0.1 0"/>
    <axis xyz="0.6 0 0.8"/>
    <limit lower="-2.5" upper="2.5" effort="10" velocity="1"/>
    <mimic joint="j3" multiplier="-1"/>
  </joint>
  <joint name="j4" type="revolute">
    <parent link="l3b"/>
    <child link="l4"/>
    <origin xyz="0.25 0 0" rpy="0 1.5707963267948966 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <joint name="j5" type="revolute">
    <parent link="l4"/>
    <child link="l5"/>
    <origin xyz="0 0 0.1" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="10" velocity="1"/>
  </joint>
  <joint name="j6" type="continuous">
    <parent link="l5"/>
    <child link="l6"/>
    <origin xyz="0 0.08 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>
  <joint name="flange" type="fixed">
    <parent link="l6"/>
    <child link="tool0"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
  </joint>
</robot>
"""
VARIABLES = ["stage1", "j1", "j2", "j3", "j4", "j5", "j6"]


@pytest.fixture
def lift(tmp_path: Path) -> Path:
    path = tmp_path / "lift.urdf"
    path.write_text(LIFT)
    return path


def _poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lower = np.array([0.0, -3.0, -2.0, -2.5, -3.0, -2.0, -np.pi])
    return rng.uniform(lower, -lower + np.array([0.6, 0, 0, 0, 0, 0, 0]), size=(n, 7))


def _pinocchio(path: Path, Q: np.ndarray, tip: str = "tool0") -> np.ndarray:
    """tip in base_link by Pinocchio's own mimic joints (its q: the variables, j6 as cos, sin)."""
    model = pin.buildModelFromUrdf(str(path), mimic=True)
    assert model.nq == 8  # seven variables, the continuous j6 as (cos, sin)
    data, frame = model.createData(), model.getFrameId(tip)
    out = []
    for q in Q:
        pin.framesForwardKinematics(model, data, np.r_[q[:6], np.cos(q[6]), np.sin(q[6])])
        out.append(data.oMf[frame].homogeneous.copy())
    return np.array(out)


def _yourdfpy(path: Path, Q: np.ndarray) -> np.ndarray:
    """tip in base_link by yourdfpy, which drives the followers itself (update_cfg)."""
    robot = yourdfpy.URDF.load(str(path), load_meshes=False, build_collision_scene_graph=False)
    assert robot.actuated_joint_names == VARIABLES
    out = []
    for q in Q:
        robot.update_cfg(q)
        out.append(robot.get_transform("tool0", "base_link"))
    return np.array(out)


def test_the_chain_has_the_independent_joints_and_the_followers_rules(lift: Path) -> None:
    arm = load_urdf_arm(lift)
    assert arm.joint_names == VARIABLES and arm.n == 7
    assert [j.name for j in arm.moving] == ["stage1", "stage2", "j1", "j2", "j3", "parallel",
                                            "j4", "j5", "j6"]  # fmt: skip
    rules = {j.name: (j.mimic.leader, j.mimic.multiplier, j.mimic.offset)
             for j in arm.followers if j.mimic is not None}  # fmt: skip
    assert rules == {"stage2": ("stage1", 0.5, 0.02), "parallel": ("j3", -1.0, 0.0)}
    lower, upper = arm.limits()  # the variables' limits only (stage2's 0 … 0.4 is not one)
    np.testing.assert_allclose(lower, [0.0, -3, -2, -2.5, -3, -2, -np.pi])
    np.testing.assert_allclose(upper, [0.6, 3, 2, 2.5, 3, 2, np.pi])


@pytest.mark.parametrize(
    "axis",
    ["0.6 0 0.8", "0 0 -1", "-1 0 0"],  # the step chain's skew-axis and ±x, ±y, ±z paths
)
def test_forward_kinematics_is_pinocchios_and_yourdfpys(lift: Path, axis: str) -> None:
    lift.write_text(LIFT.replace('<axis xyz="0.6 0 0.8"/>', f'<axis xyz="{axis}"/>'))
    arm = load_urdf_arm(lift)
    Q = _poses(30, 1)
    reference = _pinocchio(lift, Q)
    np.testing.assert_allclose(_yourdfpy(lift, Q), reference, atol=1e-12)
    np.testing.assert_allclose(arm.tip_poses(Q), reference, atol=1e-12)
    np.testing.assert_allclose(np.array([arm.chain.tip_pose(q) for q in Q]), reference,
                               atol=1e-12)  # fmt: skip
    # the calibration's step chain (world and marker at the identity: tool0 itself)
    kinds, _ = expand(["placement"], arm)
    model = ParameterModel(arm, kinds)
    values, _ = model.values(None)
    np.testing.assert_allclose(evaluate(model.chain, values, Q, tool=True).tool, reference,
                               atol=1e-12)  # fmt: skip
    # the follower does move with its leader: moving stage1 lifts tool0 by 1.5 × as much
    up = Q.copy()
    up[:, 0] += 0.1
    np.testing.assert_allclose(arm.tip_poses(up)[:, 2, 3] - reference[:, 2, 3], 0.15, atol=1e-12)


def test_corrected_origins_of_followers_are_written_and_read_back(
    lift: Path, tmp_path: Path
) -> None:
    # simulate --truth writes the perturbed arm, followers' origins corrected too; Pinocchio
    # and yourdfpy then place tool0 as robokin's chain with those corrections does
    truth, out = tmp_path / "truth.urdf", tmp_path / "m.csv"
    status = main(["simulate", str(lift), "-n", "5", "--noise", "0", "--perturb",
                   "placement=0.002,0.002", "--truth", str(truth), "-o", str(out)])  # fmt: skip
    assert status == 0
    arm = load_urdf_arm(lift)
    perturbed = perturb_placement(arm, 0.002, 0.002, [0, 1])
    assert {"stage2", "parallel"} <= set(perturbed.corrections)
    Q = _poses(20, 2)
    expected = perturbed.tip_poses(Q)
    assert np.abs(expected - arm.tip_poses(Q)).max() > 1e-3  # the corrections matter
    np.testing.assert_allclose(_pinocchio(truth, Q), expected, atol=1e-12)
    np.testing.assert_allclose(_yourdfpy(truth, Q), expected, atol=1e-12)
    m = read_measurements(out, arm)
    np.testing.assert_allclose(m.x, perturbed.tip_poses(m.q)[:, :3, 3], atol=1e-12)


def test_the_jacobian_includes_the_followers_dependence_on_its_leader(lift: Path) -> None:
    arm = load_urdf_arm(lift)
    m = simulate(arm, 40, 0.001, seed=3, world=WORLD, markers=MARKER[None])
    kinds, _ = expand(["placement", "world", "marker"], arm)
    model = ParameterModel(arm, kinds)
    model.set_frame("world", WORLD)
    v = model.start() + np.random.default_rng(4).normal(0.0, 0.01, len(kinds))
    residuals = Residuals(model, fit_data(m), 1.0, 1.0, general=True)
    _, J = residuals.both(v)
    h = 1e-6
    numeric = np.empty_like(J)
    for c in range(len(v)):
        step = np.zeros(len(v))
        step[c] = h
        numeric[:, c] = (residuals.residuals(v + step) - residuals.residuals(v - step)) / (2 * h)
    np.testing.assert_allclose(J, numeric, atol=1e-7)
    # the followers' own placement columns are there and act
    for name in ("stage2.roll", "parallel.y", "parallel.yaw"):
        assert np.abs(J[:, model.names.index(name)]).max() > 1e-3, name


def test_simulate_then_calibrate_recovers_the_arm_and_the_file_predicts_as_the_fit(
    lift: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    truth, csv, out = tmp_path / "truth.urdf", tmp_path / "tracker.csv", tmp_path / "out"
    noise = 0.00005
    status = main(["simulate", str(lift), "-n", "150", "--noise", str(noise), "--perturb",
                   "placement=0.001,0.001", "--world", "2,-0.5,0.1,0,0,0.4", "--marker",
                   "0.02,0.03,0.06", "--seed", "7", "--truth", str(truth),
                   "-o", str(csv)])  # fmt: skip
    assert status == 0, capsys.readouterr().err
    status = main(["calibrate", str(lift), str(csv), "--params", "placement,world,marker",
                   "--out-dir", str(out)])  # fmt: skip
    captured = capsys.readouterr()
    assert status == 0, captured.err
    calibrated = out / "lift_calibrated.urdf"
    report = json.loads((out / "calibration.json").read_text())
    W = np.array(report["frames"]["world"]["matrix"])
    M = np.array(report["frames"]["marker"]["matrix"])
    # the written file, read by yourdfpy, predicts the training points as the fit did
    arm = load_urdf_arm(lift)
    m = read_measurements(csv, arm)
    written = (W @ _yourdfpy(calibrated, m.q) @ M)[:, :3, 3]
    fitted = load_urdf_arm(calibrated).tip_poses(m.q)
    np.testing.assert_allclose(written, (W @ fitted @ M)[:, :3, 3], atol=1e-9)
    rms_fit = float(np.sqrt(np.mean(np.sum((written - m.x) ** 2, axis=1))))
    assert rms_fit < 2 * noise, rms_fit
    # and the true arm at fresh poses within the noise (the nominal one is millimetres off)
    Q = _poses(500, 8)
    true = (WORLD @ _pinocchio(truth, Q) @ transform(None, MARKER))[:, :3, 3]
    predicted = (W @ _pinocchio(calibrated, Q) @ M)[:, :3, 3]
    nominal = (W @ _pinocchio(lift, Q) @ M)[:, :3, 3]
    rms = float(np.sqrt(np.mean(np.sum((predicted - true) ** 2, axis=1))))
    before = float(np.sqrt(np.mean(np.sum((nominal - true) ** 2, axis=1))))
    assert rms < noise and before > 20 * rms, (rms, before)


def test_a_follower_column_is_ignored_with_a_note(
    lift: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    arm = load_urdf_arm(lift)
    csv = tmp_path / "m.csv"
    csv.write_text("stage1,stage2,j1,j2,j3,parallel,j4,j5,j6,x,y,z\n"
                   "0.2,0.9,0.1,0.2,0.3,7,0.4,0.5,0.6,1,2,3\n")  # fmt: skip
    with caplog.at_level(logging.INFO, logger="robokin.io.columns"):
        m = read_measurements(csv, arm)
    np.testing.assert_allclose(m.q, [[0.2, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6]])
    notes = [r.getMessage() for r in caplog.records]
    assert any("ignoring column stage2 (it mimics stage1: its value is 0.5 · stage1 + 0.02)"
               in n for n in notes), notes  # fmt: skip
    assert any("ignoring column parallel (it mimics j3" in n for n in notes), notes
    # one q column per moving joint is a file for another arm, and the error says why
    csv.write_text("q1,q2,q3,q4,q5,q6,q7,q8,q9,x,y,z\n0,0,0,0,0,0,0,0,0,1,2,3\n")
    with pytest.raises(MeasurementError, match=r"2 mimic joint.*stage2 mimics stage1, parallel"):
        read_measurements(csv, arm)


def test_robokin_dh_refuses_a_follower_and_says_why(
    lift: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "lift.toml"
    status = main(["dh", str(lift), "-o", str(out)])
    err = capsys.readouterr().err
    line = LIFT.splitlines().index('  <joint name="stage2" type="prismatic">') + 1
    assert status == 2 and err.count("\n") == 1, err
    assert err.startswith(f"robokin: error: {lift}:{line}: joint 'stage2' mimics 'stage1': a DH"
                          " table has one independent variable per row"), err  # fmt: skip
    assert "robokin calibrate ROBOT.urdf" in err
    assert not out.exists()
    # a chain before the followers still has its table
    assert urdf_to_table(lift, base="column2", tip="l3").table.n == 3


def test_a_leader_outside_the_chain_is_one_located_error(
    lift: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    line = LIFT.splitlines().index('  <joint name="stage2" type="prismatic">') + 1
    with pytest.raises(TableError) as caught:
        read_chain(lift, base="column1")
    assert caught.value.line == line and caught.value.file == str(lift)
    assert "'stage2' mimics 'stage1', which is not a moving joint" in caught.value.message
    csv, out = tmp_path / "m.csv", tmp_path / "out"
    csv.write_text("q1,q2,q3,q4,q5,q6,x,y,z\n0,0,0,0,0,0,1,2,3\n")
    status = main(["calibrate", str(lift), str(csv), "--base", "column1", "--params",
                   "placement", "--out-dir", str(out)])  # fmt: skip
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1, err
    assert err.startswith(f"robokin: error: {lift}:{line}: joint 'stage2' mimics 'stage1'"), err
    assert "--base" in err and "--tip" in err and "base=" not in err, err
    assert not out.exists()


def test_a_follower_of_a_follower_and_a_cycle(tmp_path: Path) -> None:
    chained = tmp_path / "chained.urdf"
    # j4 follows parallel, which follows j3: j4 = 2 · (−j3) + 0.1
    chained.write_text(LIFT.replace('<limit lower="-3" upper="3" effort="10" velocity="1"/>\n'
                                    '  </joint>\n  <joint name="j5"',
                                    '<limit lower="-3" upper="3" effort="10" velocity="1"/>\n'
                                    '    <mimic joint="parallel" multiplier="2" offset="0.1"/>\n'
                                    '  </joint>\n  <joint name="j5"'))  # fmt: skip
    arm = load_urdf_arm(chained)
    assert arm.joint_names == ["stage1", "j1", "j2", "j3", "j5", "j6"]
    Q = np.delete(_poses(10, 5), 4, axis=1)
    hand = []
    for q in Q:  # a plain product of the file's transforms, each follower by its rule
        values = dict(zip(arm.joint_names, q, strict=True))
        values["stage2"] = 0.5 * values["stage1"] + 0.02
        values["parallel"] = -values["j3"]
        values["j4"] = 2.0 * values["parallel"] + 0.1
        T = np.eye(4)
        for joint in arm.moving:
            T = T @ joint.fixed @ joint_motion(joint.type, joint.axis, values[joint.name])
        hand.append(T @ arm.chain.T_last_tip)
    np.testing.assert_allclose(arm.tip_poses(Q), np.array(hand), atol=1e-12)
    # inverse kinematics' chain too (Pinocchio's own mimic joints refuse this file)
    solver = arm_from_urdf(chained)
    assert solver.joint_names == tuple(arm.joint_names)
    np.testing.assert_allclose(chain_kinematics(solver.chain, Q)[0], np.array(hand), atol=1e-12)
    np.testing.assert_allclose(np.array([solver.tip_pose(q) for q in Q]), np.array(hand),
                               atol=1e-12)  # fmt: skip
    cycle = tmp_path / "cycle.urdf"
    cycle.write_text(LIFT.replace(  # j3 follows parallel, which follows j3
        '<axis xyz="0 0 1"/>\n    <limit lower="-2.5"',
        '<axis xyz="0 0 1"/>\n    <mimic joint="parallel"/>\n    <limit lower="-2.5"'))  # fmt: skip
    with pytest.raises(TableError, match="cycle of mimic joints"):
        read_chain(cycle)


def test_inverse_kinematics_drives_the_independent_joints(lift: Path) -> None:
    arm = arm_from_urdf(lift)
    assert arm.joint_names == tuple(VARIABLES)
    Q = _poses(6, 6)
    np.testing.assert_allclose(np.array([arm.tip_pose(q) for q in Q]), _pinocchio(lift, Q),
                               atol=1e-12)  # fmt: skip
    for backend in ("numpy", "numba"):
        T, J = chain_kinematics(arm.chain, Q, backend=backend)
        np.testing.assert_allclose(T, _pinocchio(lift, Q), atol=1e-12)
        h = 1e-6
        for c in range(arm.n):
            step = np.zeros(arm.n)
            step[c] = h
            plus, _ = chain_kinematics(arm.chain, Q + step, backend=backend)
            minus, _ = chain_kinematics(arm.chain, Q - step, backend=backend)
            numeric = (plus[:, :3, 3] - minus[:, :3, 3]) / (2 * h)
            np.testing.assert_allclose(J[:, :3, c], numeric, atol=1e-8)
    # stage1's column is 1.5 × the column axis: its follower's half stroke added
    np.testing.assert_allclose(J[:, 2, 0], 1.5, atol=1e-12)
    result = ik(arm, T[:, :3, 3], seed=0)
    assert result.converged.all() and result.error_pos.max() < 1e-9
    reached = np.array([arm.tip_pose(q) for q in result.q])[:, :3, 3]
    np.testing.assert_allclose(reached, T[:, :3, 3], atol=1e-9)


def test_poses_are_planned_for_a_chain_with_followers(
    lift: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    poses = tmp_path / "planned.csv"
    status = main(["poses", str(lift), "-n", "20", "--params", "placement,world,marker",
                   "--candidates", "300", "-o", str(poses)])  # fmt: skip
    assert status == 0, capsys.readouterr().err
    header = poses.read_text().splitlines()[0]
    assert header == "index,q1,q2,q3,q4,q5,q6,q7"


# real robots whose chains hold a follower and its leader: PR2's finger tip follows its finger,
# the xArm gripper's finger its drive joint, Romeo's finger links its hand (two followers)
REAL = [
    ("erd", "pr2_description/urdf/pr2.urdf", "l_gripper_l_finger_tip_link", True),
    ("pybullet_data", "xarm/xarm6_with_gripper.urdf", "left_finger", True),
    # Pinocchio refuses Romeo's mimic joints ("not in the kinematic tree"): yourdfpy alone
    ("erd", "romeo_description/urdf/romeo.urdf", "LFinger13Link", False),
]


def _real(folder: str, name: str) -> Path:
    return (robots_folder() if folder == "erd" else Path(pybullet_data.getDataPath())) / name


@pytest.mark.parametrize(("folder", "name", "tip", "pinocchio"), REAL)
def test_real_robots_chains_with_followers_are_yourdfpys_and_pinocchios(
    folder: str, name: str, tip: str, pinocchio: bool
) -> None:
    path = _real(folder, name)
    arm = load_urdf_arm(path, tip=tip)
    assert arm.followers and len(arm.moving) == arm.n + len(arm.followers)
    lower, upper = arm.limits()
    Q = np.random.default_rng(9).uniform(lower, upper, size=(8, arm.n))
    T = arm.tip_poses(Q)
    robot = yourdfpy.URDF.load(str(path), load_meshes=False, load_collision_meshes=False,
                               build_collision_scene_graph=False)  # fmt: skip
    for q, T_k in zip(Q, T, strict=True):
        robot.update_cfg(dict(zip(arm.joint_names, q, strict=True)))
        np.testing.assert_allclose(robot.get_transform(tip, arm.chain.base), T_k, atol=1e-12)
    if not pinocchio:
        return
    model = pin.buildModelFromUrdf(str(path), mimic=True)
    data = model.createData()
    for q, T_k in zip(Q, T, strict=True):
        configuration = pin.neutral(model)
        for joint, value in zip(arm.joint_names, q, strict=True):
            at = model.joints[model.getJointId(joint)]
            if at.nq == 2:  # a continuous joint: (cos, sin)
                configuration[at.idx_q : at.idx_q + 2] = np.cos(value), np.sin(value)
            else:
                configuration[at.idx_q] = value
        pin.framesForwardKinematics(model, data, configuration)
        base, end = (data.oMf[model.getFrameId(f)] for f in (arm.chain.base, tip))
        np.testing.assert_allclose((base.inverse() * end).homogeneous, T_k, atol=1e-12)


def test_a_real_robots_finger_whose_leader_is_the_other_finger_is_located() -> None:
    path = _real("erd", "panda_description/urdf/panda.urdf")
    line = next(j.sourceline for j in etree.parse(str(path)).getroot().findall("joint")
                if j.get("name") == "panda_finger_joint2")  # fmt: skip
    with pytest.raises(TableError) as caught:
        read_chain(path, tip="panda_rightfinger")
    assert caught.value.line == line
    assert caught.value.message.startswith(
        "joint 'panda_finger_joint2' mimics 'panda_finger_joint1', which is not a moving joint"
    )


def test_a_followers_offset_is_a_length_or_an_angle_by_its_own_type(lift: Path) -> None:
    # a follower has an offset (parameters.expand) but no column: the prior's tolerance, the
    # physical scale of what the measurements resolve and the labels all take its own type
    # (they looked it up among the independent joints: ValueError, or no label)
    from robokin.calibration.advice import quantity
    from robokin.calibration.identifiability import physical_scales
    from robokin.calibration.pipeline import calibrate
    from robokin.calibration.prior import Tolerances, tolerance_of

    arm = load_urdf_arm(lift)
    kinds, _ = expand(["stage2.offset", "parallel.offset", "j3.offset"], arm, 1, False)
    assert [quantity(f"{k.joint}.offset", arm) for k in kinds] == ["length", "angle", "angle"]
    assert physical_scales(kinds, arm, 2.0) == [2.0, 1.0, 1.0]
    tolerances = Tolerances(length=1e-3, angle=2e-3)
    assert [tolerance_of(k, arm, tolerances) for k in kinds] == [1e-3, 2e-3, 2e-3]
    m = simulate(perturb_placement(arm, 1e-3, 1e-3, seed=[2, 3]), 60, 1e-4, seed=2,
                 world=WORLD, markers=MARKER[None])  # fmt: skip
    result = calibrate(arm, m, ["offsets", "world", "marker"], prior={"angle": 2e-3})
    fitted = {p.name: p.tolerance for p in result.params}
    assert fitted["parallel.offset"] == fitted["j3.offset"] == 2e-3
    assert "stage2.offset" in [d.name for d in result.dropped]  # world.z absorbs it
    assert result.rmse_validate is None and result.mse_after < result.mse_before


def test_robokin_fk_of_the_urdf_moves_the_followers_with_their_leaders(lift: Path, capsys) -> None:
    Q = _poses(3, seed=11)
    expected = _yourdfpy(lift, Q)
    for q, T in zip(Q, expected, strict=True):
        assert main(["fk", str(lift), *map(repr, q.tolist()), "--json"]) == 0
        data = json.loads(capsys.readouterr().out)
        assert data["base"] == "base_link" and data["tip"] == "tool0"
        assert np.allclose(data["frames"]["tool0"], T, atol=1e-12)
