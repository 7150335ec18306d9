"""What every benchmark shares: interleaved races and their medians, fresh child processes
(wall time and peak memory), the measurement files of a run, formatting, the machine's
facts, and the :class:`Report` the sections write into."""

from __future__ import annotations

import argparse
import cProfile
import gc
import importlib.util
import io
import json
import os
import platform
import pstats
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

import robokin
from robokin.kinematics import batch

ROOT = Path(__file__).resolve().parents[2]


_spec = importlib.util.spec_from_file_location(
    "reference_study", ROOT / "scripts" / "reference_study.py"
)


REFERENCE = importlib.util.module_from_spec(_spec)  # the reference study's script, as a module


_spec.loader.exec_module(REFERENCE)


ARMS = ("anthropomorphic", "rrrr", "prp", "puma560")


STUDY_TRUTH = {"l1": 1.9956, "l2": 1.9949, "l3": 2.0034}  # SPEC §6, README's data set


STUDY_NOISE = 0.0267  # [m] per axis, as data/measurements.csv was simulated


VERSIONS = (
    "numpy",
    "scipy",
    "pin",
    "threadpoolctl",
    "numba",
    "llvmlite",
    "roboticstoolbox-python",
    "spatialmath-python",
)


@dataclass
class Race:
    """Wall times [s] of contenders timed in interleaved rounds."""

    times: dict[str, list[float]] = field(default_factory=dict)
    rounds: list[dict[str, float]] = field(default_factory=list)

    def median(self, name: str) -> float | None:
        return statistics.median(self.times[name]) if self.times.get(name) else None

    def ratio(self, slow: str, fast: str) -> float | None:
        """Median over rounds that ran both of ``time(slow) / time(fast)``."""
        pairs = [r[slow] / r[fast] for r in self.rounds if slow in r and fast in r]
        return statistics.median(pairs) if pairs else None


def race(
    contenders: dict[str, Callable[[], object]],
    rounds: int,
    budget: float,
    warm: bool = True,
    min_rounds: int = 3,
    once: tuple[str, ...] = (),
) -> Race:
    """Time each contender ``rounds`` times, interleaved; a contender whose total passes
    ``budget`` [s] stops once it has ``min_rounds`` samples (those in ``once``: one)."""
    if warm:
        for run in contenders.values():
            run()
    result = Race({name: [] for name in contenders})
    names = list(contenders)
    for r in range(rounds):
        shift = r % len(names)
        this_round: dict[str, float] = {}
        for name in names[shift:] + names[:shift]:
            spent = sum(result.times[name])
            enough = 1 if name in once else min_rounds
            if result.times[name] and spent > budget and len(result.times[name]) >= enough:
                continue
            if result.times[name] and spent > 4 * budget:
                continue  # one sample of something very slow is enough
            gc.collect()
            start = time.perf_counter()
            contenders[name]()
            this_round[name] = time.perf_counter() - start
            result.times[name].append(this_round[name])
        if not this_round:
            break
        result.rounds.append(this_round)
    return result


def fmt_time(seconds: float | None) -> str:
    if seconds is None:
        return "—"
    if seconds < 1e-3:
        return f"{seconds * 1e6:.1f} µs"
    if seconds < 1.0:
        return f"{seconds * 1e3:.1f} ms"
    return f"{seconds:.2f} s"


def fmt_ratio(value: float | None) -> str:
    return "—" if value is None else f"{value:.1f}×" if value >= 10 else f"{value:.2f}×"


def fmt_n(n: int) -> str:
    return f"10{'⁰¹²³⁴⁵⁶⁷⁸⁹'[round(np.log10(n))]}" if n >= 10 else str(n)


def table_md(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def machine() -> dict[str, str]:
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    memory = "unknown"
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                memory = f"{int(line.split()[1]) / 2**20:.1f} GiB"
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": str(os.cpu_count()),
        "memory": memory,
        "os": platform.platform(),
        "python": platform.python_version(),
    }


def versions() -> dict[str, str]:
    out = {"robokin": metadata.version("robokin")}
    for name in VERSIONS:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def load_average() -> str:
    try:
        return " / ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:  # pragma: no cover
        return "unknown"


def load_arm(name: str) -> robokin.Table:
    return robokin.load_table(ROOT / "data" / "puma560.toml" if name == "puma560" else name)


def random_configurations(table: robokin.Table, n: int, seed: int = 0) -> np.ndarray:
    lower, upper = table.limits()
    return np.random.default_rng(seed).uniform(lower, upper, size=(n, table.n))


def with_env(variable: str, value: str, run: Callable[[], object]) -> Callable[[], object]:
    """``run`` with the environment variable set to ``value`` for its duration."""

    def wrapped() -> object:
        old = os.environ.get(variable)
        os.environ[variable] = value
        try:
            return run()
        finally:
            if old is None:
                del os.environ[variable]
            else:
                os.environ[variable] = old

    return wrapped


def with_backend(name: str, run: Callable[[], object]) -> Callable[[], object]:
    return with_env(batch.BACKEND_ENV, name, run)


def keeping(out: dict[str, Any]) -> Callable[[str, Callable[[], Any]], Callable[[], None]]:
    """``keep(name, run)``: ``run`` as a race's contender that keeps its result in
    ``out[name]`` (for the accuracy columns beside the times)."""

    def keep(name: str, run: Callable[[], Any]) -> Callable[[], None]:
        def wrapped() -> None:
            out[name] = run()

        return wrapped

    return keep


