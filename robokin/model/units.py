"""Units a file's numbers may be in, each with its size in SI units.  Light on purpose (no
numpy): the command line builds its ``choices`` from these at start-up."""

from __future__ import annotations

import math

LENGTH_UNITS = {"m": 1.0, "mm": 1e-3}  # [m] per unit
ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}  # [rad] per unit
# [m, rad] the largest length or angle a table's or a URDF's geometry can mean: beyond it the
# kinematics overflow, far from any arm
LARGEST = 1e6


def beyond_any_arm(said: str) -> str:
    """The message that a value is beyond :data:`LARGEST`, after ``said`` (which names it)."""
    return f"{said} beyond {LARGEST:g} (in metres or radians: no arm)"


def format_length(value: float) -> str:
    """A length [m] in the unit that suits its size (m, mm or µm), as robokin prints one."""
    size = abs(value)
    if size >= 0.1 or size == 0.0:
        return f"{value:.4g} m" if size >= 10 else f"{value * 1e3:.4g} mm"
    if size >= 1e-4:
        return f"{value * 1e3:.3g} mm"
    return f"{value * 1e6:.3g} µm"
