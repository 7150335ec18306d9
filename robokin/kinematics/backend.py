"""Which backend runs a batch (compiled numba kernels or numpy), and on how many threads.

``backend=`` (or the environment variable ``ROBOKIN_BACKEND``) is ``"auto"`` (the default),
``"numba"`` or ``"numpy"``.  Importing numba and loading its cached machine code is a cost
paid once per process, larger than numpy's time for a one-shot command (docs/speed.md has
the figures), so ``"auto"`` rents before it buys: it runs numpy until this process has put
:data:`LOAD_AFTER` joint-configurations (configurations × joints, about as much numpy time
as the load costs) through numpy, then loads numba **on a background thread** while the
calls go on running numpy, and runs numba from the first call after the load has finished.
No call waits for the load, and the load holds the GIL in short bursts only
(:mod:`robokin.kinematics._quiet_load`): a process sees no stall when the backend switches.
:func:`preload` starts the load at once (a command that knows its work will want numba,
before it reads its file).  Both backends compute the same results (the tests hold them to
each other and to Pinocchio); which one runs a given call under ``"auto"`` depends on when
the load finished, and :func:`steady` keeps one backend for the length of a computation made
of several batches (a calibration's fit: its result then does not depend on when the switch
came).  A process that has loaded the kernels already (a call with ``backend="numba"``) runs
numba for every batch.  The first process on a machine to use a kernel compiles it instead
(seconds, on the loading thread too); ``cache=True`` keeps the machine code beside the
module, or under ``NUMBA_CACHE_DIR`` when that is set.

Large batches (from :data:`PARALLEL_MIN` configurations) may be split into contiguous slices
run on :func:`threads` threads: the numba kernels release the GIL (``nogil=True``), and the
results are the same to the bit as on one thread.  Whether that pays depends on how busy the
other cores are, so unless ``ROBOKIN_THREADS`` sets the number of threads, a process times
its large batches on all the cores it may use and on one, by kind of batch and size, runs the
faster way, and tries the other again every eighth batch.  numpy runs on one thread.
"""

from __future__ import annotations

import collections
import contextlib
import itertools
import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor

from robokin.errors import RobokinError
from robokin.kinematics import aot
from robokin.kinematics._quiet_load import (
    Pacer,
    no_collections,
    pacing,
    preopen_llvmlite,
    unpaced_compiles,
)

log = logging.getLogger(__name__)

LOAD_AFTER = 6_000_000  # joint-configurations through numpy after which "auto" loads numba
PARALLEL_MIN = 32768  # configurations from which a numba batch is split across threads
BACKENDS = ("auto", "numba", "numpy")
BACKEND_ENV = "ROBOKIN_BACKEND"
THREADS_ENV = "ROBOKIN_THREADS"
LOAD_SWITCH_INTERVAL = 0.0001  # [s] the interpreter's switch interval while numba loads
LOAD_BURST = 0.001  # [s] the paced loader's longest run between pauses
LOAD_PAUSE = 0.001  # [s] the paced loader's pause after each burst

_kernels: aot.Kernels | None = None  # the compiled kernels, once this process runs them
_module: aot.Kernels | None = None  # the compiled kernels, once imported (by any thread)
_kernels_error: str | None = None  # why numba could not be imported, once it was tried
_import_lock = threading.Lock()  # one import attempt at a time (the loader, a caller)
_start_lock = threading.Lock()  # one background load (never held while importing)
_loader: threading.Thread | None = None  # the background load, once started
_pacer: Pacer | None = None  # what paces the background load, when "auto" started it
_warmers: list[Callable[[], object]] = []  # what loads each kernel's machine code
_held = threading.local()  # .backend: what "auto" gives this thread inside steady()
# The calibration's kernels (joint_trig, tool_positions, the residuals' normal equations) are
# about as fast in numpy as compiled: at 10⁶ samples numba saves 0.15 s of a 0.6 s fit, less
# than loading it costs (docs/benchmarks.md), so their numpy work counts a fifth.
FIT_WEIGHT = 0.2
_numpy_work = 0.0  # joint-configurations this process has run through numpy under "auto"
_pool: tuple[ThreadPoolExecutor, int] | None = None  # the helper threads, how many
# [s] per configuration of the last large batches, by (kind, size class, threads)
_paces: dict[tuple[object, int, int], collections.deque[float]] = {}
_large_batches = 0  # large batches whose threads were chosen by measurement


def _import_kernels() -> aot.Kernels | None:
    """The compiled kernels' module, imported on the first call (by whichever thread comes
    first; another waits for that attempt), or None when numba cannot be imported (said
    once, at debug)."""
    global _module, _kernels_error
    if _module is None and _kernels_error is None:
        with _import_lock:
            if _module is None and _kernels_error is None:
                try:
                    _module = aot.module("robokin.kinematics._numba")
                except ImportError as exc:
                    log.debug("numba is not available (%s): batched kinematics use numpy", exc)
                    _kernels_error = str(exc) or type(exc).__name__
    return _module


