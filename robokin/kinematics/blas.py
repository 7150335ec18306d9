"""BLAS held to one thread while large thin products run (a calibration's (3N, p) arrays, the
poses' candidates): memory-bound work that helper threads slow down on a busy machine rather
than speed up (docs/speed.md)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

_controller: Any = None  # threadpoolctl's controller, made on first use (False: not installed)


@contextlib.contextmanager
def one_blas_thread(wanted: bool = True) -> Iterator[None]:
    """BLAS and LAPACK on one thread inside the block, if ``wanted``.  Small work should not
    ask: it makes no call large enough for BLAS to use threads, and the controller costs a
    start-up.  Without threadpoolctl nothing is limited."""
    global _controller
    if wanted and _controller is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:
            _controller = False
        else:
            _controller = ThreadpoolController()
    if not wanted or not _controller:
        yield
        return
    with _controller.limit(limits=1, user_api="blas"):
        yield
