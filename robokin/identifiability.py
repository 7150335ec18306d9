"""What a set of poses can and cannot tell apart, from the identification Jacobian.

The columns of the Jacobian (one per fitted parameter) are scaled to unit length so that
metres and radians compare; its singular values then give the numerical rank and the
condition number, and the right singular vectors of the (near-)zero singular values are the
parameter changes that no pose can see.  Each such group is described in words.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from robokin.spatial import Array

RANK_TOLERANCE = 1e-8  # singular values below this × the largest count as zero
_INVOLVED = 1e-6  # null-vector entries smaller than this × the largest are not involved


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


def analyse(J: Array, names: Sequence[str]) -> dict[str, Any]:
    """Rank, condition number, singular values and the unidentifiable groups of ``J``.

    ``J`` is ``(m, p)``: m residuals, p parameters named by ``names``.
    """
    norms = np.linalg.norm(J, axis=0)
    dead = [names[k] for k in range(len(names)) if norms[k] == 0.0]
    scaled = J / np.where(norms > 0.0, norms, 1.0)
    R = np.linalg.qr(scaled, mode="r") if scaled.shape[0] > scaled.shape[1] else scaled
    _, s, Vt = np.linalg.svd(R)
    s_max = float(s[0]) if s.size else 0.0
    rank = int(np.sum(s > RANK_TOLERANCE * s_max)) if s_max > 0 else 0
    condition = float(s[0] / s[-1]) if s.size and s[-1] > 0 else None

    groups: list[dict[str, Any]] = []
    null = Vt[rank:].T  # (p, p - rank), scaled coordinates
    for name in dead:
        groups.append(
            {
                "params": [name],
                "invisible_change": {name: 1.0},
                "identifiable": [],
                "sentence": f"{name} has no effect on any measured position: it cannot be"
                " identified from these poses",
            }
        )
    if null.size:
        # Unscaled directions: a change of n_k / norm_k in parameter k is invisible.
        live = norms > 0.0
        directions = null[live] / norms[live, None]
        live_names = [n for n, ok in zip(names, live, strict=True) if ok]
        for d in _group(directions):
            involved = [
                k for k in range(len(live_names)) if abs(d[k]) > _INVOLVED * np.abs(d).max()
            ]
            group = [live_names[k] for k in involved]
            change = {live_names[k]: float(d[k] / np.abs(d).max()) for k in involved}
            identifiable = []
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
            groups.append(
                {
                    "params": group,
                    "invisible_change": change,
                    "identifiable": identifiable,
                    "sentence": sentence,
                }
            )
    return {
        "rank": rank,
        "n_params": len(names),
        "condition_number": condition,
        "singular_values": [float(v) for v in s],
        "unidentifiable": groups,
    }


def _group(directions: Array) -> list[Array]:
    """Null-space basis vectors in reduced row-echelon form over the parameters.

    A plain SVD basis mixes independent degeneracies (say l2 ~ l3 and, separately, a base
    offset ~ l1); the echelon form gives one vector per pivot parameter, which keeps groups
    that do not overlap apart.
    """
    A = directions.T.copy()  # (k, p)
    k, p = A.shape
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
