"""Checking a URDF's structure before its chain is read (``robokin dh``, URDF models).

yourdfpy, which reads the chain, is lenient where urdfdom and Pinocchio are strict: it keeps
the first three numbers of an ``rpy`` with four, lets a joint name a parent link that does
not exist, and turns ``rpy="1e999 0 0"`` into NaN deep in a matrix.  :func:`check_tree` holds
the file to what every URDF tool can read, and names the file, line and element of the first
problem (a :class:`~robokin.errors.TableError`):

- the root element is ``<robot>`` with a name (unless the caller names the robot itself);
- every link and joint has a name of its own;
- every ``xyz``, ``rpy`` (origins) and axis ``xyz`` has three finite numbers, and a moving
  joint's axis is not zero;
- every joint has a known type and a ``<parent>`` and ``<child>`` naming links of the file,
  no link has two parent joints, and the links form one tree (no disconnected part, no cycle).

:func:`pinocchio_model` is the last word: Pinocchio's model of a file, or urdfdom's own
reason for refusing it (such as a ``<safety_controller>`` without ``k_velocity``) as one
located line.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
from typing import Any

from robokin.errors import TableError
from robokin.model.units import LARGEST, beyond_any_arm

URDF_JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")


def _where(element: Any) -> str:
    """``joint 'name'`` or ``link 'name'``: the joint or link an element belongs to."""
    while element is not None and element.tag not in ("joint", "link"):
        element = element.getparent()
    if element is None:
        return "the robot"
    return f"{element.tag} {element.get('name')!r}"


def _vector(element: Any, attribute: str, source: str) -> None:
    """Three finite numbers in ``element``'s ``attribute``, when it has one."""
    text = element.get(attribute)
    moving = element.getparent().get("type") in ("revolute", "continuous", "prismatic")
    if text is None:
        if element.tag == "axis" and moving:  # an <axis/> that says nothing: which is meant?
            raise TableError(f"{_where(element)}: <axis> has no xyz (write xyz=\"1 0 0\","
                             " the URDF default, or leave <axis> out)", file=source,
                             line=element.sourceline)  # fmt: skip
        return
    what = f"{_where(element)}: <{element.tag}> {attribute}={text!r}"
    words = text.split()
    try:
        values = [float(w) for w in words]
    except ValueError:
        raise TableError(f"{what} is not three numbers", file=source,
                         line=element.sourceline, value=text) from None  # fmt: skip
    if len(values) != 3:
        raise TableError(f"{what} has {len(values)} numbers; a URDF vector has 3", file=source,
                         line=element.sourceline, value=text)  # fmt: skip
    if not all(math.isfinite(v) for v in values):
        raise TableError(f"{what} is not finite", file=source, line=element.sourceline,
                         value=text)  # fmt: skip
    if max(abs(v) for v in values) > LARGEST:
        raise TableError(beyond_any_arm(f"{what} is"), file=source, line=element.sourceline,
                         value=text)  # fmt: skip
    if element.tag == "axis" and moving and not any(values):  # fixed joints' axes are unused
        raise TableError(f"{what} is zero", file=source, line=element.sourceline, value=text)


def _names(root: Any, tag: str, source: str) -> dict[str, Any]:
    """``{name: element}`` of the ``tag`` children; a missing, blank or repeated name fails."""
    out: dict[str, Any] = {}
    for element in root.findall(tag):
        name = element.get("name")
        if name is None or not name.strip():
            raise TableError(f"a <{tag}> has no name", file=source, line=element.sourceline)
        if name in out:
            raise TableError(f"{tag} {name!r} is defined twice (first on line"
                             f" {out[name].sourceline})", file=source,
                             line=element.sourceline)  # fmt: skip
        out[name] = element
    return out


def _link_of(joint: Any, which: str, links: dict[str, Any], source: str) -> str:
    """The link that a joint's ``<parent>`` or ``<child>`` names, which must exist."""
    name = joint.get("name")
    element = joint.find(which)
    if element is None or element.get("link") is None:
        raise TableError(f"joint {name!r} has no <{which} link=...>", file=source,
                         line=joint.sourceline)  # fmt: skip
    link = element.get("link")
    if link not in links:
        raise TableError(f"joint {name!r}: its {which} link {link!r} is not a <link> of the"
                         " file", file=source, line=element.sourceline, value=link)  # fmt: skip
    return link


XACRO_NAMESPACE = "http://www.ros.org/wiki/xacro"


