"""Groups never fail, identifiability follows the noise, the set-up stays plausible.

A URDF that writes π/2 as 1.571 makes parameters redundant up to 2e-4 rad: judged against
rounding they pass, and the fit wanders tens of metres along the direction the poses cannot
see.  Judged against the noise they are dropped.  A marker on a tool whose orientation barely
changes cannot be told from the world frame: it is held at tool0's origin, with a warning.
"""

from __future__ import annotations

import json
import re
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pybullet_data
import pytest

import robokin
from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.parameters import AXES, expand
from robokin.calibration.pipeline import calibrate
from robokin.calibration.settle import implausible, rank_deficient
from robokin.calibration.simulation import perturb_placement, simulate
from robokin.cli import main
from robokin.errors import IdentifiabilityError
from robokin.io.measurements import measurements_csv
from robokin.model.spatial import rpy_to_matrix, transform
from robokin.urdf.arm import corrected_urdf, load_urdf_arm

ROBOTS = "cmeel.prefix/share/example-robot-data/robots"
UR5_URDF = Path(str(metadata.distribution("example-robot-data").locate_file(ROBOTS)))
UR5_URDF = UR5_URDF / "ur_description/urdf/ur5_robot.urdf"
WORLD = transform(rpy_to_matrix(np.radians([0.0, 0.0, 30.0])), [1.0, 0.2, 0.3])
MARKER = np.array([[0.03, -0.02, 0.08]])
NOISE = 0.0015  # [m] per coordinate


def _joint_origins(urdf: Path, Q: np.ndarray) -> np.ndarray:
    """``(N, joints, 3)``: every moving joint's frame origin in the URDF's root, by Pinocchio."""
    model = pin.buildModelFromUrdf(str(urdf))
    data = model.createData()
    out = []
    for q in Q:
        pin.forwardKinematics(model, data, q)
        out.append([data.oMi[j].translation.copy() for j in range(1, model.njoints)])
    return np.array(out)


def _in(world: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ world[:3, :3].T + world[:3, 3]


@pytest.mark.parametrize("seed", [0, 2])
def test_a_urdf_with_pi_over_2_written_1_571_calibrates_with_groups(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], seed: int
) -> None:
    rounded = tmp_path / "ur5_robot.urdf"
    rounded.write_text(
        UR5_URDF.read_text().replace("1.57079632679", "1.571").replace("3.14159265359", "3.142")
    )
    nominal = load_urdf_arm(rounded)
    truth = perturb_placement(load_urdf_arm(UR5_URDF), 0.001, 0.001, seed=seed)  # exact π/2
    m = simulate(truth, 40, NOISE, seed=seed + 100, world=WORLD, markers=MARKER)
    check = simulate(truth, 200, 0.0, seed=seed + 200, world=WORLD, markers=MARKER)
    for name, samples in (("tracker.csv", m), ("check.csv", check)):
        (tmp_path / name).write_text(measurements_csv(samples, nominal))
    out = tmp_path / "out"
    status = main(["calibrate", str(rounded), str(tmp_path / "tracker.csv"), "--params",
                   "placement,world,marker", "--validate", str(tmp_path / "check.csv"),
                   "--out-dir", str(out)])  # fmt: skip
    captured = capsys.readouterr()
    assert status == 0, captured.err
    # the redundancy the rounding hides is named, with what absorbs it
    assert "not fitted: shoulder_lift_joint.x: absorbed by world.z" in captured.out
    assert "(to within the measurements' noise)" in captured.out
    report = json.loads((out / "calibration.json").read_text())
    (lift,) = [d for d in report["dropped"] if d["name"] == "shoulder_lift_joint.x"]
    assert "world.z" in lift["absorbed_by"]
    # the written file's link frames, in the instrument frame, are where the true arm's are
    # (on main the fit moved world.z and shoulder_lift_joint.x together, by 66 m and 320 m)
    Q = check.q[:20]
    truth_urdf = tmp_path / "truth.urdf"
    truth_urdf.write_text(corrected_urdf(truth))
    world = np.array(report["frames"]["world"]["matrix"])
    fitted = _in(world, _joint_origins(out / "ur5_robot_calibrated.urdf", Q))
    true = _in(WORLD, _joint_origins(truth_urdf, Q))
    assert np.abs(fitted - true).max() < 0.02  # [m]: centimetres, not metres
    # and the held-out points are predicted to better than one noisy measurement
    assert report["rmse_validate"]["after"] < np.sqrt(3) * NOISE


