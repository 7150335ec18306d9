"""Recovering a DH table from a serial chain in any URDF.

The chain from ``base`` to ``tip`` is read with yourdfpy (kinematics only: meshes are not
loaded); fixed joints are folded into the placements around them, revolute, continuous and
prismatic joints become DH rows.  At ``q = 0`` every moving joint is a line in the base frame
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

import io
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, cast

import numpy as np

from robokin.errors import TableError
from robokin.kinematics.batch import fk_batch
from robokin.model.chain import joint_motion as joint_motion  # the URDF joints' motion
from robokin.model.dh import Convention, Joint, JointType, Offset, Table
from robokin.model.expr import Expression
from robokin.model.spatial import Array, invert, matrix_to_rpy, rot_x, rot_z, transform
from robokin.model.vocabulary import CONVENTIONS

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
class UrdfJoint:
    """A moving joint of the chain: its line at q = 0 in the base frame and its limits."""

    name: str
    type: JointType
    point: Array  # a point of the axis [m]
    direction: Array  # the unit axis
    fixed: Array  # T_previous_joint: from the previous joint's frame (or the base) [m]
    axis: Array  # the unit axis in the joint's own frame
    lower: float | None
    upper: float | None
    effort: float | None
    velocity: float | None
    continuous: bool = False
    line: int | None = None  # where it is in the URDF file
    mimic: Mimic | None = None  # a follower's leader: its value is not a variable of its own


@dataclass(frozen=True)
class Mimic:
    """A follower joint's value, ``multiplier · q_leader + offset`` [rad, m], as URDF's
    ``<mimic joint= multiplier= offset=>`` (and Pinocchio) define it; ``leader`` is an
    independent joint of the chain (a follower of a follower is resolved to the first)."""

    leader: str
    multiplier: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class UrdfChain:
    """A serial chain from ``base`` to ``tip`` (link names) of a URDF."""

    name: str
    base: str
    tip: str
    joints: tuple[UrdfJoint, ...]
    T_last_tip: Array  # the tip in the last moving joint's frame [m]
    source: str | None = None

    @property
    def independent(self) -> tuple[UrdfJoint, ...]:
        """The moving joints that are variables (``q1 … qN``): all but the mimic followers."""
        return tuple(j for j in self.joints if j.mimic is None)

    def mimic_map(self) -> tuple[Array, Array]:
        """``(M, b)``: every moving joint's value is ``M @ q + b`` for the independent
        values ``q`` (``M`` is ``(moving joints, N)``; a follower's row holds its multiplier
        in its leader's column, and ``b`` its offset)."""
        column = {j.name: k for k, j in enumerate(self.independent)}
        M, b = np.zeros((len(self.joints), len(column))), np.zeros(len(self.joints))
        for r, joint in enumerate(self.joints):
            if joint.mimic is None:
                M[r, column[joint.name]] = 1.0
            else:
                M[r, column[joint.mimic.leader]] = joint.mimic.multiplier
                b[r] = joint.mimic.offset
        return M, b

    def tip_pose(self, q: Sequence[float] | Array) -> Array:
        """``T_base_tip`` at the independent joint values ``q`` [m, rad], from the URDF's
        origins and axes (the chain kernels of :func:`robokin.urdf.arm.urdf_chain`)."""
        from robokin.kinematics.chain_kernels import chain_poses
        from robokin.urdf.arm import urdf_chain

        return chain_poses(urdf_chain(self), np.asarray(q, dtype=float)[None])[0]


@dataclass(frozen=True)
class Recovered:
    """A recovered table, the chain it came from, the choices made and the check."""

    table: Table
    chain: UrdfChain
    notes: tuple[str, ...] = field(default=())
    max_error: float = 0.0  # [m] largest tool0 error against the URDF at random q


# An XML declaration after blank lines, or of a version other than 1.x, which libxml2
# refuses and urdfdom, PyBullet and MuJoCo read (several of pybullet_data's files have one).
_ODD_DECLARATION = re.compile(
    rb"\A(?:\s+<\?xml\b[^>]*\?>"  # after blank lines
    rb"|<\?xml\s+version\s*=\s*[\"'](?!1\.)[^>]*\?>)"  # not version 1.x
)


def _lenient_declaration(data: bytes) -> bytes:
    """``data`` with such a declaration blanked out (lines and columns kept)."""
    match = _ODD_DECLARATION.match(data)
    if match is None:
        return data
    blank = re.sub(rb"[^\n]", b" ", match.group(0))
    return blank + data[match.end() :]


def parse_urdf(path: Path, name_given: bool = False) -> tuple[Any, dict[str, int]]:
    """The yourdfpy robot and the line of each joint element; errors name the file/line
    (:func:`robokin.urdf.check.check_tree` first holds the file to what urdfdom accepts)."""
    import yourdfpy
    from lxml import etree

    from robokin.io.files import read_input
    from robokin.urdf.check import check_not_xacro, check_tree

    data = read_input(path, error_class=TableError)  # a FIFO or /dev/zero is refused, not read
    try:
        data = _lenient_declaration(data)
        tree = etree.parse(io.BytesIO(data), etree.XMLParser(remove_blank_text=True),
                           base_url=str(path))  # fmt: skip
    except OSError as exc:
        raise TableError(f"cannot read: {exc.strerror or exc}", file=str(path)) from None
    except etree.XMLSyntaxError as exc:
        hint = ": run xacro first (xacro ROBOT.urdf.xacro > ROBOT.urdf)" * ("xacro" in exc.msg)
        raise TableError(f"malformed XML: {exc.msg}{hint}", file=str(path),
                         line=exc.lineno) from None  # fmt: skip
    root = tree.getroot()
    check_not_xacro(root, str(path))
    check_tree(root, str(path), name_given)
    lines = {j.get("name"): j.sourceline for j in root.findall("joint")}
    # Only kinematics are read: visuals and collisions go (yourdfpy refuses the geometries
    # that PyBullet adds, such as <plane> and <cdf>, which urdfdom skips).
    for element in root.xpath("link/visual | link/collision"):
        element.getparent().remove(element)
    try:
        urdf = yourdfpy.URDF.load(
            io.BytesIO(etree.tostring(root)), build_scene_graph=False,
            build_collision_scene_graph=False, load_meshes=False, load_collision_meshes=False,
        )  # fmt: skip
    except Exception as exc:  # yourdfpy raises what its parsing meets; report it as ours
        raise TableError(
            f"cannot parse the URDF: {exc}", file=str(path), line=_line_of_value(root, str(exc))
        ) from None
    return urdf.robot, lines


def read_chain(path: str | Path, base: str | None = None, tip: str | None = None,
               name_given: bool = False) -> UrdfChain:  # fmt: skip
    """The serial chain from ``base`` (default: the root link) to ``tip`` (default: the one
    leaf with the most moving joints, ``tool0`` among equals); ``name_given`` accepts a
    robot without a name (the caller names the table)."""
    path = Path(path)
    robot, lines = parse_urdf(path, name_given)
    source = str(path)
    links = [link.name for link in robot.links]
    parent_joint = {j.child: j for j in robot.joints}
    children: dict[str, list[str]] = {}
    for j in robot.joints:
        children.setdefault(j.parent, []).append(j.child)
    roots = [name for name in links if name not in parent_joint]
    if len(roots) != 1:
        raise TableError(f"a URDF has one root link, found {len(roots)}", file=source)
    for which, name in (("base", base), ("tip", tip)):
        if name is not None and name not in links:
            raise TableError(f"{which}: no link {name!r} (links: {', '.join(links)})",
                             file=source, value=name, arguments=(which,))  # fmt: skip
    base = base or roots[0]

    def path_to(link: str) -> list[Any] | None:  # yourdfpy's joints: untyped
        """The joints from ``base`` down to ``link``, or None if it is not below ``base``."""
        joints: list[Any] = []
        while link != base:
            if link not in parent_joint or len(joints) > len(links):  # the root, or a cycle
                return None
            joints.append(parent_joint[link])
            link = parent_joint[link].parent
        return joints[::-1]

    if tip is None:
        routes = {n: path_to(n) for n in links if not children.get(n)}
        moving = {  # the leaves below base, and their numbers of moving joints
            n: sum(j.type != "fixed" for j in route)
            for n, route in routes.items()
            if route is not None
        }
        most = max(moving.values(), default=0)
        candidates = [n for n in moving if moving[n] == most]
        if len(candidates) > 1 and "tool0" in candidates:
            candidates = ["tool0"]
        if most == 0:
            raise TableError(f"no moving joint below {base!r}", file=source)
        if len(candidates) != 1:
            raise TableError(
                f"cannot tell which link is the tip (candidates: {', '.join(candidates)});"
                " give tip='LINK'",
                file=source,
                arguments=("tip",),
            )
        tip = candidates[0]
    found = path_to(tip)
    if found is None:
        raise TableError(f"tip={tip!r} is not below base={base!r}", file=source,
                         value=tip, arguments=("tip", "base"))  # fmt: skip

    joints: list[UrdfJoint] = []
    T_world = np.eye(4)  # the current link in the base frame at q = 0
    pending = np.eye(4)  # fixed placements since the last moving joint
    for j in found:
        origin = np.eye(4) if j.origin is None else np.asarray(j.origin, dtype=float)
        line = lines.get(j.name)
        pending = pending @ origin
        T_world = T_world @ origin
        if j.type == "fixed":
            continue
        if j.type not in ("revolute", "continuous", "prismatic"):
            raise TableError(
                f"joint {j.name!r} is {j.type}: a DH table holds revolute, continuous and"
                " prismatic joints only",
                file=source,
                line=line,
            )
        axis = np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), dtype=float)
        norm = float(np.linalg.norm(axis))
        if not math.isfinite(norm) or norm < 1e-12:
            raise TableError(f"joint {j.name!r} has a zero axis", file=source, line=line)
        axis = axis / norm
        limit = j.limit
        joints.append(
            UrdfJoint(
                name=j.name,
                type="prismatic" if j.type == "prismatic" else "revolute",
                point=T_world[:3, 3].copy(),
                direction=T_world[:3, :3] @ axis,
                fixed=pending,
                axis=axis,
                lower=None if limit is None else limit.lower,
                upper=None if limit is None else limit.upper,
                effort=None if limit is None else limit.effort,
                velocity=None if limit is None else limit.velocity,
                continuous=j.type == "continuous",
                line=line,
                mimic=None if j.mimic is None else _mimic(j.mimic, j.name, source, line),
            )
        )
        pending = np.eye(4)
    if not joints:
        raise TableError(f"no moving joint between {base!r} and {tip!r}", file=source)
    joints = _resolve_mimics(joints, f"the chain from {base!r} to {tip!r}", source)
    return UrdfChain(robot.name or path.stem, base, tip, tuple(joints), pending, source)


