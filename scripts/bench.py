#!/usr/bin/env python3
"""Side-by-side benchmark of robokin's commands, kinematics and calibration; writes
docs/benchmarks.md.

    .venv/bin/python scripts/bench.py              # the full run (about 5 minutes)
    .venv/bin/python scripts/bench.py --quick      # smaller sizes, fewer repeats; prints only
    .venv/bin/python scripts/bench.py --only whole-process,fk-command   # some sections; prints

``--output FILE`` writes the markdown anywhere.  The sections (``SECTIONS``), in one run:

- whole-process: ``robokin calibrate anthropomorphic FILE.csv`` (fit + TOML + URDF + JSON +
  PNG) against the reference study's script (scripts/reference_study.py) at 500, 10⁵ and 10⁶
  samples, as fresh processes, with their peak memory, and robokin's time stage by stage;
- read: ``robokin.read_measurements`` of a 10⁵- and a 10⁶-row file, in this process;
- first-call: fresh processes, ``import robokin`` and a first ``fk_batch`` of 10⁵, against
  one Pinocchio loop over the batch;
- fk-command: ``robokin fk`` as a whole process, and ``python -X importtime`` profiles;
- numba-load: numba's compile and cache-load cost;
- latency, batched, jacobian, calibration, memory: warm, in this process --
  ``robokin.fk`` against raw Pinocchio, ``fk_batch`` (numba on its threads and on one,
  numpy) against a Pinocchio loop and the Robotics Toolbox's ``ets().eval(Q)`` for the
  built-in arms and the Puma 560, the DH-entry Jacobian, and ``robokin.calibrate`` against
  the closed-form floor and the reference study's ``fmin``;
- real-arms: the UR5 real-arm calibration and ``robokin poses`` (a marked place, still empty).

Contenders are timed in interleaved rounds (every contender once per round, in rotating
order) and reported as medians; ratios are medians of the per-round ratios, which is what
survives on a shared, noisy machine.  No test asserts a time: this script is where speed
is measured.
"""

from __future__ import annotations

import argparse
import cProfile
import datetime as dt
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
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from scipy import optimize

import robokin
from robokin.calibration.simulation import simulate
from robokin.io.files import atomic_write
from robokin.kinematics import batch
from robokin.kinematics.reference import fk_loop

ROOT = Path(__file__).resolve().parents[1]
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


# --- timing -------------------------------------------------------------------------------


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


# --- the machine ----------------------------------------------------------------------------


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


# --- the comparators -----------------------------------------------------------------------


def load_arm(name: str) -> robokin.Table:
    return robokin.load_table(ROOT / "data" / "puma560.toml" if name == "puma560" else name)


def random_configurations(table: robokin.Table, n: int, seed: int = 0) -> np.ndarray:
    lower, upper = table.limits()
    return np.random.default_rng(seed).uniform(lower, upper, size=(n, table.n))


def rtb_import() -> tuple[Any, str]:
    """The Robotics Toolbox module, or None and why not."""
    try:
        import roboticstoolbox as rtb
    except Exception as exc:  # any failure means: not available here
        return None, f"cannot import roboticstoolbox: {type(exc).__name__}: {exc}"
    return rtb, f"roboticstoolbox-python {metadata.version('roboticstoolbox-python')}"


def rtb_ets(rtb: Any, table: robokin.Table) -> Any:
    """The table as a Robotics Toolbox DH robot's elementary transform sequence."""
    if table.base is not None or table.tool is not None:
        raise ValueError("base / tool offsets are not carried over to the toolbox model")
    links = []
    for row in table.rows():
        limits = [row.lower, row.upper]
        if row.revolute:
            links.append(
                rtb.RevoluteDH(d=row.d, a=row.a, alpha=row.alpha, offset=row.theta, qlim=limits)
            )
        else:
            links.append(
                rtb.PrismaticDH(
                    theta=row.theta, a=row.a, alpha=row.alpha, offset=row.d, qlim=limits
                )
            )
    if table.convention != "standard":
        raise ValueError("only standard DH tables are carried over to the toolbox model")
    return rtb.DHRobot(links, name=table.name).ets()


# --- sections -----------------------------------------------------------------------------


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


def latency(table: robokin.Table, rounds: int) -> Race:
    """Per-call time of one configuration: robokin.fk and raw Pinocchio."""
    model = robokin.build_model(table)
    data = model.createData()
    tool = model.getFrameId("tool0")
    Q = random_configurations(table, 200, seed=1)

    def robokin_fk() -> None:
        for q in Q:
            robokin.fk(table, q)

    def raw_pinocchio() -> None:
        for q in Q:
            pin.framesForwardKinematics(model, data, q)
            data.oMf[tool].homogeneous  # noqa: B018 - the pose is read, as robokin.fk does

    r = race({"robokin.fk": robokin_fk, "pinocchio": raw_pinocchio}, rounds, budget=2.0)
    for name in r.times:
        r.times[name] = [t / len(Q) for t in r.times[name]]
    return r


def batched(table: robokin.Table, sizes: list[int], rtb: Any, quick: bool) -> dict[str, Any]:
    """Tool poses for N configurations by each path; checks that they agree."""
    ets, rtb_reason = None, "not installed"
    if rtb is not None:
        try:
            ets = rtb_ets(rtb, table)
        except ValueError as exc:
            rtb_reason = str(exc)
    out: dict[str, Any] = {"rtb_reason": rtb_reason, "sizes": {}}
    for n in sizes:
        Q = random_configurations(table, n, seed=n)
        contenders: dict[str, Callable[[], object]] = {
            "numba": lambda Q=Q: batch.fk_batch(table, Q, backend="numba"),
            "numba 1 thread": with_env(
                batch.THREADS_ENV, "1", lambda Q=Q: batch.fk_batch(table, Q, backend="numba")
            ),
            "numpy": lambda Q=Q: batch.fk_batch(table, Q, backend="numpy"),
            "pinocchio loop": lambda Q=Q: fk_loop(table, Q),
        }
        if ets is not None:
            contenders["rtb"] = lambda Q=Q: ets.eval(Q)
        # agreement with the Pinocchio loop, on the first 1000 configurations
        head = Q[:1000]
        reference = fk_loop(table, head)
        errors = {
            b: float(np.abs(batch.fk_batch(table, head, backend=b) - reference).max())
            for b in ("numba", "numpy")
        }
        if ets is not None:
            errors["rtb"] = float(np.abs(ets.eval(head) - reference).max())
        rounds = {10**3: 25, 10**4: 11, 10**5: 7, 10**6: 3}.get(n, 3)
        r = race(
            contenders,
            3 if quick else rounds,
            budget=1.5 if quick else 4.0,
            warm=n == sizes[0],
            min_rounds=1 if n >= 10**6 else 3,
            once=("pinocchio loop",) if n >= 10**6 else (),
        )
        out["sizes"][n] = {"race": r, "errors": errors}
    return out


