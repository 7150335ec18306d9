"""What every subcommand of the command line shares: the argument parser that refuses an option
given twice, the held one-line warnings, the checks of numbers and output paths, and the one
place where the library's argument names become options (:func:`in_options`).

The subcommand modules import from here, never from :mod:`robokin.cli` itself, which only
assembles them into ``main``.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import logging
import os
import re
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn, TextIO

from robokin.errors import RobokinError
from robokin.model.units import ANGLE_UNITS, LENGTH_UNITS
from robokin.model.vocabulary import ANGLE_FIELDS, BUILTIN_ARMS

if TYPE_CHECKING:  # imported where they are used, so that other commands start fast
    from robokin.model.dh import Table
    from robokin.urdf.arm import UrdfArm

log = logging.getLogger("robokin")

# The vocabulary of the options, from the library's own lists (robokin.model.vocabulary,
# robokin.model.units)
UNITS = tuple(LENGTH_UNITS)  # the choices of --units
ANGLES = tuple(ANGLE_UNITS)  # the choices of --angles
ARM_HELP = f"a built-in arm ({', '.join(BUILTIN_ARMS)}) or the path of a table file"
MODEL_HELP = f"a built-in arm ({', '.join(BUILTIN_ARMS)}), the path of a table file, or a URDF file"


class UsageError(RobokinError):
    """A command-line option or argument is invalid (the library raises its own errors)."""


# Options that are not "--" and the argument's name with "-" for "_" (-n for n).
_OPTIONS = {"markers": "--marker", "n": "-n"}
_PLAIN = re.compile(r"[\w.,+/:@%-]+\Z")  # a value a shell takes as it is


def option_of(argument: str) -> str:
    """The command-line option of a library argument (``f_scale`` -> ``--f-scale``)."""
    return _OPTIONS.get(argument, "--" + argument.replace("_", "-"))


def in_options(error: RobokinError) -> str:
    """``str(error)`` with the library arguments it names written as options, as a user of
    the command line gives them: ``f_scale must …`` at the start becomes ``--f-scale must
    …``, ``fix=…`` and ``reduce=True`` become ``--fix`` and ``--reduce``, ``units='mm'`` and
    ``holdout=0.5`` become ``--units mm`` and ``--holdout 0.5``."""

    def given(flag: str, match: re.Match[str]) -> str:
        if match["bare"]:
            return flag
        text = match["plain"] if match["quoted"] is None else match["quoted"]
        return f"{flag} {text if _PLAIN.match(text) else repr(text)}"

    def literal(flag: str, match: re.Match[str]) -> str:  # no backslash escapes, as re.sub's
        return flag

    message = error.message
    for name in error.arguments:
        flag, word = option_of(name), re.escape(name)
        keyword = (rf"(?<![\w.-]){word}=(?:(?P<bare>True|…)(?![\w'\"])"
                   rf"|(?P<q>['\"])(?P<quoted>[^'\"]*)(?P=q)|(?P<plain>[\w.+-]+))")  # fmt: skip
        message = re.sub(keyword, functools.partial(given, flag), message)
        message = re.sub(rf"\A{word}(?![\w=-])", functools.partial(literal, flag), message)
    return str(error).removesuffix(error.message) + message


def negative_expression() -> re.Pattern[str]:
    """What a value that starts with a minus sign looks like (``-1``, ``-.5``, ``-(…)``,
    ``-pi/2``, ``-sqrt(2)``): argparse would take it for an option.  Made from the
    expression parser's own functions and constants (:mod:`robokin.model.expr`), when first
    asked for (importing the parser is most of the command line's own import)."""
    from robokin.model.expr import CONSTANTS, FUNCTIONS

    return _negative(tuple(CONSTANTS), tuple(FUNCTIONS))


@functools.cache
def _negative(constants: tuple[str, ...], functions: tuple[str, ...]) -> re.Pattern[str]:
    names, calls = "|".join(map(re.escape, constants)), "|".join(map(re.escape, functions))
    return re.compile(rf"-(?:[\d.(]|(?:{names})\b|(?:{calls})\()")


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


class Parser(argparse.ArgumentParser):
    """argparse's parser, refusing abbreviated options (``--unit`` for ``--units``: a later
    option ``--units-…`` would change what it means) and options given twice; its errors are
    :class:`UsageError`, naming the subcommand (``robokin calibrate: …``)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        # the top parser's own name would repeat the line's "robokin: error:" prefix
        raise UsageError(message if self.prog == "robokin" else f"{self.prog}: {message}")

    def add_argument(self, *args: Any, **kwargs: Any) -> argparse.Action:
        optional = bool(args) and args[0].startswith("-")
        if optional and kwargs.get("action", "store") == "store":
            kwargs["action"] = _Once
        elif optional and kwargs.get("action") == "store_true":
            kwargs["action"] = _OnceTrue
        return super().add_argument(*args, **kwargs)


def did_you_mean(word: str, choices: Iterable[str]) -> str:
    """`` (did you mean X?)`` for the choice nearest ``word``, or nothing when none is near."""
    import difflib

    start = word.lstrip("-")[:1]  # a mistyped name keeps its first letter, mostly
    same = [c for c in choices if c.lstrip("-")[:1] == start]
    near = difflib.get_close_matches(word, same, n=1, cutoff=0.7)
    return f" (did you mean {near[0]}?)" if near else ""


def unknown_options(parser: argparse.ArgumentParser, argv: Sequence[str]) -> None:
    """Refuse the first long option in ``argv`` (a subcommand's arguments) that ``parser``
    does not know, suggesting the nearest it knows; before argparse, which would report it
    only after a missing argument, as ``unrecognized arguments``, and without the command."""
    known = set(parser._option_string_actions)
    for word in argv:
        if word == "--":
            return
        name = word.split("=", 1)[0]
        if word.startswith("--") and name not in known:
            options = sorted(o for o in known if o.startswith("--"))
            where = "" if parser.prog == "robokin" else f"{parser.prog}: "  # one "robokin:"
            raise UsageError(f"{where}unknown option {name}{did_you_mean(name, options)}")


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


class DeferredHandler(logging.StreamHandler[TextIO]):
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


def python_warning(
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
        if isinstance(handler, DeferredHandler):
            handler.finish(show=True)


PROGRESS_AFTER = 2.0  # [s] work shorter than this shows no progress line
PROGRESS_EVERY = 1.0  # [s] how often the line is rewritten


@contextlib.contextmanager
def progress(what: str) -> Iterator[None]:
    """While the block runs, a line on standard error saying what runs and for how long
    (``robokin: poses: choosing 30 of 5000 poses… 4 s``), rewritten in place every second
    from :data:`PROGRESS_AFTER` on and erased at the end; only when standard error is a
    terminal and the command is not ``-q``, so files and pipes never see it."""
    if not (sys.stderr.isatty() and log.isEnabledFor(logging.INFO)):
        yield
        return
    done = threading.Event()
    start = time.monotonic()
    shown = [False]

    def show() -> None:
        wait = PROGRESS_AFTER
        while not done.wait(wait):
            sys.stderr.write(f"\r\x1b[Krobokin: {what}… {time.monotonic() - start:.0f} s")
            sys.stderr.flush()
            shown[0], wait = True, PROGRESS_EVERY

    thread = threading.Thread(target=show, daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join()
        if shown[0]:
            sys.stderr.write("\r\x1b[K")  # the line goes: what follows starts clean
            sys.stderr.flush()


def parse_values(text: str, what: str) -> float:
    """A number or constant expression from the command line (``pi/2`` is fine)."""
    from robokin.model.expr import Expression

    try:
        return Expression.parse(text).evaluate({})
    except RobokinError as exc:
        raise UsageError(f"{what}: {exc.message}", value=text) from None


STDOUT = "-"  # ``-o -``: standard output, wherever a command writes one file


def output_path(text: str) -> Path:
    """An output file (``-o``): not an existing folder, in a folder that exists (a typo in the
    folder's name is refused rather than created)."""
    if text == STDOUT:  # where "-" is not standard output, it is no file name either
        raise UsageError("'-' (standard output) is for a command's one output; give a file name")
    path = Path(text)
    if path.is_dir():
        raise UsageError("is a folder; give a file name", file=text)
    folder = path.parent
    if not folder.is_dir():
        what = "is a file, not a folder" if folder.exists() else "does not exist (create it first)"
        raise UsageError(f"the folder {folder} {what}", file=text)
    return path


def output_target(text: str | None) -> Path | None:
    """An output file, or None for standard output (no ``-o``, or ``-o -``)."""
    return None if text is None or text == STDOUT else output_path(text)


def write_output(data: str | bytes, target: Path | None) -> None:
    """``data`` into the file ``target`` (written whole, or not at all) or, for None, to
    standard output."""
    if target is None:
        if isinstance(data, bytes):
            sys.stdout.flush()
            sys.stdout.buffer.write(data)
        else:
            sys.stdout.write(data)
        sys.stdout.flush()
        return
    from robokin.io.files import atomic_write

    atomic_write(target, data)


def write_text(data: str | bytes, output: str | None, inputs: list[str | None]) -> None:
    """``data`` to ``-o`` (:func:`output_target`), refusing an output that is one of the
    ``inputs``; the path written is printed (nothing more when it goes to standard output)."""
    from robokin.io.files import refuse_overwriting_inputs

    target = output_target(output)
    refuse_overwriting_inputs(inputs, [target], UsageError)
    write_output(data, target)
    if target is not None:
        print(target)


def notes_stream(target: Path | None) -> TextIO:
    """Where a command's report goes: standard output, unless its data goes there
    (``-o -``), then standard error."""
    return sys.stdout if target is not None else sys.stderr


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


# ---------------------------------------------------------------------------- shared options


def add_chain_options(parser: Any) -> None:
    """``--base`` and ``--tip``, the chain of a URDF model (see :func:`load_model`)."""
    parser.add_argument("--base", help="URDF models: the chain's first link (default: the root)")
    parser.add_argument("--tip", help="URDF models: the chain's last link (default: the leaf"
                        " with the most moving joints, tool0 among equals)")  # fmt: skip


def load_model(args: argparse.Namespace) -> Table | UrdfArm:
    """The ARM argument: a URDF chain (``.urdf``), else a built-in arm or table file."""
    from robokin.api import load

    return load(args.arm, args.base, args.tip)


def split_names(texts: list[str] | None) -> list[str] | None:
    """The names of a repeatable, comma-separated option (``--params``, ``--fix``)."""
    if texts is None:
        return None
    return [part.strip() for text in texts for part in text.split(",") if part.strip()]


def is_angle(name: str, model: Table | UrdfArm | None = None) -> bool:
    """Whether a fitted name is an angle (``joint2.alpha``, ``world.yaw``, a revolute URDF
    joint's ``offset`` with ``model`` …; not a named parameter such as ``l1``)."""
    return _quantity(name, model) == "angle"


def is_length(name: str, model: Table | UrdfArm | None = None) -> bool:
    """Whether a fitted name is a length (``joint2.a``, ``marker.x``, a prismatic URDF
    joint's ``offset`` with ``model`` …; not a named parameter such as ``l1``)."""
    return _quantity(name, model) == "length"


def _quantity(name: str, model: Table | UrdfArm | None) -> str | None:
    if "." not in name:  # a named parameter: printed as a plain number
        return None
    if model is None:  # by the name alone (a URDF joint's offset taken as a length)
        last = name.rsplit(".", 1)[-1]
        return "angle" if last in ANGLE_FIELDS else "length"
    from robokin.calibration.advice import quantity

    return quantity(name, model)


_SAMPLE_BYTES = 1 << 16  # [bytes] read from a file's start to estimate its number of rows


def preload_for(path: str, per_sample: Callable[[int, bool], float]) -> None:
    """Starts numba's background load (:func:`robokin.kinematics.batch.preload`) before a
    command reads the measurements at ``path``, when the file is large enough that fitting
    its samples will want the compiled kernels: the estimated number of rows ×
    ``per_sample(markers, oriented)`` (the numpy time a sample is worth, its markers and
    orientations from the header) from :data:`~robokin.kinematics.backend.LOAD_AFTER`.
    polars' parse releases the GIL, so the load runs beside the read; a smaller file starts
    nothing."""
    import robokin.kinematics.batch  # noqa: F401 (registers its kernels' warm-up for the load)
    from robokin.kinematics.backend import LOAD_AFTER, preload

    try:
        with open(path, "rb") as file:
            size = file.seek(0, 2)
            file.seek(0)
            start = file.read(_SAMPLE_BYTES)
    except OSError:
        return  # the reader names the problem
    markers, oriented = _header_shape(start)
    per = per_sample(markers, oriented)
    lines = start.count(b"\n")
    if size * per >= LOAD_AFTER * 8 and lines and size / (len(start) / lines) * per >= LOAD_AFTER:
        preload()  # (no file has rows shorter than 8 bytes)


def _header_shape(start: bytes) -> tuple[int, bool]:
    """The markers and whether orientations are measured, from the header among a file's
    first bytes (:func:`robokin.io.columns.header_shape`; one marker and none where there
    is no header: an estimate, which the reader then checks)."""
    from robokin.io.columns import header_shape

    for line in start.split(b"\n"):
        text = line.decode("utf-8", "replace").strip()
        if text and not text.startswith("#"):
            return header_shape([name.strip() for name in text.split(",")])
    return 1, False


def keep_freed_memory() -> None:
    """glibc's allocator gives every large block its own mapping and returns it to the system
    when it is freed, so that each large array after it starts on fresh pages, whose first
    touch is a page fault: at 10⁶ samples ``robokin calibrate`` took some 24 000 of them
    (about 0.05 s of system time, more on a virtual machine) for arrays it had just freed.  A
    command is a short process: this one keeps what it frees for its next arrays (glibc's
    ``M_MMAP_MAX`` 0 and a trim threshold of 2 GiB), unless the environment tunes the
    allocator itself; nothing elsewhere than glibc."""
    if any(k.startswith("MALLOC_") or k == "GLIBC_TUNABLES" for k in os.environ):
        return
    try:
        os.confstr("CS_GNU_LIBC_VERSION")
        import ctypes

        mallopt = ctypes.CDLL(None).mallopt
    except (ValueError, OSError, AttributeError):
        return
    M_TRIM_THRESHOLD, M_MMAP_MAX = -1, -4  # glibc's <malloc.h>
    mallopt(M_MMAP_MAX, 0)
    mallopt(M_TRIM_THRESHOLD, 2**31 - 1)


def end_now(status: int) -> None:
    """Ends the process with ``status`` once its output is flushed, without tearing the
    interpreter down: a data command's files are written and closed by then, and freeing its
    objects and its hundreds of megabytes of arrays one by one took ``robokin calibrate``
    some 40 ms at 10⁶ samples (13 ms at 10⁵), where the system frees the process's memory as
    it ends anyway."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # (a closed pipe: nothing more to say)
            stream.flush()
    os._exit(status)
