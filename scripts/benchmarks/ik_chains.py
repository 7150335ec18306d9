"""Inverse kinematics of a URDF chain of seven joints, and cold starts: ``robokin.ik`` on
example-robot-data's Panda (tip ``panda_link8``) against the Robotics Toolbox's compiled
``ik_LM`` on its own Panda, warm, in this process (ik-panda); and both tools as fresh
processes (import, the arm, the first call on the same targets) for the UR5 and the Panda
(ik-cold)."""

from __future__ import annotations

import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

import robokin
from benchmarks.common import Children, Report, child_env, fmt_time, keeping, race, with_backend
from benchmarks.fk import rtb_import
from benchmarks.ik_closed_form import load_kernels, ok_rate
from robokin.inverse.arm import Arm, arm_from_urdf
from robokin.kinematics.chain_kernels import chain_kinematics
from robokin.model.spatial import invert
from robokin.urdf.examples import example_path

RTB_GOAL = 0.5  # × the toolbox's ik_LM per target, warm
COLD_GOAL = 1.0  # × the toolbox's fresh process
NOISE = 0.1  # [rad] of the warm starts
TOL = 1e-9  # [m, rad]
TIP = "panda_link8"

OURS = "robokin.ik (batched)"
OURS_NUMPY = "robokin.ik (batched), numpy"
RTB = "RTB ik_LM, C++ (tol 1e-19), its Panda"

# the fresh processes: the same targets and starts, from a file; each prints its solutions'
# file, which this process checks with Pinocchio
ROBOKIN_CHILD = """
import sys
import numpy as np
import robokin
data = np.load(sys.argv[1])
tip = str(data["tip"]) or None
q = robokin.ik(str(data["model"]), data["T"], start=data["start"], tip=tip).q
np.save(sys.argv[2], q)
"""

RTB_CHILD = """
import sys
import numpy as np
import roboticstoolbox as rtb
data = np.load(sys.argv[1])
if str(data["kind"]) == "panda":
    ets = rtb.models.Panda().ets(end="panda_link8")
else:
    d, a, alpha, theta, lo, hi = data["dh"]
    ets = rtb.DHRobot([rtb.RevoluteDH(d=d[i], a=a[i], alpha=alpha[i], offset=theta[i],
                                      qlim=[lo[i], hi[i]]) for i in range(len(d))]).ets()
T, start = data["T"], data["start"]
q = np.array([ets.ik_LM(T[k], q0=start[k], tol=1e-19)[0] for k in range(len(T))])
np.save(sys.argv[2], q)
"""


def panda() -> Arm:
    path, _tip = example_path("panda")
    return arm_from_urdf(path, tip=TIP)


