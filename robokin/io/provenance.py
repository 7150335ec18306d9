"""Where a calibration's files came from, and one run's outputs never mixed with another's.

``calibration.json`` records ``robokin_version``, the ``command`` line, the ``inputs``
(``{path: sha256}``) and the ``outputs`` (``{file name: sha256}``) of the files written
beside it (docs/commands.md, "robokin calibrate": what it writes).  It is written last, so a folder
whose JSON does not match its files -- a run killed between two renames, another run's file
put in -- is detected by :func:`check_outputs`, which every command that reads a
calibration calls.

One run at a time writes into a folder: :func:`output_lock` holds a lock file there that
names the holder's process; a lock left by a run that was killed (its process gone) is
taken over, with a warning saying so.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import sys
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from robokin.errors import OutputSetError

log = logging.getLogger(__name__)

LOCK_NAME = ".robokin.lock"  # the lock file in an output folder
_held: dict[Path, int] = {}  # folders this process holds the lock of, and how many times


def sha256_of(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | Path) -> str:
    """The SHA-256 of a file's content, read in blocks (or as far as :func:`hash_ahead` has
    hashed it, and the rest here, the file unchanged since)."""
    key = _stamp(path)
    ahead = None if key is None else _ahead.get(key)
    if ahead is not None:
        return ahead.digest()
    return _sha256_file(path)


def _sha256_file(path: str | Path, digest: Any = None, start: int = 0) -> str:
    """The SHA-256 of the file from ``start`` on, added to ``digest`` (a hashlib object of
    the bytes before: None for a new one)."""
    digest = hashlib.sha256() if digest is None else digest
    with open(path, "rb") as handle:
        handle.seek(start)
        for block in iter(lambda: handle.read(_BLOCK), b""):
            digest.update(block)
    return str(digest.hexdigest())


AHEAD_FROM = 8 << 20  # [bytes] files from this size are hashed ahead, on a thread
_BLOCK = 1 << 20  # [bytes] hashed at a time


def hash_ahead(paths: Iterable[str | Path | None]) -> None:
    """Start hashing the large files among ``paths`` on a thread of their own (hashlib lets go
    of the interpreter while it hashes), so that :func:`sha256_file` finds the digest done,
    or most of it, when the run ends; each is keyed by its path, size and modification
    time."""
    for path in paths:
        if path is None:
            continue
        key = _stamp(path)
        if key is None or key[1] < AHEAD_FROM or key in _ahead:
            continue
        _ahead[key] = _Ahead(path)


class _Ahead:
    """A file's SHA-256 computed block by block on a thread of the lowest priority (niceness
    19: it runs where a processor would otherwise idle, not in place of the command's own
    threads; 176 MB take some 0.16 s of a processor), each block's state kept, so that
    :meth:`digest` goes on from the last one here rather than wait for a thread that a busy
    machine may run little."""

    def __init__(self, path: str | Path) -> None:
        import threading

        self._path = path
        self._state: tuple[int, Any] = (0, hashlib.sha256())  # bytes hashed, their hash
        self._stop = False
        threading.Thread(target=self._run, name="robokin-hash", daemon=True).start()

    def _run(self) -> None:
        lowest_priority()
        # read into one buffer, not mapped: the file's pages mapped again would count twice
        # in the command's resident memory (its parse maps them)
        block = bytearray(_BLOCK)
        with contextlib.suppress(OSError), open(self._path, "rb") as handle:
            done, digest = 0, hashlib.sha256()
            while not self._stop and (count := handle.readinto(block)):
                digest.update(memoryview(block)[:count])
                done += count
                self._state = (done, digest.copy())

    def digest(self) -> str:
        """The file's digest: the thread's so far, and the rest hashed here (it stops)."""
        self._stop = True
        done, digest = self._state
        return _sha256_file(self._path, digest.copy(), done)


def lowest_priority() -> None:
    """The calling thread at niceness 19 (on Linux a thread's own; it cannot be raised again
    without privileges): other work on a processor goes first, but it still gets a share on
    a busy machine, five times ``SCHED_IDLE``'s (a weight of 15, against 3, to a normal
    thread's 1024): descheduled in one of its moments between blocks with the interpreter's
    lock held, the thread holds up the command's own threads until it runs again; elsewhere
    unchanged."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(AttributeError, OSError):
            os.setpriority(os.PRIO_PROCESS, 0, 19)


