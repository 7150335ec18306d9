"""Peak memory (tracemalloc) of ``fk_batch`` and ``robokin.calibrate`` in this process."""

from __future__ import annotations

import gc
import tracemalloc

import robokin
from benchmarks.common import (
    STUDY_NOISE,
    STUDY_TRUTH,
    Report,
    fmt_n,
    load_arm,
    random_configurations,
    table_md,
)
from robokin.calibration.simulation import simulate
from robokin.kinematics import batch


def memory_at(n: int) -> dict[str, float]:
    """Peak numpy memory [MiB] (tracemalloc) of fk_batch and calibrate at n samples."""
    anthropomorphic = robokin.load_table("anthropomorphic")
    puma = load_arm("puma560")
    m = simulate(anthropomorphic, n, STUDY_NOISE, STUDY_TRUTH, seed=7)
    Q = random_configurations(puma, n)
    out = {}
    for name, run in (
        ("fk_batch numba, Puma 560", lambda: batch.fk_batch(puma, Q, backend="numba")),
        ("fk_batch numpy, Puma 560", lambda: batch.fk_batch(puma, Q, backend="numpy")),
        ("calibrate, anthropomorphic", lambda: robokin.calibrate(anthropomorphic, m)),
    ):
        gc.collect()
        tracemalloc.start()
        result = run()
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        del result
        out[name] = peak / 2**20
    return out


def section_memory(rep: Report) -> None:
    n = 10**4 if rep.quick else 10**6
    memory = memory_at(n)
    rows = [[k, f"{v:,.0f} MiB"] for k, v in memory.items()]
    rows.append(["(result of fk_batch: N × 4 × 4 doubles)", f"{n * 128 / 2**20:,.0f} MiB"])
    rep.md += [
        f"## Memory in one process at N = {fmt_n(n)}",
        "",
        "Peak memory allocated through numpy while the call runs (tracemalloc), against the"
        f" size of the result.  The numpy backend works in chunks of {batch.CHUNK}"
        " configurations, the numba one configuration by configuration.",
        "",
        *table_md(["call", "peak"], rows),
        "",
    ]
