"""The optional parts of robokin and the extras that install them (README, "Installing").

The core install (``pip install robokin``) runs every command on tables and URDFs; a few
parts need more, each from one extra of ``pyproject.toml``: the viewer (``viz``: meshcat),
symbolic forward kinematics (``symbolic``: sympy), the example robots (``examples``:
example-robot-data), and speed (``fast``: numba, polars; robokin runs without them).
``all`` is every one of them.
"""

from __future__ import annotations

import importlib.util

from robokin.errors import MissingExtraError

# module -> (its distribution, the extra that installs it)
EXTRAS = {
    "meshcat": ("meshcat", "viz"),
    "sympy": ("sympy", "symbolic"),
    "example_robot_data": ("example-robot-data", "examples"),
    "numba": ("numba", "fast"),
    "polars": ("polars", "fast"),
}


def install_hint(module: str) -> str:
    """What to run to install ``module``: ``pip install 'robokin[viz]'``."""
    _, extra = EXTRAS[module]
    return f"pip install 'robokin[{extra}]'"


def require(module: str, what: str) -> None:
    """Raise :class:`MissingExtraError` naming the extra when ``module`` is not installed;
    ``what``: the part of robokin that needs it (``the viewer``)."""
    try:
        found = importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a parent package missing, or a module without spec
        found = False
    if not found:
        distribution, _ = EXTRAS[module]
        raise MissingExtraError(
            f"{what} needs {distribution}, which is not installed: {install_hint(module)}"
        )
