"""The ``<origin>`` of named joints of a URDF, read and rewritten in the file's own text.

A joint is a ``<joint>`` element that is a child of ``<robot>``: the ``<joint name=…>``
inside a ``<transmission>`` or ``<ros2_control>`` block is a reference, never the joint.
Elements are located by an XML parser (the standard library's expat, which reports where in
the text each element starts; lxml does not), and an edit replaces only the ``xyz`` and
``rpy`` values of those origins, so meshes, comments, quoting and layout stay byte for byte.

:func:`set_joint_origins` is the one function the rest of robokin calls (README, "UR
kinematics"); it is kept small so that it can share one editor with the calibrated URDF's
writer.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from xml.parsers import expat

from robokin.errors import TableError
from robokin.spatial import Array, rpy_to_matrix, transform

Triple = tuple[float, float, float]


@dataclass(frozen=True)
class JointOrigin:
    """A joint's ``<origin>``: ``xyz`` [m] and ``rpy`` [rad] (URDF's fixed-axis roll, pitch,
    yaw: ``R = Rz(yaw) · Ry(pitch) · Rx(roll)``)."""

    xyz: Triple = (0.0, 0.0, 0.0)
    rpy: Triple = (0.0, 0.0, 0.0)

    def matrix(self) -> Array:
        """The 4×4 pose of the joint frame in its parent link."""
        return transform(rpy_to_matrix(self.rpy), self.xyz)


@dataclass
class _Joint:
    """Where a ``<robot>``'s child ``<joint>`` and its ``<origin>`` are in the file [bytes]."""

    start: int
    line: int
    origin_start: int | None = None
    origin_line: int | None = None
    origin: dict[str, str] = field(default_factory=dict)


def _locate(data: bytes, names: Iterable[str], source: str | None) -> dict[str, _Joint]:
    """The joints ``names`` among the children of the root ``<robot>``; a missing joint, a
    joint given twice and a second ``<origin>`` are refused."""
    wanted = set(names)
    parser = expat.ParserCreate()
    stack: list[str] = []
    found: dict[str, _Joint] = {}
    current: list[_Joint | None] = [None]

    def fail(message: str, line: int | None = None) -> TableError:
        return TableError(message, file=source, line=line)

    def start(tag: str, attributes: dict[str, str]) -> None:
        line = parser.CurrentLineNumber
        if not stack and tag != "robot":
            raise fail(f"not a URDF: the root element is <{tag}>, not <robot>", line)
        name = attributes.get("name")
        if stack == ["robot"] and tag == "joint" and name in wanted:
            if name in found:
                raise fail(f"joint {name!r} is defined twice (lines {found[name].line} and {line})")
            found[name] = _Joint(parser.CurrentByteIndex, line)
            current[0] = found[name]
        elif stack == ["robot", "joint"] and tag == "origin" and current[0] is not None:
            joint = current[0]
            if joint.origin_start is not None:
                raise fail("a joint with two <origin> elements", line)
            joint.origin_start, joint.origin_line = parser.CurrentByteIndex, line
            joint.origin = dict(attributes)
        stack.append(tag)

    def end(tag: str) -> None:
        stack.pop()
        if stack == ["robot"]:
            current[0] = None

    def entity(*args: object) -> None:  # an entity could expand into joints the text lacks
        raise fail("entity declarations are not supported in a URDF", parser.CurrentLineNumber)

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.EntityDeclHandler = entity
    try:
        parser.Parse(data, True)
    except expat.ExpatError as exc:
        raise fail(f"malformed XML: {expat.errors.messages[exc.code]}", exc.lineno) from None
    missing = [name for name in names if name not in found]
    if missing:
        raise fail(f"no joint {' or '.join(map(repr, missing))} (a child <joint> of <robot>)")
    return found


def _tag_end(data: bytes, start: int) -> int:
    """The index just past the ``>`` of the start tag at ``start`` (a ``>`` inside a quoted
    attribute value does not end it)."""
    quote = 0
    for i in range(start, len(data)):
        byte = data[i]
        if quote:
            quote = 0 if byte == quote else quote
        elif byte in b"\"'":
            quote = byte
        elif byte == ord(">"):
            return i + 1
    raise TableError("an unterminated tag")  # expat has accepted the file: cannot happen


def _value_spans(data: bytes, start: int, end: int) -> dict[str, tuple[int, int]]:
    """Each attribute's value span in the well-formed start tag ``data[start:end]``."""
    spans: dict[str, tuple[int, int]] = {}
    i = start + 1
    while i < end and data[i : i + 1] not in b" \t\r\n/>":  # the tag's name
        i += 1
    while True:
        while data[i : i + 1] in b" \t\r\n":
            i += 1
        if data[i : i + 1] in (b"/", b">"):
            return spans
        equals = data.index(b"=", i)
        name = data[i:equals].strip().decode("utf-8")
        opening = equals + 1
        while data[opening : opening + 1] in b" \t\r\n":
            opening += 1
        closing = data.index(data[opening : opening + 1], opening + 1)
        spans[name] = (opening + 1, closing)
        i = closing + 1