def _stamp(path: str | Path) -> tuple[str, int, int] | None:
    """``(resolved path, size, mtime [ns])`` of a file, or None when it cannot be read."""
    try:
        st = os.stat(path)
        return (str(Path(path).resolve()), st.st_size, st.st_mtime_ns)
    except OSError:
        return None


_ahead: dict[tuple[str, int, int], _Ahead] = {}  # the files hashed ahead, by their stamp


def robokin_version() -> str:
    """The installed robokin's version, as ``robokin --version`` prints it and
    ``calibration.json`` records it: from the first ``robokin-*.dist-info`` on
    ``sys.path``, as :mod:`importlib.metadata` finds it (whose import alone costs a fresh
    process 20–30 ms), or from :mod:`importlib.metadata` where there is none such."""
    for entry in sys.path:
        for info in sorted(Path(entry or ".").glob("robokin-*.dist-info")):
            with contextlib.suppress(OSError):
                for line in (info / "METADATA").read_text(encoding="utf-8").splitlines():
                    if line.startswith("Version:"):
                        return line.partition(":")[2].strip()
                    if not line:
                        break  # the end of the headers
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("robokin")
    except PackageNotFoundError:  # run from a source tree that is not installed
        return "unknown (not installed)"


@dataclass(frozen=True)
class Provenance:
    """``robokin_version``, ``command``, ``inputs`` ``{path: sha256}`` and ``outputs``
    ``{file name: sha256}`` of a calibration (the keys ``calibration.json`` adds)."""

    robokin_version: str
    command: str
    inputs: tuple[tuple[str, str], ...]
    outputs: tuple[tuple[str, str], ...]

    @classmethod
    def of(
        cls,
        command: str,
        inputs: Iterable[str | Path | None],
        outputs: Sequence[tuple[str | Path, str | bytes]],
    ) -> Provenance:
        """The provenance of a run: ``inputs`` (files; None and missing ones are left out,
        such as a built-in arm's name) hashed as they are now, ``outputs`` (path, content)
        hashed from their content."""
        hashed: dict[str, str] = {}
        for item in inputs:
            if item is not None and Path(item).is_file():
                hashed.setdefault(str(item), sha256_file(item))
        written = []
        for path, content in outputs:
            data = content.encode("utf-8") if isinstance(content, str) else content
            written.append((Path(path).name, sha256_of(data)))
        return cls(robokin_version(), command, tuple(hashed.items()), tuple(written))

    def to_dict(self) -> dict[str, Any]:
        return {
            "robokin_version": self.robokin_version,
            "command": self.command,
            "inputs": dict(self.inputs),
            "outputs": dict(self.outputs),
        }


def recorded_outputs(json_path: str | Path) -> Mapping[str, Any] | None:
    """The ``outputs`` of the calibration.json at ``json_path``; None when it cannot be read,
    is not a JSON object or records none."""
    try:
        data = json.loads(Path(json_path).read_bytes())
    except (OSError, ValueError):
        return None
    outputs = data.get("outputs") if isinstance(data, Mapping) else None
    return outputs if isinstance(outputs, Mapping) else None


def check_outputs(json_path: str | Path) -> None:
    """Raise :class:`OutputSetError` (one line, naming the file) unless every file listed
    in the ``outputs`` of the calibration.json at ``json_path`` is beside it with that
    SHA-256.  A JSON without ``outputs`` (written before robokin recorded them) passes;
    an unreadable JSON is left to its reader to report."""
    path = Path(json_path)
    outputs = recorded_outputs(path)
    if outputs is None:
        return
    for name, digest in outputs.items():
        beside = path.parent / str(name)
        try:
            actual = sha256_file(beside)
        except OSError:
            actual = None
        if actual != digest:
            what = "is missing" if actual is None else "was not written by the run it records"
            raise OutputSetError(
                f"{name} {what} (SHA-256 in outputs): a mixed set of outputs; calibrate"
                " again into an empty folder",
                file=str(path),
            )


