"""Reading and editing the ``<origin>`` of URDF joints in the file's own text, located by
XML parsers.

A calibrated URDF is the input file with only the corrected joints' ``<origin>`` values changed
(docs/calibration.md, "Calibrating a vendor URDF"): every other byte -- comments, blank space,
attribute order, mesh paths, the ``<?xml …?>`` declaration, entity references -- stays as it was.

The joints are the ``<joint>`` elements that are children of ``<robot>``, as lxml's tree
has them; a ``<joint>`` inside ``<transmission>``, ``<gazebo>`` or ``<ros2_control>``, in a
comment, CDATA or a processing instruction is not one.  lxml gives no byte offsets, so the
standard library's expat parser reads the same bytes and reports where each element's start
tag begins; the two parsers must agree on the joints (names, order, lines) and on each
edited tag's attributes, and each tag's text, parsed alone, must give those attributes back
(so a tag that came from an entity's expansion is never edited).  Only then are the
attribute values spliced in.

The calibrated URDF's writer (:func:`robokin.urdf.arm.corrected_urdf`) and the UR
kinematics file's reader and writer (docs/calibration.md, "UR kinematics": :func:`joint_origins`,
:func:`set_joint_origins` and :func:`set_hardware_param`, the driver's hash in a
``<ros2_control>`` block) all go through :func:`locate_joints`.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from xml.parsers import expat

from robokin.errors import CalibrationError, RobokinError, TableError
from robokin.model.spatial import Array, rpy_to_matrix, transform

_LXML_LINE_LIMIT = 65535  # libxml2 may report larger line numbers as this one


@dataclass(frozen=True)
class Tag:
    """A start tag in the file: ``start`` and ``end`` byte offsets (``data[start:end]`` is
    ``<name …>`` or ``<name …/>``), its line, and its attributes as the parser read them."""

    start: int
    end: int
    line: int
    attributes: tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class JointTags:
    """A ``<joint>`` child of ``<robot>``: its start tag, its first ``<origin>`` child's
    start tag (None without one) and the start of its first child element (None when empty)."""

    joint: Tag
    origin: Tag | None
    first_child: int | None


def xml_bytes(text: str) -> bytes:
    """``text`` as the UTF-8 bytes the XML parsers read: a declaration that lxml refuses
    (blank lines before it, a version other than 1.x) blanked, byte for byte, as
    :func:`robokin.urdf.read.parse_urdf` reads such files."""
    from robokin.urdf.read import lenient_declaration

    return lenient_declaration(text.encode("utf-8"))


def _tag_end(data: bytes, start: int) -> int:
    """The offset just past the ``>`` that closes the start tag at ``start`` (a ``>`` inside
    a quoted attribute value does not close it)."""
    quote = 0
    for k in range(start + 1, len(data)):
        byte = data[k]
        if quote:
            quote = 0 if byte == quote else quote
        elif byte in (34, 39):  # " or '
            quote = byte
        elif byte == 62:  # >
            return k + 1
    raise CalibrationError("a start tag is not closed")


class _Collector:
    """expat's handlers: the root's ``<joint>`` children, their first ``<origin>`` child
    and their first child element."""

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.parser = expat.ParserCreate()
        self.parser.StartElementHandler = self.start
        self.parser.EndElementHandler = self.end
        self.stack: list[str] = []
        self.found: dict[str, JointTags] = {}
        self.name: str | None = None
        self.joint: JointTags | None = None

    def start(self, name: str, attributes: dict[str, str]) -> None:
        at = self.parser.CurrentByteIndex
        line = self.parser.CurrentLineNumber
        depth = len(self.stack)
        if depth == 1 and name == "joint":
            tag = Tag(at, _tag_end(self.data, at), line, tuple(attributes.items()))
            self.name, self.joint = attributes.get("name"), JointTags(tag, None, None)
        elif depth == 2 and self.stack[1] == "joint" and self.joint is not None:
            joint = self.joint
            if joint.first_child is None:
                joint = replace(joint, first_child=at)
            if name == "origin" and joint.origin is None:
                tag = Tag(at, _tag_end(self.data, at), line, tuple(attributes.items()))
                joint = replace(joint, origin=tag)
            self.joint = joint
        self.stack.append(name)

    def end(self, name: str) -> None:
        self.stack.pop()
        if len(self.stack) != 1 or name != "joint" or self.joint is None:
            return
        if self.name is None or self.name in self.found:
            what = "without a name" if self.name is None else f"{self.name!r} twice"
            raise CalibrationError(f"the file has a joint {what}")
        self.found[self.name] = self.joint
        self.joint = None


def _expat_joints(data: bytes) -> dict[str, JointTags]:
    """The ``<joint>`` children of the root element, by name, located by expat."""
    collector = _Collector(data)
    try:
        collector.parser.Parse(data, True)
    except expat.ExpatError as exc:
        message = expat.errors.messages[exc.code]
        raise CalibrationError(f"malformed XML: {message}", line=exc.lineno) from None
    return collector.found


def _lxml_joints(data: bytes) -> list[tuple[str | None, int, dict[str, str] | None]]:
    """The ``<joint>`` children of ``<robot>`` as lxml's tree has them: name, line and the
    first ``<origin>`` child's attributes (None without one)."""
    from lxml import etree

    try:
        root = etree.parse(io.BytesIO(data), etree.XMLParser(huge_tree=True)).getroot()
    except etree.XMLSyntaxError as exc:
        raise CalibrationError(f"malformed XML: {exc.msg}", line=exc.lineno) from None
    out = []
    for joint in root.findall("joint"):
        origin = joint.find("origin")
        attributes = None if origin is None else {str(k): str(v) for k, v in origin.items()}
        out.append((joint.get("name"), int(joint.sourceline or 0), attributes))
    return out


