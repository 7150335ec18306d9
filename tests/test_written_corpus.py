"""What is written is what was fitted, on real robots' files.

For every serial chain of the corpus ``robokin dh`` is tested on (pybullet_data and
example-robot-data, tests/test_dh_corpus.py) with at most :data:`MAX_JOINTS` moving joints,
one per distinct file: the arm with perturbed joint placements is measured through a world
frame and a marker, calibrated with ``placement,world,marker`` (a group never fails:
members the poses cannot resolve are dropped), and the file
``write_outputs`` writes is then proven from its text alone:

- Pinocchio and yourdfpy both place every measured point where the fit did, to 1e-9 m;
- the XML tree equals the input's with the corrected joints' origins masked, and the text
  equals the input's outside the spliced spans (each span replaced one ``<origin>`` tag or
  inserted one).

Hand-written files with ``<transmission>``, ``<gazebo>`` and ``<ros2_control>`` blocks and
comments naming the joints, CDATA, and joints without ``<origin>`` go through the command
line (``robokin simulate --perturb placement=… --truth``, ``robokin calibrate``).
"""

from __future__ import annotations

import io
import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy
from lxml import etree
from test_dh_corpus import CHAINS
from threadpoolctl import threadpool_limits

from robokin.calibration.pipeline import calibrate
from robokin.calibration.report.files import write_outputs
from robokin.calibration.result import CalibrationResult
from robokin.calibration.simulation import perturb_placement, simulate
from robokin.cli import main
from robokin.io.measurements import Measurements, read_measurements, write_measurements
from robokin.model.spatial import rpy_to_matrix, transform
from robokin.urdf.arm import UrdfArm, corrected_urdf_spans, load_urdf_arm

TOLERANCE = 1e-9  # [m]
MAX_JOINTS = 7
WORLD = transform(rpy_to_matrix([0.1, -0.2, 0.5]), [1.0, 0.3, 0.2])
MARKER = np.array([[0.02, -0.01, 0.05]])


def _signature(root: ET.Element, tip: str) -> tuple[tuple[str | None, ...], ...]:
    """The chain from the root to ``tip`` as the kinematics see it (types, origins, axes,
    limits; not names): copies of one robot in several files are one chain."""
    parent = {_link(j, "child"): j for j in root.findall("joint")}
    steps = []
    while tip in parent:
        joint = parent[tip]
        parts = [joint.get("type")]
        for tag, keys in (("origin", ("xyz", "rpy")), ("axis", ("xyz",)),
                          ("limit", ("lower", "upper"))):  # fmt: skip
            element = joint.find(tag)
            parts += [None if element is None else element.get(key) for key in keys]
        steps.append(tuple(parts))
        tip = _link(joint, "parent")
    return tuple(steps)


def _link(joint: ET.Element, which: str) -> str:
    element = joint.find(which)
    return "" if element is None else element.get("link", "")


def _distinct() -> list[tuple[str, Path, str]]:
    """(label, file, tip) of each chain to test: one per distinct kinematic chain of at
    most :data:`MAX_JOINTS` moving joints."""
    seen, out = set(), []
    for label, path, routes in CHAINS:
        text = path.read_text(encoding="utf-8", errors="replace")
        root = ET.fromstring(re.sub(r"\A\s*<\?xml[^>]*\?>", "", text))
        for route in routes:
            signature = _signature(root, route.tip)
            if len(route.joints) <= MAX_JOINTS and signature not in seen:
                seen.add(signature)
                out.append((label, path, route.tip))
    return out


SELECTED = _distinct()


def _poses(arm: UrdfArm, n: int, seed: int) -> np.ndarray:
    lower, upper = arm.limits()
    lo = np.maximum(np.minimum(lower, upper), -np.pi)
    hi = np.minimum(np.maximum(lower, upper), np.pi)
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, arm.n))


def _fit_points(result: CalibrationResult, m: Measurements) -> np.ndarray:
    """Where the fit put each point: measured + residual, ``(N, K, 3)``."""
    return m.points + result.residuals_after.reshape(m.n_samples, -1, 3)


