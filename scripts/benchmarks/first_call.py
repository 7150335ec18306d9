"""Start-up costs as fresh processes: ``import robokin`` and a first ``fk_batch``
(first-call), ``robokin fk`` with its import profile (fk-command), and numba's compile
and cache-load cost (numba-load)."""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from benchmarks.common import (
    Children,
    Files,
    Race,
    Report,
    child_env,
    fmt_ratio,
    fmt_time,
    load_average,
    race,
    robokin_argv,
    table_md,
)

NUMBA_PROBE = r"""
import json, time
start = time.perf_counter()
import numpy as np
import robokin
from robokin.kinematics import batch
t_import = time.perf_counter()
available = batch.numba_available()
t_numba = time.perf_counter()
import numba_floor  # a one-line cached kernel: its first call is numba's own start-up
numba_floor.one(1.0)
t_floor = time.perf_counter()
table = robokin.load_table("rrrr")
Q = np.random.default_rng(0).uniform(-3, 3, size=(10000, 4))
C = np.zeros((4, 4, 3)); C[0, 2, 0] = C[1, 0, 1] = C[2, 0, 2] = 1.0
marks = {}
for name, run in (
    ("fk_batch", lambda: batch.fk_batch(table, Q, backend="numba")),
    ("fk_batch frames", lambda: batch.fk_batch(table, Q, frames=True, backend="numba")),
    ("positions_and_jacobian", lambda: batch.positions_and_jacobian(table, Q, backend="numba")),
    ("positions_and_jacobian contract", lambda: batch.positions_and_jacobian(
        table, Q, contract=C, backend="numba")),
):
    t0 = time.perf_counter(); run(); t1 = time.perf_counter(); run(); t2 = time.perf_counter()
    marks[name] = [t1 - t0, t2 - t1]
print(json.dumps({"available": available, "import robokin": t_import - start,
                  "import numba": t_numba - t_import, "floor": t_floor - t_numba,
                  "kernels": marks}))
"""


NUMBA_FLOOR = """
from numba import njit


@njit(cache=True, nogil=True)
def one(x):
    return x + 1.0
"""


def floor_module(folder: str) -> dict[str, str]:
    """Writes ``numba_floor.py`` (:data:`NUMBA_FLOOR`) into ``folder``; the environment of a
    child that imports it."""
    Path(folder, "numba_floor.py").write_text(NUMBA_FLOOR)
    path = os.pathsep.join(p for p in (folder, os.environ.get("PYTHONPATH", "")) if p)
    return child_env(PYTHONPATH=path)


def startup(quick: bool) -> dict[str, Any]:
    """numba's compile and cache-load cost, in two fresh processes: its own start-up (the
    first call of a one-line kernel), then each of robokin's kernels."""
    result: dict[str, Any] = {}
    cache = tempfile.mkdtemp(prefix="robokin-numba-cache-")
    try:
        env = {**floor_module(cache), "NUMBA_CACHE_DIR": cache}
        probes = []
        for _ in range(2):  # the first compiles into the empty cache, the second loads it
            done = subprocess.run(
                [sys.executable, "-c", NUMBA_PROBE],
                check=True,
                capture_output=True,
                text=True,
                env=env,
                timeout=300,
            )
            probes.append(json.loads(done.stdout))
        result["numba"] = probes
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    return result


FIRST_CALL = r"""
import json, sys, time
start = time.perf_counter()
import numpy as np
import robokin
imported = time.perf_counter()
table = robokin.load_table("anthropomorphic")
Q = np.random.default_rng(0).uniform(-np.pi, np.pi, size=(100000, 3))
how = sys.argv[1]
if how == "numba floor":
    begin = time.perf_counter()
    import numba_floor  # a one-line cached kernel: numba's import and start-up alone
    numba_floor.one(1.0)
elif how == "pinocchio loop":
    from robokin.kinematics.reference import fk_loop  # imports Pinocchio: not timed
    begin = time.perf_counter()
    fk_loop(table, Q)
else:
    begin = time.perf_counter()
    robokin.fk_batch(table, Q, backend=None if how == "fk_batch" else "numba")
end = time.perf_counter()
print(json.dumps({"import": imported - start, "call": end - begin}))
"""


def first_call(quick: bool) -> dict[str, Any]:
    """Fresh processes: ``import robokin`` and the first ``fk_batch`` of 10⁵ configurations
    (default backend, and numba forced), against one Pinocchio loop over the same batch and
    numba's own start-up (the first call of a one-line cached kernel)."""
    children = Children()
    names = ("fk_batch", "fk_batch numba", "fk_batch numba, no build", "numba floor",
             "pinocchio loop")  # fmt: skip
    marks: dict[str, list[dict[str, float]]] = {name: [] for name in names}
    folder = tempfile.mkdtemp(prefix="robokin-numba-floor-")
    env = floor_module(folder)  # the warm-up run below compiles the kernel into its cache

    def contender(name: str) -> Callable[[], None]:
        own = {**env, "ROBOKIN_AOT": "0"} if name.endswith("no build") else env
        run = children.contender(name, [sys.executable, "-c", FIRST_CALL, name], own)

        def wrapped() -> None:
            run()
            marks[name].append(json.loads(children.stdout[name]))

        return wrapped

    try:
        r = race({name: contender(name) for name in names}, 3 if quick else 7, budget=20.0)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    for name in names:
        marks[name] = marks[name][1:]  # the warm-up run
    return {"race": r, "marks": marks}


