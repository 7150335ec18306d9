"""The floors the whole-process races are held to: plain numpy (and polars) scripts that do
the irreducible work of a command, run as fresh processes like the command itself."""

from __future__ import annotations

import json
import sys

import robokin

# One pass of a standard-DH chain over N configurations, in plain numpy: the least a forward
# kinematics of a batch can cost in numpy (no frames, no Jacobian, no checks).
DH_FK = r"""
import numpy as np

def dh_positions(rows, Q):
    T = np.broadcast_to(np.eye(4), (len(Q), 4, 4)).copy()
    for j, (a, alpha, d, theta) in enumerate(rows):
        th = Q[:, j] + theta
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(alpha), np.sin(alpha)
        A = np.zeros((len(Q), 4, 4))
        A[:, 0, 0], A[:, 0, 1], A[:, 0, 2], A[:, 0, 3] = ct, -st * ca, st * sa, a * ct
        A[:, 1, 0], A[:, 1, 1], A[:, 1, 2], A[:, 1, 3] = st, ct * ca, -ct * sa, a * st
        A[:, 2, 1], A[:, 2, 2], A[:, 2, 3], A[:, 3, 3] = sa, ca, d, 1.0
        T = T @ A
    return T[:, :3, 3]
"""

SIMULATE_FLOOR = (
    DH_FK
    + r"""
import json, sys
import polars as pl
rows, n, noise, path = json.loads(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
rng = np.random.default_rng(0)
Q = rng.uniform(-2 * np.pi, 2 * np.pi, size=(n, len(rows)))
X = dh_positions(rows, Q) + rng.normal(0.0, noise, size=(n, 3))
columns = {"index": np.arange(n)}
columns.update({f"q{j + 1}": Q[:, j] for j in range(len(rows))})
columns.update({c: X[:, k] for k, c in enumerate("xyz")})
pl.DataFrame(columns).write_csv(path, line_terminator="\n")
"""
)

POSES_FLOOR = (
    DH_FK
    + r"""
import json, sys
rows, n, passes = json.loads(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
Q = np.random.default_rng(0).uniform(-2 * np.pi, 2 * np.pi, size=(n, len(rows)))
nominal = dh_positions(rows, Q)
for p in range(passes - 1):  # one DH entry moved per pass: a finite-difference Jacobian
    moved = [list(r) for r in rows]
    moved[p // 4 % len(rows)][p % 4] += 1e-6
    column = (dh_positions(moved, Q) - nominal) / 1e-6
"""
)


def dh_rows(arm: str) -> str:
    """The arm's DH rows ``[[a, alpha, d, theta], …]`` [m, rad] as JSON, for a floor."""
    return json.dumps([[r.a, r.alpha, r.d, r.theta] for r in robokin.load_table(arm).rows()])


def floor_argv(script: str, *args: str) -> list[str]:
    return [sys.executable, "-c", script, *args]
