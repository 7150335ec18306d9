"""Placement corrections of a DH table: the cure for parallel axes.

The true UR5 has its parallel joints 2–3 and 3–4 tilted by 1 mrad (a rotation DH cannot
express without huge ``d``).  A ``dh`` fit stops near 0.3 mm; ``placement`` reaches the
noise.  The calibrated table carries the corrections, reads back to the same model, and
``robokin urdf`` regenerates the calibrated URDF byte for byte.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from dh_reference import reference_frames

import robokin
from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.pipeline import calibrate
from robokin.calibration.simulation import perturb, simulate
from robokin.cli import main
from robokin.kinematics.reference import frame_placements
from robokin.kinematics.serial import evaluate
from robokin.model.spatial import rpy_to_matrix, transform
from robokin.model.tables import dump_table, parse_table

UR5 = robokin.load_table("ur5")
WORLD = transform(rpy_to_matrix(np.radians([0.0, 0.0, 30.0])), [1.0, 0.2, 0.3])
MARKER = np.array([[0.03, -0.02, 0.08]])


def _tilted() -> robokin.Table:
    table = perturb(UR5, 0.0002, 0.0002, seed=1)
    table = table.with_joint_placement(2, (0.0, 0.0, 0.0, 0.0, 1e-3, 0.0))
    return table.with_joint_placement(3, (0.0, 0.0, 0.0, 0.0, -1e-3, 0.0))


def _fresh(n: int, seed: int) -> np.ndarray:
    lower, upper = UR5.limits()
    return np.random.default_rng(seed).uniform(lower, upper, size=(n, 6))


def _rms(result, truth: robokin.Table, Q: np.ndarray) -> float:
    predicted = (result.frames["world"] @ robokin.fk_batch(result.table, Q)
                 @ result.frames["marker"])[:, :3, 3]  # fmt: skip
    true = (WORLD @ robokin.fk_batch(truth, Q) @ transform(None, MARKER[0]))[:, :3, 3]
    return float(np.sqrt(np.mean(np.sum((predicted - true) ** 2, axis=1))))


@pytest.mark.parametrize("convention", ["standard", "modified"])
def test_a_corrected_table_is_the_same_model_everywhere(convention: str) -> None:
    table = _tilted()
    if convention == "modified":
        table = robokin.parse_table(
            dump_table(table).replace('convention = "standard"', 'convention = "modified"')
        )
    back = parse_table(dump_table(table))
    assert back == table  # the corrections survive the TOML round trip
    Q = _fresh(20, 4)
    model = ParameterModel(table, [])
    serial = evaluate(model.chain, model.values(None)[0], Q, tool=True).tool
    batch = robokin.fk_batch(table, Q)
    frames = robokin.fk_batch(table, Q, frames=True)
    np.testing.assert_allclose(batch, serial, atol=1e-12)
    np.testing.assert_allclose(frames[:, -1], serial, atol=1e-12)
    for q, T in zip(Q[:5], frames[:5], strict=True):
        placements = frame_placements(table, q)  # Pinocchio, from the generated URDF
        for i in range(1, table.n + 1):
            np.testing.assert_allclose(placements[f"frame{i}"], T[i], atol=1e-12)
        np.testing.assert_allclose(placements["tool0"], T[-1], atol=1e-12)
    # without corrections the frames are those of the independent DH reference
    plain = robokin.load_table("ur5")
    from dh_reference import BUILTINS

    for name, T in reference_frames(BUILTINS["ur5"], Q[0]).items():
        np.testing.assert_allclose(frame_placements(plain, Q[0])[name], T, atol=1e-12)


def test_placement_survives_parallel_axes_where_dh_cannot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    truth = _tilted()
    m = simulate(truth, 100, 0.00005, seed=2, world=WORLD, markers=MARKER)
    Q = _fresh(2000, 3)
    dh = calibrate(UR5, m, ["dh", "world", "marker"])
    assert _rms(dh, truth, Q) > 0.2e-3  # DH stops short ...
    placement = calibrate(UR5, m, ["placement", "world", "marker"])
    assert _rms(placement, truth, Q) < 0.035e-3  # ... placement reaches the noise
    assert placement.table.has_placement

    # the same through the command line: the dh run warns, the placement run's table
    # regenerates its URDF byte for byte
    csv = tmp_path / "tracker.csv"
    csv.write_text(robokin.io.measurements.measurements_csv(m, UR5))
    status = main(["calibrate", "ur5", str(csv), "--params", "dh,world,marker",
                   "--out-dir", str(tmp_path / "dh")])  # fmt: skip
    err = capsys.readouterr().err
    assert status == 0 and "parallel axes" in err and "--params placement" in err, err
    out = tmp_path / "placement"
    status = main(["calibrate", "ur5", str(csv), "--params", "placement,world,marker",
                   "--out-dir", str(out)])  # fmt: skip
    assert status == 0, capsys.readouterr().err
    again = tmp_path / "again.urdf"
    assert main(["urdf", str(out / "ur5_calibrated.toml"), "-o", str(again)]) == 0
    assert again.read_bytes() == (out / "ur5_calibrated.urdf").read_bytes()
    calibrated = robokin.load_table(out / "ur5_calibrated.toml")
    np.testing.assert_allclose(robokin.fk_batch(calibrated, Q[:50]),
                               robokin.fk_batch(placement.table, Q[:50]), atol=1e-12)  # fmt: skip


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ("placement = [0, 0, 0]", "placement must be a table"),
        ("placement = {xyz = [0, 0]}", "placement xyz must be a list of three values"),
        ("placement = {xyz = [0, 0, 0], twist = 1}", "unknown key 'twist'"),
        ('placement = {rpy = [0, "l9", 0]}', "unknown name 'l9'"),
    ],
)
def test_bad_placements_are_refused_with_their_line(
    entry: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = dump_table(UR5).replace('type = "revolute"', f'type = "revolute"\n{entry}', 1)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    line = text.splitlines().index(entry) + 1
    status = main(["urdf", str(path), "-o", str(tmp_path / "x.urdf")])
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1, err
    assert err.startswith(f"robokin: error: {path}:{line}: ") and message in err, err
    assert not (tmp_path / "x.urdf").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["fk", "TABLE", "--symbolic"], "placement corrections is not supported"),
        (["convert", "TABLE", "--to", "modified", "-o", "OUT"], "cannot be converted"),
    ],
)
def test_commands_that_cannot_hold_corrections_say_so(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = tmp_path / "tilted.toml"
    table.write_text(dump_table(_tilted()))
    out = tmp_path / "out.toml"
    argv = [str(table) if a == "TABLE" else str(out) if a == "OUT" else a for a in argv]
    status = main(argv)
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and message in err, err
    assert not out.exists()
