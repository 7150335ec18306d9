"""Table files: the built-in arms, round trips through dump_table, and every bad input."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
from dh_reference import BUILTINS, PROPERTY, Arm, arm_toml, arms
from hypothesis import given

from robokin.errors import TableError
from robokin.model.tables import BUILTIN_ARMS, dump_table, load_table, parse_table, save_table

GOOD = """\
# a two-joint test arm
name = "two"
convention = "standard"

[parameters]
l1 = 0.5
l2 = 0.25

[[joints]]
type = "revolute"
a = "l1"
alpha = "pi / 2"
d = 0.1
theta = 0.0
limits = [-1.5, 1.5]

[[joints]]
type = "prismatic"
a = "l2"
alpha = 0.0
d = 0.0
theta = 0.3
limits = [0.0, 0.4]

[tool]
xyz = [0.0, 0.0, 0.1]
rpy = [0.0, 0.0, 0.0]
"""


def line_of(text: str, marker: str, occurrence: int = 1) -> int:
    """1-based number of the line holding the ``occurrence``-th ``marker``."""
    seen = 0
    for number, line in enumerate(text.splitlines(), start=1):
        if marker in line:
            seen += 1
            if seen == occurrence:
                return number
    raise AssertionError(f"{marker!r} not in the test text")


@dataclass(frozen=True)
class Bad:
    id: str
    old: str
    new: str
    marker: str | None  # the line the error must name (None: line 1)
    message: str
    occurrence: int = 1

    def text(self) -> str:
        assert GOOD.count(self.old) == 1, self.old
        return GOOD.replace(self.old, self.new)

    def line(self) -> int:
        return 1 if self.marker is None else line_of(self.text(), self.marker, self.occurrence)


BAD = [
    Bad("malformed", "theta = 0.3", "theta = = 0.3", "theta = = 0.3", "malformed TOML"),
    Bad("unterminated", 'a = "l2"', 'a = "l2', 'a = "l2', "malformed TOML"),
    Bad("duplicate", "alpha = 0.0\n", "alpha = 0.0\nalpha = 1.0\n", "alpha = 1.0", "malformed"),
    Bad(
        "top-key",
        'convention = "standard"\n',
        'convention = "standard"\ncolour = 1\n',
        "colour",
        "unknown key 'colour'",
    ),
    Bad("top-table", "[tool]", "[extras]\nx = 1\n\n[tool]", "[extras]", "unknown key 'extras'"),
    Bad(
        "joint-key",
        "theta = 0.3\n",
        "theta = 0.3\nthetta = 1.0\n",
        "thetta",
        "unknown key 'thetta' in joint 2",
    ),
    Bad(
        "tool-key",
        "rpy = [0.0, 0.0, 0.0]",
        "rpy = [0.0, 0.0, 0.0]\nxzy = [1, 2, 3]",
        "xzy",
        "unknown key 'xzy' in \\[tool\\]",
    ),
    Bad(
        "base-key",
        "[tool]",
        "[base]\nrpq = [0, 0, 0]\n\n[tool]",
        "rpq",
        "unknown key 'rpq' in \\[base\\]",
    ),
    Bad("missing-key", "alpha = 0.0\n", "", "[[joints]]", 'joint 2: missing key "alpha"', 2),
    Bad("missing-convention", 'convention = "standard"\n', "", None, "missing key"),
    Bad("bad-convention", '"standard"', '"craig"', "convention", "convention must be"),
    Bad("bad-type", '"prismatic"', '"helical"', "helical", "type must be"),
    Bad("boolean", "d = 0.0", "d = true", "d = true", "joint 2 d"),
    Bad("array", "d = 0.0", "d = [1.0]", "d = [1.0]", "joint 2 d"),
    Bad("word", "d = 0.0", 'd = "zero"', "zero", "unknown name 'zero'"),
    Bad("nan", "d = 0.0", "d = nan", "d = nan", "finite"),
    Bad("inf-limit", "limits = [0.0, 0.4]", "limits = [0.0, inf]", "inf]", "finite"),
    Bad("inf-param", "l2 = 0.25", "l2 = -inf", "l2 = -inf", "finite"),
    Bad("nan-tool", "xyz = [0.0, 0.0, 0.1]", "xyz = [0.0, nan, 0.1]", "nan", "finite"),
    Bad("string-param", "l2 = 0.25", 'l2 = "0.25"', "l2 = ", "must be a number"),
    Bad("reserved-param", "l2 = 0.25", "l2 = 0.25\npi = 3.0", "pi = 3.0", "not allowed"),
    Bad("unknown-name", 'a = "l2"', 'a = "l3"', "l3", "unknown name 'l3'"),
    Bad(
        "import",
        'a = "l2"',
        "a = \"__import__('os')\"",
        "__import__",
        "unexpected character|unknown function",
    ),
    Bad("attribute", 'a = "l2"', 'a = "l2.real"', "l2.real", "attribute access"),
    Bad("huge", 'a = "l2"', 'a = "10 ** 10 ** 10"', "10 ** 10", "too large"),
    Bad("division", 'a = "l2"', 'a = "l2 / 0"', "l2 / 0", "division by zero"),
    Bad("domain", 'a = "l2"', 'a = "acos(l2 + 1)"', "acos", "domain"),
    Bad("inverted", "[0.0, 0.4]", "[0.4, 0.0]", "[0.4, 0.0]", "inverted"),
    Bad("empty-range", "[0.0, 0.4]", "[0.4, 0.4]", "[0.4, 0.4]", "inverted or empty"),
    Bad("inverted-expr", "[-1.5, 1.5]", '["l1", "-l1"]', '"-l1"', "inverted"),
    Bad("limits-length", "[0.0, 0.4]", "[0.0]", "limits = [0.0]", "limits must be"),
    Bad("radius", "theta = 0.3\n", "theta = 0.3\nradius = -0.1\n", "radius", "positive"),
    Bad("no-joints", GOOD[GOOD.index("[[joints]]") : GOOD.index("[tool]")], "", None, "no joints"),
    Bad("control-name", 'name = "two"', 'name = "two\\u0007"', "name =", "control characters"),
]


@pytest.mark.parametrize("bad", BAD, ids=[b.id for b in BAD])
def test_each_bad_input_names_its_line(bad: Bad) -> None:
    with pytest.raises(TableError, match=bad.message) as info:
        parse_table(bad.text(), source="arm.toml")
    error = info.value
    assert (error.file, error.line) == ("arm.toml", bad.line())
    assert str(error).startswith(f"arm.toml:{bad.line()}: ")
    assert "\n" not in str(error)


def test_an_inline_joint_with_an_unknown_key_names_the_joints_line() -> None:
    text = 'convention = "modified"\n\njoints = [{type = "revolute", a = 0, alpha = 0,' + (
        " d = 0, theta = 0, limits = [-1, 1], colour = 1}]\n"
    )
    with pytest.raises(TableError, match="unknown key 'colour' in joint 1") as info:
        parse_table(text, source="inline.toml")
    assert info.value.line == 3


def test_an_empty_joints_array_names_its_line() -> None:
    text = 'name = "none"\nconvention = "standard"\njoints = []\n'
    with pytest.raises(TableError, match="no joints") as info:
        parse_table(text, source="none.toml")
    assert info.value.line == 3


def test_a_table_may_sit_where_an_entry_has_no_derivative() -> None:
    # prp with both offsets zero: a = sqrt(0) is 0 even though d a / d l1 is undefined there
    text = GOOD.replace("l1 = 0.5", "l1 = 0.0").replace('a = "l1"', 'a = "sqrt(l1**2 + l1**2)"')
    assert parse_table(text).rows()[0].a == 0.0


def test_the_good_text_is_good() -> None:
    table = parse_table(GOOD, source="arm.toml")
    assert (table.name, table.convention, table.n, table.source) == (
        "two",
        "standard",
        2,
        "arm.toml",
    )
    first, second = table.rows()
    assert (first.type, first.a, first.alpha, first.d) == ("revolute", 0.5, math.pi / 2, 0.1)
    assert (second.type, second.a, second.theta, second.lower, second.upper) == (
        "prismatic",
        0.25,
        0.3,
        0.0,
        0.4,
    )
    assert table.tool_matrix()[2, 3] == 0.1 and table.base is None


@pytest.mark.parametrize("name", BUILTIN_ARMS)
def test_builtin_arms_hold_spec_section_2(name: str) -> None:
    table, spec = load_table(name), BUILTINS[name]
    assert (table.name, table.convention, table.n) == (spec.name, spec.convention, spec.n)
    assert table.base is None and table.tool is None
    for row, expected in zip(table.rows(), spec.rows, strict=True):
        assert row.type == expected.type
        for key in ("a", "alpha", "d", "theta", "lower", "upper"):
            assert getattr(row, key) == pytest.approx(getattr(expected, key), abs=1e-15), key


def test_builtin_parameters_are_named_as_in_the_spec() -> None:
    assert load_table("anthropomorphic").params == {"l1": 2.0, "l2": 2.0, "l3": 2.0}
    assert load_table("rrrr").params == {"l1": 0.4, "l2": 1.0, "l3": 0.8, "l4": 0.3}
    assert load_table("prp").params == {"l1": 0.3, "l2": 0.4, "l3": 0.2}
    # the parameters drive the rows: a changed l2 moves the prp's first link
    moved = load_table("prp").with_parameters({"l2": 0.3})
    assert moved.rows()[0].a == pytest.approx(math.sqrt(0.18), abs=1e-15)
    assert moved.rows()[0].theta == pytest.approx(math.pi / 4, abs=1e-15)
    with pytest.raises(
        TableError, match=r"prp has no parameter 'l9' \(parameters: l1, l2, l3\)"
    ) as info:
        load_table("prp").with_parameters({"l9": 1.0})
    assert info.value.value == "l9"


@pytest.mark.parametrize("name", BUILTIN_ARMS)
def test_dump_then_parse_gives_the_same_builtin(name: str) -> None:
    table = load_table(name)
    text = dump_table(table, comment="regenerated\nby a test")
    assert text.startswith("# regenerated\n# by a test\n")
    again = parse_table(text)
    assert again == table
    assert again.rows() == table.rows()
    assert dump_table(again) == dump_table(table)


@PROPERTY
@given(arms())
def test_dump_then_parse_gives_the_same_random_table(arm: Arm) -> None:
    table = parse_table(arm_toml(arm))
    for row, expected in zip(table.rows(), arm.rows, strict=True):  # numbers read exactly
        assert (row.type, row.a, row.alpha, row.d, row.theta, row.lower, row.upper) == (
            expected.type,
            expected.a,
            expected.alpha,
            expected.d,
            expected.theta,
            expected.lower,
            expected.upper,
        )
    again = parse_table(dump_table(table))
    assert again == table
    assert again.rows() == table.rows()
    assert (again.base_matrix() == table.base_matrix()).all()
    assert (again.tool_matrix() == table.tool_matrix()).all()


def test_dump_keeps_expressions_optional_keys_and_offsets(tmp_path) -> None:
    text = GOOD.replace(
        "theta = 0.3\n", "theta = 0.3\neffort = 20\nvelocity = 0.5\nradius = 0.03\n"
    )
    text += '\n[base]\nxyz = ["l1", 0.0, 0.2]\nrpy = [0.0, "pi / 2", 0.0]\n'
    table = parse_table(text)
    path = tmp_path / "sub" / "two.toml"
    save_table(table, path, comment="saved")
    loaded = load_table(path)
    assert loaded == table
    assert loaded.joints[0].a.source == "l1" and loaded.base.rpy[1].source == "pi / 2"
    assert (loaded.rows()[1].effort, loaded.rows()[1].velocity) == (20.0, 0.5)
    assert loaded.rows()[1].radius == 0.03
    assert loaded.source == str(path)


def test_name_defaults_to_the_file_stem_and_may_hold_markup(tmp_path) -> None:
    path = tmp_path / "my_arm.toml"
    path.write_text(GOOD.replace('name = "two"\n', ""))
    assert load_table(path).name == "my_arm"
    tricky = "a & b <c> \"d\" 'e'"
    table = parse_table(GOOD.replace('"two"', '"a & b <c> \\"d\\" \'e\'"'))
    assert table.name == tricky
    assert parse_table(dump_table(table)).name == tricky


def test_load_table_refuses_what_is_not_a_table_file(tmp_path) -> None:
    with pytest.raises(TableError, match="unknown arm 'puma'"):
        load_table("puma")
    with pytest.raises(TableError, match="no such file") as info:
        load_table(tmp_path / "missing.toml")
    assert info.value.file == str(tmp_path / "missing.toml")
    with pytest.raises(TableError, match="not a file"):
        load_table(tmp_path)
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00name")
    with pytest.raises(TableError, match="UTF-8") as info:
        load_table(binary)
    assert info.value.file == str(binary)


def test_errors_from_a_file_name_the_file(tmp_path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(GOOD.replace("[0.0, 0.4]", "[0.4, 0.0]"))
    with pytest.raises(TableError) as info:
        load_table(path)
    assert (info.value.file, info.value.line) == (str(path), line_of(path.read_text(), "[0.4"))
