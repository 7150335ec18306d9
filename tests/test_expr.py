"""The safe expression parser: values, precedence, refusals and exact gradients."""

from __future__ import annotations

import math
import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import pytest
from dh_reference import PROPERTY
from hypothesis import assume, given
from hypothesis import strategies as st

from robokin.errors import ExpressionError, TableError
from robokin.model.expr import FUNCTIONS, Expression, Function, Part

PRP = {"l1": 0.3, "l2": 0.4, "l3": 0.2}


@contextmanager
def hang_guard(seconds: int = 5) -> Iterator[None]:
    """Fail instead of hanging (a ten-billion-digit integer would take forever)."""

    def _raise(signum: int, frame: object) -> None:
        raise TimeoutError(f"still computing after {seconds} s")

    previous = signal.signal(signal.SIGALRM, _raise)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def value(text: str, **params: float) -> float:
    return Expression.parse(text).evaluate(params)


def test_the_prp_arm_entries() -> None:
    a, grad_a = Expression.parse("sqrt(l1**2 + l2**2)").evaluate_with_gradient(PRP)
    assert a == pytest.approx(0.5, abs=1e-16)
    assert grad_a == pytest.approx({"l1": 0.3 / 0.5, "l2": 0.4 / 0.5}, abs=1e-15)
    theta, grad_theta = Expression.parse("atan(l1 / l2)").evaluate_with_gradient(PRP)
    assert theta == math.atan(0.75)
    # d/dl1 atan(l1/l2) = l2 / (l1² + l2²), d/dl2 = -l1 / (l1² + l2²)
    assert grad_theta == pytest.approx({"l1": 0.4 / 0.25, "l2": -0.3 / 0.25}, abs=1e-14)
    assert Expression.parse("atan(l1 / l2)").names == {"l1", "l2"}


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("-2**2", -4.0),  # power binds tighter than unary minus
        ("(-2)**2", 4.0),
        ("2**-1", 0.5),  # a unary minus in the exponent
        ("2**3**2", 512.0),  # right-associative
        ("(2**3)**2", 64.0),
        ("-2**-2", -0.25),
        ("2 + 3 * 4", 14.0),
        ("(2 + 3) * 4", 20.0),
        ("8 / 4 / 2", 1.0),  # left-associative
        ("8 - 4 - 2", 2.0),
        ("2 * -3", -6.0),
        ("--2", 2.0),
        ("+2", 2.0),
        ("1e-3 * 1000", 1.0),
        (".5 + 5.", 5.5),
        ("pi", math.pi),
        ("pi / 2", math.pi / 2),
        ("atan2(1, -1)", 3 * math.pi / 4),
        ("sin(pi / 6) + cos(0) + tan(0) + asin(1) + acos(1)", 1.5 + math.pi / 2),
        ("  sqrt ( 16 )  ", 4.0),
    ],
)
def test_values_and_precedence(text: str, expected: float) -> None:
    assert value(text) == pytest.approx(expected, abs=1e-15)


def test_parameters_and_numbers() -> None:
    assert value("l1 * 2 + l2", l1=1.5, l2=0.25) == 3.25
    e = Expression.parse(0.1)
    assert e.evaluate() == 0.1 and e.to_toml() == 0.1 and e.is_constant
    assert Expression.parse(3).evaluate() == 3.0
    assert Expression.parse("l1").to_toml() == "l1"
    assert Expression.parse("2.0").to_toml() == 2.0  # a plain number is written as one
    assert Expression.parse("1e3").to_toml() == "1e3"  # what the user wrote is kept


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("__import__('os')", "unexpected character|unknown function"),
        ("l1.real", "attribute access"),
        ("(1).real", "attribute access"),
        ("foo + 1", "unknown name 'foo'"),
        ("exp(1)", "unknown function 'exp'"),
        ("sqrt", "must be called"),
        ("atan2(1)", "takes 2 argument"),
        ("sin(1, 2)", "takes 1 argument"),
        ("lambda: 1", "unexpected"),
        ("1 if l1 else 2", "unexpected"),
        ("[1, 2]", "unexpected character"),
        ("'a'", "unexpected character"),
        ("1 == 1", "unexpected character"),
        ("l1; l2", "unexpected character"),
        ("2 +", "unexpected end"),
        ("(1 + 2", "expected ')'"),
        ("1 2", "unexpected"),
        ("", "empty"),
        ("   ", "empty"),
        ("(" * 60 + "1" + ")" * 60, "nesting deeper"),
        ("-" * 60 + "1", "nesting deeper"),
        ("1+" * 300 + "1", "longer than"),
    ],
)
def test_refusals(text: str, message: str) -> None:
    with pytest.raises(ExpressionError, match=message.replace("(", r"\(").replace(")", r"\)")):
        Expression.parse(text).evaluate({"l1": 1.0, "l2": 2.0})


