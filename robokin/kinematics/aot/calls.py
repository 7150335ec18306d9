"""Calling a kernel built ahead of time (:mod:`robokin.kinematics.aot`): the export built
for the arguments' kinds, as numba types them, or numba's own kernel where none was."""

from __future__ import annotations

import importlib
import logging
from collections.abc import Callable
from typing import Any

import numpy as np

log = logging.getLogger("robokin.kinematics.aot")

Key = Any  # an argument's kind: "b", "i", "f", ("t", kinds…) or (dtype, ndim, layout, writable)


def kind(value: object) -> Key:
    """How a kernel's argument is typed, as numba types it (``numba.typeof``), in the terms
    the build records: arrays by dtype, dimensions, layout and whether writable."""
    if isinstance(value, np.ndarray):
        flags = value.flags
        if not flags.aligned:
            return None  # numba types it apart (its machine code may assume alignment)
        layout = "C" if flags.c_contiguous else "F" if flags.f_contiguous else "A"
        return (value.dtype.str, value.ndim, layout, bool(flags.writeable))
    if isinstance(value, bool | np.bool_):
        return "b"
    if isinstance(value, int | np.integer):
        return "i"
    if isinstance(value, float | np.floating):
        return "f"
    if isinstance(value, tuple):
        return ("t", *map(kind, value))
    return None


def accepts(built_kind: Key, given: Key) -> bool:
    """Whether an argument of kind ``given`` may go to an export built for ``built_kind``:
    the same, or an array the export reads more generally (any layout, read-only)."""
    if built_kind == given:
        return True
    if not (isinstance(built_kind, tuple) and isinstance(given, tuple)):
        return False
    if built_kind[0] == "t" or given[0] == "t":
        return (built_kind[0] == given[0] == "t" and len(built_kind) == len(given)
                and all(map(accepts, built_kind[1:], given[1:])))  # fmt: skip
    dtype, ndim, layout, writable = built_kind
    return (dtype == given[0] and ndim == given[1] and layout in ("A", given[2])
            and (given[3] or not writable))  # fmt: skip


class Kernel:
    """One kernel's exports: called like the kernel, it runs the export built for its
    arguments' kinds, or numba's kernel when none was."""

    def __init__(self, module: str, name: str, variants: list[tuple[Callable[..., Any], Key]]):
        self.module, self.__name__, self.variants = module, name, variants
        self._chosen: dict[Key, Callable[..., Any]] = {}

    def __call__(self, *args: object) -> Any:
        kinds = tuple(map(kind, args))
        function = self._chosen.get(kinds)
        if function is None:
            function = self._choose(kinds)
        return function(*args)

    def _choose(self, kinds: Key) -> Callable[..., Any]:
        exact = [f for f, built_kinds in self.variants if built_kinds == kinds]
        usable = exact or [f for f, built_kinds in self.variants
                           if len(built_kinds) == len(kinds)
                           and all(map(accepts, built_kinds, kinds))]  # fmt: skip
        if usable:
            function = usable[0]
        else:
            log.debug("aot: %s.%s was not built for %s: numba compiles it", self.module,
                      self.__name__, kinds)  # fmt: skip
            function = getattr(importlib.import_module(self.module), self.__name__)
        self._chosen[kinds] = function
        return function
