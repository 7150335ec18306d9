"""A command line that helps: suggestions for mistyped names, no abbreviations, ``-o -``,
``-q``, the progress line, an example per command, one set of metavars, and the hints of
ik, --sigma, lower-case columns and tables in degrees.  All through ``robokin.cli.main``."""

from __future__ import annotations

import argparse
import csv
import io
import logging
import shlex
import time
from pathlib import Path

import pytest

from robokin.cli import build_parser, common, main

ROOT = Path(__file__).resolve().parents[1]
UR10 = Path(__file__).parent / "fixtures/ur10_description.urdf"


def run(capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, str, str]:
    status = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return status, out, err


def one_error(err: str) -> str:
    assert err.count("\n") == 1, err
    assert err.startswith("robokin: error: ") and err.count("robokin:") == 1, err
    return err.removeprefix("robokin: error: ").rstrip("\n")


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


# --- suggestions, abbreviations --------------------------------------------------------------


def test_a_mistyped_command_gets_the_nearest_one(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, err = run(capsys, "calibrat")
    assert (status, out) == (2, "")
    assert one_error(err) == "unknown command 'calibrat' (did you mean calibrate?)"
    assert one_error(run(capsys, "xyzzy", "ur5")[2]) == "unknown command 'xyzzy'"


def test_a_mistyped_option_names_the_command_and_the_nearest_option(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # before the missing MODEL and FILE.csv are reported, and not as "unrecognized arguments"
    for argv in (["calibrate", "--parms", "dh"], ["calibrate", "ur5", "x.csv", "--parms=dh"]):
        status, _, err = run(capsys, *argv)
        assert status == 2
        assert (
            one_error(err) == "robokin calibrate: unknown option --parms (did you mean --params?)"
        )
    assert (
        one_error(run(capsys, "--versio")[2]) == "unknown option --versio (did you mean --version?)"
    )
    assert one_error(run(capsys, "fk", "prp", "0", "0", "0", "-x")[2]) == (
        "robokin fk: unknown option '-x'"
    )


def test_abbreviated_options_are_refused_everywhere(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert all(sub.allow_abbrev is False for sub in _subparsers().values())
    assert build_parser().allow_abbrev is False
    out = tmp_path / "out"
    status, _, err = run(capsys, "calibrate", "prp", ROOT / "data/measurements.csv",
                         "--unit", "mm", "--out-dir", out)  # fmt: skip
    assert status == 2 and not out.exists()
    assert one_error(err) == "robokin calibrate: unknown option --unit (did you mean --units?)"
    status, _, err = run(capsys, "fk", "prp", "0", "0", "0", "--fram")
    assert one_error(err) == "robokin fk: unknown option --fram (did you mean --frames?)"


# --- -o - --------------------------------------------------------------------------------------


def _same_both_ways(
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    argv: list[str],
    flag: str = "-o",
    exact: bool = True,
) -> tuple[str, str]:
    """Run ``argv`` with ``flag FILE`` and with ``flag -``: standard output holds the file's
    text (``exact``; else text of its length: a page's ids differ run to run), and no file
    named ``-`` appears; returns (stdout, stderr) of the second run."""
    path = tmp_path / "written"
    status, _, _ = run(capsys, *argv, flag, path)
    assert status == 0
    status, out, err = run(capsys, *argv, flag, "-")
    assert status == 0, err
    assert out == path.read_text() if exact else len(out) == len(path.read_text())
    assert not (Path.cwd() / "-").exists()
    return out, err


@pytest.mark.parametrize(
    "argv",
    [
        ["urdf", "prp"],
        ["convert", "prp", "--to", "modified"],
        ["dh", str(UR10), "--tip", "tool0"],
        ["simulate", "prp", "-n", "5", "--noise", "0.001"],
        ["poses", "prp", "-n", "4", "--candidates", "50"],
        ["export", str(UR10), "--to", "ur-kinematics"],
        ["urdf", str(UR10), "--ur-kinematics", "k.yaml"],  # k.yaml: robokin export's
    ],
    ids=["urdf", "convert", "dh", "simulate", "poses", "export", "urdf-ur-kinematics"],
)
def test_dash_o_dash_writes_to_standard_output(
    argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    monkeypatch.chdir(tmp_path)
    if "--ur-kinematics" in argv:  # the file robokin export writes, as the robot would have it
        run(capsys, "export", UR10, "--to", "ur-kinematics", "-o", tmp_path / "k.yaml")
    _, err = _same_both_ways(capsys, tmp_path, argv)
    if argv[0] in ("simulate", "poses"):  # the report moves to stderr, the data keeps stdout
        assert "standard output" in err


def test_dash_o_dash_for_ik_and_view(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    targets = tmp_path / "t.csv"
    targets.write_text("x,y,z\n0.5,0.2,0.4\n0.3,-0.4,0.6\n")
    out, err = _same_both_ways(capsys, tmp_path, ["ik", "anthropomorphic", "--targets", targets])
    assert next(csv.reader(io.StringIO(out)))[0] == "index" and "2 converged" in err
    argv = ["view", "prp", "--q", "0,0,0"]
    page, _ = _same_both_ways(capsys, tmp_path, argv, flag="--html", exact=False)
    assert page.lstrip().lower().startswith("<!doctype html")


def test_dash_o_dash_is_refused_where_a_folder_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    status, _, err = run(capsys, "urdf", "--all", "-o", "-")
    assert status == 2 and "needs -o DIR" in one_error(err)
    assert not (tmp_path / "-").exists()


# --- -q, progress ------------------------------------------------------------------------------


def test_quiet_hides_notes_and_keeps_warnings(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "m.csv"
    with_extra = [line + (",temp" if k == 0 else ",20") for k, line in
                  enumerate((ROOT / "data/measurements.csv").read_text().splitlines())]  # fmt: skip
    data.write_text("\n".join(with_extra) + "\n")
    argv = ["calibrate", "anthropomorphic", data, "--out-dir", tmp_path / "out"]
    status, _, err = run(capsys, *argv)
    assert status == 0 and "robokin: info: " in err and "ignoring column temp" in err
    for quiet in ([*argv, "-q"], ["--quiet", *argv]):  # after the command, or before it
        status, _, err = run(capsys, *quiet)
        assert status == 0 and "robokin: info:" not in err
    table = _table(tmp_path, alpha="90")
    status, _, err = run(capsys, "fk", table, "0", "0", "0", "-q")
    assert status == 0 and "robokin: warning: " in err  # a warning is no note


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_the_progress_line_shows_on_a_terminal_only(monkeypatch: pytest.MonkeyPatch) -> None:
    level = common.log.level
    common.log.setLevel(logging.INFO)  # as main sets it without -q
    try:
        _progress_lines(monkeypatch)
    finally:
        common.log.setLevel(level)


def _progress_lines(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(common, "PROGRESS_AFTER", 0.05)
    monkeypatch.setattr(common, "PROGRESS_EVERY", 0.05)
    terminal = _Terminal()
    monkeypatch.setattr("sys.stderr", terminal)
    with common.progress("poses: choosing 3 of 9 candidate poses"):
        time.sleep(0.3)
    text = terminal.getvalue()
    assert "\rrobokin: poses: choosing 3 of 9 candidate poses… 0 s" in text.replace("\x1b[K", "")
    assert text.endswith("\r\x1b[K")  # erased at the end
    quick = _Terminal()
    monkeypatch.setattr("sys.stderr", quick)
    with common.progress("quick"):
        pass
    assert quick.getvalue() == ""  # shorter than PROGRESS_AFTER: nothing
    pipe = io.StringIO()
    monkeypatch.setattr("sys.stderr", pipe)
    with common.progress("not a terminal"):
        time.sleep(0.2)
    assert pipe.getvalue() == ""
    quiet = _Terminal()  # -q
    monkeypatch.setattr("sys.stderr", quiet)
    common.log.setLevel(logging.WARNING)
    with common.progress("quiet"):
        time.sleep(0.2)
    assert quiet.getvalue() == ""


# --- help --------------------------------------------------------------------------------------


@pytest.mark.parametrize("command", sorted(_subparsers()))
def test_every_command_shows_an_example_that_parses(command: str) -> None:
    sub = _subparsers()[command]
    help_text = sub.format_help()
    assert "\nexample" in help_text
    examples = [line.strip() for line in help_text.split("\nexample", 1)[1].splitlines()[1:]]
    assert examples and all(e.startswith(f"robokin {command} ") for e in examples)
    for example in examples:
        words = [f" {w}" if common.negative_expression().match(w) else w  # as main() does
                 for w in shlex.split(example)[1:]]  # fmt: skip
        args = build_parser(command).parse_args(words)
        assert args.command == command


def test_the_metavars_are_one_vocabulary() -> None:
    wanted = {"--base": "LINK", "--tip": "LINK", "--validate": "FILE.csv", "--out-dir": "DIR"}
    seen = set()
    for command, sub in _subparsers().items():
        for action in sub._actions:
            for option in action.option_strings:
                if option in wanted:
                    seen.add(option)
                    assert action.metavar == wanted[option], (command, option)
            if action.nargs != 0 and action.option_strings and action.choices is None:
                dest_upper = action.dest.upper()
                if action.metavar is None and dest_upper in ("BASE", "TIP", "VALIDATE", "OUT_DIR"):
                    raise AssertionError((command, action.dest))
    assert seen == set(wanted)
    assert "--out-dir DIR" in _subparsers()["calibrate"].format_help()


# --- hints -------------------------------------------------------------------------------------


def test_ik_with_targets_in_millimetres_read_as_metres_gets_the_units_hint(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    targets = tmp_path / "t.csv"
    targets.write_text("x,y,z\n500,200,400\n")
    status, _, err = run(capsys, "ik", "anthropomorphic", "--targets", targets,
                         "-o", tmp_path / "j.csv")  # fmt: skip
    assert status == 1
    assert "from the target" in err and "are the targets in millimetres? (--units mm)" in err
    status, _, err = run(capsys, "ik", "anthropomorphic", "--targets", targets, "--units", "mm",
                         "-o", tmp_path / "j.csv")  # fmt: skip
    assert status == 0 and "millimetres" not in err


@pytest.mark.parametrize("typed", ["-1", "0", "-pi/1000"])
def test_sigma_is_refused_as_typed(
    typed: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status, _, err = run(capsys, "calibrate", "anthropomorphic", ROOT / "data/measurements.csv",
                         "--sigma", f"pos={typed}", "--units", "mm",
                         "--out-dir", tmp_path / "out")  # fmt: skip
    assert status == 2
    assert one_error(err) == f"--sigma pos must be positive, got {typed}"


@pytest.mark.parametrize("header", ["index,q1,q2,q3,X,Y,Z", "index,Q1,q2,q3,x,y,z"])
def test_an_upper_case_header_gets_the_lower_case_hint(
    header: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "m.csv"
    lines = (ROOT / "data/measurements.csv").read_text().splitlines()
    data.write_text("\n".join([header, *lines[1:]]) + "\n")
    status, _, err = run(capsys, "calibrate", "anthropomorphic", data,
                         "--out-dir", tmp_path / "out")  # fmt: skip
    wrong = next(name for name in header.split(",") if name != name.lower())
    assert status == 2
    assert one_error(err).endswith(f"; column names are lower case ({wrong} is not "
                                   f"{wrong.lower()})")  # fmt: skip
    assert one_error(err).startswith(f"{data}:1: missing column '{wrong.lower()}'")


def _table(folder: Path, alpha: str = '"pi / 2"', theta: str = "0.0") -> Path:
    path = folder / "t.toml"
    path.write_text(
        'name = "t"\nconvention = "standard"\n\n'
        '[[joints]]\ntype = "revolute"\na = 0.3\n'
        f"alpha = {alpha}\nd = 0.1\ntheta = {theta}\nlimits = [-3, 3]\n\n"
        '[[joints]]\ntype = "revolute"\na = 0.2\nalpha = 0.0\nd = 0.0\ntheta = 0.0\n'
        "limits = [-3, 3]\n\n"
        '[[joints]]\ntype = "prismatic"\na = 0.0\nalpha = 0.0\nd = 0.1\ntheta = 0.0\n'
        "limits = [0, 0.5]\n"
    )
    return path


@pytest.mark.parametrize(
    ("alpha", "theta", "warned"),
    [
        ("90", "0.0", "joint 1 alpha = 90: table angles are in radians; is it in degrees?"
                      " (90° is pi / 2)"),
        ('"pi / 2"', "-135", "joint 1 theta = -135: table angles are in radians; is it in"
                             " degrees? (-135° is -3 * pi / 4)"),
        ('"pi / 2"', "0.0", None),
        ("7.0", "0.0", None),  # above 2π but no multiple of 15
        ("15", "0.0", "(15° is pi / 12)"),
    ],
)  # fmt: skip
def test_a_table_in_degrees_gets_a_warning(
    alpha: str, theta: str, warned: str | None, tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    table = _table(tmp_path, alpha, theta)
    status, _, err = run(capsys, "fk", table, "0", "0", "0")
    assert status == 0
    if warned is None:
        assert err == ""
    else:
        line = 7 if "alpha" in warned or "15°" in warned else 9
        assert err.startswith(f"robokin: warning: {table}:{line}: ") and warned in err
        assert err.count("\n") == 1


def test_quiet_silences_the_symbolic_progress(capsys: pytest.CaptureFixture[str]) -> None:
    from robokin.cli.symbolic import _Progress

    for quiet, shown in ((False, True), (True, False)):
        progress = _Progress(5, quiet=quiet)
        progress.QUIET = 0.0  # report from the first joint on
        progress.steps = [1.0]
        progress(2, 5)
        assert ("T_2^0 of 5 done" in capsys.readouterr().err) is shown


def test_dash_is_no_file_name_where_a_second_file_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    status, out, err = run(capsys, "simulate", "prp", "-n", "5", "--noise", "0",
                           "--truth", "-", "-o", "m.csv")  # fmt: skip
    assert (status, out) == (2, "") and "'-' (standard output)" in one_error(err)
    assert list(tmp_path.iterdir()) == []
