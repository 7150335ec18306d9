"""Fuzzing every command with mutated inputs: the contract for bad input holds, whatever the bytes.

Each case mutates a real input (a built-in table, a generated URDF, a correct ``--check``
matrix, the measurements file, a UR kinematics file and the UR5's URDF, a URDF with the
constructs of real files: ``<transmission>``, ``<mimic>``, xacro, ``<calibration>``,
``<safety_controller>``, ``<dynamics>``, floating and planar joints, several roots, joints
without ``<origin>``) or draws ``calibrate``'s options (``--prior``, ``--params auto``,
``--allow-duplicate-markers``, ``--holdout`` on repeated poses), runs the real command line
in this process (``robokin.cli.main``) in a fresh folder, and checks what the README
promises for bad input: exit status 0, 1 or 2; no traceback; on status 2 exactly one stderr
line ``robokin: error: …`` (what C++ code prints on file descriptor 2 counts); and on
failure no file created or changed.  A case that runs longer than :data:`HANG` seconds fails
as a hang.  ``ROBOKIN_FUZZ_EXAMPLES`` raises the number of examples
for a longer local run.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import hashlib
import io
import os
import re
import signal
import sys
import tempfile
import tomllib
import traceback
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robokin.cli import main
from robokin.model.tables import BUILTIN_ARMS, load_table
from robokin.urdf.write import to_urdf

ROOT = Path(__file__).resolve().parents[1]
HANG = 60.0  # [s] a case taking longer is a hang (the slowest honest case takes ~3 s)
EXAMPLES = int(os.environ.get("ROBOKIN_FUZZ_EXAMPLES", "0"))


def fuzz_settings(examples: int) -> settings:
    """Deterministic, bounded runs; ``ROBOKIN_FUZZ_EXAMPLES`` overrides the count."""
    return settings(
        derandomize=True,
        deadline=None,
        max_examples=EXAMPLES or examples,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
        database=None,
    )


# --- running a case -------------------------------------------------------------------------


class Hang(Exception):
    """A case ran longer than HANG seconds."""


@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    def expire(signum: int, frame: object) -> None:
        raise Hang(f"still running after {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def snapshot(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` with a digest of its bytes (folders too)."""
    out = {}
    for path in sorted(folder.rglob("*")):
        key = str(path.relative_to(folder))
        out[key] = "folder" if path.is_dir() else hashlib.sha256(path.read_bytes()).hexdigest()
    return out


@dataclass(frozen=True)
class Outcome:
    status: int
    out: str
    err: str


def _show_on_stderr(message: Warning | str, category: type[Warning], filename: str,
                    lineno: int, file: object = None, line: str | None = None) -> None:  # fmt: skip
    sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))


@contextlib.contextmanager
def native_stderr(into: io.StringIO) -> Iterator[None]:
    """What C++ code (urdfdom, through Pinocchio) writes on file descriptor 2, appended to
    ``into``: a user sees it on the terminal among robokin's own lines."""
    saved = os.dup(2)
    with tempfile.TemporaryFile() as log:
        os.dup2(log.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            log.seek(0)
            into.write(log.read().decode("utf-8", errors="replace"))


def invoke(argv: list[str]) -> Outcome:
    """``robokin ARGV`` in this process; an escaping exception is the traceback a user sees."""
    out, err, native = io.StringIO(), io.StringIO(), io.StringIO()
    with (
        native_stderr(native),
        contextlib.redirect_stdout(out),
        contextlib.redirect_stderr(err),
        warnings.catch_warnings(),
    ):
        warnings.simplefilter("always")  # a Python warning printed on stderr counts as a line
        warnings.showwarning = _show_on_stderr  # as outside pytest, which records them
        try:
            with time_limit(HANG):
                status = main(argv)
        except Hang as exc:
            pytest.fail(f"robokin {argv}: hangs ({exc})")
        except SystemExit as exc:  # argparse's --help; not expected here
            status = exc.code if isinstance(exc.code, int) else 2
        except BaseException:
            err.write("Traceback (most recent call last):\n" + traceback.format_exc())
            status = -1
    return Outcome(status, out.getvalue(), native.getvalue() + err.getvalue())


def check_contract(
    argv: list[str], folder: Path, shown_input: bytes, located: Path | None = None
) -> Outcome:
    """Run ``argv`` in ``folder`` and assert the bad-input contract; returns the outcome.

    With ``located``, an error must name that file (``FILE:LINE:`` or ``FILE:``), unless it
    is about the command's options (``robokin: error: robokin fk: …``).
    """
    before = snapshot(folder)
    result = invoke(argv)
    context = f"robokin {' '.join(argv)}\ninput: {shown_input[:3000]!r}\nstderr: {result.err}"
    assert "Traceback" not in result.err, context
    assert result.status in (0, 1, 2), context
    if result.status == 2:
        lines = result.err.splitlines()
        assert len(lines) == 1, context
        assert lines[0].startswith("robokin: error: "), context
        if located is not None:
            about = lines[0].removeprefix("robokin: error: ")
            assert about.startswith((f"{located}:", "robokin ")), context
    if result.status != 0:
        assert snapshot(folder) == before, context
    return result


# --- mutations of text ----------------------------------------------------------------------

HOSTILE_VALUES = (
    "1e309",
    "-1e309",
    "1" + "0" * 309,
    "-1" + "0" * 400,
    "nan",
    "inf",
    "-inf",
    "1e-320",
    "1e300",
    "-1e155",
    "1e160",
    "-0.0",
    "0",
    "0x7fffffff",
    "1_000",
    "true",
    "1979-05-27T07:32:00Z",
    "[]",
    "[1, 2, 3]",
    "[[[[[[[[[[1]]]]]]]]]]",
    "[" * 500 + "]" * 500,
    "{a = " * 330 + "1" + "}" * 330,
    "{}",
    '""',
    '" "',
    '"a\\nb"',
    '"\\t"',
    '"\\r"',
    '"\\u2028"',
    '"\\u0000"',
    '"' + "x" * 600 + '"',
    '"' + "(" * 45 + "l1" + ")" * 45 + '"',
    '"10**10**10"',
    '"l1**l1**l1**l1"',
    '"((l1+l2+l3)**8)**8"',
    '"sqrt(-1)"',
    '"asin(2)"',
    '"1/0"',
    '"l1/(l1-l1)"',
    "\"__import__('os')\"",
    '"l1.real"',
    '"l9"',
    '"q1"',
    '"pi"',
    '"-pi/2"',
    '"atan2(0, 0)"',
    '"tan(pi/2)"',
    '"1e308*10"',
)
HOSTILE_LINES = (
    "[[joints]]",
    "[tool]",
    "[base]",
    "[parameters]",
    "[[parameters]]",
    "xyz = [1e300, 0, 0]",
    "rpy = [1e300, 0, 0]",
    "extra = 1",
    'name = "x\\ty"',
    'name = ""',
    'convention = "modified"',
    'convention = "craig"',
    'type = "prismatic"',
    'type = "fixed"',
    "limits = [1e300, 1e301]",
    "limits = [-1e-300, 1e-300]",
    "radius = -1",
    "effort = 1e400",
    "l1 = " + "1" + "0" * 400,
    "joints = []",
    "joints = 3",
    "#" + "x" * 1000,
    '["' + " " * 5000 + '"]',
    "[" + "a" * 5000 + "]",
    "a" * 5000 + " = 1",
)
_ASSIGNMENT = re.compile(rb"^(\s*[A-Za-z0-9_\"-]+\s*=\s*)(.*)$")


@st.composite
def mutated_text(draw: st.DrawFn, original: bytes) -> bytes:
    """``original`` with one to three random edits: values, lines, characters or bytes."""
    lines = original.split(b"\n")
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(("value", "value", "line", "delete", "dup", "chars", "bytes")))
        i = draw(st.integers(0, max(len(lines) - 1, 0)))
        if kind == "value":
            match = _ASSIGNMENT.match(lines[i]) if lines else None
            if match:
                value = draw(st.sampled_from(HOSTILE_VALUES)).encode()
                lines[i] = match.group(1) + value
        elif kind == "line":
            lines.insert(i, draw(st.sampled_from(HOSTILE_LINES)).encode())
        elif kind == "delete" and lines:
            del lines[i]
        elif kind == "dup" and lines:
            lines.insert(i, lines[i])
        elif kind == "chars" and lines:
            text = draw(st.text(st.characters(codec="utf-8"), max_size=8)).encode()
            line = lines[i]
            j = draw(st.integers(0, len(line)))
            k = draw(st.integers(j, min(len(line), j + 6)))
            lines[i] = line[:j] + text + line[k:]
        elif kind == "bytes" and lines:
            raw = draw(st.binary(min_size=1, max_size=4))
            j = draw(st.integers(0, len(lines[i])))
            lines[i] = lines[i][:j] + raw + lines[i][j:]
    return b"\n".join(lines)


