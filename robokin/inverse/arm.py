"""The serial chain that inverse kinematics drives, from a DH table or a URDF.

Both come to the solver as a Pinocchio model of the chain alone and the name of its tip frame:
a table's model is :func:`robokin.kinematics.reference.build_model` with ``tool0``; a URDF is read
by
Pinocchio, every joint off the chain from ``base`` to ``tip`` (chosen as ``robokin dh``
chooses them, see :func:`robokin.urdf.read.read_chain`) is locked at zero, and continuous
joints become revolute joints limited to [-π, π] so that each joint has one value.  A mimic
joint of the chain is no variable: the model keeps it as a joint of its own, whose value
:meth:`Arm.model_q` sets to ``multiplier · q_leader + offset`` (Pinocchio's ``mimic=True``
refuses a follower of a follower, or one before its leader, which URDF allows), and the batched
chain adds its Jacobian column to its leader's, times the multiplier.

For speed the solver evaluates the chain itself, batched over targets with numpy: each joint's
fixed placement in its parent and its axis are read from the Pinocchio model (the axis from
the joint's motion subspace), so the batched poses and Jacobians are Pinocchio's; the tests
compare them with ``pinocchio.computeFrameJacobian`` at random configurations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from robokin.errors import RobokinError, TableError
from robokin.model.dh import Table
from robokin.model.spatial import Array, BoolArray
from robokin.urdf.check import pinocchio_model

if TYPE_CHECKING:
    from robokin.urdf.read import UrdfChain


@dataclass(frozen=True, eq=False)
class Arm:
    """A serial chain as the solver sees it.

    ``T_root_base`` is the chain's base link in the model's root frame (the identity for a
    table); ``placements[i]`` is joint i+1 in joint i (or the root) at zero, ``axes[i]`` its
    unit axis in its own frame; ``T_last_tip`` the tip in the last joint's frame [m].  These
    run over every moving joint; with mimic joints, ``follow`` ``(moving, n)`` and ``shift``
    give their values from the ``n`` variables (``follow @ q + shift``) and
    ``moving_revolute`` their kinds, while ``joint_names``, ``revolute`` and the limits are
    the variables'.
    """

    name: str
    model: pin.Model = field(repr=False)
    tip: str
    joint_names: tuple[str, ...]
    revolute: BoolArray = field(repr=False)
    lower: Array = field(repr=False)
    upper: Array = field(repr=False)
    T_root_base: Array = field(repr=False)
    placements: Array = field(repr=False)
    axes: Array = field(repr=False)
    T_last_tip: Array = field(repr=False)
    table: Table | None = field(default=None, repr=False)
    follow: Array | None = field(default=None, repr=False)
    shift: Array | None = field(default=None, repr=False)
    moving_revolute: BoolArray | None = field(default=None, repr=False)
    base: str = "base_link"  # the chain's first link

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def middle(self) -> Array:
        """The middle of the limits (0 for a joint without finite limits) [rad, m]."""
        lo, hi = self.lower, self.upper
        finite = np.isfinite(lo) & np.isfinite(hi)
        return np.where(finite, 0.5 * (np.where(finite, lo, 0.0) + np.where(finite, hi, 0.0)), 0.0)

    def model_q(self, q: Array) -> Array:
        """The model's configuration at the variables ``q``: with every follower's value."""
        q = np.asarray(q, dtype=float)
        return q if self.follow is None or self.shift is None else self.follow @ q + self.shift

    def tip_pose(self, q: Array) -> Array:
        """``T_root_tip`` at one configuration, from Pinocchio [m]."""
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, self.model_q(q))
        return data.oMf[self.model.getFrameId(self.tip, pin.BODY)].homogeneous.copy()


def _chain_of(
    name: str, model: pin.Model, tip: str, T_root_base: Array, table: Table | None = None
) -> Arm:
    """Read placements and axes off a model whose joints form one chain ending at ``tip``."""
    data = model.createData()
    q0 = pin.neutral(model)
    n = model.njoints - 1
    placements, axes, revolute = np.empty((n, 4, 4)), np.empty((n, 3)), np.empty(n, dtype=bool)
    for j in range(1, model.njoints):
        joint = model.joints[j]
        if joint.nq != 1 or joint.nv != 1 or model.parents[j] != j - 1:
            raise RobokinError(
                f"{name}: joint {model.names[j]!r} ({joint.shortname()}) is not a one-valued"
                " joint of a serial chain; ik drives revolute and prismatic chains"
            )
        J = np.reshape(pin.computeJointJacobian(model, data, q0, j), (6, -1))  # (6,) if nv = 1
        S = J[:, joint.idx_v]  # in the joint frame
        linear, angular = S[:3], S[3:]
        if np.linalg.norm(linear) < 1e-12 and abs(np.linalg.norm(angular) - 1.0) < 1e-12:
            axes[j - 1], revolute[j - 1] = angular, True
        elif np.linalg.norm(angular) < 1e-12 and abs(np.linalg.norm(linear) - 1.0) < 1e-12:
            axes[j - 1], revolute[j - 1] = linear, False
        else:
            raise RobokinError(
                f"{name}: joint {model.names[j]!r} is neither revolute nor prismatic"
            )
        placements[j - 1] = model.jointPlacements[j].homogeneous
    if not model.existFrame(tip, pin.BODY):
        raise RobokinError(f"{name}: no frame {tip!r}")
    frame = model.frames[model.getFrameId(tip, pin.BODY)]  # a link: a joint may share its name
    if frame.parentJoint != n:
        raise RobokinError(f"{name}: {tip!r} does not follow the chain's last joint")
    return Arm(
        name=name,
        model=model,
        tip=tip,
        joint_names=tuple(model.names[1:]),
        revolute=revolute,
        lower=np.array(model.lowerPositionLimit, dtype=float),
        upper=np.array(model.upperPositionLimit, dtype=float),
        T_root_base=np.asarray(T_root_base, dtype=float),
        placements=placements,
        axes=axes,
        T_last_tip=frame.placement.homogeneous.copy(),
        table=table,
    )


def arm_from_table(table: Table) -> Arm:
    """The chain of a DH table: Pinocchio's model of its URDF, tip ``tool0``."""
    from robokin.kinematics.reference import build_model

    return _chain_of(table.name, build_model(table), "tool0", np.eye(4), table)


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
    from robokin.urdf.read import read_chain

    path = Path(path)
    chain = read_chain(path, base, tip)
    names = [j.name for j in chain.joints]
    continuous = [j.name for j in chain.joints if j.continuous]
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
    T_root_base = data.oMf[model.getFrameId(chain.base, pin.BODY)].homogeneous.copy()
    arm = replace(_chain_of(chain.name, model, chain.tip, T_root_base), base=chain.base)
    if list(arm.joint_names) != names:
        raise RobokinError(f"{path}: the chain's joints {names} came out as {arm.joint_names}")
    if any(j.mimic is not None for j in chain.joints):
        return _with_mimics(arm, chain)
    return arm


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