def jacobian_throughput(table: robokin.Table, n: int, rounds: int) -> Race:
    """Tool positions and their DH derivatives (what the calibration evaluates)."""
    Q = random_configurations(table, n, seed=3)
    return race(
        {
            b: (lambda b=b: batch.positions_and_jacobian(table, Q, backend=b))
            for b in ("numba", "numpy")
        },
        rounds,
        budget=3.0,
    )


def linear_floor(Q: np.ndarray, X: np.ndarray) -> np.ndarray:
    """l1, l2, l3 of the anthropomorphic arm in closed form: p = l1 e_z + l2 u2(q) + l3 u3(q)."""
    q1, q2, q3 = Q.T
    c1, s1 = np.cos(q1), np.sin(q1)
    c2, s2 = np.cos(q2), np.sin(q2)
    c23, s23 = np.cos(q2 + q3), np.sin(q2 + q3)
    A = np.zeros((Q.shape[0], 3, 3))
    A[:, 2, 0] = 1.0
    A[:, 0, 1], A[:, 1, 1], A[:, 2, 1] = c1 * c2, s1 * c2, s2
    A[:, 0, 2], A[:, 1, 2], A[:, 2, 2] = c1 * c23, s1 * c23, s23
    return np.linalg.lstsq(A.reshape(-1, 3), X.ravel(), rcond=None)[0]


def study_fmin(table: robokin.Table, Q: np.ndarray, X: np.ndarray, tight: bool) -> np.ndarray:
    """The reference study's method: Nelder–Mead on the summed squared error, here given
    robokin's fastest batched FK so that what is compared is the method."""

    def sse(lengths: np.ndarray) -> float:
        values = dict(zip(("l1", "l2", "l3"), lengths, strict=True))
        p = robokin.fk_batch(table.with_parameters(values), Q)[:, :3, 3]
        return float(np.sum((p - X) ** 2))

    if tight:  # the tolerances at which it reaches robokin's optimum (tests/test_calibration)
        return optimize.fmin(
            sse, [2.0, 2.0, 2.0], xtol=1e-10, ftol=1e-14, maxiter=20000, maxfun=40000, disp=False
        )
    return optimize.fmin(sse, [2.0, 2.0, 2.0], disp=False)  # scipy's defaults, as in the study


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


def calibration(sizes: list[int], fmin_max: int, quick: bool) -> dict[int, Any]:
    table = robokin.load_table("anthropomorphic")
    # the calibration's kernels, compiled (or loaded from numba's cache) before timing
    with_backend("numba", lambda: robokin.calibrate(table, simulate(table, 50, 0.01, seed=1)))()
    out = {}
    for n in sizes:
        m = simulate(table, n, STUDY_NOISE, STUDY_TRUTH, seed=7)
        found: dict[str, np.ndarray] = {}

        def keep(name: str, run: Callable[[], Any], found: dict = found) -> Callable[[], None]:
            def wrapped() -> None:
                result = run()
                if isinstance(result, robokin.CalibrationResult):
                    result = np.array([p.estimate for p in result.params])
                found[name] = np.asarray(result)

            return wrapped

        contenders = {
            "calibrate": keep("calibrate", lambda m=m: robokin.calibrate(table, m)),
            "calibrate numpy": keep(
                "calibrate numpy", with_backend("numpy", lambda m=m: robokin.calibrate(table, m))
            ),
            "lstsq": keep("lstsq", lambda m=m: linear_floor(m.q, m.x)),
        }
        if n <= fmin_max:
            basis = REFERENCE.make_basis(*m.q.astype(np.float32).T)
            measured = m.x.astype(np.float32)
            contenders["fmin basis"] = keep(
                "fmin basis", lambda b=basis, x=measured: REFERENCE.fit(b, x)[0]
            )
            contenders["fmin"] = keep("fmin", lambda m=m: study_fmin(table, m.q, m.x, False))
            contenders["fmin tight"] = keep(
                "fmin tight", lambda m=m: study_fmin(table, m.q, m.x, True)
            )
        rounds = {10**3: 15, 10**4: 9, 10**5: 5, 10**6: 3}.get(n, 3)
        r = race(
            contenders,
            2 if quick else rounds,
            budget=2.0 if quick else 6.0,
            warm=False,
            min_rounds=1 if n >= 10**6 else 3,
            once=("fmin tight",) if n >= 10**5 else (),
        )
        ours = found["calibrate"]
        agreement = {k: float(np.abs(v - ours).max()) for k, v in found.items() if k != "calibrate"}
        out[n] = {"race": r, "agreement": agreement, "estimate": ours}
    return out


def memory_at(n: int) -> dict[str, float]:
    """Peak numpy memory [MiB] (tracemalloc) of fk_batch and calibrate at n samples."""
    anthropomorphic = robokin.load_table("anthropomorphic")
    puma = load_arm("puma560")
    m = simulate(anthropomorphic, n, STUDY_NOISE, STUDY_TRUTH, seed=7)
    Q = random_configurations(puma, n)
    out = {}
    for name, run in (
        ("fk_batch numba, Puma 560", lambda: batch.fk_batch(puma, Q, backend="numba")),
        ("fk_batch numpy, Puma 560", lambda: batch.fk_batch(puma, Q, backend="numpy")),
        ("calibrate, anthropomorphic", lambda: robokin.calibrate(anthropomorphic, m)),
    ):
        gc.collect()
        tracemalloc.start()
        result = run()
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        del result
        out[name] = peak / 2**20
    return out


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


