"""DH tables as values, and the Denavit–Hartenberg transforms they define.

Standard DH (Siciliano / Spong): ``A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``, joint i
moving about / along ``z_{i-1}``.  Modified DH (Craig): ``A_i = Rx(alpha_{i-1}) Tx(a_{i-1})
Rz(theta_i) Tz(d_i)``, joint i moving about / along ``z_i``; a modified table's row i holds
``alpha_{i-1}`` and ``a_{i-1}`` in its ``alpha`` and ``a`` fields, as in Craig's tables.

For a revolute row ``theta_i = q_i + theta``; for a prismatic row ``d_i = q_i + d``; a
*flipped* row (``flip = true``, a joint that turns or slides the other way) takes ``−q_i``
instead of ``q_i``.  Either way ``A_i = P_i · M_i(q_i) · S_i`` with ``M_i`` the joint's own
motion along z and ``P_i``, ``S_i`` constant: standard DH has ``P_i = I``, modified DH has
``S_i = I``.  The URDF generator and the chain (:mod:`robokin.model.chain`) are built on that
split.

A row may carry a *placement correction* ``C_i = T(x, y, z) · R(roll, pitch, yaw)`` (what a
calibration with ``--params placement`` fits; docs/calibration.md, "Calibrating a vendor URDF"): it
is applied right before the joint's motion, ``A_i = P_i · C_i · M_i(q_i) · S_i``, so that a small
tilt between parallel axes stays a small number.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from robokin.errors import TableError
from robokin.model.expr import Expression
from robokin.model.spatial import Array, rot_x, rot_z, rpy_to_matrix, transform

Convention = Literal["standard", "modified"]
JointType = Literal["revolute", "prismatic"]
DH_FIELDS = ("a", "alpha", "d", "theta")
JOINT_TYPES = ("revolute", "prismatic")

DEFAULT_EFFORT = 100.0  # [N·m] or [N]
DEFAULT_VELOCITY = 2.0  # [rad/s] or [m/s]


@dataclass(frozen=True)
class DHRow:
    """One joint's DH entries evaluated to numbers [m, rad].

    ``type``: ``"revolute"`` or ``"prismatic"``; ``a``, ``d`` [m], ``alpha``, ``theta``
    [rad] (the joint's offset is in ``theta`` or ``d``); ``lower``, ``upper``: the limits
    [rad or m]; ``effort``, ``velocity``: the URDF limits; ``radius`` [m] of the visual
    (None: the default); ``placement``: the correction ``(x, y, z, roll, pitch, yaw)``
    [m, rad] before the joint's motion, or None; ``flip``: the joint's variable enters as
    ``−q``.
    """

    type: JointType
    a: float
    alpha: float
    d: float
    theta: float
    lower: float
    upper: float
    effort: float
    velocity: float
    radius: float | None
    placement: tuple[float, float, float, float, float, float] | None = None  # x y z r p y
    flip: bool = False

    @property
    def revolute(self) -> bool:
        return self.type == "revolute"

    @property
    def direction(self) -> float:
        """``-1.0`` for a flipped joint, else ``1.0``: the sign with which ``q`` enters."""
        return -1.0 if self.flip else 1.0

    def correction(self) -> Array:
        """``C_i``: the placement correction (identity without one)."""
        if self.placement is None:
            return np.eye(4)
        return transform(rpy_to_matrix(self.placement[3:]), self.placement[:3])


@dataclass(frozen=True)
class Joint:
    """One row of a DH table; every numeric field is an :class:`Expression`.

    ``type``: ``"revolute"`` or ``"prismatic"``; ``a``, ``alpha``, ``d``, ``theta`` as in
    the table file [m, rad]; ``limits`` ``(lower, upper)``; ``effort``, ``velocity``,
    ``radius``: optional (None: the defaults); ``placement``: an optional :class:`Offset`
    correction; ``name``: the joint's own name (a URDF's, as ``robokin dh`` keeps it), which
    may head its measurement column instead of ``qK`` (None: none); ``flip``: the joint
    turns (or slides) the other way, its variable entering as ``−q`` (the URDF axis is
    ``0 0 -1``).  :meth:`evaluate` gives the :class:`DHRow` at parameter values.
    """

    type: JointType
    a: Expression
    alpha: Expression
    d: Expression
    theta: Expression
    limits: tuple[Expression, Expression]
    effort: Expression | None = None
    velocity: Expression | None = None
    radius: Expression | None = None
    placement: Offset | None = None
    name: str | None = None
    flip: bool = False

    def evaluate(self, params: Mapping[str, float]) -> DHRow:
        def value(e: Expression | None, default: float) -> float:
            return default if e is None else e.evaluate(params)

        return DHRow(
            type=self.type,
            a=self.a.evaluate(params),
            alpha=self.alpha.evaluate(params),
            d=self.d.evaluate(params),
            theta=self.theta.evaluate(params),
            lower=self.limits[0].evaluate(params),
            upper=self.limits[1].evaluate(params),
            effort=value(self.effort, DEFAULT_EFFORT),
            velocity=value(self.velocity, DEFAULT_VELOCITY),
            radius=None if self.radius is None else self.radius.evaluate(params),
            placement=None if self.placement is None else self.placement.values(params),
            flip=self.flip,
        )


@dataclass(frozen=True)
class Offset:
    """A fixed transform given as ``xyz`` [m] and URDF ``rpy`` [rad] expressions."""

    xyz: tuple[Expression, Expression, Expression]
    rpy: tuple[Expression, Expression, Expression]

    @classmethod
    def identity(cls) -> Offset:
        zero = Expression.constant(0.0)
        return cls((zero, zero, zero), (zero, zero, zero))

    @classmethod
    def of(cls, xyz: Sequence[Expression], rpy: Sequence[Expression]) -> Offset:
        """An offset from two sequences of three expressions each."""
        x, y, z = xyz
        roll, pitch, yaw = rpy
        return cls((x, y, z), (roll, pitch, yaw))

    def values(
        self, params: Mapping[str, float]
    ) -> tuple[float, float, float, float, float, float]:
        """``(x, y, z, roll, pitch, yaw)`` [m, rad] at parameter values."""
        x, y, z = (e.evaluate(params) for e in self.xyz)
        roll, pitch, yaw = (e.evaluate(params) for e in self.rpy)
        return x, y, z, roll, pitch, yaw

    def matrix(self, params: Mapping[str, float]) -> Array:
        v = self.values(params)
        return transform(rpy_to_matrix(v[3:]), v[:3])


@dataclass(frozen=True)
class Table:
    """A serial arm's DH table with its named parameters and optional base / tool offsets.

    ``name``; ``convention``: ``"standard"`` or ``"modified"``; ``parameters``: the named
    values ``((name, value), …)`` [m or rad] the expressions use (``table.params`` as a
    dict); ``joints``: one :class:`Joint` per joint, base to tip; ``base``, ``tool``:
    optional :class:`Offset` transforms before joint 1 and after the last frame;
    ``source``: the file it was read from, or None.  Load one with :func:`robokin.load_table`.
    """

    name: str
    convention: Convention
    parameters: tuple[tuple[str, float], ...]
    joints: tuple[Joint, ...]
    base: Offset | None = None
    tool: Offset | None = None
    source: str | None = field(default=None, compare=False)

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.joints)

    @property
    def params(self) -> dict[str, float]:
        return dict(self.parameters)

    @property
    def own_names(self) -> tuple[str | None, ...]:
        """Each joint's own name (``name`` in the table file), None where it has none."""
        return tuple(joint.name for joint in self.joints)

    def rows(self, params: Mapping[str, float] | None = None) -> tuple[DHRow, ...]:
        values = self.params if params is None else {**self.params, **params}
        return tuple(joint.evaluate(values) for joint in self.joints)

    def base_matrix(self) -> Array:
        """``T_base_frame0``: DH frame 0 in ``base_link`` (identity without a base)."""
        return np.eye(4) if self.base is None else self.base.matrix(self.params)

    def tool_matrix(self) -> Array:
        """``T_frameN_tool0`` (identity without a tool)."""
        return np.eye(4) if self.tool is None else self.tool.matrix(self.params)

    def limits(self) -> tuple[Array, Array]:
        rows = self.rows()
        return np.array([r.lower for r in rows]), np.array([r.upper for r in rows])

    def with_parameters(self, values: Mapping[str, float]) -> Table:
        """The same table with some named parameters set to new values; raises
        :class:`TableError` for a name the table does not have."""
        unknown = sorted(set(values) - set(self.params))
        if unknown:
            raise TableError(
                f"{self.name} has no parameter {unknown[0]!r} (parameters:"
                f" {', '.join(self.params) or 'none'})",
                value=unknown[0],
            )
        merged = tuple((name, float(values.get(name, v))) for name, v in self.parameters)
        return replace(self, parameters=merged)

    @functools.cached_property  # asked by every batched call: kept with the (frozen) table
    def has_flip(self) -> bool:
        """Whether any joint is flipped (its variable enters as ``−q``)."""
        return any(joint.flip for joint in self.joints)

    def directions(self) -> Array:
        """``(n,)``: -1.0 for each flipped joint, 1.0 for the others."""
        return np.array([-1.0 if joint.flip else 1.0 for joint in self.joints])

    @property
    def has_placement(self) -> bool:
        """Whether any joint carries a placement correction."""
        return any(joint.placement is not None for joint in self.joints)

    def with_joint_placement(self, index: int, values: Sequence[float]) -> Table:
        """The same table with joint ``index`` (0-based) corrected by ``(x, y, z, roll,
        pitch, yaw)`` [m, rad]."""
        parts = [Expression.constant(float(v)) for v in values]
        joints = list(self.joints)
        joints[index] = replace(joints[index], placement=Offset.of(parts[:3], parts[3:]))
        return replace(self, joints=tuple(joints))

    def with_joint_field(self, index: int, name: str, value: float) -> Table:
        """The same table with joint ``index`` (0-based) field ``name`` set to a number."""
        joints = list(self.joints)
        changed: dict[str, Any] = {name: Expression.constant(value)}  # a field named at run time
        joints[index] = replace(joints[index], **changed)
        return replace(self, joints=tuple(joints))

    def with_offset_xyz(self, which: str, axis: int, value: float) -> Table:
        """The same table with ``base`` or ``tool`` translation component ``axis`` set."""
        offset = getattr(self, which) or Offset.identity()
        xyz = list(offset.xyz)
        xyz[axis] = Expression.constant(value)
        changed: dict[str, Any] = {which: Offset.of(xyz, offset.rpy)}  # base or tool, by name
        return replace(self, **changed)


