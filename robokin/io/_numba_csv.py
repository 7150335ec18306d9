"""Compiled CSV number parser (numba): the lines of a CSV body read into a block of doubles.

The entry kernel is :func:`parse_lines`; :func:`robokin.io.csv_block.compiled_parse` calls
it (on up to two slices of a body at once: it releases the GIL) and converts the cells it
marks as hard with ``float``.  Written so that ``numba.pycc`` can export it as well as
numba compile it here: its arguments are arrays of explicit dtypes and integer scalars, it
raises nothing (a negative return says what it refused), allocates nothing, and reads its
tables from its arguments (:func:`robokin.io.decimal_powers.power_tables` builds them).

A used cell must be ``[+-]?(digits[.digits*]|.digits)([eE][+-]?digits)?`` (ASCII): a strict
subset of what ``float`` reads, so that refusing a cell is always safe (the caller falls back
to another parser).  Its value is the double nearest the decimal, ties to even, as ``float``
gives it:

- ``w * 10**q`` with ``w <= 2**53`` and ``|q| <= 22`` is one exact product or quotient of
  two exact doubles, which IEEE arithmetic rounds correctly (Clinger's fast path);
- otherwise, with up to 19 significant digits, ``w`` times ``5**q`` as 128 bits (the table,
  truncated) gives the double's 53 bits, its rounding bit and whether anything below it is
  non-zero, unless the product lies within its own error of a rounding boundary (the
  approach of Eisel and Lemire: "Number Parsing at a Gigabyte per Second", Lemire 2021);
  where ``5**q`` fits in 128 bits (``0 <= q <= 55``) the product is exact and always decides;
- a product that does not decide is mostly a binary fraction (``2.5``: exact doubles lie on
  a boundary), which ``w / 5**-q`` as a whole number, times ``2**q``, gives with one rounding;
- a decimal of more than 19 significant digits lies strictly between its first 19 and
  the next 19-digit decimal up: when the two round to one double, so does it;
- a cell none of these decides is recorded as hard, for ``float`` to convert.

Exported ahead of time (:mod:`robokin.kinematics.aot` builds it so, and
``tests/test_csv_compiled.py`` exports it alone from :data:`SIGNATURE`), the kernel wants
its module built with ``use_nrt = False``, as it is compiled here: numba's reference counts
cost as much as the parse itself; and pycc's exports hold the GIL unless its compile flags
have ``release_gil`` set.

The table covers ``10**-342`` to ``10**308``: below, 19 digits are less than half the
smallest subnormal (zero), above, more than the largest double (infinity).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit
from numba.cpython.unsafe.numbers import leading_zeros, trailing_zeros

from robokin.io.decimal_powers import (
    ARGUMENTS,
    EXACT_MAX,
    HARD_FULL,
    LINES,
    LOG2_10,
    Q_MAX,
    Q_MIN,
    RAGGED,
    REFUSED,
)

# parse_lines' one specialisation, as numba.pycc exports it (arrays C-contiguous; a
# read-only buffer or table is accepted for ``u1[::1]`` and ``u8[::1]`` there)
SIGNATURE = "i8(u1[::1], i8, i8, i8, i8, i8, i8[::1], u8[::1], u8[::1], f8[:, ::1], i8[:, ::1])"

_clz: Any = leading_zeros  # LLVM's counts of leading and trailing zeros (numba's intrinsics)
_ctz: Any = trailing_zeros
_POWERS = tuple(float(10**k) for k in range(23))  # exact doubles (5**22 < 2**53)
_TENS = tuple(np.uint64(10**k) for k in range(9))  # a constant of the compiled code
_U0 = np.uint64(0)
_U1 = np.uint64(1)
_M32 = np.uint64(0xFFFFFFFF)
_MAX = np.uint64(0xFFFFFFFFFFFFFFFF)
_B52 = np.uint64(1 << 52)
_B53 = np.uint64(1 << 53)
_SIGN = np.uint64(1 << 63)
_INF = np.uint64(0x7FF0000000000000)


@njit(cache=True, nogil=True, inline="always")
def _mul(a, b):
    """The 128-bit product of two uint64 as (high, low)."""
    a0, a1 = a & _M32, a >> np.uint64(32)
    b0, b1 = b & _M32, b >> np.uint64(32)
    p00, p01, p10, p11 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    mid = (p00 >> np.uint64(32)) + (p01 & _M32) + (p10 & _M32)
    low = (mid << np.uint64(32)) | (p00 & _M32)
    high = p11 + (p01 >> np.uint64(32)) + (p10 >> np.uint64(32)) + (mid >> np.uint64(32))
    return high, low


@njit(cache=True, nogil=True, inline="always")
def _bits(w, q, table_hi, table_lo):
    """The bits of the double nearest ``w * 10**q`` (``w`` not zero, ``q`` in the table), and
    whether they are decided (False: the product lies within its error of a boundary)."""
    lz = np.int64(_clz(w))
    wn = w << np.uint64(lz)
    high, low = _mul(wn, table_hi[q - Q_MIN])
    upper = np.int64(high >> np.uint64(63))
    exponent = ((LOG2_10 * q) >> 16) + 63 + upper - lz  # of the leading bit
    shift = 9 + upper  # below the 53 bits and the rounding bit
    if exponent < -1022:  # subnormal: fewer bits
        shift += -1022 - exponent
    if shift >= 64:  # below half the smallest subnormal
        return _U0, True
    mask = (_U1 << np.uint64(shift)) - _U1
    rest = high & mask  # with ``low``: the bits below the rounding bit
    kept = high >> np.uint64(shift)
    half = kept & _U1
    tie = False
    # the low table's part adds less than 2**64 to (high, low): when neither the rounding
    # bit nor "anything below it" can change by that, it is not needed
    if rest == mask or (half == _U1 and rest == _U0 and low == _U0):
        b1, b0 = _mul(wn, table_lo[q - Q_MIN])
        low += b1
        high += _U1 if low < b1 else _U0
        rest = high & mask
        kept = high >> np.uint64(shift)
        half = kept & _U1
        if 0 <= q <= EXACT_MAX:  # the product is exact, its last 64 bits b0
            tie = half == _U1 and rest == _U0 and low == _U0 and b0 == _U0
        elif rest == mask and low == _MAX:
            return _U0, False  # the value may be at the next boundary up (error < 2 of low)
        elif half == _U1 and rest == _U0 and low == _U0:
            return _U0, False  # a tie, or just above one
    mantissa = kept >> _U1
    if half == _U1 and not (tie and mantissa & _U1 == _U0):
        mantissa += _U1
    if exponent < -1022:  # 2**52 here is the smallest normal's bits
        return mantissa, True
    if mantissa == _B53:
        mantissa = _B52
        exponent += 1
    if exponent > 1023:
        return _INF, True
    return (np.uint64(exponent + 1023) << np.uint64(52)) | (mantissa - _B52), True


@njit(cache=True, nogil=True, inline="always")
def _word(buf, pos):
    """The eight bytes at ``buf[pos]`` as one little-endian uint64 (one load, once LLVM has
    combined the eight; unsigned indices: no wrap-around test)."""
    p = np.uint64(pos)
    word = _U0
    for k in range(8):
        word |= np.uint64(buf[p + np.uint64(k)]) << np.uint64(8 * k)
    return word


@njit(cache=True, nogil=True, inline="always")
def _eight(t):
    """The number written by the eight digit values (0 to 9) in the bytes of ``t``, its
    lowest byte the first digit: pairs, then fours, then all eight, in three products whose
    lanes never carry into each other."""
    t = (t * np.uint64(10) + (t >> np.uint64(8))) & np.uint64(0x00FF00FF00FF00FF)
    t = (t * np.uint64(100) + (t >> np.uint64(16))) & np.uint64(0x0000FFFF0000FFFF)
    return (t * np.uint64(10000) + (t >> np.uint64(32))) & _M32


@njit(cache=True, nogil=True, inline="always")
def _run(buf, pos, end, w):
    """``w`` followed by the digits at ``buf[pos]`` (modulo 2**64), and the position after
    them: eight bytes at a time while eight are left."""
    while pos + 8 <= end:
        t = _word(buf, pos) ^ np.uint64(0x3030303030303030)  # a digit's byte: 0 to 9
        # the top bit of each byte that is not 0 to 9 (the sum cannot carry out of a byte)
        other = ((t & np.uint64(0x7F7F7F7F7F7F7F7F)) + np.uint64(0x7676767676767676)) | t
        other &= np.uint64(0x8080808080808080)
        if other == _U0:
            w = w * np.uint64(100000000) + _eight(t)
            pos += 8
            continue
        k = np.int64(_ctz(other)) >> 3  # digits before the first other byte
        if k > 0:  # those k digits, shifted up to be the last of eight (zeros before)
            w = w * _TENS[k] + _eight(t << np.uint64(64 - 8 * k))
        return w, pos + k
    while pos < end:
        c = np.uint64(buf[pos]) - np.uint64(48)  # wraps below "0"
        if c > np.uint64(9):
            break
        w = w * np.uint64(10) + c
        pos += 1
    return w, pos


@njit(cache=True, nogil=True, inline="always")
def _digits(buf, pos, end):
    """The significand of the number at ``buf[pos]`` (after its sign): ``(w, scale, more,
    count, pos)`` as :func:`_long_digits` gives them, the same in one tight loop per part
    when there are at most 19 digits (leading zeros included): the fraction, most of the
    digits, eight at a time."""
    first = pos
    w = _U0
    while pos < end:  # the whole part, short in a measurement: a byte at a time
        c = np.uint64(buf[pos]) - np.uint64(48)
        if c > np.uint64(9):
            break
        w = w * np.uint64(10) + c
        pos += 1
    count = pos - first
    scale = 0
    if pos < end and buf[pos] == 46:  # "."
        w, stop = _run(buf, pos + 1, end, w)
        scale = pos + 1 - stop
        count -= scale
        pos = stop
    if count > 19:
        return _long_digits(buf, first, end)
    return w, scale, False, count, pos


@njit(cache=True, nogil=True, inline="always")
def _long_digits(buf, pos, end):
    """The significand of the number at ``buf[pos]`` (after its sign): ``(w, scale, more,
    count, pos)``, the first 19 significant digits ``w``, the power of ten they are scaled
    by, whether a later digit is not zero, the number of digits, and the position after
    them."""
    w, taken, scale, count, more = _U0, 0, 0, 0, False
    point = False
    while pos < end:
        c = np.int64(buf[pos]) - 48
        if 0 <= c <= 9:
            if taken < 19:
                w = w * np.uint64(10) + np.uint64(c)
                if w != _U0:
                    taken += 1
                if point:
                    scale -= 1
            else:
                more = more or c != 0
                if not point:
                    scale += 1
            count += 1
        elif c == -2 and not point:  # "."
            point = True
        else:
            break
        pos += 1
    return w, scale, more, count, pos


@njit(cache=True, nogil=True, inline="always")
def _exponent(buf, pos, end):
    """The exponent at ``buf[pos]`` (``e`` or ``E`` there, else none): ``(value, ok, pos)``;
    its value is capped far beyond the table."""
    if pos >= end or (buf[pos] != 101 and buf[pos] != 69):
        return 0, True, pos
    pos += 1
    negative = False
    if pos < end and (buf[pos] == 45 or buf[pos] == 43):
        negative = buf[pos] == 45
        pos += 1
    value, count = np.int64(0), 0
    while pos < end and 48 <= buf[pos] <= 57:
        if value < 100000:
            value = value * 10 + (np.int64(buf[pos]) - 48)
        count += 1
        pos += 1
    return (-value if negative else value), count > 0, pos


@njit(cache=True, nogil=True, inline="always")
def _cell(buf, pos, end, table_hi, table_lo):
    """The number in the cell at ``buf[pos]``: ``(status, is_bits, value, bits, pos)``,
    status 0 (its value: a double, or its bits), 1 (hard) or -1 (refused); ``pos`` after
    it."""
    first = buf[pos] if pos < end else np.uint8(0)
    negative = first == 45  # "-"; with "+", stepped over without a branch
    pos += np.int64((first == 45) | (first == 43))
    w, scale, more, count, pos = _digits(buf, pos, end)
    power, ok, pos = _exponent(buf, pos, end)
    if count == 0 or not ok or (pos < end and buf[pos] != 44 and buf[pos] != 10):
        return -1, False, 0.0, _U0, pos
    sign = _SIGN if negative else _U0
    q = power + scale
    if more:  # strictly between w and w + 1 times 10**q: decided when both round alike
        return _between(w, q, sign, pos, table_hi, table_lo)
    if w == _U0:
        return 0, True, 0.0, sign, pos
    while w > _B53 and w % np.uint64(10) == _U0:  # 2.50000000000000000: 25 and q - 1
        w = w // np.uint64(10)
        q += 1
    if w <= _B53 and -22 <= q <= 22:
        value = np.float64(w)
        value = value * _POWERS[q] if q >= 0 else value / _POWERS[-q]
        return 0, False, -value if negative else value, _U0, pos
    if q < Q_MIN:
        return 0, True, 0.0, sign, pos
    if q > Q_MAX:
        return 0, True, 0.0, sign | _INF, pos
    bits, decided = _bits(w, q, table_hi, table_lo)
    if decided:
        return 0, True, 0.0, sign | bits, pos
    if -27 <= q < 0:  # 5**-q < 2**64: the value may be a binary fraction (2.5e-1)
        whole = _whole(w, -q)
        if whole != _U0:  # rounded once, by the conversion; the power of two is exact
            value = np.float64(whole) / np.float64(_U1 << np.uint64(-q))
            return 0, False, -value if negative else value, _U0, pos
    return 1, False, 0.0, _U0, pos


@njit(cache=True, nogil=True, inline="always")
def _between(w, q, sign, pos, table_hi, table_lo):
    """:func:`_cell`'s answer for a decimal of more than 19 significant digits, whose first
    19 are ``w`` (at least 10**18): the double both ``w * 10**q`` and ``(w + 1) * 10**q``
    round to, when they do (rounding is monotonic), else hard."""
    if q < Q_MIN:
        return 0, True, 0.0, sign, pos
    if q > Q_MAX:
        return 0, True, 0.0, sign | _INF, pos
    below, decided = _bits(w, q, table_hi, table_lo)
    above, decided_too = _bits(w + _U1, q, table_hi, table_lo)
    if decided and decided_too and below == above:
        return 0, True, 0.0, sign | below, pos
    return 1, False, 0.0, _U0, pos


@njit(cache=True, nogil=True, inline="always")
def _whole(w, k):
    """``w / 5**k`` when it is a whole number, else 0 (``5**k < 2**64``)."""
    power = _U1
    for _ in range(k):
        power *= np.uint64(5)
    return w // power if w % power == _U0 else _U0


@njit(cache=True, nogil=True, inline="always")
def _skip(buf, pos, end):
    """The position of the end of the cell at ``buf[pos]`` (a comma, a line end, ``end``)."""
    while pos < end and buf[pos] != 44 and buf[pos] != 10:
        pos += 1
    return pos


@njit(cache=True, nogil=True, inline="always")
def _fitting(buf, start, end, first_row, n_rows, width, column_out, table_hi, table_lo, out,
             hard):  # fmt: skip
    """Whether parse_lines' arguments fit together: the bytes within ``buf``, the rows
    within ``out``, every used column one of its columns, the tables whole."""
    if not (0 <= start <= end <= buf.size and first_row >= 0 and n_rows >= 0):
        return False
    if first_row + n_rows > out.shape[0] or column_out.size != width or hard.shape[1] < 2:
        return False
    if table_hi.size != Q_MAX - Q_MIN + 1 or table_lo.size != table_hi.size:
        return False
    largest = -1
    for j in range(width):
        largest = max(largest, column_out[j])
    return largest < out.shape[1]


# Without numba's reference counting (``_nrt=False``; the kernel allocates nothing): with
# it, every array handed to an inlined helper is counted in and out, calls that cost
# about as much as the parse itself
@njit(cache=True, nogil=True, _nrt=False)  # type: ignore[call-overload]
def parse_lines(buf, start, end, first_row, n_rows, width, column_out, table_hi, table_lo,
                out, hard):  # fmt: skip
    """Reads the ``n_rows`` lines of ``buf[start:end]`` (LF-ended, the last one maybe not),
    ``width`` cells each, into ``out[first_row + i, column_out[j]]`` for line ``i``'s cell
    ``j`` where ``column_out[j] >= 0`` (the other cells are counted, not read).  Returns the
    number of hard cells, whose flat index in ``out`` and first byte are the rows of
    ``hard`` ``(H, 2)`` and whose value is left for ``float``; or :data:`REFUSED`,
    :data:`RAGGED`, :data:`LINES` or :data:`HARD_FULL`; :data:`ARGUMENTS` for arguments
    that do not fit together (nothing is then read or written out of bounds)."""
    if not _fitting(buf, start, end, first_row, n_rows, width, column_out, table_hi,
                    table_lo, out, hard):  # fmt: skip
        return ARGUMENTS
    flat = out.reshape(out.size)
    bits = flat.view(np.uint64)
    columns = out.shape[1]
    pos, n_hard = start, 0
    for i in range(n_rows):
        if pos >= end:
            return LINES
        base = (first_row + i) * columns
        for j in range(width):
            k = column_out[j]
            if k < 0:
                pos = _skip(buf, pos, end)
            else:
                cell = pos
                status, is_bits, value, raw, pos = _cell(buf, pos, end, table_hi, table_lo)
                if status < 0:
                    return REFUSED
                if status > 0:
                    if n_hard == hard.shape[0]:
                        return HARD_FULL
                    hard[n_hard, 0] = base + k
                    hard[n_hard, 1] = cell
                    n_hard += 1
                elif is_bits:
                    bits[base + k] = raw
                else:
                    flat[base + k] = value
            last = j == width - 1
            if pos < end and buf[pos] == (10 if last else 44):
                pos += 1
            elif not (last and pos == end):
                return RAGGED
    return n_hard if pos == end else LINES


# The scan of a whole buffer (:func:`scan_words`), on 8 bytes at a time: a byte of a word
# ``w`` equals ``b`` when the byte of ``t = w ^ (b * _ONES)`` is zero, which the high bit of
# ``~(((t & _LOW7) + _LOW7) | t)`` marks exactly (a byte's sum never carries into the
# next); ``(t - _ONES) & ~t`` has a high bit set somewhere exactly when some byte of ``t``
# is zero (what it marks above the first may be wrong: it tells presence, not a count).
SCANNED = 5  # the counts scan_words gives
_ONES = np.uint64(0x0101010101010101)
_HIGH = np.uint64(0x8080808080808080)
_LOW7 = np.uint64(0x7F7F7F7F7F7F7F7F)
_PAIRS = np.uint64(0x00FF00FF00FF00FF)
_QUADS = np.uint64(0x0001000100010001)
_LF = np.uint64(0x0A0A0A0A0A0A0A0A)
_CR = np.uint64(0x0D0D0D0D0D0D0D0D)
_QUOTE = np.uint64(0x2222222222222222)  # '"', and '#' once the low bits are cleared


@njit(cache=True, nogil=True, _nrt=False)  # type: ignore[call-overload]
def scan_words(words, first, stop, counts):
    """What the bytes of ``words[first:stop]`` hold, into ``counts`` (:data:`SCANNED`): the
    number of LF bytes, then 1 or 0 for whether a byte is above 127 (not ASCII), a NUL, a
    CR, or a ``"`` or ``#``.  Returns 0, or :data:`ARGUMENTS` (nothing read or written) for
    a range outside ``words`` or too few counts."""
    if not (0 <= first <= stop <= words.size and counts.size >= SCANNED):
        return ARGUMENTS
    seen, nul, cr, marks = _U0, _U0, _U0, _U0
    lines = np.int64(0)
    i = first
    while i < stop:
        block = min(stop, i + 255)  # a byte of ``found`` counts at most 255
        found = _U0
        for k in range(i, block):
            w = words[k]
            seen |= w
            nul |= (w - _ONES) & ~w
            t = w ^ _CR
            cr |= (t - _ONES) & ~t
            t = (w & ~_ONES) ^ _QUOTE
            marks |= (t - _ONES) & ~t
            t = w ^ _LF
            found += (~(((t & _LOW7) + _LOW7) | t) & _HIGH) >> np.uint64(7)
        pairs = (found & _PAIRS) + ((found >> np.uint64(8)) & _PAIRS)
        lines += np.int64((pairs * _QUADS) >> np.uint64(48))
        i = block
    counts[0] = lines
    counts[1] = np.int64((seen & _HIGH) != _U0)
    counts[2] = np.int64((nul & _HIGH) != _U0)
    counts[3] = np.int64((cr & _HIGH) != _U0)
    counts[4] = np.int64((marks & _HIGH) != _U0)
    return 0


@njit(cache=True, nogil=True, _nrt=False)  # type: ignore[call-overload]
def take_columns(values, first, stop, index, take_a, scale_a, out_a, take_b, scale_b, out_b,
                 limit, keys):  # fmt: skip
    """Rows ``first`` to ``stop`` of two groups of the columns of ``values`` ``(N, W)``,
    scaled: ``out_a[i, j] = values[i, take_a[j]] * scale_a[j]`` (and ``b`` likewise), and
    of the column ``index`` (when it is not negative) as integers, ``keys[i]``, in one pass
    over the rows that checks them too.  Returns 0, or 1 when the keys do not rise (they
    may still be distinct); 2 for a value outside ``[-limit, limit]`` (or NaN) or an index
    that is not a whole number; :data:`ARGUMENTS` (nothing read or written) for arguments
    that do not fit together."""
    n, width = values.shape
    if not (0 <= first <= stop <= n and index < width and keys.size == (n if index >= 0 else 0)
            and out_a.shape[0] == n and take_a.size == out_a.shape[1] == scale_a.size
            and out_b.shape[0] == n and take_b.size == out_b.shape[1] == scale_b.size):  # fmt: skip
        return ARGUMENTS
    for j in range(take_a.size):
        if not 0 <= take_a[j] < width:
            return ARGUMENTS
    for j in range(take_b.size):
        if not 0 <= take_b[j] < width:
            return ARGUMENTS
    rising = True
    for i in range(first, stop):
        for k in range(width):
            v = values[i, k]
            if not -limit <= v <= limit:
                return 2
        for j in range(take_a.size):
            out_a[i, j] = values[i, take_a[j]] * scale_a[j]
        for j in range(take_b.size):
            out_b[i, j] = values[i, take_b[j]] * scale_b[j]
        if index >= 0:
            v = values[i, index]
            if v != np.floor(v):
                return 2
            keys[i] = np.int64(v)
            if i > first and keys[i] <= keys[i - 1]:
                rising = False
    return 0 if rising else 1
