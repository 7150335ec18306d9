"""The figures' numbers from the residuals: error lengths, histogram counts and a percentile,
the same to the bit as numpy's functions give them, in fewer passes over the data.

:func:`lengths` of the residual vectors are computed once per array (the plot and the page
both draw them).  Histograms: ``np.histogram(values, bins=n, range=(lo, hi))`` puts a value
``v`` in bin ``i`` where ``edges[i] <= v < edges[i + 1]`` (the last bin closed: ``hi`` is
in it), the edges those of ``np.linspace(lo, hi, n + 1)``, and leaves out the values outside
``[lo, hi]``.  It finds ``i`` from ``(v - lo) / (hi - lo) · n`` and then corrects it against
the edges, value by value.  :func:`column_counts` does the same for every column of an
``(N, C)`` array at once (the residuals' x, y and z), but corrects only the values whose
position lies within :data:`NEAR` of an edge (the only ones whose bin the division could
have missed), each by comparison with the edges, as numpy does; so its counts are numpy's,
to the value.  Where the range is so far from zero for its width that the edges' rounding
could reach that margin, and for values that are not finite, it leaves the counting to
numpy.

From :data:`COMPILED_FROM` values on, where the kernels are built ahead of time
(robokin/calibration/report/_numba_numbers.py), one compiled pass gives the lengths with
the columns' sums of squares and the largest component and length, and another the counts
by numpy's own steps for every value.
"""

from __future__ import annotations

import math
import weakref
from typing import Any

import numpy as np

from robokin.kinematics.backend import in_slices
from robokin.model.spatial import Array, IntArray

TABLES = 4  # the compiled counts' copies (robokin/calibration/report/_numba_numbers.py)

# [bins] positions closer than this to an edge are checked against the edges: far more than
# the rounding of a position or of an edge (a few units in the last place of n, and of the
# range's ends in bins), which :func:`_margin` also checks
NEAR = 1e-6
_BLOCK = 3 << 14  # values handled at a time (they and their temporaries stay in cache)


