"""The calibration's model: fitted values ↔ the step values of a :mod:`robokin.kinematics.serial`
chain.

:class:`ParameterModel` builds the chain of a DH table or a URDF chain (with the instrument
frame ``world`` before it and the markers after it) and maps fitted values ``v`` to the value
of every elementary step, with the derivative of those values with respect to ``v`` (named
parameters enter through each expression's exact gradient); and back to a table (or a
corrected URDF chain) and the set-up frames.  The names it fits are those of
:mod:`robokin.calibration.parameters`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from robokin.calibration.parameters import (
    AXES,
    DHEntry,
    FrameAxis,
    Kind,
    Named,
    Placement,
    marker_frame,
)
from robokin.errors import CalibrationError
from robokin.kinematics.serial import ROT, TRANS, Step, StepChain
from robokin.model.dh import DH_FIELDS, Offset, Table
from robokin.model.expr import Expression
from robokin.model.spatial import Array, axis_angle, matrix_to_rpy, rpy_to_matrix, transform
from robokin.urdf.arm import UrdfArm
from robokin.urdf.read import UrdfJoint, joint_motion


@dataclass(frozen=True)
class _Slot:
    """Where a step's value comes from: a table expression, or a frame component."""

    key: tuple[str, ...]  # ("dh", joint, field) or ("frame", frame, axis)
    expression: Expression | None  # the table's expression (None: a set-up value)


