"""Closed-form full-pose inverse kinematics of the UR geometry (up to eight solutions).

The geometry, in standard DH with ``θ_i = q_i + theta_i``: six revolute joints,
``alpha_1, alpha_4, alpha_5 = ±π/2``, ``alpha_2 = alpha_3 = 0`` (axes 2, 3 and 4 parallel),
``a_5 = 0``, ``a_2, a_3`` nonzero; ``a_1``, ``a_4``, ``a_6``, ``alpha_6``, every ``d``, the
``theta`` offsets, ``[base]`` and ``[tool]`` any (``Tx(a_6) Rx(alpha_6)`` is folded into the
tool).  With ``T`` the pose of frame 6 in frame 0 and ``z_1 = s_1 (sin θ1, -cos θ1, 0)``
(``s_i = sin alpha_i``), the steps are:

1. **Shoulder**: the wrist point ``p = T·(0, 0, -d_6)`` lies ``D = d_2 + d_3 + d_4`` along
   ``z_1`` from the vertical plane of links 2 and 3, so ``p_x sin θ1 - p_y cos θ1 = s_1 D``:
   ``θ1 = atan2(p_y, p_x) + atan2(s_1 D, ±√(p_x² + p_y² - D²))`` (left, right).
2. **Wrist**: ``z_1`` seen in frame 6 is ``s_4 (sin θ5 cos θ6, -sin θ5 sin θ6, -s_5 cos θ5)``,
   so ``θ5 = atan2(±|w_xy|, -s_4 s_5 w_z)`` (up, down) and ``θ6`` from ``w_x, w_y``, where
   ``w = Rᵀ z_1``; at ``sin θ5 = 0`` (axes 4 and 6 in line) ``θ6 = 0`` is taken.
3. **Elbow**: ``A_1⁻¹ T A_6⁻¹ A_5⁻¹ = A_2 A_3 A_4`` is planar: it gives ``θ2 + θ3 + θ4`` and
   the two-link arm's tip, whence ``θ3 = ±acos(c_3)`` (up, down) by the law of cosines,
   ``θ2`` and ``θ4``.

Solution ``k`` is shoulder ``k // 4``, wrist ``(k // 2) % 2``, elbow ``k % 2``; NaN where a
target is out of reach.  :func:`solutions` turns every angle into ``[-π, π)`` and then by 2π
into the limits where it fits; :func:`nearest` takes, per target, the solution nearest a start
(each joint by the turn nearest it, within the limits).  :func:`seeds` gives
:func:`robokin.ik` its starts: from the table's own geometry when it is exactly this one (the
solver then only checks them), or from the nominal geometry of an arm close to it (a
calibrated table, a URDF's chain), which the solver then polishes in a few steps.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from robokin.errors import RobokinError, TargetError
from robokin.kinematics import aot
from robokin.kinematics.aot import Kernels
from robokin.model.dh import DHRow, Table
from robokin.model.spatial import Array, invert, rot_x, transform

if TYPE_CHECKING:
    from robokin.inverse.arm import Arm

log = logging.getLogger(__name__)

EXACT = 1e-12  # [m, rad] deviations that still count as the geometry itself
NEAR = 0.05  # [m, rad] the largest deviation whose nominal geometry seeds the solver
_TURN = 2.0 * math.pi
# the numpy path costs about twelve fk_batch configurations of six joints per target: what
# numba saves of it, for the backend's choice
NUMPY_WEIGHT = 12.0
_PERPENDICULAR = (0, 3, 4)  # alpha = ±π/2: joints 1, 4, 5
_PARALLEL = (1, 2)  # alpha = 0: joints 2, 3


@dataclass(frozen=True, eq=False)
class URGeometry:
    """The UR geometry's numbers: ``d``, ``a``, ``theta`` ``(6,)`` [m, rad], the signs
    ``s1, s4, s5`` of ``alpha_1, alpha_4, alpha_5``, ``T_base`` (frame 0 in the driven
    frame's base) and ``T_tool`` (tool0 in frame 6 without ``Tx(a_6) Rx(alpha_6)``), the
    limits ``(6,)``; ``deviation``: how far [m or rad] the table it came from is off it, and
    ``exact``: whether the geometry is the arm's own (not a table recovered from a chain, nor
    a nominal one)."""

    d: Array
    a: Array
    theta: Array
    s1: float
    s4: float
    s5: float
    T_base: Array
    T_tool: Array
    lower: Array
    upper: Array
    deviation: float = 0.0
    exact: bool = True


# ---------------------------------------------------------------------------- the geometry


def _structure_problem(table: Table) -> str | None:
    """What no tolerance makes right: the kind of table and joints, the lengths a_2, a_3."""
    rows = table.rows()
    if table.convention != "standard" or len(rows) != 6 or not all(r.revolute for r in rows):
        return "it needs six revolute joints in standard DH"
    if min(abs(rows[1].a), abs(rows[2].a)) <= EXACT:
        return "it needs a_2 and a_3 nonzero"
    if any(math.cos(rows[i].alpha) < 0.0 for i in _PARALLEL):
        return "it needs alpha_2 = alpha_3 = 0 (joints 2, 3 and 4 parallel)"
    return None


def _deviations(rows: tuple[DHRow, ...]) -> list[tuple[float, str]]:
    """Each entry's distance [m or rad] from the geometry, with what it should be."""
    out: list[tuple[float, str]] = []
    for i in _PERPENDICULAR:
        turn = abs(math.remainder(rows[i].alpha - math.copysign(math.pi / 2, rows[i].alpha), _TURN))
        out.append((turn, f"alpha_{i + 1} = ±pi/2"))
    for i in _PARALLEL:
        out.append((abs(math.remainder(rows[i].alpha, _TURN)), f"alpha_{i + 1} = 0"))
    out.append((abs(rows[4].a), "a_5 = 0"))
    for i, row in enumerate(rows):
        if row.placement is not None:
            out.append((max(map(abs, row.placement)), f"no placement correction (joint {i + 1})"))
    return out


