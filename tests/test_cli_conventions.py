"""What a command-line user expects of any tool, through the real entry point
(``robokin.cli.main``, and ``python -m robokin``): usage without a command, ``--version``,
options given twice, flags that need one another, output folders, and help on every option."""

from __future__ import annotations

import argparse
import importlib.metadata
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from robokin.cli import build_parser, main
from robokin.model.tables import load_table

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = ("urdf", "fk", "dh", "convert", "simulate", "calibrate", "poses", "view", "ik", "export")


def run(capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, str, str]:
    status = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return status, out, err


def one_error(err: str) -> str:
    """The single stderr line of a refused command."""
    assert err.count("\n") == 1, err
    assert err.startswith("robokin: error: ")
    return err


def test_no_command_prints_the_usage_and_every_command_with_status_2(capsys) -> None:
    status, out, err = run(capsys)
    assert (status, out) == (2, "")  # as argparse does for a missing argument
    assert err.startswith("usage: robokin ")
    listed = re.findall(r"^ {4}(\w+)", err, flags=re.MULTILINE)
    assert listed == list(COMMANDS)
    assert re.search(r"^ {4}calibrate +fit the arm", err, flags=re.MULTILINE)  # one line each
    assert err.rstrip("\n").splitlines()[-1] == "robokin: error: give a COMMAND"


def test_version_comes_from_the_package_metadata(capsys) -> None:
    status, out, err = run(capsys, "--version")
    assert (status, err) == (0, "")
    assert out == f"robokin {importlib.metadata.version('robokin')}\n"


def test_help_exits_0_and_lists_the_options(capsys) -> None:
    status, out, err = run(capsys, "calibrate", "--help")
    assert (status, err) == (0, "")
    assert "--out-dir" in out and "--loss" in out


def test_python_dash_m_robokin_is_the_same_command_line(capsys) -> None:
    argv = ["fk", "prp", "0.5", "pi/4", "0.25"]
    status = main(argv)
    expected = capsys.readouterr().out
    done = subprocess.run(
        [sys.executable, "-m", "robokin", *argv], capture_output=True, text=True, cwd=ROOT
    )
    assert (done.returncode, done.stdout, done.stderr) == (status, expected, "")
    bad = subprocess.run(
        [sys.executable, "-m", "robokin", "fk", "prp", "0"], capture_output=True, text=True
    )
    assert bad.returncode == 2
    assert bad.stderr.startswith("robokin: error: ") and bad.stderr.count("\n") == 1


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["calibrate", "anthropomorphic", "CSV", "--loss", "huber", "--loss", "linear",
          "--out-dir", "DIR"], "--loss"),
        (["simulate", "prp", "-n", "3", "-n", "4", "--noise", "0", "-o", "OUT"], "-n"),
        (["simulate", "prp", "-n", "3", "--noise", "0", "--noise", "1", "-o", "OUT"], "--noise"),
        (["fk", "prp", "0", "0", "0", "--json", "--json"], "--json"),
        (["view", "prp", "--port", "7001", "--port", "7002", "--html", "OUT"], "--port"),
        (["urdf", "prp", "-o", "OUT", "--output", "OUT"], "--output"),
    ],
)  # fmt: skip
def test_a_single_valued_option_given_twice_is_refused(
    capsys, tmp_path: Path, argv: list[str], flag: str
) -> None:
    files = {
        "CSV": ROOT / "data" / "measurements.csv",
        "OUT": tmp_path / "out",
        "DIR": tmp_path / "cal",
    }
    status, out, err = run(capsys, *(files.get(a, a) for a in argv))
    assert (status, out) == (2, "")
    assert f"{flag} given twice" in one_error(err)
    assert sorted(tmp_path.iterdir()) == []  # nothing written, no folder made


def test_list_options_accumulate(capsys, tmp_path: Path) -> None:
    truth, out = tmp_path / "truth.toml", tmp_path / "m.csv"
    status, _, err = run(
        capsys, "simulate", "anthropomorphic", "-n", "3", "--noise", "0", "--set", "l1=3",
        "--set", "l2=2.5,l3=1.5", "--truth", truth, "-o", out,
    )  # fmt: skip
    assert (status, err) == (0, "")
    assert dict(load_table(truth).parameters) == {"l1": 3.0, "l2": 2.5, "l3": 1.5}