MIMIC_LIMIT = 1000.0  # [1, rad or m] the largest multiplier and offset of a <mimic>


def _mimic(element: Any, joint: str, source: str, line: int | None) -> Mimic:  # untyped
    """yourdfpy's ``<mimic>`` (multiplier and offset default to 1 and 0); a value beyond
    :data:`MIMIC_LIMIT` in size (or not a number) is an error at the joint's line: a
    follower at 1e300 times its leader has an angle known to no digit (README, "Mimic
    joints")."""
    multiplier = 1.0 if element.multiplier is None else float(element.multiplier)
    offset = 0.0 if element.offset is None else float(element.offset)
    for what, value in (("multiplier", multiplier), ("offset", offset)):
        if not abs(value) <= MIMIC_LIMIT:
            raise TableError(f"joint {joint!r}: its <mimic> {what} {value!r} is not a number"
                             f" within ±{MIMIC_LIMIT:g}", file=source, line=line,
                             value=value)  # fmt: skip
    return Mimic(str(element.joint), multiplier, offset)


def _resolve_mimics(joints: list[UrdfJoint], where: str, source: str) -> list[UrdfJoint]:
    """The joints with every follower's leader an independent joint of the chain; a leader
    outside the chain (or a cycle of followers) is an error at the follower's line."""
    by_name = {j.name: j for j in joints}
    out = []
    for joint in joints:
        mimic, seen = joint.mimic, [joint.name]
        while mimic is not None:
            leader = by_name.get(mimic.leader)
            if leader is None:
                raise TableError(
                    f"joint {joint.name!r} mimics {mimic.leader!r}, which is not a moving joint"
                    f" of {where}: a follower moves with its leader, so the chain must hold"
                    " both (choose base=… and tip=… to include it)",
                    file=source, line=joint.line, value=mimic.leader, arguments=("base", "tip"),
                )  # fmt: skip
            if mimic.leader in seen:
                raise TableError(
                    f"joint {joint.name!r} mimics {mimic.leader!r}, which closes a cycle of"
                    f" mimic joints ({' -> '.join([*seen, mimic.leader])})",
                    file=source, line=joint.line, value=mimic.leader,
                )  # fmt: skip
            if leader.mimic is None:
                break
            seen.append(leader.name)  # a follower of a follower: compose the two
            mimic = Mimic(leader.mimic.leader, mimic.multiplier * leader.mimic.multiplier,
                          mimic.multiplier * leader.mimic.offset + mimic.offset)  # fmt: skip
        out.append(joint if mimic is joint.mimic else replace(joint, mimic=mimic))
    return out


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
    T_base_tip = chain_.tip_pose([0.0] * len(joints))  # at q = 0
    theta, d, a, alpha = _last_step(F, T_base_tip)
    steps_z.append((theta, d))
    steps_x.append((a, alpha))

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
    rng = np.random.default_rng(0)
    error = 0.0
    lower, upper = table.limits()
    for _ in range(samples):
        q = rng.uniform(np.maximum(lower, -math.pi), np.minimum(upper, math.pi))
        diff = fk_batch(table, q[None])[0] - chain_.tip_pose(q)
        error = max(error, float(np.abs(diff).max()))
    return Recovered(table=table, chain=chain_, notes=tuple(notes), max_error=error)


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


def _line_of_value(root: Any, message: str) -> int | None:
    """The line of the first attribute holding the value a parse error quotes, if any."""
    match = re.search(r"'([^']+)'", message)
    if match is None:
        return None
    for element in root.iter():
        if any(match.group(1) in value.split() for value in element.attrib.values()):
            return element.sourceline
    return None
