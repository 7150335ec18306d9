"""One regression test per class of bad input that fuzzing found (see tests/test_fuzz.py).

Each runs the real command line (``robokin.cli.main``) or the function at fault and checks
the contract of the README: exit status 2, one stderr line ``robokin: error: FILE:LINE: …``,
nothing written, never a hang, and no output that replaces a device, a FIFO, a link's target
or an input of the same run.
"""

from __future__ import annotations

import os
import stat
import threading
from importlib import resources
from pathlib import Path

import pytest
from test_fuzz import time_limit

from robokin.cli import main
from robokin.cli.common import one_line
from robokin.cli.symbolic import _Progress
from robokin.errors import MeasurementError, RobokinError, TableError
from robokin.io.files import read_input, refuse_overwriting_inputs
from robokin.model.tables import load_table, parse_table
from robokin.symbolic import derive

PRP = (resources.files("robokin") / "model" / "arms" / "prp.toml").read_text()
HANG = 30.0  # [s] a guard against hanging, not a speed test: the fixed code takes milliseconds


def run(capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, str, str]:
    with time_limit(HANG):
        status = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return status, out, err


def one_error(err: str, starts: str) -> str:
    """The single stderr line, checked to begin ``robokin: error: {starts}``."""
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"robokin: error: {starts}"), err
    return lines[0]


def listing(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


# --- 1. no data loss ------------------------------------------------------------------------


def test_a_symlinked_output_is_written_through(capsys, tmp_path: Path) -> None:
    target, link = tmp_path / "real.urdf", tmp_path / "link.urdf"
    target.write_text("old")
    link.symlink_to(target.name)
    status, _, err = run(capsys, "urdf", "prp", "-o", link)
    assert status == 0, err
    assert link.is_symlink() and os.readlink(link) == target.name
    assert target.read_text().startswith("<?xml") and 'name="prp"' in target.read_text()


def test_a_character_device_output_is_written_in_place_not_replaced(capsys) -> None:
    before = os.stat("/dev/null")
    status, out, err = run(capsys, "urdf", "prp", "-o", "/dev/null")
    assert (status, out, err) == (0, "/dev/null\n", "")
    after = os.stat("/dev/null")
    assert stat.S_ISCHR(after.st_mode) and after.st_ino == before.st_ino


def test_a_fifo_output_is_written_to_its_reader_and_refused_without_one(
    capsys, tmp_path: Path
) -> None:
    fifo = tmp_path / "out.fifo"
    os.mkfifo(fifo)
    status, _, err = run(capsys, "urdf", "prp", "-o", fifo)  # nobody reads it
    assert status == 2
    one_error(err, f"{fifo}: a FIFO that nobody reads")
    received: list[bytes] = []
    reader = threading.Thread(target=lambda: received.append(fifo.read_bytes()))
    reader.start()
    try:
        for _ in range(200):  # until the reader has opened its end
            status, _, err = run(capsys, "urdf", "prp", "-o", fifo)
            if status == 0:
                break
    finally:
        if status != 0:
            os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)  # unblock the reader
        reader.join(HANG)
    assert status == 0, err
    assert received[0].decode().startswith("<?xml")
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)


@pytest.mark.parametrize("how", ["same path", "symlink", "hard link"])
def test_an_output_that_is_an_input_is_refused(capsys, tmp_path: Path, how: str) -> None:
    table = tmp_path / "arm.toml"
    table.write_text(PRP)
    output = {"same path": table, "symlink": tmp_path / "l.toml", "hard link": tmp_path / "h.toml"}
    out = output[how]
    if how == "symlink":
        out.symlink_to(table.name)
    elif how == "hard link":
        os.link(table, out)
    before = listing(tmp_path)
    status, _, err = run(capsys, "convert", table, "--to", "modified", "-o", out)
    assert status == 2
    assert "is also an input" in one_error(err, f"{out}: ")
    assert listing(tmp_path) == before


