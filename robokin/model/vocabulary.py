"""The lists of choices and the defaults that the library and the command line share, each
defined once here.  Light on purpose (no numpy): the command line builds its ``choices`` and
help from these at start-up.  The units a file may be in are :mod:`robokin.model.units`, the
functions an expression may call :data:`robokin.model.expr.FUNCTIONS`.
"""

from __future__ import annotations

CONVENTIONS = ("standard", "modified")  # of a DH table (robokin.model.dh)
BUILTIN_ARMS = ("anthropomorphic", "prp", "rrrr", "ur5")  # robokin/model/arms/NAME.toml
LOSSES = ("linear", "huber", "soft_l1")  # of a calibration's residuals
DEFAULT_PORT = 7000  # of the live viewer (meshcat's own default)
# the DH fields and frame axes whose values are angles [rad] (robokin.model.dimensions; the others
# are lengths [m])
ANGLE_FIELDS = ("alpha", "theta", "roll", "pitch", "yaw")
# the prior's default tolerances (robokin calibrate --prior, and --params auto's candidates
# with a prior); "poorly determined" warnings are judged against them
DEFAULT_TOLERANCE_LENGTH = 1e-3  # [m]
DEFAULT_TOLERANCE_ANGLE = 1e-3  # [rad]