def test_latex_needs_symbolic(capsys) -> None:
    for argv in (["fk", "prp", "0", "0", "0", "--latex"], ["fk", "prp", "--latex"]):
        status, out, err = run(capsys, *argv)
        assert (status, out) == (2, "")
        assert "--latex needs --symbolic" in one_error(err)
    status, out, err = run(capsys, "fk", "prp", "--symbolic", "--latex")
    assert (status, err) == (0, "")
    assert "\\begin{bmatrix}" in out


@pytest.mark.parametrize("flag", ["--frames", "--latex"])
def test_check_refuses_what_it_would_ignore(capsys, tmp_path: Path, flag: str) -> None:
    mine = tmp_path / "mine.txt"
    mine.write_text("c1*c23, -c1*s23, s1, 0\ns1*c23, -s1*s23, -c1, 0\ns23, c23, 0, 0\n")
    status, out, err = run(capsys, "fk", "anthropomorphic", "--check", mine, flag)
    assert (status, out) == (2, "")
    line = one_error(err)
    assert "--check compares T_N^0 only" in line and f"does not combine with {flag}" in line
    status, out, err = run(capsys, "fk", "anthropomorphic", "--check", mine)
    assert status == 1 and "DIFFERS" in out  # without the flag the check runs


def _writers(missing: Path, data: Path) -> list[list[str]]:
    """Every command line that writes a file given by an option, into ``missing``."""
    target = str(missing / "out.file")
    measurements = str(ROOT / "data" / "measurements.csv")
    targets = data / "t.csv"
    targets.write_text("x,y,z\n2.5,1.0,3.0\n")
    return [
        ["urdf", "prp", "-o", target],
        ["dh", str(ROOT / "urdf" / "prp.urdf"), "-o", target],
        ["convert", "prp", "--to", "modified", "-o", target],
        ["simulate", "prp", "-n", "3", "--noise", "0", "-o", target],
        ["simulate", "prp", "-n", "3", "--noise", "0", "--truth", target, "-o",
         str(data / "m.csv")],
        ["poses", "prp", "-n", "8", "--candidates", "50", "-o", target],
        ["ik", "anthropomorphic", "--targets", str(targets), "-o", target],
        ["view", "prp", "--html", target],
        ["calibrate", "anthropomorphic", measurements, "--out-dir", str(missing / "deeper")],
        ["urdf", "--all", "-o", str(missing / "deeper")],
    ]  # fmt: skip


def test_an_output_into_a_missing_folder_is_refused_and_nothing_is_made(
    capsys, tmp_path: Path
) -> None:
    data = tmp_path / "data"
    data.mkdir()
    missing = tmp_path / "no_such_folder"
    for argv in _writers(missing, data):
        status, out, err = run(capsys, *argv)
        assert (status, out) == (2, ""), argv
        line = one_error(err)
        assert "does not exist" in line or "exists" in line, line
        assert str(missing) in line
        assert not missing.exists(), argv
        assert sorted(p.name for p in data.iterdir()) == ["t.csv"], argv


def test_out_dir_creates_one_missing_final_folder(capsys, tmp_path: Path) -> None:
    folder = tmp_path / "fresh"  # like out/ on a fresh clone
    measurements = ROOT / "data" / "measurements.csv"
    status, out, err = run(
        capsys, "calibrate", "anthropomorphic", measurements, "--params", "l1", "--out-dir", folder
    )
    assert (status, err) == (0, "")
    assert (folder / "calibration.json").is_file()
    (tmp_path / "file").write_text("x")
    status, out, err = run(
        capsys, "calibrate", "anthropomorphic", measurements, "--out-dir", tmp_path / "file"
    )
    assert (status, out) == (2, "")
    assert "is a file, not a folder" in one_error(err)


def _subcommand_options() -> list[tuple[str, argparse.Action]]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert tuple(sub.choices) == COMMANDS
    return [
        (name, action)
        for name, command in sub.choices.items()
        for action in command._actions
        if not isinstance(action, argparse._HelpAction)
    ]


@pytest.mark.parametrize(
    ("command", "action"),
    _subcommand_options(),
    ids=lambda x: x if isinstance(x, str) else "/".join(x.option_strings) or x.dest,
)
def test_every_option_has_help_and_states_its_default(command: str, action) -> None:
    assert action.help and len(action.help) > 10, f"robokin {command} {action.dest}: no help"
    if action.default not in (None, False, [], argparse.SUPPRESS):
        shown = f"{action.default:g}" if isinstance(action.default, float) else action.default
        assert re.search(rf"default:? {re.escape(str(shown))}\b", action.help), (
            f"robokin {command} {'/'.join(action.option_strings)}: the help does not say"
            f" its default {action.default!r}: {action.help!r}"
        )
    if action.required and action.option_strings and action.default is None:
        assert "default" not in action.help  # a required option has none


