"""The sections in their order, and docs/benchmarks.md assembled from what they wrote."""

from __future__ import annotations

import argparse
import datetime as dt
import gc
import os
import time

from benchmarks.calibration import section_calibration
from benchmarks.common import Report, load_average, machine, table_md, versions
from benchmarks.first_call import section_first_call, section_fk_command, section_numba_load
from benchmarks.fk import section_batched, section_jacobian, section_latency
from benchmarks.general_chain import section_general_chain
from benchmarks.ik_chains import section_ik_cold, section_ik_panda
from benchmarks.ik_closed_form import section_ik_closed_form
from benchmarks.memory import section_memory
from benchmarks.poses import section_poses
from benchmarks.reading import section_read
from benchmarks.real_arms import section_real_arms
from benchmarks.simulate import section_simulate
from benchmarks.stall import section_stall
from benchmarks.whole_process import section_whole_process

ENVIRONMENT = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "ROBOKIN_BACKEND", "ROBOKIN_THREADS")


SECTIONS = (
    "whole-process",
    "read",
    "first-call",
    "fk-command",
    "numba-load",
    "stall",
    "latency",
    "batched",
    "jacobian",
    "calibration",
    "memory",
    "real-arms",
    "simulate",
    "poses",
    "general-chain",
    "ik-closed-form",
    "ik-panda",
    "ik-cold",
)


RUNNERS = {
    "whole-process": section_whole_process,
    "read": section_read,
    "first-call": section_first_call,
    "fk-command": section_fk_command,
    "numba-load": section_numba_load,
    "stall": section_stall,
    "latency": section_latency,
    "batched": section_batched,
    "jacobian": section_jacobian,
    "calibration": section_calibration,
    "memory": section_memory,
    "real-arms": section_real_arms,
    "simulate": section_simulate,
    "poses": section_poses,
    "general-chain": section_general_chain,
    "ik-closed-form": section_ik_closed_form,
    "ik-panda": section_ik_panda,
    "ik-cold": section_ik_cold,
}


def report(args: argparse.Namespace) -> str:
    started = time.perf_counter()
    gc.collect()
    gc.freeze()  # the imported modules' objects: each timing's gc.collect() then skips them
    load_before = load_average()
    rep = Report(args, SECTIONS)
    spent: list[list[str]] = []
    try:
        for name in SECTIONS:
            if rep.wants(name):
                begin = time.perf_counter()
                RUNNERS[name](rep)
                spent.append([name, f"{time.perf_counter() - begin:.0f} s"])
    finally:
        rep.files.remove()
    info, ver = machine(), versions()
    elapsed = time.perf_counter() - started
    command = "scripts/bench.py" + (" --quick" if rep.quick else "")
    if args.only:
        command += " --only " + ",".join(args.only)
    md = [
        "# Benchmarks",
        "",
        f"Written by `{command}` on {dt.datetime.now().astimezone():%Y-%m-%d %H:%M %Z}, in one"
        f" run of {elapsed:.0f} s.  Every time is the median of interleaved repeats (each"
        " contender once per round, in rotating order); every ratio is the median of the"
        " per-round ratios.  The machine is shared with other work, so absolute times move"
        " by tens of per cent between runs: read the ratios.",
        "",
        "## Machine and versions",
        "",
        f"- CPU: {info['cpu']}, {info['cores']} cores; memory {info['memory']}",
        f"- OS: {info['os']}; Python {info['python']}",
        "- " + ", ".join(f"{k} {v}" for k, v in ver.items()),
        "- environment: "
        + ", ".join(f"`{k}` = {os.environ.get(k, 'not set')}" for k in ENVIRONMENT),
        f"- load average (1 / 5 / 15 min) before: {load_before}; after: {load_average()}",
        "",
        "## Goals",
        "",
        *table_md(["goal", "measured", "status", "how"], [list(g) for g in rep.goals]),
        "",
        *(["### Why the goals not met are not met", "", *rep.misses, ""] if rep.misses else []),
        *rep.md,
        "## Notes",
        "",
        "- Time per section of this run: " + ", ".join(f"{a} {b}" for a, b in spent) + ".",
        "- `robokin.calibrate` runs BLAS on one thread (threadpoolctl) from 10⁴ samples: its"
        " BLAS work is on blocks of a few columns, memory-bound, and OpenBLAS's helper threads"
        " stall it on a busy machine; the lstsq floor runs with the default threads.",
        "- The command line asks numpy for plain memory pages (`NUMPY_MADVISE_HUGEPAGE=0`"
        " unless set): with huge pages, the kernel's compaction made a 10⁶-sample calibration"
        " 0.5–1.4 s slower, and erratic, on this machine.",
        "- The numpy backend is the default for one-off work and the fallback without numba;"
        " both backends are tested against Pinocchio to 1e-12.",
        "- Regenerate with `.venv/bin/python scripts/bench.py` (writes this file); `--quick`"
        " for a short run; `--only SECTION[,SECTION…]` for some sections"
        f" ({', '.join(SECTIONS)}).",
        "",
    ]
    return "\n".join(md)
