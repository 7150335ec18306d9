"""The compiled step chain (robokin.kinematics.serial.point_gram, point_errors) against the
numpy step chain: the Gram of [J | r], the residuals and the positions on general chains (a
table with world and marker, a URDF chain with placement corrections, two markers, a mimic
and prismatic chain), on several threads and one; and Residuals using it where it applies."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_mimic import LIFT

import robokin
from robokin.calibration import residuals
from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.least_squares import Normal
from robokin.calibration.parameters import fitted_kinds
from robokin.calibration.residuals import Residuals, fit_data
from robokin.calibration.simulation import simulate
from robokin.kinematics import aot, batch, serial
from robokin.model.spatial import rpy_to_matrix, transform
from robokin.model.tables import dump_table
from robokin.urdf.arm import load_urdf_arm
from robokin.urdf.examples import robots_folder

WORLD = transform(rpy_to_matrix([0.1, -0.2, 0.5]), [1.0, 0.2, 0.3])
CASES = {
    "ur5 dh,world,marker": ("ur5", ["dh", "world", "marker"], 1),
    "ur5_robot.urdf placement,world,marker": ("urdf", ["placement", "world", "marker"], 1),
    "ur5 two markers": ("ur5", ["dh", "world", "marker"], 2),
    "lift (mimic, prismatic) placement,world,marker": ("lift", ["placement", "world", "marker"], 1),
    # named parameters: D's rows are expressions' gradients, a parameter in several entries
    "anthropomorphic l1,l2,l3,base,world,marker": (
        "anthropomorphic",
        ["l1", "l2", "l3", "base.z", "tool.x", "world", "marker"],
        1,
    ),
    "prp parameters,world,marker": ("prp", ["parameters", "joint2.alpha", "world", "marker"], 1),
}
N = 40000  # above batch.PARALLEL_MIN: several slices, on threads


def _arm(name: str, tmp_path: Path) -> robokin.Table | robokin.urdf.arm.UrdfArm:
    if name == "anthropomorphic":  # a base and a tool with rotations: constant turns
        text = dump_table(robokin.load_table(name)) + (
            "\n[base]\nxyz = [0.1, 0.2, 0.3]\nrpy = [0.1, 0.2, 0.3]\n"
            "[tool]\nxyz = [0.05, 0.0, 0.1]\nrpy = [0.0, 0.4, 0.0]\n"
        )
        return robokin.parse_table(text)
    if name in ("ur5", "prp"):
        return robokin.load_table(name)
    if name == "urdf":
        return load_urdf_arm(robots_folder() / "ur_description" / "urdf" / "ur5_robot.urdf")
    path = tmp_path / "lift.urdf"
    path.write_text(LIFT)
    return load_urdf_arm(path)


def _setup(
    case: str, tmp_path: Path, n: int = N
) -> tuple[ParameterModel, residuals.FitData, np.ndarray]:
    arm, names, K = CASES[case]
    table = _arm(arm, tmp_path)
    markers = np.array([[0.03, -0.02, 0.08], [-0.05, 0.04, 0.02]])[:K]
    m = simulate(table, n, 0.0005, seed=4, world=WORLD, markers=markers)
    kinds, _ = fitted_kinds(table, names, (), K)
    model = ParameterModel(table, kinds, K)
    v = model.start() + np.random.default_rng(5).normal(0.0, 0.01, len(kinds))
    return model, fit_data(m), v


def _numpy_gram(model: ParameterModel, data: residuals.FitData, v: np.ndarray, w: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    r, J = Residuals(model, data, w, 1.0, general=True).both(v)
    A = np.column_stack([J, r])
    return r, J, A.T @ A


@pytest.mark.parametrize("case", list(CASES))
def test_the_compiled_gram_is_the_numpy_step_chains(
    case: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    model, data, v = _setup(case, tmp_path)
    monkeypatch.setenv(batch.BACKEND_ENV, "numpy")
    r, J, G0 = _numpy_gram(model, data, v, 2.0)
    assert np.abs(J).max(axis=0).min() > 0.0  # every column acts
    monkeypatch.setenv(batch.BACKEND_ENV, "numba")
    values, slots, D = model.jacobian_slots(v)
    packed = serial.pack(model.chain, values, slots, D)
    kernels = serial.compiled_steps(len(data.q), data.q.shape[1])
    assert kernels is not None
    trig = serial.turn_trig(kernels, packed, data.q)
    out = np.empty((len(data.q), 3 * model.n_markers))
    grams = []
    for threads in ("1", "2"):
        monkeypatch.setenv(batch.THREADS_ENV, threads)
        grams.append(serial.point_gram(kernels, packed, data.q, trig, data.points, 2.0, out))
    np.testing.assert_array_equal(grams[0], grams[1])  # the slices summed in one order
    np.testing.assert_allclose(grams[0], G0, rtol=0, atol=1e-12 * np.abs(G0).max())
    np.testing.assert_allclose(out.ravel(), r, rtol=0, atol=1e-13)
    # the positions alone: the numpy chain's points
    plain = serial.pack(model.chain, values)
    errors = serial.point_errors(kernels, plain, data.q, trig, data.points)
    points = serial.evaluate(model.chain, values, data.q).points
    np.testing.assert_allclose(errors, points - data.points, rtol=0, atol=1e-13)


@pytest.mark.parametrize("case", list(CASES)[1:3])
def test_residuals_take_the_compiled_gram_and_keep_the_numpy_path(
    case: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    model, data, v = _setup(case, tmp_path, 9000)
    monkeypatch.setenv(batch.BACKEND_ENV, "numpy")
    r, J, G0 = _numpy_gram(model, data, v, 3.0)
    numpy_res = Residuals(model, data, 3.0, 1.0)
    at = numpy_res.normal(v)  # the numpy backend: Normal.of the Jacobian, as before
    exact = Normal.of(r, J)
    np.testing.assert_array_equal(at.JTJ, exact.JTJ)
    np.testing.assert_array_equal(at.JTr, exact.JTr)
    pos, _ = numpy_res.raw(v)
    monkeypatch.setenv(batch.BACKEND_ENV, "numba")
    res = Residuals(model, data, 3.0, 1.0)
    fast = res.normal(v)
    scale = np.abs(G0).max()
    P = len(v)
    np.testing.assert_allclose(fast.JTJ, G0[:P, :P], rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(fast.JTr, G0[:P, P], rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(fast.ssr, G0[P, P], rtol=1e-12)
    assert res.evaluations[-1] == pytest.approx(numpy_res.evaluations[-1], rel=1e-12)
    np.testing.assert_allclose(res.raw(v)[0], pos, rtol=0, atol=1e-13)
    np.testing.assert_allclose(res.residuals(v), r, rtol=0, atol=1e-13)
    # the factor from the Gram, and by QR blocks where the Gram is deemed ill-conditioned
    for condition in (residuals.GRAM_CONDITION, 1.0):
        monkeypatch.setattr(residuals, "GRAM_CONDITION", condition)
        out, R = Residuals(model, data, 3.0, 1.0).factored(v)
        np.testing.assert_allclose(out.ravel(), r, rtol=0, atol=1e-13)
        assert np.allclose(R, np.triu(R))
        np.testing.assert_allclose(R.T @ R, G0, rtol=0, atol=1e-10 * scale)
    # over some samples only (a robust fit's inliers): by QR blocks of the compiled rows
    keep = np.random.default_rng(1).uniform(size=len(data.q)) < 0.7
    A = np.column_stack([J, r]).reshape(len(data.q), 3 * model.n_markers, -1)[keep]
    A = A.reshape(-1, P + 1)
    _, R_kept = Residuals(model, data, 3.0, 1.0).factored(v, keep)
    np.testing.assert_allclose(R_kept.T @ R_kept, A.T @ A, rtol=0, atol=1e-10 * scale)


def test_measured_orientations_keep_the_numpy_step_chain(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    table = robokin.load_table("ur5")
    m = simulate(table, 2000, 0.0005, seed=4, world=WORLD, markers=np.array([[0.03, 0.0, 0.08]]),
                 orientation=True, noise_rot=0.001)  # fmt: skip
    kinds, _ = fitted_kinds(table, ["dh", "world", "marker"], (), 1, True)
    model = ParameterModel(table, kinds, 1, True)
    v = model.start() + np.random.default_rng(5).normal(0.0, 0.01, len(kinds))
    monkeypatch.setenv(batch.BACKEND_ENV, "numba")
    res = Residuals(model, fit_data(m), 2.0, 5.0)
    assert res._steps(v, True) is None  # the rotation residuals are the numpy chain's
    r, J = res.both(v)
    at = res.normal(v)
    np.testing.assert_array_equal(at.JTJ, Normal.of(r, J).JTJ)


def test_the_background_loads_warm_up_gives_the_step_kernels_the_real_calls_signatures(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # what the background load runs (robokin.kinematics.backend.on_load), then a real fit:
    # no kernel is compiled or loaded again for other argument types on the caller's path
    # (numba's own kernels, without a build ahead of time, whose signatures can be counted)
    monkeypatch.setenv(aot.AOT_ENV, "0")
    serial._warm()
    import robokin.kinematics._numba_steps as kernels

    names = ("rows", "positions", "turn_trig", "moments")
    warmed = {name: set(getattr(kernels, name).signatures) for name in names}
    monkeypatch.setenv(batch.BACKEND_ENV, "numba")
    for case in ("ur5 two markers", "ur5_robot.urdf placement,world,marker"):
        model, data, v = _setup(case, tmp_path, 500)
        res = Residuals(model, data, 2.0, 1.0)
        res.normal(v)
        res.raw(v)
        plain = serial.pack(model.chain, model.values(None)[0])
        trig = serial.turn_trig(kernels, plain, data.q)
        serial.frame_moments(kernels, plain, data.q, trig, data.points)
    for name in names:
        assert warmed[name] and set(getattr(kernels, name).signatures) == warmed[name], name


@pytest.mark.parametrize("case", ["ur5 two markers", "anthropomorphic l1,l2,l3,base,world,marker"])
def test_configurations_walked_together_give_each_ones_own_bits(case: str, tmp_path: Path) -> None:
    """The step kernels walk LANES configurations at a time: batches across and between lane
    boundaries give each configuration's rows and positions to the bit as it alone does."""
    from robokin.kinematics import _numba_steps

    model, data, v = _setup(case, tmp_path, n=2 * _numba_steps.LANES + 5)
    values, slots, D = model.jacobian_slots(v)
    packed = serial.pack(model.chain, values, slots, D)
    plain = serial.pack(model.chain, model.values(v)[0])
    kernels = serial.compiled_steps(len(data.q), data.q.shape[1])
    assert kernels is not None
    trig = serial.turn_trig(kernels, packed, data.q)
    one = [slice(k, k + 1) for k in range(len(data.q))]
    alone_rows = [serial.point_rows(kernels, packed, data.q[s], trig[s], data.points[s], 2.0)
                  for s in one]  # fmt: skip
    alone_errors = [serial.point_errors(kernels, plain, data.q[s], trig[s], data.points[s])
                    for s in one]  # fmt: skip
    for n in (1, _numba_steps.LANES - 1, _numba_steps.LANES, _numba_steps.LANES + 1, len(data.q)):
        rows = serial.point_rows(kernels, packed, data.q[:n], trig[:n], data.points[:n], 2.0)
        assert np.array_equal(rows, np.vstack(alone_rows[:n])), n
        errors = serial.point_errors(kernels, plain, data.q[:n], trig[:n], data.points[:n])
        assert np.array_equal(errors, np.concatenate(alone_errors[:n])), n