def fk_command(quick: bool) -> Race:
    """``robokin fk`` as a whole process, next to bare Python and ``import robokin``."""
    children = Children()
    contenders = {
        "robokin fk": children.contender(
            "robokin fk", [*robokin_argv(), "fk", "anthropomorphic", "0.3", "0.5", "-0.4"]
        ),
        "python -c 'import robokin'": children.contender(
            "import robokin", [sys.executable, "-c", "import robokin"]
        ),
        "python -c pass": children.contender("pass", [sys.executable, "-c", "pass"]),
    }
    return race(contenders, 3 if quick else 9, budget=10.0)


def import_profile(argv: list[str], top: int = 12) -> list[str]:
    """The largest imports of a command (``python -X importtime``), as a markdown table:
    packages imported by robokin's own modules or at the top level, by cumulative time."""
    done = subprocess.run(
        [sys.executable, "-X", "importtime", *argv],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        env=child_env(),
    )
    rows = []
    for line in done.stderr.splitlines():
        parts = line.split("|")
        if len(parts) == 3 and parts[1].strip().isdigit():
            name = parts[2].rstrip()
            depth = (len(name) - len(name.lstrip())) // 2
            if depth <= 1:
                rows.append((int(parts[1]), int(parts[0].split(":")[1]), depth, name.strip()))
    total = sum(us for us, _, depth, _ in rows if depth == 0)
    rows.sort(reverse=True)
    lines = ["| module | cumulative | self |", "|---|---|---|"]
    lines += [
        f"| `{'· ' * depth}{name}` | {us / 1e3:.0f} ms | {own / 1e3:.0f} ms |"
        for us, own, depth, name in rows[:top]
    ]
    return [*lines, f"| (all imports) | {total / 1e3:.0f} ms | |"]


HEAVY = ("pinocchio", "scipy", "numba", "polars", "PIL", "matplotlib", "meshcat", "sympy")


def heavy_imports(files: Files) -> list[str]:
    """A markdown table: for commands that need little, all their imports' time and which of
    :data:`HEAVY` they import (``python -X importtime``)."""
    out = files.folder / "imports"
    out.mkdir(exist_ok=True)
    commands = {
        "fk": ["fk", "anthropomorphic", "0", "0", "0"],
        "urdf": ["urdf", "anthropomorphic", "-o", str(out / "a.urdf")],
        "convert": ["convert", "anthropomorphic", "--to", "modified", "-o", str(out / "c.toml")],
        "simulate": ["simulate", "anthropomorphic", "-n", "50", "--noise", "0.001",
                     "-o", str(out / "m.csv")],
        "poses": ["poses", "anthropomorphic", "-n", "20", "-o", str(out / "p.csv")],
        "calibrate (500 samples)": ["calibrate", "anthropomorphic", str(files.csv(500)),
                                    "--out-dir", str(out / "cal")],
    }  # fmt: skip
    rows = []
    for name, argv in commands.items():
        done = subprocess.run([sys.executable, "-X", "importtime", "-m", "robokin.cli", *argv],
                              capture_output=True, text=True, timeout=300, check=False,
                              env=child_env())  # fmt: skip
        total, found = 0, set()
        for line in done.stderr.splitlines():
            parts = line.split("|")
            if len(parts) == 3 and parts[1].strip().isdigit():
                module = parts[2].rstrip()
                if len(module) - len(module.lstrip()) == 1:  # a top-level import
                    total += int(parts[1])
                found.add(module.strip().split(".")[0])
        rows.append([f"`robokin {name}`", f"{total / 1e3:.0f} ms",
                     ", ".join(m for m in HEAVY if m in found) or "none"])  # fmt: skip
    return table_md(["command", "all imports", "heavy packages imported"], rows)


