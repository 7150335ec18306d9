"""The compiled inverse kinematics against the numpy path and Pinocchio: the UR geometry's eight
solutions and the nearest pick (robokin.inverse._numba_ur), and robokin.ik's compiled
Levenberg–Marquardt and redundancy steps (robokin.kinematics._numba_chain); and robokin.ik's
results as they were before the compiled steps came (tests/fixtures/ik_before.npz, made by the
numpy path of the commit before them: the UR5 and the Panda, warm and from the middle of the
limits, full poses and positions)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from test_ik import _robot
from test_ik_ur import _random_ur_table

import robokin
from robokin.inverse import closed_form_ur
from robokin.inverse.arm import Arm, arm_from_table, arm_from_urdf
from robokin.inverse.solve import _Problem
from robokin.kinematics.backend import numba_available

BEFORE = Path(__file__).resolve().parent / "fixtures" / "ik_before.npz"
UR5 = robokin.load_table("ur5")
needs_numba = pytest.mark.skipif(not numba_available(), reason="numba is not importable")


def _panda() -> Arm:
    return arm_from_urdf(_robot("panda_description/urdf/panda.urdf"), tip="panda_link8")


def _cases(arm_name: str) -> list[tuple[str, str]]:
    """(result key, how it was solved) of the fixture for one arm."""
    if arm_name == "ur5":
        return [("ur5_q", "warm"), ("ur5_q_middle", "middle")]
    return [("panda_q", "warm"), ("panda_q_middle", "middle"), ("panda_q_position", "position")]


def _solve(arm: Arm, before: dict[str, np.ndarray], prefix: str, how: str) -> robokin.IKResult:
    T, start = before[f"{prefix}_T"], before[f"{prefix}_start"]
    if how == "warm":
        return robokin.ik(arm, T, start=start)
    if how == "middle":
        return robokin.ik(arm, T)
    return robokin.ik(arm, T[:, :3, 3], start=start)


def test_the_numpy_path_keeps_the_ur5s_results_bit_for_bit(monkeypatch) -> None:
    monkeypatch.setenv("ROBOKIN_BACKEND", "numpy")
    before = dict(np.load(BEFORE))
    arm = arm_from_table(UR5)
    for key, how in _cases("ur5"):
        result = _solve(arm, before, "ur5", how)
        np.testing.assert_array_equal(result.q, before[key], err_msg=key)
        if how == "warm":  # the errors, measured by Pinocchio in one batch now
            np.testing.assert_array_equal(result.error_pos, before["ur5_error_pos"])
            np.testing.assert_array_equal(result.error_rot, before["ur5_error_rot"])


def test_the_numpy_path_keeps_the_pandas_solutions(monkeypatch) -> None:
    """The redundancy step by the normal equations, each target stopping on its own, moves
    the Panda's solutions by rounding only (they were 30 pinv steps for all)."""
    monkeypatch.setenv("ROBOKIN_BACKEND", "numpy")
    before = dict(np.load(BEFORE))
    arm = _panda()
    for key, how in _cases("panda"):
        result = _solve(arm, before, "panda", how)
        assert result.converged.all(), key
        np.testing.assert_allclose(result.q, before[key], rtol=0, atol=1e-9, err_msg=key)


@needs_numba
@pytest.mark.parametrize("arm_name", ["ur5", "panda"])
def test_the_compiled_steps_find_the_same_solutions(arm_name: str, monkeypatch) -> None:
    """From warm starts (and the UR5 from anywhere, through its closed form) the same
    solutions to 1e-9; the Panda from the middle of its limits, a far start where rounding
    can steer the steps onto another of the target's solutions: still every target reached,
    and nearly all on the same solution."""
    monkeypatch.setenv("ROBOKIN_BACKEND", "numba")
    before = dict(np.load(BEFORE))
    arm = arm_from_table(UR5) if arm_name == "ur5" else _panda()
    for key, how in _cases(arm_name):
        result = _solve(arm, before, arm_name, how)
        assert result.converged.all(), key
        gap = np.abs(result.q - before[key]).max(axis=1)
        if arm_name == "panda" and how == "middle":
            assert (gap < 1e-8).sum() >= 36, key
        else:
            assert gap.max() < 1e-9, key


