"""Converting a DH table between the standard and the modified convention.

Both conventions chain the same screws: with ``Z_i = Rz(theta_i) Tz(d_i)`` (joint i's own
screw) and ``X_i = Tx(a_i) Rx(alpha_i)``, standard DH is ``Z_1 X_1 Z_2 X_2 … Z_N X_N`` and
modified DH is ``X_0 Z_1 X_1 Z_2 … X_{N-1} Z_N``.  So converting shifts each row's ``a`` and
``alpha`` by one joint, and the screw left over at an end goes into the table's ``[tool]``
(standard → modified: ``X_N``) or ``[base]`` (modified → standard: ``X_0``).  The pose of
``tool0`` in ``base_link`` and every joint axis stay where they were; the DH frames do not
(modified frame i is standard frame i-1 followed by ``Z_i``).

Expressions over named parameters are kept as expressions, so the converted table can still
be calibrated.  The one exception: a ``[tool]`` whose rotation has pitch or yaw cannot absorb
``Rx(alpha_N)`` symbolically, so its rpy is then written as numbers (and a note says so).
"""

from __future__ import annotations

import re
from dataclasses import replace

from robokin.errors import ExpressionError, TableError
from robokin.model.dh import Joint, Offset, Table
from robokin.model.expr import Expression
from robokin.model.spatial import matrix_to_rpy, rot_x, rpy_to_matrix
from robokin.model.vocabulary import CONVENTIONS

_SIMPLE = re.compile(r"-?[A-Za-z_][A-Za-z0-9_]*\Z|-?[0-9.]+(?:e[-+]?\d+)?\Z")
_ZERO = Expression.constant(0.0)


def _text(e: Expression) -> str:
    text = e.source.strip()
    return text if _SIMPLE.match(text) else f"({text})"


def _is(e: Expression, value: float) -> bool:
    return e.is_constant and e.evaluate() == value


def _fold(text: str, *parts: Expression) -> Expression:
    """``text`` as an expression, or its value when every part is a number."""
    expression = Expression.parse(text)
    if all(p.is_constant for p in parts):
        return Expression.constant(expression.evaluate())
    return expression


def add(a: Expression, b: Expression) -> Expression:
    if _is(a, 0.0):
        return b
    if _is(b, 0.0):
        return a
    return _fold(f"{_text(a)} + {_text(b)}", a, b)


def mul(a: Expression, b: Expression) -> Expression:
    if _is(a, 0.0) or _is(b, 0.0):
        return _ZERO
    if _is(a, 1.0):
        return b
    if _is(b, 1.0):
        return a
    if _is(a, -1.0):
        return _neg(b)
    if _is(b, -1.0):
        return _neg(a)
    return _fold(f"{_text(a)} * {_text(b)}", a, b)


def call(func: str, a: Expression) -> Expression:
    """``func(a)``; a number's cos or sin within 1e-15 of -1, 0 or 1 is written exactly."""
    result = _fold(f"{func}({a.source})", a)
    if result.is_constant:
        value = result.evaluate()
        if abs(value - round(value)) < 1e-15:
            return Expression.constant(float(round(value)))
    return result


def _standard_to_modified(table: Table, notes: list[str]) -> Table:
    joints = table.joints
    rows = []
    for i, joint in enumerate(joints):
        previous = joints[i - 1] if i > 0 else None
        a = previous.a if previous else _ZERO
        alpha = previous.alpha if previous else _ZERO
        rows.append(replace(joint, a=a, alpha=alpha))
    last = joints[-1]
    tool = _prepend_x(last.a, last.alpha, table.tool, table, notes)
    return replace(table, convention="modified", joints=tuple(rows), tool=tool)


def _modified_to_standard(table: Table) -> Table:
    joints = table.joints
    rows: list[Joint] = []
    for i, joint in enumerate(joints):
        following = joints[i + 1] if i + 1 < len(joints) else None
        a = following.a if following else _ZERO
        alpha = following.alpha if following else _ZERO
        rows.append(replace(joint, a=a, alpha=alpha))
    first = joints[0]
    base = _append_x(table.base, first.a, first.alpha)
    return replace(table, convention="standard", joints=tuple(rows), base=base)


