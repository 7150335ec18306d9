"""``robokin simulate`` and ``robokin calibrate`` end to end, and their bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import robokin
from robokin.cli import main
from robokin.io.measurements import Measurements, write_measurements
from robokin.urdf.write import to_urdf

ROOT = Path(__file__).resolve().parents[1]


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    status = main(list(argv))
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def test_simulate_then_calibrate_writes_the_five_outputs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    csv = tmp_path / "m.csv"
    status, out, _ = _run(capsys, "simulate", "prp", "-n", "300", "--noise", "0.001",
                          "--set", "l1=0.31,l2=0.39", "--seed", "3", "-o", str(csv))  # fmt: skip
    assert status == 0 and "300 samples" in out
    nominal_urdf = (ROOT / "urdf" / "prp.urdf").read_bytes()
    nominal_toml = (ROOT / "robokin" / "model" / "arms" / "prp.toml").read_bytes()
    out_dir = tmp_path / "out"
    status, out, err = _run(capsys, "calibrate", "prp", str(csv), "--out-dir", str(out_dir))
    assert status == 0, err
    assert "l1 = 0.31" in out and "l2 = 0.39" in out
    names = sorted(p.name for p in out_dir.iterdir())
    assert names == ["calibration.html", "calibration.json", "calibration.png",
                     "prp_calibrated.toml", "prp_calibrated.urdf"]  # fmt: skip
    data = json.loads((out_dir / "calibration.json").read_text())
    assert data["arm"] == "prp" and data["n_samples"] == 300
    assert data["params"]["l1"]["estimate"] == pytest.approx(0.31, abs=5e-4)
    assert data["params"]["l3"]["ci95"][0] < 0.2 < data["params"]["l3"]["ci95"][1]
    assert (out_dir / "calibration.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    page = (out_dir / "calibration.html").read_text()  # the report, with every fitted name
    assert page.startswith("<!DOCTYPE html>") and page.count("<svg") == 3  # no candidates
    assert all(f'<tr data-name="{name}">' in page for name in ("l1", "l2", "l3"))
    calibrated = robokin.load_table(out_dir / "prp_calibrated.toml")
    assert calibrated.params["l1"] == data["params"]["l1"]["estimate"]
    assert "robokin calibrate" in (out_dir / "prp_calibrated.toml").read_text().splitlines()[1]
    # the URDF is generated from the calibrated table, not patched
    assert (out_dir / "prp_calibrated.urdf").read_text() == to_urdf(calibrated)
    # the nominal model is untouched
    assert (ROOT / "urdf" / "prp.urdf").read_bytes() == nominal_urdf
    assert (ROOT / "robokin" / "model" / "arms" / "prp.toml").read_bytes() == nominal_toml
    assert not [p for p in out_dir.iterdir() if p.name.startswith(".")]


def test_calibrate_json_option_prints_the_report(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = str(ROOT / "data/measurements.csv")
    status, out, _ = _run(capsys, "calibrate", "anthropomorphic", data,
                          "--out-dir", str(tmp_path), "--json", "--holdout", "0.2")  # fmt: skip
    assert status == 0
    printed = json.loads(out)
    assert printed == json.loads((tmp_path / "calibration.json").read_text())
    assert printed["n_holdout"] == 100 and printed["rmse_holdout"] > 0


def _planar_csv(path: Path) -> None:
    table = robokin.load_table("anthropomorphic")
    rng = np.random.default_rng(0)
    Q = rng.uniform(-3, 3, size=(100, 3))
    Q[:, 2] = 0.0
    X = robokin.fk_batch(table, Q)[:, :3, 3] + rng.normal(0, 0.001, (100, 3))
    write_measurements(Measurements(np.arange(100), Q, X), path)


def test_unidentifiable_parameters_stop_with_status_2_and_the_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    csv = tmp_path / "planar.csv"
    _planar_csv(csv)
    out_dir = tmp_path / "out"
    status, out, err = _run(
        capsys, "calibrate", "anthropomorphic", str(csv), "--out-dir", str(out_dir)
    )
    assert status == 2
    assert err.count("\n") == 1
    assert "l2 and l3 cannot be told apart" in err and "only l2 + l3 is identifiable" in err
    assert not out_dir.exists() and out == ""
    status, out, err = _run(capsys, "calibrate", "anthropomorphic", str(csv), "--fix", "l3",
                            "--out-dir", str(out_dir))  # fmt: skip
    assert status == 0, err
    assert set(json.loads((out_dir / "calibration.json").read_text())["params"]) == {"l1", "l2"}


@pytest.mark.parametrize(
    "argv, message",
    [
        (["simulate", "anthropomorphic", "-n", "10", "--noise", "0.1", "--set", "l7=1", "-o", "X"],
         "unknown parameter 'l7'"),
        (["simulate", "anthropomorphic", "-n", "10", "--noise", "0.1", "--set", "l1", "-o", "X"],
         "NAME=VALUE"),
        (["simulate", "anthropomorphic", "-n", "0", "--noise", "0.1", "-o", "X"], "-n"),
        (["simulate", "anthropomorphic", "-n", "10", "--noise", "-1", "-o", "X"], "--noise"),
        (["simulate", "anthropomorphic", "-n", "ten", "--noise", "0.1", "-o", "X"], "invalid int"),
        (["calibrate", "anthropomorphic", "DATA", "--params", "l1,l9", "--out-dir", "X"],
         "unknown parameter 'l9'"),
        (["calibrate", "anthropomorphic", "DATA", "--loss", "cauchy", "--out-dir", "X"],
         "invalid choice"),
        (["calibrate", "anthropomorphic", "DATA", "--holdout", "2", "--out-dir", "X"],
         "--holdout"),
        (["calibrate", "anthropomorphic", "DATA", "--fix", "l9", "--out-dir", "X"], "--fix l9"),
        (["calibrate", "anthropomorphic", "DATA", "--params", "l1,l2,l1", "--out-dir", "X"],
         "listed twice"),
        (["calibrate", "anthropomorphic", "DATA", "--fix", "l1,l2,l3", "--out-dir", "X"],
         "nothing to fit"),
        (["calibrate", "anthropomorphic", "DATA", "--params", "joint4.a", "--out-dir", "X"],
         "joints 1 to 3"),
        (["calibrate", "rrrr", "DATA", "--out-dir", "X"], "4 joints"),
        (["simulate", "anthropomorphic", "-n", "10", "--noise", "inf", "-o", "X"], "--noise"),
        (["simulate", "anthropomorphic", "-n", "10", "--noise", "0", "--outliers", "0.5",
          "--outlier-size", "nan", "-o", "X"], "--outlier-size"),
        (["simulate", "anthropomorphic", "-n", "10", "--noise", "0", "--seed", "-1", "-o", "X"],
         "--seed"),
        (["simulate", "anthropomorphic", "-n", str(10**12), "--noise", "0", "-o", "X"],
         "GiB; this machine has"),
        (["simulate", "anthropomorphic", "-n", str(10**9), "--noise", "0", "-o", "X"],
         "GiB; this machine has"),
        (["calibrate", "anthropomorphic", "DATA", "--loss", "huber", "--f-scale", "nan",
          "--out-dir", "X"], "--f-scale"),
        (["calibrate", "anthropomorphic", "DATA", "--loss", "huber", "--f-scale", "-1",
          "--out-dir", "X"], "--f-scale"),
        (["calibrate", "anthropomorphic", "DATA", "--holdout", "0.2", "--seed", "-3",
          "--out-dir", "X"], "--seed"),
    ],
)  # fmt: skip
def test_bad_options_give_status_2_one_line_and_write_nothing(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "target"
    argv = [str(target) if a == "X" else str(ROOT / "data/measurements.csv") if a == "DATA" else a
            for a in argv]  # fmt: skip
    status, _, err = _run(capsys, *argv)
    assert status == 2
    assert err.startswith("robokin: error: ") and err.count("\n") == 1, err
    assert message in err
    assert not target.exists()


def test_a_blocked_output_leaves_the_out_dir_as_it_was(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    (out / "calibration.html").mkdir(parents=True)  # the last of the five outputs
    status, _, err = _run(capsys, "calibrate", "anthropomorphic",
                          str(ROOT / "data/measurements.csv"), "--out-dir", str(out))  # fmt: skip
    assert status == 2
    assert (
        err
        == f"robokin: error: {out / 'calibration.html'}: is a folder; cannot write a file there\n"
    )
    assert sorted(p.name for p in out.iterdir()) == ["calibration.html"]


def test_noise_free_measurements_calibrate(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    data, out = tmp_path / "exact.csv", tmp_path / "out"
    assert _run(capsys, "simulate", "anthropomorphic", "-n", "30", "--noise", "0", "-o",
                str(data))[0] == 0  # fmt: skip
    status, _, err = _run(capsys, "calibrate", "anthropomorphic", str(data), "--out-dir", str(out))
    assert (status, err) == (0, "")
    report = json.loads((out / "calibration.json").read_text())
    assert report["correlation"]["matrix"][0][0] == pytest.approx(1.0)


def test_calibrating_never_overwrites_the_nominal_table(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # a table named "arm" kept as arm_calibrated.toml, calibrated into its own folder
    table = tmp_path / "arm_calibrated.toml"
    text = (ROOT / "robokin/model/arms/anthropomorphic.toml").read_text()
    table.write_text(text.replace('name = "anthropomorphic"', 'name = "arm"'))
    before = table.read_text()
    status, _, err = _run(capsys, "calibrate", str(table), str(ROOT / "data/measurements.csv"),
                          "--out-dir", str(tmp_path))  # fmt: skip
    assert status == 2
    message = "is also an input: writing it would destroy that input; choose another output"
    assert err == f"robokin: error: {table}: {message}\n"
    assert table.read_text() == before
    # nor the measurements file: calibration.json in the folder the outputs go to
    data = tmp_path / "calibration.json"
    data.write_text((ROOT / "data/measurements.csv").read_text())
    status, _, err = _run(capsys, "calibrate", "anthropomorphic", str(data),
                          "--out-dir", str(tmp_path))  # fmt: skip
    assert status == 2 and message in err and err.count("\n") == 1, err
    assert data.read_text() == (ROOT / "data/measurements.csv").read_text()
    data.unlink()
    assert [p.name for p in tmp_path.iterdir()] == ["arm_calibrated.toml"]


def test_too_few_samples_and_a_fitted_parameter_in_a_tool_rotation_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    csv = tmp_path / "one.csv"
    csv.write_text("index,q1,q2,q3,x,y,z\n0,0.1,0.2,0.3,1.0,2.0,3.0\n")
    out_dir = tmp_path / "out"
    status, _, err = _run(capsys, "calibrate", "anthropomorphic", str(csv), "--params",
                          "l1,l2,l3,tool.x", "--out-dir", str(out_dir))  # fmt: skip
    assert status == 2 and err.count("\n") == 1 and "too few to fit 4 parameters" in err, err
    text = (ROOT / "robokin/model/arms/anthropomorphic.toml").read_text()
    table = tmp_path / "tilted.toml"
    table.write_text(
        text.replace("[[joints]]", '[tool]\nrpy = [0.0, "l3 / 10", 0.0]\n\n[[joints]]', 1)
    )
    assert not out_dir.exists()
    # a tool rotation that depends on a fitted parameter is fitted with it
    status, _, err = _run(capsys, "calibrate", str(table), str(ROOT / "data/measurements.csv"),
                          "--out-dir", str(out_dir), "--json")  # fmt: skip
    assert status == 0, err
    fitted = json.loads((out_dir / "calibration.json").read_text())["params"]
    calibrated = robokin.load_table(out_dir / "anthropomorphic_calibrated.toml")
    assert calibrated.tool.rpy[1].evaluate(calibrated.params) == fitted["l3"]["estimate"] / 10


@pytest.mark.parametrize("separator", ["\x1c", "\x1f"])
def test_a_cell_with_an_information_separator_stops_calibrate_at_its_line(
    separator: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # numpy's reader took these bytes for space around a number and calibrated anyway
    lines = (ROOT / "data/measurements.csv").read_text().splitlines()
    lines[5] += separator
    csv, out = tmp_path / "m.csv", tmp_path / "out"
    csv.write_text("\n".join(lines) + "\n")
    status, stdout, err = _run(capsys, "calibrate", "anthropomorphic", str(csv), "--out-dir",
                               str(out))  # fmt: skip
    assert status == 2 and stdout == ""
    assert err.startswith(f"robokin: error: {csv}:6: column z: ") and err.count("\n") == 1, err
    assert "is not a number" in err
    assert not out.exists()
