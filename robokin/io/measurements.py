"""Measurement files: the :class:`Measurements` value, and CSV in and out as instruments
write them.

Columns are found by their header names (:mod:`robokin.io.columns`, docs/commands.md, "Measurement
files"); lines starting with ``#`` are comments.  Values are converted to metres and radians
on reading, and the units they were written in are kept with them.  The happy path is parsed
as one block by a C parser (:mod:`robokin.io.csv_block`); any problem sends the file through
the validating reader, which names the line it is on.
"""

from __future__ import annotations

import contextlib
import csv
import io
import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from robokin.errors import MeasurementError, RobokinError
from robokin.io import csv_block, csv_scan
from robokin.io.columns import RPY as _RPY  # the name the CSV writer below uses
from robokin.io.columns import Layout, layout_of
from robokin.io.csv_block import header_of, numeric_block, polars_ahead, ragged_row
from robokin.io.csv_scan import Buffer, Scan
from robokin.io.files import MiB, atomic_write, map_input, not_utf8, read_input, release
from robokin.model.dh import Table
from robokin.model.spatial import Array, IntArray, matrices_to_rpy, rpy_to_matrices
from robokin.model.units import ANGLE_UNITS, LENGTH_UNITS

if TYPE_CHECKING:
    from robokin.urdf.arm import UrdfArm

log = logging.getLogger(__name__)

UNITS = LENGTH_UNITS  # position units: metres per unit (robokin.model.units, one place)
ANGLES = ANGLE_UNITS  # angle units: radians per unit
CSV_LIMIT = 1024 * MiB  # [bytes] a larger CSV is refused before it is read (10⁶ samples ≈ 120 MiB)
LARGEST = 1e15  # a value beyond this (in any unit) is not a measurement: its square overflows


@dataclass(frozen=True)
class Measurements:
    """Samples: joint values ``q`` ``(N, n)`` [rad, m], measured points ``x`` ``(N, 3K)`` [m]
    (``x1, y1, z1, x2, …`` for K markers) and, optionally, measured orientations
    ``rotations`` ``(N, 3, 3)`` of the (single) marker's frame; ``index`` ``(N,)`` the
    samples' indices (the file's ``index`` column, else 0 … N−1); ``source`` the file;
    ``lines`` ``(N,)`` each sample's line in it (None when not read from a file);
    ``columns`` the file's header name of each joint's column (``q3``, ``arm_3_joint``;
    None when not read from a file) and ``ignored`` the columns the reader did not use;
    ``units`` (``"m"``, ``"mm"``) and ``angles`` (``"rad"``, ``"deg"``) the units the source
    was written in, which label reports and hints (the values are in SI units whatever they
    are)."""

    index: IntArray = field(repr=False)
    q: Array = field(repr=False)
    x: Array = field(repr=False)
    source: str | None = None
    rotations: Array | None = field(default=None, repr=False)
    lines: IntArray | None = field(default=None, repr=False, compare=False)  # each sample's line
    # the file's header name of each joint's column (q3, arm_3_joint), and the columns the
    # reader ignored (None, (): not read from a file)
    columns: tuple[str, ...] | None = field(default=None, repr=False, compare=False)
    ignored: tuple[str, ...] = field(default=(), repr=False, compare=False)
    units: str = field(default="m", compare=False)  # of the source's positions
    angles: str = field(default="rad", compare=False)  # of the source's angles

    @property
    def n_samples(self) -> int:
        return int(self.q.shape[0])

    @property
    def n_markers(self) -> int:
        return int(self.x.shape[1]) // 3

    @property
    def points(self) -> Array:
        """``(N, K, 3)`` measured points [m]."""
        return self.x.reshape(self.n_samples, self.n_markers, 3)

    def take(self, rows: IntArray) -> Measurements:
        """The samples ``rows`` (indices) only."""
        rotations = None if self.rotations is None else self.rotations[rows]
        lines = None if self.lines is None else self.lines[rows]
        return Measurements(self.index[rows], self.q[rows], self.x[rows], self.source,
                            rotations, lines, self.columns, self.ignored, self.units,
                            self.angles)  # fmt: skip

    def pose_ids(self) -> IntArray:
        """``(N,)`` each sample's pose, numbered 0 … P−1 in order of first appearance: rows
        whose joint values are identical (bit for bit) are repeated measurements of one pose,
        so a held-out set or a cross-validation fold takes a pose's rows together."""
        return pose_ids(self.q)

    @property
    def n_poses(self) -> int:
        """How many distinct poses the samples hold (see :meth:`pose_ids`)."""
        return int(pose_ids(self.q).max()) + 1 if self.n_samples else 0