HOSTILE_DATA = (
    10**309,
    -(10**400),
    float("nan"),
    float("inf"),
    1e300,
    -1e-320,
    0,
    True,
    "",
    "a\nb",
    "\t",
    "x" * 600,
    "l1 ** 1e3",
    " + ".join(["l1"] * 95),  # 473 characters: two of them combined are too long
    1.7e308,
    "sqrt(l1 - 10)",
    "1e308 * 10",
    [],
    [1e300, 1e300, 1e300],
    [[1.0]],
    {},
    {"xyz": [0, 0, 0]},
)


def _paths(data: object, prefix: tuple[object, ...] = ()) -> list[tuple[object, ...]]:
    """Every place in parsed TOML: keys of tables, indices of arrays."""
    out = [prefix]
    if isinstance(data, dict):
        for key, value in data.items():
            out += _paths(value, (*prefix, key))
    elif isinstance(data, list):
        for i, value in enumerate(data):
            out += _paths(value, (*prefix, i))
    return out


@st.composite
def mutated_table(draw: st.DrawFn, original: bytes) -> bytes:
    """A valid TOML document whose values (any field, at any depth) are replaced by hostile
    ones, or keys added; half the time a text edit instead."""
    if draw(st.booleans()):
        return draw(mutated_text(original))
    data = tomllib.loads(original.decode())
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(_paths(data)[1:]))
        parent = data
        for step in path[:-1]:
            parent = parent[step]  # type: ignore[index]
        value = copy.deepcopy(draw(st.sampled_from(HOSTILE_DATA)))  # later edits go into it
        if draw(st.integers(0, 4)) == 0 and isinstance(parent, dict):
            parent[draw(st.sampled_from(("extra", "tool", "base", "radius", "xyz")))] = value
        else:
            parent[path[-1]] = value  # type: ignore[index]
    return tomli_w.dumps(data).encode()


def _table_bytes(arm: str) -> bytes:
    return (resources.files("robokin") / "model" / "arms" / f"{arm}.toml").read_bytes()


def _joint_count(text: bytes) -> int:
    return max(1, text.count(b"[[joints]]"))


# Commands run on a mutated table: each gets the table path, the output folder and the text.
TABLE_COMMANDS: dict[str, Callable[[Path, Path, bytes], list[str]]] = {
    "urdf": lambda t, o, _: ["urdf", str(t), "-o", str(o / "arm.urdf")],
    "fk": lambda t, o, text: ["fk", str(t), *["0.1"] * _joint_count(text), "--frames"],
    "convert": lambda t, o, _: ["convert", str(t), "--to", "modified", "-o", str(o / "c.toml")],
    "symbolic": lambda t, o, _: ["fk", str(t), "--symbolic"],
    "view": lambda t, o, _: ["view", str(t), "--html", str(o / "v.html")],
}


