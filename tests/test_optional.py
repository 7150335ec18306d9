"""A core install runs every command but ``view`` (docs/index.md, "Installing"): in a child process
whose import system refuses every optional package, the core commands work and the others
say in one line which extra to install."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parents[1] / "data"
OPTIONAL = ("meshcat", "umsgpack", "sympy", "numba", "polars",
            "example_robot_data")  # fmt: skip

CHILD = r"""
import contextlib, io, json, sys
from importlib import metadata

class Refuse:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

real_distribution = metadata.distribution

def distribution(name):
    if name.replace("-", "_") in BLOCKED:
        raise metadata.PackageNotFoundError(name)
    return real_distribution(name)

BLOCKED = set(json.loads(sys.argv[1]))
sys.meta_path.insert(0, Refuse())
metadata.distribution = distribution
from robokin.cli import main

runs = []
for argv in json.loads(sys.argv[2]):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(argv)
    runs.append([status, out.getvalue(), err.getvalue()])
runs.append(sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED))
print(json.dumps(runs))
"""


def _run_without(blocked: tuple[str, ...], commands: list[list[str]]) -> list:
    done = subprocess.run(
        [sys.executable, "-c", CHILD, json.dumps(blocked), json.dumps(commands)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@pytest.mark.slow
def test_the_core_commands_run_without_any_optional_package(tmp_path: Path) -> None:
    m = tmp_path / "m.csv"
    commands = [
        ["urdf", "ur5", "-o", str(tmp_path / "ur5.urdf")],
        ["fk", "ur5", "0.1", "0.2", "0.3", "0.4", "0.5", "0.6"],
        ["simulate", "anthropomorphic", "-n", "40", "--noise", "0.001", "-o", str(m)],
        ["calibrate", "anthropomorphic", str(m), "--out-dir", str(tmp_path / "out")],
        [
            "poses",
            "ur5",
            "-n",
            "30",
            "--candidates",
            "300",
            "--params",
            "dh",
            "-o",
            str(tmp_path / "p.csv"),
        ],
        ["ik", "ur5", "--targets", str(DATA / "ur5_targets.csv"), "-o", str(tmp_path / "j.csv")],
        ["convert", "prp", "--to", "modified"],
    ]
    *runs, imported = _run_without(OPTIONAL, commands)
    for argv, (status, _, err) in zip(commands, runs, strict=True):
        assert status in (0, 1), (argv, err)  # ik: 1 when a target is out of reach
        assert "Traceback" not in err
    assert (tmp_path / "out" / "calibration.json").exists()
    assert (tmp_path / "j.csv").exists() and (tmp_path / "p.csv").exists()
    assert imported == []  # none of them was reached for


@pytest.mark.parametrize(
    ("argv", "extra"),
    [
        (["view", "ur5", "--html", "{tmp}/v.html"], "viz"),
        (["fk", "prp", "--symbolic"], "symbolic"),
        (["fk", "prp", "--check", "{tmp}/t.txt"], "symbolic"),
        (["dh", "--example", "ur5"], "examples"),
    ],
)
def test_a_command_that_needs_an_extra_names_it_in_one_line(tmp_path: Path, argv, extra) -> None:
    argv = [a.format(tmp=tmp_path) for a in argv]
    (status, out, err), _ = _run_without(OPTIONAL, [argv])
    assert status == 2, err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("robokin: error: ") and lines[0].endswith(
        f"pip install 'robokin[{extra}]'"
    ), err
    assert out == "" and sorted(p.name for p in tmp_path.iterdir()) == []
