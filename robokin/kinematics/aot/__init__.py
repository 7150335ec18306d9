"""Ahead-of-time compiled kernels: numba's machine code without numba's start-up.

Importing numba and loading its cached machine code costs a process about half a second
of Python (docs/speed.md, "Compiled kernels ahead of time"), more than many commands take
otherwise.  ``python -m robokin.kinematics.aot`` (run by ``./scripts/test`` and ``./scripts/demo``
after the install) compiles the numba kernels once, with numba's own ahead-of-time
compiler, into one extension module that imports in about a millisecond and needs no numba:
one export per argument types the kernels are called with, each releasing the GIL as the
kernels do (``nogil=True``).

:func:`module` is what the callers use in place of importing a kernel module: the built
kernels of that module when the build is there and was made from the kernels' current
source, on this numpy, Python and machine; the module itself (numba compiling or loading
its cache, as without a build) otherwise.  A built kernel called with arguments of other
types than it was built for (a dtype, a layout, a read-only array) runs the module's own
kernel instead: the same code, compiled by numba just in time.  ``ROBOKIN_AOT=0`` turns the
build off for a process.  Both compile the same source with the same floating-point rules,
and the tests hold every export to numba's own kernel to the bit.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.machinery
import importlib.util
import json
import logging
import os
import platform
import sys
import threading
from pathlib import Path
from types import ModuleType, SimpleNamespace
from typing import Any

log = logging.getLogger(__name__)

AOT_ENV = "ROBOKIN_AOT"  # "0" turns the built kernels off
DIR_ENV = "ROBOKIN_AOT_DIR"  # where the build is written and looked for (else see directories)
FORMAT = 2  # the manifest's layout; a build of another format is not used
MANIFEST = "kernels.json"

# The kernel modules compiled ahead of time, and the kernels their callers call
KERNELS: dict[str, tuple[str, ...]] = {
    "robokin.kinematics._numba": (
        "fk",
        "joint_trig",
        "positions_jacobian",
        "positions_jacobian_contracted",
        "tool_positions",
        "residuals_jacobian",
        "residual_gram",
    ),
    "robokin.kinematics._numba_chain": ("chain", "lm", "nearest"),
    "robokin.kinematics._numba_steps": ("rows", "positions", "turn_trig", "moments"),
    "robokin.inverse._numba_ur": ("solutions", "nearest"),
    "robokin.io._numba_csv": ("parse_lines", "scan_words", "take_columns"),
    "robokin.calibration.report._numba_numbers": ("summary", "counts"),
}
# Kernels that allocate nothing, built without numba's reference-counted memory (whose
# bookkeeping made the parser 2.8× slower): an extension module of their own
WITHOUT_NRT = frozenset({"robokin.io._numba_csv", "robokin.calibration.report._numba_numbers"})

# The modules whose calls (and warm-ups) give the kernels their argument types
CALLERS = (
    "robokin.kinematics.batch",
    "robokin.kinematics.chain_kernels",
    "robokin.kinematics.serial",
    "robokin.inverse.closed_form_ur",
    "robokin.inverse.solve",
    "robokin.io.csv_block",
    "robokin.io.csv_scan",
    "robokin.calibration.report.numbers",
)

Kernels = ModuleType | SimpleNamespace  # a kernel module, or its kernels built ahead of time

_lock = threading.Lock()
_built: dict[str, SimpleNamespace] | None = None  # the build's modules, once looked for


def directories() -> list[Path]:
    """Where a build is looked for, in order: ``ROBOKIN_AOT_DIR`` alone when set, else
    ``_built`` in this package (an install that may write there) and the user's cache."""
    given = os.environ.get(DIR_ENV)
    if given:
        return [Path(given)]
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return [Path(__file__).parent / "_built", cache / "robokin" / "aot"]


