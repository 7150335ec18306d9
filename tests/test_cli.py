"""``robokin urdf`` and ``robokin fk``: outputs, and one stderr line for every bad input."""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from dh_reference import BUILTINS, reference_frames

from robokin.cli import main
from robokin.kinematics.reference import frame_placements
from robokin.model.tables import BUILTIN_ARMS, load_table
from robokin.urdf.write import to_urdf

ROBOKIN = Path(sys.executable).parent / "robokin"
ROOT = Path(__file__).resolve().parents[1]

TABLE = """\
name = "cli_arm"
convention = "modified"

[parameters]
l1 = 0.7

[[joints]]
type = "revolute"
a = 0.0
alpha = 0.0
d = "l1"
theta = 0.0
limits = [-2.0, 2.0]

[[joints]]
type = "prismatic"
a = 0.2
alpha = "-pi / 2"
d = 0.1
theta = 0.0
limits = [0.0, 0.5]
"""


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    status = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return status, out, err


# --- robokin urdf ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", BUILTIN_ARMS)
def test_urdf_of_a_builtin_to_a_file_and_to_stdout(capsys, tmp_path: Path, name: str) -> None:
    target = tmp_path / f"{name}.urdf"
    status, out, err = run(capsys, "urdf", name, "-o", target)
    assert (status, err) == (0, "")
    assert out.strip() == str(target)
    assert target.read_text(encoding="utf-8") == to_urdf(load_table(name))
    status, out, err = run(capsys, "urdf", name)
    assert (status, out, err) == (0, to_urdf(load_table(name)), "")


def test_urdf_of_a_table_file_replaces_an_old_output(capsys, tmp_path: Path) -> None:
    table = tmp_path / "cli_arm.toml"
    table.write_text(TABLE)
    target = tmp_path / "out.urdf"
    target.write_text("old")
    status, _, err = run(capsys, "urdf", table, "-o", target)
    assert (status, err) == (0, "")
    assert target.read_text(encoding="utf-8") == to_urdf(load_table(table))
    assert '<robot name="cli_arm">' in target.read_text(encoding="utf-8")


def test_urdf_all_writes_every_builtin(capsys, tmp_path: Path) -> None:
    folder = tmp_path / "new"  # one missing final folder is created
    status, out, err = run(capsys, "urdf", "--all", "-o", folder)
    assert (status, err) == (0, "")
    assert sorted(p.name for p in folder.iterdir()) == sorted(f"{n}.urdf" for n in BUILTIN_ARMS)
    for name in BUILTIN_ARMS:
        assert (folder / f"{name}.urdf").read_text(encoding="utf-8") == to_urdf(load_table(name))
    assert sorted(out.split()) == sorted(str(folder / f"{n}.urdf") for n in BUILTIN_ARMS)


# --- robokin fk -----------------------------------------------------------------------------


def _matrix(rows: list[list[float]]) -> np.ndarray:
    return np.array(rows, dtype=float)


@pytest.mark.parametrize("name", BUILTIN_ARMS)
def test_fk_json_is_pinocchio_and_the_dh_product(capsys, name: str) -> None:
    spec = BUILTINS[name]
    q = [float(v) for v in np.random.default_rng(len(name)).uniform(*spec.limits())]
    status, out, err = run(capsys, "fk", name, *map(repr, q), "--json")
    assert (status, err) == (0, "")
    data = json.loads(out)
    assert data["arm"] == name and data["q"] == q  # every digit of q reached the model
    assert list(data["frames"]) == ["tool0"]
    T = _matrix(data["frames"]["tool0"])
    np.testing.assert_array_equal(T, frame_placements(load_table(name), q)["tool0"])
    np.testing.assert_allclose(T, reference_frames(spec, q)["tool0"], rtol=0, atol=1e-12)

    status, out, err = run(capsys, "fk", name, *map(repr, q), "--frames", "--json")
    frames = json.loads(out)["frames"]
    assert list(frames) == [f"frame{i}" for i in range(1, spec.n + 1)] + ["tool0"]
    expected = reference_frames(spec, q)
    for frame, rows in frames.items():
        np.testing.assert_allclose(_matrix(rows), expected[frame], rtol=0, atol=1e-12)


