"""The package's layering and size rules (docs/layout.md, "Layout"), read from the source with
``ast``.

Every ``import`` counts, also those inside functions (the lazy ones): a leaf module that
imports something above it, even lazily, has stopped being a leaf.  Only the cycle rule
leaves out the imports under ``if TYPE_CHECKING:`` (see :func:`test_no_import_cycles`).

A rule that has offenders today names each of them in an allowance (``KNOWN_…``), with the
work that removes it; the test asserts that the offenders are exactly the allowance, so a new
offender fails and so does a fixed one that is still listed.  The allowances empty as the
slices of issue 22 land.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "robokin"
SOURCES = sorted(PACKAGE.rglob("*.py"))

# Leaf modules and what of robokin each may import.
LEAVES = {
    "robokin.errors": set(),
    "robokin.model.spatial": {"robokin.errors"},
    "robokin.model.expr": {"robokin.errors"},
    "robokin.model.vocabulary": set(),  # the command line reads its choices from it at start-up
    "robokin.model.units": set(),
}
# Third-party packages that only one sub-package of robokin may import.
OWNERS = {"sympy": "robokin.symbolic", "meshcat": "robokin.viz", "umsgpack": "robokin.viz"}

TOP_LIMIT = 16  # entries at the top of robokin/ (files and folders)
MODULE_LIMIT = 500  # lines of a module
FUNCTION_LIMIT = 60  # lines of a function's body

# The allowances: offender -> why it stays.  Empty: every rule holds (a new offender fails;
# an entry here must say why the rule does not fit, and goes when it is fixed).
KNOWN_TOP_OVER = 0  # entries above TOP_LIMIT
KNOWN_CYCLES: dict[str, str] = {}
KNOWN_PRIVATE_OF_CALIBRATION: dict[str, str] = {}  # from robokin.inverse and robokin.plan
KNOWN_PRIVATE_OF_SIBLINGS: dict[str, str] = {}
KNOWN_KINEMATICS_ON_CALIBRATION: dict[str, str] = {}
KNOWN_LONG_MODULES: dict[str, str] = {}
KNOWN_LONG_FUNCTIONS: dict[str, str] = {}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _relative(path: Path) -> str:
    return path.relative_to(PACKAGE.parent).as_posix()


def _imports(path: Path) -> set[str]:
    """The absolute names ``path`` imports (``from a.b import c`` gives ``a.b`` and ``a.b.c``)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = _absolute(node, path)
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names)
    return names


def _absolute(node: ast.ImportFrom, path: Path) -> str:
    """The module a ``from … import`` reads from, a relative one resolved against ``path``."""
    base = node.module or ""
    if not node.level:
        return base
    name = _module_name(path)
    package = (name if path.name == "__init__.py" else name.rpartition(".")[0]).split(".")
    anchor = package[: len(package) - node.level + 1]
    return ".".join([*anchor, *([base] if base else [])])


MODULES = {_module_name(p): _imports(p) for p in SOURCES}


def _robokin(names: set[str]) -> set[str]:
    """The robokin modules among ``names`` (a name that is an attribute is cut to its module)."""
    found = set()
    for name in names:
        name = _owner(name)
        if name.startswith("robokin"):
            found.add(name)
    return found


