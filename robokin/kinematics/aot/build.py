"""Building the ahead-of-time kernels (``python -m robokin.kinematics.aot``; see
:mod:`robokin.kinematics.aot`).

The argument types to build for are the ones the kernels are called with: the build runs
every registered warm-up (:func:`robokin.kinematics.backend.warm_up`, tiny batches with the
argument types of the real calls) under numba's just-in-time compiler, and exports each
kernel once per type signature numba compiled.  numba's ``numba.pycc`` then compiles them
for this processor into two extension modules (the kernels that use numba's
reference-counted memory, and those that do not), each export releasing the GIL as
``nogil=True`` does; the modules and their manifest (``kernels.json``: the source key, and
each export's argument kinds) are built in a scratch folder and moved into place, the
manifest last.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import shutil
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from robokin.kinematics.aot import (
    AOT_ENV,
    FORMAT,
    KERNELS,
    MANIFEST,
    WITHOUT_NRT,
    current_manifest,
    directories,
    source_key,
)

# Modules whose import registers the warm-ups that call every kernel with its real types
WARMED_BY = ("robokin.kinematics.batch", "robokin.kinematics.serial", "robokin.inverse.solve")


def current(directory: Path) -> bool:
    """Whether ``directory`` holds a build of the current kernels, its files all there."""
    manifest = current_manifest(directory, source_key())
    return manifest is not None and all(
        (directory / str(part.get("file"))).is_file() for part in manifest.get("extensions", ())
    )


def build(directory: Path | None = None) -> Path:
    """Compiles the kernels into ``directory`` (by default the first of
    :func:`robokin.kinematics.aot.directories` that can be written) and returns it."""
    os.environ[AOT_ENV] = "0"  # the warm-ups run numba's own kernels, whose types we read
    key = source_key()
    exports = _signatures()
    for target in [directory] if directory is not None else directories():
        try:
            target.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=target, prefix=".build-") as scratch:
                _compile(Path(scratch), target, key, exports)
            return target
        except OSError:
            if directory is not None:
                raise
    raise OSError(f"none of {', '.join(map(str, directories()))} can be written")


def _signatures() -> dict[str, dict[str, list[tuple[Any, Any]]]]:
    """``{module: {kernel: [(numba signature, argument kinds), …]}}`` after the warm-ups."""
    from robokin.kinematics.backend import warm_up

    for name in WARMED_BY:
        importlib.import_module(name)
    warm_up()
    _warm_the_parser()
    for name in KERNELS:  # a kernel module with warm-ups of its own (the report's)
        warm = getattr(importlib.import_module(name), "warm", None)
        if warm is not None:
            warm()
    found: dict[str, dict[str, list[tuple[Any, Any]]]] = {}
    for name, entries in KERNELS.items():
        kernels = importlib.import_module(name)
        for entry in entries:
            dispatcher = getattr(kernels, entry)
            variants = []
            for args, compiled in dispatcher.overloads.items():
                variants.append((compiled.signature.return_type(*args), [_kind(t) for t in args]))
            found.setdefault(name, {})[entry] = variants
    return found


def _warm_the_parser() -> None:
    """The CSV parser's kernel under numba, with the argument types of the real calls
    (:func:`robokin.io.csv_block.warm_parser`: without a build it never runs, since
    importing numba costs more than polars' parse, so it has no warm-up of the load's)."""
    from robokin.io.csv_block import warm_parser

    warm_parser()


def _kind(t: Any) -> Any:
    """:func:`robokin.kinematics.aot.kind` of a numba type (as a JSON list where it is a tuple)."""
    import numpy as np
    from numba.core import types

    if isinstance(t, types.Array):
        return [np.dtype(str(t.dtype)).str, t.ndim, t.layout, bool(t.mutable)]
    if isinstance(t, types.Boolean):
        return "b"
    if isinstance(t, types.Integer):
        return "i"
    if isinstance(t, types.Float):
        return "f"
    if isinstance(t, types.BaseTuple):
        return ["t", *map(_kind, t)]  # type: ignore[call-overload]
    raise TypeError(f"a kernel's argument of type {t} cannot be exported")


def _compile(scratch: Path, target: Path, key: str,
             exports: dict[str, dict[str, list[tuple[Any, Any]]]]) -> None:  # fmt: skip
    """One extension module for the kernels that use numba's reference-counted memory and
    one for those that do not (:data:`robokin.kinematics.aot.WITHOUT_NRT`), then the
    manifest naming them."""
    manifest: dict[str, Any] = {"format": FORMAT, "key": key, "extensions": []}
    groups = [(nrt, {m: e for m, e in exports.items() if (m not in WITHOUT_NRT) == nrt})
              for nrt in (True, False)]  # fmt: skip
    with _releasing_the_gil():
        for nrt, group in groups:
            if group:
                name = f"_robokin_kernels_{key}_{'nrt' if nrt else 'plain'}"
                part = _extension(scratch, name, group, nrt)
                shutil.move(scratch / part["file"], target / part["file"])
                manifest["extensions"].append(part)
    staged = scratch / MANIFEST
    staged.write_text(json.dumps(manifest, indent=1), encoding="utf-8")
    os.replace(staged, target / MANIFEST)
    kept = {part["file"] for part in manifest["extensions"]}
    for old in target.glob("_robokin_kernels_*"):
        if old.name not in kept:
            with contextlib.suppress(OSError):
                old.unlink()


def _extension(scratch: Path, name: str, exports: dict[str, dict[str, list[tuple[Any, Any]]]],
               nrt: bool) -> dict[str, Any]:  # fmt: skip
    """numba.pycc's extension module ``name`` of ``exports``, into ``scratch``: its
    manifest entry (file, name, each export's symbol and argument kinds)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numba.pycc's pending deprecation
        from numba.pycc import CC

    cc = CC(name)
    cc.output_dir = str(scratch)
    cc.verbose = False
    cc.use_nrt = nrt
    cc.target_cpu = "host"  # as numba's own compiler does (the key names the processor)
    listed: dict[str, dict[str, list[Any]]] = {}
    for m, (module, entries) in enumerate(exports.items()):
        kernels = importlib.import_module(module)
        for entry, variants in entries.items():
            for v, (signature, kinds) in enumerate(variants):
                symbol = f"m{m}_{entry}_{v}"
                cc.export(symbol, signature)(getattr(kernels, entry).py_func)
                listed.setdefault(module, {}).setdefault(entry, []).append([symbol, kinds])
    cc.compile()
    (built,) = [p for p in scratch.iterdir() if p.name.startswith(name) and p.suffix != ".py"]
    return {"file": built.name, "name": name, "exports": listed}


@contextlib.contextmanager
def _releasing_the_gil() -> Iterator[None]:
    """numba.pycc compiles its exports with default flags, under which the Python wrapper
    keeps the GIL; the kernels are ``nogil=True``, and so are their exports."""
    from numba.core.compiler import Flags
    from numba.pycc import compiler

    def flags() -> Flags:
        made = Flags()
        made.release_gil = True  # type: ignore[misc,assignment]
        return made

    setattr(compiler, "Flags", flags)  # noqa: B010
    try:
        yield
    finally:
        setattr(compiler, "Flags", Flags)  # noqa: B010