def test_a_kuka_iiwa_with_rpy_rounded_to_3_decimals_calibrates_with_groups(
    tmp_path: Path,
) -> None:
    # main stopped on every seed: "at the solution, lbr_iiwa_joint_4.x, … cannot be told
    # apart from these poses … (fix parameters with fix=…)", though only groups were given
    exact = Path(pybullet_data.getDataPath()) / "kuka_iiwa/model.urdf"
    text = re.sub(
        r'rpy="([^"]*)"',
        lambda m: 'rpy="' + " ".join(f"{float(x):.3f}" for x in m[1].split()) + '"',
        exact.read_text(),
    )
    assert 'rpy="1.571 0.000 3.142"' in text  # π/2 and π, as a hand-written file has them
    (tmp_path / "iiwa.urdf").write_text(text)
    nominal = load_urdf_arm(tmp_path / "iiwa.urdf")
    truth = perturb_placement(load_urdf_arm(exact), 0.001, 0.001, seed=0)
    m = simulate(truth, 30, 0.002, seed=100, world=WORLD, markers=MARKER)
    check = simulate(truth, 200, 0.0, seed=200, world=WORLD, markers=MARKER)
    result = calibrate(nominal, m, ["placement", "world", "marker"], validate=check)
    assert result.rmse_validate is not None
    before, after = result.rmse_validate
    assert after < 0.7 * before and after < np.sqrt(3) * 0.002
    noisy = [d.name for d in result.dropped if "noise" in d.sentence()]
    assert "lbr_iiwa_joint_2.pitch" in noisy, noisy
    np.testing.assert_allclose(result.frames["world"][:3, 3], WORLD[:3, 3], atol=0.01)


def _one_tool_orientation(seed: int, n: int = 40) -> np.ndarray:
    """UR5 poses that keep the tool's orientation (q2 + q3 + q4 fixed, q1, q5, q6 fixed), to
    within a controller's 0.1 mrad."""
    rng = np.random.default_rng(seed)
    Q = np.tile([0.3, 0.0, 0.0, 0.0, 0.7, 0.2], (n, 1))
    Q[:, 1] = rng.uniform(-2.0, -1.0, n)
    Q[:, 2] = rng.uniform(0.5, 1.5, n)
    Q[:, 3] = -Q[:, 1] - Q[:, 2] - np.pi / 2
    return Q + rng.normal(0.0, 1e-4, Q.shape)


def test_a_marker_the_poses_cannot_separate_from_the_world_is_held_with_a_warning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ur5 = robokin.load_table("ur5")
    marker = np.array([[0.02, -0.01, 0.05]])
    m = simulate(ur5, 0, 0.001, seed=1, world=WORLD, markers=marker, poses=_one_tool_orientation(1))
    check = simulate(ur5, 200, 0.0, seed=2, world=WORLD, markers=marker)
    for name, samples in (("tracker.csv", m), ("check.csv", check)):
        (tmp_path / name).write_text(measurements_csv(samples, ur5))
    out = tmp_path / "out"
    status = main(["calibrate", "ur5", str(tmp_path / "tracker.csv"), "--params", "world,marker",
                   "--validate", str(tmp_path / "check.csv"), "--out-dir", str(out)])  # fmt: skip
    captured = capsys.readouterr()
    assert status == 0, captured.err
    warnings = [line for line in captured.err.splitlines() if "cannot separate" in line]
    assert warnings == [
        "robokin: warning: marker: these poses cannot separate it from the world frame (the"
        " tool's orientation barely changes between them): marker.x, marker.y and marker.z"
        " held at tool0's origin"
    ]
    report = json.loads((out / "calibration.json").read_text())
    # on main the marker landed 1.7 m from tool0 and the check points 2.5 m off
    assert np.linalg.norm(report["frames"]["marker"]["xyz"]) == 0.0
    assert report["rmse_validate"]["after"] < 0.12  # the marker's own 5.5 cm, turned
    assert {d["name"] for d in report["dropped"]} == {"marker.x", "marker.y", "marker.z"}


