"""Choosing what to fit by cross-validation: ``params="auto"``.

On tens of poses with errors the model cannot describe, a full model can fit the training
poses better and predict new ones worse than the nominal arm with its set-up fitted; on
others the full model, or the full model with a prior towards nominal, is right.  The data
choose: each candidate (the set-up alone, ``+offsets``, ``+placement`` or ``+dh``, each of
the latter also with the prior of :mod:`robokin.calibration.prior`) is fitted on all
training samples, then K times on all but one fold of whole poses
(:meth:`~robokin.io.measurements.Measurements.pose_ids`; K = min(10, poses), the folds
seeded), each fold fit starting from the full fit and predicting the poses it left out.
The lowest RMS 3-D error over the left-out poses (pooled over the folds) wins, unless a
simpler candidate is within one standard error of it (:func:`_pick`), and the winner is
refitted as an ordinary calibration.  The held-out and validation samples stay outside all
of it.

Above :data:`MAX_SAMPLES` training samples the whole choice (the set-up's check, every
candidate's fit and folds) runs on a seeded draw of whole poses up to that many samples, with
:data:`_SUBSAMPLED_FOLDS` folds, so its cost does not grow with N; the winner's refit is then
the one pass over every sample, the same fit as naming the model by ``params``.  See
docs/commands.md, "The model is chosen by the data".
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace

import numpy as np

from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.fixed import fit_model
from robokin.calibration.identifiability import analyse, triangular
from robokin.calibration.options import CalibrationOptions
from robokin.calibration.parameters import expand
from robokin.calibration.prior import Prior, Tolerances
from robokin.calibration.problem import prepare, split_poses
from robokin.calibration.residuals import Residuals, fit_data, mse
from robokin.calibration.result import CalibrationResult, Candidate, Selection
from robokin.calibration.settle import settle
from robokin.calibration.solve import Fit, solve
from robokin.errors import CalibrationError
from robokin.io.measurements import Measurements
from robokin.model.dh import Table
from robokin.model.spatial import Array, BoolArray, IntArray
from robokin.urdf.arm import UrdfArm

log = logging.getLogger(__name__)

MAX_FOLDS = 10
MAX_SAMPLES = 3000  # above this, the selection runs on a seeded subsample of whole poses
_SUBSAMPLED_FOLDS = 5  # and with fewer folds (the winner is still refitted on every sample)
SETUP = ("world", "marker")


@dataclass(frozen=True)
class Spec:
    """A candidate model: its label, what it fits and whether with the prior."""

    label: str
    params: tuple[str, ...]
    prior: bool


def candidates(table: Table | UrdfArm) -> list[Spec]:
    """The candidates in the order tried: the set-up alone, then ``+offsets``, ``+dh`` (a
    table) and ``+placement``, each without and with the prior."""
    groups = ["offsets", "placement"] if isinstance(table, UrdfArm) else ["offsets", "dh"]
    specs = [Spec(",".join(SETUP), SETUP, False)]
    for group in groups:
        specs.append(Spec(f"+{group}", (group, *SETUP), False))
        specs.append(Spec(f"+{group}, prior", (group, *SETUP), True))
    return specs


def choose(
    table: Table | UrdfArm,
    m: Measurements,
    options: CalibrationOptions,
    validate: Measurements | None,
) -> CalibrationResult:
    """The calibration with the model the cross-validation chooses (``result.selection``
    says how)."""
    specs = candidates(table)
    fixes = _fixes(table, m, options.fix, specs)
    fit, _ = split_poses(m.pose_ids(), options.holdout, options.seed)  # the holdout stays out
    train = m if len(fit) == m.n_samples else m.take(fit)
    train, folds = _subsample_and_folds(train, options.seed)
    # what even the set-up alone cannot fit is refused, on the samples the selection uses
    prepare(table, train, replace(options, params=SETUP, fix=fixes[0], holdout=None))
    K = int(folds.max()) + 1
    tolerances = options.prior or Tolerances()
    tried, errors, sigmas, inliers = [], [], [], np.ones(train.n_samples, dtype=bool)
    with _quiet():
        for spec, fix in zip(specs, fixes, strict=True):
            outcome = _try(spec, table, train, folds, replace(
                options, params=spec.params, fix=fix, holdout=None,
                prior=tolerances if spec.prior else None,
            ))  # fmt: skip
            tried.append(outcome.candidate)
            errors.append(outcome.squared)
            sigmas.append(outcome.sigma_pos)
            inliers &= outcome.inliers
    if not inliers.all():  # a robust loss: every candidate judged without any one's outliers
        errors = [None if e is None else e[inliers] for e in errors]
        tried = [c if e is None else replace(c, cv_rms=float(np.sqrt(np.mean(e))))
                 for c, e in zip(tried, errors, strict=True)]  # fmt: skip
    chosen, note = _pick(specs, tried, errors, train.pose_ids()[inliers])
    tried[chosen] = replace(tried[chosen], note=note)
    spec = specs[chosen]
    # σ of the candidate's fit starts the refit's (under a prior it then settles sooner)
    final = replace(options, params=spec.params, fix=fixes[chosen], sigma_start=sigmas[chosen],
                    prior=tolerances if spec.prior else None)  # fmt: skip
    result = fit_model(table, m, final, validate)
    selection = Selection(K, options.seed, tuple(tried), chosen, train.n_samples)
    return replace(result, selection=selection)


def _pick(
    specs: Sequence[Spec],
    tried: Sequence[Candidate],
    errors: Sequence[Array | None],
    poses: IntArray,
) -> tuple[int, str]:
    """The index of the chosen candidate, and a note when it is not the lowest.

    The lowest cross-validated RMS wins unless a simpler candidate (fewer parameters free
    of the prior; the set-up alone simplest) is within one standard error of it, the error
    of the paired difference of their squared errors over the left-out poses: on tens of
    poses the folds' noise alone can put a full model a hair ahead of the nominal arm."""
    finite = [k for k, e in enumerate(errors) if e is not None]
    if not finite:
        notes = "; ".join(f"{c.label}: {c.note}" for c in tried)
        raise CalibrationError(f"params='auto': no candidate model could be fitted ({notes})",
                               arguments=("params",))  # fmt: skip
    best = min(finite, key=lambda k: tried[k].cv_rms)
    e_best = errors[best]
    assert e_best is not None
    n_poses = int(poses.max()) + 1
    for k in sorted(finite, key=lambda k: _complexity(specs[k], tried[k])):
        e = errors[k]
        assert e is not None
        per_pose = np.bincount(poses, weights=e - e_best, minlength=n_poses)
        se = float(np.std(per_pose, ddof=1)) * math.sqrt(n_poses) / len(e) if n_poses > 1 else 0
        if tried[k].cv_rms ** 2 <= tried[best].cv_rms ** 2 + se:
            if k == best:
                return k, ""
            return k, f"within one standard error of {tried[best].label}: the simpler model"
    return best, ""  # not reached: the best is within zero of itself


