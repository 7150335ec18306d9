"""The solve stage: Levenberg–Marquardt on the weighted residuals, a robust loss then by
``scipy.optimize.least_squares``, and σ_pos, σ_rot estimated from the residuals and the fit
repeated.

Residuals are positions [m] over σ_pos and orientation rotation vectors of
``R_measᵀ R_pred`` [rad] over σ_rot, with the exact Jacobian
(:mod:`robokin.calibration.residuals`); under a prior its rows join them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.least_squares import Normal, Solution, levenberg_marquardt
from robokin.calibration.options import CalibrationOptions
from robokin.calibration.prior import prior_rows
from robokin.calibration.problem import Start
from robokin.calibration.residuals import FitData, Residuals, mse
from robokin.calibration.robust import reweighted_fit
from robokin.calibration.subset import is_large, subset_residuals
from robokin.errors import CalibrationError
from robokin.model.spatial import Array, BoolArray


def _chi2_999(dof: int) -> float:
    """The 99.9 % quantile of χ² with ``dof`` degrees of freedom (robust losses only, which
    import scipy anyway)."""
    from scipy import special

    return float(special.chdtri(dof, 0.001))


class Solved(Protocol):
    """What the calibration reads of a solver's result: robokin's
    :class:`~robokin.calibration.least_squares.Solution`, or scipy's for a robust loss."""

    @property
    def x(self) -> Array: ...

    @property
    def message(self) -> str: ...


def solve(
    res: Residuals, v0: Array, loss: str, f_scale: float | None, first: Normal | None = None
) -> tuple[Solved, BoolArray, float | None]:
    """The solution (``.x``, ``.message``), the inlier mask of the fitted samples and the
    robust loss's scale.

    Least squares by :func:`robokin.calibration.least_squares.levenberg_marquardt` (normal
    equations, no scipy); a robust loss then by ``scipy.optimize.least_squares`` (``trf``)
    from there.
    """
    offset = len(res.evaluations) - (first is not None)  # ``first``'s MSE is recorded
    N = len(res.data.q)
    if first is not None and is_large(N):  # the start, then the iterates on every sample
        res.history.append(res.evaluations[offset])
        offset += 1
    least = minimise(res, v0, first)
    res.history.extend(res.evaluations[offset + k] for k in least.accepted)
    if not np.isfinite(least.ssr):
        raise CalibrationError("the fit does not give finite numbers (check the measurements)")
    inliers = np.ones(N, dtype=bool)
    if loss == "linear":
        return least, inliers, None
    from scipy import optimize

    def run(v_start: Array, scale: float) -> Any:  # scipy's OptimizeResult
        if is_large(N):  # without the (m, p) Jacobian scipy holds
            return _reweighted(res, v_start, loss, scale)
        with np.errstate(over="ignore", invalid="ignore"):
            try:
                solution = optimize.least_squares(
                    res.residuals, v_start, jac=res.jacobian, method="trf", loss=loss,
                    f_scale=scale, x_scale="jac", ftol=TOL, xtol=TOL, gtol=TOL,
                )  # fmt: skip
            except ValueError:  # its SVD met infinities: residuals / f_scale overflowed
                solution = None
        if solution is None or not np.all(np.isfinite(solution.x)):
            raise CalibrationError(
                f"f_scale {scale:.3g} m is too small: the {loss} fit does not give finite"
                " numbers with it; choose about the measurement noise, or leave it out",
                value=scale, arguments=("f_scale",),
            )  # fmt: skip
        return solution

    scale = f_scale if f_scale is not None else _scale_of(res.residuals(least.x))
    solution: Solved = run(least.x, scale)
    if f_scale is None:  # once more with the scale of the robust fit's own residuals
        scale = _scale_of(res.residuals(solution.x))
        solution = run(solution.x, scale)
    r = res.residuals(solution.x).reshape(N, -1)
    sigma = _robust_sigma(r)
    inliers = np.sum(r**2, axis=1) <= _chi2_999(r.shape[1]) * sigma**2
    return solution, inliers, scale


def _reweighted(res: Residuals, v0: Array, loss: str, scale: float) -> Solution:
    """A large set's robust fit (:mod:`robokin.calibration.robust`), its iterates' MSE in
    the history as scipy's Jacobians put them there."""
    offset = len(res.evaluations)
    solution = reweighted_fit(res, v0, loss, scale, STAT_TOL)
    res.history.extend(res.evaluations[offset + k] for k in solution.accepted)
    if not np.all(np.isfinite(solution.x)) or not np.isfinite(solution.ssr):
        raise CalibrationError(f"the {loss} fit does not give finite numbers (check the"
                               " measurements, or f_scale)", arguments=("f_scale",))  # fmt: skip
    return solution


TOL = 1e-12  # the solvers' ftol, xtol and gtol
STAT_TOL = 1e-3  # a large fit's last step, in its estimates' standard errors