class ParameterModel:
    """Fitted values ``v`` ↔ the chain's step values; the table and set-up frames at ``v``."""

    def __init__(
        self,
        table: Table | UrdfArm,
        kinds: Sequence[Kind],
        n_markers: int = 1,
        orientation: bool = False,
    ) -> None:
        self.table = table
        self.kinds = list(kinds)
        self.names = [k.label for k in self.kinds]
        self.n_markers = n_markers
        self.orientation = orientation
        self.chain, self._slots = _build_chain(table, n_markers, orientation)
        self._index = {slot.key: s for s, slot in enumerate(self._slots)}
        self.setup = np.zeros(len(self._slots))  # set-up values (world, markers) not fitted
        _check_named_coverage(table, self.kinds)

    # -- slots --------------------------------------------------------------------------

    def slot_of(self, kind: DHEntry | FrameAxis | Placement) -> int:
        if isinstance(kind, DHEntry):
            return self._index[("dh", str(kind.joint), kind.field)]
        if isinstance(kind, Placement):
            return self._index[("place", kind.joint, kind.axis)]
        return self._index[("frame", kind.frame, kind.axis)]

    def set_frame(self, frame: str, T: Array) -> None:
        """Set a set-up frame (``world``, ``marker``…) from a 4×4 pose."""
        rpy = matrix_to_rpy(T[:3, :3])
        for axis, value in zip(AXES, [*T[:3, 3], *rpy], strict=True):
            key = ("frame", frame, axis)
            if key in self._index:
                self.setup[self._index[key]] = value

    def start(self) -> Array:
        """The fitted values at the nominal table and the current set-up."""
        values, _ = self.values(None)
        out = []
        for kind in self.kinds:
            out.append(self.table.params[kind.name] if isinstance(kind, Named)
                       else values[self.slot_of(kind)])  # fmt: skip
        return np.array(out, dtype=float)

    def values(self, v: Array | None) -> tuple[Array, dict[int, list[tuple[int, float]]]]:
        """Every step value at ``v`` (None: the start), and the nonzero derivatives
        ``{slot: [(column of v, d value / d v)]}``."""
        params = self.table.params
        if v is not None:
            params.update({k.name: float(x) for k, x in zip(self.kinds, v, strict=True)
                           if isinstance(k, Named)})  # fmt: skip
        column = {k.name: c for c, k in enumerate(self.kinds) if isinstance(k, Named)}
        direct = {}
        if v is not None:
            direct = {self.slot_of(k): c for c, k in enumerate(self.kinds)
                      if not isinstance(k, Named)}  # fmt: skip
        out = self.setup.copy()
        derivative: dict[int, list[tuple[int, float]]] = {}
        for s, slot in enumerate(self._slots):
            if v is not None and s in direct:  # direct is empty without v
                out[s] = float(v[direct[s]])
                derivative[s] = [(direct[s], 1.0)]
                continue
            if slot.expression is None:
                continue
            if column and slot.expression.names & column.keys():
                value, grad = slot.expression.evaluate_with_gradient(params)
                terms = [(column[p], g) for p, g in grad.items() if p in column and g != 0.0]
                if terms:
                    derivative[s] = terms
            else:
                value = slot.expression.evaluate(params)
            out[s] = value
        return out, derivative

    def jacobian_slots(self, v: Array) -> tuple[Array, list[int], Array]:
        """Step values, the slots that depend on ``v`` and ``D`` = d values[slots] / d v."""
        values, derivative = self.values(v)
        slots = sorted(derivative)
        D = np.zeros((len(slots), len(self.kinds)))
        for r, s in enumerate(slots):
            for c, g in derivative[s]:
                D[r, c] += g
        return values, slots, D

    def dh_form(self, slots: Sequence[int], D: Array) -> tuple[Array, Array, Array] | None:
        """The derivatives ``D`` of ``slots`` as
        :func:`robokin.kinematics.batch.positions_and_jacobian`
        takes them — ``(n, 4, P)`` over the DH entries, and ``(3, P)`` over the base's and the
        tool's translations — when the model is a plain DH table seen at tool0 (one marker at
        its origin, no orientations, no instrument frame, no placement corrections, nothing
        else fitted); else None."""
        table = self.table
        if not isinstance(table, Table) or table.has_placement or self.orientation:
            return None
        if self.n_markers != 1 or np.any(self.setup != 0.0):
            return None
        P = D.shape[1]
        dh, base, tool = np.zeros((table.n, 4, P)), np.zeros((3, P)), np.zeros((3, P))
        for row, s in enumerate(slots):
            key = self._slots[s].key
            if key[0] == "dh":
                dh[int(key[1]) - 1, DH_FIELDS.index(key[2])] += D[row]
            elif key[0] == "frame" and key[1] in ("base", "tool") and key[2] in ("x", "y", "z"):
                (base if key[1] == "base" else tool)["xyz".index(key[2])] += D[row]
            else:
                return None
        return dh, base, tool

    # -- results ------------------------------------------------------------------------

    def table_at(self, v: Array) -> Table | UrdfArm:
        """The arm with its fitted values (named parameters, DH entries, base, tool,
        placement corrections)."""
        if isinstance(self.table, UrdfArm):
            return self._urdf_at(v)
        t = self.table.with_parameters(
            {k.name: float(x) for k, x in zip(self.kinds, v, strict=True) if isinstance(k, Named)}
        )
        for kind, x in zip(self.kinds, v, strict=True):
            if isinstance(kind, DHEntry):
                t = t.with_joint_field(kind.joint - 1, kind.field, float(x))
            elif isinstance(kind, FrameAxis) and not kind.setup:
                t = _with_offset_component(t, kind.frame, kind.axis, float(x))
        values, _ = self.values(v)
        for joint in sorted({k.joint for k in self.kinds if isinstance(k, Placement)}):
            part = [float(values[self._index[("place", joint, a)]]) for a in AXES]
            t = t.with_joint_placement(int(joint[5:]) - 1, part)
        return t

    def frame_at(self, v: Array | None, frame: str) -> Array:
        """A set-up frame's 4×4 pose at ``v``."""
        values, _ = self.values(v)
        xyz = [values[self._index[("frame", frame, a)]] for a in AXES[:3]]
        rpy = [values[self._index[("frame", frame, a)]] if ("frame", frame, a) in self._index
               else 0.0 for a in AXES[3:]]  # fmt: skip
        return transform(rpy_to_matrix(rpy), xyz)

    @property
    def marker_frames(self) -> list[str]:
        return [marker_frame(k, self.n_markers) for k in range(self.n_markers)]

    def _urdf_at(self, v: Array) -> UrdfArm:
        """The URDF chain with each corrected joint's ``C`` at ``v``: its placement
        correction, then its offset, a motion of the joint itself (see
        :mod:`robokin.urdf.arm`), composed after the corrections it already had."""
        assert isinstance(self.table, UrdfArm)
        values, _ = self.values(v)
        fitted = {k.joint for k in self.kinds if isinstance(k, Placement)}
        corrections = dict(self.table.corrections)
        for joint in (j for j in self.table.moving if j.name in fitted):
            part = [values[self._index[("place", joint.name, a)]] for a in AXES]
            offset = values[self._index[("place", joint.name, "offset")]]
            C = transform(rpy_to_matrix(part[3:]), part[:3])
            C = C @ joint_motion(joint.type, joint.axis, offset)
            before = corrections.get(joint.name)
            corrections[joint.name] = C if before is None else before @ C
        return replace(self.table, corrections=corrections)


