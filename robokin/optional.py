"""The parts of robokin that need an optional package, and the one line that says how to
install it.

A core install (``pip install robokin``) runs every command on DH tables and URDFs: urdf,
fk, dh, simulate, calibrate, poses, ik, convert.  The extras add what only some commands
need (docs/index.md, "Installing"): ``viz`` (meshcat, for ``robokin view``), ``symbolic``
(sympy, for ``robokin fk --symbolic`` and ``--check``), ``examples`` (example-robot-data,
for ``robokin dh --example``), ``fast`` (numba and polars: the compiled batched kernels and
the fast CSV parser; without them the same results come from numpy, more slowly), and
``all``.
"""

from __future__ import annotations

import importlib.util

from robokin.errors import RobokinError

EXTRAS = {  # importable module -> (PyPI package, the extra that installs it)
    "meshcat": ("meshcat", "viz"),
    "sympy": ("sympy", "symbolic"),
}


class MissingPackageError(RobokinError):
    """A command needs an optional package that is not installed; ``value`` is its name."""


def require(module: str, what: str) -> None:
    """Raise :class:`MissingPackageError` naming the extra to install when ``module`` (a key
    of :data:`EXTRAS`) cannot be imported; ``what`` is the part that needs it."""
    package, extra = EXTRAS[module]
    # found, not imported: the part that needs it imports it its own way (meshcat's import
    # warns in pyzmq unless robokin.viz silences it)
    try:
        found = importlib.util.find_spec(module) is not None
        reason = f"No module named {module!r}"
    except ImportError as exc:
        found, reason = False, str(exc)
    if not found:
        raise MissingPackageError(
            f"{what} needs the {package} package, which is not installed ({reason}):"
            f" pip install 'robokin[{extra}]'",
            value=package,
        )
