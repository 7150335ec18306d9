"""Honest advice on a calibration: the warnings a user needs before trusting its numbers.

Each function looks at a finished :class:`~robokin.calibration.result.CalibrationResult` (and the
measurements it came from) and returns sentences, one per warning, for the command line to
print (docs/calibration.md, "Warnings of a calibration"); none of them stops anything.

- :func:`poorly_determined`: model parameters whose 95 % half-width exceeds 10 tolerances,
  or whose estimate lies farther than 10 tolerances from nominal (the prior's tolerances,
  else :data:`~robokin.model.vocabulary.DEFAULT_TOLERANCE_LENGTH` / ``_ANGLE``);
- :func:`validation_worse`: a validation RMS that the calibration makes worse;
- :func:`outside_training_range`: validation poses beyond the training poses' joint range;
- :func:`another_frame`: points that a rigid motion would fit far better while ``world`` is
  not fitted;
- :func:`joints_outside_chain`: moving URDF joints left out of the chain by ``base``/``tip``;

and :func:`calibration_warnings` all of them at once.

:func:`quantity` tells whether a parameter name is a length or an angle, from the model.
"""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING

import numpy as np

from robokin.calibration.parameters import Placement
from robokin.calibration.readback import model_points
from robokin.calibration.registration import kabsch
from robokin.model.dh import Table
from robokin.model.dimensions import Quantity, kind_quantity, named_quantity
from robokin.model.units import format_length
from robokin.model.vocabulary import ANGLE_FIELDS, DEFAULT_TOLERANCE_ANGLE, DEFAULT_TOLERANCE_LENGTH
from robokin.urdf.arm import UrdfArm
from robokin.urdf.outside import moving_joints_outside

if TYPE_CHECKING:
    from robokin.calibration.result import CalibrationResult
    from robokin.io.measurements import Measurements
    from robokin.model.spatial import Array

SETUP = re.compile(r"(world|marker\d*)\.")  # the set-up's names: never written into the model
POORLY = 10.0  # tolerances: a half-width or a distance from nominal beyond this is flagged
_LENGTHS = ("a", "d", "x", "y", "z")


def calibration_warnings(
    result: CalibrationResult, m: Measurements, validate: Measurements | None = None
) -> list[str]:
    """Every warning of this module for ``result``, fitted to ``m`` (and validated on
    ``validate``), in the order of docs/calibration.md: joints outside the chain, poorly determined
    parameters, a validation made worse, validation poses outside the training range,
    points in another frame."""
    table = result.nominal_table
    found = joints_outside_chain(table, m) + poorly_determined(result)
    if validate is not None:
        worse = validation_worse(result)
        outside = outside_training_range(m, validate, table)
        found += [w for w in (worse, outside) if w is not None]
    frame = another_frame(result, m)
    return found if frame is None else [*found, frame]


def quantity(name: str, table: Table | UrdfArm | None = None) -> Quantity | None:
    """Whether the fitted ``name`` is a length [m] or an angle [rad] (None: neither known).

    By the field (``joint2.alpha``, ``world.x``); a joint's ``offset`` and a table's named
    parameter (``l2``) by ``table`` (:func:`robokin.model.dimensions.kind_quantity`; None
    without it)."""
    joint, dot, field = name.rpartition(".")
    if not dot:
        return named_quantity(name, table) if isinstance(table, Table) else None
    if field in ANGLE_FIELDS:
        return "angle"
    if field in _LENGTHS:
        return "length"
    if field == "offset" and isinstance(table, UrdfArm) and joint in table.moving_names:
        return kind_quantity(Placement(joint, "offset"), table)
    return None


def show(value: float, kind: Quantity | None) -> str:
    """A value [m or rad] in a unit that suits its size (mrad for angles)."""
    if kind == "angle":
        return f"{value:.3g} rad" if abs(value) >= 0.1 else f"{value * 1e3:.3g} mrad"
    if kind is None:
        return f"{value:.4g}"
    return format_length(value)


def poorly_determined(result: CalibrationResult) -> list[str]:
    """One sentence per model parameter (not ``world``/``marker``) whose 95 % half-width
    exceeds :data:`POORLY` tolerances or whose estimate is farther than that from nominal."""
    prior = result.prior or {}
    tolerance = {"length": prior.get("length", DEFAULT_TOLERANCE_LENGTH),
                 "angle": prior.get("angle", DEFAULT_TOLERANCE_ANGLE)}  # fmt: skip
    out = []
    for p in result.params:
        kind = quantity(p.name, result.nominal_table)
        if SETUP.match(p.name) or kind is None:
            continue
        half = (p.ci95[1] - p.ci95[0]) / 2
        moved = abs(p.estimate - p.nominal)
        tol = tolerance[kind]
        if half > POORLY * tol:
            out.append(f"poorly determined: {p.name} (± {show(half, kind)}, {half / tol:.3g}"
                       f" tolerances of {show(tol, kind)})")  # fmt: skip
        elif moved > POORLY * tol:
            out.append(f"poorly determined: {p.name} ({show(moved, kind)} from nominal,"
                       f" {moved / tol:.3g} tolerances of {show(tol, kind)})")  # fmt: skip
    return out


