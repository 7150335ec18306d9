"""The table and constants of the compiled CSV number parser (robokin/io/_numba_csv.py), kept
apart from it so that its callers need not import numba: the powers of five it multiplies a
decimal's digits by, and the codes it answers with besides a count of hard cells."""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray

Q_MIN = -342  # the table's first power of ten: 19 digits below it are less than 2**-1075
Q_MAX = 308  # and its last: any digits above it are more than the largest double
EXACT_MAX = 55  # 5**q < 2**128 up to here: the table's entry is exact
LOG2_10 = 217706  # floor(q * log2(10)) = (LOG2_10 * q) >> 16 for every q of the table

REFUSED = -1  # a cell outside the grammar
RAGGED = -2  # a line with another number of cells than asked for
LINES = -3  # another number of lines than asked for
HARD_FULL = -4  # more hard cells than the kernel was given room for
ARGUMENTS = -5  # arguments that do not fit together (a row or column beyond the output)


@functools.cache
def power_tables() -> tuple[NDArray[np.uint64], NDArray[np.uint64]]:
    """The high and low 64 bits (uint64, read-only) of ``5**q`` for ``q`` from :data:`Q_MIN`
    to :data:`Q_MAX`, scaled by a power of two into ``[2**127, 2**128)`` and truncated
    (``floor(2**k / 5**-q)`` for ``q < 0``), from Python's exact integers."""
    high, low = [], []
    for q in range(Q_MIN, Q_MAX + 1):
        power = 5 ** abs(q)
        bits = power.bit_length()
        if q >= 0:
            scaled = power << (128 - bits) if bits <= 128 else power >> (bits - 128)
            top = q + bits - 1  # floor(log2(10**q))
        else:
            scaled = (1 << (127 + bits)) // power
            top = q - bits  # likewise: 5**-q is not a power of two
        if (LOG2_10 * q) >> 16 != top or not 1 << 127 <= scaled < 1 << 128:
            raise AssertionError(f"the table of powers of five is wrong at 10**{q}")
        high.append(scaled >> 64)
        low.append(scaled & ((1 << 64) - 1))
    tables = np.array(high, dtype=np.uint64), np.array(low, dtype=np.uint64)
    for table in tables:
        table.flags.writeable = False
    return tables
