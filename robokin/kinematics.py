"""Forward kinematics and frame placements on Pinocchio.

Pinocchio is the reference: the model is built from the table's generated URDF, so what
robokin computes is what any URDF tool computes.  Poses are 4×4 arrays in ``base_link``.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from robokin.dh import Table
from robokin.errors import RobokinError
from robokin.spatial import Array
from robokin.urdf import to_urdf


@functools.lru_cache(maxsize=64)
def _model_of(table: Table) -> tuple[pin.Model, pin.Data]:
    # Tables are frozen and compare by content, so equal tables share one model; a table's
    # URDF is generated once, not per call.
    model = pin.buildModelFromXML(to_urdf(table))
    return model, model.createData()


def build_model(table: Table) -> pin.Model:
    """A ``pinocchio.Model`` of the table whose frames follow the URDF contract of SPEC §4."""
    return pin.Model(_model_of(table)[0])


def frame_names(table: Table) -> list[str]:
    """The DH frames in order: ``[frame0,] frame1 … frameN, tool0``."""
    names = [f"frame{i}" for i in range(1, table.n + 1)] + ["tool0"]
    return (["frame0"] if table.base is not None else []) + names


def check_q(table: Table, q: ArrayLike) -> Array:
    """``q`` as a float array of the table's length; raises :class:`RobokinError`."""
    try:
        values = np.asarray(q, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise RobokinError(f"joint values must be numbers, got {q!r}") from None
    if values.size != table.n:
        raise RobokinError(
            f"{table.name} has {table.n} joints: expected {table.n} joint values,"
            f" got {values.size}",
            value=values.size,
        )
    if not np.all(np.isfinite(values)):
        raise RobokinError("joint values must be finite", value=values)
    return values


def limit_violations(table: Table, q: ArrayLike) -> list[str]:
    """One sentence for each joint value outside its limits (they are still computed)."""
    lower, upper = table.limits()
    out = []
    for i, (value, lo, hi) in enumerate(zip(check_q(table, q), lower, upper, strict=True), 1):
        if not lo <= value <= hi:
            # float(): numpy 2 would print np.float64(...) in the user's warning
            out.append(
                f"q{i} = {float(value)!r} is outside joint{i}'s limits"
                f" [{float(lo)!r}, {float(hi)!r}]"
            )
    return out


def frame_placements(table: Table, q: ArrayLike) -> dict[str, Array]:
    """Every link's pose in ``base_link`` at ``q``: ``{name: T_base_name}``."""
    model, data = _model_of(table)
    pin.framesForwardKinematics(model, data, check_q(table, q))
    return {
        frame.name: data.oMf[i].homogeneous.copy()
        for i, frame in enumerate(model.frames)
        if frame.type == pin.FrameType.BODY
    }


def fk(table: Table, q: ArrayLike) -> Array:
    """``T_base_tool0``: the 4×4 pose of ``tool0`` in ``base_link`` at ``q`` [m, rad]."""
    model, data = _model_of(table)
    pin.framesForwardKinematics(model, data, check_q(table, q))
    return data.oMf[model.getFrameId("tool0")].homogeneous.copy()


def dh_frames(table: Table, q: ArrayLike) -> list[tuple[str, Array]]:
    """``[(name, T_base_name)]`` for the DH frames of :func:`frame_names`, from Pinocchio."""
    placements = frame_placements(table, q)
    return [(name, placements[name]) for name in frame_names(table)]


def jacobian(table: Table, q: ArrayLike) -> Array:
    """The 6×n Jacobian of ``tool0``: rows (linear [m], angular [rad]) in ``base_link`` axes."""
    model, data = _model_of(table)
    q = check_q(table, q)
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    return pin.getFrameJacobian(
        model, data, model.getFrameId("tool0"), pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    ).copy()


def fk_loop(table: Table, Q: Sequence[ArrayLike]) -> Array:
    """``(N, 4, 4)`` tool poses by calling Pinocchio once per configuration (the reference)."""
    model, data = _model_of(table)
    tool = model.getFrameId("tool0")
    out = np.empty((len(Q), 4, 4))
    for k, q in enumerate(Q):
        pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
        out[k] = data.oMf[tool].homogeneous
    return out
