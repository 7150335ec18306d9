"""Inverse kinematics: round trips through forward kinematics, redundancy, set-up frames, the
closed form, unreachable targets and the command line's files."""

from __future__ import annotations

import csv
import json
import math
from importlib import metadata
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import robokin
from robokin.cli import main
from robokin.inverse.arm import Arm, arm_from_table, arm_from_urdf
from robokin.inverse.closed_form import solutions
from robokin.inverse.solve import as_targets, ik
from robokin.kinematics.chain_kernels import chain_kinematics
from robokin.model.spatial import invert, matrix_to_rpy, rpy_to_matrix, transform
from robokin.urdf.to_dh import urdf_to_table

PANDA = "panda_description/urdf/panda.urdf"
PANDA_TIP = "panda_hand_tcp"


def _robot(relative: str) -> Path:
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed (pip install -e '.[test]')")
    return Path(str(dist.locate_file(f"cmeel.prefix/share/example-robot-data/robots/{relative}")))


def _arm(name: str) -> Arm:
    if name == "panda-urdf":
        return arm_from_urdf(_robot(PANDA), tip=PANDA_TIP)
    if name == "panda-dh":
        return arm_from_table(urdf_to_table(_robot(PANDA), tip=PANDA_TIP).table)
    return arm_from_table(robokin.load_table(name))


def _configurations(arm: Arm, count: int, seed: int, margin: float = 0.1) -> np.ndarray:
    """Random configurations well inside the limits (revolute ranges cut to ±π)."""
    rng = np.random.default_rng(seed)
    lo = np.maximum(arm.lower, np.where(arm.revolute, -math.pi, -np.inf))
    hi = np.minimum(arm.upper, np.where(arm.revolute, math.pi, np.inf))
    span = hi - lo
    return rng.uniform(lo + margin * span, hi - margin * span, size=(count, arm.n))


def _poses(arm: Arm, Q: np.ndarray) -> np.ndarray:
    """Tip poses in the chain's base link, one Pinocchio call per configuration."""
    return np.array([invert(arm.T_root_base) @ arm.tip_pose(q) for q in Q])


ARMS = ["anthropomorphic", "rrrr", "prp", "ur5", "panda-urdf", "panda-dh"]


# ---------------------------------------------------------------------------- the chain


@pytest.mark.parametrize("backend", ["numpy", "numba"])
@pytest.mark.parametrize("name", ARMS)
def test_batched_chain_is_pinocchios_frame_jacobian(name: str, backend: str) -> None:
    arm = _arm(name)
    Q = _configurations(arm, 8, seed=1, margin=0.0)
    T, J = chain_kinematics(arm.chain, Q, backend=backend)
    model, data = arm.model, arm.model.createData()
    frame = model.getFrameId(arm.tip)
    for k, q in enumerate(Q):
        expected = pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(J[k], expected, atol=1e-12)
        np.testing.assert_allclose(T[k], data.oMf[frame].homogeneous, atol=1e-12)


def test_panda_urdf_chain_is_the_urdfs_and_the_tables() -> None:
    """The URDF chain (fingers locked) and its recovered table put the tip at the same poses."""
    urdf, table = _arm("panda-urdf"), _arm("panda-dh")
    assert urdf.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    np.testing.assert_array_equal(urdf.lower, table.lower)
    Q = _configurations(urdf, 5, seed=2)
    np.testing.assert_allclose(_poses(urdf, Q), _poses(table, Q), atol=1e-9)


# ---------------------------------------------------------------------------- round trips


def _check_reaches(arm: Arm, result: robokin.IKResult, targets: np.ndarray) -> None:
    assert result.converged.all(), result.error_pos[~result.converged]
    reached = _poses(arm, result.q)
    P, R = as_targets(targets)
    np.testing.assert_allclose(reached[:, :3, 3], P, atol=1e-9, rtol=0)
    if R is not None:
        np.testing.assert_allclose(reached[:, :3, :3], R, atol=1e-9, rtol=0)
    assert np.all((result.q >= arm.lower) & (result.q <= arm.upper))