def _attributes_alone(tag: bytes) -> dict[str, str] | None:
    """The attributes of a start tag parsed on its own (None if it does not parse so: it
    names an entity of the document, say)."""
    alone = tag if tag.endswith(b"/>") else tag[:-1] + b"/>"
    parser = expat.ParserCreate()
    found: list[dict[str, str]] = []
    parser.StartElementHandler = lambda name, attributes: found.append(dict(attributes))
    try:
        parser.Parse(alone, True)
    except expat.ExpatError:
        return None
    return found[0] if len(found) == 1 else None


def locate_joints(
    text: str, source: str | None = None, error: type[RobokinError] = CalibrationError
) -> dict[str, JointTags]:
    """The ``<joint>`` children of ``<robot>`` in ``text``, by name, with the byte offsets
    (in ``text`` encoded as UTF-8) of their start tags and their ``<origin>`` tags.

    Raises ``error`` (naming ``source``) when the text is not well-formed or the two
    parsers do not agree on where the joints are."""
    try:
        return _agreed_joints(xml_bytes(text), source)
    except CalibrationError as exc:
        if error is CalibrationError:
            raise exc.located(file=source) from None
        raise error(exc.message, file=exc.file or source, line=exc.line) from None


def _agreed_joints(data: bytes, source: str | None) -> dict[str, JointTags]:
    """:func:`locate_joints` of the parsers' bytes, raising :class:`CalibrationError`."""
    joints = _expat_joints(data)
    listed = _lxml_joints(data)
    located = [(name, tags.joint.line, tags) for name, tags in joints.items()]
    agree = len(located) == len(listed)
    for (name, line, tags), (lxml_name, lxml_line, origin) in zip(located, listed, strict=False):
        # libxml2 numbers an element by the line its start tag ends on, expat by its start
        last = line + data.count(b"\n", tags.joint.start, tags.joint.end)
        lines = {min(line, _LXML_LINE_LIMIT), min(last, _LXML_LINE_LIMIT)}
        agree = agree and name == lxml_name and lxml_line in lines
        own = None if tags.origin is None else dict(tags.origin.attributes)
        agree = agree and own == origin
        for tag in (tags.joint, tags.origin):
            if agree and tag is not None:
                agree = _attributes_alone(data[tag.start : tag.end]) == dict(tag.attributes)
        if not agree:
            raise CalibrationError(
                f"cannot tell where joint {name!r} is in the text (an entity's expansion?):"
                " its <origin> cannot be edited in place",
                file=source,
                line=line,
            )
    return joints