def _triple(text: str | None, what: str, line: int | None, source: str | None) -> Triple:
    if text is None:
        return (0.0, 0.0, 0.0)
    try:
        values = tuple(float(part) for part in text.split())
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise TableError(f"{what} is not three numbers: {text!r}", file=source, line=line)
    return (values[0] + 0.0, values[1] + 0.0, values[2] + 0.0)  # -0.0 as 0.0


def joint_origins(
    text: str, names: Iterable[str], source: str | None = None
) -> dict[str, JointOrigin]:
    """The ``<origin>`` of each joint of ``names`` in the URDF ``text`` (no ``<origin>``, or
    a missing attribute, is zero, as URDF says); raises :class:`TableError` naming a missing
    joint."""
    names = list(names)
    found = _locate(text.encode("utf-8"), names, source)
    origins = {}
    for name in names:
        joint = found[name]
        line = joint.origin_line
        xyz = _triple(joint.origin.get("xyz"), f"joint {name!r}: origin xyz", line, source)
        rpy = _triple(joint.origin.get("rpy"), f"joint {name!r}: origin rpy", line, source)
        origins[name] = JointOrigin(xyz, rpy)
    return origins


def _number(x: float) -> str:
    return repr(float(0.0 if x == 0.0 else x))  # no "-0.0" in a file a person reads


def set_joint_origins(
    text: str, origins: Mapping[str, JointOrigin], source: str | None = None
) -> str:
    """The URDF ``text`` with the ``<origin>`` of each joint in ``origins`` set to its value
    (numbers written in full, ``repr``); nothing else in the text changes.  A joint without
    an ``<origin>`` gets one; raises :class:`TableError` naming a missing joint."""
    data = text.encode("utf-8")
    found = _locate(data, origins, source)
    edits: list[tuple[int, int, bytes]] = []
    for name, origin in origins.items():
        joint = found[name]
        values = {key: " ".join(map(_number, getattr(origin, key))) for key in ("xyz", "rpy")}
        if joint.origin_start is None:
            at = _tag_end(data, joint.start)
            column = joint.start - (data.rfind(b"\n", 0, joint.start) + 1)
            tag = f'\n{" " * (column + 2)}<origin xyz="{values["xyz"]}" rpy="{values["rpy"]}"/>'
            edits.append((at, at, tag.encode("utf-8")))
            continue
        end = _tag_end(data, joint.origin_start)
        spans = _value_spans(data, joint.origin_start, end)
        for key in ("xyz", "rpy"):
            if key in spans:
                edits.append((*spans[key], values[key].encode("utf-8")))
            else:  # after the tag's name, so the tag's own end (">" or "/>") stays
                at = joint.origin_start + len(b"<origin")
                edits.append((at, at, f' {key}="{values[key]}"'.encode()))
    for begin, stop, new in sorted(edits, reverse=True):
        data = data[:begin] + new + data[stop:]
    return data.decode("utf-8")


def set_hardware_param(text: str, name: str, value: str, source: str | None = None) -> str:
    """The URDF ``text`` with the value of each ``<param name="name">`` of the ``<hardware>``
    of a ``<ros2_control>`` block (a child of ``<robot>``) set to ``value``, XML-escaped; a
    file without one is returned as it is."""
    from xml.sax.saxutils import escape

    data = text.encode("utf-8")
    parser = expat.ParserCreate()
    stack: list[str] = []
    spans: list[tuple[int, int]] = []
    opened: list[int | None] = [None]

    def start(tag: str, attributes: dict[str, str]) -> None:
        inside = stack == ["robot", "ros2_control", "hardware"]
        if inside and tag == "param" and attributes.get("name") == name:
            opened[0] = parser.CurrentByteIndex
        elif opened[0] is not None:  # a param holding elements is no plain value
            raise TableError(f"<param name={name!r}> holds elements", file=source,
                             line=parser.CurrentLineNumber)  # fmt: skip
        stack.append(tag)

    def end(tag: str) -> None:
        stack.pop()
        if opened[0] is not None and tag == "param":
            spans.append((_tag_end(data, opened[0]), parser.CurrentByteIndex))
            opened[0] = None

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    try:
        parser.Parse(data, True)
    except expat.ExpatError as exc:
        message = f"malformed XML: {expat.errors.messages[exc.code]}"
        raise TableError(message, file=source, line=exc.lineno) from None
    new = escape(value).encode("utf-8")
    for begin, stop in reversed(spans):
        if data[begin - 2 : begin] == b"/>":  # <param …/>: written out as <param …>v</param>
            data = data[: begin - 2] + b">" + new + b"</param>" + data[begin:]
        else:
            data = data[:begin] + new + data[stop:]
    return data.decode("utf-8")