def _setup(tips: np.ndarray, result: CalibrationResult) -> np.ndarray:
    """``(N, K, 3)``: ``world · tip · marker`` with the fitted set-up."""
    world = result.frames["world"]
    markers = [T[:3, 3] for name, T in result.frames.items() if name.startswith("marker")]
    T = np.einsum("ij,njk->nik", world, tips)
    return np.stack([T[:, :3, :3] @ p + T[:, :3, 3] for p in markers], axis=1)


def pinocchio_tips(path: Path, arm: UrdfArm, Q: np.ndarray) -> np.ndarray:
    """``T_base_tip`` of the written file by Pinocchio (urdfdom)."""
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    base = model.getFrameId(arm.chain.base, pin.FrameType.BODY)
    tip = model.getFrameId(arm.chain.tip, pin.FrameType.BODY)
    out = []
    for values in Q:
        q = pin.neutral(model)
        for name, value in zip(arm.joint_names, values, strict=True):
            joint = model.joints[model.getJointId(name)]
            if joint.nq == 2:  # continuous: cos, sin
                q[joint.idx_q : joint.idx_q + 2] = np.cos(value), np.sin(value)
            else:
                q[joint.idx_q] = value
        pin.framesForwardKinematics(model, data, q)
        out.append((data.oMf[base].inverse() * data.oMf[tip]).homogeneous)
    return np.array(out)


def yourdfpy_tips(path: Path, arm: UrdfArm, Q: np.ndarray) -> np.ndarray:
    """``T_base_tip`` of the written file by yourdfpy's scene graph.  Its visuals and
    collisions are left out (yourdfpy refuses geometries that urdfdom skips, and they
    place nothing); every kinematic element is read from the file."""
    root = etree.parse(str(path)).getroot()
    for element in root.xpath("link/visual | link/collision"):
        element.getparent().remove(element)
    robot = yourdfpy.URDF.load(io.BytesIO(etree.tostring(root)), load_meshes=False,
                               build_collision_scene_graph=False)  # fmt: skip
    out = []
    for values in Q:
        robot.update_cfg(dict(zip(arm.joint_names, values, strict=True)))
        out.append(robot.get_transform(arm.chain.tip, arm.chain.base))
    return np.array(out)


def _masked_tree(text: str, joints: set[str]) -> list[tuple[str, dict[str, str], str, str]]:
    """Every node in document order with the corrected joints' ``<origin>`` left out."""
    root = etree.fromstring(text.encode("utf-8"))
    out = []
    for node in root.iter():
        parent = node.getparent()
        kinematic = parent is not None and parent.tag == "joint" and parent.getparent() is root
        if node.tag == "origin" and kinematic and parent.get("name") in joints:
            continue
        attributes = dict(node.attrib) if isinstance(node.tag, str) else {}
        tail = (node.tail or "").strip() if node is not root else ""
        out.append((str(node.tag), attributes, (node.text or "").strip(), tail))
    return out


def replaced(old: bytes, new: bytes, spans: list[tuple[int, int]]) -> list[bytes]:
    """What each span of ``new`` replaced in ``old``; asserts that ``new`` outside the
    spans is ``old`` outside those pieces (found in order)."""
    pieces, last = [], 0
    for start, end in spans:
        pieces.append(new[last:start])
        last = end
    pieces.append(new[last:])
    assert old.startswith(pieces[0]) and old.endswith(pieces[-1])
    gaps, at = [], len(pieces[0])
    for piece in pieces[1:-1]:
        found = old.index(piece, at)
        gaps.append(old[at:found])
        at = found + len(piece)
    gaps.append(old[at : len(old) - len(pieces[-1])])
    return gaps


def prove_written(written: Path, nominal: UrdfArm, result: CalibrationResult,
                  m: Measurements) -> None:  # fmt: skip
    """The written file, from its text alone, predicts ``m`` as the fit did, and equals the
    input outside the corrected origins."""
    fit = _fit_points(result, m)
    for reader in (pinocchio_tips, yourdfpy_tips):
        predicted = _setup(reader(written, nominal, m.q), result)
        gap = float(np.abs(predicted - fit).max())
        assert gap < TOLERANCE, f"{reader.__name__}: {gap:.3g} m from the fit"
    assert isinstance(result.table, UrdfArm)
    text, spans = corrected_urdf_spans(result.table)
    assert written.read_text(encoding="utf-8") == text
    corrected = set(result.table.corrections)
    assert _masked_tree(text, corrected) == _masked_tree(nominal.text, corrected)
    gaps = replaced(nominal.text.encode("utf-8"), text.encode("utf-8"), spans)
    assert len(gaps) == len(corrected)
    for gap in gaps:  # one <origin> tag each, or an insertion where the joint had none
        assert gap == b"" or (gap.startswith(b"<origin") and gap.count(b"<") == 1), gap


