"""``robokin simulate`` of 10⁶ samples as a whole process, against its floor: one numpy
forward-kinematics pass and polars's ``write_csv`` of the same columns."""

from __future__ import annotations

from typing import Any

from benchmarks.common import Children, Files, Report, fmt_time, race, robokin_argv
from benchmarks.floors import SIMULATE_FLOOR, dh_rows, floor_argv

SIMULATE_GOAL = 2.0  # × the floor, as whole processes


def simulate_race(files: Files, quick: bool) -> dict[str, Any]:
    """Medians of ``robokin simulate ur5 -n N --noise 0.05e-3 -o FILE`` and of its floor,
    interleaved."""
    n = 100_000 if quick else 1_000_000
    out = files.folder / "simulate"
    out.mkdir(exist_ok=True)
    children = Children()
    ours = f"robokin simulate ur5 -n {n:,} --noise 0.05e-3 -o big.csv"
    argv = [*robokin_argv(), "simulate", "ur5", "-n", str(n), "--noise", "0.05e-3",
            "-o", str(out / "ours.csv")]  # fmt: skip
    floor = "numpy FK pass + polars write_csv"
    contenders = {
        ours: children.contender(ours, argv),
        floor: children.contender(
            floor, floor_argv(SIMULATE_FLOOR, dh_rows("ur5"), str(n), "5e-5", str(out / "f.csv"))
        ),
    }
    r = race(contenders, 3 if quick else 5, budget=60.0, warm=True)
    return {"race": r, "ours": ours, "floor": floor, "n": n}


def section_simulate(rep: Report) -> None:
    result = simulate_race(rep.files, rep.quick)
    r, ours, floor = result["race"], result["ours"], result["floor"]
    ratio = r.ratio(ours, floor)
    ok = None if ratio is None else ratio <= SIMULATE_GOAL
    rep.goal(
        f"`robokin simulate` of {result['n']:,} samples ≤ {SIMULATE_GOAL:g}× its floor",
        "—" if ratio is None else f"{ratio:.2f}×",
        ok,
        "whole processes, interleaved, medians",
        "the CSV text and the perturbation are the gap (see the section)",
    )
    rep.md += [
        f"## `robokin simulate`: {result['n']:,} samples, as a whole process",
        "",
        "Fresh processes, interleaved rounds, medians.  The floor is what the command cannot"
        " avoid: one numpy pass of the UR5's DH chain over the samples, the noise, and polars's"
        " `write_csv` of the same columns (index, q1 … q6, x, y, z) to the same disk.",
        "",
        "| contender | median | ratio to the floor | goal |",
        "|---|---|---|---|",
        f"| `{ours}` | {fmt_time(r.median(ours))} | "
        f"{'—' if ratio is None else f'{ratio:.2f}×'} | ≤ {SIMULATE_GOAL:g}× "
        f"({'—' if ok is None else 'met' if ok else 'not met'}) |",
        f"| floor: {floor} | {fmt_time(r.median(floor))} | 1× | |",
        "",
    ]
