"""Reading and writing DH table files (TOML), with errors that name the file and line."""

from __future__ import annotations

import logging
import math
import re
import sys
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import tomli_w

from robokin.errors import ExpressionError, RobokinError, TableError
from robokin.io.files import MiB, atomic_write, not_utf8, read_input
from robokin.io.toml_lines import TomlLines, syntax_error
from robokin.model.dh import DH_FIELDS, JOINT_TYPES, Joint, Offset, Table
from robokin.model.expr import RESERVED, Expression
from robokin.model.units import LARGEST, beyond_any_arm
from robokin.model.vocabulary import BUILTIN_ARMS, CONVENTIONS

log = logging.getLogger(__name__)

_LARGEST_INT = int(sys.float_info.max)  # a larger TOML integer has no float

_TOP_KEYS = ("name", "convention", "parameters", "joints", "base", "tool")
_JOINT_REQUIRED = ("type", *DH_FIELDS, "limits")
_JOINT_OPTIONAL = ("effort", "velocity", "radius")
_OFFSET_KEYS = ("xyz", "rpy")
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
# Characters a name must not hold: those XML 1.0 cannot hold even escaped (the name goes
# into the URDF), and tabs and line breaks, which would break the one-line messages that
# quote it.
_NOT_A_NAME = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029\ufffe\uffff]")
TABLE_LIMIT = 4 * MiB  # [bytes] the largest table file read; a 20-joint table is 5 KiB

ARMS_DIR = Path(__file__).resolve().parent / "arms"  # the built-in arms' tables (package data)


def name_problem(name: Any) -> str | None:
    """What makes ``name`` unfit to name a table (it goes into the URDF), or None."""
    if not isinstance(name, str) or not name.strip():
        return "name must be a non-empty string"
    if _NOT_A_NAME.search(name):
        return "name must not contain control characters (tabs, line breaks)"
    return None


def resolve(arm_or_path: str | Path) -> Path:
    """The table file for a built-in arm name or a path; raises :class:`TableError`."""
    path = Path(arm_or_path)
    if path.is_file():
        return path
    if str(arm_or_path) in BUILTIN_ARMS:
        return ARMS_DIR / f"{arm_or_path}.toml"
    if path.exists():
        raise TableError("not a file", file=str(path))
    if path.suffix or "/" in str(arm_or_path) or "\\" in str(arm_or_path):
        raise TableError("no such file", file=str(path))
    raise TableError(
        f"unknown arm {str(arm_or_path)!r} (built-in arms: {', '.join(BUILTIN_ARMS)};"
        " or give the path of a table file)",
        value=str(arm_or_path),
    )


def load_table(arm_or_path: str | Path) -> Table:
    """Load a built-in arm by name (``"prp"``) or a table file by path.

    ``arm_or_path``: one of :data:`BUILTIN_ARMS` or the path of a TOML table
    (docs/table-format.md).  Returns the validated :class:`Table`.  Raises :class:`TableError`
    (with ``file`` and ``line``) for a file that cannot be read or a table that is not valid.
    """
    path = resolve(arm_or_path)
    raw = read_input(path, limit=TABLE_LIMIT, error_class=TableError)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise not_utf8(raw, exc, TableError, str(path)) from None
    table = parse_table(text, source=str(path), default_name=path.stem)
    return table


