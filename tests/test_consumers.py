"""More URDF consumers: ikpy, the Robotics Toolbox, urchin and Drake read the generated files
frame by frame as the DH product says, and the two that pick an end effector by themselves
(ikpy's ``Chain.from_urdf_file``, the Toolbox's ``fkine(q)``) pick ``tool0``."""

from __future__ import annotations

import math
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from dh_reference import BUILTINS, Arm, arm_toml, random_arm, random_q, reference_frames

from robokin.model.tables import BUILTIN_ARMS, load_table, parse_table
from robokin.urdf.write import to_urdf

CONFIGURATIONS = 10
TOLERANCE = 1e-9  # [m, and rotation-matrix entries]
PI = math.pi


@dataclass(frozen=True)
class Generated:
    arm: Arm
    path: Path
    Q: np.ndarray  # (CONFIGURATIONS, n) random joint values within the limits

    @property
    def frame_names(self) -> list[str]:
        """Every link of the URDF: base_link, [frame0,] link1, frame1, …, tool0."""
        return [link.get("name") for link in ET.parse(self.path).getroot().findall("link")]

    def expected(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """Every link's pose in base_link at ``q``: the DH frames from the independent
        reference, link i from frame i-1 turned (or slid) by q_i about (along) its z."""
        frames = reference_frames(self.arm, q)
        previous = "frame0" if self.arm.base is not None else "base_link"
        for i, (row, value) in enumerate(zip(self.arm.rows, q, strict=True), start=1):
            if self.arm.convention == "standard":  # A_i = M_i(q_i) · S_i
                frames[f"link{i}"] = frames[previous] @ _motion(row.type, float(value))
            else:  # A_i = P_i · M_i(q_i): link i is frame i
                frames[f"link{i}"] = frames[f"frame{i}"]
            previous = f"frame{i}"
        return frames


def _motion(kind: str, value: float) -> np.ndarray:
    T = np.eye(4)
    if kind == "prismatic":
        T[2, 3] = value
    else:
        c, s = math.cos(value), math.sin(value)
        T[:2, :2] = [[c, -s], [s, c]]
    return T


def _cases() -> list[tuple[str, Arm]]:
    rng = np.random.default_rng(1313)
    random = [
        ("standard-6-base-tool", random_arm(rng, 6, "standard", None, None)),
        ("modified-5-base-up-tool-down", random_arm(rng, 5, "modified", PI / 2, -PI / 2)),
        ("modified-3", random_arm(rng, 3, "modified")),
    ]
    return [(name, BUILTINS[name]) for name in BUILTIN_ARMS] + random


CASES = _cases()


@pytest.fixture(scope="module", params=CASES, ids=[name for name, _ in CASES])
def generated(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    name, arm = request.param
    table = load_table(name) if name in BUILTINS else parse_table(arm_toml(arm))
    path = tmp_path_factory.mktemp(name) / f"{name}.urdf"
    path.write_text(to_urdf(table), encoding="utf-8")
    Q = random_q(arm, np.random.default_rng(len(name) + 13), CONFIGURATIONS)
    return Generated(arm, path, Q)


# --- ikpy --------------------------------------------------------------------------------


def _child_links(path: Path) -> dict[str, str]:
    """``{joint name: child link}``: ikpy names its links after the URDF joints."""
    root = ET.parse(path).getroot()
    return {j.get("name"): j.find("child").get("link") for j in root.findall("joint")}


# ikpy warns about every fixed joint it marks active, as it does for any URDF with fixed
# joints when no active_links_mask is given; "with no arguments" is the point of this test.
@pytest.mark.filterwarnings("ignore:Link .* is of type 'fixed':UserWarning")
def test_ikpy_reaches_tool0_by_default_and_agrees(generated) -> None:
    from ikpy.chain import Chain

    chain = Chain.from_urdf_file(str(generated.path))
    names = [link.name for link in chain.links]
    children = _child_links(generated.path)
    reached = ["base_link"] + [children[name] for name in names[1:]]
    assert reached == generated.frame_names  # every link, in order, tool0 last
    moving = [f"joint{i}" for i in range(1, generated.arm.n + 1)]
    for q in generated.Q:
        full = np.zeros(len(names))
        for name, value in zip(moving, q, strict=True):
            full[names.index(name)] = value
        poses = chain.forward_kinematics(full, full_kinematics=True)
        expected = generated.expected(q)
        for link, T in zip(reached, poses, strict=True):
            np.testing.assert_allclose(T, expected[link], rtol=0, atol=TOLERANCE, err_msg=link)
        np.testing.assert_allclose(
            chain.forward_kinematics(full), expected["tool0"], rtol=0, atol=TOLERANCE
        )


# --- the Robotics Toolbox -------------------------------------------------------------------


@pytest.mark.parametrize("loader", ["ERobot.URDF", "Robot.URDF"])
def test_robotics_toolbox_fkine_returns_tool0_and_every_link_agrees(generated, loader) -> None:
    import roboticstoolbox as rtb

    cls = rtb.ERobot if loader == "ERobot.URDF" else rtb.Robot
    with warnings.catch_warnings():
        # Robot.URDF is deprecated in favour of subclassing; it still works
        warnings.simplefilter("ignore", DeprecationWarning)
        robot = cls.URDF(str(generated.path.resolve()))
    arm = generated.arm
    assert robot.n == arm.n
    assert [link.name for link in robot.ee_links] == ["tool0"]
    by_name = {link.name: link for link in robot.links}
    assert set(by_name) == set(generated.frame_names)
    # q's order in the Toolbox: each moving link's jindex
    order = [by_name[f"link{i}"].jindex for i in range(1, arm.n + 1)]
    assert sorted(order) == list(range(arm.n))
    for q in generated.Q:
        q_rtb = np.empty(arm.n)
        q_rtb[order] = q
        expected = generated.expected(q)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # "multiple end-effectors present" must not happen
            tip = robot.fkine(q_rtb).A
        np.testing.assert_allclose(tip, expected["tool0"], rtol=0, atol=TOLERANCE)
        for name in generated.frame_names[1:]:
            T = robot.fkine(q_rtb, end=name).A
            np.testing.assert_allclose(T, expected[name], rtol=0, atol=TOLERANCE, err_msg=name)


# --- urchin ------------------------------------------------------------------------------


def test_urchin_loads_and_agrees(generated) -> None:
    import urchin

    robot = urchin.URDF.load(str(generated.path), lazy_load_meshes=True)
    arm = generated.arm
    assert [link.name for link in robot.end_links] == ["tool0"]
    assert [j.name for j in robot.actuated_joints] == [f"joint{i}" for i in range(1, arm.n + 1)]
    for i, row in enumerate(arm.rows, start=1):
        joint = robot.joint_map[f"joint{i}"]
        assert joint.joint_type == row.type
        assert (joint.limit.lower, joint.limit.upper) == (row.lower, row.upper)
    for q in generated.Q:
        poses = robot.link_fk(cfg={f"joint{i}": float(v) for i, v in enumerate(q, start=1)})
        expected = generated.expected(q)
        assert {link.name for link in poses} == set(generated.frame_names)
        for link, T in poses.items():
            np.testing.assert_allclose(
                T, expected[link.name], rtol=0, atol=TOLERANCE, err_msg=link.name
            )


# --- Drake -------------------------------------------------------------------------------


def test_drake_parses_and_agrees(generated) -> None:
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import PrismaticJoint, RevoluteJoint

    plant = MultibodyPlant(time_step=0.0)
    (model,) = Parser(plant).AddModels(str(generated.path))
    base = plant.GetFrameByName("base_link", model)
    plant.WeldFrames(plant.world_frame(), base)
    plant.Finalize()
    arm = generated.arm
    assert plant.num_positions() == arm.n
    joints = [plant.GetJointByName(f"joint{i}", model) for i in range(1, arm.n + 1)]
    kinds = {"revolute": RevoluteJoint, "prismatic": PrismaticJoint}
    for joint, row in zip(joints, arm.rows, strict=True):
        assert isinstance(joint, kinds[row.type])
        assert (joint.position_lower_limits()[0], joint.position_upper_limits()[0]) == (
            row.lower,
            row.upper,
        )
    context = plant.CreateDefaultContext()
    for q in generated.Q:
        positions = np.empty(arm.n)  # in Drake's order: each joint's position_start
        for joint, value in zip(joints, q, strict=True):
            positions[joint.position_start()] = value  # angle [rad] or translation [m]
        plant.SetPositions(context, positions)
        expected = generated.expected(q)
        for name in generated.frame_names:
            frame = plant.GetFrameByName(name, model)
            T = plant.CalcRelativeTransform(context, base, frame).GetAsMatrix4()
            np.testing.assert_allclose(T, expected[name], rtol=0, atol=TOLERANCE, err_msg=name)
