"""``params="auto"``: the model chosen by cross-validation over whole poses
(robokin/calibration/selection.py).

The hard test is realism: tens of poses, millimetres of noise and errors no candidate can
describe (joint compliance under gravity, wrist backlash) on a UR-like URDF whose true
placements are off by 0.2–1.5 mm / mrad: the chosen model's error at fresh poses of the same
simulated arm is judged against every fixed choice.
"""

from __future__ import annotations

import dataclasses
import json
import math
from importlib import metadata
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import robokin
from robokin.calibration.pipeline import calibrate
from robokin.calibration.selection import MAX_SAMPLES, _subsample_and_folds
from robokin.calibration.simulation import perturb_placement, simulate
from robokin.cli import main
from robokin.io.measurements import Measurements, measurements_csv
from robokin.model.spatial import rpy_to_matrix, transform
from robokin.urdf.arm import UrdfArm, load_urdf_arm

ROBOTS = "cmeel.prefix/share/example-robot-data/robots"
UR5_URDF = Path(str(metadata.distribution("example-robot-data").locate_file(ROBOTS)))
UR5_URDF = UR5_URDF / "ur_description/urdf/ur5_robot.urdf"
ARM = load_urdf_arm(UR5_URDF)
WORLD = transform(rpy_to_matrix([0.0, 0.0, 0.5]), [1.0, 0.2, 0.3])
MARKER = np.array([0.03, -0.02, 0.08])
FIXED = {
    "world,marker": (["world", "marker"], None),
    "+offsets": (["offsets", "world", "marker"], None),
    "+offsets, prior": (["offsets", "world", "marker"], {}),
    "+placement": (["placement", "world", "marker"], None),
    "+placement, prior": (["placement", "world", "marker"], {}),
}
COMPLIANCE = 5e-5  # [rad / N m]: about 1 mrad at the shoulder under the arm's own weight
BACKLASH = 5e-4  # [rad] of each wrist joint, the sign of its last motion


def _gravity(Q: np.ndarray) -> np.ndarray:
    """The joint torques [N m] that hold the nominal arm against gravity (Pinocchio)."""
    model = pin.buildModelFromUrdf(str(UR5_URDF))
    data = model.createData()
    return np.array([pin.computeGeneralizedGravity(model, data, q) for q in Q])


def _actual(Q: np.ndarray) -> np.ndarray:
    """Where the joints really are when commanded to ``Q`` (in the order measured): bent by
    gravity and, at the wrist, by backlash in the direction they last moved."""
    turned = np.sign(np.diff(Q[:, 3:], axis=0, prepend=Q[:1, 3:]))
    return Q + COMPLIANCE * _gravity(Q) + np.pad(BACKLASH * turned, ((0, 0), (3, 0)))


def _measure(truth: UrdfArm, Q: np.ndarray, noise: float, seed: int) -> Measurements:
    m = simulate(truth, len(Q), noise, seed=seed, world=WORLD, markers=MARKER[None],
                 poses=_actual(Q))  # fmt: skip
    return dataclasses.replace(m, q=Q)  # the file records the commanded joints


def _error(result: robokin.CalibrationResult, truth: UrdfArm, Q: np.ndarray) -> float:
    """The RMS 3-D error [m] of the calibrated model at fresh poses of the true arm."""
    true = (WORLD @ truth.tip_poses(_actual(Q)) @ transform(None, MARKER))[:, :3, 3]
    W, M = result.frames["world"], result.frames["marker"]
    assert isinstance(result.table, UrdfArm)
    predicted = (W @ result.table.tip_poses(Q) @ M)[:, :3, 3]
    return float(np.sqrt(np.mean(np.sum((predicted - true) ** 2, axis=1))))


def _chosen(result: robokin.CalibrationResult) -> str:
    assert result.selection is not None
    return result.selection.candidates[result.selection.chosen].label