def _owner(name: str) -> str:
    """The module ``name`` is, or is an attribute of ('' when it is not robokin's)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


@dataclass(frozen=True)
class Use:
    """One robokin module or name that a module reaches: ``target`` (a module) and, for a name
    imported from it or an attribute read off it, ``name``."""

    module: str
    target: str
    name: str | None
    lazy: bool  # inside a function
    typing: bool  # under ``if TYPE_CHECKING:``

    @property
    def private(self) -> bool:
        below = self.target.split(".")[1:]
        return any(_private(part) for part in below) or _private(self.name or "")

    def __str__(self) -> str:
        return f"{self.module} -> {self.target}" + (f".{self.name}" if self.name else "")


def _type_checking(node: ast.AST) -> bool:
    test = node.test if isinstance(node, ast.If) else None
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _uses(path: Path, source: str | None = None) -> list[Use]:
    """Every robokin module and name ``path`` (its text: ``source``, by default read) imports,
    by ``import`` or by ``importlib.import_module("robokin…")``, and the private attributes it
    reads off a robokin module it imported (``from robokin.x import y as z; z._f()``)."""
    module = _module_name(path)
    found: list[Use] = []
    aliases: dict[str, Use] = {}  # a name bound to a robokin module -> its import

    def visit(node: ast.AST, lazy: bool, typing: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = lazy or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            typed = typing or _type_checking(child)
            for target, name, bound in _imported(child, path):
                if target.startswith("robokin"):
                    found.append(Use(module, target, name, inner, typed))
                    if name is None and bound:
                        aliases[bound] = found[-1]
            visit(child, inner, typed)

    tree = ast.parse(path.read_text(encoding="utf-8") if source is None else source)
    visit(tree, False, False)
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in aliases
            and _private(node.attr)
        ):
            bound = aliases[node.value.id]
            found.append(Use(module, bound.target, node.attr, bound.lazy, bound.typing))
    return found


def _imported(node: ast.AST, path: Path) -> Iterable[tuple[str, str | None, str | None]]:
    """``(module, name or None, the local name bound to a module)`` for an import statement:
    ``from a import b`` is module ``a.b`` where that is a module (and then also ``a``, whose
    ``__init__`` runs), else name ``b`` of ``a``."""
    if isinstance(node, ast.Import):
        for alias in node.names:
            target = _owner(alias.name) or alias.name
            yield target, None, alias.asname if target == alias.name else None
    elif isinstance(node, ast.ImportFrom):
        base = _absolute(node, path)
        for alias in node.names:
            full = f"{base}.{alias.name}"
            if full in MODULES:
                yield full, None, alias.asname or alias.name
                yield base, None, None
            else:
                yield _owner(base) or base, alias.name, None
    elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
        function = node.func
        called = function.attr if isinstance(function, ast.Attribute) else None
        called = function.id if isinstance(function, ast.Name) else called
        if called == "import_module" and isinstance(node.args[0].value, str):
            yield _owner(node.args[0].value) or node.args[0].value, None, None


USES = {_module_name(p): _uses(p) for p in SOURCES}


def _package(module: str) -> str:
    """The part of robokin a module belongs to: ``robokin.kinematics.batch`` ->
    ``kinematics``; a module at the top (``robokin.api``) is a part of its own."""
    return module.split(".")[1] if "." in module else module


def test_the_source_was_read() -> None:
    # The checks below pass vacuously on an empty map; these modules and imports must be seen.
    assert {"robokin.cli", "robokin.cli.common", "robokin.viz.scene", "robokin.model.expr"} <= set(
        MODULES
    )
    assert "robokin.cli.common" in _robokin(MODULES["robokin.cli.calibrate"])
    assert "robokin.errors" in _robokin(MODULES["robokin.model.expr"])


@pytest.mark.parametrize("leaf", sorted(LEAVES))
def test_leaves_import_nothing_above_them(leaf: str) -> None:
    above = _robokin(MODULES[leaf]) - LEAVES[leaf] - {"robokin"}
    assert not above, f"{leaf} imports {sorted(above)}"


def test_nothing_outside_the_command_line_imports_it() -> None:
    offenders = {
        module: sorted(m for m in _robokin(names) if m.startswith("robokin.cli"))
        for module, names in MODULES.items()
        if not module.startswith("robokin.cli") and module != "robokin.__main__"
    }
    assert not {k: v for k, v in offenders.items() if v}


def test_subcommands_do_not_import_back_from_main() -> None:
    offenders = [
        module
        for module, names in MODULES.items()
        if module.startswith("robokin.cli.")
        and module != "robokin.cli.__main__"
        and "robokin.cli" in _robokin(names)
    ]
    assert not offenders, f"import robokin.cli.common instead, in {offenders}"


@pytest.mark.parametrize("dependency", sorted(OWNERS))
def test_heavy_dependencies_stay_in_their_package(dependency: str) -> None:
    owner = OWNERS[dependency]
    users = [
        module
        for module, names in MODULES.items()
        if any(n == dependency or n.startswith(dependency + ".") for n in names)
    ]
    assert users, f"nothing imports {dependency}: the check would be vacuous"
    assert all(m == owner or m.startswith(owner + ".") for m in users), users


# ---------------------------------------------------------------------------- the top


def test_the_top_of_the_package_stays_short() -> None:
    """At most TOP_LIMIT files and folders at the top of robokin/ (``__pycache__`` and
    dot-files not counted): the listing reads like the architecture."""
    entries = sorted(
        p.name for p in PACKAGE.iterdir() if p.name != "__pycache__" and not p.name.startswith(".")
    )
    assert {"__init__.py", "api.py", "calibration", "model", "py.typed"} <= set(entries)
    assert max(0, len(entries) - TOP_LIMIT) == KNOWN_TOP_OVER, entries


# ---------------------------------------------------------------------------- cycles


def _cycles(graph: Mapping[str, Iterable[str]]) -> set[str]:
    """The import cycles of ``graph`` (module -> the modules it imports): each strongly
    connected set of two or more modules, as ``a ↔ b ↔ …`` in sorted order (Tarjan)."""
    order: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: set[str] = set()

    def connect(v: str) -> None:
        order[v] = low[v] = len(order)
        stack.append(v)
        for w in graph.get(v, ()):
            if w not in order:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], order[w])
        if low[v] == order[v]:
            part = [stack.pop()]
            while part[-1] != v:
                part.append(stack.pop())
            if len(part) > 1:
                found.add(" ↔ ".join(sorted(part)))

    for v in sorted(graph):
        if v not in order:
            connect(v)
    return found


def _import_graph() -> dict[str, set[str]]:
    """Module -> the robokin modules it imports, lazily or not, leaving out imports under
    ``if TYPE_CHECKING:`` (a package's ``__init__`` counts where it is imported by name, as in
    ``from robokin.inverse import files``, not as the parent every submodule runs first)."""
    return {
        module: {u.target for u in uses if not u.typing and u.target != module}
        for module, uses in USES.items()
    }


def test_the_cycle_finder_finds_cycles() -> None:
    graph = {"a": ["b"], "b": ["c", "d"], "c": ["a"], "d": ["e"], "e": ["d"], "f": ["a"]}
    assert _cycles(graph) == {"a ↔ b ↔ c", "d ↔ e"}
    assert _cycles({"a": ["b"], "b": ["c"], "c": []}) == set()


def test_no_import_cycles() -> None:
    """No two robokin modules import each other, directly or through others.

    Lazy imports (inside a function) count: a lazy import that closes a cycle keeps the
    program running but not the design layered -- each module still needs the other, and
    which one may be read first is left to the order of calls.  Where a lazy import keeps
    ``import robokin`` light it still points down the layers, never back up.  Imports under
    ``if TYPE_CHECKING:`` do not count: they name types for annotations and never run.
    """
    graph = _import_graph()
    lazy = {(u.module, u.target) for uses in USES.values() for u in uses if u.lazy}
    typing = {(u.module, u.target) for uses in USES.values() for u in uses if u.typing}
    # non-vacuous: the graph holds module-level, lazy and left-out typing-only imports
    assert "robokin.inverse.frames" in graph["robokin.inverse.solve"]
    assert ("robokin.cli.ik", "robokin.inverse.solve") in lazy
    assert ("robokin.api", "robokin.model.dh") in typing
    assert "robokin.model.dh" not in graph["robokin.api"]
    assert _cycles(graph) == set(KNOWN_CYCLES)


# ---------------------------------------------------------------------------- private parts


def test_the_uses_are_read_as_they_are_written() -> None:
    source = """
