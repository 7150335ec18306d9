#!/usr/bin/env python3
"""Inverse kinematics side by side: ``robokin.ik`` against the Robotics Toolbox's ``ikine_LM``
and ikpy, on the same full-pose targets of the UR5 (the built-in ``ur5`` table).

The toolbox's tolerance bounds its E = ½ eᵀe, so it runs with 1e-19 (|e| ≈ 4e-10, to
compare at robokin's 1e-9), and its compiled ``ets.ik_LM`` also with its default 1e-6.

    .venv/bin/python scripts/bench_ik.py             # 10⁴ targets; a subset for the others
    .venv/bin/python scripts/bench_ik.py --quick     # 10³ targets
    .venv/bin/python scripts/bench_ik.py --output docs/benchmarks_ik.md   # with the machine

The targets are the tool0 poses of configurations drawn uniformly within ±π.  Each solver
runs twice: cold (robokin: the middle of the limits, q = 0; the toolbox: its own random
restarts; ikpy: zeros) and warm (from the true configuration plus N(0, 0.1 rad) noise, the
same noise for all).  Success is judged here, by Pinocchio's forward kinematics of the
returned joint values, at two tolerances: 1e-6 and 1e-9 (both m and rad).  The toolbox and
ikpy solve one target per call, so they are given the first ``--others`` targets; robokin
solves all of them in one batched call, and the same subset too.  ``bench_ik`` is the
section's function, for ``scripts/bench.py`` to call; ``main`` prints its table.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

import robokin
from robokin.inverse.arm import arm_from_table

ROOT = Path(__file__).resolve().parents[1]
NOISE = 0.1  # [rad] of the warm starts


def _errors(arm: Any, Q: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and rotation [rad] errors of tool0 at ``Q`` from Pinocchio."""
    model, data = arm.model, arm.model.createData()
    frame = model.getFrameId(arm.tip)
    pos, rot = np.empty(len(Q)), np.empty(len(Q))
    for k, q in enumerate(Q):
        pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
        M = data.oMf[frame]
        pos[k] = np.linalg.norm(M.translation - T[k, :3, 3])
        rot[k] = np.linalg.norm(pin.log3(T[k, :3, :3].T @ M.rotation))
    return pos, rot


def _rtb_solver(table: robokin.Table, tol: float,
                method: str = "ikine_LM") -> tuple[Callable | None, str]:  # fmt: skip
    sys.path.insert(0, str(ROOT / "scripts"))
    from benchmarks.fk import rtb_ets, rtb_import

    rtb, version = rtb_import()
    if rtb is None:
        return None, version
    ets = rtb_ets(rtb, table)
    call = getattr(ets, method)

    def solve(T: np.ndarray, start: np.ndarray | None) -> np.ndarray:
        out = np.empty((len(T), table.n))
        for k in range(len(T)):
            q0 = None if start is None else start[k]
            seeded = {"seed": k} if method == "ikine_LM" else {}
            out[k] = call(T[k], q0=q0, tol=tol, **seeded).q
        return out

    return solve, version


def _chain_elements(urdf: Path, tip: str) -> list[str]:
    """``[base_link, joint, link, …, tip]`` from the URDF, walking up from ``tip``."""
    from lxml import etree

    root = etree.parse(str(urdf)).getroot()
    parent = {j.find("child").get("link"): j for j in root.findall("joint")}
    elements, link = [tip], tip
    while link in parent:
        joint = parent[link]
        link = joint.find("parent").get("link")
        elements[:0] = [link, joint.get("name")]
    return elements


def _ikpy_solver(table: robokin.Table) -> tuple[Callable | None, str]:
    try:
        from ikpy.chain import Chain
    except Exception as exc:  # any failure means: not available here
        return None, f"cannot import ikpy: {type(exc).__name__}: {exc}"
    urdf = ROOT / "urdf" / f"{table.name}.urdf"
    elements = _chain_elements(urdf, "tool0")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ikpy warns about every fixed link
        chain = Chain.from_urdf_file(str(urdf), base_elements=elements)
        active = [link.joint_type == "revolute" for link in chain.links]
        chain = Chain.from_urdf_file(str(urdf), base_elements=elements, active_links_mask=active)
    rows = np.flatnonzero(active)

    def solve(T: np.ndarray, start: np.ndarray | None) -> np.ndarray:
        out = np.empty((len(T), table.n))
        full = np.zeros(len(chain.links))
        for k in range(len(T)):
            if start is not None:
                full[rows] = start[k]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                q = chain.inverse_kinematics(
                    T[k, :3, 3], T[k, :3, :3], orientation_mode="all", initial_position=full
                )
            out[k] = q[rows]
            full[:] = 0.0
        return out

    return solve, f"ikpy {metadata.version('ikpy')}"


