"""The calibration's own solver against scipy's MINPACK, and its Student-t quantiles against
scipy.stats: the same optimum, the same intervals, without importing scipy."""

from __future__ import annotations

import itertools
import subprocess
import sys

import numpy as np
import pytest
from scipy import optimize, special

import robokin
from robokin.calibration.least_squares import Normal, levenberg_marquardt
from robokin.calibration.options import CalibrationOptions
from robokin.calibration.problem import prepare
from robokin.calibration.quantiles import ASYMPTOTIC_DOF, t_quantile
from robokin.calibration.residuals import Residuals
from robokin.calibration.simulation import perturb, simulate
from robokin.model.spatial import rpy_to_matrix, transform

UR5 = robokin.load_table("ur5")


def _problem(case: str) -> tuple[Residuals, np.ndarray]:
    """A calibration's weighted residuals at its registered start (as calibrate prepares
    them): the classic link lengths (DH kernels), a UR5 with instrument frame and marker
    (the step chain), and the same with orientations (rotation residuals)."""
    world = transform(rpy_to_matrix(np.radians([0.0, 10.0, -45.0])), (0.8, -0.6, 0.1))
    marker = np.array([[0.03, -0.02, 0.08]])
    if case == "lengths":
        table = robokin.load_table("anthropomorphic")
        m = simulate(table, 300, 0.02, {"l1": 1.98, "l2": 2.013, "l3": 1.991}, seed=4)
        options = CalibrationOptions()
    elif case == "dh+world":
        table = UR5
        m = simulate(perturb(UR5, 0.0005, 0.0005, 3), 80, 0.00005, seed=5, world=world,
                     markers=marker)  # fmt: skip
        options = CalibrationOptions(("dh", "world", "marker"))
    else:
        table = UR5
        m = simulate(perturb(UR5, 0.0005, 0.0005, 3), 80, 0.00005, seed=6, world=world,
                     markers=marker, orientation=True, noise_rot=0.0001)  # fmt: skip
        options = CalibrationOptions(("dh", "world", "marker"))
    problem = prepare(table, m, options)
    w_pos = 1.0 if case != "oriented" else 1.0 / 5e-5  # σ of the noise as the weights
    return Residuals(problem.model, problem.data, w_pos, 1.0 / 1e-4), problem.model.start()


@pytest.mark.parametrize("case", ["lengths", "dh+world", "oriented"])
def test_the_solver_reaches_minpacks_optimum(case: str) -> None:
    res, v0 = _problem(case)
    ours = levenberg_marquardt(res.normal, v0, ftol=1e-12, xtol=1e-12, gtol=1e-12)
    theirs = optimize.least_squares(res.residuals, v0, jac=res.jacobian, method="lm",
                                    x_scale="jac", ftol=1e-12, xtol=1e-12, gtol=1e-12)  # fmt: skip
    assert ours.success and theirs.success
    # how far each stopped from the optimum, in standard errors: a Gauss–Newton step from
    # there (exact at the optimum's scale, where the model is linear to rounding)
    r, J = res.both(ours.x)
    se = np.sqrt(np.diag(np.linalg.inv(J.T @ J)) * (r @ r) / (len(r) - len(v0)))

    def short(x: np.ndarray) -> float:
        r, J = res.both(x)
        return float(np.max(np.abs(np.linalg.lstsq(J, -r, rcond=None)[0]) / se))

    assert short(ours.x) < 1e-8  # at the optimum (MINPACK may stop ~1e-6 σ short of it)
    assert short(theirs.x) < 1e-5
    assert np.max(np.abs(ours.x - theirs.x) / se) < 1e-5
    assert ours.ssr == pytest.approx(float(theirs.cost * 2), rel=1e-12)
    # the iterates it moved to lowered the position MSE (all there is without orientations)
    assert ours.accepted[0] == 0 and len(ours.accepted) >= 2
    if case != "oriented":
        kept = [res.evaluations[k] for k in ours.accepted]
        assert all(b <= a * (1 + 1e-12) for a, b in itertools.pairwise(kept))