def test_fk_text_prints_the_pose(capsys) -> None:
    status, out, err = run(capsys, "fk", "anthropomorphic", "pi/2", "-0.5", "0.25")
    assert (status, err) == (0, "")
    q = np.array([math.pi / 2, -0.5, 0.25])
    numbers = [float(v) for v in re.findall(r"-?\d+\.\d{8}", out)]
    assert len(numbers) == 16
    np.testing.assert_allclose(
        np.reshape(numbers, (4, 4)),
        reference_frames(BUILTINS["anthropomorphic"], q)["tool0"],
        atol=1e-8,
    )
    status, out, _ = run(capsys, "fk", "anthropomorphic", "pi/2", "-0.5", "0.25", "--frames")
    assert len(re.findall(r"-?\d+\.\d{8}", out)) == 16 * 4  # frame1, frame2, frame3, tool0
    for label in ("frame1", "frame2", "frame3", "tool0"):
        assert label in out


def test_fk_takes_negative_expressions_as_joint_values(capsys) -> None:
    status, out, err = run(capsys, "fk", "anthropomorphic", "-pi/2", "-(0.5)", "-sqrt(2)/4",
                           "--json")  # fmt: skip
    assert (status, err) == (0, "")
    assert json.loads(out)["q"] == [-math.pi / 2, -0.5, -math.sqrt(2) / 4]


def test_fk_outside_the_limits_is_computed_and_warned(capsys) -> None:
    status, out, err = run(capsys, "fk", "prp", "1.5", "0", "0.25", "--json")
    assert status == 0
    assert err.splitlines() == [
        "robokin: warning: q1 = 1.5 is outside joint1's limits [0.0, 1.0]; computed anyway"
    ]
    q = [1.5, 0.0, 0.25]
    np.testing.assert_allclose(
        _matrix(json.loads(out)["frames"]["tool0"]),
        reference_frames(BUILTINS["prp"], q)["tool0"],
        atol=1e-12,
    )


# --- bad input: exit 2, one stderr line, nothing written ------------------------------------


@dataclass(frozen=True)
class Bad:
    id: str
    old: str  # replaced in TABLE; "" keeps it
    new: str
    message: str
    marker: str  # text on the line the message must name
    occurrence: int = 1

    def write(self, folder: Path) -> Path:
        path = folder / "bad.toml"
        assert self.old == "" or TABLE.count(self.old) == 1, self.old
        path.write_text(TABLE.replace(self.old, self.new) if self.old else TABLE)
        return path

    def line(self, path: Path) -> int | None:
        lines = path.read_text().splitlines()
        return [i for i, text in enumerate(lines, 1) if self.marker in text][self.occurrence - 1]


TABLE_ERRORS = [
    Bad("malformed", "d = 0.1", "d = 0.1 0.2", "malformed TOML", "d = 0.1 0.2"),
    Bad("unknown-key", "d = 0.1", "d = 0.1\nlenght = 2", "unknown key 'lenght'", "lenght"),
    Bad("unknown-top", "[parameters]", 'units = "mm"\n\n[parameters]', "unknown key", "units"),
    Bad("missing-key", 'alpha = "-pi / 2"\n', "", 'missing key "alpha"', "[[joints]]", 2),
    Bad("non-numeric", "a = 0.2", 'a = "two"', "unknown name 'two'", '"two"'),
    Bad("boolean", "a = 0.2", "a = false", "joint 2 a", "a = false"),
    Bad("nan", "a = 0.2", "a = nan", "finite", "a = nan"),
    Bad("inf", "[0.0, 0.5]", "[0.0, inf]", "finite", "inf]"),
    Bad(
        "bad-expression",
        'd = "l1"',
        'd = "l1 ** __class__"',
        "unexpected character|unknown",
        '"l1 ** __class__"',
    ),
    Bad("attribute", 'd = "l1"', 'd = "l1.real"', "attribute access", "l1.real"),
    Bad("inverted", "[-2.0, 2.0]", "[2.0, -2.0]", "inverted", "[2.0, -2.0]"),
    Bad("no-joints", TABLE[TABLE.index("[[joints]]") :], "", "no joints", 'name = "cli_arm"'),
    Bad("convention", '"modified"', '"denavit"', "convention must be", "denavit"),
]


