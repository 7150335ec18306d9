"""``robokin view ROBOT.urdf``: the page's placements against Pinocchio on the file itself,
its meshes measured in headless Chromium against the mesh files, the cylinders drawn when
the meshes are not found, and the options that cannot apply refused in one line."""

from __future__ import annotations

import base64
import itertools
import json
import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import trimesh
from test_viz import (  # the browser fixtures and the picture helpers of the viewer tests
    LINK_HUE,
    SIZE,
    browser,  # noqa: F401
    hsv,
    near,
    page,  # noqa: F401
    project,
)

from robokin import viz
from robokin.cli import main
from robokin.urdf.examples import example_path
from robokin.viz.urdf_scene import LINK_RGBA, load_urdf_view, package_dirs

UR5, _ = example_path("ur5")
Q_A = [0.1, -0.7, 1.2, 0.4, -0.5, 2.9]
Q_B = [-1.0, -1.5, 0.8, 0.0, 1.0, 0.0]
TOLERANCE = 1e-9  # [m, and rotation entries]

# A chain whose base is not the root, with a mimic joint and a mesh that is nowhere
MIMIC = """<?xml version="1.0"?>
<robot name="gripper_arm">
  <link name="world"/>
  <link name="base"><visual><geometry><mesh filename="package://nowhere/base.stl"/></geometry>
  </visual></link>
  <link name="l1"/> <link name="l2"/> <link name="finger"/>
  <joint name="mount" type="fixed"><parent link="world"/><child link="base"/>
    <origin xyz="0.3 -0.2 0.5" rpy="0.1 0.2 0.3"/></joint>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.2"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="j2" type="continuous"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.4 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="finger"/>
    <origin xyz="0.3 0.1 0"/><axis xyz="0 1 0"/><mimic joint="j2" multiplier="-0.5" offset="0.1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
</robot>
"""


def page_commands(path: Path) -> list[dict]:
    import umsgpack

    data = re.search(r"var robokin = (\{.*?\});\n", path.read_text()).group(1)
    return [umsgpack.unpackb(base64.b64decode(c)) for c in json.loads(data)["commands"]]


def placed(commands: list[dict]) -> dict[str, np.ndarray]:
    """Each node's 4×4 transform as the page sets it (meshcat sends them by columns)."""
    return {c["path"]: np.array(c["matrix"]).reshape(4, 4).T
            for c in commands if c["type"] == "set_transform"}  # fmt: skip


def keyed(commands: list[dict], step: int) -> dict[str, np.ndarray]:
    """Each animated node's 4×4 transform at animation key ``step``."""
    out = {}
    for entry in commands[-1]["animations"]:
        tracks = {t["name"]: t["keys"][step]["value"] for t in entry["clip"]["tracks"]}
        x, y, z, w = tracks[".quaternion"]
        T = np.eye(4)
        T[:3, :3] = pin.Quaternion(w, x, y, z).toRotationMatrix()
        T[:3, 3] = tracks[".position"]
        out[entry["path"]] = T
    return out


def by_hand(path: Path, names: list[str], q: list[float], base: str):
    """Pinocchio on the whole file, the chain's joints at ``q`` and the others at zero (a
    mimic follower at its multiplier · leader + offset): ``(model, data, visual, geometry,
    base_T_root)`` with the placements updated."""
    model = pin.buildModelFromUrdf(str(path))
    try:
        visual = pin.buildGeomFromUrdf(model, str(path), pin.GeometryType.VISUAL,
                                       package_dirs=package_dirs(path))  # fmt: skip
    except ValueError:  # a mesh not found: no visuals
        visual = pin.GeometryModel()
    full = pin.neutral(model)
    for name, value in zip(names, q, strict=True):
        joint = model.joints[model.getJointId(name)]
        if joint.nq == 2:  # continuous: cos, sin
            full[joint.idx_q : joint.idx_q + 2] = np.cos(value), np.sin(value)
        else:
            full[joint.idx_q] = value
    data = model.createData()
    pin.framesForwardKinematics(model, data, full)
    geometry = pin.GeometryData(visual)
    pin.updateGeometryPlacements(model, data, visual, geometry)
    base_T_root = data.oMf[model.getFrameId(base, pin.FrameType.BODY)].inverse().homogeneous
    return model, data, visual, geometry, base_T_root


