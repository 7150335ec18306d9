"""What keeps numba's background load (:mod:`robokin.kinematics.backend`) from holding the
GIL for long stretches, which a call running meanwhile waits out (docs/speed.md, "No
stalls").

Three things did (docs/speed.md has the measurements): the cyclic garbage collector's full
passes, which numba's import sets off (it makes most of the process's objects) and which
scan every object in the process in one go (:func:`no_collections` keeps them away); long
stretches of Python with no pause in them (a module body, a kernel's cache load), during
which a call whose numpy gives up the GIL at every operation waits to get it back each
time (:func:`pacing` bounds them); and the ``dlopen`` of llvmlite's large shared library,
which ``ctypes.CDLL`` makes holding the GIL (:func:`preopen_llvmlite` makes it without).
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import gc
import importlib.util
import os
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType


@contextlib.contextmanager
def no_collections() -> Iterator[Callable[[], None]]:
    """The cyclic garbage collector off for the block when it was on (when it was off, as
    in a command, ``robokin.cli``, nothing changes).  The block calls the function it is
    given once what it has made will live as long as the process (numba's modules, types
    and registries); the block's end then freezes (:func:`gc.freeze`) every object the
    process holds before the collector comes back on, so that no later pass scans them
    (unfrozen, the first full pass after the block would scan them all in one go: as long
    a hold of the GIL as the ones the block kept away).  The price: reference cycles that
    became garbage during the block stay until the process exits, where they are freed
    (docs/speed.md: a few hundred objects, after a load).  Without the call, the block
    only pauses the collector."""
    paused = gc.isenabled()
    kept = False

    def keep() -> None:
        nonlocal kept
        kept = True

    if paused:
        gc.disable()
    try:
        yield keep
    finally:
        if paused:
            if kept:
                gc.freeze()
                _thaw_at_exit()
            gc.enable()


_thawing = False  # whether the process unfreezes its objects at exit


def _thaw_at_exit() -> None:
    """Unfreezes the frozen objects when the process exits (once registered), so that the
    collection at exit frees the cycles among them as it would have: their finalisers run,
    and an extension that counts its objects at exit finds none left over."""
    global _thawing
    if not _thawing:
        atexit.register(gc.unfreeze)
        _thawing = True


def llvmlite_library() -> Path | None:
    """The path of llvmlite's shared library, as ``llvmlite.binding`` will open it, without
    importing llvmlite; None when it or numba is not installed (or on Windows)."""
    if os.name == "nt":
        return None
    try:
        spec = importlib.util.find_spec("llvmlite")
        numba = importlib.util.find_spec("numba")
    except (ImportError, ValueError):
        return None
    if spec is None or spec.origin is None or numba is None:
        return None
    name = "libllvmlite.dylib" if sys.platform == "darwin" else "libllvmlite.so"
    path = Path(spec.origin).parent / "binding" / name
    return path if path.is_file() else None


def preopen_llvmlite() -> int | None:
    """Opens llvmlite's shared library through libc's ``dlopen`` called as a foreign
    function (ctypes releases the GIL around it), with the flags ``ctypes.CDLL`` uses, so
    that llvmlite's own ``ctypes.CDLL`` of the same file later finds it loaded and returns
    at once.  The handle (``ctypes.CDLL(path)._handle`` is the same one), or None when
    there is nothing to open or it failed (llvmlite then opens it itself, as before)."""
    path = llvmlite_library()
    if path is None:
        return None
    try:
        dlopen = ctypes.CDLL(None).dlopen
    except (OSError, AttributeError):
        return None
    dlopen.restype = ctypes.c_void_p
    dlopen.argtypes = (ctypes.c_char_p, ctypes.c_int)
    handle: int | None = dlopen(os.fsencode(path), os.RTLD_NOW | os.RTLD_LOCAL)
    return handle or None


class Pacer:
    """A trace function (:func:`sys.settrace`: called at each Python function call of the
    thread that sets it, and tracing nothing further, it costs less than a profile
    function, called at every call and return of Python and C functions alike) that
    sleeps ``pause`` [s] once ``burst`` [s] have passed since it last woke: the thread then
    holds the GIL for at most about ``burst`` at a time, however long a stretch of Python
    it runs (a module body, a cache load), and the other threads have it the rest.
    ``pauses``: how many it has made."""

    def __init__(self, burst: float, pause: float) -> None:
        self.burst, self.pause = burst, pause
        self.awake = time.perf_counter()
        self.pauses = 0
        self.stopped = False
        self.pauses_at_stop = 0

    def __call__(self, frame: FrameType, event: str, arg: object) -> None:  # no local trace
        if self.stopped:
            sys.settrace(None)  # this thread runs flat out from here
        elif time.perf_counter() - self.awake > self.burst:
            time.sleep(self.pause)
            self.pauses += 1
            self.awake = time.perf_counter()

    def stop(self) -> None:
        """No more pauses (from any thread: one that now waits for the paced one to end);
        the paced thread drops the trace function at its next call."""
        self.pauses_at_stop = self.pauses
        self.stopped = True


@contextlib.contextmanager
def pacing(pacer: Pacer | None) -> Iterator[None]:
    """This thread paced by ``pacer`` inside the block (nothing changes when it is None).
    Its trace function is set back after: a debugger's or a coverage tool's, on this
    thread, is suspended for the block."""
    if pacer is None:
        yield
        return
    before = sys.gettrace()
    sys.settrace(pacer)
    try:
        yield
    finally:
        sys.settrace(before)


@contextlib.contextmanager
def unpaced_compiles(pacer: Pacer | None) -> Iterator[None]:
    """Inside the block, numba's first compile on any thread (a cache miss: the first
    process after an install, or after a kernel's file changed) stops ``pacer``: compiling
    is tens of seconds of call-heavy Python, which the trace function slows several times
    over and the pauses halve again (docs/speed.md), while the calls meanwhile run slower
    for that long in any case.  A cache hit, the usual load, stays paced.  Call it once
    numba is imported."""
    if pacer is None:
        yield
        return
    from numba.core import event

    class StopPacing(event.Listener):
        def on_start(self, _: object) -> None:
            if pacer is not None:
                pacer.stop()

        def on_end(self, _: object) -> None:
            pass

    with event.install_listener("numba:compile", StopPacing()):
        yield
