"""A serial chain of a URDF file as a calibration model, and the file written back corrected.

The chain runs from ``base`` (default: the root link) to ``tip`` (default: as ``robokin dh``
chooses); fixed joints are folded into the placements around them, continuous joints are
revolute joints without limits, a mimic joint moves with its leader (``multiplier · q +
offset``).  A placement correction of a moving joint (a follower's too) is a small
transform ``C = T(x, y, z) · R(roll, pitch, yaw)`` applied after its nominal origin,
``origin' = origin · C``; its zero offset (``offsets``) is a rotation about (or a shift
along) its axis, folded into the origin the same way.  :func:`corrected_urdf` writes the input
file with only those joints' ``<origin>`` values changed, so meshes, inertias, comments and
the layout stay exactly as they were (the joints are located by XML parsers, only as
children of ``<robot>``: :mod:`robokin.urdf.edit`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robokin.errors import CalibrationError, TableError
from robokin.model.chain import Chain
from robokin.model.spatial import Array, matrix_to_rpy
from robokin.urdf.read import UrdfChain, UrdfJoint, joint_limits, read_chain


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
        return joint_limits(self.joints)

    def to_chain(self) -> Chain:
        """The arm's :class:`~robokin.model.chain.Chain` (:func:`urdf_chain`); use
        :func:`robokin.chain_of`, which keeps it while the arm lives."""
        return urdf_chain(self)

    def tip_poses(self, Q: Array) -> Array:
        """``(N, 4, 4)`` tip poses in the base link, from the corrected origins
        (:func:`robokin.fk_batch` of the arm)."""
        from robokin.kinematics.chain_kernels import chain_poses
        from robokin.model.chain import chain_of

        return chain_poses(chain_of(self), np.asarray(Q, dtype=float))


def urdf_chain(arm: UrdfArm | UrdfChain) -> Chain:
    """The :class:`~robokin.model.chain.Chain` of a URDF arm (its corrections folded into
    the placements, ``origin · C``) or of a URDF chain as read
    (:meth:`robokin.urdf.read.UrdfChain.to_chain`)."""
    if isinstance(arm, UrdfChain):
        return arm.to_chain()
    return arm.chain.to_chain(arm.corrections)


def load_urdf_arm(path: str | Path, base: str | None = None, tip: str | None = None) -> UrdfArm:
    """The chain of a URDF file; raises :class:`TableError` (file and line) for bad files."""
    chain = read_chain(path, base, tip)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TableError(f"cannot read: {exc}", file=str(path)) from None
    return UrdfArm(chain.name, chain, text, str(path))


# --- writing the corrected file -----------------------------------------------------------


def corrected_urdf(arm: UrdfArm) -> str:
    """The input file's text with the corrected joints' ``<origin>`` values replaced (or an
    ``<origin>`` added where a joint has none); every other byte stays as it was."""
    return corrected_urdf_spans(arm)[0]


def corrected_urdf_spans(arm: UrdfArm) -> tuple[str, list[tuple[int, int]]]:
    """:func:`corrected_urdf`, and the spans ``(start, end)`` of its text (byte offsets in
    UTF-8) that differ from the input's, in order (:func:`robokin.urdf.edit.set_origins`)."""
    from robokin.urdf.edit import JointOrigin, locate_joints, origin_of, set_origins

    joints = locate_joints(arm.text, arm.source)
    origins = {}
    for name, C in arm.corrections.items():
        tags = joints.get(name)
        if tags is None:
            raise CalibrationError(f"joint {name!r} not found in the file", file=arm.source)
        new = origin_of(name, tags, arm.source).matrix() @ C
        x, y, z = (float(v) for v in new[:3, 3])
        origins[name] = JointOrigin((x, y, z), matrix_to_rpy(new[:3, :3])).values()
    return set_origins(arm.text, origins, arm.source, joints)