def pose_ids(q: Array) -> IntArray:
    """``(N,)`` the pose of each row of joint values ``q`` ``(N, n)``, numbered 0 … P−1 in
    order of first appearance (see :meth:`Measurements.pose_ids`)."""
    if len(q) == 0:
        return np.zeros(0, dtype=np.intp)
    first_joint = np.sort(q[:, 0])
    if not np.any(first_joint[1:] == first_joint[:-1]):
        # no two rows share q1, so none repeats: each row its own pose, without sorting
        # whole rows
        return np.arange(len(q), dtype=np.intp)
    _, first, inverse = np.unique(q, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # number the poses as the file meets them
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return np.asarray(rank[inverse.reshape(-1)], dtype=np.intp)


def read_csv_bytes(path: str | Path, error_class: type[RobokinError] = MeasurementError) -> bytes:
    """The bytes of a CSV file: a regular file of at most :data:`CSV_LIMIT` bytes, UTF-8 (a
    byte-order mark is dropped), lines ended by LF, CR LF or CR, given back ended by LF;
    raises ``error_class``."""
    file = str(path)
    with contextlib.suppress(OSError, ValueError):  # read_input names any problem
        polars_ahead(os.stat(file).st_size)  # its import beside the read, for a large file
    raw = read_input(path, limit=CSV_LIMIT, error_class=error_class)
    return _plain_text(raw, error_class, file)


def read_csv_buffer(
    path: str | Path, error_class: type[RobokinError] = MeasurementError
) -> tuple[Buffer, Scan | None]:
    """The bytes :func:`read_csv_bytes` gives, and their :class:`~robokin.io.csv_scan.Scan`
    where the compiled scan is built: then a large file is mapped rather than read
    (:func:`~robokin.io.files.map_input`), and one pass of the scan asks of it what
    :func:`read_csv_bytes` and the block's parse ask in several; a file that is not ASCII,
    or has CR line ends, is then copied and rewritten as :func:`read_csv_bytes` does (and
    has no scan).  Refuses what :func:`read_csv_bytes` refuses, alike."""
    kernels = csv_block._compiled_kernels()
    if kernels is None:
        return read_csv_bytes(path, error_class), None
    file = str(path)
    data = map_input(path, limit=CSV_LIMIT, error_class=error_class)
    scanned = csv_scan.scan(data, kernels)
    if scanned.nul:
        raise error_class(NOT_TEXT, file=file)
    if scanned.non_ascii or scanned.cr:
        return _plain_text(csv_scan.as_bytes(data), error_class, file), None
    return data, scanned


NOT_TEXT = "not a text file (it holds binary data)"


def _plain_text(raw: bytes, error_class: type[RobokinError], file: str) -> bytes:
    """``raw`` as :func:`read_csv_bytes` gives it: refused when it holds a NUL or is not
    UTF-8, its byte-order mark dropped, its line ends LF."""
    if b"\0" in raw:
        raise error_class(NOT_TEXT, file=file)
    if not raw.isascii():  # ASCII is UTF-8 already
        try:
            raw = raw.decode("utf-8-sig").encode()
        except UnicodeDecodeError as exc:
            raise not_utf8(raw, exc, error_class, file) from None
    if b"\r" in raw:  # universal newlines: CR LF and a lone CR (old Mac files) end a line
        raw = raw.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    return raw


def read_csv_text(path: str | Path, error_class: type[RobokinError] = MeasurementError) -> str:
    """The text of a CSV file (see :func:`read_csv_bytes`); raises ``error_class``."""
    return read_csv_bytes(path, error_class).decode()


def read_measurements(
    path: str | Path,
    table: Table | UrdfArm,
    *,
    units: str = "m",
    angles: str = "rad",
    allow_duplicate_markers: bool = False,
) -> Measurements:
    """Read and validate a measurements CSV for ``table``; raises :class:`MeasurementError`.

    ``path``: the CSV (columns by header name: ``q1 … qN``, ``x, y, z`` or ``x1 … zK``,
    optionally ``roll, pitch, yaw`` and ``index``; see docs/commands.md); ``table``: the arm the
    joint columns belong to (a :class:`Table` or a URDF chain).  ``units`` (``"m"`` or
    ``"mm"``) is the unit of positions and prismatic joint values, ``angles`` (``"rad"`` or
    ``"deg"``) that of revolute joint values and orientations.  Returns
    :class:`Measurements` in metres and radians, which keep ``units`` and ``angles``.
    Raises :class:`MeasurementError` with the file and line of the first problem, and for two
    marker columns that are the same point (:func:`same_markers`) unless
    ``allow_duplicate_markers``.
    """
    file = str(path)
    if units not in UNITS:
        raise MeasurementError(f"units must be one of {', '.join(UNITS)}, got {units!r}")
    if angles not in ANGLES:
        raise MeasurementError(f"angles must be one of {', '.join(ANGLES)}, got {angles!r}")
    data, scanned = read_csv_buffer(path)
    found = header_of(data)
    if found is None:
        raise MeasurementError("empty file: expected a header and samples", file=file, line=1)
    header_line, body, header_text = found
    header = [h.strip() for h in _cells(header_text, file, header_line)]
    layout = layout_of(header, table, file, header_line)
    block = numeric_block(data, body, header_line + 1, layout.width, layout.used, scanned)
    if block is not None:  # the file is kept only to name a problem in it
        release(data)  # (a 10⁶-row file: 168 MiB)
    measurements = None if block is None else _of_block(block.values, layout, table, file,
                                                        units, angles)  # fmt: skip
    if block is not None and measurements is not None:
        numbers = block.lines
        del data  # the file's bytes (or its mapping, released above), no longer needed
    else:  # the validating reader names the problem
        lines = csv_scan.as_bytes(data).decode().split("\n")
        values = _checked_values(lines, header_line, layout, file)
        numbers = np.array([k for k, line in enumerate(lines[header_line:], start=header_line + 1)
                            if line.strip() and not line.startswith("#")], dtype=int)  # fmt: skip
        measurements = _assemble(values, layout, table, file, units, angles)
    if measurements.n_samples == 0:
        raise MeasurementError(
            "no samples: the file has a header but no rows", file=file, line=header_line
        )
    columns = tuple(layout.names[k] for k in layout.q)
    if not allow_duplicate_markers:
        _refuse_same_markers(measurements, file, header_line)
    return replace(measurements, lines=numbers, columns=columns, ignored=layout.ignored)


# Two marker columns closer than this on average [m] are one point measured twice: markers
# are spheres of 6 mm (motion capture) to 12.7 mm (a tracker's reflector) or more, so two
# centres are never closer than that, while two readings of one marker with noise σ per axis
# are about 2.3 σ apart on average (under 5 mm up to σ ≈ 2 mm).
DUPLICATE_DISTANCE = 5e-3


def _refuse_same_markers(m: Measurements, file: str, line: int) -> None:
    """Raises :class:`MeasurementError` (at the header's ``line``) for two marker columns
    that are the same point (:func:`same_markers`)."""
    same = same_markers(m)
    if same is None:
        return
    j, k, distance = same
    raise MeasurementError(
        f"markers {j} and {k} (x{j}, y{j}, z{j} and x{k}, y{k}, z{k}) are the same point:"
        f" {distance * 1e3:.3g} mm apart on average, closer than two markers can be"
        f" mounted ({DUPLICATE_DISTANCE * 1e3:g} mm); fitted as two they would count one"
        " point twice (allow_duplicate_markers=True fits them anyway)",
        file=file, line=line, arguments=("allow_duplicate_markers",),
    )  # fmt: skip


def same_markers(m: Measurements) -> tuple[int, int, float] | None:
    """The first pair of markers (numbered from 1) whose measured points are on average
    closer than :data:`DUPLICATE_DISTANCE`, with that mean distance [m]; else None."""
    points = m.points
    for j in range(m.n_markers):
        for k in range(j + 1, m.n_markers):
            distance = float(np.linalg.norm(points[:, j] - points[:, k], axis=1).mean())
            if distance < DUPLICATE_DISTANCE:
                return j + 1, k + 1, distance
    return None


def _of_block(values: Array, layout: Layout, table: Table | UrdfArm, file: str, units: str,
              angles: str) -> Measurements | None:  # fmt: skip
    """The measurements of a parsed block, or None when a value is beyond :data:`LARGEST`
    (or not finite) or an index is not a whole number or repeats: by the compiled kernel
    (:func:`~robokin.io.csv_block.take_columns`, one pass) where it is built, else numpy's
    checks (:func:`_valid`) and copies (:func:`_assemble`), which give the same numbers."""
    kernels = csv_block._compiled_kernels()
    if kernels is None or layout.rpy is not None or not values.flags.c_contiguous:
        return (
            _assemble(values, layout, table, file, units, angles)
            if _valid(values, layout)
            else None
        )
    groups = (
        (layout.q, _joint_scales(table, units, angles)),
        (layout.x, np.full(len(layout.x), UNITS[units])),
    )
    taken = csv_block.take_columns(values, layout.index, groups, LARGEST, kernels)
    if taken is None:
        return None
    q, x, index = taken
    index = np.arange(len(values)) if index is None else index
    return Measurements(index, q, x, file, None, units=units, angles=angles)


def _joint_scales(table: Table | UrdfArm, units: str, angles: str) -> Array:
    """Each joint's unit in radians (revolute) or metres."""
    revolute = np.array([j.type == "revolute" for j in table.joints])
    return np.where(revolute, ANGLES[angles], UNITS[units])


def _valid(values: Array, layout: Layout) -> bool:
    used = values if len(layout.used) == layout.width else values[:, layout.used]
    if not (used.max(initial=0.0) <= LARGEST and used.min(initial=0.0) >= -LARGEST):
        return False  # beyond the limit, infinite, or NaN (which max and min pass on)
    if layout.index is None:
        return True
    index = values[:, layout.index]
    if not np.all(index == np.round(index)):
        return False
    rising = len(index) < 2 or bool(np.all(index[1:] > index[:-1]))  # distinct, without a sort
    return rising or len(np.unique(index)) == len(index)


def _cells(line: str, file: str, number: int) -> list[str]:
    """The cells of one CSV line; a malformed line (a cell beyond the csv module's field
    limit, a stray quote) is a located error."""
    try:
        return next(csv.reader([line]))
    except csv.Error as exc:
        raise MeasurementError(f"malformed CSV line: {exc}", file=file, line=number) from None


def _cell(text: str, column: str, file: str, line: int) -> float:
    try:
        value = float(text)
    except ValueError:
        shown = text if text.strip() else "an empty cell"
        raise MeasurementError(
            f"column {column}: {shown!r} is not a number" if text.strip() else
            f"column {column}: {shown}",
            file=file, line=line, value=text,
        ) from None  # fmt: skip
    if not math.isfinite(value):
        raise MeasurementError(
            f"column {column}: {text!r} is not a finite number", file=file, line=line, value=text
        )
    if abs(value) > LARGEST:
        raise MeasurementError(
            f"column {column}: {text!r} is too large (more than {LARGEST:g} in any unit)",
            file=file, line=line, value=text,
        )  # fmt: skip
    return value


def _checked_values(lines: list[str], header_line: int, layout: Layout, file: str) -> Array:
    """The validating reader: every cell checked, every problem named with its line."""
    rows: list[list[float]] = []
    seen: dict[float, int] = {}
    for number, line in enumerate(lines[header_line:], start=header_line + 1):
        if not line.strip() or line.startswith("#"):
            continue
        cells = _cells(line, file, number)
        if len(cells) != layout.width:
            message, at = ragged_row(len(cells), layout.names, number, header_line, not rows)
            raise MeasurementError(message, file=file, line=at)
        used = set(layout.used)
        row = [_cell(c, layout.names[k], file, number) if k in used else 0.0
               for k, c in enumerate(cells)]  # fmt: skip
        if layout.index is not None:
            key = row[layout.index]
            if key != int(key):
                raise MeasurementError(
                    f"index {cells[layout.index]!r} is not a whole number", file=file, line=number
                )
            if key in seen:
                raise MeasurementError(
                    f"index {int(key)} repeats the sample on line {seen[key]}",
                    file=file, line=number,
                )  # fmt: skip
            seen[key] = number
        rows.append(row)
    return np.array(rows, dtype=float).reshape(len(rows), layout.width)


def _assemble(
    values: Array, layout: Layout, table: Table | UrdfArm, file: str, units: str, angles: str
) -> Measurements:
    N = values.shape[0]
    index = values[:, layout.index].astype(int) if layout.index is not None else np.arange(N)
    q = _columns(values, layout.q)  # a C-ordered copy, scaled in place
    q *= _joint_scales(table, units, angles)
    x = _columns(values, layout.x)
    x *= UNITS[units]
    rotations = None
    if layout.rpy is not None:
        rotations = rpy_to_matrices(values[:, layout.rpy] * ANGLES[angles])
    return Measurements(index, q, x, file, rotations, units=units, angles=angles)


def _columns(values: Array, columns: Sequence[int]) -> Array:
    """``values[:, columns]`` as a C-ordered copy: for consecutive columns (the usual layout)
    the copy of a slice, which moves whole runs of each row, where ``np.take`` copies element
    by element."""
    k = list(columns)
    if k and k == list(range(k[0], k[0] + len(k))):
        return values[:, k[0] : k[0] + len(k)].copy()
    return np.take(values, k, axis=1)


def _within(q: Array, lower: Array, upper: Array, rows: int = 1000) -> bool:
    """Whether every row of ``q`` ``(N, n)`` is within ``[lower, upper]``: compared
    ``rows`` rows at a time against the limits repeated, which numpy does several times
    faster than broadcasting ``(n,)`` over every row."""
    whole = len(q) // rows * rows
    block = q[:whole].reshape(-1, rows * q.shape[1])
    return not bool((block < np.tile(lower, rows)).any() or (block > np.tile(upper, rows)).any()
                    or (q[whole:] < lower).any() or (q[whole:] > upper).any())  # fmt: skip


def outside_limits(m: Measurements, table: Table | UrdfArm) -> str | None:
    """A sentence about samples whose joint values are outside ``table``'s limits, or None.

    The first such sample is named by its line in the file (by its index when the samples
    were not read from a file) and its joint by the file's column (``q3``, ``arm_3_joint``).
    """
    lower, upper = table.limits()
    free = np.array([getattr(j, "continuous", False) for j in table.joints])
    lower, upper = np.where(free, -np.inf, lower), np.where(free, np.inf, upper)
    lower, upper = lower - 1e-12, upper + 1e-12
    if _within(m.q, lower, upper):
        return None
    bad = np.flatnonzero(np.any((m.q < lower) | (m.q > upper), axis=1))  # not empty
    first = int(bad[0])
    joint = int(np.flatnonzero((m.q[first] < lower) | (m.q[first] > upper))[0])
    revolute = table.joints[joint].type == "revolute"
    hint = " (in degrees? see --angles)" if revolute else ""
    column = m.columns[joint] if m.columns is not None else f"q{joint + 1}"
    where = f"line {int(m.lines[first])}" if m.lines is not None else f"sample {m.index[first]}"
    unit = "rad" if revolute else "m"
    return (
        f"{len(bad)} of {m.n_samples} samples have joint values outside the limits (first:"
        f" {where}, {column} = {m.q[first, joint]:.6g} {unit}, limits"
        f" [{lower[joint]:.6g}, {upper[joint]:.6g}]){hint}"
    )


def measurements_csv(
    m: Measurements, table: Table | UrdfArm | None = None, *, units: str = "m", angles: str = "rad"
) -> str:
    """The CSV text of measurements, every number at full precision, in ``units`` and
    ``angles`` (joint values convert only when ``table`` says which joints are revolute)."""
    n, K = m.q.shape[1], m.n_markers
    q = m.q.copy()
    if table is not None:
        revolute = np.array([j.type == "revolute" for j in table.joints])
        q /= np.where(revolute, ANGLES[angles], UNITS[units])
    x = m.x / UNITS[units]
    header = ["index", *[f"q{i}" for i in range(1, n + 1)]]
    header += ["x", "y", "z"] if K == 1 else [f"{c}{k}" for k in range(1, K + 1) for c in "xyz"]
    columns = [q, x]
    if m.rotations is not None:
        header += list(_RPY)
        columns.append(matrices_to_rpy(m.rotations) / ANGLES[angles])
    data = np.hstack(columns) if columns else np.empty((m.n_samples, 0))
    if m.n_samples >= POLARS_ROWS:
        text = _polars_csv(m.index, data, header)
        if text is not None:
            return text
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(header)
    for k in range(m.n_samples):
        writer.writerow([int(m.index[k]), *map(repr, data[k].tolist())])
    return out.getvalue()


POLARS_ROWS = 20_000  # from this many rows polars writes the CSV (where it is installed)


def _polars_csv(index: IntArray, data: Array, header: list[str]) -> str | None:
    """The CSV text by polars (some 30 times faster than the csv module for 10⁶ rows), or
    None without polars.  Its numbers are the shortest that read back as the same doubles,
    as ``repr``'s are; only the spelling of some differs (``1e-7`` for ``1e-07``, and
    ``0.00001`` for ``1e-05``), which every CSV reader reads alike (tests/test_measurements.py
    holds both writers to the same bits)."""
    try:
        import polars as pl
    except ImportError:
        return None
    frame = pl.DataFrame(
        {header[0]: index.astype(np.int64), **{h: data[:, k] for k, h in enumerate(header[1:])}}
    )
    return frame.write_csv(line_terminator="\n", include_header=True)


def write_measurements(
    m: Measurements, path: str | Path, table: Table | None = None, **units: str
) -> None:
    """Write measurements atomically (see :func:`measurements_csv`)."""
    atomic_write(path, measurements_csv(m, table, **units))