def targets(arm: Arm, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Tip poses ``(n, 4, 4)`` in the chain's base link of q uniform within the limits
    (fixed seed), and warm starts: the truth + N(0, NOISE)."""
    rng = np.random.default_rng(seed)
    Q = rng.uniform(arm.lower, arm.upper, size=(n, arm.n))
    T = invert(arm.T_root_base) @ chain_kinematics(arm.chain, Q, jacobian=False)[0]
    return T, Q + rng.normal(0.0, NOISE, Q.shape)


def _per_target_ratio(rounds: list[dict[str, float]], slow: str, fast: str) -> float | None:
    """Median over rounds of ``t_slow / t_fast`` (both on the same targets)."""
    pairs = [t[slow] / t[fast] for t in rounds if slow in t and fast in t]
    return statistics.median(pairs) if pairs else None


def panda_race(quick: bool) -> dict[str, Any]:
    """Interleaved medians on the same targets (2000, or 500 with ``quick``)."""
    n = 500 if quick else 2000
    arm = panda()
    T, warm = targets(arm, n)
    backend = load_kernels()
    out: dict[str, np.ndarray] = {}

    keep = keeping(out)

    contenders = {
        OURS: keep(OURS, lambda: robokin.ik(arm, T, start=warm).q),
        OURS_NUMPY: with_backend(
            "numpy", keep(OURS_NUMPY, lambda: robokin.ik(arm, T, start=warm).q)
        ),
    }
    rtb, version = rtb_import()
    if rtb is not None:
        ets = rtb.models.Panda().ets(end=TIP)
        contenders[RTB] = keep(RTB, lambda: np.array(
            [ets.ik_LM(T[k], q0=warm[k], tol=1e-19)[0] for k in range(n)]))  # fmt: skip
    r = race(contenders, 3 if quick else 7, budget=30.0)
    rates = {name: ok_rate(arm, q, arm.T_root_base @ T) for name, q in out.items()}
    return {"race": r, "rates": rates, "n": n, "version": version, "backend": backend}


def section_ik_panda(rep: Report) -> None:
    result = panda_race(rep.quick)
    r, rates, n = result["race"], result["rates"], result["n"]
    ratio = _per_target_ratio(r.rounds, OURS, RTB)
    ok = None if ratio is None else ratio <= RTB_GOAL and rates[OURS] == 100.0
    rep.goal(
        f"`robokin.ik` on the Panda URDF (7 joints), {n:,} full poses ≤ {RTB_GOAL:g}×"
        " RTB's ik_LM on its Panda per target, 100 % within 1e-9",
        "—" if ratio is None else f"{ratio:.2f}×, {rates[OURS]:.1f} %",
        ok,
        "warm, in this process, interleaved",
        "the redundancy step (up to 30 projections towards the start per target) and the"
        " Pinocchio check are most of the time",
    )
    rows = []
    for name in (OURS, OURS_NUMPY, RTB):
        median = r.median(name)
        if median is None:
            continue
        rows.append(f"| {name} | {n:,} | {fmt_time(median / n)} | {fmt_time(median)} |"
                    f" {rates.get(name, float('nan')):.1f} % |")  # fmt: skip
    rep.md += [
        f"## Inverse kinematics of a 7-joint URDF chain: the Panda, {n:,} full-pose targets",
        "",
        f"example-robot-data's `panda.urdf`, tip `{TIP}`; targets: the tip poses of q uniform"
        f" within the limits (seed 0); warm starts = truth + N(0, {NOISE} rad).  In this"
        f" process with numba's kernels loaded (robokin runs {result['backend']}; the numpy"
        " row is the fallback), interleaved rounds, medians; the toolbox (one target per"
        " call) on its own Panda model (`rtb.models.Panda()`, the same kinematics).  Within"
        " 1e-9: Pinocchio's forward kinematics at the returned joints (m and rad).",
        "",
        "| contender | targets | per target | total | within 1e-9 |",
        "|---|---|---|---|---|",
        *rows,
        "",
        f"Per target `robokin.ik` takes {'—' if ratio is None else f'{ratio:.2f}×'} the"
        f" toolbox's time ({result['version']}).",
        "",
    ]


def _cold_case(arm_name: str, quick: bool, folder: Path) -> tuple[Arm, Path, np.ndarray, int]:
    """The targets file of one arm for the children: its arm, the file, the targets."""
    if arm_name == "panda":
        arm, model, tip = panda(), str(example_path("panda")[0]), TIP
        n = 500 if quick else 2000
        T, warm = targets(arm, n)
        dh = np.zeros((6, 0))
    else:
        from robokin.inverse.arm import arm_from_table

        table = robokin.load_table("ur5")
        arm, model, tip = arm_from_table(table), "ur5", ""
        n = 1000 if quick else 10_000
        rng = np.random.default_rng(0)
        Q = rng.uniform(-np.pi, np.pi, size=(n, 6))
        T, warm = robokin.fk_batch(table, Q), Q + rng.normal(0.0, NOISE, Q.shape)
        lo, hi = table.limits()
        dh = np.array([[getattr(row, k) for row in table.rows()] for k in ("d", "a", "alpha",
                       "theta")] + [lo, hi])  # fmt: skip
    path = folder / f"{arm_name}.npz"
    np.savez(path, kind=arm_name, model=model, tip=tip, T=T, start=warm, dh=dh)
    return arm, path, T, n


def cold_race(quick: bool) -> list[dict[str, Any]]:
    """Per arm: fresh processes of robokin and the toolbox, interleaved, and the share of
    each one's solutions within TOL."""
    rtb, version = rtb_import()
    results = []
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        (folder / "robokin_child.py").write_text(ROBOKIN_CHILD)
        (folder / "rtb_child.py").write_text(RTB_CHILD)
        for arm_name in ("ur5", "panda"):
            arm, data, T, n = _cold_case(arm_name, quick, folder)
            children, contenders = Children(), {}
            scripts = {"robokin": "robokin_child.py", "RTB": "rtb_child.py"}
            for who, script in scripts.items():
                if who == "RTB" and rtb is None:
                    continue
                argv = [sys.executable, str(folder / script), str(data),
                        str(folder / f"{arm_name}_{who}.npy")]  # fmt: skip
                contenders[who] = children.contender(who, argv, child_env())
            r = race(contenders, 2 if quick else 5, budget=60.0, warm=False)
            in_root = arm.T_root_base @ T
            rates = {who: ok_rate(arm, np.load(folder / f"{arm_name}_{who}.npy"), in_root)
                     for who in contenders}  # fmt: skip
            results.append({"arm": arm_name, "race": r, "rates": rates, "n": n})
    return [dict(item, version=version) for item in results]


def section_ik_cold(rep: Report) -> None:
    results = cold_race(rep.quick)
    rows = []
    for item in results:
        r, n, label = (
            item["race"],
            item["n"],
            "UR5 (table)" if item["arm"] == "ur5" else "Panda (URDF)",
        )
        ratio = _per_target_ratio(r.rounds, "robokin", "RTB")
        ok = None if ratio is None else ratio <= COLD_GOAL and item["rates"]["robokin"] == 100.0
        rep.goal(
            f"`robokin.ik` cold on the {label}: a fresh process (import, the arm, {n:,}"
            f" full poses) ≤ {COLD_GOAL:g}× the toolbox's",
            "—" if ratio is None else f"{ratio:.2f}×, {item['rates']['robokin']:.1f} %",
            ok,
            "fresh processes, interleaved",
            "importing robokin and Pinocchio and building the arm's model come first",
        )
        for who in ("robokin", "RTB"):
            median = r.median(who)
            if median is not None:
                rows.append(f"| {label} | {who} | {n:,} | {fmt_time(median)} |"
                            f" {fmt_time(median / n)} | {item['rates'][who]:.1f} % |")  # fmt: skip
    rep.md += [
        "## Inverse kinematics cold: fresh processes",
        "",
        "Each contender a fresh process: import the tool, build the arm (robokin: `robokin.ik`"
        ' of the built-in `ur5` or of the Panda\'s URDF path with `tip="panda_link8"`; the'
        " toolbox: its DH UR5 of the same numbers, or `rtb.models.Panda()`), solve the same"
        " full-pose targets from the same warm starts (truth + N(0, 0.1 rad)) as the warm"
        " rows, write the joints; robokin in one batched call, the toolbox one `ik_LM` call"
        " (tol 1e-19) per target.  Interleaved rounds, medians of the whole process's wall"
        " time; within 1e-9 checked here with Pinocchio.",
        "",
        "| arm | tool | targets | process | per target | within 1e-9 |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
        f"Versions: {results[0]['version'] if results else '—'}.",
        "",
    ]
