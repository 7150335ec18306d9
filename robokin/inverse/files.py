"""The files of ``robokin ik``: targets (CSV in) and joint values (CSV out); the set-up frames
(calibration.json in) are :mod:`robokin.inverse.frames`.  Every problem is reported with the
file and, where there is one, the line.

A targets file has a header naming its columns, in any order: ``x, y, z`` (required),
``roll, pitch, yaw`` (all three or none: a full-pose task), ``index`` (optional; an empty first
name, as pandas writes it, works too) and ``q1 … qN`` (all or none: the start of each row; for
a URDF the joints' names work too).
Other columns are ignored (named once in :attr:`Targets.ignored`); blank lines and lines
starting with ``#`` are skipped.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robokin.errors import TargetError
from robokin.inverse.solve import IKResult
from robokin.io.csv_block import block_index, csv_cells, index_cell, number_cell, ragged_row
from robokin.model.spatial import Array, BoolArray, IntArray, rpy_to_matrix
from robokin.model.units import ANGLE_UNITS, LENGTH_UNITS

POSITION = ("x", "y", "z")
ORIENTATION = ("roll", "pitch", "yaw")
_INDEX_NAMES = ("index", "")
_JOINT = re.compile(r"q([0-9]+)\Z")


@dataclass(frozen=True, eq=False)
class Targets:
    """Targets read from a file: positions ``(N, 3)`` [m], rpy ``(N, 3)`` [rad] or None,
    starts ``(N, n)`` [rad, m] or None, and each row's index and line."""

    index: IntArray = field(repr=False)
    positions: Array = field(repr=False)
    rpy: Array | None = field(repr=False)
    start: Array | None = field(repr=False)
    lines: IntArray = field(repr=False)
    source: str
    ignored: tuple[str, ...] = ()

    def array(self) -> Array:
        """What :func:`robokin.ik.ik` takes: ``(N, 3)`` positions or ``(N, 4, 4)`` poses."""
        if self.rpy is None:
            return self.positions
        T = np.tile(np.eye(4), (len(self.positions), 1, 1))
        T[:, :3, :3] = [rpy_to_matrix(r) for r in self.rpy]
        T[:, :3, 3] = self.positions
        return T


@dataclass(frozen=True)
class _Columns:
    """Where the known columns of a targets file are (0-based); None where absent."""

    x: list[int]  # x, y, z
    rpy: list[int] | None  # roll, pitch, yaw
    q: list[int] | None  # the start: q1 … qN
    index: int | None
    ignored: tuple[str, ...]  # the headers of unknown columns


def _columns(header: list[str], n: int, file: str, line: int,
             names: Sequence[str] = ()) -> _Columns:  # fmt: skip
    """Where each known column is; raises :class:`TargetError` for a header that does not fit.
    ``names`` are the joints' own names (a URDF's), which may head the start columns."""
    for k, name in enumerate(header):
        if header.count(name) > 1 and (name or k > 0):
            raise TargetError(f"column {name!r} appears twice", file=file, line=line)
    where = {name: k for k, name in enumerate(header)}
    missing = [c for c in POSITION if c not in where]
    if missing:
        from robokin.io.csv_block import case_hint

        raise TargetError(
            f"missing column {missing[0]!r} (targets need x, y, z){case_hint(missing[0], header)}",
            file=file, line=line,
        )  # fmt: skip
    rpy = [c for c in ORIENTATION if c in where]
    if rpy and len(rpy) != 3:
        raise TargetError(
            f"orientation columns {', '.join(rpy)} without the rest: give roll, pitch and yaw",
            file=file,
            line=line,
        )
    joints = {int(m.group(1)): k for k, h in enumerate(header) if (m := _JOINT.match(h))}
    wrong = sorted(i for i in joints if not 1 <= i <= n)
    if wrong:
        raise TargetError(
            f"column q{wrong[0]}: the arm has {n} joints (q1 … q{n})", file=file, line=line
        )
    named = {list(names).index(h) + 1: k for k, h in enumerate(header) if h in names}
    if joints and named:
        raise TargetError(
            "start columns both as q1 … qN and as joint names: give one form",
            file=file,
            line=line,
        )
    label = [f"q{i}" for i in range(1, n + 1)] if not named else list(names)
    joints = joints or named
    if joints and len(joints) != n:
        absent = next(i for i in range(1, n + 1) if i not in joints)
        raise TargetError(
            f"start columns without {label[absent - 1]}: give {label[0]} … {label[-1]} or none",
            file=file,
            line=line,
        )
    index = where.get("index", 0 if header[0] == "" else None)
    known = {*POSITION, *ORIENTATION, "index", *(header[k] for k in joints.values())}
    ignored = tuple(h for k, h in enumerate(header) if h not in known and k != index)
    return _Columns(
        x=[where[c] for c in POSITION],
        rpy=[where[c] for c in ORIENTATION] if rpy else None,
        q=[joints[i] for i in range(1, n + 1)] if joints else None,
        index=index,
        ignored=ignored,
    )


