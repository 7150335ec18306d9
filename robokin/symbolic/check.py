"""``robokin fk --check``: a user's T_N^0, read safely and compared entry by entry.

The matrix file holds one row per line (4 rows, or 3 with ``0 0 0 1`` implied), entries
separated by commas or by blanks.  Entries are parsed by :mod:`robokin.model.expr`'s parser, never
``eval``-ed: numbers, ``pi``, ``+ - * / **``, parentheses, the functions of
:data:`robokin.model.expr.FUNCTIONS` (``sqrt sin cos tan asin acos atan atan2``), the table's
parameters, ``q1 … qN`` and the short names ``c1``, ``s23`` …  Whether an entry matches is
decided numerically at random points (joint values in [-π, π], parameters within ±50 % of
nominal, keeping their sign) to a relative 1e-9; the difference shown is
simplified by sympy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import sympy as sp

from robokin.errors import ExpressionError, MatrixError
from robokin.io.files import MiB, read_input
from robokin.model.expr import Expression
from robokin.symbolic.derivation import (
    SymbolicFK,
    Symbols,
    check_expandable,
    simplify,
    text,
    to_sympy,
)

_POINTS = 6  # random points at which a checked entry is compared
_RTOL = 1e-9
CHECK_FILE_LIMIT = MiB  # [bytes] the largest --check file read; a 4×4 matrix is a few KiB
Matrix = tuple[list[list[sp.Expr]], list[int]]  # entries by row, and each row's line


@dataclass(frozen=True)
class EntryDifference:
    """One entry of a user's matrix that differs from the derived one (1-based indices)."""

    row: int
    column: int
    line: int
    yours: sp.Expr
    derived: sp.Expr
    difference: sp.Expr  # yours - derived, simplified
    nominal_only: bool  # equal when the parameters take the table's values


@dataclass(frozen=True)
class CheckResult:
    """What ``check`` found: ``differences`` is empty when every entry matches."""

    path: str
    entries: int
    differences: tuple[EntryDifference, ...]

    @property
    def ok(self) -> bool:
        return not self.differences


def _split_entries(text: str, path: str, line: int) -> list[str]:
    """Entries of one row: split at top-level commas if there are any, else at blanks."""
    depth, use_commas = 0, False
    for char in text:
        depth += {"(": 1, ")": -1}.get(char, 0)
        if depth < 0:
            raise MatrixError("unbalanced ')'", file=path, line=line)
        if depth == 0 and char == ",":
            use_commas = True
    if depth:
        raise MatrixError("unbalanced '('", file=path, line=line)
    depth, parts, current = 0, [], ""
    for char in text:
        depth += {"(": 1, ")": -1}.get(char, 0)
        boundary = char == "," if use_commas else char.isspace()
        if depth == 0 and boundary:
            parts.append(current)
            current = ""
        else:
            current += char
    parts.append(current)
    parts = [p.strip() for p in parts]
    if use_commas and any(p == "" for p in parts):
        raise MatrixError("empty entry between commas", file=path, line=line)
    return [p for p in parts if p]


def read_matrix(path: str | Path, fk: Symbols) -> Matrix:
    """A user's 4×4 (or 3×4, bottom row implied) matrix, and the line of each row.

    One row per line; entries separated by commas, or by blanks (then an entry holds no
    blank); ``#`` starts a comment; brackets around a row are allowed.
    """
    path = str(path)
    raw = read_input(path, limit=CHECK_FILE_LIMIT, error_class=MatrixError)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise MatrixError("not a UTF-8 text file", file=path) from None
    rows: list[list[sp.Expr]] = []
    lines: list[int] = []
    last = 0
    for number_, line_text in enumerate(text.splitlines(), start=1):
        content = line_text.split("#", 1)[0].strip().rstrip(",").strip()
        if content.startswith("[") and content.endswith("]"):
            content = content[1:-1].strip()
        if not content:
            continue
        last = number_
        if len(rows) == 4:
            raise MatrixError("more than 4 rows (one matrix row per line)", file=path, line=number_)
        entries = _split_entries(content, path, number_)
        if len(entries) != 4:
            raise MatrixError(
                f"row {len(rows) + 1} has {len(entries)} entries, expected 4"
                " (separate entries by commas, or by blanks with no blank inside an entry)",
                file=path,
                line=number_,
            )
        rows.append([_parse_entry(e, fk, path, number_, len(rows) + 1, c)
                     for c, e in enumerate(entries, 1)])  # fmt: skip
        lines.append(number_)
    if len(rows) == 3:
        rows.append([sp.Integer(0), sp.Integer(0), sp.Integer(0), sp.Integer(1)])
        lines.append(last)
    elif len(rows) != 4:
        raise MatrixError(
            f"expected 4 rows of 4 entries (or 3, with 0 0 0 1 implied), found {len(rows)}",
            file=path,
            line=last or None,
        )
    return rows, lines