def profile(run: Callable[[], object], top: int = 8) -> list[str]:
    """The functions that take most of ``run``'s own time, as markdown lines."""
    profiler = cProfile.Profile()
    profiler.enable()
    run()
    profiler.disable()
    stream = io.StringIO()
    stats = pstats.Stats(profiler, stream=stream)
    total = stats.total_tt  # type: ignore[attr-defined]
    rows = sorted(stats.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:top]  # type: ignore[attr-defined]
    lines = []
    for (file, line, func), (_, calls, tottime, _, _) in rows:
        where = Path(file).name if file != "~" else "builtin"
        label = func if where == "builtin" else f"{where}:{line} {func}"
        share = 100 * tottime / total if total else 0.0
        lines.append(f"| `{label}` | {calls} | {tottime * 1e3:.1f} ms | {share:.0f} % |")
    return ["| function | calls | own time | share |", "|---|---|---|---|", *lines]


def child_env(**extra: str) -> dict[str, str]:
    """The environment of a timed child: this one, with bytecode caching on as a user has it
    (``PYTHONDONTWRITEBYTECODE`` would make every child recompile robokin's modules)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    return {**env, **extra}


# A process's peak resident memory (ru_maxrss) starts at its parent's at the fork and survives
# exec, so a child of this large process would report this process's peak: each child is
# started by a small launcher, which times it from Popen to wait4 and reports its own
# child's rusage (the launcher's start-up is outside the time).
_LAUNCHER = r"""
import json, os, subprocess, sys, time
start = time.perf_counter()
child = subprocess.Popen(sys.argv[2:])
_, status, usage = os.wait4(child.pid, 0)
wall = time.perf_counter() - start
with open(sys.argv[1], "w") as f:
    json.dump([wall, usage.ru_maxrss * 1024, os.waitstatus_to_exitcode(status)], f)
"""


def run_child(argv: list[str], env: dict[str, str] | None = None) -> tuple[float, int, str]:
    """Wall time [s], peak resident memory [bytes] (``wait4``'s rusage, through a small
    launcher) and stdout of one child process; raises when it fails."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err, \
            tempfile.NamedTemporaryFile(suffix=".json") as report:  # fmt: skip
        launcher = [sys.executable, "-c", _LAUNCHER, report.name, *argv]
        subprocess.run(launcher, stdout=out, stderr=err, env=env or child_env(), check=False)
        wall, peak, code = json.loads(Path(report.name).read_text())
        out.seek(0)
        err.seek(0)
        text, problem = out.read().decode(), err.read().decode()
    if code != 0:
        raise RuntimeError(f"{' '.join(argv)}: exit {code}: {problem[-800:]}")
    return wall, peak, text


@dataclass
class Children:
    """What the timed children of a race printed and how much memory they took."""

    peak: dict[str, int] = field(default_factory=dict)  # [bytes], the largest over runs
    stdout: dict[str, str] = field(default_factory=dict)  # of the last run

    def contender(
        self, name: str, argv: list[str], env: dict[str, str] | None = None
    ) -> Callable[[], None]:
        def run() -> None:
            _, peak, text = run_child(argv, env)
            self.peak[name] = max(self.peak.get(name, 0), peak)
            self.stdout[name] = text

        return run


def robokin_argv() -> list[str]:
    exe = Path(sys.executable).parent / "robokin"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "robokin.cli"]


class Files:
    """Measurement files made by ``robokin simulate`` for this run, in a temporary folder."""

    def __init__(self) -> None:
        self.folder = Path(tempfile.mkdtemp(prefix="robokin-bench-"))
        self.made: dict[int, tuple[Path, float]] = {}

    def csv(self, n: int) -> Path:
        if n not in self.made:
            path = self.folder / f"measurements-{n}.csv"
            values = ",".join(f"{k}={v}" for k, v in STUDY_TRUTH.items())
            wall, _, _ = run_child(
                [
                    *robokin_argv(),
                    "simulate",
                    "anthropomorphic",
                    "-n",
                    str(n),
                    "--noise",
                    str(STUDY_NOISE),
                    "--set",
                    values,
                    "--seed",
                    "7",
                    "-o",
                    str(path),
                ]
            )
            self.made[n] = (path, wall)
        return self.made[n][0]

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


class Report:
    """The goals met or missed, and the markdown of each section, as the sections run."""

    def __init__(self, args: argparse.Namespace, sections: tuple[str, ...]) -> None:
        self.quick = args.quick
        self.only = set(args.only) if args.only else set(sections)
        self.goals: list[tuple[str, str, str, str]] = []
        self.misses: list[str] = []
        self.md: list[str] = []
        self.log = print if args.verbose else (lambda *a, **k: None)
        self.files = Files()

    def wants(self, section: str) -> bool:
        if section in self.only:
            self.log(f"{section} …")
            return True
        return False

    def goal(self, what: str, measured: str, ok: bool | None, how: str, why: str = "") -> None:
        """A goal's row; ``why``: what the measurements say about it, shown when it is missed."""
        status = "—" if ok is None else "MET" if ok else "NOT MET"
        self.goals.append((what, measured, status, how))
        if ok is False and why:
            self.misses.append(f"- {what}: {why}")


def faster_text(ratio: float | None) -> str:
    """``2.1× faster`` or ``1.3× slower`` for a ratio of their time to ours."""
    if ratio is None:
        return "—"
    return f"{fmt_ratio(ratio)} faster" if ratio >= 1 else f"{fmt_ratio(1 / ratio)} slower"


def mib(n_bytes: float | None) -> str:
    return "—" if n_bytes is None else f"{n_bytes / 2**20:,.0f} MiB"
