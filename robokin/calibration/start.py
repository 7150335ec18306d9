"""The start of a calibration: the instrument frame and markers from a closed-form
registration (:mod:`robokin.calibration.registration`) of the nominal arm onto the measured
points, and the check that the points can be in the units their file was read in.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.options import AUTO, CalibrationOptions
from robokin.calibration.parameters import FrameAxis
from robokin.calibration.registration import register
from robokin.calibration.residuals import FitData, Residuals, mse
from robokin.calibration.subset import is_large, subset_data
from robokin.errors import CalibrationError
from robokin.io.measurements import Measurements
from robokin.kinematics.batch import (
    FIT_WEIGHT,
    fk_batch,
    tool_positions,
)
from robokin.kinematics.serial import GRAM_WEIGHT, evaluate
from robokin.model.dh import Table
from robokin.model.spatial import Array
from robokin.urdf.arm import UrdfArm

_PASSES = 5  # passes over the samples of a least-squares fit by the DH kernels
_SPAN_LIMIT = 10.0  # points spanning more than this × the reach are in other units
_REGISTRATION_LIMIT = 0.1  # a registration this far off (× the reach) means bad units


def register_start(
    model: ParameterModel, data: FitData, units: str
) -> tuple[Array, Array | None] | None:
    """Registers the set-up into ``model.setup``.  Returns what the DH kernels' case
    computes here for :func:`identify`: :meth:`Residuals.factored` at the start, unit
    weights (the residuals give the positions the checks need), or on a large set the
    residuals there alone; else None."""
    fitted = {k.frame for k in model.kinds if isinstance(k, FrameAxis) and k.setup}
    fit_world = "world" in fitted
    fit_markers = any(f.startswith("marker") for f in fitted)
    table, tool = model.table, None
    factored: tuple[Array, Array | None] | None = None
    if isinstance(table, Table) and not (table.has_placement or fit_world or fit_markers):
        one_point = model.n_markers == 1 and not model.orientation
        if one_point and not is_large(len(data.q)):
            # the positions from the pass the identifiability stage needs
            factored = Residuals(model, data, 1.0, 1.0).factored(model.start())
            tool_p = factored[0][:, :3] + data.points[:, 0]
        else:  # the positions are all this needs
            tool_p = tool_positions(table, data.q)
            if one_point:  # the start's residuals
                factored = (tool_p - data.points[:, 0], None)
        points = data.points
    else:  # registered on the subset of a large set (robokin.calibration.subset)
        data = subset_data(data) if is_large(len(data.q)) else data
        tool = nominal_tool(model, data.q)
        tool_p, points = tool[:, :3, 3], data.points
    reach = _check_units(tool_p, points, units, fit_world)
    if tool is not None and (fit_world or fit_markers):
        _register(model, tool, data, reach, units)
        return None
    return factored


def fit_work(table: Table | UrdfArm, m: Measurements, options: CalibrationOptions) -> float:
    """The numpy time a least-squares fit of ``m`` is worth, as
    :func:`robokin.kinematics.backend.resolve_backend` counts it (:func:`work_per_sample`
    of each sample).  One large enough to pay for numba has it loaded before the fit starts
    (:func:`robokin.kinematics.backend.load_for`); a smaller one stays on numpy."""
    per = work_per_sample(table, m.n_markers, m.rotations is not None, options.params)
    return m.n_samples * per


def work_per_sample(
    table: Table | UrdfArm, n_markers: int, oriented: bool, params: Sequence[str] | None
) -> float:
    """What one sample of a fit is worth in numpy time (:func:`fit_work`): its passes over
    the samples, each weighted as the kernels that take it save (the DH kernels
    :data:`~robokin.kinematics.batch.FIT_WEIGHT`; the step chain, for a set-up, a URDF
    chain, several markers, orientations or ``auto``,
    :data:`~robokin.kinematics.serial.GRAM_WEIGHT`).  ``robokin calibrate`` asks it before
    reading a file, with the markers and orientations of its header, to start numba's load
    beside the read."""
    setup = ("world", "marker", "placement")
    general = (isinstance(table, UrdfArm) or n_markers > 1 or oriented
               or any(p == AUTO or p.split(".")[0].rstrip("0123456789") in setup
                      for p in params or ()))  # fmt: skip
    return _PASSES * table.n * (GRAM_WEIGHT if general else FIT_WEIGHT)


def _check_units(tool_p: Array, points: Array, units: str, fit_world: bool) -> float:
    """The arm's reach [m] over the nominal tool0 positions ``tool_p`` ``(N, 3)``; raises
    when the measured ``points`` ``(N, K, 3)`` cannot be in ``units`` (or, without ``world``
    fitted, in base_link's frame)."""
    reach = max(float(np.sqrt(np.einsum("ij,ij->i", tool_p, tool_p).max())), 1e-3)
    span = _span(points)
    if span > _SPAN_LIMIT * reach:
        raise CalibrationError(
            f"the measured points span {span:.4g} m, more than {_SPAN_LIMIT:g} × the arm's"
            f" reach ({reach:.3g} m): {_units_hint(units)}",
            arguments=("units",),
        )
    if not fit_world:
        rms = float(np.sqrt(mse(tool_p[:, None, :] - points)))
        if rms > _REGISTRATION_LIMIT * reach * 5:
            raise CalibrationError(
                f"the measured points are {rms:.4g} m (RMS, 3-D) from the nominal model's, more"
                f" than half the arm's reach ({reach:.3g} m): if they are in an instrument's"
                " frame, fit it (add world to params=…); else check units=… and angles=…",
                arguments=("params", "units", "angles"),
            )
    return reach


def _register(model: ParameterModel, tool: Array, data: FitData, reach: float, units: str) -> None:
    """``world`` and the markers ``model`` fits registered onto the nominal ``tool``
    ``(N, 4, 4)``; raises when the registration leaves the points too far off to be in
    ``units``."""
    fitted = {k.frame for k in model.kinds if isinstance(k, FrameAxis) and k.setup}
    fit_world = "world" in fitted
    result = register(
        tool,
        data.points,
        np.zeros((model.n_markers, 3)),
        fit_world=fit_world,
        fit_markers=any(f.startswith("marker") for f in fitted),
        rotations=data.rotations,
    )
    if fit_world and result.rms > _REGISTRATION_LIMIT * reach:
        raise CalibrationError(
            f"registered onto the model, the measured points are still {result.rms:.4g} m off"
            f" (RMS, 3-D), more than {_REGISTRATION_LIMIT:.0%} of the arm's reach"
            f" ({reach:.3g} m): {_units_hint(units, angles=True)}",
            arguments=("units", "angles"),
        )
    model.set_frame("world", result.world)
    for k, frame in enumerate(model.marker_frames):
        T = np.eye(4)
        T[:3, 3] = result.markers[k]
        if k == 0 and result.marker_rotation is not None:
            T[:3, :3] = result.marker_rotation
        model.set_frame(frame, T)


def _units_hint(units: str, angles: bool = False) -> str:
    """What to check when the points cannot be in ``units``: never the unit already given
    (docs/commands.md, "Measurement files")."""
    if units == "m":
        length = "check units=… (mm?)" if angles else "are they in millimetres? (units='mm')"
    else:  # the other unit is the one given: the file is in neither
        length = f"units='{units}' is given: check the units of the file"
    return f"{length} and angles=… (deg?)" if angles else length


def _span(points: Array) -> float:
    """The diagonal [m] of the points' bounding box.

    Reduced over rows of 768 values first (256 points): numpy reduces a long contiguous
    axis many times faster than the first axis of an (N, 3) array, and max and min are
    exact in any order."""
    flat = points.reshape(-1, 3)
    n = len(flat) - len(flat) % 256
    parts = [flat[n:]]
    if n:
        wide = flat[:n].reshape(-1, 768)
        parts += [wide.max(axis=0).reshape(-1, 3), wide.min(axis=0).reshape(-1, 3)]
    both = np.concatenate(parts)
    return float(np.linalg.norm(both.max(axis=0) - both.min(axis=0)))


def nominal_tool(model: ParameterModel, Q: Array) -> Array:
    """``(N, 4, 4)`` tool0 in base_link of ``model``'s nominal arm (nothing fitted, no
    set-up) at the poses ``Q``."""
    if isinstance(model.table, Table):  # the nominal table: the compiled DH kernels
        return fk_batch(model.table, Q)
    plain = ParameterModel(model.table, [], model.n_markers, False)  # its world: zero
    tool = evaluate(plain.chain, plain.values(None)[0], Q, tool=True).tool
    assert tool is not None
    return tool


def register_world(model: ParameterModel, data: FitData) -> None:
    """``world``'s start registered again onto the nominal arm with the markers as set."""
    tool = nominal_tool(model, data.q)
    markers = np.array([model.frame_at(None, f)[:3, 3] for f in model.marker_frames])
    found = register(tool, data.points, markers, fit_world=True, fit_markers=False)
    model.set_frame("world", found.world)
