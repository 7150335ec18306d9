"""The fast path of the CSV readers: the body of a file parsed as one block of numbers.

The readers (measurements, pose files, IK targets) hand a file's body here first.  The
answer is None as soon as anything is not plain — a quote, a ragged line, a cell that is
not a number, a line longer than the csv module's field limit — and the reader then goes
through its validating path, which names the line of the problem.  When the answer is a
block, it holds exactly what the validating reader would read: every line has the header's
number of cells (the parsers refuse a line of another width; with columns left unread,
the commas are counted), blank lines and ``#`` comments are skipped as the validating
readers skip them, and each parser used here converts a cell to the double
nearest its decimal value, as Python's ``float`` does.  What a reader checks beyond that
(finite values, limits, whole and distinct indices) it checks on the block
(:func:`block_index` for an index column).  The validating readers share :func:`number_cell`,
:func:`index_cell`, :func:`csv_cells` and :func:`ragged_row`, so that a cell is read, and
refused, alike.

Bodies from :data:`POLARS_FROM` bytes go to polars' CSV reader (about 2 ns a byte, its
import 0.1 s once), smaller ones — and all of them where polars is not installed — to
numpy's ``loadtxt`` (about 15 ns a byte), whose import is paid already: a 10⁶-row file of
120 MiB takes polars about 0.25 s and ``loadtxt`` 1.5 s (docs/benchmarks.md, "Reading a
measurements file").  Both convert a decimal to the nearest double, as ``float`` does
(tests/test_measurements.py checks it on hard cases).  The whole-buffer checks here run on
the bytes in C (``find``, numpy's compare and count in chunks), or are answered already by
the one compiled pass of :func:`robokin.io.csv_scan.scan` that a reader hands in.

:func:`compiled_parse` is a third parser, compiled (robokin/io/_numba_csv.py): it reads a
strict subset of the decimals ``float`` reads, to the same double, and counts every line's
cells itself.  It runs first, at every size, where its kernel is compiled ahead of time
(:mod:`robokin.kinematics.aot`; docs/speed.md, "Compiled kernels ahead of time"): about
1.5 ns a byte on each of two threads, and no import.  Without that build polars and
``loadtxt`` parse as above (importing numba to run the kernel would cost more than
polars), as they do a body the compiled parser refuses (``inf``, spaces around a number).
A body may be a file mapped into memory (:func:`robokin.io.files.map_input`), which is
copied into a bytes object only for polars, ``loadtxt`` or the validating readers.
"""

from __future__ import annotations

import contextlib
import csv
import importlib
import io
import math
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from robokin.errors import RobokinError
from robokin.io import csv_scan, decimal_powers
from robokin.io.csv_scan import Buffer, Scan
from robokin.model.spatial import Array, IntArray

POLARS_FROM = 8 * 1024 * 1024  # [bytes] a body from this size is parsed by polars


def _built_kernels() -> object | None:
    """The parser's kernel compiled ahead of time (:mod:`robokin.kinematics.aot`), or None
    without a current build: then polars or loadtxt parse (importing numba to compile or
    load the kernel would cost more than polars' import and parse)."""
    from robokin.kinematics import aot

    built = aot.built()
    return None if built is None else built.get("robokin.io._numba_csv")


# The hook of the compiled parser (:func:`compiled_parse`): a module holding ``parse_lines``
# (robokin/io/_numba_csv.py, or the same compiled ahead of time), or None to parse with
# polars or loadtxt.
_compiled_kernels: Callable[[], object | None] = _built_kernels


@dataclass(frozen=True)
class Block:
    """``values`` ``(N, width)``: the used columns as numbers (zeros in the others);
    ``lines`` ``(N,)``: each row's line in the file."""

    values: Array
    lines: IntArray


def case_hint(missing: str, header: list[str]) -> str:
    """``; column names are lower case (X is not x)`` when ``header`` holds the missing
    column's name in other letters' case, else nothing: an easy slip to make, and a hard one
    to see in ``missing column 'x'``."""
    given = [name for name in header if name.strip().lower() == missing and name != missing]
    return f"; column names are lower case ({given[0]} is not {missing})" if given else ""


def header_of(data: Buffer) -> tuple[int, int, str] | None:
    """The first line of ``data`` that is neither blank nor a ``#`` comment: its number, the
    offset of the line after it, and its text; None when there is none."""
    pos, number = 0, 1
    while True:
        end = data.find(b"\n", pos)
        stop = len(data) if end < 0 else end
        line = data[pos:stop].decode()
        if line.strip() and not line.startswith("#"):
            return number, min(stop + 1, len(data)), line
        if end < 0:
            return None
        pos, number = end + 1, number + 1


