"""The column layout of a measurements or poses file: which header names hold the joint
values, the markers' points, the orientation and the index (docs/commands.md, "Measurement files").

Joint columns are ``q1 … qN`` or the model's own joint names; points ``x, y, z`` or
``x1, y1, z1, …, xK, yK, zK``; an orientation ``roll, pitch, yaw``; ``index`` (or an empty
first name, as pandas writes it).  Other columns are ignored, and named once in a note.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

from robokin.errors import MeasurementError
from robokin.io.csv_block import case_hint
from robokin.model.dh import Table

if TYPE_CHECKING:
    from robokin.urdf.arm import UrdfArm

log = logging.getLogger(__name__)

_JOINT = re.compile(r"q(\d+)\Z")
_MARKER = re.compile(r"([xyz])(\d+)\Z")
RPY = ("roll", "pitch", "yaw")  # an orientation's columns


@dataclass(frozen=True)
class Layout:
    """Column positions of a header."""

    width: int
    index: int | None
    q: list[int]
    x: list[int]  # 3K positions, marker by marker
    rpy: list[int] | None
    names: list[str]

    @property
    def used(self) -> list[int]:
        """The columns read (others are ignored), in file order."""
        index = [] if self.index is None else [self.index]
        return sorted({*index, *self.q, *self.x, *(self.rpy or [])})

    @property
    def ignored(self) -> tuple[str, ...]:
        """The names of the columns not read ("(unnamed)" for a blank one), in file order."""
        used = set(self.used)
        return tuple(h or "(unnamed)" for k, h in enumerate(self.names) if k not in used)


def header_shape(header: list[str]) -> tuple[int, bool]:
    """The markers ``header`` names (``x, y, z``, or ``x1 … zK``; one where it names none)
    and whether it names an orientation (``roll``, ``pitch``, ``yaw``), by the names
    :func:`layout_of` reads, before it checks them."""
    numbered = {int(m.group(2)) for h in header if (m := _MARKER.match(h))}
    return max(len(numbered), 1), any(c in header for c in RPY)


def header_positions(header: list[str], file: str, line: int) -> dict[str, int]:
    """Each column name's position; a name given twice is refused (unnamed columns after
    the first are allowed)."""
    positions: dict[str, int] = {}
    for k, name in enumerate(header):
        if name in positions and not (name == "" and k > 0):
            raise MeasurementError(f"column {name!r} appears twice", file=file, line=line)
        positions.setdefault(name, k)
    return positions


def joint_columns(
    header: list[str], positions: dict[str, int], table: Table | UrdfArm, file: str, line: int
) -> list[str]:
    """The column name of each joint: ``q1 … qN``, or for a URDF chain its joint names."""
    joints = [f"q{i}" for i in range(1, table.n + 1)]
    names = _own_names(table)  # a URDF's joints (and a table's named ones) go by their names
    for k, name in enumerate(names):
        if not name or name == joints[k]:
            continue
        if name in positions and joints[k] in positions:
            raise MeasurementError(
                f"joint {k + 1} has two columns, {joints[k]} and {name}", file=file, line=line
            )
        if name in positions:
            joints[k] = name
    file_joints = sorted((h for h in header if _JOINT.match(h)), key=lambda h: int(h[1:]))
    extra = [h for h in file_joints if h not in joints and h not in names]
    if extra:
        raise MeasurementError(
            f"the file has joint columns {', '.join(file_joints)} but {table.name} has"
            f" {table.n} joints (q1 … q{table.n}){_mimic_hint(table)}: is the file for"
            " another arm?",
            file=file, line=line,
        )  # fmt: skip
    missing = [j for j in joints if j not in positions]
    if missing:
        own = names[joints.index(missing[0])] if names else ""
        also = f" or {own!r}" if own and own != missing[0] else ""
        raise MeasurementError(
            f"missing column {missing[0]!r}{also}: {table.name} has {table.n} joints"
            f" (q1 … q{table.n}){case_hint(missing[0], header)}",
            file=file, line=line,
        )  # fmt: skip
    return joints


def _mimic_hint(table: Table | UrdfArm) -> str:
    """Why a URDF chain has fewer variables than moving joints, if it does."""
    followers = [f"{j.name} mimics {j.mimic.leader}" for j in getattr(table, "followers", ())
                 if j.mimic is not None]  # fmt: skip
    if not followers:
        return ""
    return f" and {len(followers)} mimic joint(s) without a column ({', '.join(followers)})"


def _own_names(table: Table | UrdfArm) -> list[str]:
    """Each joint's own name ("" where a table's joint has none): a URDF's joint names, or a
    table's ``name`` keys (as ``robokin dh`` writes them)."""
    if isinstance(table, Table):
        return [name or "" for name in table.own_names] if any(table.own_names) else []
    return list(table.joint_names)


