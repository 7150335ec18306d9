"""Writing files so that a reader never sees half of one."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from robokin.errors import RobokinError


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


def atomic_write_all(files: Sequence[tuple[str | Path, str | bytes]]) -> None:
    """Write several files so that either all are written or none is touched.

    Every target is checked, then every file written to a temporary name, and only then
    renamed; on a failure before the renames nothing is left behind (not even a folder
    created for them).
    """
    paths = [Path(p) for p, _ in files]
    for path in paths:
        if path.is_dir():
            raise RobokinError("is a folder; cannot write a file there", file=str(path))
    folders = list(dict.fromkeys(p.parent for p in paths))
    created = [f for f in folders if not f.exists()]
    staged: list[tuple[str, Path]] = []
    try:
        for folder in folders:
            _make_folder(folder)
        for path, (_, data) in zip(paths, files, strict=True):
            payload = data.encode("utf-8") if isinstance(data, str) else data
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
        raise
    done = 0
    try:
        for tmp, path in staged:
            os.replace(tmp, path)
            done += 1
    except BaseException as exc:
        for left, _ in staged[done:]:
            Path(left).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            failed = staged[done][1]
            raise RobokinError(f"cannot write: {exc.strerror}", file=str(failed)) from None
        raise