# --- the report ---------------------------------------------------------------------------


# --- whole processes ------------------------------------------------------------------------


def child_env(**extra: str) -> dict[str, str]:
    """The environment of a timed child: this one, with bytecode caching on as a user has it
    (``PYTHONDONTWRITEBYTECODE`` would make every child recompile robokin's modules)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    return {**env, **extra}


def run_child(argv: list[str], env: dict[str, str] | None = None) -> tuple[float, int, str]:
    """Wall time [s], peak resident memory [bytes] (``wait4``'s rusage) and stdout of one
    child process; raises when it fails."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        start = time.perf_counter()
        child = subprocess.Popen(argv, stdout=out, stderr=err, env=env or child_env())
        _, status, usage = os.wait4(child.pid, 0)
        wall = time.perf_counter() - start
        child.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        text, problem = out.read().decode(), err.read().decode()
    if child.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: exit {child.returncode}: {problem[-800:]}")
    return wall, usage.ru_maxrss * 1024, text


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


WARM_KERNELS = r"""
import numpy as np
import robokin
from robokin.kinematics import batch
table = robokin.load_table("anthropomorphic")
Q = np.zeros((10, 3))
batch.fk_batch(table, Q, backend="numba")
batch.fk_batch(table, Q, frames=True, backend="numba")
trig = batch.joint_trig(table, Q, backend="numba")
batch.positions_and_jacobian(table, Q, backend="numba")
batch.positions_and_jacobian(table, Q, contract=np.ones((3, 4, 1)), trig=trig, backend="numba")
import os
from robokin.calibration.simulation import simulate
os.environ["ROBOKIN_BACKEND"] = "numba"  # the calibration's own kernels too
robokin.calibrate(table, simulate(table, 50, 0.01, seed=1))
"""

STAGES = r"""
import json, os, sys, time
os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")  # as the command line does (robokin/cli)
marks = [("start", time.perf_counter())]
from robokin.io.measurements import read_measurements
from robokin.model.tables import load_table
marks.append(("import numpy and robokin", time.perf_counter()))
from robokin.calibration import pipeline as calibration
from robokin.calibration.report import files as report
marks.append(("import the calibration", time.perf_counter()))
table = load_table("anthropomorphic")
m = read_measurements(sys.argv[1], table)
marks.append(("read the CSV", time.perf_counter()))
result = calibration.calibrate(table, m)
marks.append(("fit, identifiability, statistics", time.perf_counter()))
report.plot_png(result)
marks.append(("draw the PNG (with its imports)", time.perf_counter()))
from robokin.io.files import json_text
from robokin.urdf.write import to_urdf
report.dump_table(result.table, "comment"); to_urdf(result.table); json_text(result.to_dict())
marks.append(("TOML, URDF, JSON", time.perf_counter()))
print(json.dumps([(name, t - marks[i][1]) for i, (name, t) in enumerate(marks[1:])]))
"""


def whole_process(files: Files, sizes: list[int], quick: bool) -> dict[int, Any]:
    """``robokin calibrate`` (fit + TOML + URDF + JSON + PNG) against the reference study's
    script, as whole processes, at each size; and where robokin's time goes."""
    run_child([sys.executable, "-c", WARM_KERNELS])  # numba's cache filled, if it is not
    out: dict[int, Any] = {}
    for n in sizes:
        path = files.csv(n)
        out_dir = files.folder / f"out-{n}"
        children = Children()
        contenders = {
            "robokin calibrate": children.contender(
                "robokin calibrate",
                [
                    *robokin_argv(),
                    "calibrate",
                    "anthropomorphic",
                    str(path),
                    "--out-dir",
                    str(out_dir),
                ],
            ),
            "reference script": children.contender(
                "reference script",
                [sys.executable, str(ROOT / "scripts" / "reference_study.py"), str(path)],
            ),
        }
        rounds = {500: 7, 10**5: 5}.get(n, 3)
        r = race(
            contenders,
            3 if quick else rounds,
            budget=30.0,
            warm=n < 10**6,  # page cache, bytecode; at 10⁶ the file was just written
            min_rounds=1,
        )
        ours = json.loads((out_dir / "calibration.json").read_text())["params"]
        estimate = np.array([ours[k]["estimate"] for k in ("l1", "l2", "l3")])
        line = children.stdout["reference script"].splitlines()[0]
        theirs = np.array([float(v) for v in line.split("=", 1)[1].split(",")])
        stages = None
        if r.median("robokin calibrate") < 8.0:  # a slow run would cost as much again
            runs = [
                json.loads(run_child([sys.executable, "-c", STAGES, str(path)])[2])
                for _ in range(1 if quick or n >= 10**6 else 3)
            ]
            stages = [
                (name, statistics.median(run[k][1] for run in runs))
                for k, (name, _) in enumerate(runs[0])
            ]
        out[n] = {
            "race": r,
            "children": children,
            "delta": float(np.abs(estimate - theirs).max()),
            "stages": stages,
            "simulate": files.made[n][1],
        }
    return out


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
    names = ("fk_batch", "fk_batch numba", "numba floor", "pinocchio loop")
    marks: dict[str, list[dict[str, float]]] = {name: [] for name in names}
    folder = tempfile.mkdtemp(prefix="robokin-numba-floor-")
    env = floor_module(folder)  # the warm-up run below compiles the kernel into its cache

    def contender(name: str) -> Callable[[], None]:
        run = children.contender(name, [sys.executable, "-c", FIRST_CALL, name], env)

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


def reading(files: Files, quick: bool) -> dict[int, Race]:
    """``robokin.read_measurements`` of a 10⁵-row and (not with ``--quick``) a 10⁶-row file in
    this process, as it runs (polars for a large file), with numpy's ``loadtxt`` as its
    parser, and the reference script's ``csv.reader`` loop."""
    from robokin.io import csv_block

    table = robokin.load_table("anthropomorphic")

    def with_loadtxt(path: Path) -> Callable[[], object]:
        def run() -> object:
            chosen = csv_block._use_polars
            csv_block._use_polars = lambda size: False
            try:
                return robokin.read_measurements(path, table)
            finally:
                csv_block._use_polars = chosen

        return run

    out = {}
    for n in [10**4] if quick else [10**5, 10**6]:
        path = files.csv(n)
        out[n] = race(
            {
                "read_measurements": lambda p=path: robokin.read_measurements(p, table),
                "read_measurements, loadtxt parser": with_loadtxt(path),
                "csv.reader (reference)": lambda p=path: REFERENCE.read_csv(p),
            },
            3 if quick or n > 10**5 else 5,
            budget=15.0,
        )
    return out


# --- real arms ---------------------------------------------------------------------------
#
# The real-arm commands of the README ("Calibrating a real arm", "Calibrating a vendor URDF",
# "Planning the poses", "Inverse kinematics"): whole processes, interleaved with the
# anthropomorphic calibration of 500 samples so that the two read side by side.

UR5_SETUP = ["--units", "mm", "--angles", "deg", "--world", "1000,200,300,0,0,30",
             "--marker", "30,-20,80"]  # fmt: skip


def real_arms(files: Files, quick: bool) -> dict[str, Any]:
    """Times of ``robokin calibrate`` on the UR5 (table and vendor URDF), ``robokin poses``
    and ``robokin ik``, each a fresh process."""
    from robokin.urdf.examples import example_path

    folder = files.folder / "real-arms"
    folder.mkdir(exist_ok=True)
    tracker, urdf_tracker = folder / "tracker.csv", folder / "urdf_tracker.csv"
    urdf, _ = example_path("ur5")
    run_child([*robokin_argv(), "simulate", "ur5", "-n", "100", "--noise", "0.05", *UR5_SETUP,
               "--perturb", "dh=0.5,0.03", "--seed", "3", "-o", str(tracker)])  # fmt: skip
    run_child([*robokin_argv(), "simulate", str(urdf), "-n", "100", "--noise", "0.05",
               *UR5_SETUP, "--perturb", "placement=1,0.0573", "--seed", "3",
               "-o", str(urdf_tracker)])  # fmt: skip
    units = ["--units", "mm", "--angles", "deg"]
    children = Children()
    commands = {
        "calibrate anthropomorphic (500 samples)": [
            "calibrate", "anthropomorphic", str(files.csv(500)), "--out-dir", str(folder / "a")],
        "calibrate ur5 --params dh,world,marker (100 poses)": [
            "calibrate", "ur5", str(tracker), "--params", "dh,world,marker", *units,
            "--out-dir", str(folder / "b")],
        "calibrate ur5_robot.urdf --params placement,world,marker (100 poses)": [
            "calibrate", str(urdf), str(urdf_tracker), "--params", "placement,world,marker",
            *units, "--out-dir", str(folder / "c")],
        "poses ur5 -n 30 --params dh,world,marker (5000 candidates)": [
            "poses", "ur5", "-n", "30", "--params", "dh,world,marker", "--marker", "30,-20,80",
            "--units", "mm", "-o", str(folder / "planned.csv")],
    }  # fmt: skip
    contenders = {
        name: children.contender(name, [*robokin_argv(), *argv]) for name, argv in commands.items()
    }
    r = race(contenders, 2 if quick else 5, budget=60.0, min_rounds=1)
    lines: list[str] = []
    try:
        from bench_ik import bench_ik

        lines = bench_ik(n=2000 if quick else 10_000, others=50 if quick else 200)
    except ImportError as exc:  # its comparators are optional
        lines = [f"(robokin ik not compared: {exc})"]
    return {"race": r, "names": list(commands), "ik": lines}


# --- the report ---------------------------------------------------------------------------

ENVIRONMENT = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "ROBOKIN_BACKEND", "ROBOKIN_THREADS")
SECTIONS = (
    "whole-process",
    "read",
    "first-call",
    "fk-command",
    "numba-load",
    "latency",
    "batched",
    "jacobian",
    "calibration",
    "memory",
    "real-arms",
)


