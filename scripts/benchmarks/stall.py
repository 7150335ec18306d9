"""No stalls (stall): a fresh process calling ``fk_batch`` of 10⁵ configurations,
``calibrate`` of 10⁴ samples or ``ik`` of 10³ UR5 poses again and again under the default
backend, each call timed: the worst call against the median of its neighbours, and where
the switch to numba came (its load runs on a background thread; robokin/kinematics/backend.py).
"""

from __future__ import annotations

import json
import statistics
import sys
from typing import Any

from benchmarks.common import Report, child_env, fmt_time, run_child, table_md

STALL_CHILD = r"""
import json, sys, time
import numpy as np
import robokin
from robokin.kinematics import backend as choice

kind, calls = sys.argv[1], int(sys.argv[2])
if kind == "fk_batch":
    table = robokin.load_table("anthropomorphic")
    Q = np.random.default_rng(0).uniform(-np.pi, np.pi, size=(100000, 3))
    run = lambda: robokin.fk_batch(table, Q)
elif kind == "calibrate":
    from robokin.calibration.simulation import simulate
    table = robokin.load_table("anthropomorphic")
    data = simulate(table, 10000, 0.001, {"l1": 1.1, "l2": 0.9}, seed=1)
    run = lambda: robokin.calibrate(table, data)
else:
    table = robokin.load_table("ur5")
    Q = np.random.default_rng(1).uniform(-2.0, 2.0, size=(1000, 6))
    T = robokin.fk_batch(table, Q, backend="numpy")
    run = lambda: robokin.ik(table, T)  # each call counts 6·10⁵ towards LOAD_AFTER (6·10⁶)
times, numba, started = [], [], None
for k in range(calls):
    numba.append(choice.numba_loaded())  # from the call's start (the one that switches: no)
    begin = time.perf_counter()
    run()
    times.append(time.perf_counter() - begin)
    if started is None and getattr(choice, "_loader", None) is not None:
        started = k
print(json.dumps({"times": times, "numba": numba, "started": started}))
"""

CALLS = {"fk_batch": 200, "calibrate": 500, "ik": 320}
QUICK_CALLS = {"fk_batch": 180, "calibrate": 450, "ik": 290}
HEADER = ["workload", "calls", "load started", "numba from", "per call before",
          "while loading", "after", "near the switch", "worst anywhere"]  # fmt: skip
NEIGHBOURS = 5  # calls on each side whose median a call is held to


def stalls(times: list[float], numba: list[bool]) -> list[float]:
    """Each call's time over the median of its :data:`NEIGHBOURS` on each side that ran on
    the same backend (numba's calls are several times faster: a numpy call beside them is
    not slow because of the switch); ``numba[k]``: whether the process ran numba when call
    ``k`` began, so the call during which the load finished, which ran numpy for some or
    all of its batches, is held to the numpy calls before it.  The process's first call,
    which pays first-use costs of its own, left out."""
    ratios = []
    for k in range(1, len(times)):
        same = [j for j in range(1, len(times)) if j != k and numba[j] == numba[k]]
        before = [times[j] for j in same if j < k][-NEIGHBOURS:]
        after = [times[j] for j in same if j > k][:NEIGHBOURS]
        ratios.append(times[k] / statistics.median(before + after) if before + after else 1.0)
    return ratios


def measure(kind: str, calls: int, built: bool = False) -> dict[str, Any]:
    """One workload in a fresh process: with the kernels built ahead of time (``built``:
    nothing to load, no switch), or without (``ROBOKIN_AOT=0``: numba's load)."""
    env = {k: v for k, v in child_env().items() if k != "ROBOKIN_BACKEND"}
    env["ROBOKIN_AOT"] = "1" if built else "0"
    _, _, text = run_child([sys.executable, "-c", STALL_CHILD, kind, str(calls)], env)
    out: dict[str, Any] = json.loads(text)
    times, numba = out["times"], out["numba"]
    ratios = stalls(times, numba)
    switch = numba.index(True) if True in numba else None
    out["worst"] = max(ratios)
    out["worst at"] = ratios.index(out["worst"]) + 1
    out["switch"] = switch
    if switch is not None and out["started"] is not None:
        near = range(max(1, out["started"] - 1), min(len(times), switch + 2))
        out["near switch"] = max(ratios[k - 1] for k in near)
        before = times[max(1, out["started"] - 10) : out["started"]] or times[1:2]
        out["loading"] = statistics.median(times[out["started"] : switch] or times[switch:])
        out["before"] = statistics.median(before)
        out["after"] = statistics.median(times[switch + 1 :] or times[switch:])
    return out


