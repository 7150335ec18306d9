"""The unit a calibration's figures are drawn in (the PNG's and the report page's): the one
its errors read best in."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from robokin.calibration.result import CalibrationResult


def display_unit(size: float) -> tuple[str, float]:
    """The unit a length of about ``size`` [m] reads best in, and metres → that unit."""
    if size >= 1.0:
        return "m", 1.0
    return ("mm", 1e3) if size >= 1e-4 else ("µm", 1e6)


def data_unit(result: CalibrationResult) -> tuple[str, float]:
    """The unit of a calibration's figures (the plot's, the report page's): that of the
    larger RMS 3-D error, before or after; and metres → that unit."""
    return display_unit(float(np.sqrt(max(result.mse_before, result.mse_after))))
