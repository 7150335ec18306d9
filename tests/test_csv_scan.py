"""The compiled scan of a CSV file's bytes (robokin/io/csv_scan.py, the kernel scan_words),
the mapped read of a large file (robokin/io/files.py, map_input) and the compiled take of a
block's columns (csv_block.take_columns, the kernel take_columns): each answers what the
Python checks and numpy's copies it stands in for answer, and refuses what they refuse."""

from __future__ import annotations

import mmap
import os
from pathlib import Path

import numpy as np
import pytest

import robokin
from robokin.calibration.simulation import simulate
from robokin.errors import MeasurementError, RobokinError
from robokin.io import _numba_csv, csv_block, csv_scan, files, measurements
from robokin.io.measurements import (
    LARGEST,
    read_csv_buffer,
    read_csv_bytes,
    read_measurements,
    write_measurements,
)


def _expected(data: bytes) -> dict[str, object]:
    """What the readers' own scans say of ``data``."""
    return {"lines": data.count(b"\n"), "non_ascii": not data.isascii(), "nul": b"\0" in data,
            "cr": b"\r" in data, "marks": b'"' in data or b"#" in data}  # fmt: skip


def _scanned(data: bytes | memoryview) -> dict[str, object]:
    found = csv_scan.scan(data, _numba_csv)
    return {name: getattr(found, name) for name in ("lines", "non_ascii", "nul", "cr", "marks")}


BODY = b"0,1.5,-2e3\n" * 600  # 6 600 bytes: more than one block of 255 words (2 040 bytes)
SPECIAL = [b"\0", b"\r", b"\xc3\xa9", b"\x80", b"\xff", b'"', b"#", b"\n", b"\x7f", b"\x0b"]
# the edges of a word, of the kernel's blocks of 255 words, of the two halves, of the end
PLACES = sorted({*range(17), 2031, 2039, 2040, 2041, 3295, 3299, 3300, 3301, 3305,
                 *range(len(BODY) - 17, len(BODY))})  # fmt: skip


@pytest.mark.parametrize("special", SPECIAL)
def test_the_scan_answers_as_bytes_methods_do_at_every_place(special: bytes) -> None:
    for at in PLACES:
        data = BODY[:at] + special + BODY[at + len(special) :]
        assert _scanned(data) == _expected(data), (special, at)


@pytest.mark.parametrize("shift", range(8))
def test_the_scan_reads_the_bytes_around_its_aligned_words(shift: int) -> None:
    """A buffer at any address: the bytes before the first aligned word and after the last
    are scanned too, and the count of line ends before the middle is right."""
    for special in (b"\0", b"\r", b"\xe9", b'"', b"#", b"\n"):
        for at in (*range(10), *range(len(BODY) - 10, len(BODY))):
            data = BODY[:at] + special + BODY[at + 1 :]
            view = memoryview(b"." * shift + data)[shift:]
            assert _scanned(view) == _expected(data), (shift, special, at)
            found = csv_scan.scan(view, _numba_csv)
            _check_cuts(found, data)


def _check_cuts(found: csv_scan.Scan, data: bytes) -> None:
    """The scan's cuts rise within the bytes, and each has the LF bytes before it counted."""
    assert list(found.cuts) == sorted(found.cuts) and len(found.cuts) == len(found.lines_before)
    for cut, before in zip(found.cuts, found.lines_before, strict=True):
        assert 0 <= cut <= len(data) and before == data[:cut].count(b"\n")


@pytest.mark.parametrize("size", [0, 1, 7, 8, 9, 15, 16, 17, 100])
def test_the_scan_of_a_short_buffer(size: int) -> None:
    data = (b'1,"#\r\n\xc3\xa9' * 20)[:size]
    assert _scanned(data) == _expected(data)
    assert _scanned(data.replace(b'"', b"1").replace(b"#", b"2")) == _expected(
        data.replace(b'"', b"1").replace(b"#", b"2")
    )


