"""Planning the poses: D-optimal selection, its indices, pose files and the command line."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

import robokin
from robokin.calibration.identifiability import select, triangular
from robokin.calibration.pipeline import calibrate
from robokin.calibration.simulation import perturb, simulate
from robokin.cli import main
from robokin.errors import CalibrationError, MeasurementError
from robokin.io.pose_files import poses_csv, read_poses
from robokin.kinematics.serial import evaluate
from robokin.model.spatial import rpy_to_matrix, transform
from robokin.plan import design, leverages, poses
from robokin.plan.poses import campaign_model, jacobian_blocks, plan_poses

UR5 = robokin.load_table("ur5")
ANTHRO = robokin.load_table("anthropomorphic")
MARKER = np.array([[0.03, -0.02, 0.08]])
UR5_PARAMS = ["dh", "world", "marker"]


def _log_dets(table, params, markers, plan, Q_sets) -> tuple[float, list[float]]:
    """log det JᵀJ (unscaled) of the plan and of each pose set, for the plan's parameters."""
    model, _ = campaign_model(table, params, markers)
    columns = [model.names.index(n) for n in plan.params]

    def value(Q: np.ndarray) -> float:
        _, blocks = jacobian_blocks(model, Q)
        J = blocks[:, :, columns].reshape(-1, len(columns))
        sign, logdet = np.linalg.slogdet(J.T @ J)
        return float(logdet) if sign > 0 else -np.inf

    return value(plan.q), [value(Q) for Q in Q_sets]


@pytest.mark.parametrize(
    ("table", "k", "params", "markers"),
    [(UR5, 15, UR5_PARAMS, MARKER), (ANTHRO, 4, None, None), (ANTHRO, 8, ["dh"], None)],
    ids=["ur5-dh-world-marker", "anthropomorphic", "anthropomorphic-dh"],
)
def test_the_plan_beats_95_percent_of_random_sets(table, k, params, markers) -> None:
    plan = plan_poses(table, k, params, candidates=2000, seed=1, markers=markers)
    lower, upper = table.limits()
    rng = np.random.default_rng(11)
    sets = [rng.uniform(lower, upper, size=(k, table.n)) for _ in range(200)]
    mine, others = _log_dets(table, params, markers, plan, sets)
    assert np.mean(np.array(others) <= mine) >= 0.95
    # the printed comparison says the same: the median random set is worse on every index
    assert plan.chosen.log_det > plan.random.log_det
    assert plan.chosen.o1 > plan.random.o1
    assert plan.chosen.condition_number < plan.random.condition_number


def test_ur5_reduction_is_the_calibrations() -> None:
    """What the plan calls identifiable is what calibrate then fits from those poses, and the
    predicted standard errors are calibrate's for noise of the stated σ."""
    sigma = 5e-5
    plan = plan_poses(UR5, 15, UR5_PARAMS, candidates=1000, seed=2, markers=MARKER, sigma=sigma)
    truth = perturb(UR5, 1e-5, 1e-5, 4)
    m = simulate(truth, 0, sigma, seed=3, markers=MARKER, poses=plan.q)
    result = calibrate(UR5, m, UR5_PARAMS, sigma={"pos": sigma})
    assert [p.name for p in result.params] == list(plan.params)
    assert [d.name for d in result.dropped] == [d.name for d in plan.dropped]
    assert {"joint1.d", "joint1.theta", "joint6.theta"} <= {d.name for d in plan.dropped}
    # calibrate's errors are σ̂ (JᵀJ)⁻¹ at its solution with σ̂ = result.sigma_pos
    fitted = np.array([p.std_error for p in result.params]) * sigma / result.sigma_pos
    np.testing.assert_allclose(fitted, plan.chosen.std_errors, rtol=1e-2)