def _with_offset_component(table: Table, which: str, axis: str, value: float) -> Table:
    offset = getattr(table, which) or Offset.identity()
    xyz, rpy = list(offset.xyz), list(offset.rpy)
    k = AXES.index(axis)
    if k < 3:
        xyz[k] = Expression.constant(value)
    else:
        rpy[k - 3] = Expression.constant(value)
    changed: dict[str, Any] = {which: Offset.of(xyz, rpy)}  # base or tool, by name
    return replace(table, **changed)


def _frame_steps(frame: str, expressions: Offset | None, slots: list[_Slot]) -> list[Step]:
    """``Tx Ty Tz Rz(yaw) Ry(pitch) Rx(roll)`` of a frame, its slots appended to ``slots``."""
    steps = []
    for axis in ("x", "y", "z", "yaw", "pitch", "roll"):
        k = AXES.index(axis)
        expression = None
        if expressions is not None:
            expression = expressions.xyz[k] if k < 3 else expressions.rpy[k - 3]
        elif frame in ("base", "tool"):
            expression = Expression.constant(0.0)
        slots.append(_Slot(("frame", frame, axis), expression))
        steps.append(Step(TRANS if k < 3 else ROT, k % 3, slot=len(slots) - 1))
    return steps


def _placement_steps(joint: str, slots: list[_Slot], given: Offset | None = None) -> list[Step]:
    """The correction ``T(x, y, z) Rz(yaw) Ry(pitch) Rx(roll)`` of a joint's origin
    (``given``: a table's own correction of that joint)."""
    steps = []
    for axis in ("x", "y", "z", "yaw", "pitch", "roll"):
        k = AXES.index(axis)
        value = Expression.constant(0.0)
        if given is not None:
            value = given.xyz[k] if k < 3 else given.rpy[k - 3]
        slots.append(_Slot(("place", joint, axis), value))
        steps.append(Step(TRANS if k < 3 else ROT, k % 3, slot=len(slots) - 1))
    return steps


def _constant_steps(T: Array, key: str, slots: list[_Slot]) -> list[Step]:
    """A fixed transform as ``Tx Ty Tz Rz Ry Rx`` steps with constant values."""
    rpy = matrix_to_rpy(T[:3, :3])
    steps = []
    for k, value in enumerate((*T[:3, 3], rpy[2], rpy[1], rpy[0])):
        slots.append(_Slot(("const", key, str(k)), Expression.constant(float(value))))
        steps.append(Step(TRANS if k < 3 else ROT, k if k < 3 else 5 - k, slot=len(slots) - 1))
    return steps


def _urdf_joint_steps(
    i: int, joint: UrdfJoint, slots: list[_Slot], multiplier: float = 1.0, had: Array | None = None
) -> list[Step]:
    """A URDF joint: its fixed placement (``had``: times the correction the arm already has,
    ``origin · C`` as :func:`robokin.urdf.arm.urdf_chain` folds it), the correction fitted,
    the motion and its offset.

    The motion is ``multiplier`` times variable ``i``: a mimic joint's is its leader's,
    and its ``<mimic offset>`` one more constant step about (along) the same axis."""
    fixed = joint.fixed if had is None else joint.fixed @ had
    steps = _constant_steps(fixed, f"{joint.name}.origin", slots)
    steps += _placement_steps(joint.name, slots)
    kind = ROT if joint.type == "revolute" else TRANS
    offsets = []
    if joint.mimic is not None and joint.mimic.offset != 0.0:
        slots.append(_Slot(("const", joint.name, "mimic"), Expression.constant(joint.mimic.offset)))
        offsets.append(len(slots) - 1)
    slots.append(_Slot(("place", joint.name, "offset"), Expression.constant(0.0)))
    offsets.append(len(slots) - 1)
    along = [k for k in range(3) if abs(abs(joint.axis[k]) - 1.0) < 1e-15]
    if along:  # an axis along ±x, ±y or ±z: the motion about that axis
        k = along[0]
        sign = float(np.sign(joint.axis[k]))
        motion = Step(kind, k, joint=i, scale=sign * multiplier)
        return [*steps, motion, *(Step(kind, k, slot=s, scale=sign) for s in offsets)]
    # any other axis: turn z onto it, move about z, turn back
    z = np.array([0.0, 0.0, 1.0])
    w = np.cross(z, joint.axis)
    angle = math.atan2(float(np.linalg.norm(w)), float(joint.axis[2]))
    A = axis_angle(w / np.linalg.norm(w), angle)
    steps += _constant_steps(transform(A), f"{joint.name}.axis", slots)
    steps += [Step(kind, 2, joint=i, scale=multiplier), *(Step(kind, 2, slot=s) for s in offsets)]
    return steps + _constant_steps(transform(A.T), f"{joint.name}.back", slots)