@pytest.mark.parametrize("name", ["ur5", "panda-urdf", "panda-dh"])
def test_full_pose_round_trip_from_a_perturbed_start(name: str) -> None:
    arm = _arm(name)
    Q = _configurations(arm, 40, seed=3)
    T = _poses(arm, Q)
    start = Q + np.random.default_rng(4).normal(0.0, 0.1, Q.shape)
    result = ik(arm, T, start=start)
    _check_reaches(arm, result, T)
    assert result.error_rot is not None and result.error_rot.max() <= 1e-9


@pytest.mark.parametrize("name", ["anthropomorphic", "rrrr", "prp", "ur5", "panda-dh"])
def test_position_round_trip_from_a_perturbed_start(name: str) -> None:
    arm = _arm(name)
    Q = _configurations(arm, 40, seed=5)
    P = _poses(arm, Q)[:, :3, 3]
    start = Q + np.random.default_rng(6).normal(0.0, 0.05, Q.shape)
    result = ik(arm, P, start=start)
    _check_reaches(arm, result, P)
    assert result.error_rot is None


def test_full_pose_from_the_middle_of_the_limits_needs_restarts_and_finds_them() -> None:
    """No start: q = 0 for the UR5, a singular configuration; every target is still met."""
    arm = _arm("ur5")
    T = _poses(arm, _configurations(arm, 200, seed=7, margin=0.0))
    _check_reaches(arm, ik(arm, T), T)


def test_the_api_takes_names_paths_and_rpy_rows(tmp_path: Path) -> None:
    table = robokin.load_table("ur5")
    q = np.array([0.3, -1.2, 1.1, -0.4, 1.3, 0.2])
    T = robokin.fk(table, q)
    row = np.r_[T[:3, 3], matrix_to_rpy(T[:3, :3])]
    by_name = robokin.ik("ur5", row, start=q + 0.05)
    by_table = robokin.ik(table, T, start=q + 0.05)
    np.testing.assert_allclose(by_name.q, by_table.q, atol=1e-9)
    np.testing.assert_allclose(robokin.fk(table, by_name.q[0]), T, atol=1e-9)
    with pytest.raises(robokin.RobokinError, match="targets must be"):
        robokin.ik("ur5", np.zeros((2, 5)))
    with pytest.raises(robokin.RobokinError, match="start must be"):
        robokin.ik("ur5", T, start=[0.0, 0.0])


# ---------------------------------------------------------------------------- redundancy


def test_redundant_3d_task_stays_nearest_the_start() -> None:
    """7 joints, 3-D task: the solution is no farther from the start than the configuration
    the target came from, and what is left of (q - start) is normal to the solution set."""
    arm = _arm("panda-dh")
    Q = _configurations(arm, 30, seed=8, margin=0.2)
    P = _poses(arm, Q)[:, :3, 3]
    start = Q + np.random.default_rng(9).normal(0.0, 0.15, Q.shape)
    start = np.clip(start, arm.lower, arm.upper)
    result = ik(arm, P, start=start)
    _check_reaches(arm, result, P)
    distance = np.linalg.norm(result.q - start, axis=1)
    assert np.all(distance <= np.linalg.norm(Q - start, axis=1) + 1e-12)
    _T, J = chain_kinematics(arm.chain, result.q)
    inside = np.all((result.q > arm.lower + 1e-6) & (result.q < arm.upper - 1e-6), axis=1)
    assert inside.sum() >= 20  # the first-order condition holds away from the limits
    for k in np.flatnonzero(inside):
        Jk = J[k, :3]
        along = (np.eye(7) - np.linalg.pinv(Jk) @ Jk) @ (result.q[k] - start[k])
        assert np.linalg.norm(along) < 1e-6 * max(distance[k], 1.0)


def test_redundant_start_on_a_solution_stays_there() -> None:
    arm = _arm("ur5")
    Q = _configurations(arm, 10, seed=10)
    result = ik(arm, _poses(arm, Q)[:, :3, 3], start=Q)
    np.testing.assert_allclose(result.q, Q, atol=1e-9)


