"""robokin: DH tables → URDF → Pinocchio kinematics, calibration and meshcat views.

Conventions used throughout:

- Standard DH (Siciliano / Spong) or modified DH (Craig), as each table declares.
- Poses are 4×4 numpy arrays; ``T_a_b`` is the pose of frame b in frame a, and Pinocchio's
  ``oMf`` (placement of frame f in the world ``o``) is ``T_base_f`` here.  Batches of poses are
  ``(N, 4, 4)`` arrays.
- Units are metres and radians (REP 103).

``import robokin`` loads neither meshcat nor matplotlib; the viewer and the plots import them
when used.  Each public name is imported on first use, and under ``TYPE_CHECKING`` for mypy
and editors, which so see its signature (docs/python-api.md, docs/api.md).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# Public name -> module.  Loaded on first use (PEP 562), so that ``import robokin`` and
# ``robokin fk`` do not pay for scipy, and never for meshcat or matplotlib.
_EXPORTS = {
    "BUILTIN_ARMS": "robokin.model.vocabulary",
    "CalibrationError": "robokin.errors",
    "CalibrationOptions": "robokin.calibration.options",
    "CalibrationResult": "robokin.calibration.result",
    "Chain": "robokin.model.chain",
    "DHRow": "robokin.model.dh",
    "ExpressionError": "robokin.errors",
    "IKResult": "robokin.inverse.solve",
    "IdentifiabilityError": "robokin.errors",
    "Joint": "robokin.model.dh",
    "MeasurementError": "robokin.errors",
    "Measurements": "robokin.io.measurements",
    "Offset": "robokin.model.dh",
    "PosePlan": "robokin.plan.poses",
    "RobokinError": "robokin.errors",
    "Table": "robokin.model.dh",
    "TableError": "robokin.errors",
    "TargetError": "robokin.errors",
    "build_model": "robokin.kinematics.reference",
    "calibrate": "robokin.calibration.pipeline",
    "chain_of": "robokin.model.chain",
    "dump_table": "robokin.model.tables",
    "fk": "robokin.kinematics.reference",
    "fk_batch": "robokin.kinematics.batch",
    "ik": "robokin.inverse.solve",
    "frame_placements": "robokin.kinematics.reference",
    "jacobian": "robokin.kinematics.reference",
    "load": "robokin.api",
    "load_table": "robokin.model.tables",
    "parse_table": "robokin.model.tables",
    "plan_poses": "robokin.plan.poses",
    "read_measurements": "robokin.io.measurements",
    "save_table": "robokin.model.tables",
    "to_urdf": "robokin.urdf.write",
    "write_urdf": "robokin.urdf.write",
}

__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:  # what mypy and editors see: the names below, with their signatures
    from robokin.api import load as load
    from robokin.calibration.options import CalibrationOptions as CalibrationOptions
    from robokin.calibration.pipeline import calibrate as calibrate
    from robokin.calibration.result import CalibrationResult as CalibrationResult
    from robokin.errors import CalibrationError as CalibrationError
    from robokin.errors import ExpressionError as ExpressionError
    from robokin.errors import IdentifiabilityError as IdentifiabilityError
    from robokin.errors import MeasurementError as MeasurementError
    from robokin.errors import RobokinError as RobokinError
    from robokin.errors import TableError as TableError
    from robokin.errors import TargetError as TargetError
    from robokin.inverse.solve import IKResult as IKResult
    from robokin.inverse.solve import ik as ik
    from robokin.io.measurements import Measurements as Measurements
    from robokin.io.measurements import read_measurements as read_measurements
    from robokin.kinematics.batch import fk_batch as fk_batch
    from robokin.kinematics.reference import build_model as build_model
    from robokin.kinematics.reference import fk as fk
    from robokin.kinematics.reference import frame_placements as frame_placements
    from robokin.kinematics.reference import jacobian as jacobian
    from robokin.model.chain import Chain as Chain
    from robokin.model.chain import chain_of as chain_of
    from robokin.model.dh import DHRow as DHRow
    from robokin.model.dh import Joint as Joint
    from robokin.model.dh import Offset as Offset
    from robokin.model.dh import Table as Table
    from robokin.model.tables import dump_table as dump_table
    from robokin.model.tables import load_table as load_table
    from robokin.model.tables import parse_table as parse_table
    from robokin.model.tables import save_table as save_table
    from robokin.model.vocabulary import BUILTIN_ARMS as BUILTIN_ARMS
    from robokin.plan.poses import PosePlan as PosePlan
    from robokin.plan.poses import plan_poses as plan_poses
    from robokin.urdf.write import to_urdf as to_urdf
    from robokin.urdf.write import write_urdf as write_urdf

    __version__: str  # the installed package's version ("unknown" in a source tree)


def _load(name: str) -> Any:
    """A public name's value, imported on first use and kept (PEP 562's module ``__getattr__``)."""
    if name == "__version__":  # from the installed package's metadata, read when asked for
        from importlib.metadata import PackageNotFoundError, version

        try:
            value = version("robokin")
        except PackageNotFoundError:  # a source tree that is not installed
            value = "unknown"
        globals()[name] = value
        return value
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'robokin' has no attribute {name!r}")


if not TYPE_CHECKING:  # mypy sees the imports above, so that a misspelt name is an error there
    __getattr__ = _load


def __dir__() -> list[str]:
    return list(__all__)  # the API only, not this module's own imports