def ragged_row(
    cells: int, header: list[str], line: int, header_line: int, first: bool
) -> tuple[str, int]:
    """The message and line of a row of ``cells`` cells under ``header`` that has another
    number: the header is blamed when it ends with an empty name and the first row has one
    cell fewer (a trailing comma on the header line), the row otherwise."""
    width = len(header)
    if first and cells == width - 1 and header and not header[-1]:
        return (
            f"the header ends with a comma: it names {width} columns where the rows have"
            f" {cells} (remove the trailing comma)",
            header_line,
        )
    return f"ragged row: {cells} cells where the header has {width}", line


def number_cell(text: str, column: str, file: str, line: int,
                error_class: type[RobokinError]) -> float:  # fmt: skip
    """The number in a cell of ``column`` (as ``float`` reads it, and finite); else
    ``error_class`` naming the file, the line and the cell."""
    try:
        value = float(text)
    except ValueError:
        shown = repr(text) + " is not a number" if text.strip() else "an empty cell"
        raise error_class(f"column {column}: {shown}", file=file, line=line, value=text) from None
    if not math.isfinite(value):
        raise error_class(
            f"column {column}: {text!r} is not a finite number", file=file, line=line, value=text
        )
    return value


def csv_cells(line: str, file: str, number: int, error_class: type[RobokinError]) -> list[str]:
    """The cells of line ``number`` of a CSV file; a line the csv module refuses (a cell
    beyond its field limit, a line break inside a cell) is ``error_class`` naming the line."""
    try:
        return next(csv.reader([line]), [])
    except csv.Error as exc:
        raise error_class(f"malformed CSV line: {exc}", file=file, line=number) from None


INDEX_LIMIT = 2**53  # an index from here on is not a whole number of its own as a double


def index_cell(text: str, file: str, line: int, error_class: type[RobokinError]) -> int:
    """The whole number in a cell of the ``index`` column, below :data:`INDEX_LIMIT` in
    magnitude; else ``error_class``."""
    value = number_cell(text, "index", file, line, error_class)
    if value != int(value):
        raise error_class(f"index {text!r} is not a whole number", file=file, line=line)
    if abs(value) >= INDEX_LIMIT:
        raise error_class(f"index {text!r} is too large (at most 2**53)", file=file, line=line)
    return int(value)


def block_index(given: Array) -> IntArray | None:
    """A block's index column as integers; None when a value is not a whole number (below
    2⁵³, where doubles stop being whole numbers apart) or repeats, which the validating
    reader then names (a value that is not finite gives None too).  ``given`` is not empty."""
    if not (np.abs(given).max() < 2.0**53 and np.all(given == np.round(given))):
        return None
    keys = given.astype(int)
    return keys if len(np.unique(keys)) == len(keys) else None


def numeric_block(data: Buffer, start: int, first_line: int, width: int, used: list[int],
                  found: Scan | None = None) -> Block | None:  # fmt: skip
    """The rows of ``data[start:]`` (UTF-8, lines ended by LF; its first line is line
    ``first_line`` of the file), ``width`` cells each, the columns ``used`` parsed as
    numbers; None when the body is not plain numbers (see the module's text).  ``found``,
    the :func:`~robokin.io.csv_scan.scan` of ``data``, saves looking for quotes, ``#``
    and line ends again."""
    end = len(data)
    if found is not None and found.size != end:
        found = None  # the scan of other bytes
    while end > start and data[end - 1] == 10:  # trailing blank lines
        end -= 1
    marks = found is None or found.marks
    if marks and data.find(b'"', start, end) >= 0:
        return None  # quoted cells: the csv module's rules
    commented = marks and data.find(b"#", start, end) >= 0
    if not commented:
        split: list[tuple[int, int]] | None = None
        if found is None:
            lines = _count(data, start, end, 10)
        else:  # the line ends before the body and after it are LF bytes too
            before = data[:start].count(b"\n")
            lines = found.lines - before - (len(data) - end)
            split = [(c, k - before) for c, k in zip(found.cuts, found.lines_before, strict=True)]
        rows = np.arange(lines + 1 if end > start else 0)
        block = _parsed(data, start, end, rows, width, used, split)
        if block is not None:
            return Block(block, first_line + rows)
    # comments or blank lines (which a parser refuses): dropped as the validating readers
    # drop them, and the rest parsed again
    parts = data[start:end].split(b"\n")
    keep = [k for k, part in enumerate(parts) if part.strip() and part[0] != 35]
    if not commented and len(keep) == len(parts):
        return None  # nothing to drop: the parse would fail again
    data = b"\n".join(parts[k] for k in keep)
    if data.count(b",") != len(keep) * (width - 1):
        return None  # some line has the wrong number of cells
    rows = np.array(keep, dtype=int)
    block = _parsed(data, 0, len(data), rows, width, used)
    return None if block is None else Block(block, first_line + rows)