def read_targets(
    path: str | Path,
    revolute: BoolArray,
    units: str = "m",
    angles: str = "rad",
    joint_names: Sequence[str] = (),
) -> Targets:
    """Read a targets CSV for an arm whose joints are ``revolute`` (bool per joint); positions
    in ``units`` (``m``, ``mm``), orientations and revolute starts in ``angles`` (``rad``,
    ``deg``); start columns headed ``q1 … qN`` or by ``joint_names`` (a URDF's).  Raises
    :class:`TargetError`."""
    file = str(path)
    from robokin.io.measurements import read_csv_bytes

    data = read_csv_bytes(path, TargetError)
    fast = _fast_targets(data, file, revolute, units, angles, joint_names)
    if fast is not None:
        return fast
    rows = [
        (number, line)
        for number, line in enumerate(data.decode().splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not rows:
        raise TargetError("empty file: expected a header and targets", file=file, line=1)
    parsed = [csv_cells(text, file, k, TargetError) for k, text in rows]  # lines stay
    header_line, header = rows[0][0], [h.strip() for h in parsed[0]]
    columns = _columns(header, len(revolute), file, header_line, joint_names)
    index, lines, values = _rows(rows[1:], parsed[1:], header, header_line, columns, file)

    def block(keys: list[int]) -> Array:
        return np.array([[r[k] for k in keys] for r in values])

    scale = ANGLE_UNITS[angles]
    q, rpy = columns.q, columns.rpy
    return Targets(
        index=np.array(index),
        positions=block(columns.x) * LENGTH_UNITS[units],
        rpy=None if rpy is None else block(rpy) * scale,
        start=None if q is None else block(q) * np.where(revolute, scale, 1.0),
        lines=np.array(lines),
        source=file,
        ignored=columns.ignored,
    )


def _rows(rows: list[tuple[int, str]], parsed: list[list[str]], header: list[str],
          header_line: int, columns: _Columns,
          file: str) -> tuple[list[int], list[int], list[dict[int, float]]]:  # fmt: skip
    """The targets' indices, lines and values (column -> number) of the validating reader,
    from the ``(line, text)`` rows after the header and their cells."""
    index: list[int] = []
    lines: list[int] = []
    values: list[dict[int, float]] = []
    seen: dict[int, int] = {}  # index -> line
    for (line, _), cells in zip(rows, parsed, strict=True):
        if len(cells) != len(header):
            message, at = ragged_row(len(cells), header, line, header_line, not index)
            raise TargetError(message, file=file, line=at)
        used = columns.x + (columns.rpy or []) + (columns.q or [])
        row = {k: number_cell(cells[k], header[k], file, line, TargetError) for k in used}
        key = len(index)
        if columns.index is not None:
            key = index_cell(cells[columns.index], file, line, TargetError)
        if key in seen:
            raise TargetError(
                f"index {key} repeats the target on line {seen[key]}", file=file, line=line
            )
        seen[key] = line
        index.append(key)
        lines.append(line)
        values.append(row)
    if not index:
        raise TargetError(
            "no targets: the file has a header but no rows", file=file, line=header_line
        )
    return index, lines, values


def _fast_targets(data: bytes, file: str, revolute: BoolArray, units: str, angles: str,
                  joint_names: Sequence[str]) -> Targets | None:  # fmt: skip
    """The targets through the fast path (robokin/io/csv_block.py), or None when the file
    needs the validating reader: it has a ``#`` anywhere, characters that end a line for
    ``str.splitlines`` besides LF, or a value that reader refuses."""
    from robokin.io.csv_block import header_of, numeric_block

    if b"#" in data or not data.isascii() or any(c in data for c in b"\x0b\x0c\x1c\x1d\x1e"):
        return None
    found = header_of(data)
    if found is None:
        return None
    header_line, body, header_text = found
    try:
        header = [h.strip() for h in next(csv.reader([header_text]), [])]
    except csv.Error:
        return None  # the validating reader names the line
    try:
        columns = _columns(header, len(revolute), file, header_line, joint_names)
    except TargetError:
        return None  # the validating reader says so, in its own order of checks
    index = columns.index
    used = sorted({*columns.x, *(columns.rpy or []), *(columns.q or []),
                   *([] if index is None else [index])})  # fmt: skip
    block = numeric_block(data, body, header_line + 1, len(header), used)
    if block is None or len(block.lines) == 0 or not np.isfinite(block.values[:, used]).all():
        return None
    keys = np.arange(len(block.lines)) if index is None else block_index(block.values[:, index])
    if keys is None:
        return None
    scale = ANGLE_UNITS[angles]
    start = None if columns.q is None else block.values[:, columns.q]
    rpy = None if columns.rpy is None else block.values[:, columns.rpy]
    return Targets(
        index=keys,
        positions=block.values[:, columns.x] * LENGTH_UNITS[units],
        rpy=None if rpy is None else rpy * scale,
        start=None if start is None else start * np.where(revolute, scale, 1.0),
        lines=block.lines,
        source=file,
        ignored=columns.ignored,
    )


# ---------------------------------------------------------------------------- joint values out


def joints_csv(result: IKResult, index: IntArray, revolute: BoolArray, angles: str = "rad") -> str:
    """``index, q1 … qN, error_pos[, error_rot], converged`` with q in ``angles`` for revolute
    joints (metres for prismatic ones), errors in metres and radians."""
    n = result.q.shape[1]
    q = result.q / np.where(revolute, ANGLE_UNITS[angles], 1.0)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    errors = ["error_pos"] + (["error_rot"] if result.full_pose else [])
    writer.writerow(["index", *(f"q{i}" for i in range(1, n + 1)), *errors, "converged"])
    for k in range(len(q)):
        row = [int(index[k]), *map(repr, q[k].tolist()), repr(float(result.error_pos[k]))]
        if result.error_rot is not None:
            row.append(repr(float(result.error_rot[k])))
        writer.writerow([*row, "true" if result.converged[k] else "false"])
    return out.getvalue()


def solutions_csv(
    index: IntArray,
    Q: Array,
    errors: Array,
    ok: BoolArray,
    revolute: BoolArray,
    angles: str = "rad",
) -> str:
    """``index, solution, q1 … qN, error_pos, converged`` for ``(N, S, n)`` closed-form
    solutions (NaN where a solution does not exist)."""
    n = Q.shape[2]
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(
        ["index", "solution", *(f"q{i}" for i in range(1, n + 1)), "error_pos", "converged"]
    )
    scale = np.where(revolute, ANGLE_UNITS[angles], 1.0)
    for k in range(Q.shape[0]):
        for s in range(Q.shape[1]):
            writer.writerow(
                [
                    int(index[k]),
                    s + 1,
                    *map(repr, (Q[k, s] / scale).tolist()),
                    repr(float(errors[k, s])),
                    "true" if ok[k, s] else "false",
                ]
            )
    return out.getvalue()