def test_planned_poses_calibrate_better_than_random_ones() -> None:
    world = transform(rpy_to_matrix([0.0, 0.0, 0.5]), [1.0, 0.2, 0.3])
    plan = plan_poses(UR5, 15, UR5_PARAMS, candidates=2000, seed=0, markers=MARKER)
    lower, upper = UR5.limits()
    for seed in (1, 2, 3):
        truth = perturb(UR5, 0.0005, 0.0005, seed)
        check = simulate(truth, 300, 0.0, seed=50 + seed, world=world, markers=MARKER)

        def error(m: robokin.Measurements, check: robokin.Measurements = check) -> float:
            rmse = calibrate(UR5, m, UR5_PARAMS, validate=check).rmse_validate
            assert rmse is not None
            return rmse[1]

        planned = error(simulate(truth, 0, 5e-5, seed=seed, world=world, markers=MARKER,
                                 poses=plan.q))  # fmt: skip
        rng = np.random.default_rng(100 + seed)
        random = [
            error(simulate(truth, 0, 5e-5, seed=seed, world=world, markers=MARKER,
                           poses=rng.uniform(lower, upper, size=(15, 6))))
            for _ in range(9)
        ]  # fmt: skip
        assert planned < np.median(random), (seed, planned, sorted(random))


def test_jacobian_blocks_match_finite_differences() -> None:
    model, _ = campaign_model(UR5, UR5_PARAMS, MARKER)
    Q = np.random.default_rng(5).uniform(-3, 3, size=(7, 6))
    points, blocks = jacobian_blocks(model, Q)
    v0, h = model.start(), 1e-6
    for c in range(len(v0)):
        step = np.zeros_like(v0)
        step[c] = h
        up = evaluate(model.chain, model.values(v0 + step)[0], Q).points
        down = evaluate(model.chain, model.values(v0 - step)[0], Q).points
        np.testing.assert_allclose(blocks[:, :, c], ((up - down) / (2 * h)).reshape(7, 3),
                                   atol=1e-8)  # fmt: skip
    T = robokin.fk_batch(UR5, Q) @ transform(None, MARKER[0])
    np.testing.assert_allclose(points[:, 0], T[:, :3, 3], atol=1e-12)


def _random_blocks(seed: int, n: int = 40, r: int = 3, P: int = 5) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, r, P))


def test_greedy_scores_by_the_determinant_lemma_as_a_recomputation_would() -> None:
    blocks = _random_blocks(0)
    chosen = design.greedy(blocks, 6)
    ridge = design.RIDGE * float(np.sum(blocks**2)) / len(blocks)
    picked: list[int] = []
    for _ in range(6):

        def total(c: int) -> float:
            M = ridge * np.eye(5) + design.information(blocks, [*picked, c])
            return float(np.linalg.slogdet(M)[1])

        scores = [total(c) if c not in picked else -np.inf for c in range(len(blocks))]
        picked.append(int(np.argmax(scores)))
    assert chosen == picked
    assert len(set(chosen)) == 6


@pytest.mark.parametrize(
    ("seed", "r", "P", "k"),
    [(1, 3, 5, 4), (2, 3, 5, 4), (3, 6, 8, 3), (4, 3, 6, 2)],
    ids=["one-marker", "again", "two-markers", "every-pose-essential"],
)
def test_exchange_never_lowers_log_det_and_stops_at_a_local_optimum(
    seed: int, r: int, P: int, k: int
) -> None:
    blocks = _random_blocks(seed, n=30, r=r, P=P)
    start = list(np.random.default_rng(seed).choice(30, size=k, replace=False))
    before = design.log_det(blocks, start)
    assert np.isfinite(before)
    result = design.exchange(blocks, start)
    after = design.log_det(blocks, result.chosen)
    assert after >= before
    assert result.swaps > 0 and result.passes >= 2
    # no single swap improves it any more
    for pos, c in itertools.product(range(k), range(30)):
        if c in result.chosen:
            continue
        trial = list(result.chosen)
        trial[pos] = c
        assert design.log_det(blocks, trial) <= after + 1e-7


def _exchange_by_determinants(blocks: np.ndarray, start: list[int]) -> list[int]:
    """The exchange's rule, each swap scored by a determinant of its own: for each chosen
    pose in turn, the candidate whose swap raises log det M most, if by more than the
    tolerance; passes until one makes no swap."""
    chosen = list(start)
    while True:
        swapped = False
        for pos in range(len(chosen)):
            M = design.information(blocks, chosen)
            base = np.linalg.slogdet(M)[1]
            removed = M - blocks[chosen[pos]].T @ blocks[chosen[pos]]
            trial = removed + np.einsum("nrp,nrq->npq", blocks, blocks)
            sign, value = np.linalg.slogdet(trial)
            gain = np.where(sign > 0, value - base, -np.inf)
            gain[chosen] = -np.inf
            c = int(np.argmax(gain))
            if gain[c] > design.GAIN_TOLERANCE:
                chosen[pos], swapped = c, True
        if not swapped:
            return chosen


