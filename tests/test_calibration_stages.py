"""The calibration's stages called one by one, its typed options, and the measurements'
own units (docs/python-api.md, "Python API")."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import robokin
from robokin.calibration.assemble import assemble_result
from robokin.calibration.options import AUTO, CalibrationOptions
from robokin.calibration.pipeline import calibrate, calibrate_with, fit_model
from robokin.calibration.problem import Problem, prepare
from robokin.calibration.settle import settle
from robokin.calibration.simulation import perturb, simulate
from robokin.calibration.solve import Fit
from robokin.calibration.statistics import Statistics
from robokin.errors import CalibrationError
from robokin.io.measurements import read_measurements, write_measurements
from robokin.model.spatial import rpy_to_matrix, transform

ARM = robokin.load_table("anthropomorphic")
UR5 = robokin.load_table("ur5")
WORLD = transform(rpy_to_matrix(np.radians([0.0, 10.0, -45.0])), (0.8, -0.6, 0.1))


def _lengths(seed: int = 4) -> robokin.Measurements:
    return simulate(ARM, 200, 0.002, {"l1": 1.98, "l2": 2.013, "l3": 1.991}, seed=seed)


def test_the_stages_called_one_by_one_give_what_calibrate_gives() -> None:
    m = _lengths()
    options = CalibrationOptions(("l1", "l2", "l3"), holdout=0.25, seed=3)
    problem = prepare(ARM, m, options)
    assert isinstance(problem, Problem)
    assert problem.model.names == ["l1", "l2", "l3"] and not problem.dropped
    # the split holds a quarter of the poses out, and every sample is on one side only
    assert len(problem.hold) == 50 and len(problem.fit) == 150
    assert not set(problem.fit.tolist()) & set(problem.hold.tolist())
    settled, fitted, stats = settle(problem, options)
    assert isinstance(fitted, Fit) and isinstance(stats, Statistics)
    assert stats.dof == 3 * 150 - 3 and np.all(stats.std_errors > 0)
    result = assemble_result(ARM, m, options, settled, fitted, stats, None)
    whole = calibrate(ARM, m, ["l1", "l2", "l3"], holdout=0.25, seed=3)
    assert result.to_dict() == whole.to_dict()
    estimates = {p.name: p.estimate for p in whole.params}
    assert estimates["l2"] == pytest.approx(2.013, abs=2e-3)


def test_options_as_one_value_or_as_keywords_are_the_same_calibration() -> None:
    m = simulate(perturb(UR5, 0.0005, 0.0005, 3), 60, 0.0001, seed=5, world=WORLD)
    keywords = calibrate(UR5, m, ["offsets", "world"], fix=["joint1.theta"], reduce=True,
                         sigma={"pos": 1e-4})  # fmt: skip
    options = CalibrationOptions.of(["offsets", "world"], fix=["joint1.theta"], reduce=True,
                                    sigma={"pos": 1e-4})  # fmt: skip
    assert options.sigma_pos == 1e-4 and options.sigma_rot is None and not options.auto
    for result in (calibrate(UR5, m, options=options), calibrate_with(UR5, m, options),
                   fit_model(UR5, m, options)):  # fmt: skip
        assert result.to_dict() == keywords.to_dict()
    assert "joint1.theta" not in [p.name for p in keywords.params]


def test_options_and_keywords_together_are_refused() -> None:
    with pytest.raises(CalibrationError, match="not both") as info:
        calibrate(ARM, _lengths(), ["l1"], options=CalibrationOptions(("l2",)))
    assert info.value.arguments == ("options",)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (CalibrationOptions(loss="cauchy"), "loss must be one of linear, huber, soft_l1"),
        (CalibrationOptions(f_scale=0.01), "f_scale needs a robust loss"),
        (CalibrationOptions(loss="huber", f_scale=-1.0), "f_scale must be positive"),
        (CalibrationOptions((AUTO, "l1")), "chooses the whole model: give it alone"),
        (CalibrationOptions(sigma_rot=0.0), "sigma rot must be positive"),
        (CalibrationOptions(holdout=0.2, seed=-1), "seed must be zero or positive"),
    ],
)
def test_options_that_do_not_go_together_are_refused_by_check(
    options: CalibrationOptions, message: str
) -> None:
    with pytest.raises(CalibrationError, match=message):
        options.check()
    with pytest.raises(CalibrationError, match=message):
        calibrate_with(ARM, _lengths(), options)


def test_no_named_parameters_and_no_params_means_auto() -> None:
    assert CalibrationOptions().params is None and not CalibrationOptions().auto
    assert CalibrationOptions.of("auto").auto and CalibrationOptions.of("l1").params == ("l1",)
    m = simulate(UR5, 40, 0.0005, seed=2, world=WORLD)
    assert calibrate_with(UR5, m, CalibrationOptions()).selection is not None


def test_measurements_carry_the_units_their_file_was_written_in(tmp_path: Path) -> None:
    m = _lengths()
    assert (m.units, m.angles) == ("m", "rad")  # made in SI units
    path = tmp_path / "mm.csv"
    write_measurements(m, path, ARM, units="mm", angles="deg")
    read = read_measurements(path, ARM, units="mm", angles="deg")
    assert (read.units, read.angles) == ("mm", "deg")
    np.testing.assert_allclose(read.x, m.x, rtol=1e-15)  # the values are in SI units
    part = read.take(np.arange(10))
    assert (part.units, part.angles) == ("mm", "deg")
    assert dataclasses.replace(read, x=read.x * 2).units == "mm"
    result = calibrate(ARM, read)
    assert result.to_dict()["units"] == {"positions": "mm", "angles": "deg"}
    assert calibrate(ARM, m).to_dict()["units"] == {"positions": "m", "angles": "rad"}


def test_calibrate_takes_no_units_of_its_own() -> None:
    with pytest.raises(TypeError):
        calibrate(ARM, _lengths(), units="mm")  # type: ignore[call-arg]


def test_the_units_hint_never_suggests_the_unit_the_file_was_read_in() -> None:
    # points 1000 × too far: read as metres, suggest millimetres; read as millimetres, say so
    m = _lengths()
    far = dataclasses.replace(m, x=m.x * 1000.0)
    with pytest.raises(CalibrationError, match=r"are they in millimetres\? \(units='mm'\)"):
        calibrate(ARM, far)
    with pytest.raises(CalibrationError, match="units='mm' is given: check the units") as info:
        calibrate(ARM, dataclasses.replace(far, units="mm"))
    assert "millimetres?" not in info.value.message