def test_urdf_dh_and_view_refuse_to_overwrite_their_inputs(capsys, tmp_path: Path) -> None:
    table = tmp_path / "arm.toml"
    table.write_text(PRP)
    status, _, err = run(capsys, "urdf", table, "-o", table)
    assert status == 2 and "is also an input" in one_error(err, f"{table}: ")
    urdf = tmp_path / "arm.urdf"
    assert run(capsys, "urdf", table, "-o", urdf)[0] == 0
    status, _, err = run(capsys, "dh", urdf, "-o", urdf)
    assert status == 2 and "is also an input" in one_error(err, f"{urdf}: ")
    status, _, err = run(capsys, "view", table, "--html", table)
    assert status == 2 and "is also an input" in one_error(err, f"{table}: ")
    assert table.read_text() == PRP


def test_refuse_overwriting_inputs_names_the_output_and_the_input(tmp_path: Path) -> None:
    a, b, new = tmp_path / "a.csv", tmp_path / "b.json", tmp_path / "new.json"
    a.write_text("x")
    b.write_text("y")
    os.link(a, tmp_path / "same.csv")
    refuse_overwriting_inputs([a, None], [b, new, None])  # different files: fine
    with pytest.raises(MeasurementError) as info:
        refuse_overwriting_inputs([a], [b, tmp_path / "same.csv"], MeasurementError)
    assert info.value.file == str(tmp_path / "same.csv")
    assert f"({a})" in info.value.message


# --- 2. no traceback, whatever the bytes ----------------------------------------------------

HUGE = "1" + "0" * 309  # a TOML integer beyond the largest float


@pytest.mark.parametrize(
    ("edit", "line", "message"),
    [
        (("l1 = 0.3", f"l1 = {HUGE}"), 7, "parameter l1 is too large (310 digits)"),
        (("alpha = 0.0", f"alpha = {HUGE}"), 14, "joint 1 alpha: value too large"),
        (("limits = [0.0, 1.0]", f"limits = [0.0, {HUGE}]"), 17, "joint 1 limits: value too"),
    ],
)
def test_toml_integers_too_large_for_a_float(capsys, tmp_path, edit, line, message) -> None:
    table = tmp_path / "big.toml"
    table.write_text(PRP.replace(*edit, 1))
    status, _, err = run(capsys, "urdf", table)
    assert status == 2
    one_error(err, f"{table}:{line}: {message}")


@pytest.mark.parametrize("nested", ["[" * 500 + "]" * 500, "{a = " * 330 + "1" + "}" * 330])
def test_toml_nested_too_deeply(capsys, tmp_path: Path, nested: str) -> None:
    table = tmp_path / "deep.toml"
    table.write_text(f"x = {nested}\n{PRP}")
    status, _, err = run(capsys, "urdf", table)
    assert status == 2
    one_error(err, f"{table}: malformed TOML: arrays or tables nested too deeply")


ONE_JOINT = """\
name = "slide"
convention = "standard"
[parameters]
l1 = 0.5
[[joints]]
type = "revolute"
a = 0.0
alpha = 0.0
d = "l1"
theta = 0.0
limits = [-3.0, 3.0]
"""


def test_fk_check_with_entries_that_are_a_single_symbol(capsys, tmp_path: Path) -> None:
    """T_1^0 of this arm has the entries 1 and l1; the user's has q1 and l1."""
    table = tmp_path / "slide.toml"
    table.write_text(ONE_JOINT)
    right = tmp_path / "right.txt"
    right.write_text("c1 -s1 0 0\ns1 c1 0 0\n0 0 1 l1\n0 0 0 1\n")
    status, out, err = run(capsys, "fk", table, "--check", right)
    assert (status, err) == (0, ""), err
    assert "all 16 entries agree" in out
    wrong = tmp_path / "wrong.txt"
    wrong.write_text("q1 -s1 0 0\ns1 c1 0 0\n0 0 l1 l1\n")
    status, out, err = run(capsys, "fk", table, "--check", wrong)
    assert (status, err) == (1, ""), err
    assert "2 of 16 entries differ" in out
    assert f"row 1, column 1 ({wrong}:1)" in out and f"row 3, column 3 ({wrong}:3)" in out


