"""Generated URDFs: the naming contract, the physical content, the committed files, and the
agreement of five URDF tools (Pinocchio, urdfdom's check_urdf, yourdfpy, MuJoCo, PyBullet)."""

from __future__ import annotations

import io
import math
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path

import mujoco
import numpy as np
import pybullet
import pytest
import yourdfpy
from dh_reference import (
    BUILTINS,
    Arm,
    Row,
    arm_toml,
    random_arm,
    random_q,
    reference_frames,
    xyz_rpy,
)

from robokin.kinematics.reference import build_model, frame_placements
from robokin.model.dh import Table
from robokin.model.tables import BUILTIN_ARMS, dump_table, load_table, parse_table
from robokin.urdf.write import to_urdf, write_urdf

ROOT = Path(__file__).resolve().parents[1]
CHECK_URDF = Path(sys.executable).parent / "check_urdf"
CONFIGURATIONS = 20
PI = math.pi


@dataclass(frozen=True)
class Case:
    id: str
    arm: Arm

    @property
    def table(self) -> Table:
        return load_table(self.id) if self.id in BUILTINS else parse_table(arm_toml(self.arm))


def _random_cases() -> list[Case]:
    rng = np.random.default_rng(2026)
    specs = [
        ("standard-7", 7, "standard", False, False),
        ("modified-6-base-up-tool-down", 6, "modified", PI / 2, -PI / 2),
        ("standard-4-base-down-tool-up", 4, "standard", -PI / 2, PI / 2),
        ("modified-1-tool", 1, "modified", False, None),
        ("standard-5-base-tool", 5, "standard", None, None),
    ]
    return [
        Case(name, random_arm(rng, n, conv, base, tool, name=name))
        for name, n, conv, base, tool in specs
    ]


CASES = [Case(name, BUILTINS[name]) for name in BUILTIN_ARMS] + _random_cases()


