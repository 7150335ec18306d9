"""Real URDFs and every awkward construct through ``robokin dh``, ``fk`` and ``view``.

The corpus: every URDF of example-robot-data, pybullet_data and the Robotics Toolbox's data
package (rtbdata, with its unexpanded xacro files), and hand-written files for the
constructs vendors write (:data:`CONSTRUCTS`).  Each command, run in-process, either works
and agrees with Pinocchio on the file (``fk``: the tip at a random configuration; ``view``:
every visual and joint frame the page places), or is refused with exit status 2, one line
``robokin: error: FILE[:LINE]: …`` and nothing written.  ``dh`` on the files that urdfdom
reads and refuses is tests/test_dh_corpus.py's; simulate → calibrate → read back is
tests/test_written_corpus.py's (both on the same files); here ``dh`` runs on the rest.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import rtbdata
from test_dh_corpus import FILES
from test_viz_urdf import by_hand, page_commands, placed
from test_written_corpus import VENDOR

from robokin.api import load
from robokin.cli import main
from robokin.errors import RobokinError

pytestmark = pytest.mark.slow

TOLERANCE = 1e-9  # [m, and rotation entries]
RTB = Path(os.path.dirname(rtbdata.__file__))
RTB_FILES = [(f"rtbdata/{p.relative_to(RTB)}", p) for p in sorted(RTB.rglob("*"))
             if p.suffix in (".urdf", ".xacro")]  # fmt: skip

_JOINT = """  <joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>
    <origin xyz="{xyz}" rpy="0 0.2 0"/><axis xyz="0 0 1"/>{extra}
    <limit lower="-2" upper="2" effort="5" velocity="2"/></joint>
"""


def _robot(joints: list[tuple[str, str, str]], extra: dict[str, str] | None = None,
           head: str = "") -> str:  # fmt: skip
    """A chain of ``(name, kind, child)`` joints from ``base``, each 0.3 m from the last."""
    links = ["base", *(child for _, _, child in joints)]
    body = "".join(f'  <link name="{link}"/>\n' for link in links)
    parent = "base"
    for name, kind, child in joints:
        body += _JOINT.format(name=name, kind=kind, parent=parent, child=child, xyz="0.1 0 0.3",
                              extra=(extra or {}).get(name, ""))  # fmt: skip
        parent = child
    return f'<?xml version="1.0"?>\n<robot name="made">\n{head}{body}</robot>\n'


ARM = [("j1", "revolute", "l1"), ("j2", "revolute", "l2"), ("j3", "revolute", "l3")]
# name -> (text, what each command gives: "ok" or a piece of its one-line refusal)
CONSTRUCTS: dict[str, tuple[str, dict[str, str]]] = {
    "vendor": (VENDOR, {"dh": "ok", "fk": "ok", "view": "ok"}),  # transmissions, no <origin>
    "xacro_property": (
        _robot(ARM).replace('xyz="0.1 0 0.3"', 'xyz="${arm_length} 0 0.3"', 1),
        dict.fromkeys(("dh", "fk", "view"), "run xacro first"),
    ),
    "xacro_element": (
        _robot(ARM, head='  <xacro:include filename="arm.xacro"/>\n').replace(
            '<robot name="made">', '<robot name="made" xmlns:xacro="http://www.ros.org/wiki/xacro">'
        ),
        dict.fromkeys(("dh", "fk", "view"), "run xacro first"),
    ),
    "mimic": (
        _robot(ARM, {"j3": '\n    <mimic joint="j2" multiplier="-2" offset="0.1"/>'}),
        {"dh": "a DH table has one independent variable per row", "fk": "ok", "view": "ok"},
    ),
    "calibration_safety_dynamics": (
        _robot(
            ARM,
            {
                "j1": '\n    <calibration rising="0.1"/>\n    <dynamics damping="0.7"'
                ' friction="0.1"/>\n    <safety_controller soft_lower_limit="-1.9"'
                ' soft_upper_limit="1.9" k_position="15" k_velocity="10"/>'
            },
        ),
        dict.fromkeys(("dh", "fk", "view"), "ok"),
    ),
    "floating": (
        _robot([("free", "floating", "l0"), *ARM]),
        dict.fromkeys(("dh", "fk", "view"), "joint 'free' is floating"),
    ),
    "planar": (
        _robot([*ARM, ("slide", "planar", "l4")]),
        dict.fromkeys(("dh", "fk", "view"), "joint 'slide' is planar"),
    ),
    "two_roots": (
        _robot(ARM).replace(
            '  <link name="base"/>', '  <link name="base"/>\n  <link name="loose"/>'
        ),
        dict.fromkeys(("dh", "fk", "view"), "link 'loose' is not connected to the tree of"),
    ),
    "comment_with_joints": (
        _robot(ARM).replace("<robot", '<!-- <joint name="j9" type="revolute"/> -->\n<robot', 1),
        dict.fromkeys(("dh", "fk", "view"), "ok"),
    ),
}


@pytest.fixture(scope="module")
def constructs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("constructs")
    paths = {}
    for name, (text, _) in CONSTRUCTS.items():
        paths[name] = folder / f"{name}.urdf"
        paths[name].write_text(text, encoding="utf-8")
    return paths


def refused_in_one_line(capsys: pytest.CaptureFixture[str], status: int, path: Path,
                        out: Path | None = None) -> str:  # fmt: skip
    """Assert the refusal: status 2, one located line, nothing on stdout or on disk."""
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert status == 2 and len(lines) == 1, captured.err
    assert re.fullmatch(rf"robokin: error: {re.escape(str(path))}:(\d+:)? \S.*", lines[0]), lines
    assert "Traceback" not in captured.err and captured.out == ""
    assert out is None or not out.exists()
    return lines[0]


def fk_agrees(capsys: pytest.CaptureFixture[str], path: Path, seed: int) -> None:
    """``robokin fk`` at a random configuration is Pinocchio's tip on the file."""
    import json

    arm = load(path)
    lower, upper = arm.limits()  # some files have lower > upper
    lo = np.maximum(np.minimum(lower, upper), -math.pi)
    q = np.random.default_rng(seed).uniform(lo, np.maximum(np.minimum(upper, math.pi), lo))
    assert main(["fk", str(path), *map(repr, q.tolist()), "--json"]) == 0
    frames = json.loads(capsys.readouterr().out)["frames"]
    M, b = arm.chain.mimic_map()
    names = [j.name for j in arm.chain.joints]
    model, data, _, _, base_T_root = by_hand(path, names, list(M @ q + b), arm.chain.base)
    tip = base_T_root @ data.oMf[model.getFrameId(arm.chain.tip, pin.FrameType.BODY)].homogeneous
    assert np.abs(np.array(frames[arm.chain.tip]) - tip).max() < TOLERANCE


