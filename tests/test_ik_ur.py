"""The UR geometry's closed form: eight solutions that reach the target and include the
configuration it came from, on the UR5 and on random tables of that geometry; singular
configurations; which tables have the geometry; and robokin.ik using it, exactly or as starts
for a calibrated UR and a URDF UR."""

from __future__ import annotations

import csv
import logging
import math
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

import robokin
from robokin.calibration.simulation import perturb
from robokin.cli import main
from robokin.inverse import closed_form_ur
from robokin.inverse.arm import arm_from_table, arm_from_urdf
from robokin.inverse.closed_form_ur import arm_geometry, geometry, shape_problem, solutions
from robokin.model.spatial import invert, matrix_to_rpy, rpy_to_matrix, transform

UR5 = robokin.load_table("ur5")
ROOT = Path(__file__).resolve().parents[1]


def _ur5_urdf() -> Path:
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed (pip install -e '.[test]')")
    robots = "cmeel.prefix/share/example-robot-data/robots"
    return Path(str(dist.locate_file(f"{robots}/ur_description/urdf/ur5_robot.urdf")))


def _random_ur_table(tmp_path: Path, seed: int, limits: str = "[-6.2831853, 6.2831853]",
                     shoulder: bool = True) -> robokin.Table:  # fmt: skip
    """A table of the UR geometry with random lengths, offsets, alpha signs, base and tool
    (and ``a_1``, ``a_4``, ``a_6``, ``alpha_6``, ``d_2``, ``d_3``, which it allows)."""
    rng = np.random.default_rng(seed)
    sign = rng.choice([-1.0, 1.0], size=3).tolist()
    alpha = [sign[0] * math.pi / 2, 0.0, 0.0, sign[1] * math.pi / 2, sign[2] * math.pi / 2,
             rng.uniform(-math.pi, math.pi)]  # fmt: skip
    a = [rng.uniform(-0.1, 0.1), *(rng.choice([-1, 1], 2) * rng.uniform(0.2, 0.6, 2)).tolist(),
         rng.uniform(-0.05, 0.05), 0.0, rng.uniform(-0.05, 0.05)]  # fmt: skip
    d = rng.uniform(-0.2, 0.2, size=6).tolist()
    if not shoulder:  # D = d_2 + d_3 + d_4 = 0 and a_1 = a_4 = 0: the shoulder can be singular
        d[3], a[0], a[3] = -d[1] - d[2], 0.0, 0.0
    theta = rng.uniform(-math.pi, math.pi, size=6).tolist()
    text = 'name = "ur_random"\nconvention = "standard"\n'
    for i in range(6):
        text += (f'\n[[joints]]\ntype = "revolute"\na = {a[i]!r}\nalpha = {alpha[i]!r}\n'
                 f"d = {d[i]!r}\ntheta = {theta[i]!r}\nlimits = {limits}\n")  # fmt: skip
    for part in ("base", "tool"):
        xyz, rpy = rng.uniform(-0.3, 0.3, 3).tolist(), rng.uniform(-1.0, 1.0, 3).tolist()
        text += f"\n[{part}]\nxyz = {xyz}\nrpy = {rpy}\n"
    path = tmp_path / f"ur_random_{seed}.toml"
    path.write_text(text)
    return robokin.load_table(path)


def _wrapped(x: np.ndarray) -> np.ndarray:
    return (x + math.pi) % (2.0 * math.pi) - math.pi


def _check_solutions(table: robokin.Table, Q: np.ndarray, S: np.ndarray) -> None:
    """Every solution that exists puts tool0 at the target; one of them is ``Q`` itself."""
    T = robokin.fk_batch(table, Q)
    exists = ~np.isnan(S).any(axis=2)
    assert exists.sum(axis=1).min() >= 2 and exists.mean() > 0.7
    for s in range(8):
        rows = exists[:, s]
        reached = robokin.fk_batch(table, S[rows, s])
        np.testing.assert_allclose(reached, T[rows], atol=1e-9, rtol=0)
    gap = np.abs(_wrapped(S - Q[:, None])).max(axis=2)
    assert np.nanmin(gap, axis=1).max() < 1e-9
    # eight different configurations where all exist, not one found eight times
    full = np.flatnonzero(exists.all(axis=1))
    for k in full[:20]:
        pairs = [np.abs(_wrapped(S[k, i] - S[k, j])).max() for i in range(8) for j in range(i)]
        assert min(pairs) > 1e-6


def test_eight_solutions_of_the_ur5() -> None:
    Q = np.random.default_rng(1).uniform(-math.pi, math.pi, size=(300, 6))
    S = solutions(UR5, robokin.fk_batch(UR5, Q))
    assert S.shape == (300, 8, 6)
    _check_solutions(UR5, Q, S)
    finite = S[~np.isnan(S)]
    assert finite.min() >= -math.pi and finite.max() < math.pi  # within ±2π: in [-π, π)


