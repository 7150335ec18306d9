"""The compiled CSV number parser (robokin/io/_numba_csv.py through
csv_block.compiled_parse): every double it gives is the one ``float`` gives, bit for bit;
it refuses what is outside its grammar, and a line of another width; its answer does not
depend on how the body is split between threads."""

from __future__ import annotations

import random
import struct
from decimal import Decimal, localcontext
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import robokin
from robokin.cli import main
from robokin.io import _numba_csv, csv_block, csv_scan, decimal_powers
from robokin.io.measurements import read_measurements

HARD_SHARE = csv_block.HARD_SHARE


@pytest.fixture(autouse=True)
def _room_for_every_cell(monkeypatch: pytest.MonkeyPatch) -> None:
    """Room for every cell to be hard (the cases here have many more than files do)."""
    monkeypatch.setattr(csv_block, "HARD_SHARE", 1)


def _parsed(cells: list[str], width: int = 1, used: list[int] | None = None) -> np.ndarray | None:
    """The cells as the body of a file (after a header line), ``width`` a line, parsed."""
    rows = [",".join(cells[k : k + width]) for k in range(0, len(cells), width)]
    data = ("h\n" + "\n".join(rows)).encode()
    used = list(range(width)) if used is None else used
    return csv_block.compiled_parse(data, 2, len(data), len(rows), width, used, _numba_csv)


def _same_as_float(cells: list[str]) -> None:
    values = _parsed(cells)
    assert values is not None, cells
    expected = np.array([float(c) for c in cells])
    assert values[:, 0].tobytes() == expected.tobytes(), [
        (c, v, float(c)) for c, v in zip(cells, values[:, 0], strict=True) if v != float(c)
    ]


def _undecided(cells: list[str]) -> int:
    """How many of the cells the kernel leaves to ``float``."""
    data = ",".join(cells).encode()
    out = np.zeros((1, len(cells)))
    hard = np.zeros((len(cells), 2), dtype=np.int64)
    high, low = decimal_powers.power_tables()
    columns = np.arange(len(cells), dtype=np.int64)
    found = _numba_csv.parse_lines(np.frombuffer(data, dtype=np.uint8), 0, len(data), 0, 1,
                                   len(cells), columns, high, low, out, hard)  # fmt: skip
    assert found >= 0
    return int(found)


def _double(bits: int) -> float:
    return float(struct.unpack("<d", struct.pack("<Q", bits))[0])


FINITE = st.integers(0, 2**64 - 1).map(_double).filter(lambda v: v == v and abs(v) != np.inf)
SPELLINGS = st.sampled_from(["{!r}", "{:.17g}", "{:.3e}", "{:.16e}", "{:.15g}", "{:.20f}"])


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(st.lists(st.tuples(FINITE, SPELLINGS), min_size=1, max_size=40))
def test_written_doubles_are_read_as_float_reads_them(cells: list[tuple[float, str]]) -> None:
    _same_as_float([spelling.format(value) for value, spelling in cells])


DIGITS = st.text("0123456789", min_size=1, max_size=25)


@st.composite
def decimals(draw: st.DrawFn) -> str:
    """A random decimal: 1 to 25 digits, maybe a point among them, maybe an exponent."""
    digits = draw(DIGITS)
    point = draw(st.integers(-1, len(digits)))
    text = digits if point < 0 else digits[:point] + "." + digits[point:]
    sign = draw(st.sampled_from(["", "-", "+"]))
    exponent = draw(st.one_of(st.just(""), st.integers(-400, 400).map(lambda e: f"e{e:+d}")))
    return sign + text + exponent


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(st.lists(decimals(), min_size=1, max_size=40))
def test_random_decimals_are_read_as_float_reads_them(cells: list[str]) -> None:
    _same_as_float(cells)