def test_the_scan_on_two_threads_counts_as_on_one(monkeypatch: pytest.MonkeyPatch) -> None:
    data = BODY * 3 + b"\r" + BODY
    one = csv_scan.scan(data, _numba_csv)
    assert one.cuts == () and one.lines == data.count(b"\n") and one.cr
    monkeypatch.setattr(csv_scan, "SPLIT_FROM", 0)
    parts = csv_scan.scan(data, _numba_csv)
    assert len(parts.cuts) == csv_scan.PARTS - 1
    _check_cuts(parts, data)
    assert parts == csv_scan.Scan(**{**vars(one), "cuts": parts.cuts,
                                     "lines_before": parts.lines_before})  # fmt: skip


def test_the_parts_run_once_each_and_an_error_of_either_thread_is_raised() -> None:
    import threading

    ran: list[tuple[int, str]] = []
    csv_scan.in_parts(lambda k: ran.append((k, threading.current_thread().name)), 40, True)
    assert sorted(k for k, _ in ran) == list(range(40))
    for failing in (0, 39):  # the other thread's first part, or the caller's last

        def run(k: int, failing: int = failing) -> None:
            if k == failing:
                raise ValueError(f"part {k}")

        with pytest.raises(ValueError, match=f"part {failing}"):
            csv_scan.in_parts(run, 40, True)
    done: list[int] = []
    csv_scan.in_parts(done.append, 3, False)
    assert done == [0, 1, 2]  # without threads: in order, here


def test_a_refused_range_is_refused_by_the_kernel() -> None:
    words = np.zeros(4, dtype=np.uint64)
    counts = np.zeros(_numba_csv.SCANNED, dtype=np.int64)
    for first, stop, out in ((0, 5, counts), (3, 2, counts), (-1, 2, counts), (0, 4, counts[:4])):
        assert _numba_csv.scan_words(words, first, stop, out) == _numba_csv.ARGUMENTS
    assert not counts.any()


# --- the mapped read ----------------------------------------------------------------------


