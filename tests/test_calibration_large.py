"""Large calibrations take their evenly spread subset first (docs/calibration.md, "Large
files"): the solver converges there and then on every sample until its next step is below a
thousandth of the standard errors, and the start's decisions are the subset's.  The result
must be the whole set's optimum to that, with the whole set's statistics.

The subset's size and the threshold are lowered here so that a few thousand samples make a
"large" calibration; the same calibration with the threshold out of reach is the reference.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import robokin
import robokin.kinematics.batch as batch
from robokin.calibration import subset
from robokin.calibration.result import CalibrationResult
from robokin.calibration.simulation import perturb, perturb_placement, simulate
from robokin.calibration.solve import STAT_TOL
from robokin.model.spatial import rpy_to_matrix, transform
from robokin.urdf.arm import load_urdf_arm

ROBOTS = "cmeel.prefix/share/example-robot-data/robots"
UR5_URDF = Path(str(metadata.distribution("example-robot-data").locate_file(ROBOTS)))
UR5_URDF = UR5_URDF / "ur_description/urdf/ur5_robot.urdf"
WORLD = transform(rpy_to_matrix(np.radians([0.0, 0.0, 30.0])), [1.0, 0.2, 0.3])
MARKER = np.array([[0.03, -0.02, 0.08]])


def _both(
    monkeypatch: pytest.MonkeyPatch, arm: Any, m: robokin.Measurements, **kw: Any
) -> tuple[CalibrationResult, CalibrationResult]:
    """The calibration without a subset, and with one of 400 samples out of the whole."""
    monkeypatch.setattr(subset, "LARGE", 10**12)
    whole = robokin.calibrate(arm, m, **kw)
    monkeypatch.setattr(subset, "SUBSET", 400)
    monkeypatch.setattr(subset, "LARGE", 1600)
    assert subset.is_large(m.n_samples)
    return whole, robokin.calibrate(arm, m, **kw)


def _same(whole: CalibrationResult, large: CalibrationResult, registered: bool = True) -> None:
    """``registered``: the set-up's start is registered (on the subset, in ``large``)."""
    assert [p.name for p in large.params] == [p.name for p in whole.params]
    assert [d.name for d in large.dropped] == [d.name for d in whole.dropped]
    for a, b in zip(whole.params, large.params, strict=True):
        # the same optimum, to the thousandth of a standard error the large fit stops at
        assert abs(a.estimate - b.estimate) <= STAT_TOL * a.std_error + 1e-12, a.name
        assert b.std_error == pytest.approx(a.std_error, rel=1e-6), a.name
    assert large.mse_after == pytest.approx(whole.mse_after, rel=1e-10)
    assert large.mse_before == pytest.approx(whole.mse_before, rel=1e-9)
    assert large.sigma_pos == pytest.approx(whole.sigma_pos, rel=1e-8)
    np.testing.assert_allclose(large.correlation, whole.correlation, atol=1e-6)
    # the history is of the whole set: its start first, the solution last
    if not registered:  # the same start: the nominal arm
        assert large.history[0] == pytest.approx(whole.history[0], rel=1e-12)
    assert large.history[0] >= large.mse_after
    assert large.history[-1] == large.mse_after
    assert large.n_fit == whole.n_fit == whole.n_samples - whole.n_holdout


def _ur5_table(n: int, setup: bool) -> tuple[robokin.Table, robokin.Measurements]:
    table = robokin.load_table("ur5")
    truth = perturb(table, 5e-4, 5e-4, seed=3)
    frames: Mapping[str, Any] = {"world": WORLD, "markers": MARKER} if setup else {}
    return table, simulate(truth, n, 5e-5, seed=4, **frames)


def test_a_large_dh_fit_is_the_whole_sets_optimum(monkeypatch: pytest.MonkeyPatch) -> None:
    table, m = _ur5_table(3000, setup=False)
    whole, large = _both(monkeypatch, table, m, params=["dh"])
    _same(whole, large, registered=False)
    assert whole.dropped  # the dh group has members the poses cannot identify


