"""Calibrating URDFs that write π/2 as 1.571: `placement,world,marker` on few noisy poses.

The true arm is the file as published (example-robot-data's UR5, pybullet_data's KUKA iiwa)
with every joint origin moved by about 1 mm and 1 mrad; the nominal model is the same file
with every rpy rounded to 3 decimals, so parameters that are exactly redundant in the
published file differ by up to 2e-4 rad.  A tracker 1 m away measures a marker on the tool;
the calibration is checked on 200 noise-free poses.  Prints, per arm, seed and data set, the
outcome, the validation RMS (3-D) before and after, how far the fitted world frame is from
the tracker's, and the time.  Run it with another checkout first on PYTHONPATH to compare.

    python scripts/rounded_urdf_study.py [SEEDS]
"""

from __future__ import annotations

import re
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

import numpy as np
import pybullet_data

from robokin.calibration.pipeline import calibrate
from robokin.calibration.simulation import perturb_placement, simulate
from robokin.errors import RobokinError
from robokin.model.spatial import rpy_to_matrix, transform
from robokin.urdf.arm import load_urdf_arm

ROBOTS = Path(str(metadata.distribution("example-robot-data").locate_file("cmeel.prefix")))
ARMS = {
    "ur5": ROBOTS / "share/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf",
    "iiwa": Path(pybullet_data.getDataPath()) / "kuka_iiwa/model.urdf",
}
WORLD = transform(rpy_to_matrix(np.radians([0.0, 0.0, 30.0])), [1.0, 0.2, 0.3])
MARKER = np.array([[0.03, -0.02, 0.08]])
SETS = ((30, 0.002), (60, 0.001))  # poses, noise [m] per coordinate


def _rounded(text: str) -> str:
    def three(m: re.Match[str]) -> str:
        return 'rpy="' + " ".join(f"{float(x):.3f}" for x in m[1].split()) + '"'

    return re.sub(r'rpy="([^"]*)"', three, text)


def main(seeds: int = 3) -> None:
    folder = Path(tempfile.mkdtemp())
    for name, path in ARMS.items():
        rounded = folder / f"{name}.urdf"
        rounded.write_text(_rounded(path.read_text()))
        nominal, exact = load_urdf_arm(rounded), load_urdf_arm(path)
        for seed in range(seeds):
            truth = perturb_placement(exact, 0.001, 0.001, seed=seed)
            check = simulate(truth, 200, 0.0, seed=seed + 200, world=WORLD, markers=MARKER)
            for n, noise in SETS:
                m = simulate(truth, n, noise, seed=seed + 100, world=WORLD, markers=MARKER)
                start = time.perf_counter()
                try:
                    r = calibrate(nominal, m, ["placement", "world", "marker"], validate=check)
                except RobokinError as error:
                    print(f"{name} seed {seed} {n} poses: {type(error).__name__}: {error}"[:160])
                    continue
                assert r.rmse_validate is not None
                before, after = (1e3 * x for x in r.rmse_validate)
                world = 1e3 * np.linalg.norm(r.frames["world"][:3, 3] - WORLD[:3, 3])
                print(f"{name} seed {seed} {n} poses, {noise * 1e3:g} mm: validation"
                      f" {before:.2f} → {after:.2f} mm, world {world:.1f} mm off,"
                      f" {time.perf_counter() - start:.2f} s")  # fmt: skip


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3)
