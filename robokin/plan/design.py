"""D-optimal choice of poses from candidates, and the observability indices of a pose set.

Each candidate pose i contributes a block ``A_i`` ``(r, P)`` to the identification Jacobian
(r measured coordinates, P parameters); a set S of poses has the information matrix
``M = Σ_{i∈S} A_iᵀ A_i``.  D-optimality maximises ``log det M``.

Adding or removing one pose changes ``M`` by a rank-r term, so its effect on the determinant
follows from the matrix determinant lemma, ``det(M + Uᵀ S U) = det M · det(I + S U M⁻¹ Uᵀ)``:
one product ``A M⁻¹`` over all candidates scores every candidate at once (greedy step), or
every swap of one chosen pose (exchange step), without a determinant per candidate.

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
from robokin.model.spatial import Array, IntArray

RIDGE = 1e-6  # × the mean per-pose trace: makes M invertible before it has full rank
GAIN_TOLERANCE = 1e-9  # a swap must raise log det by more than this
MAX_PASSES = 100  # exchange passes at most (each pass that swaps raises log det)


def _inverse(M: Array) -> Array:
    """Inverse of a symmetric positive definite matrix, symmetrised."""
    L = np.linalg.cholesky(M)
    Linv = np.linalg.solve(L, np.eye(len(M)))
    return Linv.T @ Linv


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
    n, r, P = blocks.shape
    flat = blocks.reshape(n * r, P)
    M = _ridge(blocks) * np.eye(P)
    chosen: list[int] = []
    taken = np.zeros(n, dtype=bool)
    eye = np.eye(r)
    At = blocks.transpose(0, 2, 1)
    for _ in range(k):
        B = (flat @ _inverse(M)).reshape(n, r, P)  # A_c M⁻¹ of every candidate
        G = B @ At  # A_c M⁻¹ A_cᵀ
        gain = _log_dets(eye + G)  # log det(M + A_cᵀA_c) − log det M
        gain[taken] = -np.inf
        c = int(np.argmax(gain))
        chosen.append(c)
        taken[c] = True
        M = M + blocks[c].T @ blocks[c]  # the rank-r update of the information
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
    :data:`GAIN_TOLERANCE`; passes repeat until one makes no swap.  Only improving swaps are
    made, so ``log det`` never falls.  While the start set's ``M`` is singular the objective
    carries the same small ridge as :func:`greedy`.
    """
    n, r, P = blocks.shape
    flat = blocks.reshape(n * r, P)
    chosen = list(start)
    ridge = 0.0 if np.isfinite(log_det(blocks, chosen)) else _ridge(blocks)
    swaps = passes = 0
    At = blocks.transpose(0, 2, 1)
    B = Gc = None
    while passes < max_passes:
        passes += 1
        swapped = False
        for pos in range(len(chosen)):
            if B is None or Gc is None:  # after a swap: A_c M⁻¹ and A_c M⁻¹ A_cᵀ afresh
                Minv = _inverse(information(blocks, chosen) + ridge * np.eye(P))
                B = (flat @ Minv).reshape(n, r, P)
                Gc = B @ At
            i = chosen[pos]
            C = B @ blocks[i].T  # A_c M⁻¹ A_iᵀ
            gain = _swap_gains(Gc, C, Gc[i])
            gain[chosen] = -np.inf
            c = int(np.argmax(gain))
            if gain[c] > GAIN_TOLERANCE:
                chosen[pos] = c
                swaps += 1
                swapped = True
                B = Gc = None
                if ridge and np.isfinite(log_det(blocks, chosen)):
                    ridge = 0.0
        if not swapped:
            break
    return Exchange(tuple(chosen), swaps, passes)


def _log_dets(H: Array) -> Array:
    """``log det`` of a stack of matrices ``(n, r, r)``; −inf where the determinant is not
    positive.  3 × 3 (one marker) in closed form, which is many times faster than LAPACK
    on thousands of small matrices."""
    if H.shape[1] == 3:
        d = (H[:, 0, 0] * (H[:, 1, 1] * H[:, 2, 2] - H[:, 1, 2] * H[:, 2, 1])
             - H[:, 0, 1] * (H[:, 1, 0] * H[:, 2, 2] - H[:, 1, 2] * H[:, 2, 0])
             + H[:, 0, 2] * (H[:, 1, 0] * H[:, 2, 1] - H[:, 1, 1] * H[:, 2, 0]))  # fmt: skip
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(d > 0.0, np.log(np.where(d > 0.0, d, 1.0)), -np.inf)
    sign, value = np.linalg.slogdet(H)
    return np.where(sign > 0, value, -np.inf)


def _swap_gains(Gc: Array, C: Array, Gi: Array) -> Array:
    """``log det(M + A_cᵀA_c − A_iᵀA_i) − log det M`` for every candidate c, from
    ``Gc = A_c M⁻¹ A_cᵀ`` ``(n, r, r)``, ``C = A_c M⁻¹ A_iᵀ`` and ``Gi = A_i M⁻¹ A_iᵀ``.

    The ratio is ``det [[I + Gc, C], [−Cᵀ, I − Gi]]``; while removing pose i keeps M
    invertible (``det(I − Gi) > 0``), its Schur complement gives it as
    ``det(I − Gi) · det(I + Gc + C (I − Gi)⁻¹ Cᵀ)``.
    """
    n, r, _ = Gc.shape
    eye = np.eye(r)
    S = eye - Gi
    sign, log_S = np.linalg.slogdet(S)
    if sign > 0 and log_S > np.log(1e-12):
        CW = (C.reshape(n * r, r) @ np.linalg.inv(S)).reshape(n, r, r)
        H = eye + Gc + np.einsum("mik,mjk->mij", CW, C, optimize=True)
        return log_S + _log_dets(H)
    top = np.concatenate([eye + Gc, C], axis=2)
    bottom = np.concatenate([-C.transpose(0, 2, 1), np.broadcast_to(S, (n, r, r))], axis=2)
    return _log_dets(np.concatenate([top, bottom], axis=1))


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
