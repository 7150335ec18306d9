"""``robokin calibrate`` as a whole process against the reference study's script
(scripts/reference_study.py), with peak memory and the command's time stage by stage."""

from __future__ import annotations

import json
import statistics
import sys
from typing import Any

import numpy as np

from benchmarks.common import (
    ROOT,
    STUDY_NOISE,
    Children,
    Files,
    Report,
    faster_text,
    fmt_ratio,
    fmt_time,
    mib,
    race,
    robokin_argv,
    run_child,
    table_md,
)

WARM_KERNELS = r"""
import numpy as np
import robokin
from robokin.kinematics import batch
table = robokin.load_table("anthropomorphic")
Q = np.zeros((10, 3))
batch.fk_batch(table, Q, backend="numba")
batch.fk_batch(table, Q, frames=True, backend="numba")
trig = batch.joint_trig(table, Q, backend="numba")
batch.positions_and_jacobian(table, Q, backend="numba")
batch.positions_and_jacobian(table, Q, contract=np.ones((3, 4, 1)), trig=trig, backend="numba")
import os
from robokin.calibration.simulation import simulate
os.environ["ROBOKIN_BACKEND"] = "numba"  # the calibration's own kernels too
robokin.calibrate(table, simulate(table, 50, 0.01, seed=1))
"""


STAGES = r"""
import json, os, sys, time
os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")  # as the command line does (robokin/cli)
marks = [("start", time.perf_counter())]
from robokin.io.measurements import read_measurements
from robokin.model.tables import load_table
marks.append(("import numpy and robokin", time.perf_counter()))
from robokin.calibration import pipeline as calibration
from robokin.calibration.report import files as report
marks.append(("import the calibration", time.perf_counter()))
table = load_table("anthropomorphic")
m = read_measurements(sys.argv[1], table)
marks.append(("read the CSV", time.perf_counter()))
result = calibration.calibrate(table, m)
marks.append(("fit, identifiability, statistics", time.perf_counter()))
report.plot_png(result)
marks.append(("draw the PNG (with its imports)", time.perf_counter()))
from robokin.calibration.report.html import report_html
report_html(result)
marks.append(("calibration.html", time.perf_counter()))
from pathlib import Path
from robokin.io.files import json_text
from robokin.urdf.write import to_urdf
toml, urdf = report.dump_table(result.table, "comment"), to_urdf(result.table)
json_text(result.to_dict())
marks.append(("TOML, URDF, JSON", time.perf_counter()))
from robokin.calibration.readback import check_files, fitted
expected = fitted(result.table, result.frames, [m], result.residuals_after)
check_files([(Path("arm.toml"), toml), (Path("arm.urdf"), urdf)], result.table, expected)
marks.append(("read back the TOML and URDF (Pinocchio's import included)", time.perf_counter()))
print(json.dumps([(name, t - marks[i][1]) for i, (name, t) in enumerate(marks[1:])]))
"""


def whole_process(files: Files, sizes: list[int], quick: bool) -> dict[int, Any]:
    """``robokin calibrate`` (fit + TOML + URDF + JSON + PNG) against the reference study's
    script, as whole processes, at each size; and where robokin's time goes."""
    run_child([sys.executable, "-c", WARM_KERNELS])  # numba's cache filled, if it is not
    out: dict[int, Any] = {}
    for n in sizes:
        path = files.csv(n)
        out_dir = files.folder / f"out-{n}"
        children = Children()
        contenders = {
            "robokin calibrate": children.contender(
                "robokin calibrate",
                [
                    *robokin_argv(),
                    "calibrate",
                    "anthropomorphic",
                    str(path),
                    "--out-dir",
                    str(out_dir),
                ],
            ),
            "reference script": children.contender(
                "reference script",
                [sys.executable, str(ROOT / "scripts" / "reference_study.py"), str(path)],
            ),
        }
        rounds = {500: 7, 10**5: 5}.get(n, 3)
        r = race(
            contenders,
            3 if quick else rounds,
            budget=30.0,
            warm=n < 10**6,  # page cache, bytecode; at 10⁶ the file was just written
            min_rounds=1,
        )
        ours = json.loads((out_dir / "calibration.json").read_text())["params"]
        estimate = np.array([ours[k]["estimate"] for k in ("l1", "l2", "l3")])
        line = children.stdout["reference script"].splitlines()[0]
        theirs = np.array([float(v) for v in line.split("=", 1)[1].split(",")])
        stages = None
        if r.median("robokin calibrate") < 8.0:  # a slow run would cost as much again
            runs = [
                json.loads(run_child([sys.executable, "-c", STAGES, str(path)])[2])
                for _ in range(1 if quick or n >= 10**6 else 3)
            ]
            stages = [
                (name, statistics.median(run[k][1] for run in runs))
                for k, (name, _) in enumerate(runs[0])
            ]
        out[n] = {
            "race": r,
            "children": children,
            "delta": float(np.abs(estimate - theirs).max()),
            "stages": stages,
            "simulate": files.made[n][1],
        }
    return out


