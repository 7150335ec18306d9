"""The viewer showing a calibration, checked in headless Chromium by pixels and by the scene
read back from the page: ``--exaggerate``, the current sample's marker, the camera framing,
and a real-arm calibration's set-up frames (``--frames calibration.json``)."""

from __future__ import annotations

import colorsys
import json

import numpy as np
import pytest
from test_viz import (  # the browser fixtures and the picture helpers of the viewer tests
    SIZE,
    browser,  # noqa: F401
    hsv,
    link_mask,
    near,
    objects,
    page,  # noqa: F401
    project,
    segment_midpoints,
)

import robokin
from robokin import viz
from robokin.cli import main
from robokin.model.spatial import invert, rpy_to_matrix, transform

ARM = "anthropomorphic"
K = 150.0
NOMINAL = robokin.load_table(ARM)
# a 2 mm / 3 mm correction of a 6 m arm: invisible unless exaggerated
CALIBRATED = NOMINAL.with_parameters({"l1": 2.002, "l2": 1.997, "l3": 2.003})


def colour_mask(image: np.ndarray, rgb: tuple[float, float, float], tol: float = 14) -> np.ndarray:
    """Pixels of the hue of ``rgb``, saturated and not dark."""
    hue, sat, val = hsv(image)
    want = 360 * colorsys.rgb_to_hsv(*rgb)[0]
    return (np.abs((hue - want + 180) % 360 - 180) < tol) & (sat > 0.5) & (val > 0.3)


def _samples(path, truth, Q, world=None, marker=None, noise=0.004, seed=5, mm_deg=False):
    """Measured points of ``truth`` at ``Q`` (in ``world``, of ``marker``) written to ``path``
    (in mm and degrees with ``mm_deg``); the points [m]."""
    rng = np.random.default_rng(seed)
    T = robokin.fk_batch(truth, Q)
    if marker is not None:
        T = T @ marker
    X = T[:, :3, 3]
    if world is not None:
        X = X @ world[:3, :3].T + world[:3, 3]
    X = X + rng.normal(0, noise, size=X.shape)
    q, x = (np.degrees(Q), 1e3 * X) if mm_deg else (Q, X)
    names = [f"q{i}" for i in range(1, Q.shape[1] + 1)]
    rows = [",".join(["index", *names, "x", "y", "z"])]
    rows += [",".join([str(k), *map(repr, q[k].tolist()), *map(repr, x[k].tolist())])
             for k in range(len(Q))]  # fmt: skip
    path.write_text("\n".join(rows) + "\n")
    return X


def _open(page, path) -> None:  # noqa: F811
    page.goto(path.as_uri())
    page.wait_for("typeof viewer !== 'undefined' && viewer.animator.actions.length > 0")
    page.settle()


def _caption(page) -> str:  # noqa: F811
    return page.evaluate("document.getElementById('robokin-caption').textContent")


def test_exaggerate_scales_the_correction_and_the_residuals(tmp_path, page):  # noqa: F811
    robokin.save_table(CALIBRATED, tmp_path / "cal.toml")
    Q = np.array([[0.3, 0.5, -0.4], [0.9, -0.2, 0.8], [-0.6, 0.3, 0.5], [2.0, 0.8, -1.0]])
    X = _samples(tmp_path / "m.csv", CALIBRATED, Q)
    pages = {}
    for factor in (1.0, K):
        out = tmp_path / f"view_{factor:g}.html"
        argv = ["view", ARM, "--csv", tmp_path / "m.csv", "--calibrated", tmp_path / "cal.toml",
                "--exaggerate", f"{factor:g}", "--html", out]  # fmt: skip
        assert main([str(a) for a in argv]) == 0
        pages[factor] = out

    _open(page, pages[K])
    assert f"differences from the ghost and residuals × {K:g}" in _caption(page)
    found = {o["path"]: o for o in objects(page)}
    # the anthropomorphic arm is linear in l1, l2, l3: the drawn link K times as far
    nominal_mid = segment_midpoints(NOMINAL, Q[0])
    calibrated_mid = segment_midpoints(CALIBRATED, Q[0])
    drawn = nominal_mid + K * (calibrated_mid - nominal_mid)
    for i in range(3):
        arm = found[f"meshcat/robokin/arm/visuals/link{i + 1}_1"]["position"]
        ghost = found[f"meshcat/robokin/nominal/visuals/link{i + 1}_1"]["position"]
        np.testing.assert_allclose(arm, drawn[i], atol=1e-6)
        np.testing.assert_allclose(ghost, nominal_mid[i], atol=1e-6)
    # residual segments K times as long, from the drawn tool0 to the drawn point
    predicted = robokin.fk_batch(CALIBRATED, Q)[:, :3, 3]
    drawn_tool = robokin.fk_batch(NOMINAL, Q)[:, :3, 3] * (1 - K) + K * predicted
    ends = np.array(found["meshcat/robokin/residuals"]["vertices"]).reshape(-1, 2, 3)
    np.testing.assert_allclose(ends[:, 0], drawn_tool, atol=1e-4)
    np.testing.assert_allclose(ends[:, 1] - ends[:, 0], K * (X - predicted), atol=1e-4)
    points = [found[f"meshcat/robokin/points/{k}"]["position"] for k in range(len(Q))]
    np.testing.assert_allclose(points, ends[:, 1], atol=1e-5)

    # by pixels: exaggerated, the orange arm leaves the ghost where K = 1 keeps it inside
    scene = viz.make_scene(CALIBRATED, Q, nominal=NOMINAL, points=X, exaggerate=K)
    exaggerated = link_mask(page.screenshot())
    _open(page, pages[1.0])
    assert "×" not in _caption(page)
    plain = link_mask(page.screenshot())
    frame = viz.framing(scene)
    moved = [p for p in project(drawn, frame)
             if near(plain, p, radius=6) == 0]  # fmt: skip
    assert moved, "the exaggerated arm does not leave the nominal one on screen"
    for pixel in moved:
        assert near(exaggerated, pixel) >= 5


