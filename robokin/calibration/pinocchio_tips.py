"""Tip poses of a URDF's text by Pinocchio, in this process or in a child process started ahead.

The read-back (:mod:`robokin.calibration.readback`) holds every written URDF to the fit with
Pinocchio, an independent reader.  Importing Pinocchio holds the interpreter's lock nearly
all the time (loading its libraries, registering its classes), so a thread cannot overlap
it with the command's own Python work (docs/speed.md, "Why the calibration code does what
it does").  So ``robokin calibrate`` starts
:class:`Reader` ahead of its fit: a child Python process that imports only numpy and
Pinocchio, on the machine's other core, and later computes the tip poses of the URDFs it is
sent.  Its answers are the same numbers as this process's (the same Pinocchio calls on the
same values); any failure of it -- it cannot start, it refuses a file, it dies, it is slow --
leaves the work to this process, whose checks and messages are the read-back's own.

This module imports nothing of robokin but itself, so that the child starts quickly.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # imported where a child is started: a command without one skips them
    import subprocess

Request = tuple[str, str, str, list[str] | None, dict[str, tuple[str, float, float]], Any]
# (URDF text, base link, tip link, the chain's joint names (None: every moving joint in
# order, a table's URDF), its mimic joints (:func:`mimics`), joint values (N, n))

WAIT = 30.0  # [s] the longest the command waits for the child's answers
# [bytes] of measurements from which the command's own work before the read-back outlasts
# the child's start-up (docs/speed.md, "Why the calibration code does what it does"); with
# less, it would wait for the child
CHILD_FROM = 4 << 20


def resolve_followers(
    direct: dict[str, tuple[str, float, float]], model: Any, ids: Sequence[int]
) -> dict[int, tuple[int, float, float]]:
    """The mimic joints among ``direct`` (:func:`mimics`) that follow a joint of the chain
    (Pinocchio's joint ids ``ids``, in ``q``'s column order): Pinocchio's joint id → (the
    leader's column in ``q``, multiplier, offset)."""
    column = {model.names[j]: k for k, j in enumerate(ids)}
    direct = {name: rule for name, rule in direct.items() if model.existJointName(name)}
    out = {}
    for name, (leader, factor, offset) in direct.items():
        seen = {name}
        while leader not in column and leader in direct and leader not in seen:
            seen.add(leader)  # a follower of a follower: it moves with the first leader
            up, up_factor, up_offset = direct[leader]
            leader, factor, offset = up, factor * up_factor, factor * up_offset + offset
        if leader in column:
            out[model.getJointId(name)] = (column[leader], factor, offset)
    return out


def joint_ids(model: Any, names: Sequence[str] | None) -> list[int]:
    """Pinocchio's ids of the chain's joints ``names`` (None: every joint in order)."""
    if names is None:
        return list(range(1, model.njoints))
    return [model.getJointId(name) for name in names]


def fits(model: Any, ids: Sequence[int], n: int) -> bool:
    """Whether ``ids`` are ``n`` joints of ``model`` (the fitted chain's)."""
    return len(ids) == n and all(j < model.njoints for j in ids)


def chain_tips(
    model: Any,
    base: str,
    tip: str,
    ids: Sequence[int],
    followers: dict[int, tuple[int, float, float]],
    q: Any,
) -> Any:
    """``T_base_tip`` ``(N, 4, 4)`` of Pinocchio's ``model`` at the joint values ``q``
    ``(N, n)`` of the joints ``ids`` (other joints at zero, ``followers`` moving with their
    leaders)."""
    import numpy as np
    import pinocchio as pin

    data = model.createData()
    # links: a joint may share a link's name
    base_id, tip_id = model.getFrameId(base, pin.BODY), model.getFrameId(tip, pin.BODY)
    out = np.empty((len(q), 4, 4))
    x = pin.neutral(model)
    for n, values in enumerate(q):
        moved = list(zip(ids, values, strict=True))
        moved += [(j, m * values[k] + c) for j, (k, m, c) in followers.items()]
        for j, value in moved:
            at = model.idx_qs[j]
            if model.nqs[j] == 2:  # a continuous joint: (cos, sin)
                x[at : at + 2] = np.cos(value), np.sin(value)
            else:
                x[at] = value
        pin.framesForwardKinematics(model, data, x)
        out[n] = (data.oMf[base_id].actInv(data.oMf[tip_id])).homogeneous
    return out


def _answer(request: Request) -> Any:
    """The child's answer to one request: the tip poses, or None where this process would
    raise (it then says why)."""
    import pinocchio as pin

    text, base, tip, names, direct, q = request
    try:
        model = pin.buildModelFromXML(text)
    except Exception:  # urdfdom's reason is the read-back's to give
        return None
    ids = joint_ids(model, names)
    if not fits(model, ids, q.shape[1]):
        return None
    return chain_tips(model, base, tip, ids, resolve_followers(direct, model, ids), q)


def serve() -> None:
    """The child's work: import Pinocchio, then answer the list of requests on standard
    input with the list of answers on standard output (pickled)."""
    import pickle

    import numpy  # noqa: F401 (first, as Pinocchio imports it)
    import pinocchio  # noqa: F401

    requests = pickle.load(sys.stdin.buffer)
    answers = [_answer(r) for r in requests]
    sys.stdout.buffer.write(pickle.dumps(answers, protocol=pickle.HIGHEST_PROTOCOL))
    sys.stdout.buffer.flush()


