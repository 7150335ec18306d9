"""The README's real-arm commands (UR5 calibrations, ``robokin poses``, ``robokin ik``) as
whole processes, beside the anthropomorphic calibration."""

from __future__ import annotations

from typing import Any

from benchmarks.common import Children, Files, Report, fmt_time, race, robokin_argv, run_child

UR5_SETUP = ["--units", "mm", "--angles", "deg", "--world", "1000,200,300,0,0,30",
             "--marker", "30,-20,80"]  # fmt: skip


def real_arms(files: Files, quick: bool) -> dict[str, Any]:
    """Times of ``robokin calibrate`` on the UR5 (table and vendor URDF), ``robokin poses``
    and ``robokin ik``, each a fresh process."""
    from robokin.urdf.examples import example_path

    folder = files.folder / "real-arms"
    folder.mkdir(exist_ok=True)
    tracker, urdf_tracker = folder / "tracker.csv", folder / "urdf_tracker.csv"
    urdf, _ = example_path("ur5")
    run_child([*robokin_argv(), "simulate", "ur5", "-n", "100", "--noise", "0.05", *UR5_SETUP,
               "--perturb", "dh=0.5,0.03", "--seed", "3", "-o", str(tracker)])  # fmt: skip
    run_child([*robokin_argv(), "simulate", str(urdf), "-n", "100", "--noise", "0.05",
               *UR5_SETUP, "--perturb", "placement=1,0.0573", "--seed", "3",
               "-o", str(urdf_tracker)])  # fmt: skip
    units = ["--units", "mm", "--angles", "deg"]
    children = Children()
    commands = {
        "calibrate anthropomorphic (500 samples)": [
            "calibrate", "anthropomorphic", str(files.csv(500)), "--out-dir", str(folder / "a")],
        "calibrate ur5 --params dh,world,marker (100 poses)": [
            "calibrate", "ur5", str(tracker), "--params", "dh,world,marker", *units,
            "--out-dir", str(folder / "b")],
        "calibrate ur5_robot.urdf --params placement,world,marker (100 poses)": [
            "calibrate", str(urdf), str(urdf_tracker), "--params", "placement,world,marker",
            *units, "--out-dir", str(folder / "c")],
        "poses ur5 -n 30 --params dh,world,marker (5000 candidates)": [
            "poses", "ur5", "-n", "30", "--params", "dh,world,marker", "--marker", "30,-20,80",
            "--units", "mm", "-o", str(folder / "planned.csv")],
    }  # fmt: skip
    contenders = {
        name: children.contender(name, [*robokin_argv(), *argv]) for name, argv in commands.items()
    }
    r = race(contenders, 2 if quick else 5, budget=60.0, min_rounds=1)
    lines: list[str] = []
    try:
        from bench_ik import bench_ik

        lines = bench_ik(n=2000 if quick else 10_000, others=50 if quick else 200)
    except ImportError as exc:  # its comparators are optional
        lines = [f"(robokin ik not compared: {exc})"]
    return {"race": r, "names": list(commands), "ik": lines}


def section_real_arms(rep: Report) -> None:
    result = real_arms(rep.files, rep.quick)
    r = result["race"]
    base = result["names"][0]
    rep.md += [
        "## Real arms: the UR5 calibrations, `robokin poses` and `robokin ik`",
        "",
        "Whole processes (`robokin …` from a shell, fresh each time: imports, reading, the fit"
        " with registration, base-parameter selection and statistics, and every output file),"
        " interleaved rounds, medians. The UR5 data are the README's: a simulated tracker 1 m"
        " away and turned 30°, 0.05 mm noise, millimetres and degrees.",
        "",
        "| command | median | vs the anthropomorphic calibration |",
        "|---|---|---|",
    ]
    for name in result["names"]:
        ratio = r.ratio(name, base)
        versus = "—" if name == base or ratio is None else f"{ratio:.2f}×"
        rep.md.append(f"| `robokin {name}` | {fmt_time(r.median(name))} | {versus} |")
    rep.md += ["", "### `robokin ik` against the Robotics Toolbox and ikpy", "", *result["ik"], ""]
