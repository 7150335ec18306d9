"""Arithmetic expressions over named parameters, parsed by hand and never ``eval``-ed.

The grammar is Python's for the small subset a DH table needs::

    expr    := term (("+" | "-") term)*
    term    := unary (("*" | "/") unary)*
    unary   := ("-" | "+") unary | power
    power   := atom ("**" unary)?            # right-associative, -2**2 == -4
    atom    := NUMBER | "pi" | NAME | FUNC "(" expr ("," expr)* ")" | "(" expr ")"

with ``FUNC`` one of :data:`FUNCTIONS` (``sqrt sin cos tan asin acos atan atan2``).
Arithmetic is done in floating point, so ``10 ** 10 ** 10`` overflows at once and is
reported, rather than computing a ten-billion-digit integer.  Expressions also give exact
first derivatives with respect to the parameters (forward mode), which the calibration uses.

:data:`FUNCTIONS` is the one list of functions: the parser, the evaluator and its gradients,
the symbolic kinematics (:mod:`robokin.symbolic`, by name) and the command line's rule for
values that start with a minus sign all follow it.  Other modules walk an expression with
:meth:`Expression.part` or :meth:`Expression.fold`, never through its private tree.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

from robokin.errors import ExpressionError

MAX_LENGTH = 500
MAX_DEPTH = 40


@dataclass(frozen=True)
class Function:
    """A function expressions may call: ``value(*args)`` and ``partials(*args)``, the
    derivative with respect to each argument (only called where a gradient is wanted, so a
    value such as ``sqrt(0)`` is fine where its derivative is not)."""

    arity: int
    value: Callable[..., float]
    partials: Callable[..., tuple[float, ...]]


def _atan2_partials(y: float, x: float) -> tuple[float, float]:
    r2 = y * y + x * x
    return x / r2, -y / r2


# The one table of functions; a new entry is parsed, evaluated with its gradient, converted to
# sympy (the function of the same name) and recognised by the command line (tests/test_expr.py
# checks each of these for every entry).
FUNCTIONS: dict[str, Function] = {
    "sqrt": Function(1, math.sqrt, lambda u: (0.5 / math.sqrt(u),)),
    "sin": Function(1, math.sin, lambda u: (math.cos(u),)),
    "cos": Function(1, math.cos, lambda u: (-math.sin(u),)),
    "tan": Function(1, math.tan, lambda u: (1.0 / math.cos(u) ** 2,)),
    "asin": Function(1, math.asin, lambda u: (1.0 / math.sqrt(1.0 - u * u),)),
    "acos": Function(1, math.acos, lambda u: (-1.0 / math.sqrt(1.0 - u * u),)),
    "atan": Function(1, math.atan, lambda u: (1.0 / (1.0 + u * u),)),
    "atan2": Function(2, math.atan2, _atan2_partials),
}
CONSTANTS: dict[str, float] = {"pi": math.pi}
RESERVED = frozenset(FUNCTIONS) | frozenset(CONSTANTS)

_TOKEN = re.compile(
    r"\s*(?:(?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)"
    r"|(?P<name>[A-Za-z_][A-Za-z0-9_]*)"
    r"|(?P<op>\*\*|[-+*/(),]))"
)

# A parsed expression is a tree of tuples, private to this module (see Expression.part):
#   ("num", value) | ("name", name) | ("neg", node) | (op, left, right) | ("call", func, args)
_Node = tuple[Any, ...]
_T = TypeVar("_T")


def _tokenize(text: str) -> list[tuple[str, str, int]]:
    tokens: list[tuple[str, str, int]] = []
    pos = 0
    while pos < len(text):
        if text[pos:].strip() == "":
            break
        match = _TOKEN.match(text, pos)
        if match is None or match.end() == pos:
            bad_at = pos + len(text[pos:]) - len(text[pos:].lstrip())
            char = text[bad_at]
            if char == ".":
                raise ExpressionError(
                    f"attribute access is not allowed in expression {text!r}", value=text
                )
            raise ExpressionError(
                f"unexpected character {char!r} in expression {text!r}"
                " (allowed: numbers, parameter names, pi, + - * / **, parentheses, "
                + ", ".join(FUNCTIONS)
                + ")",
                value=text,
            )
        kind = match.lastgroup
        assert kind is not None  # one group always matches
        tokens.append((kind, match.group(kind), match.start(kind)))
        pos = match.end()
    tokens.append(("end", "", len(text)))
    return tokens


class _Parser:
    def __init__(self, text: str) -> None:
        self.text = text
        self.tokens = _tokenize(text)
        self.pos = 0
        self.depth = 0

    def peek(self) -> tuple[str, str, int]:
        return self.tokens[self.pos]

    def take(self) -> tuple[str, str, int]:
        token = self.tokens[self.pos]
        self.pos += 1
        return token

    def fail(self, what: str) -> ExpressionError:
        return ExpressionError(f"{what} in expression {self.text!r}", value=self.text)

    def expect(self, op: str) -> None:
        kind, value, _ = self.take()
        if kind != "op" or value != op:
            shown = "end of expression" if kind == "end" else repr(value)
            raise self.fail(f"expected {op!r} but found {shown}")

    def parse(self) -> _Node:
        node = self.expr()
        kind, value, _ = self.peek()
        if kind != "end":
            raise self.fail(f"unexpected {value!r}")
        return node

    def nest(self) -> None:
        self.depth += 1
        if self.depth > MAX_DEPTH:
            raise self.fail(f"nesting deeper than {MAX_DEPTH} levels")

    def expr(self) -> _Node:
        node = self.term()
        while self.peek()[0] == "op" and self.peek()[1] in "+-":
            op = self.take()[1]
            node = (op, node, self.term())
        return node

    def term(self) -> _Node:
        node = self.unary()
        while self.peek()[0] == "op" and self.peek()[1] in ("*", "/"):
            op = self.take()[1]
            node = (op, node, self.unary())
        return node

    def unary(self) -> _Node:
        kind, value, _ = self.peek()
        if kind == "op" and value in "+-":
            self.take()
            self.nest()
            operand = self.unary()
            self.depth -= 1
            return ("neg", operand) if value == "-" else operand
        return self.power()

    def power(self) -> _Node:
        base = self.atom()
        if self.peek() == ("op", "**", self.peek()[2]):
            self.take()
            self.nest()
            exponent = self.unary()
            self.depth -= 1
            return ("**", base, exponent)
        return base

    def atom(self) -> _Node:
        kind, value, _ = self.take()
        if kind == "num":
            return ("num", float(value))
        if kind == "name":
            if self.peek()[:2] == ("op", "("):
                if value not in FUNCTIONS:
                    raise self.fail(f"unknown function {value!r} (allowed: {', '.join(FUNCTIONS)})")
                self.take()
                self.nest()
                args = [self.expr()]
                while self.peek()[:2] == ("op", ","):
                    self.take()
                    args.append(self.expr())
                self.expect(")")
                self.depth -= 1
                arity = FUNCTIONS[value].arity
                if len(args) != arity:
                    raise self.fail(f"{value}() takes {arity} argument(s), got {len(args)}")
                return ("call", value, tuple(args))
            if value in FUNCTIONS:
                raise self.fail(f"function {value!r} must be called with parentheses")
            if value in CONSTANTS:
                return ("num", CONSTANTS[value])
            return ("name", value)
        if kind == "op" and value == "(":
            self.nest()
            node = self.expr()
            self.expect(")")
            self.depth -= 1
            return node
        if kind == "end":
            raise self.fail("unexpected end")
        raise self.fail(f"unexpected {value!r}")


def _names(node: _Node) -> set[str]:
    tag = node[0]
    if tag == "name":
        return {node[1]}
    if tag == "num":
        return set()
    if tag == "neg":
        return _names(node[1])
    if tag == "call":
        return set().union(*(_names(arg) for arg in node[2]))
    return _names(node[1]) | _names(node[2])


# Value and gradient (a dict parameter -> derivative) of each node, in forward mode.
Dual = tuple[float, dict[str, float]]


def _scale(grad: dict[str, float], factor: float) -> dict[str, float]:
    return {name: factor * g for name, g in grad.items()}


def _combine(a: dict[str, float], fa: float, b: dict[str, float], fb: float) -> dict[str, float]:
    out = {name: fa * g for name, g in a.items()}
    for name, g in b.items():
        out[name] = out.get(name, 0.0) + fb * g
    return out


def _call(func: str, args: list[Dual]) -> Dual:
    function = FUNCTIONS[func]
    values = [u for u, _ in args]
    value = function.value(*values)
    if not any(du for _, du in args):  # no gradient wanted, or constant arguments
        return value, {}
    partials = function.partials(*values)
    if len(args) == 1:
        return value, _scale(args[0][1], partials[0])
    grad: dict[str, float] = {}
    for (_, du), partial in zip(args, partials, strict=True):
        grad = _combine(grad, 1.0, du, partial)
    return value, grad


def _eval(node: _Node, params: Mapping[str, float], gradient: bool = True) -> Dual:
    # Without ``gradient`` every gradient is empty, so no derivative is ever computed: a value
    # such as sqrt(0) or asin(1) is fine even where its derivative is not.
    tag = node[0]
    if tag == "num":
        return node[1], {}
    if tag == "name":
        return float(params[node[1]]), ({node[1]: 1.0} if gradient else {})
    if tag == "neg":
        value, grad = _eval(node[1], params, gradient)
        return -value, _scale(grad, -1.0)
    if tag == "call":
        return _call(node[1], [_eval(arg, params, gradient) for arg in node[2]])
    (a, da), (b, db) = _eval(node[1], params, gradient), _eval(node[2], params, gradient)
    if tag == "+":
        return a + b, _combine(da, 1.0, db, 1.0)
    if tag == "-":
        return a - b, _combine(da, 1.0, db, -1.0)
    if tag == "*":
        return a * b, _combine(da, b, db, a)
    if tag == "/":
        return a / b, _combine(da, 1.0 / b, db, -a / (b * b))
    # "**"
    value = a**b
    if isinstance(value, complex):
        raise ValueError("negative number raised to a fractional power")
    if not db:
        grad = _scale(da, b * a ** (b - 1.0)) if da else {}
    else:
        grad = _combine(da, b * a ** (b - 1.0), db, value * math.log(a))
    return value, grad


@dataclass(frozen=True)
class Part:
    """The top of an expression, as :meth:`Expression.part` gives it.

    ``kind`` is ``"number"`` (``value``), ``"name"`` (``name``), ``"neg"`` (one operand), one
    of ``+ - * / **`` (two operands) or ``"call"`` (``name`` is the function, one operand
    per argument).  The operands are expressions that keep the whole expression's ``source``,
    so that an error in one quotes the text it is part of.
    """

    kind: str
    operands: tuple[Expression, ...] = ()
    value: float = math.nan
    name: str = ""


@dataclass(frozen=True)
class Expression:
    """A parsed expression; ``source`` is the text it came from (or the number's ``repr``)."""

    source: str
    _tree: _Node = field(repr=False, compare=False)

    @classmethod
    def parse(cls, text: str | float | int) -> Expression:
        """Parse a number or an expression string; raises :class:`ExpressionError`."""
        if isinstance(text, bool):
            raise ExpressionError(f"expected a number or an expression, got {text!r}")
        if isinstance(text, int | float):
            try:
                value = float(text)
            except OverflowError:  # a TOML integer of hundreds of digits
                raise ExpressionError(
                    f"value too large: an integer of {len(str(abs(text)))} digits", value=text
                ) from None
            if not math.isfinite(value):
                raise ExpressionError(f"value must be finite, got {value!r}", value=text)
            return cls(repr(value), ("num", value))
        if not isinstance(text, str):
            raise ExpressionError(f"expected a number or an expression string, got {text!r}")
        if len(text) > MAX_LENGTH:
            raise ExpressionError(f"expression longer than {MAX_LENGTH} characters")
        if text.strip() == "":
            raise ExpressionError("empty expression", value=text)
        return cls(text, _Parser(text).parse())

    @classmethod
    def constant(cls, value: float) -> Expression:
        return cls.parse(float(value))

    @property
    def is_constant(self) -> bool:
        return not self.names

    @property
    def names(self) -> frozenset[str]:
        """The parameter names the expression uses."""
        return frozenset(_names(self._tree))

    def part(self) -> Part:
        """The expression's top operation and its operands (see :class:`Part`)."""
        node = self._tree
        tag = node[0]
        if tag == "num":
            return Part("number", value=node[1])
        if tag == "name":
            return Part("name", name=node[1])
        if tag == "call":
            return Part("call", tuple(Expression(self.source, a) for a in node[2]), name=node[1])
        return Part(tag, tuple(Expression(self.source, child) for child in node[1:]))

    def fold(self, visit: Callable[[Part, list[_T]], _T]) -> _T:
        """``visit(part, folded operands)`` over the whole expression, operands first: e.g.
        the conversion to sympy (:func:`robokin.symbolic.to_sympy`)."""
        part = self.part()
        return visit(part, [operand.fold(visit) for operand in part.operands])

    def to_toml(self) -> str | float:
        """A number where the expression is a plain number, else its text."""
        if self._tree[0] == "num" and self.source == repr(self._tree[1]):
            return self._tree[1]
        return self.source

    def evaluate(self, params: Mapping[str, float] | None = None) -> float:
        """The value; raises :class:`ExpressionError`."""
        return self._evaluate(params or {}, gradient=False)[0]

    def evaluate_with_gradient(self, params: Mapping[str, float]) -> Dual:
        """Value and exact derivatives with respect to each parameter it uses.

        Where the value is defined but a derivative is not (``sqrt(l1)`` at ``l1 = 0``), the
        error says so.
        """
        try:
            value, grad = self._evaluate(params, gradient=True)
        except ExpressionError:
            self._evaluate(params, gradient=False)  # the value's own error, if it has one
            raise ExpressionError(
                f"{self.source!r} has no derivative at these parameter values", value=self.source
            ) from None
        if not all(math.isfinite(g) for g in grad.values()):
            raise ExpressionError(
                f"{self.source!r} has no finite derivative at these parameter values",
                value=self.source,
            )
        return value, grad

    def _evaluate(self, params: Mapping[str, float], gradient: bool) -> Dual:
        missing = sorted(self.names - set(params))
        if missing:
            raise ExpressionError(
                f"unknown name {missing[0]!r} in expression {self.source!r}"
                f" (parameters: {', '.join(sorted(params)) or 'none'})",
                value=self.source,
            )
        try:
            value, grad = _eval(self._tree, params, gradient)
        except ZeroDivisionError:
            raise ExpressionError(f"division by zero in {self.source!r}") from None
        except OverflowError:
            raise ExpressionError(f"value too large in {self.source!r}") from None
        except ValueError as exc:
            raise ExpressionError(f"math domain error in {self.source!r}: {exc}") from None
        if not math.isfinite(value):
            raise ExpressionError(f"{self.source!r} is not finite ({value!r})")
        return value, grad