def _calibrated(arm: UrdfArm, m: Measurements) -> CalibrationResult:
    # BLAS on one thread, as the command line has it: small fits gain nothing from more,
    # and on a busy machine their spinning threads made some fits 20 times slower
    with threadpool_limits(limits=1, user_api="blas"):
        return calibrate(arm, m, params=["placement", "world", "marker"])


@pytest.mark.slow
@pytest.mark.parametrize(("label", "path", "tip"), SELECTED,
                         ids=[f"{label}:{tip}" for label, _, tip in SELECTED])  # fmt: skip
def test_the_written_file_predicts_what_was_fitted(
    tmp_path: Path, label: str, path: Path, tip: str
) -> None:
    arm = load_urdf_arm(path, tip=tip)
    truth = perturb_placement(arm, 1e-3, 1e-3, seed=len(label))
    Q = _poses(arm, 3 * arm.n + 10, len(tip))
    m = simulate(truth, len(Q), 1e-5, seed=2, world=WORLD, markers=MARKER, poses=Q)
    result = _calibrated(arm, m)
    assert isinstance(result.table, UrdfArm) and result.table.corrections
    paths = write_outputs(result, tmp_path, "m.csv", "robokin calibrate …", samples=[m])
    written = next(p for p in paths if p.suffix == ".urdf")
    prove_written(written, arm, result, m)


def test_the_corpus_is_large() -> None:
    # a guard against a silently empty test
    assert len(SELECTED) > 100
    assert {Path(label).stem for label, _, _ in SELECTED} >= {"ur5_robot", "panda", "model"}


# A ROS-style vendor file: the joints are named first by <transmission>, <ros2_control> and
# <gazebo> blocks, a comment and a CDATA section; two joints have no <origin>.
VENDOR = """<?xml version="1.0" encoding="utf-8"?>
<!-- generated by xacro from acme.urdf.xacro; the old elbow was
     <joint name="elbow" type="revolute"><origin xyz="0 0 9" rpy="0 0 0"/></joint> -->
<robot name="acme" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <transmission name="shoulder_pan_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="shoulder_pan">
      <hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface>
    </joint>
    <actuator name="shoulder_pan_motor"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="elbow_trans">
    <joint name="elbow"><hardwareInterface>PositionJointInterface</hardwareInterface></joint>
  </transmission>
  <ros2_control name="acme" type="system">
    <hardware><plugin>mock_components/GenericSystem</plugin></hardware>
    <joint name="shoulder_lift"><command_interface name="position"/></joint>
    <joint name="wrist"><state_interface name="position"/></joint>
  </ros2_control>
  <gazebo reference="elbow">
    <![CDATA[<joint name="elbow" type="revolute"><origin xyz="1 1 1"/></joint>]]>
  </gazebo>
  <link name="base_link">
    <visual><geometry><mesh filename="package://acme/meshes/base.dae"/></geometry></visual>
  </link>
  <link name="shoulder"/>
  <link name="upper_arm"/>
  <link name="forearm"/>
  <link name="wrist_link"/>
  <link name="tool0"/>
  <joint name="shoulder_pan" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder"/>
    <origin xyz="0 0 0.089159" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.1" upper="3.1" effort="150" velocity="3.15"/>
  </joint>
  <joint name="shoulder_lift" type="revolute">
    <parent link="shoulder"/>
    <child link="upper_arm"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.1" upper="3.1" effort="150" velocity="3.15"/>
  </joint>
  <joint rpy_note="an attribute that is not urdf" name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin rpy='0.0 0.3 0.0' xyz='0.1 0.13585 0.425'/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.1" upper="3.1" effort="150" velocity="3.15"/>
  </joint>
  <joint name="wrist" type="revolute">
    <parent link="forearm"/>
    <child link="wrist_link"/>
    <axis xyz="0.6 0 0.8"/>
    <limit lower="-3.1" upper="3.1" effort="28" velocity="3.2"/>
  </joint>
  <joint name="flange" type="fixed">
    <parent link="wrist_link"/>
    <child link="tool0"/>
    <origin xyz="0.05 0.1 0.39225" rpy="0 0.2 0"/>
  </joint>
</robot>
"""