def test_the_solver_is_damped_where_gauss_newton_overshoots() -> None:
    # Rosenbrock's valley as residuals: a full Gauss–Newton step from (-1.2, 1) fails
    def normal(x: np.ndarray) -> Normal:
        r = np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])
        J = np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])
        return Normal.of(r, J)

    solution = levenberg_marquardt(normal, np.array([-1.2, 1.0]), 1e-15, 1e-15, 1e-15)
    np.testing.assert_allclose(solution.x, [1.0, 1.0], atol=1e-10)
    assert solution.n_evaluations > len(solution.accepted)  # some steps were refused


def test_the_solver_stops_once_the_next_step_is_below_the_noise() -> None:
    # y = a·exp(b·t) + noise: from near the optimum, stat_tol stops after fewer evaluations
    # than the tight tolerances, within stat_tol of every standard error of the optimum
    rng = np.random.default_rng(1)
    t = np.linspace(0.0, 2.0, 400)
    y = 1.5 * np.exp(-0.7 * t) + rng.normal(0.0, 0.01, t.size)

    def normal(x: np.ndarray) -> Normal:
        e = np.exp(x[1] * t)
        return Normal.of(x[0] * e - y, np.stack([e, x[0] * t * e], axis=1))

    tight = levenberg_marquardt(normal, np.array([1.0, -1.0]), 1e-15, 1e-15, 1e-15)
    at = normal(tight.x)
    se = np.sqrt(at.ssr / (t.size - 2) * np.diag(np.linalg.inv(at.JTJ)))
    near = tight.x + 3.0 * se  # where a subset's fit leaves a large one
    quick = levenberg_marquardt(normal, near, 1e-15, 1e-15, 1e-15, stat_tol=1e-3,
                                n_residuals=t.size)  # fmt: skip
    slow = levenberg_marquardt(normal, near, 1e-15, 1e-15, 1e-15)
    assert quick.success and "stat_tol" in quick.message
    assert quick.n_evaluations < slow.n_evaluations and len(quick.accepted) >= 2
    assert np.all(np.abs(quick.x - tight.x) <= 1e-3 * se)


def test_the_solver_stops_at_its_evaluation_budget() -> None:
    def normal(x: np.ndarray) -> Normal:
        r = np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])
        J = np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])
        return Normal.of(r, J)

    solution = levenberg_marquardt(normal, np.array([-1.2, 1.0]), max_evaluations=3)
    assert not solution.success and solution.n_evaluations == 3
    assert "maximum number of function evaluations" in solution.message


def test_the_solver_never_steps_where_the_residuals_are_not_finite() -> None:
    def normal(x: np.ndarray) -> Normal:
        r = np.array([1.0 - x[0], np.inf if x[0] > 0.5 else 0.0])
        with np.errstate(invalid="ignore"):
            return Normal.of(r, np.array([[-1.0], [0.0]]))

    # the optimum of the finite part is beyond the edge: it stops at the edge
    solution = levenberg_marquardt(normal, np.array([0.0]))
    assert np.isfinite(solution.ssr) and solution.x[0] <= 0.5
    assert solution.x[0] == pytest.approx(0.5, abs=1e-6)
    # from a point that is not finite it stops at once, and says so
    bad = levenberg_marquardt(normal, np.array([1.0]))
    assert not bad.success and bad.n_evaluations == 1 and "not finite" in bad.message


