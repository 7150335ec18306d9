"""Recovering a DH table from a serial chain in any URDF.

The chain from ``base`` to ``tip`` is read by :func:`robokin.urdf.read.read_chain` (fixed
joints folded into the placements around them); its revolute, continuous and prismatic
joints become DH rows.  At ``q = 0`` every moving joint is a line in the base frame
(a prismatic joint's line passes through its URDF joint origin) and the DH frames are laid
along those lines, each attached to its link, so the table reproduces the URDF at every ``q``;
``[base]`` holds DH frame 0 in the base link and ``[tool]`` the tip in DH frame N.

Where the DH form is not unique this module chooses as follows, and its notes (printed as
warnings by ``robokin dh``) say which case it met:

- frame 0: ``z0`` along joint 1's axis, origin at the point of that axis nearest the base
  origin, ``x0`` along the base's x axis projected onto the plane normal to ``z0`` (its y axis
  if x is nearly along ``z0``); the rest is ``[base]``;
- the sign of every ``x_i``: of the two directions along the common normal, the one nearer
  ``x_{i-1}``, so that ``|theta_i| <= pi/2`` (``a_i`` may then be negative, as in many data
  sheets);
- parallel axes (``z_{i-1} ∥ z_i``): the common normal through ``o_{i-1}``, so ``d_i = 0``;
- collinear axes (the next axis runs through the previous origin, along ``z_{i-1}``):
  ``x_i = x_{i-1}`` and ``o_i = o_{i-1}`` (offsets 0, ``alpha`` 0 or π);
- intersecting axes: ``x_i = ±z_{i-1} × z_i`` (sign as above), origin at the intersection
  (``a_i`` is the axes' distance, 0 to within the tolerance below, and kept as it is);
- the last frame: ``x_N`` along the perpendicular from joint N's axis to the tip origin, on
  the side of the tip's x axis (the tip's projected x or y axis when the tip origin is on the
  axis).  Standard DH then reaches the tip origin with ``a_N`` and tilts ``z_N`` about ``x_N``
  towards the tip's z axis; modified DH stops on the axis.  The rest is ``[tool]``.

Nearly parallel axes (sine of the angle below 1e-5) have an ill-conditioned common normal:
that is noted, and the tool0 error against the URDF at random configurations, which is always
computed, says how well the table does (the command warns above 1e-9 m).  The geometric
tolerances stay far below that threshold, so that no choice moves the tip by more than about
1e-11 m per joint: axes within 1e-12 (sine) or 1e-12 m count as parallel, collinear or
intersecting; lengths below 1e-12 m are written as 0, angles within 1e-11 rad of a multiple of
π/4 as such ("pi / 2": a URDF that writes π/2 as 1.57079632679 is 4.9e-12 rad off), other
numbers rounded to 15 significant digits.  With the
modified (Craig) convention the same lines give frame i on joint i's axis at its common normal
with joint i+1, and ``a_0 = alpha_0 = 0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import cast

import numpy as np

from robokin.errors import TableError
from robokin.kinematics.batch import fk_batch
from robokin.model.dh import Convention, Joint, Offset, Table
from robokin.model.expr import Expression
from robokin.model.spatial import Array, invert, matrix_to_rpy, rot_x, rot_z, transform
from robokin.model.vocabulary import CONVENTIONS
from robokin.urdf.read import UrdfChain, UrdfJoint, read_chain

# Far below the 1e-9 m the result is checked against (see the module docstring).
PARALLEL = 1e-12  # [sin of the angle] below which two axes are parallel
NEARLY_PARALLEL = 1e-5  # [sin] below which the common normal is ill-conditioned
LENGTH = 1e-12  # [m] below which a distance is zero
SNAP = 1e-11  # [rad] angles this close to a multiple of π/4 are written as one
ZERO = 1e-12  # [m] lengths below this are written as 0
ACCEPT = 1e-9  # [m] tool0 error against the URDF above which robokin dh warns
CONTINUOUS_LIMITS = ("-pi", "pi")
_CASES = {  # what the notes say about each degenerate pair of axes
    "parallel": "parallel axes, so their common normal is not unique;"
    " took the one through the previous DH origin",
    "collinear": "collinear axes, so their common normal is free;"
    " kept the previous DH frame's x axis and origin",
    "intersecting": "intersecting axes, so the sign of their common normal is free;"
    " took the one nearer the previous x axis (|theta| <= pi/2)",
    "nearly": "nearly parallel axes: their common normal is ill-conditioned",
}


@dataclass(frozen=True)
class Recovered:
    """A recovered table, the chain it came from, the choices made and the check."""

    table: Table
    chain: UrdfChain
    notes: tuple[str, ...] = field(default=())
    max_error: float = 0.0  # [m] largest tool0 error against the URDF at random q


# ---------------------------------------------------------------------------- the frames


def _unit(v: Array) -> Array:
    return v / np.linalg.norm(v)


def _towards_x(x: Array) -> Array:
    """``±x``, whichever is nearer the current x axis (so that ``|theta| <= pi/2``)."""
    if x[0] < -1e-12 or (abs(x[0]) <= 1e-12 and x[1] < 0.0):
        return -x
    return x


def _step(F: Array, point: Array, direction: Array) -> tuple[tuple[float, ...], str | None]:
    """``(theta, d, a, alpha)`` taking frame F (z on one axis) to the next axis, and the
    degenerate case met (None, "parallel", "collinear", "intersecting" or "nearly")."""
    R, o = F[:3, :3], F[:3, 3]
    p = R.T @ (point - o)  # the next axis in F's coordinates
    u = R.T @ direction
    sin_angle = math.hypot(u[0], u[1])
    case = None
    if sin_angle < PARALLEL:
        w = np.array([p[0], p[1], 0.0])
        d = 0.0
        if np.linalg.norm(w) > LENGTH:
            x, case = _towards_x(_unit(w)), "parallel"
        else:
            x, case = np.array([1.0, 0.0, 0.0]), "collinear"
    else:
        x = _towards_x(np.array([-u[1], u[0], 0.0]) / sin_angle)  # ±z × u: the common normal
        # The common normal meets z at height d, where (d·z - p) is normal to u; written
        # with sin² = ux² + uy² rather than 1 - uz², which cancels for nearly parallel axes.
        d = float(p[2] - u[2] * (p[0] * u[0] + p[1] * u[1]) / sin_angle**2)
        if abs(p @ x) < LENGTH:
            case = "intersecting"
        elif sin_angle < NEARLY_PARALLEL:
            case = "nearly"
    a = 0.0 if case == "collinear" else float(p @ x)  # tiny a of nearly meeting axes kept
    theta, alpha = _theta_alpha(x, u)
    return (theta, d, a, alpha), case


def _last_step(F: Array, tip: Array) -> tuple[float, ...]:
    """``(theta, d, a, alpha)`` from frame F (z on the last axis) towards the tip pose."""
    T = invert(F) @ tip
    p = T[:3, 3]
    w = np.array([p[0], p[1], 0.0])
    if np.linalg.norm(w) > LENGTH:
        x = _unit(w)
        if x @ T[:3, 0] < -1e-12:  # keep x_N on the side of the tip's x axis
            x = -x
    else:
        projections = [np.array([T[0, k], T[1, k], 0.0]) for k in (0, 1)]
        x = _unit(max(projections, key=np.linalg.norm))
    theta, alpha = _theta_alpha(x, T[:3, 2])
    return theta, float(p[2]), float(w @ x), alpha


def _theta_alpha(x: Array, u: Array) -> tuple[float, float]:
    """``theta`` turning F's x axis onto ``x`` about z, ``alpha`` then turning z onto ``u``
    about ``x`` (both unit vectors in F's coordinates, ``x`` normal to z)."""
    y = np.cross([0.0, 0.0, 1.0], x)
    return math.atan2(x[1], x[0]), math.atan2(-(u @ y), u[2]) + 0.0


def _frame0(joint: UrdfJoint) -> Array:
    z = joint.direction
    origin = joint.point - (joint.point @ z) * z  # the axis point nearest the base origin
    candidates = [np.eye(3)[:, k] - (np.eye(3)[:, k] @ z) * z for k in (0, 1)]
    x = _unit(max(candidates, key=np.linalg.norm))
    return transform(np.column_stack([x, np.cross(z, x), z]), origin)


def _screw_z(theta: float, d: float) -> Array:
    return transform(rot_z(theta), (0.0, 0.0, d))


def _screw_x(a: float, alpha: float) -> Array:
    return transform(rot_x(alpha), (a, 0.0, 0.0))


# ---------------------------------------------------------------------------- numbers


def _length(x: float) -> Expression:
    value = 0.0 if abs(x) < ZERO else float(f"{x:.15g}")
    return Expression.constant(value)


def _angle(x: float) -> Expression:
    quarters = round(x / (math.pi / 4))
    if abs(x - quarters * math.pi / 4) < SNAP:
        if quarters == 0:
            return Expression.constant(0.0)
        k = math.gcd(quarters, 4)
        num, den = quarters // k, 4 // k
        text = "pi" if num == 1 else "-pi" if num == -1 else f"{num} * pi"
        return Expression.parse(text if den == 1 else f"{text} / {den}")
    return Expression.constant(float(f"{x:.15g}"))


def _offset(T: Array) -> Offset | None:
    """``T`` as xyz / rpy; None where that rounds to the identity."""
    xyz = tuple(_length(v) for v in T[:3, 3])
    rpy = tuple(_angle(v) for v in matrix_to_rpy(T[:3, :3]))
    if all(e.is_constant and e.evaluate() == 0.0 for e in xyz + rpy):
        return None
    return Offset.of(xyz=xyz, rpy=rpy)


def _limits(joint: UrdfJoint, notes: list[str]) -> tuple[Expression, Expression]:
    if joint.continuous:
        notes.append(f"{joint.name} is continuous: wrote the limits [-pi, pi]")
        lower, upper = (Expression.parse(v) for v in CONTINUOUS_LIMITS)
        return lower, upper
    lo, hi = joint.lower, joint.upper
    if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        if joint.type == "revolute":
            notes.append(f"{joint.name} has no usable limits: wrote [-pi, pi]")
            return Expression.parse("-pi"), Expression.parse("pi")
        notes.append(f"{joint.name} has no usable limits: wrote [-1.0, 1.0] m")
        return Expression.constant(-1.0), Expression.constant(1.0)
    return Expression.constant(lo), Expression.constant(hi)


def _positive(value: float | None) -> Expression | None:
    """A URDF effort or velocity, kept when it is a usable (positive, finite) value."""
    if value is None or not (math.isfinite(value) and value > 0.0):
        return None
    return Expression.constant(value)


def _column_name(name: str, index: int, notes: list[str]) -> str | None:
    """The URDF joint's name for the row ``index`` (0-based), so that measurement files may
    head its column with it; None (with a note) for a name a table cannot hold."""
    from robokin.model.tables import joint_name_problem

    problem = joint_name_problem(name, index)
    if problem is None:
        return name
    notes.append(f"joint {index + 1} ({name}): not kept as the row's name: {problem}")
    return None


def chain_to_table(chain_: UrdfChain, convention: str = "standard", name: str | None = None,
                   samples: int = 20) -> Recovered:  # fmt: skip
    """A DH table of ``convention`` for the chain, with the notes on the choices it made and
    the largest tool0 error [m] against the URDF at ``samples`` random configurations."""
    if convention not in CONVENTIONS:
        raise TableError(
            f'convention must be "standard" or "modified", got {convention!r}',
            value=convention,
            arguments=("convention",),
        )
    _refuse_mimics(chain_)
    notes: list[str] = []
    joints = chain_.joints
    T_base_tip = chain_.tip_pose([0.0] * len(joints))  # at q = 0
    frame0, steps_z, steps_x = _dh_steps(joints, T_base_tip, notes)
    rows = []
    for i, joint in enumerate(joints):
        theta, d = steps_z[i]
        a, alpha = (
            steps_x[i] if convention == "standard" else ((0.0, 0.0) if i == 0 else steps_x[i - 1])
        )
        rows.append(
            Joint(
                type=joint.type,
                a=_length(a),
                alpha=_angle(alpha),
                d=_length(d),
                theta=_angle(theta),
                limits=_limits(joint, notes),
                effort=_positive(joint.effort),
                velocity=_positive(joint.velocity),
                name=_column_name(joint.name, i, notes),
            )
        )
    table = Table(
        name=name or chain_.name,
        convention=cast(Convention, convention),  # one of CONVENTIONS: checked above
        parameters=(),
        joints=tuple(rows),
        base=_offset(frame0),
        source=chain_.source,
    )
    # The tool is whatever the (rounded) table leaves between its frame N and the tip.
    frameN = fk_batch(table, np.zeros((1, table.n)), frames=True)[0, -2]
    table = replace(table, tool=_offset(invert(frameN) @ T_base_tip))
    error = _tool0_error(table, chain_, samples)
    return Recovered(table=table, chain=chain_, notes=tuple(notes), max_error=error)


def _dh_steps(
    joints: tuple[UrdfJoint, ...], T_base_tip: Array, notes: list[str]
) -> tuple[Array, list[tuple[float, float]], list[tuple[float, float]]]:
    """DH frame 0 in the base, and each row's ``(theta, d)`` and ``(a, alpha)`` in the
    standard convention, along the joints' lines to the tip (each degenerate case met
    appended to ``notes``)."""
    F = _frame0(joints[0])
    frame0 = F
    steps_z: list[tuple[float, float]] = []
    steps_x: list[tuple[float, float]] = []
    for i in range(len(joints) - 1):
        (theta, d, a, alpha), case = _step(F, joints[i + 1].point, joints[i + 1].direction)
        pair = f"joints {i + 1} and {i + 2} ({joints[i].name}, {joints[i + 1].name})"
        if case is not None:
            notes.append(
                f"{pair}: {_CASES[case]}" + (f" (d = {d:.6g} m)" if case == "nearly" else "")
            )
        steps_z.append((theta, d))
        steps_x.append((a, alpha))
        F = F @ _screw_z(theta, d) @ _screw_x(a, alpha)
    theta, d, a, alpha = _last_step(F, T_base_tip)
    steps_z.append((theta, d))
    steps_x.append((a, alpha))
    return frame0, steps_z, steps_x


def _tool0_error(table: Table, chain_: UrdfChain, samples: int) -> float:
    """The largest difference [m, and rotation entries] between the table's tool0 and the
    chain's tip at ``samples`` seeded random configurations within the limits (and ±π)."""
    from robokin.kinematics.chain_kernels import chain_poses

    if not samples:
        return 0.0
    lower, upper = table.limits()
    lo, hi = np.maximum(lower, -math.pi), np.minimum(upper, math.pi)
    Q = np.random.default_rng(0).uniform(lo, hi, size=(samples, len(lo)))  # row by row, as drawn
    return float(np.abs(fk_batch(table, Q) - chain_poses(chain_.to_chain(), Q)).max())


def _refuse_mimics(chain_: UrdfChain) -> None:
    """A DH table has one variable per row: a follower has none of its own."""
    for joint in chain_.joints:
        if joint.mimic is not None:
            raise TableError(
                f"joint {joint.name!r} mimics {joint.mimic.leader!r}: a DH table has one"
                " independent variable per row, and a mimic joint has none of its own;"
                " calibrate or simulate the URDF itself (robokin calibrate ROBOT.urdf …)",
                file=chain_.source, line=joint.line, value=joint.name,
            )  # fmt: skip


def urdf_to_table(path: str | Path, base: str | None = None, tip: str | None = None,
                  convention: str = "standard", name: str | None = None) -> Recovered:  # fmt: skip
    """Read a URDF's chain and recover its DH table (see the module docstring)."""
    chain_ = read_chain(path, base, tip, name_given=name is not None)
    try:
        return chain_to_table(chain_, convention, name)
    except TableError as exc:  # a value that comes out not finite, say
        raise exc.located(file=str(path)) from None
