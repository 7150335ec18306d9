"""``robokin poses`` as a whole process against its floor (the candidates' finite-difference
Jacobian in numpy), and the plan's stages timed in this process (``scripts/bench_poses.py``
prints them alone)."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

import robokin
from benchmarks.common import Children, Files, Report, fmt_time, race, robokin_argv
from benchmarks.floors import POSES_FLOOR, dh_rows, floor_argv
from robokin.plan import design
from robokin.plan.poses import campaign_model, jacobian_blocks, plan_poses

POSES_GOAL = 3.0  # × the floor, as whole processes
SMALL_GOAL = 1.0  # [s] the whole process from 5000 candidates
FD_PASSES = 19  # the nominal pass and one per identifiable DH entry of the UR5 (18)
MARKERS = {
    "one marker": np.array([[0.03, -0.02, 0.08]]),
    "two markers": np.array([[0.03, -0.02, 0.08], [-0.05, 0.04, 0.06]]),
}


def poses_race(files: Files, quick: bool) -> dict[str, Any]:
    """Medians of ``robokin poses ur5 -n 30 --params dh`` from 50 000 and 5000 candidates
    and of the floor (:data:`FD_PASSES` numpy passes over 50 000), interleaved."""
    out = files.folder / "poses"
    out.mkdir(exist_ok=True)
    children = Children()
    names = {m: f"robokin poses ur5 -n 30 --candidates {m} --params dh" for m in (50_000, 5000)}
    floor = f"{FD_PASSES} numpy FK passes over 50,000 candidates"
    contenders = {
        name: children.contender(name, [*robokin_argv(), "poses", "ur5", "-n", "30",
                                        "--candidates", str(m), "--params", "dh",
                                        "-o", str(out / f"p{m}.csv")])
        for m, name in names.items()
    }  # fmt: skip
    contenders[floor] = children.contender(
        floor, floor_argv(POSES_FLOOR, dh_rows("ur5"), "50000", str(FD_PASSES))
    )
    r = race(contenders, 3 if quick else 5, budget=60.0)
    stages = {
        label: plan_stages(30, 5000, markers, 1 if quick else 3)
        for label, markers in MARKERS.items()
    }
    return {"race": r, "big": names[50_000], "small": names[5000], "floor": floor,
            "stages": stages}  # fmt: skip


def _median_time(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def plan_stages(k: int, candidates: int, markers: np.ndarray, repeats: int) -> dict[str, Any]:
    """Median times [s] of ``plan_poses`` on the UR5 (``dh,world,marker``) and of its stages:
    the candidates' Jacobian, the greedy selection, the exchange passes, the random sets."""
    table, params = robokin.load_table("ur5"), ["dh", "world", "marker"]
    whole, plan = _median_time(
        lambda: plan_poses(table, k, params, candidates, markers=markers), repeats
    )
    model, _ = campaign_model(table, params, markers)
    Q = np.random.default_rng(0).uniform(*table.limits(), size=(candidates, 6))
    t_jac, (_, blocks) = _median_time(lambda: jacobian_blocks(model, Q), repeats)
    scaled = blocks[:, :, [model.names.index(n) for n in plan.params]]
    scaled = scaled / np.sqrt(np.mean(np.sum(scaled**2, axis=1), axis=0))
    t_greedy, start = _median_time(lambda: design.greedy(scaled, k), repeats)
    t_exchange, swapped = _median_time(lambda: design.exchange(scaled, start), repeats)
    rng = np.random.default_rng(1)
    sets = [rng.choice(len(Q), size=k, replace=False) for _ in range(200)]
    scale = np.ones(scaled.shape[2])
    t_random, _ = _median_time(
        lambda: [design.indices(scaled, s, scale, 5e-5) for s in sets], repeats
    )
    return {
        "names": len(model.names), "identifiable": len(plan.params), "rows": blocks.shape[1],
        "whole": whole, "jacobian": t_jac, "greedy": t_greedy, "exchange": t_exchange,
        "random": t_random, "swaps": swapped.swaps, "passes": swapped.passes,
        "log_det": plan.chosen.log_det, "greedy_log_det": plan.greedy_log_det,
    }  # fmt: skip


def stage_lines(label: str, s: dict[str, Any]) -> list[str]:
    """One case of :func:`plan_stages` as text lines."""
    return [
        f"  {label}: {s['names']} names, {s['identifiable']} identifiable,"
        f" {s['rows']} coordinates per pose",
        f"    whole plan_poses        {s['whole']:7.3f} s",
        f"    candidates' Jacobian    {s['jacobian']:7.3f} s",
        f"    greedy selection        {s['greedy']:7.3f} s",
        f"    exchange passes         {s['exchange']:7.3f} s  ({s['swaps']} swaps,"
        f" {s['passes']} passes)",
        f"    200 random sets         {s['random']:7.3f} s",
        f"    log det planned {s['log_det']:.2f} (greedy {s['greedy_log_det']:.2f})",
    ]


def section_poses(rep: Report) -> None:
    result = poses_race(rep.files, rep.quick)
    r, big, small, floor = result["race"], result["big"], result["small"], result["floor"]
    ratio, t_small = r.ratio(big, floor), r.median(small)
    ok = None if ratio is None else ratio <= POSES_GOAL
    small_ok = None if t_small is None else t_small < SMALL_GOAL
    rep.goal(f"`robokin poses` from 50,000 candidates ≤ {POSES_GOAL:g}× its floor",
             "—" if ratio is None else f"{ratio:.2f}×", ok, "whole processes, interleaved",
             "the exchange passes are the gap (see the section's stages)")  # fmt: skip
    rep.goal(f"`robokin poses` from 5000 candidates < {SMALL_GOAL:g} s", fmt_time(t_small),
             small_ok, "whole process, median")  # fmt: skip
    rep.md += [
        "## `robokin poses`: 30 poses of the UR5 from 50,000 and 5000 candidates",
        "",
        "Fresh processes, interleaved rounds, medians.  The floor is the Jacobian the plan"
        f" needs, done the plainest way: {FD_PASSES} numpy passes of the UR5's DH chain over"
        " 50,000 random configurations (a finite-difference Jacobian of the 18 DH entries).",
        "",
        "| contender | median | ratio to the floor | goal |",
        "|---|---|---|---|",
        f"| `{big}` | {fmt_time(r.median(big))} | {'—' if ratio is None else f'{ratio:.2f}×'}"
        f" | ≤ {POSES_GOAL:g}× ({'—' if ok is None else 'met' if ok else 'not met'}) |",
        f"| `{small}` | {fmt_time(t_small)} | — | < {SMALL_GOAL:g} s"
        f" ({'—' if small_ok is None else 'met' if small_ok else 'not met'}) |",
        f"| floor: {floor} | {fmt_time(r.median(floor))} | 1× | |",
        "",
        "The plan's stages in this process (`plan_poses` of 30 poses from 5000 candidates,"
        " `dh,world,marker`; `scripts/bench_poses.py` prints the same for other sizes):",
        "",
        "```",
        *[line for label, s in result["stages"].items() for line in stage_lines(label, s)],
        "```",
        "",
    ]
