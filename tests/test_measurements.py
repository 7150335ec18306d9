"""Measurement files: reading, writing, and every kind of bad file (through the CLI)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import robokin
from robokin.cli import main
from robokin.errors import MeasurementError
from robokin.measurements import read_measurements, write_measurements
from robokin.simulation import simulate

ROOT = Path(__file__).resolve().parents[1]
GOOD_HEADER = "index,q1,q2,q3,x,y,z\n"
GOOD_ROW = "0,0.1,0.2,0.3,1.0,2.0,3.0\n"


def test_written_measurements_read_back_exactly(tmp_path: Path) -> None:
    table = robokin.load_table("prp")
    m = simulate(table, 50, 0.01, seed=4)
    write_measurements(m, tmp_path / "m.csv")
    back = read_measurements(tmp_path / "m.csv", table)
    assert np.array_equal(back.q, m.q)
    assert np.array_equal(back.x, m.x)
    assert back.index.tolist() == list(range(50))


def test_simulated_joint_values_are_within_limits_and_seeded() -> None:
    table = robokin.load_table("prp")
    a = simulate(table, 2000, 0.0, seed=1)
    lower, upper = table.limits()
    assert np.all(a.q >= lower) and np.all(a.q <= upper)
    # noise-free positions are the model's
    assert np.abs(a.x - robokin.fk_batch(table, a.q)[:, :3, 3]).max() < 1e-15
    assert np.array_equal(simulate(table, 10, 0.1, seed=7).x, simulate(table, 10, 0.1, seed=7).x)
    assert not np.array_equal(
        simulate(table, 10, 0.1, seed=7).x, simulate(table, 10, 0.1, seed=8).x
    )


def test_columns_are_found_by_name_in_any_order(tmp_path: Path) -> None:
    path = tmp_path / "m.csv"
    path.write_text("index,x,y,z,q3,q2,q1\n5,1.0,2.0,3.0,0.3,0.2,0.1\n")
    m = read_measurements(path, robokin.load_table("anthropomorphic"))
    assert m.q.tolist() == [[0.1, 0.2, 0.3]]
    assert m.x.tolist() == [[1.0, 2.0, 3.0]]
    assert m.index.tolist() == [5]


def test_pandas_style_empty_index_name_is_accepted(tmp_path: Path) -> None:
    path = tmp_path / "m.csv"
    path.write_text(",q1,q2,q3,x,y,z\n" + GOOD_ROW)
    assert read_measurements(path, robokin.load_table("anthropomorphic")).n_samples == 1


BAD_FILES = {
    "non-numeric cell": (GOOD_HEADER + GOOD_ROW + "1,0.1,abc,0.3,1,2,3\n", 3,
                         "'abc' is not a number"),
    "nan": (GOOD_HEADER + GOOD_ROW + "1,0.1,0.2,0.3,nan,2,3\n", 3, "not a finite number"),
    "infinity": (GOOD_HEADER + "0,0.1,0.2,inf,1,2,3\n", 2, "not a finite number"),
    "empty cell": (GOOD_HEADER + "0,0.1,,0.3,1,2,3\n", 2, "empty cell"),
    "ragged row": (GOOD_HEADER + GOOD_ROW + GOOD_ROW.replace("0,", "1,", 1) + "2,0.1,0.2\n", 4,
                   "ragged row"),
    "missing column": ("index,q1,q2,q3,x,y\n0,0.1,0.2,0.3,1,2\n", 1, "missing column 'z'"),
    "empty file": ("", 1, "empty file"),
    "header only": (GOOD_HEADER, 1, "no samples"),
    "wrong joint count": ("index,q1,q2,q3,q4,x,y,z\n0,0.1,0.2,0.3,0.4,1,2,3\n", 1,
                          "anthropomorphic has 3 joints"),
    "repeated index": (GOOD_HEADER + GOOD_ROW + GOOD_ROW, 3, "repeats the sample on line 2"),
    "fractional index": (GOOD_HEADER + GOOD_ROW.replace("0,", "0.5,", 1), 2, "not a whole number"),
}  # fmt: skip


@pytest.mark.parametrize("kind", sorted(BAD_FILES))
def test_bad_file_is_refused_with_its_line_and_nothing_written(
    kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text, line, message = BAD_FILES[kind]
    path = tmp_path / "bad.csv"
    path.write_text(text)
    out_dir = tmp_path / "out"
    status = main(["calibrate", "anthropomorphic", str(path), "--out-dir", str(out_dir)])
    err = capsys.readouterr().err
    assert status == 2
    assert err.count("\n") == 1, err
    assert err.startswith(f"robokin: error: {path}:{line}: "), err
    assert message in err
    assert "Traceback" not in err
    assert not out_dir.exists()
    # the library raises the same error with the same location
    with pytest.raises(MeasurementError) as info:
        read_measurements(path, robokin.load_table("anthropomorphic"))
    assert (info.value.file, info.value.line) == (str(path), line)


def test_binary_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "m.csv"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR")
    status = main(["calibrate", "anthropomorphic", str(path), "--out-dir", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert status == 2 and "not a text file" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_missing_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "absent.csv"
    status = main(["calibrate", "anthropomorphic", str(path), "--out-dir", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert status == 2 and err == f"robokin: error: {path}: no such file\n"


def test_limits_too_far_apart_to_sample_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = tmp_path / "wide.toml"
    table.write_text(
        'name = "wide"\nconvention = "standard"\n[[joints]]\ntype = "revolute"\na = 1.0\n'
        "alpha = 0.0\nd = 0.0\ntheta = 0.0\nlimits = [-1e308, 1e308]\n"
    )
    out = tmp_path / "m.csv"
    assert main(["simulate", str(table), "-n", "5", "--noise", "0", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == f"robokin: error: {table}: joint 1: limits too far apart to sample\n"
    assert not out.exists()


@pytest.mark.parametrize(
    ("edit", "line", "message"),
    [
        (lambda t: t.replace("\n1,", "\n1," + "9" * 140_000 + ",", 1), 3, "field limit"),
        (lambda t: t.replace("\n2,", "\n2\r,", 1), 4, "ragged row"),
    ],
)
def test_hostile_cells_are_located_errors(
    edit, line: int, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "m.csv"
    path.write_text(edit((ROOT / "data/measurements.csv").read_text()), newline="")
    status = main(["calibrate", "anthropomorphic", str(path), "--out-dir", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1, err
    assert err.startswith(f"robokin: error: {path}:{line}: ") and message in err, err
    assert not (tmp_path / "o").exists()


def test_huge_values_are_refused_before_they_overflow(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = robokin.load_table("anthropomorphic")
    path = tmp_path / "m.csv"
    path.write_text(GOOD_HEADER + GOOD_ROW + "1,0.1,0.2,0.3,1e155,2,3\n")
    with pytest.raises(MeasurementError, match="too large") as info:
        read_measurements(path, table)
    assert info.value.line == 3
    for loss in ("linear", "huber"):
        out = tmp_path / "out"
        status = main(["calibrate", "anthropomorphic", str(path), "--loss", loss,
                       "--out-dir", str(out)])  # fmt: skip
        err = capsys.readouterr().err
        assert status == 2 and err.count("\n") == 1, err
        assert err.startswith(f"robokin: error: {path}:3: ") and "too large" in err, err
        assert not out.exists()


def test_cr_line_endings_read_as_lines(tmp_path: Path) -> None:
    table = robokin.load_table("anthropomorphic")
    text = (ROOT / "data/measurements.csv").read_text()
    path = tmp_path / "mac.csv"
    path.write_text(text.replace("\n", "\r"), newline="")
    plain = read_measurements(ROOT / "data/measurements.csv", table)
    mac = read_measurements(path, table)
    np.testing.assert_array_equal(mac.q, plain.q)
    np.testing.assert_array_equal(mac.x, plain.x)
