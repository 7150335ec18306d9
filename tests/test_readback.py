"""The read-back check's own parts: which samples it checks, and how it moves mimic joints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from robokin.calibration.readback import SUBSET, _followers, check_files, fitted
from robokin.errors import InternalError
from robokin.io.measurements import Measurements
from robokin.model.tables import dump_table, load_table
from robokin.urdf.arm import load_urdf_arm

GRIPPER = """<robot name="gripper">
  <link name="base"/><link name="a"/><link name="tip"/><link name="finger"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="a"/><origin xyz="0 0 0.3"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="a"/><child link="tip"/><origin xyz="0.4 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <joint name="finger_joint" type="prismatic">
    <parent link="a"/><child link="finger"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.1" effort="1" velocity="1"/>
    <mimic joint="j2" multiplier="0.5" offset="0.01"/>
  </joint>
</robot>
"""


def test_a_mimic_joint_follows_its_leader_in_the_chain(tmp_path: Path) -> None:
    path = tmp_path / "gripper.urdf"
    path.write_text(GRIPPER)
    arm = load_urdf_arm(path, tip="tip")
    model = pin.buildModelFromXML(GRIPPER)
    ids = [model.getJointId(name) for name in arm.joint_names]
    # the finger follows j2 (the chain's second column) as 0.5 · q2 + 0.01
    assert _followers(GRIPPER, model, ids) == {model.getJointId("finger_joint"): (1, 0.5, 0.01)}
    assert _followers(GRIPPER, model, ids[:1]) == {}  # its leader outside the chain


def _samples(n: int, source: str) -> Measurements:
    rng = np.random.default_rng(n)
    q = rng.uniform(-1.0, 1.0, (n, 3))
    return Measurements(np.arange(n) + 100, q, np.zeros((n, 3)), source, lines=np.arange(n) + 2)


def test_a_large_file_is_checked_on_a_seeded_subset() -> None:
    table = load_table("prp")
    frames = {"world": np.eye(4), "marker": np.eye(4)}
    big, small = _samples(3 * SUBSET, "big.csv"), _samples(50, "small.csv")
    expected = fitted(table, frames, [big, small])
    assert len(expected.q) == SUBSET + 50
    again = fitted(table, frames, [big, small])
    np.testing.assert_array_equal(expected.q, again.q)  # seeded: the same subset each time
    rows = [int(label.split()[0]) - 100 for label in expected.labels[:SUBSET]]
    assert len(set(rows)) == SUBSET and rows == sorted(rows)
    np.testing.assert_array_equal(expected.q[:SUBSET], big.q[rows])
    assert expected.labels[SUBSET] == "100 (small.csv line 2)"  # every sample of the small
    np.testing.assert_array_equal(expected.q[SUBSET:], small.q)


def test_a_table_file_that_differs_is_named_with_its_worst_sample(tmp_path: Path) -> None:
    table = load_table("prp")
    frames = {"world": np.eye(4), "marker": np.eye(4)}
    m = _samples(30, "m.csv")
    expected = fitted(table, frames, [m])
    good = dump_table(table)
    check_files([(tmp_path / "prp.toml", good)], table, expected)  # the same arm: passes
    bad = dump_table(table.with_parameters({"l1": table.params["l1"] + 1e-6}))
    with pytest.raises(InternalError) as info:
        check_files([(tmp_path / "prp.toml", bad)], table, expected)
    message = info.value.message
    assert message.startswith("internal error: the written prp.toml predicts sample ")
    assert message.endswith(" m away from the fit; please report")
    gap = float(message.split(")")[1].split()[0])
    assert 1e-7 < gap < 1e-5  # l1 changed by 1 µm (it enters prp twice)


def test_without_samples_random_poses_are_checked(tmp_path: Path) -> None:
    table = load_table("prp")
    frames = {"world": np.eye(4), "marker": np.eye(4)}
    expected = fitted(table, frames, [])
    lower, upper = table.limits()
    assert len(expected.q) == 200 and expected.labels[0] == "0 (a random pose)"
    assert np.all(expected.q >= np.maximum(lower, -np.pi))
    assert np.all(expected.q <= np.minimum(upper, np.pi))
    bad = dump_table(table.with_parameters({"l2": table.params["l2"] + 1e-3}))
    with pytest.raises(InternalError, match=r"predicts sample \d+ \(a random pose\)"):
        check_files([(tmp_path / "prp.toml", bad)], table, expected)


def test_the_model_is_first_held_to_the_fits_own_predictions() -> None:
    table = load_table("prp")
    frames = {"world": np.eye(4), "marker": np.eye(4)}
    big = _samples(3 * SUBSET, "big.csv")  # subsampled: the fit's rows are picked as q's are
    expected = fitted(table, frames, [big])
    rows = [int(label.split()[0]) - 100 for label in expected.labels]
    residuals = np.zeros((big.n_samples, 3))
    residuals[rows] = expected.points[:, 0] - big.points[rows, 0]  # predicted − measured
    fitted(table, frames, [big, _samples(50, "small.csv")], residuals)  # as fitted: passes
    residuals[rows[7]] += 1e-6
    with pytest.raises(InternalError) as info:
        fitted(table, frames, [big], residuals)
    message = info.value.message
    sample = rows[7] + 100
    assert message.startswith(f"internal error: the calibrated model predicts sample {sample} ")
    assert message.endswith(" m away from the fit; please report")


def test_pinocchio_is_imported_ahead_on_a_thread_of_its_own() -> None:
    """A fresh process that calls import_ahead has Pinocchio imported by that thread (not
    by its own code), and a second call starts nothing once it is there."""
    import subprocess
    import sys

    probe = (
        "import sys, threading\n"
        "from robokin.calibration.pinocchio_tips import import_ahead\n"
        "assert 'pinocchio' not in sys.modules\n"
        "import_ahead()\n"
        "loaders = [t for t in threading.enumerate() if t.name == 'robokin-pinocchio-import']\n"
        "[t.join() for t in loaders]\n"
        "import_ahead()\n"
        "again = [t for t in threading.enumerate() if t.name == 'robokin-pinocchio-import']\n"
        "print(len(loaders), 'pinocchio' in sys.modules, len(again))\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          check=True, timeout=120)  # fmt: skip
    assert done.stdout.split() == ["1", "True", "0"]
