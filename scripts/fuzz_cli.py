#!/usr/bin/env python3
"""A seeded fuzz pass of the whole command line: every command, mutated inputs, one verdict each.

    python scripts/fuzz_cli.py [--seed S] [--cases N] [--only CLASS,…] [--processes K]
                               [--save DIR]

For each class of input (``args``: option values; ``paths``: directories, missing files,
binary, empty and huge files in place of any file argument or output; ``table``, ``csv``,
``poses``, ``targets``, ``frames``, ``urdf``, ``yaml``, ``limits``, ``matrix``: the files'
contents) it draws ``--cases`` commands from :data:`COMMANDS`, runs each through
``robokin.cli.main`` in a fresh folder (``--processes K`` also runs K of them as whole
processes) and checks the bad-input contract of the README: status 0, or 2 with exactly one
stderr line ``robokin: error: …`` naming the mutated file (with its line, for a TOML file);
no traceback, no other status, no output left behind by a failure, no nan in what a success
wrote.  It prints a summary and one reproducer per distinct finding (``--save`` writes them).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import traceback
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from fuzz_mutations import MUTATORS, mutate_argument  # this script's folder is on sys.path

ROOT = Path(__file__).resolve().parents[1]
HANG = 60.0  # [s] a case running longer is a finding


# --- the commands: argv templates.  "@NAME" is an input file, "%NAME" an output path -----
COMMANDS = {name: line.split() for name, line in {
    "urdf": "urdf @arm.toml -o %arm.urdf",
    "urdf-all": "urdf --all -o %all",
    "urdf-ur": "urdf @ur5.urdf --ur-kinematics @k.yaml -o %ur5.urdf",
    "fk": "fk @arm.toml 0.1 0.2 0.3 --frames",
    "fk-json": "fk ur5 0 -pi/2 0 0 0 0 --json",
    "fk-urdf": "fk @arm.urdf 0.1 0.2 0.3 --frames --tip tool0",
    "fk-check": "fk anthropomorphic --check @T.txt",
    "fk-symbolic": "fk @arm.toml --symbolic --latex",
    "dh": "dh @arm.urdf --convention modified --name x -o %t.toml",
    "convert": "convert @arm.toml --to modified -o %c.toml",
    "export": "export @ur5.urdf --to ur-kinematics -o %k.yaml",
    "simulate": "simulate @arm.toml -n 20 --noise 0.001 --seed 3 --set l1=2.01 --outliers 0.1"
                " --orientation --noise-rot 0.001 -o %m.csv",
    "simulate-poses": "simulate anthropomorphic --poses @poses.csv --noise 0.001 --units mm"
                      " -o %m.csv",
    "simulate-urdf": "simulate @arm.urdf -n 20 --noise 0.001 --world 1,0,0,0,0,0.1 --marker"
                     " 0,0,0.1 --perturb placement=0.001,0.001 --truth %truth.urdf -o %m.csv",
    "calibrate": "calibrate @arm.toml @m.csv --params l1,l2 --loss huber --f-scale 0.01"
                 " --out-dir %cal",
    "calibrate-validate": "calibrate anthropomorphic @m.csv --validate @v.csv --holdout 0.2"
                          " --prior length=0.01,angle=0.01 --sigma pos=0.001 --seed 2"
                          " --out-dir %cal",
    "poses": "poses @arm.toml -n 6 --candidates 100 --sigma 0.0001 -o %p.csv",
    "poses-within": "poses anthropomorphic -n 6 --candidates 100 --within @limits.toml"
                    " --limits joint3=-1,1 --marker 0,0,0.1 --keep-above -5 --json -o %p.csv",
    "poses-urdf": "poses @arm.urdf -n 6 --candidates 100 --params placement -o %p.csv",
    "ik": "ik @arm.toml --targets @targets.csv -o %j.csv",
    "ik-urdf": "ik @arm.urdf --targets @targets.csv -o %j.csv",
    "ik-frames": "ik anthropomorphic --targets @m.csv --frames @calibration.json -o %j.csv",
    "ik-ur5": "ik ur5 --targets @ur5_targets.csv --angles deg --units m -o %j.csv",
    "ik-all": "ik anthropomorphic --targets @targets.csv --all-solutions -o %j.csv",
    "view": "view @arm.toml --q 0.1,0.2,0.3 --q -pi/2,0,1 --fps 2 --html %v.html",
    "view-csv": "view anthropomorphic --csv @m.csv --frames @calibration.json --calibrated"
                " @anthropomorphic_calibrated.toml --exaggerate 2 --units m --html %v.html",
}.items()}  # fmt: skip
# The file each content class mutates, and the commands that read it.
READERS = {kind: (name, commands.split()) for kind, name, commands in (
    ("table", "arm.toml", "urdf fk fk-symbolic convert simulate calibrate poses ik view"),
    ("csv", "m.csv", "calibrate calibrate-validate ik-frames view-csv"),
    ("poses", "poses.csv", "simulate-poses"),
    ("targets", "targets.csv", "ik ik-all ik-urdf"),
    ("frames", "calibration.json", "ik-frames view-csv"),
    ("urdf", "arm.urdf", "fk-urdf dh simulate-urdf poses-urdf ik-urdf"),
    ("ur5urdf", "ur5.urdf", "export urdf-ur"),
    ("yaml", "k.yaml", "urdf-ur"),
    ("limits", "limits.toml", "poses-within"),
    ("matrix", "T.txt", "fk-check"),
    ("calibrated", "anthropomorphic_calibrated.toml", "view-csv"),
)}  # fmt: skip
EXIT_1 = {"fk-check", "ik", "ik-urdf", "ik-frames", "ik-ur5", "ik-all"}  # 1: differs / unsolved


def _run_quiet(argv: list[str]) -> None:
    from robokin.cli import main

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        status = main(argv)
    assert status == 0, argv


def base_inputs(folder: Path) -> dict[str, bytes]:
    """The correct input files every command template names, made by robokin itself."""
    from robokin.model.tables import load_table
    from robokin.urdf.examples import robots_folder
    from robokin.urdf.write import to_urdf

    arms = ROOT / "robokin" / "model" / "arms"
    files = {"arm.toml": (arms / "anthropomorphic.toml").read_bytes()}
    files["arm.urdf"] = to_urdf(load_table("anthropomorphic")).encode()
    files["ur5.urdf"] = (robots_folder() / "ur_description/urdf/ur5_robot.urdf").read_bytes()
    lines = (ROOT / "data" / "measurements.csv").read_bytes().split(b"\n")
    files["m.csv"], files["v.csv"] = b"\n".join(lines[:31]), b"\n".join(lines[:1] + lines[31:46])
    files["targets.csv"] = b"\n".join(b",".join(r.split(b",")[4:] + r.split(b",")[1:4])
                                      for r in lines[:6])  # fmt: skip
    ur5 = (ROOT / "data" / "ur5_targets.csv").read_bytes().split(b"\n")
    files["ur5_targets.csv"] = b"\n".join(ur5[:5]) + b"\n"
    files["limits.toml"] = b"# campaign\njoint1 = [-1.0, 1.0]\njoint2 = [-0.5, 0.5]\n"
    files["T.txt"] = (
        b"c1*c23, -c1*s23, s1, c1*(l3*c23 + l2*c2)\ns1*c23, -s1*s23, -c1,"
        b" s1*(l3*c23 + l2*c2)\ns23, c23, 0, l3*s23 + l2*s2 + l1\n0, 0, 0, 1\n"
    )
    for name, data in files.items():
        (folder / name).write_bytes(data)
    _run_quiet(["poses", "anthropomorphic", "-n", "8", "--candidates", "100", "-o",
                str(folder / "poses.csv")])  # fmt: skip
    _run_quiet(["calibrate", "anthropomorphic", str(folder / "m.csv"), "--out-dir",
                str(folder / "cal")])  # fmt: skip
    _run_quiet(["export", str(folder / "ur5.urdf"), "--to", "ur-kinematics", "-o",
                str(folder / "k.yaml")])  # fmt: skip
    for path in (folder / "poses.csv", folder / "k.yaml", *(folder / "cal").iterdir()):
        files[path.name] = path.read_bytes()
    return files


# --- cases ---------------------------------------------------------------------------------


@dataclass
class Case:
    kind: str
    command: str
    argv: list[str]  # with "@NAME" and "%NAME" still in it
    files: dict[str, bytes] = field(default_factory=dict)
    located: str | None = None  # the file an error must name
    specials: dict[str, str] = field(default_factory=dict)  # "@NAME" -> dir/missing/under-file


PATH_TRICKS = ("dir", "missing", "under-file", "binary", "empty", "huge-line", "nul", "same")


def draw_case(rng: random.Random, kind: str, inputs: dict[str, bytes]) -> Case:
    """One case of class ``kind``."""
    if kind in ("args", "paths"):
        command = rng.choice([c for c in sorted(COMMANDS) if kind == "args" or "-json" not in c])
    else:
        command = rng.choice(READERS[kind][1])
    argv = COMMANDS[command]
    files = {t[1:]: inputs[t[1:]] for t in argv if t.startswith("@")}
    if "calibration.json" in files:  # with the outputs it names beside it
        files |= {n: d for n, d in inputs.items() if n.startswith("anthropomorphic_calib")}
    case = Case(kind, command, list(argv), files)
    if kind == "args":
        case.argv = mutate_argument(rng, argv)
    elif kind == "paths":
        slots = [t for t in argv if t.startswith(("@", "%"))]
        slot, trick = rng.choice(slots), rng.choice(PATH_TRICKS)
        case.located = slot[1:] if slot.startswith("@") else None
        if trick in ("binary", "empty", "huge-line", "nul") and slot.startswith("@"):
            case.files[slot[1:]] = {"binary": rng.randbytes(300), "empty": b"",
                                    "nul": b"\x00" * 50,
                                    "huge-line": b"x" * 3_000_000}[trick]  # fmt: skip
        elif trick == "same" and slot.startswith("%") and files:
            case.argv[case.argv.index(slot)] = next(iter(k for k in case.argv if k[0] == "@"))
        elif trick in ("dir", "missing", "under-file"):
            case.specials[slot] = trick
    else:
        name = READERS[kind][0]
        case.files[name] = MUTATORS[kind](rng, inputs[name])
        case.located = name
    return case


def materialise(case: Case, folder: Path) -> list[str]:
    """Write the case's files into ``folder``; its argv with real paths (``case.located``
    becomes the path the mutated file is given by)."""
    (folder / "out").mkdir()
    for name, data in case.files.items():
        (folder / name).write_bytes(data)
    (folder / "plain").write_text("x")
    argv = []
    for token in case.argv:
        trick = case.specials.get(token)
        path = folder / token[1:] if token.startswith("@") else folder / "out" / token[1:]
        if trick == "dir":
            path = folder / "a_folder"
            path.mkdir(exist_ok=True)
        elif trick == "missing":
            path = folder / "missing" / token[1:]
        elif trick == "under-file":
            path = folder / "plain" / token[1:]
        if token[1:] == case.located:
            case.located = str(path)
        argv.append(str(path) if token[:1] in ("@", "%") else token)
    return argv


# --- running and judging -------------------------------------------------------------------


@dataclass
class Outcome:
    status: int
    out: str
    err: str


def _expire(signum: int, frame: object) -> None:
    raise TimeoutError(f"still running after {HANG:g} s")


def run_in_process(argv: list[str]) -> Outcome:
    """``robokin ARGV`` through ``main``; fd 2 (C++ code's stderr) counts as stderr too."""
    from robokin.cli import main

    out, err = io.StringIO(), io.StringIO()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as native:
        os.dup2(native.fileno(), 2)
        signal.signal(signal.SIGALRM, _expire)
        signal.setitimer(signal.ITIMER_REAL, HANG)
        try:
            with (contextlib.redirect_stdout(out), contextlib.redirect_stderr(err),
                  warnings.catch_warnings()):  # fmt: skip
                warnings.simplefilter("always")
                status = main(argv)
        except BaseException as exc:  # what escapes main is what a user sees as a traceback
            status = -9 if isinstance(exc, TimeoutError) else -1
            err.write("Traceback (most recent call last):\n" + traceback.format_exc())
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            os.dup2(saved, 2)
            os.close(saved)
        native.seek(0)
        native_err = native.read().decode(errors="replace")
    return Outcome(status, out.getvalue(), native_err + err.getvalue())


def run_process(argv: list[str]) -> Outcome:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    try:
        done = subprocess.run([sys.executable, "-m", "robokin", *argv], capture_output=True,
                              env=env, timeout=HANG, check=False)  # fmt: skip
    except subprocess.TimeoutExpired:
        return Outcome(-9, "", "")
    return Outcome(done.returncode, done.stdout.decode(errors="replace"),
                   done.stderr.decode(errors="replace"))  # fmt: skip


def snapshot(folder: Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): p.stat().st_size for p in sorted(folder.rglob("*"))}