def _parsed(data: Buffer, start: int, end: int, rows: IntArray, width: int, used: list[int],
            split: list[tuple[int, int]] | None = None) -> Array | None:  # fmt: skip
    """The ``(N, width)`` values of the ``N = len(rows)`` lines of ``data[start:end]``, or
    None.  The lines' cells are not counted here unless some columns are left unread: each
    parser refuses a line with more cells than ``width`` (polars: an error; ``loadtxt``: a
    line unlike the first, or a first line of another width, is a shape it is checked for)
    and one with fewer (polars: nulls, counted)."""
    if len(rows) == 0:
        return np.empty((0, width))
    if _longer_line(data, start, end, csv.field_size_limit()):
        return None  # the validating reader refuses the cell beyond the limit
    kernels = _compiled_kernels()
    values = None
    if kernels is not None:  # (it counts every line's cells itself)
        values = compiled_parse(data, start, end, len(rows), width, used, kernels, split)
    if (
        values is None
        and len(used) < width
        and (_count(data, start, end, 44) != len(rows) * (width - 1))
    ):
        return None  # a line short of cells the parsers do not read, which none would see
    if values is None:
        parse = _polars if _use_polars(end - start) else _loadtxt
        # (they use the ways of a bytes object: a mapped file is copied)
        values = parse(csv_scan.as_bytes(data), start, end, len(rows), width, used)
    if values is None or len(used) == width:
        return values
    full = np.zeros((len(rows), width))
    full[:, used] = values
    return full


CHUNK = 1 << 22  # [bytes] scanned at a time


def _count(data: Buffer, start: int, end: int, byte: int) -> int:
    """How many times ``byte`` occurs in ``data[start:end]`` (numpy, in chunks: no array
    of the body's size; faster than ``bytes.count``)."""
    chars = np.frombuffer(data, dtype=np.uint8, count=end - start, offset=start)
    scratch = np.empty(min(CHUNK, len(chars)), dtype=bool)
    count = 0
    for k in range(0, len(chars), CHUNK):
        part = chars[k : k + CHUNK]
        count += int(np.count_nonzero(np.equal(part, byte, out=scratch[: len(part)])))
    return count


def _longer_line(data: Buffer, start: int, end: int, limit: int) -> bool:
    """Whether a line of ``data[start:end]`` is longer than ``limit`` [bytes]: jumping
    from line to line by up to ``limit`` bytes at a time."""
    pos = start
    while end - pos > limit:
        newline = data.rfind(b"\n", pos, pos + limit + 1)
        if newline < 0:
            return True
        pos = newline + 1
    return False


def polars_ahead(size: int) -> None:
    """Starts importing polars on a background thread when a file of ``size`` bytes will be
    parsed by it (and it is not imported yet): the import (mostly Python) then runs
    while the file is read and checked, which release the GIL, instead of after; the
    parse's own import finds it done, or waits for it (Python's import lock)."""
    global _polars_loader
    if _compiled_kernels() is not None:
        return  # the compiled parser reads it (polars only where it refuses a cell)
    if size >= POLARS_FROM and "polars" not in sys.modules and _polars_loader is None:
        _polars_loader = threading.Thread(target=_import_polars, name="robokin-polars-import",
                                          daemon=True)  # fmt: skip
        _polars_loader.start()


_polars_loader: threading.Thread | None = None


def _import_polars() -> None:
    # a failure is the parse's to see: it imports polars again
    with contextlib.suppress(Exception):
        import polars  # noqa: F401


def _use_polars(size: int) -> bool:
    if "polars" not in sys.modules and size < POLARS_FROM:
        return False
    try:
        import polars  # noqa: F401
    except (ImportError, OSError):  # not installed, or its library does not load here
        return False
    return True


def _polars(data: bytes, start: int, end: int, n: int, width: int,
            used: list[int]) -> Array | None:  # fmt: skip
    """The used columns of the ``n`` lines of ``data[start:end]`` by polars, or None.  A
    line with more cells than ``width`` is an error to it and one with fewer has nulls, so
    with the commas' count right every line has ``width`` cells."""
    import polars as pl

    skip = data.count(b"\n", 0, start)  # lines before the body: polars skips them raw
    schema = {f"c{k}": pl.Float64 if k in used else pl.String for k in range(width)}
    try:
        frame = pl.read_csv(data, has_header=False, schema=schema, skip_lines=skip, n_rows=n,
                            quote_char=None, comment_prefix=None, truncate_ragged_lines=False,
                            raise_if_empty=False, columns=used)  # fmt: skip
    except pl.exceptions.PolarsError:
        return None
    if frame.height != n or frame.null_count().sum_horizontal().item() != 0:
        return None
    # one C-ordered array in numpy's memory (polars' allocator keeps what it frees), filled
    # by polars from its columns in one call
    values = frame.to_numpy(order="c")
    if values.shape != (n, len(used)) or values.dtype != np.float64:
        return None
    return values


