"""The ``robokin`` command line.  ``main(argv)`` returns the exit status, so tests call it.

Each subcommand imports what it needs when it runs, so ``robokin fk`` starts without
matplotlib or meshcat.  Bad input of any kind ends with status 2 and one line on stderr.
What every command shares is added here, once: ``-q``, the example at the end of its help
(:data:`_EXAMPLES`) and the metavars of common options (:data:`_METAVARS`); a mistyped
command or option is refused with the nearest name (docs/commands.md, "Commands").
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
    DeferredHandler,
    Parser,
    UsageError,
    did_you_mean,
    end_now,
    in_options,
    keep_freed_memory,
    log,
    negative_expression,
    one_line,
    python_warning,
    unknown_options,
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


# One example per command, shown at the end of its --help (docs/commands.md, "Commands").
_EXAMPLES = {
    "urdf": ("robokin urdf ur5 -o ur5.urdf", "robokin urdf --all -o urdf",
             "robokin urdf ur5_robot.urdf --ur-kinematics my_robot_calibration.yaml -o mine.urdf"),
    "fk": ("robokin fk ur5 0 -pi/2 0 0 0 0 --frames",),
    "dh": ("robokin dh --example ur5 -o ur5_dh.toml",),
    "convert": ("robokin convert ur5 --to modified -o ur5_modified.toml",),
    "simulate": ("robokin simulate ur5 -n 200 --noise 0.05 --units mm -o out/ur5.csv",),
    "calibrate": ("robokin calibrate ur5 out/ur5.csv --params dh --units mm --out-dir out/ur5",),
    "poses": ("robokin poses ur5 -n 30 --params dh -o out/ur5_poses.csv",),
    "view": ("robokin view ur5 --q 0,-pi/2,0,0,0,0 --html out/ur5.html",),
    "ik": ("robokin ik ur5 --targets data/ur5_targets.csv -o out/ur5_joints.csv",),
    "export": ("robokin export out/ur5_urdf/ur5_robot_calibrated.urdf --to ur-kinematics"
               " -o my_robot_calibration.yaml",),
}  # fmt: skip
# The metavar of every option and argument of these names, in every command (one vocabulary)
_METAVARS = {
    "base": "LINK",
    "tip": "LINK",
    "validate": "FILE.csv",
    "csv": "FILE.csv",
    "out_dir": "DIR",
    "truth": "FILE",
    "world": "X,Y,Z,ROLL,PITCH,YAW",
    "marker": "X,Y,Z",
    "set": "NAME=VALUE,…",
    "params": "NAMES",
    "fix": "NAMES",
    "perturb": "dh=LEN,ANG",
}
_MODEL_COMMANDS = ("simulate", "calibrate", "poses")  # their first argument is a MODEL


def _conventions(subparsers: argparse._SubParsersAction[Parser]) -> None:
    """What every command shares: ``-q``, an example, the metavars of :data:`_METAVARS`."""
    for command, sub in subparsers.choices.items():
        sub.add_argument(
            "-q", "--quiet", action="store_true",
            help="hide notes and progress lines (warnings and errors stay)",
        )  # fmt: skip
        if command in _EXAMPLES and sub.epilog is None:
            lines = "".join(f"\n  {example}" for example in _EXAMPLES[command])
            sub.epilog = f"{'examples' if len(_EXAMPLES[command]) > 1 else 'example'}:{lines}"
            sub.formatter_class = _ExampleFormatter
        for action in sub._actions:
            if action.dest in _METAVARS and action.metavar is None and action.nargs != 0:
                action.metavar = _METAVARS[action.dest]
            elif action.dest == "arm" and action.metavar is None:
                action.metavar = "MODEL" if command in _MODEL_COMMANDS else "ARM"
            elif action.dest == "output" and action.metavar is None:
                action.metavar = "FILE.csv" if command in ("simulate", "poses") else "FILE"


class _ExampleFormatter(argparse.HelpFormatter):
    """argparse's help with the examples (the epilog) as written, one command a line."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if text.startswith("example"):
            return text
        return super()._fill_text(text, width, indent)


