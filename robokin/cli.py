"""The ``robokin`` command line.  ``main(argv)`` returns the exit status, so tests call it.

Each subcommand imports what it needs when it runs, so ``robokin fk`` starts without
matplotlib or meshcat.  Bad input of any kind ends with status 2 and one line on stderr.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from robokin.errors import RobokinError, UsageError

log = logging.getLogger("robokin")

# Modules that add subcommands: each has ``add_parser(subparsers)``; the parser's ``run``
# default is a function ``run(args) -> int``.
_SUBCOMMAND_MODULES = (
    "robokin.cli_core",
    "robokin.cli_dh",
    "robokin.cli_calibrate",
    "robokin.cli_poses",
    "robokin.cli_view",
    "robokin.cli_ik",
)


_NEGATIVE_EXPRESSION = re.compile(r"-(?:[\d.(]|pi\b|(?:sqrt|sin|cos|tan|asin|acos|atan|atan2)\()")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message}")


class _WarningFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return f"robokin: {record.levelname.lower()}: {record.getMessage()}"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="robokin",
        description="DH tables to URDF, kinematics, calibration and views of serial arms.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    subparsers.required = True
    for name in _SUBCOMMAND_MODULES:
        importlib.import_module(name).add_parser(subparsers)
    return parser


def parse_values(text: str, what: str) -> float:
    """A number or constant expression from the command line (``pi/2`` is fine)."""
    from robokin.expr import Expression

    try:
        return Expression.parse(text).evaluate({})
    except RobokinError as exc:
        raise UsageError(f"{what}: {exc.message}", value=text) from None


def main(argv: Sequence[str] | None = None) -> int:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_WarningFormatter())
    log.handlers[:] = [handler]
    log.setLevel(logging.INFO)
    log.propagate = False
    try:
        argv = list(sys.argv[1:] if argv is None else argv)
        # argparse takes "-pi/2" or "-1,0,0" (a --q value) for an option; a leading space
        # keeps it a value, and the number and expression parsers ignore the space.
        parsed = [f" {a}" if _NEGATIVE_EXPRESSION.match(a) else a for a in argv]
        args = build_parser().parse_args(parsed)
        args.argv = argv
        return int(args.run(args) or 0)
    except RobokinError as exc:
        print(f"robokin: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("robokin: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


def output_path(text: str) -> Path:
    """An output path that is not an existing folder."""
    path = Path(text)
    if path.is_dir():
        raise UsageError("is a folder; give a file name", file=text)
    return path


if __name__ == "__main__":
    sys.exit(main())
