"""Measurement files: reading, writing, and every kind of bad file (through the CLI)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import robokin
from robokin.calibration.simulation import simulate
from robokin.cli import main
from robokin.errors import MeasurementError
from robokin.io import csv_block
from robokin.io.measurements import (
    Measurements,
    outside_limits,
    read_measurements,
    write_measurements,
)

ROOT = Path(__file__).resolve().parents[1]
GOOD_HEADER = "index,q1,q2,q3,x,y,z\n"
GOOD_ROW = "0,0.1,0.2,0.3,1.0,2.0,3.0\n"


def test_written_measurements_read_back_exactly(tmp_path: Path) -> None:
    table = robokin.load_table("prp")
    m = simulate(table, 50, 0.01, seed=4)
    write_measurements(m, tmp_path / "m.csv")
    back = read_measurements(tmp_path / "m.csv", table)
    assert np.array_equal(back.q, m.q)
    assert np.array_equal(back.x, m.x)
    assert back.index.tolist() == list(range(50))


def test_simulated_joint_values_are_within_limits_and_seeded() -> None:
    table = robokin.load_table("prp")
    a = simulate(table, 2000, 0.0, seed=1)
    lower, upper = table.limits()
    assert np.all(a.q >= lower) and np.all(a.q <= upper)
    # noise-free positions are the model's
    assert np.abs(a.x - robokin.fk_batch(table, a.q)[:, :3, 3]).max() < 1e-15
    assert np.array_equal(simulate(table, 10, 0.1, seed=7).x, simulate(table, 10, 0.1, seed=7).x)
    assert not np.array_equal(
        simulate(table, 10, 0.1, seed=7).x, simulate(table, 10, 0.1, seed=8).x
    )


def test_columns_are_found_by_name_in_any_order(tmp_path: Path) -> None:
    path = tmp_path / "m.csv"
    path.write_text("index,x,y,z,q3,q2,q1\n5,1.0,2.0,3.0,0.3,0.2,0.1\n")
    m = read_measurements(path, robokin.load_table("anthropomorphic"))
    assert m.q.tolist() == [[0.1, 0.2, 0.3]]
    assert m.x.tolist() == [[1.0, 2.0, 3.0]]
    assert m.index.tolist() == [5]


def test_joint_and_marker_columns_are_contiguous_copies_in_either_layout(tmp_path: Path) -> None:
    """Consecutive columns (copied as a slice) and scattered ones (copied by index) read to
    the same values, each a C-ordered array of its own, in metres and radians."""
    table = robokin.load_table("anthropomorphic")
    rows = [(k, 0.1 * k, 0.2, 30.0 + k, 1.5, -2.0 * k, 3.0) for k in range(4)]
    plain, mixed = tmp_path / "plain.csv", tmp_path / "mixed.csv"
    plain.write_text(
        "index,q1,q2,q3,x,y,z\n" + "".join(",".join(map(repr, r)) + "\n" for r in rows)
    )
    mixed.write_text("z,q2,x,index,q1,y,q3\n" + "".join(
        ",".join(repr(r[k]) for k in (6, 2, 4, 0, 1, 5, 3)) + "\n" for r in rows))  # fmt: skip
    a, b = (read_measurements(p, table, units="mm", angles="deg") for p in (plain, mixed))
    for m in (a, b):
        for values in (m.q, m.x):
            assert values.flags.c_contiguous and values.flags.owndata
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.q[:, 2], np.radians([30.0, 31.0, 32.0, 33.0]))
    np.testing.assert_array_equal(a.x[:, 0], np.full(4, 1.5e-3))


def test_pandas_style_empty_index_name_is_accepted(tmp_path: Path) -> None:
    path = tmp_path / "m.csv"
    path.write_text(",q1,q2,q3,x,y,z\n" + GOOD_ROW)
    assert read_measurements(path, robokin.load_table("anthropomorphic")).n_samples == 1


BAD_FILES = {
    "non-numeric cell": (GOOD_HEADER + GOOD_ROW + "1,0.1,abc,0.3,1,2,3\n", 3,
                         "'abc' is not a number"),
    "nan": (GOOD_HEADER + GOOD_ROW + "1,0.1,0.2,0.3,nan,2,3\n", 3, "not a finite number"),
    "infinity": (GOOD_HEADER + "0,0.1,0.2,inf,1,2,3\n", 2, "not a finite number"),
    "empty cell": (GOOD_HEADER + "0,0.1,,0.3,1,2,3\n", 2, "empty cell"),
    "ragged row": (GOOD_HEADER + GOOD_ROW + GOOD_ROW.replace("0,", "1,", 1) + "2,0.1,0.2\n", 4,
                   "ragged row"),
    "missing column": ("index,q1,q2,q3,x,y\n0,0.1,0.2,0.3,1,2\n", 1, "missing column 'z'"),
    "empty file": ("", 1, "empty file"),
    "header only": (GOOD_HEADER, 1, "no samples"),
    "wrong joint count": ("index,q1,q2,q3,q4,x,y,z\n0,0.1,0.2,0.3,0.4,1,2,3\n", 1,
                          "anthropomorphic has 3 joints"),
    "repeated index": (GOOD_HEADER + GOOD_ROW + GOOD_ROW, 3, "repeats the sample on line 2"),
    "fractional index": (GOOD_HEADER + GOOD_ROW.replace("0,", "0.5,", 1), 2, "not a whole number"),
}  # fmt: skip


@pytest.mark.parametrize("kind", sorted(BAD_FILES))
def test_bad_file_is_refused_with_its_line_and_nothing_written(
    kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text, line, message = BAD_FILES[kind]
    path = tmp_path / "bad.csv"
    path.write_text(text)
    out_dir = tmp_path / "out"
    status = main(["calibrate", "anthropomorphic", str(path), "--out-dir", str(out_dir)])
    err = capsys.readouterr().err
    assert status == 2
    assert err.count("\n") == 1, err
    assert err.startswith(f"robokin: error: {path}:{line}: "), err
    assert message in err
    assert "Traceback" not in err
    assert not out_dir.exists()
    # the library raises the same error with the same location
    with pytest.raises(MeasurementError) as info:
        read_measurements(path, robokin.load_table("anthropomorphic"))
    assert (info.value.file, info.value.line) == (str(path), line)


def test_binary_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "m.csv"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR")
    status = main(["calibrate", "anthropomorphic", str(path), "--out-dir", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert status == 2 and "not a text file" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_missing_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "absent.csv"
    status = main(["calibrate", "anthropomorphic", str(path), "--out-dir", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert status == 2 and err == f"robokin: error: {path}: no such file\n"


def test_limits_too_far_apart_to_sample_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = tmp_path / "wide.toml"
    table.write_text(
        'name = "wide"\nconvention = "standard"\n[[joints]]\ntype = "revolute"\na = 1.0\n'
        "alpha = 0.0\nd = 0.0\ntheta = 0.0\nlimits = [-1e308, 1e308]\n"
    )
    out = tmp_path / "m.csv"
    assert main(["simulate", str(table), "-n", "5", "--noise", "0", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == f"robokin: error: {table}: joint 1: limits too far apart to sample\n"
    assert not out.exists()


@pytest.mark.parametrize(
    ("edit", "line", "message"),
    [
        (lambda t: t.replace("\n1,", "\n1," + "9" * 140_000 + ",", 1), 3, "field limit"),
        (lambda t: t.replace("\n2,", "\n2\r,", 1), 4, "ragged row"),
    ],
)
def test_hostile_cells_are_located_errors(
    edit, line: int, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "m.csv"
    path.write_text(edit((ROOT / "data/measurements.csv").read_text()), newline="")
    status = main(["calibrate", "anthropomorphic", str(path), "--out-dir", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1, err
    assert err.startswith(f"robokin: error: {path}:{line}: ") and message in err, err
    assert not (tmp_path / "o").exists()


def test_huge_values_are_refused_before_they_overflow(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = robokin.load_table("anthropomorphic")
    path = tmp_path / "m.csv"
    path.write_text(GOOD_HEADER + GOOD_ROW + "1,0.1,0.2,0.3,1e155,2,3\n")
    with pytest.raises(MeasurementError, match="too large") as info:
        read_measurements(path, table)
    assert info.value.line == 3
    for loss in ("linear", "huber"):
        out = tmp_path / "out"
        status = main(["calibrate", "anthropomorphic", str(path), "--loss", loss,
                       "--out-dir", str(out)])  # fmt: skip
        err = capsys.readouterr().err
        assert status == 2 and err.count("\n") == 1, err
        assert err.startswith(f"robokin: error: {path}:3: ") and "too large" in err, err
        assert not out.exists()


def test_cr_line_endings_read_as_lines(tmp_path: Path) -> None:
    table = robokin.load_table("anthropomorphic")
    text = (ROOT / "data/measurements.csv").read_text()
    path = tmp_path / "mac.csv"
    path.write_text(text.replace("\n", "\r"), newline="")
    plain = read_measurements(ROOT / "data/measurements.csv", table)
    mac = read_measurements(path, table)
    np.testing.assert_array_equal(mac.q, plain.q)
    np.testing.assert_array_equal(mac.x, plain.x)


# --- the fast path (robokin/io/csv_block.py) against the validating reader -------------------

PARSERS = ("polars", "loadtxt")


def _read_with(path: Path, table: robokin.Table, parser: str, monkeypatch: pytest.MonkeyPatch,
               **units: str) -> tuple[Measurements | None, str | None, bool]:  # fmt: skip
    """``read_measurements`` through one way: "validating" (the fast path off), "polars" or
    "loadtxt"; the measurements or the error's text, and whether the fast path answered."""
    from robokin.io import measurements

    answered = []

    def spy(*args: object) -> csv_block.Block | None:
        block = None if parser == "validating" else csv_block.numeric_block(*args)
        answered.append(block is not None)
        return block

    with monkeypatch.context() as patch:
        patch.setattr(measurements, "numeric_block", spy)
        patch.setattr(csv_block, "POLARS_FROM", 0 if parser == "polars" else 1 << 62)
        if parser == "loadtxt":
            patch.delitem(sys.modules, "polars", raising=False)
        try:
            return read_measurements(path, table, **units), None, any(answered)
        except MeasurementError as exc:
            return None, str(exc), any(answered)


