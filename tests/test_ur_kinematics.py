"""UR kinematics files (ur_description's ``default_kinematics.yaml``): export and apply.

The proof is the robot's own stack: the exported file, substituted into the nominal URDF the
way ur_description's xacro does (each section's six values into one joint's ``<origin xyz=
"${x} ${y} ${z}" rpy="${roll} ${pitch} ${yaw}">``, by a helper below that shares no code with
robokin), must give the calibrated URDF's forward kinematics (Pinocchio, 1e-9 m), on a UR5
(example-robot-data) and a UR10 in ur_description's layout whose ``<ros2_control>`` and
``<transmission>`` blocks name the joints before the joints themselves.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml
from lxml import etree

from robokin.cli import main
from robokin.errors import KinematicsFileError, TableError
from robokin.urdf.edit import JointOrigin, set_hardware_param, set_joint_origins
from robokin.urdf.ur_kinematics import parse_ur_kinematics

ROBOTS = Path(str(metadata.distribution("example-robot-data").locate_file(
    "cmeel.prefix/share/example-robot-data/robots")))  # fmt: skip
UR5 = ROBOTS / "ur_description/urdf/ur5_robot.urdf"
UR10 = Path(__file__).parent / "fixtures/ur10_description.urdf"
# ur_description's sections and the joints the xacro writes them into (its ur_macro.xacro)
XACRO = {
    "shoulder": "shoulder_pan_joint",
    "upper_arm": "shoulder_lift_joint",
    "forearm": "elbow_joint",
    "wrist_1": "wrist_1_joint",
    "wrist_2": "wrist_2_joint",
    "wrist_3": "wrist_3_joint",
}


def xacro_substitute(urdf: Path, kinematics_yaml: Path) -> str:
    """The nominal URDF with the file's values put into the six joints' origins as text, as
    the xacro's ``${…}`` does (str() of what ``xacro.load_yaml`` gives), and its hash into
    the ``<ros2_control>``'s ``<param name="kinematics/hash">`` where there is one."""
    config = yaml.safe_load(kinematics_yaml.read_text())["kinematics"]
    root = etree.parse(str(urdf)).getroot()
    for param in root.xpath("ros2_control/hardware/param[@name='kinematics/hash']"):
        param.text = str(config["hash"])
    for section, joint in XACRO.items():
        (element,) = [j for j in root.findall("joint") if j.get("name") == joint]
        origin = element.find("origin")
        v = config[section]
        origin.set("xyz", f"{v['x']} {v['y']} {v['z']}")
        origin.set("rpy", f"{v['roll']} {v['pitch']} {v['yaw']}")
    return etree.tostring(root, encoding="unicode")


def placements(urdf_text: str, Q: np.ndarray) -> np.ndarray:
    """Every frame's placement (Pinocchio, from the URDF text) at each row of ``Q``, in the
    frames' order (both models hold the same links: only origins differ)."""
    model = pin.buildModelFromXML(urdf_text)
    data = model.createData()
    out = []
    for q in Q:
        pin.framesForwardKinematics(model, data, q)
        out.append([data.oMf[i].homogeneous for i in range(model.nframes)])
    return np.array(out)


def calibrated(urdf: Path, tmp_path: Path, seed: int) -> Path:
    """The URDF with each UR joint's origin moved by about 1 mm and 1 mrad (``origin · C``,
    as a calibration moves them), edited here with lxml and Pinocchio's rpy."""
    rng = np.random.default_rng(seed)
    root = etree.parse(str(urdf)).getroot()
    for joint in XACRO.values():
        (element,) = [j for j in root.findall("joint") if j.get("name") == joint]
        origin = element.find("origin")
        xyz = [float(v) for v in origin.get("xyz").split()]
        rpy = [float(v) for v in origin.get("rpy").split()]
        nominal = pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.array(xyz))
        C = pin.SE3(pin.rpy.rpyToMatrix(*rng.normal(0, 1e-3, 3)), rng.normal(0, 1e-3, 3))
        moved = nominal * C
        origin.set("xyz", " ".join(map(repr, moved.translation.tolist())))
        origin.set("rpy", " ".join(map(repr, pin.rpy.matrixToRpy(moved.rotation).tolist())))
    path = tmp_path / f"{urdf.stem}_calibrated.urdf"
    path.write_bytes(etree.tostring(root))
    return path


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    status = main(list(argv))
    out, err = capsys.readouterr()
    return status, out, err