def test_the_page_places_every_visual_and_frame_as_pinocchio_does(tmp_path, capsys):
    out = tmp_path / "ur5.html"
    qs = [",".join(map(repr, q)) for q in (Q_A, Q_B)]
    assert main(["view", str(UR5), "--q", qs[0], "--q", qs[1], "--frames", "-o", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    commands = page_commands(out)
    static = placed(commands)
    root = static["/meshcat/robokin/arm"]
    names = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
             "wrist_2_joint", "wrist_3_joint"]  # fmt: skip
    for step, (q, poses) in enumerate(((Q_A, static), (Q_B, keyed(commands, 1)))):
        model, data, visual, geometry, base_T_root = by_hand(UR5, names, q, "world")
        assert len(visual.geometryObjects) == 7  # the file's meshes, not cylinders
        for k, g in enumerate(visual.geometryObjects):
            shown = root @ poses[f"/meshcat/robokin/arm/visuals/{g.name}"]
            expected = base_T_root @ geometry.oMg[k].homogeneous
            assert np.abs(shown - expected).max() < TOLERANCE, (step, g.name)
        for frame in [*names, "tool0"]:
            shown = root @ poses[f"/meshcat/robokin/arm/frames/{frame}"]
            expected = base_T_root @ data.oMf[model.getFrameId(frame)].homogeneous
            assert np.abs(shown - expected).max() < TOLERANCE, (step, frame)


def test_a_chain_off_the_root_with_a_mimic_joint_and_no_meshes(tmp_path, capsys):
    path = tmp_path / "gripper_arm.urdf"
    path.write_text(MIMIC)
    out = tmp_path / "view.html"
    assert main(["view", str(path), "--base", "base", "--q", "0.4,-0.9", "--frames",
                 "--html", str(out)]) == 0  # fmt: skip
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"robokin: info: {path}: Mesh package://nowhere")
    assert err[0].endswith("drawn as cylinders along the chain"), err
    poses = placed(page_commands(out))
    root = poses["/meshcat/robokin/arm"]
    # j3 follows j2: -0.5 · (-0.9) + 0.1
    model, data, _, _, base_T_root = by_hand(path, ["j1", "j2", "j3"], [0.4, -0.9, 0.55], "base")
    for frame in ("j1", "j2", "j3", "finger"):
        shown = root @ poses[f"/meshcat/robokin/arm/frames/{frame}"]
        expected = base_T_root @ data.oMf[model.getFrameId(frame)].homogeneous
        assert np.abs(shown - expected).max() < TOLERANCE, frame
    # a cylinder on each segment: base → j1 → j2 → j3 (the tip, finger, is on j3)
    cylinders = sorted(p for p in poses if "/visuals/segment_" in p)
    origins = [base_T_root @ data.oMf[model.getFrameId(f)].homogeneous for f in
               ("base", "j1", "j2", "j3")]  # fmt: skip
    middles = [(a[:3, 3] + b[:3, 3]) / 2 for a, b in itertools.pairwise(origins)]
    assert len(cylinders) == 3
    found = [(root @ poses[p])[:3, 3] for p in cylinders]
    for middle in middles:
        assert min(np.linalg.norm(f - middle) for f in found) < TOLERANCE