@pytest.mark.parametrize(("seed", "r", "P", "k"), [(7, 3, 8, 6), (8, 6, 10, 4)],
                         ids=["one-marker", "two-markers"])  # fmt: skip
def test_greedy_and_exchange_choose_as_determinants_would_over_thousands_of_candidates(
    seed: int, r: int, P: int, k: int
) -> None:
    # 2500 candidates: the one-BLAS-thread path, and enough swaps for the kept A M⁻¹ Aᵀ to
    # drift if its rank-r updates were wrong
    blocks = _random_blocks(seed, n=2500, r=r, P=P)
    start = design.greedy(blocks, k)
    ridge = design.RIDGE * float(np.sum(blocks**2)) / len(blocks)
    picked: list[int] = []
    for _ in range(k):
        M = ridge * np.eye(P) + design.information(blocks, picked)
        _, value = np.linalg.slogdet(M + np.einsum("nrp,nrq->npq", blocks, blocks))
        value[picked] = -np.inf
        picked.append(int(np.argmax(value)))
    assert start == picked
    worse = list(np.random.default_rng(seed).choice(2500, size=k, replace=False))
    result = design.exchange(blocks, worse)
    assert list(result.chosen) == _exchange_by_determinants(blocks, worse)
    assert result.swaps >= k // 2


@pytest.mark.parametrize(
    ("r", "P", "k"), [(3, 12, 10), (6, 12, 5)], ids=["one-marker", "two-markers"]
)
def test_exchange_scoring_poses_together_swaps_as_one_at_a_time(monkeypatch, r, P, k) -> None:
    # the swaps of the next chosen poses are prepared from one product over the candidates;
    # after a swap those of the others are stale, and using them would change the swaps
    blocks = _random_blocks(9, n=3000, r=r, P=P)
    start = list(np.random.default_rng(9).choice(3000, size=k, replace=False))
    together = design.exchange(blocks, start)
    monkeypatch.setattr(design, "_BATCH", 1)
    alone = design.exchange(blocks, start)
    assert together == alone
    assert together.swaps >= k and together.passes >= 3


