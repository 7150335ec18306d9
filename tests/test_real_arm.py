"""Calibrating a real arm: instrument frame, markers, full poses, units, base parameters.

The "real" arm is the UR5 table with every DH entry perturbed; the tracker sees a marker on
the tool through its own frame, with 0.05 mm noise.  The figure of merit is what a user
needs: the calibrated model's predicted marker positions at fresh poses against the truth.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import robokin
from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.pipeline import calibrate
from robokin.calibration.registration import kabsch
from robokin.calibration.simulation import perturb, simulate
from robokin.cli import main
from robokin.errors import CalibrationError, IdentifiabilityError
from robokin.io.measurements import Measurements, measurements_csv, read_measurements
from robokin.kinematics.serial import evaluate
from robokin.model.spatial import rotation_log, rpy_to_matrix, transform

UR5 = robokin.load_table("ur5")
MARKER = np.array([[0.03, -0.02, 0.08]])


def _world(xyz: tuple[float, float, float], rpy_deg: tuple[float, float, float]) -> np.ndarray:
    return transform(rpy_to_matrix(np.radians(rpy_deg)), xyz)


def _truth(seed: int = 3) -> robokin.Table:
    return perturb(UR5, 0.0005, 0.0005, seed)


def _predict(table: robokin.Table, world: np.ndarray, marker: np.ndarray, Q: np.ndarray):
    """Marker positions [m] and frames as the calibration.json contract states them."""
    T = world @ robokin.fk_batch(table, Q) @ marker
    return T[:, :3, 3], T[:, :3, :3]


def _fresh(seed: int = 99, n: int = 2000) -> np.ndarray:
    lower, upper = UR5.limits()
    return np.random.default_rng(seed).uniform(lower, upper, size=(n, 6))


def _marker_matrix(xyz: np.ndarray) -> np.ndarray:
    return transform(None, xyz)


def _shuffled_mm_csv(m: Measurements, path: Path) -> None:
    """The measurements in millimetres, columns shuffled, an extra column, a comment."""
    lines = measurements_csv(m, UR5, units="mm").splitlines()
    header = lines[0].split(",")
    order = [8, 3, 0, 7, 1, 5, 9, 2, 6, 4]  # z, q3, index, y, q1, q5, … x
    rows = [line.split(",") for line in lines[1:]]
    text = "# tracker export\n" + ",".join([header[k] for k in order] + ["temperature"]) + "\n"
    text += "".join(",".join([r[k] for k in order] + ["21.5"]) + "\n" for r in rows)
    path.write_text(text)


def test_ur5_tracker_calibration_from_the_command_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    world = _world((1.0, 0.2, 0.3), (0.0, 0.0, 30.0))
    truth = _truth()
    m = simulate(truth, 100, 0.00005, seed=5, world=world, markers=MARKER)
    csv = tmp_path / "tracker.csv"
    _shuffled_mm_csv(m, csv)
    out = tmp_path / "out"
    status = main(["calibrate", "ur5", str(csv), "--params", "dh,world,marker", "--units", "mm",
                   "--out-dir", str(out)])  # fmt: skip
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert "ignoring column temperature" in captured.err
    assert "not fitted: joint1.d: absorbed by world" in captured.out
    report = json.loads((out / "calibration.json").read_text())
    calibrated = robokin.load_table(out / "ur5_calibrated.toml")
    W = np.array(report["frames"]["world"]["matrix"])
    M = np.array(report["frames"]["marker"]["matrix"])
    Q = _fresh()
    predicted, _ = _predict(calibrated, W, M, Q)
    true, _ = _predict(truth, world, _marker_matrix(MARKER[0]), Q)
    rms = float(np.sqrt(np.mean(np.sum((predicted - true) ** 2, axis=1))))
    assert rms < 0.035e-3, rms
    # the instrument frame is not in the arm: tool0 at q = 0 stays within millimetres
    tool0 = robokin.fk(calibrated, np.zeros(6))[:3, 3]
    assert np.linalg.norm(tool0 - robokin.fk(UR5, np.zeros(6))[:3, 3]) < 5e-3
    assert report["units"] == {"positions": "mm", "angles": "rad"}
    assert {d["name"] for d in report["dropped"]} >= {"joint1.d", "joint1.theta"}
    assert all(d["absorbed_by"] for d in report["dropped"])


@pytest.mark.parametrize(
    "world",
    [((2.0, -0.5, 0.4), (30.0, 0.0, 120.0)), ((-1.2, 1.6, -0.3), (-20.0, 30.0, -150.0))],
)
def test_any_instrument_pose_is_registered(world: tuple) -> None:
    W = _world(*world)
    truth = _truth(4)
    m = simulate(truth, 100, 0.00005, seed=6, world=W, markers=MARKER)
    result = calibrate(UR5, m, ["dh", "world", "marker"])
    Q = _fresh(7)
    predicted, _ = _predict(result.table, result.frames["world"], result.frames["marker"], Q)
    true, _ = _predict(truth, W, _marker_matrix(MARKER[0]), Q)
    assert np.sqrt(np.mean(np.sum((predicted - true) ** 2, axis=1))) < 0.035e-3


def test_full_pose_in_degrees_recovers_the_orientation(tmp_path: Path) -> None:
    W = _world((0.8, -0.6, 0.1), (0.0, 10.0, -45.0))
    truth = _truth(5)
    m = simulate(truth, 100, 0.00005, seed=8, world=W, markers=MARKER, orientation=True,
                 noise_rot=0.0001)  # fmt: skip
    path = tmp_path / "pose.csv"
    path.write_text(measurements_csv(m, UR5, units="mm", angles="deg"))
    back = read_measurements(path, UR5, units="mm", angles="deg")
    np.testing.assert_allclose(back.q, m.q, atol=1e-12)
    np.testing.assert_allclose(back.rotations, m.rotations, atol=1e-12)
    result = calibrate(UR5, back, ["dh", "world", "marker"])
    assert result.sigma_rot == pytest.approx(0.0001, rel=0.25)
    assert result.sigma_pos == pytest.approx(0.00005, rel=0.25)
    Q = _fresh(9)
    _, R_pred = _predict(result.table, result.frames["world"], result.frames["marker"], Q)
    _, R_true = _predict(truth, W, _marker_matrix(MARKER[0]), Q)
    error = np.linalg.norm(rotation_log(np.einsum("nki,nkj->nij", R_true, R_pred)), axis=1)
    assert float(np.sqrt(np.mean(error**2))) < 0.2e-3


def test_two_markers_are_fitted_together() -> None:
    W = _world((1.0, 0.0, 0.2), (0.0, 0.0, -60.0))
    markers = np.array([[0.03, -0.02, 0.08], [-0.05, 0.04, 0.1]])
    truth = _truth(6)
    m = simulate(truth, 80, 0.00005, seed=10, world=W, markers=markers)
    assert m.n_markers == 2
    result = calibrate(UR5, m, ["dh", "world", "marker"])
    for k, frame in enumerate(("marker1", "marker2")):
        fitted = result.frames[frame]
        Q = _fresh(11 + k, 500)
        predicted, _ = _predict(result.table, result.frames["world"], fitted, Q)
        true, _ = _predict(truth, W, _marker_matrix(markers[k]), Q)
        assert np.sqrt(np.mean(np.sum((predicted - true) ** 2, axis=1))) < 0.035e-3


def test_millimetres_without_units_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    m = simulate(_truth(), 50, 0.00005, seed=5, world=_world((1, 0, 0), (0, 0, 30)),
                 markers=MARKER)  # fmt: skip
    csv = tmp_path / "tracker.csv"
    csv.write_text(measurements_csv(m, UR5, units="mm"))
    out = tmp_path / "out"
    status = main(["calibrate", "ur5", str(csv), "--params", "dh,world,marker",
                   "--out-dir", str(out)])  # fmt: skip
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and "--units mm" in err, err
    assert not out.exists()
    # metres declared as millimetres: the registration cannot fit them
    csv.write_text(measurements_csv(m, UR5))
    status = main(["calibrate", "ur5", str(csv), "--params", "dh,world,marker", "--units", "mm",
                   "--out-dir", str(out)])  # fmt: skip
    err = capsys.readouterr().err
    assert status == 2 and "--units" in err and err.count("\n") == 1, err
    assert f"{csv}: " in err, err  # the measurements' file named
    assert not out.exists()


def test_a_dead_column_is_never_fitted() -> None:
    anthropomorphic = robokin.load_table("anthropomorphic")
    m = simulate(anthropomorphic, 50, 0.001, seed=1)
    with pytest.raises(IdentifiabilityError, match=r"joint3\.alpha has no effect"):
        calibrate(anthropomorphic, m, ["joint3.alpha"])
    # the wrist's last axis passes through tool0: its zero has no effect on the point
    m = simulate(UR5, 60, 0.00005, seed=2)
    with pytest.raises(IdentifiabilityError, match=r"joint6\.theta"):
        calibrate(UR5, m, ["joint2.a", "joint6.theta"])
    result = calibrate(UR5, m, ["joint2.a", "joint6.theta"], reduce=True)
    assert [p.name for p in result.params] == ["joint2.a"]
    assert [d.name for d in result.dropped] == ["joint6.theta"]


def test_groups_match_the_hand_fixed_set_and_ignore_the_order() -> None:
    W = _world((1.0, 0.3, 0.0), (0.0, 0.0, 45.0))
    truth = _truth(7)
    m = simulate(truth, 80, 0.00005, seed=12, world=W, markers=MARKER)
    grouped = calibrate(UR5, m, ["dh", "world", "marker"])
    names = [p.name for p in grouped.params]
    by_hand = calibrate(UR5, m, names)
    reordered = calibrate(UR5, m, ["marker", "world", "dh"])
    Q = _fresh(13, 200)
    reference, _ = _predict(grouped.table, grouped.frames["world"], grouped.frames["marker"], Q)
    for other in (by_hand, reordered):
        assert sorted(p.name for p in other.params) == sorted(names)
        predicted, _ = _predict(other.table, other.frames["world"], other.frames["marker"], Q)
        assert np.abs(predicted - reference).max() < 1e-9


def test_promised_names_that_a_group_absorbs_are_refused() -> None:
    m = simulate(UR5, 60, 0.00005, seed=3, world=_world((1, 0, 0), (0, 0, 20)), markers=MARKER)
    with pytest.raises(IdentifiabilityError, match=r"joint1\.d"):
        calibrate(UR5, m, ["world", "marker", "joint1.d"])


def test_serial_jacobian_matches_finite_differences() -> None:
    # every kind of step, with orientations: a modified-DH table with base and tool rotations
    table = robokin.parse_table(
        """
