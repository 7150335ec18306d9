"""Planning the measurement campaign: the poses that identify the parameters best.

docs/poses.md describes the command.  The pipeline:

1. **model** — the parameters to fit, named and grouped as for a calibration, at the nominal
   model: the instrument frame (``world``) at the identity and the markers where the user
   puts them in ``tool0`` (default: tool0's origin, the calibration's own start);
2. **candidates** — random configurations uniform within the joint limits (narrowed by the
   campaign's limits), keeping those whose markers stay above a given height;
3. **identifiability** — the calibration's base-parameter selection
   (:func:`robokin.calibration.identifiability.select`) on the Jacobian of *all* candidates: what no
   candidate can identify, no subset can;
4. **design** — greedy D-optimal selection, then exchange passes (:mod:`robokin.plan.design`);
5. **comparison** — the same indices for random sets of as many poses, drawn from the
   candidates, and their medians.

The identification Jacobian's columns are divided by their RMS per pose over the
candidates, so that metres and radians compare and a random pose contributes about 1 per
parameter; the log-det, condition number, smallest singular value and O1 index are those of
this scaled Jacobian, the standard errors are in the parameters' own units.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.identifiability import Dropped, select, triangular
from robokin.calibration.parameters import Kind, chain_order, fitted_kinds
from robokin.calibration.simulation import ordered_limits
from robokin.errors import CalibrationError, IdentifiabilityError
from robokin.kinematics.blas import one_blas_thread
from robokin.kinematics.serial import evaluate
from robokin.model.dh import Table
from robokin.model.spatial import Array
from robokin.plan import design
from robokin.urdf.arm import UrdfArm

log = logging.getLogger(__name__)

CANDIDATES = 5000  # random candidate poses by default
RANDOM_SETS = 200  # random pose sets the plan is compared with
SIGMA = 5e-5  # [m] measurement noise per coordinate by default
_DRAW_ROUNDS = 20  # with a height limit, up to this × the candidates are drawn


@dataclass(frozen=True)
class PosePlan:
    """A planned campaign: the poses ``q`` ``(K, n)`` [rad, m], what they identify, and
    their indices next to the median of random sets of as many poses.

    ``arm``: the arm's name; ``params``: the identifiable parameters planned for;
    ``dropped``: those no candidate identifies, with what absorbs them; ``chosen``,
    ``random``: the indices (``log_det``, ``condition_number``, ``min_singular_value``,
    ``o1``, ``std_errors``) of the plan and the median of ``n_random`` random sets;
    ``greedy_log_det``: log det before the exchange passes (``swaps`` over ``passes``);
    ``n_candidates``, ``seed``; ``sigma`` [m] the noise assumed; ``markers`` ``(K, 3)`` [m]
    in tool0; ``lower``, ``upper`` the campaign's limits [rad, m]; ``keep_above`` [m] or
    None.  ``to_dict()`` is the ``--json`` output.
    """

    arm: str
    q: Array
    params: tuple[str, ...]
    dropped: tuple[Dropped, ...]
    chosen: design.Indices
    random: design.Indices
    greedy_log_det: float
    swaps: int
    passes: int
    n_candidates: int
    n_random: int
    seed: int
    sigma: float  # [m]
    markers: Array  # (K_markers, 3) [m] in tool0
    lower: Array  # the campaign's joint limits [rad, m]
    upper: Array
    keep_above: float | None  # [m]

    def to_dict(self) -> dict[str, Any]:
        """The ``--json`` output (docs/poses.md describes every key); SI units, and null for
        an infinite index (a singular set)."""
        return {
            "arm": self.arm,
            "n_poses": len(self.q),
            "n_candidates": self.n_candidates,
            "seed": self.seed,
            "sigma": self.sigma,
            "markers": self.markers.tolist(),
            "limits": {"lower": self.lower.tolist(), "upper": self.upper.tolist()},
            "keep_above": self.keep_above,
            "params": list(self.params),
            "dropped": [d.to_dict() for d in self.dropped],
            "planned": self.chosen.to_dict(self.params),
            "random": {"n_sets": self.n_random, **self.random.to_dict(self.params)},
            "greedy_log_det": design.finite_or_none(self.greedy_log_det),
            "exchange": {"swaps": self.swaps, "passes": self.passes},
            "poses": self.q.tolist(),
        }


# --- 1. model -----------------------------------------------------------------------------


def campaign_model(
    table: Table | UrdfArm,
    params: Sequence[str] | None,
    markers: Array | None = None,
    fix: Sequence[str] = (),
) -> tuple[ParameterModel, set[Kind]]:
    """The nominal model of the parameters to fit, and which of them came from a group.

    Names and groups as for :func:`robokin.calibration.pipeline.calibrate` (default: every named
    parameter); the markers ``(K, 3)`` [m] sit in tool0 (default: one at its origin), the
    instrument at base_link.
    """
    markers = np.zeros((1, 3)) if markers is None else np.asarray(markers, dtype=float)
    K = len(markers)
    kinds, grouped = fitted_kinds(table, None if params is None else list(params), fix, K)
    model = ParameterModel(table, kinds, K, False)
    for k, frame in enumerate(model.marker_frames):
        T = np.eye(4)
        T[:3, 3] = markers[k]
        model.set_frame(frame, T)
    return model, grouped


def jacobian_blocks(model: ParameterModel, Q: Array) -> tuple[Array, Array]:
    """Marker positions ``(N, K, 3)`` [m] in base_link and the identification Jacobian's
    blocks ``(N, 3K, P)``: d positions / d parameters at the model's start values.

    Any model with :class:`ParameterModel`'s ``start``, ``jacobian_slots`` and ``chain``
    serves.
    """
    values, slots, D = model.jacobian_slots(model.start())
    e = evaluate(model.chain, values, Q, slots)
    assert e.d_points is not None
    N = len(Q)
    return e.points, e.d_points.reshape(N, -1, len(slots)) @ D


# --- 2. candidates ------------------------------------------------------------------------


def campaign_limits(
    table: Table | UrdfArm, limits: Mapping[int, tuple[float, float]] | None
) -> tuple[Array, Array]:
    """The model's joint limits narrowed by the campaign's ``{joint (from 1): (lo, hi)}``
    [rad, m]; raises :class:`CalibrationError` when a range is empty."""
    lower, upper = (np.array(x, dtype=float) for x in ordered_limits(table))
    for joint, (lo, hi) in sorted((limits or {}).items()):
        if not 1 <= joint <= table.n:
            raise CalibrationError(f"joint{joint}: {table.name} has joints 1 to {table.n}")
        if not lo <= hi:
            raise CalibrationError(
                f"joint{joint} limits {lo:g} … {hi:g}: the lower is above the upper"
            )
        new_lo, new_hi = max(lower[joint - 1], lo), min(upper[joint - 1], hi)
        if new_lo > new_hi:
            raise CalibrationError(
                f"joint{joint} limits {lo:g} … {hi:g} exclude every pose: {table.name}'s joint"
                f" {joint} moves within {lower[joint - 1]:g} … {upper[joint - 1]:g}"
            )
        lower[joint - 1], upper[joint - 1] = new_lo, new_hi
    for k in range(table.n):
        if not math.isfinite(upper[k] - lower[k]):
            raise CalibrationError(
                f"joint{k + 1}: limits too far apart to sample; narrow them for the campaign"
            )
    return lower, upper


def draw_candidates(
    model: ParameterModel,
    lower: Array,
    upper: Array,
    n: int,
    rng: np.random.Generator,
    keep_above: float | None = None,
) -> Array:
    """``n`` random configurations ``(n, joints)`` uniform within the limits; with
    ``keep_above`` [m], only those whose every marker is higher above the base plane (up to
    :data:`_DRAW_ROUNDS` × ``n`` draws, so possibly fewer)."""
    if keep_above is None:
        return rng.uniform(lower, upper, size=(n, len(lower)))
    values, _ = model.values(None)
    kept: list[Array] = []
    count = 0
    for _ in range(_DRAW_ROUNDS):
        Q = rng.uniform(lower, upper, size=(n, len(lower)))
        z = evaluate(model.chain, values, Q).points[:, :, 2]
        kept.append(Q[np.all(z > keep_above, axis=1)])
        count += len(kept[-1])
        if count >= n:
            break
    return np.concatenate(kept)[:n]


# --- 3. identifiability -------------------------------------------------------------------


def _table_file(table: Table | UrdfArm) -> str | None:
    """The file a user's table was read from (None for a built-in arm or a URDF)."""
    from robokin.model.tables import ARMS_DIR

    source = table.source if isinstance(table, Table) else None
    return None if source is None or Path(source).resolve().parent == ARMS_DIR else source