@pytest.mark.parametrize("seed", [2, 3, 4, 5])
def test_eight_solutions_of_random_ur_tables(seed: int, tmp_path: Path) -> None:
    table = _random_ur_table(tmp_path, seed)
    assert shape_problem(table) is None
    Q = np.random.default_rng(seed + 10).uniform(-math.pi, math.pi, size=(200, 6))
    _check_solutions(table, Q, solutions(table, robokin.fk_batch(table, Q)))


def test_solutions_for_a_driven_marker_and_limits_by_turns(tmp_path: Path) -> None:
    table = _random_ur_table(tmp_path, 6, limits='["-pi / 2", "3 * pi / 2"]')
    marker = transform(rpy_to_matrix([0.3, -0.2, 0.1]), [0.03, -0.02, 0.08])
    Q = np.random.default_rng(7).uniform(-math.pi / 2, 3 * math.pi / 2, size=(50, 6))
    S = solutions(table, robokin.fk_batch(table, Q) @ marker, marker)
    assert np.nanmin(np.abs(S - Q[:, None]).max(axis=2), axis=1).max() < 1e-9
    finite = S[~np.isnan(S)]
    assert finite.min() >= -math.pi / 2 and finite.max() <= 3 * math.pi / 2


def _singular(table: robokin.Table, Q: np.ndarray) -> None:
    """No exception; every answer finite or NaN; the finite ones reach the target."""
    T = robokin.fk_batch(table, Q)
    S = solutions(table, T)
    assert not np.isinf(S).any()
    for k in range(len(Q)):
        rows = np.flatnonzero(~np.isnan(S[k]).any(axis=1))
        assert rows.size, k
        reached = robokin.fk_batch(table, S[k, rows])
        np.testing.assert_allclose(reached, np.repeat(T[k : k + 1], rows.size, 0), atol=1e-9)
    result = robokin.ik(table, T, start=Q)
    assert result.converged.all()


def test_wrist_singular_and_straight_elbow_give_finite_answers() -> None:
    rng = np.random.default_rng(8)
    Q = rng.uniform(-math.pi, math.pi, size=(12, 6))
    Q[:4, 4] = 0.0  # q5 = 0: axes 4 and 6 in line
    Q[4:8, 4] = math.pi
    Q[8:, 2] = 0.0  # the elbow straight
    _singular(UR5, Q)


def _wrist_offset(table: robokin.Table, Q: np.ndarray) -> np.ndarray:
    """The wrist point's distance from the base's z axis less ``|D|``: 0 where singular."""
    g = geometry(table)
    assert g is not None
    T06 = invert(g.T_base) @ robokin.fk_batch(table, Q) @ invert(g.T_tool)
    p = T06[:, :3, 3] - g.d[5] * T06[:, :3, 2]
    return np.hypot(p[:, 0], p[:, 1]) - abs(g.d[1] + g.d[2] + g.d[3])


def test_shoulder_singular_gives_finite_answers(tmp_path: Path) -> None:
    # links 2 and 3 straight up and theta_2 + theta_3 + theta_4 = 0: the wrist point at the
    # distance D from the base's axis (the UR5), or on it where D = 0 (q1 then free)
    Q = np.random.default_rng(9).uniform(-math.pi, math.pi, size=(6, 6))
    Q[:, 1:4] = [-math.pi / 2, 0.0, math.pi / 2]
    assert np.abs(_wrist_offset(UR5, Q)).max() < 1e-12
    _singular(UR5, Q)
    table = _random_ur_table(tmp_path, 10, shoulder=False)
    Q2 = Q - np.array([r.theta for r in table.rows()])
    assert np.abs(_wrist_offset(table, Q2)).max() < 1e-12
    _singular(table, Q2)


def test_out_of_reach_is_nan() -> None:
    far = transform(None, [2.0, 0.0, 0.3])[None]
    assert np.isnan(solutions(UR5, far)).all()
    inside = transform(None, [0.0, 0.0, 0.089159])[None]  # at the shoulder: the wrist can't
    assert not np.isinf(solutions(UR5, inside)).any()


# ---------------------------------------------------------------------------- which tables


