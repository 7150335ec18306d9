"""Compiled kernels of the report's numbers (:mod:`robokin.calibration.report.numbers`, numba):
the residuals' lengths, sums of squares and largest components in one pass, and numpy's
histogram counts of every column in one more.

Built ahead of time (:mod:`robokin.kinematics.aot`, without numba's reference counts: they
allocate nothing) and used only from there: importing numba to compile them would cost more
than numpy's passes.  Each does numpy's operations in numpy's order where the result is
numpy's to the bit (a length ``√((x² + y²) + z²)``; a histogram bin from ``(v − lo) / (hi −
lo) · n``, corrected against the edges as :func:`numpy.histogram` does).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def summary(vectors, lengths, stats):
    """``lengths`` ``(N,)`` = the lengths of ``vectors`` ``(N, 3)``, as
    ``np.linalg.norm(vectors, axis=1)`` gives them; ``stats`` ``(5,)`` = the sums of the
    squares of the three columns, the largest magnitude of a component and the largest
    length (NaN where one is NaN)."""
    s0 = s1 = s2 = 0.0
    top = longest = 0.0
    seen_nan = False
    for i in range(vectors.shape[0]):
        x, y, z = vectors[i, 0], vectors[i, 1], vectors[i, 2]
        xx, yy, zz = x * x, y * y, z * z
        length = math.sqrt(xx + yy + zz)
        lengths[i] = length
        s0 += xx
        s1 += yy
        s2 += zz
        big = max(abs(x), abs(y), abs(z))
        if big > top:
            top = big
        if length > longest:
            longest = length
        if length != length:
            seen_nan = True
    stats[0], stats[1], stats[2] = s0, s1, s2
    stats[3], stats[4] = (math.nan, math.nan) if seen_nan else (top, longest)


@njit(cache=True, nogil=True)
def counts(values, lo, scale, n, edges, tables):
    """``tables`` ``(TABLES, C, n + 1)`` += the counts of ``np.histogram(values[:, c],
    bins=n, range=(lo, hi))[0]`` of each column ``c`` of ``values`` ``(N, C)`` in
    ``tables[:, c, :n]`` (``edges`` = ``np.linspace(lo, hi, n + 1)``, ``scale`` =
    ``n / (hi − lo)``), and in ``tables[:, c, n]`` the values it leaves out (outside
    ``[lo, hi]``, and NaN); row ``i`` in table ``i mod TABLES``, which the caller adds up (a
    bin's repeats then need not wait on each other).
    A value's bin is first ``⌊(v − lo) · scale⌋``, then corrected against the edges as numpy
    corrects its own first guess: where both guesses are within one bin of the edges' (the
    caller's condition), the bin is numpy's."""
    hi = edges[n]
    C, copies = values.shape[1], tables.shape[0]
    for i in range(values.shape[0]):
        t = i % copies
        for c in range(C):
            v = values[i, c]
            if not (v >= lo and v <= hi):
                tables[t, c, n] += 1
                continue
            k = min(int((v - lo) * scale), n - 1)
            if v < edges[k]:
                k -= 1
            elif k != n - 1 and v >= edges[k + 1]:
                k += 1
            tables[t, c, k] += 1


def warm() -> None:
    """The kernels under numba's own compiler with the argument types of their calls from
    :mod:`robokin.calibration.report.numbers`, which the build ahead of time reads
    (:mod:`robokin.kinematics.aot`: never loaded without a build, as the parser)."""
    vectors = np.array([[0.5, -1.0, 2.0], [3.0, 0.0, -4.0]])
    vectors.flags.writeable = False  # (the export then takes any array)
    out, stats = np.empty(2), np.empty(5)
    summary(vectors, out, stats)
    out.flags.writeable = False
    tables = np.zeros((4, 1, 5), dtype=np.int64)
    counts(out.reshape(-1, 1), 0.0, 0.8, 4, np.linspace(0.0, 5.0, 5), tables)
    if tables.sum(axis=0)[0, :4].tolist() != [0, 1, 0, 1] or stats[4] != 5.0:
        raise RuntimeError("the report's compiled kernels miscounted")
