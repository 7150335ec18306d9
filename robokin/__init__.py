"""robokin: DH tables → URDF → Pinocchio kinematics, calibration and meshcat views.

Conventions used throughout:

- Standard DH (Siciliano / Spong) or modified DH (Craig), as each table declares.
- Poses are 4×4 numpy arrays; ``T_a_b`` is the pose of frame b in frame a, and Pinocchio's
  ``oMf`` (placement of frame f in the world ``o``) is ``T_base_f`` here.  Batches of poses are
  ``(N, 4, 4)`` arrays.
- Units are metres and radians (REP 103).

``import robokin`` loads neither meshcat nor matplotlib; the viewer and the plots import them
when used.
"""

from robokin.batch import fk_batch
from robokin.calibration import CalibrationResult, calibrate
from robokin.dh import DHRow, Joint, Offset, Table
from robokin.errors import (
    CalibrationError,
    ExpressionError,
    IdentifiabilityError,
    MeasurementError,
    RobokinError,
    TableError,
)
from robokin.kinematics import build_model, fk, frame_placements, jacobian
from robokin.measurements import Measurements, read_measurements
from robokin.tables import BUILTIN_ARMS, dump_table, load_table, parse_table, save_table
from robokin.urdf import to_urdf, write_urdf

__all__ = [
    "BUILTIN_ARMS",
    "CalibrationError",
    "CalibrationResult",
    "DHRow",
    "ExpressionError",
    "IdentifiabilityError",
    "Joint",
    "MeasurementError",
    "Measurements",
    "Offset",
    "RobokinError",
    "Table",
    "TableError",
    "build_model",
    "calibrate",
    "dump_table",
    "fk",
    "fk_batch",
    "frame_placements",
    "jacobian",
    "load_table",
    "parse_table",
    "read_measurements",
    "save_table",
    "to_urdf",
    "write_urdf",
]
