"""Forward kinematics and frame placements on Pinocchio.

Pinocchio is the reference: the model is built from the table's generated URDF, so what
robokin computes is what any URDF tool computes.  Poses are 4×4 arrays in ``base_link``.
Every function takes a :class:`~robokin.model.dh.Table`, a built-in arm's name or a table file's
path.  The models are cached per table and shared; each thread gets its own
``pinocchio.Data``, so the functions may be called from several threads at once.
"""

from __future__ import annotations

import functools
import threading
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from robokin.errors import RobokinError
from robokin.model.dh import Table
from robokin.model.spatial import Array
from robokin.urdf.write import to_urdf

TableLike = Table | str | Path
_local = threading.local()  # this thread's pinocchio.Data of each cached model


@functools.lru_cache(maxsize=64)
def _shared_model(table: Table) -> pin.Model:
    # Tables are frozen and compare by content, so equal tables share one model; a table's
    # URDF is generated once, not per call.
    return pin.buildModelFromXML(to_urdf(table))


def _model_of(table: TableLike) -> tuple[pin.Model, pin.Data]:
    model = _shared_model(as_table(table))
    datas = _local.__dict__.setdefault("datas", {})
    data = datas.get(id(model))
    if data is None or data[0] is not model:
        data = datas[id(model)] = (model, model.createData())
    return model, data[1]


def as_table(table: TableLike) -> Table:
    """A table from a table, a built-in arm's name or a table file's path."""
    if isinstance(table, Table):
        return table
    from robokin.model.tables import load_table

    return load_table(table)


def build_model(table: TableLike) -> pin.Model:
    """A ``pinocchio.Model`` of the table whose frames follow the README's URDF contract.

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


def check_q(table: TableLike, q: ArrayLike) -> Array:
    """``q`` as a float array of the table's length; raises :class:`RobokinError`."""
    table = as_table(table)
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


def limit_violations(table: TableLike, q: ArrayLike) -> list[str]:
    """One sentence for each joint value outside its limits (they are still computed)."""
    table = as_table(table)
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


def frame_placements(table: TableLike, q: ArrayLike) -> dict[str, Array]:
    """Every link's pose in ``base_link`` at ``q``: ``{name: T_base_name}``.

    ``table``: a :class:`Table`, a built-in arm's name or a table file's path; ``q``: ``(n,)``
    joint values [rad for revolute, m for prismatic joints].  Returns 4×4 poses [m] by link
    name (``base_link``, ``link1`` …, ``frame1`` … ``frameN``, ``tool0``).  Raises
    :class:`RobokinError` when ``q`` has the wrong length or is not finite.
    """
    table = as_table(table)
    model, data = _model_of(table)
    pin.framesForwardKinematics(model, data, check_q(table, q))
    return {
        frame.name: data.oMf[i].homogeneous.copy()
        for i, frame in enumerate(model.frames)
        if frame.type == pin.FrameType.BODY
    }


def fk(table: TableLike, q: ArrayLike) -> Array:
    """``T_base_tool0``: the 4×4 pose of ``tool0`` in ``base_link`` at ``q`` [m, rad].

    ``table``: a table, a built-in arm's name (``"ur5"``) or a table file's path; ``q``:
    ``(n,)`` joint values [rad for revolute, m for prismatic joints].  Joint values outside
    the limits are computed all the same, with a ``UserWarning`` naming them.  Returns a new
    4×4 array.  Raises :class:`RobokinError` when ``q`` has the wrong length or is not finite
    (:class:`TableError` when the table cannot be loaded).
    """
    table = as_table(table)
    model, data = _model_of(table)
    for sentence in limit_violations(table, q):
        warnings.warn(sentence, stacklevel=2)
    pin.framesForwardKinematics(model, data, check_q(table, q))
    return data.oMf[model.getFrameId("tool0")].homogeneous.copy()


def dh_frames(table: TableLike, q: ArrayLike) -> list[tuple[str, Array]]:
    """``[(name, T_base_name)]`` for the DH frames of :func:`frame_names`, from Pinocchio."""
    table = as_table(table)
    placements = frame_placements(table, q)
    return [(name, placements[name]) for name in frame_names(table)]


def jacobian(table: TableLike, q: ArrayLike) -> Array:
    """The 6×n Jacobian of ``tool0``: rows (linear [m], angular [rad]) in ``base_link`` axes.

    ``table``: a :class:`Table`, a built-in arm's name or a table file's path; ``q``: ``(n,)``
    joint values [rad, m].  Returns the ``(6, n)`` array ``[v; ω] = J q̇`` at tool0's origin
    (Pinocchio's ``LOCAL_WORLD_ALIGNED``).  Raises :class:`RobokinError` when ``q`` has the
    wrong length or is not finite.
    """
    table = as_table(table)
    model, data = _model_of(table)
    q = check_q(table, q)
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    return pin.getFrameJacobian(
        model, data, model.getFrameId("tool0"), pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    ).copy()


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