@pytest.mark.parametrize("r", [3, 6], ids=["one-marker", "two-markers"])
def test_swap_gains_skip_only_candidates_below_the_tolerance(r: int) -> None:
    # Hadamard's bound spares most candidates the whole determinant; every gain it leaves
    # out must be one that could not pass the tolerance
    blocks = _random_blocks(14, n=4000, r=r, P=12)
    chosen = design.greedy(blocks, 24 // r)
    lev = leverages.Leverages(blocks, design.information(blocks, chosen))
    for i, removal in zip(chosen, leverages.removals(lev, chosen), strict=True):
        assert removal.safe
        Y = removal.product
        H = lev.G + np.einsum("akn,bkn->abn", Y, Y) + np.eye(r)[:, :, None]
        full = removal.log_S + np.linalg.slogdet(H.transpose(2, 0, 1))[1]
        gain = leverages.swap_gains(lev, removal, 0.0)
        kept = np.isfinite(gain)
        assert kept[i] and kept.sum() < len(blocks) // 2  # its own pose gains 0: kept
        np.testing.assert_allclose(gain[kept], full[kept], rtol=1e-12, atol=1e-12)
        assert np.all(full[~kept] < 0.0)


def test_closed_form_log_dets_are_lapacks() -> None:
    rng = np.random.default_rng(12)
    X = rng.normal(size=(500, 3, 4))
    H = X @ X.transpose(0, 2, 1) / 4.0 - 0.3 * np.eye(3)  # symmetric, some not positive
    sign, value = np.linalg.slogdet(H)
    assert 0 < np.sum(sign < 0) < 500
    got = leverages._log_dets(np.ascontiguousarray(H.transpose(1, 2, 0)))
    np.testing.assert_allclose(got[sign > 0], value[sign > 0], rtol=1e-12, atol=1e-12)
    assert np.all(got[sign < 0] == -np.inf)


def test_the_sliced_qr_keeps_the_gram_matrix_and_the_selection() -> None:
    rng = np.random.default_rng(13)
    J = rng.normal(size=(9000, 8))
    J[:, 5] = J[:, 1] - 2.0 * J[:, 3]  # absorbed by 1 and 3
    J[:, 6] = 0.0  # no effect
    R = poses._triangular(J)
    assert R.shape == (8, 8) and np.allclose(np.tril(R, -1), 0.0)
    np.testing.assert_allclose(R.T @ R, J.T @ J, rtol=0, atol=1e-10 * np.abs(J.T @ J).max())
    names = [f"p{k}" for k in range(8)]
    assert select(R, names, range(8)) == select(triangular(J), names, range(8))


def test_exchange_repairs_a_singular_start() -> None:
    blocks = _random_blocks(4, n=30)
    blocks[:4, :, 0] = 0.0  # the first four poses do not see parameter 0
    assert design.log_det(blocks, [0, 1, 2, 3]) == -np.inf
    result = design.exchange(blocks, [0, 1, 2, 3])
    assert np.isfinite(design.log_det(blocks, result.chosen))


def test_the_plans_exchange_only_raises_log_det() -> None:
    for table, k, params, markers in [(UR5, 12, UR5_PARAMS, MARKER), (ANTHRO, 3, None, None)]:
        plan = plan_poses(table, k, params, candidates=500, seed=3, markers=markers)
        assert plan.chosen.log_det >= plan.greedy_log_det


def test_indices_are_those_of_the_scaled_jacobian() -> None:
    blocks = _random_blocks(6, n=20, P=4)
    scale = np.array([1.0, 2.0, 0.5, 4.0])
    chosen = [0, 3, 5, 9]
    x = design.indices(blocks, chosen, scale, sigma=0.1)
    J = blocks[chosen].reshape(-1, 4)
    s = np.linalg.svd(J, compute_uv=False)
    assert x.log_det == pytest.approx(np.linalg.slogdet(J.T @ J)[1])
    assert x.condition_number == pytest.approx(s[0] / s[-1])
    assert x.min_singular_value == pytest.approx(s[-1])
    assert x.o1 == pytest.approx(np.prod(s) ** 0.25 / 2.0)
    unscaled = J * scale  # the blocks were the Jacobian divided by scale
    covariance = 0.01 * np.linalg.inv(unscaled.T @ unscaled)
    np.testing.assert_allclose(x.std_errors, np.sqrt(np.diag(covariance)), rtol=1e-10)


def test_every_pose_within_the_campaign_limits_and_above_the_table() -> None:
    limits = {2: (-2.0, -0.5), 3: (0.3, 1.5)}
    plan = plan_poses(UR5, 15, UR5_PARAMS, candidates=1000, seed=4, markers=MARKER,
                      limits=limits, keep_above=0.2)  # fmt: skip
    lower, upper = UR5.limits()
    assert np.all(plan.q >= lower) and np.all(plan.q <= upper)
    assert np.all((plan.q[:, 1] >= -2.0) & (plan.q[:, 1] <= -0.5))
    assert np.all((plan.q[:, 2] >= 0.3) & (plan.q[:, 2] <= 1.5))
    z = (robokin.fk_batch(UR5, plan.q) @ transform(None, MARKER[0]))[:, 2, 3]
    assert np.all(z > 0.2)
    assert plan.n_candidates == 1000  # refilled after dropping the low ones


def test_plan_refuses_impossible_requests() -> None:
    with pytest.raises(CalibrationError, match="too few for the 25 identifiable"):
        plan_poses(UR5, 8, UR5_PARAMS, candidates=300, markers=MARKER)
    with pytest.raises(CalibrationError, match="exclude every pose"):
        plan_poses(UR5, 15, UR5_PARAMS, candidates=300, markers=MARKER, limits={1: (7.0, 8.0)})
    with pytest.raises(CalibrationError, match="no pose within the limits keeps the marker"):
        plan_poses(UR5, 15, UR5_PARAMS, candidates=50, markers=MARKER, keep_above=2.0)
    # the library names its arguments (the command line its options, --candidates, --sigma)
    with pytest.raises(CalibrationError, match=r"^candidates must be at least 1, got 0"):
        plan_poses(UR5, 15, UR5_PARAMS, candidates=0, markers=MARKER)
    with pytest.raises(CalibrationError, match=r"^sigma must be positive and finite, got -1"):
        plan_poses(UR5, 15, UR5_PARAMS, candidates=300, sigma=-1.0, markers=MARKER)
    # a promised name no pose can identify (the marker sits on joint 6's axis)
    with pytest.raises(CalibrationError, match=r"joint6\.theta"):
        plan_poses(UR5, 15, ["joint6.theta", "joint2.a"], candidates=300)


# --- the command line ---------------------------------------------------------------------


def _poses(tmp_path: Path, *extra: str, name: str = "poses.csv") -> tuple[int, Path]:
    out = tmp_path / name
    defaults = {"-n": "15", "--params": "dh,world,marker", "--marker": "30,-20,80",
                "--units": "mm", "--candidates": "500"}  # fmt: skip
    # a single-valued option is given once (twice is refused): extra replaces the default
    kept = [part for flag, value in defaults.items() if flag not in extra
            for part in (flag, value)]  # fmt: skip
    argv = ["poses", "ur5", *kept, *extra, "-o", str(out)]
    return main(argv), out


def test_same_seed_same_file_and_the_file_reads_back(tmp_path: Path, capsys) -> None:
    status, first = _poses(tmp_path, "--seed", "5", "--angles", "deg", name="a.csv")
    assert status == 0
    shown = capsys.readouterr().out
    assert "planned" in shown and "joint2.a" in shown and "wrote 15 poses" in shown
    status, second = _poses(tmp_path, "--seed", "5", "--angles", "deg", name="b.csv")
    assert status == 0
    assert first.read_bytes() == second.read_bytes()
    status, third = _poses(tmp_path, "--seed", "6", "--angles", "deg", name="c.csv")
    assert first.read_bytes() != third.read_bytes()
    assert first.read_text().splitlines()[0] == "index,q1,q2,q3,q4,q5,q6"
    back = read_poses(first, UR5, angles="deg")
    plan = plan_poses(UR5, 15, UR5_PARAMS, candidates=500, seed=5, markers=MARKER)
    np.testing.assert_allclose(back.q, plan.q, atol=1e-12)
    np.testing.assert_array_equal(back.index, np.arange(15))


def test_json_output(tmp_path: Path, capsys) -> None:
    status, out = _poses(tmp_path, "--json", "--sigma", "0.1")
    assert status == 0
    data = json.loads(capsys.readouterr().out)
    assert data["n_poses"] == 15 and data["sigma"] == pytest.approx(1e-4)
    assert data["markers"] == [pytest.approx([0.03, -0.02, 0.08])]
    planned, random = data["planned"], data["random"]
    assert set(planned["std_errors"]) == set(data["params"])
    assert random["n_sets"] == 200
    assert planned["log_det"] >= data["greedy_log_det"]
    assert planned["log_det"] > random["log_det"]
    np.testing.assert_allclose(read_poses(out, UR5).q, data["poses"], atol=1e-12)


def test_limits_from_a_file_and_the_command_line(tmp_path: Path) -> None:
    within = tmp_path / "cell.toml"
    within.write_text('# the cell\njoint2 = [-120, -30]\njoint3 = ["-90", 90]\n')
    status, out = _poses(tmp_path, "--angles", "deg", "--within", str(within),
                         "--limits", "joint3=10,80", "--keep-above", "100")  # fmt: skip
    assert status == 0
    q = read_poses(out, UR5, angles="deg").q
    assert np.all((np.degrees(q[:, 1]) >= -120) & (np.degrees(q[:, 1]) <= -30))
    assert np.all((np.degrees(q[:, 2]) >= 10) & (np.degrees(q[:, 2]) <= 80))
    z = (robokin.fk_batch(UR5, q) @ transform(None, MARKER[0]))[:, 2, 3]
    assert np.all(z > 0.1)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["-n", "5"], "too few for the 25 identifiable parameters: ask for at least 9"),
        (["--candidates", "0"], "--candidates must be at least 1"),
        (["--limits", "joint2=1,0"], "the lower is above the upper"),
        (["--limits", "joint2=400,500"], "exclude every pose"),
        (["--limits", "joint9=0,1"], "ur5 has joints 1 to 6"),
        (["--limits", "joint2=0,1", "--limits", "joint2=0,2"], "joint2 is given twice"),
        (["--keep-above", "5000"], "no pose within the limits keeps the marker above 5 m"),
        (["--sigma", "0"], "--sigma must be positive"),
        (["--params", "joint7.a"], "ur5 has joints 1 to 6"),
    ],
)
def test_bad_input_exits_2_with_one_line_and_writes_nothing(
    tmp_path: Path, capsys, extra: list[str], message: str
) -> None:
    status, out = _poses(tmp_path, *extra, "--angles", "deg")
    err = capsys.readouterr().err
    assert status == 2
    assert err.count("\n") == 1 and err.startswith("robokin: error: ")
    assert message in err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_a_bad_limits_file_names_its_line(tmp_path: Path, capsys) -> None:
    within = tmp_path / "cell.toml"
    within.write_text("joint2 = [-1, 1]\n\nelbow = [0, 1]\n")
    status, out = _poses(tmp_path, "--within", str(within))
    err = capsys.readouterr().err
    assert status == 2 and f"{within}:3: limits: expected jointK" in err
    assert not out.exists()


