"""``robokin dh`` on real robots: every URDF that ships with pybullet_data and
example-robot-data.

- Each serial chain of at least 3 moving joints is converted in both conventions, the table
  regenerated as a URDF, and its tool0 compared at random configurations with the original
  file's tip link, as Pinocchio (urdfdom) reads the original, to 1e-9 m.  A chain is the path
  from the root link to a leaf; branched robots (legs, arms, fingers) give one chain per
  distinct set of moving joints, chosen by the name of its tip link.  Leaves behind a mimic,
  floating or planar joint have no DH table and are left out.
- The files that urdfdom refuses are refused too, with one line naming the file, and every
  file that urdfdom reads is read (no false alarm).
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
import pybullet_data
import pytest

from robokin.cli import main
from robokin.errors import RobokinError
from robokin.model.tables import load_table
from robokin.urdf.examples import robots_folder
from robokin.urdf.read import parse_urdf
from robokin.urdf.to_dh import urdf_to_table
from robokin.urdf.write import to_urdf

pytestmark = pytest.mark.slow

TOLERANCE = 1e-9  # [m, and rotation-matrix entries]
CONFIGURATIONS = 8
MIN_JOINTS = 3
FOLDERS = {"pybullet_data": Path(pybullet_data.getDataPath()), "erd": robots_folder()}


def _files() -> list[tuple[str, Path]]:
    return [
        (f"{label}/{path.relative_to(folder)}", path)
        for label, folder in FOLDERS.items()
        for path in sorted(folder.rglob("*.urdf"))
    ]


FILES = _files()


def _urdfdom_reads(path: Path) -> bool:
    """Whether Pinocchio's URDF parser (urdfdom) builds a model from the file."""
    try:
        pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError):
        return False
    return True


@dataclass(frozen=True)
class Route:
    tip: str
    joints: tuple[str, ...]  # the moving joints from the root to the tip


def _routes(path: Path) -> list[Route]:
    """One root-to-leaf chain per distinct set of >= 3 moving joints, read with the standard
    library (an independent reader of the same file)."""
    text = path.read_text(encoding="utf-8", errors="replace")
    text = re.sub(r"\A\s*<\?xml[^>]*\?>", "", text)  # pybullet_data has version="0.0"
    root = ET.fromstring(text)
    parent = {j.find("child").get("link"): j for j in root.findall("joint")}
    has_children = {j.find("parent").get("link") for j in root.findall("joint")}
    routes: dict[tuple[str, ...], str] = {}
    for link in root.findall("link"):
        leaf = link.get("name")
        if leaf in has_children:
            continue
        path_joints, name = [], leaf
        while name in parent:
            path_joints.append(parent[name])
            name = parent[name].find("parent").get("link")
        if any(
            j.get("type") in ("floating", "planar") or j.find("mimic") is not None
            for j in path_joints
        ):
            continue
        moving = tuple(j.get("name") for j in reversed(path_joints) if j.get("type") != "fixed")
        if len(moving) >= MIN_JOINTS:
            routes.setdefault(moving, leaf)
    return [Route(tip, joints) for joints, tip in routes.items()]


READABLE = [(label, path) for label, path in FILES if _urdfdom_reads(path)]
REFUSED = [(label, path) for label, path in FILES if (label, path) not in READABLE]
CHAINS = [(label, path, _routes(path)) for label, path in READABLE]
CHAINS = [(label, path, routes) for label, path, routes in CHAINS if routes]


def test_the_corpus_is_what_it_was() -> None:
    # a guard against a silently empty test: the two packages' robots are all there
    assert len(FILES) > 1000
    assert sum(len(routes) for _, _, routes in CHAINS) > 300
    robots = {Path(label).stem for label, _, _ in CHAINS}
    assert {"ur5_robot", "panda", "model", "romeo_laas_small", "talos_reduced"} <= robots
    refused = {label for label, _ in REFUSED}
    # microtaur's rpy has 4 numbers (yourdfpy alone would keep 3); ur3.urdf is an empty robot
    assert {
        "pybullet_data/quadruped/microtaur/microtaur.urdf",
        "erd/ur_description/urdf/ur3.urdf",
    } <= refused


