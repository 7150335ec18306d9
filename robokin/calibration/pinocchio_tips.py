"""Tip poses of a URDF's text by Pinocchio, for the read-back (:mod:`robokin.calibration.readback`):
Pinocchio's model, the chain's joints and its mimic joints, and the poses along the chain.

The read-back computes them in this process, or takes the answer of the child process that
``robokin calibrate`` starts ahead (:mod:`robokin.calibration.child`), which runs
:func:`answer` on the same values: the same numbers.  Importing Pinocchio holds the
interpreter's lock nearly all the time (loading its libraries, registering its classes), so
a thread (:func:`import_ahead`) overlaps it only with work that releases the lock.

This module imports nothing of robokin but itself, so that the child starts quickly.
"""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Sequence
from typing import Any

Request = tuple[str, str, str, list[str] | None, dict[str, tuple[str, float, float]], Any]
# (URDF text, base link, tip link, the chain's joint names (None: every moving joint in
# order, a table's URDF), its mimic joints (readback's _mimics), joint values (N, n))


def resolve_followers(
    direct: dict[str, tuple[str, float, float]], model: Any, ids: Sequence[int]
) -> dict[int, tuple[int, float, float]]:
    """The mimic joints among ``direct`` (:func:`mimics`) that follow a joint of the chain
    (Pinocchio's joint ids ``ids``, in ``q``'s column order): Pinocchio's joint id → (the
    leader's column in ``q``, multiplier, offset)."""
    column = {model.names[j]: k for k, j in enumerate(ids)}
    direct = {name: rule for name, rule in direct.items() if model.existJointName(name)}
    out = {}
    for name, (leader, factor, offset) in direct.items():
        seen = {name}
        while leader not in column and leader in direct and leader not in seen:
            seen.add(leader)  # a follower of a follower: it moves with the first leader
            up, up_factor, up_offset = direct[leader]
            leader, factor, offset = up, factor * up_factor, factor * up_offset + offset
        if leader in column:
            out[model.getJointId(name)] = (column[leader], factor, offset)
    return out


def joint_ids(model: Any, names: Sequence[str] | None) -> list[int]:
    """Pinocchio's ids of the chain's joints ``names`` (None: every joint in order)."""
    if names is None:
        return list(range(1, model.njoints))
    return [model.getJointId(name) for name in names]


def fits(model: Any, ids: Sequence[int], n: int) -> bool:
    """Whether ``ids`` are ``n`` joints of ``model`` (the fitted chain's)."""
    return len(ids) == n and all(j < model.njoints for j in ids)


def chain_tips(
    model: Any,
    base: str,
    tip: str,
    ids: Sequence[int],
    followers: dict[int, tuple[int, float, float]],
    q: Any,
) -> Any:
    """``T_base_tip`` ``(N, 4, 4)`` of Pinocchio's ``model`` at the joint values ``q``
    ``(N, n)`` of the joints ``ids`` (other joints at zero, ``followers`` moving with their
    leaders)."""
    import numpy as np
    import pinocchio as pin

    data = model.createData()
    # links: a joint may share a link's name
    base_id, tip_id = model.getFrameId(base, pin.BODY), model.getFrameId(tip, pin.BODY)
    out = np.empty((len(q), 4, 4))
    x = pin.neutral(model)
    at = [model.idx_qs[j] for j in ids]
    plain = not followers and all(model.nqs[j] == 1 for j in ids)  # one coordinate each
    for n, values in enumerate(q):
        if plain:
            x[at] = values
        else:
            moved = list(zip(ids, values, strict=True))
            moved += [(j, m * values[k] + c) for j, (k, m, c) in followers.items()]
            for j, value in moved:
                start = model.idx_qs[j]
                if model.nqs[j] == 2:  # a continuous joint: (cos, sin)
                    x[start : start + 2] = np.cos(value), np.sin(value)
                else:
                    x[start] = value
        pin.forwardKinematics(model, data, x)  # then the two frames only
        oMb = pin.updateFramePlacement(model, data, base_id)
        oMt = pin.updateFramePlacement(model, data, tip_id)
        out[n] = oMb.actInv(oMt).homogeneous
    return out


def answer(request: Request) -> Any:
    """The tip poses of one request (:data:`Request`), or None where the read-back would raise
    (it then says why, reading the file itself): the child process's answer."""
    import pinocchio as pin

    text, base, tip, names, direct, q = request
    try:
        model = pin.buildModelFromXML(text)
    except Exception:  # urdfdom's reason is the read-back's to give
        return None
    ids = joint_ids(model, names)
    if not fits(model, ids, q.shape[1]):
        return None
    return chain_tips(model, base, tip, ids, resolve_followers(direct, model, ids), q)


def import_ahead() -> None:
    """Starts importing Pinocchio, which reads every written URDF back, on a background
    thread: a command that will write one calls this before its long stage (the fit, once
    its input has been read: a bad file's error does not wait for the import), whose array
    work releases the GIL, so the import (most of it loading its libraries) runs beside it
    instead of after; the read-back's own import then finds it done, or waits for it
    (Python's import lock)."""
    if "pinocchio" not in sys.modules:
        threading.Thread(target=_import_pinocchio, name="robokin-pinocchio-import",
                         daemon=True).start()  # fmt: skip


def _import_pinocchio() -> None:
    # a failure is the read-back's to report: it imports Pinocchio again
    with contextlib.suppress(Exception):
        import pinocchio  # noqa: F401
