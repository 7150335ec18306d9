"""A child process that does part of ``robokin calibrate``'s last stage on the other processor.

The read-back (:mod:`robokin.calibration.readback`) holds every written URDF to the fit with
Pinocchio, whose import holds the interpreter's lock nearly throughout, and the plot
(:mod:`robokin.calibration.report.plot`) is drawn by Pillow, which holds it too: neither
overlaps the command's own Python work on a thread.  So the command starts :class:`Child`
before its fit, where that pays (:func:`worth_a_child`): a Python process that imports only
numpy, Pinocchio and the plot's modules, then computes the tip poses of the URDFs and draws
the plot it is sent (:func:`ask`).  Its answers are the same bytes and numbers as this
process's (the same calls on the same values); whatever it does not answer -- it cannot
start, it refuses a file, it dies, it is slow -- this process computes itself, with the
read-back's own checks and messages (:func:`answer` gives None).

This module imports nothing of robokin but itself, so that the child starts quickly.
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # imported where a child is started: a command without one skips them
    import subprocess

Item = tuple[str, Any]  # ("tips", a pinocchio_tips.Request) or ("png", a report.plot.Plot)

WAIT = 30.0  # [s] the longest the command waits for the child's answers
# [bytes] of measurements from which the command's own work before the read-back outlasts
# the child's start-up (docs/speed.md, "Why the calibration code does what it does"); with
# less, it would wait for the child
CHILD_FROM = 4 << 20
# [processors] how far below the number of processors the last minute's load must be for a
# child (with a process busy on one of two, the child only takes this command's share:
# docs/speed.md, "Why the calibration code does what it does"); where the tasks runnable now
# are known and leave a processor, a quarter of one (the minute's average also counts the
# commands that ran before this one)
IDLE = 0.5
IDLE_NOW = 0.25
# [%] of the last 10 s in which some task waited for a processor (Linux's pressure stall
# information), at most, for a child: where the system says it, in place of the minute's
# load, which counts the commands that ran just before even where none of them waited
PRESSURE = 20.0


def _answer(item: Item) -> Any:
    """The child's answer to one item, or None where it has none."""
    kind, payload = item
    try:
        if kind == "tips":
            from robokin.calibration.pinocchio_tips import answer

            return answer(payload)
        if kind == "png":
            from robokin.calibration.report.plot import draw

            return draw(payload)
    except Exception:  # this process computes it, and says what is wrong
        return None
    return None


def serve() -> None:
    """The child's work: import what it needs, then answer the list of items on standard
    input on standard output, one pickled answer after another, in their order.  Pinocchio
    first; the plot's Pillow and its first-chart loads while nothing is asked yet (asked
    already, it is behind: the tip poses come first)."""
    import pickle
    import select

    import numpy  # noqa: F401 (first, as Pinocchio imports it)
    import pinocchio  # noqa: F401

    import robokin.calibration.pinocchio_tips

    if not select.select([sys.stdin], [], [], 0)[0]:  # nothing asked yet
        import robokin.calibration.report.chart

        robokin.calibration.report.chart.warm()
    while True:  # the lists asked, one after another, until the command closes the pipe
        try:
            items = pickle.load(sys.stdin.buffer)
        except EOFError:
            return
        for item in items:  # each answer as soon as it is made
            sys.stdout.buffer.write(pickle.dumps(_answer(item), protocol=pickle.HIGHEST_PROTOCOL))
            sys.stdout.buffer.flush()


# The child: without site's start-up (its .pth files, an editable install's finder), on this
# process's own module path, given as its arguments
_CHILD = (
    "import sys; sys.path[:] = sys.argv[1:]; from robokin.calibration.child import serve; serve()"
)