def source_key() -> str:
    """What a build must have been made from: the kernel modules' source and their
    callers' (:data:`CALLERS`), this numpy's version, Python's ABI, the machine's
    architecture and its processor (:func:`processor`; a hash)."""
    import numpy as np  # (not at import: the command line sets numpy's options first)

    digest = hashlib.sha256(f"{FORMAT} {np.__version__} {sys.implementation.cache_tag} "
                            f"{platform.machine()} {processor()}".encode())  # fmt: skip
    for name in (*KERNELS, *CALLERS):
        digest.update(name.encode() + b"\0" + source_path(name).read_bytes())
    return digest.hexdigest()[:16]


def processor() -> str:
    """This machine's processor, as the build's machine code is made for it: its model and
    instruction-set flags (Linux's ``/proc/cpuinfo``, its first processor), else what
    :func:`platform.processor` says."""
    try:
        text = Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace")
    except OSError:
        return platform.processor()
    fields = {}
    for line in text.splitlines():
        if not line.strip():
            break
        name, _, value = line.partition(":")
        fields[name.strip()] = value.strip()
    return f"{fields.get('model name', '')} {fields.get('flags', '')}"


def source_path(name: str) -> Path:
    """The file of the kernel module ``name`` (found without importing it)."""
    return Path(__file__).parents[2].joinpath(*name.split(".")[1:]).with_suffix(".py")


def enabled() -> bool:
    return os.environ.get(AOT_ENV, "1") != "0"


def module(name: str) -> Kernels:
    """The kernels of the module ``name`` (one of :data:`KERNELS`): built ahead of time when
    the build is there and current (:func:`built`), else the module, imported."""
    found = built()
    if found is not None and name in found:
        return found[name]
    return importlib.import_module(name)


def built() -> dict[str, SimpleNamespace] | None:
    """The built kernels by module, or None where there is no current build (looked for
    once per process; never when ``ROBOKIN_AOT`` is ``0``)."""
    global _built
    if not enabled():
        return None
    if _built is None:
        with _lock:
            if _built is None:
                _built = _load() or {}
    return _built or None


def current_manifest(directory: Path, key: str) -> dict[str, Any] | None:
    """The manifest of the build in ``directory`` when it is of this format and was made
    for ``key`` (:func:`source_key`), else None."""
    try:
        manifest = json.loads((directory / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if (
        not isinstance(manifest, dict)
        or manifest.get("key") != key
        or (manifest.get("format") != FORMAT)
    ):
        log.debug("aot: the build in %s is not of the current kernels", directory)
        return None
    return manifest


def _load() -> dict[str, SimpleNamespace] | None:
    key = source_key()
    for directory in directories():
        manifest = current_manifest(directory, key)
        if manifest is None:
            continue
        found: dict[str, SimpleNamespace] = {}
        try:
            for part in manifest["extensions"]:
                extension = _import_extension(directory / part["file"], part["name"])
                for name, exports in part["exports"].items():
                    found[name] = _namespace(name, extension, exports)
        except (ImportError, OSError, KeyError, AttributeError) as exc:
            log.debug("aot: the build in %s does not load (%s)", directory, exc)
            continue
        return found
    return None


def _import_extension(path: Path, name: str) -> ModuleType:
    loader = importlib.machinery.ExtensionFileLoader(name, str(path))
    spec = importlib.util.spec_from_file_location(name, path, loader=loader)
    if spec is None:
        raise ImportError(f"no module at {path}")
    extension = importlib.util.module_from_spec(spec)
    loader.exec_module(extension)
    return extension


def _namespace(name: str, extension: ModuleType, exports: dict[str, list[Any]]) -> SimpleNamespace:
    from robokin.kinematics.aot.calls import Kernel

    kernels = {entry: Kernel(name, entry, [(getattr(extension, symbol), _tupled(kinds))
                                           for symbol, kinds in variants])
               for entry, variants in exports.items()}  # fmt: skip
    return SimpleNamespace(__name__=name, __aot__=True, **kernels)


def _tupled(kinds: Any) -> Any:
    return tuple(_tupled(k) for k in kinds) if isinstance(kinds, list) else kinds