def shape_problem(table: Table) -> str | None:
    """Why ``table`` does not have the UR geometry exactly (within :data:`EXACT`), in one
    line, or None when it does."""
    problem = _structure_problem(table)
    if problem is not None:
        return problem
    worst = max(_deviations(table.rows()))
    return f"it needs {worst[1]}" if worst[0] > EXACT else None


def geometry(table: Table, near: bool = False) -> URGeometry | None:
    """The UR geometry of ``table`` (None when it has not got it): exactly, or with ``near``
    the nominal geometry of a table within :data:`NEAR` of it (placement corrections dropped,
    the alphas and ``a_5`` made exact)."""
    if _structure_problem(table) is not None:
        return None
    rows = table.rows()
    deviations = _deviations(rows)
    deviation = max(d for d, _what in deviations)
    if deviation > (NEAR if near else EXACT):
        return None
    last = rows[5]
    lower, upper = table.limits()
    return URGeometry(
        d=np.array([r.d for r in rows]),
        a=np.array([r.a for r in rows[:5]] + [0.0]),
        theta=np.array([r.theta for r in rows]),
        s1=math.copysign(1.0, math.sin(rows[0].alpha)),
        s4=math.copysign(1.0, math.sin(rows[3].alpha)),
        s5=math.copysign(1.0, math.sin(rows[4].alpha)),
        T_base=table.base_matrix(),
        T_tool=transform(rot_x(last.alpha), (last.a, 0.0, 0.0)) @ table.tool_matrix(),
        lower=lower,
        upper=upper,
        deviation=deviation,
        exact=deviation <= EXACT,
    )


# ---------------------------------------------------------------------------- the solution


def _shoulder(g: URGeometry, T06: Array) -> Array:
    """``θ1`` ``(N, 2)`` (left, right); NaN where the wrist point is nearer the base's z
    axis than ``D``."""
    p = T06[:, :3, 3] - g.d[5] * T06[:, :3, 2]
    D = g.d[1] + g.d[2] + g.d[3]
    r2 = p[:, 0] ** 2 + p[:, 1] ** 2
    disc = r2 - D * D
    reach = disc >= -EXACT * (r2 + D * D)
    root = np.sqrt(np.maximum(disc, 0.0))
    heading = np.arctan2(p[:, 1], p[:, 0])
    theta1 = heading[:, None] + np.arctan2(g.s1 * D, np.stack([root, -root], axis=1))
    return np.where(reach[:, None], theta1, np.nan)


