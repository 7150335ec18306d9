"""scripts/reference_study.py, the benchmark's baseline, reaches robokin's optimum."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from robokin.calibration.pipeline import calibrate
from robokin.calibration.simulation import simulate
from robokin.io.measurements import read_measurements, write_measurements
from robokin.kinematics.batch import fk_batch
from robokin.model.tables import load_table

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location(
    "reference_study", ROOT / "scripts" / "reference_study.py"
)
reference = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(reference)


def test_the_reference_script_reads_fits_and_agrees_with_robokin(tmp_path: Path) -> None:
    table = load_table("anthropomorphic")
    truth = {"l1": 1.9956, "l2": 1.9949, "l3": 2.0034}
    path = tmp_path / "m.csv"
    write_measurements(simulate(table, 2000, 0.0267, truth, seed=11), path)
    data, column = reference.read_csv(path)
    assert data.dtype == np.float32 and data.shape == (2000, 7)
    ours = read_measurements(path, table)
    np.testing.assert_allclose(data[:, [column[c] for c in ("q1", "q2", "q3")]], ours.q, atol=1e-6)
    # its basis times the lengths is the arm's position, for any lengths
    basis = reference.make_basis(*ours.q.T)
    lengths = np.array([0.7, 1.3, 2.1])
    arm = table.with_parameters(dict(zip(("l1", "l2", "l3"), lengths, strict=True)))
    np.testing.assert_allclose(basis @ lengths, fk_batch(arm, ours.q)[:, :3, 3], atol=1e-5)
    # and its Nelder–Mead ends where robokin's least squares does, to fmin's tolerance
    fitted, mse = reference.fit(basis, data[:, [column[c] for c in ("x", "y", "z")]])
    result = calibrate(table, ours)
    estimate = np.array([p.estimate for p in result.params])
    np.testing.assert_allclose(fitted, estimate, atol=2e-4)
    assert abs(mse(fitted) - result.mse_after) < 1e-6
