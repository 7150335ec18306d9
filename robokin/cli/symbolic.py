"""``robokin fk --symbolic [--latex] [--check FILE]`` (sympy is imported here, not before)."""

from __future__ import annotations

import argparse
import sys
import time

from robokin.cli.common import UsageError


def run_fk_symbolic(args: argparse.Namespace) -> int:
    """Print the symbolic A_i and T_N^0, or check a user's T_N^0; 1 when it differs."""
    from robokin.optional import require

    mode = "--symbolic" if args.check is None else "--check"
    require("sympy", f"robokin fk {mode}")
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
    from robokin.api import is_urdf

    if is_urdf(args.arm):
        return _run_urdf(args)
    from robokin.model.tables import load_table
    from robokin.symbolic.check import check, format_check, read_matrix
    from robokin.symbolic.derivation import derive, report, symbols

    table = load_table(args.arm)
    # A malformed file is reported before the (slower) derivation.
    matrix = None if args.check is None else read_matrix(args.check, symbols(table))
    fk = derive(table, _Progress(table.n, quiet=args.quiet or args.quiet_all))
    if args.check is not None:
        result = check(fk, args.check, matrix)
        sys.stdout.write(format_check(result, fk))
        return 0 if result.ok else 1
    sys.stdout.write(report(fk, frames=args.frames, latex=args.latex))
    return 0


def _run_urdf(args: argparse.Namespace) -> int:
    """``robokin fk ROBOT.urdf --symbolic``: the chain's tip (``--frames``: every moving
    joint's frame too) in its base link, the file's origins as numbers."""
    from robokin.api import load
    from robokin.model.chain import chain_of
    from robokin.symbolic.chain import derive_chain, report_chain

    fk = derive_chain(chain_of(load(args.arm, args.base, args.tip)))
    sys.stdout.write(report_chain(fk, frames=args.frames, latex=args.latex))
    return 0


class _Progress:
    """Reports on stderr, once the derivation has taken a few seconds, how far it is and how
    long the rest should take: each joint has so far taken about ``growth`` times the one
    before, and the estimate assumes it goes on so.  ``quiet`` (``-q``): nothing."""

    QUIET = 2.0  # [s] nothing is reported before this

    def __init__(self, n: int, quiet: bool = False) -> None:
        self.n = n
        self.quiet = quiet
        self.start = self.last = time.monotonic()
        self.steps: list[float] = []  # [s] time each T_i^0 took

    def __call__(self, i: int, n: int) -> None:
        now = time.monotonic()
        self.steps.append(now - self.last)
        self.last = now
        if self.quiet or now - self.start < self.QUIET or i == n:
            return
        print(
            f"robokin: fk --symbolic: T_{i}^0 of {n} done after {now - self.start:.0f} s;"
            f" the rest should take {_duration(self.remaining(n - i))} (Ctrl-C stops)",
            file=sys.stderr,
            flush=True,
        )

    def remaining(self, left: int) -> float:
        """[s] the time the ``left`` joints still to do should take."""
        last = max(self.steps[-1], 1e-3)
        growth = 1.0 if len(self.steps) < 2 else max(1.0, last / max(self.steps[-2], 1e-3))
        return sum(last * growth**k for k in range(1, left + 1))


def _duration(seconds: float) -> str:
    for unit, size in (("days", 86400.0), ("hours", 3600.0), ("minutes", 60.0)):
        if seconds >= 2 * size:
            return f"about {seconds / size:.0f} {unit}" if seconds < 1e6 * size else "forever"
    return f"about {seconds:.0f} s"
