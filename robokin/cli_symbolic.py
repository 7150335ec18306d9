"""``robokin fk --symbolic [--latex] [--check FILE]`` (sympy is imported here, not before)."""

from __future__ import annotations

import argparse
import sys

from robokin.errors import UsageError


def run_fk_symbolic(args: argparse.Namespace) -> int:
    """Print the symbolic A_i and T_N^0, or check a user's T_N^0; 1 when it differs."""
    mode = "--symbolic" if args.check is None else "--check"
    if args.check is not None and (args.frames or args.latex):
        extra = "--frames" if args.frames else "--latex"
        raise UsageError(
            "robokin fk: --check compares T_N^0 only and prints the differences;"
            f" it does not combine with {extra}"
        )
    if args.latex and not args.symbolic:
        raise UsageError("robokin fk: --latex needs --symbolic (it formats the symbolic matrices)")
    if args.q:
        raise UsageError(f"robokin fk: {mode} takes no joint values (q1 … qN stay symbols)")
    if args.json:
        raise UsageError(f"robokin fk: --json does not combine with {mode}")
    from robokin.symbolic import derive, report, symbols
    from robokin.symbolic_check import check, format_check, read_matrix
    from robokin.tables import load_table

    table = load_table(args.arm)
    # A malformed file is reported before the (slower) derivation.
    matrix = None if args.check is None else read_matrix(args.check, symbols(table))
    fk = derive(table)
    if args.check is not None:
        result = check(fk, args.check, matrix)
        sys.stdout.write(format_check(result, fk))
        return 0 if result.ok else 1
    sys.stdout.write(report(fk, frames=args.frames, latex=args.latex))
    return 0