def parse_table(text: str, source: str | None = None, default_name: str = "arm") -> Table:
    """Parse and validate the TOML text of a table.

    ``text``: the TOML; ``source``: the file name errors carry (default none);
    ``default_name``: the table's name when the text has no ``name``.  Returns the
    :class:`Table`.  Raises :class:`TableError` (:class:`ExpressionError` for a bad
    expression) with the line of the problem.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message, line = syntax_error(exc, text)  # at the end of the file: its last line
        raise TableError(f"malformed TOML: {message}", file=source, line=line) from None
    except RecursionError:  # tomllib recurses into nested arrays and inline tables
        raise TableError(
            "malformed TOML: arrays or tables nested too deeply", file=source
        ) from None
    lines = TomlLines(text)
    try:
        table = _build(data, lines, default_name, source)
    except RobokinError as exc:
        raise exc.located(file=source) from None
    _warn_degrees(table, lines, source)
    return table


def _warn_degrees(table: Table, lines: TomlLines, source: str | None) -> None:
    """Warn of an angle that looks written in degrees (``alpha = 90``): above 2π in size and
    a multiple of 15.  Table angles are radians; a real offset that large is rare, and a
    twist of 90 rad is a typo that the URDF would carry silently."""
    for index, joint in enumerate(table.joints):
        for key in ("alpha", "theta"):
            value = getattr(joint, key).evaluate(table.params)
            if abs(value) > 2 * math.pi and value % 15 == 0:
                line = lines.of("joints", index, key)
                where = "" if source is None else f"{source}:{line}: " if line else f"{source}: "
                log.warning(
                    "%sjoint %d %s = %g: table angles are in radians; is it in degrees?"
                    " (%g° is %s)", where, index + 1, key, value, value, _in_pi(value),
                )  # fmt: skip


def _in_pi(degrees: float) -> str:
    """``degrees`` as a fraction of π, as a table writes it (``pi / 2``, ``-3 * pi / 4``)."""
    from fractions import Fraction

    f = Fraction(int(degrees), 180)
    top = "pi" if abs(f.numerator) == 1 else f"{abs(f.numerator)} * pi"
    sign = "-" if f < 0 else ""
    return f"{sign}{top}" if f.denominator == 1 else f"{sign}{top} / {f.denominator}"


def _fail(message: str, line: int | None, value: Any = None) -> TableError:
    return TableError(message, line=line, value=value)


def _check_keys(data: dict[str, Any], allowed: tuple[str, ...], where: str,
                line_of: Callable[[str], int | None]) -> None:  # fmt: skip
    for key in data:
        if key not in allowed:
            shown = repr(key) if len(key) <= 60 else f"{key[:40]!r}… ({len(key)} characters)"
            raise _fail(
                f"unknown key {shown} in {where} (allowed: {', '.join(allowed)})",
                line_of(key),
                key,
            )


def _expression(value: Any, what: str, line: int | None, params: dict[str, float],
                geometry: bool = False) -> Expression:  # fmt: skip
    """``value`` parsed and evaluated; ``geometry``: a length or angle of the arm, which must
    stay within :data:`LARGEST` (beyond it the kinematics overflow, far from any arm)."""
    if isinstance(value, float) and not math.isfinite(value):
        raise _fail(f"{what} must be finite, got {value!r}", line, value)
    try:
        expression = Expression.parse(value)
        number = expression.evaluate(params)
    except ExpressionError as exc:
        raise _fail(f"{what}: {exc.message}", line, value) from None
    if geometry and not abs(number) <= LARGEST:
        raise _fail(beyond_any_arm(f"{what} is {number:g}:"), line, value)
    return expression


def _build(data: dict[str, Any], lines: TomlLines, default_name: str, source: str | None) -> Table:
    _check_keys(data, _TOP_KEYS, "the table", lambda k: lines.of("", 0, k))

    name = data.get("name", default_name)
    problem = name_problem(name)
    if problem is not None:
        raise _fail(problem, lines.of("", 0, "name"), name)

    if "convention" not in data:
        raise _fail('missing key "convention" ("standard" or "modified")', 1)
    convention = data["convention"]
    if convention not in CONVENTIONS:
        raise _fail(
            f'convention must be "standard" or "modified", got {convention!r}',
            lines.of("", 0, "convention"),
            convention,
        )

    raw_params = data.get("parameters", {})
    if not isinstance(raw_params, dict):
        raise _fail("[parameters] must be a table", lines.of("", 0, "parameters"))
    params: dict[str, float] = {}
    for key, value in raw_params.items():
        line = lines.of("parameters", 0, key)
        if not _IDENTIFIER.match(key) or key in RESERVED:
            raise _fail(f"parameter name {key!r} is not allowed", line, key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise _fail(f"parameter {key} must be a number, got {value!r}", line, value)
        if isinstance(value, int) and abs(value) > _LARGEST_INT:
            raise _fail(f"parameter {key} is too large ({len(str(value))} digits)", line, value)
        if not math.isfinite(value):
            raise _fail(f"parameter {key} must be finite, got {value!r}", line, value)
        params[key] = float(value)

    raw_joints = data.get("joints")
    if raw_joints is None:  # the table as a whole is wrong, as with a missing convention
        raise _fail("no joints: add one [[joints]] table per joint, base to tip", 1)
    if not isinstance(raw_joints, list) or not all(isinstance(j, dict) for j in raw_joints):
        raise _fail("joints must be an array of tables ([[joints]])", lines.of("", 0, "joints"))
    if not raw_joints:
        raise _fail(
            "no joints: add one [[joints]] table per joint, base to tip",
            lines.of("", 0, "joints"),
        )
    joints = tuple(_joint(j, i, lines, params) for i, j in enumerate(raw_joints))
    _check_names(joints, lines)

    base = _offset(data, "base", lines, params)
    tool = _offset(data, "tool", lines, params)
    return Table(
        name=name,
        convention=convention,
        parameters=tuple(params.items()),
        joints=joints,
        base=base,
        tool=tool,
        source=source,
    )


def _joint(raw: dict[str, Any], index: int, lines: TomlLines, params: dict[str, float]) -> Joint:
    where = f"joint {index + 1}"

    def line_of(key: str | None = None) -> int | None:
        return lines.of("joints", index, key)

    _check_keys(raw, (*_JOINT_REQUIRED, *_JOINT_OPTIONAL, "placement", "name", "flip"), where,
                line_of)  # fmt: skip
    for key in _JOINT_REQUIRED:
        if key not in raw:
            raise _fail(f'{where}: missing key "{key}"', line_of())
    kind = raw["type"]
    if kind not in JOINT_TYPES:
        raise _fail(
            f'{where}: type must be "revolute" or "prismatic", got {kind!r}', line_of("type"), kind
        )
    fields = {
        key: _expression(raw[key], f"{where} {key}", line_of(key), params, geometry=True)
        for key in DH_FIELDS
    }
    limits = raw["limits"]
    if not isinstance(limits, list) or len(limits) != 2:
        raise _fail(f"{where}: limits must be [lower, upper]", line_of("limits"), limits)
    lower, upper = (_expression(v, f"{where} limits", line_of("limits"), params) for v in limits)
    if not lower.evaluate(params) < upper.evaluate(params):
        raise _fail(
            f"{where}: limits are inverted or empty: lower {lower.evaluate(params)!r}"
            f" must be below upper {upper.evaluate(params)!r}",
            line_of("limits"),
            limits,
        )
    optional: dict[str, Expression] = {}
    for key in _JOINT_OPTIONAL:
        if key in raw:
            optional[key] = _expression(raw[key], f"{where} {key}", line_of(key), params)
            if not optional[key].evaluate(params) > 0.0:
                raise _fail(f"{where}: {key} must be positive", line_of(key), raw[key])
    placement = None
    if "placement" in raw:
        placement = _xyz_rpy(raw["placement"], f"{where} placement", line_of("placement"), params)
    name = raw.get("name")
    if name is not None and (problem := joint_name_problem(name, index)) is not None:
        raise _fail(f"{where}: {problem}", line_of("name"), name)
    flip = raw.get("flip", False)
    if not isinstance(flip, bool):  # TOML's true / false only: "yes" or 1 is a typo
        raise _fail(f"{where}: flip must be true or false, got {flip!r}", line_of("flip"), flip)
    return Joint(type=kind, a=fields["a"], alpha=fields["alpha"], d=fields["d"],
                 theta=fields["theta"], limits=(lower, upper), **optional, placement=placement,
                 name=name, flip=flip)  # fmt: skip


def _check_names(joints: tuple[Joint, ...], lines: TomlLines) -> None:
    """Two joints of one table never share a name (each heads its own column)."""
    seen: dict[str, int] = {}
    for i, joint in enumerate(joints):
        if joint.name is not None and seen.setdefault(joint.name, i) != i:
            raise _fail(
                f"joint {i + 1}: name {joint.name!r} is joint {seen[joint.name] + 1}'s too",
                lines.of("joints", i, "name"),
                joint.name,
            )


def joint_name_problem(name: Any, index: int) -> str | None:
    """What makes ``name`` unfit to name joint ``index`` (0-based), or None: it heads a
    measurement column (docs/commands.md, "Measurement files"), so it must not be another
    joint's ``qK`` nor a column of positions or orientations."""
    problem = name_problem(name)
    if problem is not None:
        return problem
    match = re.fullmatch(r"q(\d+)", name)
    if match and int(match.group(1)) != index + 1:
        return f"name {name!r} is joint {match.group(1)}'s column (q{match.group(1)})"
    if re.fullmatch(r"[xyz]\d*|roll|pitch|yaw|index", name):
        return f"name {name!r} is the name of a measurement column"
    return None