# --- the fuzz tests -------------------------------------------------------------------------


@pytest.mark.slow
@fuzz_settings(1000)
@given(
    data=st.data(),
    arm=st.sampled_from(BUILTIN_ARMS),
    command=st.sampled_from(sorted(TABLE_COMMANDS)),
)
def test_fuzz_tables(data: st.DataObject, arm: str, command: str) -> None:
    text = data.draw(mutated_table(_table_bytes(arm)), label="table")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        table = folder / f"{arm}.toml"
        table.write_bytes(text)
        (folder / "out").mkdir()  # -o goes into a folder that exists
        argv = TABLE_COMMANDS[command](table, folder / "out", text)
        check_contract(argv, folder, text, located=table)


def _urdf_bytes(arm: str) -> bytes:
    return to_urdf(load_table(arm)).encode()


HOSTILE_ATTRIBUTES = (
    "1e999 0 0",
    "0 0",
    "0 0 1 0",
    "nan 0 0",
    "1e300 1e300 1e300",
    "0 0 0",
    "",
    "a b c",
    "x\ny",
    "link\t1",
    "missing_link",
    "base_link",
    "-1e-320",
    "1" + "0" * 400,
)
_ATTRIBUTE = re.compile(rb'(\w+)="([^"]*)"')


@st.composite
def mutated_urdf(draw: st.DrawFn, original: bytes) -> bytes:
    """A URDF with attribute values replaced, elements' lines dropped, or text edits."""
    text = original
    spans = [m.span(2) for m in _ATTRIBUTE.finditer(text)]
    for _ in range(draw(st.integers(1, 3))):
        if draw(st.booleans()) and spans:
            start, end = draw(st.sampled_from(spans))
            value = draw(st.sampled_from(HOSTILE_ATTRIBUTES)).encode()
            text = text[:start] + value + text[end:]
            spans = [m.span(2) for m in _ATTRIBUTE.finditer(text)]
        else:
            text = draw(mutated_text(text))
            spans = [m.span(2) for m in _ATTRIBUTE.finditer(text)]
    return text


@pytest.mark.slow
@fuzz_settings(300)
@given(data=st.data(), arm=st.sampled_from(BUILTIN_ARMS))
def test_fuzz_urdf_to_dh(data: st.DataObject, arm: str) -> None:
    text = data.draw(mutated_urdf(_urdf_bytes(arm)), label="urdf")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        urdf = folder / f"{arm}.urdf"
        urdf.write_bytes(text)
        (folder / "out").mkdir()  # -o goes into a folder that exists
        check_contract(["dh", str(urdf), "-o", str(folder / "out" / "t.toml")], folder, text)


# T_3^0 of anthropomorphic, as a student writes it.
CHECK_MATRIX = b"""\
# T_3^0 of the anthropomorphic arm
c1*c23, -c1*s23,  s1, c1*(l3*c23 + l2*c2)
s1*c23, -s1*s23, -c1, s1*(l3*c23 + l2*c2)
s23,     c23,     0,  l3*s23 + l2*s2 + l1
0,       0,       0,  1
"""
CHECK_ENTRIES = (
    "q1",
    "l1",
    "1",
    "c1",
    "s23",
    "c9",
    "x1",
    "((c1+s1+c2+s2)**8)**8",
    "(c1+s1+c2+s2+c3+s3)**8",
    "c1**9",
    "c1^2",
    "1e999",
    "10**10**10",
    "sqrt(-1)",
    "1/0",
    "(" * 50 + "c1" + ")" * 50,
    "c1 c2",
    "c1,",
    ")(",
    "l1**q1",
    "atan2(q1, q2)",
)


@st.composite
def mutated_matrix(draw: st.DrawFn) -> bytes:
    """The correct matrix with entries replaced by hostile ones, or text edits."""
    rows = [line.split(b", ") for line in CHECK_MATRIX.splitlines()]
    for _ in range(draw(st.integers(1, 3))):
        if draw(st.booleans()):
            r = draw(st.integers(1, len(rows) - 1))
            c = draw(st.integers(0, len(rows[r]) - 1))
            rows[r][c] = draw(st.sampled_from(CHECK_ENTRIES)).encode()
        else:
            text = b"\n".join(b", ".join(row) for row in rows) + b"\n"
            return draw(mutated_text(text))
    return b"\n".join(b", ".join(row) for row in rows) + b"\n"


@pytest.mark.slow
@fuzz_settings(150)
@given(text=mutated_matrix())
def test_fuzz_fk_check(text: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        matrix = folder / "T.txt"
        matrix.write_bytes(text)
        argv = ["fk", "anthropomorphic", "--check", str(matrix)]
        check_contract(argv, folder, text, located=matrix)


HOSTILE_CELLS = (
    *HOSTILE_VALUES,
    "1e155",
    "-1e160",
    "x" * 131_073,  # over the csv module's field limit
    "1\r2",
    '"1,2"',
    '"',
    "q4",
    "index",
)


@st.composite
def mutated_csv(draw: st.DrawFn, original: bytes) -> bytes:
    """A CSV with cells replaced by hostile values, CR line endings, or text edits."""
    lines = original.split(b"\n")
    kind = draw(st.sampled_from(("text", "cells", "cells", "cr")))
    if kind == "text":
        return draw(mutated_text(original))
    if kind == "cr":
        return original.replace(b"\n", b"\r")
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(lines) - 1))
        cells = lines[i].split(b",")
        j = draw(st.integers(0, len(cells) - 1))
        cells[j] = draw(st.sampled_from(HOSTILE_CELLS)).encode()
        lines[i] = b",".join(cells)
    return b"\n".join(lines)


