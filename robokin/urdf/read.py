"""Reading a serial chain out of any URDF: the file parsed (its kinematic elements, by
:mod:`robokin.urdf.elements`, or yourdfpy where those do not read it), the chain from a base
link to a tip link found, its fixed joints folded into the placements around them, and its
mimic joints resolved to independent leaders.

:func:`read_chain` gives a :class:`UrdfChain`; :mod:`robokin.urdf.to_dh` recovers a DH table
from it and :mod:`robokin.urdf.arm` calibrates it.
"""

from __future__ import annotations

import io
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from robokin.errors import TableError
from robokin.model.chain import Chain
from robokin.model.chain import joint_motion as joint_motion  # the URDF joints' motion
from robokin.model.dh import JointType
from robokin.model.spatial import Array
from robokin.urdf.elements import kinematics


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
        origins and axes (the chain kernels, on :meth:`to_chain`)."""
        from robokin.kinematics.chain_kernels import chain_poses

        return chain_poses(self.to_chain(), np.asarray(q, dtype=float)[None])[0]

    def to_chain(self, corrections: Mapping[str, Array] | None = None) -> Chain:
        """The :class:`~robokin.model.chain.Chain` of this URDF chain, with ``corrections``
        (joint name → ``C``, the calibration's placement corrections) folded into the
        placements (``origin · C``): every moving joint, the followers' values
        ``follow @ q + shift`` of the independent ones."""
        corrections = corrections or {}
        placements = np.empty((len(self.joints), 4, 4))
        for k, joint in enumerate(self.joints):
            C = corrections.get(joint.name)
            placements[k] = joint.fixed if C is None else joint.fixed @ C
        follow, shift = self.mimic_map()
        mimic = any(joint.mimic is not None for joint in self.joints)
        lower, upper = joint_limits(self.independent)
        return Chain(
            name=self.name,
            joint_names=tuple(joint.name for joint in self.joints),
            kinds=tuple(joint.type for joint in self.joints),
            axes=np.array([joint.axis for joint in self.joints], dtype=float).reshape(-1, 3),
            directions=(1.0,) * len(self.joints),
            placements=placements,
            T_last_tip=np.asarray(self.T_last_tip, dtype=float),
            lower=lower,
            upper=upper,
            follow=follow if mimic else None,
            shift=shift if mimic else None,
            base=self.base,
            tip=self.tip,
            variables=tuple(k for k, j in enumerate(self.joints) if j.mimic is None) * mimic,
        )


CONTINUOUS_LIMIT = math.pi  # [rad] the range continuous joints are sampled in


def joint_limits(joints: tuple[UrdfJoint, ...]) -> tuple[Array, Array]:
    """Lower and upper limits [rad, m]; continuous joints get ±:data:`CONTINUOUS_LIMIT`."""
    lower, upper = [], []
    for j in joints:
        lower.append(-CONTINUOUS_LIMIT if j.continuous or j.lower is None else j.lower)
        upper.append(CONTINUOUS_LIMIT if j.continuous or j.upper is None else j.upper)
    return np.array(lower, dtype=float), np.array(upper, dtype=float)


# An XML declaration after blank lines, or of a version other than 1.x, which libxml2
# refuses and urdfdom, PyBullet and MuJoCo read (several of pybullet_data's files have one).
_ODD_DECLARATION = re.compile(
    rb"\A(?:\s+<\?xml\b[^>]*\?>"  # after blank lines
    rb"|<\?xml\s+version\s*=\s*[\"'](?!1\.)[^>]*\?>)"  # not version 1.x
)


def lenient_declaration(data: bytes) -> bytes:
    """``data`` with such a declaration blanked out (lines and columns kept)."""
    match = _ODD_DECLARATION.match(data)
    if match is None:
        return data
    blank = re.sub(rb"[^\n]", b" ", match.group(0))
    return blank + data[match.end() :]


def parse_urdf(path: Path, name_given: bool = False) -> tuple[Any, dict[str, int]]:
    """The robot's kinematic elements (:mod:`robokin.urdf.elements`, or yourdfpy's robot
    where those do not read it) and the line of each joint element; errors name the
    file/line (:func:`robokin.urdf.check.check_tree` first holds the file to what urdfdom
    accepts)."""
    from lxml import etree

    from robokin.io.files import read_input
    from robokin.urdf.check import check_not_xacro, check_tree

    data = read_input(path, error_class=TableError)  # a FIFO or /dev/zero is refused, not read
    try:
        data = lenient_declaration(data)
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
        return kinematics(root), lines  # without importing yourdfpy, where it reads as it
    except Exception:  # anything unexpected: yourdfpy's parse says what it makes of it
        pass
    import yourdfpy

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
    tree = _Tree.of(robot, str(path))
    for which, name in (("base", base), ("tip", tip)):
        if name is not None and name not in tree.links:
            raise TableError(f"{which}: no link {name!r} (links: {', '.join(tree.links)})",
                             file=tree.source, value=name, arguments=(which,))  # fmt: skip
    base = base or tree.root
    tip = tip or tree.default_tip(base)
    found = tree.route(base, tip)
    if found is None:
        raise TableError(f"tip={tip!r} is not below base={base!r}", file=tree.source,
                         value=tip, arguments=("tip", "base"))  # fmt: skip
    joints, T_last_tip = _moving_joints(found, lines, tree.source)
    if not joints:
        raise TableError(f"no moving joint between {base!r} and {tip!r}", file=tree.source)
    joints = _resolve_mimics(joints, f"the chain from {base!r} to {tip!r}", tree.source)
    return UrdfChain(robot.name or path.stem, base, tip, tuple(joints), T_last_tip, tree.source)


@dataclass(frozen=True)
class _Tree:
    """The links of a URDF and the joint above each (yourdfpy's joints: untyped)."""

    source: str
    links: list[str]
    parent_joint: dict[str, Any]
    children: dict[str, list[str]]

    @classmethod
    def of(cls, robot: Any, source: str) -> _Tree:
        children: dict[str, list[str]] = {}
        for j in robot.joints:
            children.setdefault(j.parent, []).append(j.child)
        tree = cls(source, [link.name for link in robot.links],
                   {j.child: j for j in robot.joints}, children)  # fmt: skip
        roots = [name for name in tree.links if name not in tree.parent_joint]
        if len(roots) != 1:
            raise TableError(f"a URDF has one root link, found {len(roots)}", file=source)
        return tree

    @property
    def root(self) -> str:
        return next(name for name in self.links if name not in self.parent_joint)

    def route(self, base: str, link: str) -> list[Any] | None:
        """The joints from ``base`` down to ``link``, or None if it is not below ``base``."""
        joints: list[Any] = []
        while link != base:
            if link not in self.parent_joint or len(joints) > len(self.links):  # root, cycle
                return None
            joints.append(self.parent_joint[link])
            link = self.parent_joint[link].parent
        return joints[::-1]

    def default_tip(self, base: str) -> str:
        """The one leaf below ``base`` with the most moving joints (``tool0`` among equals)."""
        routes = {n: self.route(base, n) for n in self.links if not self.children.get(n)}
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
            raise TableError(f"no moving joint below {base!r}", file=self.source)
        if len(candidates) != 1:
            raise TableError(
                f"cannot tell which link is the tip (candidates: {', '.join(candidates)});"
                " give tip='LINK'",
                file=self.source,
                arguments=("tip",),
            )
        return candidates[0]


def _moving_joints(
    found: list[Any], lines: dict[str, int], source: str
) -> tuple[list[UrdfJoint], Array]:
    """The moving joints of a route (yourdfpy's joints), each with the fixed placement
    since the previous one, and the tip in the last one's frame [m]."""
    joints: list[UrdfJoint] = []
    T_world = np.eye(4)  # the current link in the base frame at q = 0
    pending = np.eye(4)  # fixed placements since the last moving joint
    for j in found:
        origin = np.eye(4) if j.origin is None else np.asarray(j.origin, dtype=float)
        pending = pending @ origin
        T_world = T_world @ origin
        if j.type == "fixed":
            continue
        joints.append(_moving_joint(j, lines.get(j.name), source, T_world, pending))
        pending = np.eye(4)
    return joints, pending


def _moving_joint(j: Any, line: int | None, source: str, T_world: Array, fixed: Array) -> UrdfJoint:
    """One moving joint (yourdfpy's) whose frame is ``T_world`` in the base at q = 0."""
    if j.type not in ("revolute", "continuous", "prismatic"):
        raise TableError(
            f"joint {j.name!r} is {j.type}: a chain (and a DH table) holds revolute,"
            " continuous and prismatic joints only; start it below that joint with base='LINK'",
            file=source,
            line=line,
            arguments=("base",),
        )
    axis = np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), dtype=float)
    norm = float(np.linalg.norm(axis))
    if not math.isfinite(norm) or norm < 1e-12:
        raise TableError(f"joint {j.name!r} has a zero axis", file=source, line=line)
    axis = axis / norm
    limit = j.limit
    return UrdfJoint(
        name=j.name,
        type="prismatic" if j.type == "prismatic" else "revolute",
        point=T_world[:3, 3].copy(),
        direction=T_world[:3, :3] @ axis,
        fixed=fixed,
        axis=axis,
        lower=None if limit is None else limit.lower,
        upper=None if limit is None else limit.upper,
        effort=None if limit is None else limit.effort,
        velocity=None if limit is None else limit.velocity,
        continuous=j.type == "continuous",
        line=line,
        mimic=None if j.mimic is None else _mimic(j.mimic, j.name, source, line),
    )


MIMIC_LIMIT = 1000.0  # [1, rad or m] the largest multiplier and offset of a <mimic>


def _mimic(element: Any, joint: str, source: str, line: int | None) -> Mimic:  # untyped
    """yourdfpy's ``<mimic>`` (multiplier and offset default to 1 and 0); a value beyond
    :data:`MIMIC_LIMIT` in size (or not a number) is an error at the joint's line: a
    follower at 1e300 times its leader has an angle known to no digit (docs/calibration.md,
    "Calibrating a vendor URDF")."""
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


def _line_of_value(root: Any, message: str) -> int | None:
    """The line of the first attribute holding the value a parse error quotes, if any."""
    match = re.search(r"'([^']+)'", message)
    if match is None:
        return None
    for element in root.iter():
        quoted = match.group(1)  # one word of a vector, or a whole value with spaces in it
        if any(quoted in (value, *value.split()) for value in element.attrib.values()):
            return element.sourceline
    return None
