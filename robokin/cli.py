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
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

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


class _Once(argparse._StoreAction):
    """A single-valued option: given twice on one command line, it is refused (a list option
    uses ``action="append"`` and accumulates instead)."""

    def __call__(self, parser: Any, namespace: Any, values: Any, option: Any = None) -> None:
        given = namespace.__dict__.setdefault("_given", {})
        if self.dest in given:
            raise UsageError(
                f"{parser.prog}: {option} given twice ({given[self.dest]}, then {values});"
                " it takes one value"
            )
        given[self.dest] = values
        super().__call__(parser, namespace, values, option)


class _OnceTrue(argparse._StoreTrueAction):
    """A flag given twice is refused too: the second one is most likely a pasting slip."""

    def __call__(self, parser: Any, namespace: Any, values: Any, option: Any = None) -> None:
        given = namespace.__dict__.setdefault("_given", {})
        if self.dest in given:
            raise UsageError(f"{parser.prog}: {option} given twice")
        given[self.dest] = True
        super().__call__(parser, namespace, values, option)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message}")

    def add_argument(self, *args: Any, **kwargs: Any) -> argparse.Action:
        optional = bool(args) and args[0].startswith("-")
        if optional and kwargs.get("action", "store") == "store":
            kwargs["action"] = _Once
        elif optional and kwargs.get("action") == "store_true":
            kwargs["action"] = _OnceTrue
        return super().add_argument(*args, **kwargs)


# What would break a message over several lines (str.splitlines breaks at all of these),
# and the other control characters, which a terminal may act on.
_UNPRINTABLE = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029]")
_ESCAPES = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}


def one_line(text: str) -> str:
    """``text`` with line breaks, tabs and other control characters written as escapes."""
    return _UNPRINTABLE.sub(lambda m: _ESCAPES.get(m[0]) or repr(m[0])[1:-1], text)


class _WarningFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return one_line(f"robokin: {record.levelname.lower()}: {record.getMessage()}")


class _DeferredHandler(logging.StreamHandler):  # type: ignore[type-arg]
    """Holds the warnings of a command until it goes on (:func:`flush_warnings`), so that an
    error that stops the command is the only line it prints."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)
        self.setFormatter(_WarningFormatter())
        self.held: list[logging.LogRecord] | None = []

    def emit(self, record: logging.LogRecord) -> None:
        if self.held is None:
            super().emit(record)
        else:
            self.held.append(record)

    def finish(self, show: bool) -> None:
        held, self.held = self.held or [], None
        for record in held if show else ():
            super().emit(record)


def _python_warning(
    message: Warning | str, category: type[Warning], *args: object, **kw: object
) -> None:
    """A Python warning (numpy's overflow, a library's deprecation) as one of ours: one line,
    held like the others."""
    log.warning("%s: %s", category.__name__, message)


def flush_warnings() -> None:
    """Print the warnings held so far, and any later one as it comes.

    A command calls this once it is past every check that could stop it (before a long
    computation or before serving); otherwise its warnings are printed when it ends, and
    dropped when it ends with an error.
    """
    for handler in log.handlers:
        if isinstance(handler, _DeferredHandler):
            handler.finish(show=True)


class _CommandsFormatter(argparse.HelpFormatter):
    """argparse's help with the command names' indentation counted, so that a long name
    (``calibrate``) keeps its help on its own line."""

    def add_argument(self, action: argparse.Action) -> None:
        super().add_argument(action)
        if isinstance(action, argparse._SubParsersAction):
            longest = max(len(name) for name in action.choices) + self._current_indent + 2
            self._action_max_length = max(self._action_max_length, longest + 2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="robokin",
        description="DH tables to URDF, kinematics, calibration and views of serial arms.",
        formatter_class=_CommandsFormatter,
    )
    parser.add_argument(
        "--version", action="version", version=f"robokin {_version()}",
        help="print robokin's version and exit",
    )  # fmt: skip
    subparsers = parser.add_subparsers(
        dest="command", metavar="COMMAND", parser_class=_Parser,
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


def parse_values(text: str, what: str) -> float:
    """A number or constant expression from the command line (``pi/2`` is fine)."""
    from robokin.expr import Expression

    try:
        return Expression.parse(text).evaluate({})
    except RobokinError as exc:
        raise UsageError(f"{what}: {exc.message}", value=text) from None


def main(argv: Sequence[str] | None = None) -> int:
    handler = _DeferredHandler()
    log.handlers[:] = [handler]
    log.setLevel(logging.INFO)
    log.propagate = False
    with warnings.catch_warnings():
        warnings.showwarning = _python_warning
        return _run(handler, argv)


def _run(handler: _DeferredHandler, argv: Sequence[str] | None) -> int:
    try:
        argv = list(sys.argv[1:] if argv is None else argv)
        # argparse takes "-pi/2" or "-1,0,0" (a --q value) for an option; a leading space
        # keeps it a value, and the number and expression parsers ignore the space.
        parsed = [f" {a}" if _NEGATIVE_EXPRESSION.match(a) else a for a in argv]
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
        print(one_line(f"robokin: error: {exc}"), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        handler.finish(show=True)
        print("robokin: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


def output_path(text: str) -> Path:
    """An output file (``-o``): not an existing folder, in a folder that exists (a typo in the
    folder's name is refused rather than created)."""
    path = Path(text)
    if path.is_dir():
        raise UsageError("is a folder; give a file name", file=text)
    folder = path.parent
    if not folder.is_dir():
        what = "is a file, not a folder" if folder.exists() else "does not exist (create it first)"
        raise UsageError(f"the folder {folder} {what}", file=text)
    return path


def output_folder(text: str) -> Path:
    """An output folder (``--out-dir``, ``urdf --all -o``): an existing folder, or one new
    folder inside an existing one (so the default ``out/`` is made on a fresh clone, but
    ``--out-dir ou/ur5`` with a typo is refused)."""
    folder = Path(text)
    if folder.exists() and not folder.is_dir():
        raise UsageError("is a file, not a folder", file=text)
    if not folder.exists() and not folder.parent.is_dir():
        raise UsageError(
            f"neither this folder nor {folder.parent} exists (only the last folder is created)",
            file=text,
        )
    return folder


if __name__ == "__main__":
    sys.exit(main())