def _attribute_spans(tag: bytes) -> tuple[dict[str, tuple[int, int]], int]:
    """Where each attribute's value is in a start tag (between its quotes), and the offset
    just past the last attribute (or the name) where a new one goes."""
    k = 1
    while k < len(tag) and tag[k] not in b" \t\r\n/>":
        k += 1
    spans: dict[str, tuple[int, int]] = {}
    after = k
    while True:
        while k < len(tag) and tag[k] in b" \t\r\n":
            k += 1
        if k >= len(tag) or tag[k] in b"/>":
            return spans, after
        name_start = k
        while tag[k] not in b" \t\r\n=":
            k += 1
        name = tag[name_start:k].decode("utf-8")
        k = tag.index(b"=", k) + 1
        while tag[k] in b" \t\r\n":
            k += 1
        quote = tag[k]
        close = tag.index(bytes([quote]), k + 1)
        spans[name] = (k + 1, close)
        k = after = close + 1


def _with_values(tag: bytes, values: Mapping[str, str]) -> bytes:
    """The start tag with these attributes' values replaced (or added, after the others)."""
    spans, after = _attribute_spans(tag)
    added = b"".join(f' {name}="{v}"'.encode() for name, v in values.items() if name not in spans)
    out = tag[:after] + added + tag[after:]
    for name, (a, b) in sorted(spans.items(), key=lambda item: -item[1][0]):
        if name in values:
            out = out[:a] + values[name].encode("utf-8") + out[b:]
    return out


def set_origins(
    text: str,
    origins: Mapping[str, Mapping[str, str]],
    source: str | None = None,
    joints: Mapping[str, JointTags] | None = None,
    error: type[RobokinError] = CalibrationError,
) -> tuple[str, list[tuple[int, int]]]:
    """``text`` with the ``<origin>`` of each named joint given these attribute values
    (``{"xyz": "…", "rpy": "…"}``), or an ``<origin>`` inserted before its first child
    where it has none; and the spans ``(start, end)`` of the new text that differ from the
    old one (byte offsets in the UTF-8 result), in order.

    ``joints``: what :func:`locate_joints` found in ``text``, if at hand.  Raises ``error``
    for a joint that is not a child of ``<robot>``."""
    joints = locate_joints(text, source, error) if joints is None else joints
    data = text.encode("utf-8")
    edits: list[tuple[int, int, bytes]] = []  # old start, old end, new bytes
    for name, values in origins.items():
        tags = joints.get(name)
        if tags is None:
            raise error(f"joint {name!r} is not a <joint> of <robot>", file=source)
        if tags.origin is not None:
            old = data[tags.origin.start : tags.origin.end]
            edits.append((tags.origin.start, tags.origin.end, _with_values(old, values)))
            continue
        if tags.first_child is None:
            raise error(f"joint {name!r} has no children", file=source, line=tags.joint.line)
        at = tags.first_child
        indent = len(data[:at]) - len(data[:at].rstrip(b" \t\r\n"))
        tag = _with_values(b"<origin/>", values)
        edits.append((at, at, tag + data[at - indent : at]))
    out, spans, shift, last = [], [], 0, 0
    for start, end, new in sorted(edits):
        out += [data[last:start], new]
        spans.append((start + shift, start + shift + len(new)))
        shift += len(new) - (end - start)
        last = end
    out.append(data[last:])
    return b"".join(out).decode("utf-8"), spans


# --- origins as numbers (UR kinematics, the calibrated URDF's writer) ---------------------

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

    def values(self) -> dict[str, str]:
        """The ``xyz`` and ``rpy`` attribute values, numbers in full (``repr``)."""
        return {key: " ".join(map(number, getattr(self, key))) for key in ("xyz", "rpy")}