def _row(name: str, solve: Callable, T: np.ndarray, start: Any, arm: Any) -> list[str]:
    began = time.perf_counter()
    Q = solve(T, start)
    seconds = time.perf_counter() - began
    pos, rot = _errors(arm, Q, T)
    rates = [100.0 * np.mean((pos <= tol) & (rot <= tol)) for tol in (1e-6, 1e-9)]
    return [name, f"{len(T)}", f"{1e6 * seconds / len(T):.0f} µs", f"{seconds:.2f} s",
            f"{rates[0]:.1f} %", f"{rates[1]:.1f} %"]  # fmt: skip


def bench_ik(n: int = 10_000, others: int = 200, seed: int = 0) -> list[str]:
    """The section's Markdown lines: one row per solver and start."""
    table = robokin.load_table("ur5")
    arm = arm_from_table(table)
    rng = np.random.default_rng(seed)
    Q = rng.uniform(-np.pi, np.pi, size=(n, table.n))
    T = robokin.fk_batch(table, Q)
    warm = Q + rng.normal(0.0, NOISE, Q.shape)

    def ours(T: np.ndarray, start: Any) -> np.ndarray:
        return robokin.ik(arm, T, start=start).q

    rows, notes = [], []
    for label, start in (("cold", None), ("warm", warm)):
        rows.append(_row(f"robokin.ik (batched), {label}", ours, T, start, arm))
        sub = None if start is None else start[:others]
        rows.append(_row(f"robokin.ik (batched), {label}", ours, T[:others], sub, arm))
        contenders = (
            ("RTB ikine_LM (tol 1e-19)", _rtb_solver(table, 1e-19)),
            ("RTB ik_LM, C++ (its tol 1e-6)", _rtb_solver(table, 1e-6, "ik_LM")),
            ("RTB ik_LM, C++ (tol 1e-19)", _rtb_solver(table, 1e-19, "ik_LM")),
            ("ikpy", _ikpy_solver(table)),
        )
        for who, (solve, version) in contenders:
            if solve is None:
                notes.append(f"{who}: {version}")
                continue
            if label == "cold" and version not in notes:
                notes.append(version)
            rows.append(_row(f"{who}, {label}", solve, T[:others], sub, arm))
    header = ["solver, start", "targets", "per target", "total", "ok at 1e-6", "ok at 1e-9"]
    lines = [
        f"UR5 (built-in ur5), full-pose targets from q uniform in ±π, seed {seed}; warm starts"
        f" = truth + N(0, {NOISE} rad); success checked with Pinocchio's FK.",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
        *("| " + " | ".join(r) + " |" for r in rows),
    ]
    if notes:
        lines += ["", "Versions and notes: " + "; ".join(notes) + "."]
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10³ targets and 50 for the others")
    parser.add_argument("--others", type=int, help="targets given to RTB and ikpy")
    parser.add_argument("--output", metavar="FILE.md", help="also write the section there")
    args = parser.parse_args(argv)
    n = 1000 if args.quick else 10_000
    others = args.others or (50 if args.quick else 200)
    lines = bench_ik(n, others)
    print("\n".join(lines))
    if args.output:
        import datetime as dt

        from benchmarks.common import load_average, machine  # scripts/ is on the path

        from robokin.io.files import atomic_write

        about = machine()
        head = [
            "# Inverse kinematics: robokin.ik, the Robotics Toolbox and ikpy",
            "",
            f"Made by `scripts/bench_ik.py` on {dt.date.today().isoformat()}: {about['cpu']},"
            f" {about['cores']} cores, Python {about['python']}, load {load_average()}"
            " (a shared machine: times are indicative).",
            "",
        ]
        atomic_write(args.output, "\n".join(head + lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