def _parse_entry(text: str, fk: Symbols, path: str, line: int, row: int, col: int) -> sp.Expr:
    where = f"row {row}, column {col}"
    if "^" in text:
        raise MatrixError(f"{where}: use ** for powers, not ^", file=path, line=line, value=text)
    try:
        expression = Expression.parse(text)
        check_expandable(expression)
    except ExpressionError as exc:
        raise MatrixError(f"{where}: {exc.message}", file=path, line=line, value=text) from None
    symbols = {}
    for name in sorted(expression.names):
        found = fk.resolve(name)
        if found is None:
            known = ", ".join([*fk.names(), "c1", "s23", "…"])
            raise MatrixError(
                f"{where}: unknown name {name!r} (known: {known})", file=path, line=line, value=name
            )
        symbols[name] = found
    return to_sympy(expression, symbols)


def _values(fk: Symbols, rng: np.random.Generator, nominal: bool) -> dict[sp.Symbol, float]:
    """Random joint values; parameters at nominal, or within ±50 % of it (keeping the sign
    that their symbols assume)."""
    q = rng.uniform(-math.pi, math.pi, len(fk.q))
    subs = {s: float(v) for s, v in zip(fk.q, q, strict=True)}
    for name, value in fk.table.parameters:
        if nominal:
            subs[fk.parameters[name]] = value
        else:
            subs[fk.parameters[name]] = (
                value * rng.uniform(0.5, 1.5) if value else rng.uniform(-1, 1)
            )
    return subs


def _numeric(expr: sp.Expr, subs: Mapping[sp.Symbol, float]) -> complex | None:
    try:
        value = complex(sp.sympify(expr.xreplace(subs)).evalf())  # q1 alone becomes a float
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return value if math.isfinite(value.real) and math.isfinite(value.imag) else None


def _equal(yours: sp.Expr, derived: sp.Expr, fk: SymbolicFK, nominal: bool) -> bool:
    rng = np.random.default_rng(20240607)
    for _ in range(_POINTS):
        subs = _values(fk, rng, nominal)
        a, b = _numeric(yours, subs), _numeric(derived, subs)
        if a is None or b is None:
            return simplify(yours - derived) == 0
        if abs(a - b) > _RTOL * (1.0 + abs(a) + abs(b)):
            return False
    return True


def check(fk: SymbolicFK, path: str | Path,
          matrix: Matrix | None = None) -> CheckResult:  # fmt: skip
    """Compare a user's matrix file (or what :func:`read_matrix` read from it) with
    ``T_N^0``, entry by entry."""
    rows, lines = read_matrix(path, fk) if matrix is None else matrix
    target = fk.T[-1]
    differences = []
    for r in range(4):
        for c in range(4):
            yours, derived = rows[r][c], target[r, c]
            if _equal(yours, derived, fk, nominal=False):
                continue
            differences.append(
                EntryDifference(
                    row=r + 1,
                    column=c + 1,
                    line=lines[r],
                    yours=yours,
                    derived=derived,
                    difference=simplify(yours - derived),
                    nominal_only=bool(fk.parameters) and _equal(yours, derived, fk, nominal=True),
                )
            )
    return CheckResult(path=str(path), entries=16, differences=tuple(differences))


def format_check(result: CheckResult, fk: SymbolicFK) -> str:
    """The report of ``robokin fk --check``."""
    n, name = fk.table.n, fk.table.name
    what = f"T_{n}^0 of {name} ({fk.table.convention} DH)"
    if result.ok:
        out = [f"{result.path}: matches {what}: all {result.entries} entries agree"]
    else:
        count = f"{len(result.differences)} of {result.entries} entries differ"
        out = [f"{result.path}: DIFFERS from {what}: {count}"]
    if fk.base is not None or fk.tool is not None:
        out.append(f"  (T_{n}^0 is DH frame {n} in DH frame 0: [base] and [tool] are not in it)")
    for d in result.differences:
        out.append(f"  row {d.row}, column {d.column} ({result.path}:{d.line}):")
        out.append(f"    yours:    {text(fk.short(d.yours))}")
        out.append(f"    derived:  {text(fk.short(d.derived))}")
        out.append(f"    yours - derived = {text(fk.short(d.difference))}")
        if d.nominal_only:
            values = ", ".join(f"{k} = {v:g}" for k, v in fk.table.parameters)
            out.append(
                f"    (equal only at the table's values {values}: write the parameters as symbols)"
            )
    return "\n".join(out) + "\n"