def judge(case: Case, argv: list[str], result: Outcome, folder: Path,
          before: dict[str, int]) -> str:  # fmt: skip
    """``ok`` or what is wrong."""
    if result.status == -9:
        return "hang"
    if "Traceback" in result.err:
        return "traceback"
    if result.status == 1 and case.command in EXIT_1:  # told in lines "robokin: …"
        return "ok" if "robokin: error" not in result.err else "exit 1"
    if result.status not in (0, 2):
        return f"exit {result.status}"
    written = "".join(p.read_text(errors="replace")[:100_000] for p in (folder / "out").rglob("*")
                      if p.suffix in (".csv", ".toml", ".urdf", ".yaml", ".json"))  # fmt: skip
    if result.status == 0:
        text = re.sub(r"<!--.*?-->", "", result.out + written, flags=re.DOTALL)
        wrong = re.search(r"(?<![\w.])-?nan(?![\w])", text, re.IGNORECASE)
        copied = b"\n".join(case.files.values()).decode(errors="replace")
        lines = [line.strip() for line in text.splitlines() if re.search(r"(?i)\bnan\b", line)]
        given = argv[argv.index("--name") + 1] if "--name" in argv[:-1] else ""
        named = "nan" in given.lower() or all(line in copied for line in lines)  # the input's
        return "nan in output" if wrong and not named else "ok"
    lines = result.err.splitlines()
    if len(lines) != 1:
        return "multi-line error"
    if not lines[0].startswith("robokin: error: "):
        return "not robokin: error:"
    if snapshot(folder) != before:
        return "output left behind"
    about = lines[0].removeprefix("robokin: error: ")
    if case.located:
        path = case.located
        if not about.startswith((str(folder), "robokin ")):  # this file or another input
            return "error does not name the file"
        toml = case.located.endswith(".toml") and case.kind not in ("paths",)
        if toml and about.startswith(f"{path}: ") and not about.startswith("robokin "):
            return "TOML error without a line"
    return "ok"


