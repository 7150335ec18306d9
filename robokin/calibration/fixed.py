"""The calibration of one named model, without the choice between models: the stages
prepare (:mod:`robokin.calibration.problem`), settle (:mod:`robokin.calibration.settle`) and
assemble (:mod:`robokin.calibration.assemble`) in turn."""

from __future__ import annotations

from robokin.calibration.assemble import assemble_result
from robokin.calibration.options import CalibrationOptions
from robokin.calibration.problem import prepare
from robokin.calibration.result import CalibrationResult
from robokin.calibration.settle import settle
from robokin.io.measurements import Measurements
from robokin.model.dh import Table
from robokin.urdf.arm import UrdfArm


def fit_model(
    table: Table | UrdfArm,
    measurements: Measurements,
    options: CalibrationOptions,
    validate: Measurements | None = None,
) -> CalibrationResult:
    """The calibration of the model ``options.params`` names (no selection): the stages
    :func:`~robokin.calibration.problem.prepare`, :func:`~robokin.calibration.settle.settle`
    and :func:`~robokin.calibration.assemble.assemble_result` in turn."""
    problem = prepare(table, measurements, options)
    problem, fitted, stats = settle(problem, options)
    return assemble_result(table, measurements, options, problem, fitted, stats, validate)