@pytest.mark.slow
@fuzz_settings(100)
@given(data=st.data())
def test_fuzz_calibrate_measurements(data: st.DataObject) -> None:
    """The measurements file, for ``robokin calibrate`` (the CSV reader is apart: see its
    module); kept in its own test so that its findings show on their own."""
    text = data.draw(mutated_csv((ROOT / "data" / "measurements.csv").read_bytes()), label="csv")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        csv = folder / "m.csv"
        csv.write_bytes(text)
        argv = ["calibrate", "anthropomorphic", str(csv), "--out-dir", str(folder / "out")]
        check_contract(argv, folder, text)


# --- calibrate's newer options: --prior, auto, duplicate markers, repeated poses ------------


@functools.cache
def _calibration_inputs() -> tuple[bytes, bytes]:
    """A 3-joint URDF (from the anthropomorphic table) and 20 poses measured twice each
    through a world frame and two markers, the second twice (a duplicate column)."""
    from robokin.calibration.simulation import simulate
    from robokin.io.measurements import write_measurements
    from robokin.urdf.arm import load_urdf_arm

    with tempfile.TemporaryDirectory() as tmp:
        urdf, csv = Path(tmp) / "arm.urdf", Path(tmp) / "m.csv"
        urdf.write_bytes(_urdf_bytes("anthropomorphic"))
        arm = load_urdf_arm(urdf)
        markers = np.array([[0.02, -0.01, 0.05], [0.0, 0.1, 0.0], [0.0, 0.1, 0.0]])
        world = np.eye(4)
        world[:3, 3] = [1.0, 0.3, 0.2]
        m = simulate(arm, 20, 1e-4, seed=5, world=world, markers=markers)
        twice = dataclasses.replace(m, index=np.arange(40), q=np.repeat(m.q, 2, axis=0),
                                    x=np.repeat(m.x, 2, axis=0))  # fmt: skip
        write_measurements(twice, csv, arm)
        return urdf.read_bytes(), csv.read_bytes()


PRIORS = ("length=0.001,angle=0.001", "length=1,angle=1", "length=0", "angle=-1",
          "length=nan,angle=0.1", "length=inf", "length=1e-300,angle=1e-300", "length=1e300",
          "length=0.001,length=0.002", "width=1", "length", "=", "", "length=0.001,",
          "length=0x10", "length=1e-3 angle=1e-3")  # fmt: skip
PARAMS = (None, "auto", "auto,world", "placement,world,marker", "offsets,world,marker",
          "world,marker", "placement", "marker1", "marker2,marker3", "AUTO",
          "auto,auto")  # fmt: skip
HOLDOUTS = (None, "0.25", "0.5", "0.05", "0.99", "0", "1", "-0.1", "nan", "1e-300")


@pytest.mark.slow
@fuzz_settings(100)
@given(
    data=st.data(),
    model=st.sampled_from(("urdf", "anthropomorphic")),
    params=st.sampled_from(PARAMS),
    prior=st.none() | st.sampled_from(PRIORS),
    holdout=st.sampled_from(HOLDOUTS),
    duplicates=st.sampled_from((True, True, True, False)),  # without it, most stop early
)
def test_fuzz_calibrate_options(data: st.DataObject, model: str, params: str | None,
                                prior: str | None, holdout: str | None,
                                duplicates: bool) -> None:  # fmt: skip
    urdf_text, csv_text = _calibration_inputs()
    if model == "anthropomorphic":  # the shipped file: a DH table, one marker
        csv_text = b"\n".join((ROOT / "data" / "measurements.csv").read_bytes().split(b"\n")[:41])
    if data.draw(st.booleans(), label="mutate the measurements"):
        csv_text = data.draw(mutated_csv(csv_text), label="csv")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        arm, csv = folder / "arm.urdf", folder / "m.csv"
        arm.write_bytes(urdf_text)
        csv.write_bytes(csv_text)
        argv = ["calibrate", str(arm) if model == "urdf" else model, str(csv)]
        argv += [] if params is None else ["--params", params]
        argv += [] if prior is None else [f"--prior={prior}"]
        argv += [] if holdout is None else ["--holdout", holdout]
        argv += ["--allow-duplicate-markers"] if duplicates else []
        check_contract([*argv, "--out-dir", str(folder / "out")], folder, csv_text)


# --- UR kinematics files --------------------------------------------------------------------


def _ur5_urdf() -> bytes:
    from robokin.urdf.examples import robots_folder

    return (robots_folder() / "ur_description/urdf/ur5_robot.urdf").read_bytes()


@functools.cache
def _ur5_yaml() -> bytes:
    with tempfile.TemporaryDirectory() as tmp:
        urdf, yaml = Path(tmp) / "ur5.urdf", Path(tmp) / "k.yaml"
        urdf.write_bytes(_ur5_urdf())
        with contextlib.redirect_stdout(io.StringIO()):
            assert main(["export", str(urdf), "--to", "ur-kinematics", "-o", str(yaml)]) == 0
        return yaml.read_bytes()


HOSTILE_YAML = (".nan", ".inf", "-.inf", "~", "null", "yes", "0x10", "1_0", "'1'", "[1, 2]",
                "{a: 1}", "&a 1", "*a", "!!python/object:os.system ls", "!!binary AAAA", "1e309",
                "1e300", "-1e-320", '"\\u0000"', "|\n  1", ">-", "2001-12-14", "0o17",
                "")  # fmt: skip
_YAML_VALUE = re.compile(rb"^(\s*[A-Za-z0-9_]+:\s*)(.*)$")