def _wrist(g: URGeometry, T06: Array, theta1: Array) -> tuple[Array, Array]:
    """``θ5`` and ``θ6`` ``(N, 2, 2)`` (shoulder, wrist up / down)."""
    z1 = g.s1 * np.stack([np.sin(theta1), -np.cos(theta1), np.zeros_like(theta1)], axis=-1)
    w = _times(np.swapaxes(T06[:, None, :3, :3], -1, -2), z1)  # z_1 in frame 6, (N, 2, 3)
    h = np.hypot(w[..., 0], w[..., 1])
    sign = np.array([1.0, -1.0])
    theta5 = np.arctan2(sign * h[..., None], (-g.s4 * g.s5 * w[..., 2])[..., None])
    wx, wy = (g.s4 * w[..., 0])[..., None], (g.s4 * w[..., 1])[..., None]
    theta6 = np.where(h[..., None] > 0.0, np.arctan2(-sign * wy, sign * wx), 0.0)
    return theta5, theta6


def _times(R: Array, v: Array) -> Array:
    """``R v`` for rotations ``(..., 3, 3)`` and vectors ``(..., 3)`` that broadcast (three
    products and sums: einsum is slower at this size)."""
    return R[..., 0] * v[..., 0, None] + R[..., 1] * v[..., 1, None] + R[..., 2] * v[..., 2, None]


def _in_frame1(g: URGeometry, c1: Array, s1: Array, v: Array) -> tuple[Array, Array]:
    """The x, y coordinates in frame 1 of vectors ``v`` ``(..., 3)`` of frame 0 (frame 1 at
    ``cos θ1, sin θ1`` = ``c1, s1``: ``Rᵀ v`` with ``R = Rz(θ1) Rx(alpha_1)``)."""
    return c1 * v[..., 0] + s1 * v[..., 1], g.s1 * v[..., 2]


def _elbow(g: URGeometry, T06: Array, t1: Array, t5: Array, t6: Array) -> Array:
    """``θ1 … θ6`` ``(N, 2, 2, 2, 6)``: the planar links 2-4 for each shoulder and wrist.

    From ``T_46 = A_5 A_6``: frame 4's x axis is ``R (cos θ5 cos θ6, -cos θ5 sin θ6,
    s_5 sin θ5)`` and its origin ``p - d_5 z_4`` with ``z_4 = s_5 R (sin θ6, cos θ6, 0)``
    (``R``, ``p``: frame 6's rotation and the wrist point); in frame 1 they give ``θ2 + θ3 +
    θ4`` and the two-link arm's tip."""
    R = T06[:, None, None, :3, :3]
    c5, s5, c6, s6 = np.cos(t5), np.sin(t5), np.cos(t6), np.sin(t6)
    x4 = _times(R, np.stack([c5 * c6, -c5 * s6, g.s5 * s5], axis=-1))
    z4 = g.s5 * _times(R, np.stack([s6, c6, np.zeros_like(c6)], axis=-1))
    p = T06[:, :3, 3] - g.d[5] * T06[:, :3, 2]
    c1, s1 = np.cos(t1)[..., None], np.sin(t1)[..., None]  # (N, 2, 1) against the wrists
    o4 = p[:, None, None] - g.d[4] * z4
    o4 -= np.stack([g.a[0] * c1, g.a[0] * s1, np.full_like(c1, g.d[0])], axis=-1)
    x, y = _in_frame1(g, c1, s1, o4)
    t234 = np.arctan2(*_in_frame1(g, c1, s1, x4)[::-1])
    x, y = x - g.a[3] * np.cos(t234), y - g.a[3] * np.sin(t234)
    a2, a3 = g.a[1], g.a[2]
    c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
    reach = np.abs(c3) <= 1.0 + EXACT
    t3 = np.arccos(np.clip(c3, -1.0, 1.0))[..., None] * np.array([1.0, -1.0])  # (N,2,2,2)
    t2 = np.arctan2(y, x)[..., None] - np.arctan2(a3 * np.sin(t3), a2 + a3 * np.cos(t3))
    t4 = t234[..., None] - t2 - t3
    out = np.empty((*t3.shape, 6))
    out[..., 0], out[..., 1], out[..., 2] = t1[:, :, None, None], t2, t3
    out[..., 3], out[..., 4], out[..., 5] = t4, t5[..., None], t6[..., None]
    out[~reach] = np.nan
    return out


def _kernels(backend: str | None, N: int) -> Kernels | None:
    """The compiled kernels (:mod:`robokin.inverse._numba_ur`) when the backend chosen for
    ``N`` targets is numba (:func:`robokin.kinematics.backend.resolve_backend`), else None."""
    from robokin.kinematics.backend import resolve_backend

    if resolve_backend(backend, N, 6, weight=NUMPY_WEIGHT) != "numba":
        return None
    return aot.module("robokin.inverse._numba_ur")


