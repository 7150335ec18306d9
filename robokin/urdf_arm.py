"""A serial chain of a URDF file as a calibration model, and the file written back corrected.

The chain runs from ``base`` (default: the root link) to ``tip`` (default: as ``robokin dh``
chooses); fixed joints are folded into the placements around them, continuous joints are
revolute joints without limits, a mimic joint moves with its leader (``multiplier · q +
offset``).  A placement correction of a moving joint (a follower's too) is a small
transform ``C = T(x, y, z) · R(roll, pitch, yaw)`` applied after its nominal origin,
``origin' = origin · C``; its zero offset (``offsets``) is a rotation about (or a shift
along) its axis, folded into the origin the same way.  :func:`corrected_urdf` writes the input
file with only those joints' ``<origin>`` values changed, so meshes, inertias, comments and
the layout stay exactly as they were.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robokin.errors import CalibrationError, TableError
from robokin.spatial import Array, matrix_to_rpy, rpy_to_matrix, transform
from robokin.urdf_to_dh import UrdfChain, UrdfJoint, joint_motion, read_chain

CONTINUOUS_LIMIT = math.pi  # [rad] the range continuous joints are sampled in


@dataclass(frozen=True)
class UrdfArm:
    """The chain of a URDF as the calibration sees it: joints ``q1 … qN`` in chain order.

    ``q1 … qN`` are the independent moving joints (:attr:`joints`); a mimic joint (one of
    :attr:`followers`) moves as ``multiplier · q_leader + offset`` and has no column.
    ``corrections`` maps a moving joint's name (a follower's too) to its correction ``C``
    (4×4): the arm is the file's chain with ``origin · C`` for those joints.
    """

    name: str
    chain: UrdfChain
    text: str = field(repr=False)
    source: str | None = None
    corrections: Mapping[str, Array] = field(default_factory=dict, repr=False)
    convention: str = "urdf"

    @property
    def n(self) -> int:
        return len(self.joints)

    @property
    def joints(self) -> tuple[UrdfJoint, ...]:
        """The independent joints, whose values are ``q1 … qN``."""
        return self.chain.independent

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def moving(self) -> tuple[UrdfJoint, ...]:
        """Every moving joint in chain order, followers included (each has a placement)."""
        return self.chain.joints

    @property
    def moving_names(self) -> list[str]:
        return [j.name for j in self.chain.joints]

    @property
    def followers(self) -> tuple[UrdfJoint, ...]:
        """The mimic joints of the chain (their leaders are among :attr:`joints`)."""
        return tuple(j for j in self.chain.joints if j.mimic is not None)

    @property
    def params(self) -> dict[str, float]:
        return {}

    @property
    def stem(self) -> str:
        """The input file's name without ``.urdf``."""
        return Path(self.source or self.name).name.removesuffix(".urdf")

    def limits(self) -> tuple[Array, Array]:
        """Lower and upper joint limits [rad, m]; continuous joints get ±π."""
        lower, upper = [], []
        for j in self.joints:
            lo = -CONTINUOUS_LIMIT if j.continuous or j.lower is None else j.lower
            hi = CONTINUOUS_LIMIT if j.continuous or j.upper is None else j.upper
            lower.append(lo)
            upper.append(hi)
        return np.array(lower, dtype=float), np.array(upper, dtype=float)

    def tip_poses(self, Q: Array) -> Array:
        """``(N, 4, 4)`` tip poses in the base link, from the corrected origins (a plain
        product of 4×4 matrices: the reference the tests hold the calibration to)."""
        out = np.empty((len(Q), 4, 4))
        M, b = self.chain.mimic_map()
        for k, q in enumerate(np.asarray(Q, dtype=float)):
            T = np.eye(4)
            for joint, value in zip(self.chain.joints, M @ q + b, strict=True):
                C = self.corrections.get(joint.name)
                T = T @ joint.fixed if C is None else T @ joint.fixed @ C
                T = T @ joint_motion(joint.type, joint.axis, float(value))
            out[k] = T @ self.chain.T_last_tip
        return out


def load_urdf_arm(path: str | Path, base: str | None = None, tip: str | None = None) -> UrdfArm:
    """The chain of a URDF file; raises :class:`TableError` (file and line) for bad files."""
    chain = read_chain(path, base, tip)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TableError(f"cannot read: {exc}", file=str(path)) from None
    return UrdfArm(chain.name, chain, text, str(path))


def is_urdf(model: str | Path) -> bool:
    """Whether a MODEL argument names a URDF file (rather than an arm or a table)."""
    return str(model).lower().endswith(".urdf")


# --- writing the corrected file -----------------------------------------------------------


def _number(x: float) -> str:
    return repr(float(0.0 if x == 0.0 else x))  # no "-0.0" in a file a person reads


def _origin_of(element_text: str) -> Array:
    """The 4×4 of an ``<origin …/>`` tag's xyz and rpy (missing ones are zero)."""
    values = {}
    for key in ("xyz", "rpy"):
        m = re.search(rf"\b{key}\s*=\s*([\"'])(.*?)\1", element_text)
        values[key] = [float(v) for v in m.group(2).split()] if m else [0.0, 0.0, 0.0]
    return transform(rpy_to_matrix(values["rpy"]), values["xyz"])


def _set_attribute(tag: str, key: str, value: str) -> str:
    pattern = re.compile(rf"(\b{key}\s*=\s*)([\"'])(.*?)\2")
    if pattern.search(tag):
        return pattern.sub(lambda m: f"{m.group(1)}{m.group(2)}{value}{m.group(2)}", tag, 1)
    end = tag.rstrip().removesuffix("/>").removesuffix(">")
    closing = tag[len(end) :]
    return f'{end} {key}="{value}"{closing}'


def corrected_urdf(arm: UrdfArm) -> str:
    """The input file's text with the corrected joints' ``<origin>`` values replaced."""
    text = arm.text
    for name, C in arm.corrections.items():
        start = re.search(rf"<joint\b[^>]*\bname\s*=\s*([\"']){re.escape(name)}\1[^>]*>", text)
        if start is None:
            raise CalibrationError(f"joint {name!r} not found in the file", file=arm.source)
        end = text.find("</joint>", start.end())
        body = text[start.end() : end if end >= 0 else len(text)]
        origin = re.search(r"<origin\b[^>]*?/?>", body)
        old = np.eye(4) if origin is None else _origin_of(origin.group(0))
        new = old @ C
        xyz = " ".join(_number(v) for v in new[:3, 3])
        rpy = " ".join(_number(v) for v in matrix_to_rpy(new[:3, :3]))
        if origin is None:
            tag = f'\n    <origin xyz="{xyz}" rpy="{rpy}"/>'
            text = text[: start.end()] + tag + text[start.end() :]
            continue
        tag = _set_attribute(_set_attribute(origin.group(0), "xyz", xyz), "rpy", rpy)
        at = start.end() + origin.start()
        text = text[:at] + tag + text[at + len(origin.group(0)) :]
    return text