@pytest.mark.parametrize("bad", [True, None, [1.0], {"a": 1}, float("nan"), float("inf")])
def test_refusals_of_non_numbers(bad: object) -> None:
    with pytest.raises(ExpressionError):
        Expression.parse(bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("text", ["10 ** 10 ** 10", "9 ** 9 ** 9", "2 ** 1100", "1e308 * 10"])
def test_huge_values_are_refused_at_once(text: str) -> None:
    with hang_guard(), pytest.raises(ExpressionError, match=r"too large|not finite"):
        value(text)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("1 / 0", "division by zero"),
        ("l1 / (l2 - l2)", "division by zero"),
        ("0 ** -1", "division by zero"),
        ("sqrt(-1)", "domain"),
        ("sqrt(-l1)", "domain"),
        ("asin(2)", "domain"),
        ("acos(-1.5)", "domain"),
        ("(-8) ** (1 / 3)", "domain"),
        ("1e400", "not finite"),
    ],
)
def test_arithmetic_errors(text: str, message: str) -> None:
    with pytest.raises(ExpressionError, match=message):
        value(text, l1=1.0, l2=2.0)


@pytest.mark.parametrize(
    ("text", "params", "expected"),
    [
        ("sqrt(l1)", {"l1": 0.0}, 0.0),
        ("sqrt(l1**2 + l2**2)", {"l1": 0.0, "l2": 0.0}, 0.0),
        ("l1 ** 0.5", {"l1": 0.0}, 0.0),
        ("asin(l1)", {"l1": 1.0}, math.pi / 2),
        ("acos(l1)", {"l1": -1.0}, math.pi),
        ("(-l1) ** l2", {"l1": 2.0, "l2": 2.0}, 4.0),
        ("atan2(l1, l2)", {"l1": 0.0, "l2": 0.0}, 0.0),
    ],
)
def test_a_value_is_defined_where_its_derivative_is_not(text, params, expected) -> None:
    expression = Expression.parse(text)
    assert expression.evaluate(params) == pytest.approx(expected, abs=1e-15)
    with pytest.raises(ExpressionError, match="has no derivative at these parameter values"):
        expression.evaluate_with_gradient(params)


def test_expression_errors_are_table_errors_with_the_text() -> None:
    with pytest.raises(TableError) as info:
        value("l1 / 0", l1=1.0)
    assert info.value.line is None  # the table fills in where
    bad = Expression.parse("nope * 2")
    with pytest.raises(ExpressionError) as info:
        bad.evaluate({"l1": 1.0})
    assert info.value.value == "nope * 2"
    assert "parameters: l1" in str(info.value)


# --- gradients: random expressions against a reference written with math ----------------

Term = tuple[str, Callable[[float, float], float]]
_leaves: st.SearchStrategy[Term] = st.one_of(
    st.just(("x", lambda x, y: x)),
    st.just(("y", lambda x, y: y)),
    st.just(("pi", lambda x, y: math.pi)),
    st.floats(0.1, 3.0).map(lambda c: (repr(c), lambda x, y, c=c: c)),
)