def _complexity(spec: Spec, candidate: Candidate) -> tuple[int, int, int]:
    """Simpler first: fewer groups beyond the set-up, a prior before none."""
    return (len(spec.params), 0 if spec.prior else 1, candidate.n_params)


def _fixes(
    table: Table | UrdfArm, m: Measurements, fix: Sequence[str], specs: Sequence[Spec]
) -> list[tuple[str, ...]]:
    """Per candidate, the names of ``fix`` among what it fits; a name no candidate fits is
    refused as a fixed fit refuses it."""
    K, oriented = m.n_markers, m.rotations is not None
    fitted = [set(expand(s.params, table, K, oriented)[0]) for s in specs]
    out: list[list[str]] = [[] for _ in specs]
    for name in fix:
        members = expand([name], table, K, oriented)[0]
        within = [k for k, kinds in enumerate(fitted) if set(members) <= kinds]
        if not within:
            raise CalibrationError(f"fix={name!r}: not among the fitted parameters", value=name,
                                   arguments=("fix",))  # fmt: skip
        for k in within:
            out[k].append(name)
    return [tuple(names) for names in out]


def _subsample_and_folds(m: Measurements, seed: int) -> tuple[Measurements, IntArray]:
    """The samples the selection uses (all, or whole poses drawn up to
    :data:`MAX_SAMPLES`) and each one's fold, 0 … K − 1: whole poses, dealt in a seeded
    random order."""
    poses = m.pose_ids()
    n_poses = int(poses.max()) + 1 if len(poses) else 0
    order = np.random.default_rng(seed).permutation(n_poses)
    folds = MAX_FOLDS
    if m.n_samples > MAX_SAMPLES:
        counts = np.bincount(poses, minlength=n_poses)
        keep = order[np.cumsum(counts[order]) <= MAX_SAMPLES]
        rows = np.flatnonzero(np.isin(poses, keep))
        log.info("params='auto': choosing on %d of %d samples", len(rows), m.n_samples)
        m, poses = m.take(rows), poses[rows]
        order = order[np.isin(order, keep)]
        folds = _SUBSAMPLED_FOLDS
    K = max(min(folds, len(order)), 1)
    fold_of_pose = np.empty(n_poses, dtype=np.intp)
    fold_of_pose[order] = np.arange(len(order)) % K
    return m, fold_of_pose[poses]


@dataclass(frozen=True)
class _Tried:
    """A candidate tried: its row of the table, each training sample's squared error when
    left out (None: not fitted), the inliers of its full fit, and σ_pos [m] of that fit
    where it weighed the residuals (else None)."""

    candidate: Candidate
    squared: Array | None
    inliers: BoolArray
    sigma_pos: float | None