def test_current_sample_stands_out_from_the_measured_points(tmp_path, page):  # noqa: F811
    Q = np.array([[0.3 * k - 1.2, 0.4, 0.2 * k - 0.5] for k in range(8)])
    X = _samples(tmp_path / "m.csv", NOMINAL, Q, noise=0.05)
    out = tmp_path / "view.html"
    assert main(["view", ARM, "--csv", str(tmp_path / "m.csv"), "--html", str(out)]) == 0
    _open(page, out)
    scene = viz.make_scene(NOMINAL, Q, points=X)
    frame = viz.framing(scene)
    pixels = project(X, frame)
    f = SIZE[1] / 2 / np.tan(np.radians(viz.FOV) / 2)
    steps = (0, 5)
    green, blue, rings = {}, {}, {}
    for step in steps:
        page.evaluate(f"viewer.animator.time_scrubber.setValue({step} + 0.5) && 0")
        page.wait_for(f"document.getElementById('robokin-caption').textContent"
                      f".includes('step {step + 1}/8')")  # fmt: skip
        page.settle()
        image = page.screenshot()
        green[step] = colour_mask(image, viz.MARKER_RGB)
        blue[step] = colour_mask(image, viz.POINT_RGB)
        # the ring's outer radius on screen [px]: its radius [m] at the point's depth
        depth = np.linalg.norm(frame.camera - (X[step] - frame.centre))
        rings[step] = round(viz.ring_radii(scene)[1] * f / depth) + 2
    for step in steps:
        other = steps[1 - steps.index(step)]
        here = near(green[step], pixels[step], radius=rings[step])
        assert here > 0.9 * green[step].sum(), "green elsewhere than at the current sample"
        assert near(green[other], pixels[step], radius=rings[step]) == 0  # not current: no ring
        # the same sample, at the same place on screen, as a plain measured point: a blue dot
        # many times smaller than its highlight
        dot = near(blue[other], pixels[step], radius=rings[step])
        assert dot > 0 and here > 5 * dot, (step, here, dot)


def _bounding_box(mask: np.ndarray) -> tuple[float, float]:
    rows, cols = np.nonzero(mask)
    return (cols.max() - cols.min()) / mask.shape[1], (rows.max() - rows.min()) / mask.shape[0]


