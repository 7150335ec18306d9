"""Universal Robots' kinematics file: the ``default_kinematics.yaml`` of ``ur_description``.

``ur_calibration`` extracts it from a robot's controller, and ``ur_description``'s xacro writes
each section's values into one joint's origin, ``<origin xyz="${x} ${y} ${z}" rpy="${roll}
${pitch} ${yaw}">``::

    kinematics:
      shoulder:  {x: …, y: …, z: …, roll: …, pitch: …, yaw: …}   # shoulder_pan_joint
      upper_arm: {…}                                            # shoulder_lift_joint
      forearm:   {…}                                            # elbow_joint
      wrist_1:   {…}                                            # wrist_1_joint
      wrist_2:   {…}                                            # wrist_2_joint
      wrist_3:   {…}                                            # wrist_3_joint
      hash: calib_…

Lengths are metres, angles radians.  :func:`ur_kinematics_of_urdf` reads one from a (calibrated)
URDF, :func:`apply_ur_kinematics` writes one into a URDF (docs/calibration.md, "UR kinematics"). The
file is read and written with PyYAML; errors name the file and line.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from robokin.errors import KinematicsFileError
from robokin.io.files import MiB, read_input
from robokin.urdf.edit import JointOrigin, joint_origins, set_hardware_param, set_joint_origins

# The file's sections and the joints whose <origin> they are, in chain order.
SECTIONS = {
    "shoulder": "shoulder_pan_joint",
    "upper_arm": "shoulder_lift_joint",
    "forearm": "elbow_joint",
    "wrist_1": "wrist_1_joint",
    "wrist_2": "wrist_2_joint",
    "wrist_3": "wrist_3_joint",
}
KEYS = ("x", "y", "z", "roll", "pitch", "yaw")  # the values of a section: xyz [m], rpy [rad]
FILE_LIMIT = MiB  # [bytes] the largest kinematics file read; a real one is 640 bytes


@dataclass(frozen=True)
class UrKinematics:
    """The six joints' origins by joint name (in :data:`SECTIONS` order) and the file's
    ``hash``, which ``ur_description`` passes to the driver to check it has the robot's own."""

    origins: Mapping[str, JointOrigin]
    hash: str

    def to_dict(self) -> dict[str, Any]:
        """The file's content, as PyYAML writes it."""
        sections: dict[str, Any] = {}
        for section, joint in SECTIONS.items():
            o = self.origins[joint]
            sections[section] = dict(zip(KEYS, (*o.xyz, *o.rpy), strict=True))
        sections["hash"] = self.hash
        return {"kinematics": sections}

    def to_yaml(self) -> str:
        """The file's text (numbers in full: PyYAML writes a float's ``repr``)."""
        import yaml

        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=False)


def kinematics_hash(origins: Mapping[str, JointOrigin]) -> str:
    """``calib_`` and a 64-bit digest of the 36 values (as ``ur_calibration`` names its
    files' hashes): the same values give the same hash, any changed value another."""
    values = [v + 0.0 for joint in SECTIONS.values() for v in (*origins[joint].xyz,
              *origins[joint].rpy)]  # fmt: skip
    digest = hashlib.sha256(" ".join(map(repr, values)).encode("ascii")).digest()
    return f"calib_{int.from_bytes(digest[:8], 'big')}"


def ur_kinematics_of_urdf(text: str, source: str | None = None) -> UrKinematics:
    """The kinematics file of a UR URDF: its six joints' ``<origin>`` values as written; a
    URDF lacking one of them raises :class:`robokin.TableError` naming it."""
    origins = joint_origins(text, SECTIONS.values(), source)
    return UrKinematics(origins, kinematics_hash(origins))


HASH_PARAM = "kinematics/hash"  # the driver's parameter that holds the file's hash


def apply_ur_kinematics(text: str, kinematics: UrKinematics, source: str | None = None) -> str:
    """The URDF ``text`` with its six joints' origins set to ``kinematics``, and the hash in
    a ``<ros2_control>`` block's ``<param name="kinematics/hash">`` (which the driver checks
    against the robot's) where there is one, as ``ur_description``'s xacro substitutes the
    file; nothing else in the text changes."""
    text = set_joint_origins(text, kinematics.origins, source)
    return set_hardware_param(text, HASH_PARAM, kinematics.hash, source)


def read_ur_kinematics(path: str | Path) -> UrKinematics:
    """A kinematics file; raises :class:`KinematicsFileError` with its line where it is
    malformed (not YAML, not a mapping, a section or value missing or unknown, not a
    number)."""
    data = read_input(path, limit=FILE_LIMIT, error_class=KinematicsFileError)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise KinematicsFileError(f"not UTF-8 text ({exc.reason})", file=str(path)) from None
    return parse_ur_kinematics(text, str(path))