def test_measured_points_of_a_urdf_and_their_residuals(tmp_path, capsys):
    csv = tmp_path / "m.csv"
    assert main(["simulate", str(UR5), "-n", "6", "--noise", "0.001", "--seed", "2",
                 "-o", str(csv)]) == 0  # fmt: skip
    out = tmp_path / "view.html"
    assert main(["view", str(UR5), "--csv", str(csv), "-o", str(out)]) == 0
    capsys.readouterr()
    from robokin.api import load
    from robokin.io.measurements import read_measurements

    samples = read_measurements(csv, load(UR5))
    commands = page_commands(out)
    poses = placed(commands)
    points = np.array([poses[f"/meshcat/robokin/points/{k}"][:3, 3] for k in range(6)])
    np.testing.assert_allclose(points, samples.x, atol=1e-12)
    (residuals,) = [c for c in commands if c["type"] == "set_object"
                    and c["path"] == "/meshcat/robokin/residuals"]  # fmt: skip
    packed = residuals["object"]["geometries"][0]["data"]["attributes"]["position"]["array"]
    ends = np.frombuffer(packed.data, dtype=np.float32).reshape(-1, 2, 3)  # a msgpack Ext
    names = load(UR5).joint_names
    for k, q in enumerate(samples.q):
        model, data, _, _, base_T_root = by_hand(UR5, names, list(q), "world")
        tip = base_T_root @ data.oMf[model.getFrameId("tool0")].homogeneous
        np.testing.assert_allclose(ends[k, 0], tip[:3, 3], atol=1e-6)  # float32
        np.testing.assert_allclose(ends[k, 1], samples.x[k], atol=1e-6)