def test_a_large_file_is_mapped_and_reads_as_its_bytes(tmp_path: Path) -> None:
    path = tmp_path / "big.csv"
    data = BODY * (files.MAP_FROM // len(BODY) + 1)
    path.write_bytes(data)
    mapped = files.map_input(path, limit=len(data))
    assert isinstance(mapped, mmap.mmap)
    assert mapped[:] == data == files.read_input(path, limit=len(data))
    small = tmp_path / "small.csv"
    small.write_bytes(BODY)
    assert files.map_input(small) == BODY and isinstance(files.map_input(small), bytes)


def _error(read: object, path: Path, limit: int) -> str:
    with pytest.raises(RobokinError) as info:
        read(path, limit=limit)  # type: ignore[operator]
    return str(info.value)


def test_the_mapped_read_refuses_what_the_read_refuses(tmp_path: Path) -> None:
    big = tmp_path / "big.csv"
    big.write_bytes(BODY * (files.MAP_FROM // len(BODY) + 1))
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    cases = [(tmp_path / "absent.csv", 10**9), (tmp_path, 10**9), (fifo, 10**9),
             (big, files.MAP_FROM)]  # fmt: skip
    for path, limit in cases:
        said = _error(files.read_input, path, limit)
        assert _error(files.map_input, path, limit) == said, path
    assert "too large" in said


# --- the reader's bytes --------------------------------------------------------------------

TEXTS = {
    "plain": b"a,b\n1,2\n3,4\n",
    "CR LF": b"a,b\r\n1,2\r\n3,4\r\n",
    "CR": b"a,b\r1,2\r3,4",
    "byte-order mark": "\ufeffa,b\n1,2\n".encode(),
    "UTF-8": "a,b # é\n1,2\n".encode(),
    "comment": b"# made by hand\na,b\n1,2\n",
}


@pytest.mark.parametrize("mapped", [False, True])
@pytest.mark.parametrize("kind", sorted(TEXTS))
def test_the_scanned_read_gives_what_read_csv_bytes_gives(
    kind: str, mapped: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "m.csv"
    path.write_bytes(TEXTS[kind])
    expected = read_csv_bytes(path)
    monkeypatch.setattr(csv_block, "_compiled_kernels", lambda: _numba_csv)
    monkeypatch.setattr(files, "MAP_FROM", 1 if mapped else 1 << 62)
    data, found = read_csv_buffer(path)
    assert csv_scan.as_bytes(data) == expected
    assert isinstance(data, mmap.mmap) == (mapped and found is not None)
    assert (found is None) == (kind in ("CR LF", "CR", "byte-order mark", "UTF-8"))


@pytest.mark.parametrize("mapped", [False, True])
@pytest.mark.parametrize("raw", [b"a,b\n1,\0\n", b"a,b\n1,2\n\xff,3\n", b"\0" + BODY])
def test_the_scanned_read_refuses_alike(
    raw: bytes, mapped: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "m.csv"
    path.write_bytes(raw)
    with pytest.raises(MeasurementError) as plain:
        read_csv_bytes(path)
    monkeypatch.setattr(csv_block, "_compiled_kernels", lambda: _numba_csv)
    monkeypatch.setattr(files, "MAP_FROM", 1 if mapped else 1 << 62)
    with pytest.raises(MeasurementError) as scanned:
        read_csv_buffer(path)
    assert (str(scanned.value), scanned.value.line) == (str(plain.value), plain.value.line)


# --- the compiled take of the columns -------------------------------------------------------


def _numpy_take(values: np.ndarray, index: int | None, groups: tuple) -> tuple | None:
    """What measurements' numpy path makes of a block (_valid's checks, _assemble's copies)."""
    if not (np.all(np.abs(values) <= LARGEST)):
        return None
    keys = None
    if index is not None:
        column = values[:, index]
        if not np.all(column == np.round(column)) or len(np.unique(column)) != len(column):
            return None
        keys = column.astype(int)
    taken = [values[:, columns] * np.asarray(scales) for columns, scales in groups]
    return taken[0], taken[1], keys


def _same(a: tuple | None, b: tuple | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return all((x is None and y is None) or (x.dtype == y.dtype and x.shape == y.shape
                                             and x.tobytes() == y.tobytes())
               for x, y in zip(a, b, strict=True))  # fmt: skip


@pytest.mark.parametrize("two", [False, True])
def test_the_take_gives_numpys_numbers_and_refuses_what_numpys_checks_refuse(
    two: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(csv_block, "SPLIT_FROM", 0 if two else 1 << 62)
    rng = np.random.default_rng(3)
    n = 101
    base = rng.uniform(-400, 400, (n, 6))
    base[:, 0] = np.arange(n) * 3 - 50  # an index, rising
    base[5, 2] = -0.0
    groups = ([4, 1, 2], np.array([np.pi / 180, 1e-3, 1.0])), ([5, 3], np.array([1e-3, 1e-3]))
    cases = {"plain": base}
    for name, (row, column, value) in {
        "huge": (7, 3, 1.5e15), "limit": (8, 3, -1e15), "nan": (60, 2, np.nan),
        "infinite": (99, 5, -np.inf), "fraction": (3, 0, 4.5), "repeat": (80, 0, 28.0),
        "repeat across the halves": (51, 0, -50.0), "falling, distinct": (50, 0, 10**6),
        "falling at the halves": (50, 0, 200.0),
    }.items():  # fmt: skip
        values = base.copy()
        values[row, column] = value
        cases[name] = values
    for name, values in cases.items():
        for index in (0, None):
            expected = _numpy_take(values, index, groups)
            found = csv_block.take_columns(values, index, groups, LARGEST, _numba_csv)
            assert _same(found, expected), (name, index)
            if found is not None:
                assert all(a.flags.c_contiguous for a in found if a is not None)
    assert csv_block.take_columns(cases["repeat"], None, groups, LARGEST, _numba_csv)
    assert csv_block.take_columns(cases["falling, distinct"], 0, groups, LARGEST, _numba_csv)


def test_the_take_refuses_arguments_that_do_not_fit() -> None:
    values = np.ones((4, 3))
    columns, scales, out = np.array([0, 1]), np.ones(2), np.zeros((4, 2))
    keys = np.zeros(4, dtype=np.int64)
    for first, stop, index, take, into, k in (
        (0, 5, 0, columns, out, keys), (2, 1, 0, columns, out, keys),
        (0, 4, 3, columns, out, keys), (0, 4, 0, np.array([0, 3]), out, keys),
        (0, 4, 0, columns, out[:3], keys), (0, 4, 0, columns, out, keys[:3]),
        (0, 4, -1, columns, out, keys),
    ):  # fmt: skip
        found = _numba_csv.take_columns(values, first, stop, index, take, scales, into,
                                        columns, scales, out, 1e15, k)  # fmt: skip
        assert found == _numba_csv.ARGUMENTS
    assert not out.any() and not keys.any()


@pytest.mark.parametrize("index", [True, False])
def test_a_mapped_file_reads_as_the_numpy_path_reads_it(
    index: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A file mapped, scanned, parsed on two threads and taken by the kernels, against the
    same file read, parsed by polars or loadtxt and taken by numpy: the same bits."""
    ur5 = robokin.load_table("ur5")
    m = simulate(ur5, 12000, 1e-4, seed=9, markers=np.array([[0.03, -0.02, 0.08]]))
    path = tmp_path / "m.csv"
    write_measurements(m, path, ur5, units="mm", angles="deg")
    if not index:
        text = path.read_text().splitlines()
        path.write_text("\n".join(line.split(",", 1)[1] for line in text) + "\n")
    assert path.stat().st_size > csv_block.SPLIT_FROM
    with monkeypatch.context() as patch:
        patch.setattr(csv_block, "_compiled_kernels", lambda: None)
        expected = read_measurements(path, ur5, units="mm", angles="deg")
    monkeypatch.setattr(csv_block, "_compiled_kernels", lambda: _numba_csv)
    monkeypatch.setattr(files, "MAP_FROM", 1)
    mapped: list[object] = []
    real = measurements.map_input
    monkeypatch.setattr(measurements, "map_input", lambda *a, **k: mapped.append(real(*a, **k))
                        or mapped[-1])  # fmt: skip
    found = read_measurements(path, ur5, units="mm", angles="deg")
    assert isinstance(mapped[0], mmap.mmap)
    for name in ("index", "q", "x", "lines"):
        a, b = getattr(found, name), getattr(expected, name)
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), name
    assert found.q.flags.c_contiguous and found.x.flags.c_contiguous


@pytest.mark.parametrize("bad", ["1e16", "nan", "2.5x"])
def test_a_mapped_file_with_a_bad_cell_is_refused_as_a_read_one_is(
    bad: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The block is parsed (or refused) and the mapping's pages dropped; the validating
    reader then reads the file's bytes again to name the problem."""
    ur5 = robokin.load_table("ur5")
    m = simulate(ur5, 9000, 1e-4, seed=2)
    path = tmp_path / "m.csv"
    write_measurements(m, path)
    lines = path.read_text().splitlines()
    cells = lines[7000].split(",")
    cells[4] = bad
    lines[7000] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    errors = []
    for kernels, map_from in ((None, 1 << 62), (_numba_csv, 1)):
        with monkeypatch.context() as patch:
            patch.setattr(csv_block, "_compiled_kernels", lambda k=kernels: k)
            patch.setattr(files, "MAP_FROM", map_from)
            with pytest.raises(MeasurementError) as info:
                read_measurements(path, ur5)
            errors.append((str(info.value), info.value.line))
    assert errors[0] == errors[1] and errors[0][1] == 7001