def motion(row: DHRow, q: float) -> Array:
    """``M_i(q)``: the joint's own motion, about or along its z axis (``q`` as the row
    takes it: a flipped row's caller passes ``−q``)."""
    return transform(rot_z(q)) if row.revolute else transform(translation=(0.0, 0.0, q))


def split(row: DHRow, convention: Convention) -> tuple[Array, Array]:
    """``(P_i, S_i)`` with ``A_i(q) = P_i · M_i(q) · S_i`` (``P_i`` ends with ``C_i``)."""
    fixed = transform(rot_z(row.theta), (0.0, 0.0, row.d))
    if convention == "standard":
        return row.correction(), fixed @ transform(rot_x(row.alpha), (row.a, 0.0, 0.0))
    return transform(rot_x(row.alpha), (row.a, 0.0, 0.0)) @ row.correction() @ fixed, np.eye(4)


def dh_matrix(row: DHRow, q: float, convention: Convention) -> Array:
    """``A_i`` written out directly from the convention's formula (no split), at the joint's
    variable ``q`` (negated for a flipped row)."""
    q = row.direction * q
    theta = row.theta + (q if row.revolute else 0.0)
    d = row.d + (0.0 if row.revolute else q)
    Rz_Tz = transform(rot_z(theta), (0.0, 0.0, d))  # Rz(theta) Tz(d): they commute
    Tx_Rx = transform(rot_x(row.alpha), (row.a, 0.0, 0.0))  # Tx(a) Rx(alpha): they commute
    C = row.correction()
    if convention == "standard":
        return C @ Rz_Tz @ Tx_Rx
    return Tx_Rx @ C @ Rz_Tz


def default_radius(rows: Sequence[DHRow]) -> float:
    """Visual radius [m] for rows that give none: 5 % of the mean nonzero segment length."""
    lengths = [abs(v) for r in rows for v in (r.a, r.d) if abs(v) > 1e-9]
    mean = sum(lengths) / len(lengths) if lengths else 0.4
    return max(0.02, 0.05 * mean)