def _same_bits(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _assert_identical(fast: Measurements, slow: Measurements) -> None:
    for name in ("index", "q", "x", "rotations", "lines"):
        assert _same_bits(getattr(fast, name), getattr(slow, name)), name


def _number_text(value: float, style: int) -> str:
    """``value`` written as instruments write numbers."""
    if style == 0:
        return repr(value)
    if style == 1:
        return f"{value:.6e}"
    if style == 2:
        return f"{value:+.9f}"
    if style == 3:
        return f"{value:.12g}"
    return f"{value:.25f}"  # more digits than a double holds


@st.composite
def measurement_files(draw: st.DrawFn) -> tuple[str, dict[str, str]]:
    """A measurements file of the anthropomorphic arm: columns in any order, one marker or
    several, orientations or not, an index or not, ignored columns, numbers in several
    forms, and sometimes comments, blank lines, CR LF endings or one bad cell."""
    markers = draw(st.integers(1, 3))
    rpy = markers == 1 and draw(st.booleans())
    columns = ["q1", "q2", "q3"]
    columns += ["x", "y", "z"] if markers == 1 and draw(st.booleans()) else [
        f"{c}{k}" for k in range(1, markers + 1) for c in "xyz"]  # fmt: skip
    columns += ["roll", "pitch", "yaw"] if rpy else []
    extra = draw(st.sampled_from([[], ["temperature"], ["note", "operator"]]))
    index = draw(st.sampled_from([None, "index", ""]))
    columns = draw(st.permutations(columns + extra))
    if index is not None:
        columns = [index, *columns] if index == "" else draw(st.permutations([index, *columns]))
    rows = draw(st.integers(1, 40))
    value = st.floats(-1e6, 1e6, allow_nan=False, allow_subnormal=True) | st.sampled_from(
        [0.0, -0.0, 1e-320, 2.2250738585072014e-308, 0.1, 1e15, -1e15, 123456789.01234567]
    )
    style = draw(st.integers(0, 4))
    first = draw(st.integers(-5, 5))
    lines = []
    for k in range(rows):
        cells = []
        for name in columns:
            if name in ("index", ""):
                cells.append(str(first + 3 * k))
            elif name in extra:
                cells.append(draw(st.sampled_from(["21.5", "ok", "", "a b", "#3"])))
            else:
                cells.append(_number_text(draw(value), style))
        lines.append(",".join(cells))
    if draw(st.booleans()):  # comments and blank lines among the rows
        for _ in range(draw(st.integers(1, 4))):
            at = draw(st.integers(0, len(lines)))
            lines.insert(at, draw(st.sampled_from(["", "# a comment", "   ", "#,,,"])))
    if draw(st.integers(0, 4)) == 0:  # one bad cell
        row = draw(st.integers(0, len(lines) - 1))
        cells = lines[row].split(",")
        at = draw(st.integers(0, len(cells) - 1))
        cells[at] = draw(st.sampled_from(["abc", "nan", "inf", "1e400", "1e16", "", "1,2",
                                          "0x10", "1_000", "1.5.1", "--1", "3\x1f",
                                          "\x1c0.5"]))  # fmt: skip
        lines[row] = ",".join(cells)
    body = ",".join(columns) + "\n" + "\n".join(lines) + "\n" * draw(st.integers(0, 3))
    if draw(st.integers(0, 5)) == 0:
        body = "# from the tracker\n" + body
    if draw(st.integers(0, 5)) == 0:
        body = body.replace("\n", "\r\n")
    units = draw(st.sampled_from([{}, {"units": "mm", "angles": "deg"}]))
    return body, units


@settings(max_examples=150, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])  # fmt: skip
@given(case=measurement_files())
def test_fast_path_reads_bit_for_bit_what_the_validating_reader_reads(
    case: tuple[str, dict[str, str]], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    text, units = case
    table = robokin.load_table("anthropomorphic")
    path = tmp_path / "m.csv"
    path.write_bytes(text.encode())
    slow, slow_error, _ = _read_with(path, table, "validating", monkeypatch, **units)
    for parser in PARSERS:
        fast, fast_error, _ = _read_with(path, table, parser, monkeypatch, **units)
        assert fast_error == slow_error, parser
        if slow is not None:
            assert fast is not None
            _assert_identical(fast, slow)


@pytest.mark.parametrize("separator", ["\x1c", "\x1d", "\x1e", "\x1f"])
@pytest.mark.parametrize("cell", ["3{}", "{}3"])
def test_separators_by_a_number_are_refused_by_every_parser(
    separator: str, cell: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # numpy's loadtxt takes the information separators for space around a number, float()
    # does not: the fast path must refuse the cell as the validating reader does
    table = robokin.load_table("anthropomorphic")
    path = tmp_path / "m.csv"
    path.write_text(f"q1,q2,q3,x,y,z\n0,0,0,1,2,3\n0,0,0,1,2,{cell.format(separator)}\n")
    _, slow_error, _ = _read_with(path, table, "validating", monkeypatch)
    assert slow_error is not None and f"{path}:3: column z" in slow_error
    for parser in PARSERS:
        assert _read_with(path, table, parser, monkeypatch)[1] == slow_error, parser


def test_fast_path_answers_for_plain_files_and_comments(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The fast path is taken (not only correct when it is): plain rows, and rows between
    comments and blank lines, with both parsers."""
    table = robokin.load_table("anthropomorphic")
    plain = (ROOT / "data/measurements.csv").read_text()
    header, *rows = plain.splitlines()
    commented = "# tracker log\n" + header + "\n\n" + "\n# pause\n".join(rows) + "\n\n"
    for text in (plain, commented):
        path = tmp_path / "m.csv"
        path.write_text(text)
        slow, _, _ = _read_with(path, table, "validating", monkeypatch)
        assert slow is not None
        for parser in PARSERS:
            fast, error, answered = _read_with(path, table, parser, monkeypatch)
            assert answered and error is None and fast is not None, parser
            _assert_identical(fast, slow)


DECIMALS = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.builds(lambda digits, exponent, sign: f"{sign}{digits[:1]}.{digits[1:]}e{exponent}",
              st.text("0123456789", min_size=1, max_size=40), st.integers(-330, 310),
              st.sampled_from(["", "-", "+"])),
    # halfway between two doubles, and a hair either side: the hard cases of rounding
    st.floats(1e-300, 1e300).map(lambda v: f"{(v + float(np.nextafter(v, np.inf))) / 2:.17e}"),
    st.integers(0, 2**64).map(str),
)  # fmt: skip


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(st.lists(DECIMALS, min_size=3, max_size=60).filter(lambda c: len(c) % 3 == 0))
def test_both_parsers_round_each_decimal_as_python_does(cells: list[str]) -> None:
    """polars and numpy's loadtxt give, for every decimal string, the double Python's
    ``float`` gives (the block's values are only the same as the validating reader's
    because of this)."""
    rows = [",".join(cells[k : k + 3]) for k in range(0, len(cells), 3)]
    data = ("a,b,c\n" + "\n".join(rows) + "\n").encode()
    expected = np.array([float(c) for c in cells]).reshape(-1, 3)
    for parse in (csv_block._polars, csv_block._loadtxt):
        values = parse(data, 6, len(data) - 1, len(rows), 3, [0, 1, 2])
        assert values is not None, parse.__name__
        assert np.ascontiguousarray(values).tobytes() == expected.tobytes(), parse.__name__


def _blank_and_bad(draw: st.DrawFn, lines: list[str], fillers: list[str], bad: list[str]) -> None:
    """Sometimes one of ``fillers`` (a blank or comment line) among ``lines``, and sometimes
    one cell replaced by one of ``bad``, in place."""
    if draw(st.booleans()):
        lines.insert(draw(st.integers(0, len(lines))), draw(st.sampled_from(fillers)))
    if draw(st.integers(0, 3)) == 0:
        row = draw(st.integers(0, len(lines) - 1))
        cells = lines[row].split(",")
        cells[draw(st.integers(0, len(cells) - 1))] = draw(st.sampled_from(bad))
        lines[row] = ",".join(cells)


@st.composite
def pose_files(draw: st.DrawFn) -> str:
    """A pose file of the anthropomorphic arm: ``index, q1 … q3`` in any order, maybe an
    ignored column, numbers in several forms, sometimes comments, blank lines or a bad
    cell."""
    columns = draw(st.permutations(["q1", "q2", "q3", *draw(st.sampled_from([[], ["note"]]))]))
    index = draw(st.sampled_from([None, "index", ""]))
    if index is not None:
        columns = [index, *columns] if index == "" else draw(st.permutations([index, *columns]))
    style, start = draw(st.integers(0, 4)), draw(st.integers(-3, 3))
    lines = []
    for k in range(draw(st.integers(1, 30))):
        cells = [str(start + k) if name in ("index", "") else "x" if name == "note" else
                 _number_text(draw(st.floats(-10, 10)), style) for name in columns]  # fmt: skip
        lines.append(",".join(cells))
    _blank_and_bad(
        draw, lines, ["", "# c", " "], ["abc", "nan", "inf", "", "2.5", "0", "1e300", "0.3\x1c"]
    )
    return ",".join(columns) + "\n" + "\n".join(lines) + "\n"


@settings(max_examples=100, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])  # fmt: skip
@given(text=pose_files())
def test_pose_files_read_the_same_through_the_fast_path(
    text: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from robokin.io import pose_files

    table = robokin.load_table("anthropomorphic")
    path = tmp_path / "poses.csv"
    path.write_text(text)

    def read(fast: bool) -> tuple[np.ndarray, np.ndarray] | str:
        with monkeypatch.context() as patch:
            if not fast:
                patch.setattr(pose_files, "numeric_block", lambda *args: None)
            try:
                poses = pose_files.read_poses(path, table, angles="deg")
            except MeasurementError as exc:
                return str(exc)
        return poses.index, poses.q

    slow, fast = read(False), read(True)
    if isinstance(slow, str):
        assert fast == slow
    else:
        assert not isinstance(fast, str)
        for a, b in zip(fast, slow, strict=True):
            assert _same_bits(a, b)


@st.composite
def target_files(draw: st.DrawFn) -> str:
    """An IK targets file: ``x, y, z``, maybe ``roll, pitch, yaw``, start columns, an index
    and an ignored column, in any order; sometimes a comment, a blank line or a bad cell."""
    columns = ["x", "y", "z"]
    columns += ["roll", "pitch", "yaw"] if draw(st.booleans()) else []
    columns += ["q1", "q2", "q3"] if draw(st.booleans()) else []
    columns += draw(st.sampled_from([[], ["note"]]))
    index = draw(st.sampled_from([None, "index", ""]))
    columns = draw(st.permutations(columns))
    if index is not None:
        columns = [index, *columns] if index == "" else draw(st.permutations([index, *columns]))
    style = draw(st.integers(0, 4))
    lines = []
    for k in range(draw(st.integers(1, 30))):
        cells = [str(2 * k) if name in ("index", "") else "x" if name == "note" else
                 _number_text(draw(st.floats(-3, 3)), style) for name in columns]  # fmt: skip
        lines.append(",".join(cells))
    _blank_and_bad(
        draw, lines, ["", "  # c", " "], ["abc", "nan", "inf", "", "0.5", "0", "0.3\x1f"]
    )
    return ",".join(columns) + "\n" + "\n".join(lines) + "\n"


@settings(max_examples=100, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])  # fmt: skip
@given(text=target_files())
def test_ik_targets_read_the_same_through_the_fast_path(
    text: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from robokin.errors import TargetError
    from robokin.inverse import files as ik_files

    path = tmp_path / "targets.csv"
    path.write_text(text)
    revolute = np.array([True, False, True])

    def read(fast: bool) -> tuple[object, ...] | str:
        with monkeypatch.context() as patch:
            if not fast:
                patch.setattr(ik_files, "_fast_targets", lambda *args: None)
            try:
                t = ik_files.read_targets(path, revolute, "mm", "deg")
            except TargetError as exc:
                return str(exc)
        return t.index, t.positions, t.rpy, t.start, t.lines, t.ignored

    slow, fast = read(False), read(True)
    if isinstance(slow, str):
        assert fast == slow
    else:
        assert not isinstance(fast, str)
        for a, b in zip(fast[:5], slow[:5], strict=True):
            assert _same_bits(a, b)
        assert fast[5] == slow[5]


def test_ik_targets_with_a_unit_separator_by_a_number_are_refused_on_both_paths(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # 0x1F is no line end for the targets reader's str.splitlines (0x1C-0x1E are, and keep
    # the fast path away): the fast path's parser must refuse it in a cell as float() does
    from robokin.errors import TargetError
    from robokin.inverse import files as ik_files

    path = tmp_path / "targets.csv"
    path.write_text("x,y,z\n0.1,0.2,0.3\n0.1,0.2,0.3\x1f\n")
    revolute = np.array([True, False, True])
    errors = []
    for fast in (False, True):
        with monkeypatch.context() as patch:
            if not fast:
                patch.setattr(ik_files, "_fast_targets", lambda *args: None)
            with pytest.raises(TargetError) as info:
                ik_files.read_targets(path, revolute)
        errors.append(str(info.value))
    assert errors[1] == errors[0] and f"{path}:3" in errors[0]


def test_commands_that_need_little_import_little(tmp_path: Path) -> None:
    """convert, urdf and simulate on a table load neither Pinocchio nor matplotlib, nor
    does calibrate matplotlib (calibration.png is drawn with Pillow; Pinocchio reads back
    the URDF it writes), and a small CSV is read without polars (its import costs more
    than numpy's parser takes for it)."""
    import json
    import subprocess

    commands = [
        ["convert", "anthropomorphic", "--to", "modified", "-o", str(tmp_path / "c.toml")],
        ["urdf", "anthropomorphic", "-o", str(tmp_path / "a.urdf")],
        ["simulate", "anthropomorphic", "-n", "200", "--noise", "0.001", "--seed", "3",
         "-o", str(tmp_path / "m.csv")],
        ["calibrate", "anthropomorphic", str(tmp_path / "m.csv"), "--out-dir",
         str(tmp_path / "out")],
    ]  # fmt: skip
    script = (
        "import contextlib, io, json, sys\n"
        "from robokin.cli import main\n"
        "seen = []\n"
        "for argv in json.loads(sys.argv[1]):\n"
        "    with contextlib.redirect_stdout(io.StringIO()):\n"
        "        status = main(argv)\n"
        "    heavy = [m for m in ('pinocchio', 'matplotlib', 'polars') if m in sys.modules]\n"
        "    seen.append([argv[0], status, heavy])\n"
        "print(json.dumps(seen))\n"
    )
    done = subprocess.run([sys.executable, "-c", script, json.dumps(commands)],
                          capture_output=True, text=True, timeout=300, check=True)  # fmt: skip
    seen = json.loads(done.stdout.splitlines()[-1])
    assert [name for name, _, _ in seen] == ["convert", "urdf", "simulate", "calibrate"]
    assert all(status == 0 for _, status, _ in seen), seen
    allowed = {"calibrate": ["pinocchio"]}  # the read-back of the written URDF
    assert all(heavy in ([], allowed.get(name)) for name, _, heavy in seen), seen
    assert (tmp_path / "out" / "calibration.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_pose_ids_number_repeats_of_one_pose_together_in_file_order():
    # rows 0 and 2 repeat one pose, rows 1 and 4 another; numbering follows first appearance
    q = np.array([[1.0, 2.0], [0.0, 0.0], [1.0, 2.0], [3.0, 3.0], [0.0, 0.0], [1.0, 2.0 + 1e-15]])
    m = Measurements(np.arange(6), q, np.zeros((6, 3)))
    assert m.pose_ids().tolist() == [0, 1, 0, 2, 1, 3]  # a last-bit difference is another pose
    assert m.n_poses == 4
    assert m.take(np.array([1, 4])).n_poses == 1


def test_the_polars_writer_gives_the_csv_modules_numbers_bit_for_bit(tmp_path, monkeypatch):
    from robokin.io import measurements as module

    rng = np.random.default_rng(7)
    n = 300
    q = rng.normal(size=(n, 3)) * 10.0 ** rng.integers(-12, 8, size=(n, 3))
    x = rng.normal(size=(n, 3))
    x[:6, 0] = [0.0, -0.0, 1e-300, 5e-324, 1e14, 1 / 3]  # spellings that differ, or not
    m = Measurements(np.arange(n) * 3 + 1, q, x)
    monkeypatch.setattr(module, "POLARS_ROWS", 10**9)
    by_csv = module.measurements_csv(m, None)
    monkeypatch.setattr(module, "POLARS_ROWS", 1)
    by_polars = module.measurements_csv(m, None)
    assert by_polars != by_csv  # the fast writer did run (it spells 1e-07 as 1e-7)
    assert by_polars.splitlines()[0] == by_csv.splitlines()[0] == "index,q1,q2,q3,x,y,z"
    for text, name in ((by_csv, "a.csv"), (by_polars, "b.csv")):
        (tmp_path / name).write_text(text)
    arm = robokin.load_table("anthropomorphic")
    a = read_measurements(tmp_path / "a.csv", arm)
    b = read_measurements(tmp_path / "b.csv", arm)
    assert a.index.tolist() == b.index.tolist() == m.index.tolist()
    assert a.q.view(np.int64).tolist() == b.q.view(np.int64).tolist() == q.view(np.int64).tolist()
    assert a.x.view(np.int64).tolist() == b.x.view(np.int64).tolist() == x.view(np.int64).tolist()


@pytest.mark.parametrize(
    "header, rows",
    [
        ("q1,q2,q3,x,y,z", ["0,0,0,1,2,3", "0,0,0,1,2", "0,0,0,1,2,3"]),  # one cell short
        ("q1,q2,q3,x,y,z", ["0,0,0,1,2,3", "0,0,0,1,2,3,4", "0,0,0,1,2,3"]),  # one over
        ("q1,q2,q3,x,y,z", ["0,0,0,1,2", "0,0,0,1,2", "0,0,0,1,2"]),  # every row short
        ("q1,q2,q3,x,y,z,note", ["0,0,0,1,2,3,a", "0,0,0,1,2,3", "0,0,0,1,2,3,c"]),  # unread
        ("note,q1,q2,q3,x,y,z", ["a,0,0,0,1,2,3", "0,0,0,1,2,3", "c,0,0,0,1,2,3"]),
        ("q1,q2,q3,x,y,z,note", ["0,0,0,1,2,3,a", "0,0,0,1,2,3,b,", "0,0,0,1,2,3,c"]),
        ("q1,q2,q3,x,y,z", ["0,0,0,1,2,3", "", "0,0.5,0,1,2,3"]),  # a blank line
        ("q1,q2,q3,x,y,z", ["0,0,0,1,2,3", "   ", "0,0.5,0,1,2,3"]),  # only spaces
        ("q1,q2,q3,x,y,z", ["0,0,0,1,2,3", ",,,,,", "0,0.5,0,1,2,3"]),  # empty cells
    ],
)
def test_rows_of_another_width_are_what_the_validating_reader_says(
    header: str, rows: list[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the fast path does not count every line's commas: each parser must refuse a line of
    # another width itself (or the commas are counted, with columns it does not read)
    table = robokin.load_table("anthropomorphic")
    path = tmp_path / "m.csv"
    path.write_text("\n".join([header, *rows]) + "\n")
    slow, slow_error, _ = _read_with(path, table, "validating", monkeypatch)
    for parser in PARSERS:
        fast, fast_error, _ = _read_with(path, table, parser, monkeypatch)
        assert fast_error == slow_error, parser
        if slow is not None:
            assert fast is not None
            _assert_identical(fast, slow)
    if slow is None:
        assert slow_error is not None and f"{path}:" in slow_error  # located


def test_polars_is_imported_ahead_only_for_a_file_it_will_parse() -> None:
    """In a fresh process, a size below POLARS_FROM starts nothing; from it, one thread
    imports polars (once: a second call starts no other)."""
    import subprocess

    pytest.importorskip("polars")
    probe = (
        "import sys, threading\n"
        "from robokin.io import csv_block\n"
        "def loaders():\n"
        "    return [t for t in threading.enumerate() if t.name == 'robokin-polars-import']\n"
        "csv_block.polars_ahead(csv_block.POLARS_FROM - 1)\n"
        "small = len(loaders())\n"
        "csv_block.polars_ahead(csv_block.POLARS_FROM)\n"
        "started = loaders()\n"
        "csv_block.polars_ahead(csv_block.POLARS_FROM)\n"
        "again = len(loaders())\n"
        "[t.join() for t in started]\n"
        "print(small, len(started), again <= 1, 'polars' in sys.modules)\n"
    )
    env = {**os.environ, "ROBOKIN_AOT": "0"}  # polars parses: no compiled parser
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          check=True, timeout=120, env=env)  # fmt: skip
    assert done.stdout.split() == ["0", "1", "True", "True"]
    # with the parser compiled ahead of time, polars is never imported ahead
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          check=True, timeout=120)  # fmt: skip
    assert done.stdout.split() == ["0", "0", "True", "False"]


@pytest.mark.parametrize("row, joint", [(None, 0), (0, 2), (1499, 0), (2999, 5), (3004, 3)])
def test_samples_outside_the_limits_are_found_in_every_block_and_in_the_rest(
    tmp_path: Path, row: int | None, joint: int
) -> None:
    # outside_limits compares 1000 rows at a time and then the rows left over (3005 here)
    table = robokin.load_table("ur5")
    m = simulate(table, 3005, 1e-4, seed=4)
    lower, upper = table.limits()
    if row is not None:
        m.q[row, joint] = upper[joint] + 1e-9 if row % 2 else lower[joint] - 1e-9
    said = outside_limits(m, table)
    if row is None:
        assert said is None
        m.q[:, 1] = upper[1]  # on the limit is within it
        assert outside_limits(m, table) is None
    else:
        assert said is not None and said.startswith("1 of 3005 samples")
        assert f"first: sample {m.index[row]}, q{joint + 1} = " in said
