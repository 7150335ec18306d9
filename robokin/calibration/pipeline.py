"""Calibrating an arm's geometry, and the measuring set-up, from measured poses.

A calibration is a pipeline of stages, each a function with a typed result:

1. **options** (:class:`Options`) — what was asked, checked;
2. **model** — the parameter names (groups expanded, :mod:`robokin.calibration.parameters`) as a
   :class:`~robokin.calibration.chain_model.ParameterModel` over the step chain of
   :mod:`robokin.kinematics.serial`;
3. **start** — the instrument frame and markers from a closed-form registration
   (:mod:`robokin.calibration.registration`), and the check that the data can be in the stated
   units;
4. **identifiability** — at the start point: dead columns refused, group members the poses
   cannot identify dropped (each with what absorbs it), promised names that cannot be
   identified refused (:mod:`robokin.calibration.identifiability`);
5. **solve** — Levenberg–Marquardt (:mod:`robokin.calibration.least_squares`; a robust loss then by
   ``scipy.optimize.least_squares``) on the weighted residuals (positions [m] over σ_pos,
   orientation rotation vectors of ``R_measᵀ R_pred`` [rad] over σ_rot) with the exact
   Jacobian; σ_pos and σ_rot estimated from the residuals and the fit repeated;
6. **statistics** — σ̂² = SSR / (m − p) of the weighted residuals, covariance σ̂² (JᵀJ)⁻¹
   (with repeated poses, from the pose means: :func:`_covariance`), Student-t 95 %
   intervals, outliers for robust losses, identifiability at the solution.

Stages 5 and 6 run in :func:`_settle`: what these measurements cannot resolve (judged against
their noise, at the start before the first fit and at the start and solution after each)
is dropped from the groups, a ``world`` or marker out of reach is held, and the fit redone
until nothing changes (the README's "Calibrating a real arm").

RMS and MSE figures are over 3-D position errors ‖p − x‖ (per marker and sample); "before"
is the nominal arm with its set-up fitted (:func:`fit_setup_only`).  Rows with identical
joint values are repeats of one pose: the held-out split keeps them together (README,
"Repeated poses").
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np

from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.identifiability import (
    Dropped,
    Identifiability,
    analyse,
    join_and,
    physical_scales,
    poorly_told_apart,
    resolvable,
    select,
)
from robokin.calibration.least_squares import Normal, levenberg_marquardt
from robokin.calibration.parameters import (
    AXES,
    DHEntry,
    FrameAxis,
    Kind,
    Placement,
    chain_order,
    fitted_kinds,
)
from robokin.calibration.prior import Tolerances, prior_rows, tolerance_of
from robokin.calibration.quantiles import t_quantile
from robokin.calibration.registration import register
from robokin.calibration.residuals import FitData, Residuals, fit_data, mse, with_prior
from robokin.calibration.result import CalibrationResult, ParameterEstimate
from robokin.errors import CalibrationError, IdentifiabilityError
from robokin.io.measurements import Measurements
from robokin.kinematics.batch import (
    FIT_WEIGHT,
    LOAD_AFTER,
    fk_batch,
    resolve_backend,
    tool_positions,
)
from robokin.kinematics.serial import evaluate
from robokin.model.dh import Table
from robokin.model.spatial import Array, BoolArray, IntArray
from robokin.model.vocabulary import LOSSES
from robokin.urdf.arm import UrdfArm

log = logging.getLogger(__name__)

AUTO = "auto"  # params=…: the model chosen by cross-validation (robokin.calibration.selection)
ILL_CONDITIONED = 1e4  # condition number of the scaled Jacobian worth a warning
_PASSES = 5  # passes over the samples of a least-squares fit by the DH kernels
_SPAN_LIMIT = 10.0  # points spanning more than this × the reach are in other units
_REGISTRATION_LIMIT = 0.1  # a registration this far off (× the reach) means bad units


def _chi2_999(dof: int) -> float:
    """The 99.9 % quantile of χ² with ``dof`` degrees of freedom (robust losses only, which
    import scipy anyway)."""
    from scipy import special

    return float(special.chdtri(dof, 0.001))


# --- 1. options -------------------------------------------------------------------------


@dataclass(frozen=True)
class Options:
    """What a calibration was asked to do (see :func:`calibrate`)."""

    params: tuple[str, ...] | None = None
    loss: str = "linear"
    fix: tuple[str, ...] = ()
    holdout: float | None = None
    seed: int = 0
    f_scale: float | None = None
    reduce: bool = False
    sigma_pos: float | None = None  # [m]
    sigma_rot: float | None = None  # [rad]
    prior: Tolerances | None = None  # MAP towards nominal (robokin.calibration.prior)
    sigma_start: float | None = None  # [m] σ_pos's first guess under a prior (None: guessed)

    def check(self) -> None:
        if self.loss not in LOSSES:
            raise CalibrationError(f"loss must be one of {', '.join(LOSSES)}, got {self.loss!r}",
                                   value=self.loss, arguments=("loss",))  # fmt: skip
        if self.f_scale is not None and not 0.0 < self.f_scale < 1e100:
            raise CalibrationError(f"f_scale must be positive and finite, got {self.f_scale!r}",
                                   value=self.f_scale, arguments=("f_scale",))  # fmt: skip
        if self.f_scale is not None and self.loss == "linear":
            raise CalibrationError("f_scale needs a robust loss (loss='huber' or loss='soft_l1')",
                                   arguments=("f_scale", "loss"))  # fmt: skip
        if self.holdout and self.seed < 0:
            raise CalibrationError(f"seed must be zero or positive, got {self.seed!r}",
                                   value=self.seed, arguments=("seed",))  # fmt: skip
        if self.params is not None and AUTO in self.params and len(self.params) > 1:
            raise CalibrationError(f"params={AUTO!r} chooses the whole model: give it alone",
                                   value=AUTO, arguments=("params",))  # fmt: skip
        if self.prior is not None and self.loss != "linear":
            raise CalibrationError("prior needs the least-squares loss (loss='linear')",
                                   arguments=("prior", "loss"))  # fmt: skip
        for what, value in (("pos", self.sigma_pos), ("rot", self.sigma_rot)):
            if value is not None and not 0.0 < value < 1e100:
                raise CalibrationError(f"sigma {what} must be positive, got {value!r}",
                                       value=value, arguments=("sigma",))  # fmt: skip


# --- 2. model -----------------------------------------------------------------------------


def _model(
    table: Table | UrdfArm, m: Measurements, options: Options
) -> tuple[ParameterModel, set[Kind]]:
    K, oriented = m.n_markers, m.rotations is not None
    kinds, grouped = fitted_kinds(table, options.params, options.fix, K, oriented)
    return ParameterModel(table, kinds, K, oriented), grouped


# --- 3. start -----------------------------------------------------------------------------


def _start(model: ParameterModel, data: FitData, units: str) -> tuple[Array, Array] | None:
    """Registers the set-up into ``model.setup``.  Returns what the DH kernels' case
    computes here for :func:`_identify` (:meth:`Residuals.factored` at the start, unit
    weights: the residuals give the positions the checks need), else None."""
    fitted = {k.frame for k in model.kinds if isinstance(k, FrameAxis) and k.setup}
    fit_world = "world" in fitted
    fit_markers = any(f.startswith("marker") for f in fitted)
    table, tool, factored = model.table, None, None
    if isinstance(table, Table) and not (table.has_placement or fit_world or fit_markers):
        # With the DH kernels taking the fit, its passes are counted up front: one large
        # enough to pay for numba has the default backend load it now rather than midway; a
        # smaller one stays on numpy (robokin.kinematics.batch, FIT_WEIGHT)
        if model.n_markers == 1 and not model.orientation:
            if _PASSES * len(data.q) * table.n * FIT_WEIGHT >= LOAD_AFTER:
                resolve_backend(None, LOAD_AFTER)
            # the positions from the pass the identifiability stage needs
            factored = Residuals(model, data, 1.0, 1.0).factored(model.start())
            tool_p = factored[0][:, :3] + data.points[:, 0]
        else:  # the positions are all this needs
            tool_p = tool_positions(table, data.q)
    else:
        tool = _nominal_tool(model, data.q)
        tool_p = tool[:, :3, 3]
    reach = max(float(np.sqrt(np.einsum("ij,ij->i", tool_p, tool_p).max())), 1e-3)
    span = _span(data.points)
    if span > _SPAN_LIMIT * reach:
        raise CalibrationError(
            f"the measured points span {span:.4g} m, more than {_SPAN_LIMIT:g} × the arm's"
            f" reach ({reach:.3g} m): {_units_hint(units)}",
            arguments=("units",),
        )
    if not fit_world:
        rms = float(np.sqrt(mse(tool_p[:, None, :] - data.points)))
        if rms > _REGISTRATION_LIMIT * reach * 5:
            raise CalibrationError(
                f"the measured points are {rms:.4g} m (RMS, 3-D) from the nominal model's, more"
                f" than half the arm's reach ({reach:.3g} m): if they are in an instrument's"
                " frame, fit it (add world to params=…); else check units=… and angles=…",
                arguments=("params", "units", "angles"),
            )
    if tool is None or not (fit_world or fit_markers):
        return factored
    result = register(
        tool,
        data.points,
        np.zeros((model.n_markers, 3)),
        fit_world=fit_world,
        fit_markers=fit_markers,
        rotations=data.rotations,
    )
    if fit_world and result.rms > _REGISTRATION_LIMIT * reach:
        raise CalibrationError(
            f"registered onto the model, the measured points are still {result.rms:.4g} m off"
            f" (RMS, 3-D), more than {_REGISTRATION_LIMIT:.0%} of the arm's reach"
            f" ({reach:.3g} m): {_units_hint(units, angles=True)}",
            arguments=("units", "angles"),
        )
    model.set_frame("world", result.world)
    for k, frame in enumerate(model.marker_frames):
        T = np.eye(4)
        T[:3, 3] = result.markers[k]
        if k == 0 and result.marker_rotation is not None:
            T[:3, :3] = result.marker_rotation
        model.set_frame(frame, T)
    return None


def _units_hint(units: str, angles: bool = False) -> str:
    """What to check when the points cannot be in ``units``: never the unit already given
    (README "Measurement files")."""
    if units == "m":
        length = "check units=… (mm?)" if angles else "are they in millimetres? (units='mm')"
    else:  # the other unit is the one given: the file is in neither
        length = f"units='{units}' is given: check the units of the file"
    return f"{length} and angles=… (deg?)" if angles else length


def _span(points: Array) -> float:
    """The diagonal [m] of the points' bounding box.

    Reduced over rows of 768 values first (256 points): numpy reduces a long contiguous
    axis many times faster than the first axis of an (N, 3) array, and max and min are
    exact in any order."""
    flat = points.reshape(-1, 3)
    n = len(flat) - len(flat) % 256
    parts = [flat[n:]]
    if n:
        wide = flat[:n].reshape(-1, 768)
        parts += [wide.max(axis=0).reshape(-1, 3), wide.min(axis=0).reshape(-1, 3)]
    both = np.concatenate(parts)
    return float(np.linalg.norm(both.max(axis=0) - both.min(axis=0)))


def _nominal_tool(model: ParameterModel, Q: Array) -> Array:
    """``(N, 4, 4)`` tool0 in base_link of ``model``'s nominal arm (nothing fitted, no
    set-up) at the poses ``Q``."""
    if isinstance(model.table, Table):  # the nominal table: the compiled DH kernels
        return fk_batch(model.table, Q)
    plain = ParameterModel(model.table, [], model.n_markers, False)  # its world: zero
    tool = evaluate(plain.chain, plain.values(None)[0], Q, tool=True).tool
    assert tool is not None
    return tool


# --- 4. identifiability -------------------------------------------------------------------


@dataclass(frozen=True)
class _Start:
    """The residuals at the start with unit weights, ``(N, width)``, and the normal
    equations of the kept parameters there: what the solver and the report reuse."""

    residuals: Array
    normal: Normal


def _identify(
    model: ParameterModel,
    data: FitData,
    grouped: set[Kind],
    reduce: bool,
    factored: tuple[Array, Array] | None = None,
) -> tuple[ParameterModel, list[Dropped], _Start]:
    """Drops what the poses cannot identify (group members; promises with ``reduce``).
    ``factored``: :meth:`Residuals.factored` at the start, unit weights, if at hand."""
    v0 = model.start()
    r, R_aug = factored or Residuals(model, data, 1.0, 1.0).factored(v0)
    P = len(v0)
    R = R_aug[:P, :P]
    order = [model.kinds.index(k) for k in chain_order(model.kinds, model.table)]
    selection = select(R, model.names, order)
    dropped_kinds = {k for k, _ in selection.dropped}
    broken = [k for k in dropped_kinds if model.kinds[k] not in grouped]
    if broken and not reduce:
        keep = [k for k in range(len(model.kinds)) if k not in dropped_kinds or k in broken]
        report = analyse(R[:, keep], [model.names[k] for k in keep])
        sentences = [g.sentence for g in report.unidentifiable]
        if not sentences:
            sentences = [d.sentence() for k, d in selection.dropped if k in broken]
        raise IdentifiabilityError(
            f"{'; '.join(sentences)} (fix parameters at their nominal values with fix=…, or"
            " let reduce=True drop them)",
            [g.to_dict() for g in report.unidentifiable],
            arguments=("fix", "reduce"),
        )
    dropped = [d for _, d in selection.dropped]
    kinds = [model.kinds[k] for k in range(len(model.kinds)) if k not in dropped_kinds]
    if not kinds:
        raise CalibrationError("nothing to fit: none of the parameters is identifiable")
    kept = ParameterModel(model.table, kinds, model.n_markers, model.orientation)
    kept.setup = model.setup.copy()
    columns = [k for k in range(len(model.kinds)) if k not in dropped_kinds]
    full = Normal.of_gram(R_aug.T @ R_aug)
    normal = Normal(full.JTJ[np.ix_(columns, columns)], full.JTr[columns], full.ssr)
    return kept, dropped, _Start(r, normal)


def _warn_parallel_axes(model: ParameterModel) -> None:
    """DH is ill-conditioned where consecutive axes are parallel (a small tilt there is a
    huge d); say so when such entries are fitted."""
    if isinstance(model.table, UrdfArm):  # no DH rows: its placements have no such trouble
        return
    rows = model.table.rows()
    fitted = {(k.joint, k.field) for k in model.kinds if isinstance(k, DHEntry)}
    pairs = [
        (i, i + 1)
        for i in range(1, len(rows))
        if abs(np.sin(rows[i - 1 if model.table.convention == "standard" else i].alpha)) < 1e-9
        and rows[i - 1].revolute
        and rows[i].revolute
        and any((j, "d") in fitted for j in (i, i + 1))
    ]
    if not pairs:
        return
    which = join_and([f"{a}–{b}" for a, b in pairs])
    placed = {int(k.joint[5:]) for k in model.kinds if isinstance(k, Placement)}
    d = [f"joint{j}.d" for j in sorted({j for p in pairs for j in p}) if (j, "d") in fitted]
    if any(j in placed for p in pairs for j in p):  # placement is fitted there already
        cure = (f"the placement corrections fitted there describe such a tilt, so leave the d"
                f" entries out (--fix {','.join(d)})")  # fmt: skip
    else:
        cure = "placement corrections stay well-conditioned there (--params placement, not dh)"
    log.warning(
        "joints %s have parallel axes: their DH d is ill-conditioned there (a small tilt"
        " between parallel axes becomes a huge d), so the fit may stop short; %s",
        which,
        cure,
    )


# --- 5. solve -----------------------------------------------------------------------------


class _Solved(Protocol):
    """What the calibration reads of a solver's result: robokin's
    :class:`~robokin.calibration.least_squares.Solution`, or scipy's for a robust loss."""

    @property
    def x(self) -> Array: ...

    @property
    def message(self) -> str: ...


