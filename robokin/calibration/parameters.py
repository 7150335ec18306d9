"""What a calibration can fit: parameter names, their kinds and groups, and the model.

Names (docs/calibration.md, "Calibrating a real arm", lists them with examples):

- the arm — named parameters (``l2``), DH entries ``jointK.{a,alpha,d,theta}``, the table's
  ``base.*`` and ``tool.*`` (``x y z roll pitch yaw``); written into the calibrated table;
- the set-up — ``world.*`` (the pose of ``base_link`` in the instrument frame) and
  ``marker.*`` (with K markers ``marker1.* …``: the measured point in ``tool0``); reported
  in ``calibration.json`` ``frames``, never written into the model.

Groups expand to members: ``dh``, ``offsets``, ``world``, ``marker``, ``parameters``.

:mod:`robokin.calibration.chain_model` turns the fitted kinds into the calibration's kinematic
model.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

from robokin.errors import CalibrationError
from robokin.model.dh import DH_FIELDS, Table
from robokin.urdf.arm import UrdfArm

AXES = ("x", "y", "z", "roll", "pitch", "yaw")
GROUPS = ("dh", "offsets", "placement", "world", "marker", "parameters")
URDF_GROUPS = ("offsets", "placement", "world", "marker")
_ENTRY = re.compile(r"joint(\d+)\.(a|alpha|d|theta)\Z")
_PLACEMENT = re.compile(r"joint(\d+)\.(x|y|z|roll|pitch|yaw)\Z")
_FRAME = re.compile(r"(world|base|tool|marker\d*)\.(x|y|z|roll|pitch|yaw)\Z")


@dataclass(frozen=True)
class Named:
    """A named parameter of the table (``l2``)."""

    name: str

    @property
    def label(self) -> str:
        return self.name


@dataclass(frozen=True)
class DHEntry:
    """One DH entry of one joint (``joint2.a``; ``joint`` counts from 1)."""

    joint: int
    field: str

    @property
    def label(self) -> str:
        return f"joint{self.joint}.{self.field}"


@dataclass(frozen=True)
class FrameAxis:
    """One component of a frame: ``world``, ``base``, ``tool`` or ``marker{k}`` (k from 1)."""

    frame: str
    axis: str

    @property
    def label(self) -> str:
        return f"{self.frame}.{self.axis}"

    @property
    def setup(self) -> bool:
        """Part of the measuring set-up (world, marker), not of the arm."""
        return self.frame == "world" or self.frame.startswith("marker")


@dataclass(frozen=True)
class Placement:
    """One component of a moving joint's placement correction ``origin' = origin · C``
    (``elbow_joint.y``), or its zero offset about / along its axis (``axis == "offset"``)."""

    joint: str
    axis: str

    @property
    def label(self) -> str:
        return f"{self.joint}.{self.axis}"


Kind = Named | DHEntry | FrameAxis | Placement


def marker_frame(k: int, n_markers: int) -> str:
    return "marker" if n_markers == 1 else f"marker{k + 1}"


def _setup_names(n_markers: int, orientation: bool) -> list[str]:
    names = [f"world.{a}" for a in AXES]
    for k in range(n_markers):
        frame = marker_frame(k, n_markers)
        names += [f"{frame}.{a}" for a in (AXES if orientation else AXES[:3])]
    return names


def valid_names(table: Table | UrdfArm, n_markers: int = 1, orientation: bool = False) -> list[str]:
    """Every single name that can be fitted for ``table``."""
    if isinstance(table, UrdfArm):
        names = [f"{j}.{a}" for j in table.moving_names for a in (*AXES, "offset")]
        return names + _setup_names(n_markers, orientation)
    names = list(table.params)
    names += [f"joint{i}.{f}" for i in range(1, table.n + 1) for f in DH_FIELDS]
    names += [f"{w}.{a}" for w in ("base", "tool") for a in AXES]
    return names + _setup_names(n_markers, orientation)


def parse_name(
    name: str, table: Table | UrdfArm, n_markers: int = 1, orientation: bool = False
) -> Kind:
    """The kind of a single parameter name; raises :class:`CalibrationError`."""
    if isinstance(table, UrdfArm):
        joint, _, axis = name.rpartition(".")
        if joint in table.moving_names and axis in (*AXES, "offset"):
            return Placement(joint, axis)
        if joint in table.moving_names or not _FRAME.match(name) or joint in ("base", "tool"):
            raise CalibrationError(
                f"unknown parameter {name!r}: the chain's moving joints are"
                f" {', '.join(table.moving_names)} (names such as {table.joint_names[0]}.x …"
                f" .yaw, .offset; groups {', '.join(URDF_GROUPS)})",
                value=name,
            )
    if name in table.params:
        return Named(name)
    if (m := _PLACEMENT.match(name)) and isinstance(table, Table):
        number = int(m.group(1))
        if not 1 <= number <= table.n:
            raise CalibrationError(f"{name}: {table.name} has joints 1 to {table.n}", value=name)
        return Placement(f"joint{number}", m.group(2))
    if m := _ENTRY.match(name):
        number = int(m.group(1))
        if not 1 <= number <= table.n:
            raise CalibrationError(f"{name}: {table.name} has joints 1 to {table.n}", value=name)
        return DHEntry(number, m.group(2))
    if m := _FRAME.match(name):
        frame, axis = m.group(1), m.group(2)
        if frame.startswith("marker"):
            if frame != marker_frame(0, n_markers) and not (
                n_markers > 1 and frame[6:].isdigit() and 1 <= int(frame[6:]) <= n_markers
            ):
                which = "marker" if n_markers == 1 else f"marker1 … marker{n_markers}"
                raise CalibrationError(
                    f"{name}: the measurements have {n_markers} marker(s), named {which}",
                    value=name,
                )
            if axis in AXES[3:] and not orientation:
                raise CalibrationError(
                    f"{name}: the marker's orientation needs measured orientations"
                    " (roll, pitch, yaw columns)",
                    value=name,
                )
        return FrameAxis(frame, axis)
    shown = ", ".join(valid_names(table, n_markers, orientation)[:8])
    raise CalibrationError(
        f"unknown parameter {name!r} (choose from: {shown}, … or the groups {', '.join(GROUPS)})",
        value=name,
    )


def expand(
    names: Sequence[str], table: Table | UrdfArm, n_markers: int = 1, orientation: bool = False
) -> tuple[list[Kind], set[Kind]]:
    """Parameter kinds for ``names`` (groups expanded), and which of them came from a group.

    Groups keep the chain order; a name that is given both alone and through a group counts
    as given alone (a promise).  Raises :class:`CalibrationError` for unknown names and for a
    name listed twice.
    """
    kinds: list[Kind] = []
    grouped: set[Kind] = set()
    single: set[Kind] = set()
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise CalibrationError(f"{name} is listed twice", value=name)
        seen.add(name)
        if name in GROUPS and name not in table.params:
            if isinstance(table, UrdfArm) and name not in URDF_GROUPS:
                raise CalibrationError(
                    f"{name}: a URDF has no {'DH entries' if name == 'dh' else 'named parameters'};"
                    f" fit placement corrections (groups {', '.join(URDF_GROUPS)})",
                    value=name,
                )
            members = group_members(name, table, n_markers, orientation)
            for kind in members:
                if kind not in kinds:
                    kinds.append(kind)
                if kind not in single:
                    grouped.add(kind)
        else:
            kind = parse_name(name, table, n_markers, orientation)
            if kind in single:
                raise CalibrationError(f"{name} is listed twice", value=name)
            single.add(kind)
            grouped.discard(kind)
            if kind not in kinds:
                kinds.append(kind)
    return kinds, grouped


def fitted_kinds(
    table: Table | UrdfArm,
    names: Sequence[str] | None,
    fix: Sequence[str] = (),
    n_markers: int = 1,
    orientation: bool = False,
) -> tuple[list[Kind], set[Kind]]:
    """What to fit: the kinds of ``names`` (groups expanded; default: every named parameter,
    each a promise) less those of ``fix``, and which of them came from a group."""
    if names is None:
        if not table.params:
            example = (f"placement,world,marker; names such as {table.joint_names[0]}.y"
                       if isinstance(table, UrdfArm)
                       else f"groups {', '.join(GROUPS[:-1])}; names such as"
                       f" {', '.join(valid_names(table)[:3])}")  # fmt: skip
            raise CalibrationError(
                f"nothing to fit: {table.name} has no named parameters; choose with params=…"
                f" ({example})",
                arguments=("params",),
            )
        names = list(table.params)
    kinds, grouped = expand(names, table, n_markers, orientation)
    fixed: list[Kind] = []
    for name in fix:
        try:
            members, _ = expand([name], table, n_markers, orientation)
        except CalibrationError:
            members = []
        if not members or any(kind not in kinds for kind in members):
            raise CalibrationError(f"fix={name!r}: not among the fitted parameters", value=name,
                                   arguments=("fix",))  # fmt: skip
        fixed += members
    kinds = [k for k in kinds if k not in fixed]
    if not kinds:
        raise CalibrationError("nothing to fit: every parameter is fixed")
    return kinds, grouped


def group_members(
    group: str, table: Table | UrdfArm, n_markers: int, orientation: bool
) -> list[Kind]:
    """The members of a group, base to tip."""
    if isinstance(table, UrdfArm) and group in ("offsets", "placement"):
        axes: tuple[str, ...] = ("offset",) if group == "offsets" else AXES
        return [Placement(j, a) for j in table.moving_names for a in axes]
    if group == "placement":
        return [Placement(f"joint{i}", a) for i in range(1, table.n + 1) for a in AXES]
    if group == "dh":
        return [DHEntry(i, f) for i in range(1, table.n + 1) for f in DH_FIELDS]
    if group == "offsets" and isinstance(table, Table):  # a URDF arm's returned above
        return [DHEntry(i, "theta" if j.type == "revolute" else "d")
                for i, j in enumerate(table.joints, start=1)]  # fmt: skip
    if group == "world":
        return [FrameAxis("world", a) for a in AXES]
    if group == "marker":
        axes = AXES if orientation else AXES[:3]
        return [FrameAxis(marker_frame(k, n_markers), a) for k in range(n_markers) for a in axes]
    if group == "parameters":
        return [Named(n) for n in table.params]
    raise CalibrationError(f"unknown group {group!r}", value=group)


def chain_order(kinds: Sequence[Kind], table: Table | UrdfArm) -> list[Kind]:
    """``kinds`` sorted as the base-parameter selection takes them: world and markers
    first, then the arm from base to tip (a named parameter where it first acts)."""

    def rank(kind: Kind) -> tuple[int, int, int]:
        if isinstance(kind, FrameAxis):
            if kind.frame == "world":
                return (0, 0, AXES.index(kind.axis))
            if kind.setup:
                number = int(kind.frame[6:] or 1)
                return (1, number, AXES.index(kind.axis))
            if kind.frame == "base":
                return (2, 0, AXES.index(kind.axis))
            return (2, 4 * table.n + 2, AXES.index(kind.axis))  # tool
        if isinstance(kind, Placement):
            if isinstance(table, UrdfArm):
                index = table.moving_names.index(kind.joint)
            else:
                index = int(kind.joint[5:]) - 1
            axis = 6 if kind.axis == "offset" else AXES.index(kind.axis)
            return (2, 4 * index, axis)  # before the joint's own DH entries
        if isinstance(kind, DHEntry):
            return (2, 4 * kind.joint - 3 + DH_FIELDS.index(kind.field), 0)
        places = [
            4 * i + 1 + k
            for i, joint in enumerate(table.joints)
            for k, f in enumerate(DH_FIELDS)
            if kind.name in getattr(joint, f).names
        ]
        return (2, min(places, default=4 * table.n + 1), 0)

    return sorted(kinds, key=rank)