def _frame6(g: URGeometry, T_base_tool: Array) -> Array:
    """The poses of frame 6 in frame 0 ``(N, 4, 4)`` for tool0 poses in the base."""
    T06 = np.asarray(T_base_tool, dtype=float).reshape(-1, 4, 4)
    if not np.array_equal(g.T_base, np.eye(4)):  # (the identity is common, and costs)
        T06 = invert(g.T_base) @ T06
    if not np.array_equal(g.T_tool, np.eye(4)):
        T06 = T06 @ invert(g.T_tool)
    return np.ascontiguousarray(T06)


def _compiled_solutions(kernels: Kernels, g: URGeometry, T06: Array, limits: bool) -> Array:
    out = np.empty((len(T06), 8, 6))
    numbers = (g.d, g.a, math.pi - g.theta, g.s1, g.s4, g.s5)
    lower, upper = np.ascontiguousarray(g.lower), np.ascontiguousarray(g.upper)
    kernels.solutions(T06, numbers, lower, upper, limits, out)
    return out


def solve_geometry(g: URGeometry, T_base_tool: Array, backend: str | None = None) -> Array:
    """The eight joint solutions ``(N, 8, 6)`` [rad], in ``[-π, π)``, that put tool0 (of
    ``g``) at ``T_base_tool`` ``(N, 4, 4)``; NaN where one does not exist.  ``backend`` as
    :func:`robokin.kinematics.backend.resolve_backend` (the compiled kernel or numpy)."""
    T06 = _frame6(g, T_base_tool)
    kernels = _kernels(backend, len(T06))
    if kernels is not None:
        return _compiled_solutions(kernels, g, T06, limits=False)
    t1 = _shoulder(g, T06)
    t5, t6 = _wrist(g, T06, t1)
    theta = _elbow(g, T06, t1, t5, t6).reshape(len(T06), 8, 6) + (math.pi - g.theta)
    return np.remainder(theta, _TURN, out=theta) - math.pi


def _into_limits(q: Array, lower: Array, upper: Array) -> Array:
    """Each angle moved by 2π into the limits where it is outside them and fits."""
    for turn in (_TURN, -_TURN):
        moved = q + turn
        q = np.where(((q < lower) | (q > upper)) & (moved >= lower) & (moved <= upper), moved, q)
    return q


def _tool_problem(table: Table) -> str | None:
    problem = shape_problem(table)
    return None if problem is None else f"{table.name}: no closed form ({problem})"


def solutions(
    table: Table, T_base_tool: Array, marker: Array | None = None, backend: str | None = None
) -> Array:
    """The eight joint solutions ``(N, 8, 6)`` [rad] putting the driven frame (``marker``
    in tool0, default tool0 itself) at the poses ``T_base_tool`` ``(N, 4, 4)`` in
    ``base_link``; each angle in ``[-π, π)``, or moved by 2π into the limits where it fits;
    NaN where a solution does not exist.  ``backend`` as
    :func:`robokin.kinematics.backend.resolve_backend`.  Raises :class:`TargetError` for a
    table without the geometry (see :func:`shape_problem`)."""
    problem = _tool_problem(table)
    g = geometry(table)
    if problem is not None or g is None:
        raise TargetError(problem or f"{table.name}: no closed form", file=table.source)
    T = np.asarray(T_base_tool, dtype=float).reshape(-1, 4, 4)
    if marker is not None:
        T = T @ invert(marker)
    kernels = _kernels(backend, len(T))
    if kernels is not None:
        return _compiled_solutions(kernels, g, _frame6(g, T), limits=True)
    return _into_limits(solve_geometry(g, T, "numpy"), g.lower, g.upper)


def nearest(S: Array, start: Array, lower: Array, upper: Array) -> Array:
    """Per target, the solution of ``S`` ``(N, K, n)`` nearest ``start`` ``(N, n)`` [rad]
    within the limits, each joint by the turn of 2π nearest its start that fits; NaN rows
    where no solution fits."""
    start = start[:, None]
    base = S + _TURN * np.round((start - S) / _TURN)  # within π of the start
    away = np.where(base > start, -_TURN, _TURN)  # the next turn towards the start first
    best = np.full(S.shape, np.nan)
    for cand in (base - away, base + away, base):  # the last written wins: nearest first
        best = np.where((cand >= lower) & (cand <= upper), cand, best)
    gap = best - start
    distance = np.einsum("nkj,nkj->nk", gap, gap)  # NaN where a joint fits nowhere
    pick = np.argmin(np.where(np.isnan(distance), np.inf, distance), axis=1)
    rows = np.arange(len(S))
    return best[rows, pick]