def _fails(capsys, tmp_path, *args: str, expect: str) -> None:
    out = tmp_path / "out.html"
    assert main(["view", *args, "-o", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and captured.err.startswith("robokin: error: ")
    assert expect in captured.err, captured.err
    assert captured.out == "" and not out.exists()


def test_what_cannot_apply_to_a_urdf_is_refused_in_one_line(capsys, tmp_path):
    ur5 = str(UR5)
    _fails(capsys, tmp_path, ur5, "--q", "0,0", expect="ur5 has 6 joints: give 6")
    _fails(capsys, tmp_path, ur5, "--exaggerate", "5",
           expect="--exaggerate scales a calibrated table's differences")  # fmt: skip
    _fails(
        capsys,
        tmp_path,
        ur5,
        "--calibrated",
        "ur5",
        expect="not a URDF, and ARM is one: --calibrated takes ARM's calibrated URDF",
    )
    _fails(capsys, tmp_path, "ur5", "--calibrated", ur5,
           expect="a URDF, and ARM (ur5) is a DH table")  # fmt: skip
    _fails(capsys, tmp_path, ur5, "--tip", "no_such_link", expect="--tip: no link 'no_such_link'")
    _fails(capsys, tmp_path, "ur5", "--base", "base_link",
           expect="--base is for URDF models; ur5 is a DH table")  # fmt: skip


def test_a_calibrated_urdf_over_its_ghost(tmp_path):
    from robokin.calibration.simulation import perturb_placement
    from robokin.urdf.arm import corrected_urdf, load_urdf_arm

    truth = perturb_placement(load_urdf_arm(UR5), 0.01, 0.01, seed=1)
    calibrated = tmp_path / "ur5_calibrated.urdf"
    calibrated.write_text(corrected_urdf(truth))
    out = tmp_path / "view.html"
    assert main(["view", str(UR5), "--calibrated", str(calibrated), "-o", str(out)]) == 0
    poses = placed(page_commands(out))
    names = list(load_urdf_arm(UR5).joint_names)
    for root, path in (("arm", calibrated), ("nominal", UR5)):
        _, _, visual, geometry, base_T_root = by_hand(path, names, [0.0] * 6, "world")
        for k, g in enumerate(visual.geometryObjects):
            shown = poses[f"/meshcat/robokin/{root}"] @ poses[
                f"/meshcat/robokin/{root}/visuals/{g.name}"]  # fmt: skip
            assert np.abs(shown - base_T_root @ geometry.oMg[k].homogeneous).max() < TOLERANCE


# -- in the browser --------------------------------------------------------------------------
_VERTICES_JS = """(() => {
  const root = viewer.scene_tree.find(['meshcat']).object;
  root.updateMatrixWorld(true);
  const inv = root.matrixWorld.clone().invert();
  const out = {};
  root.traverse(o => {
    if (!o.isMesh) return;
    const names = [];
    for (let p = o.parent; p && p !== root; p = p.parent) names.unshift(p.name);
    if (!names.includes('visuals')) return;
    const m = inv.clone().multiply(o.matrixWorld).elements, pos = o.geometry.attributes.position;
    const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (let i = 0; i < pos.count; i++) {
      const x = pos.getX(i), y = pos.getY(i), z = pos.getZ(i);
      const w = [m[0]*x + m[4]*y + m[8]*z + m[12], m[1]*x + m[5]*y + m[9]*z + m[13],
                 m[2]*x + m[6]*y + m[10]*z + m[14]];
      for (let k = 0; k < 3; k++) { lo[k] = Math.min(lo[k], w[k]); hi[k] = Math.max(hi[k], w[k]); }
    }
    out[names[names.length - 1]] = [lo, hi];
  });
  return out;
})()"""


def test_the_meshes_are_where_the_urdf_puts_them_in_chromium(tmp_path, page):  # noqa: F811
    # ur_description's Collada files say Z_UP, which three.js alone would turn by 90°
    out = tmp_path / "ur5.html"
    assert main(["view", str(UR5), "--q", ",".join(map(repr, Q_A)), "-o", str(out)]) == 0
    page.goto(out.as_uri(), timeout=60)
    page.wait_for("typeof viewer !== 'undefined'", timeout=60)
    page.settle()
    boxes = page.evaluate(_VERTICES_JS)
    names = list(load_urdf_view(UR5).joint_names)
    _, _, visual, geometry, base_T_root = by_hand(UR5, names, Q_A, "world")
    assert len(boxes) == len(visual.geometryObjects) == 7
    for k, g in enumerate(visual.geometryObjects):
        vertices = trimesh.load(g.meshPath, force="mesh").vertices  # the file's own numbers
        T = base_T_root @ geometry.oMg[k].homogeneous
        world = vertices @ T[:3, :3].T + T[:3, 3]
        shown = np.array(boxes[g.name])
        np.testing.assert_allclose(shown, [world.min(axis=0), world.max(axis=0)], atol=1e-4)
    image = page.screenshot()
    _, saturation, value = hsv(image)
    assert ((saturation < 0.6) & (value < 0.5)).sum() > 2000  # the dark grey and black links


def test_the_cylinders_are_drawn_on_the_chain_in_chromium(tmp_path, page):  # noqa: F811
    path = tmp_path / "gripper_arm.urdf"
    path.write_text(MIMIC)
    out = tmp_path / "view.html"
    assert main(["view", str(path), "--base", "base", "--q", "0.4,-0.9", "-o", str(out)]) == 0
    page.goto(out.as_uri(), timeout=60)
    page.wait_for("typeof viewer !== 'undefined'", timeout=60)
    page.settle()
    image = page.screenshot()
    hue, saturation, value = hsv(image)
    link_hue = 360 * __import__("colorsys").rgb_to_hsv(*LINK_RGBA[:3])[0]
    assert abs(link_hue - LINK_HUE) < 12  # the table arms' orange
    mask = (np.abs(hue - link_hue) < 12) & (saturation > 0.5) & (value > 0.3)
    model, data, _, _, base_T_root = by_hand(path, ["j1", "j2", "j3"], [0.4, -0.9, 0.55], "base")
    origins = [(base_T_root @ data.oMf[model.getFrameId(f)].homogeneous)[:3, 3]
               for f in ("base", "j1", "j2", "j3")]  # fmt: skip
    middles = np.array([(a + b) / 2 for a, b in itertools.pairwise(origins)])
    scene = viz.make_scene(load_urdf_view(path, "base"), [0.4, -0.9])
    for pixel in project(middles, viz.framing(scene)):
        assert 0 <= pixel[0] < SIZE[0] and 0 <= pixel[1] < SIZE[1]
        assert near(mask, pixel) >= 5, f"no cylinder where a segment's middle is: {pixel}"