def test_convert_of_expressions_that_combine_into_one_too_long(capsys, tmp_path: Path) -> None:
    """Converting adds joint 3's a to the tool's x: two 473-character expressions."""
    long = " + ".join(["l1"] * 95)
    text = (resources.files("robokin") / "model" / "arms" / "anthropomorphic.toml").read_text()
    table = tmp_path / "long.toml"
    table.write_text(
        text.replace('a = "l3"', f'a = "{long}"')
        + f'\n[tool]\nxyz = ["{long}", 0.1, 0.2]\nrpy = [0.1, 0.0, 0.0]\n'
    )
    status, _, err = run(capsys, "convert", table, "--to", "modified", "-o", tmp_path / "m.toml")
    assert status == 2
    one_error(err, f"{table}: cannot convert to modified DH: ")
    assert "longer than 500 characters" in err
    assert sorted(os.listdir(tmp_path)) == ["long.toml"]


def test_view_of_a_measured_point_at_1e300(capsys, tmp_path: Path) -> None:
    csv = tmp_path / "far.csv"
    # 1e300 is refused by the measurements reader, at its line
    csv.write_text("q1,q2,q3,x,y,z\n0,0,0,2,0,4\n0.1,0.2,0.3,1e300,0,0\n")
    status, _, err = run(capsys, "view", "anthropomorphic", "--csv", csv, "--html",
                         tmp_path / "v.html")  # fmt: skip
    assert status == 2
    one_error(err, f"{csv}:3: column x: '1e300' is too large")
    # a point the reader takes but no scene can frame is refused by the viewer
    csv.write_text("q1,q2,q3,x,y,z\n0,0,0,2,0,4\n0.1,0.2,0.3,1e10,0,0\n")
    status, _, err = run(capsys, "view", "anthropomorphic", "--csv", csv, "--html",
                         tmp_path / "v.html")  # fmt: skip
    assert status == 2
    one_error(err, f"{csv}:3: step 2: the measured point is 1e+10 m from base_link")
    assert sorted(os.listdir(tmp_path)) == ["far.csv"]


def test_view_of_an_arm_beyond_1e6_m_names_the_table_or_the_option(capsys, tmp_path) -> None:
    table = tmp_path / "far.toml"
    table.write_text(PRP.replace("l3 = 0.2", "l3 = 1e20"))
    status, _, err = run(capsys, "view", table, "--html", tmp_path / "v.html")
    assert status == 2  # the table reader refuses the length at the line that uses it
    line = next(n for n, s in enumerate(table.read_text().splitlines(), 1) if s == 'd = "l3"')
    one_error(err, f"{table}:{line}: joint 2 d is 1e+20: beyond 1e+06")
    status, _, err = run(capsys, "view", "prp", "--q", "1e300,0,0", "--html", tmp_path / "v.html")
    assert status == 2
    one_error(err, "robokin view: --q 1e300,0,0: step 1: the arm is 1e+300 m")
    assert sorted(os.listdir(tmp_path)) == ["far.toml"]


# --- 3. one line, always --------------------------------------------------------------------


@pytest.mark.parametrize("name", ["a\nb", "tab\there", "cr\r", "sep\u2028"])
def test_table_names_with_line_breaks_or_tabs_are_refused(capsys, tmp_path, name) -> None:
    table = tmp_path / "named.toml"
    escaped = name.encode("unicode_escape").decode()
    table.write_text(PRP.replace('name = "prp"', f'name = "{escaped}"'))
    status, _, err = run(capsys, "urdf", table)
    assert status == 2
    one_error(err, f"{table}:3: name must not contain control characters")


