"""URDF generation from a DH table (the naming contract: docs/urdf-contract.md, "The URDF
contract").

The URDF is one unbranched chain, ``base_link [→ frame0] → link1 → frame1 → link2 → … →
frameN → tool0``: joint i hangs from ``frame{i-1}`` (``base_link`` or ``frame0`` for joint 1).
With ``A_i = P_i · M_i(q_i) · S_i`` (see :mod:`robokin.model.dh`), link i's frame is
``T_{i-1} · P_i · M_i(q_i)``, so joint i's origin in ``frame{i-1}`` is ``P_i`` (the identity in
standard DH) and the fixed link ``frame{i}`` sits at ``S_i`` in link i (the identity in
modified DH).  ``tool0`` is fixed to ``frameN``.  With no side branches, tools that take the
only leaf as the end effector (ikpy, the Robotics Toolbox) reach ``tool0`` by default.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robokin.errors import TableError
from robokin.io.files import atomic_write
from robokin.model.dh import DHRow, Table, default_radius, split
from robokin.model.spatial import Array, matrix_to_rpy, rot_x, rot_z, skew, transform

DENSITY = 1000.0  # [kg/m³] of the uniform solid that gives each link its inertia
MATERIALS = {  # name -> rgba; the viewer tests look for the link colour on screen
    "robokin_link": (0.93, 0.46, 0.12, 1.0),
    "robokin_joint": (0.22, 0.24, 0.30, 1.0),
    "robokin_base": (0.55, 0.57, 0.62, 1.0),
}
MUJOCO_BLOCK = '<mujoco><compiler fusestatic="false" discardvisual="false"/></mujoco>'


def _num(x: float) -> str:
    if not math.isfinite(x):
        raise TableError(
            f"a URDF value comes out as {float(x)!r}: the table's lengths are too large or too"
            " small"
        )
    return repr(float(x) + 0.0)  # + 0.0 turns -0.0 into 0.0


def _vec(v: Sequence[float] | Array) -> str:
    return " ".join(_num(x) for x in v)


def escape(text: str) -> str:
    """``text`` with ``&``, ``<`` and ``>`` written as XML entities (as
    ``xml.sax.saxutils.escape``, whose import pulls in ``urllib.request``: 10–18 ms)."""
    return text.replace("&", "&amp;").replace(">", "&gt;").replace("<", "&lt;")


def quoteattr(text: str) -> str:
    """``text`` as a quoted XML attribute value, as ``xml.sax.saxutils.quoteattr`` writes
    it: escaped, line breaks and tabs as character references, in double quotes unless it
    holds only double quotes."""
    text = escape(text).replace("\n", "&#10;").replace("\r", "&#13;").replace("\t", "&#9;")
    if '"' not in text:
        return f'"{text}"'
    if "'" not in text:
        return f"'{text}'"
    return '"' + text.replace('"', "&quot;") + '"'


def _comment_safe(text: str) -> str:
    """``text`` for an XML comment, which must not contain ``--`` (``---`` included)."""
    return re.sub(r"-(?=-)", "- ", escape(text))


def _origin(T: Array) -> str:
    return f'<origin xyz="{_vec(T[:3, 3])}" rpy="{_vec(matrix_to_rpy(T[:3, :3]))}"/>'


@dataclass(frozen=True)
class _Solid:
    """A cylinder (``size = (radius, length)``) or box (``size = (x, y, z)``) in a link."""

    kind: str
    size: tuple[float, ...]
    pose: Array  # T_link_solid; the solid's axis is its local z
    material: str

    def mass_and_inertia(self) -> tuple[float, Array]:
        """Mass [kg] and inertia about the centre in the link's axes [kg·m²]."""
        if self.kind == "cylinder":
            r, h = self.size
            m = DENSITY * math.pi * r * r * h
            local = np.diag([m * (3 * r * r + h * h) / 12] * 2 + [m * r * r / 2])
        else:
            x, y, z = self.size
            m = DENSITY * x * y * z
            local = np.diag([m * (y * y + z * z), m * (x * x + z * z), m * (x * x + y * y)]) / 12
        R = self.pose[:3, :3]
        return m, R @ local @ R.T

    def xml(self) -> str:
        if self.kind == "cylinder":
            geometry = f'<cylinder radius="{_num(self.size[0])}" length="{_num(self.size[1])}"/>'
        else:
            geometry = f'<box size="{_vec(self.size)}"/>'
        rgba = MATERIALS[self.material]
        return (
            f"    <visual>\n      {_origin(self.pose)}\n"
            f"      <geometry>{geometry}</geometry>\n"
            f'      <material name="{self.material}"><color rgba="{_vec(rgba)}"/></material>\n'
            f"    </visual>\n"
        )