@pytest.mark.parametrize("urdf", [UR5, UR10], ids=["ur5", "ur10"])
def test_exported_file_through_the_xacro_gives_the_calibrated_kinematics(
    urdf: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    truth = calibrated(urdf, tmp_path, seed=1)
    yaml_path = tmp_path / "calibration.yaml"
    assert run(capsys, "export", str(truth), "--to", "ur-kinematics", "-o", str(yaml_path))[0] == 0
    Q = np.random.default_rng(2).uniform(-np.pi, np.pi, (20, 6))
    expected = placements(truth.read_text(), Q)
    got = placements(xacro_substitute(urdf, yaml_path), Q)
    nominal = placements(urdf.read_text(), Q)
    assert np.abs(got - expected).max() < 1e-9
    assert np.abs(nominal - expected).max() > 1e-4  # the calibration moved the arm
    content = yaml.safe_load(yaml_path.read_text())
    assert list(content) == ["kinematics"]
    assert list(content["kinematics"]) == [*XACRO, "hash"]
    assert content["kinematics"]["hash"].startswith("calib_")


@pytest.mark.parametrize("urdf", [UR5, UR10], ids=["ur5", "ur10"])
def test_applying_an_exported_file_reproduces_the_calibrated_urdf(
    urdf: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    truth = calibrated(urdf, tmp_path, seed=3)
    yaml_path, applied = tmp_path / "k.yaml", tmp_path / "applied.urdf"
    assert run(capsys, "export", str(truth), "--to", "ur-kinematics", "-o", str(yaml_path))[0] == 0
    status, out, err = run(capsys, "urdf", str(urdf), "--ur-kinematics", str(yaml_path),
                           "-o", str(applied))  # fmt: skip
    assert (status, out, err) == (0, f"{applied}\n", "")
    Q = np.random.default_rng(4).uniform(-np.pi, np.pi, (20, 6))
    error = placements(applied.read_text(), Q) - placements(truth.read_text(), Q)
    assert np.abs(error).max() < 1e-9
    # only the six origins (and the driver's hash) change; the rest stays as text
    before, after = urdf.read_text().splitlines(), applied.read_text().splitlines()
    changed = [b for a, b in zip(before, after, strict=True) if a != b]
    origins = [line for line in changed if line.strip().startswith("<origin")]
    assert len(origins) == 6
    new_hash = yaml.safe_load(yaml_path.read_text())["kinematics"]["hash"]
    if "<ros2_control" in before[4]:  # ur_description's layout: the driver checks this hash
        hash_line = f'      <param name="kinematics/hash">{new_hash}</param>'
        assert sorted(changed) == sorted([*origins, hash_line])
    else:
        assert changed == origins
    # exported again, the same file (the same hash)
    status, again, _ = run(capsys, "export", str(applied), "--to", "ur-kinematics")
    assert status == 0 and again == yaml_path.read_text()


def test_the_hash_follows_the_values(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    texts = []
    for seed in (5, 5, 6):
        truth = calibrated(UR5, tmp_path, seed)
        texts.append(run(capsys, "export", str(truth), "--to", "ur-kinematics", "-o", "-")[1])
    hashes = [yaml.safe_load(t)["kinematics"]["hash"] for t in texts]
    assert hashes[0] == hashes[1] != hashes[2]


def test_a_urdf_lacking_a_ur_joint_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = UR5.read_text().replace('name="wrist_2_joint"', 'name="wrist_two"')
    path, out = tmp_path / "odd.urdf", tmp_path / "k.yaml"
    path.write_text(text)
    status, _, err = run(capsys, "export", str(path), "--to", "ur-kinematics", "-o", str(out))
    assert status == 2 and not out.exists()
    assert err.count("\n") == 1 and err.startswith(f"robokin: error: {path}: ")
    assert "'wrist_2_joint'" in err


def _wrist_1_a_list(text: str) -> str:
    content = yaml.safe_load(text)
    content["kinematics"]["wrist_1"] = [1, 2]
    return yaml.safe_dump(content, sort_keys=False)


@pytest.mark.parametrize(
    ("edit", "line", "words"),
    [
        (lambda t: t.replace("    yaw: 0.0\n", "", 1), 2, "no 'yaw'"),  # shoulder: line 2
        (lambda t: t.replace("z: 0.1273", "z: 12.7 cm"), 5, "not a finite number: '12.7 cm'"),
        (lambda t: t.replace("z: 0.1273", "z: .nan"), 5, "not a finite number"),
        (lambda t: t.replace("z: 0.1273", "z: '0.1273'"), 5, "not a finite number"),
        (lambda t: t.replace("  forearm:", "  fore_arm:"), 16, "unknown key 'fore_arm'"),
        (lambda t: "- " + t.replace("\n", "\n  "), 1, "the file is not a mapping"),
        (_wrist_1_a_list, 24, "kinematics.wrist_1 is not a mapping"),
        (lambda t: t.replace("    x: 0.0\n", "    x: [0.0\n", 1), None, "not YAML"),
        (lambda t: t.replace("  hash:", "  shoulder: {}\n  hash:"), None, "given twice"),
    ],
    ids=["missing", "text", "nan", "quoted", "unknown", "list", "section", "syntax", "twice"],
)
def test_a_malformed_kinematics_file_is_one_located_error(
    edit: Callable[[str], str], line: int | None, words: str, tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    bad, out = tmp_path / "bad.yaml", tmp_path / "out.urdf"
    bad.write_text(edit(run(capsys, "export", str(UR10), "--to", "ur-kinematics")[1]))
    status, stdout, err = run(capsys, "urdf", str(UR10), "--ur-kinematics", str(bad),
                              "-o", str(out))  # fmt: skip
    assert status == 2 and stdout == "" and not out.exists()
    assert err.count("\n") == 1 and words in err
    prefix = f"robokin: error: {bad}:"
    assert err.startswith(prefix)
    if line is not None:
        assert err.startswith(f"{prefix}{line}: ")
    else:
        assert err[len(prefix) :].split(":")[0].isdigit()  # PyYAML's line


def test_library_errors_carry_file_and_line() -> None:
    with pytest.raises(KinematicsFileError) as caught:
        parse_ur_kinematics("kinematics:\n  shoulder: 3\n", "k.yaml")
    assert (caught.value.file, caught.value.line) == ("k.yaml", 2)
    with pytest.raises(TableError, match="no joint 'j2'"):
        set_joint_origins("<robot><joint name='j1'/></robot>", {"j2": JointOrigin()})


def test_set_joint_origins_edits_only_the_robots_joints() -> None:
    text = (
        "<?xml version='1.0'?>\n<robot name='r'>\n"
        "  <transmission name='t'><joint name='a'><origin xyz='9 9 9'/></joint></transmission>\n"
        "  <joint name='a' type='revolute'>\n"
        "    <origin rpy='0 0 0' note='x > y' xyz='1 2 3'/>\n    <parent link='l0'/>\n"
        "  </joint>\n"
        "  <joint name='b' type='revolute'>\n    <parent link='l1'/>\n  </joint>\n"
        "  <!-- <joint name='b'><origin xyz='7 7 7'/></joint> -->\n</robot>\n"
    )
    new = {"a": JointOrigin((0.5, -0.0, 1e-12), (0.1, 0.2, 0.3)), "b": JointOrigin((1.0, 2.0, 3.0))}
    out = set_joint_origins(text, new)
    assert out.count("xyz='9 9 9'") == 1 and out.count("xyz='7 7 7'") == 1
    assert "<origin rpy='0.1 0.2 0.3' note='x > y' xyz='0.5 0.0 1e-12'/>" in out
    root = etree.fromstring(out.encode())
    (b,) = [j for j in root.findall("joint") if j.get("name") == "b"]
    assert b.find("origin").get("xyz") == "1.0 2.0 3.0"
    assert b.find("origin").get("rpy") == "0.0 0.0 0.0"
    # everything else is the input's text
    a_new = "<origin rpy='0.1 0.2 0.3' note='x > y' xyz='0.5 0.0 1e-12'/>"
    b_new = '\n    <origin xyz="1.0 2.0 3.0" rpy="0.0 0.0 0.0"/>'
    a_old = "<origin rpy='0 0 0' note='x > y' xyz='1 2 3'/>"
    assert out.replace(a_new, "").replace(b_new, "") == text.replace(a_old, "")


def test_the_drivers_hash_is_set_only_in_ros2_control_hardware() -> None:
    text = (
        '<robot name="r">\n  <ros2_control name="u" type="system">\n    <hardware>\n'
        '      <param name="kinematics/hash">calib_1</param>\n'
        '      <param name="robot_ip">10.0.0.2</param>\n'
        '      <param name="kinematics/hash"/>\n    </hardware>\n'
        '    <joint name="a"><param name="kinematics/hash">keep</param></joint>\n'
        '  </ros2_control>\n  <param name="kinematics/hash">keep</param>\n</robot>\n'
    )
    out = set_hardware_param(text, "kinematics/hash", "calib_<2>")
    assert out == text.replace(">calib_1<", ">calib_&lt;2&gt;<").replace(
        '<param name="kinematics/hash"/>', '<param name="kinematics/hash">calib_&lt;2&gt;</param>'
    )
    assert set_hardware_param("<robot/>", "kinematics/hash", "x") == "<robot/>"


# --- end to end on the vendor layout: simulate, calibrate, export, the xacro ----------------

SETUP = ["--units", "mm", "--angles", "deg", "--world", "1000,200,300,0,0,30",
         "--marker", "30,-20,80"]  # fmt: skip
WORLD = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, np.radians(30)), np.array([1.0, 0.2, 0.3]))
MARKER = np.array([0.03, -0.02, 0.08])  # [m] in tool0


@pytest.fixture(scope="module")
def ur10_calibration(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A UR10 (the vendor fixture) whose origins are moved by about 1 mm and 1 mrad, 100
    poses measured by a tracker 1 m away (0.05 mm noise), and its calibration: the folder
    holding ``true.urdf`` and ``out/`` (the calibrated URDF and its calibration.json)."""
    folder = tmp_path_factory.mktemp("ur10")
    truth, measured = folder / "true.urdf", folder / "m.csv"
    assert main(["simulate", str(UR10), "-n", "100", "--noise", "0.05", *SETUP, "--perturb",
                 "placement=1,0.0573", "--truth", str(truth), "--seed", "3",
                 "-o", str(measured)]) == 0  # fmt: skip
    # placement is identifiable from these poses (rank 27/27; the base's is world's)
    assert main(["calibrate", str(UR10), str(measured), "--params", "placement,world,marker",
                 *SETUP[:4], "--out-dir", str(folder / "out")]) == 0  # fmt: skip
    return folder


def marker_points(urdf_text: str, world: pin.SE3, marker: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Where the tracker sees the marker (instrument frame) at each row of ``Q``."""
    model = pin.buildModelFromXML(urdf_text)
    data, tool0 = model.createData(), model.getFrameId("tool0")
    out = []
    for q in Q:
        pin.framesForwardKinematics(model, data, q)
        out.append((world * data.oMf[tool0]).act(marker))
    return np.array(out)


def _ros2_control(text: str) -> str:
    return text[text.index("<ros2_control") : text.index("</ros2_control>")]


def test_a_calibrated_vendor_urdf_reaches_the_robots_own_stack(
    ur10_calibration: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    calibrated_urdf = ur10_calibration / "out/ur10_description_calibrated.urdf"
    k, applied = tmp_path / "k.yaml", tmp_path / "applied.urdf"
    assert run(capsys, "export", str(calibrated_urdf), "--to", "ur-kinematics",
               "-o", str(k)) == (0, f"{k}\n", "")  # fmt: skip
    xacro = xacro_substitute(UR10, k)
    Q = np.random.default_rng(7).uniform(-np.pi, np.pi, (200, 6))
    calibrated_text = calibrated_urdf.read_text()
    assert np.abs(placements(xacro, Q) - placements(calibrated_text, Q)).max() < 1e-9
    # against the truth, in the tracker's frame (the base's placement is the world's)
    frames = json.loads((ur10_calibration / "out/calibration.json").read_text())["frames"]
    fitted_world = pin.SE3(np.array(frames["world"]["matrix"]))
    fitted_marker = np.array(frames["marker"]["xyz"])
    expected = marker_points((ur10_calibration / "true.urdf").read_text(), WORLD, MARKER, Q)
    error = np.linalg.norm(marker_points(xacro, fitted_world, fitted_marker, Q) - expected, axis=1)
    before = np.linalg.norm(marker_points(UR10.read_text(), WORLD, MARKER, Q) - expected, axis=1)
    assert error.max() < 0.2e-3 and np.sqrt(np.mean(error**2)) < 0.06e-3  # σ 0.05 mm, 100 poses
    assert np.sqrt(np.mean(before**2)) > 1e-3  # the arm was moved by more than that
    # robokin urdf applies the file as the xacro does: the same kinematics, the same hash
    status, out, err = run(capsys, "urdf", str(UR10), "--ur-kinematics", str(k),
                           "-o", str(applied))  # fmt: skip
    assert (status, out, err) == (0, f"{applied}\n", "")
    applied_text = applied.read_text()
    assert np.abs(placements(applied_text, Q) - placements(calibrated_text, Q)).max() < 1e-9
    new_hash = yaml.safe_load(k.read_text())["kinematics"]["hash"]
    old_hash = "calib_7820932063164320510"
    assert new_hash.startswith("calib_") and new_hash != old_hash
    hash_param = '<param name="kinematics/hash">{}</param>'
    for text in (applied_text, xacro):
        assert _ros2_control(text) == _ros2_control(UR10.read_text()).replace(
            hash_param.format(old_hash), hash_param.format(new_hash)
        )


def test_export_refuses_a_calibrations_mixed_set(
    ur10_calibration: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "out"
    shutil.copytree(ur10_calibration / "out", folder)
    calibrated_urdf, k = folder / "ur10_description_calibrated.urdf", tmp_path / "k.yaml"
    # a copy beside it under another name is no output of the run: exported as any URDF
    other = folder / "edited.urdf"
    other.write_bytes(calibrated_urdf.read_bytes())
    assert run(capsys, "export", str(other), "--to", "ur-kinematics", "-o", str(k))[0] == 0
    k.unlink()
    for damaged, edit in (("calibration.png", b"\n"), (calibrated_urdf.name, b"<!-- -->\n")):
        path = folder / damaged
        original = path.read_bytes()
        path.write_bytes(original + edit)
        status, out, err = run(capsys, "export", str(calibrated_urdf), "--to", "ur-kinematics",
                               "-o", str(k))  # fmt: skip
        assert (status, out) == (2, "") and not k.exists()
        assert err.count("\n") == 1
        assert err.startswith(f"robokin: error: {folder / 'calibration.json'}: {damaged} ")
        assert "mixed set" in err
        path.write_bytes(original)
    assert (
        run(capsys, "export", str(calibrated_urdf), "--to", "ur-kinematics", "-o", str(k))[0] == 0
    )


def test_a_ur_joint_or_the_hash_made_by_an_entity_is_not_edited() -> None:
    """The UR writer locates joints as the calibrated URDF's does (two parsers agreeing):
    a joint or a parameter that an entity expands into is not in the text to edit."""
    joint = "<joint name='a' type='fixed'><origin xyz='1 2 3'/><parent link='l'/></joint>"
    entity = f'<!DOCTYPE robot [ <!ENTITY j "{joint}"> ]>\n<robot name="r">\n  &j;\n</robot>\n'
    with pytest.raises(TableError, match="cannot tell where joint 'a' is") as caught:
        set_joint_origins(entity, {"a": JointOrigin()}, "e.urdf")
    assert (caught.value.file, caught.value.line) == ("e.urdf", 3)
    param = "<param name='kinematics/hash'>calib_1</param>"
    hardware = "<ros2_control name='u'><hardware>&p;</hardware></ros2_control>"
    text = f'<!DOCTYPE robot [ <!ENTITY p "{param}"> ]>\n<robot name="r">{hardware}</robot>\n'
    with pytest.raises(TableError, match="cannot tell where <param name='kinematics/hash'>"):
        set_hardware_param(text, "kinematics/hash", "calib_2")
    # an entity elsewhere in the file is no obstacle
    plain = text.replace("&p;", param)
    body = plain.index("<robot")
    expected = plain[:body] + plain[body:].replace("calib_1", "calib_2")
    assert set_hardware_param(plain, "kinematics/hash", "calib_2") == expected
