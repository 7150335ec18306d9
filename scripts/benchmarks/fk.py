"""Forward kinematics in this process, warm: ``robokin.fk`` against raw Pinocchio (latency),
``fk_batch`` against a Pinocchio loop and the Robotics Toolbox (batched), and the DH-entry
Jacobian's throughput."""

from __future__ import annotations

from collections.abc import Callable
from importlib import metadata
from typing import Any

import numpy as np
import pinocchio as pin

import robokin
from benchmarks.common import (
    ARMS,
    Race,
    Report,
    fmt_n,
    fmt_ratio,
    fmt_time,
    load_arm,
    load_average,
    race,
    random_configurations,
    table_md,
    with_env,
)
from robokin.kinematics import batch
from robokin.kinematics.reference import fk_loop


def rtb_import() -> tuple[Any, str]:
    """The Robotics Toolbox module, or None and why not."""
    try:
        import roboticstoolbox as rtb
    except Exception as exc:  # any failure means: not available here
        return None, f"cannot import roboticstoolbox: {type(exc).__name__}: {exc}"
    return rtb, f"roboticstoolbox-python {metadata.version('roboticstoolbox-python')}"


def rtb_ets(rtb: Any, table: robokin.Table) -> Any:
    """The table as a Robotics Toolbox DH robot's elementary transform sequence."""
    if table.base is not None or table.tool is not None:
        raise ValueError("base / tool offsets are not carried over to the toolbox model")
    links = []
    for row in table.rows():
        limits = [row.lower, row.upper]
        if row.revolute:
            links.append(
                rtb.RevoluteDH(d=row.d, a=row.a, alpha=row.alpha, offset=row.theta, qlim=limits)
            )
        else:
            links.append(
                rtb.PrismaticDH(
                    theta=row.theta, a=row.a, alpha=row.alpha, offset=row.d, qlim=limits
                )
            )
    if table.convention != "standard":
        raise ValueError("only standard DH tables are carried over to the toolbox model")
    return rtb.DHRobot(links, name=table.name).ets()


def latency(table: robokin.Table, rounds: int) -> Race:
    """Per-call time of one configuration: robokin.fk and raw Pinocchio."""
    model = robokin.build_model(table)
    data = model.createData()
    tool = model.getFrameId("tool0")
    Q = random_configurations(table, 200, seed=1)

    def robokin_fk() -> None:
        for q in Q:
            robokin.fk(table, q)

    def raw_pinocchio() -> None:
        for q in Q:
            pin.framesForwardKinematics(model, data, q)
            data.oMf[tool].homogeneous  # noqa: B018 - the pose is read, as robokin.fk does

    r = race({"robokin.fk": robokin_fk, "pinocchio": raw_pinocchio}, rounds, budget=2.0)
    for name in r.times:
        r.times[name] = [t / len(Q) for t in r.times[name]]
    return r


def batched(table: robokin.Table, sizes: list[int], rtb: Any, quick: bool) -> dict[str, Any]:
    """Tool poses for N configurations by each path; checks that they agree."""
    ets, rtb_reason = None, "not installed"
    if rtb is not None:
        try:
            ets = rtb_ets(rtb, table)
        except ValueError as exc:
            rtb_reason = str(exc)
    out: dict[str, Any] = {"rtb_reason": rtb_reason, "sizes": {}}
    for n in sizes:
        Q = random_configurations(table, n, seed=n)
        contenders: dict[str, Callable[[], object]] = {
            "numba": lambda Q=Q: batch.fk_batch(table, Q, backend="numba"),
            "numba 1 thread": with_env(
                batch.THREADS_ENV, "1", lambda Q=Q: batch.fk_batch(table, Q, backend="numba")
            ),
            "numpy": lambda Q=Q: batch.fk_batch(table, Q, backend="numpy"),
            "pinocchio loop": lambda Q=Q: fk_loop(table, Q),
        }
        if ets is not None:
            contenders["rtb"] = lambda Q=Q: ets.eval(Q)
        # agreement with the Pinocchio loop, on the first 1000 configurations
        head = Q[:1000]
        reference = fk_loop(table, head)
        errors = {
            b: float(np.abs(batch.fk_batch(table, head, backend=b) - reference).max())
            for b in ("numba", "numpy")
        }
        if ets is not None:
            errors["rtb"] = float(np.abs(ets.eval(head) - reference).max())
        rounds = {10**3: 25, 10**4: 11, 10**5: 7, 10**6: 3}.get(n, 3)
        r = race(
            contenders,
            3 if quick else rounds,
            budget=1.5 if quick else 4.0,
            warm=n == sizes[0],
            min_rounds=1 if n >= 10**6 else 3,
            once=("pinocchio loop",) if n >= 10**6 else (),
        )
        out["sizes"][n] = {"race": r, "errors": errors}
    return out


def jacobian_throughput(table: robokin.Table, n: int, rounds: int) -> Race:
    """Tool positions and their DH derivatives (what the calibration evaluates)."""
    Q = random_configurations(table, n, seed=3)
    return race(
        {
            b: (lambda b=b: batch.positions_and_jacobian(table, Q, backend=b))
            for b in ("numba", "numpy")
        },
        rounds,
        budget=3.0,
    )


def section_latency(rep: Report) -> None:
    tables = {name: load_arm(name) for name in ARMS}
    rows = []
    for name, t in tables.items():
        r = latency(t, 3 if rep.quick else 7)
        rows.append(
            [
                name,
                fmt_time(r.median("robokin.fk")),
                fmt_time(r.median("pinocchio")),
                fmt_ratio(r.ratio("robokin.fk", "pinocchio")),
            ]
        )
    rep.md += [
        "## Single-configuration latency",
        "",
        "Per call, over 200 random configurations; Pinocchio's model and data prepared once.",
        "",
        *table_md(["arm", "robokin.fk", "pin.framesForwardKinematics", "robokin.fk / raw"], rows),
        "",
        "`robokin.fk` is Pinocchio's call plus what robokin adds per call: finding the table's"
        " model, validating q and copying the pose out.  For many configurations use"
        " `fk_batch`.",
        "",
    ]


