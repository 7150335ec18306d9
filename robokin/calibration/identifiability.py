"""What a set of poses can and cannot tell apart, from the identification Jacobian.

The columns of the Jacobian (one per fitted parameter) are scaled to unit length so that
metres and radians compare; its singular values then give the numerical rank and the
condition number, and the right singular vectors of the (near-)zero singular values are the
parameter changes that no pose can see.  Each such group is described in words.

:func:`select` chooses an identifiable base set from a longer list (a parameter group):
taking the columns in a given order, it keeps each one whose component outside the span of
those already kept is more than :data:`SELECT_TOLERANCE` of its own length, and names for
every dropped one the kept parameters that absorb it.

:func:`resolvable` makes the same choice against what the measurements can resolve rather
than against rounding (docs/calibration.md, "Calibrating a real arm", "Groups"): on the Jacobian of
the residuals divided by their noise σ, each column multiplied by its parameter's physical
scale (the arm's reach for a length, 1 rad for an angle), a parameter is kept only when a
move of one scale along it, the kept ones compensating as best they can, changes the
weighted residuals by at least :data:`RESOLVE` in norm: when its standard error, given the
kept parameters, is below 1/RESOLVE of its scale.  Scaling by column norm would make that
test meaningless (every column would then be "one" long, whatever its effect on the data).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from robokin.calibration.parameters import Kind
from robokin.model.dh import Table
from robokin.model.dimensions import kind_quantity
from robokin.model.spatial import Array
from robokin.urdf.arm import UrdfArm

RANK_TOLERANCE = 1e-8  # singular values below this × the largest count as zero
SELECT_TOLERANCE = 1e-7  # a column this close (relatively) to the kept ones adds nothing
DEAD_COLUMN = 1e-10  # a column shorter than this × the longest has no numerical effect
_INVOLVED = 1e-6  # null-vector entries smaller than this × the largest are not involved
_ABSORBER = 1e-3  # kept columns with a smaller share of a dropped one are not named
# A move of one physical scale (the reach, 1 rad) must change the residuals, in units of
# their noise, by this much in norm: the standard error along the direction must be below a
# tenth of the scale (0.1 rad; a tenth of the reach).  Geometric errors worth calibrating are
# millimetres and milliradians, resolved a hundred times better than that; a direction
# redundant up to a rounding (π/2 written 1.571: 2e-4 rad) is resolved about ten times worse.
RESOLVE = 10.0
_WEAK_SHARE = 0.1  # a parameter with a smaller share (× the largest) of each weak direction
# is not named in the conditioning warning


@dataclass(frozen=True)
class Dropped:
    """A group member the poses cannot identify, the kept parameters that absorb it, and
    ``reason``: what qualifies that ("to within the measurements' noise"), or replaces it when
    nothing absorbs it (below the noise; a set-up frame held where the fit put it too far)."""

    name: str
    absorbed_by: tuple[str, ...]
    reason: str = ""

    def sentence(self) -> str:
        if not self.absorbed_by:
            return f"{self.name}: {self.reason or 'no effect on any measurement'}"
        absorbed = f"{self.name}: absorbed by {join_and(list(self.absorbed_by))}"
        return f"{absorbed} ({self.reason})" if self.reason else absorbed

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "absorbed_by": list(self.absorbed_by)}
        if self.reason:
            out["reason"] = self.reason
        return out


@dataclass(frozen=True)
class Selection:
    """Which columns :func:`select` kept (indices, in the given order) and which it dropped."""

    kept: tuple[int, ...]
    dropped: tuple[tuple[int, Dropped], ...]


def triangular(J: Array) -> Array:
    """``R`` of ``J = QR`` when ``J`` is taller than wide, else ``J``: the same Gram matrix
    ``JᵀJ`` (so the same singular values and column geometry) in at most p rows."""
    if J.shape[0] > J.shape[1]:
        # numpy's stubs type every mode of qr as QRResult; mode="r" returns the array R
        return cast(Array, np.linalg.qr(J, mode="r"))
    return J


def dead_columns(J: Array) -> list[int]:
    """Indices of the columns of ``J`` with no numerical effect (see :data:`DEAD_COLUMN`)."""
    norms = np.linalg.norm(J, axis=0)
    top = float(norms.max()) if norms.size else 0.0
    return [k for k in range(J.shape[1]) if norms[k] <= DEAD_COLUMN * top]


def select(J: Array, names: Sequence[str], order: Sequence[int]) -> Selection:
    """Greedy rank-revealing choice of the columns of ``J`` ``(m, p)``, visited in ``order``.

    Columns are compared at unit length (metres and radians alike); a dead column (see
    :func:`dead_columns`) is always dropped.
    """
    return _greedy(J, names, order, None)


def resolvable(
    J: Array,
    names: Sequence[str],
    order: Sequence[int],
    scales: Sequence[float],
    threshold: float = RESOLVE,
) -> Selection:
    """:func:`select` judged against the noise: ``J`` ``(m, p)`` is the Jacobian of the
    residuals divided by their σ, ``scales`` each parameter's physical scale [m or rad].

    Column ``k`` is kept when it passes :func:`select`'s test and its part outside the span of
    the kept columns, times ``scales[k]``, is at least ``threshold`` long: a move of one scale
    changes the weighted residuals by that much.  A column that is shorter than ``threshold``
    on its own is dropped as below the noise (``reason``), one that the kept ones explain is
    absorbed by them.
    """
    return _greedy(J, names, order, np.asarray(scales, dtype=float), threshold)


def _greedy(
    J: Array,
    names: Sequence[str],
    order: Sequence[int],
    scales: Array | None,
    threshold: float = RESOLVE,
) -> Selection:
    """The choice of :func:`select` (``scales`` None) or :func:`resolvable`."""
    R = triangular(J)
    norms = np.linalg.norm(R, axis=0)
    dead = set(dead_columns(R))
    if scales is not None:  # too short on its own to be seen through the noise
        quiet = {k for k in range(R.shape[1]) if norms[k] * scales[k] < threshold} - dead
    else:
        quiet = set()
    basis = np.zeros((R.shape[0], 0))
    kept: list[int] = []
    dropped: list[int] = []
    noisy: set[int] = set()
    for k in order:
        if k in dead or k in quiet:
            dropped.append(k)
            continue
        c = R[:, k] / norms[k]
        for _ in range(2):  # twice is enough (Gram–Schmidt re-orthogonalised)
            c = c - basis @ (basis.T @ c)
        size = float(np.linalg.norm(c))
        seen = scales is None or size * norms[k] * scales[k] >= threshold
        if size > SELECT_TOLERANCE and seen:
            basis = np.column_stack([basis, c / size])
            kept.append(k)
        else:
            dropped.append(k)
            if size > SELECT_TOLERANCE:  # only the noise hides it
                noisy.add(k)
    out = []
    for k in dropped:
        absorbers: tuple[str, ...] = ()
        if k not in dead and k not in quiet and kept:
            scaled = R[:, kept] / norms[kept]
            coef, *_ = np.linalg.lstsq(scaled, R[:, k] / norms[k], rcond=None)
            share = np.abs(coef)
            big = [j for j in np.argsort(-share) if share[j] > _ABSORBER * share.max()]
            absorbers = tuple(names[kept[j]] for j in big)
        if k in quiet:
            reason = "its effect on the measurements is below their noise"
        else:
            reason = "to within the measurements' noise" if k in noisy and absorbers else ""
        out.append((k, Dropped(names[k], absorbers, reason)))
    return Selection(tuple(kept), tuple(out))


def physical_scales(kinds: Sequence[Kind], table: Table | UrdfArm, reach: float) -> list[float]:
    """Each parameter's physical scale for :func:`resolvable`: ``reach`` [m] for a length,
    1 rad for an angle (a named parameter is an angle when it appears only in angles:
    :func:`robokin.model.dimensions.kind_quantity`)."""
    return [1.0 if kind_quantity(kind, table) == "angle" else reach for kind in kinds]


def poorly_told_apart(J: Array, names: Sequence[str], condition: float) -> list[str]:
    """The parameters in the directions of the column-scaled ``J`` whose singular value is
    below the largest / ``condition``: those the poses barely tell apart."""
    norms = np.linalg.norm(J, axis=0)
    _, s, Vt = np.linalg.svd(triangular(J / np.where(norms > 0.0, norms, 1.0)))
    weak = Vt[s * condition < s[0]] if s.size else Vt[:0]
    if not weak.size:
        return []
    share = np.abs(weak).max(axis=0)
    return [n for n, x in zip(names, share, strict=True) if x > _WEAK_SHARE * share.max()]


@dataclass(frozen=True)
class Unidentifiable:
    """Parameters the poses cannot tell apart: ``params``; ``invisible_change`` ``{name:
    share}``, changing them together in these proportions (the largest ±1) leaves every
    measured position unchanged; ``identifiable``: combinations of them the poses still
    identify (such as ``l2 + l3``); ``sentence``: all that in words."""

    params: tuple[str, ...]
    invisible_change: dict[str, float]
    identifiable: tuple[str, ...]
    sentence: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "params": list(self.params),
            "invisible_change": dict(self.invisible_change),
            "identifiable": list(self.identifiable),
            "sentence": self.sentence,
        }


@dataclass(frozen=True)
class Identifiability:
    """Rank, condition number and singular values of the column-scaled Jacobian, and the
    groups of parameters the poses cannot tell apart (:class:`Unidentifiable`)."""

    rank: int
    n_params: int
    condition_number: float | None
    singular_values: tuple[float, ...]
    unidentifiable: tuple[Unidentifiable, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "rank": self.rank,
            "n_params": self.n_params,
            "condition_number": self.condition_number,
            "singular_values": list(self.singular_values),
            "unidentifiable": [g.to_dict() for g in self.unidentifiable],
        }


def _term(coefficient: float, name: str, first: bool) -> str:
    sign = "-" if coefficient < 0 else "+"
    magnitude = abs(coefficient)
    text = name if abs(magnitude - 1.0) < 1e-6 else f"{magnitude:.4g}·{name}"
    if first:
        return f"-{text}" if sign == "-" else text
    return f" {sign} {text}"


def _combination(coefficients: Sequence[float], names: Sequence[str]) -> str:
    big = max(range(len(coefficients)), key=lambda k: abs(coefficients[k]))
    scale = coefficients[big]
    if coefficients[0] != 0 and abs(coefficients[0]) > 1e-6 * abs(scale):
        scale = coefficients[0]
    terms = [(c / scale, n) for c, n in zip(coefficients, names, strict=True) if abs(c) > 1e-9]
    return "".join(_term(c, n, k == 0) for k, (c, n) in enumerate(terms))


def join_and(names: Sequence[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def analyse(J: Array, names: Sequence[str]) -> Identifiability:
    """Rank, condition number, singular values and the unidentifiable groups of ``J``.

    ``J`` is ``(m, p)``: m residuals, p parameters named by ``names``.  A column with no
    numerical effect (see :func:`dead_columns`) counts as zero: scaling it to unit length
    would only magnify rounding.
    """
    norms = np.linalg.norm(J, axis=0)
    dead_index = dead_columns(J)
    J = J.copy()
    J[:, dead_index] = 0.0
    norms[dead_index] = 0.0
    dead = [names[k] for k in dead_index]
    scaled = J / np.where(norms > 0.0, norms, 1.0)
    R = triangular(scaled)
    _, s, Vt = np.linalg.svd(R)
    s_max = float(s[0]) if s.size else 0.0
    rank = int(np.sum(s > RANK_TOLERANCE * s_max)) if s_max > 0 else 0
    condition = float(s[0] / s[-1]) if s.size and s[-1] > 0 else None

    null = Vt[rank:].T  # (p, p - rank), scaled coordinates
    groups = [_dead(name) for name in dead]
    if null.size:
        # Unscaled directions: a change of n_k / norm_k in parameter k is invisible.
        live = norms > 0.0
        directions = null[live] / norms[live, None]
        live_names = [n for n, ok in zip(names, live, strict=True) if ok]
        groups += [_told_apart(d, directions, live_names) for d in _group(directions)]
    return Identifiability(
        rank=rank,
        n_params=len(names),
        condition_number=condition,
        singular_values=tuple(float(v) for v in s),
        unidentifiable=tuple(groups),
    )


def _dead(name: str) -> Unidentifiable:
    """The group of a parameter with no effect at all."""
    return Unidentifiable(
        params=(name,),
        invisible_change={name: 1.0},
        identifiable=(),
        sentence=f"{name} has no effect on any measured position: it cannot be"
        " identified from these poses",
    )


def _told_apart(d: Array, directions: Array, live_names: Sequence[str]) -> Unidentifiable:
    """The group of the null-space vector ``d`` (unscaled, over ``live_names``), with its
    identifiable combination when it is of two parameters that no other invisible change
    (the columns of ``directions``) moves."""
    involved = [k for k in range(len(live_names)) if abs(d[k]) > _INVOLVED * np.abs(d).max()]
    group = [live_names[k] for k in involved]
    change = {live_names[k]: float(d[k] / np.abs(d).max()) for k in involved}
    identifiable: list[str] = []
    combination = np.zeros(len(live_names))
    if len(group) == 2:
        a, b = d[involved[0]], d[involved[1]]
        combination[involved] = [b, -a]
    # b·x − a·y is identifiable only if no invisible change moves it: with another
    # group sharing x or y (say h1 ~ base.z and h2 ~ base.z), it is not.
    seen = np.abs(combination @ directions)
    bound = 1e-6 * np.linalg.norm(combination) * np.linalg.norm(directions, axis=0)
    if len(group) == 2 and np.all(seen <= bound):
        identifiable = [_combination([b, -a], group)]
        sentence = (
            f"{join_and(group)} cannot be told apart from these poses: only"
            f" {identifiable[0]} is identifiable"
        )
    else:
        ratios = " : ".join(f"{c:.4g}" for c in change.values())
        sentence = (
            f"{join_and(group)} cannot be told apart from these poses: changing them"
            f" together in the proportion {ratios} leaves every position unchanged"
        )
    return Unidentifiable(tuple(group), change, tuple(identifiable), sentence)


def _group(directions: Array) -> list[Array]:
    """Null-space basis vectors in reduced row-echelon form over the parameters.

    A plain SVD basis mixes independent degeneracies (say l2 ~ l3 and, separately, a base
    offset ~ l1); the echelon form gives one vector per pivot parameter, which keeps groups
    that do not overlap apart.
    """
    A = directions.T.copy()  # (k, p)
    k, p = A.shape
    if A.size == 0 or not np.abs(A).max() > 0.0:
        return []
    tiny = 1e-9 * float(np.abs(A).max())
    row = 0
    for col in range(p):
        if row == k:
            break
        pivot = row + int(np.argmax(np.abs(A[row:, col])))
        if abs(A[pivot, col]) <= tiny:
            continue
        A[[row, pivot]] = A[[pivot, row]]
        A[row] /= A[row, col]
        for other in range(k):
            if other != row:
                A[other] -= A[other, col] * A[row]
        row += 1
    A[np.abs(A) <= tiny] = 0.0
    return list(A[:row])
