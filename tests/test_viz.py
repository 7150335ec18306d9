"""``robokin view`` and :mod:`robokin.viz`, checked in a real headless Chromium.

The pictures are checked against the kinematics: the midpoint of every link segment, projected
through the camera the page was framed with, must land on pixels of the link colour, and a
second configuration must put the link colour where the first had none.  The scene is read
back from the page (``viewer.scene``) over the DevTools protocol.
"""

from __future__ import annotations

import colorsys
import itertools
import math
import os
import re
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from browser import Chromium, find_chromium, group_processes

import robokin
from robokin import viz
from robokin.cli import main
from robokin.urdf.write import MATERIALS

ARM = "anthropomorphic"
Q_A = [0.0, 0.0, 0.0]
Q_B = [math.pi / 2, 0.6, -1.2]
SIZE = (800, 600)
LINK_HUE = 360 * colorsys.rgb_to_hsv(*MATERIALS["robokin_link"][:3])[0]  # [deg]

_OBJECTS_JS = """(() => {
  const out = [];
  viewer.scene.traverse(o => {
    if (!(o.isMesh || o.isLine)) return;
    const names = [];
    for (let p = o.parent; p && p !== viewer.scene; p = p.parent) names.unshift(p.name);
    let visible = true;
    for (let p = o; p; p = p.parent) visible = visible && p.visible;
    const g = o.parent;
    out.push({path: names.join("/"), type: o.type, visible: visible,
              color: o.material.color ? o.material.color.getHex() : null,
              opacity: o.material.opacity, transparent: o.material.transparent,
              position: [g.position.x, g.position.y, g.position.z],
              vertices: o.isLine ? Array.from(o.geometry.attributes.position.array) : null});
  });
  return out;
})()"""


# -- the browser -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def browser():
    if find_chromium() is None:
        reason = "chromium not found: install Debian's chromium to run the viewer tests"
        if os.environ.get("ROBOKIN_REQUIRE_BROWSER") == "1":
            pytest.fail(f"ROBOKIN_REQUIRE_BROWSER=1 but {reason}")
        print(f"skipping: {reason}")
        pytest.skip(reason)
    chromium = Chromium()
    yield chromium
    chromium.close()
    assert group_processes(chromium.process.pid) == [], "chromium left processes behind"


@pytest.fixture
def page(browser):
    tab = browser.page(*SIZE)
    yield tab
    tab.close()


