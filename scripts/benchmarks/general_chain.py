"""``robokin calibrate`` on general 6-joint chains as whole processes: the UR5's table
(``dh,world,marker``) and its vendor URDF (``placement,world,marker``) at 10⁶ samples, each
against its floor (reading the file with polars and one plain numpy forward-kinematics pass),
with peak memory; and ``--params auto`` on 30 poses and on 10⁵ samples, the latter against
the fixed calibration of the model it chooses, named."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from benchmarks.common import (
    Children,
    Files,
    Race,
    Report,
    fmt_ratio,
    fmt_time,
    mib,
    race,
    robokin_argv,
    run_child,
    table_md,
)
from benchmarks.floors import (
    CALIBRATE_DH_FLOOR,
    CALIBRATE_URDF_FLOOR,
    dh_rows,
    floor_argv,
    urdf_joints,
)
from benchmarks.real_arms import UR5_SETUP

FLOOR_GOAL = 1.0  # × the floor, as whole processes
PEAK_GOAL = 2**30  # [bytes] peak resident memory at 10⁶ samples
AUTO_SMALL_GOAL = 2.0  # [s] ``--params auto`` on 30 poses, the whole process
AUTO_GOAL = 3.0  # × the fixed calibration of the model auto chooses
UNITS = ["--units", "mm", "--angles", "deg"]


def _simulate(arm: str, n: int, path: Path) -> Path:
    """``robokin simulate`` of the README's tracker set-up (1 m away, turned 30°, 0.05 mm)."""
    perturb = "dh=0.5,0.03" if arm == "ur5" else "placement=1,0.0573"
    if not path.exists():
        run_child([*robokin_argv(), "simulate", arm, "-n", str(n), "--noise", "0.05",
                   *UR5_SETUP, "--perturb", perturb, "--seed", "3", "-o", str(path)])  # fmt: skip
    return path


def _calibrate(arm: str, path: Path, params: list[str], out: Path) -> list[str]:
    return [*robokin_argv(), "calibrate", arm, str(path), "--params", *params, *UNITS,
            "--out-dir", str(out)]  # fmt: skip


def floor_races(files: Files, quick: bool) -> dict[str, Any]:
    """The table's and the URDF's calibration at N samples against their floors, interleaved
    (every contender once per round)."""
    from robokin.urdf.examples import example_path

    n = 10**5 if quick else 10**6
    folder = files.folder / "general-chain"
    folder.mkdir(exist_ok=True)
    urdf = str(example_path("ur5")[0])
    cases = {
        "table": ("ur5", "dh,world,marker", CALIBRATE_DH_FLOOR, dh_rows("ur5"), "DH"),
        "urdf": (urdf, "placement,world,marker", CALIBRATE_URDF_FLOOR, urdf_joints(urdf),
                 "URDF-chain"),
    }  # fmt: skip
    children = Children()
    contenders, names = {}, {}
    for case, (arm, params, floor, model, kind) in cases.items():
        path = _simulate(arm, n, folder / f"{case}-{n}.csv")
        run_child(_calibrate(arm, _simulate(arm, 100, folder / f"{case}-100.csv"), [params],
                             folder / f"warm-{case}"))  # fmt: skip  # bytecode, numba's cache
        stem = "ur5" if case == "table" else "ur5_robot.urdf"
        ours = f"robokin calibrate {stem} BIG.csv --params {params} --units mm --angles deg"
        theirs = f"polars read_csv + one numpy {kind} FK pass ({stem})"
        names[case] = (ours, theirs)
        contenders[ours] = children.contender(
            ours, _calibrate(arm, path, [params], folder / f"out-{case}")
        )
        contenders[theirs] = children.contender(theirs, floor_argv(floor, model, str(path)))
    # the files were just written (in the page cache); at 10⁶ one warm run costs a round
    r = race(contenders, 2 if quick else 3, budget=60.0, warm=quick, min_rounds=2)
    return {"race": r, "children": children, "names": names, "n": n}