def _prepend_x(a: Expression, alpha: Expression, tool: Offset | None, table: Table,
               notes: list[str]) -> Offset | None:  # fmt: skip
    """``Tx(a) Rx(alpha) · tool`` as an offset (None when it is the identity)."""
    if tool is None:
        if _is(a, 0.0) and _is(alpha, 0.0):
            return None
        return Offset(xyz=(a, _ZERO, _ZERO), rpy=(alpha, _ZERO, _ZERO))
    tx, ty, tz = tool.xyz
    c, s = call("cos", alpha), call("sin", alpha)
    xyz = (
        add(a, tx),
        add(mul(c, ty), mul(_neg(s), tz)),
        add(mul(s, ty), mul(c, tz)),
    )
    roll, pitch, yaw = tool.rpy
    if _is(pitch, 0.0) and _is(yaw, 0.0):
        # Rx(alpha) Rx(roll) = Rx(alpha + roll)
        rpy: tuple[Expression, ...] = (add(alpha, roll), pitch, yaw)
    else:
        params = table.params
        R = rot_x(alpha.evaluate(params)) @ rpy_to_matrix([e.evaluate(params) for e in tool.rpy])
        if not all(e.is_constant for e in (alpha, *tool.rpy)):
            notes.append(
                "the [tool] rotation combines alpha_N with a pitch or yaw: its rpy is written"
                " as numbers at the table's parameter values"
            )
        rpy = tuple(Expression.constant(v) for v in matrix_to_rpy(R))
    return Offset.of(xyz=xyz, rpy=rpy)


def _neg(e: Expression) -> Expression:
    if e.is_constant:
        return Expression.constant(-e.evaluate() + 0.0)
    return Expression.parse(f"-{_text(e)}")


def _append_x(base: Offset | None, a: Expression, alpha: Expression) -> Offset | None:
    """``base · Tx(a) Rx(alpha)`` as an offset (None when it is the identity)."""
    if base is None:
        if _is(a, 0.0) and _is(alpha, 0.0):
            return None
        return Offset(xyz=(a, _ZERO, _ZERO), rpy=(alpha, _ZERO, _ZERO))
    roll, pitch, yaw = base.rpy
    # The base rotation's first column is (cos yaw cos pitch, sin yaw cos pitch, -sin pitch).
    cp = call("cos", pitch)
    column = (mul(call("cos", yaw), cp), mul(call("sin", yaw), cp), _neg(call("sin", pitch)))
    xyz = tuple(add(t, mul(a, k)) for t, k in zip(base.xyz, column, strict=True))
    # Rz(yaw) Ry(pitch) Rx(roll) Rx(alpha) = Rz(yaw) Ry(pitch) Rx(roll + alpha): exact.
    return Offset.of(xyz=xyz, rpy=(add(roll, alpha), pitch, yaw))


def convert(table: Table, to: str) -> tuple[Table, list[str]]:
    """The table in convention ``to`` with the same tool0 pose and joint axes, and notes."""
    notes: list[str] = []
    if table.has_placement:
        raise TableError(
            "a table with placement corrections cannot be converted: the corrections sit"
            " between one convention's entries",
            file=table.source,
        )
    if to not in CONVENTIONS:
        raise TableError(f'to must be "standard" or "modified" (a convention), got {to!r}',
                         value=to, arguments=("to",))  # fmt: skip
    if table.convention == to:
        notes.append(f"{table.name} is already {to} DH: written unchanged")
        return table, notes
    try:
        if to == "modified":
            return _standard_to_modified(table, notes), notes
        return _modified_to_standard(table), notes
    except ExpressionError as exc:  # two expressions combined: too long, for one
        raise TableError(
            f"cannot convert to {to} DH: an expression combined from two of the table's is"
            f" refused ({exc.message})",
            file=table.source,
        ) from None
