"""Calibrating a URDF in place: placement corrections, the file written back, three readers.

The "real" robot is example-robot-data's UR5 with every joint origin moved by about 1 mm and
1 mrad; a tracker 1 m away measures a marker on the tool.  The calibrated file must predict
the marker at fresh poses to 0.035 mm, differ from the input only in the corrected origins,
and be read the same way by Pinocchio, yourdfpy and MuJoCo.
"""

from __future__ import annotations

import json
import re
from importlib import metadata
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest
import yourdfpy
from lxml import etree

from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.parameters import expand
from robokin.calibration.pipeline import calibrate
from robokin.calibration.simulation import perturb_placement, simulate
from robokin.cli import main
from robokin.io.measurements import measurements_csv, read_measurements
from robokin.kinematics.serial import evaluate
from robokin.model.spatial import rpy_to_matrix, transform
from robokin.urdf.arm import UrdfArm, corrected_urdf, load_urdf_arm

ROBOTS = "cmeel.prefix/share/example-robot-data/robots"
UR5_URDF = Path(str(metadata.distribution("example-robot-data").locate_file(ROBOTS)))
UR5_URDF = UR5_URDF / "ur_description/urdf/ur5_robot.urdf"
WORLD = transform(rpy_to_matrix(np.radians([0.0, 0.0, 30.0])), [1.0, 0.2, 0.3])
MARKER = np.array([[0.03, -0.02, 0.08]])

# a chain with a fixed joint between moving ones, a continuous joint about a skew axis, a
# prismatic joint, and a joint with no <origin> element at all
SMALL = """<?xml version="1.0"?>
<!-- a test arm -->
<robot name="small">
  <link name="base"/>
  <link name="a"/>
  <link name="b"/>
  <link name="c"/>
  <link name="d"/>
  <link name="tip"/>
  <link name="tool"/>
  <joint name="j1" type="revolute">
    <parent link="base"/>
    <child link="a"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <joint name="bracket" type="fixed">
    <parent link="a"/>
    <child link="b"/>
    <origin xyz="0.1 0 0.2" rpy="0.3 0 0"/>
  </joint>
  <joint name="j2" type="continuous">
    <parent link="b"/>
    <child link="c"/>
    <origin xyz="0 0.25 0" rpy="0 0.2 0"/>
    <axis xyz="0 0.6 0.8"/>
  </joint>
  <joint name="j3" type="prismatic">
    <parent link="c"/>
    <child link="d"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0" upper="0.4" effort="10" velocity="1"/>
  </joint>
  <joint name="j4" type="revolute">
    <parent link="d"/>
    <child link="tip"/>
    <origin xyz="0.05 0.02 0.3" rpy="0 0 0.4"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <joint name="flange" type="fixed">
    <parent link="tip"/>
    <child link="tool"/>
    <origin xyz="0.1 0 0.05" rpy="0 0.5 0"/>
  </joint>
</robot>
"""


def _pinocchio_tips(path: Path | str, tip: str, Q: np.ndarray) -> np.ndarray:
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    frame = model.getFrameId(tip)
    ids = list(range(1, model.njoints))  # the chain's joints, in order
    out = []
    for values in Q:
        q = np.zeros(model.nq)
        for j, value in zip(ids, values, strict=True):
            at = model.idx_qs[j]
            if model.nqs[j] == 2:  # a continuous joint: (cos, sin)
                q[at : at + 2] = np.cos(value), np.sin(value)
            else:
                q[at] = value
        pin.framesForwardKinematics(model, data, q)
        out.append(data.oMf[frame].homogeneous.copy())
    return np.array(out)


def _fresh(arm: UrdfArm, n: int, seed: int) -> np.ndarray:
    lower, upper = arm.limits()
    return np.random.default_rng(seed).uniform(lower, upper, size=(n, arm.n))


