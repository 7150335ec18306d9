"""Forward kinematics and frame placements on Pinocchio.

Pinocchio is the reference: a table's model is built from its generated URDF, so what robokin
computes is what any URDF tool computes; a URDF chain's (or any
:class:`~robokin.model.chain.Chain`'s) is built from the chain's joints, placements and axes.
Poses are 4×4 arrays in the chain's base link (a table's ``base_link``).  :func:`fk`,
:func:`frame_placements` and :func:`jacobian` take any model: a table, a URDF chain
(:func:`robokin.load`), a chain, a built-in arm's name or a model file's path.  The models
are cached per model and shared; each thread gets its own ``pinocchio.Data``, so the
functions may be called from several threads at once.
"""

from __future__ import annotations

import functools
import threading
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from robokin.errors import RobokinError
from robokin.model.chain import Chain, chain_of
from robokin.model.dh import Table
from robokin.model.spatial import Array
from robokin.urdf.write import to_urdf

if TYPE_CHECKING:
    from typing import TypeAlias

    from robokin.urdf.arm import UrdfArm

    ModelLike: TypeAlias = Table | UrdfArm | Chain | str | Path  # what fk, jacobian … take

TableLike = Table | str | Path
_local = threading.local()  # this thread's pinocchio.Data of each cached model


@functools.lru_cache(maxsize=64)
def _shared_model(table: Table) -> pin.Model:
    # Tables are frozen and compare by content, so equal tables share one model; a table's
    # URDF is generated once, not per call.
    return pin.buildModelFromXML(to_urdf(table))


def chain_model(chain: Chain) -> pin.Model:
    """A new ``pinocchio.Model`` of a chain (yours to change): its moving joints by name,
    a frame for the base link and one for the tip."""
    return pin.Model(_chain_model(chain))


@functools.lru_cache(maxsize=64)
def _chain_model(chain: Chain) -> pin.Model:
    """Pinocchio's model of a chain (kept while cached; a chain hashes by identity): its
    moving joints by name, a frame for the base link and one for the tip."""
    model = pin.Model()
    model.addFrame(pin.Frame(chain.base, 0, pin.SE3.Identity(), pin.FrameType.BODY))
    joint = 0
    for k in range(chain.moving):
        axis = chain.signed_axes[k]
        motion = (pin.JointModelRevoluteUnaligned(axis) if chain.revolute[k]
                  else pin.JointModelPrismaticUnaligned(axis))  # fmt: skip
        joint = model.addJoint(joint, motion, pin.SE3(chain.placements[k]), chain.joint_names[k])
        model.addJointFrame(joint)
    model.addFrame(pin.Frame(chain.tip, joint, pin.SE3(chain.T_last_tip), pin.FrameType.BODY))
    return model


def _model_of(model: ModelLike) -> tuple[pin.Model, pin.Data]:
    """The shared Pinocchio model of a model, and this thread's data for it."""
    model = as_model(model)
    if isinstance(model, Table):
        return _with_data(_shared_model(model))
    return _with_data(_chain_model(chain_of(model)))


def _with_data(model: pin.Model) -> tuple[pin.Model, pin.Data]:
    datas = _local.__dict__.setdefault("datas", {})
    data = datas.get(id(model))
    if data is None or data[0] is not model:
        data = datas[id(model)] = (model, model.createData())
    return model, data[1]


def as_model(model: ModelLike) -> Table | UrdfArm | Chain:
    """A model from a model, a built-in arm's name, a table file's or a URDF's path
    (:func:`robokin.load`)."""
    if isinstance(model, str | Path):
        from robokin.api import load

        return load(model)
    return model


def _names(model: Table | UrdfArm | Chain) -> tuple[str, tuple[str, ...], str]:
    """A model's name, its variables' joint names, and its tip frame."""
    if isinstance(model, Table):
        return model.name, tuple(f"joint{i}" for i in range(1, model.n + 1)), "tool0"
    chain = chain_of(model)
    return chain.name, chain.variable_names, chain.tip


def _limits(model: Table | UrdfArm | Chain) -> tuple[Array, Array]:
    if isinstance(model, Table):
        return model.limits()
    chain = chain_of(model)
    return chain.lower, chain.upper


def _model_q(model: Table | UrdfArm | Chain, q: Array) -> Array:
    """The Pinocchio configuration at the variables ``q`` (mimic followers included)."""
    return q if isinstance(model, Table) else chain_of(model).joint_values(q)


def as_table(table: TableLike) -> Table:
    """A table from a table, a built-in arm's name or a table file's path."""
    if isinstance(table, Table):
        return table
    from robokin.model.tables import load_table

    return load_table(table)


def build_model(table: TableLike) -> pin.Model:
    """A ``pinocchio.Model`` of the table whose frames follow the URDF contract
    (docs/urdf-contract.md).

    ``table``: a :class:`Table`, a built-in arm's name (``"ur5"``) or a table file's path.
    Returns a new model (yours to change): joints ``joint1`` … ``jointN``, frames
    ``frame1`` … ``frameN`` and ``tool0``; make its data with ``model.createData()``.
    Raises :class:`TableError` for a table that cannot be loaded or has no finite URDF.
    """
    table = as_table(table)
    return pin.Model(_model_of(table)[0])


def frame_names(table: TableLike) -> list[str]:
    """The DH frames in order: ``[frame0,] frame1 … frameN, tool0``."""
    table = as_table(table)
    names = [f"frame{i}" for i in range(1, table.n + 1)] + ["tool0"]
    return (["frame0"] if table.base is not None else []) + names