@needs_numba
def test_the_compiled_steps_run_for_plain_chains_only(monkeypatch) -> None:
    panda = _panda()
    T = np.eye(4)[None]
    compiled = _Problem(panda, T[:, :3, 3], T[:, :3, :3], panda.T_last_tip, 1e-9, "numba")
    assert compiled.compiled is not None
    numpy = _Problem(panda, T[:, :3, 3], None, panda.T_last_tip, 1e-9, "numpy")
    assert numpy.compiled is None


def _both(
    table: robokin.Table, T: np.ndarray, marker: np.ndarray | None = None, equal: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """The compiled solutions and numpy's, with the same NaN; with ``equal`` the same to
    1e-9 (not at a singular target: θ6 is free where axes 4 and 6 line up, θ3 moves by
    √(rounding) at a straight elbow)."""
    compiled = closed_form_ur.solutions(table, T, marker, backend="numba")
    numpy = closed_form_ur.solutions(table, T, marker, backend="numpy")
    np.testing.assert_array_equal(np.isnan(compiled), np.isnan(numpy))
    if equal:
        np.testing.assert_allclose(compiled, numpy, rtol=0, atol=1e-9)
    return compiled, numpy


def _reach(table: robokin.Table, S: np.ndarray, T: np.ndarray) -> None:
    exists = ~np.isnan(S).any(axis=2)
    assert exists.any()
    reached = robokin.fk_batch(table, np.where(exists[..., None], S, 0.0).reshape(-1, 6))
    gap = np.abs(reached.reshape(-1, 8, 4, 4) - T[:, None]).max(axis=(2, 3))
    assert gap[exists].max() < 1e-9


@needs_numba
@pytest.mark.parametrize("seed", [None, 2, 3, 4, 5])
def test_the_compiled_closed_form_is_the_numpy_one(seed: int | None, tmp_path: Path) -> None:
    """On the UR5 and random tables of the geometry; both reach the targets (Pinocchio's
    forward kinematics, as fk_batch is held to it)."""
    table = UR5 if seed is None else _random_ur_table(tmp_path, seed)
    Q = np.random.default_rng(seed or 1).uniform(-math.pi, math.pi, size=(400, 6))
    T = robokin.fk_batch(table, Q)
    for S in _both(table, T):
        _reach(table, S, T)
    geometry = closed_form_ur.geometry(table)
    assert geometry is not None
    raw = closed_form_ur.solve_geometry(geometry, T, "numba")
    finite = raw[~np.isnan(raw)]
    assert finite.min() >= -math.pi and finite.max() < math.pi


@needs_numba
def test_the_compiled_closed_form_at_singular_and_limited_targets(tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    Q = rng.uniform(-math.pi, math.pi, size=(16, 6))
    Q[:4, 4], Q[4:8, 4], Q[8:12, 2] = 0.0, math.pi, 0.0  # wrist in line, elbow straight
    Q[12:, 1:4] = [-math.pi / 2, 0.0, math.pi / 2]  # the wrist point at D from the base axis
    T = robokin.fk_batch(UR5, Q)
    for S in _both(UR5, T, equal=False):
        _reach(UR5, S, T)
    free = _random_ur_table(tmp_path, 10, shoulder=False)  # the wrist point on the base axis
    Q2 = Q[12:] - np.array([r.theta for r in free.rows()])
    T2 = robokin.fk_batch(free, Q2)
    for S in _both(free, T2, equal=False):
        _reach(free, S, T2)
    far = np.eye(4)
    far[:3, 3] = [2.0, 0.0, 0.3]
    assert np.isnan(_both(UR5, far[None])[0]).all()
    limited = _random_ur_table(tmp_path, 6, limits='["-pi / 2", "3 * pi / 2"]')
    marker = np.eye(4)
    marker[:3, 3] = [0.03, -0.02, 0.08]
    Q = rng.uniform(-math.pi / 2, 3 * math.pi / 2, size=(50, 6))
    S, _numpy = _both(limited, robokin.fk_batch(limited, Q) @ marker, marker)
    finite = S[~np.isnan(S)]
    assert finite.min() >= -math.pi / 2 and finite.max() <= 3 * math.pi / 2


@needs_numba
def test_the_compiled_nearest_pick_is_the_numpy_one() -> None:
    """Bit for bit, NaN where no solution fits included."""
    import robokin.inverse._numba_ur as kernels

    rng = np.random.default_rng(3)
    S = rng.uniform(-math.pi, math.pi, size=(300, 8, 6))
    S[rng.random(S.shape) < 0.05] = np.nan
    S[:5] = np.nan  # no solution at all
    start = rng.uniform(-4.0, 4.0, size=(300, 6))
    lower, upper = np.full(6, -2.0 * math.pi), np.full(6, 2.0 * math.pi)
    lower[2], upper[2] = -2.5, 2.5  # a joint some turns do not fit
    out = np.empty((300, 6))
    kernels.nearest(S, start, lower, upper, out)
    np.testing.assert_array_equal(out, closed_form_ur.nearest(S, start, lower, upper))


def test_the_pseudo_inverse_products_are_pinvs_and_fall_back_to_it() -> None:
    from robokin.inverse.solve import _pinv_products

    rng = np.random.default_rng(4)
    J = rng.normal(size=(6, 6, 7))
    J[1, 5] = J[1, 4] * (1.0 + 1e-9)  # two rows nearly alike: pinv cuts that direction
    J[2, 3] = 0.0  # a rank-deficient one
    e, d = rng.normal(size=(6, 6)), rng.normal(size=(6, 7))
    jp_e, jp_jd = _pinv_products(J, e, d)
    Jp = np.linalg.pinv(J, rcond=1e-8)
    np.testing.assert_allclose(jp_e, (Jp @ e[:, :, None])[:, :, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(jp_jd, (Jp @ J @ d[:, :, None])[:, :, 0], rtol=0, atol=1e-9)
    assert np.isfinite(jp_e).all() and np.isfinite(jp_jd).all()


@needs_numba
def test_the_closed_forms_atan2_is_maths() -> None:
    """To 1e-15 over twenty decades, each quadrant, and the zeros, infinities and NaN."""
    from numba import njit

    import robokin.inverse._numba_ur as kernels

    @njit
    def both(y: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
        for i in range(y.shape[0]):
            out[i, 0] = kernels._atan2(y[i], x[i])
            out[i, 1] = math.atan2(y[i], x[i])

    rng = np.random.default_rng(5)
    y = rng.normal(size=100_000) * 10.0 ** rng.uniform(-10, 10, 100_000)
    x = rng.normal(size=100_000) * 10.0 ** rng.uniform(-10, 10, 100_000)
    special = np.array([0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan, 5e-324])
    Y, X = np.meshgrid(special, special)
    y, x = (
        np.concatenate([y, Y.ravel(), [1.0, -1.0, 3.0]]),
        np.concatenate([x, X.ravel(), [1.0, 8.0, -24.0]]),
    )
    out = np.empty((len(y), 2))
    both(y, x, out)
    ours, maths = out[:, 0], out[:, 1]
    np.testing.assert_array_equal(np.isnan(ours), np.isnan(maths))
    finite = ~np.isnan(maths)
    assert np.abs(ours - maths)[finite].max() <= 1e-15
    np.testing.assert_array_equal(np.signbit(ours[finite]), np.signbit(maths[finite]))