# ---------------------------------------------------------------------------- set-up frames


def _setup() -> dict[str, dict[str, list]]:
    world = transform(rpy_to_matrix([0.1, -0.2, 2.5]), [1.5, -0.7, 0.3])
    marker = transform(rpy_to_matrix([0.3, 0.2, -0.1]), [0.02, -0.03, 0.11])
    return {"world": {"matrix": world.tolist()}, "marker": {"matrix": marker.tolist()}}


def _true_ur5() -> robokin.Table:
    """The UR5 with every a and d off by about a millimetre."""
    table = robokin.load_table("ur5")
    rng = np.random.default_rng(11)
    for i, row in enumerate(table.rows()):
        table = table.with_joint_field(i, "a", row.a + rng.normal(0.0, 1e-3))
        table = table.with_joint_field(i, "d", row.d + rng.normal(0.0, 1e-3))
    return table


def _instrument_targets(table: robokin.Table, Q: np.ndarray, frames: dict) -> np.ndarray:
    world = np.array(frames["world"]["matrix"])
    marker = np.array(frames["marker"]["matrix"])
    return np.array([world @ robokin.fk(table, q) @ marker for q in Q])


@pytest.mark.parametrize("task", ["position", "pose"])
def test_frames_true_model_reaches_instrument_targets_and_nominal_misses(task: str) -> None:
    truth, nominal = _true_ur5(), robokin.load_table("ur5")
    frames = _setup()
    Q = _configurations(arm_from_table(truth), 30, seed=12)
    T = _instrument_targets(truth, Q, frames)
    targets = T[:, :3, 3] if task == "position" else T
    start = Q + 0.05

    own = ik(truth, targets, start=start, frames=frames)
    assert own.converged.all()
    reached = _instrument_targets(truth, own.q, frames)
    np.testing.assert_allclose(reached[:, :3, 3], T[:, :3, 3], atol=1e-9, rtol=0)
    if task == "pose":
        np.testing.assert_allclose(reached[:, :3, :3], T[:, :3, :3], atol=1e-9, rtol=0)

    # The nominal model believes it gets there, except where a target near the UR5's
    # shoulder singularity (the wrist within d4 of the z0 axis) is out of its reach.
    planned = ik(nominal, targets, start=start, frames=frames)
    ok = planned.converged
    assert ok.sum() >= 25
    missed = _instrument_targets(truth, planned.q[ok], frames)[:, :3, 3] - T[ok, :3, 3]
    rms = math.sqrt(np.mean(np.sum(missed**2, axis=1)))
    assert rms > 1e-3


def test_frames_from_a_calibration_file_match_the_mapping(tmp_path: Path) -> None:
    frames = _setup()
    path = tmp_path / "calibration.json"
    # as robokin calibrate writes them: xyz, rpy and the matrix
    written = {
        name: {"xyz": np.array(f["matrix"])[:3, 3].tolist(),
               "rpy": list(matrix_to_rpy(np.array(f["matrix"])[:3, :3])), "matrix": f["matrix"]}
        for name, f in frames.items()
    }  # fmt: skip
    path.write_text(json.dumps({"rmse": 1.0, "frames": written}))
    table = robokin.load_table("ur5")
    T = _instrument_targets(table, np.array([[0.2, -1.0, 1.2, -0.3, 1.1, 0.4]]), frames)
    a = ik(table, T, start=[0.25, -1.0, 1.2, -0.3, 1.1, 0.4], frames=frames)
    b = ik(table, T, start=[0.25, -1.0, 1.2, -0.3, 1.1, 0.4], frames=path)
    np.testing.assert_array_equal(a.q, b.q)


# ---------------------------------------------------------------------------- the closed form