def _chosen_params(out: Path) -> list[str]:
    """The model ``--params auto`` chose (its ``calibration.json``), as flags naming it."""
    data = json.loads((out / "calibration.json").read_text())
    selection = data["selection"]
    chosen = next(c for c in selection["candidates"] if c["label"] == selection["chosen"])
    flags = [",".join(chosen["params"])]
    if chosen["prior"]:  # the tolerances in the file's units: millimetres and degrees
        length, angle = data["prior"]["length"] * 1e3, math.degrees(data["prior"]["angle"])
        flags += ["--prior", f"length={length!r},angle={angle!r}"]
    return flags


def auto_races(files: Files, quick: bool) -> dict[str, Any]:
    """``--params auto`` on 30 poses, and on N samples beside the calibration of the model it
    chooses named by ``--params`` (and ``--prior``), interleaved."""
    n = 10**4 if quick else 10**5
    folder = files.folder / "general-chain"
    folder.mkdir(exist_ok=True)
    small = _simulate("ur5", 30, folder / "auto-30.csv")
    big = _simulate("ur5", n, folder / f"auto-{n}.csv")
    run_child(_calibrate("ur5", big, ["auto"], folder / "auto-first"))
    named = _chosen_params(folder / "auto-first")
    names = {
        "small": "robokin calibrate ur5 30-POSES.csv --params auto",
        "auto": f"robokin calibrate ur5 {n:,}.csv --params auto",
        "named": f"robokin calibrate ur5 {n:,}.csv --params {' '.join(named)}",
    }
    runs = {
        "small": _calibrate("ur5", small, ["auto"], folder / "auto-small"),
        "auto": _calibrate("ur5", big, ["auto"], folder / "auto-big"),
        "named": _calibrate("ur5", big, named, folder / "named-big"),
    }
    children = Children()
    contenders = {names[k]: children.contender(names[k], argv) for k, argv in runs.items()}
    r = race(contenders, 3 if quick else 5, budget=60.0)
    return {"race": r, "children": children, "names": names, "n": n}


def robust_run(files: Files, quick: bool) -> dict[str, Any]:
    """``--loss huber`` on the table's file of the floor race (its N samples), once: a large
    file's robust fit on the normal equations (robokin/calibration/robust.py)."""
    n = 10**5 if quick else 10**6
    folder = files.folder / "general-chain"
    path = _simulate("ur5", n, folder / f"table-{n}.csv")
    argv = _calibrate("ur5", path, ["dh,world,marker", "--loss", "huber"], folder / "huber")
    wall, peak, _ = run_child(argv)
    return {"n": n, "wall": wall, "peak": peak}


def section_general_chain(rep: Report) -> None:
    floors = floor_races(rep.files, rep.quick)
    autos = auto_races(rep.files, rep.quick)
    robust = robust_run(rep.files, rep.quick)
    _floor_goals(rep, floors)
    _auto_goals(rep, autos)
    rep.goal(
        f"`robokin calibrate ur5 BIG.csv --params dh,world,marker --loss huber`,"
        f" {robust['n']:,} samples: peak memory ≤ 1 GiB",
        mib(robust["peak"]),
        robust["peak"] <= PEAK_GOAL,
        "`wait4` rusage of the child, one run",
        "the robust fit holds more than the least-squares one.",
    )
    n = floors["n"]
    rep.md += [
        f"## General chains: `robokin calibrate` of the UR5's table and URDF at {n:,} samples,"
        " and `--params auto`",
        "",
        "Fresh processes, interleaved rounds, medians; peak resident memory from `wait4`."
        "  The files are the README's tracker set-up (`robokin simulate ur5 -n N --noise 0.05"
        " --units mm --angles deg --world 1000,200,300,0,0,30 --marker 30,-20,80 --perturb"
        " dh=0.5,0.03 --seed 3`; for the URDF, example-robot-data's `ur5_robot.urdf` with"
        " `--perturb placement=1,0.0573`).  A floor is what the command cannot avoid: polars's"
        " `read_csv` of the file and one plain numpy forward-kinematics pass over its samples"
        " (the DH rows, or per URDF joint its fixed origin then the rotation about its axis;"
        " scripts/benchmarks/floors.py).",
        "",
        *_floor_table(floors),
        "",
        f"The same file with `--loss huber` (one run): {fmt_time(robust['wall'])} in"
        f" {mib(robust['peak'])}.  From 131 072 samples a robust loss is fitted on the normal"
        " equations, one pass over the samples per step (robokin/calibration/robust.py);"
        " scipy's `least_squares` with the dense Jacobian took 42 s in 5.2 GiB at 10⁶ samples"
        " (measured once when the change was made).",
        "",
        "`--params auto` above 3000 training samples chooses on a seeded draw of whole poses"
        " (5 folds) and then fits the winner on every sample; *named* is that winner given by"
        " `--params` (and `--prior`), the same fit without the choice.",
        "",
        *_auto_table(autos),
        "",
    ]


