"""The moving joints of a URDF that a chain leaves out, and where each is: between the root
and the chain's base, past its tip, or on another branch (the measurements' reader ignores
their columns; the calibration's advice names them)."""

from __future__ import annotations

from robokin.urdf.arm import UrdfArm


def moving_joints_outside(arm: UrdfArm) -> dict[str, str]:
    """The URDF's moving joints that ``arm``'s chain leaves out, each with where it is
    ("between the root … and the base", "past the tip", or "" on another branch)."""
    from lxml import etree

    # the file was read (and checked) once already: a declaration lxml frowns on is let be
    root = etree.fromstring(arm.text.encode(), etree.XMLParser(recover=True))
    if root is None:
        return {}
    joints: dict[str, tuple[str, bool, str]] = {}  # child link: (joint, moving, parent link)
    for j in root.findall("joint"):  # children of <robot> only: the kinematic joints
        parent, child = j.find("parent"), j.find("child")
        if parent is not None and child is not None:
            moving = j.get("type", "fixed") != "fixed"
            joints[str(child.get("link"))] = (str(j.get("name")), moving, str(parent.get("link")))
    inside = set(arm.joint_names)
    outside = {name: "" for name, moving, _ in joints.values() if moving and name not in inside}
    link, above = arm.chain.base, list[str]()
    while link in joints and len(above) <= len(joints):  # up to the root
        name, _, link = joints[link]
        above.append(name)
    for name in above:
        if name in outside:
            outside[name] = f"between the root {link} and the base"
    for name in _deepest_below(arm.chain.tip, joints):
        outside[name] = "past the tip"
    return outside


def _deepest_below(link: str, joints: dict[str, tuple[str, bool, str]]) -> list[str]:
    """The moving joints on the way from ``link`` to the leaf below it with the most."""
    children: dict[str, list[str]] = {}
    for child, (_, _, parent) in joints.items():
        children.setdefault(parent, []).append(child)
    best: list[str] = []
    stack: list[tuple[str, list[str]]] = [(link, [])]
    seen = 0
    while stack and seen <= len(joints):  # a tree: every link is visited once
        at, route = stack.pop()
        seen += 1
        for child in children.get(at, []):
            name, moving, _ = joints[child]
            stack.append((child, route + [name] * moving))
        if len(route) > len(best):
            best = route
    return best