def _with_mimics(arm: Arm, chain: UrdfChain) -> Arm:
    """``arm`` driven by its independent joints: the variables' names, kinds and limits,
    and the map to every moving joint (the model's configuration)."""
    follow, shift = chain.mimic_map()
    variables = [k for k, j in enumerate(chain.joints) if j.mimic is None]
    return replace(
        arm, joint_names=tuple(arm.joint_names[k] for k in variables),
        revolute=arm.revolute[variables], lower=arm.lower[variables], upper=arm.upper[variables],
        follow=follow, shift=shift, moving_revolute=arm.revolute,
    )  # fmt: skip


def load_arm(
    model: Table | Arm | str | Path, base: str | None = None, tip: str | None = None
) -> Arm:
    """An :class:`Arm` from a table, a built-in arm name, a table file or a ``.urdf`` file."""
    if isinstance(model, Arm):
        return model
    if isinstance(model, Table):
        return arm_from_table(model)
    from robokin.api import is_urdf

    if is_urdf(model):
        return arm_from_urdf(model, base, tip)
    from robokin.model.tables import load_table

    return arm_from_table(load_table(model))


# ---------------------------------------------------------------------------- batched kinematics


def _rotations(axes: Array, angles: Array) -> Array:
    """``(N, 3, 3)`` rotations by ``angles`` [rad] about the unit ``axis`` (Rodrigues)."""
    K = np.array([[0.0, -axes[2], axes[1]], [axes[2], 0.0, -axes[0]], [-axes[1], axes[0], 0.0]])
    s, c = np.sin(angles)[:, None, None], np.cos(angles)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def chain_kinematics(
    arm: Arm, Q: Array, T_last_tip: Array | None = None, backend: str | None = None
) -> tuple[Array, Array]:
    """``T_root_tip`` ``(N, 4, 4)`` and the tip Jacobian ``(N, 6, n)`` (linear [m], angular;
    in root axes at the tip point, as Pinocchio's LOCAL_WORLD_ALIGNED) at ``Q`` ``(N, n)``.

    ``backend`` as :func:`robokin.kinematics.batch.resolve_backend` (numba from 4096 rows by
    default)."""
    from robokin.kinematics.batch import resolve_backend

    last = arm.T_last_tip if T_last_tip is None else T_last_tip
    if arm.follow is not None and arm.shift is not None and arm.moving_revolute is not None:
        # every moving joint's value, then each follower's column onto its leader's
        moving = replace(arm, revolute=arm.moving_revolute, follow=None, shift=None,
                         joint_names=tuple(f"{k}" for k in range(len(arm.placements))))  # fmt: skip
        T, J = chain_kinematics(moving, Q @ arm.follow.T + arm.shift, last, backend)
        return T, J @ arm.follow
    if resolve_backend(backend, len(Q)) == "numba":
        from robokin.inverse._numba import chain

        T, J = np.empty((len(Q), 4, 4)), np.empty((len(Q), 6, arm.n))
        chain(np.ascontiguousarray(Q, dtype=float), arm.placements, arm.axes, arm.revolute,
              np.ascontiguousarray(last), T, J)  # fmt: skip
        return T, J
    N, n = Q.shape
    T = np.broadcast_to(np.eye(4), (N, 4, 4)).copy()
    axes_world, origins = np.empty((N, n, 3)), np.empty((N, n, 3))
    for i in range(n):
        T = T @ arm.placements[i]
        axes_world[:, i] = T[:, :3, :3] @ arm.axes[i]
        origins[:, i] = T[:, :3, 3]
        if arm.revolute[i]:
            T[:, :3, :3] = T[:, :3, :3] @ _rotations(arm.axes[i], Q[:, i])
        else:
            T[:, :3, 3] += axes_world[:, i] * Q[:, i, None]
    T = T @ last
    J = np.zeros((N, 6, n))
    tip = T[:, None, :3, 3]
    rev = arm.revolute
    J[:, :3, rev] = np.cross(axes_world[:, rev], tip - origins[:, rev]).transpose(0, 2, 1)
    J[:, 3:, rev] = axes_world[:, rev].transpose(0, 2, 1)
    J[:, :3, ~rev] = axes_world[:, ~rev].transpose(0, 2, 1)
    return T, J