def test_four_closed_form_solutions_reach_the_target_and_the_solver_finds_each() -> None:
    table = robokin.load_table("anthropomorphic")
    arm = arm_from_table(table)
    Q = _configurations(arm, 20, seed=13)
    P = _poses(arm, Q)[:, :3, 3]
    S = solutions(table, P)
    assert not np.isnan(S).any()
    for k in range(len(P)):
        for s in range(4):
            np.testing.assert_allclose(robokin.fk(table, S[k, s])[:3, 3], P[k], atol=1e-12)
        # four different configurations, one of them the one the target came from
        gaps = [np.abs(S[k, a] - S[k, b]).max() for a in range(4) for b in range(a + 1, 4)]
        assert min(gaps) > 1e-6
        assert min(np.abs(S[k] - Q[k]).max(axis=1)) < 1e-9
    rng = np.random.default_rng(14)
    for s in range(4):
        start = S[:, s] + rng.normal(0.0, 0.05, S[:, s].shape)
        found = ik(table, P, start=start)
        assert found.converged.all()
        np.testing.assert_allclose(found.q, S[:, s], atol=1e-7)


def test_closed_form_with_a_base_offsets_and_a_planar_tool(tmp_path: Path) -> None:
    text = Path(robokin.load_table("anthropomorphic").source).read_text()
    third = '\n\n[[joints]]\ntype = "revolute"\na = "l3"'
    text = text.replace(f'theta = 0.0\nlimits = ["-pi", "pi"]{third}',
                        f'theta = 0.3\nlimits = ["-pi", "pi"]{third}')  # fmt: skip
    text += "\n[base]\nxyz = [0.1, 0.2, 0.3]\nrpy = [0.2, 0.1, 0.5]\n"
    text += "\n[tool]\nxyz = [0.4, -0.3, 0.0]\nrpy = [0.0, 0.7, 0.0]\n"
    path = tmp_path / "shifted.toml"
    path.write_text(text)
    table = robokin.load_table(path)
    assert table.rows()[1].theta == pytest.approx(0.3)
    Q = _configurations(arm_from_table(table), 10, seed=15)
    P = np.array([robokin.fk(table, q)[:3, 3] for q in Q])
    S = solutions(table, P)
    for k in range(len(P)):
        for s in range(4):
            np.testing.assert_allclose(robokin.fk(table, S[k, s])[:3, 3], P[k], atol=1e-12)


def test_no_closed_form_for_other_shapes() -> None:
    with pytest.raises(robokin.TargetError, match="no closed form"):
        solutions(robokin.load_table("ur5"), np.zeros((1, 3)))
    with pytest.raises(robokin.TargetError, match="no closed form"):
        solutions(robokin.load_table("prp"), np.zeros((1, 3)))


# ---------------------------------------------------------------------------- unreachable


def test_unreachable_targets_are_not_converged() -> None:
    table = robokin.load_table("prp")
    arm = arm_from_table(table)
    inside = _poses(arm, _configurations(arm, 2, seed=16))[:, :3, 3]
    beyond = [[10.0, 0.0, 0.0]]
    # joint 1 slides along z0 within [0, 1] m: a point 2 m up is outside the limits
    above = [inside[0] + [0.0, 0.0, 2.0]]
    result = ik(table, np.vstack([inside, beyond, above]))
    assert result.converged.tolist() == [True, True, False, False]
    assert np.all(result.error_pos[2:] > 0.1)
    assert np.all((result.q >= arm.lower) & (result.q <= arm.upper))
    assert np.isnan(solutions(robokin.load_table("anthropomorphic"), beyond)).all()


# ---------------------------------------------------------------------------- the command


def _write_targets(path: Path, header: list[str], rows: list[list]) -> Path:
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows([[repr(float(v)) if not isinstance(v, str) else v for v in r]
                          for r in rows])  # fmt: skip
    return path


def _read(path: Path) -> list[dict[str, str]]:
    with path.open() as handle:
        return list(csv.DictReader(handle))