def column_counts(values: Array, lo: float, hi: float, n: int) -> IntArray:
    """``(C, n)``: ``np.histogram(values[:, c], bins=n, range=(lo, hi))[0]`` for each column
    ``c`` of the ``(N, C)`` float array ``values`` (a 1-D array is one column)."""
    table = np.ascontiguousarray(values if values.ndim == 2 else values.reshape(-1, 1))
    columns = table.shape[1]
    if not hi > lo or not np.isfinite(hi - lo) or table.dtype != np.float64:
        return _numpys(table, lo, hi, n)  # numpy's own checks and messages
    scale = n / (hi - lo)
    if _margin(lo, hi, n, scale) > NEAR / 16:
        return _numpys(table, lo, hi, n)
    edges = np.linspace(lo, hi, n + 1)
    kernels = _kernels(table.size)
    if kernels is not None:  # every value's bin as below, in one compiled pass
        tables: dict[int, IntArray] = {}

        def run(a: int, b: int) -> None:
            tables[a] = np.zeros((TABLES, columns, n + 1), dtype=np.int64)
            kernels.counts(table[a:b], float(lo), scale, int(n), edges, tables[a])

        in_slices(len(table), run, "report")
        return np.sum(list(tables.values()), axis=(0, 1))[:, :n].astype(np.intp)
    # bin k of column c is counted at c · (n + 1) + k; index n of each column collects the
    # values outside [lo, hi], dropped at the end
    rows = min(len(table), _BLOCK // columns) or 1
    offsets = np.tile(np.arange(columns) * (n + 1), rows)
    counts = np.zeros(columns * (n + 1), dtype=np.intp)
    for start in range(0, len(table), rows):
        block = table[start : start + rows].ravel()
        low, high = (float(block.min()), float(block.max())) if len(block) else (lo, hi)
        if not (np.isfinite(low) and np.isfinite(high)):  # NaN (numpy leaves it out), ±inf
            return _numpys(table, lo, hi, n)
        index = _bins(block, lo, scale, n, edges)
        if low < lo or high > hi:
            index[(block < lo) | (block > hi)] = n
        index += offsets[: len(block)]
        counts += np.bincount(index, minlength=len(counts))
    return counts.reshape(columns, n + 1)[:, :n]


def _bins(block: Array, lo: float, scale: float, n: int, edges: Array) -> IntArray:
    """Each value's bin (any bin for a value outside the range: the caller drops it)."""
    position = np.subtract(block, lo)
    position *= scale
    np.clip(position, 0.0, n, out=position)  # outside the range: any bin
    whole = np.floor(position)
    position -= whole  # the part past the bin's start
    index = whole.astype(np.intp)
    near = np.nonzero((position < NEAR) | (position > 1.0 - NEAR))[0]
    if len(near):  # within NEAR of an edge: its bin by the edges, as numpy finds it
        v = block[near]
        k = np.minimum(index[near], n - 1)  # hi: the last bin, closed
        k -= v < edges[k]
        k += (v >= edges[k + 1]) & (k != n - 1)
        index[near] = k
    return index


def _margin(lo: float, hi: float, n: int, scale: float) -> float:
    """A bound [bins] on how far rounding moves a value's computed position or an edge (64
    units in the last place of the largest magnitude involved, counted in bins)."""
    return 64 * float(np.finfo(float).eps) * (n + (abs(lo) + abs(hi)) * scale)


def _numpys(table: Array, lo: float, hi: float, n: int) -> IntArray:
    return np.array([np.histogram(column, bins=n, range=(lo, hi))[0] for column in table.T])


_summaries: dict[int, tuple[Any, Array, Array]] = {}  # id(vectors) -> (weak ref, lengths, stats)
_REMEMBERED = 4  # arrays whose summaries are kept
COMPILED_FROM = 1 << 15  # values from which the compiled kernels run (where they are built)


def lengths(vectors: Array) -> Array:
    """The lengths of ``(N, 3)`` vectors, the same to the bit as ``np.linalg.norm(vectors,
    axis=1)`` (which sums each row's squares in this order), without its overhead; computed
    once per array while it lives (read-only), with :func:`square_sums` and
    :func:`largest`."""
    return _summary(vectors)[0]


def square_sums(vectors: Array) -> Array:
    """The sums of the squares of the three columns of ``(N, 3)`` vectors (to rounding: the
    compiled pass adds them in order, numpy pairwise)."""
    return _summary(vectors)[1][:3]


def largest(vectors: Array) -> tuple[float, float]:
    """The largest magnitude of a component of ``(N, 3)`` vectors and their largest length
    (NaN where one is NaN; 0 without vectors)."""
    stats = _summary(vectors)[1]
    return float(stats[3]), float(stats[4])


def _summary(vectors: Array) -> tuple[Array, Array]:
    """``lengths`` ``(N,)`` and ``stats`` ``(5,)`` of ``vectors`` (:func:`lengths`,
    :func:`square_sums`, :func:`largest`), in one compiled pass where the kernels are built
    and there are many, else numpy's."""
    known = _summaries.get(id(vectors))
    if known is not None and known[0]() is vectors:
        return known[1], known[2]
    kernels = _kernels(vectors.size)
    if kernels is not None and vectors.dtype == np.float64 and vectors.shape[1:] == (3,):
        flat, out = np.ascontiguousarray(vectors), np.empty(len(vectors))
        parts: dict[int, Array] = {}

        def run(a: int, b: int) -> None:
            parts[a] = np.empty(5)
            kernels.summary(flat[a:b], out[a:b], parts[a])

        in_slices(len(flat), run, "report")
        each = np.array([parts[a] for a in sorted(parts)])  # in order: deterministic
        stats = np.concatenate([each[:, :3].sum(axis=0), each[:, 3:].max(axis=0)])
    else:
        s = vectors[:, 0] * vectors[:, 0]
        s += vectors[:, 1] * vectors[:, 1]
        s += vectors[:, 2] * vectors[:, 2]
        out = np.sqrt(s, out=s)
        tops = (float(np.abs(vectors).max()), float(out.max())) if len(out) else (0.0, 0.0)
        stats = np.array([*np.einsum("ij,ij->j", vectors, vectors), *tops])
    out.flags.writeable = False
    try:
        with_ref = weakref.ref(vectors)
    except TypeError:  # a type without weak references: not remembered
        return out, stats
    while len(_summaries) >= _REMEMBERED:
        del _summaries[next(iter(_summaries))]
    _summaries[id(vectors)] = (with_ref, out, stats)
    return out, stats


def _kernels(size: int) -> Any:
    """The compiled kernels (robokin/calibration/report/_numba_numbers.py) built ahead of
    time, for :data:`COMPILED_FROM` values or more; else None (numpy's passes)."""
    if size < COMPILED_FROM:
        return None
    from robokin.kinematics import aot

    built = aot.built()
    return None if built is None else built.get("robokin.calibration.report._numba_numbers")


def percentile(parts: list[Array], q: float) -> float:
    """The ``q`` th percentile of the values of ``parts`` together (linear between the
    closest ranks, as ``np.percentile`` of their concatenation), from the few largest
    values where the rank is among them: those at or above a threshold taken from an evenly
    strided subsample, once every value below it is counted (otherwise from all)."""
    total = sum(len(p) for p in parts)
    rank = (total - 1) * q / 100.0
    below = math.floor(rank)
    above = min(below + 1, total - 1)
    pick = _above_threshold(parts, below, total)
    if pick is None:
        values, skipped = np.concatenate(parts), 0
    else:
        values, skipped = pick
    part = np.partition(values, [below - skipped, above - skipped])
    low, high = part[below - skipped], part[above - skipped]
    return float(low + (high - low) * (rank - below))


_SUBSAMPLE = 20_000  # values in the subsample that sets the threshold


def _above_threshold(parts: list[Array], below: int, total: int) -> tuple[Array, int] | None:
    """The values at or above a threshold, and how many lie below it, where that count is
    at most ``below`` (so the ranks wanted are among them); None where it is not, or where
    there are too few values for it to pay."""
    if total < 4 * _SUBSAMPLE:
        return None
    step = max(1, total // _SUBSAMPLE)
    sample = np.concatenate([p[::step] for p in parts])
    # the threshold's rank in the subsample: well below the one wanted
    at = max(0, int(len(sample) * below / total) - 8 * int(math.sqrt(len(sample))) - 8)
    threshold = float(np.partition(sample, at)[at])
    if not math.isfinite(threshold):
        return None
    skipped = sum(int(np.count_nonzero(p < threshold)) for p in parts)
    values = np.concatenate([p[p >= threshold] for p in parts])
    if skipped > below or skipped + len(values) != total:  # (NaN is neither)
        return None
    return values, skipped