class Report:
    """The goals met or missed, and the markdown of each section, as the sections run."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.quick = args.quick
        self.only = set(args.only) if args.only else set(SECTIONS)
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


def section_whole_process(rep: Report) -> None:
    sizes = [500, 10**4] if rep.quick else [500, 10**5, 10**6]
    result = whole_process(rep.files, sizes, rep.quick)
    md = [
        "## Whole processes: `robokin calibrate` against the reference study's script",
        "",
        "*robokin calibrate* is `robokin calibrate anthropomorphic FILE.csv --out-dir DIR` (read,"
        " fit with identifiability and statistics, then the calibrated TOML and URDF,"
        " `calibration.json` and `calibration.png`); *reference script* is"
        " [`scripts/reference_study.py`](../scripts/reference_study.py), the reference study's"
        " method as its script did it: the CSV read row by row with `csv.reader`, a float32"
        " basis linear in l1, l2, l3, `scipy.optimize.fmin(ftol=1e-9)`, no files and no plot."
        "  Each is a fresh process (wall time from `Popen` to `wait4`; peak resident memory from"
        " `wait4`'s rusage), both read the same file made by `robokin simulate anthropomorphic"
        f" -n N --noise {STUDY_NOISE} --set l1=…,l2=…,l3=… --seed 7` (the study's lengths), with"
        " bytecode caching on, as on a user's machine.",
        "",
    ]
    rows = []
    for n, entry in result.items():
        r, children = entry["race"], entry["children"]
        rows.append(
            [
                f"{n:,}",
                fmt_time(r.median("robokin calibrate")),
                fmt_time(r.median("reference script")),
                fmt_ratio(r.ratio("reference script", "robokin calibrate")),
                mib(children.peak.get("robokin calibrate")),
                mib(children.peak.get("reference script")),
                f"{entry['delta']:.0e}",
                str(len(r.times["robokin calibrate"])),
            ]
        )
    md += table_md(
        [
            "samples",
            "robokin calibrate",
            "reference script",
            "reference / robokin",
            "robokin peak memory",
            "reference peak memory",
            "max |Δl| [m]",
            "runs",
        ],
        rows,
    )
    md += [
        "",
        "max |Δl|: the largest difference between robokin's estimate and the reference"
        " script's (Nelder–Mead stops at its tolerance, in float32; robokin solves to"
        " convergence in float64).",
        "",
        "### Where `robokin calibrate`'s time goes",
        "",
        "A child process doing what the command does, stage by stage (`robokin.cli` itself"
        " adds argument parsing and the atomic writes); medians of three runs below 10⁶"
        " samples, one at 10⁶.",
        "",
    ]
    staged = {n: e["stages"] for n, e in result.items() if e["stages"]}
    if staged:
        names = [name for name, _ in next(iter(staged.values()))]
        rows = [[name] + [fmt_time(dict(staged[n])[name]) for n in staged] for name in names]
        rows.append(["(sum)"] + [fmt_time(sum(t for _, t in staged[n])) for n in staged])
        md += table_md(["stage"] + [f"{n:,} samples" for n in staged], rows)
    skipped = [n for n, e in result.items() if not e["stages"]]
    if skipped:
        md += [
            "",
            f"(Not staged at {', '.join(f'{n:,}' for n in skipped)} samples: a whole"
            " run took more than 8 s.)",
        ]
    simulate_times = ", ".join(f"{n:,}: {fmt_time(e['simulate'])}" for n, e in result.items())
    md += ["", f"Making the files with `robokin simulate` took {simulate_times}.", ""]
    rep.md += md
    for n, entry in result.items():
        r, children = entry["race"], entry["children"]
        slower = r.ratio("robokin calibrate", "reference script")
        faster = r.ratio("reference script", "robokin calibrate")
        how = "whole processes, medians of interleaved runs"
        why = (
            f"robokin {fmt_time(r.median('robokin calibrate'))} against"
            f" {fmt_time(r.median('reference script'))}"
        )
        if entry["stages"]:
            largest = sorted(entry["stages"], key=lambda st: -st[1])[:3]
            why += "; its largest stages: " + ", ".join(
                f"{name} {fmt_time(t)}" for name, t in largest
            )
        why += " (stage table above)."
        if n == 500:
            rep.goal(
                "`robokin calibrate`, 500 samples: ≤ 1.5× the reference script's time",
                f"{fmt_ratio(slower)} its time",
                slower is not None and slower <= 1.5,
                how,
                why,
            )
        elif n == 10**5:
            rep.goal(
                "`robokin calibrate`, 10⁵ samples: ≥ 3× faster than the reference script",
                faster_text(faster),
                faster is not None and faster >= 3,
                how,
                why,
            )
        elif n == 10**6:
            peak = children.peak.get("robokin calibrate", 0)
            rep.goal(
                "`robokin calibrate`, 10⁶ samples: ≥ 5× faster than the reference script",
                faster_text(faster),
                faster is not None and faster >= 5,
                how,
                why,
            )
            rep.goal(
                "`robokin calibrate`, 10⁶ samples: peak memory ≤ 1 GiB",
                mib(peak),
                peak <= 2**30,
                "`wait4` rusage of the child",
                f"the reference script's peak was {mib(children.peak.get('reference script'))}"
                " on the same file.",
            )


def section_read(rep: Report) -> None:
    races = reading(rep.files, rep.quick)
    polars_import = import_cost("polars")
    rep.md += [
        "## Reading a measurements file",
        "",
        "In this process: `robokin.read_measurements(path, table)` (validated, line-numbered"
        " errors) as it runs (its fast path parses a body from 8 MiB with polars, a smaller"
        " one with numpy's `loadtxt`; robokin/io/csv_block.py), the same with `loadtxt` for"
        " every size, and the reference script's `csv.reader` loop into a float32 array."
        f"  Importing polars in a fresh process takes {fmt_time(polars_import)} more, paid by"
        " the first large file.  Load average " + load_average() + ".",
        "",
        *table_md(
            ["reader", *(f"{n:,} rows" for n in races)],
            [[k, *(fmt_time(r.median(k)) for r in races.values())] for k in next(iter(
                races.values())).times],
        ),
        "",
    ]  # fmt: skip
    if 10**5 in races:
        r = races[10**5]
        ours = r.median("read_measurements")
        rep.goal(
            "reading a 10⁵-row measurements file ≤ 0.15 s",
            fmt_time(ours),
            ours is not None and ours <= 0.15,
            "robokin.read_measurements, in-process",
            read_why(ours, r.median("csv.reader (reference)")),
        )
    if 10**6 in races:
        r = races[10**6]
        ours = r.median("read_measurements")
        fresh = statistics.median(
            float(run_child([sys.executable, "-c", FRESH_READ, str(rep.files.csv(10**6))])[2])
            for _ in range(3)
        )
        rep.md += [
            f"A fresh process reading the 10⁶-row file as `robokin calibrate` does (plain"
            f" memory pages, polars' import included; median of three): {fmt_time(fresh)}."
            "  In this process numpy asks for huge pages, its default: where the kernel"
            " compacts memory to find them (transparent huge pages on `madvise`), a large"
            " read's first touch of its arrays can cost a second more, which the command line"
            ' avoids (README, "Speed"; `NUMPY_MADVISE_HUGEPAGE=0` does it for a Python'
            " program).",
            "",
        ]
        rep.goal(
            "reading a 10⁶-row measurements file well under 1 s (for the 10⁶ calibration)",
            fmt_time(fresh),
            fresh <= 0.6,
            "a fresh process as the command reads (≤ 0.6 s counted as met)",
            read_why(fresh, r.median("csv.reader (reference)"))
            + f"  In this process: {fmt_time(ours)}; `loadtxt` alone:"
            f" {fmt_time(r.median('read_measurements, loadtxt parser'))}.",
        )


FRESH_READ = r"""
import os, sys, time
os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")  # as the command line does (robokin/cli)
from robokin.io.measurements import read_measurements
from robokin.model.tables import load_table
table = load_table("anthropomorphic")
start = time.perf_counter()
read_measurements(sys.argv[1], table)
print(time.perf_counter() - start)
"""


def import_cost(module: str) -> float | None:
    """Wall time [s] of ``import module`` in a fresh process, beyond a bare interpreter's
    (median of three), or None when it is not installed."""
    probe = f"import time; t = time.perf_counter(); import {module}; print(time.perf_counter() - t)"
    times = []
    for _ in range(3):
        done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                              timeout=120, check=False, env=child_env())  # fmt: skip
        if done.returncode != 0:
            return None
        times.append(float(done.stdout))
    return statistics.median(times)


def read_why(ours: float, bare: float) -> str:
    """What the read's time says, against the bare ``csv.reader`` loop's."""
    if ours >= bare:
        return (
            f"the bare `csv.reader` loop takes {fmt_time(bare)}, and robokin's reader more:"
            " its fast path (robokin/io/csv_block.py) was not taken, or its parser is slow here."
        )
    return (
        f"{bare / ours:.0f}× faster than the bare `csv.reader` loop ({fmt_time(bare)}); the"
        " parser is multi-threaded, so a busy machine (see the load average) slows it most."
    )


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
        for a, f in zip(marks["fk_batch numba"], marks["numba floor"], strict=False)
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
        ' `backend="numba"` (numba imported and its cached machine code loaded by that first'
        " call), and `robokin.kinematics.reference.fk_loop` (one Pinocchio"
        " `framesForwardKinematics` per"
        " configuration, its model built from the URDF inside the call; `import pinocchio` not"
        " timed); *numba floor* is `import numba` and the first call of a one-line cached"
        " kernel, what any numba code pays once per process."
        f"  Medians of {len(marks['fk_batch'])} interleaved runs.",
        "",
        *table_md(["call", "import robokin", "first call", "whole process"], rows),
        "",
        f"The forced numba call took {fmt_ratio(own)} numba's floor (median of per-round"
        " ratios): the rest of it is loading robokin's kernel and running it.",
        "",
        "The default backend runs numpy until the process has done a load's worth of numpy work"
        " (`robokin/kinematics/batch.py`), so one-off work never pays numba's start-up.",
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


def section_latency(rep: Report) -> None:
    tables = {name: load_arm(name) for name in ARMS}
    rows = []
    for name, t in tables.items():
        r = latency(t, 3 if rep.quick else 7)
        rows.append(
            [
                name,
                fmt_time(r.median("robokin.fk")),
                fmt_time(r.median("pinocchio")),
                fmt_ratio(r.ratio("robokin.fk", "pinocchio")),
            ]
        )
    rep.md += [
        "## Single-configuration latency",
        "",
        "Per call, over 200 random configurations; Pinocchio's model and data prepared once.",
        "",
        *table_md(["arm", "robokin.fk", "pin.framesForwardKinematics", "robokin.fk / raw"], rows),
        "",
        "`robokin.fk` is Pinocchio's call plus what robokin adds per call: finding the table's"
        " model, validating q and copying the pose out.  For many configurations use"
        " `fk_batch`.",
        "",
    ]


def section_batched(rep: Report) -> None:
    sizes = [10**3, 10**4] if rep.quick else [10**3, 10**4, 10**5, 10**6]
    key_n = sizes[-1] if rep.quick else 10**5
    rtb, rtb_status = rtb_import()
    rep.md += [
        "## Batched forward kinematics (tool0 poses), warm",
        "",
        "Nanoseconds per configuration (total time in brackets).  *numba* is"
        ' `robokin.fk_batch(table, Q, backend="numba")` with its default threads (a batch from'
        f" {batch.PARALLEL_MIN:,} configurations runs on all {batch.threads()} cores or on one,"
        " whichever the process has measured faster), *numba 1 thread* the same with"
        " `ROBOKIN_THREADS=1`, *numpy* with"
        ' `backend="numpy"`; *Pinocchio loop* is `robokin.kinematics.reference.fk_loop` (one'
        " `framesForwardKinematics` per row); *RTB* is the Robotics Toolbox's"
        f" `DHRobot(...).ets().eval(Q)` built from the same table ({rtb_status}).  Max |ΔT| is"
        " each path's largest entry difference from the Pinocchio loop over the first 1000"
        " configurations.",
        "",
    ]
    for name in ARMS:
        rep.log(f"  {name}")
        t = load_arm(name)
        result = batched(t, sizes, rtb, rep.quick)
        rows = []
        for n, entry in result["sizes"].items():
            r = entry["race"]

            def cell(key: str, r: Race = r, n: int = n) -> str:
                m = r.median(key)
                return "—" if m is None else f"{m / n * 1e9:,.0f} ns ({fmt_time(m)})"

            rows.append(
                [
                    fmt_n(n),
                    cell("numba"),
                    cell("numba 1 thread"),
                    cell("numpy"),
                    cell("pinocchio loop"),
                    cell("rtb"),
                    fmt_ratio(r.ratio("pinocchio loop", "numba")),
                    fmt_ratio(r.ratio("numba 1 thread", "numba")),
                    fmt_ratio(r.ratio("rtb", "numba")),
                ]
            )
        errs = result["sizes"][sizes[0]]["errors"]
        rep.md += [
            f"### {name} ({t.n} joints)",
            "",
            *table_md(
                [
                    "N",
                    "numba",
                    "numba 1 thread",
                    "numpy",
                    "Pinocchio loop",
                    "RTB",
                    "loop / numba",
                    "1 thread / numba",
                    "RTB / numba",
                ],
                rows,
            ),
            "",
            "Max |ΔT| vs the Pinocchio loop: "
            + ", ".join(f"{k} {v:.1e}" for k, v in errs.items())
            + ("" if "rtb" in errs else f"; RTB: {result['rtb_reason']}"),
            "",
        ]
        r = result["sizes"][key_n]["race"]
        v = r.ratio("pinocchio loop", "numba")
        if name == "anthropomorphic":
            one = r.ratio("numba 1 thread", "numba")
            rep.goal(
                f"warm `fk_batch`, {fmt_n(key_n)} configurations: ≥ 20× a Pinocchio loop",
                fmt_ratio(v),
                v is not None and v >= 20,
                "numba on its default threads vs fk_loop, anthropomorphic",
                f"one thread alone was {fmt_ratio(r.ratio('pinocchio loop', 'numba 1 thread'))}"
                f" the loop, and the default threads gave {fmt_ratio(one)} one thread's speed"
                f" (load average {load_average()}: where the other core is busy, a second thread"
                " does not pay, and the default then runs on one).",
            )
        rep.goal(
            f"batched FK ≥ 10× the Pinocchio loop at N = {fmt_n(key_n)} ({name})",
            fmt_ratio(v),
            v is not None and v >= 10,
            "fk_batch (numba) vs fk_loop",
        )
        v = r.ratio("rtb", "numba")
        rep.goal(
            f"batched FK ≥ 3× the Robotics Toolbox at N = {fmt_n(key_n)} ({name})",
            fmt_ratio(v),
            None if v is None else v >= 3,
            "fk_batch (numba) vs ets().eval(Q)",
        )


def section_jacobian(rep: Report) -> None:
    n = 10**4 if rep.quick else 10**5
    rows = []
    for name in ARMS:
        r = jacobian_throughput(load_arm(name), n, 3 if rep.quick else 7)
        rows.append(
            [
                name,
                f"{r.median('numba') / n * 1e9:,.0f} ns",
                f"{r.median('numpy') / n * 1e9:,.0f} ns",
                fmt_ratio(r.ratio("numpy", "numba")),
            ]
        )
    rep.md += [
        f"## Positions and DH-entry Jacobian at N = {fmt_n(n)}",
        "",
        "`batch.positions_and_jacobian(table, Q)`: tool positions and d p / d (a, α, d, θ) of"
        " every joint, what the calibration evaluates.",
        "",
        *table_md(
            ["arm", "numba per configuration", "numpy per configuration", "numpy / numba"], rows
        ),
        "",
    ]


def section_calibration(rep: Report) -> None:
    sizes = [10**3, 10**4] if rep.quick else [10**3, 10**4, 10**5, 10**6]
    fmin_max = 10**3 if rep.quick else 10**5
    key_n = sizes[-1] if rep.quick else 10**5
    cal = calibration(sizes, fmin_max, rep.quick)
    rows = []
    for n, entry in cal.items():
        r = entry["race"]
        rows.append(
            [fmt_n(n)]
            + [
                fmt_time(r.median(k))
                for k in (
                    "calibrate",
                    "calibrate numpy",
                    "lstsq",
                    "fmin basis",
                    "fmin",
                    "fmin tight",
                )
            ]
            + [
                fmt_ratio(r.ratio("calibrate", "lstsq")),
                fmt_ratio(r.ratio("fmin basis", "calibrate")),
                fmt_ratio(r.ratio("fmin", "calibrate")),
                ", ".join(f"{k} {v:.0e}" for k, v in entry["agreement"].items()),
            ]
        )
    rep.md += [
        "## Calibration in one process (anthropomorphic, l1 l2 l3)",
        "",
        f"Synthetic measurements as `data/measurements.csv` (σ = {STUDY_NOISE} m per axis, the"
        " study's lengths), N samples, already in memory.  *calibrate* is"
        " `robokin.calibrate(table, measurements)` (Levenberg–Marquardt with the exact"
        " Jacobian, identifiability analysis and statistics included) on the default backend"
        " (numba already loaded in this process); *calibrate numpy* with"
        " `ROBOKIN_BACKEND=numpy`; *lstsq* the closed-form linear least squares (`numpy.linalg."
        "lstsq` on p = l1·e_z + l2·u2(q) + l3·u3(q)), the floor; *fmin basis* the reference"
        " script's fit (`scipy.optimize.fmin(ftol=1e-9)` on its precomputed float32 basis);"
        " *fmin* Nelder–Mead with scipy's default tolerances calling robokin's fastest"
        " `fk_batch`, *fmin tight* the same at xtol 1e-10, ftol 1e-14 (the tolerances at which"
        f" it reaches robokin's optimum).  The fmin variants run up to N = {fmt_n(fmin_max)}.",
        "",
        *table_md(
            [
                "N",
                "calibrate",
                "calibrate numpy",
                "lstsq (floor)",
                "fmin basis",
                "fmin",
                "fmin tight",
                "calibrate / floor",
                "fmin basis / calibrate",
                "fmin / calibrate",
                "max |Δl| vs calibrate [m]",
            ],
            rows,
        ),
        "",
    ]
    m = simulate(robokin.load_table("anthropomorphic"), key_n, STUDY_NOISE, STUDY_TRUTH, seed=7)
    profiled = profile(lambda: robokin.calibrate(robokin.load_table("anthropomorphic"), m))
    rep.md += [
        f"### Where the time goes: robokin.calibrate at N = {fmt_n(key_n)}",
        "",
        "cProfile, own time per function (a lock's `acquire` is this thread waiting while"
        " the kernels run on their threads).",
        "",
        *profiled,
        "",
    ]
    why = (
        "its largest own times: "
        + "; ".join(
            "{} ({})".format(*(cell.strip().strip("`") for cell in row.split("|")[1:4:2]))
            for row in profiled[2:5]
        )
        + " (profile in the calibration section)."
    )
    r = cal[min(key_n, fmin_max)]["race"]
    v = r.ratio("fmin basis", "calibrate")
    rep.goal(
        f"in-process `robokin.calibrate`, {fmt_n(key_n)} samples: ≥ 10× faster than fmin"
        " on the precomputed basis",
        fmt_ratio(v),
        v is not None and v >= 10,
        "the reference script's fit, in-process",
        f"calibrate {fmt_time(r.median('calibrate'))} against fmin on the basis"
        f" {fmt_time(r.median('fmin basis'))}; " + why,
    )
    r = cal[key_n]["race"]
    v = r.ratio("calibrate", "lstsq")
    rep.goal(
        f"in-process `robokin.calibrate`, {fmt_n(key_n)} samples: ≤ 3× the closed-form floor",
        fmt_ratio(v),
        v is not None and v <= 3,
        "numpy lstsq",
        f"calibrate {fmt_time(r.median('calibrate'))} against the floor"
        f" {fmt_time(r.median('lstsq'))}; " + why,
    )


def section_memory(rep: Report) -> None:
    n = 10**4 if rep.quick else 10**6
    memory = memory_at(n)
    rows = [[k, f"{v:,.0f} MiB"] for k, v in memory.items()]
    rows.append(["(result of fk_batch: N × 4 × 4 doubles)", f"{n * 128 / 2**20:,.0f} MiB"])
    rep.md += [
        f"## Memory in one process at N = {fmt_n(n)}",
        "",
        "Peak memory allocated through numpy while the call runs (tracemalloc), against the"
        f" size of the result.  The numpy backend works in chunks of {batch.CHUNK}"
        " configurations, the numba one configuration by configuration.",
        "",
        *table_md(["call", "peak"], rows),
        "",
    ]


def section_real_arms(rep: Report) -> None:
    result = real_arms(rep.files, rep.quick)
    r = result["race"]
    base = result["names"][0]
    rep.md += [
        "## Real arms: the UR5 calibrations, `robokin poses` and `robokin ik`",
        "",
        "Whole processes (`robokin …` from a shell, fresh each time: imports, reading, the fit"
        " with registration, base-parameter selection and statistics, and every output file),"
        " interleaved rounds, medians. The UR5 data are the README's: a simulated tracker 1 m"
        " away and turned 30°, 0.05 mm noise, millimetres and degrees.",
        "",
        "| command | median | vs the anthropomorphic calibration |",
        "|---|---|---|",
    ]
    for name in result["names"]:
        ratio = r.ratio(name, base)
        versus = "—" if name == base or ratio is None else f"{ratio:.2f}×"
        rep.md.append(f"| `robokin {name}` | {fmt_time(r.median(name))} | {versus} |")
    rep.md += ["", "### `robokin ik` against the Robotics Toolbox and ikpy", "", *result["ik"], ""]


RUNNERS = {
    "whole-process": section_whole_process,
    "read": section_read,
    "first-call": section_first_call,
    "fk-command": section_fk_command,
    "numba-load": section_numba_load,
    "latency": section_latency,
    "batched": section_batched,
    "jacobian": section_jacobian,
    "calibration": section_calibration,
    "memory": section_memory,
    "real-arms": section_real_arms,
}


def report(args: argparse.Namespace) -> str:
    started = time.perf_counter()
    gc.collect()
    gc.freeze()  # the imported modules' objects: each timing's gc.collect() then skips them
    load_before = load_average()
    rep = Report(args)
    spent: list[list[str]] = []
    try:
        for name in SECTIONS:
            if rep.wants(name):
                begin = time.perf_counter()
                RUNNERS[name](rep)
                spent.append([name, f"{time.perf_counter() - begin:.0f} s"])
    finally:
        rep.files.remove()
    info, ver = machine(), versions()
    elapsed = time.perf_counter() - started
    command = "scripts/bench.py" + (" --quick" if rep.quick else "")
    if args.only:
        command += " --only " + ",".join(args.only)
    md = [
        "# Benchmarks",
        "",
        f"Written by `{command}` on {dt.datetime.now().astimezone():%Y-%m-%d %H:%M %Z}, in one"
        f" run of {elapsed:.0f} s.  Every time is the median of interleaved repeats (each"
        " contender once per round, in rotating order); every ratio is the median of the"
        " per-round ratios.  The machine is shared with other work, so absolute times move"
        " by tens of per cent between runs: read the ratios.",
        "",
        "## Machine and versions",
        "",
        f"- CPU: {info['cpu']}, {info['cores']} cores; memory {info['memory']}",
        f"- OS: {info['os']}; Python {info['python']}",
        "- " + ", ".join(f"{k} {v}" for k, v in ver.items()),
        "- environment: "
        + ", ".join(f"`{k}` = {os.environ.get(k, 'not set')}" for k in ENVIRONMENT),
        f"- load average (1 / 5 / 15 min) before: {load_before}; after: {load_average()}",
        "",
        "## Goals",
        "",
        *table_md(["goal", "measured", "status", "how"], [list(g) for g in rep.goals]),
        "",
        *(["### Why the goals not met are not met", "", *rep.misses, ""] if rep.misses else []),
        *rep.md,
        "## Notes",
        "",
        "- Time per section of this run: " + ", ".join(f"{a} {b}" for a, b in spent) + ".",
        "- `robokin.calibrate` runs BLAS on one thread (threadpoolctl) from 10⁴ samples: its"
        " BLAS work is on blocks of a few columns, memory-bound, and OpenBLAS's helper threads"
        " stall it on a busy machine; the lstsq floor runs with the default threads.",
        "- The command line asks numpy for plain memory pages (`NUMPY_MADVISE_HUGEPAGE=0`"
        " unless set): with huge pages, the kernel's compaction made a 10⁶-sample calibration"
        " 0.5–1.4 s slower, and erratic, on this machine.",
        "- The numpy backend is the default for one-off work and the fallback without numba;"
        " both backends are tested against Pinocchio to 1e-12.",
        "- Regenerate with `.venv/bin/python scripts/bench.py` (writes this file); `--quick`"
        " for a short run; `--only SECTION[,SECTION…]` for some sections"
        f" ({', '.join(SECTIONS)}).",
        "",
    ]
    return "\n".join(md)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes, fewer repeats")
    parser.add_argument(
        "--only",
        type=lambda text: [s.strip() for s in text.split(",") if s.strip()],
        help=f"comma-separated sections to run: {', '.join(SECTIONS)}",
    )
    parser.add_argument(
        "--output",
        help="markdown file (default: docs/benchmarks.md for a full run, else stdout only)",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="say what runs")
    args = parser.parse_args(argv)
    unknown = [s for s in args.only or [] if s not in SECTIONS]
    if unknown:
        parser.error(f"unknown section {', '.join(unknown)}: choose from {', '.join(SECTIONS)}")
    text = report(args)
    full = not args.quick and not args.only
    output = args.output or (str(ROOT / "docs" / "benchmarks.md") if full else None)
    if output:
        atomic_write(output, text)
        print(f"wrote {output}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