def test_a_file_name_with_a_newline_is_escaped_in_the_error(capsys, tmp_path: Path) -> None:
    missing = tmp_path / "two\nlines.toml"
    status, _, err = run(capsys, "urdf", missing)
    assert status == 2
    assert one_error(err, "") == f"robokin: error: {tmp_path}/two\\nlines.toml: no such file"
    assert one_line("a\tb\r\x1b[31m") == "a\\tb\\r\\x1b[31m"


def test_no_warning_before_an_error_in_convert(capsys, tmp_path: Path) -> None:
    (tmp_path / "file").write_text("in the way")
    out = tmp_path / "file" / "prp.toml"  # its folder cannot be made
    status, _, err = run(capsys, "convert", "prp", "--to", "standard", "-o", out)
    assert status == 2
    one_error(err, f"{out}: the folder {tmp_path / 'file'} is a file, not a folder")
    # the same command with a good output goes on, and then warns
    status, _, err = run(capsys, "convert", "prp", "--to", "standard", "-o", tmp_path / "p.toml")
    assert (status, err) == (0, "robokin: warning: prp is already standard DH: written unchanged\n")


def test_no_warning_before_an_error_in_dh(capsys, tmp_path: Path) -> None:
    urdf = tmp_path / "prp.urdf"
    assert run(capsys, "urdf", "prp", "-o", urdf)[0] == 0
    (tmp_path / "file").write_text("in the way")
    status, _, err = run(capsys, "dh", urdf, "-o", tmp_path / "file" / "t.toml")
    assert status == 2
    one_error(err, f"{tmp_path / 'file' / 't.toml'}: the folder {tmp_path / 'file'} is a file")
    status, _, err = run(capsys, "dh", urdf, "-o", tmp_path / "t.toml")
    assert status == 0 and err.count("robokin: warning: ") == len(err.splitlines()) >= 1


def test_no_warning_before_an_error_in_view(capsys, tmp_path: Path) -> None:
    (tmp_path / "file").write_text("in the way")
    html = tmp_path / "file" / "v.html"
    status, _, err = run(capsys, "view", "prp", "--q", "2,0,0", "--html", html)  # q1 over limit
    assert status == 2
    one_error(err, f"{html}: the folder {tmp_path / 'file'} is a file, not a folder")


def test_python_warnings_before_an_error_are_not_printed(capsys, tmp_path: Path) -> None:
    """trimesh's RuntimeWarnings on an rpy of 1e999 came out raw on stderr before the error."""
    urdf = tmp_path / "prp.urdf"
    assert run(capsys, "urdf", "prp", "-o", urdf)[0] == 0
    text = urdf.read_text()
    start = text.index('rpy="', text.index('<joint name="joint1"'))
    end = text.index('"', start + 5)
    urdf.write_text(text[:start] + 'rpy="1e999 0 0' + text[end:])
    status, _, err = run(capsys, "dh", urdf)
    assert status == 2
    one_error(err, "")
    assert "RuntimeWarning" not in err


# --- 4. never hang --------------------------------------------------------------------------


@pytest.mark.parametrize("command", ["table", "check", "dh"])
def test_a_fifo_with_no_writer_is_refused_as_input(capsys, tmp_path: Path, command: str) -> None:
    fifo = tmp_path / "in.fifo"
    os.mkfifo(fifo)
    argv = {
        "table": ["urdf", fifo],
        "check": ["fk", "anthropomorphic", "--check", fifo],
        "dh": ["dh", fifo],
    }[command]
    status, _, err = run(capsys, *argv)
    assert status == 2
    line = one_error(err, f"{fifo}: ")
    assert "not a file" in line or "not a regular file (a FIFO)" in line