def _near_halfway(value: float, digits: int) -> list[str]:
    """The decimals of ``digits`` significant digits just below and above the midpoint
    between ``value`` and the next double up."""
    midpoint = (Decimal(value) + Decimal(float(np.nextafter(value, np.inf)))) / 2
    with localcontext() as context:
        context.prec = digits
        context.rounding = "ROUND_FLOOR"
        below = +midpoint
        context.rounding = "ROUND_CEILING"
        above = +midpoint
    return [f"{below:e}", f"{above:e}", f"{midpoint:e}"]


def test_decimals_next_to_a_rounding_boundary_are_read_as_float_reads_them() -> None:
    """The cells the table's product leaves undecided, or nearly: 17 to 19 digits either
    side of a midpoint between two doubles (normal and subnormal), and the midpoints
    themselves (more digits: left to float)."""
    rng = random.Random(5)
    values = [_double(rng.getrandbits(63)) for _ in range(3000)]
    values += [5e-324 * rng.randrange(1, 2**52) for _ in range(300)]
    cells = [c for v in values if abs(v) < 1e308 for d in (17, 18, 19) for c in _near_halfway(v, d)]
    for k in range(0, len(cells), 500):
        _same_as_float(cells[k : k + 500])


def test_binary_fractions_and_ties_are_read_as_float_reads_them() -> None:
    """Decimals that are doubles, or midpoints between two, exactly: where the table's
    product is closest to a boundary."""
    rng = random.Random(6)
    cells = []
    for _ in range(2000):
        exact = Fraction(rng.randrange(1, 2**54), 2 ** rng.randrange(0, 28))
        cells.append(str(Decimal(exact.numerator) / Decimal(exact.denominator)))
        cells.append(str(rng.randrange(2**53, 2**63)))
    _same_as_float(cells)


HAND = ["9007199254740993", "9007199254740995", "2.2250738585072011e-308",
        "2.2250738585072014e-308", "4.9406564584124654e-324", "2.4703282292062327e-324",
        "2.4703282292062328e-324", "1e23", "8.98846567431158e307", "1.7976931348623157e308",
        "1.7976931348623158e308", "1.7976931348623159e308", "-0", "-0.0e5", "0e999", "+.5", "5.",
        "0." + "0" * 30 + "1", "1e400", "-1e400", "1e-400", "4503599627370496.5",
        "0.5000000000000000000", "1.00000000000000000000000", "123456789012345678901234",
        "1" + "0" * 30, "0.1", "0.30000000000000004", "1e-342", "1e308", "9999999999999999999e-343",
        "9999999999999999999e-342", "2470328229206232720e-342",
        "7e-10", "179769313486231580793728971405301e276", "00000000000000000000001.5"]  # fmt: skip


@pytest.mark.parametrize("cell", HAND)
def test_hard_cases_are_read_as_float_reads_them(cell: str) -> None:
    _same_as_float([cell])


def test_the_kernel_decides_written_doubles_itself() -> None:
    """A double's shortest decimal (its repr, 17 digits or fewer) is decided by the kernel:
    float() converts none of them."""
    rng = random.Random(7)
    values = [_double(rng.getrandbits(64)) for _ in range(20000)]
    cells = [repr(v) for v in values if v == v and abs(v) != np.inf]
    assert _undecided(cells) == 0
    assert _undecided(["1.5", "4503599627370496.5", "123456789012345678901234"]) == 0
    assert _undecided(["9007199254740993.000000000001", "1.5", "2.5e-1000000"]) == 1


REFUSED = ["1e", ".", "--1", "1.2.3", " 1", "1 ", "1_0", "0x10", "", "inf", "nan", "-", "+",
           "e5", "1e+", "1.e", "1,5e3x", "１", "1\t", "+-1", "1e--1", "1.5f"]  # fmt: skip


@pytest.mark.parametrize("cell", REFUSED)
def test_a_cell_outside_the_grammar_is_refused(cell: str) -> None:
    assert _parsed(["1.0", cell, "2.0"], width=3) is None


