"""Symbolic forward kinematics with sympy, in the short notation of robotics textbooks.

``derive(table)`` gives each ``A_i`` and ``T_i^0`` (DH frame i in DH frame 0, without the
``[base]`` and ``[tool]`` transforms, which are kept apart) as simplified sympy matrices.
Joint variables are the real symbols ``q1 … qN``; named parameters stay symbols (``l1``,
``l2`` …) and take the sign of their nominal value (a parameter of 2.0 is assumed positive),
which is what lets ``sqrt(l1**2)`` simplify.  Numbers that are exact (in floating point)
multiples of ``pi/12`` become multiples of ``sympy.pi``, whole numbers become integers.

In the short notation ``c1 = cos(q1)``, ``s23 = sin(q2 + q3)``, ``c234 = cos(q2 + q3 + q4)``
(with 10 joints or more: ``c_10_11``).  :mod:`robokin.symbolic.check` compares a user's
matrix with ``T_N^0``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, cast

import numpy as np
import sympy as sp
from sympy.simplify.fu import TR10i

from robokin.errors import ExpressionError, TableError
from robokin.model.dh import Offset, Table
from robokin.model.expr import FUNCTIONS, Expression, Part

MAX_EXPONENT = 8  # of a power of a symbol (sympy expands sums)
MAX_TERMS = 300  # of an expression once expanded: simplifying takes ~(terms)² work
_SHORT = re.compile(r"([cs])(?:_(\d+(?:_\d+)*)|(\d+))\Z")
_JOINT = re.compile(r"q(\d+)\Z")


def number(value: float) -> sp.Expr:
    """A float as sympy: exact multiples of pi/12 (as floats) and integers stay exact."""
    if value.is_integer():
        return sp.Integer(int(value))
    for den in (1, 2, 3, 4, 6, 12):
        num = round(value * den / math.pi)
        if num != 0 and value in (num * math.pi / den, math.pi * num / den, math.pi / den * num):
            return sp.Rational(num, den) * sp.pi
    return sp.Float(value)


def sympy_function(name: str) -> Callable[..., sp.Expr]:
    """The sympy function of an expression function (:data:`robokin.model.expr.FUNCTIONS`): the
    one of the same name."""
    if name not in FUNCTIONS or not callable(function := getattr(sp, name, None)):
        raise ExpressionError(f"no sympy function for {name!r}", value=name)
    return cast(Callable[..., sp.Expr], function)


_OPERATIONS: dict[str, Callable[..., sp.Expr]] = {
    "neg": lambda a: -a,
    "+": lambda a, b: a + b,
    "-": lambda a, b: a - b,
    "*": lambda a, b: a * b,
    "/": lambda a, b: a / b,
    "**": lambda a, b: a**b,
}


def to_sympy(expression: Expression, symbols: Mapping[str, Any] | None = None) -> sp.Expr:
    """``expression`` as a sympy expression (``pi`` stays exact).

    ``symbols`` maps parameter names to sympy expressions; names it lacks become real sympy
    symbols.
    """
    known = symbols or {}

    def visit(part: Part, operands: list[sp.Expr]) -> sp.Expr:
        if part.kind == "number":
            return number(part.value)
        if part.kind == "name":
            found = known.get(part.name)
            return sp.Symbol(part.name, real=True) if found is None else found
        if part.kind == "call":
            return sympy_function(part.name)(*operands)
        return _OPERATIONS[part.kind](*operands)

    return expression.fold(visit)


def _check_sizes(expression: Expression, scale: float = 1.0) -> None:
    """Refuse what sympy cannot hold or would take forever over: a constant part that is not
    a finite number (``1e999``, ``1/0``, ``10**10**10``) and a large power of a symbol,
    nested powers counting as one (``(x**8)**8`` is ``x**64``); ``scale`` is the power the
    powers around ``expression`` raise it to."""
    if not expression.names:
        expression.evaluate()  # raises ExpressionError
        return
    part = expression.part()
    if part.kind == "**" and not (power := part.operands[1]).names:
        exponent = scale * abs(power.evaluate())
        if exponent > MAX_EXPONENT:
            raise ExpressionError(
                f"exponent {exponent:g} too large in {expression.source!r} (at most"
                f" {MAX_EXPONENT}, powers of powers multiplied)"
            )
        _check_sizes(part.operands[0], max(exponent, 1.0))
        return
    for operand in part.operands:
        _check_sizes(operand, scale)


def _terms(part: Part, counts: list[float]) -> float:
    """An upper bound on the number of terms of ``part`` (whose operands have ``counts``)
    once sympy expands it (a product multiplies them, a power of a sum gives the multinomial
    count); raises :class:`ExpressionError` past :data:`MAX_TERMS`.  Folded over an
    expression, it stops at the smallest part that is too large."""
    if part.kind in ("number", "name", "call"):  # sympy expands inside a function too
        count = 1.0
    elif part.kind == "neg":
        count = counts[0]
    elif part.kind in ("+", "-"):
        count = counts[0] + counts[1]
    elif part.kind in ("*", "/"):
        count = counts[0] * counts[1]
    else:  # "**"
        base, power = counts[0], part.operands[1]
        exponent = None if power.names else power.evaluate()
        if exponent is None or not exponent.is_integer():
            count = 1.0  # sympy leaves (a + b)**q or (a + b)**0.5 as one factor
        else:
            k = int(abs(exponent))
            expanded = float(math.comb(int(base) + k - 1, k)) if base <= MAX_TERMS else math.inf
            count = expanded if exponent > 0 else 1.0
            if expanded > MAX_TERMS:
                count = expanded
    if count > MAX_TERMS:
        raise ExpressionError(  # a part with operands: it has grown from them
            f"{part.operands[0].source!r} expands to more than {MAX_TERMS} terms, too many to"
            " compare (write it factored, e.g. c1*(l2*c2 + l3*c23))"
        )
    return count


def check_expandable(expression: Expression) -> None:
    """Raise :class:`ExpressionError` for what sympy would take forever to expand and
    simplify: a power above :data:`MAX_EXPONENT` of a symbol, more than :data:`MAX_TERMS`
    terms once expanded; and for a constant part that is not a finite number."""
    _check_sizes(expression)
    expression.fold(_terms)


def _suffix(indices: Sequence[int]) -> str:
    if all(i < 10 for i in indices):
        return "".join(str(i) for i in indices)
    return "_" + "_".join(str(i) for i in indices)


def _rot_z(t: sp.Expr) -> sp.Matrix:
    c, s = sp.cos(t), sp.sin(t)
    return sp.Matrix([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def _rot_y(t: sp.Expr) -> sp.Matrix:
    c, s = sp.cos(t), sp.sin(t)
    return sp.Matrix([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]])


def _rot_x(t: sp.Expr) -> sp.Matrix:
    c, s = sp.cos(t), sp.sin(t)
    return sp.Matrix([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]])


def _translate(x: sp.Expr, y: sp.Expr, z: sp.Expr) -> sp.Matrix:
    return sp.Matrix([[1, 0, 0, x], [0, 1, 0, y], [0, 0, 1, z], [0, 0, 0, 1]])


def simplify(expr: sp.Expr) -> sp.Expr:
    """Fold products of sines and cosines into sines and cosines of sums.

    Fu's TR10i does just that (``c2 c3 - s2 s3 -> c23``) and, unlike ``trigsimp``, stays fast
    on the long sums of a 7-joint chain with arbitrary twists.
    """
    folded = sp.factor_terms(TR10i(sp.expand(expr)))
    rationalised = sp.factor_terms(sp.radsimp(folded))  # cos(atan(l1/l2)) -> l2/sqrt(…)
    return min((folded, rationalised), key=sp.count_ops)


def short_names(q: Sequence[sp.Symbol], expr: sp.Expr) -> sp.Expr:
    """``expr`` with cos/sin of sums of the joint variables ``q`` written c1, s23, …"""
    index = {symbol: i for i, symbol in enumerate(q, start=1)}

    def joints(arg: sp.Expr) -> list[int] | None:
        terms = arg.args if arg.is_Add else (arg,)
        found = [index[term] for term in terms if term in index]
        if len(found) != len(terms) or len(set(found)) != len(found):
            return None
        return sorted(found)

    def rename(e: sp.Expr) -> sp.Expr:
        found = joints(e.args[0])
        if found is None:
            return e
        letter = "c" if isinstance(e, sp.cos) else "s"
        return sp.Symbol(letter + _suffix(found), real=True)

    return sp.factor_terms(expr.replace(lambda e: isinstance(e, sp.cos | sp.sin), rename))


class Shortens(Protocol):
    """What formats a matrix: its joint variables' short names (c1, s23)."""

    def short(self, expr: sp.Expr) -> sp.Expr: ...


