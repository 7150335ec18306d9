#!/usr/bin/env python3
"""How long ``robokin poses`` takes: K poses of the UR5 from M candidates, stage by stage.

    .venv/bin/python scripts/bench_poses.py              # 30 poses from 5000, 5 repeats
    .venv/bin/python scripts/bench_poses.py -n 15 --candidates 20000 --repeats 3

For one marker (``dh,world,marker``: 33 names, 25 identifiable) and for two markers (36
names, 28 identifiable, 6 coordinates per pose) it prints the median wall time of the whole
plan and of its stages (scripts/benchmarks/poses.py, which the "poses" section of
scripts/bench.py also shows).  No test asserts a time; this script measures it.
"""

from __future__ import annotations

import argparse
import os
import platform

import numpy as np
from benchmarks.poses import MARKERS, plan_stages, stage_lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-n", type=int, default=30, help="poses to plan (default 30)")
    parser.add_argument("--candidates", type=int, default=5000, help="default 5000")
    parser.add_argument("--repeats", type=int, default=5, help="default 5")
    args = parser.parse_args()
    print(f"robokin poses on {platform.node()} ({os.cpu_count()} CPUs), numpy {np.__version__}")
    print(f"ur5, -n {args.n}, --candidates {args.candidates}, median of {args.repeats} runs")
    for label, markers in MARKERS.items():
        stages = plan_stages(args.n, args.candidates, markers, args.repeats)
        print("\n".join(stage_lines(label, stages)))


if __name__ == "__main__":
    main()