def test_a_marker_farther_than_the_reach_is_held_at_tool0_with_a_warning(
    caplog: pytest.LogCaptureFixture,
) -> None:
    # a "marker" 2 m from tool0 on an arm that reaches 1 m is a set-up error, not a marker
    ur5 = robokin.load_table("ur5")
    m = simulate(ur5, 40, 0.001, seed=3, world=WORLD, markers=np.array([[0.0, 0.0, 2.0]]))
    with caplog.at_level("WARNING", logger="robokin"):
        result = calibrate(ur5, m, ["world", "marker"])
    (line,) = [r.getMessage() for r in caplog.records if "held" in r.getMessage()]
    assert line.startswith("marker: held at tool0's origin: the fit put it 2 m from tool0,")
    assert line.endswith("farther than the arm's reach (0.959 m)")  # the UR5's, over the poses
    np.testing.assert_array_equal(result.frames["marker"][:3, 3], 0.0)
    assert [p.name for p in result.params] == [f"world.{a}" for a in AXES]
    # with the marker where a marker can be, nothing is held
    near = simulate(ur5, 40, 0.001, seed=3, world=WORLD, markers=MARKER)
    assert calibrate(ur5, near, ["world", "marker"]).dropped == ()


def test_a_world_frame_the_fit_moved_out_of_reach_is_held_at_its_start(
    caplog: pytest.LogCaptureFixture,
) -> None:
    ur5 = robokin.load_table("ur5")
    kinds, _ = expand(["world", "joint2.a"], ur5)
    model = ParameterModel(ur5, kinds)
    model.set_frame("world", WORLD)
    v0 = model.start()
    near, far = v0.copy(), v0.copy()
    near[:3] += [0.5, 0.0, 0.0]  # [m]: within the reach of 1 m
    far[:3] += [0.0, 3.0, 4.0]
    assert implausible(model, near, v0, 1.0) == {}
    with caplog.at_level("WARNING", logger="robokin"):
        held = implausible(model, far, v0, 1.0)
    assert sorted(held) == [0, 1, 2, 3, 4, 5]  # every world member, not joint2.a
    assert held[2].sentence() == "world.z: held at its start: the fit moved it 5 m"
    assert caplog.messages == [
        "world: held at its start: the fit moved it 5 m, farther than the arm's reach (1 m)"
    ]


def _tilted_ur5() -> robokin.Table:
    """The UR5 drawn with joint 2 turned by 0.02 rad about its x axis: at that start joints
    2 and 3 are not parallel, so their d are told apart; the measured arm has them parallel,
    and at the solution joint2.d and joint3.d are one."""
    return robokin.load_table("ur5").with_joint_field(1, "alpha", 0.02)


def test_groups_do_not_raise_where_the_solution_is_degenerate() -> None:
    # main stopped here: "at the solution, joint2.d and joint3.d cannot be told apart from
    # these poses: only joint2.d + joint3.d is identifiable (fix parameters with fix=…)"
    m = simulate(robokin.load_table("ur5"), 60, 0.0, seed=1)
    result = calibrate(_tilted_ur5(), m, ["dh"])
    assert "joint3.d: absorbed by joint2.d" in [d.sentence() for d in result.dropped]
    assert np.sqrt(result.mse_after) < 1e-9
    assert result.identifiability.rank == len(result.params)
    # and with noise the same member goes, named with what absorbs it
    noisy = calibrate(_tilted_ur5(), simulate(robokin.load_table("ur5"), 60, 1e-4, seed=1), ["dh"])
    assert "joint3.d" in [d.name for d in noisy.dropped]
    assert np.sqrt(noisy.mse_after) < 2e-4


def test_single_names_still_raise_where_groups_drop() -> None:
    m = simulate(robokin.load_table("ur5"), 60, 0.0, seed=1)
    with pytest.raises(
        IdentifiabilityError, match=r"cannot resolve joint3\.d \(joint3\.d: absorbed"
    ):
        calibrate(_tilted_ur5(), m, ["joint2.alpha", "joint2.d", "joint3.d"])
    result = calibrate(_tilted_ur5(), m, ["joint2.alpha", "joint2.d", "joint3.d"], reduce=True)
    assert [d.name for d in result.dropped] == ["joint3.d"]


