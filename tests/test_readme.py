"""The README as a transcript: every ``console`` block's ``$`` commands run in order, in a
temporary folder holding what they need (``data/``, ``urdf/``, ``robokin/model/arms/``), and what
they print must be the README's lines; every ``python`` block runs as pasted (and where a
``console`` block without ``$`` follows it, prints that).

Comparison: text exactly; numbers at the printed precision (one unit of the last printed
digit for rounding, a relative 1e-6 for full-precision floats of 12 digits or more, and any
two numbers below 1e-9 in magnitude, round-off such as an ik error, as equal); a line
``...`` or ``…`` stands for any number of lines.  A ``$ cat FILE`` of a file that none of
the commands before made (the README's own examples, such as ``my_T3_wrong.txt``) writes the
lines shown into it first.  A command's exit status must be 0, or 2 when
its output is a ``robokin: error:`` line, or what a ``# exit status N`` comment says, or be
shown by the ``echo $?`` that follows it.
"""

from __future__ import annotations

import difflib
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BIN = Path(sys.executable).parent
NUMBER = re.compile(r"(?<![\w.])[-+]?(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?(?![\w.])")
ELISION = ("...", "…")
ROUND_OFF = 1e-9  # below this, as the ik tolerance, a number is round-off

pytestmark = pytest.mark.slow  # the real-arm sections calibrate a UR5 several times


@dataclass
class Step:
    command: str | None  # None: a python block
    expected: list[str] = field(default_factory=list)
    line: int = 0  # in the README
    code: str = ""  # a python block's text


