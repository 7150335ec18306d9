"""The ``robokin`` command line.  ``main(argv)`` returns the exit status, so tests call it.

Each subcommand imports what it needs when it runs, so ``robokin fk`` starts without
matplotlib or meshcat.  Bad input of any kind ends with status 2 and one line on stderr.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import warnings
from collections.abc import Sequence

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

# Modules that add subcommands: each has ``add_parser(subparsers)``; the parser's ``run``
# default is a function ``run(args) -> int``.
_SUBCOMMAND_MODULES = (
    "robokin.cli.core",
    "robokin.cli.dh",
    "robokin.cli.calibrate",
    "robokin.cli.poses",
    "robokin.cli.view",
    "robokin.cli.ik",
)


class _CommandsFormatter(argparse.HelpFormatter):
    """argparse's help with the command names' indentation counted, so that a long name
    (``calibrate``) keeps its help on its own line."""

    def add_argument(self, action: argparse.Action) -> None:
        super().add_argument(action)
        if isinstance(action, argparse._SubParsersAction):
            longest = max(len(name) for name in action.choices) + self._current_indent + 2
            self._action_max_length = max(self._action_max_length, longest + 2)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="robokin",
        description="DH tables to URDF, kinematics, calibration and views of serial arms.",
        formatter_class=_CommandsFormatter,
    )
    parser.add_argument(
        "--version", action="version", version=f"robokin {_version()}",
        help="print robokin's version and exit",
    )  # fmt: skip
    subparsers = parser.add_subparsers(
        dest="command", metavar="COMMAND", parser_class=Parser,
        help="one of the commands below; robokin COMMAND --help for its options",
    )  # fmt: skip
    for name in _SUBCOMMAND_MODULES:
        importlib.import_module(name).add_parser(subparsers)
    return parser


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("robokin")
    except PackageNotFoundError:  # run from a source tree that is not installed
        return "unknown (not installed)"


def main(argv: Sequence[str] | None = None) -> int:
    handler = DeferredHandler()
    log.handlers[:] = [handler]
    log.setLevel(logging.INFO)
    log.propagate = False
    with warnings.catch_warnings():
        warnings.showwarning = python_warning
        return _run(handler, argv)


def _run(handler: DeferredHandler, argv: Sequence[str] | None) -> int:
    try:
        argv = list(sys.argv[1:] if argv is None else argv)
        # argparse takes "-pi/2" or "-1,0,0" (a --q value) for an option; a leading space
        # keeps it a value, and the number and expression parsers ignore the space.
        parsed = [f" {a}" if NEGATIVE_EXPRESSION.match(a) else a for a in argv]
        parser = build_parser()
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
        return 2
    except KeyboardInterrupt:
        handler.finish(show=True)
        print("robokin: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