def section_batched(rep: Report) -> None:
    sizes = [10**3, 10**4] if rep.quick else [10**3, 10**4, 10**5, 10**6]
    key_n = sizes[-1] if rep.quick else 10**5
    rtb, rtb_status = rtb_import()
    rep.md += [
        "## Batched forward kinematics (tool0 poses), warm",
        "",
        "Nanoseconds per configuration (total time in brackets).  *numba* is"
        ' `robokin.fk_batch(table, Q, backend="numba")` with its default threads (a batch from'
        f" {batch.PARALLEL_MIN:,} configurations runs on all {batch.threads()} cores or on one,"
        " whichever the process has measured faster), *numba 1 thread* the same with"
        " `ROBOKIN_THREADS=1`, *numpy* with"
        ' `backend="numpy"`; *Pinocchio loop* is `robokin.kinematics.reference.fk_loop` (one'
        " `framesForwardKinematics` per row); *RTB* is the Robotics Toolbox's"
        f" `DHRobot(...).ets().eval(Q)` built from the same table ({rtb_status}).  Max |ΔT| is"
        " each path's largest entry difference from the Pinocchio loop over the first 1000"
        " configurations.",
        "",
    ]
    for name in ARMS:
        rep.log(f"  {name}")
        t = load_arm(name)
        result = batched(t, sizes, rtb, rep.quick)
        rep.md += _arm_lines(name, t, result, sizes)
        _arm_goals(rep, name, result, key_n)


def _arm_lines(name: str, t: robokin.Table, result: dict[str, Any], sizes: list[int]) -> list[str]:
    """One arm's table of times per configuration, and its agreement."""
    rows = []
    for n, entry in result["sizes"].items():
        r = entry["race"]

        def cell(key: str, r: Race = r, n: int = n) -> str:
            m = r.median(key)
            return "—" if m is None else f"{m / n * 1e9:,.0f} ns ({fmt_time(m)})"

        rows.append(
            [
                fmt_n(n),
                cell("numba"),
                cell("numba 1 thread"),
                cell("numpy"),
                cell("pinocchio loop"),
                cell("rtb"),
                fmt_ratio(r.ratio("pinocchio loop", "numba")),
                fmt_ratio(r.ratio("numba 1 thread", "numba")),
                fmt_ratio(r.ratio("rtb", "numba")),
            ]
        )
    errs = result["sizes"][sizes[0]]["errors"]
    return [
        f"### {name} ({t.n} joints)",
        "",
        *table_md(
            [
                "N",
                "numba",
                "numba 1 thread",
                "numpy",
                "Pinocchio loop",
                "RTB",
                "loop / numba",
                "1 thread / numba",
                "RTB / numba",
            ],
            rows,
        ),
        "",
        "Max |ΔT| vs the Pinocchio loop: "
        + ", ".join(f"{k} {v:.1e}" for k, v in errs.items())
        + ("" if "rtb" in errs else f"; RTB: {result['rtb_reason']}"),
        "",
    ]


def _arm_goals(rep: Report, name: str, result: dict[str, Any], key_n: int) -> None:
    """One arm's batched-FK goals."""
    r = result["sizes"][key_n]["race"]
    v = r.ratio("pinocchio loop", "numba")
    if name == "anthropomorphic":
        one = r.ratio("numba 1 thread", "numba")
        rep.goal(
            f"warm `fk_batch`, {fmt_n(key_n)} configurations: ≥ 20× a Pinocchio loop",
            fmt_ratio(v),
            v is not None and v >= 20,
            "numba on its default threads vs fk_loop, anthropomorphic",
            f"one thread alone was {fmt_ratio(r.ratio('pinocchio loop', 'numba 1 thread'))}"
            f" the loop, and the default threads gave {fmt_ratio(one)} one thread's speed"
            f" (load average {load_average()}: where the other core is busy, a second thread"
            " does not pay, and the default then runs on one).",
        )
    rep.goal(
        f"batched FK ≥ 10× the Pinocchio loop at N = {fmt_n(key_n)} ({name})",
        fmt_ratio(v),
        v is not None and v >= 10,
        "fk_batch (numba) vs fk_loop",
    )
    v = r.ratio("rtb", "numba")
    rep.goal(
        f"batched FK ≥ 3× the Robotics Toolbox at N = {fmt_n(key_n)} ({name})",
        fmt_ratio(v),
        None if v is None else v >= 3,
        "fk_batch (numba) vs ets().eval(Q)",
    )


def section_jacobian(rep: Report) -> None:
    n = 10**4 if rep.quick else 10**5
    rows = []
    for name in ARMS:
        r = jacobian_throughput(load_arm(name), n, 3 if rep.quick else 7)
        rows.append(
            [
                name,
                f"{r.median('numba') / n * 1e9:,.0f} ns",
                f"{r.median('numpy') / n * 1e9:,.0f} ns",
                fmt_ratio(r.ratio("numpy", "numba")),
            ]
        )
    rep.md += [
        f"## Positions and DH-entry Jacobian at N = {fmt_n(n)}",
        "",
        "`batch.positions_and_jacobian(table, Q)`: tool positions and d p / d (a, α, d, θ) of"
        " every joint, what the calibration evaluates.",
        "",
        *table_md(
            ["arm", "numba per configuration", "numpy per configuration", "numpy / numba"], rows
        ),
        "",
    ]