def hsv(image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hue [deg], saturation and value of every pixel."""
    rgb = image.astype(float) / 255
    top, spread = rgb.max(axis=2), np.ptp(rgb, axis=2)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    d = np.maximum(spread, 1e-9)
    hue = np.select(
        [top == r, top == g], [((g - b) / d) % 6, (b - r) / d + 2], (r - g) / d + 4
    ) * 60.0  # fmt: skip
    return hue, spread / np.maximum(top, 1e-9), top


def link_mask(image: np.ndarray) -> np.ndarray:
    """Pixels of the link colour: its hue, saturated and not dark (shading varies the rest)."""
    hue, saturation, value = hsv(image)
    return (np.abs(hue - LINK_HUE) < 12) & (saturation > 0.5) & (value > 0.3)


def project(points: np.ndarray, frame: viz.Framing, size=SIZE) -> np.ndarray:
    """Pixel (column, row) of base_link points through the camera of ``frame`` (meshcat's
    perspective camera looking at the origin of the shifted scene, z up)."""
    width, height = size
    eye = frame.camera
    forward = -eye / np.linalg.norm(eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = np.atleast_2d(points) - frame.centre - eye
    depth = rel @ forward
    f = 1.0 / math.tan(math.radians(viz.FOV) / 2)
    x = f * (rel @ right) / depth / (width / height)
    y = f * (rel @ up) / depth
    return np.stack([(x + 1) / 2 * width, (1 - y) / 2 * height], axis=1)


def segment_midpoints(table, q) -> np.ndarray:
    """Midpoints of the anthropomorphic arm's link segments (frame i-1 to frame i) [m]."""
    T = robokin.frame_placements(table, q)
    origins = [np.zeros(3)] + [T[f"frame{i}"][:3, 3] for i in range(1, table.n + 1)]
    return np.array([(a + b) / 2 for a, b in itertools.pairwise(origins)])


def near(mask: np.ndarray, pixel, radius: int = 4) -> int:
    """How many mask pixels lie within ``radius`` of ``pixel`` (column, row)."""
    c, r = (round(float(v)) for v in pixel)
    return int(mask[max(r - radius, 0) : r + radius + 1, max(c - radius, 0) : c + radius + 1].sum())


def check_picture(image: np.ndarray, table, q, frame: viz.Framing) -> np.ndarray:
    """The arm's link colour is on every projected segment midpoint, and the arm is whole."""
    mask = link_mask(image)
    assert mask.sum() > 500, "too little of the link colour on screen"
    for k, pixel in enumerate(project(segment_midpoints(table, q), frame)):
        assert 0 <= pixel[0] < SIZE[0] and 0 <= pixel[1] < SIZE[1], "the camera misses a link"
        assert near(mask, pixel) >= 5, f"no link colour where link {k + 1} should be: {pixel}"
    edge = np.concatenate([mask[:2].ravel(), mask[-2:].ravel(), mask[:, :2].ravel(),
                           mask[:, -2:].ravel()])  # fmt: skip
    assert not edge.any(), "the arm is cut off by the edge of the view"
    return mask


def check_steps_differ(mask_a, mask_b, table, q_b, frame) -> None:
    """Where config B puts a link midpoint far from A's arm, B shows link colour and A none."""
    a_pixels = np.argwhere(mask_a)[:, ::-1]
    checked = 0
    for pixel in project(segment_midpoints(table, q_b), frame):
        if np.min(np.linalg.norm(a_pixels - pixel, axis=1)) > 20:
            assert near(mask_b, pixel) >= 5 and near(mask_a, pixel) == 0
            checked += 1
    assert checked >= 1, "the two configurations are too alike to tell apart"
    assert (mask_a ^ mask_b).sum() > 0.3 * mask_a.sum()


def objects(page) -> list[dict]:
    return page.evaluate(_OBJECTS_JS)


def visual_names(table) -> list[str]:
    model = robokin.build_model(table)
    geometry = pin.buildGeomFromUrdfString(model, robokin.to_urdf(table), pin.GeometryType.VISUAL)
    return [g.name for g in geometry.geometryObjects]


def check_arm_objects(found: list[dict], table, root: str) -> list[dict]:
    """One visible mesh per URDF visual under ``root``, so every link is in the scene."""
    prefix = f"meshcat/robokin/{root}/visuals/"
    meshes = [o for o in found if o["path"].startswith(prefix) and o["type"] == "Mesh"]
    names = sorted(o["path"][len(prefix) :] for o in meshes)
    assert names == sorted(visual_names(table))
    links = {name.rsplit("_", 1)[0] for name in names}
    assert links == {"base_link"} | {f"link{i}" for i in range(1, table.n + 1)}
    assert all(o["visible"] for o in meshes)
    return meshes


def rgb_hex(rgba) -> int:
    return int(rgba[0] * 255) << 16 | int(rgba[1] * 255) << 8 | int(rgba[2] * 255)


# -- the self-contained page -----------------------------------------------------------------
def test_page_shows_the_arm_and_steps_through_configurations(tmp_path, page, capsys):
    out = tmp_path / "view.html"
    args = ["view", ARM, "--q", "0,0,0", "--q", "pi/2,0.6,-1.2", "--html", str(out)]
    assert main(args) == 0
    assert capsys.readouterr().out.strip() == str(out)
    table = robokin.load_table(ARM)
    frame = viz.framing(viz.make_scene(table, [Q_A, Q_B]))

    page.goto(out.as_uri())
    page.wait_for("typeof viewer !== 'undefined' && viewer.animator.actions.length > 0")
    page.settle()
    found = objects(page)
    meshes = check_arm_objects(found, table, "arm")
    links = [o for o in meshes if o["path"].endswith("_1") and "link" in o["path"]]
    assert links and all(o["color"] == rgb_hex(MATERIALS["robokin_link"]) for o in links)
    first = check_picture(page.screenshot(), table, Q_A, frame)
    assert "step 1/2" in page.evaluate("document.getElementById('robokin-caption').textContent")

    page.evaluate("viewer.animator.time_scrubber.setValue(1.5) && 0")  # step 2 holds from t = 1 s
    page.settle()
    second = check_picture(page.screenshot(), table, Q_B, frame)
    check_steps_differ(first, second, table, Q_B, frame)
    page.wait_for("document.getElementById('robokin-caption').textContent.includes('step 2/2')")
    # everything came from the file itself: no request left the page
    assert all(url.startswith(("file:", "data:")) for url in page.requests()), page.requests()


def _write_samples(path: Path, table, truth, n: int, seed: int = 3):
    rng = np.random.default_rng(seed)
    lower, upper = table.limits()
    Q = rng.uniform(lower, upper, size=(n, table.n))
    X = robokin.fk_batch(truth, Q)[:, :3, 3] + rng.normal(0, 0.01, size=(n, 3))
    rows = ["index,q1,q2,q3,x,y,z"]
    rows += [",".join([str(k), *(repr(float(v)) for v in (*Q[k], *X[k]))]) for k in range(n)]
    path.write_text("\n".join(rows) + "\n")
    return Q, X


def test_page_with_measurements_ghost_residuals_and_frames(tmp_path, page):
    table = robokin.load_table(ARM)
    calibrated = table.with_parameters({"l1": 1.9, "l2": 2.15, "l3": 1.8})
    robokin.save_table(calibrated, tmp_path / "cal.toml")
    Q, X = _write_samples(tmp_path / "m.csv", table, calibrated, n=12)
    out = tmp_path / "view.html"
    args = ["view", ARM, "--csv", str(tmp_path / "m.csv"), "--calibrated",
            str(tmp_path / "cal.toml"), "--frames", "--fps", "4", "--html", str(out)]  # fmt: skip
    assert main(args) == 0
    text = out.read_text()
    assert "<script src" not in text and "http://" not in text.replace("http://www.w3.org", "")

    page.goto(out.as_uri())
    page.wait_for("typeof viewer !== 'undefined' && viewer.animator.actions.length > 0")
    found = objects(page)
    check_arm_objects(found, calibrated, "arm")
    ghost = check_arm_objects(found, table, "nominal")
    assert all(o["transparent"] and o["opacity"] < 0.5 for o in ghost)
    points = sorted(
        (o for o in found if o["path"].startswith("meshcat/robokin/points/")),
        key=lambda o: int(o["path"].rsplit("/", 1)[1]),
    )
    np.testing.assert_allclose([o["position"] for o in points], X, atol=1e-6)
    frames = {o["path"].rsplit("/", 1)[1] for o in found if "/arm/frames/" in o["path"]}
    assert frames == {"frame1", "frame2", "frame3", "tool0"}
    (residuals,) = [o for o in found if o["path"] == "meshcat/robokin/residuals"]
    ends = np.array(residuals["vertices"]).reshape(-1, 2, 3)
    predicted = robokin.fk_batch(calibrated, Q)[:, :3, 3]  # from the calibrated arm, not ARM
    np.testing.assert_allclose(ends[:, 0], predicted, atol=1e-5)
    np.testing.assert_allclose(ends[:, 1], X, atol=1e-5)

    # step 8 (t in [7/4, 8/4) s): both arms at sample 7's joint values, the marker on its point
    page.evaluate("viewer.animator.time_scrubber.setValue(7.5 / 4) && 0")
    page.settle()
    after = {o["path"]: o["position"] for o in objects(page)}
    for root, arm in (("arm", calibrated), ("nominal", table)):
        mid = segment_midpoints(arm, Q[7])[2]
        np.testing.assert_allclose(after[f"meshcat/robokin/{root}/visuals/link3_1"], mid, atol=1e-6)
    np.testing.assert_allclose(after["meshcat/robokin/current"], X[7], atol=1e-6)
    page.wait_for(
        "document.getElementById('robokin-caption').textContent"
        ".includes('step 8/12: sample 7, residual')",
        timeout=5,
    )
    frame = viz.framing(viz.make_scene(calibrated, Q, nominal=table, points=X))
    for pixel in project(np.vstack([X, predicted]), frame):
        assert 0 <= pixel[0] < SIZE[0] and 0 <= pixel[1] < SIZE[1]


# -- the live server -------------------------------------------------------------------------
class _Lines:
    """Lines of a child's stdout as they come, with a bounded wait (unbuffered, so that
    ``select`` sees everything not yet read)."""

    def __init__(self, stream) -> None:
        self.fd, self.buffer, self.seen = stream.fileno(), b"", []

    def wait_for(self, pattern: str, timeout: float = 30.0) -> re.Match:
        deadline = time.monotonic() + timeout
        while True:
            while b"\n" in self.buffer:
                line, self.buffer = self.buffer.split(b"\n", 1)
                self.seen.append(line.decode())
                match = re.search(pattern, self.seen[-1])
                if match:
                    return match
            remaining = deadline - time.monotonic()
            ready = select.select([self.fd], [], [], max(remaining, 0))[0] if remaining > 0 else []
            chunk = os.read(self.fd, 65536) if ready else b""
            if not chunk:
                raise AssertionError(f"no line matching {pattern!r} in {self.seen!r}")
            self.buffer += chunk


def _refused(host: str, port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(2)
        return s.connect_ex((host, port)) != 0


def _cli(*args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "robokin.cli", *args],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,  # its own group, to check that nothing outlives it
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # even if we ignore it
        **kwargs,
    )  # fmt: skip


def test_live_server_shows_and_steps_and_stops_cleanly(page):
    process = _cli("view", ARM, "--q", "0,0,0", "--q", "pi/2,0.6,-1.2", "--serve", "--port", "0")
    try:
        lines = _Lines(process.stdout)
        url = lines.wait_for(r"(http://127\.0\.0\.1:(\d+)/static/)")
        port = int(url.group(2))
        assert _refused("127.0.0.2", port), "the server listens beyond 127.0.0.1"
        table = robokin.load_table(ARM)
        frame = viz.framing(viz.make_scene(table, [Q_A, Q_B]))
        link3 = "viewer.scene_tree.find(['meshcat','robokin','arm','visuals','link3_1'])"

        page.goto(url.group(1))
        page.wait_for(f"typeof viewer !== 'undefined' && {link3}.object.children.length > 0")
        check_arm_objects(objects(page), table, "arm")
        page.settle()
        first = check_picture(page.screenshot(), table, Q_A, frame)

        process.stdin.write("\n")
        process.stdin.flush()
        lines.wait_for(r"^step 2/2: ")
        x, y, z = segment_midpoints(table, Q_B)[2]
        page.wait_for(
            f"(p => Math.abs(p.x - {x}) + Math.abs(p.y - {y}) + Math.abs(p.z - {z}) < 1e-6)"
            f"({link3}.object.position)"
        )
        page.settle()
        second = check_picture(page.screenshot(), table, Q_B, frame)
        check_steps_differ(first, second, table, Q_B, frame)
        assert all(u.startswith(("http://127.0.0.1", "ws://127.0.0.1", "data:"))
                   for u in page.requests())  # fmt: skip
    finally:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=15)
        finally:
            if process.poll() is None:
                process.kill()
    assert process.returncode == 0
    assert process.stderr.read().strip() == "robokin: stopped"
    assert _refused("127.0.0.1", port), "the port is still open after Ctrl-C"
    assert group_processes(process.pid) == []