# The information separators, which numpy's loadtxt takes for white space around a number
# (Python's str.isspace) but float() refuses; polars refuses them too
_LOADTXT_SPACE = (b"\x1c", b"\x1d", b"\x1e", b"\x1f")


def _loadtxt(data: bytes, start: int, end: int, n: int, width: int,
             used: list[int]) -> Array | None:  # fmt: skip
    """The used columns of the ``n`` lines of ``data[start:end]`` by numpy's ``loadtxt``,
    or None.  Reading every column, it refuses a line whose number of cells differs from
    the first's; with the commas' count right, every line then has ``width`` cells.  With
    some columns unused, the cells are counted here."""
    if any(data.find(c, start, end) >= 0 for c in _LOADTXT_SPACE):
        return None  # loadtxt strips them around a number as space; float() refuses them
    if len(used) < width and any(line.count(b",") != width - 1
                                 for line in data[start:end].split(b"\n")):  # fmt: skip
        return None
    stream = io.BytesIO(data)  # shares the bytes; read (and decoded) a chunk at a time
    stream.seek(start)
    text = io.TextIOWrapper(stream, encoding="utf-8", newline="\n")
    try:
        # every line to the end (only blank ones follow the body): a blank line among the
        # rows is skipped, and the shape then tells (max_rows would warn of it)
        values = np.loadtxt(text, delimiter=",", comments=None, quotechar=None, ndmin=2,
                            usecols=None if len(used) == width else used)  # fmt: skip
    except ValueError:
        return None
    return values if values.shape == (n, len(used)) else None


SPLIT_FROM = 1 << 20  # [bytes] a body from this size is parsed on two threads
HARD_SHARE = 64  # one cell in this many may be left to float(), else the parse gives up


