"""The floors the whole-process races are held to: plain numpy (and polars) scripts that do
the irreducible work of a command, run as fresh processes like the command itself."""

from __future__ import annotations

import json
import sys

import robokin

# One pass of a standard-DH chain over N configurations in plain numpy, the tool's position
# only: the rotation's columns and the position as arrays of N, one joint at a time
# (A_j = Rz(θ) Tz(d) Tx(a) Rx(α)), the least a batch's forward kinematics costs in numpy.
DH_FK = r"""
import numpy as np

def dh_positions(rows, Q):
    n = len(Q)
    one, zero = np.ones(n), np.zeros(n)
    c0, c1, c2 = [one, zero, zero], [zero, one, zero], [zero, zero, one]
    p = [zero, zero, zero]
    for j, (a, alpha, d, theta) in enumerate(rows):
        th = Q[:, j] + theta
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(alpha), np.sin(alpha)
        x = [ct * c0[k] + st * c1[k] for k in range(3)]
        u = [ct * c1[k] - st * c0[k] for k in range(3)]
        p = [p[k] + a * x[k] + d * c2[k] for k in range(3)]
        c1, c2 = [ca * u[k] + sa * c2[k] for k in range(3)], [ca * c2[k] - sa * u[k] for k in
                                                               range(3)]
        c0 = x
    return np.stack(p, axis=1)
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