def test_show_serves_on_loopback_and_close_frees_the_port():
    import urllib.request

    view = viz.show(ARM, [Q_A, Q_B], port=0)
    try:
        assert view.url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(view.url, timeout=10) as reply:
            assert b"main.min.js" in reply.read()
        view.step(1)
        expected = robokin.frame_placements(view.scene.table, Q_B)["link3"][:3, 3]
        np.testing.assert_allclose(view.arm.data.oMi[3].translation, expected)
    finally:
        view.close()
    port = int(view.url.rsplit(":", 1)[1].split("/")[0])
    assert _refused("127.0.0.1", port)


# -- bad input: status 2, one line, nothing written -------------------------------------------
def _fails(capsys, tmp_path, *args: str, expect: str) -> None:
    out = tmp_path / "out.html"
    assert main(["view", *args, "--html", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("robokin: error: "), err
    assert expect in err, err
    assert not out.exists() and [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_bad_q(capsys, tmp_path):
    _fails(capsys, tmp_path, ARM, "--q", "0,0", expect="has 3 joints: give 3")
    _fails(capsys, tmp_path, ARM, "--q", "0,0,0", "--q", "0,x1,0", expect="--q 0,x1,0: value 2")
    _fails(capsys, tmp_path, ARM, "--q", "0,,0", expect="--q 0,,0: value 2")
    _fails(capsys, tmp_path, ARM, "--q", "0,0,0", "--fps", "0", expect="--fps")


def test_bad_csv(capsys, tmp_path):
    _fails(capsys, tmp_path, ARM, "--csv", str(tmp_path / "none.csv"), expect="none.csv: no such")
    bad = tmp_path / "bad.csv"
    bad.write_text("index,q1,q2,q3,x,y,z\n0,0,0,0,1,2,3\n1,0,zero,0,1,2,3\n")
    _fails(capsys, tmp_path, ARM, "--csv", str(bad), expect="bad.csv:3:")
    _fails(capsys, tmp_path, ARM, "--csv", str(bad), "--q", "0,0,0", expect="not both")


def test_bad_calibrated_table(capsys, tmp_path):
    bad = tmp_path / "cal.toml"
    bad.write_text('name = "x"\nconvention = \n')
    _fails(capsys, tmp_path, ARM, "--calibrated", str(bad), expect="cal.toml:2:")
    _fails(capsys, tmp_path, ARM, "--calibrated", "prp", expect="joint types differ")
    _fails(capsys, tmp_path, ARM, "--calibrated", str(tmp_path / "no.toml"), expect="no.toml")


def test_taken_port_is_one_line_and_writes_nothing(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        out = tmp_path / "view.html"
        process = _cli("view", ARM, "--serve", "--port", str(port), "--html", str(out))
        _, err = process.communicate(timeout=60)
    assert process.returncode == 2
    assert err == f"robokin: error: port {port} on 127.0.0.1 is in use; pick another with" \
        " --port (0: any free port)\n"  # fmt: skip
    assert not out.exists()


# -- the API ---------------------------------------------------------------------------------
def test_import_robokin_loads_no_meshcat():
    code = "import sys, robokin, robokin.viz, robokin.cli.view; print('meshcat' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=60, check=True)  # fmt: skip
    assert result.stdout.strip() == "False"


def test_zero_configuration_is_clipped_into_the_limits():
    from dataclasses import replace

    from robokin.model.expr import Expression

    table = robokin.load_table("prp")
    first = replace(table.joints[0], limits=(Expression.constant(0.2), Expression.constant(1.0)))
    table = replace(table, joints=(first, *table.joints[1:]))
    np.testing.assert_array_equal(viz.make_scene(table).configurations, [[0.2, 0.0, 0.0]])


def test_make_scene_rejects_what_does_not_fit():
    table = robokin.load_table(ARM)
    with pytest.raises(robokin.RobokinError, match="3 joints"):
        viz.make_scene(table, [[0.0, 0.0]])
    with pytest.raises(robokin.errors.ViewError, match=r"\(2, 3\)"):
        viz.make_scene(table, [Q_A, Q_B], points=[[0.0, 0.0, 0.0]])
    with pytest.raises(robokin.errors.ViewError, match="joint types"):
        viz.make_scene(table, nominal="prp")


def test_page_holds_one_final_state_per_object(tmp_path):
    """The page replays the final scene: a transform set twice is sent once, and deleted
    objects are gone."""
    scene = viz.make_scene(ARM, [Q_A, Q_B], frames=True)
    page = viz.html(scene)
    data = re.search(r"var robokin = (\{.*?\});\n", page).group(1)
    import base64
    import json

    import umsgpack

    commands = [umsgpack.unpackb(base64.b64decode(c)) for c in json.loads(data)["commands"]]
    transforms = [c["path"] for c in commands if c["type"] == "set_transform"]
    assert len(transforms) == len(set(transforms))
    assert commands[-1]["type"] == "set_animation"
    tracks = commands[-1]["animations"][0]["clip"]["tracks"]
    assert all(t["interpolation"] == 2300 and len(t["keys"]) == 3 for t in tracks)
    viz.write_html(tmp_path / "v.html", scene)
    assert len((tmp_path / "v.html").read_text()) == len(page)  # (object uuids differ)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.html"]