def test_a_robust_loss_that_never_bends_gives_the_least_squares_fit() -> None:
    # Huber with a scale far beyond every residual is least squares: scipy's trf (the robust
    # path) from the solver's optimum must stay there
    table = robokin.load_table("anthropomorphic")
    m = simulate(table, 400, 0.002, {"l1": 1.98, "l2": 2.013, "l3": 1.991}, seed=8)
    plain = robokin.calibrate(table, m)
    robust = robokin.calibrate(table, m, loss="huber", f_scale=1e3)
    assert robust.outliers == ()
    for a, b in zip(plain.params, robust.params, strict=True):
        assert abs(a.estimate - b.estimate) < 1e-8 * a.std_error
        assert b.std_error == pytest.approx(a.std_error, rel=1e-9)


@pytest.mark.parametrize("p", [0.975, 0.995, 0.9, 0.6, 0.025])
def test_t_quantiles_match_scipy_over_every_dof_a_calibration_meets(p: float) -> None:
    dofs = [*range(1, 120), 200, 500, ASYMPTOTIC_DOF - 1, ASYMPTOTIC_DOF, 3001, 10**5, 3 * 10**6]
    for dof in dofs:
        assert t_quantile(p, dof) == pytest.approx(float(special.stdtrit(dof, p)), rel=1e-10), dof


@pytest.mark.parametrize("p", [1 - 1e-7, 1 - 1e-9, 1e-9])
def test_t_quantiles_far_in_heavy_tails(p: float) -> None:
    # With few degrees of freedom the quantile is far out (10³ at ν = 3, p = 1 − 1e-9):
    # Newton climbs there in many growing steps, which must not be taken for divergence.
    # The precision left is what 2p − 1 keeps of the tail probability (about 1e-7 at 1e-9).
    for dof in range(3, 40):
        expected = float(special.stdtrit(dof, p))
        assert t_quantile(p, dof) == pytest.approx(expected, rel=1e-6), dof


def test_t_quantiles_refuse_what_has_none() -> None:
    for p, dof in ((0.0, 5), (1.0, 5), (0.5, 0), (1.5, 3), (0.9, 2.5)):
        with pytest.raises(ValueError):
            t_quantile(p, dof)
    assert t_quantile(0.5, 7) == 0.0


def test_a_least_squares_calibration_does_not_import_scipy() -> None:
    code = (
        "import sys, robokin\n"
        "from robokin.calibration.simulation import simulate\n"
        "t = robokin.load_table('anthropomorphic')\n"
        "robokin.calibrate(t, simulate(t, 50, 0.01, seed=1))\n"
        "print(sorted(m for m in sys.modules if m == 'scipy' or m.startswith('scipy.')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


@pytest.mark.parametrize("eps", [2e-7, 1e-7, 5e-8])
def test_nearly_collinear_columns_still_reach_the_optimum(eps: float) -> None:
    # Columns this close (condition ~1e7 of the scaled J, ~1e14 of JᵀJ) pass the
    # identifiability selection; the solver must not damp its steps into stopping short.
    rng = np.random.default_rng(0)
    A, b, noise = rng.normal(size=(300, 5)), rng.normal(size=300), rng.normal(size=300)
    A[:, 4] = A[:, 3] + eps * noise
    best = np.linalg.lstsq(A, b, rcond=None)[0]
    optimum = float((A @ best - b) @ (A @ best - b))
    solution = levenberg_marquardt(lambda x: Normal.of(A @ x - b, A), np.zeros(5))
    assert solution.success
    assert solution.ssr <= optimum * (1 + 1e-9)


def test_a_model_that_cannot_be_evaluated_beyond_the_start_is_no_success() -> None:
    # Every step lands where the residuals are NaN: the steps shrink until xtol would hold,
    # but that is not convergence, and the solver must say why it stopped.
    x0 = np.array([1.0, 2.0])

    def normal(x: np.ndarray) -> Normal:
        if np.array_equal(x, x0):
            return Normal.of(np.ones(3), np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]))
        return Normal.of(np.full(3, np.nan), np.full((3, 2), np.nan))

    solution = levenberg_marquardt(normal, x0)
    assert not solution.success and "not finite" in solution.message
    assert np.array_equal(solution.x, x0)
