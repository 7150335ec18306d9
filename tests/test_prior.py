"""The prior towards nominal: ``calibrate(..., prior=…)`` and ``--prior``
(robokin/calibration/prior.py).

A maximum-a-posteriori fit adds ``Σ ((p − p_nominal) / tolerance)²`` over the arm's
parameters.  Held to its limits (a loose prior is the plain fit, a tight one the nominal arm)
and to the normal equations of the MAP problem, computed here with numpy.
"""

from __future__ import annotations

import json
import math
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

import robokin
from robokin.calibration import residuals
from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.parameters import expand, parse_name
from robokin.calibration.pipeline import calibrate
from robokin.calibration.prior import Tolerances, prior_rows
from robokin.calibration.residuals import Residuals, fit_data
from robokin.calibration.simulation import perturb_placement, simulate
from robokin.cli import main
from robokin.errors import CalibrationError
from robokin.io.measurements import measurements_csv
from robokin.model.spatial import rpy_to_matrix, transform
from robokin.urdf.arm import load_urdf_arm

ROBOTS = "cmeel.prefix/share/example-robot-data/robots"
UR5_URDF = Path(str(metadata.distribution("example-robot-data").locate_file(ROBOTS)))
UR5_URDF = UR5_URDF / "ur_description/urdf/ur5_robot.urdf"
ARM = load_urdf_arm(UR5_URDF)
WORLD = transform(rpy_to_matrix([0.0, 0.0, 0.5]), [1.0, 0.2, 0.3])
MARKER = np.array([[0.03, -0.02, 0.08]])
FULL = ["placement", "world", "marker"]


def _measurements(n: int = 40, noise: float = 2e-4, seed: int = 1):
    truth = perturb_placement(ARM, 1e-3, 1e-3, seed=[seed, 3])
    return simulate(truth, n, noise, seed=seed, world=WORLD, markers=MARKER)


def _setup(name: str) -> bool:
    return name.startswith(("world.", "marker"))


def test_a_loose_prior_is_the_plain_fit() -> None:
    m = _measurements()
    plain = calibrate(ARM, m, FULL)
    loose = calibrate(ARM, m, FULL, prior={"length": 1e3, "angle": 1e3})
    assert [p.name for p in loose.params] == [p.name for p in plain.params]
    for a, b in zip(plain.params, loose.params, strict=True):
        assert abs(a.estimate - b.estimate) < 1e-9, (a, b)
        assert b.std_error == pytest.approx(a.std_error, rel=1e-3)
    assert loose.sigma_pos == pytest.approx(plain.sigma_pos, rel=1e-4)
    assert loose.prior == {"length": 1e3, "angle": 1e3}
    assert plain.prior is None and all(p.tolerance is None for p in plain.params)
    # every arm parameter carries its tolerance, the set-up none
    assert all((p.tolerance is None) == _setup(p.name) for p in loose.params)
    assert loose.to_dict()["params"]["shoulder_lift_joint.y"]["tolerance"] == 1e3


def test_a_tight_prior_holds_the_arm_at_nominal() -> None:
    m = _measurements()
    tight = calibrate(ARM, m, FULL, prior={"length": 1e-9, "angle": 1e-9})
    setup_only = calibrate(ARM, m, ["world", "marker"])
    assert any(not _setup(p.name) for p in tight.params)
    for p in tight.params:
        if not _setup(p.name):
            assert abs(p.estimate - p.nominal) < 1e-11, p
            assert p.std_error <= 1.0001e-9, p
    # the set-up is then what the nominal arm gives it
    fitted = {p.name: p.estimate for p in setup_only.params}
    for p in tight.params:
        if _setup(p.name):
            assert p.estimate == pytest.approx(fitted[p.name], abs=1e-7), p.name
    assert tight.mse_after == pytest.approx(setup_only.mse_after, rel=1e-5)


