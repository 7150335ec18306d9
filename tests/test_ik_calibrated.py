"""Driving the calibrated arm: targets in the tracker's frame, joints from the calibration.

The true arm is the UR5 with every DH entry off by about 0.5 mm / 0.5 mrad; the tracker
stands 1 m away.  Joint values solved on the calibrated model (with its fitted world and
marker) must bring the true arm's marker to the targets; those solved on the nominal model
(with the best set-up it can have: world and marker fitted, the arm left nominal) miss.
"""

from __future__ import annotations

import numpy as np

import robokin
from robokin.calibration.pipeline import calibrate
from robokin.calibration.simulation import perturb, simulate
from robokin.model.spatial import rpy_to_matrix, transform

UR5 = robokin.load_table("ur5")
WORLD = transform(rpy_to_matrix(np.radians([0.0, 0.0, 30.0])), [1.0, 0.2, 0.3])
MARKER = np.array([0.03, -0.02, 0.08])


def _marker_positions(table: robokin.Table, Q: np.ndarray) -> np.ndarray:
    return (WORLD @ robokin.fk_batch(table, Q) @ transform(None, MARKER))[:, :3, 3]


def test_calibrated_model_drives_the_true_arm_to_tracker_targets() -> None:
    truth = perturb(UR5, 0.0005, 0.0005, seed=3)
    m = simulate(truth, 100, 0.00005, seed=5, world=WORLD, markers=MARKER[None])
    calibrated = calibrate(UR5, m, ["dh", "world", "marker"])
    nominal = calibrate(UR5, m, ["world", "marker"])  # the set-up only: the arm as drawn

    # 200 reachable targets, away from the joint limits, in the tracker's frame
    rng = np.random.default_rng(8)
    Q_true = rng.uniform(-2.5, 2.5, size=(200, 6))
    targets = _marker_positions(truth, Q_true)
    start = Q_true + rng.normal(0.0, 0.05, size=Q_true.shape)  # a taught program's joints

    errors = {}
    for name, result in (("calibrated", calibrated), ("nominal", nominal)):
        frames = {"world": result.frames["world"], "marker": result.frames["marker"]}
        solved = robokin.ik(result.table, targets, start=start, frames=frames)
        assert solved.converged.all(), name
        reached = _marker_positions(truth, solved.q)
        errors[name] = float(np.sqrt(np.mean(np.sum((reached - targets) ** 2, axis=1))))
    assert errors["calibrated"] < 0.05e-3, errors
    assert errors["nominal"] > 1e-3, errors  # millimetres off with the nominal arm