def test_cli_full_pose_in_mm_and_degrees_with_starts(tmp_path: Path, capsys) -> None:
    table = robokin.load_table("ur5")
    Q = _configurations(arm_from_table(table), 4, seed=17)
    rows = []
    for k, q in enumerate(Q):
        T = robokin.fk(table, q)
        rpy = np.degrees(matrix_to_rpy(T[:3, :3]))
        rows.append([*(T[:3, 3] * 1000.0), *rpy, *np.degrees(q + 0.05), f"p{k}"])
    header = ["x", "y", "z", "roll", "pitch", "yaw", *(f"q{i}" for i in range(1, 7)), "note"]
    targets = _write_targets(tmp_path / "t.csv", header, rows)
    out = tmp_path / "j.csv"
    code = main(["ik", "ur5", "--targets", str(targets), "--units", "mm", "--angles", "deg",
                 "-o", str(out)])  # fmt: skip
    captured = capsys.readouterr()
    assert code == 0
    assert "4 targets (full pose), 4 converged" in captured.out
    assert captured.err.strip() == f"robokin: warning: {targets}: ignored columns: note"
    got = _read(out)
    assert list(got[0]) == ["index", *(f"q{i}" for i in range(1, 7)), "error_pos", "error_rot",
                            "converged"]  # fmt: skip
    q = np.radians([[float(r[f"q{i}"]) for i in range(1, 7)] for r in got])
    np.testing.assert_allclose(q, Q, atol=1e-8)  # the start's branch, so the same joints
    assert [r["converged"] for r in got] == ["true"] * 4
    assert [r["index"] for r in got] == ["0", "1", "2", "3"]


def test_cli_unreachable_rows_exit_1_with_one_line_each(tmp_path: Path, capsys) -> None:
    rows = [[7, 2.0, 1.0, 3.0], [8, 9.0, 0.0, 0.0], [9, 0.0, 12.0, 0.0]]
    targets = _write_targets(tmp_path / "t.csv", ["index", "x", "y", "z"], rows)
    out = tmp_path / "j.csv"
    code = main(["ik", "anthropomorphic", "--targets", str(targets), "-o", str(out)])
    captured = capsys.readouterr()
    assert code == 1
    assert "3 targets (3-D), 1 converged" in captured.out
    assert "2 not converged" in captured.out
    tail = "from the target"
    assert captured.err.splitlines() == [
        # the nearest point of reach: 4 m (l2 + l3) from the shoulder at (0, 0, 2)
        f"robokin: {targets}:3: index 8 not converged: {math.hypot(9, 2) - 4:.3g} m {tail}",
        f"robokin: {targets}:4: index 9 not converged: {math.hypot(12, 2) - 4:.3g} m {tail}",
    ]
    assert [r["converged"] for r in _read(out)] == ["true", "false", "false"]


def test_cli_all_solutions(tmp_path: Path, capsys) -> None:
    table = robokin.load_table("anthropomorphic")
    q = np.array([0.4, 0.7, -1.1])
    p = robokin.fk(table, q)[:3, 3]
    targets = _write_targets(tmp_path / "t.csv", ["x", "y", "z"], [list(p)])
    out = tmp_path / "j.csv"
    assert main(["ik", "anthropomorphic", "--targets", str(targets), "--all-solutions",
                 "-o", str(out)]) == 0  # fmt: skip
    got = _read(out)
    assert [r["solution"] for r in got] == ["1", "2", "3", "4"]
    Q = np.array([[float(r[f"q{i}"]) for i in (1, 2, 3)] for r in got])
    for qs in Q:
        np.testing.assert_allclose(robokin.fk(table, qs)[:3, 3], p, atol=1e-12)
    assert min(np.abs(Q - q).max(axis=1)) < 1e-12
    assert all(float(r["error_pos"]) < 1e-12 and r["converged"] == "true" for r in got)
    assert "4 solutions within the limits" in capsys.readouterr().out


