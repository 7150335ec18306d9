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

from __future__ import annotations

import importlib
from typing import Any

# Public name -> module.  Loaded on first use (PEP 562), so that ``import robokin`` and
# ``robokin fk`` do not pay for scipy, and never for meshcat or matplotlib.
_EXPORTS = {
    "BUILTIN_ARMS": "robokin.model.vocabulary",
    "CalibrationError": "robokin.errors",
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


def __getattr__(name: str) -> Any:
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


def __dir__() -> list[str]:
    return list(__all__)  # the API only, not this module's own imports