@st.composite
def mutated_yaml(draw: st.DrawFn, original: bytes) -> bytes:
    """A kinematics file with values replaced by hostile YAML, keys renamed or text edits."""
    lines = original.split(b"\n")
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(lines) - 1))
        match = _YAML_VALUE.match(lines[i])
        kind = draw(st.sampled_from(("value", "value", "key", "indent", "text")))
        if kind == "value" and match:
            lines[i] = match.group(1) + draw(st.sampled_from(HOSTILE_YAML)).encode()
        elif kind == "key" and match:
            key = draw(st.sampled_from(("x", "roll", "shoulder", "wrist_4", "hash", "kinematics")))
            lines[i] = re.sub(rb"[A-Za-z0-9_]+:", key.encode() + b":", lines[i], count=1)
        elif kind == "indent":
            lines[i] = draw(st.sampled_from((b"", b" ", b"\t", b"      "))) + lines[i].lstrip()
        else:
            return draw(mutated_text(b"\n".join(lines)))
    return b"\n".join(lines)


@pytest.mark.slow
@fuzz_settings(300)
@given(data=st.data(), command=st.sampled_from(("export", "urdf")))
def test_fuzz_ur_kinematics(data: st.DataObject, command: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        urdf, yaml = folder / "ur5.urdf", folder / "k.yaml"
        (folder / "out").mkdir()
        if command == "export":
            text = data.draw(mutated_urdf(_ur5_urdf()), label="urdf")
            urdf.write_bytes(text)
            argv = ["export", str(urdf), "--to", "ur-kinematics", "-o", str(folder / "out/k.yaml")]
            check_contract(argv, folder, text, located=urdf)
        else:
            text = data.draw(mutated_yaml(_ur5_yaml()), label="yaml")
            urdf.write_bytes(_ur5_urdf())
            yaml.write_bytes(text)
            argv = ["urdf", str(urdf), "--ur-kinematics", str(yaml), "-o",
                    str(folder / "out/ur5.urdf")]  # fmt: skip
            check_contract(argv, folder, text, located=yaml)


# --- URDF constructs of real files through simulate and calibrate ---------------------------

CONSTRUCT_ROBOT = b"""<?xml version="1.0"?>
<robot name="r">
  <link name="base_link"/>
  <link name="l1"/>
  <link name="l2"/>
  <link name="l3"/>
  <link name="tool0"/>
  <joint name="j1" type="revolute">
    <parent link="base_link"/>
    <child link="l1"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/>
    <child link="l2"/>
    <origin xyz="0 0.1 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <joint name="j3" type="revolute">
    <parent link="l2"/>
    <child link="l3"/>
    <origin xyz="0.4 0 0" rpy="0 0 0.2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <joint name="flange" type="fixed">
    <parent link="l3"/>
    <child link="tool0"/>
    <origin xyz="0.3 0 0.05" rpy="0 0.3 0"/>
  </joint>
</robot>
"""
JOINT_CHILDREN = (
    '<mimic joint="j1"/>',
    '<mimic joint="j2" multiplier="-1" offset="0.1"/>',
    '<mimic joint="j3" multiplier="0"/>',
    '<mimic joint="j1" multiplier="nan"/>',
    '<mimic joint="j1" multiplier="1e300"/>',
    '<mimic joint="nowhere"/>',
    "<mimic/>",
    '<calibration rising="0.1" falling="0.2"/>',
    '<calibration reference_position="1e300"/>',
    '<safety_controller k_velocity="10" k_position="15" soft_lower_limit="-2" '
    'soft_upper_limit="2"/>',
    '<safety_controller soft_lower_limit="2" soft_upper_limit="-2"/>',
    '<dynamics damping="0.1" friction="0.2"/>',
    '<dynamics damping="-1e300" friction="nan"/>',
    '<origin xyz="0 0 9" rpy="0 0 0"/>',  # a second <origin>
    '<axis xyz="0 0 0"/>',
    '<limit lower="1" upper="-1" effort="1" velocity="1"/>',
    '<limit effort="1" velocity="1"/>',
    '<origin xyz="${l}" rpy="0 0 0"/>',
    '<xacro:insert_block name="x"/>',
)
ROBOT_CHILDREN = (
    '<transmission name="t"><type>SimpleTransmission</type><joint name="j2">'
    "<hardwareInterface>PositionJointInterface</hardwareInterface></joint>"
    '<actuator name="m"/></transmission>',
    '<ros2_control name="r" type="system"><joint name="j1"><command_interface '
    'name="position"/></joint></ros2_control>',
    '<gazebo reference="j3"><joint name="j3" type="fixed"/></gazebo>',
    '<!-- <joint name="j2" type="prismatic"><origin xyz="1 1 1"/></joint> -->',
    '<link name="island"/>',  # a second root
    '<link name="r2"/><link name="r2c"/><joint name="r2j" type="revolute"><parent link="r2"/>'
    '<child link="r2c"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" '
    'velocity="1"/></joint>',  # a second tree
    '<link name="l4"/><joint name="j4" type="floating"><parent link="tool0"/>'
    '<child link="l4"/></joint>',
    '<link name="l5"/><joint name="j5" type="planar"><parent link="l1"/><child link="l5"/>'
    '<axis xyz="0 0 1"/></joint>',
    '<xacro:property name="l" value="0.5"/>',
    '<xacro:include filename="other.xacro"/>',
    '<joint name="j1" type="fixed"><parent link="base_link"/><child link="l1"/></joint>',
)
JOINT_TYPES = ("floating", "planar", "continuous", "prismatic", "fixed", "spherical", "",
               "Revolute")  # fmt: skip


@st.composite
def construct_urdf(draw: st.DrawFn) -> bytes:
    """:data:`CONSTRUCT_ROBOT` with one to three constructs of real files: children of a
    joint, blocks of the robot, another joint type, a joint's ``<origin>`` dropped; now and
    then a text edit on top."""
    text = CONSTRUCT_ROBOT
    for _ in range(draw(st.integers(1, 3))):
        joint = draw(st.sampled_from((b"j1", b"j2", b"j3", b"flange")))
        start = text.find(b'<joint name="' + joint + b'"')
        kind = draw(st.sampled_from(("child", "child", "robot", "type", "no origin")))
        if start < 0:
            continue
        end = text.index(b"</joint>", start)
        if kind == "child":
            child = draw(st.sampled_from(JOINT_CHILDREN)).encode()
            text = text[:end] + b"  " + child + b"\n  " + text[end:]
        elif kind == "robot":
            block = draw(st.sampled_from(ROBOT_CHILDREN)).encode()
            at = draw(st.sampled_from((text.index(b"<link"), start, len(text) - 9)))
            text = text[:at] + block + b"\n  " + text[at:]
        elif kind == "type":
            kind_at = text.index(b'type="', start) + 6
            value = draw(st.sampled_from(JOINT_TYPES)).encode()
            text = text[:kind_at] + value + text[text.index(b'"', kind_at) :]
        else:
            body = re.sub(rb"\s*<origin[^>]*/>", b"", text[start:end], count=1)
            text = text[:start] + body + text[end:]
    if draw(st.integers(0, 4)) == 0:
        text = draw(mutated_text(text))
    return text


@pytest.mark.slow
@fuzz_settings(200)
@given(text=construct_urdf(), params=st.sampled_from(("placement,world,marker", "auto")))
def test_fuzz_urdf_constructs(text: bytes, params: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        urdf, csv = folder / "r.urdf", folder / "m.csv"
        urdf.write_bytes(text)
        simulated = ["simulate", str(urdf), "-n", "25", "--noise", "0.0001", "--perturb",
                     "placement=0.001,0.001", "--world", "1,0.3,0.2,0.1,-0.2,0.5", "--marker",
                     "0.02,-0.01,0.05", "--truth", str(folder / "truth.urdf"),
                     "-o", str(csv)]  # fmt: skip
        if check_contract(simulated, folder, text, located=urdf).status != 0:
            return
        argv = ["calibrate", str(urdf), str(csv), "--params", params]
        check_contract([*argv, "--out-dir", str(folder / "out")], folder, text, located=urdf)


# --- what the pass of scripts/fuzz_cli.py found: each case as it was met --------------------


def _located_error(argv: list[str], folder: Path, path: Path, line: int) -> str:
    """Run ``argv``: exit 2 and one line naming ``path`` at ``line``; returns the message."""
    result = check_contract(argv, folder, path.read_bytes()[:3000], located=path)
    assert result.status == 2, result
    assert result.err.startswith(f"robokin: error: {path}:{line}: "), result.err
    return result.err


HUGE_CELL = "x" * 200_000  # beyond the csv module's field limit (131 072 characters)


@pytest.mark.parametrize("where", ["header", "row"])
def test_targets_with_a_cell_beyond_the_csv_field_limit(tmp_path: Path, where: str) -> None:
    targets = tmp_path / "t.csv"
    header, row = ("x,y,z", "1,0,0") if where == "row" else (f"x,y,z,{HUGE_CELL}", "1,0,0,0")
    row = f"1,0,{HUGE_CELL}" if where == "row" else row
    targets.write_text(f"# targets\n{header}\n{row}\n")
    argv = ["ik", "anthropomorphic", "--targets", str(targets), "-o", str(tmp_path / "j.csv")]
    err = _located_error(argv, tmp_path, targets, 2 if where == "header" else 3)
    assert "malformed CSV line: field larger than field limit" in err


def test_pose_file_with_a_cell_beyond_the_csv_field_limit(tmp_path: Path) -> None:
    poses = tmp_path / "p.csv"
    poses.write_text(f"index,q1,q2,q3\n0,0,0,0\n1,0,{HUGE_CELL},0\n")
    argv = ["simulate", "anthropomorphic", "--poses", str(poses), "--noise", "0", "-o",
            str(tmp_path / "m.csv")]  # fmt: skip
    assert "field larger than field limit" in _located_error(argv, tmp_path, poses, 3)


@pytest.mark.parametrize("command", ["simulate", "ik"])
def test_an_index_beyond_whole_doubles(tmp_path: Path, command: str) -> None:
    """An index of 10²⁰ overflowed numpy's integers (a traceback); from 2⁵³ on an index is
    refused at its line, as the fast path's check already refused it."""
    file = tmp_path / "in.csv"
    if command == "simulate":
        file.write_text("index,q1,q2,q3\n0,0,0,0\n99999999999999999999,0.1,0.2,0.3\n")
        argv = ["simulate", "anthropomorphic", "--poses", str(file), "--noise", "0"]
    else:
        file.write_text("index,x,y,z\n0,1,1,1\n99999999999999999999,1,1,1\n")
        argv = ["ik", "anthropomorphic", "--targets", str(file)]
    err = _located_error([*argv, "-o", str(tmp_path / "out.csv")], tmp_path, file, 3)
    assert "index '99999999999999999999' is too large (at most 2**53)" in err


LIMITS_FILES = {  # text, the line an error names, what it says
    "syntax": ("joint1 = [-1, 1]\njoint2 = [-1, 1\n", 2, "not valid TOML: Unclosed array"),
    "end of document": ("joint1 = [-1, 1]\njoint2 =", 2, "not valid TOML: Invalid value"),
    "duplicate key": ("joint1 = [-1, 1]\n\njoint1 = [0, 1]\n", 3, "Cannot overwrite a value"),
    "not UTF-8": ("joint1 = [-1, 1]\n# caf\udce9\n", 2, "not a UTF-8 text file (byte 0xe9"),
    "nan": ("joint1 = [-1, 1]\njoint2 = [nan, 1]\n", 2, "joint2: nan is not a finite number"),
    "inf": ("joint1 = [-inf, 1]\n", 1, "joint1: -inf is not a finite number"),
    "huge integer": ("joint1 = [0, " + "9" * 400 + "]\n", 1, "is not a finite number"),
    "reversed": ("joint1 = [-1, 1]\njoint3 = [1, -1]\n", 2, "joint3: limits 1 … -1: the lower is"),
}


@pytest.mark.parametrize("case", sorted(LIMITS_FILES))
def test_poses_within_a_bad_limits_file(tmp_path: Path, case: str) -> None:
    """``poses --within``: tomllib's position became the error's line (it was a file-wide
    error quoting "(at line 2, column 1)"); a value that is not finite or a range upside
    down was an error naming no file."""
    text, line, what = LIMITS_FILES[case]
    limits = tmp_path / "limits.toml"
    limits.write_bytes(text.encode("utf-8", errors="surrogateescape"))
    argv = ["poses", "anthropomorphic", "-n", "4", "--candidates", "50", "--within", str(limits),
            "-o", str(tmp_path / "p.csv")]  # fmt: skip
    err = _located_error(argv, tmp_path, limits, line)
    assert what in err and "(at line" not in err and "end of document" not in err


def test_poses_within_a_folder(tmp_path: Path) -> None:
    argv = ["poses", "anthropomorphic", "-n", "4", "--within", str(tmp_path), "-o",
            str(tmp_path / "p.csv")]  # fmt: skip
    result = check_contract(argv, tmp_path, b"", located=tmp_path)
    assert result.status == 2 and "is a folder, not a file" in result.err


@pytest.mark.parametrize(
    ("old", "new", "at", "what"),
    [
        (b'<axis xyz="0 1 0"/>', b'<axis xyz="fixed"/>', b'<axis xyz="fixed"/>',
         "<axis> xyz='fixed' is not three numbers"),
        (b'<parent link="wrist_2_link"/>', b"", b'<joint name="wrist_3_joint"',
         "joint 'wrist_3_joint' has no <parent link=...>"),
    ],
)  # fmt: skip
def test_ur_kinematics_onto_a_broken_urdf(tmp_path: Path, old: bytes, new: bytes, at: bytes,
                                          what: str) -> None:  # fmt: skip
    """``urdf ROBOT.urdf --ur-kinematics``: a fault of the URDF's own was met by yourdfpy
    when loading the result (a traceback); the URDF is read as every command reads one, and
    the error names the line of the element at fault."""
    assert old in _ur5_urdf()
    text = _ur5_urdf().replace(old, new, 1)
    urdf = tmp_path / "ur5.urdf"
    urdf.write_bytes(text)
    (tmp_path / "k.yaml").write_bytes(_ur5_yaml())
    line = text[: text.index(at)].count(b"\n") + 1
    argv = ["urdf", str(urdf), "--ur-kinematics", str(tmp_path / "k.yaml"), "-o",
            str(tmp_path / "out.urdf")]  # fmt: skip
    assert what in _located_error(argv, tmp_path, urdf, line)


@pytest.mark.parametrize("command", ["fk", "ik"])
@pytest.mark.parametrize("model", ["folder", "missing.toml"])
def test_tip_with_a_model_that_is_no_table(tmp_path: Path, command: str, model: str) -> None:
    """``--tip`` with a path that is no table: the path was called "a DH table"; now the
    table reader's error names it, as without ``--tip``."""
    path = tmp_path / model
    if model == "folder":
        path.mkdir()
    argv = [command, str(path)]
    argv += ["0.1"] if command == "fk" else ["--targets", str(tmp_path / "t.csv"), "-o", "-"]
    argv += ["--tip", "tool0"]
    result = check_contract(argv, tmp_path, b"", located=path)
    assert result.status == 2 and "is a DH table" not in result.err, result.err
    assert result.err.startswith(f"robokin: error: {path}: "), result.err


NESTED_TABLES = {  # a table where a value was expected: TOML as tomli_w writes it
    "limits": ("limits.toml", "# campaign\n[joint1.value]\nvalue = [-1.0, 1.0]\n", 2,
               "joint1: expected [LO, HI]"),
    "parameters": ("arm.toml", 'name = "x"\nconvention = "standard"\n\n[parameters.value]\n'
                   'l1 = 2.0\n\n[[joints]]\ntype = "revolute"\na = 0.1\nalpha = 0\nd = 0\n'
                   "theta = 0\nlimits = [-1, 1]\n", 4, "parameter value must be a number"),
    "joints": ("arm.toml", 'name = "x"\nconvention = "standard"\n\n[joints.value]\na = 0.1\n', 4,
               "joints must be an array of tables"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(NESTED_TABLES))
def test_a_table_where_a_value_belongs_is_located(tmp_path: Path, case: str) -> None:
    """A key that holds a table written as ``[key.sub]`` (no ``[key]`` header of its own)
    had no line (io.toml_lines.TomlLines.of); it is the first header beneath it."""
    name, text, line, what = NESTED_TABLES[case]
    path = tmp_path / name
    path.write_text(text)
    if name == "limits.toml":
        argv = ["poses", "anthropomorphic", "-n", "3", "--within", str(path), "-o", "-"]
    else:
        argv = ["fk", str(path), "0"]
    assert what in _located_error(argv, tmp_path, path, line)


def _anthropomorphic_urdf(tmp_path: Path) -> str:
    assert main(["urdf", "anthropomorphic", "-o", str(tmp_path / "a.urdf")]) == 0
    return (tmp_path / "a.urdf").read_text()


def _joint3_origin(text: str, xyz: str) -> str:
    return re.sub(r'(<joint name="joint3".*?<origin xyz=")[^"]*"', rf'\g<1>{xyz}"', text, count=1,
                  flags=re.DOTALL)  # fmt: skip


def _line_of(text: str, needle: str) -> int:
    return next(n for n, line in enumerate(text.splitlines(), 1) if needle in line)


URDF_FAULTS = {  # what the fresh fuzz pass found in URDFs: edit, the line's marker, the words
    "axis without xyz": (lambda t: t.replace('<axis xyz="0.0 0.0 1.0"/>', "<axis/>", 1),
                         "<axis/>", "<axis> has no xyz"),
    "an origin beyond any arm": (lambda t: _joint3_origin(t, "1e300 1e300 1e300"), "1e300",
                                 "is beyond 1e+06"),
    "a quoted value with spaces": (lambda t: t.replace('ixx="', 'ixx="a b c" iyy_="', 1),
                                   'ixx="a b c"', "'a b c'"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(URDF_FAULTS))
@pytest.mark.parametrize("command", ["fk", "dh", "simulate"])
def test_urdf_faults_of_the_fresh_fuzz_pass_are_located(tmp_path, case, command) -> None:
    """Each was a traceback, an exit 3, a disagreement between commands or an unlocated line:
    now every command refuses the file at the offending line, and writes nothing."""
    edit, marker, words = URDF_FAULTS[case]
    text = edit(_anthropomorphic_urdf(tmp_path))
    assert marker in text, "the edit did not apply: the generated URDF changed"
    path = tmp_path / "bad.urdf"
    path.write_text(text)
    truth, out = str(tmp_path / "tr.urdf"), str(tmp_path / "m.csv")
    argv = {"fk": ["fk", str(path), "0", "0", "0"], "dh": ["dh", str(path), "-o", "-"],
            "simulate": ["simulate", str(path), "-n", "5", "--noise", "0", "--truth", truth,
                         "-o", out]}[command]  # fmt: skip
    assert words in _located_error(argv, tmp_path, path, _line_of(text, marker))


def test_a_joint_named_as_a_link_is_no_traceback(tmp_path: Path) -> None:
    """URDF allows a joint and a link to share a name; Pinocchio then has two frames of it,
    and fk, ik and the read-back of simulate --truth asked for it by name alone."""
    text = _anthropomorphic_urdf(tmp_path).replace(
        '<joint name="joint2"', '<joint name="base_link"'
    )
    path = tmp_path / "b.urdf"
    path.write_text(text)
    argv = ["simulate", str(path), "-n", "5", "--noise", "0", "--truth", str(tmp_path / "t.urdf"),
            "-o", str(tmp_path / "m.csv")]  # fmt: skip
    assert check_contract(argv, tmp_path, b"").status == 0
    result = check_contract(["fk", str(path), "0.1", "0.2", "0.3"], tmp_path, b"")
    assert result.status == 0
    assert main(["fk", str(tmp_path / "a.urdf"), "0.1", "0.2", "0.3"]) == 0


def test_a_table_cut_off_at_the_end_is_located_at_its_last_line(tmp_path: Path) -> None:
    """tomllib says "at end of document" without a line: the table reader named no line."""
    path = tmp_path / "t.toml"
    path.write_text('name = "x"\nconvention =')
    assert "malformed TOML" in _located_error(["fk", str(path), "0"], tmp_path, path, 2)


@pytest.mark.parametrize("command", ["fk", "ik", "calibrate"])
def test_a_dh_length_beyond_any_arm_is_refused_where_it_is_used(tmp_path, command) -> None:
    """``l3 = 1e308`` came out as nan in the URDF (ik) or as a fit without finite numbers
    (calibrate), naming no line; the DH entry that uses it is refused at its line."""
    text = (resources.files("robokin") / "model" / "arms" / "anthropomorphic.toml").read_text()
    text = re.sub(r"(?m)^l3 = .*$", "l3 = 1e308", text)
    path = tmp_path / "big.toml"
    path.write_text(text)
    (tmp_path / "t.csv").write_text("x,y,z\n1,0,0\n")
    argv = {"fk": ["fk", str(path), "0", "0", "0"],
            "ik": ["ik", str(path), "--targets", str(tmp_path / "t.csv"), "-o", "-"],
            "calibrate": ["calibrate", str(path), str(ROOT / "data" / "measurements.csv"),
                          "--out-dir", str(tmp_path / "out")]}[command]  # fmt: skip
    line = _line_of(text, 'a = "l3"')
    assert "beyond 1e+06" in _located_error(argv, tmp_path, path, line)


def test_ur_kinematics_onto_a_urdf_with_an_odd_declaration(tmp_path: Path) -> None:
    """An XML declaration libxml2 refuses (``version="1e999 0 0"``) is read as every command
    reads it, and the written file was then checked by a strict parse: a traceback. Now the
    file is written, its declaration kept, and its origins are the kinematics file's."""
    text = _ur5_urdf()
    declaration = text[: text.index(b"?>") + 2]
    odd = re.sub(rb'version="[^"]*"', b'version="1e999 0 0"', declaration, count=1)
    urdf = tmp_path / "ur5.urdf"
    urdf.write_bytes(odd + text[len(declaration) :])
    (tmp_path / "k.yaml").write_bytes(_ur5_yaml())
    out = tmp_path / "out.urdf"
    argv = ["urdf", str(urdf), "--ur-kinematics", str(tmp_path / "k.yaml"), "-o", str(out)]
    assert check_contract(argv, tmp_path, b"").status == 0
    assert out.read_bytes().startswith(odd)


def test_a_parameter_the_table_leaves_without_effect_names_the_table(tmp_path: Path) -> None:
    """``a = "0 * l2"``: l2 moves nothing, whatever the poses; poses' error named no file."""
    text = (resources.files("robokin") / "model" / "arms" / "anthropomorphic.toml").read_text()
    assert 'a = "l2"' in text
    path = tmp_path / "zero.toml"
    path.write_text(text.replace('a = "l2"', 'a = "0 * l2"', 1))
    argv = ["poses", str(path), "-n", "6", "--candidates", "100", "-o", str(tmp_path / "p.csv")]
    result = check_contract(argv, tmp_path, path.read_bytes(), located=path)
    assert result.status == 2
    assert result.err.startswith(f"robokin: error: {path}: l2: no effect on any")