def view_agrees(capsys: pytest.CaptureFixture[str], path: Path, out: Path) -> None:
    """``robokin view -o`` places every visual and joint frame as Pinocchio does at q = 0
    (clipped into the limits)."""
    assert main(["view", str(path), "--frames", "-o", str(out)]) == 0, capsys.readouterr().err
    err = capsys.readouterr().err
    assert all(line.startswith("robokin: info: ") for line in err.splitlines()), err
    from robokin.inverse.arm import arm_from_urdf

    arm = load(path)
    chain = arm_from_urdf(path)  # the view's zero configuration: clipped to Pinocchio's limits
    q = np.clip(np.zeros(arm.n), chain.lower, chain.upper)
    M, b = arm.chain.mimic_map()
    names = [j.name for j in arm.chain.joints]
    model, data, visual, geometry, base_T_root = by_hand(path, names, list(M @ q + b),
                                                         arm.chain.base)  # fmt: skip
    poses = placed(page_commands(out))
    root = poses["/meshcat/robokin/arm"]
    for frame in [*names, arm.chain.tip]:
        shown = root @ poses[f"/meshcat/robokin/arm/frames/{frame}"]
        kind = pin.BODY if frame == arm.chain.tip else pin.JOINT
        expected = base_T_root @ data.oMf[model.getFrameId(frame, kind)].homogeneous
        assert np.abs(shown - expected).max() < TOLERANCE, frame
    if "cylinders" not in err:  # the file's own visuals
        for k, g in enumerate(visual.geometryObjects):
            shown = root @ poses[f"/meshcat/robokin/arm/visuals/{g.name}"]
            scaled = geometry.oMg[k].homogeneous @ np.diag([*g.meshScale, 1.0])  # as drawn
            assert np.abs(shown - base_T_root @ scaled).max() < TOLERANCE, g.name


@pytest.mark.parametrize("name", list(CONSTRUCTS))
def test_every_construct_works_or_says_what_to_do(tmp_path, capsys, constructs, name) -> None:
    path = constructs[name]
    _, expected = CONSTRUCTS[name]
    table, page = tmp_path / "t.toml", tmp_path / "v.html"
    for command, argv, out in (("dh", ["dh", str(path), "-o", str(table)], table),
                               ("fk", ["fk", str(path), "0", "0", "0"], None),
                               ("view", ["view", str(path), "-o", str(page)], page)):  # fmt: skip
        if expected[command] == "ok":
            continue
        line = refused_in_one_line(capsys, main(argv), path, out)
        assert expected[command] in line, (command, line)
    if expected["dh"] == "ok":
        assert main(["dh", str(path), "-o", str(table)]) == 0 and table.exists()
        capsys.readouterr()
    if expected["fk"] == "ok":
        fk_agrees(capsys, path, seed=len(name))
    if expected["view"] == "ok":
        view_agrees(capsys, path, page)


