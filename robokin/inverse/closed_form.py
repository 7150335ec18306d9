"""Closed-form inverse kinematics of the anthropomorphic arm's shape (position of the tip).

The shape, in standard DH: three revolute joints, ``alpha_1 = ±π/2``, ``d_2 = d_3 = 0``,
``alpha_2 = alpha_3 = 0`` (any ``a_1``, ``d_1``, ``a_2``, ``a_3``, ``theta`` offsets and
``[base]``), and a driven point with no component along ``z_3`` in frame 3.  Then joint 1
turns the vertical plane of links 2 and 3, and the point lies in it at
``p_0 = Rz(θ1) (a_1 + u, 0, d_1 + sin(alpha_1) v)`` where ``(u, v)`` is the planar two-link
arm's tip.  So ``θ1 = atan2(p_y, p_x)`` (shoulder in front, ``u = ρ - a_1``) or that plus π
(behind, ``u = -ρ - a_1``), and for each ``θ3 + φ = ±acos(D)`` (elbow up or down) with the law
of cosines, ``θ2`` from the two angles of the triangle.  The four solutions come in the order
(front, +), (front, -), (behind, +), (behind, -); each joint value is turned by a multiple of
2π into the limits where it fits.
"""

from __future__ import annotations

import math

import numpy as np

from robokin.errors import TargetError
from robokin.model.dh import Table
from robokin.model.spatial import Array, invert

_ZERO = 1e-12


def shape_problem(table: Table, point: Array) -> str | None:
    """Why the closed form does not apply to ``table`` with the driven ``point`` (in frame 3
    [m]), or None when it does."""
    rows = table.rows()
    if table.convention != "standard" or len(rows) != 3 or not all(r.revolute for r in rows):
        return "it needs three revolute joints in standard DH"
    if table.has_placement:
        return "it does not hold placement corrections"
    r1, r2, r3 = rows
    if abs(abs(math.sin(r1.alpha)) - 1.0) > _ZERO:
        return "it needs alpha_1 = ±pi/2"
    if max(abs(r2.d), abs(r3.d), abs(math.sin(r2.alpha)), abs(math.sin(r3.alpha))) > _ZERO:
        return "it needs d_2 = d_3 = 0 and alpha_2 = alpha_3 = 0"
    if math.cos(r2.alpha) < 0.0 or math.cos(r3.alpha) < 0.0:
        return "it needs alpha_2 = alpha_3 = 0"
    if abs(point[2]) > _ZERO:
        return "the driven point must lie in the plane of the links (no offset along z_3)"
    return None


def _into_limits(q: Array, lower: float, upper: float) -> Array:
    """Turn each angle by a multiple of 2π into ``[lower, upper]`` where it fits."""
    turns = np.ceil((lower - q) / (2.0 * math.pi))
    moved = q + 2.0 * math.pi * turns
    return np.where(moved <= upper + 1e-12, moved, q)


def solutions(table: Table, P_base: Array, point: Array | None = None) -> Array:
    """The four joint solutions ``(N, 4, 3)`` [rad] putting ``point`` (in frame 3, default
    tool0's origin) at the positions ``P_base`` ``(N, 3)`` [m] of ``base_link``; NaN where a
    target is out of reach.  Raises :class:`TargetError` for a table of another shape."""
    tool = table.tool_matrix()
    point = tool[:3, 3] if point is None else np.asarray(point, dtype=float)
    problem = shape_problem(table, point)
    if problem is not None:
        raise TargetError(f"{table.name}: no closed form ({problem})", file=table.source)
    r1, r2, r3 = table.rows()
    T0 = invert(table.base_matrix())
    P = np.asarray(P_base, dtype=float) @ T0[:3, :3].T + T0[:3, 3]
    L3 = math.hypot(r3.a + point[0], point[1])
    phi = math.atan2(point[1], r3.a + point[0])
    rho = np.hypot(P[:, 0], P[:, 1])
    heading = np.arctan2(P[:, 1], P[:, 0])
    v = math.copysign(1.0, math.sin(r1.alpha)) * (P[:, 2] - r1.d)
    out = np.full((len(P), 4, 3), np.nan)
    for s, (theta1, u) in enumerate(((heading, rho - r1.a), (heading + math.pi, -rho - r1.a))):
        D = (u**2 + v**2 - r2.a**2 - L3**2) / (2.0 * r2.a * L3)
        reach = np.abs(D) <= 1.0 + 1e-12
        for e, sign in enumerate((1.0, -1.0)):
            beta = sign * np.arccos(np.clip(D, -1.0, 1.0))
            theta2 = np.arctan2(v, u) - np.arctan2(L3 * np.sin(beta), r2.a + L3 * np.cos(beta))
            q = np.stack([theta1 - r1.theta, theta2 - r2.theta, beta - phi - r3.theta], axis=1)
            out[reach, 2 * s + e] = q[reach]
    wrapped = (out + math.pi) % (2.0 * math.pi) - math.pi
    for i, row in enumerate((r1, r2, r3)):
        wrapped[..., i] = _into_limits(wrapped[..., i], row.lower, row.upper)
    return wrapped