@dataclass(frozen=True)
class Symbols:
    """The symbols of a table: joint variables ``q1 … qN`` and its named parameters."""

    table: Table
    q: tuple[sp.Symbol, ...]
    parameters: dict[str, sp.Symbol]

    def short(self, expr: sp.Expr) -> sp.Expr:
        """``expr`` with cos/sin of sums of joint variables written c1, s23, …"""
        return short_names(self.q, expr)

    def names(self) -> dict[str, sp.Expr]:
        """What a name in a user's matrix means: parameters and joint variables."""
        return {**self.parameters, **{str(s): s for s in self.q}}

    def resolve(self, name: str) -> sp.Expr | None:
        """A parameter, joint variable or short name (``s23``) as sympy; None if unknown."""
        known = self.names()
        if name in known:
            return known[name]
        match = _SHORT.match(name)
        if match is None:
            return None
        digits = match.group(2).split("_") if match.group(2) else list(match.group(3))
        indices = [int(d) for d in digits]
        if len(set(indices)) != len(indices) or not all(1 <= i <= len(self.q) for i in indices):
            return None
        angle = sum((self.q[i - 1] for i in indices), sp.Integer(0))
        return sp.cos(angle) if match.group(1) == "c" else sp.sin(angle)


@dataclass(frozen=True)
class SymbolicFK(Symbols):
    """The symbolic kinematics of a table; matrices are 4×4 ``sympy.Matrix`` [m, rad]."""

    A: tuple[sp.Matrix, ...]  # A_1 … A_N
    T: tuple[sp.Matrix, ...]  # T_1^0 … T_N^0
    base: sp.Matrix | None  # T_base_frame0, from [base]
    tool: sp.Matrix | None  # T_frameN_tool0, from [tool]