_QR_ROWS = 2048  # rows of the candidates' Jacobian per QR: a slice that stays in cache


def _triangular(J: Array) -> Array:
    """An upper triangular ``R`` with ``RᵀR = JᵀJ``, as :func:`triangular` gives it, for
    the candidates' tall Jacobian ``J`` ``(m, p)``: the R of every slice of
    :data:`_QR_ROWS` rows, stacked and reduced again.  LAPACK's QR of the whole ``J`` sweeps
    all its rows once per column; slices that stay in cache take a fraction of that time.
    The selection reads only the Gram matrix's geometry, which both keep to rounding."""
    while len(J) > _QR_ROWS and 4 * J.shape[1] <= _QR_ROWS:
        J = np.concatenate([triangular(J[s : s + _QR_ROWS])
                            for s in range(0, len(J), _QR_ROWS)])  # fmt: skip
    return triangular(J)


def _identifiable(
    model: ParameterModel, blocks: Array, grouped: set[Kind], reduce: bool
) -> tuple[list[int], list[Dropped]]:
    """The columns the candidates identify, as the calibration would choose them."""
    # one BLAS thread, as the calibration on large inputs: LAPACK's Householder steps on a
    # few dozen columns are memory-bound, and helper threads slow them on a busy machine
    with one_blas_thread(len(blocks) >= design.BLAS_CANDIDATES):
        R = _triangular(blocks.reshape(-1, blocks.shape[2]))
    order = [model.kinds.index(k) for k in chain_order(model.kinds, model.table)]
    selection = select(R, model.names, order)
    dropped = {k for k, _ in selection.dropped}
    broken = [k for k in dropped if model.kinds[k] not in grouped]
    if broken and not reduce:
        sentences = [d.sentence() for k, d in selection.dropped if k in broken]
        raise IdentifiabilityError(
            f"{'; '.join(sentences)} — whatever the poses (fix parameters with fix=…, or let"
            " reduce=True drop them)",
            [d.to_dict() for k, d in selection.dropped if k in broken],
            arguments=("fix", "reduce"),
            file=_table_file(model.table),  # the model's parameters: its fault, not the poses'
        )
    kept = [k for k in range(len(model.kinds)) if k not in dropped]
    if not kept:
        raise CalibrationError("nothing to fit: none of the parameters is identifiable")
    return kept, [d for _, d in selection.dropped]