def section_whole_process(rep: Report) -> None:
    sizes = [500, 10**4] if rep.quick else [500, 10**5, 10**6]
    result = whole_process(rep.files, sizes, rep.quick)
    md = [
        "## Whole processes: `robokin calibrate` against the reference study's script",
        "",
        "*robokin calibrate* is `robokin calibrate anthropomorphic FILE.csv --out-dir DIR` (read,"
        " fit with identifiability and statistics, then the calibrated TOML and URDF, read"
        " back by robokin's loader and Pinocchio, `calibration.png`, `calibration.html` and"
        " `calibration.json`); *reference script* is"
        " [`scripts/reference_study.py`](../scripts/reference_study.py), the reference study's"
        " method as its script did it: the CSV read row by row with `csv.reader`, a float32"
        " basis linear in l1, l2, l3, `scipy.optimize.fmin(ftol=1e-9)`, no files and no plot."
        "  Each is a fresh process (wall time from `Popen` to `wait4`; peak resident memory from"
        " `wait4`'s rusage), both read the same file made by `robokin simulate anthropomorphic"
        f" -n N --noise {STUDY_NOISE} --set l1=…,l2=…,l3=… --seed 7` (the study's lengths), with"
        " bytecode caching on, as on a user's machine.",
        "",
    ]
    md += _result_table(result)
    md += _stage_lines(result)
    rep.md += md
    _goals(rep, result)


def _result_table(result: dict[int, Any]) -> list[str]:
    """The table of times, ratios and peak memory by sample count."""
    rows = []
    for n, entry in result.items():
        r, children = entry["race"], entry["children"]
        rows.append(
            [
                f"{n:,}",
                fmt_time(r.median("robokin calibrate")),
                fmt_time(r.median("reference script")),
                fmt_ratio(r.ratio("reference script", "robokin calibrate")),
                mib(children.peak.get("robokin calibrate")),
                mib(children.peak.get("reference script")),
                f"{entry['delta']:.0e}",
                str(len(r.times["robokin calibrate"])),
            ]
        )
    return table_md(
        [
            "samples",
            "robokin calibrate",
            "reference script",
            "reference / robokin",
            "robokin peak memory",
            "reference peak memory",
            "max |Δl| [m]",
            "runs",
        ],
        rows,
    )


def _stage_lines(result: dict[int, Any]) -> list[str]:
    """Where the command's time goes, stage by stage."""
    md: list[str] = []
    md += [
        "",
        "max |Δl|: the largest difference between robokin's estimate and the reference"
        " script's (Nelder–Mead stops at its tolerance, in float32; robokin solves to"
        " convergence in float64).",
        "",
        "### Where `robokin calibrate`'s time goes",
        "",
        "A child process doing what the command does, stage by stage, one after the other"
        " (`robokin.cli` itself adds argument parsing and the atomic writes, and imports"
        " Pinocchio on a background thread beside the fit); medians of three"
        " runs below 10⁶ samples, one at 10⁶.",
        "",
    ]
    staged = {n: e["stages"] for n, e in result.items() if e["stages"]}
    if staged:
        names = [name for name, _ in next(iter(staged.values()))]
        rows = [[name] + [fmt_time(dict(staged[n])[name]) for n in staged] for name in names]
        rows.append(["(sum)"] + [fmt_time(sum(t for _, t in staged[n])) for n in staged])
        md += table_md(["stage"] + [f"{n:,} samples" for n in staged], rows)
    skipped = [n for n, e in result.items() if not e["stages"]]
    if skipped:
        md += [
            "",
            f"(Not staged at {', '.join(f'{n:,}' for n in skipped)} samples: a whole"
            " run took more than 8 s.)",
        ]
    simulate_times = ", ".join(f"{n:,}: {fmt_time(e['simulate'])}" for n, e in result.items())
    md += ["", f"Making the files with `robokin simulate` took {simulate_times}.", ""]
    return md


def _goals(rep: Report, result: dict[int, Any]) -> None:
    """The goals of the whole-process race."""
    for n, entry in result.items():
        r, children = entry["race"], entry["children"]
        slower = r.ratio("robokin calibrate", "reference script")
        faster = r.ratio("reference script", "robokin calibrate")
        how = "whole processes, medians of interleaved runs"
        why = (
            f"robokin {fmt_time(r.median('robokin calibrate'))} against"
            f" {fmt_time(r.median('reference script'))}"
        )
        if entry["stages"]:
            largest = sorted(entry["stages"], key=lambda st: -st[1])[:3]
            why += "; its largest stages: " + ", ".join(
                f"{name} {fmt_time(t)}" for name, t in largest
            )
        why += " (stage table above)."
        if n == 500:
            rep.goal(
                "`robokin calibrate`, 500 samples: ≤ 1× the reference script's time",
                f"{fmt_ratio(slower)} its time",
                slower is not None and slower <= 1.0,
                how,
                why,
            )
        elif n == 10**5:
            rep.goal(
                "`robokin calibrate`, 10⁵ samples: ≥ 4× faster than the reference script",
                faster_text(faster),
                faster is not None and faster >= 4,
                how,
                why,
            )
        elif n == 10**6:
            peak = children.peak.get("robokin calibrate", 0)
            rep.goal(
                "`robokin calibrate`, 10⁶ samples: ≥ 5× faster than the reference script",
                faster_text(faster),
                faster is not None and faster >= 5,
                how,
                why,
            )
            rep.goal(
                "`robokin calibrate`, 10⁶ samples: peak memory ≤ 1 GiB",
                mib(peak),
                peak <= 2**30,
                "`wait4` rusage of the child",
                f"the reference script's peak was {mib(children.peak.get('reference script'))}"
                " on the same file.",
            )
