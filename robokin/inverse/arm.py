"""The serial chain that inverse kinematics drives, from a DH table or a URDF.

The solver evaluates the arm's :class:`~robokin.model.chain.Chain` (a table's, or the URDF
chain from ``base`` to ``tip``, chosen as ``robokin dh`` chooses it, see
:func:`robokin.urdf.read.read_chain`) with the batched chain kernels of
:mod:`robokin.kinematics.chain_kernels`, seen from the root of a Pinocchio model of the arm,
which checks the final errors: a table's model is
:func:`robokin.kinematics.reference.build_model`; a URDF is read by Pinocchio, every joint off
the chain locked at zero, and continuous joints become revolute joints limited to [-π, π] so
that each joint has one value.  A mimic joint of the chain is no variable: the model keeps it
as a joint of its own, whose value :meth:`Arm.model_q` sets to ``multiplier · q_leader +
offset`` (Pinocchio's ``mimic=True`` refuses a follower of a follower, or one before its
leader, which URDF allows).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from robokin.errors import RobokinError, TableError
from robokin.model.chain import Chain, chain_of
from robokin.model.dh import Table
from robokin.model.spatial import Array, BoolArray
from robokin.urdf.check import pinocchio_model

if TYPE_CHECKING:
    from robokin.urdf.arm import UrdfArm


@dataclass(frozen=True, eq=False)
class Arm:
    """A serial chain as the solver sees it.

    ``chain`` in the model's root frame (its first placement holds ``T_root_base``, the
    chain's base link in the root; the identity for a table); ``model``, the Pinocchio model
    whose frame ``tip`` is the chain's tip; ``table``: the table it came from, if any.
    """

    name: str
    model: pin.Model = field(repr=False)
    chain: Chain = field(repr=False)
    T_root_base: Array = field(repr=False)
    table: Table | None = field(default=None, repr=False)

    @property
    def tip(self) -> str:
        return self.chain.tip

    @property
    def base(self) -> str:
        return self.chain.base

    @property
    def n(self) -> int:
        return self.chain.n

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The variables' names."""
        return self.chain.variable_names

    @property
    def revolute(self) -> BoolArray:
        """Whether each variable is revolute."""
        return self.chain.variable_revolute

    @property
    def lower(self) -> Array:
        return self.chain.lower

    @property
    def upper(self) -> Array:
        return self.chain.upper

    @property
    def T_last_tip(self) -> Array:
        return self.chain.T_last_tip

    def middle(self) -> Array:
        """The middle of the limits (0 for a joint without finite limits) [rad, m]."""
        lo, hi = self.lower, self.upper
        finite = np.isfinite(lo) & np.isfinite(hi)
        return np.where(finite, 0.5 * (np.where(finite, lo, 0.0) + np.where(finite, hi, 0.0)), 0.0)

    def model_q(self, q: Array) -> Array:
        """The model's configuration at the variables ``q``: with every follower's value."""
        return self.chain.joint_values(q)

    def tip_pose(self, q: Array) -> Array:
        """``T_root_tip`` at one configuration, from Pinocchio [m]."""
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, self.model_q(q))
        return data.oMf[self.model.getFrameId(self.tip, pin.BODY)].homogeneous.copy()


def _check_model(name: str, model: pin.Model, chain: Chain) -> None:
    """The Pinocchio model is one chain of one-valued joints, the chain's, ending at its tip."""
    for j in range(1, model.njoints):
        joint = model.joints[j]
        if joint.nq != 1 or joint.nv != 1 or model.parents[j] != j - 1:
            raise RobokinError(
                f"{name}: joint {model.names[j]!r} ({joint.shortname()}) is not a one-valued"
                " joint of a serial chain; ik drives revolute and prismatic chains"
            )
    if tuple(model.names[1:]) != chain.joint_names:
        raise RobokinError(
            f"{name}: the chain's joints {list(chain.joint_names)} came out as"
            f" {list(model.names[1:])}"
        )
    if not model.existFrame(chain.tip, pin.BODY):
        raise RobokinError(f"{name}: no frame {chain.tip!r}")
    # a link: a joint may share its name
    if model.frames[model.getFrameId(chain.tip, pin.BODY)].parentJoint != model.njoints - 1:
        raise RobokinError(f"{name}: {chain.tip!r} does not follow the chain's last joint")


