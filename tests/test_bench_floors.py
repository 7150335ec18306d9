"""The floors scripts/bench.py holds whole commands to (scripts/benchmarks/floors.py) compute
what they stand for: the plain numpy passes give robokin's forward kinematics, and the
calibration floors run on a file ``robokin simulate`` wrote."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import robokin
from robokin.cli import main
from robokin.urdf.arm import load_urdf_arm
from robokin.urdf.examples import example_path

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location(
    "floors", ROOT / "scripts" / "benchmarks" / "floors.py"
)
assert _spec is not None and _spec.loader is not None
floors = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(floors)
UR5_URDF = str(example_path("ur5")[0])


def _define(script: str) -> dict[str, object]:
    names: dict[str, object] = {}
    exec(script, names)  # the floor's own code, as its child process runs it
    return names


def test_the_urdf_floor_is_the_chains_forward_kinematics() -> None:
    arm = load_urdf_arm(UR5_URDF)
    model = json.loads(floors.urdf_joints(UR5_URDF))
    Q = np.random.default_rng(0).uniform(*arm.limits(), size=(200, arm.n))
    positions = _define(floors.URDF_FK)["urdf_positions"](model["joints"], model["tip"], Q)  # type: ignore[operator]
    assert np.allclose(positions, arm.tip_poses(Q)[:, :3, 3], rtol=0, atol=1e-12)


def test_the_dh_floor_is_the_tables_forward_kinematics() -> None:
    table = robokin.load_table("ur5")
    rows = json.loads(floors.dh_rows("ur5"))
    Q = np.random.default_rng(1).uniform(*table.limits(), size=(200, table.n))
    positions = _define(floors.DH_FK)["dh_positions"](rows, Q)  # type: ignore[operator]
    assert np.allclose(positions, robokin.fk_batch(table, Q)[:, :3, 3], rtol=0, atol=1e-12)


@pytest.mark.parametrize("which", ["dh", "urdf"])
def test_the_calibration_floors_read_a_simulated_file(tmp_path: Path, which: str) -> None:
    arm, model, script = (
        ("ur5", floors.dh_rows("ur5"), floors.CALIBRATE_DH_FLOOR)
        if which == "dh"
        else (UR5_URDF, floors.urdf_joints(UR5_URDF), floors.CALIBRATE_URDF_FLOOR)
    )
    path = tmp_path / "m.csv"
    assert main(["simulate", arm, "-n", "50", "--noise", "0.05", "--units", "mm",
                 "--angles", "deg", "--seed", "3", "-o", str(path)]) == 0  # fmt: skip
    # the floor's positions (metres) beside the file's (millimetres, noise 0.05 mm)
    check = "\nprint(json.dumps(float(np.abs(positions - X).max())))\n"
    out = subprocess.run([sys.executable, "-c", script + check, model, str(path)],
                         capture_output=True, text=True, check=True)  # fmt: skip
    assert 0 < json.loads(out.stdout) < 1e-3