# --- the plan -----------------------------------------------------------------------------


def plan_poses(
    table: Table | UrdfArm,
    k: int,
    params: Sequence[str] | None = None,
    candidates: int = CANDIDATES,
    seed: int = 0,
    sigma: float = SIGMA,
    *,
    markers: Array | None = None,
    keep_above: float | None = None,
    limits: Mapping[int, tuple[float, float]] | None = None,
    fix: Sequence[str] = (),
    reduce: bool = False,
    n_random: int = RANDOM_SETS,
) -> PosePlan:
    """``k`` poses of ``table`` that maximise log det of the information matrix of the
    identifiable ``params`` (names and groups as for a calibration), chosen from
    ``candidates`` random poses within the limits (``limits`` narrows them:
    ``{joint (from 1): (lo, hi)}`` [rad, m]).

    ``table``: a :class:`Table` or a URDF chain; ``k``: the number of poses; ``params``,
    ``fix``, ``reduce``: as for :func:`robokin.calibrate`; ``candidates``: how many random
    poses to choose from; ``seed``: their seed; ``markers`` ``(K, 3)`` [m] are the measured
    points in tool0 (default: its origin); ``keep_above`` [m] keeps every marker above the
    base plane; ``sigma`` [m] is the noise per measured coordinate for the predicted
    standard errors; ``n_random``: how many random sets of ``k`` poses the plan is compared
    with.  Seeded: the same arguments give the same plan.

    Returns a :class:`PosePlan` (``plan.q`` ``(k, n)`` [rad, m], ``plan.params``,
    ``plan.dropped``, ``plan.chosen`` and ``plan.random`` indices; ``plan.to_dict()``).
    Raises :class:`CalibrationError` for impossible requests (too few poses for the
    parameters, limits that exclude every pose, a name no pose can identify).
    """
    markers = np.zeros((1, 3)) if markers is None else np.asarray(markers, dtype=float)
    _check(k, candidates, seed, sigma, n_random)
    model, grouped = campaign_model(table, params, markers, fix)
    lower, upper = campaign_limits(table, limits)
    return plan_for_model(model, grouped, lower, upper, k, candidates, seed, sigma,
                          keep_above=keep_above, reduce=reduce, n_random=n_random)  # fmt: skip


