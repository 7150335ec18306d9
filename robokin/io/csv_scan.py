"""One compiled pass over a CSV file's bytes, in place of the readers' separate scans.

Before a file is parsed the readers ask of its bytes whether any is a NUL (binary data), not
ASCII (then decoded as UTF-8), a CR (line ends to rewrite), a quote or a ``#`` (the csv
module's rules, comments), and how many lines there are (to size the block, and to cut
the parse into parts that two threads take in turn).  :func:`scan` answers all of them in
one pass of the kernel ``scan_words`` (robokin/io/_numba_csv.py), where it is compiled
ahead of time (:mod:`robokin.kinematics.aot`); without that build, the readers' own scans
in C (``find``, ``isascii``, numpy's count) answer, one question a pass.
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
PARTS = 16  # the parts of such a buffer, which the two threads take in turn


@dataclass(frozen=True)
class Scan:
    """What :func:`scan` found in a file's bytes: how many LF bytes there are (``lines``),
    the positions ``cuts`` (ascending) where the parse may cut the body into parts and how
    many LF bytes lie before each (``lines_before``), and whether a byte is not ASCII, a
    NUL, a CR, or a ``"`` or ``#`` (``marks``)."""

    size: int
    lines: int
    cuts: tuple[int, ...]
    lines_before: tuple[int, ...]
    non_ascii: bool
    nul: bool
    cr: bool
    marks: bool


def scan(data: Buffer | memoryview, kernels: object) -> Scan:
    """The :class:`Scan` of ``data`` by ``kernels.scan_words``: from :data:`SPLIT_FROM`
    bytes in :data:`PARTS` parts on two threads (the kernel releases the GIL), whose
    boundaries are the cuts.  The kernel reads 8-byte words at aligned addresses: the few
    bytes before the first word and after the last are looked at here."""
    chars = np.frombuffer(data, dtype=np.uint8)
    size = len(chars)
    head = min(-chars.ctypes.data % 8, size)
    words = np.frombuffer(data, dtype=np.uint64, offset=head, count=(size - head) // 8)
    tail = head + 8 * len(words)
    parts = PARTS if size >= SPLIT_FROM else 1
    edges = [len(words) * k // parts for k in range(parts + 1)]
    counts = np.zeros((parts, SCANNED), dtype=np.int64)

    def run(k: int) -> None:
        if kernels.scan_words(words, edges[k], edges[k + 1], counts[k]) != 0:  # type: ignore[attr-defined]
            raise AssertionError("scan_words refused its arguments")

    in_parts(run, parts, parts > 1)
    rest = chars[:head].tobytes() + chars[tail:].tobytes()  # at most 14 bytes
    either = [bool(counts[:, k].any()) for k in range(SCANNED)]
    before = chars[:head].tobytes().count(b"\n") + np.cumsum(counts[:, 0])
    return Scan(
        size=size,
        lines=int(counts[:, 0].sum()) + rest.count(b"\n"),
        cuts=tuple(head + 8 * edge for edge in edges[1:-1]),
        lines_before=tuple(int(count) for count in before[:-1]),
        non_ascii=either[1] or not rest.isascii(),
        nul=either[2] or b"\0" in rest,
        cr=either[3] or b"\r" in rest,
        marks=either[4] or b'"' in rest or b"#" in rest,
    )


def as_bytes(data: Buffer) -> bytes:
    """``data`` as bytes: itself, or a copy of the mapped file."""
    return data if isinstance(data, bytes) else data[:]


def in_parts(run: Callable[[int], None], parts: int, two: bool) -> None:
    """``run(0)`` … ``run(parts − 1)``: with ``two`` and more than one part, this thread and
    one other take the parts in turn from one queue (the kernels release the interpreter's
    lock: on a shared machine, where one thread may get less of its core, the other then
    takes more of the parts instead of waiting for it), else one after the other here.  An
    error of either thread's part is raised here, once both have stopped."""
    if not (two and parts > 1):
        for k in range(parts):
            run(k)
        return
    queue = iter(range(parts))  # a C iterator: each next() is atomic under the GIL
    failures: list[BaseException] = []

    def take_turns() -> None:
        try:
            for k in queue:
                run(k)
        except BaseException as exc:  # raised by the caller's thread, below
            failures.append(exc)

    other = threading.Thread(target=take_turns, name="robokin-csv")
    other.start()
    take_turns()
    other.join()
    if failures:
        raise failures[0]