def _segment(p0: Array, p1: Array, radius: float) -> _Solid:
    """A cylinder from ``p0`` to ``p1`` [m]."""
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    z = axis / length
    # The rotation that takes z to the segment's direction about their common normal
    # (Rodrigues), well conditioned for z[2] >= 0; a downward segment is an upward one
    # turned over about x.
    flip = z[2] < 0.0
    u = -z if flip else z
    K = skew(np.cross([0.0, 0.0, 1.0], u))
    R = np.eye(3) + K + K @ K / (1.0 + u[2])
    if flip:
        R = R @ rot_x(math.pi)
    return _Solid("cylinder", (radius, length), transform(R, (p0 + p1) / 2), "robokin_link")


def _path_points(ops: Sequence[tuple[str, float]]) -> list[Array]:
    """The origins visited along elementary transforms ``("tx"|"tz"|"rx"|"rz", value)``."""
    T = np.eye(4)
    points = [T[:3, 3].copy()]
    for kind, value in ops:
        if kind == "rx":
            T = T @ transform(rot_x(value))
        elif kind == "rz":
            T = T @ transform(rot_z(value))
        else:
            offset = (value, 0.0, 0.0) if kind == "tx" else (0.0, 0.0, value)
            T = T @ transform(translation=offset)
            points.append(T[:3, 3].copy())
    return points


def _link_solids(table: Table, rows: Sequence[DHRow], i: int, radius: float) -> list[_Solid]:
    """The visual solids of link i (0-based): its joint's axis, then the DH segments."""
    row = rows[i]
    r = row.radius if row.radius is not None else radius
    if row.revolute:
        solids = [_Solid("cylinder", (1.3 * r, 4.0 * r), np.eye(4), "robokin_joint")]
    else:
        solids = [_Solid("box", (2.6 * r, 2.6 * r, 4.0 * r), np.eye(4), "robokin_joint")]
    ops: list[tuple[str, float]] = []
    if table.convention == "standard":
        ops += [("rz", row.theta), ("tz", row.d), ("tx", row.a), ("rx", row.alpha)]
    elif i + 1 < len(rows):
        nxt = rows[i + 1]
        ops += [("rx", nxt.alpha), ("tx", nxt.a), ("rz", nxt.theta), ("tz", nxt.d)]
    points = _path_points(ops)
    if i + 1 == len(rows) and table.tool is not None:
        T_link_frame = split(row, table.convention)[1]
        points.append((T_link_frame @ np.append(table.tool_matrix()[:3, 3], 1.0))[:3])
    return solids + _segments(points, r)


def _segments(points: Sequence[Array], radius: float) -> list[_Solid]:
    """Cylinders between successive points [m], leaving out the ones of no length."""
    return [
        _segment(p0, p1, radius)
        for p0, p1 in itertools.pairwise(points)
        if np.linalg.norm(p1 - p0) > 1e-9
    ]


def _base_solids(table: Table, rows: Sequence[DHRow], radius: float) -> list[_Solid]:
    """A disk under the base, and (modified DH) the segments from frame 0 to joint 1."""
    solids = [
        _Solid("cylinder", (2.0 * radius, radius), transform(translation=(0, 0, -radius / 2)),
               "robokin_base")
    ]  # fmt: skip
    if table.convention == "modified":
        first = rows[0]
        r = first.radius if first.radius is not None else radius
        ops = [("rx", first.alpha), ("tx", first.a), ("rz", first.theta), ("tz", first.d)]
        B = table.base_matrix()
        solids += _segments([(B @ np.append(p, 1.0))[:3] for p in _path_points(ops)], r)
    return solids