def minimise(res: Residuals, v0: Array, first: Normal | None = None) -> Solution:
    """Levenberg–Marquardt on ``res`` from ``v0`` (``first``: the normal equations there, if
    at hand); on a large set of samples (:mod:`robokin.calibration.subset`) it converges on
    their evenly spread subset first, then on all of them from there until the next step
    is below :data:`STAT_TOL` of every standard error (or the tolerances are met)."""
    if not is_large(len(res.data.q)):
        return levenberg_marquardt(res.normal, v0, ftol=TOL, xtol=TOL, gtol=TOL, start=first)
    return on_every_sample(res, near_on_subset(res, v0))


def near_on_subset(res: Residuals, v0: Array) -> Array:
    """A large set's first stage: Levenberg–Marquardt from ``v0`` to convergence on the
    evenly spread subset of ``res``'s samples (:func:`subset_residuals`)."""
    sub = subset_residuals(res)
    return levenberg_marquardt(sub.normal, v0, ftol=TOL, xtol=TOL, gtol=TOL).x


def on_every_sample(res: Residuals, near: Array) -> Solution:
    """A large set's second stage: Levenberg–Marquardt on every sample of ``res`` from
    ``near`` until its next step is below :data:`STAT_TOL` of every standard error."""
    return levenberg_marquardt(res.normal, near, ftol=TOL, xtol=TOL, gtol=TOL, stat_tol=STAT_TOL,
                               n_residuals=len(res.data.q) * res.width)  # fmt: skip


def _scale_of(r: Array) -> float:
    return max(1.5 * _robust_sigma(r), 1e-12)


def _robust_sigma(residuals: Array) -> float:
    """σ per coordinate from the median absolute deviation of the residuals."""
    r = residuals.ravel()
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


@dataclass(frozen=True)
class Fit:
    """The solve stage's outcome: residual function, solution, inliers, σ of the weights."""

    residuals: Residuals
    solution: Solved
    inliers: BoolArray
    f_scale: float | None
    sigma_pos: float  # [m]
    sigma_rot: float | None  # [rad]


def fit(model: ParameterModel, data: FitData, options: CalibrationOptions, start: Start) -> Fit:
    """Fit, estimate σ_pos and σ_rot from the residuals, refit."""
    oriented = data.rotations is not None
    # the prior's rows are in units of σ: they need the data rows over a real σ_pos
    prior = None if options.prior is None else prior_rows(model, options.prior)
    sigma_pos = options.sigma_pos or (1.0 if not oriented else 1e-3)
    if prior is not None and not options.sigma_pos:
        sigma_pos = options.sigma_start or (
            _start_sigma(start.residuals, model.n_markers) * _SIGMA_FIRST
        )
    sigma_rot = options.sigma_rot or 1e-3
    known = options.sigma_pos and (options.sigma_rot or not oriented)
    rounds = 3 if oriented and not known else 1
    if prior is not None and not known:  # until σ settles: the prior's weight depends on it
        rounds = _PRIOR_ROUNDS
    v = model.start()
    history: list[float] = []
    evaluations: list[float] = []
    first: Normal | None = None
    if not oriented and prior is None:  # the start's normal equations, at the weight 1 / σ_pos
        w2 = sigma_pos**-2
        first = Normal(start.normal.JTJ * w2, start.normal.JTr * w2, start.normal.ssr * w2)
        evaluations.append(mse(start.residuals))
    for _ in range(rounds):
        res = Residuals(model, data, 1.0 / sigma_pos, 1.0 / sigma_rot, history, evaluations,
                        prior=prior)  # fmt: skip
        solution, inliers, scale = solve(res, v, options.loss, options.f_scale, first)
        v = solution.x
        first = None
        if rounds > 1:  # σ from the data rows alone (the prior's are not measurements)
            pos, rot = res.raw(v)
            size = pos[inliers].size + (0 if rot is None else rot[inliers].size)
            frac = 1.0 - len(v) / size
            rms_pos = float(np.sqrt(np.mean(pos[inliers] ** 2) / frac))
            was = (sigma_pos, sigma_rot)
            sigma_pos = options.sigma_pos or max(rms_pos, 1e-12)
            if rot is not None:
                rms_rot = float(np.sqrt(np.mean(rot[inliers] ** 2) / frac))
                sigma_rot = options.sigma_rot or max(rms_rot, 1e-15)
            moved = max(abs(sigma_pos / was[0] - 1.0), abs(sigma_rot / was[1] - 1.0))
            if prior is not None and moved < _SIGMA_SETTLED:
                break
    return Fit(res, solution, inliers, scale, sigma_pos, sigma_rot if oriented else None)


_PRIOR_ROUNDS = 30  # at most this many fits while σ settles under a prior
_SIGMA_SETTLED = 1e-4  # the relative change of σ at which it has


_SIGMA_FIRST = 1e-2  # × the start's RMS: σ's first guess under a prior


def _start_sigma(residuals: Array, n_markers: int) -> float:
    """The RMS position error per axis [m] of unit-weight residuals ``(N, width)``.  Under a
    prior σ starts at :data:`_SIGMA_FIRST` of it: the first fit is then nearly the plain one
    (the prior only holds what the data cannot see), whose σ is close to the settled one."""
    pos = residuals[:, : 3 * n_markers]
    return max(float(np.sqrt(np.mean(pos**2))), 1e-12)
