"""A URDF's kinematic elements read straight from its lxml tree: the robot's name, its links'
names and its joints (type, parent, child, origin, axis, limit, mimic), as yourdfpy's parser
gives them, without importing yourdfpy (which imports trimesh and scipy, most of a command's
start-up).  :func:`kinematics` reads a tree that :func:`robokin.urdf.check.check_tree` has
passed; anything it does not expect raises, and the reader then asks yourdfpy
(:func:`robokin.urdf.read.parse_urdf`).  The tests hold the two to the same values, to the
bit, over every URDF of the corpus (tests/test_urdf_elements.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robokin.model.spatial import Array


@dataclass
class Limit:
    effort: float | None
    velocity: float | None
    lower: float | None
    upper: float | None


@dataclass
class MimicElement:
    joint: str | None
    multiplier: float | None
    offset: float | None


@dataclass
class JointElement:
    name: str
    type: str | None
    parent: str
    child: str
    origin: Array | None  # 4 × 4
    axis: Array
    limit: Limit | None
    mimic: MimicElement | None


@dataclass
class LinkElement:
    name: str


@dataclass
class Robot:
    name: str
    links: list[LinkElement] = field(default_factory=list)
    joints: list[JointElement] = field(default_factory=list)


def kinematics(root: Any) -> Robot:
    """The :class:`Robot` of a ``<robot>`` element (lxml); raises on what it does not read
    as yourdfpy does."""
    robot = Robot(name=root.attrib["name"])
    robot.links = [LinkElement(link.attrib["name"]) for link in root.findall("link")]
    robot.joints = [_joint(j) for j in root.findall("joint")]
    _other_numbers(root)
    return robot


def _other_numbers(root: Any) -> None:
    """Parses the numbers yourdfpy parses beyond the kinematics (inertials, calibrations,
    safety controllers, materials' colours), for a file it refuses to raise here too."""
    for inertial in root.xpath("link/inertial"):
        _origin(inertial.find("origin"))
        mass, inertia = inertial.find("mass"), inertial.find("inertia")
        if mass is not None:
            float(mass.get("value", 0.0))
        if inertia is not None:
            for name in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
                float(inertia.get(name, 0.0))
    for element in root.xpath("joint/calibration | joint/safety_controller"):
        for value in element.attrib.values():
            float(value)
    for colour in root.xpath("material/color"):
        _floats(colour.get("rgba", "1 1 1 1"))


def _joint(element: Any) -> JointElement:
    limit, mimic = element.find("limit"), element.find("mimic")
    axis = element.find("axis")
    return JointElement(
        name=element.attrib["name"],
        type=element.get("type"),
        parent=element.find("parent").get("link"),
        child=element.find("child").get("link"),
        origin=_origin(element.find("origin")),
        axis=np.array([1.0, 0.0, 0.0]) if axis is None else _floats(axis.get("xyz", "1 0 0")),
        limit=None if limit is None else Limit(*(_number(limit.get(a)) for a in _LIMIT)),
        mimic=None if mimic is None else MimicElement(
            mimic.get("joint"), float(mimic.get("multiplier", 1.0)),
            float(mimic.get("offset", 0.0)),
        ),
    )  # fmt: skip


_LIMIT = ("effort", "velocity", "lower", "upper")


def _number(text: str | None) -> float | None:
    return None if text is None else float(text)


def _floats(text: str) -> Array:
    return np.array([float(v) for v in text.split()])


def _origin(element: Any) -> Array | None:
    """``T(xyz) · Rz(yaw) Ry(pitch) Rx(roll)``, or None without an ``<origin>``; the rotation
    entries as products of the angles' sines and cosines in the order yourdfpy's (trimesh's
    static-axes Euler matrix) forms them."""
    if element is None:
        return None
    xyz, rpy = _floats(element.get("xyz", "0 0 0")), _floats(element.get("rpy", "0 0 0"))
    if len(xyz) != 3 or len(rpy) != 3:
        raise ValueError("an origin needs three numbers in xyz and in rpy")
    si, sj, sk = math.sin(rpy[0]), math.sin(rpy[1]), math.sin(rpy[2])
    ci, cj, ck = math.cos(rpy[0]), math.cos(rpy[1]), math.cos(rpy[2])
    cc, cs, sc, ss = ci * ck, ci * sk, si * ck, si * sk
    T = np.identity(4)
    T[0, :3] = cj * ck, sj * sc - cs, sj * cc + ss
    T[1, :3] = cj * sk, sj * ss + cc, sj * cs - sc
    T[2, :3] = -sj, cj * si, cj * ci
    T[:3, 3] = xyz
    return T