name = "mixed"
convention = "modified"
[parameters]
l = 0.4
[base]
xyz = [0.1, -0.2, 0.3]
rpy = [0.2, -0.1, 0.4]
[tool]
xyz = [0.0, 0.05, "l / 4"]
rpy = [0.3, 0.2, -0.1]
[[joints]]
type = "revolute"
a = 0.0
alpha = 0.0
d = "l"
theta = 0.1
limits = [-3, 3]
[[joints]]
type = "prismatic"
a = 0.2
alpha = "pi / 2"
d = 0.1
theta = 0.3
limits = [0, 0.5]
[[joints]]
type = "revolute"
a = "l"
alpha = -0.4
d = 0.05
theta = 0.0
limits = [-3, 3]
"""
    )
    from robokin.calibration.parameters import expand

    kinds, _ = expand(["parameters", "dh", "base.yaw", "tool.roll", "world", "marker"],
                      table, 1, True)  # fmt: skip
    model = ParameterModel(table, kinds, 1, True)
    model.set_frame("world", _world((0.5, 0.1, -0.2), (10.0, 20.0, 30.0)))
    model.set_frame("marker", transform(rpy_to_matrix([0.1, 0.2, 0.3]), [0.02, 0.01, 0.03]))
    Q = np.random.default_rng(3).uniform([-3, 0, -3], [3, 0.5, 3], size=(7, 3))
    v = model.start() + 0.01
    values, slots, D = model.jacobian_slots(v)
    e = evaluate(model.chain, values, Q, slots)
    h = 1e-7
    for c in range(len(v)):
        step = np.zeros_like(v)
        step[c] = h
        up = evaluate(model.chain, model.values(v + step)[0], Q)
        down = evaluate(model.chain, model.values(v - step)[0], Q)
        dp = (up.points - down.points) / (2 * h)
        np.testing.assert_allclose((e.d_points @ D)[..., c], dp, atol=1e-7, err_msg=kinds[c].label)
        # the rotation's change as an angular velocity in the root frame
        dR = (up.rotation - down.rotation) / (2 * h)
        omega = np.einsum("nij,nkj->nik", dR, e.rotation)  # dR Rᵀ = S(ω)
        w = np.stack([omega[:, 2, 1], omega[:, 0, 2], omega[:, 1, 0]], axis=1)
        np.testing.assert_allclose((e.d_rotation @ D)[..., c], w, atol=1e-7,
                                   err_msg=kinds[c].label)  # fmt: skip


def test_serial_chain_agrees_with_the_dh_product() -> None:
    truth = _truth(8)
    model = ParameterModel(truth, [], 1, True)
    Q = _fresh(14, 50)
    e = evaluate(model.chain, model.values(None)[0], Q, tool=True)
    T = robokin.fk_batch(truth, Q)
    np.testing.assert_allclose(e.tool, T, atol=1e-12)
    np.testing.assert_allclose(e.rotation, T[:, :3, :3], atol=1e-12)


def test_kabsch_recovers_a_rigid_transform() -> None:
    rng = np.random.default_rng(4)
    points = rng.normal(size=(30, 3))
    T = _world((0.4, -2.0, 1.0), (170.0, -80.0, 45.0))
    moved = points @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(kabsch(points, moved), T, atol=1e-12)


def test_measurement_columns_as_instruments_write_them(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "m.csv"
    path.write_text(
        "# exported by a tracker\n"
        "z2,y2,x2,z1,y1,x1,q2,q1,q3,q4,q5,q6,note\n"
        "6,5,4,3,2,1,20,10,30,40,50,60,a\n"
        "# a comment in the middle\n"
        "16,15,14,13,12,11,21,11,31,41,51,61,b\n"
    )
    m = read_measurements(path, UR5, units="mm", angles="deg")
    assert m.n_markers == 2 and list(m.index) == [0, 1]
    np.testing.assert_allclose(m.points[0], [[1e-3, 2e-3, 3e-3], [4e-3, 5e-3, 6e-3]])
    np.testing.assert_allclose(m.q[1], np.radians([11, 21, 31, 41, 51, 61]))
    assert "ignoring column note" in caplog.text


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("q1,q2,q3,x,y,z,roll,pitch\n0,0,0,1,2,3,0,0\n", "missing column 'yaw'"),
        ("q1,q2,q3,x1,y1,z1,x3,y3,z3\n0,0,0,1,2,3,4,5,6\n", "numbered 1 … K"),
        ("q1,q2,q3,x,y,z,x1,y1,z1\n0,0,0,1,2,3,4,5,6\n", "one or the other"),
        ("q1;q2;q3;x;y;z\n0;0;0;1;2;3\n", "comma-separated"),
        ("q1,q2,q3,x1,y1,z1,x2,y2,z2,roll,pitch,yaw\n0,0,0,1,2,3,4,5,6,0,0,0\n", "one marker"),
    ],
)
def test_bad_layouts_are_refused_on_the_header_line(
    text: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bad.csv"
    path.write_text("# comment\n" + text)
    with pytest.raises(robokin.MeasurementError, match=message) as info:
        read_measurements(path, robokin.load_table("anthropomorphic"))
    assert info.value.line == 2
    out = tmp_path / "out"
    status = main(["calibrate", "anthropomorphic", str(path), "--out-dir", str(out)])
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1, err
    assert err.startswith(f"robokin: error: {path}:2: ") and message in err, err
    assert not out.exists()


def test_joint_values_outside_the_limits_are_warned_about(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = robokin.load_table("anthropomorphic")
    m = simulate(table, 40, 0.001, seed=1)
    path = tmp_path / "deg.csv"
    path.write_text(measurements_csv(m, table, angles="deg"))  # degrees, read as radians
    status = main(["calibrate", "anthropomorphic", str(path), "--out-dir", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert status in (0, 2)
    assert "outside the limits" in err and "--angles" in err, err


def test_simulate_and_calibrate_options_from_the_command_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    csv, truth = tmp_path / "t.csv", tmp_path / "truth.toml"
    status = main(["simulate", "ur5", "-n", "60", "--noise", "0.05", "--units", "mm",
                   "--angles", "deg", "--world", "1000,0,200,0,0,30", "--marker", "30,-20,80",
                   "--perturb", "dh=0.5,0.03", "--truth", str(truth), "--seed", "4",
                   "-o", str(csv)])  # fmt: skip
    assert status == 0, capsys.readouterr().err
    true_table = robokin.load_table(truth)
    m = read_measurements(csv, UR5, units="mm", angles="deg")
    W = _world((1.0, 0.0, 0.2), (0.0, 0.0, 30.0))
    predicted, _ = _predict(true_table, W, _marker_matrix(MARKER[0]), m.q)
    assert 0 < np.abs(predicted - m.points[:, 0]).max() < 0.5e-3  # noise of 0.05 mm only
    assert np.abs(true_table.rows()[1].a - UR5.rows()[1].a) > 1e-6  # perturbed
    out = tmp_path / "out"
    status = main(["calibrate", "ur5", str(csv), "--params", "dh", "--params", "world,marker",
                   "--units", "mm", "--angles", "deg", "--validate", str(csv),
                   "--out-dir", str(out)])  # fmt: skip
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert "parallel axes" in captured.err  # the dh group on the UR5's parallel joints
    report = json.loads((out / "calibration.json").read_text())
    assert report["rmse_validate"]["after"] < report["rmse_validate"]["before"]
    assert "world.yaw" in report["params"] and "marker.x" in report["params"]
    with pytest.raises(CalibrationError, match="orientation"):
        calibrate(UR5, m, ["marker.roll"])


def test_registration_recovers_the_instrument_frame_and_the_marker() -> None:
    from robokin.calibration.registration import register

    W = _world((1.5, -0.3, 0.2), (20.0, -40.0, 135.0))
    Q = _fresh(15, 40)
    tool = robokin.fk_batch(UR5, Q)
    measured = (W @ tool @ _marker_matrix(MARKER[0]))[:, None, :3, 3]
    found = register(tool, measured, np.zeros((1, 3)), fit_world=True, fit_markers=True)
    np.testing.assert_allclose(found.world, W, atol=1e-9)
    np.testing.assert_allclose(found.markers, MARKER, atol=1e-9)
    assert found.rms < 1e-9


def test_select_keeps_a_base_set_and_names_the_absorbers() -> None:
    from robokin.calibration.identifiability import select

    rng = np.random.default_rng(16)
    a, b, c = rng.normal(size=(3, 50))
    J = np.column_stack([a, b, 2 * a - 3 * b, 1e-14 * c, c])
    chosen = select(J, ["a", "b", "a_b", "dead", "c"], [0, 1, 2, 3, 4])
    assert chosen.kept == (0, 1, 4)
    dropped = {d.name: d.absorbed_by for _, d in chosen.dropped}
    assert dropped == {"a_b": ("b", "a"), "dead": ()}
    # visited in another order, the dependent column is kept and another dropped
    chosen = select(J, ["a", "b", "a_b", "dead", "c"], [2, 1, 0, 3, 4])
    assert chosen.kept == (2, 1, 4) and [k for k, _ in chosen.dropped] == [0, 3]


@pytest.mark.parametrize(
    ("arm", "names"),
    [
        ("anthropomorphic", ["l1", "l2", "l3", "base.z", "tool.x"]),
        ("prp", ["parameters", "joint2.alpha", "tool.y"]),
        ("ur5", ["dh"]),
    ],
)
def test_dh_kernels_and_the_step_chain_give_the_same_residuals(arm: str, names: list) -> None:
    from robokin.calibration.parameters import expand
    from robokin.calibration.residuals import Residuals, fit_data

    table = robokin.load_table(arm)
    if arm == "anthropomorphic":  # a base and a tool with rotations, the tool translated
        text = robokin.model.tables.dump_table(table) + (
            "\n[base]\nxyz = [0.1, 0.2, 0.3]\nrpy = [0.1, 0.2, 0.3]\n"
            "[tool]\nxyz = [0.05, 0.0, 0.1]\nrpy = [0.0, 0.4, 0.0]\n"
        )
        table = robokin.parse_table(text)
    m = simulate(table, 30, 0.001, seed=2)
    kinds, _ = expand(names, table)
    model = ParameterModel(table, kinds)
    data = fit_data(m)
    v = model.start() + np.random.default_rng(3).normal(0.0, 0.01, len(kinds))
    fast, general = Residuals(model, data, 1.0, 1.0), Residuals(model, data, 1.0, 1.0, general=True)
    assert fast._dh(v) is not None  # the kernels do take this case
    r1, J1 = fast.both(v)
    r2, J2 = general.both(v)
    np.testing.assert_allclose(r1, r2, atol=1e-12)
    np.testing.assert_allclose(J1, J2, atol=1e-11)
    np.testing.assert_allclose(fast.raw(v)[0], general.raw(v)[0], atol=1e-12)


def test_given_sigmas_fix_the_weights_and_are_reported(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    W = _world((0.8, -0.6, 0.1), (0.0, 10.0, -45.0))
    m = simulate(_truth(9), 80, 0.00005, seed=14, world=W, markers=MARKER, orientation=True,
                 noise_rot=0.0001)  # fmt: skip
    path = tmp_path / "pose.csv"
    path.write_text(measurements_csv(m, UR5, units="mm", angles="deg"))
    out = tmp_path / "out"
    status = main(["calibrate", "ur5", str(path), "--params", "dh,world,marker", "--units", "mm",
                   "--angles", "deg", "--sigma", "pos=0.05,rot=0.0057", "--json",
                   "--out-dir", str(out)])  # fmt: skip
    captured = capsys.readouterr()
    assert status == 0, captured.err
    report = json.loads(captured.out)
    # the weights are the given σ (0.05 mm, 0.0057° = 0.1 mrad), in metres and radians
    assert report["sigma"]["pos"] == pytest.approx(5e-5)
    assert report["sigma"]["rot"] == pytest.approx(np.radians(0.0057))
    assert report["rms_rot"]["after"] < report["rms_rot"]["before"]
    for bad in ("pos=-1", "rot=0", "size=1"):
        argv = ["calibrate", "ur5", str(path), "--params", "dh,world,marker", "--units", "mm",
                "--angles", "deg", "--sigma", bad, "--out-dir", str(tmp_path / "x")]  # fmt: skip
        status = main(argv)
        err = capsys.readouterr().err
        assert status == 2 and err.count("\n") == 1 and "--sigma" in err, err
    assert not (tmp_path / "x").exists()