def readme_steps(text: str) -> list[Step]:
    """The README's commands and python blocks, in order, each with the lines it prints."""
    steps: list[Step] = []
    for match in re.finditer(r"^```(\w*)\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL):
        lang, body = match.group(1), match.group(2)
        first = text.count("\n", 0, match.start()) + 2
        if lang == "python":
            steps.append(Step(None, line=first, code=body))
        elif lang == "console":
            lines = body.splitlines()
            if not any(line.startswith("$ ") for line in lines):  # a python block's output
                assert steps and steps[-1].command is None, f"README.md:{first}: no command"
                steps[-1].expected = lines
                continue
            k = 0
            while k < len(lines):
                assert lines[k].startswith("$ "), f"README.md:{first + k}: output before a $"
                command, start = lines[k][2:], first + k
                while command.endswith("\\"):
                    k += 1
                    command += "\n" + lines[k]  # bash reads the backslash-newline
                k += 1
                expected = []
                while k < len(lines) and not lines[k].startswith("$ "):
                    expected.append(lines[k])
                    k += 1
                steps.append(Step(command, expected, start))
    return steps


def _unit(token: str) -> float:
    """One unit of the last printed digit of a number token."""
    mantissa, _, exponent = token.lower().partition("e")
    decimals = len(mantissa.split(".")[1]) if "." in mantissa else 0
    return 10.0 ** (-decimals + (int(exponent) if exponent else 0))


def _significant(token: str) -> int:
    return len(re.sub(r"[^\d]", "", token.lower().partition("e")[0]).lstrip("0"))


def same_line(expected: str, actual: str) -> bool:
    """``actual`` prints what ``expected`` does, numbers at the printed precision."""
    if expected == actual:
        return True
    want, got = NUMBER.split(expected), NUMBER.split(actual)
    if want != got:  # the text around the numbers differs
        return False
    for e, a in zip(NUMBER.findall(expected), NUMBER.findall(actual), strict=True):
        if e == a:
            continue
        if not re.search(r"[.e]", e.lower()):  # an integer: exactly
            return False
        x, y = float(e), float(a)
        if abs(x) < ROUND_OFF and abs(y) < ROUND_OFF:
            continue  # both round-off (an ik error of 1e-14 m, say): the digits are noise
        if _significant(e) >= 12:
            if abs(x - y) > 1e-6 * max(abs(x), 1e-300):
                return False
        elif abs(x - y) > 1.01 * _unit(e):
            return False
    return True


def same_lines(expected: list[str], actual: list[str]) -> bool:
    """Line by line, an elision line matching any run of lines (also none)."""
    if not expected:
        return not actual
    head = expected[0]
    if head.strip() in ELISION:
        return any(same_lines(expected[1:], actual[k:]) for k in range(len(actual) + 1))
    return bool(actual) and same_line(head, actual[0]) and same_lines(expected[1:], actual[1:])


def _environment() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"  # robokin and python of .venv
    env["PYTHONUNBUFFERED"] = "1"  # stdout and stderr interleave as on a terminal
    env["PYTHONSAFEPATH"] = "1"  # the copied robokin/model/arms is not the robokin package
    env["MPLBACKEND"] = "Agg"
    env.pop("ROBOKIN_BACKEND", None)
    return env


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    """What the README's commands read, copied: they write urdf/, out/ and more."""
    work = tmp_path_factory.mktemp("readme")
    for folder in ("data", "urdf", "robokin/model/arms"):
        shutil.copytree(ROOT / folder, work / folder)
    return work


def _report(step: Step, output: str) -> str:
    what = step.command if step.command is not None else "the python block"
    diff = difflib.unified_diff(step.expected, output.splitlines(), "README.md", "printed",
                                lineterm="", n=1)  # fmt: skip
    return f"README.md:{step.line}: {what}\n" + "\n".join(diff)


def test_every_readme_example_runs_and_prints_what_the_readme_shows(workdir: Path) -> None:
    steps = readme_steps(README.read_text(encoding="utf-8"))
    commands = [s for s in steps if s.command is not None]
    assert len(commands) > 30 and sum(s.command is None for s in steps) >= 3
    env, status, problems = _environment(), 0, []
    for k, step in enumerate(steps):
        if step.command is None:
            done = subprocess.run(
                [sys.executable, "-"], input=step.code, cwd=workdir, env=env, text=True,
                capture_output=True, timeout=300,
            )  # fmt: skip
            if done.returncode != 0:
                problems.append(_report(step, done.stdout + done.stderr))
            elif step.expected and not same_lines(step.expected, done.stdout.splitlines()):
                problems.append(_report(step, done.stdout))
            continue
        shown = re.fullmatch(r"cat (\S+)", step.command)
        if shown and not (workdir / shown.group(1)).exists():  # the README shows the file
            (workdir / shown.group(1)).write_text("\n".join(step.expected) + "\n")
        done = subprocess.run(
            ["bash", "-c", f"(exit {status}); {step.command}"], cwd=workdir, env=env,
            text=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=300,
        )  # fmt: skip
        status = done.returncode
        output = done.stdout.splitlines()
        if not same_lines(step.expected, output):
            problems.append(_report(step, done.stdout))
        said = re.search(r"#\s*exit status (\d+)", step.command)
        following = steps[k + 1].command if k + 1 < len(steps) else None
        if said:
            wanted = int(said.group(1))
        elif any(line.startswith("robokin: error:") for line in step.expected):
            wanted = 2
        elif following is not None and following.strip() == "echo $?":
            continue  # the next step shows the status
        elif step.command.startswith("diff ") and step.expected:
            wanted = 1  # diff's status for files that differ
        else:
            wanted = 0
        if status != wanted:
            problems.append(f"exit status {status}, not {wanted}\n" + _report(step, done.stdout))
    assert not problems, "\n\n".join(problems)


# -- the comparison itself ---------------------------------------------------------------------
def test_numbers_compare_at_the_printed_precision() -> None:
    assert same_line("RMS 46.7 mm → 46.2 mm", "RMS 46.7 mm → 46.3 mm")  # one unit: rounding
    assert not same_line("RMS 46.7 mm → 46.2 mm", "RMS 46.7 mm → 46.4 mm")
    assert not same_line("rank 25/25", "rank 24/25")
    assert not same_line("fitted 25 parameters", "fitted 25 parameter")
    assert same_line("0,-298.33259965659045,1.5", "0,-298.3325996565907,1.5")
    assert not same_line("0,-298.33259965659045", "0,-298.3335996565907")
    assert same_line("to 1.4e-3 m", "to 1.5e-3 m") and not same_line("1.4e-3", "1.4e-2")
    assert same_line("error 1.8e-14 m", "error 2.6e-15 m")  # both round-off
    assert not same_line("error 1.8e-14 m", "error 2.6e-8 m")
    assert same_line("joint2.a = -0.424813 m", "joint2.a = -0.424812 m")
    assert not same_line("joint2.a = -0.424813 m", "joint3.a = -0.424813 m")


def test_an_elision_stands_for_any_lines() -> None:
    assert same_lines(["a", "...", "d"], ["a", "b", "c", "d"])
    assert same_lines(["a", "  …", "d"], ["a", "d"])
    assert not same_lines(["a", "...", "d"], ["a", "b", "c"])
    assert not same_lines(["a", "b"], ["a", "b", "c"])


def test_the_transcript_is_read_as_written() -> None:
    text = (
        "```console\n$ robokin fk x \\\n    --json\nout 1\n$ echo $?\n0\n```\n"
        "```python\nprint(1)\n```\n```console\n1\n```\n"
    )
    steps = readme_steps(text)
    assert [(s.command, s.expected, s.line) for s in steps[:2]] == [
        ("robokin fk x \\\n    --json", ["out 1"], 2),
        ("echo $?", ["0"], 5),
    ]
    assert steps[2].command is None and steps[2].code == "print(1)\n"
    assert steps[2].expected == ["1"]
