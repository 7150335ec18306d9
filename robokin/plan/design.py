"""D-optimal choice of poses from candidates, and the observability indices of a pose set.

Each candidate pose i contributes a block ``A_i`` ``(r, P)`` to the identification Jacobian
(r measured coordinates, P parameters); a set S of poses has the information matrix
``M = Σ_{i∈S} A_iᵀ A_i``.  D-optimality maximises ``log det M``.

Adding or removing one pose changes ``M`` by a rank-r term, so its effect on the determinant
follows from the matrix determinant lemma, ``det(M + Uᵀ S U) = det M · det(I + S U M⁻¹ Uᵀ)``:
with every candidate's ``G_c = A_c M⁻¹ A_cᵀ`` at hand (kept current by the Woodbury identity
as poses join and leave ``M``), one product over the candidates scores every candidate at
once (greedy step) or every swap of a few chosen poses (exchange steps, until a swap changes
``M``), without a determinant per candidate: of a swap's, only the few candidates that could
pass the tolerance get one (:mod:`robokin.plan.leverages` holds the candidates' side).

Blocks are expected with their columns scaled so that metres and radians compare (see
:mod:`robokin.plan.poses`); D-optimality itself does not depend on that scaling.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from robokin.calibration.identifiability import RANK_TOLERANCE
from robokin.kinematics.blas import one_blas_thread
from robokin.model.spatial import Array, IntArray
from robokin.plan.leverages import Leverages, Removal, log_dets_of_one_plus, removals, swap_gains

RIDGE = 1e-6  # × the mean per-pose trace: makes M invertible before it has full rank
GAIN_TOLERANCE = 1e-9  # a swap must raise log det by more than this
MAX_PASSES = 100  # exchange passes at most (each pass that swaps raises log det)


def information(blocks: Array, chosen: Sequence[int]) -> Array:
    """``Σ A_iᵀ A_i`` over the chosen blocks ``(M, r, P)`` → ``(P, P)``."""
    A = blocks[list(chosen)].reshape(-1, blocks.shape[2])
    return A.T @ A


def log_det(blocks: Array, chosen: Sequence[int]) -> float:
    """``log det`` of the information matrix of the chosen poses (−inf when singular)."""
    A = blocks[list(chosen)].reshape(-1, blocks.shape[2])
    s = np.linalg.svd(A, compute_uv=False)
    if len(s) < blocks.shape[2] or s[-1] <= RANK_TOLERANCE * s[0]:
        return -np.inf
    return float(2.0 * np.sum(np.log(s)))


def _ridge(blocks: Array) -> float:
    return RIDGE * float(np.einsum("mrp,mrp->", blocks, blocks)) / len(blocks)


def greedy(blocks: Array, k: int) -> list[int]:
    """``k`` distinct poses, each the one that raises ``log det(ρI + M)`` most (ρ: a small
    ridge, so that the first poses are scored before ``M`` has full rank)."""
    with one_blas_thread(len(blocks) >= BLAS_CANDIDATES):
        M = _ridge(blocks) * np.eye(blocks.shape[2])
        lev = Leverages(blocks, M)
        chosen: list[int] = []
        for _ in range(k):
            gain = log_dets_of_one_plus(lev.G)  # log det(M + A_cᵀA_c) − log det M
            gain[chosen] = -np.inf
            c = int(np.argmax(gain))
            chosen.append(c)
            if len(chosen) < k:
                lev.change(lev.M + blocks[c].T @ blocks[c], c)  # the rank-r update of M
    return chosen


@dataclass(frozen=True)
class Exchange:
    """What :func:`exchange` did: the final poses, swaps made and passes run."""

    chosen: tuple[int, ...]
    swaps: int
    passes: int


def exchange(blocks: Array, start: Sequence[int], max_passes: int = MAX_PASSES) -> Exchange:
    """Swap chosen poses for candidates while a swap raises ``log det M``.

    A pass visits every chosen pose and makes the best swap for it, if that gains more than
    :data:`GAIN_TOLERANCE`; passes repeat until one makes no swap (a pose already scored
    since the last swap is not scored again: it would stay).  Only improving swaps are
    made, so ``log det`` never falls.  While the start set's ``M`` is singular the objective
    carries the same small ridge as :func:`greedy`.
    """
    P = blocks.shape[2]
    chosen = list(start)
    ridge = 0.0 if np.isfinite(log_det(blocks, chosen)) else _ridge(blocks)
    swaps = passes = 0
    settled = [-1] * len(chosen)  # the swap count at which a pose last kept its place
    with one_blas_thread(len(blocks) >= BLAS_CANDIDATES):
        lev = Leverages(blocks, information(blocks, chosen) + ridge * np.eye(P))
        while passes < max_passes:
            passes += 1
            swapped = False
            ready: dict[int, Removal] = {}  # the next poses' removals, under the current M
            for pos in range(len(chosen)):
                if settled[pos] == swaps:  # no swap since it was scored: it would stay again
                    continue
                if pos not in ready:
                    batch = [p for p in range(pos, len(chosen)) if settled[p] != swaps]
                    batch = batch[:_BATCH]
                    ready = dict(zip(batch, removals(lev, [chosen[p] for p in batch]),
                                     strict=True))  # fmt: skip
                i, removal = chosen[pos], ready.pop(pos)
                gain = swap_gains(lev, removal, GAIN_TOLERANCE)
                gain[chosen] = -np.inf
                c = int(np.argmax(gain))
                if not gain[c] > GAIN_TOLERANCE:
                    settled[pos] = swaps
                    continue
                chosen[pos] = c
                swaps += 1
                swapped = True
                ready = {}  # M changes: the removals scored under the old one are stale
                before = ridge
                if ridge and np.isfinite(log_det(blocks, chosen)):
                    ridge = 0.0
                M = information(blocks, chosen) + ridge * np.eye(P)
                if removal.safe and ridge == before:
                    lev.change(M, c, i)
                else:  # M lost its ridge, or nearly lost rank on the way: afresh
                    lev = Leverages(blocks, M)
            if not swapped:
                break
    return Exchange(tuple(chosen), swaps, passes)


# The chosen poses whose swaps one product over the candidates prepares: reading every
# candidate's block costs about as much for three as for one, and a swap among them makes
# the rest stale.
_BATCH = 3


BLAS_CANDIDATES = 2000  # from this many candidates BLAS is held to one thread


@dataclass(frozen=True)
class Indices:
    """Observability of one pose set, from the singular values of its scaled Jacobian.

    ``log_det`` of the scaled information matrix (−inf when singular); ``condition_number``
    (inf when singular); ``min_singular_value``; ``o1``, the geometric mean of the singular
    values over √(number of poses); ``std_errors`` the predicted standard error of each
    parameter [its unit] for the stated σ (inf when it cannot be identified).
    """

    log_det: float
    condition_number: float
    min_singular_value: float
    o1: float
    std_errors: tuple[float, ...]

    def to_dict(self, names: Sequence[str]) -> dict[str, Any]:
        """JSON-ready, the standard errors by parameter ``names``; null for an infinite index."""
        return {
            "log_det": finite_or_none(self.log_det),
            "condition_number": finite_or_none(self.condition_number),
            "min_singular_value": self.min_singular_value,
            "o1": self.o1,
            "std_errors": {
                n: finite_or_none(e) for n, e in zip(names, self.std_errors, strict=True)
            },
        }


def finite_or_none(x: float) -> float | None:
    """``x`` as a float, or None (JSON's null) when it is infinite or NaN."""
    return float(x) if math.isfinite(x) else None


def indices(blocks: Array, chosen: Sequence[int] | IntArray, scale: Array, sigma: float) -> Indices:
    """The :class:`Indices` of the chosen poses; ``scale`` ``(P,)`` is what the columns of
    ``blocks`` were divided by, ``sigma`` the measurement noise per coordinate [m]."""
    P = blocks.shape[2]
    A = blocks[list(chosen)].reshape(-1, P)
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    if len(s) < P:
        s = np.concatenate([s, np.zeros(P - len(s))])
    full = s[-1] > RANK_TOLERANCE * s[0]
    o1 = float(np.exp(np.mean(np.log(s)))) / np.sqrt(len(chosen)) if full else 0.0
    if full:
        # (JᵀJ)⁻¹ of the unscaled J = diag(1/scale) V S⁻² Vᵀ diag(1/scale)
        variance = np.sum((Vt.T / s) ** 2, axis=1) / scale**2
        std = tuple(float(x) for x in sigma * np.sqrt(variance))
    else:
        std = (np.inf,) * P
    return Indices(
        log_det=float(2.0 * np.sum(np.log(s))) if full else -np.inf,
        condition_number=float(s[0] / s[-1]) if full else np.inf,
        min_singular_value=float(s[-1]),
        o1=o1,
        std_errors=std,
    )


def median_indices(all_indices: Sequence[Indices]) -> Indices:
    """Each index's median over several pose sets (each parameter's error on its own)."""
    return Indices(
        log_det=float(np.median([x.log_det for x in all_indices])),
        condition_number=float(np.median([x.condition_number for x in all_indices])),
        min_singular_value=float(np.median([x.min_singular_value for x in all_indices])),
        o1=float(np.median([x.o1 for x in all_indices])),
        std_errors=tuple(float(v) for v in np.median([x.std_errors for x in all_indices], axis=0)),
    )
