"""Full-pose inverse kinematics of the UR5 per target: the UR geometry's closed form (all
eight solutions; compiled, and numpy's), ``robokin.ik`` (which starts from it),
``robokin.ik``'s iterative solver alone, and the Robotics Toolbox's compiled ``ik_LM``, warm
(numba's kernels loaded, as in a process that has solved before), on the same targets."""

from __future__ import annotations

import statistics
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

import robokin
from benchmarks.common import Report, fmt_n, fmt_ratio, fmt_time, keeping, race
from benchmarks.fk import rtb_ets, rtb_import
from robokin.inverse import closed_form_ur
from robokin.inverse.arm import Arm, arm_from_table

CLOSED_FORM_GOAL = 10.0  # × faster than the iterative solver, per target
RTB_GOAL = 0.5  # × the toolbox's ik_LM per target
NOISE = 0.1  # [rad] of the warm starts, as scripts/bench_ik.py
TOL = 1e-9  # [m, rad]

CLOSED = "closed form: eight solutions"
CLOSED_NUMPY = "closed form: eight solutions, numpy"
OURS = "robokin.ik (closed form, then checked)"
ITERATIVE = "robokin.ik, iterative solver alone"
RTB = "RTB ik_LM, C++ (tol 1e-19)"


def _iterative(run: Callable[[], object]) -> Callable[[], object]:
    """``run`` with robokin.ik's closed form switched off: the solver from the starts."""

    def wrapped() -> object:
        saved = closed_form_ur.arm_geometry
        closed_form_ur.arm_geometry = lambda arm: None
        try:
            return run()
        finally:
            closed_form_ur.arm_geometry = saved

    return wrapped


def ok_rate(arm: Arm, Q: np.ndarray, T: np.ndarray) -> float:
    """Per cent of targets ``T`` (in the root frame of the arm's Pinocchio model) that
    Pinocchio's forward kinematics at ``Q`` puts within TOL."""
    model, data = arm.model, arm.model.createData()
    frame = model.getFrameId(arm.tip, pin.BODY)
    ok = 0
    for q, target in zip(Q, T, strict=True):
        pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
        M = data.oMf[frame]
        pos = np.linalg.norm(M.translation - target[:3, 3])
        rot = np.linalg.norm(pin.log3(target[:3, :3].T @ M.rotation))
        ok += bool(pos <= TOL and rot <= TOL)
    return 100.0 * ok / len(Q)


def _rtb(table: robokin.Table) -> tuple[Callable[[np.ndarray, np.ndarray], np.ndarray] | None, str]:
    rtb, version = rtb_import()
    if rtb is None:
        return None, version
    ets = rtb_ets(rtb, table)

    def solve(T: np.ndarray, start: np.ndarray) -> np.ndarray:
        return np.array([ets.ik_LM(T[k], q0=start[k], tol=1e-19)[0] for k in range(len(T))])

    return solve, version


def load_kernels() -> str:
    """Loads numba's kernels (a warm process: ``auto`` then runs them); the backend that runs."""
    from robokin.kinematics.backend import numba_available, resolve_backend

    return resolve_backend("numba") if numba_available() else "numpy"


def ik_race(quick: bool) -> dict[str, Any]:
    """Interleaved medians over the targets (10⁴, or 10³ with ``quick``; the toolbox a
    tenth of them), per-target ratios, and each contender's share within TOL."""
    n = 1000 if quick else 10_000
    table = robokin.load_table("ur5")
    arm = arm_from_table(table)
    rng = np.random.default_rng(0)
    Q = rng.uniform(-np.pi, np.pi, size=(n, 6))
    T = robokin.fk_batch(table, Q)
    warm = Q + rng.normal(0.0, NOISE, Q.shape)
    backend = load_kernels()
    sizes = {CLOSED: n, CLOSED_NUMPY: n, OURS: n, ITERATIVE: n}
    out: dict[str, np.ndarray] = {}

    keep = keeping(out)

    contenders = {
        CLOSED: keep(CLOSED, lambda: closed_form_ur.solutions(table, T, backend=backend)),
        CLOSED_NUMPY: keep(
            CLOSED_NUMPY, lambda: closed_form_ur.solutions(table, T, backend="numpy")
        ),
        OURS: keep(OURS, lambda: robokin.ik(arm, T, start=warm).q),
        ITERATIVE: _iterative(keep(ITERATIVE, lambda: robokin.ik(arm, T, start=warm).q)),
    }
    solve, version = _rtb(table)
    if solve is not None:
        m = n // 10
        sizes[RTB] = m
        contenders[RTB] = keep(RTB, lambda: solve(T[:m], warm[:m]))
    r = race(contenders, 3 if quick else 7, budget=30.0)
    closed = (CLOSED, CLOSED_NUMPY)
    rates = {name: ok_rate(arm, q, T[: len(q)]) for name, q in out.items() if name not in closed}
    for name in closed:
        S = out[name]
        exists = ~np.isnan(S).any(axis=2)
        reached = robokin.fk_batch(table, np.where(exists[..., None], S, 0.0).reshape(-1, 6))
        close = np.abs(reached - np.repeat(T, 8, axis=0)).max(axis=(1, 2)) <= TOL
        rates[name] = 100.0 * float(close[exists.ravel()].mean())
    return {"race": r, "sizes": sizes, "rates": rates, "n": n, "version": version,
            "backend": backend}  # fmt: skip


