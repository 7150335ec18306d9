"""The README and every page of the manual (``docs/*.md``) as transcripts: a page's
``console`` blocks' ``$`` commands run in order, in a temporary folder of the page's own holding
what they need (``data/``, ``urdf/``, ``robokin/model/arms/``), and what they print must be the
page's lines; every ``python`` block runs as pasted (and where a ``console`` block without ``$``
follows it, prints that).  Every page starts from a fresh folder, so none relies on another's
files.  And every relative link of the README and of the pages names a file that exists.

Comparison: text exactly; numbers at the printed precision (one unit of the last printed
digit for rounding, a relative 1e-6 for full-precision floats of 12 digits or more, and any
two numbers below 1e-9 in magnitude, round-off such as an ik error, as equal); a line
``...`` or ``…`` stands for any number of lines.  A ``$ cat FILE`` of a file that none of
the commands before made (a page's own examples, such as ``my_T3_wrong.txt``) writes the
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
import yaml

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
BIN = Path(sys.executable).parent
NUMBER = re.compile(r"(?<![\w.])[-+]?(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?(?![\w.])")
ELISION = ("...", "…")
ROUND_OFF = 1e-9  # below this, as the ik tolerance, a number is round-off
GENERATED = ("benchmarks.md", "benchmarks_ik.md")  # scripts/bench*.py write them: measurements


@dataclass
class Step:
    command: str | None  # None: a python block
    expected: list[str] = field(default_factory=list)
    line: int = 0  # in the page
    code: str = ""  # a python block's text


def readme_steps(text: str, page: str = "README.md") -> list[Step]:
    """A page's commands and python blocks, in order, each with the lines it prints."""
    steps: list[Step] = []
    for match in re.finditer(r"^```(\w*)\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL):
        lang, body = match.group(1), match.group(2)
        first = text.count("\n", 0, match.start()) + 2
        if lang == "python":
            steps.append(Step(None, line=first, code=body))
        elif lang == "console":
            lines = body.splitlines()
            if not any(line.startswith("$ ") for line in lines):  # a python block's output
                assert steps and steps[-1].command is None, f"{page}:{first}: no command"
                steps[-1].expected = lines
                continue
            k = 0
            while k < len(lines):
                assert lines[k].startswith("$ "), f"{page}:{first + k}: output before a $"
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


def _nav_pages(nav: list[object]) -> list[str]:
    """The pages of mkdocs.yml's ``nav``, in its order."""
    pages: list[str] = []
    for entry in nav:
        for value in entry.values() if isinstance(entry, dict) else [entry]:
            pages.extend(_nav_pages(value) if isinstance(value, list) else [str(value)])
    return pages


NAV = _nav_pages(yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))["nav"])
PAGES = ["README.md", *(f"docs/{page}" for page in NAV if page not in GENERATED)]


def _steps(page: str) -> list[Step]:
    return readme_steps((ROOT / page).read_text(encoding="utf-8"), page)


RUNNABLE = [page for page in PAGES if _steps(page)]  # pages with a console or python block


def _report(page: str, step: Step, output: str) -> str:
    what = step.command if step.command is not None else "the python block"
    diff = difflib.unified_diff(step.expected, output.splitlines(), page, "printed",
                                lineterm="", n=1)  # fmt: skip
    return f"{page}:{step.line}: {what}\n" + "\n".join(diff)


def test_the_transcripts_cover_the_readme_and_the_manual() -> None:
    assert sorted(NAV) == sorted(p.name for p in DOCS.glob("*.md")), "docs/ is the nav, once"
    assert NAV[0] == "index.md"
    steps = [step for page in RUNNABLE for step in _steps(page)]
    assert sum(s.command is not None for s in steps) > 30
    assert sum(s.command is None for s in steps) >= 3
    assert {"README.md", "docs/commands.md", "docs/calibration.md", "docs/ik.md"} <= set(RUNNABLE)
    tour = {  # the README's tour: an example of every command
        s.command.split()[1]
        for s in _steps("README.md")
        if (s.command or "").startswith("robokin ")
    }
    commands = ("urdf", "fk", "dh", "convert", "export", "simulate", "calibrate", "poses", "ik")
    assert set(commands) | {"view"} <= tour


@pytest.mark.slow  # the real-arm pages calibrate a UR5 several times
@pytest.mark.parametrize("page", RUNNABLE)
def test_every_example_runs_and_prints_what_the_page_shows(page: str, tmp_path: Path) -> None:
    workdir = tmp_path  # what the page's commands read, copied: they write urdf/, out/ and more
    for folder in ("data", "urdf", "robokin/model/arms"):
        shutil.copytree(ROOT / folder, workdir / folder)
    steps = _steps(page)
    env, status, problems = _environment(), 0, []
    for k, step in enumerate(steps):
        if step.command is None:
            done = subprocess.run(
                [sys.executable, "-"], input=step.code, cwd=workdir, env=env, text=True,
                capture_output=True, timeout=300,
            )  # fmt: skip
            if done.returncode != 0:
                problems.append(_report(page, step, done.stdout + done.stderr))
            elif step.expected and not same_lines(step.expected, done.stdout.splitlines()):
                problems.append(_report(page, step, done.stdout))
            continue
        shown = re.fullmatch(r"cat (\S+)", step.command)
        if shown and not (workdir / shown.group(1)).exists():  # the page shows the file
            (workdir / shown.group(1)).write_text("\n".join(step.expected) + "\n")
        done = subprocess.run(
            ["bash", "-c", f"(exit {status}); {step.command}"], cwd=workdir, env=env,
            text=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=300,
        )  # fmt: skip
        status = done.returncode
        output = done.stdout.splitlines()
        if not same_lines(step.expected, output):
            problems.append(_report(page, step, done.stdout))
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
            problems.append(
                f"exit status {status}, not {wanted}\n" + _report(page, step, done.stdout)
            )
    assert not problems, "\n\n".join(problems)


# -- links ------------------------------------------------------------------------------------
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def links(text: str) -> list[str]:
    """The targets of a page's Markdown links and images, outside code blocks and spans."""
    text = re.sub(r"^```.*?^```", "", text, flags=re.MULTILINE | re.DOTALL)
    text = re.sub(r"(`+)(?:(?!\1).)+?\1", "", text, flags=re.DOTALL)
    return LINK.findall(text)


def github_anchor(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces as ``-``."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


@pytest.mark.parametrize("page", ["README.md", *(f"docs/{p}" for p in NAV)])
def test_every_relative_link_names_a_file_that_exists(page: str) -> None:
    path = ROOT / page
    text = path.read_text(encoding="utf-8")
    headings = {github_anchor(h) for h in re.findall(r"^#+ (.*)$", text, flags=re.MULTILINE)}
    broken = []
    for target in links(text):
        if re.match(r"[a-z]+:", target):  # https:, mailto:
            continue
        file, _, anchor = target.partition("#")
        if not file:  # a heading of this page (the manual's own are mkdocs --strict's)
            if page == "README.md" and anchor not in headings:
                broken.append(target)
        elif not (path.parent / file).exists():
            broken.append(target)
    assert not broken, f"{page}: links to nothing: {broken}"
    if page == "README.md":
        assert "docs/index.md" in links(text) and "docs/api.md" in links(text)


def test_links_are_read_as_markdown_reads_them() -> None:
    text = '[a](x.md) `[b](y.md)` ![c](d/e.png)\n```\n[f](g.md)\n```\n[h](i.md#j "t")\n'
    assert links(text) == ["x.md", "d/e.png", "i.md#j"]
    assert github_anchor("The `data/measurements.csv` file, 2") == "the-datameasurementscsv-file-2"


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