def plan_for_model(
    model: ParameterModel,
    grouped: set[Kind],
    lower: Array,
    upper: Array,
    k: int,
    candidates: int = CANDIDATES,
    seed: int = 0,
    sigma: float = SIGMA,
    *,
    keep_above: float | None = None,
    reduce: bool = False,
    n_random: int = RANDOM_SETS,
) -> PosePlan:
    """:func:`plan_poses` for a ready model (its markers set) and joint limits [rad, m].

    Any model with :class:`ParameterModel`'s ``kinds``, ``names``, ``start``, ``values``,
    ``jacobian_slots``, ``chain``, ``marker_frames`` and ``table`` (the name, and the order
    of the base-parameter selection) serves; ``grouped`` are the kinds that came from a group.
    """
    _check(k, candidates, seed, sigma, n_random)
    markers = np.array([model.frame_at(None, f)[:3, 3] for f in model.marker_frames])
    rng = np.random.default_rng(seed)
    Q = draw_candidates(model, lower, upper, candidates, rng, keep_above)
    if keep_above is not None and len(Q) < k:
        drawn = _DRAW_ROUNDS * candidates
        raise CalibrationError(
            f"only {len(Q)} of {drawn} random poses keep the marker above {keep_above:g} m:"
            f" fewer than the {k} poses asked"
            if len(Q)
            else f"no pose within the limits keeps the marker above {keep_above:g} m"
            f" ({drawn} tried)"
        )
    _, blocks = jacobian_blocks(model, Q)
    kept, dropped = _identifiable(model, blocks, grouped, reduce)
    blocks = blocks[:, :, kept]
    names = tuple(model.names[c] for c in kept)
    rows = blocks.shape[1]
    if rows * k <= len(kept):
        need = len(kept) // rows + 1
        raise CalibrationError(
            f"{k} poses give {rows * k} measured coordinates, too few for the {len(kept)}"
            f" identifiable parameters: ask for at least {need}"
        )
    if len(Q) < k:
        raise CalibrationError(f"{len(Q)} candidates cannot give {k} distinct poses")
    scale = np.sqrt(np.mean(np.sum(blocks**2, axis=1), axis=0))
    scaled = blocks / scale

    start = design.greedy(scaled, k)
    greedy_log_det = design.log_det(scaled, start)
    swapped = design.exchange(scaled, start)
    chosen = list(swapped.chosen)
    log.debug("greedy log det %.6g; %d swaps in %d exchange passes → %.6g", greedy_log_det,
             swapped.swaps, swapped.passes, design.log_det(scaled, chosen))  # fmt: skip

    other = np.random.default_rng([seed, 2])
    sets = [other.choice(len(Q), size=k, replace=False) for _ in range(n_random)]
    random = design.median_indices([design.indices(scaled, s, scale, sigma) for s in sets])
    return PosePlan(
        arm=model.table.name,
        q=Q[chosen],
        params=names,
        dropped=tuple(dropped),
        chosen=design.indices(scaled, chosen, scale, sigma),
        random=random,
        greedy_log_det=greedy_log_det,
        swaps=swapped.swaps,
        passes=swapped.passes,
        n_candidates=len(Q),
        n_random=n_random,
        seed=seed,
        sigma=sigma,
        markers=markers,
        lower=lower,
        upper=upper,
        keep_above=keep_above,
    )


def _check(k: int, n_candidates: int, seed: int, sigma: float, n_random: int) -> None:
    if k < 1:
        raise CalibrationError(f"the number of poses must be at least 1, got {k}")
    if n_candidates < 1:
        raise CalibrationError(f"candidates must be at least 1, got {n_candidates}",
                               value=n_candidates, arguments=("candidates",))  # fmt: skip
    if n_candidates < k:
        raise CalibrationError(f"{n_candidates} candidates cannot give {k} distinct poses")
    if seed < 0:
        raise CalibrationError(f"seed must be zero or positive, got {seed}", value=seed,
                               arguments=("seed",))  # fmt: skip
    if not 0.0 < sigma < 1e100:
        raise CalibrationError(f"sigma must be positive and finite, got {sigma!r}", value=sigma,
                               arguments=("sigma",))  # fmt: skip
    if n_random < 1:
        raise CalibrationError(f"the number of random sets must be at least 1, got {n_random}")
