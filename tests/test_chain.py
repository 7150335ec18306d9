"""The one chain: every model kind (tables of both conventions, flipped and prismatic joints,
base, tool and placement corrections; URDF chains with and without mimic joints; a Chain
itself) gives one :class:`Chain` whose kernels agree with Pinocchio, with each other and with
finite differences; and ``flip = true`` through every part that reads a table."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from test_mimic import LIFT

import robokin
from robokin.errors import TableError
from robokin.inverse.arm import arm_from_table, arm_from_urdf
from robokin.kinematics.batch import fk_batch
from robokin.kinematics.chain_kernels import chain_kinematics, chain_poses
from robokin.kinematics.reference import fk, frame_placements, jacobian
from robokin.model.chain import Chain, chain_of, table_chain
from robokin.model.convert import convert
from robokin.model.dh import Table
from robokin.model.tables import dump_table, load_table, parse_table
from robokin.urdf.arm import UrdfArm, load_urdf_arm
from robokin.urdf.examples import robots_folder
from robokin.urdf.write import to_urdf

ROOT = Path(__file__).resolve().parents[1]

FLIPPED = """
name = "flipped"
convention = "standard"
[parameters]
l1 = 0.4
[base]
xyz = [0.1, -0.2, 0.3]
rpy = [0.1, 0.2, -0.3]
[tool]
xyz = [0.0, 0.05, 0.12]
rpy = [0.0, 1.5707963267948966, 0.0]
[[joints]]
type = "revolute"
flip = true
a = 0.0
alpha = "pi / 2"
d = "l1"
theta = 0.3
limits = [-3.0, 3.0]
[[joints]]
type = "prismatic"
flip = true
a = 0.2
alpha = -0.4
d = 0.1
theta = 0.7
limits = [0.0, 0.5]
[[joints]]
type = "revolute"
a = 0.5
alpha = 0.0
d = 0.0
theta = -0.2
limits = [-3.0, 3.0]
"""


def _modified(table: Table) -> Table:
    return convert(table, "modified")[0]


def _corrected(table: Table) -> Table:
    table = table.with_joint_placement(1, [0.003, -0.002, 0.001, 0.01, -0.02, 0.015])
    return table.with_joint_placement(0, [0.0, 0.001, 0.0, -0.004, 0.0, 0.02])


def _lift(tmp: Path) -> UrdfArm:
    path = tmp / "lift.urdf"
    path.write_text(LIFT)
    return load_urdf_arm(path)


def _lift_corrected(tmp: Path) -> UrdfArm:
    arm = _lift(tmp)
    C = np.eye(4)
    C[:3, 3] = [0.002, -0.001, 0.003]
    C[:3, :3] = pin.rpy.rpyToMatrix(0.01, -0.02, 0.005)
    return replace(arm, corrections={"stage2": C, "j2": np.linalg.inv(C)})


def _panda() -> UrdfArm:
    try:
        folder = robots_folder()
    except TableError as exc:
        pytest.skip(str(exc))
    return load_urdf_arm(folder / "panda_description/urdf/panda.urdf", tip="panda_hand_tcp")


MODELS: dict[str, Callable[[Path], Table | UrdfArm | Chain]] = {
    "ur5": lambda _: load_table("ur5"),
    "prp": lambda _: load_table("prp"),
    "rrrr modified": lambda _: _modified(load_table("rrrr")),
    "flipped": lambda _: parse_table(FLIPPED),
    "flipped modified": lambda _: _modified(parse_table(FLIPPED)),
    "flipped corrected": lambda _: _corrected(parse_table(FLIPPED)),
    "ur5 urdf": lambda _: robokin.load(ROOT / "urdf" / "ur5.urdf"),
    "lift (mimic)": _lift,
    "lift corrected": _lift_corrected,
    "panda": lambda _: _panda(),
    "chain": lambda _: table_chain(parse_table(FLIPPED)),
}


def _configurations(chain: Chain, count: int, seed: int) -> np.ndarray:
    lo = np.maximum(chain.lower, -math.pi)
    hi = np.minimum(chain.upper, math.pi)
    return np.random.default_rng(seed).uniform(lo, hi, size=(count, chain.n))


def _rotation_vector(R: np.ndarray) -> np.ndarray:
    return pin.log3(R)


@pytest.mark.parametrize("kind", list(MODELS))
def test_every_model_is_one_chain_that_every_evaluator_agrees_on(kind: str, tmp_path: Path) -> None:
    model = MODELS[kind](tmp_path)
    chain = chain_of(model)
    assert chain_of(model) is chain  # one value, kept while the model lives
    assert chain.placements.shape == (chain.moving, 4, 4) and chain.axes.shape == (chain.moving, 3)
    np.testing.assert_allclose(np.linalg.norm(chain.axes, axis=1), 1.0, rtol=0, atol=1e-12)
    Q = _configurations(chain, 12, seed=len(kind))
    T = fk_batch(model, Q)
    # the kernels' two backends, and the Jacobian's kernel, give the same poses
    for backend in ("numpy", "numba"):
        T_b, J_b = chain_kinematics(chain, Q, backend=backend)
        np.testing.assert_allclose(T_b, T, rtol=0, atol=1e-12, err_msg=backend)
        for q, Tq, Jq in zip(Q, T_b, J_b, strict=True):
            # Pinocchio (the reference) on the same model
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # q outside a limit: computed
                np.testing.assert_allclose(fk(model, q), Tq, rtol=0, atol=1e-12)
            np.testing.assert_allclose(jacobian(model, q), Jq, rtol=0, atol=1e-12)
    # frames: the last is the tip, the first the base link
    F = fk_batch(model, Q[:3], frames=True)
    np.testing.assert_allclose(F[:, -1], T[:3], rtol=0, atol=1e-12)
    if not isinstance(model, Table):
        placements = frame_placements(model, Q[0])
        np.testing.assert_allclose(placements[chain.tip], T[0], rtol=0, atol=1e-12)
        for k, name in enumerate(chain.joint_names):
            np.testing.assert_allclose(placements[name], F[0, k + 1], rtol=0, atol=1e-12)


@pytest.mark.parametrize("kind", list(MODELS))
def test_the_chain_jacobian_is_the_derivative_of_its_poses(kind: str, tmp_path: Path) -> None:
    model = MODELS[kind](tmp_path)
    chain = chain_of(model)
    Q = _configurations(chain, 4, seed=7 + len(kind))
    _, J = chain_kinematics(chain, Q)
    h = 1e-6
    for i in range(chain.n):
        step = np.zeros(chain.n)
        step[i] = h
        plus, minus = chain_poses(chain, Q + step), chain_poses(chain, Q - step)
        linear = (plus[:, :3, 3] - minus[:, :3, 3]) / (2 * h)
        np.testing.assert_allclose(J[:, :3, i], linear, rtol=0, atol=1e-7)
        angular = np.array([_rotation_vector(p[:3, :3] @ m[:3, :3].T) / (2 * h)
                            for p, m in zip(plus, minus, strict=True)])  # fmt: skip
        np.testing.assert_allclose(J[:, 3:, i], angular, rtol=0, atol=1e-7)


@pytest.mark.parametrize("name", ["anthropomorphic", "rrrr", "prp", "ur5"])
@pytest.mark.parametrize("convention", ["standard", "modified"])
def test_the_dh_kernels_are_the_general_kernel(name: str, convention: str) -> None:
    # the DH-specialised fast path of fk_batch must stay equal to the general chain kernel
    table = load_table(name)
    for flipped in (False, True):
        if flipped:
            table = replace(table, joints=tuple(replace(j, flip=i % 2 == 0)
                                                for i, j in enumerate(table.joints)))  # fmt: skip
        if convention == "modified":
            table = _modified(table)
        chain = table_chain(table)
        Q = _configurations(chain, 200, seed=3)
        for backend in ("numpy", "numba"):
            np.testing.assert_allclose(fk_batch(table, Q, backend=backend),
                                       chain_poses(chain, Q, backend=backend), rtol=0,
                                       atol=1e-12)  # fmt: skip


def test_the_table_chain_is_the_generated_urdfs_and_a_urdf_chain_the_files(tmp_path: Path) -> None:
    table = _corrected(parse_table(FLIPPED))
    path = tmp_path / "flipped.urdf"
    path.write_text(to_urdf(table))
    from_file = chain_of(robokin.load(path))
    direct = chain_of(table)
    Q = _configurations(direct, 20, seed=4)
    np.testing.assert_allclose(chain_poses(from_file, Q), chain_poses(direct, Q), rtol=0,
                               atol=1e-12)  # fmt: skip
    assert from_file.joint_names == direct.joint_names == ("joint1", "joint2", "joint3")
    assert from_file.base == "base_link" and from_file.tip == "tool0"
    # the solver's chain is the same value, with Pinocchio's model of the file beside it
    for arm in (arm_from_table(table), arm_from_urdf(path)):
        for q in Q[:5]:
            np.testing.assert_allclose(arm.tip_pose(q), chain_poses(arm.chain, q[None])[0],
                                       rtol=0, atol=1e-12)  # fmt: skip


def test_a_mimic_chain_has_fewer_variables_than_moving_joints(tmp_path: Path) -> None:
    chain = chain_of(_lift(tmp_path))
    followers = [j for j in chain.joint_names if j not in chain.variable_names]
    assert len(followers) == chain.moving - chain.n == 2 and "stage2" in followers
    assert chain.follow is not None and chain.shift is not None
    q = _configurations(chain, 1, seed=1)[0]
    values = chain.joint_values(q)
    stage1, stage2 = chain.joint_names.index("stage1"), chain.joint_names.index("stage2")
    assert values[stage2] == pytest.approx(0.5 * values[stage1] + 0.02, abs=1e-15)


def test_fk_batch_refuses_a_wrong_shape_for_every_model_kind(tmp_path: Path) -> None:
    for model in (load_table("ur5"), _lift(tmp_path), table_chain(load_table("prp"))):
        with pytest.raises(robokin.RobokinError, match="expected an"):
            fk_batch(model, np.zeros((2, chain_of(model).n + 1)))


# --- flip = true --------------------------------------------------------------------------


def test_a_flipped_joint_takes_minus_q_everywhere() -> None:
    table = parse_table(FLIPPED)
    plain = replace(table, joints=tuple(replace(j, flip=False) for j in table.joints))
    Q = _configurations(chain_of(table), 10, seed=5)
    signs = np.array([-1.0, -1.0, 1.0])
    for backend in ("numpy", "numba"):
        np.testing.assert_allclose(fk_batch(table, Q, backend=backend),
                                   fk_batch(plain, Q * signs, backend=backend), rtol=0,
                                   atol=1e-13)  # fmt: skip
    assert not np.allclose(fk_batch(table, Q), fk_batch(plain, Q), atol=1e-3)
    for q in Q[:3]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # -q2 is outside q2's limits
            np.testing.assert_allclose(fk(table, q), fk(plain, q * signs), rtol=0, atol=1e-12)
    # the generated URDF's axes
    text = to_urdf(table)
    assert text.count('<axis xyz="0.0 0.0 -1.0"/>') == 2
    assert text.count('<axis xyz="0.0 0.0 1.0"/>') == 1


def test_flip_round_trips_and_bad_values_are_refused_with_the_line() -> None:
    table = parse_table(FLIPPED)
    assert [j.flip for j in table.joints] == [True, True, False]
    text = dump_table(table)
    assert parse_table(text) == table and text.count("flip = true") == 2
    line = FLIPPED.splitlines().index("flip = true") + 1
    for bad in ('"yes"', "1", "0", '"true"'):
        broken = FLIPPED.replace("flip = true", f"flip = {bad}", 1)
        with pytest.raises(TableError, match="flip must be true or false") as caught:
            parse_table(broken, source="arm.toml")
        assert caught.value.line == line
        assert str(caught.value).startswith(f"arm.toml:{line}: ")


def test_the_built_in_urdfs_do_not_change() -> None:
    # no built-in arm uses flip: the committed files stay the generator's output, byte for byte
    for name in ("anthropomorphic", "rrrr", "prp", "ur5"):
        table = load_table(name)
        assert not table.has_flip
        assert to_urdf(table) == (ROOT / "urdf" / f"{name}.urdf").read_text()


def test_flip_survives_conversion_and_the_symbolic_fk() -> None:
    from robokin.symbolic.derivation import derive, evaluate

    table = parse_table(FLIPPED)
    Q = _configurations(chain_of(table), 5, seed=6)
    for to in ("modified",):
        converted = convert(table, to)[0]
        assert [j.flip for j in converted.joints] == [True, True, False]
        np.testing.assert_allclose(fk_batch(converted, Q), fk_batch(table, Q), rtol=0,
                                   atol=1e-12)  # fmt: skip
        back = convert(converted, "standard")[0]
        np.testing.assert_allclose(fk_batch(back, Q), fk_batch(table, Q), rtol=0, atol=1e-12)
    symbolic = derive(table)
    for q in Q[:2]:
        T = np.array(evaluate(symbolic.T[-1], symbolic, q), dtype=float)
        expected = np.linalg.inv(table.base_matrix()) @ fk_batch(table, q[None])[0]
        np.testing.assert_allclose(T @ table.tool_matrix(), expected, rtol=0, atol=1e-12)


def test_a_calibration_of_a_flipped_arm_recovers_its_lengths() -> None:
    from robokin.calibration.pipeline import calibrate
    from robokin.calibration.simulation import simulate

    table = parse_table(FLIPPED)
    data = simulate(table, 200, 1e-5, {"l1": 0.43}, seed=3)
    result = calibrate(table, data)
    assert {p.name: p.estimate for p in result.params}["l1"] == pytest.approx(0.43, abs=1e-4)


# A URDF arm's corrections are what its calibration fits: its step chain starts from the
# file's own origins, without them
@pytest.mark.parametrize("kind", [k for k in MODELS if k not in ("chain", "lift corrected")])
def test_the_calibrations_step_chain_is_the_chain(kind: str, tmp_path: Path) -> None:
    # the calibration's own model (elementary steps, for its parameter Jacobians) is a second
    # representation of the arm: held equal to the chain here
    from robokin.calibration.chain_model import ParameterModel
    from robokin.kinematics.serial import evaluate

    model = MODELS[kind](tmp_path)
    assert not isinstance(model, Chain)
    Q = _configurations(chain_of(model), 10, seed=9)
    steps = ParameterModel(model, [])
    tool = evaluate(steps.chain, steps.values(None)[0], Q, tool=True).tool
    np.testing.assert_allclose(tool, fk_batch(model, Q), rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "kind",  # the lift's nine joints take sympy about 20 s
    ["ur5 urdf", pytest.param("lift (mimic)", marks=pytest.mark.slow), "flipped corrected"],
)
def test_the_symbolic_fk_of_a_chain_is_its_kinematics(kind: str, tmp_path: Path) -> None:
    import sympy as sp

    from robokin.symbolic.chain import derive_chain, report_chain

    chain = chain_of(MODELS[kind](tmp_path))
    symbolic = derive_chain(chain)
    for q in _configurations(chain, 3, seed=11):
        T = np.array(symbolic.T.xreplace(dict(zip(symbolic.q, q, strict=True))).evalf(),
                     dtype=float)  # fmt: skip
        np.testing.assert_allclose(T, chain_poses(chain, q[None])[0], rtol=0, atol=1e-12)
    text = report_chain(symbolic, frames=True)
    assert text.count(f"T_{chain.base}_") == chain.moving + 1
    assert all(isinstance(s, sp.Symbol) for s in symbolic.q) and len(symbolic.q) == chain.n


@pytest.mark.parametrize("kind", ["lift corrected", "chain", "ur5 urdf"])
def test_ik_takes_any_model_and_reaches_its_poses(kind: str, tmp_path: Path) -> None:
    model = MODELS[kind](tmp_path)
    chain = chain_of(model)
    truth = _configurations(chain, 6, seed=13) * 0.8
    targets = fk_batch(model, truth)
    result = robokin.ik(model, targets)
    assert result.converged.all() and result.joint_names == chain.variable_names
    np.testing.assert_allclose(fk_batch(model, result.q), targets, rtol=0, atol=1e-8)


def test_the_kernels_never_import_the_calibration() -> None:
    import ast

    for path in sorted((ROOT / "robokin" / "kinematics").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            assert not any(n.startswith("robokin.calibration") for n in names), path.name