def layout_of(header: list[str], table: Table | UrdfArm, file: str, line: int) -> Layout:
    """The layout of ``header`` (the cells of the file's header ``line``) for ``table``'s
    joints; raises :class:`MeasurementError` for a column missing, given twice or of another
    arm, and notes the columns ignored."""
    if len(header) == 1 and ";" in header[0]:
        raise MeasurementError(
            "the header is one column with ';' in it: robokin reads comma-separated files",
            file=file, line=line,
        )  # fmt: skip
    positions = header_positions(header, file, line)
    joints = joint_columns(header, positions, table, file, line)
    x = _point_columns(header, positions, file, line)
    rpy = _orientation_columns(positions, len(x) // 3, file, line)
    index = positions.get("index")
    if index is None and header[0] == "":
        index = 0
    layout = Layout(len(header), index, [positions[j] for j in joints], x, rpy, header)
    ignored = note_followers(list(layout.ignored), table, file)
    if not isinstance(table, Table):  # a URDF joint outside the chain: warned about instead
        from robokin.urdf.outside import moving_joints_outside

        outside = moving_joints_outside(table)  # the file parsed once, not per column
        ignored = [h for h in ignored if h not in outside]
    if ignored:
        log.info("%s: ignoring column%s %s", file, "s" * (len(ignored) > 1), ", ".join(ignored))
    return layout


def _point_columns(header: list[str], positions: dict[str, int], file: str, line: int) -> list[int]:
    """The positions of the points' columns, ``x, y, z`` or ``x1, y1, z1, …`` marker by
    marker."""
    markers = sorted({int(m.group(2)) for h in header if (m := _MARKER.match(h))})
    single = all(c in positions for c in "xyz")
    if single and markers:
        raise MeasurementError(
            "the file has both x, y, z and numbered marker columns: use one or the other",
            file=file, line=line,
        )  # fmt: skip
    if single:
        return [positions[c] for c in "xyz"]
    if not markers:
        gone = next(c for c in "xyz" if c not in positions)
        raise MeasurementError(
            f"missing column {gone!r} (positions: x, y, z, or x1, y1, z1, … for several"
            f" markers){case_hint(gone, header)}",
            file=file, line=line,
        )  # fmt: skip
    if markers != list(range(1, len(markers) + 1)):
        raise MeasurementError(
            f"marker columns must be numbered 1 … K, got {', '.join(map(str, markers))}",
            file=file, line=line,
        )  # fmt: skip
    x = []
    for k in markers:
        for c in "xyz":
            if f"{c}{k}" not in positions:
                raise MeasurementError(f"missing column '{c}{k}'", file=file, line=line)
            x.append(positions[f"{c}{k}"])
    return x


def _orientation_columns(
    positions: dict[str, int], n_markers: int, file: str, line: int
) -> list[int] | None:
    """The positions of ``roll, pitch, yaw`` (None without them), which go with one marker."""
    given = [c for c in RPY if c in positions]
    if not given:
        return None
    if len(given) < 3:
        gone = next(c for c in RPY if c not in positions)
        raise MeasurementError(
            f"missing column {gone!r} (orientations need roll, pitch and yaw)",
            file=file, line=line,
        )  # fmt: skip
    if n_markers > 1:
        raise MeasurementError(
            "roll, pitch, yaw go with one marker (x, y, z), not several",
            file=file, line=line,
        )  # fmt: skip
    return [positions[c] for c in RPY]


def note_followers(ignored: list[str], table: Table | UrdfArm, file: str) -> list[str]:
    """``ignored`` without the columns of mimic joints, each noted on its own: a follower's
    value is ``multiplier · leader + offset`` of its leader's column, not read (see the
    column list of docs/commands.md)."""
    followers = {j.name: j.mimic for j in getattr(table, "followers", ()) if j.mimic}
    for name in (h for h in ignored if h in followers):
        mimic = followers[name]
        rule = f"{mimic.multiplier:.12g} · {mimic.leader} + {mimic.offset:.12g}"
        log.info("%s: ignoring column %s (it mimics %s: its value is %s)", file, name,
                 mimic.leader, rule)  # fmt: skip
    return [h for h in ignored if h not in followers]