def _xyz_rpy(raw: Any, where: str, line: int | None, params: dict[str, float]) -> Offset:
    """A joint's ``placement = {xyz = [x, y, z], rpy = [r, p, y]}``."""
    if not isinstance(raw, dict):
        raise _fail(f"{where} must be a table: {{xyz = [x, y, z], rpy = [r, p, y]}}", line, raw)
    _check_keys(raw, _OFFSET_KEYS, where, lambda _: line)
    parts = []
    for key in _OFFSET_KEYS:
        value = raw.get(key, [0.0, 0.0, 0.0])
        if not isinstance(value, list) or len(value) != 3:
            raise _fail(f"{where} {key} must be a list of three values", line, value)
        parts.append(tuple(_expression(v, f"{where} {key}", line, params, True) for v in value))
    return Offset.of(xyz=parts[0], rpy=parts[1])


def _offset(
    data: dict[str, Any], which: str, lines: TomlLines, params: dict[str, float]
) -> Offset | None:
    if which not in data:
        return None
    raw = data[which]
    if not isinstance(raw, dict):
        raise _fail(f"[{which}] must be a table with xyz and rpy", lines.of("", 0, which))
    _check_keys(raw, _OFFSET_KEYS, f"[{which}]", lambda k: lines.of(which, 0, k))
    parts = []
    for key in _OFFSET_KEYS:
        value = raw.get(key, [0.0, 0.0, 0.0])
        line = lines.of(which, 0, key)
        if not isinstance(value, list) or len(value) != 3:
            raise _fail(f"[{which}] {key} must be a list of three values", line, value)
        parts.append(tuple(_expression(v, f"[{which}] {key}", line, params, True) for v in value))
    return Offset.of(xyz=parts[0], rpy=parts[1])


