"""Units a file's numbers may be in, each with its size in SI units.  Light on purpose (no
numpy): the command line builds its ``choices`` from these at start-up."""

from __future__ import annotations

import math

LENGTH_UNITS = {"m": 1.0, "mm": 1e-3}  # [m] per unit
ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}  # [rad] per unit