def test_a_line_of_another_width_or_another_count_of_lines_is_refused() -> None:
    assert _parsed(["1", "2", "3", "4"], width=2) is not None
    for body in ("1,2\n3", "1,2\n3,4,5", "1,2\n3,4\n5,6", "1,2\n\n3,4", "1,2,\n3,4", "1,2"):
        data = b"h\n" + body.encode()
        assert csv_block.compiled_parse(data, 2, len(data), 2, 2, [0, 1], _numba_csv) is None
    data = b"h\n1,2\n3,4"
    for n in (1, 3):
        assert csv_block.compiled_parse(data, 2, len(data), n, 2, [0, 1], _numba_csv) is None


def test_unused_columns_are_counted_not_read() -> None:
    cells = ["1.5", "not a number", "2", "-3e-2", "", "7", "4", "é ☃", "-0"]
    values = _parsed(cells, width=3, used=[0, 2])
    assert values is not None and values.flags.c_contiguous
    assert values.tobytes() == np.array([[1.5, 2.0], [-0.03, 7.0], [4.0, -0.0]]).tobytes()
    assert _parsed(["1", "x,y", "2"], width=3, used=[0, 2]) is None  # four cells on the line
    assert _parsed(["1", "x", "2", "3"], width=2, used=[0]) is not None
    assert _parsed(["1", "x", "2"], width=3, used=[0]) is not None
    data = b"h\n1,x\n2"  # the second line is one cell short
    assert csv_block.compiled_parse(data, 2, len(data), 2, 2, [0], _numba_csv) is None


def test_hard_cells_beyond_the_room_given_are_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    """A body of decimals the kernel cannot decide is left to polars and loadtxt: float()
    one cell at a time would be slower."""
    monkeypatch.setattr(csv_block, "HARD_SHARE", HARD_SHARE)
    tie = "9007199254740993.000000000001"  # just above a midpoint: left to float()
    assert _parsed([tie] * 10) is not None
    assert _parsed([tie] * 2000) is None
    assert _parsed([tie] * 10 + ["1.5"] * 2000) is not None


def test_the_table_is_five_to_the_q_scaled_into_128_bits_and_truncated() -> None:
    high, low = decimal_powers.power_tables()
    assert len(high) == len(low) == decimal_powers.Q_MAX - decimal_powers.Q_MIN + 1
    for q in range(decimal_powers.Q_MIN, decimal_powers.Q_MAX + 1, 7):
        entry = int(high[q - decimal_powers.Q_MIN]) << 64 | int(low[q - decimal_powers.Q_MIN])
        exact, k = Fraction(5) ** q, 0
        while exact * 2**k < 2**127:
            k += 1
        while exact * 2**k >= 2**128:
            k -= 1
        assert entry <= exact * Fraction(2) ** k < entry + 1, q


def _body(path: Path) -> tuple[bytes, int, int, int, int]:
    data = path.read_bytes()
    found = csv_block.header_of(data)
    assert found is not None
    _, body, header = found
    end = len(data.rstrip(b"\n"))
    return data, body, end, data.count(b"\n", body, end) + 1, len(header.split(","))


