"""One compiled pass over a CSV file's bytes, in place of the readers' separate scans.

Before a file is parsed the readers ask of its bytes whether any is a NUL (binary data), not
ASCII (then decoded as UTF-8), a CR (line ends to rewrite), a quote or a ``#`` (the csv
module's rules, comments), and how many lines there are (to size the block, and to split
the parse between two threads).  :func:`scan` answers all of them in one pass of the kernel
``scan_words`` (robokin/io/_numba_csv.py), where it is compiled ahead of time
(:mod:`robokin.kinematics.aot`); without that build, the readers' own scans in C (``find``,
``isascii``, numpy's count) answer, one question a pass.
"""

from __future__ import annotations

import mmap
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# A file's bytes: read (bytes), or mapped (robokin.io.files.map_input), which a reader
# that needs bytes' own methods copies (:func:`as_bytes`)
Buffer = bytes | mmap.mmap

SCANNED = 5  # the counts scan_words gives (robokin/io/_numba_csv.py, its SCANNED)
SPLIT_FROM = 1 << 20  # [bytes] a buffer from this size is scanned on two threads


@dataclass(frozen=True)
class Scan:
    """What :func:`scan` found in a file's bytes: how many LF bytes there are (``lines``),
    and how many before ``middle`` (a position near the middle, where the parse may split
    the body between two threads), and whether a byte is not ASCII, a NUL, a CR, or a
    ``"`` or ``#`` (``marks``)."""

    size: int
    lines: int
    middle: int
    lines_before: int
    non_ascii: bool
    nul: bool
    cr: bool
    marks: bool


def scan(data: Buffer | memoryview, kernels: object) -> Scan:
    """The :class:`Scan` of ``data`` by ``kernels.scan_words``, on two threads from
    :data:`SPLIT_FROM` bytes (the kernel releases the GIL).  The kernel reads 8-byte words
    at aligned addresses: the few bytes before the first word and after the last are
    looked at here."""
    chars = np.frombuffer(data, dtype=np.uint8)
    size = len(chars)
    head = min(-chars.ctypes.data % 8, size)
    words = np.frombuffer(data, dtype=np.uint64, offset=head, count=(size - head) // 8)
    tail = head + 8 * len(words)
    half = len(words) // 2
    counts = np.zeros((2, SCANNED), dtype=np.int64)

    def run(k: int) -> None:
        first, stop = (0, half) if k == 0 else (half, len(words))
        if kernels.scan_words(words, first, stop, counts[k]) != 0:  # type: ignore[attr-defined]
            raise AssertionError("scan_words refused its arguments")

    in_parts(run, 2, size >= SPLIT_FROM)
    rest = chars[:head].tobytes() + chars[tail:].tobytes()  # at most 14 bytes
    either = [bool(counts[:, k].any()) for k in range(SCANNED)]
    return Scan(
        size=size,
        lines=int(counts[:, 0].sum()) + rest.count(b"\n"),
        middle=head + 8 * half,
        lines_before=int(counts[0, 0]) + chars[:head].tobytes().count(b"\n"),
        non_ascii=either[1] or not rest.isascii(),
        nul=either[2] or b"\0" in rest,
        cr=either[3] or b"\r" in rest,
        marks=either[4] or b'"' in rest or b"#" in rest,
    )


def as_bytes(data: Buffer) -> bytes:
    """``data`` as bytes: itself, or a copy of the mapped file."""
    return data if isinstance(data, bytes) else data[:]


def in_parts(run: Callable[[int], None], parts: int, two: bool) -> None:
    """``run(0)`` … ``run(parts − 1)`` (one or two parts): with ``two`` and two parts,
    ``run(0)`` on another thread beside ``run(1)`` on this one (the kernels release the
    interpreter's lock), else one after the other here."""
    if two and parts == 2:
        other = threading.Thread(target=run, args=(0,), name="robokin-csv")
        other.start()
        run(1)
        other.join()
        return
    for k in range(parts):
        run(k)