def compiled_parse(data: Buffer, start: int, end: int, n: int, width: int, used: list[int],
                   kernels: object,
                   split: list[tuple[int, int]] | None = None) -> Array | None:  # fmt: skip
    """The used columns of the ``n`` lines of ``data[start:end]`` by the compiled parser
    ``kernels.parse_lines`` (robokin/io/_numba_csv.py), or None when a cell is not a plain
    decimal (its grammar there) or a line has another number of cells than ``width``.
    Bodies from :data:`SPLIT_FROM` bytes are parsed in slices that two threads take in
    turn (the kernel releases the GIL; :func:`_slices`); the cells the kernel leaves (a
    decimal too close to a midpoint between two doubles for its first 19 digits to decide)
    are converted by ``float`` here, unless there are more than one in :data:`HARD_SHARE`
    of a slice's.  ``split``: positions to cut at (at the first line end from each) and the
    number of line ends between ``start`` and each, known already (:class:`Scan`)."""
    out = np.empty((n, len(used)))
    if n == 0:
        return out
    if len(set(used)) != len(used):
        return None  # a column read twice: the kernel would fill one of its copies
    column_out = np.full(width, -1, dtype=np.int64)
    column_out[used] = np.arange(len(used))
    buf = np.frombuffer(data, dtype=np.uint8)
    high, low = decimal_powers.power_tables()
    slices = _slices(data, start, end, n, split)
    hard = [np.empty((rows * len(used) // HARD_SHARE + 16, 2), dtype=np.int64)
            for *_, rows in slices]  # fmt: skip
    found = [decimal_powers.REFUSED] * len(slices)  # until a slice is parsed

    def run(k: int) -> None:
        first, stop, row, rows = slices[k]
        found[k] = kernels.parse_lines(  # type: ignore[attr-defined]
            buf, first, stop, row, rows, width, column_out, high, low, out, hard[k]
        )

    csv_scan.in_parts(run, len(slices), True)
    if min(found) < 0:
        return None
    flat = out.reshape(-1)
    for cells, count in zip(hard, found, strict=True):
        for index, first in cells[:count].tolist():
            flat[index] = float(data[first : _cell_end(data, first, end)])
    return out


def warm_parser() -> None:
    """The parser's kernels under numba's own compiler (robokin/io/_numba_csv.py) on a tiny
    body, as :func:`compiled_parse` and :func:`robokin.io.csv_scan.scan` call them: what the
    build ahead of time reads their argument types from (:mod:`robokin.kinematics.aot`)."""
    kernels = importlib.import_module("robokin.io._numba_csv")
    body = b"1.5,2,x\n-3e2,4.25,y"
    if csv_scan.scan(body, kernels).lines != 1:
        raise RobokinError("the compiled scan of a CSV body miscounted its lines")
    values = compiled_parse(body, 0, len(body), 2, 3, [0, 1], kernels)
    if values is None:
        raise RobokinError("the compiled CSV parser refused a plain body")
    groups = ([1], np.ones(1)), ([0, 1], np.ones(2))
    values.flags.writeable = False  # (the export then takes a block polars made, read only)
    if take_columns(values, 0, groups, 1e15, kernels) is not None:
        raise RobokinError("take_columns took an index that is not a whole number")


def take_columns(values: Array, index: int | None, groups: tuple[Group, Group], limit: float,
                 kernels: object) -> tuple[Array, Array, IntArray | None] | None:  # fmt: skip
    """``values[:, columns] * scales`` of each of the two ``groups`` (``(columns, scales)``),
    C-ordered, and the column ``index`` (if any) as integers, in one pass of the compiled
    kernel ``kernels.take_columns`` (robokin/io/_numba_csv.py; from :data:`SPLIT_FROM`
    bytes of values, parts of the rows that two threads take in turn), the same numbers as
    numpy's copy, product and ``astype(int)``; None when a value is beyond ``±limit`` or
    NaN, or an index is not a whole number or repeats (the validating readers then name
    it)."""
    n = values.shape[0]
    made = []
    for columns, scales in groups:
        made.append((np.array(columns, dtype=np.int64), np.asarray(scales, dtype=float),
                     np.empty((n, len(columns)))))  # fmt: skip
    keys = np.empty(n if index is not None else 0, dtype=np.int64)
    parts = csv_scan.PARTS if values.nbytes >= SPLIT_FROM and n >= csv_scan.PARTS else 1
    edges = [n * k // parts for k in range(parts + 1)]
    found = [0] * parts

    def run(k: int) -> None:
        found[k] = kernels.take_columns(  # type: ignore[attr-defined]
            values, edges[k], edges[k + 1], -1 if index is None else index, *made[0],
            *made[1], limit, keys,
        )  # fmt: skip

    csv_scan.in_parts(run, parts, parts > 1)
    if min(found) < 0:
        raise RobokinError(f"take_columns refused its arguments ({min(found)})")
    if max(found) == 2:
        return None
    if index is not None:
        rising = max(found) == 0 and all(keys[e] > keys[e - 1] for e in edges[1:-1])
        if not rising and len(np.unique(keys)) != n:
            return None
    return made[0][2], made[1][2], None if index is None else keys


Group = tuple[list[int], Array]  # columns of a block, and the scale of each (take_columns)


def _slices(
    data: Buffer, start: int, end: int, n: int, split: list[tuple[int, int]] | None = None
) -> list[tuple[int, int, int, int]]:
    """``data[start:end]`` (``n`` lines) as runs of whole lines, ``(start, end, first row,
    rows)`` each: one below :data:`SPLIT_FROM` bytes; else cut at the first line end from
    each position of ``split``, whose count of line ends from ``start`` is known (the
    scan's cuts), or without it at the first from the middle, counted here."""
    if end - start < SPLIT_FROM:
        return [(start, end, 0, n)]
    if split is None:
        middle = start + (end - start) // 2
        split = [(middle, _count(data, start, middle, 10))]
    bounds, rows = [start], [0]
    for at, lines in split:
        if not bounds[-1] <= at <= end:
            continue  # a position outside the body, or before the last cut's line end
        cut = data.find(b"\n", at, end)
        if cut < 0 or cut + 1 >= end:
            break
        if lines + 1 >= n:
            return [(start, end, 0, n)]  # the kernel finds the line count wrong
        if cut + 1 > bounds[-1]:
            bounds.append(cut + 1)
            rows.append(lines + 1)
    bounds.append(end)
    rows.append(n)
    return [(bounds[k], bounds[k + 1], rows[k], rows[k + 1] - rows[k])
            for k in range(len(bounds) - 1)]  # fmt: skip


def _cell_end(data: Buffer, first: int, end: int) -> int:
    """The end of the cell starting at ``data[first]``: its comma, its line's end, or ``end``."""
    stops = [k for k in (data.find(b",", first, end), data.find(b"\n", first, end)) if k >= 0]
    return min(stops, default=end)
