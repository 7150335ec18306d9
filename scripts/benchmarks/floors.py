"""The floors the whole-process races are held to: plain numpy (and polars) scripts that do
the irreducible work of a command, run as fresh processes like the command itself."""

from __future__ import annotations

import json
import sys

import robokin
from robokin.model.chain import chain_of
from robokin.urdf.arm import load_urdf_arm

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


# One pass of a URDF chain over N configurations in plain numpy, the tip's position only: per
# joint its fixed origin, then the rotation by q about its axis a, on (3, N) columns like
# DH_FK.  The two fold into one constant-coefficient step, origin · Rot(a, q) = ct · Ro (I − a
# aᵀ) + st · Ro [a]× + Ro a aᵀ, whose coefficients of (near) zero are skipped, as a hand-written
# pass would (an axis along z costs what a DH row does); then the tip's fixed offset.
URDF_FK = r"""
import numpy as np

def _sum(terms):
    kept = [(s, x) for s, x in terms if abs(s) > 1e-14]
    out = 0.0
    for s, x in kept:
        out = out + (x if s == 1.0 else s * x)
    return out

def urdf_positions(joints, tip, Q):
    n = len(Q)
    c = [np.zeros((3, n)) for _ in range(3)]
    for k in range(3):
        c[k][k] = 1.0
    p = np.zeros((3, n))
    for j, (origin, axis) in enumerate(joints):
        T, a = np.asarray(origin), np.asarray(axis)
        p = p + _sum([(T[k, 3], c[k]) for k in range(3)])
        skew = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        R, aa = T[:3, :3], np.outer(a, a)
        parts = (R @ (np.eye(3) - aa), R @ skew, R @ aa)
        ct, st = np.cos(Q[:, j]), np.sin(Q[:, j])
        new = []
        for col in range(3):
            cos_part, sin_part, fixed = (_sum([(M[k, col], c[k]) for k in range(3)])
                                         for M in parts)
            new.append(cos_part * ct + sin_part * st + fixed)
        c = new
    t = np.asarray(tip)[:3, 3]
    return (p + _sum([(t[k], c[k]) for k in range(3)])).T
"""

# What ``robokin calibrate`` of a file cannot avoid: reading it (polars, as the command does
# from 8 MiB) and one forward-kinematics pass over its samples, joint values in degrees.
_READ = r"""
import json, sys
import polars as pl
model, path = json.loads(sys.argv[1]), sys.argv[2]
frame = pl.read_csv(path)
Q = np.radians(frame.select([f"q{j + 1}" for j in range(QN)]).to_numpy())
X = frame.select(["x", "y", "z"]).to_numpy() * 1e-3
"""

CALIBRATE_DH_FLOOR = (
    DH_FK + _READ.replace("QN", "len(model)") + "positions = dh_positions(model, Q)\n"
)

CALIBRATE_URDF_FLOOR = (
    URDF_FK
    + _READ.replace("QN", "len(model['joints'])")
    + "positions = urdf_positions(model['joints'], model['tip'], Q)\n"
)


def urdf_joints(path: str) -> str:
    """The URDF chain's moving joints ``{"joints": [[placement 4 × 4, signed axis], …],
    "tip": T_last_tip}`` [m] as JSON, for a floor (a chain without mimic joints)."""
    chain = chain_of(load_urdf_arm(path))
    if chain.follow is not None or not chain.revolute.all():
        raise ValueError(f"{path}: the URDF floor takes revolute joints without mimics")
    joints = [
        [T.tolist(), a.tolist()] for T, a in zip(chain.placements, chain.signed_axes, strict=True)
    ]
    return json.dumps({"joints": joints, "tip": chain.T_last_tip.tolist()})


def dh_rows(arm: str) -> str:
    """The arm's DH rows ``[[a, alpha, d, theta], …]`` [m, rad] as JSON, for a floor."""
    return json.dumps([[r.a, r.alpha, r.d, r.theta] for r in robokin.load_table(arm).rows()])


def floor_argv(script: str, *args: str) -> list[str]:
    return [sys.executable, "-c", script, *args]