def check_q(model: ModelLike, q: ArrayLike) -> Array:
    """``q`` as a float array of the model's length; raises :class:`RobokinError`."""
    model = as_model(model)
    name, joints, _ = _names(model)
    try:
        values = np.asarray(q, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise RobokinError(f"joint values must be numbers, got {q!r}") from None
    if values.size != len(joints):
        raise RobokinError(
            f"{name} has {len(joints)} joints: expected {len(joints)} joint values,"
            f" got {values.size}",
            value=values.size,
        )
    if not np.all(np.isfinite(values)):
        raise RobokinError("joint values must be finite", value=values)
    return values


def limit_violations(model: ModelLike, q: ArrayLike) -> list[str]:
    """One sentence for each joint value outside its limits (they are still computed)."""
    model = as_model(model)
    lower, upper = _limits(model)
    joints = _names(model)[1]
    out = []
    values = check_q(model, q)
    for i, (value, lo, hi, joint) in enumerate(zip(values, lower, upper, joints, strict=True), 1):
        if not lo <= value <= hi:
            # float(): numpy 2 would print np.float64(...) in the user's warning
            out.append(
                f"q{i} = {float(value)!r} is outside {joint}'s limits"
                f" [{float(lo)!r}, {float(hi)!r}]"
            )
    return out


def frame_placements(model: ModelLike, q: ArrayLike) -> dict[str, Array]:
    """Every link's pose in the base link at ``q``: ``{name: T_base_name}``.

    ``model``: a table, a URDF chain, a chain, a built-in arm's name or a model file's path;
    ``q``: ``(n,)`` joint values [rad for revolute, m for prismatic joints].  Returns 4×4
    poses [m] by name: a table's links (``base_link``, ``link1`` …, ``frame1`` …
    ``frameN``, ``tool0``); a chain's base link, every moving joint's frame (by the joint's
    name) and its tip.  Raises :class:`RobokinError` when ``q`` has the wrong length or is
    not finite.
    """
    model = as_model(model)
    pin_model, data = _model_of(model)
    pin.framesForwardKinematics(pin_model, data, _model_q(model, check_q(model, q)))
    kinds = [pin.FrameType.BODY] + [pin.FrameType.JOINT] * (not isinstance(model, Table))
    return {
        frame.name: data.oMf[i].homogeneous.copy()
        for i, frame in enumerate(pin_model.frames)
        if frame.type in kinds
    }


def fk(model: ModelLike, q: ArrayLike) -> Array:
    """``T_base_tip``: the 4×4 pose of the tip (a table's ``tool0``) in the base link at ``q``.

    ``model``: a table, a URDF chain, a chain, a built-in arm's name (``"ur5"``) or a model
    file's path; ``q``: ``(n,)`` joint values [rad for revolute, m for prismatic joints].
    Joint values outside the limits are computed all the same, with a ``UserWarning``
    naming them.  Returns a new 4×4 array [m].  Raises :class:`RobokinError` when ``q`` has
    the wrong length or is not finite (:class:`TableError` when the model cannot be loaded).
    """
    model = as_model(model)
    pin_model, data = _model_of(model)
    for sentence in limit_violations(model, q):
        warnings.warn(sentence, stacklevel=2)
    pin.framesForwardKinematics(pin_model, data, _model_q(model, check_q(model, q)))
    return data.oMf[pin_model.getFrameId(_names(model)[2])].homogeneous.copy()


def dh_frames(table: TableLike, q: ArrayLike) -> list[tuple[str, Array]]:
    """``[(name, T_base_name)]`` for the DH frames of :func:`frame_names`, from Pinocchio."""
    table = as_table(table)
    placements = frame_placements(table, q)
    return [(name, placements[name]) for name in frame_names(table)]


def jacobian(model: ModelLike, q: ArrayLike) -> Array:
    """The 6×n Jacobian of the tip: rows (linear [m], angular [rad]) in base-link axes.

    ``model``: a table, a URDF chain, a chain, a built-in arm's name or a model file's path;
    ``q``: ``(n,)`` joint values [rad, m].  Returns the ``(6, n)`` array ``[v; ω] = J q̇`` at
    the tip's origin (Pinocchio's ``LOCAL_WORLD_ALIGNED``; a mimic joint's column adds to
    its leader's).  Raises :class:`RobokinError` when ``q`` has the wrong length or is not
    finite.
    """
    model = as_model(model)
    pin_model, data = _model_of(model)
    pin.computeJointJacobians(pin_model, data, _model_q(model, check_q(model, q)))
    pin.updateFramePlacements(pin_model, data)
    J = pin.getFrameJacobian(pin_model, data, pin_model.getFrameId(_names(model)[2]),
                             pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).copy()  # fmt: skip
    follow = None if isinstance(model, Table) else chain_of(model).follow
    return J if follow is None else J @ follow


def fk_loop(table: TableLike, Q: Sequence[ArrayLike]) -> Array:
    """``(N, 4, 4)`` tool poses by calling Pinocchio once per configuration (the reference)."""
    table = as_table(table)
    model, data = _model_of(table)
    tool = model.getFrameId("tool0")
    out = np.empty((len(Q), 4, 4))
    for k, q in enumerate(Q):
        pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
        out[k] = data.oMf[tool].homogeneous
    return out
