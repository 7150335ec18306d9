"""The package's layering (README, "Layout"), read from the source with ``ast``.

Every ``import`` counts, also those inside functions (the lazy ones): a leaf module that
imports something above it, even lazily, has stopped being a leaf.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "robokin"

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


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """The absolute names ``path`` imports (``from a.b import c`` gives ``a.b`` and ``a.b.c``)."""
    package = (
        _module_name(path) if path.name == "__init__.py" else _module_name(path).rpartition(".")[0]
    )
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against the importing module's package
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names)
    return names


MODULES = {_module_name(p): _imports(p) for p in sorted(PACKAGE.rglob("*.py"))}


def _robokin(names: set[str]) -> set[str]:
    """The robokin modules among ``names`` (a name that is an attribute is cut to its module)."""
    found = set()
    for name in names:
        while name and name not in MODULES:
            name = name.rpartition(".")[0]
        if name.startswith("robokin"):
            found.add(name)
    return found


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