from typing import TYPE_CHECKING

import importlib
from robokin.errors import TableError
from robokin.calibration import pipeline as cal
from . import arm

if TYPE_CHECKING:
    from robokin.model.dh import _Row

def f():
    from robokin.kinematics._numba import chain
    from .solve import _helper
    importlib.import_module("robokin.io.files")
    return cal._prepare, arm._private
"""
    uses = _uses(PACKAGE / "inverse" / "example.py", source)
    seen = {(str(u), u.lazy, u.typing, u.private) for u in uses}
    assert seen == {
        ("robokin.inverse.example -> robokin.errors.TableError", False, False, False),
        ("robokin.inverse.example -> robokin.calibration.pipeline", False, False, False),
        ("robokin.inverse.example -> robokin.calibration", False, False, False),
        ("robokin.inverse.example -> robokin.calibration.pipeline._prepare", False, False, True),
        ("robokin.inverse.example -> robokin.inverse.arm", False, False, False),
        ("robokin.inverse.example -> robokin.inverse", False, False, False),
        ("robokin.inverse.example -> robokin.inverse.arm._private", False, False, True),
        ("robokin.inverse.example -> robokin.model.dh._Row", False, True, True),
        ("robokin.inverse.example -> robokin.kinematics._numba.chain", True, False, True),
        ("robokin.inverse.example -> robokin.inverse.solve._helper", True, False, True),
        ("robokin.inverse.example -> robokin.io.files", True, False, False),
    }


def test_inverse_and_plan_use_only_the_public_calibration() -> None:
    uses = [
        u
        for module, found in USES.items()
        if _package(module) in ("inverse", "plan")
        for u in found
        if _package(u.target) == "calibration"
    ]
    assert any(u.module.startswith("robokin.plan") for u in uses)  # the check has data
    assert {str(u) for u in uses if u.private} == set(KNOWN_PRIVATE_OF_CALIBRATION)


def test_no_package_reaches_into_a_siblings_private_parts() -> None:
    """A private module (``_numba``) or name (``_helper``) serves its own package only; what
    another package needs is public, under a real name."""
    crossing = [
        u for uses in USES.values() for u in uses if _package(u.module) != _package(u.target)
    ]
    assert len(crossing) > 100  # the check has data
    assert {str(u) for u in crossing if u.private} == set(KNOWN_PRIVATE_OF_SIBLINGS)


def test_kinematics_does_not_import_the_calibration() -> None:
    """Kinematics sits below calibration: the calibration reads the chain, not the reverse."""
    uses = [u for module, found in USES.items() if _package(module) == "kinematics" for u in found]
    assert any(_package(u.target) == "model" for u in uses)  # the check has data
    on = {f"{u.module} -> {u.target}" for u in uses if _package(u.target) == "calibration"}
    assert on == set(KNOWN_KINEMATICS_ON_CALIBRATION)


# ---------------------------------------------------------------------------- sizes


def body_lines(function: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """The lines of a function's body, from its first statement after the docstring to its
    end (blank lines, comments and any nested function included)."""
    body = function.body
    first = body[0]
    value = first.value if isinstance(first, ast.Expr) else None
    if len(body) > 1 and isinstance(value, ast.Constant) and isinstance(value.value, str):
        first = body[1]
    return (function.end_lineno or function.lineno) - first.lineno + 1


def _functions(tree: ast.AST, prefix: str = "") -> Iterable[tuple[str, int]]:
    """``(qualified name, body lines)`` of every function in ``tree``, nested ones too."""
    for node in ast.iter_child_nodes(tree):
        name = prefix
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            name = f"{prefix}{node.name}."
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            yield name[:-1], body_lines(node)
        yield from _functions(node, name)


def test_the_body_is_measured_after_the_docstring() -> None:
    source = (
        'def f():\n    """Doc\n    string."""\n    a = 1\n\n'
        "    def g():\n        return a\n    return g\n"
    )
    assert dict(_functions(ast.parse(source))) == {"f": 5, "f.g": 1}


def test_no_module_is_too_long() -> None:
    lengths = {_relative(p): len(p.read_text(encoding="utf-8").splitlines()) for p in SOURCES}
    assert sum(lengths.values()) > 10_000  # the check has data
    long = {path for path, n in lengths.items() if n > MODULE_LIMIT}
    assert long == set(KNOWN_LONG_MODULES), {p: lengths[p] for p in long ^ set(KNOWN_LONG_MODULES)}


def test_no_function_is_too_long() -> None:
    """No function body over FUNCTION_LIMIT lines (see :func:`body_lines`).  A nested
    function counts on its own and as part of its parent: both must read in one screen."""
    lengths = {
        f"{_relative(p)}::{name}": n
        for p in SOURCES
        for name, n in _functions(ast.parse(p.read_text(encoding="utf-8")))
    }
    assert len(lengths) > 500 and max(lengths.values()) > 40  # the check has data
    long = {name for name, n in lengths.items() if n > FUNCTION_LIMIT}
    assert long == set(KNOWN_LONG_FUNCTIONS), {
        name: lengths.get(name) for name in long ^ set(KNOWN_LONG_FUNCTIONS)
    }