def signature(verdict: str, case: Case, err: str, folder: Path) -> str:
    """What groups findings: the verdict, the command and the last line's gist."""
    last = (err.strip().splitlines() or [""])[-1].replace(str(folder), "")
    gist = re.sub(r"'[^']*'|\\x\w\w|0x\w+|\d+(\.\d+)?(e[+-]?\d+)?", "N", last)[:70]
    return f"{verdict} | {case.command} | {gist}"


def shell_line(argv: list[str], folder: Path, keep: Path) -> str:
    import shlex

    return "robokin " + " ".join(shlex.quote(a.replace(str(folder), str(keep))) for a in argv)


def run_case(case: Case, root: Path, process: bool) -> tuple[str, Outcome, list[str], Path]:
    folder = Path(tempfile.mkdtemp(dir=root))
    argv = materialise(case, folder)
    before = snapshot(folder)
    result = (run_process if process else run_in_process)(argv)
    return judge(case, argv, result, folder, before), result, argv, folder


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=25)
    parser.add_argument("--cases", type=int, default=200, help="cases per class")
    parser.add_argument("--only", default=",".join(["args", "paths", *READERS]))
    parser.add_argument("--processes", type=int, default=0, help="cases run as processes")
    parser.add_argument("--save", type=Path, help="keep one reproducer per finding here")
    args = parser.parse_args(argv)
    rng = random.Random(args.seed)
    root = Path(tempfile.mkdtemp(prefix="robokin-fuzz-"))
    base = root / "base"
    base.mkdir()
    inputs = base_inputs(base)
    counts: Counter[tuple[str, str]] = Counter()
    findings: dict[str, tuple[str, str]] = {}
    kinds = args.only.split(",")
    plan = [(k, n) for k in kinds for n in range(args.cases)]
    processes = set(rng.sample(range(len(plan)), min(args.processes, len(plan))))
    for number, (kind, _) in enumerate(plan):
        case = draw_case(rng, kind, inputs)
        verdict, result, real_argv, folder = run_case(case, root, number in processes)
        counts[kind, verdict] += 1
        if verdict != "ok":
            key = signature(verdict, case, result.err, folder)
            if key not in findings:
                keep = folder
                if args.save:
                    keep = args.save / f"{len(findings):03d}"
                    shutil.copytree(folder, keep, dirs_exist_ok=True)
                findings[key] = (shell_line(real_argv, folder, keep), result.err.strip()[-600:])
        shutil.rmtree(folder, ignore_errors=True)
    print_summary(counts, findings, kinds, len(processes))
    shutil.rmtree(root, ignore_errors=True)
    return 1 if findings else 0


def print_summary(counts: Counter[tuple[str, str]], findings: dict[str, tuple[str, str]],
                  kinds: list[str], processes: int) -> None:  # fmt: skip
    print(f"{sum(counts.values())} cases ({processes} as whole processes)")
    for kind in kinds:
        row = {v: n for (k, v), n in counts.items() if k == kind}
        print(f"  {kind:10} " + ", ".join(f"{v}: {n}" for v, n in sorted(row.items())))
    print(f"{len(findings)} distinct findings")
    for key, (command, err) in findings.items():
        print(f"\n* {key}\n  {command}\n  " + err.replace("\n", "\n  "))


if __name__ == "__main__":
    sys.exit(main())
