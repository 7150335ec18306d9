#!/usr/bin/env python3
"""How fast the compiled CSV parser reads a file's body, against polars on the same bytes.

    .venv/bin/python -m robokin simulate ur5 -n 1000000 --noise 0.0005 -o /tmp/ur5.csv
    .venv/bin/python scripts/bench_csv_parse.py /tmp/ur5.csv             # 5 repeats
    .venv/bin/python scripts/bench_csv_parse.py /tmp/ur5.csv --repeats 9

In this process, warm: ``csv_block.compiled_parse`` with the kernel numba compiles here
(robokin/io/_numba_csv.py) on one thread and on two, and ``csv_block._polars``, every column
read, interleaved repeats; it prints each one's median wall time, bytes per nanosecond and
CPU time, after checking the three give the same array bit for bit.  No test asserts a
time; this script measures it.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from robokin.io import _numba_csv, csv_block


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("csv", type=Path, help="a measurements file")
    parser.add_argument("--repeats", type=int, default=5, help="default 5")
    args = parser.parse_args()
    data = args.csv.read_bytes()
    found = csv_block.header_of(data)
    if found is None:
        raise SystemExit(f"{args.csv}: no header")
    _, body, header = found
    width = len(header.split(","))
    end = len(data.rstrip(b"\n"))
    n = data.count(b"\n", body, end) + 1
    used = list(range(width))

    def compiled(split: int) -> Callable[[], np.ndarray | None]:
        def run() -> np.ndarray | None:
            saved = csv_block.SPLIT_FROM
            csv_block.SPLIT_FROM = split
            try:
                return csv_block.compiled_parse(data, body, end, n, width, used, _numba_csv)
            finally:
                csv_block.SPLIT_FROM = saved

        return run

    runs: dict[str, Callable[[], np.ndarray | None]] = {
        "compiled, 1 thread": compiled(1 << 62),
        "compiled, 2 threads": compiled(0),
        "polars": lambda: csv_block._polars(data, body, end, n, width, used),
    }
    first = [run() for run in runs.values()]  # and compiles the kernel
    if any(v is None for v in first) or len({v.tobytes() for v in first if v is not None}) > 1:
        raise SystemExit("the parsers disagree")
    wall: dict[str, list[float]] = {name: [] for name in runs}
    cpu: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(args.repeats):
        for name, run in runs.items():
            start, used_cpu = time.perf_counter(), time.process_time()
            run()
            wall[name].append(time.perf_counter() - start)
            cpu[name].append(time.process_time() - used_cpu)
    print(f"{args.csv}: {end - body} bytes, {n} rows, {width} columns; {os.cpu_count()} CPUs,"
          f" load {os.getloadavg()[0]:.1f}; medians of {args.repeats}")  # fmt: skip
    for name in runs:
        seconds = statistics.median(wall[name])
        print(f"{name:20s} {seconds * 1e3:7.1f} ms  {(end - body) / seconds / 1e9:.3f} bytes/ns"
              f"  (CPU {statistics.median(cpu[name]) * 1e3:.0f} ms)")  # fmt: skip


if __name__ == "__main__":
    main()
