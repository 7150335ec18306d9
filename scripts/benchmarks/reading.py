"""``robokin.read_measurements`` of 10⁵ and 10⁶ rows against the plainest readers."""

from __future__ import annotations

import statistics
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import robokin
from benchmarks.common import (
    REFERENCE,
    Files,
    Race,
    Report,
    child_env,
    fmt_time,
    load_average,
    race,
    run_child,
    table_md,
)


def reading(files: Files, quick: bool) -> dict[int, Race]:
    """``robokin.read_measurements`` of a 10⁵-row and (not with ``--quick``) a 10⁶-row file in
    this process, as it runs (polars for a large file), with numpy's ``loadtxt`` as its
    parser, and the reference script's ``csv.reader`` loop."""
    from robokin.io import csv_block

    table = robokin.load_table("anthropomorphic")

    def with_loadtxt(path: Path) -> Callable[[], object]:
        def run() -> object:
            chosen = csv_block._use_polars
            csv_block._use_polars = lambda size: False
            try:
                return robokin.read_measurements(path, table)
            finally:
                csv_block._use_polars = chosen

        return run

    out = {}
    for n in [10**4] if quick else [10**5, 10**6]:
        path = files.csv(n)
        out[n] = race(
            {
                "read_measurements": lambda p=path: robokin.read_measurements(p, table),
                "read_measurements, loadtxt parser": with_loadtxt(path),
                "np.fromstring of the body (no checks)": lambda p=path: _fromstring(p),
                "csv.reader (reference)": lambda p=path: REFERENCE.read_csv(p),
            },
            3 if quick or n > 10**5 else 5,
            budget=15.0,
        )
    return out


def _fromstring(path: Path) -> object:
    """The numbers of a file's body by numpy's C text parser alone, its line ends made
    commas: no checks of any kind, the floor of a numpy-only reader (each cell costs a call
    of Python's correctly rounded string-to-double, as in ``loadtxt``)."""
    import numpy as np

    data = path.read_bytes().rstrip(b"\n")
    return np.fromstring(data[data.index(b"\n") + 1 :].replace(b"\n", b","), sep=",")


def section_read(rep: Report) -> None:
    races = reading(rep.files, rep.quick)
    polars_import = import_cost("polars")
    rep.md += [
        "## Reading a measurements file",
        "",
        "In this process: `robokin.read_measurements(path, table)` (validated, line-numbered"
        " errors) as it runs (its fast path parses a body from 8 MiB with polars, a smaller"
        " one with numpy's `loadtxt`; robokin/io/csv_block.py), the same with `loadtxt` for"
        " every size, numpy's `fromstring` of the body with its line ends made commas (no"
        " checks: what a numpy-only reader could not beat, each cell a call of Python's"
        " correctly rounded string-to-double as in `loadtxt`), and the reference script's"
        " `csv.reader` loop into a float32 array."
        f"  Importing polars in a fresh process takes {fmt_time(polars_import)} more, paid by"
        " the first large file.  Load average " + load_average() + ".",
        "",
        *table_md(
            ["reader", *(f"{n:,} rows" for n in races)],
            [[k, *(fmt_time(r.median(k)) for r in races.values())] for k in next(iter(
                races.values())).times],
        ),
        "",
    ]  # fmt: skip
    if 10**5 in races:
        r = races[10**5]
        ours = r.median("read_measurements")
        rep.goal(
            "reading a 10⁵-row measurements file ≤ 0.15 s",
            fmt_time(ours),
            ours is not None and ours <= 0.15,
            "robokin.read_measurements, in-process",
            read_why(ours, r.median("csv.reader (reference)")),
        )
    if 10**6 in races:
        r = races[10**6]
        ours = r.median("read_measurements")
        fresh = statistics.median(
            float(run_child([sys.executable, "-c", FRESH_READ, str(rep.files.csv(10**6))])[2])
            for _ in range(3)
        )
        rep.md += [
            f"A fresh process reading the 10⁶-row file as `robokin calibrate` does (plain"
            f" memory pages, polars' import included; median of three): {fmt_time(fresh)}."
            "  In this process numpy asks for huge pages, its default: where the kernel"
            " compacts memory to find them (transparent huge pages on `madvise`), a large"
            " read's first touch of its arrays can cost a second more, which the command line"
            ' avoids (docs/speed.md, "Speed"; `NUMPY_MADVISE_HUGEPAGE=0` does it for a Python'
            " program).",
            "",
        ]
        rep.goal(
            "reading a 10⁶-row measurements file well under 1 s (for the 10⁶ calibration)",
            fmt_time(fresh),
            fresh <= 0.6,
            "a fresh process as the command reads (≤ 0.6 s counted as met)",
            read_why(fresh, r.median("csv.reader (reference)"))
            + f"  In this process: {fmt_time(ours)}; `loadtxt` alone:"
            f" {fmt_time(r.median('read_measurements, loadtxt parser'))}.",
        )


FRESH_READ = r"""
import os, sys, time
os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")  # as the command line does (robokin/cli)
from robokin.io.measurements import read_measurements
from robokin.model.tables import load_table
table = load_table("anthropomorphic")
start = time.perf_counter()
read_measurements(sys.argv[1], table)
print(time.perf_counter() - start)
"""


def import_cost(module: str) -> float | None:
    """Wall time [s] of ``import module`` in a fresh process, beyond a bare interpreter's
    (median of three), or None when it is not installed."""
    probe = f"import time; t = time.perf_counter(); import {module}; print(time.perf_counter() - t)"
    times = []
    for _ in range(3):
        done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                              timeout=120, check=False, env=child_env())  # fmt: skip
        if done.returncode != 0:
            return None
        times.append(float(done.stdout))
    return statistics.median(times)


def read_why(ours: float, bare: float) -> str:
    """What the read's time says, against the bare ``csv.reader`` loop's."""
    if ours >= bare:
        return (
            f"the bare `csv.reader` loop takes {fmt_time(bare)}, and robokin's reader more:"
            " its fast path (robokin/io/csv_block.py) was not taken, or its parser is slow here."
        )
    return (
        f"{bare / ours:.0f}× faster than the bare `csv.reader` loop ({fmt_time(bare)}); the"
        " parser is multi-threaded, so a busy machine (see the load average) slows it most."
    )