# --- pose files and simulate --poses ------------------------------------------------------


def test_pose_file_round_trip_in_every_unit(tmp_path: Path) -> None:
    prp = robokin.load_table("prp")
    q = np.random.default_rng(8).uniform(*prp.limits(), size=(5, 3))
    for units, angles in itertools.product(("m", "mm"), ("rad", "deg")):
        text = poses_csv(q, prp, units=units, angles=angles)
        rows = [line.split(",") for line in text.splitlines()[1:]]
        revolute_value = float(rows[0][2])  # joint 2 is revolute, joints 1 and 3 prismatic
        expected = np.degrees(q[0, 1]) if angles == "deg" else q[0, 1]
        assert revolute_value == pytest.approx(expected)
        assert float(rows[0][1]) == pytest.approx(q[0, 0] * (1000 if units == "mm" else 1))
        path = tmp_path / f"poses-{units}-{angles}.csv"
        path.write_text(text)
        np.testing.assert_allclose(read_poses(path, prp, units=units, angles=angles).q, q,
                                   atol=1e-12)  # fmt: skip


@pytest.mark.parametrize(
    ("text", "line", "message"),
    [
        ("index,q1,q2,q3\n0,1,2,3\n1,1,x,3\n", 3, "column q2: 'x' is not a number"),
        ("index,q1,q2,q3\n0,1,2,3\n0,1,2,3\n", 3, "index 0 repeats the pose on line 2"),
        ("index,q1,q2\n0,1,2\n", 1, "missing column 'q3'"),
        ("q1,q2,q3,q4\n0,1,2,3\n", 1, "q4 but anthropomorphic has 3 joints"),
        ("# made by hand\nq1,q2,q3\n0,1\n", 3, "ragged row"),
        ("q1,q2,q3\n0,1,inf\n", 2, "'inf' is not a finite number"),
        ("index,q1,q2,q3\n0.5,1,2,3\n", 2, "index '0.5' is not a whole number"),
        ("q1,q2,q3\n", 1, "no poses"),
        ("", 1, "empty file"),
    ],
)
def test_pose_file_errors_name_the_line(tmp_path: Path, text: str, line: int, message: str) -> None:
    path = tmp_path / "poses.csv"
    path.write_text(text)
    with pytest.raises(MeasurementError, match=message) as info:
        read_poses(path, ANTHRO)
    assert info.value.file == str(path) and info.value.line == line