def validation_worse(result: CalibrationResult) -> str | None:
    """A sentence when the validation RMS after the calibration is above the one before."""
    if result.rmse_validate is None:
        return None
    before, after = result.rmse_validate
    if not after > before:
        return None
    return (
        f"the calibration makes the held-out poses worse ({show(before, 'length')} →"
        f" {show(after, 'length')} RMS 3-D on the validation file): keep the nominal model"
    )


def outside_training_range(
    train: Measurements, validate: Measurements, table: Table | UrdfArm
) -> str | None:
    """A sentence naming the joints (by their columns) whose validation values leave the
    range of the training poses, and by how much; None when every validation pose is
    inside."""
    lo, hi = train.q.min(axis=0), train.q.max(axis=0)
    excess = np.maximum(lo - validate.q, validate.q - hi).clip(min=0.0)
    # a revolute joint whose training values span a whole turn has been seen at every angle
    turned = np.array([j.type == "revolute" for j in table.joints]) & (hi - lo >= 2 * math.pi)
    excess[:, turned] = 0.0
    worst = excess.max(axis=0)
    joints = np.flatnonzero(worst > 1e-9)
    if not len(joints):
        return None
    rows = int(np.count_nonzero((excess > 1e-9).any(axis=1)))
    columns = validate.columns or tuple(f"q{k + 1}" for k in range(table.n))
    kinds: list[Quantity] = ["angle" if j.type == "revolute" else "length" for j in table.joints]
    parts = [f"{columns[k]} by up to {show(float(worst[k]), kinds[k])}" for k in joints]
    return (
        f"{rows} of {validate.n_samples} validation poses are outside the training poses'"
        f" joint range ({', '.join(parts)}): there the calibration is extrapolated"
    )


def another_frame(result: CalibrationResult, m: Measurements) -> str | None:
    """A sentence when ``world`` was not fitted and the points look like they are in another
    frame: a rigid motion of the calibrated model's points onto ``m``'s leaves less than half
    their RMS error, which is above 1 cm or above 10 × the noise that motion leaves."""
    from robokin.calibration.residuals import (
        mse,
    )  # here: reading a URDF's samples imports this module

    if any(p.name.startswith("world.") for p in result.params):
        return None
    if m.n_samples > _FRAME_SAMPLES:  # evenly spread samples tell a frame as well as all
        m = m.take(np.linspace(0, m.n_samples - 1, _FRAME_SAMPLES).astype(int))
    predicted = _predicted(result, m.q)
    before = math.sqrt(mse(predicted - m.points))
    flat_p, flat_x = predicted.reshape(-1, 3), m.x.reshape(-1, 3)
    T = kabsch(flat_p, flat_x)
    after = math.sqrt(mse(flat_p @ T[:3, :3].T + T[:3, 3] - flat_x))
    noise = after / math.sqrt(3.0)  # σ per axis that the rigid motion leaves
    if not (before > 2.0 * after and (before > 0.01 or before > 10.0 * noise)):
        return None
    return (
        f"the points look like they are in another frame ({show(before, 'length')} RMS 3-D"
        f" from the calibrated model's, {show(after, 'length')} once moved rigidly onto"
        " them): add world to --params"
    )


_FRAME_SAMPLES = 2000  # at most this many samples are predicted for another_frame


def _predicted(result: CalibrationResult, Q: Array) -> Array:
    """``(N, K, 3)`` the calibrated model's predicted points [m] in the instrument frame
    (:func:`robokin.calibration.readback.model_points`, which the written files are held to)."""
    world = result.frames["world"]
    markers = np.array([T[:3, 3] for name, T in result.frames.items() if name != "world"])
    return model_points(result.table, Q, world, markers)


# ------------------------------------------------------------- joints outside the chain


def joints_outside_chain(arm: Table | UrdfArm, m: Measurements | None = None) -> list[str]:
    """One sentence per moving joint of a URDF that the chain ``arm`` leaves out but that
    may move the measured point: those between the root and the chain's base, those past
    its tip (on the way to the leaf below it with the most), and any whose column ``m``
    has."""
    if not isinstance(arm, UrdfArm):
        return []
    columns = set(m.ignored) if m is not None else set()
    chain = f"the chain {arm.chain.base} → {arm.chain.tip}"
    out = []
    for name, where in moving_joints_outside(arm).items():
        if name in columns:
            out.append(f"{m.source if m is not None else ''}: column {name}: joint {name}"
                       f" moves but is outside {chain}; its values are not used (the fit"
                       " takes it as still)")  # fmt: skip
        elif where:
            out.append(f"joint {name} moves but is {where}, outside {chain}: the fit takes"
                       " it as still (if it moved while measuring, widen the chain with"
                       " --base/--tip)")  # fmt: skip
    return out