def number(x: float) -> str:
    """``x`` as an origin's value is written: in full, and no "-0.0" in a file a person reads."""
    return repr(float(0.0 if x == 0.0 else x))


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


def origin_of(name: str, tags: JointTags, source: str | None = None) -> JointOrigin:
    """The ``<origin>`` of joint ``name`` as located (none, or a missing attribute, is zero,
    as URDF says); raises :class:`TableError` for a value that is not three numbers."""
    if tags.origin is None:
        return JointOrigin()
    attributes, line = dict(tags.origin.attributes), tags.origin.line
    xyz = _triple(attributes.get("xyz"), f"joint {name!r}: origin xyz", line, source)
    rpy = _triple(attributes.get("rpy"), f"joint {name!r}: origin rpy", line, source)
    return JointOrigin(xyz, rpy)


def _located(text: str, names: Iterable[str], source: str | None) -> dict[str, JointTags]:
    """:func:`locate_joints` (raising :class:`TableError`), refusing a missing joint."""
    joints = locate_joints(text, source, TableError)
    missing = [name for name in names if name not in joints]
    if missing:
        which = " or ".join(map(repr, missing))
        raise TableError(f"no joint {which} (a child <joint> of <robot>)", file=source)
    return joints


def joint_origins(
    text: str, names: Iterable[str], source: str | None = None
) -> dict[str, JointOrigin]:
    """The ``<origin>`` of each joint of ``names`` in the URDF ``text`` (see
    :func:`origin_of`); raises :class:`TableError` naming a missing joint."""
    names = list(names)
    joints = _located(text, names, source)
    return {name: origin_of(name, joints[name], source) for name in names}


def set_joint_origins(
    text: str, origins: Mapping[str, JointOrigin], source: str | None = None
) -> str:
    """The URDF ``text`` with the ``<origin>`` of each joint in ``origins`` set to its value
    (:meth:`JointOrigin.values`), by :func:`set_origins`; raises :class:`TableError` naming
    a missing joint."""
    joints = _located(text, origins, source)
    values = {name: origin.values() for name, origin in origins.items()}
    return set_origins(text, values, source, joints, TableError)[0]


# --- the driver's parameters in <ros2_control> ----------------------------------------------


def _param_spans(data: bytes, name: str, source: str | None) -> list[tuple[int, int]]:
    """Where the value of each ``<param name="name">`` of a ``<ros2_control>``'s
    ``<hardware>`` (a child of the root) is: from its start tag's end to its end tag."""
    parser = expat.ParserCreate()
    stack: list[str] = []
    spans: list[tuple[int, int]] = []
    opened: list[int | None] = [None]

    def start(tag: str, attributes: dict[str, str]) -> None:
        inside = stack[1:] == ["ros2_control", "hardware"]
        if inside and tag == "param" and attributes.get("name") == name:
            at = parser.CurrentByteIndex
            if _attributes_alone(data[at : _tag_end(data, at)]) != attributes:
                raise TableError(f"cannot tell where <param name={name!r}> is in the text",
                                 file=source, line=parser.CurrentLineNumber)  # fmt: skip
            opened[0] = at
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
    return spans


def set_hardware_param(text: str, name: str, value: str, source: str | None = None) -> str:
    """The URDF ``text`` with the value of each ``<param name="name">`` of the ``<hardware>``
    of a ``<ros2_control>`` block (a child of ``<robot>``) set to ``value``, XML-escaped; a
    file without one is returned as it is.  The joints are located first
    (:func:`locate_joints`), so a text the two parsers disagree on is refused here too."""
    from xml.sax.saxutils import escape

    locate_joints(text, source, TableError)
    spans = _param_spans(xml_bytes(text), name, source)
    data = text.encode("utf-8")
    new = escape(value).encode("utf-8")
    for begin, stop in reversed(spans):
        if data[begin - 2 : begin] == b"/>":  # <param …/>: written out as <param …>v</param>
            data = data[: begin - 2] + b">" + new + b"</param>" + data[begin:]
        else:
            data = data[:begin] + new + data[stop:]
    return data.decode("utf-8")