@pytest.mark.slow
def test_small_data_realism_auto_is_never_worse_than_nominal_and_best_on_average() -> None:
    lower, upper = ARM.limits()
    errors: dict[str, list[float]] = {label: [] for label in [*FIXED, "auto"]}
    for seed in range(24):
        rng = np.random.default_rng(seed)
        n = (20, 30, 40)[seed % 3]
        noise = (1e-3, 2e-3, 3e-3)[seed // 3 % 3]
        size = (0.2e-3, 0.5e-3, 1e-3, 1.5e-3)[seed % 4]
        truth = perturb_placement(ARM, size, size, seed=[seed, 7])
        m = _measure(truth, rng.uniform(lower, upper, (n, 6)), noise, seed)
        fresh = rng.uniform(lower, upper, (500, 6))
        for label, (params, prior) in FIXED.items():
            errors[label].append(_error(calibrate(ARM, m, params, prior=prior), truth, fresh))
        errors["auto"].append(_error(calibrate(ARM, m), truth, fresh))
        assert errors["auto"][-1] <= 1.1 * errors["world,marker"][-1], (seed, errors)
    mean = {label: float(np.mean(e)) for label, e in errors.items()}
    assert all(mean["auto"] < mean[label] for label in FIXED), mean


def test_clean_data_chooses_the_full_model_and_its_accuracy() -> None:
    truth = perturb_placement(ARM, 1e-3, 1e-3, seed=5)
    lower, upper = ARM.limits()
    rng = np.random.default_rng(11)
    m = simulate(truth, 120, 5e-5, seed=6, world=WORLD, markers=MARKER[None])
    result = calibrate(ARM, m)
    assert _chosen(result).startswith("+placement"), result.selection
    Q = rng.uniform(lower, upper, (2000, 6))
    true = (WORLD @ truth.tip_poses(Q) @ transform(None, MARKER))[:, :3, 3]
    assert isinstance(result.table, UrdfArm)
    predicted = result.frames["world"] @ result.table.tip_poses(Q) @ result.frames["marker"]
    rms = float(np.sqrt(np.mean(np.sum((predicted[:, :3, 3] - true) ** 2, axis=1))))
    assert rms < 0.035e-3, rms  # what tests/test_real_arm.py demands of a tracker calibration


def _repeated(poses: int, repeats: int) -> Measurements:
    """``repeats`` rows of each of ``poses`` poses, interleaved."""
    truth = perturb_placement(ARM, 1e-3, 1e-3, seed=2)
    Q = np.random.default_rng(3).uniform(*ARM.limits(), (poses, 6))
    order = np.tile(np.arange(poses), repeats)
    return simulate(truth, len(order), 2e-4, seed=4, world=WORLD, markers=MARKER[None],
                    poses=Q[order])  # fmt: skip


def test_folds_are_whole_poses_dealt_by_the_seed() -> None:
    m = _repeated(23, 3)
    _, folds = _subsample_and_folds(m, seed=0)
    poses = m.pose_ids()
    assert folds.max() + 1 == 10
    for pose in range(23):
        assert len(set(folds[poses == pose])) == 1  # a pose's repeats in one fold
    sizes = np.bincount(folds[np.unique(poses, return_index=True)[1]])
    assert sizes.min() >= 2 and sizes.max() <= 3  # 23 poses dealt evenly over 10 folds
    assert np.array_equal(_subsample_and_folds(m, seed=0)[1], folds)
    assert not np.array_equal(_subsample_and_folds(m, seed=1)[1], folds)
    _, few = _subsample_and_folds(_repeated(4, 2), seed=0)
    assert few.max() + 1 == 4  # K = min(10, poses)


def test_large_sets_are_chosen_on_a_subsample_of_whole_poses() -> None:
    m = _repeated(2000, 2)  # 4000 rows, more than the selection takes
    sub, folds = _subsample_and_folds(m, seed=0)
    assert 2500 < sub.n_samples <= 3000 and sub.n_samples % 2 == 0
    assert sub.n_poses == sub.n_samples // 2  # both repeats of every pose taken
    assert folds.max() + 1 == 5


def test_large_sets_choose_on_the_subsample_alone_and_refit_on_every_sample() -> None:
    truth = perturb_placement(ARM, 1e-3, 1e-3, seed=8)
    m = simulate(truth, 3600, 2e-4, seed=5, world=WORLD, markers=MARKER[None])
    result = calibrate(ARM, m, seed=4)
    sub, folds = _subsample_and_folds(m, seed=4)
    assert sub.n_samples <= MAX_SAMPLES < m.n_samples
    selection = result.selection
    assert selection is not None and selection.n_samples == sub.n_samples
    assert selection.folds == folds.max() + 1 == 5
    by_label = {c.label: c for c in selection.candidates}
    for label in ("world,marker", "+placement"):  # each candidate fitted on the draw alone
        params, prior = FIXED[label]
        on_draw = math.sqrt(calibrate(ARM, sub, params, prior=prior).mse_after)
        on_all = math.sqrt(calibrate(ARM, m, params, prior=prior).mse_after)
        assert by_label[label].fit_rms == pytest.approx(on_draw, rel=1e-9)
        assert by_label[label].fit_rms != pytest.approx(on_all, rel=1e-6)
    # the winner refitted on every sample: the calibration that names it
    params, prior = FIXED[_chosen(result)]
    named = calibrate(ARM, m, params, prior=prior)
    assert result.n_fit == named.n_fit == m.n_samples
    assert [p.name for p in result.params] == [p.name for p in named.params]
    ours, theirs = (np.array([p.estimate for p in r.params]) for r in (result, named))
    assert np.allclose(ours, theirs, rtol=0, atol=1e-9)
    assert result.mse_after == pytest.approx(named.mse_after, rel=1e-9)


def test_cross_validated_rms_is_that_of_fold_fits_run_to_convergence() -> None:
    truth = perturb_placement(ARM, 1e-3, 1e-3, seed=8)
    m = _measure(truth, np.random.default_rng(9).uniform(*ARM.limits(), (30, 6)), 1e-3, 9)
    result = calibrate(ARM, m, seed=3)
    assert result.selection is not None and result.selection.folds == 10
    _, folds = _subsample_and_folds(m, seed=3)
    by_label = {c.label: c for c in result.selection.candidates}
    for label in ("world,marker", "+offsets", "+placement"):
        params, _ = FIXED[label]
        squared = []
        for k in range(10):
            fit = calibrate(ARM, m.take(np.flatnonzero(folds != k)), params)
            left = m.take(np.flatnonzero(folds == k))
            W, M = fit.frames["world"], fit.frames["marker"]
            assert isinstance(fit.table, UrdfArm)
            p = (W @ fit.table.tip_poses(left.q) @ M)[:, :3, 3]
            squared.extend(np.sum((p - left.points[:, 0]) ** 2, axis=1))
        assert by_label[label].cv_rms == pytest.approx(math.sqrt(np.mean(squared)), rel=0.01)
        full = calibrate(ARM, m, params)
        assert by_label[label].fit_rms == pytest.approx(math.sqrt(full.mse_after), rel=1e-9)
        assert by_label[label].n_params == len(full.params)


def test_a_candidate_that_cannot_be_fitted_is_noted_and_not_chosen() -> None:
    m = _repeated(5, 1)  # 15 coordinates: too few for 27 placement parameters
    result = calibrate(ARM, m)
    assert result.selection is not None
    placement = [c for c in result.selection.candidates if c.label.startswith("+placement")]
    assert placement and all(math.isnan(c.cv_rms) and c.note for c in placement)
    assert "too few" in placement[0].note
    assert not _chosen(result).startswith("+placement")
    assert result.to_dict()["selection"]["candidates"][3]["cv_rms"] is None


def test_the_holdout_stays_outside_the_selection() -> None:
    truth = perturb_placement(ARM, 1e-3, 1e-3, seed=8)
    m = simulate(truth, 40, 2e-4, seed=1, world=WORLD, markers=MARKER[None])
    result = calibrate(ARM, m, holdout=0.25, seed=2)
    assert result.selection is not None
    assert result.selection.n_samples == result.n_fit == 30
    same = calibrate(ARM, m, holdout=0.25, seed=2)
    assert same.selection == result.selection  # deterministic


def test_named_parameters_keep_their_default(tmp_path: Path) -> None:
    m = robokin.read_measurements("data/measurements.csv", robokin.load_table("anthropomorphic"))
    result = calibrate(robokin.load_table("anthropomorphic"), m.take(np.arange(100)))
    assert result.selection is None and [p.name for p in result.params] == ["l1", "l2", "l3"]


def test_auto_from_the_command_line_prints_and_keeps_its_table(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    truth = perturb_placement(ARM, 1e-3, 1e-3, seed=5)
    m = simulate(truth, 30, 1e-3, seed=6, world=WORLD, markers=MARKER[None])
    csv = tmp_path / "poses.csv"
    csv.write_text(measurements_csv(m, ARM, units="mm"))
    out = tmp_path / "out"
    status = main(["calibrate", str(UR5_URDF), str(csv), "--units", "mm", "--out-dir", str(out)])
    printed = capsys.readouterr().out
    assert status == 0
    report = json.loads((out / "calibration.json").read_text())
    selection = report["selection"]
    labels = [c["label"] for c in selection["candidates"]]
    assert labels == list(FIXED)
    assert selection["folds"] == 10 and selection["seed"] == 0 and selection["n_samples"] == 30
    assert selection["chosen"] in labels
    best = min(selection["candidates"], key=lambda c: c["cv_rms"])
    chosen = selection["candidates"][labels.index(selection["chosen"])]
    assert chosen is best or "within one standard error" in chosen["note"]
    assert len(report["params"]) == chosen["n_params"]
    lines = printed.splitlines()
    assert lines[0].startswith("params auto: 10-fold cross-validation over whole poses")
    table = lines[2 : 2 + len(labels)]
    assert [line[2:].split("  ")[0] for line in table] == labels
    assert [line[0] for line in table].count("*") == 1
    assert table[labels.index(selection["chosen"])].startswith("* ")
    for line, c in zip(table, selection["candidates"], strict=True):
        assert f"{c['cv_rms'] * 1e3:.3g} mm" in line and f"{c['fit_rms'] * 1e3:.3g} mm" in line


def test_auto_for_a_table_tries_the_dh_group(tmp_path: Path) -> None:
    ur5 = robokin.load_table("ur5")
    truth = robokin.calibration.simulation.perturb(ur5, 5e-4, 5e-4, seed=2)
    m = simulate(truth, 40, 1e-4, seed=3, world=WORLD, markers=MARKER[None])
    result = calibrate(ur5, m)
    assert result.selection is not None
    labels = [c.label for c in result.selection.candidates]
    assert labels == ["world,marker", "+offsets", "+offsets, prior", "+dh", "+dh, prior"]
    assert _chosen(result).startswith("+dh")  # 0.5 mm off, 0.1 mm noise: the full model


def test_a_robust_loss_leaves_out_the_prior_and_every_outlier() -> None:
    truth = perturb_placement(ARM, 1e-3, 1e-3, seed=1)
    m = simulate(truth, 30, 1e-3, seed=2, world=WORLD, markers=MARKER[None], outliers=0.1)
    result = calibrate(ARM, m, loss="huber")
    assert result.selection is not None
    for c in result.selection.candidates:
        assert c.prior == math.isnan(c.cv_rms), c
        if c.prior:
            assert "least-squares loss" in c.note
    # the outliers (0.1–0.3 m off) are left out of every candidate's score
    assert all(c.cv_rms < 0.02 for c in result.selection.candidates if not c.prior)
    assert len(result.outliers) >= 2


def test_auto_goes_alone() -> None:
    m = _repeated(10, 1)
    with pytest.raises(robokin.RobokinError, match="chooses the whole model") as info:
        calibrate(ARM, m, ["auto", "world"])
    assert info.value.arguments == ("params",)
    assert calibrate(ARM, m, "auto").selection == calibrate(ARM, m).selection


def test_the_candidates_take_the_prior_given() -> None:
    truth = perturb_placement(ARM, 1e-3, 1e-3, seed=5)
    m = simulate(truth, 30, 1e-3, seed=6, world=WORLD, markers=MARKER[None])
    result = calibrate(ARM, m, prior={"length": 2e-3})
    assert _chosen(result) == "+placement, prior", result.selection
    assert result.prior == {"length": 2e-3, "angle": 1e-3}
    lengths = [p.tolerance for p in result.params
               if p.name.endswith(".y") and not p.name.startswith(("world", "marker"))]  # fmt: skip
    assert lengths and all(t == 2e-3 for t in lengths)
    default = calibrate(ARM, m)
    assert default.prior == {"length": 1e-3, "angle": 1e-3}
    assert default.selection != result.selection  # the prior's candidates differ
