"""Fitting until settled: what these measurements resolve, and a plausible set-up.

:func:`settle` fits (:mod:`robokin.calibration.solve`), drops the group members the
measurements cannot resolve against their noise (at the start before the first fit, and at
the start and solution after each), holds a ``world`` or marker the fit put out of reach, and
fits again until nothing changes; then the statistics (:mod:`robokin.calibration.statistics`).
See docs/calibration.md, "Calibrating a real arm".
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.identifiability import (
    Dropped,
    analyse,
    join_and,
    physical_scales,
    resolvable,
)
from robokin.calibration.options import CalibrationOptions
from robokin.calibration.parameters import AXES, FrameAxis, Kind, chain_order
from robokin.calibration.problem import Problem, start_of
from robokin.calibration.residuals import FitData, Residuals, with_prior
from robokin.calibration.solve import Fit, fit
from robokin.calibration.start import nominal_tool, register_world
from robokin.calibration.statistics import Statistics, statistics_of
from robokin.calibration.subset import is_large
from robokin.errors import CalibrationError, IdentifiabilityError
from robokin.model.spatial import Array

log = logging.getLogger(__name__)

_SETTLE_ROUNDS = 8  # fits at most; each round before the last drops or holds something
_REACH_POSES = 4096  # poses enough to find the reach


def settle(problem: Problem, options: CalibrationOptions) -> tuple[Problem, Fit, Statistics]:
    """Fit, then drop the group members these measurements cannot resolve and hold a
    ``world`` or marker the fit put out of reach; refit until nothing changes (bounded).
    Under a prior, what is resolvable is judged on the data rows alone (the prior does not
    make a parameter resolvable: docs/commands.md, "Priors"), and every refit has the prior.

    Resolvable is judged at the start and at the solution on the residuals over their noise
    with physical scales (:func:`robokin.calibration.identifiability.resolvable`): the stated
    σ, else σ̂ of the first fit, the one with every parameter asked for (a later fit without some is
    worse, and its misfit is not the instrument's noise).  Names given singly that cannot be
    resolved raise, unless ``reduce``.
    """
    reach = _reach(problem.model, problem.data)
    problem = _before_fitting(problem, options, reach)
    noise: tuple[float, float] | None = None
    for attempt in range(_SETTLE_ROUNDS):
        fitted = fit(problem.model, problem.data, options, problem.start)
        res, v, inliers = fitted.residuals, fitted.solution.x, fitted.inliers
        # the data's factor judges what they resolve; the statistics' has the prior under it
        r, R_data = res.factored(v, None if inliers.all() else inliers, data_only=True,
                                 large=is_large(len(inliers)))  # fmt: skip
        at_solution = (r, with_prior(R_data, res.prior, v))
        noise = noise or _noise(fitted, options, r)
        if attempt == _SETTLE_ROUNDS - 1:
            break  # the last fit stands
        settled = judge(problem, fitted, options, reach, noise, R_data)
        if settled is None:
            break
        problem = settled
    return problem, fitted, statistics_of(fitted, problem.fit_poses, at_solution)


def _reach(model: ParameterModel, data: FitData) -> float:
    """The arm's reach [m]: the farthest nominal tool0 from base_link over the poses (over
    about :data:`_REACH_POSES` of them, evenly spread: as good for a scale)."""
    Q = data.q[:: max(1, len(data.q) // _REACH_POSES)]
    p = nominal_tool(model, Q)[:, :3, 3]
    return max(float(np.sqrt(np.einsum("ij,ij->i", p, p).max())), 1e-3)


def _noise(fitted: Fit, options: CalibrationOptions, r: Array) -> tuple[float, float]:
    """σ_pos [m] and σ_rot [rad] of the measurements: as stated, else as the fit estimated
    them (with orientations), else σ̂ of its position residuals ``r`` (weighted, per sample;
    per coordinate, on the inliers, over the degrees of freedom; an exact fit's is
    rounding, floored as in :func:`fit`)."""
    if fitted.sigma_rot is not None:
        return fitted.sigma_pos, fitted.sigma_rot
    if options.sigma_pos:
        return options.sigma_pos, 1.0
    kept = r if fitted.inliers.all() else r[fitted.inliers]  # (no copy of every row)
    w = fitted.residuals.w_pos
    used = kept if w == 1.0 else kept / w  # (no copy of every row at unit weight)
    dof = used.size - len(fitted.solution.x)
    return max(float(np.sqrt(np.einsum("ij,ij->", used, used) / dof)), 1e-12), 1.0


def _weighted_factors(
    problem: Problem, fitted: Fit, noise: tuple[float, float], R_solution: Array
) -> tuple[Array, Array]:
    """Triangular factors of the Jacobian of the residuals over their ``noise``, at the
    start and at the solution (over the fit's inliers), from those at hand where the
    weights allow: ``R_solution`` of the fit's weighted residuals, the start's normal
    equations (unit weights)."""
    res, inliers, P = fitted.residuals, fitted.inliers, len(fitted.solution.x)
    keep = None if inliers.all() else inliers
    large = is_large(len(inliers))
    weighted = Residuals(res.model, res.data, 1.0 / noise[0], 1.0 / noise[1])
    if res.data.rotations is None:  # one weight: the factors scale
        R_sol = R_solution[:P, :P] / (res.w_pos * noise[0])
        if keep is None:
            return _root(problem.start.normal.JTJ) / noise[0], R_sol
    elif (res.w_pos, res.w_rot) == (1.0 / noise[0], 1.0 / noise[1]):
        R_sol = R_solution[:P, :P]
    else:
        R_sol = weighted.factored(fitted.solution.x, keep, large=large)[1][:P, :P]
    return weighted.factored(problem.model.start(), keep, large=large)[1][:P, :P], R_sol


def judge(
    problem: Problem,
    fitted: Fit,
    options: CalibrationOptions,
    reach: float,
    noise: tuple[float, float],
    R_solution: Array,
) -> Problem | None:
    """The problem with what the fit cannot resolve dropped and an implausible set-up held,
    or None when the fit stands.  ``R_solution``: the factor of the fit's data rows at its
    solution (a prior's rows left out: they resolve nothing)."""
    model = problem.model
    v0, v = model.start(), fitted.solution.x
    order = _order(model)
    factors = _weighted_factors(problem, fitted, noise, R_solution)
    drops = _unresolved(problem, factors, options, reach)
    if not drops:
        drops = rank_deficient(model, problem.grouped, R_solution[: len(v), : len(v)], order)
    if drops:  # the set-up is judged once the fit resolves what it fits
        _warn_inseparable(model, drops)
    else:
        drops = implausible(model, v, v0, reach)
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
    problem: Problem, factors: Sequence[Array], options: CalibrationOptions, reach: float
) -> dict[int, Dropped]:
    """What :func:`robokin.calibration.identifiability.resolvable` drops on any of
    ``factors`` (of the Jacobian over the noise); raises for names given singly, unless
    ``reduce``."""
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


def _before_fitting(problem: Problem, options: CalibrationOptions, reach: float) -> Problem:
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


def _linearised_gram(problem: Problem, options: CalibrationOptions) -> Array | None:
    """JᵀJ at the start of the residuals over their noise (None if a σ is rounding).

    Positions alone: from the start's normal equations, σ̂² being the residuals' part outside
    the Jacobian's span over the degrees of freedom.  With orientations: from the Grams of the
    position rows and of the rotation rows, each σ estimated from the linearised step's
    residuals and the step taken again with them, three times (as :func:`fit` does)."""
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


def rank_deficient(
    model: ParameterModel, grouped: frozenset[Kind], R: Array, order: list[int]
) -> dict[int, Dropped]:
    """Group members that :func:`statistics_of` would find numerically unidentifiable at the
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


def implausible(model: ParameterModel, v: Array, v0: Array, reach: float) -> dict[int, Dropped]:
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


def _without(problem: Problem, drops: dict[int, Dropped], order: list[int]) -> Problem:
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
        register_world(kept, problem.data)
    dropped = [*problem.dropped, *(drops[k] for k in order if k in drops)]
    return replace(problem, model=kept, dropped=dropped, start=start_of(kept, problem.data))
