"""The public API is typed for its users: mypy sees every ``robokin.NAME`` with its real
signature (``robokin/__init__.py`` imports them under ``TYPE_CHECKING``), not the ``Any`` of a
lazy module ``__getattr__``, and a misspelt name or a wrong call is an error."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SNIPPET = """\
import robokin

reveal_type(robokin.fk)
reveal_type(robokin.calibrate)
reveal_type(robokin.__version__)
reveal_type(robokin.Table)
reveal_type(robokin.load)
reveal_type(robokin.ik)
robokin.fk("ur5", [0.0] * 6, 3)
robokin.fk_bach
"""


@pytest.fixture(scope="module")
def mypy_says(tmp_path_factory: pytest.TempPathFactory) -> dict[int, str]:
    """What mypy reports on each line of the snippet, checked against this tree's robokin."""
    folder = tmp_path_factory.mktemp("typing")
    (folder / "snippet.py").write_text(SNIPPET)
    env = {**os.environ, "MYPYPATH": str(ROOT)}
    done = subprocess.run(
        [sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"),
         "--cache-dir", str(folder / "cache"), "--no-error-summary", "snippet.py"],
        cwd=folder, env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    said: dict[int, str] = {}
    for line in done.stdout.splitlines():
        match = re.match(r"snippet\.py:(\d+): (.*)", line)
        if match:
            said[int(match.group(1))] = said.get(int(match.group(1)), "") + match.group(2)
    assert done.returncode == 1, done.stdout + done.stderr  # the two errors below, no crash
    return said


def _revealed(said: dict[int, str], line: int) -> str:
    match = re.fullmatch(r'note: Revealed type is "(.*)"', said[line])
    assert match, said[line]
    return match.group(1)


@pytest.mark.slow  # mypy analyses robokin from cold: about 10 s
def test_mypy_sees_the_real_signatures(mypy_says: dict[int, str]) -> None:
    fk = _revealed(mypy_says, 3)
    assert fk.startswith(
        "def (model: robokin.model.dh.Table | robokin.urdf.arm.UrdfArm"
        " | robokin.model.chain.Chain | str | pathlib.Path, q: "
    )
    assert fk.endswith("-> numpy.ndarray[tuple[Any, ...], numpy.dtype[numpy.float64]]")
    calibrate = _revealed(mypy_says, 4)
    assert "measurements: robokin.io.measurements.Measurements" in calibrate
    assert "loss: str =" in calibrate and "seed: int =" in calibrate
    assert calibrate.endswith("-> robokin.calibration.result.CalibrationResult")
    assert _revealed(mypy_says, 5) == "str"
    assert _revealed(mypy_says, 6).endswith("-> robokin.model.dh.Table")
    assert "def (model: " in _revealed(mypy_says, 7)
    assert _revealed(mypy_says, 8).endswith("-> robokin.inverse.solve.IKResult")
    assert all(_revealed(mypy_says, line) != "Any" for line in range(3, 9))


@pytest.mark.slow
def test_a_wrong_call_and_a_misspelt_name_are_errors(mypy_says: dict[int, str]) -> None:
    assert mypy_says[9] == 'error: Too many arguments for "fk"  [call-arg]'
    assert mypy_says[10] == 'error: Module has no attribute "fk_bach"  [attr-defined]'