class _Version(argparse.Action):
    """``--version``: robokin's version, looked up only when asked for (reading the installed
    package's metadata costs a command's start-up some 15 ms)."""

    def __init__(self, option_strings: list[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: Any, namespace: Any, values: Any, option: Any = None) -> None:
        from robokin.io.provenance import robokin_version

        print(f"robokin {robokin_version()}")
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
    parser.add_argument(
        "-q", "--quiet", dest="quiet_all", action="store_true",
        help="hide notes and progress lines, as each command's -q does",
    )  # fmt: skip
    subparsers = parser.add_subparsers(
        dest="command", metavar="COMMAND", parser_class=Parser,
        help="one of the commands below; robokin COMMAND --help for its options",
    )  # fmt: skip
    for name, commands in _SUBCOMMANDS.items():
        if command is None or command in commands:
            importlib.import_module(name).add_parser(subparsers)
    _conventions(subparsers)
    return parser


def _check_words(parser: argparse.ArgumentParser, argv: list[str], command: str | None) -> None:
    """A mistyped command or long option is refused with the nearest name, before argparse
    (whose messages neither suggest nor, for options, name the command)."""
    known = [c for commands in _SUBCOMMANDS.values() for c in commands]
    first = next((k for k, a in enumerate(argv) if not a.startswith("-")), len(argv))
    unknown_options(parser, argv[:first])
    if command is None:
        if first < len(argv):
            word = argv[first]
            raise UsageError(f"unknown command {word!r}{did_you_mean(word, known)}")
        return
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    unknown_options(sub.choices[command], argv[first + 1 :])


def _parse(parser: argparse.ArgumentParser, argv: list[str], command: str | None) -> Any:
    """The parsed command line; an argument left over is refused naming the command."""
    args, extra = parser.parse_known_args(argv)
    if extra:
        where = f"robokin {command}: " if command else ""
        what = "unknown option" if extra[0].startswith("-") else "unexpected argument"
        raise UsageError(f"{where}{what} {extra[0].strip()!r}")
    return args


# Commands whose arrays reach hundreds of megabytes: they keep what they free for reuse
# (robokin.cli.common.keep_freed_memory)
_LARGE_DATA = ("calibrate", "simulate", "poses")


def _command(argv: Sequence[str]) -> str | None:
    """The known command ``argv`` names (its first word not an option), or None."""
    first = next((a for a in argv if not a.startswith("-")), None)
    known = {c for commands in _SUBCOMMANDS.values() for c in commands}
    return first if first in known else None


def main(argv: Sequence[str] | None = None) -> int:
    # numpy asks the kernel for huge pages for its large arrays.  Where the kernel then
    # compacts memory to find them (transparent huge pages on "madvise", the common setting)
    # a 10⁶-sample calibration spent 0.5–1.4 s more in the kernel, varying run to run, than
    # with plain pages (docs/speed.md, "Speed").  A command is a short process that streams its
    # arrays once, so it asks for plain pages unless the environment says otherwise; numpy
    # reads this when it is imported, which no command has done yet.
    os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")
    # OpenBLAS (numpy's BLAS) starts a thread per core when numpy is imported, and its
    # threads spin after each call: robokin calibrate on 10⁵ samples used 0.1 s more CPU,
    # taken from the other core (polars' reader, a busy machine), though its large BLAS
    # calls run on one thread anyway (robokin.calibration.pipeline) and other commands' matrices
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
    command = _command(sys.argv[1:] if argv is None else argv)
    if argv is None and command in _LARGE_DATA:
        keep_freed_memory()
    paused = gc.isenabled() and command != "view"
    if paused:
        gc.disable()
    try:
        with warnings.catch_warnings():
            warnings.showwarning = python_warning
            status = _run(handler, argv)
    finally:
        if paused:
            if argv is None:
                gc.freeze()
            gc.enable()
    if argv is None and command in _LARGE_DATA:
        end_now(status)
    return status


def _run(handler: DeferredHandler, argv: Sequence[str] | None) -> int:
    try:
        argv = list(sys.argv[1:] if argv is None else argv)
        if _command(argv) == "calibrate":  # its child process (robokin.calibration.child),
            from robokin.calibration.child import start_early  # first thing

            start_early(argv)
        # argparse takes "-pi/2" or "-1,0,0" (a --q value) for an option; a leading space
        # keeps it a value, and the number and expression parsers ignore the space.
        negative = negative_expression()
        parsed = [f" {a}" if negative.match(a) else a for a in argv]
        command = _command(parsed)
        parser = build_parser(command)
        _check_words(parser, parsed, command)
        try:
            args = _parse(parser, parsed, command)
        except SystemExit as exc:  # --help and --version print, then exit 0
            return int(exc.code or 0)
        if args.command is None:  # no command: what there is to run, as argparse prints it
            sys.stderr.write(parser.format_help())
            print("robokin: error: give a COMMAND", file=sys.stderr)
            return 2
        args.argv = argv
        if args.quiet or args.quiet_all:  # notes (info) and progress lines go; warnings stay
            log.setLevel(logging.WARNING)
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
    finally:
        if "robokin.calibration.child" in sys.modules:  # a child no command took
            sys.modules["robokin.calibration.child"].end_early()