def _offset_matrix(offset: Offset, symbols: Mapping[str, sp.Expr]) -> sp.Matrix:
    x, y, z = (to_sympy(e, symbols) for e in offset.xyz)
    roll, pitch, yaw = (to_sympy(e, symbols) for e in offset.rpy)
    M = _translate(x, y, z) * _rot_z(yaw) * _rot_y(pitch) * _rot_x(roll)
    return M.applyfunc(simplify)


def _parameter_symbols(table: Table) -> dict[str, sp.Symbol]:
    out = {}
    for name, value in table.parameters:
        if _SHORT.match(name) or _JOINT.match(name):
            raise TableError(
                f"parameter name {name!r} clashes with the symbolic notation"
                " (q1 … qN, c1, s23 …); rename it for the symbolic kinematics",
                file=table.source,
                value=name,
            )
        sign = {"positive": True} if value > 0 else {"negative": True} if value < 0 else {}
        out[name] = sp.Symbol(name, real=True, **sign)
    return out


def symbols(table: Table) -> Symbols:
    """The joint variables and parameter symbols of a table (see the module docstring)."""
    q = tuple(sp.Symbol(f"q{i}", real=True) for i in range(1, table.n + 1))
    return Symbols(table=table, q=q, parameters=_parameter_symbols(table))


def _check_table(table: Table) -> None:
    """Refuse, naming the table file, an entry that sympy would take forever over."""
    entries = [(f"joint {i} {key}", getattr(joint, key))
               for i, joint in enumerate(table.joints, start=1)
               for key in ("a", "alpha", "d", "theta")]  # fmt: skip
    for which in ("base", "tool"):
        offset = getattr(table, which)
        if offset is not None:
            entries += [(f"[{which}] xyz", e) for e in offset.xyz]
            entries += [(f"[{which}] rpy", e) for e in offset.rpy]
    for where, expression in entries:
        try:
            check_expandable(expression)
        except ExpressionError as exc:
            raise TableError(
                f"{where}: {exc.message}: too large for the symbolic kinematics",
                file=table.source,
                value=expression.source,
            ) from None


