"""The core install runs every command on tables and URDFs; the viewer, symbolic kinematics
and the example robots say in one line which extra installs what they need."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest

from robokin.errors import MissingExtraError
from robokin.extras import EXTRAS, require

ROOT = Path(__file__).resolve().parents[1]
OPTIONAL = sorted(EXTRAS)  # meshcat, sympy, example_robot_data, numba, polars

# Runs commands in a process where the optional packages cannot be imported (as after a
# plain `pip install robokin`): each argv's status and standard error.
_SCRIPT = """
import contextlib, io, json, sys
for name in json.loads(sys.argv[1]):
    sys.modules[name] = None  # import fails, importlib.util.find_spec finds nothing
from robokin.cli import main
seen = []
for argv in json.loads(sys.argv[2]):
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        status = main(argv)
    seen.append([status, err.getvalue()])
print(json.dumps(seen))
"""


def _without_extras(commands: list[list[str]]) -> list[tuple[int, str]]:
    done = subprocess.run(
        [sys.executable, "-c", _SCRIPT, json.dumps(OPTIONAL), json.dumps(commands)],
        capture_output=True, text=True, timeout=600, check=True,
    )  # fmt: skip
    return [(status, err) for status, err in json.loads(done.stdout.splitlines()[-1])]


@pytest.mark.slow
def test_every_command_runs_on_the_core_install(tmp_path: Path) -> None:
    m, out = str(tmp_path / "m.csv"), str(tmp_path / "out")
    commands = [
        ["urdf", "anthropomorphic", "-o", str(tmp_path / "a.urdf")],
        ["fk", "ur5", "0.1", "0.2", "0.3", "0.4", "0.5", "0.6"],
        ["dh", str(ROOT / "urdf/ur5.urdf"), "-o", str(tmp_path / "ur5.toml")],
        ["convert", "anthropomorphic", "--to", "modified", "-o", str(tmp_path / "c.toml")],
        ["simulate", "anthropomorphic", "-n", "200", "--noise", "0.001", "-o", m],
        ["calibrate", "anthropomorphic", m, "--out-dir", out],
        ["calibrate", str(ROOT / "urdf/anthropomorphic.urdf"), m, "--params",
         "offsets,world,marker", "--out-dir", out + "_urdf"],
        ["poses", "anthropomorphic", "-n", "10", "-o", str(tmp_path / "p.csv")],
        ["ik", "ur5", "--targets", str(ROOT / "data/ur5_targets.csv"), "--angles", "deg",
         "-o", str(tmp_path / "j.csv")],
    ]  # fmt: skip
    seen = _without_extras(commands)
    # ik: 1, as the README shows for this file (its fourth target is out of reach)
    assert [status for status, _ in seen] == [0] * (len(commands) - 1) + [1], seen
    assert "index 4 not converged" in seen[-1][1]
    assert (tmp_path / "out" / "calibration.html").is_file()


def test_the_optional_parts_name_their_extra(tmp_path: Path) -> None:
    seen = _without_extras([
        ["view", "anthropomorphic", "--html", str(tmp_path / "v.html")],
        ["fk", "anthropomorphic", "--symbolic"],
    ])  # fmt: skip
    assert seen == [
        (2, "robokin: error: the viewer (robokin view) needs meshcat, which is not installed:"
            " pip install 'robokin[viz]'\n"),
        (2, "robokin: error: symbolic forward kinematics (robokin fk --symbolic, --check) needs"
            " sympy, which is not installed: pip install 'robokin[symbolic]'\n"),
    ]  # fmt: skip
    assert not (tmp_path / "v.html").exists()


def test_the_example_robots_name_their_extra(monkeypatch, capsys) -> None:
    from robokin.cli import main

    def missing(name: str) -> metadata.Distribution:
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(metadata, "distribution", missing)
    assert main(["dh", "--example", "ur5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("robokin: error:")
    assert "pip install 'robokin[examples]'" in err


def test_require_passes_what_is_there_and_names_what_is_not() -> None:
    require("numba", "compiled kinematics")  # installed here: nothing happens
    EXTRAS["robokin_no_such_module"] = ("no-such-package", "fast")
    try:
        with pytest.raises(MissingExtraError) as info:
            require("robokin_no_such_module", "the thing")
    finally:
        del EXTRAS["robokin_no_such_module"]
    assert str(info.value) == (
        "the thing needs no-such-package, which is not installed: pip install 'robokin[fast]'"
    )


def test_the_core_dependencies_leave_the_extras_out() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core = {d.split(">")[0].split("=")[0].strip() for d in project["dependencies"]}
    extras = project["optional-dependencies"]
    for module, (distribution, extra) in EXTRAS.items():
        assert distribution not in core, distribution
        assert any(d.startswith(distribution) for d in extras[extra]), (module, extra)
    named = {extra for _, extra in EXTRAS.values()}
    assert extras["all"] == [f"robokin[{','.join(sorted(named, key=list(extras).index))}]"]
    assert "robokin[all]" in extras["test"]  # ./scripts/test installs every part
    assert "matplotlib" not in " ".join(project["dependencies"])
    # ./scripts/demo installs every extra too
    assert "ensure_venv all" in (ROOT / "scripts/demo").read_text()
