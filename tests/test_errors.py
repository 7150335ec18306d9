"""The one error root and the ``FILE:LINE: message`` form every error prints as."""

from __future__ import annotations

import pytest

from robokin.errors import (
    CalibrationError,
    ExpressionError,
    IdentifiabilityError,
    MeasurementError,
    RobokinError,
    TableError,
    UsageError,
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