def test_a_vendor_file_through_the_command_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, truth, csv = tmp_path / "acme.urdf", tmp_path / "truth.urdf", tmp_path / "m.csv"
    path.write_text(VENDOR, encoding="utf-8")
    simulated = ["simulate", str(path), "-n", "40", "--noise", "0.00001", "--perturb",
                 "placement=0.001,0.001", "--world", "1,0.3,0.2,0.1,-0.2,0.5", "--marker",
                 "0.02,-0.01,0.05", "--seed", "7", "--truth", str(truth),
                 "-o", str(csv)]  # fmt: skip
    assert main(simulated) == 0
    out = tmp_path / "out"
    argv = ["calibrate", str(path), str(csv), "--params", "placement,world,marker"]
    assert main([*argv, "--out-dir", str(out)]) == 0, capsys.readouterr().err
    arm = load_urdf_arm(path)
    m = read_measurements(csv, arm)
    result = calibrate(arm, m, params=["placement", "world", "marker"])  # what the run fitted
    assert json.loads((out / "calibration.json").read_text())["mse_after"] == result.mse_after
    prove_written(out / "acme_calibrated.urdf", arm, result, m)
    # the truth file: only the kinematic joints' origins moved, and it measures the points
    text = truth.read_text(encoding="utf-8")
    names = set(arm.joint_names)
    assert _masked_tree(text, names) == _masked_tree(VENDOR, names)
    tips = pinocchio_tips(truth, arm, m.q)
    T = np.einsum("ij,njk->nik", WORLD, tips)
    points = T[:, :3, :3] @ MARKER[0] + T[:, :3, 3]
    assert float(np.abs(points - m.points[:, 0]).max()) < 1e-4  # 10 σ of the noise


def test_a_ur5_with_its_transmissions_first_is_written_as_fitted(tmp_path: Path) -> None:
    # issue 21 as found: ur_description's transmissions name each joint before its
    # kinematic element; the old first-match writer put the corrections there, and the
    # written file missed the validation poses by 3.8 mm where the console said 0.024 mm
    from robokin.urdf.examples import robots_folder

    text = (robots_folder() / "ur_description/urdf/ur5_robot.urdf").read_text()
    blocks = re.findall(r"\s*<transmission.*?</transmission>", text, flags=re.S)
    assert len(blocks) == 6
    for block in blocks:
        text = text.replace(block, "", 1)
    at = text.index(">", text.index("<robot")) + 1
    path = tmp_path / "ur5_ros.urdf"
    path.write_text(text[:at] + "".join(blocks) + text[at:])
    arm = load_urdf_arm(path)
    truth = perturb_placement(arm, 0.001, 0.001, seed=3)
    fit = simulate(truth, 60, 0.00005, seed=3, world=WORLD, markers=MARKER)
    check = simulate(truth, 200, 0.0, seed=4, world=WORLD, markers=MARKER)
    csv, validate = tmp_path / "fit.csv", tmp_path / "check.csv"
    write_measurements(fit, csv, arm)
    write_measurements(check, validate, arm)
    out = tmp_path / "out"
    assert main(["calibrate", str(path), str(csv), "--params", "placement,world,marker",
                 "--validate", str(validate), "--out-dir", str(out)]) == 0  # fmt: skip
    report = json.loads((out / "calibration.json").read_text())
    frames = {name: np.array(f["matrix"]) for name, f in report["frames"].items()}
    tips = pinocchio_tips(out / "ur5_ros_calibrated.urdf", arm, check.q)
    T = np.einsum("ij,njk->nik", frames["world"], tips)
    predicted = T[:, :3, :3] @ frames["marker"][:3, 3] + T[:, :3, 3]
    rms = float(np.sqrt(np.mean(np.sum((predicted - check.points[:, 0]) ** 2, axis=1))))
    assert rms == pytest.approx(report["rmse_validate"]["after"], rel=1e-6, abs=1e-12)
    assert rms < 1e-4  # and it is the calibrated arm's: well below the 1 mm perturbation
