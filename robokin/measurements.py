"""Measurement files (CSV in and out) and synthetic measurements.

A file has a header naming its columns: an index column (``index``, or an empty name as
pandas writes it), ``q1 … qN`` and ``x, y, z`` — the measured tool0 position in base_link [m].
Every problem is reported with the line it is on.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robokin.batch import fk_batch
from robokin.dh import Table
from robokin.errors import MeasurementError, TableError
from robokin.io import atomic_write
from robokin.spatial import Array

_INDEX_NAMES = ("index", "")
NDArrayInt = np.ndarray


@dataclass(frozen=True)
class Measurements:
    """Samples of joint values ``q`` ``(N, n)`` [rad, m] and measured positions ``x`` ``(N, 3)``."""

    index: NDArrayInt = field(repr=False)
    q: Array = field(repr=False)
    x: Array = field(repr=False)
    source: str | None = None
    lines: NDArrayInt | None = field(default=None, repr=False, compare=False)

    @property
    def n_samples(self) -> int:
        return int(self.q.shape[0])

    def subset(self, rows: Array) -> Measurements:
        lines = None if self.lines is None else self.lines[rows]
        return Measurements(self.index[rows], self.q[rows], self.x[rows], self.source, lines)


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
    return value


def read_measurements(path: str | Path, table: Table) -> Measurements:
    """Read and validate a measurements CSV for ``table``; raises :class:`MeasurementError`."""
    file = str(path)
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise MeasurementError("no such file", file=file) from None
    except IsADirectoryError:
        raise MeasurementError("is a folder, not a CSV file", file=file) from None
    except OSError as exc:
        raise MeasurementError(f"cannot read: {exc.strerror}", file=file) from None
    if b"\0" in raw:
        raise MeasurementError("not a text file (it holds binary data)", file=file)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise MeasurementError("not a UTF-8 text file", file=file) from None
    if not text.strip():
        raise MeasurementError("empty file: expected a header and samples", file=file, line=1)

    reader = csv.reader(io.StringIO(text))
    header_line, header = 0, None
    for header in reader:
        header_line = reader.line_num
        if header:
            break
    assert header is not None  # text has a non-blank line
    header = [h.strip() for h in header]
    columns = _columns(header, table, file, header_line)

    index, q, x, lines = [], [], [], []
    seen: dict[int, int] = {}
    for cells in reader:
        line = reader.line_num
        if not cells or all(not c.strip() for c in cells):
            continue
        if len(cells) != len(header):
            raise MeasurementError(
                f"ragged row: {len(cells)} cells where the header has {len(header)}",
                file=file, line=line,
            )  # fmt: skip
        values = [_cell(c, header[k], file, line) for k, c in enumerate(cells)]
        if columns["index"] is not None:
            value = values[columns["index"]]
            if value != int(value):
                raise MeasurementError(
                    f"index {cells[columns['index']]!r} is not a whole number",
                    file=file, line=line,
                )  # fmt: skip
            key = int(value)
        else:
            key = len(index)
        if key in seen:
            raise MeasurementError(
                f"index {key} repeats the sample on line {seen[key]}", file=file, line=line
            )
        seen[key] = line
        index.append(key)
        q.append([values[k] for k in columns["q"]])
        x.append([values[k] for k in columns["x"]])
        lines.append(line)
    if not index:
        raise MeasurementError("no samples: the file has a header but no rows", file=file,
                               line=header_line)  # fmt: skip
    return Measurements(
        np.array(index), np.array(q, dtype=float), np.array(x, dtype=float), file, np.array(lines)
    )


def _columns(header: list[str], table: Table, file: str, line: int) -> dict:
    joints = [f"q{i}" for i in range(1, table.n + 1)]
    expected = ["index", *joints, "x", "y", "z"]
    positions = {name: k for k, name in enumerate(header)}
    if len(positions) != len(header):
        repeated = next(h for h in header if header.count(h) > 1)
        raise MeasurementError(f"column {repeated!r} appears twice", file=file, line=line)
    file_joints = sorted(
        (h for h in header if h.startswith("q") and h[1:].isdigit()), key=lambda h: int(h[1:])
    )
    if file_joints and len(file_joints) != table.n:
        raise MeasurementError(
            f"the file has {len(file_joints)} joint columns ({', '.join(file_joints)}) but"
            f" {table.name} has {table.n} joints",
            file=file, line=line,
        )  # fmt: skip
    index_column = None
    for k, name in enumerate(header):
        if k == 0 and name in _INDEX_NAMES:
            index_column = 0
        elif name not in expected or name == "index":
            raise MeasurementError(
                f"unexpected column {name!r} (expected: {', '.join(expected)})",
                file=file, line=line,
            )  # fmt: skip
    for name in [*joints, "x", "y", "z"]:
        if name not in positions:
            raise MeasurementError(
                f"missing column {name!r} (expected: {', '.join(expected)})", file=file, line=line
            )
    return {
        "index": index_column,
        "q": [positions[j] for j in joints],
        "x": [positions[c] for c in ("x", "y", "z")],
    }


def measurements_csv(m: Measurements) -> str:
    """The CSV text of measurements, every number at full precision."""
    n = m.q.shape[1]
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["index", *[f"q{i}" for i in range(1, n + 1)], "x", "y", "z"])
    for k in range(m.n_samples):
        writer.writerow([int(m.index[k]), *map(repr, m.q[k].tolist()), *map(repr, m.x[k].tolist())])
    return out.getvalue()


def write_measurements(m: Measurements, path: str | Path) -> None:
    atomic_write(path, measurements_csv(m))


def simulate(
    table: Table,
    n: int,
    noise: float,
    true_values: Mapping[str, float] | None = None,
    seed: int | None = 0,
    outliers: float = 0.0,
    outlier_size: float = 0.2,
) -> Measurements:
    """Synthetic measurements: q uniform within limits, positions from the table with
    ``true_values`` for its named parameters, isotropic Gaussian noise ``noise`` [m] per axis,
    and a fraction ``outliers`` of samples displaced by a gross error of about
    ``outlier_size`` [m] (uniform 0.5–1.5 × that, in a random direction).
    """
    truth = table.with_parameters(true_values or {})
    rng = np.random.default_rng(seed)
    lower, upper = table.limits()
    for k, (lo, hi) in enumerate(zip(lower, upper, strict=True), start=1):
        if not math.isfinite(float(hi) - float(lo)):
            raise TableError(f"joint {k}: limits too far apart to sample", file=table.source)
    q = rng.uniform(lower, upper, size=(n, table.n))
    x = fk_batch(truth, q)[:, :3, 3] + rng.normal(0.0, noise, size=(n, 3))
    n_out = round(outliers * n)
    if n_out:
        rows = rng.choice(n, size=n_out, replace=False)
        direction = rng.normal(size=(n_out, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        x[rows] += direction * outlier_size * rng.uniform(0.5, 1.5, size=(n_out, 1))
    return Measurements(np.arange(n), q, x)