def _per_target_ratio(r: Any, sizes: dict[str, int], slow: str, fast: str) -> float | None:
    """Median over rounds of ``(t_slow / n_slow) / (t_fast / n_fast)``."""
    pairs = [(t[slow] / sizes[slow]) / (t[fast] / sizes[fast])
             for t in r.rounds if slow in t and fast in t]  # fmt: skip
    return statistics.median(pairs) if pairs else None


def section_ik_closed_form(rep: Report) -> None:
    result = ik_race(rep.quick)
    r, sizes, rates = result["race"], result["sizes"], result["rates"]
    speedup = _per_target_ratio(r, sizes, ITERATIVE, CLOSED)
    ik_speedup = _per_target_ratio(r, sizes, ITERATIVE, OURS)
    to_rtb = None if RTB not in sizes else _per_target_ratio(r, sizes, OURS, RTB)
    ok_cf = None if speedup is None else speedup >= CLOSED_FORM_GOAL
    ok_rtb = None if to_rtb is None else to_rtb <= RTB_GOAL and rates[OURS] == 100.0
    rep.goal(f"UR closed form ≥ {CLOSED_FORM_GOAL:g}× the iterative solver per target",
             "—" if speedup is None else f"{fmt_ratio(speedup)} faster", ok_cf,
             "warm, in this process, interleaved",
             "the compiled kernel is about 20 atan2 per target; the solver from warm starts"
             " needs only a few compiled steps, and both share the Pinocchio check")  # fmt: skip
    rep.goal(
        f"`robokin.ik` of {fmt_n(result['n'])} full poses ≤ {RTB_GOAL:g}× RTB's ik_LM per"
        " target, 100 % within 1e-9",
        "—" if to_rtb is None else f"{to_rtb:.2f}×, {rates[OURS]:.1f} %",
        ok_rtb,
        "warm, in this process, interleaved",
        "the error check with Pinocchio, one target at a time, is most of the time",
    )
    rows = []
    for name in (CLOSED, CLOSED_NUMPY, OURS, ITERATIVE, RTB):
        if name not in sizes:
            continue
        median = r.median(name)
        per = None if median is None else median / sizes[name]
        rows.append(f"| {name} | {sizes[name]:,} | {fmt_time(per)} | {fmt_time(median)} |"
                    f" {rates.get(name, float('nan')):.1f} % |")  # fmt: skip
    rep.md += [
        f"## Inverse kinematics of the UR5: closed form and solver, {fmt_n(result['n'])}"
        " full-pose targets",
        "",
        f"Targets: tool0 poses of q uniform in ±π (seed 0); warm starts = truth + N(0,"
        f" {NOISE} rad).  In this process with numba's kernels loaded (robokin runs"
        f" {result['backend']}; the numpy row is the fallback, `ROBOKIN_BACKEND=numpy`),"
        " interleaved rounds, medians; the toolbox solves"
        " one target per call, on the first tenth.  Within 1e-9: Pinocchio's forward"
        " kinematics at the returned joints (m and rad); for the closed form, the share of"
        " the solutions that exist, through `fk_batch`.",
        "",
        "| contender | targets | per target | total | within 1e-9 |",
        "|---|---|---|---|---|",
        *rows,
        "",
        f"Per target: the closed form is {fmt_ratio(speedup)} the iterative solver's speed,"
        f" `robokin.ik` {fmt_ratio(ik_speedup)}; `robokin.ik` takes {fmt_ratio(to_rtb)}"
        f" the toolbox's time per target ({result['version']}).",
        "",
    ]