def _child_path() -> list[str]:
    """The child's module path: this process's, with the folder robokin is imported from
    first (an editable install finds it by a hook that ``-S`` leaves out)."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return [root, *(p for p in sys.path if p and p != root)]


class Child:
    """A child process that imports its modules now and answers items later (:meth:`ask`,
    then :meth:`answer`, each answer as soon as the child has it); :meth:`close` ends it if
    it is still running."""

    def __init__(self, start: bool = True) -> None:
        self._process: subprocess.Popen[bytes] | None = None
        self._asked: list[Item] = []
        self._outbox: list[tuple[bytes, int]] = []  # each list asked, pickled, and its length
        self._answers: list[Any] = []  # in the order asked, as they come
        self._done = True  # no more answers will come
        self._news = threading.Condition()
        if not start:
            return
        import subprocess

        with contextlib.suppress(Exception):  # no child: this process does the work
            self._process = subprocess.Popen(
                [sys.executable, "-S", "-c", _CHILD, *_child_path()],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
            )  # fmt: skip

    @property
    def running(self) -> bool:
        return self._process is not None

    def ask(self, items: Sequence[Item]) -> None:
        """Send ``items``, after any asked before; their answers, in the order asked, are read
        on a thread of its own."""
        if self._process is None or not items:
            return
        import pickle

        data = pickle.dumps(list(items), protocol=pickle.HIGHEST_PROTOCOL)
        with self._news:
            first = not self._asked
            self._asked.extend(items)
            self._outbox.append((data, len(items)))
            self._news.notify_all()
            if first:
                self._done = False
        if first:
            threading.Thread(target=self._exchange, daemon=True, name="robokin-child").start()

    def _exchange(self) -> None:
        """Each list asked written in turn, its answers read (the child answers a list before
        it reads the next), until the child is ended or dies."""
        import pickle

        process, sent = self._process, 0
        try:
            assert process is not None and process.stdin is not None
            assert process.stdout is not None
            while True:
                with self._news:
                    self._news.wait_for(functools.partial(self._asked_since, sent))
                    if not self.running:
                        return
                    data, count = self._outbox[sent]
                sent += 1
                process.stdin.write(data)
                process.stdin.flush()
                for _ in range(count):
                    answer = pickle.load(process.stdout)
                    with self._news:
                        self._answers.append(answer)
                        self._news.notify_all()
        except Exception:  # (it died, or was ended): no more answers
            pass
        finally:
            with self._news:
                self._done = True
                self._news.notify_all()

    def _asked_since(self, sent: int) -> bool:
        """Whether more than ``sent`` lists were asked, or the child was ended."""
        return len(self._outbox) > sent or not self.running

    def answer(self, kind: str, asked: Callable[[Any], bool], wait: bool = True) -> Any:
        """The child's answer to the first item of ``kind`` for which ``asked(payload)``
        holds, waiting for it unless not ``wait``; None when it has none (not asked, no
        answer, or not yet)."""
        index = next((k for k, (each, payload) in enumerate(self._asked)
                      if each == kind and asked(payload)), None)  # fmt: skip
        if index is None:
            return None
        with self._news:
            if wait:
                self._news.wait_for(lambda: len(self._answers) > index or self._done, WAIT)
            return self._answers[index] if len(self._answers) > index else None

    def answered(self, kind: str) -> bool:
        """Whether every item of ``kind`` asked has its answer (or none will come)."""
        last = max((k for k, (each, _) in enumerate(self._asked) if each == kind), default=-1)
        with self._news:
            return self._done or len(self._answers) > last

    def close(self) -> None:
        """End the child, if it still runs."""
        with self._news:
            process, self._process = self._process, None
            self._news.notify_all()  # (the exchange waiting for a list ends)
        if process is None:
            return
        with contextlib.suppress(Exception):
            if process.poll() is None:
                process.kill()
            process.wait()
        for stream in (process.stdin, process.stdout):
            with contextlib.suppress(Exception):
                if stream is not None:
                    stream.close()


_child: Child | None = None  # the child process of the running command, while one runs


def core_free() -> bool:
    """Whether a processor is mostly idle, for a child to run on: the tasks runnable now
    (Linux's ``/proc/loadavg``, this command counted) leave a processor, and over the last
    10 s tasks waited for a processor at most :data:`PRESSURE` of the time (Linux's
    ``/proc/pressure/cpu``; without it, the system's load over the last minute is
    :data:`IDLE_NOW` of a processor below their number; without the count of tasks now,
    :data:`IDLE` below it); False on one processor, or where the system does not say."""
    cpus = os.cpu_count() or 1
    try:
        load = os.getloadavg()[0]
    except (OSError, AttributeError):
        return False
    if cpus < 2:
        return False
    now = _runnable_now()
    if now is None:
        return load <= cpus - IDLE
    pressure = _cpu_pressure()
    if pressure is not None:
        return now <= cpus - 1 and pressure <= PRESSURE
    return now <= cpus - 1 and load <= cpus - IDLE_NOW


def _cpu_pressure() -> float | None:
    """The share [%] of the last 10 s in which some runnable task waited for a processor
    (``some avg10`` of ``/proc/pressure/cpu``), or None where it cannot be read."""
    try:
        with open("/proc/pressure/cpu", encoding="ascii") as f:
            some = f.readline().split()
        return float(dict(field.split("=", 1) for field in some[1:])["avg10"])
    except (OSError, ValueError, KeyError, IndexError):
        return None


def _runnable_now() -> int | None:
    """The tasks runnable at this moment (the fourth field of ``/proc/loadavg``, ``r/total``:
    the reading process among them), or None where it cannot be read."""
    try:
        with open("/proc/loadavg", encoding="ascii") as f:
            return int(f.read().split()[3].split("/")[0])
    except (OSError, ValueError, IndexError):
        return None


def worth_a_child(paths: Sequence[str | None]) -> bool:
    """Whether a child process (:class:`Child`) pays for a command reading the measurement
    files ``paths``: they hold :data:`CHILD_FROM` bytes or more, and a processor is idle (on
    a busy machine the child would only take the command's own processor), or the child
    :func:`start_early` started for it runs already (asked again, the tasks runnable now
    would count it)."""
    size = 0
    for path in paths:
        with contextlib.suppress(OSError, TypeError):
            size += os.path.getsize(path) if path is not None else 0
    return size >= CHILD_FROM and ((_early is not None and _early.running) or core_free())


_early: Child | None = None  # started by the command line before it read its options


def start_early(words: Sequence[str]) -> None:
    """Start the child now, before the command has read its options, where it will likely
    want one: the command line's ``words`` name files of :data:`CHILD_FROM` bytes or more
    (its measurements, most likely) and a processor is free (:func:`worth_a_child`).
    :func:`start_child` takes it, or ends it."""
    global _early
    if _early is None and worth_a_child([w for w in words if os.path.isfile(w)]):
        _early = Child()


def end_early() -> None:
    """End the child :func:`start_early` started, if no command took it."""
    global _early
    early, _early = _early, None
    if early is not None:
        early.close()


@contextlib.contextmanager
def start_child(child: bool = True) -> Iterator[None]:
    """While the block runs, a child process (:class:`Child`, with ``child``; the one
    :func:`start_early` started, if any) imports its modules, and the items :func:`ask`
    sends are computed there.  A command enters this first thing; the child ends with the
    block."""
    global _child, _early
    early, _early = _early, None
    if early is not None and not child:
        early.close()
    process = early if early is not None and child else Child(start=child)
    previous, _child = _child, process
    try:
        yield
    finally:
        _child = previous
        process.close()


def child_running() -> bool:
    """Whether a child process started by :func:`start_child` runs."""
    return _child is not None and _child.running


def ask(items: Sequence[Item]) -> None:
    """Send ``items`` to the child process, if one runs (and they are not empty)."""
    if _child is not None and items:
        _child.ask(items)


def answer(kind: str, asked: Callable[[Any], bool], wait: bool = True) -> Any:
    """The child's answer to an item of ``kind`` that ``asked`` recognises (its payload),
    when it was asked and answers (waited for, unless not ``wait``); else None."""
    return None if _child is None else _child.answer(kind, asked, wait)


def answered(kind: str) -> bool:
    """Whether the child has answered every item of ``kind`` it was asked (True without a
    child: nothing is to come)."""
    return _child is None or _child.answered(kind)