def _inertial(solids: Sequence[_Solid]) -> str:
    masses: list[float] = []
    inertias: list[Array] = []
    centres: list[Array] = []
    for solid in solids:
        m, inertia = solid.mass_and_inertia()
        masses.append(m)
        inertias.append(inertia)
        centres.append(solid.pose[:3, 3])
    total = sum(masses)
    if not total > 0.0:
        raise TableError(f"a link's mass comes out as {total!r}: its radius is too small")
    com = sum((m * c for m, c in zip(masses, centres, strict=True)), np.zeros(3)) / total
    inertia = np.zeros((3, 3))
    for m, inertia_k, c in zip(masses, inertias, centres, strict=True):
        d = c - com
        inertia += inertia_k + m * (d @ d * np.eye(3) - np.outer(d, d))
    ixx, ixy, ixz, iyy, iyz, izz = (inertia[0, 0], inertia[0, 1], inertia[0, 2],
                                    inertia[1, 1], inertia[1, 2], inertia[2, 2])  # fmt: skip
    return (
        "    <inertial>\n"
        f'      <origin xyz="{_vec(com)}" rpy="0.0 0.0 0.0"/>\n'
        f'      <mass value="{_num(total)}"/>\n'
        f'      <inertia ixx="{_num(ixx)}" ixy="{_num(ixy)}" ixz="{_num(ixz)}"'
        f' iyy="{_num(iyy)}" iyz="{_num(iyz)}" izz="{_num(izz)}"/>\n'
        "    </inertial>\n"
    )


def _fixed(name: str, parent: str, child: str, T: Array) -> str:
    return (
        f'  <joint name="{name}" type="fixed">\n'
        f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        f"    {_origin(T)}\n  </joint>\n"
        f'  <link name="{child}"/>\n'
    )


def to_urdf(table: Table) -> str:
    """The URDF text of a table: deterministic, every number at full precision.

    ``table``: a :class:`Table` (docs/urdf-contract.md says what the URDF
    holds). Returns the XML text.  Raises :class:`TableError` when a value (an inertia, say) is not
    a finite number.
    """
    with np.errstate(all="ignore"):  # a value that overflows is reported by _num
        try:
            return _urdf_text(table)
        except TableError as exc:
            raise exc.located(file=table.source) from None


def _urdf_text(table: Table) -> str:
    rows = table.rows()
    radius = default_radius(rows)
    out = [
        '<?xml version="1.0"?>\n',
        f"<robot name={quoteattr(table.name)}>\n",
        f"  <!-- generated by robokin from the {escape(table.convention)} DH table"
        f" {_comment_safe(table.name)}; regenerate rather than edit -->\n",
        f"  {MUJOCO_BLOCK}\n",
        '  <link name="base_link">\n',
        *(solid.xml() for solid in _base_solids(table, rows, radius)),
        "  </link>\n",
    ]
    parent = "base_link"
    if table.base is not None:
        out.append(_fixed("frame0_fixed", "base_link", "frame0", table.base_matrix()))
        parent = "frame0"
    for i, row in enumerate(rows, start=1):
        P, S = split(row, table.convention)
        solids = _link_solids(table, rows, i - 1, radius)
        out.append(
            f'  <joint name="joint{i}" type="{row.type}">\n'
            f'    <parent link="{parent}"/>\n    <child link="link{i}"/>\n'
            f"    {_origin(P)}\n"
            f'    <axis xyz="0.0 0.0 {"-1.0" if row.flip else "1.0"}"/>\n'
            f'    <limit lower="{_num(row.lower)}" upper="{_num(row.upper)}"'
            f' effort="{_num(row.effort)}" velocity="{_num(row.velocity)}"/>\n'
            "  </joint>\n"
            f'  <link name="link{i}">\n'
            + _inertial(solids)
            + "".join(s.xml() for s in solids)
            + "  </link>\n"
        )
        out.append(_fixed(f"frame{i}_fixed", f"link{i}", f"frame{i}", S))
        parent = f"frame{i}"
    out.append(_fixed("tool0_fixed", f"frame{table.n}", "tool0", table.tool_matrix()))
    out.append("</robot>\n")
    return "".join(out)


def write_urdf(table: Table, path: str | Path) -> None:
    """Write a table's URDF atomically (a temporary file, then a rename).

    ``table``: a :class:`Table`; ``path``: the ``.urdf`` file (its folder is made when
    missing).  Returns None.  Raises :class:`TableError` as :func:`to_urdf` does and
    :class:`RobokinError` when the file cannot be written (nothing is left behind).
    """
    atomic_write(path, to_urdf(table))