def _try(
    spec: Spec,
    table: Table | UrdfArm,
    train: Measurements,
    folds: IntArray,
    options: CalibrationOptions,
) -> _Tried:
    """One candidate: its fit on all of ``train``, then its cross-validated RMS; each
    sample's squared 3-D error when left out (None where it could not be fitted); and which
    samples its fit takes as inliers (all but a robust loss's outliers)."""
    everyone = np.ones(train.n_samples, dtype=bool)
    try:
        options.check()  # what the candidate adds (a prior) may not go with the options
        problem = prepare(table, train, options)
        # what these measurements resolve, and a plausible set-up, as the refit will judge
        problem, fitted, _ = settle(problem, options)
    except CalibrationError as exc:
        failed = Candidate(spec.label, spec.params, spec.prior, 0, math.nan, math.nan,
                           exc.message)  # fmt: skip
        return _Tried(failed, None, everyone, None)
    v = fitted.solution.x
    errors = fitted.residuals.raw(v)[0]
    fit_rms = math.sqrt(mse(errors))
    squared, note = _cross_validate(problem.model, train, folds, v, fitted, options)
    cv_rms = math.nan if squared is None else float(np.sqrt(np.mean(squared)))
    candidate = Candidate(spec.label, spec.params, spec.prior, len(v), fit_rms, cv_rms, note)
    sigma = fitted.sigma_pos if fitted.sigma_rot is not None or options.prior else None
    return _Tried(candidate, squared, fitted.inliers, sigma)


def _cross_validate(
    model: ParameterModel,
    train: Measurements,
    folds: IntArray,
    v_full: Array,
    fitted: Fit,
    options: CalibrationOptions,
) -> tuple[Array | None, str]:
    """Each sample's squared 3-D error [m²] (averaged over its markers) when its fold is
    left out (None and a note when a fold cannot be fitted).

    A fold's fit is one Gauss–Newton step from the full fit on the fold's samples, from the
    full fit's own residuals and Jacobian: the problem is nearly linear over the small
    change that leaving a tenth of the poses out makes (the tests hold it to fits run to
    convergence).  The left-out poses are then predicted exactly.  A robust loss has each
    fold fitted in full."""
    res = fitted.residuals
    N, P = len(train.q), len(v_full)
    r, J = res.both(v_full)
    r, J = r.reshape(N, -1), J.reshape(N, -1, P)
    prior = res.prior
    squared = np.empty(N)
    for k in range(int(folds.max()) + 1):
        inside = folds != k
        if options.loss == "linear":
            v, note = _fold_step(r[inside].ravel(), J[inside].reshape(-1, P), v_full, prior,
                                 model.names)  # fmt: skip
        else:
            sub = replace(res, data=fit_data(train.take(np.flatnonzero(inside))), history=[],
                          evaluations=[], _cache={}, _grams={})  # fmt: skip
            v, note = _fold_solve(sub, v_full, options)
        if v is None:
            return None, f"fold {k + 1}: {note}"
        left_out = Residuals(model, fit_data(train.take(np.flatnonzero(~inside))), 1.0, 1.0)
        errors = left_out.raw(v)[0]
        if not np.all(np.isfinite(errors)):
            return None, f"fold {k + 1}: the fit does not give finite numbers"
        squared[~inside] = np.mean(np.sum(errors**2, axis=-1), axis=1)
    return squared, ""


def _fold_step(
    r: Array, J: Array, v: Array, prior: Prior | None, names: Sequence[str]
) -> tuple[Array | None, str]:
    """One Gauss–Newton step from ``v`` on the rows ``r``, ``J`` (and the prior's), or None
    and why not (what the fold cannot identify)."""
    if prior is not None and len(prior.columns):
        rows = prior.factor_rows(v)
        J, r = np.vstack([J, rows[:, :-1]]), np.concatenate([r, rows[:, -1]])
    ident = analyse(triangular(J), names)
    if ident.rank < len(v):
        return None, ident.unidentifiable[0].sentence
    scale = np.linalg.norm(J, axis=0)
    step = np.linalg.lstsq(J / scale, -r, rcond=None)[0] / scale
    out = v + step
    return (out, "") if np.all(np.isfinite(out)) else (None, "the fit does not give finite numbers")


def _fold_solve(
    res: Residuals, v_start: Array, options: CalibrationOptions
) -> tuple[Array | None, str]:
    """A fold's full fit with a robust loss, from the full fit."""
    try:
        v = solve(res, v_start, options.loss, options.f_scale)[0].x
    except CalibrationError as exc:
        return None, exc.message
    return (v, "") if np.all(np.isfinite(v)) else (None, "the fit does not give finite numbers")


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """The candidates' warnings (ill-conditioned, parallel axes) unsaid: only the chosen
    model's refit speaks."""
    logger = logging.getLogger("robokin")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)
