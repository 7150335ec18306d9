"""A calibration's set-up frames as inverse kinematics takes them: ``world`` (the base link in
the instrument frame) and ``marker`` (the measured point in the tip), each a 4×4 rigid pose,
from a mapping or from the ``frames`` of a calibration.json (see docs/ik.md, "Inverse
kinematics (robokin ik)").  Every problem is a :class:`TargetError` naming the file and line.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robokin.errors import TargetError
from robokin.model.spatial import Array, rpy_to_matrix


@dataclass(frozen=True)
class Frames:
    """A calibration's set-up frames: ``world`` (the base link in the instrument frame) and
    ``marker`` (the measured point, and frame, in the tip): 4×4 rigid poses [m]."""

    world: Array = field(repr=False)
    marker: Array = field(repr=False)


def _rigid(value: Any, what: str, file: str | None, line: int | None) -> Array:
    """A 4×4 rigid transform, or :class:`TargetError` saying what is wrong with ``value``."""
    pose = None
    if isinstance(value, Mapping):
        if "xyz" in value and "rpy" in value:
            pose = _xyz_rpy(value, what, file, line)
        if "matrix" not in value:
            if pose is None:
                raise TargetError(f"{what}: no 'matrix' (a 4×4 pose) nor 'xyz' and 'rpy'",
                                  file=file, line=line)  # fmt: skip
            return pose
        value = value["matrix"]
    try:
        T = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise TargetError(f"{what}: not a 4×4 matrix of numbers", file=file, line=line) from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise TargetError(
            f"{what}: not a 4×4 matrix of finite numbers (shape {T.shape})", file=file, line=line
        )
    R = T[:3, :3]
    off = float(np.abs(R.T @ R - np.eye(3)).max())
    if off > 1e-6 or np.linalg.det(R) < 0.0:
        raise TargetError(
            f"{what}: not a rigid transform (its rotation part is off a rotation"
            f" by {off:.1e}, determinant {np.linalg.det(R):.3g})",
            file=file,
            line=line,
        )
    if np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-12:
        raise TargetError(f"{what}: the last row must be [0, 0, 0, 1]", file=file, line=line)
    if pose is not None and np.abs(pose - T).max() > 1e-6:
        raise TargetError(f"{what}: its xyz and rpy disagree with its matrix (by"
                          f" {np.abs(pose - T).max():.1e})", file=file, line=line)  # fmt: skip
    return T


def _xyz_rpy(value: Mapping[str, Any], what: str, file: str | None, line: int | None) -> Array:
    try:
        xyz, rpy = (np.array(value[k], dtype=float) for k in ("xyz", "rpy"))
    except (TypeError, ValueError):
        raise TargetError(f"{what}: xyz and rpy must be numbers", file=file, line=line) from None
    if xyz.shape != (3,) or rpy.shape != (3,) or not np.all(np.isfinite([*xyz, *rpy])):
        raise TargetError(f"{what}: xyz and rpy must be three finite numbers each", file=file,
                          line=line)  # fmt: skip
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rpy_to_matrix(rpy), xyz
    return T


def frames_from_mapping(
    frames: Mapping[str, Any], file: str | None = None, lines: Mapping[str, int] | None = None
) -> Frames:
    """:class:`Frames` from ``{"world": …, "marker": …}``: 4×4 matrices or ``{"matrix": …}``."""
    lines = lines or {}
    if not isinstance(frames, Mapping):
        raise TargetError(
            "frames must be an object with 'world' and 'marker'",
            file=file,
            line=lines.get("frames"),
        )
    found = {}
    for name in ("world", "marker"):
        if name not in frames:
            raise TargetError(f"frames: no {name!r}", file=file, line=lines.get("frames"))
        found[name] = _rigid(frames[name], f"frames.{name}", file, lines.get(name))
    return Frames(world=found["world"], marker=found["marker"])


def read_frames(path: str | Path) -> Frames:
    """The ``frames`` of a calibration.json (nothing else of it is read)."""
    from robokin.io.measurements import read_csv_text  # the checks of any text file read

    file = str(path)
    text = read_csv_text(path, TargetError)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise TargetError(f"not JSON: {exc.msg}", file=file, line=exc.lineno) from None
    if not isinstance(data, Mapping) or "frames" not in data:
        raise TargetError("no 'frames' (the set-up frames of robokin calibrate)", file=file)
    lines = {}
    for key in ("frames", "world", "marker"):
        match = re.search(rf'"{key}"\s*:', text)
        if match:
            lines[key] = text.count("\n", 0, match.start()) + 1
    return frames_from_mapping(data["frames"], file, lines)