def test_read_input_refuses_devices_and_files_over_the_limit(tmp_path: Path) -> None:
    with time_limit(HANG), pytest.raises(TableError, match="not a regular file"):
        read_input("/dev/zero", error_class=TableError)
    fifo = tmp_path / "f"
    os.mkfifo(fifo)
    with time_limit(HANG), pytest.raises(RobokinError, match=r"not a regular file \(a FIFO\)"):
        read_input(fifo)
    sparse = tmp_path / "huge.csv"
    with sparse.open("wb") as handle:
        handle.truncate(1001)  # 1001 bytes of which none is stored
    with pytest.raises(MeasurementError, match=r"too large: 1001 bytes") as info:
        read_input(sparse, limit=1000, error_class=MeasurementError)
    assert info.value.file == str(sparse)
    assert read_input(sparse, limit=1001) == b"\0" * 1001
    with pytest.raises(RobokinError, match="is a folder"):
        read_input(tmp_path)
    with pytest.raises(RobokinError, match="no such file"):
        read_input(tmp_path / "missing")


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ("((c1+s1+c2+s2)**8)**8", "exponent 64 too large"),
        ("(((c1+s1)**4)**4)", "exponent 16 too large"),
        ("*".join(["(c1+s1+c2+s2)"] * 12), "expands to more than 300 terms"),
        ("(c1+s1+c2+s2+c3+s3)**8", "expands to more than 300 terms"),
    ],
)
def test_fk_check_entries_too_large_to_expand(capsys, tmp_path, entry, message) -> None:
    matrix = tmp_path / "T.txt"
    matrix.write_text(f"{entry} 0 0 0\n0 1 0 0\n0 0 1 0\n")
    status, _, err = run(capsys, "fk", "anthropomorphic", "--check", matrix)
    assert status == 2
    assert message in one_error(err, f"{matrix}:1: row 1, column 1: ")


def test_fk_symbolic_of_a_table_entry_too_large_to_expand(capsys, tmp_path: Path) -> None:
    text = (resources.files("robokin") / "model" / "arms" / "anthropomorphic.toml").read_text()
    table = tmp_path / "power.toml"
    # a power the numbers allow ((1 + 0.2)**64 is 1.2e5 m) but too large to expand
    # symbolically
    table.write_text(text.replace('a = "l2"', 'a = "((l1/l1+0.2)**8)**8"'))
    status, _, err = run(capsys, "fk", table, "--symbolic")
    assert status == 2
    line = one_error(err, f"{table}: joint 2 a: exponent 64 too large")
    assert line.endswith("too large for the symbolic kinematics")
    assert run(capsys, "urdf", table)[0] == 0  # only the symbolic kinematics refuse it


def test_a_long_header_line_does_not_stall_the_table_reader(tmp_path: Path) -> None:
    """A quoted key of 300 000 blanks took the old line finder minutes (quadratic)."""
    text = '["' + " " * 300_000 + '"]\nx = 1\n' + PRP
    with time_limit(HANG), pytest.raises(TableError, match="unknown key") as info:
        parse_table(text, source="long.toml")
    assert info.value.line == 1
    assert "(300000 characters)" in info.value.message


def test_symbolic_progress_is_reported_with_the_expected_time(capsys) -> None:
    table = load_table("anthropomorphic")
    calls: list[tuple[int, int]] = []
    derive(table, lambda i, n: calls.append((i, n)))
    assert calls == [(1, 3), (2, 3), (3, 3)]

    progress = _Progress(5)
    progress.QUIET = 0.0  # report from the first joint on
    progress.steps = [1.0]
    progress.start -= 10.0
    progress.last -= 5.0  # this step took 5 s, the one before 1 s: growth 5
    progress(2, 5)
    err = capsys.readouterr().err
    assert err.startswith("robokin: fk --symbolic: T_2^0 of 5 done after 10 s;")
    # 3 joints left at 25, 125 and 625 s: 775 s
    assert "the rest should take about 13 minutes (Ctrl-C stops)" in err
    assert progress.remaining(3) == pytest.approx(775.0, rel=1e-3)
