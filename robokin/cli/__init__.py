"""The ``robokin`` command line.  ``main(argv)`` returns the exit status, so tests call it.

Each subcommand imports what it needs when it runs, so ``robokin fk`` starts without
matplotlib or meshcat.  Bad input of any kind ends with status 2 and one line on stderr.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import logging
import os
import sys
import warnings
from collections.abc import Sequence
from typing import Any

from robokin.cli.common import (
    NEGATIVE_EXPRESSION,
    DeferredHandler,
    Parser,
    in_options,
    log,
    one_line,
    python_warning,
)
from robokin.errors import RobokinError

# The modules that add subcommands, and the commands each adds: ``add_parser(subparsers)``;
# the parser's ``run`` default is a function ``run(args) -> int``.  A command line that names
# its command builds that module's parser only (tests/test_cli_conventions.py holds this map
# to what the modules add).
_SUBCOMMANDS = {
    "robokin.cli.core": ("urdf", "fk"),
    "robokin.cli.dh": ("dh", "convert"),
    "robokin.cli.calibrate": ("simulate", "calibrate"),
    "robokin.cli.poses": ("poses",),
    "robokin.cli.view": ("view",),
    "robokin.cli.ik": ("ik",),
    "robokin.cli.export": ("export",),
}


class _Version(argparse.Action):
    """``--version``: robokin's version, looked up only when asked for (reading the installed
    package's metadata costs a command's start-up some 15 ms)."""

    def __init__(self, option_strings: list[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: Any, namespace: Any, values: Any, option: Any = None) -> None:
        print(f"robokin {_version()}")
        parser.exit()


class _CommandsFormatter(argparse.HelpFormatter):
    """argparse's help with the command names' indentation counted, so that a long name
    (``calibrate``) keeps its help on its own line."""

    def add_argument(self, action: argparse.Action) -> None:
        super().add_argument(action)
        if isinstance(action, argparse._SubParsersAction):
            longest = max(len(name) for name in action.choices) + self._current_indent + 2
            self._action_max_length = max(self._action_max_length, longest + 2)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The command line's parser; with ``command``, only the subcommands of its module (the
    help of ``robokin`` alone, or of a mistyped command, lists them all)."""
    parser = Parser(
        prog="robokin",
        description="DH tables to URDF, kinematics, calibration and views of serial arms.",
        formatter_class=_CommandsFormatter,
    )
    parser.add_argument(
        "--version", action=_Version,
        help="print robokin's version and exit",
    )  # fmt: skip
    subparsers = parser.add_subparsers(
        dest="command", metavar="COMMAND", parser_class=Parser,
        help="one of the commands below; robokin COMMAND --help for its options",
    )  # fmt: skip
    for name, commands in _SUBCOMMANDS.items():
        if command is None or command in commands:
            importlib.import_module(name).add_parser(subparsers)
    return parser


def _command(argv: Sequence[str]) -> str | None:
    """The known command ``argv`` names (its first word not an option), or None."""
    first = next((a for a in argv if not a.startswith("-")), None)
    known = {c for commands in _SUBCOMMANDS.values() for c in commands}
    return first if first in known else None


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("robokin")
    except PackageNotFoundError:  # run from a source tree that is not installed
        return "unknown (not installed)"


def main(argv: Sequence[str] | None = None) -> int:
    # numpy asks the kernel for huge pages for its large arrays.  Where the kernel then
    # compacts memory to find them (transparent huge pages on "madvise", the common setting)
    # a 10⁶-sample calibration spent 0.5–1.4 s more in the kernel, varying run to run, than
    # with plain pages (README, "Speed").  A command is a short process that streams its
    # arrays once, so it asks for plain pages unless the environment says otherwise; numpy
    # reads this when it is imported, which no command has done yet.
    os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")
    # OpenBLAS (numpy's BLAS) starts a thread per core when numpy is imported, and its
    # threads spin after each call: robokin calibrate on 10⁵ samples used 0.1 s more CPU,
    # taken from the other core (polars' reader, a busy machine), though its large BLAS
    # calls run on one thread anyway (robokin.calibration) and other commands' matrices
    # are small; so a command starts BLAS on one thread unless the environment says otherwise.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    handler = DeferredHandler()
    log.handlers[:] = [handler]
    log.setLevel(logging.INFO)
    log.propagate = False
    # A command is a short process: the cyclic garbage collector's passes, each over every
    # object its imports made (numpy, polars, Pillow: some 50 000), cost robokin calibrate on
    # 10⁵ samples 30–60 ms [CPU] and free next to nothing, so they wait until the command
    # returns (``view`` serves until stopped and keeps them).  Called as the console script
    # (no ``argv``), the process then ends: what it holds is frozen, so that neither the next
    # collection nor the one at exit scans it all.
    paused = gc.isenabled() and _command(sys.argv[1:] if argv is None else argv) != "view"
    if paused:
        gc.disable()
    try:
        with warnings.catch_warnings():
            warnings.showwarning = python_warning
            return _run(handler, argv)
    finally:
        if paused:
            if argv is None:
                gc.freeze()
            gc.enable()


def _run(handler: DeferredHandler, argv: Sequence[str] | None) -> int:
    try:
        argv = list(sys.argv[1:] if argv is None else argv)
        # argparse takes "-pi/2" or "-1,0,0" (a --q value) for an option; a leading space
        # keeps it a value, and the number and expression parsers ignore the space.
        parsed = [f" {a}" if NEGATIVE_EXPRESSION.match(a) else a for a in argv]
        parser = build_parser(_command(parsed))
        try:
            args = parser.parse_args(parsed)
        except SystemExit as exc:  # --help and --version print, then exit 0
            return int(exc.code or 0)
        if args.command is None:  # no command: what there is to run, as argparse prints it
            sys.stderr.write(parser.format_help())
            print("robokin: error: give a COMMAND", file=sys.stderr)
            return 2
        args.argv = argv
        status = int(args.run(args) or 0)
        handler.finish(show=True)
        return status
    except RobokinError as exc:
        handler.finish(show=False)  # the error is the one line; what led to it is moot
        print(one_line(f"robokin: error: {in_options(exc)}"), file=sys.stderr)
        return int(getattr(exc, "exit_status", 2))  # InternalError: 3
    except KeyboardInterrupt:
        handler.finish(show=True)
        print("robokin: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