def _numba_kernels() -> aot.Kernels | None:
    """The compiled kernels, or None when numba cannot be imported; from then on this
    process runs them under "auto" (the background loader's own calls aside)."""
    global _kernels
    module = _import_kernels()
    if module is not None and threading.current_thread() is not _loader:
        _kernels = module
    return module


def _compiled() -> aot.Kernels:
    """The compiled kernels, once :func:`resolve_backend` has chosen ``"numba"`` (it loads
    them, and chooses numba only when they load)."""
    kernels = _numba_kernels()
    if kernels is None:
        raise RobokinError(f"numba is not available ({_kernels_error})")
    return kernels


def numba_available() -> bool:
    """Whether the compiled backend can run (imports numba on the first call)."""
    return _numba_kernels() is not None


def numba_loaded() -> bool:
    """Whether this process runs the compiled kernels under "auto" (without loading them)."""
    return _kernels is not None


def on_load(warm: Callable[[], object]) -> None:
    """Registers ``warm``, run by the background load after numba's import: it calls some
    compiled kernels on a tiny batch, with the argument types of the real calls, so that
    their machine code is loaded (or compiled) off the calling path.  An error in it is
    logged at debug; the kernel then loads on its first real call."""
    _warmers.append(warm)


def preload() -> None:
    """Starts loading the compiled kernels on a background thread, for "auto" to use from
    the first call after the load has finished, as if this process had done
    :data:`LOAD_AFTER` work already.  Nothing happens when ``ROBOKIN_BACKEND`` is
    ``numpy``, or the load has started, or numba is known not to import.  The kernels
    loaded are those of the modules that have registered (:func:`on_load`) by the time the
    load gets to them: call it as :func:`robokin.kinematics.batch.preload`, which has."""
    _start_load(paced=False)


def load_for(work: float) -> None:
    """Before a computation of about ``work`` joint-configurations of numpy time (weighted as
    :func:`resolve_backend` counts them): when that alone pays for numba's load, the load is
    started if it has not been and waited for, so that the computation runs compiled from
    its start (a single large fit, where running numpy until the load finishes would cost
    more than the wait; repeated small calls never wait).  A paced load under way goes on
    unpaced."""
    if work < LOAD_AFTER or _kernels is not None or os.environ.get(BACKEND_ENV) == "numpy":
        return
    _start_load(paced=False)
    with _start_lock:  # the loader and its pacer, as started together
        loader, pacer = _loader, _pacer
    if loader is not None and loader is not threading.current_thread():
        if pacer is not None:
            pacer.stop()  # a paced load started among calls: flat out, now that we wait
        loader.join()


def _start_load(paced: bool) -> None:
    """:func:`preload`; ``paced``: the loader pauses :data:`LOAD_PAUSE` after each
    :data:`LOAD_BURST` of running, leaving most of the GIL to calls running meanwhile (the
    load started by ``"auto"`` itself, among calls; an explicit preload runs flat out)."""
    global _numpy_work, _loader, _pacer
    if os.environ.get(BACKEND_ENV) == "numpy" or _built_ahead():
        return
    _numpy_work = max(_numpy_work, LOAD_AFTER)
    with _start_lock:  # held for a moment only: never while importing
        if _loader is None and _kernels is None and _kernels_error is None:
            _pacer = Pacer(LOAD_BURST, LOAD_PAUSE) if paced else None
            _loader = threading.Thread(target=_load, args=(_pacer,), name="robokin-numba-load",
                                       daemon=True)  # fmt: skip
            _loader.start()


def _load(pacer: Pacer | None) -> None:
    """The background load: numba's import, then every registered warm-up; with a
    ``pacer``, the thread sleeps :data:`LOAD_PAUSE` after each :data:`LOAD_BURST` of
    running (until :func:`load_for` stops it).  Most of the load is Python holding the GIL,
    which a caller's numpy gives up at every large operation and then waits up to the
    switch interval to get back: the interval is shortened while the load runs
    (docs/speed.md, "No stalls"), and set back after it unless changed meanwhile.  The
    garbage collector waits for the load's end (:func:`no_collections`), and llvmlite's
    library is opened without the GIL (:func:`preopen_llvmlite`); a compile (a cache miss)
    stops the pacer (:func:`unpaced_compiles`)."""
    before = sys.getswitchinterval()
    sys.setswitchinterval(min(before, LOAD_SWITCH_INTERVAL))
    during = sys.getswitchinterval()  # as stored (in whole microseconds)
    try:
        with no_collections() as keep, pacing(pacer):
            if _kernels_error is None and _module is None:
                preopen_llvmlite()
            if _import_kernels() is None:
                return
            keep()  # numba's modules live as long as the process: frozen after the load
            with unpaced_compiles(pacer):
                warm_up()
    finally:
        if sys.getswitchinterval() == during:
            sys.setswitchinterval(before)