def _check_one_error_line(err: str, file: str | None, line: int | None, message: str) -> None:
    lines = err.splitlines()
    assert len(lines) == 1, err
    where = "" if file is None else (f"{file}:{line}: " if line is not None else f"{file}: ")
    assert lines[0].startswith(f"robokin: error: {where}"), lines[0]
    assert re.search(message, lines[0]), lines[0]
    assert "Traceback" not in err


@pytest.mark.parametrize("bad", TABLE_ERRORS, ids=[b.id for b in TABLE_ERRORS])
def test_table_errors_are_one_line_and_write_nothing(capsys, tmp_path: Path, bad: Bad) -> None:
    table = bad.write(tmp_path)
    line = bad.line(table)
    fresh, existing = tmp_path / "fresh.urdf", tmp_path / "existing.urdf"
    existing.write_bytes(b"keep me")
    for target in (fresh, existing):
        status, out, err = run(capsys, "urdf", table, "-o", target)
        assert (status, out) == (2, "")
        _check_one_error_line(err, str(table), line, bad.message)
    assert not fresh.exists()
    assert existing.read_bytes() == b"keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml", "existing.urdf"]
    status, out, err = run(capsys, "fk", table, "0", "0")
    assert (status, out) == (2, "")
    _check_one_error_line(err, str(table), line, bad.message)


@pytest.mark.parametrize(
    ("args", "file", "message"),
    [
        (["urdf", "puma"], None, "unknown arm 'puma'"),
        (["urdf", "{tmp}/missing.toml"], "{tmp}/missing.toml", "no such file"),
        (["fk", "puma", "0"], None, "unknown arm"),
        (["fk", "{tmp}/missing.toml", "0"], "{tmp}/missing.toml", "no such file"),
    ],
)
def test_missing_arms_are_one_line(capsys, tmp_path: Path, args, file, message) -> None:
    target = tmp_path / "out.urdf"
    args = [a.format(tmp=tmp_path) for a in args] + (
        ["-o", str(target)] if args[0] == "urdf" else []
    )
    status, out, err = run(capsys, *args)
    assert (status, out) == (2, "")
    _check_one_error_line(err, None if file is None else file.format(tmp=tmp_path), None, message)
    assert not target.exists()


@pytest.mark.parametrize(
    ("q", "message"),
    [
        ([], "3 joint values .got 0."),
        (["0", "0"], "3 joint values .got 2."),
        (["0", "0", "0", "0"], "3 joint values .got 4."),
        (["0", "abc", "0"], "joint value 2: unknown name 'abc'"),
        (["0", "0", "nan"], "joint value 3: unknown name 'nan'"),
        (["1e999", "0", "0"], "joint value 1: .* not finite"),
        (["0", "0", "__import__('os')"], "joint value 3"),
        (["0", "1/0", "0"], "joint value 2: division by zero"),
    ],
)
def test_bad_joint_values_are_one_line(capsys, q: list[str], message: str) -> None:
    status, out, err = run(capsys, "fk", "anthropomorphic", *q)
    assert (status, out) == (2, "")
    _check_one_error_line(err, None, None, message)