def _start_time(pid: int) -> str | None:
    """When process ``pid`` started (Linux: ``/proc/PID/stat``'s field 22), "-" where the
    system does not say, None when it is gone (or a zombie: it has ended)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        if Path("/proc/self/stat").exists():
            return None
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except OSError:  # it exists, and belongs to someone else
            pass
        return "-"
    return None if fields[0] in ("Z", "X") else fields[19]


def _holder(lock: Path) -> tuple[int, str] | None:
    """The process and start time a lock file names (None when it names none)."""
    try:
        pid, start = lock.read_text(encoding="utf-8").split()
        return int(pid), start
    except (OSError, ValueError, UnicodeDecodeError):
        return None


def _alive(pid: int, start: str) -> bool:
    """Whether the process that wrote a lock still runs (not a new one with its pid)."""
    now = _start_time(pid)
    return now is not None and (now == start or "-" in (now, start))


def _create(lock: Path, content: str) -> bool:
    """Create ``lock`` holding ``content``, whole, unless it exists; whether it was made.
    A failure to write (a full disk) leaves neither the lock nor its temporary file."""
    tmp = lock.with_name(f"{lock.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(content, encoding="utf-8")
        try:
            os.link(tmp, lock)  # atomic, and the lock is never seen half-written
            return True
        except FileExistsError:
            return False
        except OSError:  # a file system without hard links
            pass
        try:
            fd = os.open(lock, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            return False
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as handle:
                handle.write(content)
        except BaseException:
            lock.unlink(missing_ok=True)
            raise
        return True
    finally:
        tmp.unlink(missing_ok=True)


def _me() -> tuple[int, str]:
    """This process as a lock file names it."""
    return os.getpid(), _start_time(os.getpid()) or "-"


def _acquire(folder: Path) -> Path:
    lock = folder / LOCK_NAME
    content = "{} {}\n".format(*_me())
    for _ in range(5):
        try:
            if _create(lock, content):
                return lock
        except OSError as exc:
            raise OutputSetError(f"cannot write: {exc.strerror}", file=str(lock)) from None
        holder = _holder(lock)
        if holder is not None and _alive(*holder):
            raise OutputSetError(
                f"in use by robokin process {holder[0]}, which is writing its outputs there:"
                " wait for it to end, or give another out_dir=…",
                file=str(folder),
                arguments=("out_dir",),
            )
        who = f"process {holder[0]}" if holder is not None else "a process"
        log.warning("%s: took over the lock of %s, which ended without removing it", folder, who)
        with contextlib.suppress(FileNotFoundError):
            lock.unlink()
    raise OutputSetError("cannot take the lock of this folder", file=str(folder))


@contextlib.contextmanager
def output_lock(folder: str | Path) -> Iterator[None]:
    """Hold the output folder ``folder`` (created when missing, and removed again if it is
    still empty at the end) for this process; raises :class:`OutputSetError` when a live
    process holds it.  Re-entrant within a process."""
    folder = Path(folder)
    key = folder.absolute()
    if key in _held:
        _held[key] += 1
        try:
            yield
        finally:
            _held[key] -= 1
        return
    created = not folder.exists()
    try:
        folder.mkdir(exist_ok=True)
    except OSError as exc:
        raise OutputSetError(f"cannot create folder: {exc.strerror}", file=str(folder)) from None
    try:
        lock = _acquire(folder)
    except BaseException:
        if created:
            with contextlib.suppress(OSError):
                folder.rmdir()
        raise
    _held[key] = 1
    try:
        yield
    finally:
        del _held[key]
        if _holder(lock) == _me():  # not a lock another run took over
            lock.unlink(missing_ok=True)
        if created:
            with contextlib.suppress(OSError):
                folder.rmdir()  # only an empty one: nothing was written
