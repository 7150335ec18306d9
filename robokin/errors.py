"""Exceptions raised by robokin, rooted at one base class.

Every exception carries where the problem is (``file``, ``line``) and, where there is one,
the offending ``value``, so that the command line can print one line of the form
``FILE:LINE: what is wrong`` and a library user can inspect the attributes.

Messages speak of the library's own arguments (``f_scale must be positive``, ``with
fix=…``); ``arguments`` lists the ones a message names, and the command line writes each as
its option (``--f-scale must be positive``, ``with --fix``; see :mod:`robokin.cli.common`).
"""

from __future__ import annotations

from typing import Any


class RobokinError(Exception):
    """Base class of every error robokin raises on bad input.

    ``message``: what is wrong; ``file``, ``line``: where (None when not known or not a
    file); ``value``: the offending value, where there is one; ``arguments``: the names of
    the function arguments the message speaks of, as the message writes them: at its start
    (``f_scale must be positive``) or as keywords (``fix=…``, ``reduce=True``,
    ``units='mm'``).  ``str(error)`` is ``FILE:LINE: message``.
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        line: int | None = None,
        value: Any = None,
        arguments: tuple[str, ...] = (),
    ) -> None:
        super().__init__(message)
        self.message = message
        self.file = file
        self.line = line
        self.value = value
        self.arguments = arguments

    def located(self, file: str | None = None, line: int | None = None) -> RobokinError:
        """Fill in the location where it is not known yet; returns ``self``."""
        if self.file is None:
            self.file = file
        if self.line is None:
            self.line = line
        return self

    def __str__(self) -> str:
        where = ""
        if self.file is not None:
            where = f"{self.file}:{self.line}: " if self.line is not None else f"{self.file}: "
        return f"{where}{self.message}"


class TableError(RobokinError):
    """A DH table file or table value is malformed."""


class ExpressionError(TableError):
    """An expression in a table cannot be parsed or evaluated."""


class MeasurementError(RobokinError):
    """A measurements CSV file is malformed or does not fit the arm."""


class CalibrationError(RobokinError):
    """A calibration cannot be carried out as asked."""


class IdentifiabilityError(CalibrationError):
    """The poses cannot tell some parameters apart.

    ``combinations`` lists the unidentifiable groups as dictionaries (the ``to_dict()`` of
    :class:`robokin.calibration.identifiability.Unidentifiable`).
    """

    def __init__(self, message: str, combinations: list[dict[str, Any]], **kwargs: Any) -> None:
        super().__init__(message, **kwargs)
        self.combinations = combinations


class ViewError(RobokinError):
    """The viewer cannot be started or written as asked."""


class MatrixError(RobokinError):
    """A matrix file to check (``robokin fk --check``) is malformed."""


class KinematicsFileError(RobokinError):
    """A robot's own kinematics file (a UR kinematics YAML) is malformed."""


class TargetError(RobokinError):
    """A targets file, a calibration's frames or an inverse kinematics input is malformed."""


class OutputSetError(RobokinError):
    """An output folder is in use by another run, or holds the files of several runs."""


class InternalError(RobokinError):
    """robokin broke its own promise (a written model that does not predict what was fitted):
    a defect to report, not bad input.  The command line exits with status 3 for it."""

    exit_status = 3