def check_not_xacro(root: Any, source: str) -> None:
    """Refuse a xacro file that was not expanded: an element of xacro's namespace, or a
    value with ``${…}`` or ``$(…)`` in it (lxml's elements and attributes, with their line)."""
    for element in root.iter():
        if not isinstance(element.tag, str):  # comments and processing instructions
            continue
        if element.tag.startswith(f"{{{XACRO_NAMESPACE}}}") or element.prefix == "xacro":
            what = f"<xacro:{element.tag.rpartition('}')[2]}>"
        else:
            found = [v for v in element.attrib.values() if "${" in v or "$(" in v]
            if not found:
                continue
            what = repr(found[0])
        raise TableError(
            f"unexpanded xacro ({what}): run xacro first (xacro ROBOT.urdf.xacro > ROBOT.urdf)",
            file=source,
            line=element.sourceline,
        )


def check_tree(root: Any, source: str, name_given: bool = False) -> None:
    """Raise :class:`TableError` at the first structural problem of a parsed URDF (an lxml
    element tree's root); ``name_given`` excuses a blank robot name."""
    if root.tag != "robot":
        raise TableError(f"not a URDF: the root element is <{root.tag}>", file=source,
                         line=root.sourceline)  # fmt: skip
    robot_name = root.get("name")
    if not name_given and (robot_name is None or not robot_name.strip()):
        raise TableError("the <robot> has no name; give the table one with name='NAME'",
                         file=source, line=root.sourceline, arguments=("name",))  # fmt: skip
    links = _names(root, "link", source)
    joints = _names(root, "joint", source)
    if not links:
        raise TableError("the URDF has no <link>", file=source, line=root.sourceline)
    for element in root.xpath("joint/origin | joint/axis | link/*/origin"):
        _vector(element, "xyz", source)
        if element.tag == "origin":
            _vector(element, "rpy", source)
    parent_of: dict[str, str] = {}
    for name, joint in joints.items():
        kind = joint.get("type")
        if kind not in URDF_JOINT_TYPES:
            raise TableError(f"joint {name!r} has type {kind!r} (URDF joint types:"
                             f" {', '.join(URDF_JOINT_TYPES)})", file=source,
                             line=joint.sourceline, value=kind)  # fmt: skip
        parent = _link_of(joint, "parent", links, source)
        child = _link_of(joint, "child", links, source)
        if child in parent_of:
            raise TableError(f"joint {name!r}: link {child!r} already hangs from joint"
                             f" {parent_of[child]!r}; a link has one parent joint",
                             file=source, line=joint.sourceline)  # fmt: skip
        if child == parent:
            raise TableError(f"joint {name!r} joins link {child!r} to itself", file=source,
                             line=joint.sourceline)  # fmt: skip
        parent_of[child] = name
    _check_one_tree(links, joints, parent_of, source)


def _check_one_tree(links: dict[str, Any], joints: dict[str, Any], parent_of: dict[str, str],
                    source: str) -> None:  # fmt: skip
    """Every link reaches the one root through its parent joints."""
    parent_link = {child: joints[j].find("parent").get("link") for child, j in parent_of.items()}
    roots = [name for name in links if name not in parent_link]

    def root_of(link: str) -> str | None:
        seen = set()
        while link in parent_link:
            if link in seen:
                return None
            seen.add(link)
            link = parent_link[link]
        return link

    tops = {name: root_of(name) for name in links}
    for name, top in tops.items():
        if top is None:
            joint = parent_of[name]
            raise TableError(f"joint {joint!r}: the joints through link {name!r} form a cycle",
                             file=source, line=joints[joint].sourceline)  # fmt: skip
    if len(roots) > 1:
        sizes = {r: sum(1 for top in tops.values() if top == r) for r in roots}
        main = max(roots, key=lambda r: sizes[r])  # the first of the largest parts
        stray = next(r for r in roots if r != main)
        raise TableError(
            f"link {stray!r} is not connected to the tree of {main!r} (no joint has it as its"
            " child): a URDF is one tree of links",
            file=source,
            line=links[stray].sourceline,
        )


def pinocchio_model(text: str, source: str | None) -> Any:
    """Pinocchio's model of a URDF's ``text``; raises :class:`TableError` at ``source`` with
    urdfdom's first reason where it refuses the file.  urdfdom prints its reasons on the
    process's standard error (file descriptor 2, not :data:`sys.stderr`): they are taken from
    there, so that the command line still prints one line (docs/commands.md, "Files in and out")."""
    import pinocchio as pin

    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as log:
        os.dup2(log.fileno(), 2)
        try:
            return pin.buildModelFromXML(text)
        except (RuntimeError, ValueError) as exc:
            log.seek(0)
            printed = log.read().decode("utf-8", errors="replace").splitlines()
            reasons = [line.removeprefix("Error:").strip() for line in printed
                       if line.startswith("Error:")]  # fmt: skip
            reason = reasons[0] if reasons else str(exc)
            raise TableError(f"urdfdom (Pinocchio) cannot read it: {reason}",
                             file=source) from None  # fmt: skip
        finally:
            os.dup2(saved, 2)
            os.close(saved)
