"""Whether a fitted parameter is a length [m] or an angle [rad], from the model.

One rule for every part that needs it: the prior's tolerances (:mod:`robokin.calibration.prior`),
the physical scales of what the measurements resolve (:mod:`robokin.calibration.identifiability`)
and the labels and warnings of a calibration (:mod:`robokin.calibration.advice`;
docs/calibration.md, "Warnings of a calibration").  A joint's ``offset`` is an angle for a revolute
joint and a length for a prismatic one, a mimic follower's by its own type; a table's named
parameter is what the entries that use it hold (DH entries, base, tool and joint placements), None
when it is used as both or not at all.
"""

from __future__ import annotations

from typing import Literal

from robokin.calibration.parameters import DHEntry, FrameAxis, Kind, Placement
from robokin.model.dh import Table
from robokin.model.vocabulary import ANGLE_FIELDS
from robokin.urdf.arm import UrdfArm

Quantity = Literal["length", "angle"]


def kind_quantity(kind: Kind, table: Table | UrdfArm) -> Quantity | None:
    """Whether ``kind`` of ``table`` is a length or an angle (None: a named parameter used
    as both, or not at all)."""
    if isinstance(kind, FrameAxis) or (isinstance(kind, Placement) and kind.axis != "offset"):
        return "angle" if kind.axis in ANGLE_FIELDS else "length"
    if isinstance(kind, Placement):  # the zero offset about / along the joint's own axis
        if isinstance(table, UrdfArm):  # followers included: each has an offset
            joint_type = table.moving[table.moving_names.index(kind.joint)].type
        else:
            joint_type = table.joints[int(kind.joint.removeprefix("joint")) - 1].type
        return "angle" if joint_type == "revolute" else "length"
    if isinstance(kind, DHEntry):
        return "angle" if kind.field in ANGLE_FIELDS else "length"
    return named_quantity(kind.name, table) if isinstance(table, Table) else None


def named_quantity(name: str, table: Table) -> Quantity | None:
    """What the named parameter ``name`` of ``table`` is, from the expressions that use it."""
    offsets = [o for o in (table.base, table.tool, *(j.placement for j in table.joints)) if o]
    angles = [e for j in table.joints for e in (j.alpha, j.theta)]
    angles += [e for o in offsets for e in o.rpy]
    lengths = [e for j in table.joints for e in (j.a, j.d)] + [e for o in offsets for e in o.xyz]
    uses = {kind for kind, exprs in (("angle", angles), ("length", lengths))
            if any(name in e.names for e in exprs)}  # fmt: skip
    if len(uses) != 1:
        return None
    return "angle" if "angle" in uses else "length"