def table_to_dict(table: Table) -> dict[str, Any]:
    """The TOML document of a table, as plain data."""
    doc: dict[str, Any] = {"name": table.name, "convention": table.convention}
    if table.parameters:
        doc["parameters"] = dict(table.parameters)
    for which in ("base", "tool"):
        offset = getattr(table, which)
        if offset is not None:
            doc[which] = {
                "xyz": [e.to_toml() for e in offset.xyz],
                "rpy": [e.to_toml() for e in offset.rpy],
            }
    joints = []
    for joint in table.joints:
        entry: dict[str, Any] = {"type": joint.type}
        if joint.name is not None:
            entry["name"] = joint.name
        for key in DH_FIELDS:
            entry[key] = getattr(joint, key).to_toml()
        entry["limits"] = [e.to_toml() for e in joint.limits]
        for key in _JOINT_OPTIONAL:
            value = getattr(joint, key)
            if value is not None:
                entry[key] = value.to_toml()
        if joint.flip:
            entry["flip"] = True
        if joint.placement is not None:
            entry["placement"] = {
                "xyz": [e.to_toml() for e in joint.placement.xyz],
                "rpy": [e.to_toml() for e in joint.placement.rpy],
            }
        joints.append(entry)
    doc["joints"] = joints
    return doc


def dump_table(table: Table, comment: str | None = None) -> str:
    """The TOML text of a table; ``comment`` lines go first, each prefixed with ``#``.

    ``table``: a :class:`Table`; ``comment``: text put first as ``#`` lines (default none).
    Returns the text, which :func:`parse_table` reads back to an equal table (expressions
    stay expressions).  Raises :class:`TableError` for a value TOML cannot hold.
    """
    header = ""
    if comment:
        header = "".join(f"# {line}".rstrip() + "\n" for line in comment.splitlines()) + "\n"
    return header + tomli_w.dumps(table_to_dict(table))


def save_table(table: Table, path: str | Path, comment: str | None = None) -> None:
    """Write a table file atomically (a temporary file, then a rename).

    ``table``: a :class:`Table`; ``path``: the file (its folder is made when missing);
    ``comment``: as for :func:`dump_table`.  Returns None.  Raises :class:`RobokinError`
    when the file cannot be written (nothing is left behind).
    """
    atomic_write(path, dump_table(table, comment))