def parse_ur_kinematics(text: str, source: str | None = None) -> UrKinematics:
    """A kinematics file's text (see :func:`read_ur_kinematics`)."""
    import yaml

    try:
        loader = yaml.SafeLoader(text)  # its reader refuses control characters at once
    except yaml.reader.ReaderError as exc:  # str(exc) is two lines, and has no line number
        at = text.count("\n", 0, exc.position) + 1
        raise KinematicsFileError(f"not YAML: character U+{exc.character:04X}: {exc.reason}",
                                  file=source, line=at) from None  # fmt: skip
    try:
        root = loader.get_single_node()
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = None if mark is None else mark.line + 1
        raise KinematicsFileError(f"not YAML: {exc.problem or exc}", file=source,
                                  line=line) from None  # fmt: skip
    except yaml.YAMLError as exc:
        raise KinematicsFileError(f"not YAML: {exc}", file=source) from None
    finally:
        loader.dispose()
    if root is None:
        raise KinematicsFileError("is empty; expected a 'kinematics' mapping", file=source)
    top = _mapping(root, "the file", source)
    kinematics = _mapping(_entry(top, "kinematics", root, source), "kinematics", source)
    _known(kinematics, (*SECTIONS, "hash"), "kinematics", source)
    origins = {}
    for section, joint in SECTIONS.items():
        node = _entry(kinematics, section, top["kinematics"][0], source)
        values = _mapping(node, f"kinematics.{section}", source)
        _known(values, KEYS, f"kinematics.{section}", source)
        where = kinematics[section][0]  # a missing value: the section's line
        numbers = [_number(_entry(values, key, where, source), f"kinematics.{section}.{key}",
                           source) for key in KEYS]  # fmt: skip
        origins[joint] = JointOrigin(
            (numbers[0], numbers[1], numbers[2]), (numbers[3], numbers[4], numbers[5])
        )
    hash_node = _entry(kinematics, "hash", top["kinematics"][0], source)
    if not isinstance(hash_node, yaml.ScalarNode):
        raise _at(hash_node, "kinematics.hash is not a single value", source)
    return UrKinematics(origins, str(hash_node.value))


# --- walking PyYAML's nodes, which know their lines ------------------------------------------


def _at(node: Any, message: str, source: str | None) -> KinematicsFileError:
    return KinematicsFileError(message, file=source, line=node.start_mark.line + 1)


def _mapping(node: Any, what: str, source: str | None) -> dict[str, tuple[Any, Any]]:
    """A mapping node's entries, key text → (key node, value node); duplicates refused."""
    import yaml

    if not isinstance(node, yaml.MappingNode):
        raise _at(node, f"{what} is not a mapping (expected 'key: value' lines)", source)
    entries: dict[str, tuple[Any, Any]] = {}
    for key, value in node.value:
        name = str(key.value)
        if name in entries:
            raise _at(key, f"{what}: {name!r} is given twice", source)
        entries[name] = (key, value)
    return entries


def _entry(entries: dict[str, tuple[Any, Any]], key: str, parent: Any, source: str | None) -> Any:
    if key not in entries:
        raise _at(parent, f"no {key!r} (a UR kinematics file has {_expected(key)})", source)
    return entries[key][1]


def _expected(key: str) -> str:
    if key in KEYS:
        return f"{', '.join(KEYS)} in every section"
    return f"kinematics: {', '.join(SECTIONS)} and hash"


def _known(entries: dict[str, tuple[Any, Any]], allowed: tuple[str, ...], what: str,
           source: str | None) -> None:  # fmt: skip
    for name, (key, _) in entries.items():
        if name not in allowed:
            raise _at(key, f"{what}: unknown key {name!r} (expected {', '.join(allowed)})",
                      source)  # fmt: skip


def _number(node: Any, what: str, source: str | None) -> float:
    """A finite number: YAML's int or float, or a plain scalar such as ``1e-05`` that PyYAML
    reads as text but the xacro's substitution writes as a number all the same."""
    import yaml

    if isinstance(node, yaml.ScalarNode) and node.tag != "tag:yaml.org,2002:bool":
        plain = node.tag in ("tag:yaml.org,2002:int", "tag:yaml.org,2002:float") or (
            node.tag == "tag:yaml.org,2002:str" and node.style is None
        )
        try:
            value = float(str(node.value).replace("_", "")) if plain else math.nan
        except ValueError:
            value = math.nan
        if math.isfinite(value):
            return value + 0.0
    shown = node.value if isinstance(node, yaml.ScalarNode) else "a " + node.id
    raise _at(node, f"{what} is not a finite number: {shown!r}", source)