def test_real_arm_points_are_placed_by_the_fitted_world_frame_and_framed(tmp_path, page):  # noqa: F811
    ur5 = robokin.load_table("ur5")
    world = transform(rpy_to_matrix([0.0, 0.0, np.radians(30)]), [1.0, 0.2, 0.3])
    marker = transform(None, [0.03, -0.02, 0.08])
    rng = np.random.default_rng(11)
    lower, upper = ur5.limits()
    Q = rng.uniform(lower, upper, size=(30, 6))
    X = _samples(tmp_path / "tracker.csv", ur5, Q, world, marker, noise=5e-5, mm_deg=True)
    calibration = {"frames": {"world": {"matrix": world.tolist()},
                              "marker": {"matrix": marker.tolist()}}}  # fmt: skip
    (tmp_path / "calibration.json").write_text(json.dumps(calibration))
    out = tmp_path / "view.html"
    argv = ["view", "ur5", "--csv", tmp_path / "tracker.csv", "--units", "mm", "--angles", "deg",
            "--frames", tmp_path / "calibration.json", "--html", out]  # fmt: skip
    assert main([str(a) for a in argv]) == 0
    _open(page, out)
    found = {o["path"]: o for o in objects(page)}
    in_base = X @ invert(world)[:3, :3].T + invert(world)[:3, 3]
    points = [found[f"meshcat/robokin/points/{k}"]["position"] for k in range(len(Q))]
    np.testing.assert_allclose(points, in_base, atol=1e-6)
    predicted = (robokin.fk_batch(ur5, Q) @ marker)[:, :3, 3]
    ends = np.array(found["meshcat/robokin/residuals"]["vertices"]).reshape(-1, 2, 3)
    np.testing.assert_allclose(ends[:, 0], predicted, atol=1e-6)
    assert np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1).max() < 5e-4  # the noise only
    assert "residual" in _caption(page) and "µm" in _caption(page)

    # the camera frames the arm and the points: together, over the steps where the arm
    # reaches furthest across and up the screen, they fill the view, and none is cut off
    frame = viz.framing(viz.make_scene(ur5, Q, points=in_base, marker=marker))
    reach = np.array(
        [
            project(np.array([T[:3, 3] for T in robokin.frame_placements(ur5, q).values()]), frame)
            for q in Q
        ]
    )
    steps = {int(np.unravel_index(f(reach[..., axis]), reach.shape[:2])[0])
             for f in (np.argmin, np.argmax) for axis in (0, 1)}  # fmt: skip
    caption = page.evaluate(
        "(r => [r.right, r.bottom])(document.getElementById('robokin-caption')"
        ".getBoundingClientRect())"
    )
    seen = np.zeros(SIZE[::-1], dtype=bool)
    for step in sorted(steps):
        page.evaluate(f"viewer.animator.time_scrubber.setValue({step} + 0.5) && 0")
        page.wait_for(f"document.getElementById('robokin-caption').textContent"
                      f".includes('step {step + 1}/30')")  # fmt: skip
        page.settle()
        image = page.screenshot().copy()
        image[: int(caption[1]) + 1, : int(caption[0]) + 1] = 255  # the caption is no scene
        seen |= colour_mask(image, viz.POINT_RGB) | link_mask(image)
    width, height = _bounding_box(seen)
    assert max(width, height) > 0.82, f"the scene fills only {width:.0%} × {height:.0%}"
    assert not seen[[0, -1]].any() and not seen[:, [0, -1]].any()
    for pixel in project(np.vstack([in_base, predicted]), frame):
        assert 4 <= pixel[0] < SIZE[0] - 4 and 4 <= pixel[1] < SIZE[1] - 4


def test_setup_frames_need_the_csv_and_exaggerate_must_be_positive(capsys, tmp_path) -> None:
    for argv, expect in (
        (["view", ARM, "--frames", "calibration.json"], "give --csv"),
        (["view", ARM, "--exaggerate", "0"], "--exaggerate must be in (0, 1e6]"),
        (["view", ARM, "--exaggerate", "nan"], "--exaggerate must be in (0, 1e6]"),
    ):
        assert main([*argv, "--html", str(tmp_path / "v.html")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and expect in err, err
    assert list(tmp_path.iterdir()) == []


def test_exaggerated_table_moves_every_entry_k_times_as_far() -> None:
    ur5 = robokin.load_table("ur5")
    changed = ur5.with_joint_field(1, "a", -0.4253).with_joint_field(4, "theta", 0.002)
    drawn = viz.exaggerated(ur5, changed, 10.0)
    rows, nominal = drawn.rows(), ur5.rows()
    assert rows[1].a == pytest.approx(-0.425 + 10 * -0.0003)
    assert rows[4].theta == pytest.approx(nominal[4].theta + 0.02)
    same = [(r, n) for k, (r, n) in enumerate(zip(rows, nominal, strict=True)) if k not in (1, 4)]
    assert all((r.a, r.alpha, r.d, r.theta) == pytest.approx((n.a, n.alpha, n.d, n.theta))
               for r, n in same)  # fmt: skip
    # theta = pi nominal, -pi + 1e-3 calibrated: the difference is 1e-3, not -2 pi
    half_turn = ur5.with_joint_field(5, "theta", np.pi)
    flipped = ur5.with_joint_field(5, "theta", -np.pi + 1e-3)
    assert viz.exaggerated(half_turn, flipped, 5.0).rows()[5].theta == pytest.approx(np.pi + 5e-3)
