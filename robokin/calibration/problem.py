"""The prepared calibration problem: the parameter model, the held-out split of whole poses,
the registered start and the identifiable set of parameters there.

:func:`prepare` runs the stages model → start → identifiability of :mod:`~robokin.calibration.
pipeline` and returns a :class:`Problem`, which the fit (:mod:`~robokin.calibration.settle`)
takes.  Rows with identical joint values are repeats of one pose: the split keeps them
together (docs/commands.md, "Repeated poses").
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.identifiability import Dropped, analyse, join_and, select
from robokin.calibration.least_squares import Normal
from robokin.calibration.options import CalibrationOptions
from robokin.calibration.parameters import DHEntry, Kind, Placement, chain_order, fitted_kinds
from robokin.calibration.residuals import FitData, Residuals, fit_data
from robokin.calibration.start import register_start
from robokin.calibration.subset import is_large, subset_residuals
from robokin.errors import CalibrationError, IdentifiabilityError
from robokin.io.measurements import Measurements
from robokin.model.dh import Table
from robokin.model.spatial import Array, IntArray
from robokin.urdf.arm import UrdfArm

log = logging.getLogger(__name__)


def build_model(
    table: Table | UrdfArm, m: Measurements, options: CalibrationOptions
) -> tuple[ParameterModel, set[Kind]]:
    """The parameter model of what ``options`` fits, and the kinds that came from a group."""
    K, oriented = m.n_markers, m.rotations is not None
    kinds, grouped = fitted_kinds(table, options.params, options.fix, K, oriented)
    return ParameterModel(table, kinds, K, oriented), grouped


@dataclass(frozen=True)
class Start:
    """The residuals at the start with unit weights, ``(N, width)``, and the normal
    equations of the kept parameters there: what the solver and the report reuse."""

    residuals: Array
    normal: Normal


@dataclass(frozen=True)
class Problem:
    """The prepared calibration: the identifiable model (registered set-up) and its data."""

    model: ParameterModel
    dropped: list[Dropped]
    data: FitData
    fit: IntArray  # indices of the fitted samples
    hold: IntArray  # and of the held-out ones
    start: Start
    poses: IntArray  # the pose of every sample read (Measurements.pose_ids)
    grouped: frozenset[Kind] = frozenset()  # the kinds that came from a group

    @property
    def fit_poses(self) -> IntArray | None:
        """The pose of each fitted sample, or None when none of them repeats another."""
        if len(self.poses) and self.poses[-1] == len(self.poses) - 1:
            return None  # numbered as first met: the last is N − 1 only where none repeats
        counts = np.bincount(self.poses)
        return self.poses[self.fit] if counts[self.poses[self.fit]].max() > 1 else None


def prepare(table: Table | UrdfArm, m: Measurements, options: CalibrationOptions) -> Problem:
    """The stages model → start → identifiability: the model, the split, the registered
    start (its units check in ``m``'s units) and the identifiable set."""
    model, grouped = build_model(table, m, options)
    poses = m.pose_ids()
    fit, hold = split_poses(poses, options.holdout, options.seed)
    data = fit_data(m if len(fit) == m.n_samples else m.take(fit))
    width = 3 * m.n_markers + (3 if m.rotations is not None else 0)
    if width * len(fit) <= len(model.kinds):
        raise CalibrationError(
            f"{len(fit)} samples are too few to fit {len(model.kinds)} parameters", file=m.source
        )
    try:
        factored = register_start(model, data, m.units)
    except CalibrationError as exc:  # the measurements' units or frame: their file says
        raise exc.located(m.source) from None
    model, dropped, start = identify(model, data, grouped, options.reduce, factored)
    if any(isinstance(k, DHEntry) for k in grouped):  # the dh group was asked for
        warn_parallel_axes(model)
    return Problem(model, dropped, data, fit, hold, start, poses, frozenset(grouped))


def identify(
    model: ParameterModel,
    data: FitData,
    grouped: set[Kind],
    reduce: bool,
    factored: tuple[Array, Array | None] | None = None,
) -> tuple[ParameterModel, list[Dropped], Start]:
    """Drops what the poses cannot identify (group members; promises with ``reduce``).
    ``factored``: :meth:`Residuals.factored` at the start, unit weights, if at hand."""
    v0 = model.start()
    r, G, R_aug = _start_pass(model, data, factored)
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
    full = Normal.of_gram(G)
    normal = Normal(full.JTJ[np.ix_(columns, columns)], full.JTr[columns], full.ssr)
    return kept, dropped, Start(r, normal)


def _start_pass(
    model: ParameterModel, data: FitData, factored: tuple[Array, Array | None] | None = None
) -> tuple[Array, Array, Array]:
    """At the start, unit weights: the residuals ``(N, width)``, the Gram ``AᵀA`` of
    ``A = [J | r]`` and its triangular factor (``factored``: :meth:`Residuals.factored`
    there, if at hand).  On a large set of samples the Gram and its factor are the evenly
    spread subset's, scaled to the whole set (:mod:`robokin.calibration.subset`): what is
    decided at the start, the subset decides."""
    v0 = model.start()
    res = Residuals(model, data, 1.0, 1.0)
    if factored is not None and factored[1] is not None:
        r, R_aug = factored[0], factored[1]
    elif is_large(len(data.q)):  # (every sample's first: the subset takes their cos and sin)
        r = res.residuals(v0).reshape(len(data.q), -1) if factored is None else factored[0]
        R_aug = subset_residuals(res).factored(v0)[1]
    else:
        r, R_aug = res.factored(v0)
    return r, R_aug.T @ R_aug, R_aug


def warn_parallel_axes(model: ParameterModel) -> None:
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


def start_of(model: ParameterModel, data: FitData) -> Start:
    """The residuals and normal equations at ``model``'s start, unit weights."""
    r, G, _ = _start_pass(model, data)
    return Start(r, Normal.of_gram(G))


def split_poses(poses: IntArray, holdout: float | None, seed: int) -> tuple[IntArray, IntArray]:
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
