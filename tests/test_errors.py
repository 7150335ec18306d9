"""The one error root and the ``FILE:LINE: message`` form every error prints as."""

from __future__ import annotations

from pathlib import Path

import pytest

from robokin.cli.common import UsageError, in_options
from robokin.errors import (
    CalibrationError,
    ExpressionError,
    IdentifiabilityError,
    MeasurementError,
    RobokinError,
    TableError,
)


def test_every_error_is_a_robokin_error() -> None:
    for kind in (TableError, ExpressionError, MeasurementError, CalibrationError, UsageError):
        assert issubclass(kind, RobokinError)
    assert issubclass(ExpressionError, TableError)
    assert issubclass(IdentifiabilityError, CalibrationError)


@pytest.mark.parametrize(
    ("file", "line", "shown"),
    [
        ("arm.toml", 7, "arm.toml:7: bad value"),
        ("arm.toml", None, "arm.toml: bad value"),
        (None, None, "bad value"),
    ],
)
def test_the_message_names_file_and_line(file, line, shown) -> None:
    error = TableError("bad value", file=file, line=line, value=3)
    assert str(error) == shown
    assert (error.message, error.file, error.line, error.value) == ("bad value", file, line, 3)


def test_located_fills_only_what_is_unknown() -> None:
    error = TableError("bad", line=4)
    assert error.located(file="a.toml", line=9) is error
    assert (error.file, error.line) == ("a.toml", 4)
    assert str(error.located(file="b.toml")) == "a.toml:4: bad"


# --- the library speaks in arguments, the command line in options -----------------------

ROOT = Path(__file__).resolve().parents[1]
DATA = str(ROOT / "data" / "measurements.csv")
RRRR = str(ROOT / "urdf" / "rrrr.urdf")


def _library(call: str) -> RobokinError:
    """The error of one library call, by name."""
    from robokin.calibration.pipeline import calibrate
    from robokin.io.measurements import read_measurements
    from robokin.model.tables import load_table
    from robokin.urdf.read import read_chain

    table = load_table("anthropomorphic")
    calls = {
        "f_scale": lambda: calibrate(table, read_measurements(DATA, table), loss="huber",
                                     f_scale=-1.0),
        "holdout": lambda: calibrate(table, read_measurements(DATA, table), holdout=2.0),
        "fix": lambda: calibrate(table, read_measurements(DATA, table), fix=["l9"]),
        "tip": lambda: read_chain(RRRR, tip="nope"),
        "base": lambda: read_chain(RRRR, base="tool0", tip="base_link"),
    }  # fmt: skip
    with pytest.raises(RobokinError) as info:
        calls[call]()
    return info.value


@pytest.mark.parametrize(
    ("call", "library", "argv", "command_line"),
    [
        ("f_scale", "f_scale must be positive and finite, got -1.0",
         ["calibrate", "anthropomorphic", DATA, "--loss", "huber", "--f-scale", "-1"],
         "--f-scale must be positive and finite, got -1.0"),
        ("holdout", "holdout must be a fraction between 0 and 1, got 2.0",
         ["calibrate", "anthropomorphic", DATA, "--holdout", "2"],
         "--holdout must be a fraction between 0 and 1, got 2.0"),
        ("fix", "fix='l9': not among the fitted parameters",
         ["calibrate", "anthropomorphic", DATA, "--fix", "l9"],
         "--fix l9: not among the fitted parameters"),
        ("tip", "tip: no link 'nope' (links:", ["dh", RRRR, "--tip", "nope"],
         "--tip: no link 'nope' (links:"),
        ("base", "tip='base_link' is not below base='tool0'",
         ["dh", RRRR, "--base", "tool0", "--tip", "base_link"],
         "--tip base_link is not below --base tool0"),
    ],
)  # fmt: skip
def test_the_library_names_the_argument_and_the_command_line_the_option(
    call: str, library: str, argv: list[str], command_line: str, tmp_path: Path, capsys
) -> None:
    from robokin.cli import main

    error = _library(call)
    assert error.message.startswith(library) and "--" not in error.message
    assert call in error.arguments
    out = tmp_path / "out"
    status = main([*argv, *(["--out-dir", str(out)] if argv[0] == "calibrate" else [])])
    err = capsys.readouterr().err
    assert status == 2 and len(err.splitlines()) == 1
    assert err.startswith("robokin: error: ") and f": {command_line}" in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("message", "arguments", "shown"),
    [
        ("f_scale must be positive", ("f_scale",), "--f-scale must be positive"),
        ("l2 and l3 cannot be told apart (fix parameters at their nominal values with fix=…,"
         " or let reduce=True drop them)", ("fix", "reduce"),
         "l2 and l3 cannot be told apart (fix parameters at their nominal values with --fix,"
         " or let --reduce drop them)"),
        ("they span 3 km: are they in millimetres? (units='mm')", ("units",),
         "they span 3 km: are they in millimetres? (--units mm)"),
        ("holdout=0.01 leaves no samples", ("holdout",), "--holdout 0.01 leaves no samples"),
        ("tip='a b' is not below base='r'", ("tip", "base"), "--tip 'a b' is not below --base r"),
        ("markers=… are 3 values each", ("markers",), "--marker are 3 values each"),
        # only what the error lists is rewritten, and only as an argument
        ("fix l1 with fix=…", (), "fix l1 with fix=…"),
        ("seed=3 and seeds", ("seed",), "--seed 3 and seeds"),
        ("the tip must be below the base", ("tip", "base"), "the tip must be below the base"),
    ],
)  # fmt: skip
def test_in_options_rewrites_the_arguments_an_error_names(message, arguments, shown) -> None:
    error = TableError(message, file="a.urdf", line=3, arguments=arguments)
    assert in_options(error) == f"a.urdf:3: {shown}"
    assert str(error) == f"a.urdf:3: {message}"  # the library's own text is left as it is


def test_the_calibration_hints_name_arguments_and_the_command_line_shows_options() -> None:
    # The hints of a stopped calibration (units, fix/reduce) speak of the library's arguments; the
    # command line shows the same hints as its options (docs/calibration.md, "Calibrating a real
    # arm").
    import dataclasses

    import numpy as np

    from robokin.calibration.pipeline import calibrate
    from robokin.calibration.simulation import simulate
    from robokin.errors import IdentifiabilityError
    from robokin.model.tables import load_table

    table = load_table("anthropomorphic")
    data = simulate(table, 200, 0.001, seed=4)
    in_mm = dataclasses.replace(data, x=data.x * 1000.0)
    with pytest.raises(RobokinError) as info:
        calibrate(table, in_mm)
    assert "(units='mm')" in info.value.message and "--" not in info.value.message
    assert in_options(info.value).endswith("are they in millimetres? (--units mm)")
    planar = dataclasses.replace(data, q=np.column_stack([data.q[:, :2], np.zeros(200)]))
    with pytest.raises(IdentifiabilityError) as info:
        calibrate(table, planar)
    message = info.value.message
    assert "with fix=…, or let reduce=True drop them" in message and "--" not in message
    assert in_options(info.value).endswith("with --fix, or let --reduce drop them)")