def _tip_poses(path: Path, base: str, tip: str, names: list[str], Q: np.ndarray) -> np.ndarray:
    """``T_base_tip`` of the original file at each row of ``Q``, from Pinocchio."""
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    base_id = model.getFrameId(base, pin.FrameType.BODY)
    tip_id = model.getFrameId(tip, pin.FrameType.BODY)
    out = []
    for q in Q:
        full = pin.neutral(model)
        for name, value in zip(names, q, strict=True):
            joint = model.joints[model.getJointId(name)]
            if joint.nq == 2:  # continuous: cos, sin
                full[joint.idx_q : joint.idx_q + 2] = math.cos(value), math.sin(value)
            else:
                full[joint.idx_q] = value
        pin.framesForwardKinematics(model, data, full)
        out.append((data.oMf[base_id].inverse() * data.oMf[tip_id]).homogeneous)
    return np.array(out)


def _regenerated_tool0(table, Q: np.ndarray) -> np.ndarray:
    """tool0 of the table's regenerated URDF, read back by Pinocchio."""
    model = pin.buildModelFromXML(to_urdf(table))
    data = model.createData()
    tool = model.getFrameId("tool0", pin.FrameType.BODY)
    out = []
    for q in Q:
        pin.framesForwardKinematics(model, data, q)
        out.append(data.oMf[tool].homogeneous.copy())
    return np.array(out)


@pytest.mark.parametrize(("label", "path", "routes"), CHAINS, ids=[label for label, _, _ in CHAINS])
def test_every_chain_comes_back_to_1e_9(label: str, path: Path, routes: list[Route]) -> None:
    rng = np.random.default_rng(len(label))
    for route in routes:
        for convention in ("standard", "modified"):
            recovered = urdf_to_table(path, tip=route.tip, convention=convention)
            table, chain = recovered.table, recovered.chain
            assert tuple(j.name for j in chain.joints) == route.joints
            lower, upper = table.limits()
            Q = rng.uniform(
                np.maximum(lower, -math.pi), np.minimum(upper, math.pi),
                size=(CONFIGURATIONS, table.n),
            )  # fmt: skip
            expected = _tip_poses(path, chain.base, route.tip, list(route.joints), Q)
            error = float(np.abs(_regenerated_tool0(table, Q) - expected).max())
            assert error < TOLERANCE, f"{route.tip} ({convention}): tool0 is {error:.1e} off"
            assert recovered.max_error < TOLERANCE  # its own check agrees


@pytest.mark.parametrize(("label", "path", "routes"), CHAINS, ids=[label for label, _, _ in CHAINS])
def test_the_command_writes_a_table_robokin_reads(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], label: str, path: Path, routes
) -> None:
    route = routes[0]
    out = tmp_path / "table.toml"
    assert main(["dh", str(path), "--tip", route.tip, "-o", str(out)]) == 0
    captured = capsys.readouterr()
    assert "error" not in captured.err and "tool0 is" not in captured.err, captured.err
    table = load_table(out)
    assert table.n == len(route.joints)


@pytest.mark.parametrize(("label", "path"), REFUSED, ids=[label for label, _ in REFUSED])
def test_files_urdfdom_refuses_are_refused_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], label: str, path: Path
) -> None:
    out = tmp_path / "table.toml"
    assert main(["dh", str(path), "-o", str(out)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1, err
    assert re.fullmatch(rf"robokin: error: {re.escape(str(path))}:(\d+:)? \S.*", err[0]), err
    assert captured.out == "" and not out.exists()


def test_every_file_urdfdom_reads_is_read() -> None:
    refused = []
    for label, path in READABLE:
        try:
            parse_urdf(path)
        except RobokinError as exc:
            refused.append(f"{label}: {exc.message}")
    assert refused == []