def section_stall(rep: Report) -> None:
    counts = QUICK_CALLS if rep.quick else CALLS
    rows, worst_near, built_rows, built_from = [], [], [], []
    for kind, calls in counts.items():
        out = measure(kind, calls, built=True)
        built_from.append(out["switch"])
        built_rows.append([f"`{kind}`", str(calls),
                           "—" if out["switch"] is None else f"call {out['switch'] + 1}",
                           fmt_time(statistics.median(out["times"][1:])),
                           f"{out['worst']:.2f}× (call {out['worst at'] + 1})"])  # fmt: skip
        out = measure(kind, calls)
        near = out.get("near switch")
        if near is not None:
            worst_near.append(near)
        rows.append([
            f"`{kind}`", str(calls),
            "—" if out["started"] is None else f"call {out['started'] + 1}",
            "—" if out["switch"] is None else f"call {out['switch'] + 1}",
            fmt_time(out.get("before")), fmt_time(out.get("loading")),
            fmt_time(out.get("after")),
            "—" if near is None else f"{near:.2f}×",
            f"{out['worst']:.2f}× (call {out['worst at'] + 1})",
        ])  # fmt: skip
    worst = max(worst_near) if worst_near else None
    switched = len(worst_near) == len(counts)
    at_once = all(k is not None and k <= 1 for k in built_from)
    rep.goal(
        "no stall: around the switch to numba, no call of repeated `fk_batch` (10⁵),"
        " `calibrate` (10⁴) or `ik` (10³ UR5 poses) > 3× the median of its neighbours",
        ("—" if worst is None else f"{worst:.2f}× at most without the build")
        + ("; with it compiled from the first call" if at_once else "; with it a switch"),
        switched and worst is not None and worst <= 3.0 and at_once,
        "fresh processes, each call timed; with the kernels built ahead of time nothing"
        " loads; without, numba's load on a background thread",
        why="the load ran past the last call" if not switched else
        "the loading thread's holds of the GIL are a few ms at most (docs/speed.md, 'No"
        " stalls'), so a call far slower than its neighbours is most likely the machine's"
        " other work taking the cores: compare 'worst anywhere', which counts calls away"
        " from the load too, and the calls' median slowdown during the load ('while"
        " loading' against 'per call before')",
    )  # fmt: skip
    rep.md += [
        "## No stalls: repeated calls in a fresh process",
        "",
        "Each workload in a fresh process under the default backend, every call timed."
        " Past `LOAD_AFTER` of numpy work the process starts loading numba on a background"
        " thread (robokin/kinematics/backend.py); the calls go on running numpy until the"
        " load has finished, then run numba. 'near the switch': the worst call from the one"
        " before the load started to the one after the switch, over the median of its"
        f" {NEIGHBOURS} neighbours on each side that ran the same backend from their start"
        " ('numba from': the first call that did); 'worst anywhere': the same over all calls"
        " but the first (which pays first-use costs; on a shared machine other work"
        " makes spikes too). `ik` counts each target as 100 configurations' numpy work"
        " towards `LOAD_AFTER`, so its load starts by the eleventh call.",
        "",
        *table_md(HEADER, rows),
        "",
        "Those processes ran without the kernels built ahead of time (`ROBOKIN_AOT=0`). With"
        " the build (robokin/kinematics/aot), the default, there is nothing to load: the"
        " compiled kernels run from the first call ('compiled from': the first call that"
        " began on them; the very first resolves the backend), and the worst call is"
        " held to its neighbours as above.",
        "",
        *table_md(["workload", "calls", "compiled from", "per call", "worst anywhere"], built_rows),
        "",
    ]