def _readable(path: Path) -> bool:
    try:
        load(path)
    except RobokinError:
        return False
    return True


CORPUS = [*FILES, *RTB_FILES]


# read, but refused by fk: Pinocchio's buildReducedModel cannot tell a link from a joint
# of the same name ("gripperStator")
FK_REFUSED = {"erd/b1_description/urdf/b1-z1.urdf": "Pinocchio cannot reduce the model"}


@pytest.mark.parametrize(("label", "path"), CORPUS, ids=[label for label, _ in CORPUS])
def test_fk_of_every_real_file_is_pinocchios_or_one_line(capsys, label, path) -> None:
    if label in FK_REFUSED:
        n = load(path).n
        line = refused_in_one_line(capsys, main(["fk", str(path), *["0"] * n]), path)
        assert FK_REFUSED[label] in line
    elif _readable(path):
        fk_agrees(capsys, path, seed=len(label))
    else:
        refused_in_one_line(capsys, main(["fk", str(path)]), path)


# view loads and inlines every mesh: one file of each folder (a robot's variants share them)
VIEWED = list({path.parent: (label, path) for label, path in CORPUS}.values())


@pytest.mark.parametrize(("label", "path"), VIEWED, ids=[label for label, _ in VIEWED])
def test_view_of_real_files_is_pinocchios_or_one_line(tmp_path, capsys, label, path) -> None:
    page = tmp_path / "v.html"
    if _readable(path):
        view_agrees(capsys, path, page)
    else:
        refused_in_one_line(capsys, main(["view", str(path), "-o", str(page)]), path, page)


@pytest.mark.parametrize(("label", "path"), RTB_FILES, ids=[label for label, _ in RTB_FILES])
def test_dh_of_the_toolbox_files(tmp_path, capsys, label, path) -> None:
    out = tmp_path / "t.toml"
    status = main(["dh", str(path), "-o", str(out)])
    if status != 0:
        line = refused_in_one_line(capsys, status, path, out)
        if path.suffix == ".xacro":
            assert "run xacro first" in line
    else:
        assert out.exists()


def test_the_corpus_is_what_it_was() -> None:
    assert len(RTB_FILES) > 60 and sum(p.suffix == ".xacro" for _, p in RTB_FILES) > 50
    assert len(VIEWED) > 80 and len(CORPUS) > 1000


RTB_URDFS = [(label, path) for label, path in RTB_FILES if path.suffix == ".urdf"]


@pytest.mark.parametrize(("label", "path"), RTB_URDFS, ids=[label for label, _ in RTB_URDFS])
def test_the_toolbox_urdfs_calibrate_and_read_back(tmp_path, capsys, label, path) -> None:
    """simulate (placements perturbed by 1 mm / 1 mrad, 10 µm noise) → calibrate
    ``placement,world,marker``: the calibration reads its written URDF back itself (exit 3
    if it predicts otherwise); here the written file's tip is also yourdfpy's and
    Pinocchio's at a random configuration, and the fit reaches the noise. A file that is no
    URDF is refused in one line."""
    import json

    import yourdfpy

    csv, out = tmp_path / "m.csv", tmp_path / "cal"
    status = main(["simulate", str(path), "-n", "40", "--noise", "1e-5", "--perturb",
                   "placement=0.001,0.001", "--seed", "1", "-o", str(csv)])  # fmt: skip
    if status != 0:
        refused_in_one_line(capsys, status, path, csv)
        return
    assert main(["calibrate", str(path), str(csv), "--params", "placement,world,marker",
                 "--out-dir", str(out)]) == 0  # fmt: skip
    report = json.loads((out / "calibration.json").read_text())
    assert math.sqrt(report["mse_after"]) < 5e-5  # [m] the 3-D error at 10 µm per axis
    written = next(out.glob("*_calibrated.urdf"))
    arm = load(written)
    q = np.random.default_rng(3).uniform(*(np.clip(v, -1.0, 1.0) for v in arm.limits()))
    robot = yourdfpy.URDF.load(str(written), load_meshes=False, build_collision_scene_graph=False,
                               load_collision_meshes=False)  # fmt: skip
    robot.update_cfg(dict(zip(arm.joint_names, q, strict=True)))
    by_yourdfpy = robot.get_transform(arm.chain.tip, arm.chain.base)
    assert np.abs(by_yourdfpy - arm.tip_poses(q[None])[0]).max() < TOLERANCE


def test_the_toolbox_has_urdfs_to_calibrate() -> None:
    assert len(RTB_URDFS) >= 8
