"""Pose files: the joint values of a measurement campaign, ``index, q1 … qN``, out and in.

``robokin poses`` writes one; ``robokin simulate --poses`` (and a robot's controller) reads
it.  Revolute joints are in ``angles``, prismatic joints in ``units``; a header names the
columns (found by name in any order, other columns ignored, so a measurements file serves
too); lines starting with ``#`` are comments.
"""

from __future__ import annotations

import csv
import io
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from robokin.errors import MeasurementError
from robokin.io.columns import header_positions, joint_columns, note_followers
from robokin.io.csv_block import (
    block_index,
    csv_cells,
    header_of,
    index_cell,
    number_cell,
    numeric_block,
    ragged_row,
)
from robokin.io.measurements import ANGLES, UNITS, read_csv_bytes
from robokin.model.dh import Table
from robokin.model.spatial import Array

if TYPE_CHECKING:
    from robokin.model.spatial import IntArray
    from robokin.urdf.arm import UrdfArm

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Poses:
    """Joint values ``q`` ``(N, n)`` [rad, m] with their sample numbers ``index``."""

    index: IntArray
    q: Array
    source: str | None = None


def _per_unit(table: Table | UrdfArm, units: str, angles: str) -> Array:
    """Radians or metres per file unit, joint by joint."""
    if units not in UNITS:
        raise MeasurementError(f"units must be one of {', '.join(UNITS)}, got {units!r}")
    if angles not in ANGLES:
        raise MeasurementError(f"angles must be one of {', '.join(ANGLES)}, got {angles!r}")
    return np.array([ANGLES[angles] if j.type == "revolute" else UNITS[units]
                     for j in table.joints])  # fmt: skip


def poses_csv(q: Array, table: Table | UrdfArm, *, units: str = "m", angles: str = "rad") -> str:
    """The CSV text of poses ``(N, n)`` [rad, m], numbered from 0, at full precision."""
    values = np.asarray(q, dtype=float) / _per_unit(table, units, angles)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["index", *[f"q{i}" for i in range(1, table.n + 1)]])
    for k, row in enumerate(values.tolist()):
        writer.writerow([k, *map(repr, row)])
    return out.getvalue()


def read_poses(
    path: str | Path, table: Table | UrdfArm, *, units: str = "m", angles: str = "rad"
) -> Poses:
    """Read a pose file for ``table``; raises :class:`MeasurementError` naming the line."""
    file = str(path)
    per_unit = _per_unit(table, units, angles)
    data = read_csv_bytes(path)
    found = header_of(data)
    if found is None:
        raise MeasurementError("empty file: expected a header and poses", file=file, line=1)
    header_line, body, header_text = found
    header = [h.strip() for h in csv_cells(header_text, file, header_line, MeasurementError)]
    columns = _columns(header, table, file, header_line)
    index_column = columns.pop("index", None)
    joints = [columns[f"q{i}"] for i in range(1, table.n + 1)]
    used = sorted({*joints, *([] if index_column is None else [index_column])})
    block = numeric_block(data, body, header_line + 1, len(header), used)
    fast = None if block is None else _from_block(block.values, joints, index_column)
    if fast is not None:
        return Poses(fast[0], fast[1] * per_unit, file)
    lines = data.decode().split("\n")  # the validating reader names the problem
    rows = [(k, line) for k, line in enumerate(lines, 1) if line.strip() and line[0] != "#"]
    index: list[int] = []
    q: list[list[float]] = []
    seen: dict[int, int] = {}
    for number, line in rows[1:]:
        cells = csv_cells(line, file, number, MeasurementError)
        if len(cells) != len(header):
            message, at = ragged_row(len(cells), header, number, header_line, not q)
            raise MeasurementError(message, file=file, line=at)
        q.append([number_cell(cells[columns[f"q{i}"]], f"q{i}", file, number, MeasurementError)
                  for i in range(1, table.n + 1)])  # fmt: skip
        key = len(index)
        if index_column is not None:
            key = index_cell(cells[index_column], file, number, MeasurementError)
            if key in seen:
                raise MeasurementError(
                    f"index {key} repeats the pose on line {seen[key]}", file=file, line=number
                )
        seen[key] = number
        index.append(key)
    if not q:
        raise MeasurementError(
            "no poses: the file has a header but no rows", file=file, line=header_line
        )
    values = np.array(q, dtype=float) * per_unit
    return Poses(np.array(index, dtype=int), values, file)


def _from_block(
    values: Array, joints: list[int], index: int | None
) -> tuple[IntArray, Array] | None:
    """The index and joint values [file units] of a block, or None when the validating
    reader would refuse it (a value not finite; an index not whole, too large for an
    integer, or repeated) or it is empty."""
    q = values[:, joints]
    if len(q) == 0 or not np.isfinite(q).all():
        return None
    if index is None:
        return np.arange(len(q)), q
    keys = block_index(values[:, index])
    return None if keys is None else (keys, q)


def _columns(header: list[str], table: Table | UrdfArm, file: str, line: int) -> dict[str, int]:
    positions = header_positions(header, file, line)
    joints = joint_columns(header, positions, table, file, line)
    out = {f"q{i}": positions[j] for i, j in enumerate(joints, start=1)}
    if "index" in positions:
        out["index"] = positions["index"]
    elif header[0] == "":
        out["index"] = 0
    ignored = [h or "(unnamed)" for k, h in enumerate(header) if k not in out.values()]
    ignored = note_followers(ignored, table, file)
    if ignored:
        log.info("%s: ignoring column%s %s", file, "s" * (len(ignored) > 1), ", ".join(ignored))
    return out
