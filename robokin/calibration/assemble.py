"""The calibration's result assembled from the settled fit: the estimates with their
intervals, the errors before (:mod:`robokin.calibration.setup_fit`) and after, on the
held-out and validation samples too, the set-up frames and the calibrated arm.

RMS and MSE figures are over 3-D position errors ‖p − x‖ (per marker and sample).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.options import CalibrationOptions
from robokin.calibration.prior import Tolerances, tolerance_of
from robokin.calibration.problem import Problem
from robokin.calibration.residuals import mse
from robokin.calibration.result import CalibrationResult, ParameterEstimate
from robokin.calibration.setup_fit import baseline, rmse_of
from robokin.calibration.solve import Fit
from robokin.calibration.statistics import Statistics
from robokin.io.measurements import Measurements
from robokin.model.dh import Table
from robokin.model.spatial import Array
from robokin.urdf.arm import UrdfArm


def _rms(rot: Array) -> float:
    """The RMS rotation angle [rad] of rotation vectors ``(N, 3)``."""
    return float(np.sqrt(np.mean(np.sum(rot**2, axis=1))))


def assemble_result(
    table: Table | UrdfArm,
    m: Measurements,
    options: CalibrationOptions,
    problem: Problem,
    fitted: Fit,
    stats: Statistics,
    validate: Measurements | None,
) -> CalibrationResult:
    """The result of ``m``'s calibration settled as ``problem``, ``fitted`` and ``stats``,
    with the errors before (the nominal arm, its set-up fitted:
    :func:`~robokin.calibration.setup_fit.baseline`) and after, and ``m``'s units."""
    model, v = problem.model, fitted.solution.x
    before = baseline(problem, fitted)
    before_pos, before_rot = before.positions, before.rotations
    after_pos, after_rot = fitted.residuals.raw(v)
    history = _ending_at(fitted.residuals.history, mse(after_pos))
    estimates = _estimates(model, v, stats, options.prior)
    calibrated = model.table_at(v)
    if isinstance(calibrated, Table):
        calibrated = replace(calibrated, name=f"{table.name}_calibrated", source=None)
    rmse_holdout = rmse_of(model, v, m.take(problem.hold)) if len(problem.hold) else None
    rmse_validate = (
        None if validate is None else (before.rmse(validate), rmse_of(model, v, validate))
    )
    rms_rot = None
    if before_rot is not None and after_rot is not None:
        rms_rot = (_rms(before_rot), _rms(after_rot))
    flat_after = after_pos.reshape(-1, 3)
    # σ̂ of the weighted residuals scales the weights' σ (exactly σ̂ [m] for positions only)
    sigma_pos = fitted.sigma_pos * (np.sqrt(stats.sigma2) if fitted.sigma_rot is None else 1.0)
    return CalibrationResult(
        arm=table.name,
        loss=options.loss,
        n_samples=m.n_samples,
        n_fit=len(problem.fit),
        n_holdout=len(problem.hold),
        params=tuple(estimates),
        mse_before=mse(before_pos),
        mse_after=mse(after_pos),
        rmse_holdout=rmse_holdout,
        rmse_validate=rmse_validate,
        rms_rot=rms_rot,
        history=history,
        evaluations=tuple(fitted.residuals.evaluations),
        identifiability=stats.identifiability,
        dropped=tuple(problem.dropped),
        outliers=tuple(sorted(int(i) for i in m.index[problem.fit][~fitted.inliers])),
        sigma_pos=float(sigma_pos),
        sigma_rot=fitted.sigma_rot,
        dof=stats.dof,
        correlation=stats.correlation,
        per_axis_rms=np.sqrt(np.einsum("ij,ij->j", flat_after, flat_after) / len(flat_after)),
        max_error=float(np.sqrt(np.max(np.einsum("ij,ij->i", flat_after, flat_after)))),
        f_scale=fitted.f_scale,
        message=str(fitted.solution.message),
        frames=_frames(model, v),
        units={"positions": m.units, "angles": m.angles},
        table=calibrated,
        nominal_table=table,
        residuals_before=before_pos.reshape(-1, 3),
        residuals_after=flat_after,
        n_poses=int(problem.poses.max()) + 1,
        std_error_method=stats.method,
        prior=None if options.prior is None else options.prior.to_dict(),
    )


def _ending_at(history: list[float], mse_after: float) -> tuple[float, ...]:
    """The objective's ``history`` (extended in place) ending at the solution's MSE."""
    if history and abs(history[-1] - mse_after) <= 1e-12 * mse_after:
        history[-1] = mse_after  # the same point, its MSE summed another way
    elif not history or history[-1] != mse_after:
        history.append(mse_after)
    return tuple(history)


def _estimates(
    model: ParameterModel, v: Array, stats: Statistics, tolerances: Tolerances | None
) -> list[ParameterEstimate]:
    """Each fitted value at ``v`` with its nominal (the start), standard error, 95 %
    interval and, under a prior, its tolerance."""
    v0, se, t = model.start(), stats.std_errors, stats.t95
    return [
        ParameterEstimate(n, float(v0[k]), float(v[k]), float(se[k]),
                          (float(v[k] - t * se[k]), float(v[k] + t * se[k])),
                          None if tolerances is None
                          else tolerance_of(model.kinds[k], model.table, tolerances))
        for k, n in enumerate(model.names)
    ]  # fmt: skip


def _frames(model: ParameterModel, v: Array) -> dict[str, Array]:
    """The set-up frames at ``v``: ``world`` and each marker."""
    frames = {"world": model.frame_at(v, "world")}
    for frame in model.marker_frames:
        frames[frame] = model.frame_at(v, frame)
    return frames