def _solve(
    res: Residuals, v0: Array, loss: str, f_scale: float | None, first: Normal | None = None
) -> tuple[_Solved, BoolArray, float | None]:
    """The solution (``.x``, ``.message``), the inlier mask of the fitted samples and the
    robust loss's scale.

    Least squares by :func:`robokin.calibration.least_squares.levenberg_marquardt` (normal
    equations,
    no scipy); a robust loss then by ``scipy.optimize.least_squares`` (``trf``) from there.
    """
    offset = len(res.evaluations) - (first is not None)  # ``first``'s MSE is recorded
    least = levenberg_marquardt(res.normal, v0, ftol=_TOL, xtol=_TOL, gtol=_TOL, start=first)
    res.history.extend(res.evaluations[offset + k] for k in least.accepted)
    if not np.isfinite(least.ssr):
        raise CalibrationError("the fit does not give finite numbers (check the measurements)")
    N = len(res.data.q)
    inliers = np.ones(N, dtype=bool)
    if loss == "linear":
        return least, inliers, None
    from scipy import optimize

    def run(v_start: Array, scale: float) -> Any:  # scipy's OptimizeResult
        with np.errstate(over="ignore", invalid="ignore"):
            try:
                solution = optimize.least_squares(
                    res.residuals, v_start, jac=res.jacobian, method="trf", loss=loss,
                    f_scale=scale, x_scale="jac", ftol=_TOL, xtol=_TOL, gtol=_TOL,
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
    solution: _Solved = run(least.x, scale)
    if f_scale is None:  # once more with the scale of the robust fit's own residuals
        scale = _scale_of(res.residuals(solution.x))
        solution = run(solution.x, scale)
    r = res.residuals(solution.x).reshape(N, -1)
    sigma = _robust_sigma(r)
    inliers = np.sum(r**2, axis=1) <= _chi2_999(r.shape[1]) * sigma**2
    return solution, inliers, scale


_TOL = 1e-12  # the solvers' ftol, xtol and gtol


def _scale_of(r: Array) -> float:
    return max(1.5 * _robust_sigma(r), 1e-12)


def _robust_sigma(residuals: Array) -> float:
    """σ per coordinate from the median absolute deviation of the residuals."""
    r = residuals.ravel()
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


@dataclass(frozen=True)
class _Fit:
    """The solve stage's outcome: residual function, solution, inliers, σ of the weights."""

    residuals: Residuals
    solution: _Solved
    inliers: BoolArray
    f_scale: float | None
    sigma_pos: float  # [m]
    sigma_rot: float | None  # [rad]


def _fit(model: ParameterModel, data: FitData, options: Options, start: _Start) -> _Fit:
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
        solution, inliers, scale = _solve(res, v, options.loss, options.f_scale, first)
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
    return _Fit(res, solution, inliers, scale, sigma_pos, sigma_rot if oriented else None)


_PRIOR_ROUNDS = 30  # at most this many fits while σ settles under a prior
_SIGMA_SETTLED = 1e-4  # the relative change of σ at which it has


_SIGMA_FIRST = 1e-2  # × the start's RMS: σ's first guess under a prior


def _start_sigma(residuals: Array, n_markers: int) -> float:
    """The RMS position error per axis [m] of unit-weight residuals ``(N, width)``.  Under a
    prior σ starts at :data:`_SIGMA_FIRST` of it: the first fit is then nearly the plain one
    (the prior only holds what the data cannot see), whose σ is close to the settled one."""
    pos = residuals[:, : 3 * n_markers]
    return max(float(np.sqrt(np.mean(pos**2))), 1e-12)


# --- 5–6 until settled: what the measurements resolve, and a plausible set-up -------------

_SETTLE_ROUNDS = 8  # fits at most; each round before the last drops or holds something
_REACH_POSES = 4096  # poses enough to find the reach


def _settle(problem: _Problem, options: Options) -> tuple[_Problem, _Fit, Statistics]:
    """Fit, then drop the group members these measurements cannot resolve and hold a
    ``world`` or marker the fit put out of reach; refit until nothing changes (bounded).
    Under a prior, what is resolvable is judged on the data rows alone (the prior does not
    make a parameter resolvable: README, "Priors"), and every refit has the prior.

    Resolvable is judged at the start and at the solution on the residuals over their noise
    with physical scales (:func:`robokin.calibration.identifiability.resolvable`): the stated σ,
    else σ̂
    of the first fit, the one with every parameter asked for (a later fit without some is
    worse, and its misfit is not the instrument's noise).  Names given singly that cannot be
    resolved raise, unless ``reduce``.
    """
    reach = _reach(problem.model, problem.data)
    problem = _before_fitting(problem, options, reach)
    noise: tuple[float, float] | None = None
    for attempt in range(_SETTLE_ROUNDS):
        fitted = _fit(problem.model, problem.data, options, problem.start)
        res, v, inliers = fitted.residuals, fitted.solution.x, fitted.inliers
        # the data's factor judges what they resolve; the statistics' has the prior under it
        r, R_data = res.factored(v, None if inliers.all() else inliers, data_only=True)
        at_solution = (r, with_prior(R_data, res.prior, v))
        noise = noise or _noise(fitted, options, r)
        if attempt == _SETTLE_ROUNDS - 1:
            break  # the last fit stands
        settled = _judge(problem, fitted, options, reach, noise, R_data)
        if settled is None:
            break
        problem = settled
    return problem, fitted, _statistics(fitted, problem.fit_poses, at_solution)


def _reach(model: ParameterModel, data: FitData) -> float:
    """The arm's reach [m]: the farthest nominal tool0 from base_link over the poses (over
    about :data:`_REACH_POSES` of them, evenly spread: as good for a scale)."""
    Q = data.q[:: max(1, len(data.q) // _REACH_POSES)]
    p = _nominal_tool(model, Q)[:, :3, 3]
    return max(float(np.sqrt(np.einsum("ij,ij->i", p, p).max())), 1e-3)


def _noise(fitted: _Fit, options: Options, r: Array) -> tuple[float, float]:
    """σ_pos [m] and σ_rot [rad] of the measurements: as stated, else as the fit estimated
    them (with orientations), else σ̂ of its position residuals ``r`` (weighted, per sample;
    per coordinate, on the inliers, over the degrees of freedom; an exact fit's is
    rounding, floored as in :func:`_fit`)."""
    if fitted.sigma_rot is not None:
        return fitted.sigma_pos, fitted.sigma_rot
    if options.sigma_pos:
        return options.sigma_pos, 1.0
    used = r[fitted.inliers] / fitted.residuals.w_pos
    dof = used.size - len(fitted.solution.x)
    return max(float(np.sqrt(np.einsum("ij,ij->", used, used) / dof)), 1e-12), 1.0


def _weighted_factors(
    problem: _Problem, fitted: _Fit, noise: tuple[float, float], R_solution: Array
) -> tuple[Array, Array]:
    """Triangular factors of the Jacobian of the residuals over their ``noise``, at the
    start and at the solution (over the fit's inliers), from those at hand where the
    weights allow: ``R_solution`` of the fit's weighted residuals, the start's normal
    equations (unit weights)."""
    res, inliers, P = fitted.residuals, fitted.inliers, len(fitted.solution.x)
    keep = None if inliers.all() else inliers
    weighted = Residuals(res.model, res.data, 1.0 / noise[0], 1.0 / noise[1])
    if res.data.rotations is None:  # one weight: the factors scale
        R_sol = R_solution[:P, :P] / (res.w_pos * noise[0])
        if keep is None:
            return _root(problem.start.normal.JTJ) / noise[0], R_sol
    elif (res.w_pos, res.w_rot) == (1.0 / noise[0], 1.0 / noise[1]):
        R_sol = R_solution[:P, :P]
    else:
        R_sol = weighted.factored(fitted.solution.x, keep)[1][:P, :P]
    return weighted.factored(problem.model.start(), keep)[1][:P, :P], R_sol


def _judge(
    problem: _Problem,
    fitted: _Fit,
    options: Options,
    reach: float,
    noise: tuple[float, float],
    R_solution: Array,
) -> _Problem | None:
    """The problem with what the fit cannot resolve dropped and an implausible set-up held,
    or None when the fit stands.  ``R_solution``: the factor of the fit's data rows at its
    solution (a prior's rows left out: they resolve nothing)."""
    model = problem.model
    v0, v = model.start(), fitted.solution.x
    order = _order(model)
    factors = _weighted_factors(problem, fitted, noise, R_solution)
    drops = _unresolved(problem, factors, options, reach)
    if not drops:
        drops = _rank_deficient(model, problem.grouped, R_solution[: len(v), : len(v)], order)
    if drops:  # the set-up is judged once the fit resolves what it fits
        _warn_inseparable(model, drops)
    else:
        drops = _implausible(model, v, v0, reach)
    return _without(problem, drops, order) if drops else None


def _root(G: Array) -> Array:
    """A factor ``R`` with ``RᵀR = G`` (symmetric, positive semi-definite) that a singular
    ``G`` does not stop (unlike Cholesky)."""
    w, V = np.linalg.eigh(G)
    return np.sqrt(np.clip(w, 0.0, None))[:, None] * V.T


def _order(model: ParameterModel) -> list[int]:
    """The fitted columns in the order the base-parameter choice visits them."""
    return [model.kinds.index(k) for k in chain_order(model.kinds, model.table)]


def _unresolved(
    problem: _Problem, factors: Sequence[Array], options: Options, reach: float
) -> dict[int, Dropped]:
    """What :func:`robokin.calibration.identifiability.resolvable` drops on any of ``factors`` (of
    the
    Jacobian over the noise); raises for names given singly, unless ``reduce``."""
    model = problem.model
    scales, order = physical_scales(model.kinds, model.table, reach), _order(model)
    drops: dict[int, Dropped] = {}
    for R in factors:
        for k, d in resolvable(R, model.names, order, scales).dropped:
            drops.setdefault(k, d)
    broken = [k for k in drops if model.kinds[k] not in problem.grouped]
    if broken and not options.reduce:
        sentences = "; ".join(drops[k].sentence() for k in sorted(broken))
        raise IdentifiabilityError(
            f"these measurements cannot resolve {join_and([model.names[k] for k in broken])}"
            f" ({sentences}; fix parameters at their nominal values with fix=…, or let"
            " reduce=True drop them)",
            [drops[k].to_dict() for k in sorted(broken)],
            arguments=("fix", "reduce"),
        )
    return drops


def _before_fitting(problem: _Problem, options: Options, reach: float) -> _Problem:
    """Drops what the start already shows the measurements cannot resolve, so that the first
    fit does not slide along it (hundreds of evaluations).  The noise is as stated, else
    that of the linearised fit at the start (:func:`_linearised_gram`; the geometric errors
    being small, about the fit's); not for a robust loss, whose outliers await its fit."""
    if options.loss != "linear":
        return problem
    gram = _linearised_gram(problem, options)
    if gram is None:
        return problem
    drops = _unresolved(problem, [_root(gram)], options, reach)
    if not drops:
        return problem
    _warn_inseparable(problem.model, drops)
    return _without(problem, drops, _order(problem.model))


def _linearised_gram(problem: _Problem, options: Options) -> Array | None:
    """JᵀJ at the start of the residuals over their noise (None if a σ is rounding).

    Positions alone: from the start's normal equations, σ̂² being the residuals' part outside
    the Jacobian's span over the degrees of freedom.  With orientations: from the Grams of the
    position rows and of the rotation rows, each σ estimated from the linearised step's
    residuals and the step taken again with them, three times (as :func:`_fit` does)."""
    normal, P = problem.start.normal, len(problem.start.normal.JTr)
    N, width = problem.start.residuals.shape
    if problem.data.rotations is None:
        sigma = options.sigma_pos
        if not sigma:
            step, *_ = np.linalg.lstsq(normal.JTJ, normal.JTr, rcond=1e-14)
            ssr = max(normal.ssr - float(normal.JTr @ step), 0.0)
            sigma = float(np.sqrt(ssr / (N * width - P)))
        return normal.JTJ / sigma**2 if sigma > 1e-12 else None
    v0 = problem.model.start()
    grams = []
    for weights in ((1.0, 0.0), (0.0, 1.0)):  # the position rows, the rotation rows
        R_aug = Residuals(problem.model, problem.data, *weights).factored(v0)[1]
        grams.append(R_aug.T @ R_aug)
    rows = (N * (width - 3), N * 3)
    stated = (options.sigma_pos, options.sigma_rot)
    sigmas: list[float] = [stated[0] or 1e-3, stated[1] or 1e-3]
    for _ in range(3):
        A = grams[0][:P] / sigmas[0] ** 2 + grams[1][:P] / sigmas[1] ** 2
        step, *_ = np.linalg.lstsq(A[:, :P], A[:, P], rcond=1e-14)
        for k, G in enumerate(grams):  # ‖r − J·step‖² of those rows, per row, over dof
            left = G[P, P] - 2.0 * step @ G[:P, P] + step @ G[:P, :P] @ step
            sigmas[k] = stated[k] or float(np.sqrt(max(left, 0.0) / rows[k] / (1 - P / N / width)))
    if min(sigmas) <= 1e-12:
        return None
    return grams[0][:P, :P] / sigmas[0] ** 2 + grams[1][:P, :P] / sigmas[1] ** 2


def _rank_deficient(
    model: ParameterModel, grouped: frozenset[Kind], R: Array, order: list[int]
) -> dict[int, Dropped]:
    """Group members that :func:`_statistics` would find numerically unidentifiable at the
    solution (``R``: the data rows' factor there, so a prior does not keep them; exact data,
    where σ̂ is rounding): of each such group, its last member in chain ``order`` that came
    from a group."""
    names = model.names
    out: dict[int, Dropped] = {}
    for group in analyse(R, names).unidentifiable:
        members = [names.index(n) for n in group.params]
        free = [k for k in order if k in members and model.kinds[k] in grouped]
        if free:
            others = tuple(n for n in group.params if n != names[free[-1]])
            out[free[-1]] = Dropped(names[free[-1]], others)
    return out


def _implausible(model: ParameterModel, v: Array, v0: Array, reach: float) -> dict[int, Dropped]:
    """The fitted ``world`` members when the fit moved it farther than the reach from its
    start, and a marker's translation members when the fit put it farther than the reach
    from tool0, each frame with one warning."""
    out: dict[int, Dropped] = {}

    def fitted(frame: str, axes: Sequence[str]) -> list[int]:
        kinds = [FrameAxis(frame, a) for a in axes]
        return [k for k, kind in enumerate(model.kinds) if kind in kinds]

    def hold(frame: str, members: list[int], why: str) -> None:
        log.warning("%s: %s, farther than the arm's reach (%.3g m)", frame, why, reach)
        out.update({k: Dropped(model.names[k], (), why) for k in members})

    start, end = model.frame_at(v0, "world")[:3, 3], model.frame_at(v, "world")[:3, 3]
    moved = float(np.linalg.norm(end - start))
    if fitted("world", AXES) and moved > reach:
        hold("world", fitted("world", AXES), f"held at its start: the fit moved it {moved:.3g} m")
    for frame in model.marker_frames:
        far = float(np.linalg.norm(model.frame_at(v, frame)[:3, 3]))
        if fitted(frame, AXES[:3]) and far > reach:
            why = f"held at tool0's origin: the fit put it {far:.3g} m from tool0"
            hold(frame, fitted(frame, AXES[:3]), why)
    return out


def _warn_inseparable(model: ParameterModel, drops: dict[int, Dropped]) -> None:
    """One warning per marker whose dropped translation members the world frame absorbs
    (:func:`_without` holds them at tool0's origin)."""
    for frame in model.marker_frames:
        shifts = [FrameAxis(frame, a) for a in AXES[:3]]
        mixed = [model.names[k] for k, d in drops.items() if model.kinds[k] in shifts
                 and any(a.startswith("world.") for a in d.absorbed_by)]  # fmt: skip
        if mixed:
            log.warning(
                "%s: these poses cannot separate it from the world frame (the tool's orientation"
                " barely changes between them): %s held at tool0's origin",
                frame,
                join_and(mixed),
            )


def _without(problem: _Problem, drops: dict[int, Dropped], order: list[int]) -> _Problem:
    """``problem`` with the ``drops`` no longer fitted: the arm's at nominal, ``world`` at its
    start, a marker's translation at tool0's origin (its start leans on what was dropped);
    ``world`` then registered again with the markers so held."""
    model = problem.model
    kinds = [kind for k, kind in enumerate(model.kinds) if k not in drops]
    if not kinds:
        raise CalibrationError("nothing to fit: these measurements resolve none of the parameters")
    kept = ParameterModel(model.table, kinds, model.n_markers, model.orientation)
    kept.setup = model.setup.copy()
    zeroed = False
    for k in drops:
        kind = model.kinds[k]
        if (
            isinstance(kind, FrameAxis)
            and kind.frame.startswith("marker")
            and kind.axis in AXES[:3]
        ):
            kept.setup[kept.slot_of(kind)] = 0.0
            zeroed = True
    world = [FrameAxis("world", a) for a in AXES]
    if zeroed and all(kind in kinds for kind in world):
        _register_world(kept, problem.data)
    dropped = [*problem.dropped, *(drops[k] for k in order if k in drops)]
    return replace(problem, model=kept, dropped=dropped, start=_start_of(kept, problem.data))


def _register_world(model: ParameterModel, data: FitData) -> None:
    """``world``'s start registered again onto the nominal arm with the markers as set."""
    tool = _nominal_tool(model, data.q)
    markers = np.array([model.frame_at(None, f)[:3, 3] for f in model.marker_frames])
    found = register(tool, data.points, markers, fit_world=True, fit_markers=False)
    model.set_frame("world", found.world)


def _start_of(model: ParameterModel, data: FitData) -> _Start:
    """The residuals and normal equations at ``model``'s start, unit weights."""
    r, R_aug = Residuals(model, data, 1.0, 1.0).factored(model.start())
    return _Start(r, Normal.of_gram(R_aug.T @ R_aug))


@dataclass(frozen=True)
class SetupFit:
    """The nominal arm with only its set-up fitted: ``model`` (the nominal arm, its kinds
    the set-up's: ``world``, markers), ``values`` the fitted values of those kinds, and the
    errors there: positions ``(N, K, 3)`` [m] and rotation vectors ``(N, 3)`` [rad] (or
    None)."""

    model: ParameterModel
    values: Array
    positions: Array
    rotations: Array | None

    def rmse(self, samples: Measurements) -> float:
        """The RMS 3-D position error [m] of this arm and set-up on other ``samples``."""
        return _rmse(self.model, self.values, samples)


def _rmse(model: ParameterModel, v: Array, samples: Measurements) -> float:
    """The RMS 3-D position error [m] of ``model`` at ``v`` on ``samples``."""
    return float(np.sqrt(mse(Residuals(model, fit_data(samples), 1.0, 1.0).raw(v)[0])))


def fit_setup_only(
    model: ParameterModel, data: FitData, sigma_pos: float = 1.0, sigma_rot: float = 1e-3
) -> SetupFit:
    """The best the nominal arm can do: least squares over ``model``'s set-up parameters
    (those of ``world`` and the markers it fits; the arm's own held nominal), from its
    set-up (the registered start: :attr:`ParameterModel.setup`), the residuals weighted by
    1 / ``sigma_pos`` [m] and 1 / ``sigma_rot`` [rad] as the calibration weighs them.

    A small Levenberg–Marquardt problem (at most 6 + 6 + 3 (K − 1) parameters, K markers);
    with no set-up parameters in ``model`` it is the nominal arm at the start.  This is the
    calibration's "before" (README, "robokin calibrate")."""
    kinds = [k for k in model.kinds if isinstance(k, FrameAxis) and k.setup]
    setup = ParameterModel(model.table, kinds, model.n_markers, model.orientation)
    setup.setup = model.setup.copy()
    v = setup.start()
    res = Residuals(setup, data, 1.0 / sigma_pos, 1.0 / sigma_rot)
    if kinds:
        v = levenberg_marquardt(res.normal, v, ftol=_TOL, xtol=_TOL, gtol=_TOL).x
    positions, rotations = res.raw(v)
    return SetupFit(setup, v, positions, rotations)


# --- 6. statistics and the result ---------------------------------------------------------


@dataclass(frozen=True)
class Statistics:
    """Standard errors (1σ), correlation, the degrees of freedom of the intervals, σ̂² of the
    weighted residuals (SSR / (m − p)), Student-t 95 % quantile and the identifiability at
    the solution."""

    std_errors: Array
    correlation: Array
    dof: int
    sigma2: float
    t95: float
    identifiability: Identifiability
    method: str = "rows"  # how the standard errors were computed (see StandardErrors)
    n_poses: int = 0  # the distinct poses among the samples the statistics are over


def _statistics(
    fitted: _Fit, poses: IntArray | None = None, factored: tuple[Array, Array] | None = None
) -> Statistics:
    """Nonlinear least-squares statistics at the solution, on the inliers.  ``poses``: the
    pose of each fitted sample (:meth:`Measurements.pose_ids`) when some are repeats, else
    None (see :func:`_covariance`); ``factored``: :meth:`Residuals.factored` at the solution
    (over the inliers), if at hand."""
    res, v, inliers = fitted.residuals, fitted.solution.x, fitted.inliers
    r, R_aug = factored or res.factored(v, None if inliers.all() else inliers)
    P = len(v)
    if not inliers.all():
        r = r[inliers]
    dof = r.size - P
    sigma2 = float(np.einsum("ij,ij->", r, r) / dof)
    R = R_aug[:P, :P]
    ident = analyse(R, res.model.names)
    if ident.rank < P:
        sentences = "; ".join(g.sentence for g in ident.unidentifiable)
        raise IdentifiabilityError(
            f"at the solution, {sentences} (fix parameters with fix=…)",
            [g.to_dict() for g in ident.unidentifiable],
            arguments=("fix",),
        )
    if ident.condition_number is not None and ident.condition_number > ILL_CONDITIONED:
        log.warning(
            "the poses barely tell %s apart (condition number %.3g): expect large error bars",
            join_and(poorly_told_apart(R, res.model.names, ILL_CONDITIONED)),
            ident.condition_number,
        )
    errors = _covariance(res, v, r, R, sigma2, poses, inliers)
    return Statistics(
        std_errors=errors.std_errors,
        correlation=errors.correlation,
        dof=errors.dof,
        sigma2=sigma2,
        t95=t_quantile(0.975, errors.dof),
        identifiability=ident,
        method=errors.method,
        n_poses=errors.n_poses,
    )


@dataclass(frozen=True)
class StandardErrors:
    """The estimates' standard errors (1σ) and correlation, the degrees of freedom of their
    intervals and how they were computed: ``method`` ``"rows"`` (σ̂² (JᵀJ)⁻¹, every sample
    an independent measurement) or ``"poses"`` (repeats of a pose share its model error:
    README, "Repeated poses"), over ``n_poses`` distinct poses."""

    std_errors: Array
    correlation: Array
    dof: int
    method: str
    n_poses: int


def _covariance(
    res: Residuals,
    v: Array,
    r: Array,
    R: Array,
    sigma2: float,
    poses: IntArray | None,
    inliers: BoolArray,
) -> StandardErrors:
    """The standard errors at ``v`` from the weighted residuals ``r`` ``(n, width)`` of the
    ``inliers`` (a mask of ``res``'s samples), the factor ``R`` of their JᵀJ and
    σ̂² = SSR / (m − p); ``poses``: each of ``res``'s samples' pose, or None when none repeats.

    Without repeats: σ̂² (JᵀJ)⁻¹ with m − p degrees of freedom.  With repeats, each pose's
    mean residual is one observation of its own (the model error it has is shared by its
    repeats): see :func:`_pose_covariance`, with width · P − p degrees of freedom."""
    P = len(v)
    _, s, Vt = np.linalg.svd(R)
    unscaled = (Vt.T / s**2) @ Vt  # (JᵀJ)⁻¹
    # from (JᵀJ)⁻¹, which σ̂² only scales: defined even for an exact fit (σ̂ = 0)
    root = np.sqrt(np.diag(unscaled))
    rows = StandardErrors(np.sqrt(np.diag(sigma2 * unscaled)), unscaled / np.outer(root, root),
                          r.size - P, "rows", len(r))  # fmt: skip
    if poses is None:
        return rows
    kept = np.flatnonzero(inliers)
    _, first, ids = np.unique(poses[kept], return_index=True, return_inverse=True)
    n_poses = len(first)
    dof = r.shape[1] * n_poses - P
    if n_poses == len(r):
        return rows
    if dof <= 0:
        log.warning(
            "%d poses (with repeats) leave no degrees of freedom for %d parameters: the"
            " standard errors count the repeats as new poses",
            n_poses,
            P,
        )
        return replace(rows, n_poses=n_poses)
    cov = _pose_covariance(res, v, r, ids.reshape(-1), kept[first], unscaled, dof)
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    # an exact fit (no error at all) has the shape of its covariance from (JᵀJ)⁻¹
    correlation = cov / np.outer(se, se) if np.all(se > 0.0) else rows.correlation
    return StandardErrors(se, correlation, dof, "poses", n_poses)


def _pose_covariance(
    res: Residuals, v: Array, r: Array, ids: IntArray, first: IntArray, unscaled: Array, dof: int
) -> Array:
    """The covariance of the estimates when samples repeat poses: ``ids`` ``(n,)`` the pose
    (0 … P−1) of each row of ``r``, ``first`` a sample of each pose (an index into ``res``'s
    data), ``unscaled`` (JᵀJ)⁻¹,
    ``dof`` = width · P − p.  With a prior ``unscaled`` is (JᵀJ + Λ)⁻¹ (``res.prior``).

    The error of pose g's mean residual r̄_g (per coordinate) has the variance
    τ² + σ_w² / n_g: a model error τ² shared by the pose's n_g repeats, and the scatter σ_w²
    of the repeats about their mean, averaged.  σ_w² is the pooled scatter within poses, and
    τ² = max(0, Σ‖r̄_g‖² / dof − σ_w² · mean(1 / n_g)) (moments).  The least-squares
    estimate weighs pose g by n_g, so its covariance is
    (JᵀJ)⁻¹ (τ² Σ_g n_g² J_gᵀ J_g + σ_w² JᵀJ) (JᵀJ)⁻¹, J_g the pose's Jacobian; with equal
    repeats this is exactly that of a fit to the pose means.  With a prior the sandwich
    has the prior's information in the bread and the data's alone in the meat:
    (JᵀJ + Λ)⁻¹ (τ² Σ_g n_g² J_gᵀ J_g + σ_w² JᵀJ) (JᵀJ + Λ)⁻¹ (README, "Priors")."""
    n_poses, width = len(first), r.shape[1]
    counts = np.bincount(ids, minlength=n_poses).astype(float)
    sums = [np.bincount(ids, weights=r[:, c], minlength=n_poses) for c in range(width)]
    means = np.stack(sums, axis=1) / counts[:, None]
    spread = r - means[ids]
    within = float(np.einsum("ij,ij->", spread, spread)) / (width * (len(r) - n_poses))
    between = float(np.einsum("ij,ij->", means, means)) / dof
    tau2 = max(between - within * float(np.mean(1.0 / counts)), 0.0)
    M = _pose_gram(res, v, first, counts)
    cov = tau2 * (unscaled @ M @ unscaled) + within * unscaled
    prior = res.prior
    if prior is not None and len(prior.columns):  # JᵀJ = (JᵀJ + Λ) − Λ in the meat
        side = unscaled[:, prior.columns] * prior.weight
        cov -= within * (side @ side.T)
    return cov


_POSE_BLOCK = 4096  # poses per block of _pose_gram


def _pose_gram(res: Residuals, v: Array, rows: IntArray, weights: Array) -> Array:
    """``Σ_g w_g² J_gᵀ J_g`` over the samples ``rows`` of ``res``'s data (one per pose;
    ``weights`` w_g), J_g the weighted residuals' Jacobian of that sample at ``v``."""
    data, P = res.data, len(v)
    M = np.zeros((P, P))
    for a in range(0, len(rows), _POSE_BLOCK):
        take = rows[a : a + _POSE_BLOCK]
        turns = None if data.rotations is None else data.rotations[take]
        part = FitData(data.q[take], data.points[take], turns)
        _, J = Residuals(res.model, part, res.w_pos, res.w_rot, general=res.general).both(v)
        Jw = (J.reshape(len(take), -1, P) * weights[a : a + _POSE_BLOCK, None, None]).reshape(-1, P)
        M += Jw.T @ Jw
    return M


def calibrate(
    table: Table | UrdfArm,
    measurements: Measurements,
    params: Sequence[str] | None = None,
    loss: str = "linear",
    *,
    fix: Sequence[str] = (),
    holdout: float | None = None,
    seed: int = 0,
    f_scale: float | None = None,
    reduce: bool = False,
    sigma: Mapping[str, float] | None = None,
    validate: Measurements | None = None,
    units: str = "m",
    angles: str = "rad",
    prior: Mapping[str, float] | None = None,
) -> CalibrationResult:
    """Fit the arm's geometry (and the measuring set-up) to measured positions/orientations.

    Arguments:

    - ``table``: the nominal arm, a :class:`Table` (see :func:`robokin.load_table`) or a URDF
      chain (``robokin.urdf.arm.load_urdf_arm``); it is not changed.
    - ``measurements``: samples from :func:`robokin.read_measurements` (joint values [rad, m],
      points [m] in the instrument's frame, optional orientations).
    - ``params``: what to fit (default ``None``: every named parameter of the table, or
      ``"auto"`` for a model without any), ``"auto"`` (chosen by cross-validation, below) or
      a list of names and groups:

      - ``"l2"``: a named parameter of the table;
      - ``"joint2.a"``, ``"joint3.theta"``: one DH entry (``a``, ``alpha``, ``d``, ``theta``)
        of a joint counted from 1;
      - ``"base.x"`` … ``"base.yaw"``, ``"tool.z"``, ``"tool.roll"``: the table's base and
        tool transforms (``x y z roll pitch yaw``);
      - ``"world.x"`` … ``"world.yaw"``: base_link in the instrument's frame;
      - ``"marker.x"``, ``"marker.y"``, ``"marker.z"`` (``"marker.roll"`` … with
        orientations; ``"marker1.x"`` … with several markers): the measured point in tool0;
      - for a URDF chain, ``"<joint>.x"`` … ``"<joint>.yaw"`` (placement corrections) and
        ``"<joint>.offset"``;
      - groups ``"dh"`` (every DH entry), ``"offsets"`` (every joint's zero), ``"world"``,
        ``"marker"``, ``"parameters"`` (every named parameter), ``"placement"`` (URDF).

      Members of a group that the measurements cannot identify — or resolve through their
      noise (``sigma``, else σ̂) — are dropped and the fit redone (``result.dropped`` says
      what absorbs each); a name given singly that cannot be identified raises, unless
      ``reduce``.  A ``world`` the fit moves farther than the arm's reach from its start, or
      a marker it puts farther than that from tool0 or cannot separate from ``world``, is
      held (at the start; at tool0's origin) with a warning.
    - ``loss``: ``"linear"`` (least squares), ``"huber"`` or ``"soft_l1"`` (robust; samples
      beyond the χ² 99.9 % bound become ``result.outliers`` and the statistics leave them out).
    - ``fix``: names held at their nominal values.
    - ``holdout``: a fraction in (0, 1) of the poses kept out of the fit, each with all its
      repeats (rows with identical joint values; split by ``seed``), reported as
      ``result.rmse_holdout`` [m].
    - ``seed``: the seed of that split.
    - ``f_scale``: the robust loss's scale [m] (default: from the median absolute deviation).
    - ``reduce``: drop single names the poses cannot identify instead of raising.
    - ``sigma``: ``{"pos": σ [m], "rot": σ [rad]}`` fixes the residual weights (default:
      estimated from the data).
    - ``validate``: a second :class:`Measurements`, never fitted, reported as
      ``result.rmse_validate`` [m].
    - ``units``, ``angles``: the units the files were written in (``"m"``/``"mm"``,
      ``"rad"``/``"deg"``); they label the report only, the measurements being in SI units.
    - ``prior``: ``{"length": [m], "angle": [rad]}`` (either may be left out: 1 mm, 1 mrad)
      makes the fit a maximum a posteriori one, adding ``Σ ((p − p_nominal) / tolerance)²``
      over the arm's parameters (not ``world``/``marker``); the standard errors and the
      identifiability include it (least squares only).

    ``params="auto"`` (the default for a model without named parameters: a URDF chain,
    ``ur5``) chooses what to fit by cross-validation over whole poses
    (:func:`robokin.calibration.selection.choose`): ``result.selection`` holds the candidates.

    Returns a :class:`CalibrationResult`: ``result.params`` (each ``name``, ``nominal``,
    ``estimate``, ``std_error``, ``ci95``), ``result.table`` (the calibrated arm),
    ``result.frames`` (``{"world": 4×4, "marker": 4×4}``), errors before (the nominal arm,
    its set-up fitted) and after, the identifiability analysis; ``result.to_dict()`` is
    ``calibration.json``.  See the README, "robokin calibrate", for the method.

    Raises :class:`IdentifiabilityError` when the poses cannot tell parameters given by name
    apart (``.combinations`` says which), :class:`CalibrationError` for an unknown name or
    loss, a joint count that does not match, data that cannot be in the stated units, or a
    fit that does not give finite numbers.
    """
    names = (params,) if isinstance(params, str) else params
    if names is None and not table.params:
        names = (AUTO,)  # nothing named to fit: the data choose
    options = Options(
        tuple(names) if names is not None else None, loss, tuple(fix), holdout, seed,
        f_scale, reduce, (sigma or {}).get("pos"), (sigma or {}).get("rot"),
        None if prior is None else Tolerances.of(prior),
    )  # fmt: skip
    options.check()
    if measurements.q.shape[1] != table.n:
        raise CalibrationError(
            f"the measurements have {measurements.q.shape[1]} joint values, {table.name} has"
            f" {table.n} joints"
        )
    unit_names = {"positions": units, "angles": angles}
    auto = options.params is not None and AUTO in options.params
    # the selection's many small eigen- and singular-value problems run several times
    # slower with BLAS's helper threads than on one (on a busy machine above all)
    with _one_blas_thread(measurements.n_samples >= _BLAS_SAMPLES or auto):
        if auto:
            from robokin.calibration.selection import choose

            return choose(table, measurements, options, validate, unit_names)
        return _calibrate(table, measurements, options, validate, unit_names)


@dataclass(frozen=True)
class _Problem:
    """The prepared calibration: the identifiable model (registered set-up) and its data."""

    model: ParameterModel
    dropped: list[Dropped]
    data: FitData
    fit: IntArray  # indices of the fitted samples
    hold: IntArray  # and of the held-out ones
    start: _Start
    poses: IntArray  # the pose of every sample read (Measurements.pose_ids)
    grouped: frozenset[Kind] = frozenset()  # the kinds that came from a group

    @property
    def fit_poses(self) -> IntArray | None:
        """The pose of each fitted sample, or None when none of them repeats another."""
        counts = np.bincount(self.poses)
        return self.poses[self.fit] if counts[self.poses[self.fit]].max() > 1 else None


def _prepare(table: Table | UrdfArm, m: Measurements, options: Options, units: str) -> _Problem:
    """Stages 2–4: the model, the split, the registered start and the identifiable set."""
    model, grouped = _model(table, m, options)
    poses = m.pose_ids()
    fit, hold = _split(poses, options.holdout, options.seed)
    data = fit_data(m if len(fit) == m.n_samples else m.take(fit))
    width = 3 * m.n_markers + (3 if m.rotations is not None else 0)
    if width * len(fit) <= len(model.kinds):
        raise CalibrationError(
            f"{len(fit)} samples are too few to fit {len(model.kinds)} parameters", file=m.source
        )
    factored = _start(model, data, units)
    model, dropped, start = _identify(model, data, grouped, options.reduce, factored)
    if any(isinstance(k, DHEntry) for k in grouped):  # the dh group was asked for
        _warn_parallel_axes(model)
    return _Problem(model, dropped, data, fit, hold, start, poses, frozenset(grouped))


def _calibrate(
    table: Table | UrdfArm,
    measurements: Measurements,
    options: Options,
    validate: Measurements | None,
    units: dict[str, str],
) -> CalibrationResult:
    problem = _prepare(table, measurements, options, units["positions"])
    problem, fitted, stats = _settle(problem, options)
    return _result(table, measurements, options, problem, fitted, stats, validate, units)


def _rms(rot: Array) -> float:
    """The RMS rotation angle [rad] of rotation vectors ``(N, 3)``."""
    return float(np.sqrt(np.mean(np.sum(rot**2, axis=1))))


def _result(
    table: Table | UrdfArm,
    m: Measurements,
    options: Options,
    problem: _Problem,
    fitted: _Fit,
    stats: Statistics,
    validate: Measurements | None,
    units: dict[str, str],
) -> CalibrationResult:
    """Stage 6: the result, with the errors before (the nominal arm, its set-up fitted:
    :func:`_before`) and after."""
    model, v = problem.model, fitted.solution.x
    before = _before(problem, fitted)
    before_pos, before_rot = before.positions, before.rotations
    after_pos, after_rot = fitted.residuals.raw(v)
    history = fitted.residuals.history
    mse_after = mse(after_pos)
    if history and abs(history[-1] - mse_after) <= 1e-12 * mse_after:
        history[-1] = mse_after  # the same point, its MSE summed another way
    elif not history or history[-1] != mse_after:
        history.append(mse_after)
    estimates = _estimates(model, v, stats, options.prior)
    calibrated = model.table_at(v)
    if isinstance(calibrated, Table):
        calibrated = replace(calibrated, name=f"{table.name}_calibrated", source=None)
    rmse_holdout = _rmse(model, v, m.take(problem.hold)) if len(problem.hold) else None
    rmse_validate = None if validate is None else (before.rmse(validate), _rmse(model, v, validate))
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
        history=tuple(history),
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
        units=units,
        table=calibrated,
        nominal_table=table,
        residuals_before=before_pos.reshape(-1, 3),
        residuals_after=flat_after,
        n_poses=int(problem.poses.max()) + 1,
        std_error_method=stats.method,
        prior=None if options.prior is None else options.prior.to_dict(),
    )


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


def _before(problem: _Problem, fitted: _Fit) -> SetupFit:
    """What the "before" figures are of: the nominal arm with the fit's set-up parameters
    fitted (:func:`fit_setup_only`); the fit itself when it is of the set-up alone; the
    nominal arm at the start (whose errors the start stage has) when it fits no set-up."""
    model, v = problem.model, fitted.solution.x
    setup = [k for k in model.kinds if isinstance(k, FrameAxis) and k.setup]
    if not setup:
        N, K = len(problem.fit), model.n_markers
        r = problem.start.residuals
        rotations = r[:, 3 * K :] if model.orientation else None
        return SetupFit(model, model.start(), r[:, : 3 * K].reshape(N, K, 3), rotations)
    if len(setup) == len(model.kinds):
        return SetupFit(model, v, *fitted.residuals.raw(v))
    return fit_setup_only(model, problem.data, fitted.sigma_pos, fitted.sigma_rot or 1e-3)


def _frames(model: ParameterModel, v: Array) -> dict[str, Array]:
    """The set-up frames at ``v``: ``world`` and each marker."""
    frames = {"world": model.frame_at(v, "world")}
    for frame in model.marker_frames:
        frames[frame] = model.frame_at(v, frame)
    return frames


def _split(poses: IntArray, holdout: float | None, seed: int) -> tuple[IntArray, IntArray]:
    """Indices of the fitted and held-out samples: a seeded random split of the poses
    (``poses``: each sample's, :meth:`Measurements.pose_ids`), so that the repeats of a pose
    are all on one side; ``holdout`` is the fraction of poses held out.  Without repeats
    every sample is its own pose and the split is the seeded split of the samples."""
    n = len(poses)
    if holdout is None or holdout == 0:
        return np.arange(n), np.arange(0)
    if not 0 < holdout < 1:
        raise CalibrationError(f"holdout must be a fraction between 0 and 1, got {holdout!r}",
                               value=holdout, arguments=("holdout",))  # fmt: skip
    n_poses = int(poses.max()) + 1 if n else 0
    order = np.random.default_rng(seed).permutation(n_poses)
    n_hold = round(holdout * n_poses)
    if n_hold == 0 or n_hold == n_poses:
        whole = "" if n_poses == n else f" ({n_poses} poses, each with its repeats)"
        raise CalibrationError(f"holdout={holdout} leaves no samples on one side of {n}{whole}",
                               value=holdout, arguments=("holdout",))  # fmt: skip
    held = np.zeros(n_poses, dtype=bool)
    held[order[:n_hold]] = True
    return np.flatnonzero(~held[poses]), np.flatnonzero(held[poses])


_blas: Any = None  # threadpoolctl's controller, made on first use
_BLAS_SAMPLES = 10_000  # from this many samples BLAS is held to one thread


@contextlib.contextmanager
def _one_blas_thread(wanted: bool = True) -> Iterator[None]:
    """BLAS and LAPACK on one thread while a calibration runs (if ``wanted``).

    Every large BLAS call of a fit is on a (3N, p) array of a few columns: memory-bound, so
    more threads do not make it faster, and on a busy machine (CI, a shared workstation) a
    call that waits for a descheduled helper thread makes it about twice as slow
    (docs/benchmarks.md).  Small fits make no call large enough for BLAS to use threads, and
    do not pay the controller's start-up (about 13 ms).  Without threadpoolctl nothing is
    limited.
    """
    global _blas
    if not wanted:
        yield
        return
    if _blas is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:
            _blas = False
        else:
            _blas = ThreadpoolController()
    if not _blas:
        yield
        return
    with _blas.limit(limits=1, user_api="blas"):
        yield