def test_detection_refuses_other_tables_with_a_reason(tmp_path: Path) -> None:
    assert shape_problem(UR5) is None
    puma = robokin.load_table(ROOT / "data" / "puma560.toml")
    cases = {
        "anthropomorphic": (robokin.load_table("anthropomorphic"), "six revolute joints"),
        "puma560": (puma, "alpha_"),
        "alpha_2": (UR5.with_joint_field(1, "alpha", 1e-3), "alpha_2 = 0"),
        "alpha_5": (UR5.with_joint_field(4, "alpha", -math.pi / 2 + 1e-9), "alpha_5 = ±pi/2"),
        "a_5": (UR5.with_joint_field(4, "a", 0.01), "a_5 = 0"),
        "a_3": (UR5.with_joint_field(2, "a", 0.0), "a_2 and a_3 nonzero"),
        "placement": (UR5.with_joint_placement(2, [1e-4, 0, 0, 0, 0, 0]), "placement"),
    }
    for name, (table, reason) in cases.items():
        problem = shape_problem(table)
        assert problem is not None and reason in problem and "\n" not in problem, name
        with pytest.raises(robokin.TargetError, match="no closed form"):
            solutions(table, np.eye(4)[None])
    # within 1e-12 is the geometry; a calibrated UR is near it, a PUMA is not
    assert shape_problem(UR5.with_joint_field(4, "alpha", -math.pi / 2 + 1e-13)) is None
    calibrated = perturb(UR5, 0.0005, 0.0005, seed=3).with_joint_placement(1, [1e-3] * 6)
    near = geometry(calibrated, near=True)
    assert geometry(calibrated) is None and near is not None and not near.exact
    assert 1e-4 < near.deviation < 0.01
    assert geometry(puma, near=True) is None


def test_the_urdf_ur5_chain_is_near_the_geometry() -> None:
    arm = arm_from_urdf(_ur5_urdf())
    g = arm_geometry(arm)
    assert g is not None and not g.exact  # a recovered table: starts, never the answer
    assert (g.s1, g.s4, g.s5) == (-1.0, -1.0, 1.0)  # its axes: the signs of UR's flipped
    assert arm_geometry(arm_from_table(robokin.load_table("rrrr"))) is None


# ---------------------------------------------------------------------------- robokin.ik


def _configurations(count: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-math.pi, math.pi, size=(count, 6))


def test_ik_on_the_ur5_takes_the_solution_nearest_the_start(caplog) -> None:
    Q = _configurations(200, 11)
    T = robokin.fk_batch(UR5, Q)
    start = Q + np.random.default_rng(12).normal(0.0, 0.02, Q.shape)
    with caplog.at_level(logging.DEBUG, logger="robokin.inverse.closed_form_ur"):
        result = robokin.ik(UR5, T, start=start, iterations=0, restarts=0)
    assert "ik: closed form (UR geometry" in caplog.text
    # no solver step at all: the closed form alone reaches every target, at its own branch
    assert result.converged.all() and result.error_rot is not None
    assert result.error_pos.max() <= 1e-9 and result.error_rot.max() <= 1e-9
    np.testing.assert_allclose(result.q, Q, atol=1e-9)
    # from the middle of the limits (q = 0) every target is met too, nearest q = 0
    cold = robokin.ik(UR5, T, iterations=0, restarts=0)
    assert cold.converged.all()
    S = solutions(UR5, T)
    norms = np.linalg.norm(np.where(np.isnan(S), np.inf, S), axis=2).min(axis=1)
    assert np.all(np.linalg.norm(cold.q, axis=1) <= norms + 1e-9)


def test_ik_through_frames_on_a_random_ur_table(tmp_path: Path) -> None:
    table = _random_ur_table(tmp_path, 13, limits='["-pi", "pi"]')
    world = transform(rpy_to_matrix([0.0, 0.1, 0.5]), [1.0, 0.2, 0.3])
    marker = transform(rpy_to_matrix([0.2, 0.0, -0.3]), [0.03, -0.02, 0.08])
    Q = _configurations(100, 14) * 0.9
    T = world @ robokin.fk_batch(table, Q) @ marker
    frames = {"world": world, "marker": marker}
    result = robokin.ik(table, T, start=Q + 0.01, frames=frames, iterations=0, restarts=0)
    assert result.converged.all()
    np.testing.assert_allclose(result.q, Q, atol=1e-9)


def test_a_calibrated_ur_is_solved_from_the_nominal_closed_form(caplog, monkeypatch) -> None:
    truth = perturb(UR5, 0.001, 0.001, seed=15)
    for joint in range(6):
        truth = truth.with_joint_placement(joint, [2e-4, -1e-4, 3e-4, 1e-3, -5e-4, 2e-4])
    Q = _configurations(300, 16)
    T = robokin.fk_batch(truth, Q)
    with caplog.at_level(logging.DEBUG, logger="robokin.inverse.closed_form_ur"):
        seeded = robokin.ik(truth, T, iterations=10, restarts=0)
    assert "nominal closed form as starts" in caplog.text
    assert seeded.converged.mean() >= 0.95
    # the same ten steps from the middle of the limits, without the closed form: most miss
    monkeypatch.setattr(closed_form_ur, "arm_geometry", lambda arm: None)
    unseeded = robokin.ik(truth, T, iterations=10, restarts=0)
    assert unseeded.converged.mean() < 0.5
    monkeypatch.undo()
    # with the restarts, every target (the few near a singular wrist or elbow too)
    full = robokin.ik(truth, T)
    assert full.converged.all() and full.error_rot is not None
    assert full.error_rot.max() <= 1e-9