def derive(table: Table, progress: Callable[[int, int], None] | None = None) -> SymbolicFK:
    """Each ``A_i`` and ``T_i^0`` of a table, simplified, parameters as symbols.

    ``progress(i, n)`` is called once ``T_i^0`` is done.  Each matrix is simplified as it is
    made, but with twisted axes the entries still grow about fivefold per joint, so a long
    chain takes minutes (``robokin fk --symbolic`` reports how long it expects).
    """
    if table.has_placement:
        raise TableError(
            "symbolic forward kinematics of placement corrections is not supported: they are"
            " calibration results, not DH entries",
            file=table.source,
        )
    _check_table(table)
    names = symbols(table)
    params, q = names.parameters, names.q
    A, T = [], []
    previous = sp.eye(4)
    for joint, qi in zip(table.joints, q, strict=True):
        a, alpha, d, theta = (
            to_sympy(getattr(joint, k), params) for k in ("a", "alpha", "d", "theta")
        )
        value = -qi if joint.flip else qi  # a flipped joint turns (or slides) the other way
        if joint.type == "revolute":
            theta = value + theta
        else:
            d = value + d
        screw_z = _rot_z(theta) * _translate(0, 0, d)
        screw_x = _translate(a, 0, 0) * _rot_x(alpha)
        Ai = screw_z * screw_x if table.convention == "standard" else screw_x * screw_z
        A.append(Ai.applyfunc(simplify))
        previous = (previous * A[-1]).applyfunc(simplify)
        T.append(previous)
        if progress is not None:
            progress(len(T), table.n)
    return SymbolicFK(
        table=table,
        q=q,
        parameters=params,
        A=tuple(A),
        T=tuple(T),
        base=None if table.base is None else _offset_matrix(table.base, params),
        tool=None if table.tool is None else _offset_matrix(table.tool, params),
    )


def evaluate(matrix: sp.Matrix, fk: SymbolicFK, q: Sequence[float],
             params: Mapping[str, float] | None = None) -> np.ndarray:  # fmt: skip
    """A symbolic matrix at joint values ``q`` and parameter values (default: the table's)."""
    values = {**fk.table.params, **(params or {})}
    subs: dict[sp.Symbol, float] = {s: float(v) for s, v in zip(fk.q, q, strict=True)}
    subs.update({fk.parameters[name]: float(v) for name, v in values.items()})
    return np.array(matrix.xreplace(subs).evalf(), dtype=float)


# ---------------------------------------------------------------------------- formatting


def text(expr: sp.Expr) -> str:
    """An expression as plain text, floats at no more digits than they need."""
    return sp.sstr(expr, full_prec=False)


def _entries(matrix: sp.Matrix, fk: Shortens, latex: bool) -> list[list[str]]:
    out = []
    for r in range(matrix.rows):
        row = []
        for c in range(matrix.cols):
            expr = fk.short(matrix[r, c])
            row.append(sp.latex(expr) if latex else text(expr))
        out.append(row)
    return out


def format_matrix(label: str, matrix: sp.Matrix, fk: Shortens, latex: bool = False) -> str:
    """``label = matrix`` as aligned text or as a LaTeX ``bmatrix``."""
    rows = _entries(matrix, fk, latex)
    if latex:
        body = " \\\\\n  ".join(" & ".join(row) for row in rows)
        return f"{label} = \\begin{{bmatrix}}\n  {body}\n\\end{{bmatrix}}"
    widths = [max(len(row[c]) for row in rows) for c in range(len(rows[0]))]
    lines = ["  [ " + "  ".join(e.ljust(w) for e, w in zip(row, widths, strict=True)) + " ]"
             for row in rows]  # fmt: skip
    return f"{label} =\n" + "\n".join(lines)


def report(fk: SymbolicFK, frames: bool = False, latex: bool = False) -> str:
    """The text of ``robokin fk --symbolic``: every A_i and T_N^0 (or every T_i^0)."""
    table, n = fk.table, fk.table.n

    def label(text: str) -> str:  # "A_1" or "T_3^0"; LaTeX braces its indices
        if not latex:
            return text
        return re.sub(r"_(\w+)\^(\w+)", r"_{\1}^{\2}", re.sub(r"_(\d+)$", r"_{\1}", text))

    comment = "%" if latex else "#"
    note = (
        f"{comment} {table.name} ({table.convention} DH): c1 = cos(q1), s23 = sin(q2 + q3), …;"
        " parameters are symbols"
    )
    parts = [note]
    if frames:
        parts += [format_matrix(label(f"T_{i}^0"), T, fk, latex) for i, T in enumerate(fk.T, 1)]
    else:
        parts += [format_matrix(label(f"A_{i}"), A, fk, latex) for i, A in enumerate(fk.A, 1)]
        parts.append(format_matrix(label(f"T_{n}^0"), fk.T[-1], fk, latex))
    if fk.base is not None:
        parts.append(f"{comment} [base]: frame 0 in base_link")
        parts.append(format_matrix("T_base_frame0", fk.base, fk, latex))
    if fk.tool is not None:
        parts.append(f"{comment} [tool]: tool0 in frame {n}")
        parts.append(format_matrix(f"T_frame{n}_tool0", fk.tool, fk, latex))
    return "\n".join(parts) + "\n"
