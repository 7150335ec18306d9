"""Calibration: recovering known parameters from simulated data, honest statistics."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from scipy import optimize

import robokin
from robokin.calibration.pipeline import calibrate
from robokin.calibration.simulation import simulate
from robokin.errors import CalibrationError, IdentifiabilityError
from robokin.io.measurements import Measurements

ROOT = Path(__file__).resolve().parents[1]
STUDY_TRUTH = {"l1": 1.9956, "l2": 1.9949, "l3": 2.0034}

TRUTHS = {
    "anthropomorphic": {"l1": 1.98, "l2": 2.013, "l3": 1.991},
    "rrrr": {"l1": 0.41, "l2": 0.993, "l3": 0.806, "l4": 0.297},
    "prp": {"l1": 0.31, "l2": 0.392, "l3": 0.205},
}


def _direct_positions(table: robokin.Table, values: dict[str, float], Q: np.ndarray) -> np.ndarray:
    """Tool positions from Pinocchio, one configuration at a time (independent of batch.py)."""
    truth = table.with_parameters(values)
    return np.array([robokin.fk(truth, q)[:3, 3] for q in Q])


@pytest.mark.parametrize("arm", sorted(TRUTHS))
def test_known_parameters_are_recovered_within_four_standard_errors(arm: str) -> None:
    table = robokin.load_table(arm)
    truth = TRUTHS[arm]
    m = simulate(table, 400, 0.002, truth, seed=11)
    # the simulated positions are the true model's, as Pinocchio computes it, plus noise
    noise = m.x - _direct_positions(table, truth, m.q)
    assert 0.0015 < noise.std() < 0.0025
    result = calibrate(table, m)
    for p in result.params:
        assert p.std_error > 0
        assert abs(p.estimate - truth[p.name]) < 4 * p.std_error, p
        # the interval is the estimate ± the t quantile times the standard error
        half = (p.ci95[1] - p.ci95[0]) / 2
        # t(0.975, 1197) from its Cornish–Fisher series: z + (z³ + z) / (4ν)
        assert half / p.std_error == pytest.approx(
            1.95996 + (1.95996**3 + 1.95996) / 4788, abs=2e-5
        )
    assert result.mse_after < result.mse_before
    assert result.dof == 3 * 400 - len(truth)
    # σ̂ estimates the simulated noise
    assert result.sigma == pytest.approx(0.002, rel=0.1)


@pytest.mark.slow  # 240 calibrations
def test_confidence_intervals_cover_the_truth_about_95_percent_of_the_time() -> None:
    table = robokin.load_table("anthropomorphic")
    truth = STUDY_TRUTH
    covered = []
    for seed in range(240):
        m = simulate(table, 40, 0.01, truth, seed=1000 + seed)
        result = calibrate(table, m)
        covered += [p.ci95[0] <= truth[p.name] <= p.ci95[1] for p in result.params]
    rate = float(np.mean(covered))
    assert 0.92 <= rate <= 0.98, rate


def test_dh_entries_and_tool_offsets_can_be_fitted() -> None:
    base = robokin.load_table("rrrr")
    # truth: joint 3's twist and joint 2's offset slightly off, and a tool offset
    truth = base.with_joint_field(2, "alpha", 0.01).with_joint_field(1, "theta", -0.02)
    truth = truth.with_offset_xyz("tool", 0, 0.05).with_offset_xyz("tool", 2, 0.02)
    rng = np.random.default_rng(5)
    lower, upper = base.limits()
    Q = rng.uniform(lower, upper, size=(300, 4))
    X = robokin.fk_batch(truth, Q)[:, :3, 3] + rng.normal(0, 1e-4, size=(300, 3))
    m = Measurements(np.arange(300), Q, X)
    names = ["l2", "joint3.alpha", "joint2.theta", "tool.x", "tool.z"]
    result = calibrate(base, m, params=names)
    expected = {"l2": 1.0, "joint3.alpha": 0.01, "joint2.theta": -0.02, "tool.x": 0.05,
                "tool.z": 0.02}  # fmt: skip
    for p in result.params:
        assert abs(p.estimate - expected[p.name]) < 5 * p.std_error + 1e-12, p
    # the calibrated table reproduces the true tool positions
    fitted = robokin.fk_batch(result.table, Q)[:, :3, 3]
    assert np.abs(fitted - robokin.fk_batch(truth, Q)[:, :3, 3]).max() < 1e-4


def test_huber_loss_survives_gross_outliers_where_least_squares_does_not() -> None:
    table = robokin.load_table("anthropomorphic")
    truth = STUDY_TRUTH
    m = simulate(table, 500, 0.002, truth, seed=3, outliers=0.05, outlier_size=2.0)
    plain = calibrate(table, m)
    robust = calibrate(table, m, loss="huber")
    plain_err = max(abs(p.estimate - truth[p.name]) for p in plain.params)
    robust_err = max(abs(p.estimate - truth[p.name]) for p in robust.params)
    assert robust_err < 0.002
    assert plain_err > 0.002
    # the flagged samples are the corrupted ones
    clean = simulate(table, 500, 0.002, truth, seed=3)
    displaced = np.flatnonzero(np.linalg.norm(m.x - clean.x, axis=1) > 0.1)
    assert len(displaced) == 25
    assert set(displaced) <= set(robust.outliers)
    assert len(robust.outliers) <= 25 + 5
    assert plain.outliers == ()


def test_soft_l1_loss_also_recovers_the_truth() -> None:
    table = robokin.load_table("anthropomorphic")
    m = simulate(table, 500, 0.002, STUDY_TRUTH, seed=4, outliers=0.05, outlier_size=1.0)
    result = calibrate(table, m, loss="soft_l1")
    assert max(abs(p.estimate - STUDY_TRUTH[p.name]) for p in result.params) < 0.002


def _planar_poses(n: int, seed: int) -> Measurements:
    table = robokin.load_table("anthropomorphic")
    rng = np.random.default_rng(seed)
    Q = rng.uniform(-np.pi, np.pi, size=(n, 3))
    Q[:, 2] = 0.0
    X = robokin.fk_batch(table.with_parameters(STUDY_TRUTH), Q)[:, :3, 3]
    return Measurements(np.arange(n), Q, X + rng.normal(0, 0.001, size=X.shape))


def test_poses_with_q3_zero_are_refused_naming_l2_and_l3() -> None:
    table = robokin.load_table("anthropomorphic")
    with pytest.raises(IdentifiabilityError) as info:
        calibrate(table, _planar_poses(200, 1))
    message = str(info.value)
    assert "l2 and l3" in message
    assert "l2 + l3" in message
    (group,) = info.value.combinations
    assert group["params"] == ["l2", "l3"]
    assert group["identifiable"] == ["l2 + l3"]
    # fixing one of them makes the rest identifiable, and l2 then absorbs l2 + l3
    result = calibrate(table, _planar_poses(200, 1), fix=["l3"])
    (_, l2) = result.params
    assert l2.name == "l2"
    assert l2.estimate + 2.0 == pytest.approx(STUDY_TRUTH["l2"] + STUDY_TRUTH["l3"], abs=1e-3)
    assert result.identifiability.rank == 2


def test_identifiability_names_a_parameter_with_no_effect() -> None:
    table = robokin.load_table("anthropomorphic")
    m = simulate(table, 50, 0.001, seed=2)
    with pytest.raises(IdentifiabilityError, match=r"joint3\.alpha"):
        # the tool sits on joint 3's x axis, so joint 3's twist cannot move it
        calibrate(table, m, params=["l1", "joint3.alpha"])


def test_bad_requests_are_calibration_errors() -> None:
    table = robokin.load_table("anthropomorphic")
    m = simulate(table, 20, 0.001, seed=2)
    with pytest.raises(CalibrationError, match="unknown parameter 'l9'"):
        calibrate(table, m, params=["l9"])
    with pytest.raises(CalibrationError, match="joints 1 to 3"):
        calibrate(table, m, params=["joint4.a"])
    with pytest.raises(CalibrationError, match="loss"):
        calibrate(table, m, loss="cauchy")
    with pytest.raises(CalibrationError, match="holdout"):
        calibrate(table, m, holdout=1.5)
    with pytest.raises(CalibrationError, match="4 joints"):
        calibrate(robokin.load_table("rrrr"), m)


def test_holdout_reports_held_out_rmse_near_the_noise_level() -> None:
    table = robokin.load_table("anthropomorphic")
    m = simulate(table, 1000, 0.01, STUDY_TRUTH, seed=8)
    result = calibrate(table, m, holdout=0.25, seed=1)
    assert (result.n_fit, result.n_holdout) == (750, 250)
    # held-out RMSE of a 3-D error with σ per axis is about √3 σ
    assert result.rmse_holdout == pytest.approx(np.sqrt(3) * 0.01, rel=0.1)
    again = calibrate(table, m, holdout=0.25, seed=1)
    assert again.rmse_holdout == result.rmse_holdout
    assert "rmse_holdout" in result.to_dict()
    assert "rmse_holdout" not in calibrate(table, m).to_dict()


def test_reference_data_reproduces_the_study() -> None:
    table = robokin.load_table("anthropomorphic")
    m = robokin.read_measurements(ROOT / "data" / "measurements.csv", table)
    assert m.n_samples == 500
    result = calibrate(table, m)
    for p in result.params:
        assert p.ci95[0] <= STUDY_TRUTH[p.name] <= p.ci95[1], p
    assert result.mse_after == pytest.approx(0.0021, abs=0.00006)
    assert result.mse_before == pytest.approx(0.0022, abs=0.00006)
    assert result.mse_after < result.mse_before

    # the reference study's own method: Nelder–Mead on the summed squared error
    def sse(lengths: np.ndarray) -> float:
        values = dict(zip(("l1", "l2", "l3"), lengths, strict=True))
        p = robokin.fk_batch(table.with_parameters(values), m.q)[:, :3, 3]
        return float(np.sum((p - m.x) ** 2))

    reference = optimize.fmin(sse, [2.0, 2.0, 2.0], xtol=1e-10, ftol=1e-14, maxiter=20000,
                              maxfun=40000, disp=False)  # fmt: skip
    ours = np.array([p.estimate for p in result.params])
    assert np.abs(ours - reference).max() < 1e-6
    assert sse(ours) <= sse(reference) + 1e-12


def test_history_starts_at_the_nominal_mse_and_ends_at_the_fit() -> None:
    table = robokin.load_table("prp")
    m = simulate(table, 300, 0.001, TRUTHS["prp"], seed=6)
    result = calibrate(table, m)
    assert result.history[0] == pytest.approx(result.mse_before)
    assert result.history[-1] == pytest.approx(result.mse_after)
    assert len(result.history) >= 2
    assert result.history[-1] <= min(result.history) + 1e-15


def test_correlation_matrix_is_a_correlation_matrix() -> None:
    table = robokin.load_table("rrrr")
    m = simulate(table, 200, 0.001, TRUTHS["rrrr"], seed=9)
    result = calibrate(table, m)
    C = result.correlation
    assert np.allclose(np.diag(C), 1.0)
    assert np.allclose(C, C.T)
    assert np.all(np.linalg.eigvalsh(C) > 0)


def test_calibrated_model_builds_and_its_urdf_tool0_equals_the_fitted_fk() -> None:
    table = robokin.load_table("anthropomorphic")
    m = simulate(table, 200, 0.001, STUDY_TRUTH, seed=12)
    result = calibrate(table, m)
    model = robokin.build_model(result.table)
    data = model.createData()
    fitted = {p.name: p.estimate for p in result.params}
    for q in m.q[:20]:
        pin.framesForwardKinematics(model, data, q)
        T = data.oMf[model.getFrameId("tool0")].homogeneous
        c1, c2, c23 = np.cos(q[0]), np.cos(q[1]), np.cos(q[1] + q[2])
        s1, s2, s23 = np.sin(q[0]), np.sin(q[1]), np.sin(q[1] + q[2])
        l1, l2, l3 = fitted["l1"], fitted["l2"], fitted["l3"]
        r = l3 * c23 + l2 * c2
        closed = [c1 * r, s1 * r, l3 * s23 + l2 * s2 + l1]
        assert np.abs(T[:3, 3] - closed).max() < 1e-12


def test_to_dict_is_json_and_holds_what_the_spec_lists() -> None:
    table = robokin.load_table("anthropomorphic")
    m = simulate(table, 100, 0.001, STUDY_TRUTH, seed=13)
    data = json.loads(json.dumps(calibrate(table, m, loss="huber").to_dict(), allow_nan=False))
    for key in ("arm", "n_samples", "params", "mse_before", "mse_after", "history",
                "identifiability", "outliers"):  # fmt: skip
        assert key in data
    assert set(data["params"]) == {"l1", "l2", "l3"}
    assert set(data["params"]["l2"]) == {"nominal", "estimate", "std_error", "ci95"}
    assert set(data["identifiability"]) >= {
        "rank", "condition_number", "singular_values", "unidentifiable"
    }  # fmt: skip
    assert data["n_samples"] == 100


def _q3_barely_moving(noise: float) -> Measurements:
    table = robokin.load_table("anthropomorphic")
    rng = np.random.default_rng(3)
    Q = rng.uniform(-np.pi, np.pi, size=(200, 3))
    Q[:, 2] = rng.uniform(-1e-5, 1e-5, size=200)  # q3 barely moves: l2 ~ l3
    X = robokin.fk_batch(table.with_parameters(STUDY_TRUTH), Q)[:, :3, 3]
    return Measurements(np.arange(200), Q, X + rng.normal(0, noise, size=X.shape))


def test_nearly_unidentifiable_poses_fit_with_a_warning_and_wide_intervals(
    caplog: pytest.LogCaptureFixture,
) -> None:
    # measured to 1 µm, q3's 1e-5 rad of motion tells l2 from l3 (barely)
    table = robokin.load_table("anthropomorphic")
    m = _q3_barely_moving(1e-6)
    with caplog.at_level("WARNING", logger="robokin"):
        result = calibrate(table, m)
    # the warning names the two it means, not l1
    assert "the poses barely tell l2 and l3 apart" in caplog.text
    se = {p.name: p.std_error for p in result.params}
    assert se["l2"] > 100 * se["l1"]
    assert result.identifiability.condition_number > 1e4


def test_nearly_unidentifiable_named_parameters_are_refused_when_the_noise_hides_them() -> None:
    # measured to 1 mm, the same 1e-5 rad of q3 cannot resolve l2 from l3: a change of one
    # metre in l2 − l3 moves the points by far less than the noise (before, judged against
    # rounding alone, this fitted l2 and l3 with ± of metres)
    table = robokin.load_table("anthropomorphic")
    with pytest.raises(IdentifiabilityError, match=r"cannot resolve l3 \(l3: absorbed by l2"):
        calibrate(table, _q3_barely_moving(1e-3))
    result = calibrate(table, _q3_barely_moving(1e-3), reduce=True)
    assert [p.name for p in result.params] == ["l1", "l2"]
    assert [d.name for d in result.dropped] == ["l3"]


_STACKED = """\
name = "stacked"
convention = "standard"
[parameters]
h1 = 0.5
h2 = 0.3
l2 = 1.0
l3 = 0.8
[base]
xyz = [0.0, 0.0, 0.1]
[tool]
xyz = ["t", "0.5 * t", 0.0]
[[joints]]
type = "revolute"
a = 0.0
alpha = "pi / 2"
d = "h1 + 2 * h2"
theta = 0.0
limits = ["-pi", "pi"]
[[joints]]
type = "revolute"
a = "l2"
alpha = 0.0
d = 0.0
theta = 0.0
limits = ["-pi", "pi"]
[[joints]]
type = "revolute"
a = "l3"
alpha = 0.0
d = 0.0
theta = 0.0
limits = ["-pi", "pi"]
"""


def _stacked(t: float = 0.1) -> robokin.Table:
    return robokin.parse_table(_STACKED.replace("[parameters]", f"[parameters]\nt = {t}"))


def test_overlapping_degeneracies_claim_no_false_identifiable_combination() -> None:
    # the poses see h1 + 2·h2 + base.z only: neither h1 + base.z nor h2 + 0.5·base.z is
    # identifiable, though each pair alone can be changed without any effect
    table = _stacked()
    m = simulate(table, 100, 0.001, seed=4)
    with pytest.raises(IdentifiabilityError) as info:
        calibrate(table, m, params=["h1", "h2", "base.z"])
    message = str(info.value)
    assert "only" not in message and "is identifiable" not in message, message
    assert "in the proportion 1 : -1" in message and "in the proportion 0.5 : -1" in message
    for group in info.value.combinations:
        assert group["identifiable"] == []
        # the change it names really is invisible
        change = dict.fromkeys(["h1", "h2", "base.z"], 0.0) | group["invisible_change"]
        shifted = table.with_parameters(
            {"h1": 0.5 + 0.01 * change["h1"], "h2": 0.3 + 0.01 * change["h2"]}
        ).with_offset_xyz("base", 2, 0.1 + 0.01 * change["base.z"])
        moved = robokin.fk_batch(shifted, m.q) - robokin.fk_batch(table, m.q)
        assert np.abs(moved).max() < 1e-12
    # one pair on its own still gets its identifiable combination
    with pytest.raises(IdentifiabilityError, match=r"only h1 \+ 2·h2 is identifiable"):
        calibrate(table, m, params=["h1", "h2"])


def test_a_parameter_only_in_fitted_entries_is_refused_as_such() -> None:
    table = _stacked()
    m = simulate(table, 100, 0.001, seed=4)
    with pytest.raises(CalibrationError, match=r"h1 appears only in joint1\.d, which is fitted"):
        calibrate(table, m, params=["h1", "joint1.d"])
    with pytest.raises(CalibrationError, match=r"t appears only in tool\.x and tool\.y"):
        calibrate(table, m, params=["l2", "t", "tool.x", "tool.y"])
    # where the parameter also acts elsewhere, the fit goes ahead
    truth = {"t": 0.13}
    m = simulate(table, 200, 0.0005, truth, seed=5)
    result = calibrate(table, m, params=["t", "tool.x"])
    fitted = {p.name: p for p in result.params}
    assert abs(fitted["t"].estimate - 0.13) < 4 * fitted["t"].std_error
    assert abs(fitted["tool.x"].estimate - 0.13) < 4 * fitted["tool.x"].std_error


def test_noise_free_measurements_give_a_finite_report() -> None:
    table = robokin.load_table("anthropomorphic")
    m = simulate(table, 30, 0.0, STUDY_TRUTH, seed=1)
    result = calibrate(table, m)
    for p in result.params:
        assert p.estimate == pytest.approx(STUDY_TRUTH[p.name], abs=1e-9)
    C = result.correlation
    assert np.all(np.isfinite(C)) and np.allclose(np.diag(C), 1.0)
    json.dumps(result.to_dict(), allow_nan=False)  # calibration.json can hold it


def test_bad_robust_scale_and_seed_are_refused() -> None:
    table = robokin.load_table("anthropomorphic")
    m = simulate(table, 40, 0.001, seed=2)
    # the library names its own arguments (the command line names its options instead)
    for scale in (float("nan"), -1.0, 0.0, float("inf")):
        with pytest.raises(CalibrationError, match=r"^f_scale must be positive") as info:
            calibrate(table, m, loss="huber", f_scale=scale)
        assert info.value.arguments == ("f_scale",)
    with pytest.raises(CalibrationError, match=r"robust loss \(loss='huber'"):
        calibrate(table, m, f_scale=0.01)  # silently unused with the linear loss
    with pytest.raises(CalibrationError, match=r"^seed must be zero or positive"):
        calibrate(table, m, holdout=0.2, seed=-1)
