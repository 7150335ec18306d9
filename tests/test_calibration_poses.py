"""Poses, not rows: repeated measurements of one pose in the held-out split, the standard
errors and the "before" figures of a calibration (docs/commands.md, "Repeated poses")."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

import robokin
from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.parameters import AXES, FrameAxis, expand
from robokin.calibration.pipeline import calibrate
from robokin.calibration.problem import split_poses
from robokin.calibration.residuals import Residuals, fit_data
from robokin.calibration.setup_fit import fit_setup_only
from robokin.calibration.simulation import perturb, simulate
from robokin.cli import main
from robokin.io.measurements import Measurements, write_measurements
from robokin.model.dh import Table
from robokin.model.spatial import rpy_to_matrix, transform

UR5 = robokin.load_table("ur5")
WORLD = transform(rpy_to_matrix([0.0, 0.0, np.pi / 6]), [1.0, 0.2, 0.3])
MARKERS = np.array([[0.03, -0.02, 0.08], [-0.04, 0.03, 0.06], [0.0, 0.05, 0.1]])
NOISE = 5e-5  # [m] the instrument's, independent for every row
MODEL_ERROR = 3e-4  # [m] per coordinate, what the model cannot describe: shared by a pose's repeats
FULL = ["dh", "world", "marker"]


def _measure(
    truth: Table, q: np.ndarray, repeats: int, seed: int, model_error: float = MODEL_ERROR
) -> Measurements:
    """Each pose of ``q`` measured ``repeats`` times: a model error per pose, shared by its
    repeats, plus independent noise per row; the rows shuffled, as a campaign interleaves."""
    exact = simulate(truth, len(q), 0.0, world=WORLD, markers=MARKERS, poses=q)
    rng = np.random.default_rng(seed)
    shared = exact.x + rng.normal(0.0, model_error, exact.x.shape)
    x = np.repeat(shared, repeats, axis=0) + rng.normal(0.0, NOISE, (len(q) * repeats, 9))
    order = rng.permutation(len(q) * repeats)
    return Measurements(np.arange(len(order)), np.repeat(q, repeats, axis=0)[order], x[order])


def _campaign(seed: int, poses: int = 24, repeats: int = 10) -> tuple[Table, np.ndarray]:
    truth = perturb(UR5, 5e-4, 5e-4, seed)
    lower, upper = UR5.limits()
    q = np.random.default_rng(seed + 100).uniform(lower, upper, (poses, UR5.n))
    return truth, q


def _std_errors(result: robokin.CalibrationResult) -> np.ndarray:
    return np.array([p.std_error for p in result.params])


# --- held out by pose ------------------------------------------------------------------------


def test_holdout_never_splits_a_pose_and_holds_out_that_fraction_of_poses() -> None:
    truth, q = _campaign(0)
    m = _measure(truth, q, 10, seed=1)
    poses = m.pose_ids()
    for seed in range(5):
        fit, hold = split_poses(poses, 0.25, seed)
        assert sorted([*fit, *hold]) == list(range(240))
        assert not set(poses[fit]) & set(poses[hold])  # no pose on both sides
        assert len(set(poses[hold])) == 6 and len(hold) == 60  # 6 of 24 poses, all repeats
    held = {tuple(map(tuple, m.q[split_poses(poses, 0.25, s)[1]])) for s in range(5)}
    assert len(held) > 1  # the seed moves the split


def test_holdout_without_repeats_is_the_seeded_split_of_the_samples() -> None:
    # what --holdout did before poses were counted: existing seeded results keep their numbers
    for n, fraction, seed in ((1000, 0.25, 1), (500, 0.2, 0), (37, 0.5, 9)):
        fit, hold = split_poses(np.arange(n), fraction, seed)
        order = np.random.default_rng(seed).permutation(n)
        k = round(fraction * n)
        assert hold.tolist() == sorted(order[:k]) and fit.tolist() == sorted(order[k:])


def test_held_out_error_with_repeats_is_the_error_on_new_poses() -> None:
    # a pose's model error is shared by its repeats: held-out rows of fitted poses look
    # nearly as good as the fit (split by rows, 0.57–0.73 of the honest figure here); held-out
    # poses look like new ones.  Pooled over campaigns, as a few held-out poses are noisy.
    held, honest = [], []
    for seed in range(4):
        truth, q = _campaign(2 + seed, poses=12)
        m = _measure(truth, q, 10, seed=3 + seed)
        _, fresh_q = _campaign(50, poses=400)
        fresh = _measure(truth, fresh_q, 1, seed=4)  # new poses, new model errors
        result = calibrate(UR5, m, FULL, holdout=0.25, seed=2, validate=fresh)
        assert (result.n_fit, result.n_holdout, result.n_poses) == (90, 30, 12)
        assert result.rmse_validate is not None and result.rmse_holdout is not None
        held.append(result.rmse_holdout)
        honest.append(result.rmse_validate[1])
    ratio = np.sqrt(np.mean(np.square(held)) / np.mean(np.square(honest)))
    assert 0.85 < ratio < 1.2


def test_holdout_leaving_no_pose_on_one_side_is_refused_naming_the_poses() -> None:
    truth, q = _campaign(0, poses=3)
    m = _measure(truth, q, 10, seed=1)
    with pytest.raises(robokin.CalibrationError, match=r"holdout=0\.1 .* \(3 poses"):
        calibrate(UR5, m, ["world", "marker"], holdout=0.1)


# --- standard errors ---------------------------------------------------------------------------


def test_standard_errors_with_repeats_are_those_of_the_pose_means() -> None:
    truth, q = _campaign(0)
    m = _measure(truth, q, 10, seed=1)
    rows = m.pose_ids()
    x = np.stack([m.x[rows == g].mean(axis=0) for g in range(24)])
    means = Measurements(np.arange(24), np.stack([m.q[rows == g][0] for g in range(24)]), x)
    repeated, averaged = calibrate(UR5, m, FULL), calibrate(UR5, means, FULL)
    assert [p.name for p in repeated.params] == [p.name for p in averaged.params]
    assert repeated.std_error_method == "poses" and averaged.std_error_method == "rows"
    assert repeated.dof == averaged.dof == 24 * 9 - len(repeated.params)
    ratio = _std_errors(repeated) / _std_errors(averaged)
    # equal repeats: the same estimates and, the scatter being the model's, the same errors
    np.testing.assert_allclose(ratio, 1.0, rtol=0.3)
    np.testing.assert_allclose(ratio, 1.0, rtol=1e-6)
    est = np.array([p.estimate for p in repeated.params])
    np.testing.assert_allclose(est, [p.estimate for p in averaged.params], rtol=0, atol=1e-9)
    # not √10 narrower, as if the 240 rows were 240 poses: what counting rows gives
    rows_se = repeated.sigma_pos * np.sqrt(np.diag(_unscaled(repeated, m)))
    assert np.all(_std_errors(repeated) > 2.5 * rows_se)
    json_out = repeated.to_dict()
    assert json_out["std_errors"] == "poses" and json_out["n_poses"] == 24


def _unscaled(result: robokin.CalibrationResult, m: Measurements) -> np.ndarray:
    """(JᵀJ)⁻¹ of the result's parameters at its estimates, by central differences of the
    predicted points (not the calibration's own Jacobian)."""
    kinds, _ = expand([p.name for p in result.params], UR5, 3, False)
    model = ParameterModel(UR5, kinds, 3, False)
    v = np.array([p.estimate for p in result.params])
    data = fit_data(m)

    def points(x: np.ndarray) -> np.ndarray:
        return Residuals(model, data, 1.0, 1.0, general=True).raw(x)[0].ravel()

    J = np.stack([(points(v + h) - points(v - h)) / 2e-7 for h in np.eye(len(v)) * 1e-7], axis=1)
    return np.linalg.inv(J.T @ J)


def test_standard_errors_with_repeats_and_a_prior_have_the_prior_in_the_bread_only() -> None:
    # the prior is information about the parameters, not a measurement: it enters the bread
    # (JᵀJ + Λ)⁻¹ and not the meat, whose data part is τ² Σ n_g² J_gᵀJ_g + σ_w² JᵀJ (before:
    # σ_w² (JᵀJ + Λ) in the meat: errors up to 10 % too large on this campaign)
    truth, q = _campaign(0)
    m = _measure(truth, q, 10, seed=1)
    sigma, tolerance = 3e-4, 2e-5  # [m] weights known; a prior as tight as the data
    result = calibrate(UR5, m, FULL, sigma={"pos": sigma},
                       prior={"length": tolerance, "angle": tolerance})  # fmt: skip
    assert result.std_error_method == "poses"
    kinds, _ = expand([p.name for p in result.params], UR5, 3, False)
    model = ParameterModel(UR5, kinds, 3, False)
    v = np.array([p.estimate for p in result.params])
    residuals = Residuals(model, fit_data(m), 1.0 / sigma, 1.0, general=True)

    def weighted(x: np.ndarray) -> np.ndarray:
        return residuals.residuals(x).reshape(len(m.q), -1)

    h = 1e-7
    J = np.stack([(weighted(v + d) - weighted(v - d)) / (2 * h) for d in np.eye(len(v)) * h], -1)
    r, ids = weighted(v), m.pose_ids()
    lam = np.array([0.0 if p.tolerance is None else p.tolerance**-2 for p in result.params])
    assert np.count_nonzero(lam) == len(v) - 15  # the arm's, not world's or the markers'
    counts = np.bincount(ids).astype(float)
    means = np.stack([r[ids == g].mean(axis=0) for g in range(24)])
    within = np.sum((r - means[ids]) ** 2) / (9 * (len(r) - 24))
    tau2 = max(np.sum(means**2) / result.dof - within * np.mean(1.0 / counts), 0.0)
    first = [int(np.flatnonzero(ids == g)[0]) for g in range(24)]
    meat = tau2 * sum(n**2 * J[i].T @ J[i] for n, i in zip(counts, first, strict=True))
    meat = meat + within * np.einsum("nwp,nwq->pq", J, J)
    bread = np.linalg.inv(np.einsum("nwp,nwq->pq", J, J) + np.diag(lam))
    want = np.sqrt(np.diag(bread @ meat @ bread))
    np.testing.assert_allclose(_std_errors(result), want, rtol=1e-4)


def test_standard_errors_with_repeats_of_pure_noise_are_the_rows_ones() -> None:
    # no model error: the repeats scatter as new poses would, and the errors stay those of
    # the rows (within what 24 poses can estimate), neither inflated nor √10 narrower
    truth, q = _campaign(4)
    m = _measure(truth, q, 10, seed=5, model_error=0.0)
    nearby = np.repeat(q, 10, axis=0) + np.arange(240)[:, None] * 1e-12  # 240 distinct poses
    distinct = simulate(truth, 240, NOISE, world=WORLD, markers=MARKERS, poses=nearby)
    repeated, counted = calibrate(UR5, m, FULL), calibrate(UR5, distinct, FULL)
    assert repeated.std_error_method == "poses" and counted.std_error_method == "rows"
    np.testing.assert_allclose(_std_errors(repeated) / _std_errors(counted), 1.0, rtol=0.3)


def test_standard_errors_without_repeats_are_unchanged() -> None:
    truth, q = _campaign(6, poses=60)
    m = _measure(truth, q, 1, seed=7)
    result = calibrate(UR5, m, FULL)
    assert result.std_error_method == "rows" and result.n_poses == 60
    assert result.dof == 60 * 9 - len(result.params)
    # σ̂ √((JᵀJ)⁻¹)ᵢᵢ with σ̂² = SSR / (m − p)
    np.testing.assert_allclose(_std_errors(result),
                               result.sigma_pos * np.sqrt(np.diag(_unscaled(result, m))),
                               rtol=1e-4)  # fmt: skip


def test_a_single_repeated_pose_among_many_barely_moves_the_errors() -> None:
    truth, q = _campaign(8, poses=60)
    once = _measure(truth, q, 1, seed=9)
    twice = Measurements(np.arange(61), np.vstack([once.q, once.q[:1]]),
                         np.vstack([once.x, once.x[:1] + 1e-5]))  # fmt: skip
    a, b = calibrate(UR5, once, FULL), calibrate(UR5, twice, FULL)
    assert b.std_error_method == "poses" and b.n_poses == 60
    np.testing.assert_allclose(_std_errors(b) / _std_errors(a), 1.0, rtol=0.1)


# --- before: the nominal arm with its set-up fitted ---------------------------------------------


def _oriented(seed: int) -> tuple[Measurements, Measurements]:
    truth = perturb(UR5, 5e-4, 5e-4, seed)
    m = simulate(truth, 30, NOISE, seed=seed, world=WORLD, markers=MARKERS[:1],
                 orientation=True, noise_rot=5e-4)  # fmt: skip
    check = simulate(truth, 300, 0.0, seed=seed + 100, world=WORLD, markers=MARKERS[:1])
    return m, check


def test_a_set_up_only_calibration_is_its_own_before() -> None:
    # with orientations the registered start (positions alone) is not the fit's optimum:
    # counted from the start, a set-up-only fit made the training positions worse
    for seed in (0, 3):
        m, check = _oriented(seed)
        result = calibrate(UR5, m, ["world", "marker"], validate=check)
        assert result.rmse_validate is not None
        before, after = result.rmse_validate
        assert after <= before * (1 + 1e-12)
        assert result.mse_after <= result.mse_before * (1 + 1e-12)
        np.testing.assert_array_equal(result.residuals_before, result.residuals_after)


def test_before_is_the_set_up_only_fit_of_the_nominal_arm() -> None:
    m, check = _oriented(3)
    sigma = {"pos": NOISE, "rot": 5e-4}  # the same weights for both fits
    full = calibrate(UR5, m, FULL, validate=check, sigma=sigma)
    setup = calibrate(UR5, m, ["world", "marker"], validate=check, sigma=sigma)
    assert full.mse_before == pytest.approx(setup.mse_after, rel=1e-9)
    assert full.rmse_validate is not None and setup.rmse_validate is not None
    assert full.rmse_validate[0] == pytest.approx(setup.rmse_validate[1], rel=1e-9)
    assert full.rms_rot is not None and setup.rms_rot is not None
    assert full.rms_rot[0] == pytest.approx(setup.rms_rot[1], rel=1e-9)


def test_before_without_a_fitted_set_up_is_the_nominal_arm() -> None:
    table = robokin.load_table("anthropomorphic")
    m = simulate(table, 200, 0.01, {"l2": 2.05}, seed=3)
    result = calibrate(table, m)
    nominal = robokin.fk_batch(table, m.q)[:, :3, 3] - m.x
    assert result.mse_before == pytest.approx(np.mean(np.sum(nominal**2, axis=1)), rel=1e-12)


def test_fit_setup_only_recovers_the_set_up_of_an_exact_nominal_arm() -> None:
    m = simulate(UR5, 40, 0.0, seed=11, world=WORLD, markers=MARKERS)
    kinds = [FrameAxis("world", a) for a in AXES]
    kinds += [FrameAxis(f"marker{k}", a) for k in (1, 2, 3) for a in ("x", "y", "z")]
    model = ParameterModel(UR5, kinds, 3, False)
    model.set_frame("world", transform(rpy_to_matrix([0.0, 0.0, 0.4]), [0.9, 0.3, 0.2]))
    fitted = fit_setup_only(model, fit_data(m))
    assert [k.label for k in fitted.model.kinds] == [k.label for k in kinds]
    assert np.abs(fitted.positions).max() < 1e-10
    np.testing.assert_allclose(fitted.model.frame_at(fitted.values, "world"), WORLD, atol=1e-10)
    assert fitted.rmse(m) < 1e-10


# --- through the command line -----------------------------------------------------------------


def test_calibrate_command_holds_out_whole_poses(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    truth, q = _campaign(2)
    m = _measure(truth, q, 10, seed=3)
    csv = tmp_path / "repeats.csv"
    write_measurements(m, csv)
    out = tmp_path / "out"
    status = main(["calibrate", "ur5", str(csv), "--params", "dh,world,marker", "--holdout",
                   "0.25", "--seed", "2", "--out-dir", str(out), "--json"])  # fmt: skip
    printed = capsys.readouterr().out
    assert status == 0
    data = json.loads(printed)
    assert (data["n_samples"], data["n_fit"], data["n_holdout"], data["n_poses"]) == (
        240, 180, 60, 24,
    )  # fmt: skip
    # the 18 fitted poses' 9 coordinates are the degrees of freedom, not the 180 rows'
    assert data["std_errors"] == "poses" and data["dof"] == 18 * 9 - len(data["params"])
    library = calibrate(UR5, robokin.read_measurements(csv, UR5), FULL, holdout=0.25, seed=2)
    assert data["rmse_holdout"] == pytest.approx(library.rmse_holdout, rel=1e-9)
    assert data == json.loads((out / "calibration.json").read_text())


def test_few_poses_with_many_repeats_count_rows_and_say_so(
    caplog: pytest.LogCaptureFixture,
) -> None:
    # 2 poses × 3 markers leave 18 − p degrees of freedom; one pose leaves none, whatever
    # it fits: the errors are then the rows' ones, with a word
    truth, q = _campaign(0, poses=2)
    result = calibrate(UR5, _measure(truth, q, 20, seed=1), ["world", "marker"])
    assert result.std_error_method == "poses" and result.dof == 2 * 9 - len(result.params)
    with caplog.at_level(logging.WARNING, logger="robokin.calibration.statistics"):
        rows = calibrate(UR5, _measure(truth, q[:1], 20, seed=2), ["world", "marker"])
    assert rows.std_error_method == "rows" and rows.dof == 20 * 9 - len(rows.params)
    assert "leave no degrees of freedom" in caplog.text


# --- which rows are one pose -------------------------------------------------------------------


def test_pose_ids_agree_with_a_sort_of_whole_rows() -> None:
    rng = np.random.default_rng(5)
    q = rng.integers(0, 3, size=(300, 3)).astype(float)  # many rows share q1, fewer all three
    q[::7, 2] += 1e-15 * rng.integers(0, 2, size=len(q[::7]))  # last-bit differences
    ids = Measurements(np.arange(300), q, np.zeros((300, 3))).pose_ids()
    first: dict[bytes, int] = {}
    expected = [first.setdefault(row.tobytes(), len(first)) for row in q]
    assert ids.tolist() == expected
    distinct = rng.uniform(-1, 1, size=(1000, 2))
    distinct[:, 1] = distinct[0, 1]  # q2 shared by all, q1 by none: every row its own pose
    m = Measurements(np.arange(1000), distinct, np.zeros((1000, 3)))
    assert m.pose_ids().tolist() == list(range(1000)) and m.n_poses == 1000


@pytest.mark.parametrize("seed", range(6))
def test_the_fitted_samples_poses_are_given_exactly_where_some_repeat(seed: int) -> None:
    """``Problem.fit_poses``: None where no fitted sample repeats another's pose (its shortcut:
    poses numbered as first met end at N − 1 only where none repeats), else each one's."""
    from robokin.calibration.problem import Problem
    from robokin.io.measurements import pose_ids

    rng = np.random.default_rng(seed)
    distinct = rng.uniform(-3, 3, size=(40, 6))
    for rows in (rng.integers(0, 40, size=60), rng.permutation(40), np.array([0, 1, 2, 0])):
        poses = pose_ids(distinct[rows])
        part = np.sort(rng.choice(len(rows), len(rows) // 2 + 1, replace=False))
        for fit in (np.arange(len(rows)), part):
            problem = Problem(None, [], None, fit, np.arange(0), None, poses)  # type: ignore[arg-type]
            taken = poses[fit]
            repeats = np.bincount(poses)[taken].max() > 1
            got = problem.fit_poses
            assert (got is None) == (not repeats), (rows, fit)
            if got is not None:
                assert np.array_equal(got, taken)