# The child: without site's start-up (its .pth files, an editable install's finder), on this
# process's own module path, given as its arguments
_CHILD = "import sys; sys.path[:] = sys.argv[1:]; from robokin.calibration.pinocchio_tips import serve; serve()"  # noqa: E501


def _child_path() -> list[str]:
    """The child's module path: this process's, with the folder robokin is imported from
    first (an editable install finds it by a hook that ``-S`` leaves out)."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return [root, *(p for p in sys.path if p and p != root)]


class Reader:
    """A child process that imports Pinocchio now and answers requests later
    (:meth:`ask`, then :meth:`tips`); :meth:`close` ends it if it is still running."""

    def __init__(self, start: bool = True) -> None:
        self._process: subprocess.Popen[bytes] | None = None
        self._asked: list[Request] = []
        self._thread: threading.Thread | None = None
        self._answers: list[Any] | None = None
        if not start:
            return
        import subprocess

        with contextlib.suppress(Exception):  # no child: this process reads the files
            self._process = subprocess.Popen(
                [sys.executable, "-S", "-c", _CHILD, *_child_path()],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
            )  # fmt: skip

    @property
    def running(self) -> bool:
        return self._process is not None

    def ask(self, requests: Sequence[Request]) -> None:
        """Send ``requests`` (once); their answers are read on a thread of their own."""
        if self._process is None or self._thread is not None:
            return
        import pickle

        self._asked = list(requests)
        data = pickle.dumps(self._asked, protocol=pickle.HIGHEST_PROTOCOL)
        self._thread = threading.Thread(target=self._exchange, args=(data,), daemon=True,
                                        name="robokin-pinocchio-child")  # fmt: skip
        self._thread.start()

    def _exchange(self, data: bytes) -> None:
        import pickle

        process = self._process
        assert process is not None
        with contextlib.suppress(Exception):
            out, _ = process.communicate(data, timeout=WAIT)
            answers = pickle.loads(out) if process.returncode == 0 else None
            if isinstance(answers, list) and len(answers) == len(self._asked):
                self._answers = answers

    def tips(self, text: str, q: Any) -> Any:
        """The child's tip poses for a request asked with this ``text`` and ``q``, or None
        (not asked, or no answer)."""
        import numpy as np

        if self._thread is None:
            return None
        self._thread.join(WAIT)
        for request, answer in zip(self._asked, self._answers or (), strict=False):
            if request[0] == text and np.array_equal(request[5], q) and answer is not None:
                return answer
        return None

    def close(self) -> None:
        """End the child, if it still runs."""
        process, self._process = self._process, None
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


def import_ahead() -> None:
    """Starts importing Pinocchio, which reads every written URDF back, on a background
    thread: a command that will write one calls this before its long stage (the fit, once
    its input has been read: a bad file's error does not wait for the import), whose array
    work releases the GIL, so the import (most of it loading its libraries) runs beside it
    instead of after; the read-back's own import then finds it done, or waits for it
    (Python's import lock)."""
    if "pinocchio" not in sys.modules:
        threading.Thread(target=_import_pinocchio, name="robokin-pinocchio-import",
                         daemon=True).start()  # fmt: skip


def _import_pinocchio() -> None:
    # a failure is the read-back's to report: it imports Pinocchio again
    with contextlib.suppress(Exception):
        import pinocchio  # noqa: F401


_reader: Reader | None = None  # the child process that reads the URDFs, while one runs


def core_free() -> bool:
    """Whether a processor is idle now, for a child to run on: fewer tasks running than
    processors (Linux's ``/proc/loadavg``, whose count includes this process); False where
    the system does not say."""
    try:
        with open("/proc/loadavg", encoding="ascii") as file:
            running = int(file.read().split()[3].split("/")[0])
    except (OSError, ValueError, IndexError):
        return False
    return running < (os.cpu_count() or 1)


def worth_a_child(paths: Sequence[str | None]) -> bool:
    """Whether the read-back is better done by a child process (:class:`Reader`) for a
    command reading the measurement files ``paths``: they hold :data:`CHILD_FROM` bytes or
    more, and a processor is idle (on a busy machine the child would only take the
    command's own processor)."""
    size = 0
    for path in paths:
        with contextlib.suppress(OSError, TypeError):
            size += os.path.getsize(path) if path is not None else 0
    return size >= CHILD_FROM and core_free()


@contextlib.contextmanager
def start_reader(child: bool = True) -> Iterator[None]:
    """While the block runs, a child process imports Pinocchio (:class:`Reader`), and the
    URDFs the read-back sends ahead (:func:`ask`) are read there; without ``child``, or
    where it cannot start, nothing starts here (the command calls :func:`import_ahead` once
    its input is read).  A command that will write a URDF enters this first thing; the
    child ends with the block."""
    global _reader
    reader = Reader(start=child)
    previous, _reader = _reader, reader
    try:
        yield
    finally:
        _reader = previous
        reader.close()


def reading_ahead() -> bool:
    """Whether a child process started by :func:`start_reader` runs."""
    return _reader is not None and _reader.running


def ask(requests: Sequence[Request]) -> None:
    """Send ``requests`` to the child process, if one runs (and they are not empty)."""
    if _reader is not None and requests:
        _reader.ask(requests)


def asked_tips(text: str, q: Any) -> Any:
    """The child's tip poses of the URDF ``text`` at ``q``, when they were asked for and it
    answered; else None."""
    return None if _reader is None else _reader.tips(text, q)