def test_the_urdf_ur5_is_solved_from_its_closed_form_in_few_steps() -> None:
    path = _ur5_urdf()
    arm = arm_from_urdf(path)
    Q = _configurations(100, 17) * np.array([1, 1, 0.95, 1, 1, 1])  # elbow within ±π
    T = np.array([arm.tip_pose(q) for q in Q])
    result = robokin.ik(path, T, iterations=3, restarts=0)
    assert result.converged.all()
    assert result.error_pos.max() <= 1e-9


def test_position_targets_keep_the_iterative_solver(caplog) -> None:
    Q = _configurations(20, 18)
    P = robokin.fk_batch(UR5, Q)[:, :3, 3]
    with caplog.at_level(logging.DEBUG, logger="robokin.inverse.closed_form_ur"):
        result = robokin.ik(UR5, P, start=Q + 0.05)
    assert result.converged.all() and "closed form" not in caplog.text


def _target_file(path: Path, T: np.ndarray) -> Path:
    """A targets CSV of one full pose ``T`` (x, y, z, roll, pitch, yaw) at ``path``."""
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["x", "y", "z", "roll", "pitch", "yaw"])
        writer.writerow([*map(repr, T[:3, 3].tolist()), *map(repr, matrix_to_rpy(T[:3, :3]))])
    return path


def test_cli_all_solutions_of_full_poses(tmp_path: Path, capsys) -> None:
    q = np.array([0.4, -1.2, 1.1, -0.5, 0.9, 0.3])
    T = robokin.fk(UR5, q)
    targets = _target_file(tmp_path / "t.csv", T)
    out = tmp_path / "s.csv"
    assert main(["ik", "ur5", "--targets", str(targets), "--all-solutions", "-o", str(out)]) == 0
    with out.open() as handle:
        rows = list(csv.DictReader(handle))
    assert [r["solution"] for r in rows] == [str(s) for s in range(1, 9)]
    S = np.array([[float(r[f"q{i}"]) for i in range(1, 7)] for r in rows])
    np.testing.assert_allclose(robokin.fk_batch(UR5, S), np.repeat(T[None], 8, 0), atol=1e-9)
    assert np.abs(S - q).max(axis=1).min() < 1e-9
    assert all(r["converged"] == "true" for r in rows)
    assert "8 solutions within the limits (1 targets reached)" in capsys.readouterr().out


def test_cli_all_solutions_of_a_urdf_ur(tmp_path: Path, capsys) -> None:
    """A URDF UR (example-robot-data's ur5): the nominal geometry's eight solutions, each
    polished on the URDF's own chain, all distinct and within 1e-9 by Pinocchio; a URDF
    without the geometry (the Panda) is refused in one line."""
    path = _ur5_urdf()
    arm = arm_from_urdf(path)
    q = np.array([0.4, -1.2, 1.1, -0.5, 0.9, 0.3])
    T = invert(arm.T_root_base) @ arm.tip_pose(q)
    targets = _target_file(tmp_path / "t.csv", T)
    out = tmp_path / "s.csv"
    argv = ["ik", str(path), "--targets", str(targets), "--all-solutions", "-o", str(out)]
    assert main(argv) == 0
    with out.open() as handle:
        rows = list(csv.DictReader(handle))
    assert [r["solution"] for r in rows] == [str(s) for s in range(1, 9)]
    assert all(r["converged"] == "true" for r in rows)
    S = np.array([[float(r[f"q{i}"]) for i in range(1, 7)] for r in rows])
    for s in S:
        reached = invert(arm.T_root_base) @ arm.tip_pose(s)
        np.testing.assert_allclose(reached, T, rtol=0, atol=1e-9)
    assert np.abs(S - q).max(axis=1).min() < 1e-9
    gaps = [np.abs(S[i] - S[j]).max() for i in range(8) for j in range(i)]
    assert min(gaps) > 1e-3
    assert "8 solutions within the limits (1 targets reached)" in capsys.readouterr().out
    panda = path.parents[2] / "panda_description" / "urdf" / "panda.urdf"
    argv[1] = str(panda)
    assert main([*argv, "--tip", "panda_link8"]) == 2
    assert "UR geometry (a table or a URDF)" in capsys.readouterr().err
