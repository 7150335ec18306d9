"""The candidates' side of the D-optimal design (:mod:`robokin.plan.design`): every
candidate's leverage ``G_c = A_c M⁻¹ A_cᵀ`` kept current while poses join and leave ``M``,
and the gains of adding a candidate or of swapping one for a chosen pose.

Products over all the candidates are the cost that matters: a swap updates ``G`` by the
Woodbury identity (one product of rank ``2r``), and one product prepares the swaps of a few
chosen poses at once.  Only the few candidates whose gain could pass the tolerance get a
whole determinant (Hadamard's bound on the rest).  Every gain computed is the same to the
bit as one computed alone for that candidate and pose.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from robokin.model.spatial import Array

_SAFE_REMOVAL = 1e-12  # det(I − G_i) above this: removing pose i keeps M well invertible


def _inverse(M: Array) -> Array:
    """Inverse of a symmetric positive definite matrix, symmetrised."""
    L = np.linalg.cholesky(M)
    Linv = np.linalg.solve(L, np.eye(len(M)))
    return Linv.T @ Linv


class Leverages:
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


@dataclass(frozen=True)
class Removal:
    """What scoring every swap of one chosen pose i needs, under the current ``M``:
    ``S = I − G_i``, ``log det S``, whether removing pose i alone keeps ``M`` safely
    invertible, and ``product`` ``(r, r, n)``: ``A_c M⁻¹ A_iᵀ W`` of every candidate c when
    safe (``W Wᵀ = S⁻¹``), else ``C = A_c M⁻¹ A_iᵀ``."""

    S: Array
    log_S: float
    safe: bool
    product: Array


def removals(lev: Leverages, poses: Sequence[int]) -> list[Removal]:
    """The :class:`Removal` of each of the chosen ``poses`` under the current ``M``, their
    products over the candidates as one matrix product."""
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
    return [Removal(S, log_S, safe, Y[:, j * r : (j + 1) * r])
            for j, (S, log_S, safe, _) in enumerate(parts)]  # fmt: skip


def swap_gains(lev: Leverages, removal: Removal, tolerance: float) -> Array:
    """``log det(M + A_cᵀA_c − A_iᵀA_i) − log det M`` for every candidate c that could gain
    more than ``tolerance`` by replacing the chosen pose i that ``removal`` describes (−inf
    for the others).

    The ratio is ``det [[I + G_c, C], [−Cᵀ, I − G_i]]`` with ``C = A_c M⁻¹ A_iᵀ``; while
    removing pose i keeps M invertible (``det(I − G_i) > 0``), its Schur complement gives it
    as ``det(I − G_i) · det(I + G_c + C (I − G_i)⁻¹ Cᵀ)``, and with ``(I − G_i)⁻¹ = W Wᵀ``
    the last term is ``Y Yᵀ`` for ``Y = A_c M⁻¹ A_iᵀ W``: one product over the candidates.
    """
    if removal.safe:
        return _safe_swap_gains(lev.G, removal.product, removal.log_S, tolerance)
    C, S = removal.product, removal.S  # (r, r, n)
    top = np.concatenate([_plus_identity(lev.G), C], axis=1)
    bottom = np.concatenate([-C.transpose(1, 0, 2), np.broadcast_to(S[:, :, None], C.shape)],
                            axis=1)  # fmt: skip
    return _log_dets(np.concatenate([top, bottom], axis=0))


def _safe_swap_gains(G: Array, Y: Array, log_S: float, tolerance: float) -> Array:
    """``log det(I − G_i) + log det(H_c)``, ``H_c = I + G_c + Y_c Y_cᵀ``, for ``G``, ``Y``
    ``(r, r, n)`` (``G`` symmetric), where it may exceed ``tolerance``; −inf elsewhere.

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
    need = (1.0 - _HADAMARD_MARGIN) * math.exp(tolerance - log_S)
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


def log_dets_of_one_plus(G: Array) -> Array:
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