def warm_up() -> None:
    """Every registered warm-up, with any registered meanwhile (a module imported)."""
    done = 0
    while done < len(_warmers):
        try:
            _warmers[done]()
        except Exception as exc:  # a warm-up's failure is the real call's to report
            log.debug("loading a compiled kernel ahead failed (%s)", exc)
        done += 1


def _built_ahead() -> bool:
    """Whether the DH kernels are built ahead of time (:mod:`robokin.kinematics.aot`):
    then they need no load, and "auto" runs them from the first batch."""
    built = aot.built()
    return built is not None and "robokin.kinematics._numba" in built


def _loading() -> bool:
    loader = _loader
    return loader is not None and loader.is_alive()


def _auto() -> str:
    """What "auto" runs now, counting nothing: numba once this process has loaded the
    kernels and done :data:`LOAD_AFTER` work (or asked for them: :func:`preload`)."""
    global _kernels
    if _kernels is None and _built_ahead():
        _kernels = _import_kernels()  # nothing to load (aot): every batch, from the first
    if _kernels is None and _numpy_work >= LOAD_AFTER and _module is not None and not _loading():
        _kernels = _module  # the load has finished: from here on, every batch
    return "numpy" if _kernels is None else "numba"


@contextlib.contextmanager
def steady() -> Iterator[None]:
    """Inside the block, "auto" gives every batch of this thread the backend it would give
    at the block's start (the work is still counted, and a load may still start or finish,
    for the batches after the block): a computation of many batches, such as a fit, runs
    on one backend from start to end.  Nested blocks keep the outermost's."""
    if getattr(_held, "backend", None) is not None:
        yield
        return
    _held.backend = _auto()
    try:
        yield
    finally:
        _held.backend = None


def resolve_backend(
    backend: str | None = None, n: int | None = None, joints: int = 1, weight: float = 1.0
) -> str:
    """The backend that runs a batch of ``n`` configurations: ``"numba"`` or ``"numpy"``.

    ``backend`` None reads ``ROBOKIN_BACKEND`` (default ``"auto"``).  Under ``"auto"``, a
    batch that goes to numpy counts ``weight × n × joints`` towards :data:`LOAD_AFTER`
    (module docstring): ``weight`` is what numba would save of that batch's numpy time,
    relative to ``fk_batch`` (:data:`FIT_WEIGHT` for the calibration's kernels); past it,
    the background load starts, and batches run numba once it has finished (inside
    :func:`steady`, after the block).  ``"auto"`` runs numpy when numba cannot be imported.
    Raises :class:`RobokinError` for a name not in :data:`BACKENDS`, and for ``"numba"``
    when numba cannot be imported.
    """
    global _numpy_work
    source = "backend"
    if backend is None:
        backend, source = os.environ.get(BACKEND_ENV, "") or "auto", BACKEND_ENV
    if backend not in BACKENDS:
        raise RobokinError(
            f"{source} must be one of {', '.join(BACKENDS)}, got {backend!r}", value=backend
        )
    if backend == "numpy":
        return "numpy"
    if backend == "auto" and threading.current_thread() is _loader:
        backend = "numba"  # the background load's warm-ups
    elif backend == "auto":
        chosen, held = _auto(), getattr(_held, "backend", None)
        if chosen == "numpy":
            if _numpy_work >= LOAD_AFTER:
                _start_load(paced=True)
            else:
                _numpy_work += (n or 0) * joints * weight
        return held or chosen
    if _numba_kernels() is not None:
        return "numba"
    raise RobokinError(
        f"{source} is 'numba' but numba cannot be imported ({_kernels_error}); install"
        " numba, or choose auto or numpy",
        value=backend,
    )


def threads() -> int:
    """Threads for a large numba batch: ``ROBOKIN_THREADS``, else the cores this process
    may use.  Raises :class:`RobokinError` when the variable is not a positive integer."""
    text = os.environ.get(THREADS_ENV, "")
    if text:
        try:
            count = int(text)
        except ValueError:
            count = 0
        if count < 1:
            raise RobokinError(f"{THREADS_ENV} must be a positive integer, got {text!r}",
                               value=text)  # fmt: skip
        return count
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _thread_count(N: int, key: object) -> int:
    """Threads for a batch of ``N`` configurations of kind ``key``: one below
    :data:`PARALLEL_MIN`; ``ROBOKIN_THREADS`` when it is set; else all the cores or one,
    whichever this process has measured the faster for batches of that kind and size (each
    tried first, the slower one again every eighth batch)."""
    if N < PARALLEL_MIN:
        return 1
    count = threads()
    if count <= 1 or os.environ.get(THREADS_ENV):
        return count
    global _large_batches
    _large_batches += 1
    times = [_paces.get((key, N.bit_length(), c)) for c in (count, 1)]
    if times[0] is None or times[1] is None:
        return count if times[0] is None else 1
    faster, slower = (count, 1) if _median(times[0]) <= _median(times[1]) else (1, count)
    return slower if _large_batches % 8 == 0 else faster