@pytest.fixture(scope="module", params=CASES, ids=[c.id for c in CASES])
def generated(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    """``(case, table, urdf text, urdf path, configurations)`` for one arm."""
    case: Case = request.param
    table = case.table
    text = to_urdf(table)
    path = tmp_path_factory.mktemp(case.id) / f"{case.id}.urdf"
    path.write_text(text, encoding="utf-8")
    Q = random_q(case.arm, np.random.default_rng(len(case.id)), CONFIGURATIONS)
    return case, table, text, path, Q


def link_names(n: int, base: bool) -> list[str]:
    names = ["base_link"] + (["frame0"] if base else [])
    for i in range(1, n + 1):
        names += [f"link{i}", f"frame{i}"]
    return [*names, "tool0"]


# --- the contract, read from the XML ------------------------------------------------------


def test_names_and_chain_follow_the_contract(generated) -> None:
    case, _, text, _, _ = generated
    root = ET.fromstring(text)
    assert root.tag == "robot" and root.get("name") == case.arm.name
    links = [link.get("name") for link in root.findall("link")]
    assert sorted(links) == sorted(link_names(case.arm.n, case.arm.base is not None))
    joints = root.findall("joint")
    moving = [j for j in joints if j.get("type") != "fixed"]
    assert [j.get("name") for j in moving] == [f"joint{i}" for i in range(1, case.arm.n + 1)]
    assert [j.get("type") for j in moving] == [row.type for row in case.arm.rows]
    parents = {j.find("child").get("link"): j.find("parent").get("link") for j in joints}
    first = "frame0" if case.arm.base is not None else "base_link"
    if case.arm.base is not None:
        assert parents["frame0"] == "base_link"
    for i in range(1, case.arm.n + 1):
        assert parents[f"link{i}"] == (first if i == 1 else f"frame{i - 1}")
        assert parents[f"frame{i}"] == f"link{i}"
    assert parents["tool0"] == f"frame{case.arm.n}"
    # one unbranched chain: every link has at most one child, and tool0 is the only leaf
    children = [j.find("parent").get("link") for j in joints]
    assert len(children) == len(set(children)) == len(links) - 1
    assert [name for name in links if name not in children] == ["tool0"]
    for joint in moving:
        assert [float(v) for v in joint.find("axis").get("xyz").split()] == [0.0, 0.0, 1.0]
    block = root.find("mujoco/compiler")
    assert block.get("fusestatic") == "false" and block.get("discardvisual") == "false"


def test_every_joint_has_the_table_limits_at_full_precision(generated) -> None:
    _, table, text, _, _ = generated
    root = ET.fromstring(text)
    for i, row in enumerate(table.rows(), start=1):
        limit = root.find(f"joint[@name='joint{i}']/limit")
        assert limit is not None
        # parsed back, the numbers are the table's exactly (no rounding on the way out)
        assert float(limit.get("lower")) == row.lower
        assert float(limit.get("upper")) == row.upper
        assert float(limit.get("effort")) == row.effort > 0
        assert float(limit.get("velocity")) == row.velocity > 0


def _inertia(element: ET.Element) -> np.ndarray:
    g = {k: float(element.get(k)) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
    return np.array(
        [
            [g["ixx"], g["ixy"], g["ixz"]],
            [g["ixy"], g["iyy"], g["iyz"]],
            [g["ixz"], g["iyz"], g["izz"]],
        ]
    )


def test_moving_links_have_mass_inertia_and_a_visual(generated) -> None:
    case, _, text, _, _ = generated
    root = ET.fromstring(text)
    for i in range(1, case.arm.n + 1):
        link = root.find(f"link[@name='link{i}']")
        mass = float(link.find("inertial/mass").get("value"))
        assert mass > 0
        moments = np.linalg.eigvalsh(_inertia(link.find("inertial/inertia")))
        assert moments.min() > 0, f"link{i}: inertia not positive definite"
        a, b, c = sorted(moments)
        assert a + b >= c * (1 - 1e-12), f"link{i}: triangle inequality"
        assert link.findall("visual"), f"link{i} has no visual"
        for visual in link.findall("visual"):
            assert visual.find("geometry")[0].tag in ("cylinder", "box")


@pytest.mark.parametrize("name", ["anthropomorphic", "rrrr"])
def test_link_visuals_run_along_the_dh_segments(name: str) -> None:
    # standard DH: link i carries a cylinder on its d segment (along z) and on its a segment
    root = ET.fromstring(to_urdf(load_table(name)))
    for i, row in enumerate(BUILTINS[name].rows, start=1):
        corners = {(0.0, 0.0, 0.0), (0.0, 0.0, row.d), (row.a, 0.0, row.d)}
        segments = [
            v
            for v in root.findall(f"link[@name='link{i}']/visual")
            if v.find("material").get("name") == "robokin_link"
        ]
        assert len(segments) == sum(1 for length in (row.a, row.d) if length != 0)
        for visual in segments:
            xyz = np.array([float(v) for v in visual.find("origin").get("xyz").split()])
            rpy = [float(v) for v in visual.find("origin").get("rpy").split()]
            axis = xyz_rpy((0.0, 0.0, 0.0), rpy)[:3, 2]  # a cylinder lies along its z
            half = float(visual.find("geometry/cylinder").get("length")) / 2 * axis
            for end in (xyz - half, xyz + half):
                assert min(np.abs(end - np.array(c)).max() for c in corners) < 1e-12


def test_visuals_reach_from_frame0_to_joint1_in_modified_dh_and_point_down_too() -> None:
    # modified DH: joint 1 sits at Rx(alpha0) Tx(a0) Rz(theta1) Tz(d1) in frame 0, so the base
    # carries the a0 and d1 segments; with alpha0 = pi the d1 segment points straight down
    text = (
        'name = "m"\nconvention = "modified"\n[[joints]]\ntype = "revolute"\na = 0.5\n'
        'alpha = "pi"\nd = 0.3\ntheta = 0.0\nlimits = [-1.0, 1.0]\n'
    )
    root = ET.fromstring(to_urdf(parse_table(text)))
    ends = []
    for visual in root.findall("link[@name='base_link']/visual"):
        if visual.find("material").get("name") != "robokin_link":
            continue
        xyz = np.array([float(v) for v in visual.find("origin").get("xyz").split()])
        R = xyz_rpy((0.0, 0.0, 0.0), [float(v) for v in visual.find("origin").get("rpy").split()])
        assert np.abs(R[:3, :3].T @ R[:3, :3] - np.eye(3)).max() < 1e-15
        half = float(visual.find("geometry/cylinder").get("length")) / 2 * R[:3, 2]
        ends.append({tuple(np.round(xyz - half, 12)), tuple(np.round(xyz + half, 12))})
    assert ends == [{(0.0, 0.0, 0.0), (0.5, 0.0, 0.0)}, {(0.5, 0.0, 0.0), (0.5, 0.0, -0.3)}]


def test_numbers_are_written_at_full_precision() -> None:
    # theta = 0 makes joint i+1's origin (a_i, 0, d_i) exactly, so every digit must survive
    rng = np.random.default_rng(99)
    rows = tuple(
        Row(
            "revolute",
            float(rng.uniform(0.1, 1)) / 3,
            float(rng.uniform(-1, 1)) / 7,
            float(rng.uniform(0.1, 1)) / 11,
            0.0,
            -float(rng.uniform(1, 3)) / 3,
            float(rng.uniform(1, 3)) / 3,
        )
        for _ in range(4)
    )
    table = parse_table(arm_toml(Arm("precise", "standard", rows)))
    root = ET.fromstring(to_urdf(table))
    for i, row in enumerate(rows[:-1], start=1):
        # standard DH: joint i+1 sits on frame i itself, which is (a_i, 0, d_i) from link i
        origin = root.find(f"joint[@name='joint{i + 1}']/origin")
        assert origin.get("xyz") == origin.get("rpy") == "0.0 0.0 0.0"
        xyz = tuple(
            float(v) for v in root.find(f"joint[@name='frame{i}_fixed']/origin").get("xyz").split()
        )
        assert xyz == (row.a, 0.0, row.d)
        roll = float(root.find(f"joint[@name='frame{i}_fixed']/origin").get("rpy").split()[0])
        assert roll == pytest.approx(row.alpha, abs=2e-16)
    for i, row in enumerate(rows, start=1):
        limit = root.find(f"joint[@name='joint{i}']/limit")
        assert (float(limit.get("lower")), float(limit.get("upper"))) == (row.lower, row.upper)


def test_no_negative_zero_and_no_short_numbers() -> None:
    for name in BUILTIN_ARMS:
        text = to_urdf(load_table(name))
        assert not re.search(r'[" ]-0\.0[" ]', text), name
        for number in re.findall(r"-?\d+\.\d+(?:e-?\d+)?", text):
            assert repr(float(number)) == number  # repr: the shortest exact form


def test_names_are_escaped_into_well_formed_xml() -> None:
    name = "a & b <c> \"d\" 'e' --- f-"
    table = replace(load_table("prp"), name=name)
    text = to_urdf(table)
    root = ET.fromstring(text)  # the standard library's parser is strict
    assert root.get("name") == name
    for comment in re.findall(r"<!--(.*?)-->", text, flags=re.S):
        assert "--" not in comment and not comment.endswith("-")
    assert build_model(table).name == name
    np.testing.assert_allclose(
        frame_placements(table, [0.1, 0.2, 0.3])["tool0"],
        reference_frames(BUILTINS["prp"], [0.1, 0.2, 0.3])["tool0"],
        atol=1e-12,
    )


def test_output_is_deterministic() -> None:
    for name in BUILTIN_ARMS:
        table = load_table(name)
        first = to_urdf(table)
        assert to_urdf(table) == first
        assert to_urdf(parse_table(dump_table(table))) == first  # same table, same bytes
        assert to_urdf(load_table(name)) == first
    edited = load_table("rrrr").with_parameters({"l4": 0.31})
    assert to_urdf(edited) != to_urdf(load_table("rrrr"))


@pytest.mark.parametrize("name", BUILTIN_ARMS)
def test_committed_urdfs_are_what_the_tables_generate(name: str) -> None:
    committed = (ROOT / "urdf" / f"{name}.urdf").read_bytes()
    assert committed == to_urdf(load_table(name)).encode("utf-8"), (
        f"urdf/{name}.urdf is stale: run .venv/bin/robokin urdf --all -o urdf"
    )


def test_write_urdf_replaces_the_file_whole(tmp_path: Path) -> None:
    table = load_table("rrrr")
    path = tmp_path / "deep" / "rrrr.urdf"
    write_urdf(table, path)
    assert path.read_text(encoding="utf-8") == to_urdf(table)
    path.write_text("old")
    write_urdf(table, path)
    assert path.read_text(encoding="utf-8") == to_urdf(table)
    assert sorted(p.name for p in path.parent.iterdir()) == ["rrrr.urdf"]  # no temporary left


# --- five tools -----------------------------------------------------------------------------


def test_check_urdf_accepts_it(generated) -> None:
    case, _, _, path, _ = generated
    result = subprocess.run(
        [str(CHECK_URDF), str(path)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Successfully Parsed XML" in result.stdout
    assert f"robot name is: {case.arm.name}" in result.stdout


def test_pinocchio_frames_are_the_dh_product(generated) -> None:
    case, table, _, _, Q = generated
    for q in Q:
        placements = frame_placements(table, q)
        for name, T in reference_frames(case.arm, q).items():
            np.testing.assert_allclose(placements[name], T, rtol=0, atol=1e-12, err_msg=name)


def test_yourdfpy_validates_and_agrees(generated) -> None:
    case, table, text, path, Q = generated
    for robot in (
        yourdfpy.URDF.load(str(path), load_meshes=False),
        yourdfpy.URDF.load(io.BytesIO(text.encode("utf-8")), load_meshes=False),
    ):
        assert robot.validate() is True
        assert robot.actuated_joint_names == [f"joint{i}" for i in range(1, case.arm.n + 1)]
        assert set(robot.link_map) == set(link_names(case.arm.n, case.arm.base is not None))
    for q in Q:
        robot.update_cfg({f"joint{i}": float(v) for i, v in enumerate(q, start=1)})
        for name, T in frame_placements(table, q).items():
            np.testing.assert_allclose(
                robot.get_transform(name), T, rtol=0, atol=1e-9, err_msg=name
            )


def test_mujoco_loads_and_agrees(generated) -> None:
    case, table, text, path, Q = generated
    from_path = mujoco.MjModel.from_xml_path(str(path))
    model = mujoco.MjModel.from_xml_string(text)
    assert (from_path.nbody, from_path.njnt) == (model.nbody, model.njnt)
    bodies = {model.body(b).name for b in range(1, model.nbody)}  # 0 is the world
    assert bodies == set(link_names(case.arm.n, case.arm.base is not None))
    kinds = {"revolute": mujoco.mjtJoint.mjJNT_HINGE, "prismatic": mujoco.mjtJoint.mjJNT_SLIDE}
    for i, row in enumerate(table.rows(), start=1):
        joint = model.joint(f"joint{i}")
        assert joint.type[0] == kinds[row.type]
        np.testing.assert_allclose(joint.range, [row.lower, row.upper], rtol=0, atol=1e-12)
    for i in range(1, case.arm.n + 1):
        assert model.body(f"link{i}").mass[0] > 0
    data = mujoco.MjData(model)
    for q in Q:
        for i, value in enumerate(q, start=1):
            data.qpos[model.joint(f"joint{i}").qposadr[0]] = value
        mujoco.mj_kinematics(model, data)
        for name, T in frame_placements(table, q).items():
            body = model.body(name).id
            np.testing.assert_allclose(data.xpos[body], T[:3, 3], rtol=0, atol=1e-9, err_msg=name)
            np.testing.assert_allclose(
                data.xmat[body].reshape(3, 3), T[:3, :3], rtol=0, atol=1e-9, err_msg=name
            )


def _pose(position, quaternion_xyzw) -> np.ndarray:
    x, y, z, w = quaternion_xyzw
    T = np.eye(4)
    T[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    T[:3, 3] = position
    return T


# PyBullet hands the world link frame (getLinkState's items 4 and 5) back in single precision
# (its quaternions are exact float32 values), so those are held to float32's resolution over a
# few metres.  Its centre-of-mass frame (items 0, 1) and the local inertial frame (items 2, 3)
# come in double precision, and world_T_com · (link_T_com)⁻¹ is the same link frame: that is
# held to 1e-9 like every other tool.
PYBULLET_FLOAT32 = 5e-6


def test_pybullet_loads_and_agrees(generated) -> None:
    case, table, _, path, Q = generated
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(
            str(path),
            useFixedBase=True,
            flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=client,
        )
        infos = [
            pybullet.getJointInfo(body, j, physicsClientId=client)
            for j in range(pybullet.getNumJoints(body, physicsClientId=client))
        ]
        joints = {info[1].decode(): info[0] for info in infos}
        links = {info[12].decode(): info[0] for info in infos}
        assert set(links) == set(link_names(case.arm.n, case.arm.base is not None)) - {"base_link"}
        for i, row in enumerate(table.rows(), start=1):
            info = infos[joints[f"joint{i}"]]
            kind = pybullet.JOINT_REVOLUTE if row.type == "revolute" else pybullet.JOINT_PRISMATIC
            assert (info[2], info[8], info[9]) == (kind, row.lower, row.upper)
            mass = pybullet.getDynamicsInfo(body, links[f"link{i}"], physicsClientId=client)[0]
            assert mass > 0
        for q in Q:
            for i, value in enumerate(q, start=1):
                pybullet.resetJointState(body, joints[f"joint{i}"], value, physicsClientId=client)
            for name, T in frame_placements(table, q).items():
                if name == "base_link":
                    continue
                state = pybullet.getLinkState(
                    body, links[name], computeForwardKinematics=True, physicsClientId=client
                )
                link_frame = _pose(state[4], state[5])
                np.testing.assert_allclose(
                    link_frame, T, rtol=0, atol=PYBULLET_FLOAT32, err_msg=name
                )
                com_frame, link_T_com = _pose(state[0], state[1]), _pose(state[2], state[3])
                np.testing.assert_allclose(
                    com_frame @ np.linalg.inv(link_T_com), T, rtol=0, atol=1e-9, err_msg=name
                )
    finally:
        pybullet.disconnect(physicsClientId=client)


@pytest.mark.parametrize(
    ("field", "message"),
    [
        # refused by the table reader at its line, before the inertia could overflow
        ('a = "1e300"', ":5: joint 1 a is 1e+300: beyond 1e+06"),
        ("radius = 1e-300", ": a link's mass comes out as 0.0"),  # the mass underflows
    ],
)
def test_a_table_whose_urdf_would_hold_nan_or_zero_mass_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], field: str, message: str
) -> None:
    from robokin.cli import main

    text = """\
name = "extreme"
convention = "standard"
[[joints]]
type = "revolute"
a = 1.0
alpha = 0.0
d = 0.0
theta = 0.0
limits = [-1.0, 1.0]
"""
    path = tmp_path / "extreme.toml"
    path.write_text(text.replace("a = 1.0", field) if field.startswith("a ") else text + field)
    out = tmp_path / "extreme.urdf"
    assert main(["urdf", str(path), "-o", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"robokin: error: {path}{message}"), err
    assert not out.exists()


def test_escape_and_quoteattr_match_the_standard_library():
    """robokin.urdf.write's own escape/quoteattr write what xml.sax.saxutils writes."""
    import itertools
    from xml.sax.saxutils import escape as sax_escape
    from xml.sax.saxutils import quoteattr as sax_quoteattr

    from robokin.urdf.write import escape, quoteattr

    pieces = ["a", "&", "<", ">", '"', "'", "\n", "\r", "\t", "&amp;", " "]
    for k in range(4):
        for parts in itertools.product(pieces, repeat=k):
            text = "".join(parts)
            assert escape(text) == sax_escape(text)
            assert quoteattr(text) == sax_quoteattr(text)