# ---------------------------------------------------------------------------- for robokin.ik


def _chain_table(arm: Arm) -> Table | None:
    """The DH table of a URDF arm's chain (from its root), as ``robokin dh`` recovers it."""
    from robokin.urdf.read import UrdfChain, UrdfJoint
    from robokin.urdf.to_dh import chain_to_table

    T, joints = np.eye(4), []
    for i, name in enumerate(arm.joint_names):
        T = T @ arm.chain.placements[i]
        joints.append(
            UrdfJoint(name=name, type="revolute" if arm.revolute[i] else "prismatic",
                      point=T[:3, 3].copy(), direction=T[:3, :3] @ arm.chain.signed_axes[i],
                      fixed=arm.chain.placements[i], axis=arm.chain.signed_axes[i],
                      lower=float(arm.lower[i]), upper=float(arm.upper[i]), effort=None,
                      velocity=None)
        )  # fmt: skip
    chain = UrdfChain(arm.name, "root", arm.tip, tuple(joints), arm.T_last_tip)
    try:
        return chain_to_table(chain, samples=0).table
    except RobokinError:  # a chain no table describes: no closed form either
        return None


def arm_geometry(arm: Arm) -> URGeometry | None:
    """The UR geometry of ``arm`` (``exact`` for a table that has it) or the nominal one of an
    arm close to it, in the model's root frame; None for any other arm."""
    if arm.n != 6 or not arm.revolute.all() or arm.chain.follow is not None:
        return None
    if arm.table is not None:
        return geometry(arm.table, near=True)
    table = _chain_table(arm)
    g = None if table is None else geometry(table, near=True)
    return None if g is None else replace(g, exact=False)  # the recovered table rounds


def arm_solutions(
    arm: Arm, T_base_driven: Array, marker: Array | None = None, backend: str | None = None
) -> tuple[Array, bool]:
    """The eight solutions ``(N, 8, 6)`` [rad] of an arm with (or near) the UR geometry (a
    table, a URDF UR's chain) putting the driven frame (``marker`` in the tip, default the tip
    itself) at the poses ``T_base_driven`` ``(N, 4, 4)`` in the chain's base link; each angle
    in ``[-π, π)`` or moved by 2π into the limits where it fits; NaN where one does not
    exist.  Also whether the geometry is the arm's own (else the solutions are the nominal
    geometry's, to be polished).  Raises :class:`TargetError` for any other arm."""
    g = arm_geometry(arm)
    if g is None:
        raise TargetError(f"{arm.name}: no closed form (it has not got the UR geometry)")
    T = arm.T_root_base @ np.asarray(T_base_driven, dtype=float).reshape(-1, 4, 4)
    if marker is not None:
        T = T @ invert(marker)
    return _into_limits(solve_geometry(g, T, backend), arm.lower, arm.upper), g.exact


def seeds(
    arm: Arm, T_root_driven: Array, T_last_driven: Array, start: Array, backend: str = "numpy"
) -> Array:
    """Starts ``(N, n)`` for the iterative solver on full-pose targets ``T_root_driven``
    ``(N, 4, 4)`` (the driven frame ``T_last_driven`` in the last joint's frame): the
    closed-form solution nearest ``start`` where the arm has (or is near) the UR geometry
    and one fits the limits, else ``start``.  ``backend``: ``"numba"`` or ``"numpy"``."""
    g = arm_geometry(arm)
    if g is None:
        return start
    marker = invert(arm.T_last_tip) @ T_last_driven  # the driven frame in the tip's
    S = solve_geometry(g, T_root_driven @ invert(marker), backend)
    if backend == "numba":
        Q = np.empty(np.shape(start))  # C order, as the kernel was built for
        kernels = aot.module("robokin.inverse._numba_ur")
        lo, hi = np.ascontiguousarray(arm.lower), np.ascontiguousarray(arm.upper)
        kernels.nearest(S, np.ascontiguousarray(start, dtype=float), lo, hi, Q)
    else:
        Q = nearest(S, start, arm.lower, arm.upper)
    found = np.asarray(~np.isnan(Q).any(axis=1))
    path = "closed form" if g.exact else "nominal closed form as starts"
    log.debug("ik: %s (UR geometry, off by %.1e): %d of %d targets", path, g.deviation,
              int(found.sum()), len(Q))  # fmt: skip
    return np.where(found[:, None], Q, start)