def test_standard_errors_are_those_of_the_map_normal_equations() -> None:
    m = _measurements(n=30, noise=1e-3, seed=4)
    tolerance = {"length": 5e-4, "angle": 2e-3}
    result = calibrate(ARM, m, FULL, prior=tolerance)
    plain = calibrate(ARM, m, FULL)
    kinds = [parse_name(p.name, ARM) for p in result.params]
    v = np.array([p.estimate for p in result.params])
    J = Residuals(ParameterModel(ARM, kinds), fit_data(m), 1.0, 1.0).both(v)[1]
    # Λ: 1 / tolerance² on the arm's parameters (lengths x y z, angles roll pitch yaw)
    lam = np.array([0.0 if _setup(p.name) else
                    tolerance["angle" if p.name.endswith(("roll", "pitch", "yaw")) else "length"]
                    ** -2.0 for p in result.params])  # fmt: skip
    cov = np.linalg.inv(J.T @ J / result.sigma_pos**2 + np.diag(lam))
    expected = np.sqrt(np.diag(cov))
    np.testing.assert_allclose([p.std_error for p in result.params], expected, rtol=1e-3)
    # σ̂ is the data rows' own: SSR / (m − p)
    ssr = result.mse_after * m.n_samples
    assert result.sigma_pos == pytest.approx(math.sqrt(ssr / (3 * m.n_samples - len(v))), 1e-3)
    # no arm parameter is known worse than its tolerance, and those the data barely see
    # (error bars beyond their tolerance in the plain fit) come down to it
    plain_se = {p.name: p.std_error for p in plain.params}
    weak = [p for p in result.params if not _setup(p.name) and plain_se[p.name] > p.tolerance]
    assert weak
    assert all(p.std_error < p.tolerance < plain_se[p.name] for p in weak)
    assert all(p.std_error <= p.tolerance for p in result.params if p.tolerance is not None)


def test_a_prior_needs_the_least_squares_loss() -> None:
    with pytest.raises(CalibrationError, match="prior needs the least-squares loss") as info:
        calibrate(ARM, _measurements(n=10), FULL, "huber", prior={"length": 1e-3})
    assert info.value.arguments == ("prior", "loss")
    for bad in ({"size": 1e-3}, {"length": 0.0}, {"angle": float("nan")}):
        with pytest.raises(CalibrationError, match="prior") as info:
            calibrate(ARM, _measurements(n=10), FULL, prior=bad)
        assert info.value.arguments == ("prior",)


def _csv(tmp_path: Path) -> Path:
    path = tmp_path / "tracker.csv"
    path.write_text(measurements_csv(_measurements(n=30), ARM, units="mm", angles="deg"))
    return path