def test_placement_jacobian_is_pinocchios_kinematic_regressor() -> None:
    arm = load_urdf_arm(UR5_URDF)
    kinds, _ = expand(["placement"], arm, 1, True)
    model = ParameterModel(arm, kinds, 1, True)
    values, slots, D = model.jacobian_slots(model.start())
    Q = _fresh(arm, 5, 1)
    e = evaluate(model.chain, values, Q, slots)
    robot = pin.buildModelFromUrdf(str(UR5_URDF))
    data = robot.createData()
    tool0 = robot.getFrameId("tool0")
    for n, q in enumerate(Q):
        pin.forwardKinematics(robot, data, q)
        pin.updateFramePlacements(robot, data)
        R = pin.computeFrameKinematicRegressor(
            robot, data, tool0, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        # columns joint by joint: translation x, y, z then rotation about x, y, z of the
        # joint's placement -- at zero correction, exactly our x, y, z, roll, pitch, yaw
        np.testing.assert_allclose((e.d_points @ D)[n, 0], R[:3], atol=1e-12)
        np.testing.assert_allclose((e.d_rotation @ D)[n], R[3:], atol=1e-12)


def test_placement_jacobian_matches_finite_differences_away_from_zero(tmp_path: Path) -> None:
    path = tmp_path / "small.urdf"
    path.write_text(SMALL)
    arm = load_urdf_arm(path)
    assert arm.joint_names == ["j1", "j2", "j3", "j4"]
    kinds, _ = expand(["placement", "offsets", "world", "marker"], arm, 1, True)
    model = ParameterModel(arm, kinds, 1, True)
    model.set_frame("marker", transform(rpy_to_matrix([0.1, 0.2, 0.3]), [0.02, 0.01, 0.03]))
    v = model.start() + np.random.default_rng(2).normal(0.0, 0.05, len(kinds))
    Q = _fresh(arm, 6, 3)
    values, slots, D = model.jacobian_slots(v)
    e = evaluate(model.chain, values, Q, slots, tool=True)
    # the chain at v is the corrected file, as Pinocchio reads it
    corrected = model.table_at(v)
    out = tmp_path / "corrected.urdf"
    out.write_text(corrected_urdf(corrected))
    world = model.frame_at(v, "world")  # the chain's root is the instrument frame
    np.testing.assert_allclose(e.tool, world @ _pinocchio_tips(out, "tool", Q), atol=1e-12)
    np.testing.assert_allclose(e.tool, world @ corrected.tip_poses(Q), atol=1e-12)
    h = 1e-7
    for c, kind in enumerate(kinds):
        step = np.zeros_like(v)
        step[c] = h
        up = evaluate(model.chain, model.values(v + step)[0], Q)
        down = evaluate(model.chain, model.values(v - step)[0], Q)
        np.testing.assert_allclose((e.d_points @ D)[..., c], (up.points - down.points) / (2 * h),
                                   atol=1e-7, err_msg=kind.label)  # fmt: skip


def _masked(tree: etree._ElementTree, joints: set[str]) -> list[tuple]:
    """Every node of the tree, with the corrected joints' origin values masked."""
    out = []
    for node in tree.iter():
        attrib = dict(node.attrib) if isinstance(node.tag, str) else {}
        parent = node.getparent()
        corrected = parent is not None and parent.tag == "joint" and parent.get("name") in joints
        if node.tag == "origin" and corrected and parent.getparent().tag == "robot":
            attrib = {k: "masked" if k in ("xyz", "rpy") else v for k, v in attrib.items()}
        out.append((str(node.tag), attrib, node.text, node.tail))
    return out


def test_ur5_urdf_calibration_from_the_command_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    arm = load_urdf_arm(UR5_URDF)
    truth = perturb_placement(arm, 0.001, 0.001, seed=5)
    m = simulate(truth, 100, 0.00005, seed=6, world=WORLD, markers=MARKER)
    csv = tmp_path / "tracker.csv"
    # joint columns by the URDF's names
    text = measurements_csv(m, arm, units="mm")
    header, rest = text.split("\n", 1)
    for k, name in enumerate(arm.joint_names, start=1):
        header = header.replace(f"q{k},", f"{name},")
    csv.write_text(header + "\n" + rest)
    out = tmp_path / "out"
    status = main(["calibrate", str(UR5_URDF), str(csv), "--params", "placement,world,marker",
                   "--units", "mm", "--out-dir", str(out)])  # fmt: skip
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert sorted(p.name for p in out.iterdir()) == [
        "calibration.html", "calibration.json", "calibration.png",
        "ur5_robot_calibrated.urdf"]  # fmt: skip
    calibrated = out / "ur5_robot_calibrated.urdf"
    report = json.loads((out / "calibration.json").read_text())
    W = np.array(report["frames"]["world"]["matrix"])
    M = np.array(report["frames"]["marker"]["matrix"])
    Q = _fresh(arm, 2000, 7)
    predicted = (W @ _pinocchio_tips(calibrated, "tool0", Q) @ M)[:, :3, 3]
    true = (WORLD @ truth.tip_poses(Q) @ transform(None, MARKER[0]))[:, :3, 3]
    rms = float(np.sqrt(np.mean(np.sum((predicted - true) ** 2, axis=1))))
    assert rms < 0.035e-3, rms

    # the same file, but for the corrected origins
    original, new = UR5_URDF.read_text(), calibrated.read_text()
    assert len(original.splitlines()) == len(new.splitlines())
    changed = [b for a, b in zip(original.splitlines(), new.splitlines(), strict=True) if a != b]
    assert changed and all(re.fullmatch(r"\s*<origin [^>]*/>", line) for line in changed)
    joints = set(arm.joint_names)
    assert _masked(etree.parse(str(UR5_URDF)), joints) == _masked(etree.parse(str(calibrated)),
                                                                  joints)  # fmt: skip

    # Pinocchio, yourdfpy and MuJoCo all place tool0 as the fit did
    fitted = _pinocchio_tips(calibrated, "tool0", Q[:20])
    robot = yourdfpy.URDF.load(
        str(calibrated), load_meshes=False, build_collision_scene_graph=False
    )
    for q, T in zip(Q[:20], fitted, strict=True):
        robot.update_cfg(dict(zip(arm.joint_names, q, strict=True)))
        np.testing.assert_allclose(robot.get_transform("tool0", "base_link"), T, atol=1e-9)
    # MuJoCo cannot read the UR5's .dae meshes: the same file without geometry, which does
    # not take part in the kinematics, and with fixed links kept as bodies
    tree = etree.parse(str(calibrated))
    for element in tree.getroot().iter("visual", "collision"):
        element.getparent().remove(element)
    block = etree.SubElement(tree.getroot(), "mujoco")
    etree.SubElement(block, "compiler", fusestatic="false", discardvisual="false")
    model = mujoco.MjModel.from_xml_string(etree.tostring(tree).decode())
    data = mujoco.MjData(model)
    for q, T in zip(Q[:20], fitted, strict=True):
        for name, value in zip(arm.joint_names, q, strict=True):
            data.qpos[model.joint(name).qposadr[0]] = value
        mujoco.mj_kinematics(model, data)
        body = model.body("tool0").id
        base = model.body("base_link").id
        T_world = np.eye(4)
        T_world[:3, :3], T_world[:3, 3] = data.xmat[body].reshape(3, 3), data.xpos[body]
        T_base = np.eye(4)
        T_base[:3, :3], T_base[:3, 3] = data.xmat[base].reshape(3, 3), data.xpos[base]
        np.testing.assert_allclose(np.linalg.inv(T_base) @ T_world, T, atol=1e-9)


def test_small_chain_recovers_its_origins(tmp_path: Path) -> None:
    path = tmp_path / "small.urdf"
    path.write_text(SMALL)
    arm = load_urdf_arm(path)
    truth = perturb_placement(arm, 0.001, 0.001, seed=8)
    m = simulate(truth, 150, 0.00002, seed=9, world=WORLD, markers=MARKER)
    result = calibrate(arm, m, ["placement", "world", "marker"])
    Q = _fresh(arm, 500, 10)
    W, M = result.frames["world"], result.frames["marker"]
    predicted = (W @ result.table.tip_poses(Q) @ M)[:, :3, 3]
    true = (WORLD @ truth.tip_poses(Q) @ transform(None, MARKER[0]))[:, :3, 3]
    assert np.sqrt(np.mean(np.sum((predicted - true) ** 2, axis=1))) < 0.02e-3
    # j3 had no <origin>: the corrected file gains one, inside that joint
    text = corrected_urdf(result.table)
    j3 = text[text.index('<joint name="j3"') : text.index("</joint>", text.index('"j3"'))]
    assert "<origin " in j3
    assert text.startswith('<?xml version="1.0"?>\n<!-- a test arm -->')


def test_an_arm_corrected_before_is_calibrated_from_its_corrections(tmp_path: Path) -> None:
    """An arm that already holds corrections (a calibrated arm, in memory) is fitted as it
    is, not as its file was: its own measurements fit to rounding with the set-up alone, and
    a second calibration starts from the first one's arm and keeps what it had."""
    path = tmp_path / "small.urdf"
    path.write_text(SMALL)
    arm = load_urdf_arm(path)
    truth = perturb_placement(arm, 0.001, 0.001, seed=8)
    exact = simulate(truth, 150, 0.0, seed=9, world=WORLD, markers=MARKER)
    assert calibrate(truth, exact, ["world", "marker"]).mse_after < 1e-24
    assert calibrate(arm, exact, ["world", "marker"]).mse_after > 1e-9  # the file's arm is off
    first = calibrate(arm, simulate(truth, 150, 2e-5, seed=9, world=WORLD, markers=MARKER),
                      ["placement", "world", "marker"])  # fmt: skip
    more = simulate(truth, 300, 2e-5, seed=10, world=WORLD, markers=MARKER)
    again = calibrate(first.table, more, ["placement", "world", "marker"])
    # the second fit's corrections are small: what the first one left, at the noise
    moved = [abs(p.estimate) for p in again.params if p.name.split(".")[0] not in
             ("world", "marker")]  # fmt: skip
    assert max(moved) < 0.1 * max(abs(p.estimate) for p in first.params
                                  if p.name.split(".")[0] not in ("world", "marker"))  # fmt: skip
    Q = _fresh(arm, 500, 10)
    for result in (first, again):
        W, M = result.frames["world"], result.frames["marker"]
        predicted = (W @ result.table.tip_poses(Q) @ M)[:, :3, 3]
        true = (WORLD @ truth.tip_poses(Q) @ transform(None, MARKER[0]))[:, :3, 3]
        assert np.sqrt(np.mean(np.sum((predicted - true) ** 2, axis=1))) < 0.02e-3
    # the file written from the second arm is read back as that arm
    written = tmp_path / "again.urdf"
    written.write_text(corrected_urdf(again.table))
    np.testing.assert_allclose(load_urdf_arm(written).tip_poses(Q), again.table.tip_poses(Q),
                               atol=1e-12)  # fmt: skip


def test_offsets_of_a_urdf_are_rotations_about_the_axes(tmp_path: Path) -> None:
    path = tmp_path / "small.urdf"
    path.write_text(SMALL)
    arm = load_urdf_arm(path)
    truth_values = {"j1.offset": 0.002, "j2.offset": -0.003, "j3.offset": 0.001,
                    "j4.offset": 0.004}  # fmt: skip
    m = simulate(arm, 100, 0.0, truth_values, seed=11)
    result = calibrate(arm, m, ["offsets"])
    fitted = {p.name: p.estimate for p in result.params}
    for name, value in truth_values.items():
        assert fitted[name] == pytest.approx(value, abs=1e-9)
    # folded into the origins, an offset moves its joint's zero (j3, prismatic along −x,
    # along its own axis): the corrected arm at q is the nominal one at q + offsets
    Q = _fresh(arm, 20, 12)
    np.testing.assert_allclose(result.table.tip_poses(Q),
                               arm.tip_poses(Q + np.array([0.002, -0.003, 0.001, 0.004])),
                               atol=1e-9)  # fmt: skip


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--params", "placement", "--tip", "a", "--base", "tool"], "not below"),
        (["--params", "elbow_joint.y"], "unknown parameter 'elbow_joint.y'"),
        (["--params", "dh"], "a URDF has no DH entries"),
        (["--params", "j2.y", "--tip", "nowhere"], "no link 'nowhere'"),
    ],
)
def test_bad_urdf_requests_are_refused(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "small.urdf"
    path.write_text(SMALL)
    arm = load_urdf_arm(path)
    csv = tmp_path / "m.csv"
    csv.write_text(measurements_csv(simulate(arm, 20, 0.0, seed=1), arm))
    out = tmp_path / "out"
    status = main(["calibrate", str(path), str(csv), *argv, "--out-dir", str(out)])
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and err.startswith("robokin: error:"), err
    assert message in err, err
    assert not out.exists()


def test_a_mimic_joint_in_the_chain_is_modelled(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # j4 follows j1 (tests/test_mimic.py holds such chains to Pinocchio and yourdfpy)
    path = tmp_path / "mimic.urdf"
    path.write_text(SMALL.replace('<axis xyz="0 -1 0"/>',
                                  '<axis xyz="0 -1 0"/>\n    <mimic joint="j1"/>'))  # fmt: skip
    arm = load_urdf_arm(path)
    assert arm.joint_names == ["j1", "j2", "j3"]
    csv = tmp_path / "m.csv"
    truth = perturb_placement(arm, 0.001, 0.001, seed=3)
    csv.write_text(measurements_csv(simulate(truth, 60, 0.0, seed=4), arm))
    out = tmp_path / "out"
    status = main(["calibrate", str(path), str(csv), "--params", "placement", "--out-dir",
                   str(out)])  # fmt: skip
    captured = capsys.readouterr()
    assert status == 0, captured.err
    Q = _fresh(arm, 50, 5)
    fitted = load_urdf_arm(out / "mimic_calibrated.urdf")
    np.testing.assert_allclose(fitted.tip_poses(Q)[:, :3, 3], truth.tip_poses(Q)[:, :3, 3],
                               atol=1e-9)  # fmt: skip


def test_urdf_joint_names_as_columns(tmp_path: Path) -> None:
    path = tmp_path / "small.urdf"
    path.write_text(SMALL)
    arm = load_urdf_arm(path)
    csv = tmp_path / "m.csv"
    csv.write_text("j2,q1,j4,j3,x,y,z\n0.2,0.1,0.4,0.3,1,2,3\n")
    m = read_measurements(csv, arm)
    np.testing.assert_allclose(m.q, [[0.1, 0.2, 0.3, 0.4]])
    csv.write_text("j1,q1,j2,j3,j4,x,y,z\n0,0,0,0,0,1,2,3\n")
    with pytest.raises(Exception, match="two columns, q1 and j1"):
        read_measurements(csv, arm)


def test_poses_are_planned_for_a_urdf_and_calibrate_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    poses = tmp_path / "planned.csv"
    status = main(["poses", str(UR5_URDF), "-n", "30", "--params", "placement,world,marker",
                   "--marker", "0.03,-0.02,0.08", "--candidates", "1500", "--json",
                   "-o", str(poses)])  # fmt: skip
    captured = capsys.readouterr()
    assert status == 0, captured.err
    plan = json.loads(captured.out)
    assert plan["planned"]["log_det"] > plan["random"]["log_det"]
    # measure the planned poses on a perturbed robot and calibrate from them
    arm = load_urdf_arm(UR5_URDF)
    truth = tmp_path / "truth.urdf"
    truth.write_text(corrected_urdf(perturb_placement(arm, 0.001, 0.001, seed=13)))
    measured = tmp_path / "measured.csv"
    status = main(["simulate", str(truth), "--poses", str(poses), "--noise", "0.00005",
                   "--world", "1,0.2,0.3,0,0,0.5", "--marker", "0.03,-0.02,0.08",
                   "-o", str(measured)])  # fmt: skip
    assert status == 0, capsys.readouterr().err
    m = read_measurements(measured, arm)
    assert m.n_samples == 30
    result = calibrate(arm, m, ["placement", "world", "marker"])
    assert sorted(p.name for p in result.params) == sorted(plan["params"])
