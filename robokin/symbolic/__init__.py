"""Symbolic forward kinematics with sympy (``robokin fk --symbolic`` and ``--check``; see the
docs/commands.md, "Symbolic forward kinematics").

:mod:`robokin.symbolic.derivation` derives and simplifies a table's matrices; it is also the
only place that turns :mod:`robokin.model.expr`'s expressions into sympy.
:mod:`robokin.symbolic.chain` does the same for any chain (a URDF's, its origins as numbers).
:mod:`robokin.symbolic.check` compares a user's matrix with the derived one.  Importing this
package imports sympy.
"""

from __future__ import annotations

from robokin.symbolic.chain import ChainFK, derive_chain, report_chain
from robokin.symbolic.check import CheckResult, check, format_check, read_matrix
from robokin.symbolic.derivation import (
    SymbolicFK,
    Symbols,
    derive,
    evaluate,
    format_matrix,
    number,
    report,
    simplify,
    symbols,
    text,
    to_sympy,
)

__all__ = [
    "ChainFK",
    "CheckResult",
    "SymbolicFK",
    "Symbols",
    "check",
    "derive",
    "derive_chain",
    "evaluate",
    "format_check",
    "format_matrix",
    "number",
    "read_matrix",
    "report",
    "report_chain",
    "simplify",
    "symbols",
    "text",
    "to_sympy",
]