def _extend(children: st.SearchStrategy[Term]) -> st.SearchStrategy[Term]:
    def unary(t: Term, kind: str) -> Term:
        s, f = t
        table: dict[str, Term] = {
            "neg": (f"-({s})", lambda x, y: -f(x, y)),
            "sin": (f"sin({s})", lambda x, y: math.sin(f(x, y))),
            "cos": (f"cos({s})", lambda x, y: math.cos(f(x, y))),
            "tan": (f"tan(0.5 * sin({s}))", lambda x, y: math.tan(0.5 * math.sin(f(x, y)))),
            "atan": (f"atan({s})", lambda x, y: math.atan(f(x, y))),
            "asin": (f"asin(sin({s}) / 2)", lambda x, y: math.asin(math.sin(f(x, y)) / 2)),
            "acos": (f"acos(cos({s}) / 3)", lambda x, y: math.acos(math.cos(f(x, y)) / 3)),
            "sqrt": (f"sqrt(1 + ({s})**2)", lambda x, y: math.sqrt(1 + f(x, y) ** 2)),
            "cube": (f"({s})**3", lambda x, y: f(x, y) ** 3),
        }
        return table[kind]

    def binary(a: Term, b: Term, kind: str) -> Term:
        (s, f), (t, g) = a, b
        table: dict[str, Term] = {
            "+": (f"({s}) + ({t})", lambda x, y: f(x, y) + g(x, y)),
            "-": (f"({s}) - ({t})", lambda x, y: f(x, y) - g(x, y)),
            "*": (f"({s}) * ({t})", lambda x, y: f(x, y) * g(x, y)),
            "/": (f"({s}) / (1 + ({t})**2)", lambda x, y: f(x, y) / (1 + g(x, y) ** 2)),
            "atan2": (
                f"atan2({s}, 2 + ({t})**2)",
                lambda x, y: math.atan2(f(x, y), 2 + g(x, y) ** 2),
            ),
            "pow": (
                f"(1 + ({s})**2) ** sin({t})",
                lambda x, y: (1 + f(x, y) ** 2) ** math.sin(g(x, y)),
            ),
        }
        return table[kind]

    unaries = ["neg", "sin", "cos", "tan", "atan", "asin", "acos", "sqrt", "cube"]
    binaries = ["+", "-", "*", "/", "atan2", "pow"]
    return st.one_of(
        st.builds(unary, children, st.sampled_from(unaries)),
        st.builds(binary, children, children, st.sampled_from(binaries)),
    )


expressions = st.recursive(_leaves, _extend, max_leaves=6)
coordinates = st.floats(0.2, 2.0)


@PROPERTY
@given(expressions, coordinates, coordinates)
def test_gradients_are_exact(term: Term, x: float, y: float) -> None:
    text, f = term
    try:
        reference = f(x, y)
    except (OverflowError, ValueError, ZeroDivisionError):
        assume(False)
    assume(abs(reference) < 1e6)
    got, grad = Expression.parse(text).evaluate_with_gradient({"x": x, "y": y})
    assert got == pytest.approx(reference, rel=1e-12, abs=1e-12)
    for name in ("x", "y"):
        h = 1e-6
        plus = {"x": x, "y": y, name: (x if name == "x" else y) + h}
        minus = {"x": x, "y": y, name: (x if name == "x" else y) - h}
        fd = (f(**plus) - f(**minus)) / (2 * h)
        fd_half = (
            f(**{**plus, name: plus[name] - h / 2}) - f(**{**minus, name: minus[name] + h / 2})
        ) / h
        assume(abs(fd - fd_half) < 1e-6 * (1 + abs(fd)))  # the reference itself is smooth here
        assert grad.get(name, 0.0) == pytest.approx(fd, rel=1e-6, abs=1e-6), text


# --- the one table of functions -------------------------------------------------------------

# points inside every function's domain (asin and acos need |u| < 1, sqrt u > 0)
_POINTS = (0.3, 0.7, 0.45)