def test_cli_frames_and_a_urdf(tmp_path: Path, capsys) -> None:
    frames = _setup()
    calibration = tmp_path / "calibration.json"
    calibration.write_text(json.dumps({"frames": frames}))
    arm = _arm("panda-urdf")
    Q = _configurations(arm, 3, seed=18)
    world, marker = (np.array(frames[k]["matrix"]) for k in ("world", "marker"))
    P = np.array([(world @ T @ marker)[:3, 3] for T in _poses(arm, Q)])
    header = ["x", "y", "z", *arm.joint_names]  # a URDF's joint names head the starts
    targets = _write_targets(
        tmp_path / "t.csv", header, [[*p, *q] for p, q in zip(P, Q, strict=True)]
    )
    out = tmp_path / "j.csv"
    code = main(["ik", str(_robot(PANDA)), "--tip", PANDA_TIP, "--targets", str(targets),
                 "--frames", str(calibration), "-o", str(out)])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    q = np.array([[float(r[f"q{i}"]) for i in range(1, 8)] for r in _read(out)])
    reached = np.array([(world @ T @ marker)[:3, 3] for T in _poses(arm, q)])
    np.testing.assert_allclose(reached, P, atol=1e-9)


_GOOD = "x,y,z\n1.0,1.0,3.0\n"
_BAD_TARGETS = {
    "no z": ("x,y\n1,2\n", "t.csv:1: missing column 'z'"),
    "not a number": ("x,y,z\n1,2,abc\n", "t.csv:2: column z: 'abc' is not a number"),
    "empty cell": ("x,y,z\n1,,3\n", "t.csv:2: column y: an empty cell"),
    "infinite": ("x,y,z\n1,2,inf\n", "t.csv:2: column z: 'inf' is not a finite number"),
    "ragged": ("x,y,z\n1,2,3\n1,2\n", "t.csv:3: ragged row"),
    "q4 of 3": ("x,y,z,q1,q2,q3,q4\n1,2,3,0,0,0,0\n", "t.csv:1: column q4: the arm has 3"),
    "some starts": ("x,y,z,q1,q3\n1,2,3,0,0\n", "t.csv:1: start columns without q2"),
    "part of rpy": ("x,y,z,roll\n1,2,3,0\n", "t.csv:1: orientation columns roll without"),
    "twice": ("x,y,z,x\n1,2,3,4\n", "t.csv:1: column 'x' appears twice"),
    "repeated index": ("index,x,y,z\n1,1,2,3\n1,1,2,3\n", "t.csv:3: index 1 repeats"),
    "no rows": ("# a comment\nx,y,z\n", "t.csv:2: no targets"),
    "empty": ("", "t.csv:1: empty file"),
    "quoted newline": ('x,y,z\n1,2,"3\n"\n', "t.csv:3: ragged row"),
}