@pytest.mark.parametrize("case", [
    "ur5 two markers",
    "lift (mimic, prismatic) placement,world,marker",
    "anthropomorphic l1,l2,l3,base,world,marker",
])  # fmt: skip
def test_the_frames_moments_are_those_of_the_numpy_chains_tool_frames(
    case: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """frame_moments: the mean and the Gram about it of [tool0's x, y, z axes and origin,
    the points] over every sample, from the compiled walk without a frame held, as numpy
    makes them from the numpy step chain's tool frames; on one thread and on two the same
    bits (slices summed in order), and points far from the origin cost no accuracy."""
    model, data, _ = _setup(case, tmp_path)
    data = residuals.FitData(data.q, data.points + np.array([300.0, -200.0, 50.0]), None)
    monkeypatch.setenv(batch.BACKEND_ENV, "numba")
    model.set_frame("world", WORLD)  # the frames in the instrument's, as the walk ends them
    values = model.values(None)[0]
    plain = serial.pack(model.chain, values)
    kernels = serial.compiled_steps(len(data.q), data.q.shape[1])
    assert kernels is not None
    trig = serial.turn_trig(kernels, plain, data.q)
    found = []
    for threads in ("1", "2"):
        monkeypatch.setenv(batch.THREADS_ENV, threads)
        found.append(serial.frame_moments(kernels, plain, data.q, trig, data.points))
    assert all(np.array_equal(a, b) for a, b in zip(*found, strict=True))
    tool = serial.evaluate(model.chain, values, data.q, tool=True).tool
    assert tool is not None
    axes = [tool[:, :3, c] for c in range(4)]
    F = np.column_stack([*axes, data.points.reshape(len(data.q), -1)])
    mean = F.mean(axis=0)
    G = (F - mean).T @ (F - mean)
    np.testing.assert_allclose(found[0][0], mean, rtol=0, atol=1e-12 * np.abs(mean).max())
    np.testing.assert_allclose(found[0][1], G, rtol=0, atol=1e-12 * np.abs(G).max())
    assert np.abs(G[:12, 12:]).max() > 1e-3 * np.abs(G).max()  # the frames and points move