def _args(name: str) -> list[tuple[float, ...]]:
    arity = FUNCTIONS[name].arity
    return [tuple(_POINTS[(k + j) % len(_POINTS)] for j in range(arity)) for k in range(3)]


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_every_function_is_parsed_evaluated_and_differentiated(name: str) -> None:
    function = FUNCTIONS[name]
    names = [f"u{j}" for j in range(function.arity)]
    expression = Expression.parse(f"{name}({', '.join(names)})")
    assert expression.names == set(names)
    for args in _args(name):
        params = dict(zip(names, args, strict=True))
        got, grad = expression.evaluate_with_gradient(params)
        reference = getattr(math, name, function.value)  # math's function of that name
        assert got == reference(*args)
        for j, parameter in enumerate(names):  # each partial against central differences
            h = 1e-6
            up = [*args[:j], args[j] + h, *args[j + 1 :]]
            down = [*args[:j], args[j] - h, *args[j + 1 :]]
            fd = (function.value(*up) - function.value(*down)) / (2 * h)
            assert grad[parameter] == pytest.approx(fd, rel=1e-7, abs=1e-9)
    with pytest.raises(ExpressionError, match=f"takes {function.arity} argument"):
        Expression.parse(f"{name}({', '.join(['1'] * (function.arity + 1))})")
    with pytest.raises(ExpressionError, match="must be called with parentheses"):
        Expression.parse(f"2 * {name}")


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_every_function_has_its_sympy_counterpart_and_passes_the_command_line(name: str) -> None:
    import sympy as sp

    from robokin.cli.common import negative_expression
    from robokin.symbolic import to_sympy

    for args in _args(name):
        text = f"{name}({', '.join(map(repr, args))})"
        exact = to_sympy(Expression.parse(text))
        assert float(sp.N(exact, 30)) == pytest.approx(FUNCTIONS[name].value(*args), rel=1e-14)
        assert negative_expression().match(f"-{text}")  # a value, not an option
    assert not negative_expression().match(f"-{name}x(1)")


def test_a_function_added_to_the_table_is_known_everywhere(monkeypatch) -> None:
    """One entry is enough for the parser, the gradients, sympy and the command line."""
    import sympy as sp

    from robokin.cli.common import negative_expression
    from robokin.symbolic import to_sympy

    with pytest.raises(ExpressionError, match="unknown function 'exp'"):
        Expression.parse("exp(l1)")
    assert not negative_expression().match("-exp(1)")
    monkeypatch.setitem(FUNCTIONS, "exp", Function(1, math.exp, lambda u: (math.exp(u),)))
    value_, grad = Expression.parse("l2 * exp(l1)").evaluate_with_gradient({"l1": 0.5, "l2": 2})
    assert (value_, grad) == (2 * math.exp(0.5), {"l1": 2 * math.exp(0.5), "l2": math.exp(0.5)})
    assert negative_expression().match("-exp(1)")
    l1 = sp.Symbol("l1", real=True)
    assert to_sympy(Expression.parse("exp(l1)")) == sp.exp(l1)


def test_parts_and_folds_walk_the_expression() -> None:
    expression = Expression.parse("-l1 * atan2(2, l2) ** 2")
    top = expression.part()
    assert top.kind == "*" and [p.part().kind for p in top.operands] == ["neg", "**"]
    call = top.operands[1].part().operands[0].part()
    assert (call.kind, call.name, [p.part().kind for p in call.operands]) == (
        "call", "atan2", ["number", "name"],
    )  # fmt: skip
    assert call.operands[0].part().value == 2.0
    assert all(p.source == expression.source for p in call.operands)  # errors quote the whole

    def show(part: Part, operands: list[str]) -> str:  # back to fully bracketed text
        if part.kind == "number":
            return repr(part.value)
        if part.kind == "name":
            return part.name
        if part.kind == "call":
            return f"{part.name}({', '.join(operands)})"
        if part.kind == "neg":
            return f"(-{operands[0]})"
        return f"({operands[0]} {part.kind} {operands[1]})"

    text = expression.fold(show)
    assert text == "((-l1) * (atan2(2.0, l2) ** 2.0))"
    params = {"l1": 0.7, "l2": -1.3}
    assert Expression.parse(text).evaluate(params) == expression.evaluate(params)


def test_nothing_outside_expr_touches_the_tree() -> None:
    """The tuple tree is private: other modules walk expressions with part() and fold()."""
    import ast
    from pathlib import Path

    package = Path(__file__).resolve().parent.parent / "robokin"
    offenders = []
    for path in sorted(package.rglob("*.py")):
        if path.name == "expr.py" and path.parent == package / "model":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Attribute) and node.attr in ("tree", "_tree"):
                offenders.append(f"{path.name}:{node.lineno} .{node.attr}")
            if isinstance(node, ast.ImportFrom) and node.module == "robokin.model.expr":
                offenders += [f"{path.name}:{node.lineno} {a.name}" for a in node.names
                              if a.name in ("Node", "_Node") or a.name.startswith("_")]  # fmt: skip
    assert not offenders