def test_help_of_every_command_prints(capsys) -> None:
    for command in COMMANDS:
        status, out, err = run(capsys, command, "--help")
        assert (status, err) == (0, ""), command
        assert out.startswith(f"usage: robokin {command}")


BASED = """\
name = "based"
convention = "standard"

[[joints]]
type = "revolute"
a = 1.0
alpha = 0.0
d = 0.0
theta = 0.0
limits = [-3.0, 3.0]

[base]
xyz = [0.0, 0.0, 0.5]
rpy = [0.0, 0.0, 0.3]

[tool]
xyz = [0.1, 0.0, 0.0]
rpy = [0.0, 0.0, 0.0]
"""


def test_fk_frames_labels_say_the_base_is_included(capsys, tmp_path: Path) -> None:
    import numpy as np

    from robokin.kinematics.reference import frame_placements

    path = tmp_path / "based.toml"
    path.write_text(BASED)
    status, out, err = run(capsys, "fk", path, "0.2", "--frames")
    assert (status, err) == (0, "")
    lines = out.splitlines()
    labels = [line for line in lines[1:] if not line.startswith("  [")]
    assert labels == [
        "base (frame0: DH frame 0 in base_link)",
        "base · T_1^0 (frame1)",
        "base · T_1^0 · tool = tool0",
    ]

    def matrix(label: str) -> np.ndarray:  # the four rows printed under the label
        j = lines.index(label)
        return np.array(
            [[float(v) for v in row.strip(" []").split()] for row in lines[j + 1 : j + 5]]
        )

    expected = frame_placements(load_table(path), [0.2])
    for label, name in zip(labels, ("frame0", "frame1", "tool0"), strict=True):
        np.testing.assert_allclose(matrix(label), expected[name], atol=1e-8)
    assert not np.allclose(expected["frame0"], np.eye(4))  # the base is not an identity


def test_convert_to_the_convention_a_table_is_in_says_so(capsys, tmp_path: Path) -> None:
    out = tmp_path / "same.toml"
    status, stdout, err = run(capsys, "convert", "anthropomorphic", "--to", "standard", "-o", out)
    assert status == 0
    assert stdout == f"{out}: anthropomorphic in standard DH (already; unchanged)\n"
    assert "already standard DH: written unchanged" in err
    text = out.read_text()
    assert text.splitlines()[0] == (
        "# anthropomorphic: already in standard DH; written unchanged by robokin convert"
    )
    assert load_table(out).joints == load_table("anthropomorphic").joints


def test_each_command_is_built_from_the_module_the_map_names() -> None:
    # A command line that names its command builds only that module's parser, so the map in
    # robokin.cli must say exactly which commands each module adds.
    import robokin.cli as cli

    for module, commands in cli._SUBCOMMANDS.items():
        parser = argparse.ArgumentParser()
        sub = parser.add_subparsers()
        importlib.import_module(module).add_parser(sub)
        assert tuple(sub.choices) == commands, module
    everything = build_parser()._subparsers._group_actions[0].choices
    assert sorted(everything) == sorted(c for cs in cli._SUBCOMMANDS.values() for c in cs)
    for command in everything:
        alone = build_parser(command)._subparsers._group_actions[0].choices
        assert command in alone and len(alone) <= 2


@pytest.mark.parametrize("setting, huge", [(None, False), ("1", True)])
def test_commands_ask_for_plain_pages_unless_told_otherwise(
    tmp_path, setting: str | None, huge: bool
) -> None:
    # Huge pages made a large calibration's page faults slow and erratic (docs/speed.md, "Speed"):
    # a command turns numpy's request for them off, but a user's own setting wins.
    code = (
        "import sys\nfrom robokin.cli import main\n"
        f"assert main(['urdf', 'rrrr', '-o', {str(tmp_path / 'a.urdf')!r}]) == 0\n"
        "import numpy\nprint(numpy._core.multiarray._get_madvise_hugepage())\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    if setting is not None:
        env["NUMPY_MADVISE_HUGEPAGE"] = setting
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    ).stdout
    assert out.splitlines()[-1] == str(huge)