def test_prior_from_the_command_line_is_in_the_files_units(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    status = main(["calibrate", str(UR5_URDF), str(_csv(tmp_path)), "--params", ",".join(FULL),
                   "--prior", "length=0.5,angle=0.1", "--units", "mm", "--angles", "deg",
                   "--out-dir", str(out)])  # fmt: skip
    assert status == 0, capsys.readouterr().err
    report = json.loads((out / "calibration.json").read_text())
    assert report["prior"] == pytest.approx({"length": 5e-4, "angle": math.radians(0.1)})
    assert report["params"]["shoulder_lift_joint.y"]["tolerance"] == pytest.approx(5e-4)
    assert report["params"]["shoulder_lift_joint.yaw"]["tolerance"] == pytest.approx(
        math.radians(0.1)
    )
    assert "tolerance" not in report["params"]["world.x"]


@pytest.mark.parametrize(
    ("prior", "extra", "message"),
    [
        ("length=0", [], "--prior: length must be positive"),
        ("length=-1,angle=1", [], "--prior: length must be positive"),
        ("angle=1e400", [], "--prior angle: '1e400' is not finite"),
        ("size=1", [], "--prior: expected length=…,angle=…, got 'size'"),
        ("length", [], "--prior: expected NAME=VALUE"),
        ("length=1,length=2", [], "--prior: length is given twice"),
        ("length=1", ["--loss", "huber"], "--prior needs the least-squares loss (--loss linear)"),
    ],
)
def test_bad_prior_stops_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], prior: str, extra: list[str], message: str
) -> None:
    out = tmp_path / "out"
    csv = _csv(tmp_path)
    status = main(["calibrate", str(UR5_URDF), str(csv), "--params", ",".join(FULL),
                   "--prior", prior, "--units", "mm", "--angles", "deg", *extra,
                   "--out-dir", str(out)])  # fmt: skip
    err = capsys.readouterr().err
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("robokin: error: "), err
    assert message in lines[0], err
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("gram", [True, False])
def test_the_prior_enters_the_dh_kernels_and_the_step_chain_alike(
    gram: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Rows (p − p_nominal) / tolerance under [J | r]: the normal equations gain Λ and Λ δ,
    the sum of squares the rows' own, on the DH kernels' path as on the step chain's."""
    if not gram:  # the factor by QR blocks, as for an ill-conditioned fit
        monkeypatch.setattr(residuals, "GRAM_CONDITION", 1.0)
    table = robokin.load_table("ur5")
    kinds, _ = expand(["dh"], table)
    model = ParameterModel(table, kinds)
    data = fit_data(simulate(table, 200, 1e-3, seed=2))
    v0 = model.start()
    v = v0 + np.random.default_rng(3).normal(0.0, 1e-3, len(v0))
    prior = prior_rows(model, Tolerances(2e-3, 5e-3), scale=0.5)
    fast = Residuals(model, data, 1.0, 1.0, prior=prior)
    general = Residuals(model, data, 1.0, 1.0, general=True, prior=prior)
    assert fast._dh(v) is not None  # the kernels take this case
    r, J = Residuals(model, data, 1.0, 1.0, general=True).both(v)
    # by hand: every DH entry has a prior; lengths a, d the length's, angles the angle's
    w = np.array([0.5 / (2e-3 if k.field in ("a", "d") else 5e-3) for k in kinds])
    A = np.vstack([np.column_stack([J, r]), np.column_stack([np.diag(w), w * (v - v0)])])
    G = A.T @ A
    for res in (fast, general):
        at = res.normal(v)
        np.testing.assert_allclose(at.JTJ, G[:-1, :-1], rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(at.JTr, G[:-1, -1], rtol=1e-10, atol=1e-12)
        assert at.ssr == pytest.approx(G[-1, -1], rel=1e-10)
        out, R_aug = res.factored(v)
        np.testing.assert_allclose(out.ravel(), r, atol=1e-12)  # the data rows alone
        np.testing.assert_allclose(R_aug.T @ R_aug, G, rtol=1e-9, atol=1e-9)
    # and the evaluations record the data's MSE, not the prior's rows
    assert fast.evaluations[-1] == pytest.approx(float(r @ r) / len(data.q), rel=1e-10)


def test_named_parameters_take_the_tolerance_of_what_they_enter() -> None:
    table = robokin.load_table("anthropomorphic")  # l1 … l3 are lengths (d and a entries)
    m = robokin.read_measurements("data/measurements.csv", table)
    tight = calibrate(table, m, prior={"length": 1e-9, "angle": 10.0})
    assert [p.tolerance for p in tight.params] == [1e-9] * 3
    assert all(abs(p.estimate - p.nominal) < 1e-10 for p in tight.params)
    loose = calibrate(table, m, prior={"length": 10.0, "angle": 1e-9})
    plain = calibrate(table, m)
    for a, b in zip(plain.params, loose.params, strict=True):
        assert b.estimate == pytest.approx(a.estimate, abs=1e-7)


def test_what_the_data_resolve_is_judged_without_the_prior(monkeypatch: pytest.MonkeyPatch) -> None:
    # at the solution _settle judges the data's factor: with the prior's rows under it (1 /
    # tolerance each, 1000 noise units per reach) every parameter would look resolvable there
    from robokin.calibration import settle
    from robokin.calibration.options import CalibrationOptions
    from robokin.calibration.problem import Problem
    from robokin.calibration.solve import Fit

    seen: list[tuple[Fit, np.ndarray]] = []
    judge = settle.judge

    def spy(
        problem: Problem,
        fitted: Fit,
        options: CalibrationOptions,
        reach: float,
        noise: tuple[float, float],
        R_solution: np.ndarray,
    ) -> Problem | None:
        seen.append((fitted, R_solution))
        return judge(problem, fitted, options, reach, noise, R_solution)

    monkeypatch.setattr(settle, "judge", spy)
    calibrate(ARM, _measurements(), FULL, prior={"length": 1e-4, "angle": 1e-4})
    assert seen
    for fitted, R in seen:
        v = fitted.solution.x
        assert fitted.residuals.prior is not None and len(fitted.residuals.prior.columns)
        J = fitted.residuals.both(v)[1]  # the data rows (over σ) alone
        P = len(v)
        np.testing.assert_allclose(R[:P, :P].T @ R[:P, :P], J.T @ J, rtol=1e-8, atol=1e-6)


def test_a_named_parameter_only_in_the_base_rotation_takes_the_angle_tolerance() -> None:
    # one rule (robokin.model.dimensions) for the prior, the resolvable scales and the labels: the
    # prior looked at the DH entries alone and took tilt for a length
    from robokin.calibration.advice import quantity
    from robokin.calibration.identifiability import physical_scales
    from robokin.calibration.parameters import Named
    from robokin.calibration.prior import tolerance_of
    from robokin.model.tables import parse_table

    rrrr = Path("robokin/model/arms/rrrr.toml").read_text()
    text = rrrr.replace("[[joints]]", '[base]\nxyz = [0.0, 0.0, 0.1]\nrpy = ["tilt", 0.0, 0.0]\n\n'
                        "[[joints]]", 1)  # fmt: skip
    text = text.replace("[parameters]", "[parameters]\ntilt = 0.01")
    table = parse_table(text, "tilted.toml")
    tolerances = Tolerances(length=1e-3, angle=5e-3)
    assert tolerance_of(Named("tilt"), table, tolerances) == 5e-3
    assert physical_scales([Named("tilt")], table, 2.0) == [1.0]
    assert quantity("tilt", table) == "angle"