def _median(values: Iterable[float]) -> float:
    """The median of a few paces.  Not :func:`statistics.median`: importing that module
    (fractions, decimal) cost the batch that first compared two paces 4 ms, three times a
    warm batch of 10⁵ configurations (docs/speed.md, "No stalls")."""
    ordered = sorted(values)
    middle = len(ordered) // 2
    return ordered[middle] if len(ordered) % 2 else (ordered[middle - 1] + ordered[middle]) / 2


_SLICES = 16  # slices of a large batch (fewer when each would be under PARALLEL_MIN / 8)


def in_slices(N: int, run: Callable[[int, int], object], key: object = None) -> None:
    """``run(start, stop)`` over ``range(N)``: one call, or contiguous slices on threads.

    A large batch is cut into :data:`_SLICES` slices, which the calling thread and
    ``threads() - 1`` pool threads take in turn from one queue: on a shared machine one
    thread may be descheduled, and the others then take its share instead of waiting for it.
    ``key`` names the kind of work, for :func:`_thread_count`'s measurements.
    """
    count = _thread_count(N, key)
    start = time.perf_counter()
    busy = _run_slices(N, run, count)
    if N >= PARALLEL_MIN:
        size = N.bit_length()
        paces = _paces.setdefault((key, size, count), collections.deque(maxlen=5))
        paces.append((time.perf_counter() - start) / N)
        if busy is not None and not _paces.get((key, size, 1)):
            # the slices' own processor time is what one thread would have taken: a first
            # estimate of its pace, in place of a whole batch run on one thread to learn it
            _paces[key, size, 1] = collections.deque([busy / N], maxlen=5)


def _run_slices(N: int, run: Callable[[int, int], object], count: int) -> float | None:
    """The slices of ``range(N)`` run on ``count`` threads; on several, the seconds of
    processor time they took, summed over the threads (else None)."""
    if N < PARALLEL_MIN:
        run(0, N)
        return None
    # The same slices whatever the thread count, so that a result summed slice by slice
    # (a Gram, a blocked QR) has the same bits on one thread as on several
    step = max(PARALLEL_MIN // 8, -(-N // _SLICES))
    slices = list(itertools.pairwise([*range(0, N, step), N]))
    if count <= 1:
        for a, b in slices:
            run(a, b)
        return None
    global _pool
    if _pool is None or _pool[1] < count - 1:
        if _pool is not None:
            _pool[0].shutdown(wait=False)  # its threads end once idle
        _pool = ThreadPoolExecutor(count - 1, thread_name_prefix="robokin-batch"), count - 1
    # a C iterator: each next() is atomic under the GIL, so the threads share it safely
    queue = iter(slices)

    busy: list[float] = []

    def take_turns() -> None:
        begin = time.thread_time()
        try:
            for a, b in queue:
                run(a, b)
        finally:
            busy.append(time.thread_time() - begin)

    helpers = [_pool[0].submit(take_turns) for _ in range(count - 1)]
    failure: BaseException | None = None
    own_failed = False
    try:
        take_turns()
    except BaseException:
        own_failed = True
        raise
    finally:
        for helper in helpers:
            # a helper not started yet (on a busy machine a thread can take milliseconds to
            # wake) has nothing left to do; the running ones are all waited for, so that no
            # slice still writes into the caller's arrays once this returns or raises: first
            # yielding the core for a moment (a slice that is about to end is not worth
            # sleeping for: waking would take as long again), then blocking
            if not helper.cancel():
                deadline = time.perf_counter() + 0.002
                while not helper.done() and time.perf_counter() < deadline:
                    os.sched_yield()
                error = helper.exception()  # blocks until the helper is done
                if failure is None and error is not None:
                    failure = error
        if failure is not None and not own_failed:
            raise failure  # a helper's slice failed (the caller's own error goes first)
    return sum(busy)


def compiled_chain() -> aot.Kernels:
    """The general chain's compiled kernel (:mod:`robokin.kinematics._numba_chain`), once
    :func:`resolve_backend` has chosen ``"numba"``."""
    _compiled()  # numba imports (or the reason it does not is raised)
    return aot.module("robokin.kinematics._numba_chain")