@pytest.mark.parametrize("arm", ["ur5", "anthropomorphic"])
def test_simulated_files_are_read_as_polars_reads_them(
    tmp_path: Path, arm: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Whole files written by ``robokin simulate``: the same block as polars', on one thread
    and on two, and the same measurements through read_measurements with the hook on."""
    path = tmp_path / "m.csv"
    assert main(["simulate", arm, "-n", "30000", "--noise", "0.001", "-o", str(path), "-q"]) == 0
    data, body, end, n, width = _body(path)
    polars = csv_block._polars(data, body, end, n, width, list(range(width)))
    assert polars is not None
    for split in (0, 1 << 62):
        monkeypatch.setattr(csv_block, "SPLIT_FROM", split)
        assert len(csv_block._slices(data, body, end, n)) == (2 if split == 0 else 1)
        for used in (list(range(width)), list(range(1, width, 2))):
            values = csv_block.compiled_parse(data, body, end, n, width, used, _numba_csv)
            assert values is not None and values.flags.c_contiguous
            assert values.tobytes() == np.ascontiguousarray(polars[:, used]).tobytes()
    monkeypatch.setattr(csv_block, "POLARS_FROM", 0)
    table = robokin.load_table(arm)
    before = read_measurements(path, table)
    monkeypatch.setattr(csv_block, "_compiled_kernels", lambda: _numba_csv)
    monkeypatch.setattr(csv_block, "_polars", None)  # only the compiled parser could read it
    after = read_measurements(path, table)
    assert np.array_equal(before.q, after.q) and np.array_equal(before.x, after.x)
    assert np.array_equal(before.lines, after.lines)


def test_the_scans_cuts_make_slices_of_whole_lines_that_parse_as_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The slices from the scan's cuts cover the body once, each of whole lines with its
    first row right; cuts outside the body, repeated or within one line are passed over."""
    path = tmp_path / "m.csv"
    assert main(["simulate", "ur5", "-n", "3000", "--noise", "0.001", "-o", str(path), "-q"]) == 0
    data, body, end, n, width = _body(path)
    monkeypatch.setattr(csv_block, "SPLIT_FROM", 0)
    monkeypatch.setattr(csv_scan, "SPLIT_FROM", 0)
    found = csv_scan.scan(data, _numba_csv)
    before = data[:body].count(b"\n")
    cuts = [(c, k - before) for c, k in zip(found.cuts, found.lines_before, strict=True)]
    line_end = data.find(b"\n", cuts[2][0])  # where the third cut's slice ends: again
    again = (line_end, data.count(b"\n", body, line_end))
    odd = [(0, 0), *cuts[:3], cuts[2], again, *cuts[3:], (end + 9, n)]
    one = csv_block.compiled_parse(data, body, end, n, width, list(range(width)), _numba_csv,
                                   [])  # fmt: skip
    for split in (cuts, odd):
        slices = csv_block._slices(data, body, end, n, split)
        assert len(slices) == len(cuts) + 1
        assert [s[0] for s in slices[1:]] == [s[1] for s in slices[:-1]]
        assert slices[0][0] == body and slices[-1][1] == end and sum(s[3] for s in slices) == n
        for first, stop, row, rows in slices:
            assert data[first - 1] == 10 or first == body
            assert row == data.count(b"\n", body, first)
            assert rows == data.count(b"\n", first, stop) + (stop == end)
        values = csv_block.compiled_parse(data, body, end, n, width, list(range(width)),
                                          _numba_csv, split)  # fmt: skip
        assert one is not None and values is not None and values.tobytes() == one.tobytes()


def test_the_answer_does_not_depend_on_the_split(monkeypatch: pytest.MonkeyPatch) -> None:
    """Two slices, hard cells in both, at every split point of a small body."""
    rng = random.Random(8)
    lines = [",".join([repr(rng.uniform(-5, 5)), "1." + "7" * 22, f"{rng.random():.3e}"])
             for _ in range(40)]  # fmt: skip
    data = ("a,b,c\n" + "\n".join(lines)).encode()
    expected = np.array([[float(c) for c in line.split(",")] for line in lines])
    monkeypatch.setattr(csv_block, "SPLIT_FROM", 0)
    for middle in range(6, len(data)):
        monkeypatch.setattr(csv_block, "_slices", _split_at(csv_block._slices, middle))
        values = csv_block.compiled_parse(data, 6, len(data), 40, 3, [0, 1, 2], _numba_csv)
        assert values is not None and values.tobytes() == expected.tobytes(), middle


def _split_at(slices: object, middle: int) -> object:
    """``csv_block._slices`` splitting at the first line end from ``middle``."""

    def split(data: bytes, start: int, end: int, n: int,
              known: object = None) -> list[tuple[int, int, int, int]]:  # fmt: skip
        stop = data.find(b"\n", middle, end)
        if stop < 0:
            return [(start, end, 0, n)]
        rows = data.count(b"\n", start, stop) + 1
        return [(start, stop + 1, 0, rows), (stop + 1, end, rows, n - rows)]

    return split


def test_every_byte_after_digits_ends_them_or_is_refused() -> None:
    """Each byte value right after 1 to 19 digits, wherever the digits fall in the eight
    bytes read at once: a digit, a point or an exponent continues the number, anything
    else but the cell's end is refused ("/" and ":" are the bytes either side of the
    digits)."""
    for count in range(1, 20):
        for pad in range(0, 9):
            for byte in set(range(256)) - {10, 44}:  # not a line end or a comma
                cell = b"0" * pad + b"123456789012345678901"[:count] + bytes([byte]) + b"7"
                data = b"h\n" + cell + b"\n" + b"1" * (pad + 1)
                values = csv_block.compiled_parse(data, 2, len(data), 2, 1, [0], _numba_csv)
                if byte in b"0123456789.eE":
                    assert values is not None and values[0, 0] == float(cell), cell
                else:
                    assert values is None, cell


AHEAD = """
import sys
sys.path.insert(0, sys.argv[1])
import csv_ahead
from robokin.io import csv_block
data = open(sys.argv[2], "rb").read()
found = csv_block.header_of(data)
width = len(found[2].split(","))
end = len(data.rstrip(b"\\n"))
n = data.count(b"\\n", found[1], end) + 1
values = csv_block.compiled_parse(data, found[1], end, n, width, [0, 2, 3], csv_ahead)
assert "numba" not in sys.modules
sys.stdout.write(values.tobytes().hex())
"""


@pytest.mark.slow
def test_the_kernel_compiles_ahead_of_time(tmp_path: Path) -> None:
    """numba.pycc exports parse_lines with its SIGNATURE (without numba's reference counts,
    which it does not need), and the extension reads a file, in a process that never
    imports numba, as the kernel compiled here does."""
    import subprocess
    import sys
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pycc's notice of its deprecation
        from numba.pycc import CC

    compiler = CC("csv_ahead")
    compiler.output_dir = str(tmp_path)
    compiler.use_nrt = False
    compiler.export("parse_lines", _numba_csv.SIGNATURE)(_numba_csv.parse_lines.py_func)
    compiler.compile()
    path = tmp_path / "m.csv"
    assert main(["simulate", "ur5", "-n", "2000", "--noise", "0.001", "-o", str(path), "-q"]) == 0
    data, body, end, n, width = _body(path)
    expected = csv_block.compiled_parse(data, body, end, n, width, [0, 2, 3], _numba_csv)
    assert expected is not None
    found = subprocess.run([sys.executable, "-c", AHEAD, str(tmp_path), str(path)],
                           capture_output=True, text=True, check=True)  # fmt: skip
    assert found.stdout == expected.tobytes().hex()


def test_arguments_that_do_not_fit_are_refused_before_anything_is_read() -> None:
    data = b"1,2\n3,4"
    buf = np.frombuffer(data, dtype=np.uint8)
    high, low = decimal_powers.power_tables()
    columns = np.array([0, 1], dtype=np.int64)
    hard = np.zeros((4, 2), dtype=np.int64)
    for start, end, first, rows, out, column_out, tables in (
        (0, len(data) + 1, 0, 2, np.zeros((2, 2)), columns, (high, low)),  # past the bytes
        (0, len(data), 1, 2, np.zeros((2, 2)), columns, (high, low)),  # past the rows
        (0, len(data), 0, 2, np.zeros((2, 1)), columns, (high, low)),  # past the columns
        (0, len(data), 0, 2, np.zeros((2, 2)), columns[:1], (high, low)),  # not ``width``
        (0, len(data), 0, 2, np.zeros((2, 2)), columns, (high[1:], low[1:])),
    ):
        found = _numba_csv.parse_lines(buf, start, end, first, rows, 2, column_out, *tables,
                                       out, hard)  # fmt: skip
        assert found == decimal_powers.ARGUMENTS
        assert not out.any()
    out = np.zeros((3, 2))
    assert _numba_csv.parse_lines(buf, 0, len(data), 1, 2, 2, columns, high, low, out, hard) == 0
    assert out.tolist() == [[0, 0], [1, 2], [3, 4]]
