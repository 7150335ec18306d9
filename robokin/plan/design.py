"""D-optimal choice of poses from candidates, and the observability indices of a pose set.

Each candidate pose i contributes a block ``A_i`` ``(r, P)`` to the identification Jacobian
(r measured coordinates, P parameters); a set S of poses has the information matrix
``M = Σ_{i∈S} A_iᵀ A_i``.  D-optimality maximises ``log det M``.

Adding or removing one pose changes ``M`` by a rank-r term, so its effect on the determinant
follows from the matrix determinant lemma, ``det(M + Uᵀ S U) = det M · det(I + S U M⁻¹ Uᵀ)``:
with every candidate's ``G_c = A_c M⁻¹ A_cᵀ`` at hand (kept current by the Woodbury identity
as poses join and leave ``M``), one product over the candidates scores every candidate at
once (greedy step) or every swap of a few chosen poses (exchange steps, until a swap changes
``M``), without a determinant per candidate.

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

RIDGE = 1e-6  # × the mean per-pose trace: makes M invertible before it has full rank
GAIN_TOLERANCE = 1e-9  # a swap must raise log det by more than this
MAX_PASSES = 100  # exchange passes at most (each pass that swaps raises log det)
_SAFE_REMOVAL = 1e-12  # det(I − G_i) above this: removing pose i keeps M well invertible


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


class _Leverages:
    """``M⁻¹`` and every candidate's ``G_c = A_c M⁻¹ A_cᵀ``, kept current while poses join
    and leave ``M``.

    The blocks are held by measured coordinate, ``rows[a]`` ``(P, n)``: row a of every
    candidate's block, so that a product over all candidates is one matrix product along
    a long contiguous axis.  ``G`` is ``(r, r, n)`` likewise.  A change of ``M`` by a few
    poses updates ``G`` by the Woodbury identity (a rank-``r`` product per pose) instead
    of recomputing ``A M⁻¹ Aᵀ`` (rank ``P``).
    """

    def __init__(self, blocks: Array, M: Array) -> None:
        self.blocks = blocks
        self.rows = np.ascontiguousarray(blocks.transpose(1, 2, 0))  # (r, P, n)
        self.M = M
        self.Minv = _inverse(M)
        self.G = _pair_sums(self.Minv @ self.rows, self.rows)

    def through(self, V: Array) -> Array:
        """``A_c V`` of every candidate for a ``(P, m)`` matrix ``V`` → ``(r, m, n)``."""
        return V.T @ self.rows

    def change(self, M: Array, add: int, remove: int | None = None) -> None:
        """``M`` is now the given one: the old plus ``A_addᵀA_add`` (minus
        ``A_removeᵀA_remove``)."""
        parts = [self.blocks[add]] + ([] if remove is None else [self.blocks[remove]])
        U = np.concatenate(parts).T  # (P, m)
        r = self.blocks.shape[1]
        signs = np.repeat([1.0, -1.0][: len(parts)], r)
        V = self.Minv @ U
        K = np.linalg.inv(np.diag(signs) + U.T @ V)  # (D⁻¹ + Uᵀ M⁻¹ U)⁻¹
        E = self.through(V)
        _subtract_pair_sums(self.G, E, K @ E)  # G_c − (A_c M⁻¹ U) K (A_c M⁻¹ U)ᵀ
        self.M = M
        self.Minv = _inverse(M)


def _pair_sums(X: Array, Y: Array) -> Array:
    """``Σ_k X[a, k, c] Y[b, k, c]`` → ``(r, r, n)``: ``X_c Y_cᵀ`` of every candidate c, for
    ``X``, ``Y`` ``(r, m, n)`` (the result taken as symmetric, as every use of it is)."""
    r, _, n = X.shape
    out = np.empty((r, r, n))
    for a in range(r):
        for b in range(a, r):
            out[a, b] = np.einsum("kn,kn->n", X[a], Y[b])
            out[b, a] = out[a, b]
    return out


def _subtract_pair_sums(G: Array, X: Array, Y: Array) -> None:
    """``G −= _pair_sums(X, Y)`` in place, without the ``(r, r, n)`` temporary."""
    r = len(G)
    for a in range(r):
        for b in range(a, r):
            G[a, b] -= np.einsum("kn,kn->n", X[a], Y[b])
            if b != a:
                G[b, a] = G[a, b]


def greedy(blocks: Array, k: int) -> list[int]:
    """``k`` distinct poses, each the one that raises ``log det(ρI + M)`` most (ρ: a small
    ridge, so that the first poses are scored before ``M`` has full rank)."""
    with one_blas_thread(len(blocks) >= BLAS_CANDIDATES):
        M = _ridge(blocks) * np.eye(blocks.shape[2])
        lev = _Leverages(blocks, M)
        chosen: list[int] = []
        for _ in range(k):
            gain = _log_dets_of_one_plus(lev.G)  # log det(M + A_cᵀA_c) − log det M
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
        lev = _Leverages(blocks, information(blocks, chosen) + ridge * np.eye(P))
        while passes < max_passes:
            passes += 1
            swapped = False
            ready: dict[int, _Removal] = {}  # the next poses' removals, under the current M
            for pos in range(len(chosen)):
                if settled[pos] == swaps:  # no swap since it was scored: it would stay again
                    continue
                if pos not in ready:
                    batch = [p for p in range(pos, len(chosen)) if settled[p] != swaps]
                    batch = batch[:_BATCH]
                    ready = dict(zip(batch, _removals(lev, [chosen[p] for p in batch]),
                                     strict=True))  # fmt: skip
                i, removal = chosen[pos], ready.pop(pos)
                gain = _swap_gains(lev, removal)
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
                    lev = _Leverages(blocks, M)
            if not swapped:
                break
    return Exchange(tuple(chosen), swaps, passes)


# The chosen poses whose swaps one product over the candidates prepares: reading every
# candidate's block costs about as much for three as for one, and a swap among them makes
# the rest stale.
_BATCH = 3


@dataclass(frozen=True)
class _Removal:
    """What scoring every swap of one chosen pose i needs, under the current ``M``:
    ``S = I − G_i``, ``log det S``, whether removing pose i alone keeps ``M`` safely
    invertible, and ``product`` ``(r, r, n)``: ``A_c M⁻¹ A_iᵀ W`` of every candidate c when
    safe (``W Wᵀ = S⁻¹``), else ``C = A_c M⁻¹ A_iᵀ``."""

    S: Array
    log_S: float
    safe: bool
    product: Array


def _removals(lev: _Leverages, poses: Sequence[int]) -> list[_Removal]:
    """The :class:`_Removal` of each of the chosen ``poses``, their products over the
    candidates as one matrix product (which reads every candidate's block once)."""
    r = lev.blocks.shape[1]
    parts: list[tuple[Array, float, bool, Array]] = []
    for i in poses:
        S = np.eye(r) - lev.G[:, :, i]
        sign, log_S = np.linalg.slogdet(S)
        to_i = lev.Minv @ lev.blocks[i].T  # M⁻¹ A_iᵀ (P, r)
        V, safe = to_i, False
        if sign > 0 and log_S > np.log(_SAFE_REMOVAL):
            try:
                W = np.linalg.inv(np.linalg.cholesky(S)).T
            except np.linalg.LinAlgError:
                pass
            else:
                V, safe = to_i @ W, True
        parts.append((S, float(log_S), safe, V))
    Y = lev.through(np.concatenate([V for *_, V in parts], axis=1))  # (r, r · poses, n)
    return [_Removal(S, log_S, safe, Y[:, j * r : (j + 1) * r])
            for j, (S, log_S, safe, _) in enumerate(parts)]  # fmt: skip


def _swap_gains(lev: _Leverages, removal: _Removal) -> Array:
    """``log det(M + A_cᵀA_c − A_iᵀA_i) − log det M`` for every candidate c that could gain
    more than :data:`GAIN_TOLERANCE` by replacing the chosen pose i that ``removal``
    describes (−inf for the others).

    The ratio is ``det [[I + G_c, C], [−Cᵀ, I − G_i]]`` with ``C = A_c M⁻¹ A_iᵀ``; while
    removing pose i keeps M invertible (``det(I − G_i) > 0``), its Schur complement gives it
    as ``det(I − G_i) · det(I + G_c + C (I − G_i)⁻¹ Cᵀ)``, and with ``(I − G_i)⁻¹ = W Wᵀ``
    the last term is ``Y Yᵀ`` for ``Y = A_c M⁻¹ A_iᵀ W``: one product over the candidates.
    """
    if removal.safe:
        return _safe_swap_gains(lev.G, removal.product, removal.log_S)
    C, S = removal.product, removal.S  # (r, r, n)
    top = np.concatenate([_plus_identity(lev.G), C], axis=1)
    bottom = np.concatenate([-C.transpose(1, 0, 2), np.broadcast_to(S[:, :, None], C.shape)],
                            axis=1)  # fmt: skip
    return _log_dets(np.concatenate([top, bottom], axis=0))


def _safe_swap_gains(G: Array, Y: Array, log_S: float) -> Array:
    """``log det(I − G_i) + log det(H_c)``, ``H_c = I + G_c + Y_c Y_cᵀ``, for ``G``, ``Y``
    ``(r, r, n)`` (``G`` symmetric), where it may exceed :data:`GAIN_TOLERANCE`; −inf
    elsewhere.

    ``H_c`` is positive definite, so ``det H_c`` is at most the product of its diagonal
    (Hadamard's inequality): only the few candidates whose product reaches the determinant
    a gain needs (within :data:`_HADAMARD_MARGIN`, far above rounding) get the whole
    ``H_c``, computed as for every candidate, so their gains are the same to the bit.
    """
    r, _, n = Y.shape
    diagonal = []
    for a in range(r):
        x = _row_dots(Y[a], Y[a])
        x += G[a, a]
        x += 1.0
        diagonal.append(x)
    bound = diagonal[0].copy()
    for x in diagonal[1:]:
        bound *= x
    need = (1.0 - _HADAMARD_MARGIN) * math.exp(GAIN_TOLERANCE - log_S)
    kept = np.flatnonzero(bound >= need)
    gain = np.full(n, -np.inf)
    if not kept.size:
        return gain
    y = Y[:, :, kept]
    h = {}
    for a in range(r):
        h[a, a] = diagonal[a][kept]
        for b in range(a + 1, r):
            h[a, b] = _row_dots(y[a], y[b])
            h[a, b] += G[a, b, kept]
    if r == 3:
        value = _log_dets3(h[0, 0], h[0, 1], h[0, 2], h[1, 1], h[1, 2], h[2, 2])
    else:
        value = _log_dets(np.array([[h[min(a, b), max(a, b)] for b in range(r)] for a in range(r)]))
    value += log_S
    gain[kept] = value
    return gain


def _row_dots(X: Array, Y: Array) -> Array:
    """``Σ_k X[k] Y[k]`` of two ``(m, n)`` arrays, summed in the order of k: the sums of
    ``np.einsum("kn,kn->n", X, Y)`` over whole rows, to the bit, on any slice of them
    (einsum itself may sum a gathered slice in another order)."""
    out = X[0] * Y[0]
    for k in range(1, len(X)):
        out += X[k] * Y[k]
    return out


_HADAMARD_MARGIN = 1e-6  # relative: a candidate this close to the bound is scored in full


def _plus_identity(G: Array, copy: bool = True) -> Array:
    """``I + G_c`` of every candidate, for ``G`` ``(r, r, n)`` (in place unless ``copy``)."""
    out = G.copy() if copy else G
    for a in range(len(G)):
        out[a, a] += 1.0
    return out


def _log_dets_of_one_plus(G: Array) -> Array:
    """``log det(I + G_c)`` of every candidate, for symmetric ``G`` ``(r, r, n)``."""
    if len(G) != 3:
        return _log_dets(_plus_identity(G))
    d = [G[a, a] + 1.0 for a in range(3)]
    return _log_dets3(d[0], G[0, 1], G[0, 2], d[1], G[1, 2], d[2])


def _log_dets(H: Array) -> Array:
    """``log det`` of a stack of matrices ``(r, r, n)``; −inf where the determinant is not
    positive.  3 × 3 (one marker) in closed form, which is many times faster than LAPACK
    on thousands of small matrices; those are symmetric (every 3 × 3 stack here is), and
    only their upper triangle is read."""
    if H.shape[0] == 3:
        return _log_dets3(H[0, 0], H[0, 1], H[0, 2], H[1, 1], H[1, 2], H[2, 2])
    sign, value = np.linalg.slogdet(H.transpose(2, 0, 1))
    return np.where(sign > 0, value, -np.inf)


def _log_dets3(h00: Array, h01: Array, h02: Array, h11: Array, h12: Array, h22: Array) -> Array:
    """``log det`` of symmetric 3 × 3 matrices given by their upper triangles ``(n,)``;
    −inf where the determinant is not positive.  Cofactor expansion along the first row,
    in place on a few buffers (the operands are not modified)."""
    d = h11 * h22
    t = h12 * h12
    d -= t  # minor 00
    d *= h00
    u = h01 * h22
    np.multiply(h12, h02, out=t)
    u -= t  # minor 01
    u *= h01
    d -= u
    np.multiply(h01, h12, out=u)
    np.multiply(h11, h02, out=t)
    u -= t  # minor 02
    u *= h02
    d += u
    out = np.full(d.shape, -np.inf)
    np.log(d, out=out, where=d > 0.0)
    return out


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