def section_first_call(rep: Report) -> None:
    result = first_call(rep.quick)
    marks = result["marks"]

    def med(name: str, key: str) -> float:
        return statistics.median(m[key] for m in marks[name])

    per_round = [
        (a["import"] + a["call"]) / p["call"]
        for a, p in zip(marks["fk_batch"], marks["pinocchio loop"], strict=False)
    ]
    value = statistics.median(per_round)
    own = statistics.median(
        a["call"] / f["call"]
        for a, f in zip(marks["fk_batch numba, no build"], marks["numba floor"], strict=False)
    )
    built = statistics.median(
        a["call"] / f["call"]
        for a, f in zip(marks["fk_batch numba"], marks["fk_batch numba, no build"], strict=False)
    )
    r = result["race"]
    rows = [
        [name, fmt_time(med(name, "import")), fmt_time(med(name, "call")), fmt_time(r.median(name))]
        for name in marks
    ]
    rep.md += [
        "## A fresh process's first batch",
        "",
        "Fresh processes, each `import robokin` and then one call on 10⁵ random configurations"
        " of the anthropomorphic arm: `fk_batch` with the default backend, `fk_batch` with"
        ' `backend="numba"` (the kernels compiled ahead of time, `robokin.kinematics.aot`:'
        " the extension module loaded by that first call), the same with `ROBOKIN_AOT=0`"
        " (*no build*: numba imported and its cached machine code loaded by the first call),"
        " and `robokin.kinematics.reference.fk_loop` (one Pinocchio"
        " `framesForwardKinematics` per"
        " configuration, its model built from the URDF inside the call; `import pinocchio` not"
        " timed); *numba floor* is `import numba` and the first call of a one-line cached"
        " kernel, what any numba code pays once per process."
        f"  Medians of {len(marks['fk_batch'])} interleaved runs.",
        "",
        *table_md(["call", "import robokin", "first call", "whole process"], rows),
        "",
        f"Without the build, the forced numba call took {fmt_ratio(own)} numba's floor"
        " (median of per-round ratios): the rest of it is loading robokin's kernel and running"
        f" it; with the build it took {fmt_ratio(built)} the time of that call.",
        "",
        "With the build the default backend runs the compiled kernels from the first call;"
        " without it, numpy until the process has done a load's worth of numpy work"
        " (`robokin/kinematics/backend.py`), so that one-off work never pays numba's start-up.",
        "",
    ]
    rep.goal(
        "fresh process: `import robokin` + first `fk_batch` of 10⁵ ≤ 1.5× one Pinocchio"
        " loop over the batch",
        f"{fmt_ratio(value)} the loop",
        value <= 1.5,
        "in-process clocks of fresh processes, median of per-round ratios",
    )


def section_fk_command(rep: Report) -> None:
    r = fk_command(rep.quick)
    fk_time = r.median("robokin fk")
    fk_imports = import_profile(["-m", "robokin.cli", "fk", "anthropomorphic", "0", "0", "0"])
    rep.md += [
        "## `robokin fk` and imports",
        "",
        f"Whole processes, medians of {len(r.times['robokin fk'])} interleaved runs.",
        "",
        *table_md(
            ["command", "wall time"],
            [[f"`{k}`" if k == "robokin fk" else k, fmt_time(r.median(k))] for k in r.times],
        ),
        "",
        "`python -X importtime` of `robokin fk anthropomorphic 0 0 0` (top-level imports and"
        " their direct imports, by cumulative time; `·` marks a direct import):",
        "",
        *fk_imports,
        "",
        "and of `robokin calibrate anthropomorphic` on 500 samples:",
        "",
        *import_profile(
            [
                "-m",
                "robokin.cli",
                "calibrate",
                "anthropomorphic",
                str(rep.files.csv(500)),
                "--out-dir",
                str(rep.files.folder / "imp"),
            ]
        ),
        "",
        "Which heavy packages each command imports (`python -X importtime`; a command pays"
        " only for what it needs):",
        "",
        *heavy_imports(rep.files),
        "",
    ]
    why = (
        f"bare `python -c pass` took {fmt_time(r.median('python -c pass'))} of it, and"
        f" imports {fk_imports[-1].split('|')[2].strip()} (table above: Pinocchio and numpy"
        " first; `robokin.urdf.write` pulls `xml.sax.saxutils`, which imports `urllib.request` and"
        f" `http.client`).  Load average {load_average()}."
    )
    rep.goal(
        "`robokin fk` ≤ 0.3 s", fmt_time(fk_time), fk_time <= 0.3, "whole process, median", why
    )


def section_numba_load(rep: Report) -> None:
    probes = startup(rep.quick)["numba"]
    rows = [
        ["`import numba` (on first use of the numba backend)", fmt_time(probes[1]["import numba"])],
        [
            "numba's start-up: first call of a one-line kernel, empty cache / warm cache",
            f"{fmt_time(probes[0]['floor'])} / {fmt_time(probes[1]['floor'])}",
        ],
    ]
    for name in probes[0]["kernels"]:
        compile_first = probes[0]["kernels"][name][0]
        cached_first = probes[1]["kernels"][name][0]
        steady = probes[1]["kernels"][name][1]
        rows.append(
            [
                f"first `{name}` (N = 10⁴): empty cache (compiles) / warm cache (loads) / next",
                f"{fmt_time(compile_first)} / {fmt_time(cached_first)} / {fmt_time(steady)}",
            ]
        )
    rep.md += [
        "## numba: compiling and loading",
        "",
        "Two fresh processes with a fresh `NUMBA_CACHE_DIR`: the first compiles every kernel"
        " into it, the second loads them (`cache=True`).",
        "",
        *table_md(["what", "wall time"], rows),
        "",
        "The first kernel a process calls pays numba's own start-up (its type system and code"
        " generator), whatever the kernel: here a one-line kernel pays it, and robokin's"
        " kernels then load in a few milliseconds each.  Much of that start-up is numba"
        " importing `scipy.linalg` to see whether BLAS is there"
        " (`numba.np.linalg.ensure_blas`, cProfile of a first call); a least-squares"
        " calibration imports no scipy of its own, so a fit that loads numba pays it.",
        "",
    ]