def _floor_table(result: dict[str, Any]) -> list[str]:
    r: Race = result["race"]
    peak = result["children"].peak
    rows = []
    for ours, theirs in result["names"].values():
        rows.append([f"`{ours}`", fmt_time(r.median(ours)), fmt_ratio(r.ratio(ours, theirs)),
                     mib(peak.get(ours)), str(len(r.times[ours]))])  # fmt: skip
        rows.append([f"floor: {theirs}", fmt_time(r.median(theirs)), "1×", mib(peak.get(theirs)),
                     str(len(r.times[theirs]))])  # fmt: skip
    return table_md(["contender", "median", "ratio to the floor", "peak memory", "runs"], rows)


def _auto_table(result: dict[str, Any]) -> list[str]:
    r: Race = result["race"]
    names, peak = result["names"], result["children"].peak
    rows = []
    for key, name in names.items():
        versus = fmt_ratio(r.ratio(name, names["named"])) if key == "auto" else "—"
        rows.append([f"`{name}`", fmt_time(r.median(name)), versus, mib(peak.get(name)),
                     str(len(r.times[name]))])  # fmt: skip
    return table_md(["command", "median", "ratio to named", "peak memory", "runs"], rows)


def _floor_goals(rep: Report, result: dict[str, Any]) -> None:
    r: Race = result["race"]
    peak = result["children"].peak
    n = result["n"]
    how = "whole processes, interleaved, medians"
    for ours, theirs in result["names"].values():
        ratio = r.ratio(ours, theirs)
        rep.goal(
            f"`{ours}`, {n:,} samples: ≤ {FLOOR_GOAL:g}× its floor ({theirs})",
            "—" if ratio is None else f"{ratio:.2f}×",
            None if ratio is None else ratio <= FLOOR_GOAL,
            how,
            f"robokin {fmt_time(r.median(ours))} against {fmt_time(r.median(theirs))}.",
        )
        rep.goal(
            f"`{ours}`, {n:,} samples: peak memory ≤ 1 GiB",
            mib(peak.get(ours)),
            None if ours not in peak else peak[ours] <= PEAK_GOAL,
            "`wait4` rusage of the child",
            f"the floor's peak was {mib(peak.get(theirs))}.",
        )


def _auto_goals(rep: Report, result: dict[str, Any]) -> None:
    r: Race = result["race"]
    names, n = result["names"], result["n"]
    small = r.median(names["small"])
    rep.goal(
        f"`--params auto` on 30 poses (UR5 table): < {AUTO_SMALL_GOAL:g} s whole process",
        fmt_time(small),
        None if small is None else small < AUTO_SMALL_GOAL,
        "whole process, median",
    )
    ratio = r.ratio(names["auto"], names["named"])
    rep.goal(
        f"`--params auto` on {n:,} samples: ≤ {AUTO_GOAL:g}× the fixed calibration of the model"
        " it chooses",
        "—" if ratio is None else f"{ratio:.2f}×",
        None if ratio is None else ratio <= AUTO_GOAL,
        "whole processes, interleaved, medians",
        f"auto {fmt_time(r.median(names['auto']))} against"
        f" {fmt_time(r.median(names['named']))} for `{names['named']}`.",
    )