def test_simulate_measures_the_planned_poses(tmp_path: Path, capsys) -> None:
    poses = tmp_path / "poses.csv"
    poses.write_text("index,q2,q1,q3,note\n4,10,20,30,a\n9,-10,0,90,b\n")
    out = tmp_path / "m.csv"
    argv = ["simulate", "anthropomorphic", "--poses", str(poses), "--angles", "deg",
            "--noise", "0", "-o", str(out)]  # fmt: skip
    assert main(argv) == 0
    assert "wrote 2 samples" in capsys.readouterr().out
    m = robokin.read_measurements(out, ANTHRO, angles="deg")
    np.testing.assert_array_equal(m.index, [4, 9])
    np.testing.assert_allclose(m.q, np.radians([[20, 10, 30], [0, -10, 90]]), atol=1e-12)
    np.testing.assert_allclose(m.x, robokin.fk_batch(ANTHRO, m.q)[:, :3, 3], atol=1e-9)
    # -n and --poses exclude each other; a bad poses file is one line, nothing written
    assert main([*argv[:-2], "-n", "3", "-o", str(tmp_path / "x.csv")]) == 2
    assert "give -n N or --poses" in capsys.readouterr().err
    poses.write_text("q1,q2,q3\n0,0,zero\n")
    assert main([*argv[:-1], str(tmp_path / "y.csv")]) == 2
    assert f"{poses}:2: column q3: 'zero' is not a number" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "y.csv").exists()