def test_a_single_name_the_noise_hides_stops_the_command_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = robokin.load_table("anthropomorphic")
    rng = np.random.default_rng(3)
    Q = rng.uniform(-np.pi, np.pi, size=(200, 3))
    Q[:, 2] = rng.uniform(-1e-5, 1e-5, size=200)  # q3 barely moves: l2 ~ l3 to 1e-5
    m = simulate(table, 0, 0.001, seed=4, poses=Q)
    (tmp_path / "m.csv").write_text(measurements_csv(m, table))
    out = tmp_path / "out"
    status = main(["calibrate", "anthropomorphic", str(tmp_path / "m.csv"), "--out-dir", str(out)])
    captured = capsys.readouterr()
    assert status == 2 and captured.out == "" and not out.exists()
    assert captured.err == (
        "robokin: error: these measurements cannot resolve l3 (l3: absorbed by l2 (to within"
        " the measurements' noise); fix parameters at their nominal values with --fix, or let"
        " --reduce drop them)\n"
    )
    status = main(["calibrate", "anthropomorphic", str(tmp_path / "m.csv"), "--reduce",
                   "--out-dir", str(out)])  # fmt: skip
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert "not fitted: l3: absorbed by l2 (to within the measurements' noise)" in captured.out


@pytest.mark.parametrize("orientation", [False, True], ids=["positions", "orientations"])
def test_what_the_start_shows_unresolvable_is_dropped_before_the_first_fit(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, orientation: bool
) -> None:
    # otherwise the first fit slides along the hidden direction for hundreds of evaluations
    # (276 here, 6.5 s) before the judgement at its solution drops it
    import robokin.calibration.settle as settle

    rounded = tmp_path / "ur5_robot.urdf"
    rounded.write_text(UR5_URDF.read_text().replace("1.57079632679", "1.571"))
    truth = perturb_placement(load_urdf_arm(UR5_URDF), 0.001, 0.001, seed=2)
    m = simulate(truth, 30, 0.002, seed=102, world=WORLD, markers=MARKER,
                 orientation=orientation, noise_rot=0.002)  # fmt: skip
    fits: list[int] = []
    fit = settle.fit

    def counted(*args: Any, **kwargs: Any) -> Any:
        out = fit(*args, **kwargs)
        fits.append(len(out.residuals.evaluations))
        return out

    monkeypatch.setattr(settle, "fit", counted)
    result = calibrate(load_urdf_arm(rounded), m, ["placement", "world", "marker"])
    assert "shoulder_lift_joint.x" in [d.name for d in result.dropped]
    assert len(fits) == 1 and fits[0] < 40, fits


def test_a_rank_deficiency_at_the_solution_drops_the_last_group_member_only() -> None:
    # the safety net behind the judgement: what the statistics would call unidentifiable at
    # the solution loses its last member in chain order that came from a group
    ur5 = robokin.load_table("ur5")
    kinds, grouped = expand(["joint2.a", "joint2.d", "joint3.d", "joint4.d"], ur5)
    model = ParameterModel(ur5, kinds)
    u = np.linalg.qr(np.random.default_rng(5).normal(size=(12, 4)))[0]
    J = np.column_stack([u[:, 0], u[:, 1], u[:, 2], u[:, 1] - u[:, 2] + 1e-12 * u[:, 3]])
    order = [0, 1, 2, 3]
    # as single names, none is dropped (the statistics then refuse them)
    assert rank_deficient(model, frozenset(grouped), J, order) == {}
    as_group = frozenset(model.kinds[1:])  # joint2.d, joint3.d and joint4.d from a group
    ((k, d),) = rank_deficient(model, as_group, J, order).items()
    assert k == 3 and d.sentence() == "joint4.d: absorbed by joint2.d and joint3.d"
    only_two = frozenset(model.kinds[1:3])  # joint4.d given singly: joint3.d goes
    assert list(rank_deficient(model, only_two, J, order)) == [2]