def _urdf_steps(arm: UrdfArm, slots: list[_Slot]) -> list[Step]:
    """Every moving joint of the chain, a follower driven by its leader's variable, each
    with the correction the arm already has (an arm calibrated before, in memory)."""
    column = {name: k for k, name in enumerate(arm.joint_names)}
    steps = []
    for joint in arm.moving:
        had = arm.corrections.get(joint.name)
        if joint.mimic is None:
            steps += _urdf_joint_steps(column[joint.name], joint, slots, had=had)
        else:
            leader = column[joint.mimic.leader]
            steps += _urdf_joint_steps(leader, joint, slots, joint.mimic.multiplier, had)
    return steps


def _build_chain(
    table: Table | UrdfArm, n_markers: int, orientation: bool
) -> tuple[StepChain, list[_Slot]]:
    slots: list[_Slot] = []
    if isinstance(table, UrdfArm):
        steps = _frame_steps("world", None, slots) + _urdf_steps(table, slots)
        steps += _constant_steps(table.chain.T_last_tip, "tip", slots)
        return _with_markers(steps, slots, n_markers, orientation)
    steps = _frame_steps("world", None, slots) + _frame_steps("base", table.base, slots)

    def entry(i: int, field: str, kind: str, axis: int) -> Step:
        slots.append(_Slot(("dh", str(i + 1), field), getattr(table.joints[i], field)))
        return Step(kind, axis, slot=len(slots) - 1)

    for i, joint in enumerate(table.joints):
        motion = Step(ROT if joint.type == "revolute" else TRANS, 2, joint=i,
                      scale=-1.0 if joint.flip else 1.0)  # fmt: skip
        if table.convention == "standard":  # C Rz(q + theta) Tz(d) Tx(a) Rx(alpha)
            steps += _placement_steps(f"joint{i + 1}", slots, joint.placement)
            steps += [motion, entry(i, "theta", ROT, 2), entry(i, "d", TRANS, 2),
                      entry(i, "a", TRANS, 0), entry(i, "alpha", ROT, 0)]  # fmt: skip
        else:  # Rx(alpha) Tx(a) C Rz(q + theta) Tz(d)
            steps += [entry(i, "alpha", ROT, 0), entry(i, "a", TRANS, 0)]
            steps += _placement_steps(f"joint{i + 1}", slots, joint.placement)
            steps += [motion, entry(i, "theta", ROT, 2), entry(i, "d", TRANS, 2)]
    steps += _frame_steps("tool", table.tool, slots)
    return _with_markers(steps, slots, n_markers, orientation)


def _with_markers(
    steps: list[Step], slots: list[_Slot], n_markers: int, orientation: bool
) -> tuple[StepChain, list[_Slot]]:
    markers = []
    marker_rotation = None
    for k in range(n_markers):
        frame = marker_frame(k, n_markers)
        base = len(slots)
        slots += [_Slot(("frame", frame, a), None) for a in AXES[:3]]
        markers.append((base, base + 1, base + 2))
        if orientation and k == 0:
            base = len(slots)
            slots += [_Slot(("frame", frame, a), None) for a in ("yaw", "pitch", "roll")]
            marker_rotation = (base, base + 1, base + 2)
    return StepChain(tuple(steps), tuple(markers), marker_rotation), slots


def _check_named_coverage(table: Table | UrdfArm, kinds: Sequence[Kind]) -> None:
    """A named parameter used only in entries that are fitted on their own would silently
    drop out of the model: refuse that."""
    if isinstance(table, UrdfArm):
        return
    fitted = set(kinds)
    for kind in kinds:
        if not isinstance(kind, Named):
            continue
        places: list[Kind] = [
            DHEntry(i + 1, f)
            for i, joint in enumerate(table.joints)
            for f in DH_FIELDS
            if kind.name in getattr(joint, f).names
        ]
        for which in ("base", "tool"):
            offset = getattr(table, which)
            if offset is not None:
                places += [FrameAxis(which, a) for a, e in zip(AXES, (*offset.xyz, *offset.rpy),
                           strict=True) if kind.name in e.names]  # fmt: skip
        if places and all(p in fitted for p in places):
            labels = [p.label for p in places]
            where = labels[0] if len(labels) == 1 else ", ".join(labels[:-1]) + " and " + labels[-1]
            which = "which is fitted on its own" if len(places) == 1 else "fitted on their own"
            raise CalibrationError(
                f"{kind.name} appears only in {where}, {which}: fit {kind.name} or {where},"
                " not both",
                value=kind.name,
            )
