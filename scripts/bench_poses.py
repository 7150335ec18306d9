#!/usr/bin/env python3
"""How long ``robokin poses`` takes: K poses of the UR5 from M candidates, stage by stage.

    .venv/bin/python scripts/bench_poses.py              # 30 poses from 5000, 5 repeats
    .venv/bin/python scripts/bench_poses.py -n 15 --candidates 20000 --repeats 3

For one marker (``dh,world,marker``: 33 names, 25 identifiable) and for two markers (36
names, 28 identifiable, 6 coordinates per pose) it prints the median wall time of the whole
plan and of its stages: the candidates' Jacobian, the greedy selection, the exchange passes
and the comparison with random sets.  No test asserts a time; this script measures it.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np

import robokin
from robokin.plan import design
from robokin.plan.poses import campaign_model, jacobian_blocks, plan_poses


def _median_time(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def _case(table: robokin.Table, label: str, markers: np.ndarray, args: argparse.Namespace) -> None:
    params = ["dh", "world", "marker"]
    whole, plan = _median_time(
        lambda: plan_poses(table, args.n, params, args.candidates, markers=markers),
        args.repeats,
    )
    model, _ = campaign_model(table, params, markers)
    Q = np.random.default_rng(0).uniform(*table.limits(), size=(args.candidates, 6))
    t_jac, (_, blocks) = _median_time(lambda: jacobian_blocks(model, Q), args.repeats)
    columns = [model.names.index(n) for n in plan.params]
    scaled = blocks[:, :, columns]
    scaled = scaled / np.sqrt(np.mean(np.sum(scaled**2, axis=1), axis=0))
    t_greedy, start = _median_time(lambda: design.greedy(scaled, args.n), args.repeats)
    t_exchange, swapped = _median_time(lambda: design.exchange(scaled, start), args.repeats)
    rng = np.random.default_rng(1)
    sets = [rng.choice(len(Q), size=args.n, replace=False) for _ in range(200)]
    scale = np.ones(len(columns))
    t_random, _ = _median_time(
        lambda: [design.indices(scaled, s, scale, 5e-5) for s in sets], args.repeats
    )
    print(
        f"  {label}: {len(model.names)} names, {len(plan.params)} identifiable,"
        f" {blocks.shape[1]} coordinates per pose"
    )
    print(f"    whole plan_poses        {whole:7.3f} s")
    print(f"    candidates' Jacobian    {t_jac:7.3f} s")
    print(f"    greedy selection        {t_greedy:7.3f} s")
    print(
        f"    exchange passes         {t_exchange:7.3f} s  ({swapped.swaps} swaps,"
        f" {swapped.passes} passes)"
    )
    print(f"    200 random sets         {t_random:7.3f} s")
    print(
        f"    log det planned {plan.chosen.log_det:.2f} (greedy {plan.greedy_log_det:.2f}),"
        f" random median {plan.random.log_det:.2f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-n", type=int, default=30, help="poses to plan (default 30)")
    parser.add_argument("--candidates", type=int, default=5000, help="default 5000")
    parser.add_argument("--repeats", type=int, default=5, help="default 5")
    args = parser.parse_args()
    table = robokin.load_table("ur5")
    print(f"robokin poses on {platform.node()} ({os.cpu_count()} CPUs), numpy {np.__version__}")
    print(f"ur5, -n {args.n}, --candidates {args.candidates}, median of {args.repeats} runs")
    cases = {
        "one marker": np.array([[0.03, -0.02, 0.08]]),
        "two markers": np.array([[0.03, -0.02, 0.08], [-0.05, 0.04, 0.06]]),
    }
    for label, markers in cases.items():
        _case(table, label, markers, args)


if __name__ == "__main__":
    main()