def test_bad_options_are_one_line(capsys, tmp_path: Path) -> None:
    not_a_folder = tmp_path / "file"
    not_a_folder.write_text("keep")
    for args in (
        ["urdf"],
        ["urdf", "--all"],
        ["urdf", "--all", "prp", "-o", str(tmp_path)],
        ["urdf", "--all", "-o", str(not_a_folder)],
        ["urdf", "prp", "-o", str(tmp_path)],
        ["fk", "prp", "0", "0", "0", "--bogus"],
        ["nonsense"],
    ):
        status, out, err = run(capsys, *args)
        assert (status, out) == (2, ""), args
        assert len(err.splitlines()) == 1 and err.startswith("robokin: error: "), (args, err)
    assert not_a_folder.read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_the_installed_entry_point_reports_without_a_traceback(tmp_path: Path) -> None:
    table = tmp_path / "broken.toml"
    table.write_text(TABLE.replace("theta = 0.0\nlimits = [-2.0", "theta = = 0.0\nlimits = [-2.0"))
    line = table.read_text().splitlines().index("theta = = 0.0") + 1
    target = tmp_path / "out.urdf"
    result = subprocess.run(
        [str(ROBOKIN), "urdf", str(table), "-o", str(target)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert (result.returncode, result.stdout) == (2, "")
    assert result.stderr.splitlines() == [
        f"robokin: error: {table}:{line}: malformed TOML: Invalid value"
    ], result.stderr
    assert not target.exists()


def test_view_takes_a_negative_first_value_in_q(capsys, tmp_path: Path) -> None:
    page = tmp_path / "v.html"
    status, _, err = run(capsys, "view", "rrrr", "--q", "-1,0,0,0", "--q", "-pi/2,0,0,0",
                         "--html", str(page))  # fmt: skip
    assert (status, err) == (0, "")
    assert page.stat().st_size > 100_000  # the viewer's JavaScript is inlined


def test_urdf_all_into_a_partly_blocked_folder_writes_none(capsys, tmp_path: Path) -> None:
    (tmp_path / "prp.urdf").mkdir()  # the second of the three files
    status, out, err = run(capsys, "urdf", "--all", "-o", tmp_path)
    assert (status, out) == (2, "")
    assert (
        err == f"robokin: error: {tmp_path / 'prp.urdf'}: is a folder; cannot write a file there\n"
    )
    assert [p.name for p in tmp_path.iterdir()] == ["prp.urdf"]


@pytest.mark.parametrize("name", ["", "  ", "a\x01b"])
def test_dh_refuses_a_name_no_table_can_hold(capsys, tmp_path: Path, name: str) -> None:
    target = tmp_path / "t.toml"
    status, out, err = run(capsys, "dh", ROOT / "urdf/prp.urdf", "--name", name, "-o", target)
    assert (status, out) == (2, "")
    assert err.startswith("robokin: error: robokin dh: --name") and err.count("\n") == 1, err
    assert not target.exists()


@pytest.mark.parametrize(
    "args",
    [["dh", ROOT / "urdf/prp.urdf"], ["convert", "prp", "--to", "standard"]],
)
def test_dh_and_convert_report_a_folder_output_in_one_line(capsys, tmp_path: Path, args) -> None:
    # both would warn (prp's axes are parallel / it is standard already) before writing
    status, out, err = run(capsys, *args, "-o", tmp_path)
    assert (status, out) == (2, "")
    assert err == f"robokin: error: {tmp_path}: is a folder; give a file name\n"


def test_view_error_after_a_limit_warning_is_still_one_line(capsys, tmp_path: Path) -> None:
    bad = tmp_path / "cal.toml"
    bad.write_text('name = "x"\nconvention = "sideways"\n')
    page = tmp_path / "v.html"
    status, _, err = run(capsys, "view", "rrrr", "--q", "9,0,0,0", "--calibrated", str(bad),
                         "--html", str(page))  # fmt: skip
    assert status == 2
    assert err.count("\n") == 1 and err.startswith(f"robokin: error: {bad}:2: "), err
    assert not page.exists()
    status, _, err = run(capsys, "view", "rrrr", "--q", "9,0,0,0", "--html", str(page))
    assert status == 0 and "outside joint1's limits" in err


def _options(command: str) -> dict[str, argparse.Action]:
    from robokin.cli import build_parser

    subparsers = next(
        a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)
    )
    parser = subparsers.choices[command]
    return {a.option_strings[-1] if a.option_strings else a.dest: a for a in parser._actions}


def test_choices_and_defaults_come_from_the_library() -> None:
    """argparse's choices are the library's own lists, so a new loss, convention, unit or
    built-in arm reaches the command line without an edit there."""
    from robokin.model.units import ANGLE_UNITS, LENGTH_UNITS
    from robokin.model.vocabulary import CONVENTIONS, LOSSES
    from robokin.viz.server import DEFAULT_PORT

    assert _options("calibrate")["--loss"].choices == LOSSES
    assert _options("dh")["--convention"].choices == CONVENTIONS
    assert _options("convert")["--to"].choices == _options("dh")["--convention"].choices
    for command in ("simulate", "calibrate", "poses", "view", "ik"):
        options = _options(command)
        assert list(options["--units"].choices) == list(LENGTH_UNITS), command
        assert list(options["--angles"].choices) == list(ANGLE_UNITS), command
        arm = options["model" if command == "ik" else "arm"]
        assert all(name in arm.help for name in BUILTIN_ARMS), command
    for command in ("urdf", "fk", "view", "convert"):
        assert all(name in _options(command)["arm"].help for name in BUILTIN_ARMS), command
    assert _options("view")["--port"].default == DEFAULT_PORT
    assert str(DEFAULT_PORT) in _options("view")["--port"].help


def test_subcommands_share_only_public_names() -> None:
    """What subcommands share lives under public names (robokin.cli.common): no module of the
    command line imports another's private name."""
    import ast

    folder = Path(__file__).resolve().parents[1] / "robokin" / "cli"
    shared = []
    for path in sorted(folder.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("robokin.cli"):
                shared += [f"{path.name}: {node.module}.{a.name}" for a in node.names
                           if a.name.startswith("_")]  # fmt: skip
    assert shared == []


def test_a_command_called_in_process_leaves_the_garbage_collector_as_it_was(
    capsys, tmp_path: Path
) -> None:
    """main(argv) pauses the cyclic collector while the command runs, and then restores it
    without freezing anything (only the console script's call, which ends the process,
    freezes)."""
    import gc

    frozen = gc.get_freeze_count()
    assert gc.isenabled()
    assert main(["urdf", "prp", "-o", str(tmp_path / "prp.urdf")]) == 0
    assert gc.isenabled() and gc.get_freeze_count() == frozen
    gc.disable()
    try:  # a caller that had it off gets it back off
        assert main(["urdf", "prp", "-o", str(tmp_path / "again.urdf")]) == 0
        assert not gc.isenabled()
    finally:
        gc.enable()


_REFAULTS = """
import os, resource, sys
if sys.argv[1] == "keep":
    from robokin.cli.common import keep_freed_memory
    keep_freed_memory()
import numpy as np
a = np.ones(8_000_000)  # 64 MB: a block of its own
del a
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
b = np.ones(8_000_000)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.parametrize("how, env", [("keep", {}), ("plain", {}),
                                      ("keep", {"MALLOC_ARENA_MAX": "2"})])  # fmt: skip
def test_a_large_data_command_reuses_the_memory_it_frees(how: str, env: dict[str, str]) -> None:
    """keep_freed_memory (what calibrate, simulate and poses do first): a large array freed
    and made again reuses its pages instead of faulting 16 000 fresh ones in, unless the
    environment tunes glibc's allocator itself."""
    env = {**os.environ, "NUMPY_MADVISE_HUGEPAGE": "0", **env}
    run = subprocess.run([sys.executable, "-c", _REFAULTS, how], capture_output=True, text=True,
                         env=env, timeout=60)  # fmt: skip
    faults = int(run.stdout)
    kept = how == "keep" and "MALLOC_ARENA_MAX" not in env
    assert faults < 2000 if kept else faults > 12_000, faults


def test_a_data_command_ends_at_once_with_its_output_whole(tmp_path: Path) -> None:
    """calibrate, simulate and poses end their process as soon as they are done (end_now):
    what they print is flushed first, whole, and the exit status is the command's."""
    run = [sys.executable, "-m", "robokin"]
    made = [
        *run,
        "simulate",
        "prp",
        "-n",
        "3000",
        "--noise",
        "1e-4",
        "--seed",
        "2",
        "-o",
        str(tmp_path / "m.csv"),
    ]
    done = subprocess.run(made, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    done = subprocess.run([*run, "calibrate", "prp", str(tmp_path / "m.csv"), "--json",
                           "--out-dir", str(tmp_path / "out")], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    written = (tmp_path / "out" / "calibration.json").read_text(encoding="utf-8")
    assert done.stdout.endswith(written) and json.loads(written)["n_samples"] == 3000
    bad = subprocess.run([*run, "calibrate", "prp", str(tmp_path / "none.csv")],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