def test_a_large_fit_with_its_set_up_registers_on_the_subset(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    table, m = _ur5_table(3000, setup=True)
    whole, large = _both(monkeypatch, table, m, params=["dh", "world", "marker"])
    _same(whole, large)
    np.testing.assert_allclose(large.frames["world"], whole.frames["world"], atol=1e-9)


def test_a_large_urdf_placement_fit_with_a_held_out_share(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    nominal = load_urdf_arm(UR5_URDF)
    truth = perturb_placement(nominal, 1e-3, 1e-3, seed=5)
    m = simulate(truth, 3000, 5e-5, seed=6, world=WORLD, markers=MARKER)
    whole, large = _both(monkeypatch, nominal, m, params=["placement", "world", "marker"],
                         holdout=0.2)  # fmt: skip
    _same(whole, large)
    # off the fitted samples the error is first order in the estimates: to about 1e-3 SE
    assert large.rmse_holdout == pytest.approx(whole.rmse_holdout, rel=1e-5)


def test_a_large_fit_under_a_prior(monkeypatch: pytest.MonkeyPatch) -> None:
    table, m = _ur5_table(2500, setup=True)
    prior = {"length": 1e-3, "angle": 1e-3}
    whole, large = _both(monkeypatch, table, m, params=["dh", "world", "marker"], prior=prior)
    _same(whole, large)


def test_a_large_before_goes_on_where_its_one_step_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    """The "before" set-up of a large set takes one Gauss–Newton step on every sample from the
    subset's optimum; a step that does not lower rᵀr as predicted (here made 30 times too
    long) is not kept, and the solver goes on to the whole set's optimum."""
    from robokin.calibration import setup_fit

    exact = setup_fit.gauss_newton
    taken: list[float] = []

    def too_long(at: Any) -> tuple[np.ndarray, float]:
        step, predicted = exact(at)
        taken.append(predicted)
        return 30.0 * step, predicted

    table, m = _ur5_table(3000, setup=True)
    monkeypatch.setattr(setup_fit, "gauss_newton", too_long)
    monkeypatch.setattr(setup_fit, "_registered", lambda setup, res: None)  # (see below)
    whole, large = _both(monkeypatch, table, m, params=["dh", "world", "marker"])
    assert len(taken) == 1  # the large fit's "before" took it; the whole set's never does
    assert large.mse_before == pytest.approx(whole.mse_before, rel=1e-9)


@pytest.mark.parametrize("arm, params, markers", [
    ("ur5", ["dh", "world", "marker"], 1),
    ("urdf", ["placement", "world", "marker"], 2),
    ("ur5", ["dh", "marker"], 1),  # world held: the markers' step alone
    ("ur5", ["dh", "world"], 1),  # the markers held: one registration
])  # fmt: skip
def test_a_large_before_is_the_registration_on_every_samples_moments(
    monkeypatch: pytest.MonkeyPatch, arm: str, params: list[str], markers: int
) -> None:
    """Where the fit takes world whole and the markers whole (or one of them alone), a large
    set's "before" is the registration of the nominal tool0 frames onto the points on the
    moments of every sample (robokin.calibration.setup_fit._registered): the set-up's own
    least squares, as the whole set's fit to convergence finds it, with no pass of the
    set-up's Jacobian."""
    from robokin.calibration import setup_fit

    monkeypatch.setenv("ROBOKIN_BACKEND", "numba")
    found: list[object] = []
    registered = setup_fit._registered

    def spy(setup: Any, res: Any) -> Any:
        found.append(registered(setup, res))
        return found[-1]

    monkeypatch.setattr(setup_fit, "_registered", spy)
    table: Any = load_urdf_arm(UR5_URDF) if arm == "urdf" else robokin.load_table("ur5")
    truth = (perturb_placement(table, 1e-3, 1e-3, seed=5) if arm == "urdf"
             else perturb(table, 5e-4, 5e-4, seed=3))  # fmt: skip
    frames: dict[str, Any] = {}  # what the fit leaves out stays the nominal set-up
    if "world" in params:
        frames["world"] = WORLD
    if "marker" in params:
        frames["markers"] = np.array([[0.03, -0.02, 0.08], [-0.05, 0.04, 0.02]])[:markers]
    m = simulate(truth, 3000, 5e-5, seed=4, **frames)
    whole, large = _both(monkeypatch, table, m, params=params)
    assert found and all(f is not None for f in found)
    assert large.mse_before == pytest.approx(whole.mse_before, rel=1e-11)
    assert large.mse_before > 1.5 * large.mse_after  # a nominal arm that errs


def test_a_large_before_of_part_of_world_takes_its_gauss_newton_step(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """world's translation alone is not a registration: the "before" is the one step on
    every sample from the subset's optimum, as where the step kernels do not run (its rotation
    held as the start registered it: on the subset here, on every sample in the whole set's
    fit, so the two "before" figures differ a little)."""
    from robokin.calibration import setup_fit

    monkeypatch.setenv("ROBOKIN_BACKEND", "numba")
    found: list[object] = []
    registered = setup_fit._registered
    monkeypatch.setattr(setup_fit, "_registered",
                        lambda setup, res: found.append(registered(setup, res)))  # fmt: skip
    table = robokin.load_table("ur5")
    m = simulate(perturb(table, 5e-4, 5e-4, seed=3), 3000, 5e-5, seed=4,
                 world=transform(np.eye(3), [1.0, 0.2, 0.3]), markers=MARKER)  # fmt: skip
    whole, large = _both(monkeypatch, table, m,
                         params=["dh", "world.x", "world.y", "world.z", "marker"])  # fmt: skip
    assert found == [None]
    assert large.mse_before == pytest.approx(whole.mse_before, rel=1e-2)
    assert large.mse_before > 1.5 * large.mse_after


@pytest.mark.parametrize("loss, backend", [("huber", "numba"), ("soft_l1", "numba"),
                                           ("huber", "numpy")])  # fmt: skip
def test_a_large_robust_fit_reaches_scipys_optimum_without_its_jacobian(
    monkeypatch: pytest.MonkeyPatch, loss: str, backend: str
) -> None:
    """A robust loss on a large set: reweighted least squares on the normal equations
    (robokin.calibration.robust) instead of scipy's least_squares with the (m, p) Jacobian,
    at the same optimum, with the same scale, inliers and statistics.  Three in a hundred
    samples are outliers (5 mm off), which a robust loss is for.  The statistics over the
    inliers come from their Gram where the compiled step chain runs, else from the blocks'
    QR factors."""
    from robokin.calibration.residuals import Residuals

    if backend == "numba" and not batch.numba_available():
        pytest.skip("numba is not importable")  # (it is a dependency: a broken install)
    monkeypatch.setenv("ROBOKIN_BACKEND", backend)
    by_gram: list[bool] = []
    kept_factor = Residuals._kept_factor

    def spy(self: Residuals, v: np.ndarray, keep: np.ndarray) -> Any:
        out = kept_factor(self, v, keep)
        by_gram.append(out is not None)
        return out

    monkeypatch.setattr(Residuals, "_kept_factor", spy)
    table, m = _ur5_table(3000, setup=True)
    rng = np.random.default_rng(11)
    bad = rng.choice(m.n_samples, 90, replace=False)
    x = m.x.copy()
    x[bad] += rng.normal(0.0, 5e-3, size=(len(bad), m.x.shape[1]))
    m = replace(m, x=x)
    whole, large = _both(monkeypatch, table, m, params=["dh", "world", "marker"], loss=loss)
    assert [p.name for p in large.params] == [p.name for p in whole.params]
    for a, b in zip(whole.params, large.params, strict=True):
        # scipy stops at its tolerances, the reweighted fit at a thousandth of an SE
        assert abs(a.estimate - b.estimate) <= 2 * STAT_TOL * a.std_error + 1e-12, a.name
        assert b.std_error == pytest.approx(a.std_error, rel=1e-5), a.name
    # the scale is the residuals' MAD at the first robust solution: where the two solutions
    # differ by a thousandth of an SE, a median moves by about that over √N of σ
    assert large.f_scale == pytest.approx(whole.f_scale, rel=1e-5)
    assert large.outliers == whole.outliers and len(large.outliers) >= 80
    assert large.mse_after == pytest.approx(whole.mse_after, rel=1e-8)
    assert large.history[-1] == large.mse_after
    assert by_gram and all(by_gram) if backend == "numba" else not any(by_gram)


def test_the_subset_is_evenly_spread_over_every_sample() -> None:
    for n in (subset.LARGE, 10**6, 10**6 + 7):
        take = subset.spread(n)
        stride = take[1] - take[0]
        assert len(take) <= subset.SUBSET
        assert np.all(np.diff(take) == stride) and take[0] == 0
        assert take[-1] >= n - stride  # to the end of the file


@pytest.mark.slow
def test_a_file_past_the_threshold_fits_as_the_whole_set(monkeypatch: pytest.MonkeyPatch) -> None:
    """At the real sizes: 140 000 samples, a subset of 28 000."""
    table, m = _ur5_table(subset.LARGE + 8_928, setup=False)
    assert len(subset.spread(m.n_samples)) == 28_000
    monkeypatch.setattr(subset, "LARGE", 10**12)
    whole = robokin.calibrate(table, m, params=["dh"])
    monkeypatch.undo()
    large = robokin.calibrate(table, m, params=["dh"])
    _same(whole, large, registered=False)