def arm_from_table(table: Table) -> Arm:
    """The chain of a DH table, with Pinocchio's model of its URDF (tip ``tool0``)."""
    from robokin.kinematics.reference import build_model

    model, chain = build_model(table), chain_of(table)
    _check_model(table.name, model, chain)
    return Arm(table.name, model, chain, np.eye(4), table)


def arm_from_chain(chain: Chain) -> Arm:
    """Any chain (a URDF arm's with its placement corrections), with Pinocchio's model of
    the chain itself (:func:`robokin.kinematics.reference.chain_model`)."""
    from robokin.kinematics.reference import chain_model

    model = chain_model(chain)
    _check_model(chain.name, model, chain)
    return Arm(chain.name, model, chain, np.eye(4))


def _revolute_xml(path: Path, continuous: list[str]) -> str:
    """The URDF's text with the named continuous joints made revolute on [-π, π]."""
    from lxml import etree

    from robokin.urdf.read import lenient_declaration  # the declarations libxml2 refuses

    root = etree.fromstring(lenient_declaration(path.read_bytes()))
    for joint in root.findall("joint"):
        if joint.get("name") in continuous:
            joint.set("type", "revolute")
            limit = joint.find("limit")
            if limit is None:
                limit = etree.SubElement(joint, "limit", effort="0", velocity="0")
            limit.set("lower", repr(-math.pi))
            limit.set("upper", repr(math.pi))
    return etree.tostring(root, encoding="unicode")


def arm_from_urdf(path: str | Path, base: str | None = None, tip: str | None = None) -> Arm:
    """The chain from ``base`` (default the root) to ``tip`` (default as ``robokin dh``)."""
    from robokin.urdf.arm import urdf_chain
    from robokin.urdf.read import read_chain

    path = Path(path)
    read = read_chain(path, base, tip)
    names = [j.name for j in read.joints]
    continuous = [j.name for j in read.joints if j.continuous]
    try:
        text = _revolute_xml(path, continuous) if continuous else path.read_text()
    except (OSError, ValueError) as exc:
        raise TableError(f"cannot read the URDF: {exc}", file=str(path)) from None
    full = pinocchio_model(text, str(path))
    locked = [j for j in range(1, full.njoints) if full.names[j] not in names]
    try:
        model = pin.buildReducedModel(full, locked, pin.neutral(full)) if locked else full
    except ValueError as exc:  # e.g. a link and a joint of one name, which it cannot tell apart
        raise TableError(f"Pinocchio cannot reduce the model to the chain: {exc}",
                         file=str(path)) from None  # fmt: skip
    data = model.createData()
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    T_root_base = data.oMf[model.getFrameId(read.base, pin.BODY)].homogeneous.copy()
    chain = urdf_chain(read)
    _check_model(str(path), model, chain)
    return Arm(read.name, model, chain.mounted(T_root_base), T_root_base)


def joint_frames(arm: Arm, q: Array) -> list[tuple[str, Array]]:
    """Every moving joint's frame (mimic followers included, in chain order), then the
    tip's, in the chain's base link at the variables ``q``, by Pinocchio [m]."""
    data = arm.model.createData()
    pin.framesForwardKinematics(arm.model, data, arm.model_q(q))
    base_T_root = np.linalg.inv(arm.T_root_base)
    frames = [(arm.model.names[j], base_T_root @ data.oMi[j].homogeneous)
              for j in range(1, arm.model.njoints)]  # fmt: skip
    tip = data.oMf[arm.model.getFrameId(arm.tip, pin.BODY)].homogeneous
    return [*frames, (arm.tip, base_T_root @ tip)]


def load_arm(
    model: Table | UrdfArm | Chain | Arm | str | Path,
    base: str | None = None,
    tip: str | None = None,
) -> Arm:
    """An :class:`Arm` from a table, a URDF arm (:func:`robokin.load`), a chain, a built-in
    arm name, a table file or a ``.urdf`` file."""
    if isinstance(model, Arm):
        return model
    if isinstance(model, Table):
        return arm_from_table(model)
    if not isinstance(model, str | Path):
        return arm_from_chain(chain_of(model))
    from robokin.api import is_urdf

    if is_urdf(model):
        return arm_from_urdf(model, base, tip)
    from robokin.model.tables import load_table

    return arm_from_table(load_table(model))