@pytest.mark.parametrize("case", sorted(_BAD_TARGETS))
def test_cli_bad_targets_exit_2_one_line_nothing_written(case: str, tmp_path: Path,
                                                         capsys) -> None:  # fmt: skip
    text, message = _BAD_TARGETS[case]
    (tmp_path / "t.csv").write_text(text)
    out = tmp_path / "j.csv"
    code = main(["ik", "anthropomorphic", "--targets", str(tmp_path / "t.csv"), "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("robokin: error: ")
    assert message in err
    assert not out.exists()


_BAD_FRAMES = {
    "not json": ("{", "c.json:1: not JSON"),
    "no frames": ('{"rmse": 1}', "c.json: no 'frames'"),
    "no marker": ('{"frames": {"world": {"matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}}',
                  "frames: no 'marker'"),
    "3x3": ('{"frames": {"world": [[1,0,0],[0,1,0],[0,0,1]], "marker": [[1,0,0],[0,1,0],[0,0,1]]}}',
            "frames.world: not a 4×4 matrix"),
    "scaled": ('{"frames": {\n"world": {"matrix": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]},'
               '\n"marker": {"matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}}',
               "c.json:2: frames.world: not a rigid transform"),
    "mirror": ('{"frames": {"world": {"matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]},'
               '\n"marker": {"matrix": [[1,0,0,0],[0,1,0,0],[0,0,-1,0],[0,0,0,1]]}}}',
               "c.json:2: frames.marker: not a rigid transform"),
    "xyz off": ('{"frames": {"world": {"xyz": [0, 0, 1], "rpy": [0, 0, 0], "matrix": '
                '[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}, "marker": {"xyz": [0, 0, 0], '
                '"rpy": [0, 0, 0]}}}', "frames.world: its xyz and rpy disagree with its matrix"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(_BAD_FRAMES))
def test_cli_bad_frames_exit_2(case: str, tmp_path: Path, capsys) -> None:
    text, message = _BAD_FRAMES[case]
    (tmp_path / "c.json").write_text(text)
    (tmp_path / "t.csv").write_text(_GOOD)
    out = tmp_path / "j.csv"
    code = main(["ik", "anthropomorphic", "--targets", str(tmp_path / "t.csv"),
                 "--frames", str(tmp_path / "c.json"), "-o", str(out)])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and message in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["ur5", "--all-solutions"], "no closed form"),
        (["anthropomorphic", "--tip", "tool0"], "--tip is for URDF models"),
        (["no-such-arm"], "no-such-arm"),
    ],
)
def test_cli_bad_options_exit_2(argv: list[str], message: str, tmp_path: Path, capsys) -> None:
    (tmp_path / "t.csv").write_text(_GOOD)
    out = tmp_path / "j.csv"
    code = main(["ik", *argv, "--targets", str(tmp_path / "t.csv"), "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and message in err
    assert not out.exists()


def test_import_robokin_cli_stays_light() -> None:
    import subprocess
    import sys

    code = ("import sys; from robokin.cli import build_parser; build_parser();"
            " print('numpy' in sys.modules or 'pinocchio' in sys.modules)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_readme_example_file(tmp_path: Path, capsys) -> None:
    """data/ur5_targets.csv (the README's example): three poses met, the fourth beyond reach."""
    targets = Path(__file__).resolve().parents[1] / "data" / "ur5_targets.csv"
    out = tmp_path / "joints.csv"
    code = main(["ik", "ur5", "--targets", str(targets), "--angles", "deg", "-o", str(out)])
    assert code == 1
    rows = _read(out)
    assert [r["converged"] for r in rows] == ["true", "true", "true", "false"]
    # no point of the UR5 is farther from its base origin than all its a and d together
    reach = sum(abs(r.a) + abs(r.d) for r in robokin.load_table("ur5").rows())
    assert math.hypot(1.2, 0.0, 0.2) > reach
    assert float(rows[3]["error_pos"]) >= math.hypot(1.2, 0.0, 0.2) - reach
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"robokin: {targets}:6: index 4 not converged: ")


def test_rotation_vectors_match_scipy_near_zero_and_pi() -> None:
    from scipy.spatial.transform import Rotation

    from robokin.inverse.solve import rotation_vectors

    rng = np.random.default_rng(19)
    axes = rng.normal(size=(3002, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    near_pi = math.pi - 10.0 ** rng.uniform(-12, -1, 1000)
    near_zero = 10.0 ** rng.uniform(-12, -1, 1000)
    angles = np.concatenate([rng.uniform(0.0, math.pi, 1000), near_pi, near_zero, [0.0, math.pi]])
    expected = axes * angles[:, None]
    got = rotation_vectors(Rotation.from_rotvec(expected).as_matrix())
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), angles, atol=1e-12)
    # the same rotation (at π, v and -v are)
    np.testing.assert_allclose(Rotation.from_rotvec(got).as_matrix(),
                               Rotation.from_rotvec(expected).as_matrix(), atol=1e-12)  # fmt: skip
    below = angles < 3.0
    np.testing.assert_allclose(got[below], expected[below], atol=1e-12)


def test_urdf_chain_from_a_base_below_the_root() -> None:
    """--base panda_link1: joint 1 is off the chain (held at 0); targets in panda_link1."""
    path = _robot(PANDA)
    arm = arm_from_urdf(path, base="panda_link1", tip=PANDA_TIP)
    assert arm.joint_names == tuple(f"panda_joint{i}" for i in range(2, 8))
    full = pin.buildModelFromUrdf(str(path))
    data = full.createData()
    Q = _configurations(arm, 10, seed=20)
    T = []
    for q in Q:
        x = pin.neutral(full)
        for name, value in zip(arm.joint_names, q, strict=True):
            x[full.joints[full.getJointId(name)].idx_q] = value
        pin.framesForwardKinematics(full, data, x)
        base, tip = (data.oMf[full.getFrameId(f)] for f in ("panda_link1", PANDA_TIP))
        T.append((base.inverse() * tip).homogeneous)
    result = ik(arm, np.array(T), start=Q + 0.05)
    _check_reaches(arm, result, np.array(T))


_CONTINUOUS = """<robot name="rcp">
  <link name="base"/><link name="a"/><link name="b"/><link name="tip"/>
  <joint name="spin" type="continuous"><parent link="base"/><child link="a"/>
    <origin xyz="0 0 0.3"/><axis xyz="0 0 1"/></joint>
  <joint name="tilt" type="revolute"><parent link="a"/><child link="b"/>
    <origin xyz="0.1 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="1" velocity="1"/></joint>
  <joint name="reach" type="prismatic"><parent link="b"/><child link="tip"/>
    <origin xyz="0.2 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.4" effort="1" velocity="1"/></joint>
</robot>
"""


def test_urdf_with_a_continuous_and_a_prismatic_joint(tmp_path: Path) -> None:
    path = tmp_path / "rcp.urdf"
    path.write_text(_CONTINUOUS)
    arm = arm_from_urdf(path)
    assert arm.tip == "tip" and arm.revolute.tolist() == [True, True, False]
    np.testing.assert_allclose(arm.lower, [-math.pi, -1.5, 0.0])
    Q = _configurations(arm, 20, seed=21)
    P = _poses(arm, Q)[:, :3, 3]
    # spin about z at 0.3 m, tilt about y 0.1 m out, slide 0.2 + q3 along the tilted x
    c1, s1, c2, s2 = np.cos(Q[:, 0]), np.sin(Q[:, 0]), np.cos(Q[:, 1]), np.sin(Q[:, 1])
    r = 0.1 + (0.2 + Q[:, 2]) * c2
    np.testing.assert_allclose(P, np.c_[r * c1, r * s1, 0.3 - (0.2 + Q[:, 2]) * s2], atol=1e-12)
    _check_reaches(arm, ik(arm, P, start=Q + 0.05), P)


def test_cli_degrees_apply_to_revolute_joints_only(tmp_path: Path, capsys) -> None:
    """prp: q1 and q3 slide [m], q2 turns [deg in and out]."""
    table = robokin.load_table("prp")
    Q = _configurations(arm_from_table(table), 3, seed=22)
    P = np.array([robokin.fk(table, q)[:3, 3] for q in Q])
    shown = Q * [1.0, 180.0 / math.pi, 1.0]
    starts = shown + np.array([0.01, 2.0, 0.01])  # near, in the units of each column
    rows = [[*p, *q] for p, q in zip(P, starts, strict=True)]
    targets = _write_targets(tmp_path / "t.csv", ["x", "y", "z", "q1", "q2", "q3"], rows)
    out = tmp_path / "j.csv"
    code = main(["ik", "prp", "--targets", str(targets), "--angles", "deg", "-o", str(out)])
    assert code == 0, capsys.readouterr().err
    got = np.array([[float(r[f"q{i}"]) for i in (1, 2, 3)] for r in _read(out)])
    np.testing.assert_allclose(got, shown, atol=1e-7)


def test_urdf_start_columns_in_one_form_only(tmp_path: Path, capsys) -> None:
    path = tmp_path / "rcp.urdf"
    path.write_text(_CONTINUOUS)
    targets = tmp_path / "t.csv"
    targets.write_text("x,y,z,q1,tilt,reach\n0.3,0,0.3,0,0,0\n")
    out = tmp_path / "j.csv"
    assert main(["ik", str(path), "--targets", str(targets), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "t.csv:1: start columns both as q1 … qN and as joint names" in err
    targets.write_text("x,y,z,spin,reach\n0.3,0,0.3,0,0\n")
    assert main(["ik", str(path), "--targets", str(targets), "-o", str(out)]) == 2
    assert "start columns without tilt: give spin … reach or none" in capsys.readouterr().err
    assert not out.exists()
