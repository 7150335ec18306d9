"""Reading and writing files safely.

Inputs are read by :func:`read_input`: only regular files, and only up to a size limit, so a
FIFO with no writer or ``/dev/zero`` is refused instead of hanging or filling the memory;
:func:`map_input` refuses the same, and maps a large file into memory instead of copying it.
Outputs are written by :func:`atomic_write_all` so that a reader never sees half of one: a
regular file is replaced by a rename, a symbolic link is written through (its target is
replaced), a character device or a FIFO (``/dev/null``, ``/dev/stdout``) is written in place,
and anything else is refused -- a device node is never replaced by a regular file.
:func:`refuse_overwriting_inputs` stops a command whose output is one of its inputs.
"""

from __future__ import annotations

import contextlib
import errno
import json
import mmap
import os
import stat
import tempfile
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from robokin.errors import RobokinError

MiB = 2**20
INPUT_LIMIT = 64 * MiB  # [bytes] default limit of read_input: far above any real table or CSV
_READ_CHUNK = MiB


def _kind(mode: int) -> str:
    """What a file that is not a regular file is, in words."""
    for test, name in (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def _size(n: int) -> str:
    return f"{n / MiB:.1f} MiB" if n >= MiB else f"{n} bytes"


def read_input(
    path: str | Path, *, limit: int = INPUT_LIMIT, error_class: type[RobokinError] = RobokinError
) -> bytes:
    """The bytes of the input file ``path``, refusing what is not a regular file or is larger
    than ``limit`` [bytes], before reading it; raises ``error_class`` (a
    :class:`RobokinError`) naming the file.

    A FIFO is opened without blocking and refused, so a FIFO with no writer never hangs.
    """
    file = str(path)
    fd, size = _open_input(file, limit, error_class)
    try:
        return _read_all(fd, size, limit, _failing(file, error_class))
    finally:
        os.close(fd)


MAP_FROM = MiB  # [bytes] map_input maps a file from this size


def map_input(
    path: str | Path, *, limit: int = INPUT_LIMIT, error_class: type[RobokinError] = RobokinError
) -> bytes | mmap.mmap:
    """The bytes of the input file ``path`` as :func:`read_input` reads them, and refused
    alike, but a regular file of :data:`MAP_FROM` bytes or more mapped into memory (read
    only) rather than copied: the mapping's pages are the system's cache of the file, so no
    copy is made, nor a buffer of the file's size.  Its pages are mapped as they are first
    read, the system told to read the file ahead: mapping and scanning a 10⁶-row file took
    40 ms so, against 42–56 ms with every page mapped at once (81 ms against 99 ms where the
    file was not cached).  Where the system does not map it, it is read.  The mapping is
    the file's size when it was opened; a file cut shorter by another program while mapped
    ends the process (SIGBUS) when the missing part is read, as it does any program that
    maps files (polars' reader)."""
    file = str(path)
    fd, size = _open_input(file, limit, error_class)
    try:
        if size >= MAP_FROM and os.name == "posix":
            with contextlib.suppress(OSError, ValueError):
                mapped = mmap.mmap(fd, size, flags=mmap.MAP_PRIVATE, prot=mmap.PROT_READ)
                if hasattr(mmap, "MADV_WILLNEED"):
                    mapped.madvise(mmap.MADV_WILLNEED)
                return mapped
        return _read_all(fd, size, limit, _failing(file, error_class))
    finally:
        os.close(fd)


def release(data: bytes | mmap.mmap) -> None:
    """Drops the pages of a file :func:`map_input` mapped from the process's memory (they
    stay in the system's cache of the file, and are mapped again if read again); nothing
    for bytes."""
    if isinstance(data, mmap.mmap) and hasattr(mmap, "MADV_DONTNEED"):
        data.madvise(mmap.MADV_DONTNEED)


def _failing(file: str, error_class: type[RobokinError]) -> Callable[[str], RobokinError]:
    return lambda message: error_class(message, file=file)


def _open_input(file: str, limit: int, error_class: type[RobokinError]) -> tuple[int, int]:
    """A descriptor of the regular file ``file``, opened for reading, and its size; what is
    not a regular file, or larger than ``limit``, is refused before it is opened, and again
    once open (should it have changed)."""
    fail = _failing(file, error_class)

    def check(mode: int, size: int) -> None:
        if stat.S_ISDIR(mode):
            raise fail("is a folder, not a file")
        if not stat.S_ISREG(mode):
            raise fail(f"not a regular file ({_kind(mode)}); give a file")
        if size > limit:
            raise fail(f"too large: {_size(size)} (inputs are read up to {_size(limit)})")

    try:
        info = os.stat(file)
        check(info.st_mode, info.st_size)  # before opening: opening a device can act
        fd = os.open(file, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise fail("no such file") from None
    except OSError as exc:
        raise fail(f"cannot read: {exc.strerror}") from None
    except ValueError:  # a NUL in the path
        raise fail("cannot read: the path holds a NUL character") from None
    try:
        info = os.fstat(fd)  # the file opened, should it have changed since the stat
        check(info.st_mode, info.st_size)
        os.set_blocking(fd, True)
    except OSError as exc:
        os.close(fd)
        raise fail(f"cannot read: {exc.strerror}") from None
    except BaseException:
        os.close(fd)
        raise
    return fd, info.st_size


def _read_all(fd: int, size: int, limit: int, fail: Callable[[str], RobokinError]) -> bytes:
    """The bytes of the open file ``fd`` (``size`` bytes when opened), up to ``limit``."""
    chunks: list[bytes] = []
    total = 0
    first = max(_READ_CHUNK, size + 1)  # a regular file in one read, no join
    try:
        while total <= limit:
            chunk = os.read(fd, min(first if not chunks else _READ_CHUNK, limit + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
    except OSError as exc:
        raise fail(f"cannot read: {exc.strerror}") from None
    if total > limit:  # it grew while being read
        raise fail(f"too large: more than {_size(limit)}")
    return b"".join(chunks)


def refuse_overwriting_inputs(
    inputs: Iterable[str | Path | None],
    outputs: Iterable[str | Path | None],
    error_class: type[RobokinError] = RobokinError,
) -> None:
    """Raise ``error_class`` naming the first output that is one of the inputs (the same file,
    whatever path, link or hard link leads to it); ``None`` entries are skipped.

    Only existing regular files are compared: an output that does not exist yet cannot be an
    input, and a device written in place (``/dev/null``) replaces nothing.
    """
    seen: dict[tuple[int, int], str] = {}
    for item in inputs:
        if item is None:
            continue
        with contextlib.suppress(OSError):
            info = os.stat(item)
            seen.setdefault((info.st_dev, info.st_ino), str(item))
    for item in outputs:
        if item is None:
            continue
        try:
            info = os.stat(item)
        except OSError:
            continue
        key = (info.st_dev, info.st_ino)
        if stat.S_ISREG(info.st_mode) and key in seen:
            same = "" if os.fspath(seen[key]) == os.fspath(item) else f" ({seen[key]})"
            raise error_class(
                f"is also an input{same}: writing it would destroy that input;"
                " choose another output",
                file=str(item),
            )


def json_text(data: Any) -> str:
    """Indented JSON of plain data; NaN and infinity are refused, not written."""
    return json.dumps(data, indent=2, allow_nan=False) + "\n"


def _make_folder(folder: Path) -> None:
    """Create ``folder`` (and its parents) when missing; raises :class:`RobokinError`."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        blocker = next((p for p in [folder, *folder.parents] if p.exists()), None)
        reason = (
            f"{blocker} is a file, not a folder"
            if blocker is not None and not blocker.is_dir()
            else exc.strerror
        )
        raise RobokinError(f"cannot create folder: {reason}", file=str(folder)) from None


def atomic_write(path: str | Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder, then rename.

    The folder is created when missing.  On any failure the temporary file is removed and
    ``path`` is left as it was.
    """
    atomic_write_all([(path, data)])


def _where_to_write(path: Path) -> tuple[Path, bool]:
    """The file a write to ``path`` goes to, and whether it is written in place.

    A symbolic link is followed (its target is replaced, the link stays); a character device
    or a FIFO is written in place; a folder, a block device or a socket is refused.
    """
    try:
        info = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):  # a missing folder is made, or reported
        if path.is_symlink():  # a dangling link: the write creates its target, as `>` does
            return Path(os.path.realpath(path)), False
        return path, False
    except OSError as exc:
        raise RobokinError(f"cannot write: {exc.strerror}", file=str(path)) from None
    if stat.S_ISDIR(info.st_mode):
        raise RobokinError("is a folder; cannot write a file there", file=str(path))
    if stat.S_ISREG(info.st_mode):
        return (Path(os.path.realpath(path)) if path.is_symlink() else path), False
    if stat.S_ISCHR(info.st_mode) or stat.S_ISFIFO(info.st_mode):
        return path, True
    raise RobokinError(
        f"is {_kind(info.st_mode)}, not a regular file: refusing to write there", file=str(path)
    )


def _open_in_place(path: Path) -> int:
    """A descriptor to write into a device or FIFO; a FIFO nobody reads is refused."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        if exc.errno == errno.ENXIO:
            raise RobokinError(
                "a FIFO that nobody reads: nothing written", file=str(path)
            ) from None
        raise RobokinError(f"cannot write: {exc.strerror}", file=str(path)) from None
    os.set_blocking(fd, True)
    return fd


def atomic_write_all(files: Sequence[tuple[str | Path, str | bytes]]) -> None:
    """Write several files so that either all are written or none is touched.

    Every target is checked, then every file written to a temporary name, and only then
    renamed; on a failure before the renames nothing is left behind (not even a folder
    created for them).  Devices and FIFOs (see the module docstring) are written last, in
    place.
    """
    targets = [_where_to_write(Path(p)) for p, _ in files]
    payloads = [d.encode("utf-8") if isinstance(d, str) else d for _, d in files]
    paths = [t for t, in_place in targets if not in_place]
    folders = list(dict.fromkeys(p.parent for p in paths))
    created = [f for f in folders if not f.exists()]
    staged: list[tuple[str, Path]] = []
    opened: list[tuple[int, Path, bytes]] = []
    try:
        for (path, in_place), payload in zip(targets, payloads, strict=True):
            if in_place:
                opened.append((_open_in_place(path), path, payload))
        for folder in folders:
            _make_folder(folder)
        for (path, in_place), payload in zip(targets, payloads, strict=True):
            if in_place:
                continue
            try:
                fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
            except OSError as exc:
                raise RobokinError(f"cannot write: {exc.strerror}", file=str(path)) from None
            staged.append((tmp, path))
            try:
                with os.fdopen(fd, "wb") as handle:
                    handle.write(payload)
                os.chmod(tmp, 0o644)
            except OSError as exc:
                raise RobokinError(f"cannot write: {exc.strerror}", file=str(path)) from None
    except BaseException:
        for tmp, _ in staged:
            Path(tmp).unlink(missing_ok=True)
        for folder in reversed(created):
            with contextlib.suppress(OSError):
                folder.rmdir()
        for fd, _, _ in opened:
            os.close(fd)
        raise
    done = 0
    try:
        for tmp, path in staged:
            os.replace(tmp, path)
            done += 1
    except BaseException as exc:
        for left, _ in staged[done:]:
            Path(left).unlink(missing_ok=True)
        for fd, _, _ in opened:
            os.close(fd)
        if isinstance(exc, OSError):
            failed = staged[done][1]
            raise RobokinError(f"cannot write: {exc.strerror}", file=str(failed)) from None
        raise
    _write_in_place(opened)


def _write_in_place(opened: list[tuple[int, Path, bytes]]) -> None:
    failure = None
    for fd, path, payload in opened:
        try:
            with os.fdopen(fd, "wb") as handle:
                handle.write(payload)
        except OSError as exc:
            failure = failure or RobokinError(f"cannot write: {exc.strerror}", file=str(path))
    if failure is not None:
        raise failure


def not_utf8(raw: bytes, exc: UnicodeDecodeError, error_class: type[RobokinError],
             file: str) -> RobokinError:  # fmt: skip
    """The located error for ``raw`` that ``exc`` found not to be UTF-8: the line of its
    first bad byte."""
    line = raw.count(b"\n", 0, exc.start) + 1
    return error_class(
        f"not a UTF-8 text file (byte 0x{raw[exc.start]:02x} is not UTF-8)", file=file, line=line
    )
