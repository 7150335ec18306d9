#!/usr/bin/env python3
"""Side-by-side benchmark of robokin's kinematics and calibration; writes docs/benchmarks.md.

    .venv/bin/python scripts/bench.py            # the full run (about 3-5 minutes)
    .venv/bin/python scripts/bench.py --quick    # N ≤ 10⁴, fewer repeats; prints, writes nothing
                                                 # unless --output is given

In one run, for the built-in arms and the Puma 560 (data/puma560.toml):

- single-configuration latency: ``robokin.fk`` against raw ``pin.framesForwardKinematics``;
- batched tool poses at N = 10³ … 10⁶: ``robokin.fk_batch`` (numba and numpy backends)
  against a Pinocchio loop and, when installed, the Robotics Toolbox's ``ets().eval(Q)``;
- calibration of the anthropomorphic arm's l1, l2, l3 at the same N: ``robokin.calibrate``
  against the reference study's ``scipy.optimize.fmin`` and the closed-form linear
  least-squares solve (the arm is linear in its lengths: the floor of any method);
- ``robokin fk`` cold start, and numba's first-call compilation and cache load.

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
import io
import json
import os
import platform
import pstats
import resource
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
from robokin import batch
from robokin.io import atomic_write
from robokin.kinematics import fk_loop
from robokin.simulation import simulate

ROOT = Path(__file__).resolve().parents[1]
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


def subprocess_times(argv: list[str], runs: int, env: dict[str, str] | None = None) -> list[float]:
    out = []
    for _ in range(runs):
        start = time.perf_counter()
        subprocess.run(argv, check=True, capture_output=True, env=env, timeout=120)
        out.append(time.perf_counter() - start)
    return out


NUMBA_PROBE = r"""
import json, time
start = time.perf_counter()
import numpy as np
import robokin
from robokin import batch
t_import = time.perf_counter()
available = batch.numba_available()
t_numba = time.perf_counter()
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
                  "import numba": t_numba - t_import, "kernels": marks}))
"""


def startup(quick: bool) -> dict[str, Any]:
    """``robokin fk`` cold start, ``import robokin``, and numba's compile / cache-load cost."""
    exe = Path(sys.executable).parent / "robokin"
    argv = [str(exe)] if exe.exists() else [sys.executable, "-m", "robokin.cli"]
    runs = 3 if quick else 7
    result: dict[str, Any] = {
        "fk": subprocess_times([*argv, "fk", "anthropomorphic", "0.3", "0.5", "-0.4"], runs),
        "import": subprocess_times([sys.executable, "-c", "import robokin"], runs),
    }
    cache = tempfile.mkdtemp(prefix="robokin-numba-cache-")
    try:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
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


def with_backend(name: str, run: Callable[[], object]) -> Callable[[], object]:
    def wrapped() -> object:
        old = os.environ.get(batch.BACKEND_ENV)
        os.environ[batch.BACKEND_ENV] = name
        try:
            return run()
        finally:
            if old is None:
                del os.environ[batch.BACKEND_ENV]
            else:
                os.environ[batch.BACKEND_ENV] = old

    return wrapped


def calibration(sizes: list[int], fmin_max: int, quick: bool) -> dict[int, Any]:
    table = robokin.load_table("anthropomorphic")
    # the calibration's kernel, compiled (or loaded from numba's cache) before timing
    batch.positions_and_jacobian(
        table, np.zeros((1, 3)), contract=np.ones((3, 4, 1)), backend="numba"
    )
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


def import_times(top: int = 8) -> list[str]:
    """The slowest imports of ``robokin fk``, from ``python -X importtime``."""
    done = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "robokin.cli", "fk", "anthropomorphic", "0",
         "0", "0"], capture_output=True, text=True, timeout=120, check=False
    )  # fmt: skip
    rows = []
    for line in done.stderr.splitlines():
        parts = line.split("|")
        if len(parts) == 3 and parts[1].strip().isdigit():
            rows.append((int(parts[1]), parts[2].rstrip()))
    rows.sort(reverse=True)
    return ["| module | cumulative |", "|---|---|"] + [
        f"| `{name.strip()}` | {us / 1e3:.0f} ms |" for us, name in rows[:top]
    ]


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


def report(args: argparse.Namespace) -> str:
    started = time.perf_counter()
    load_before = load_average()
    quick = args.quick
    sizes = [10**3, 10**4] if quick else [10**3, 10**4, 10**5, 10**6]
    fmin_max = 10**3 if quick else 10**5
    key_n = sizes[-1] if quick else 10**5  # where the targets are judged
    rtb, rtb_status = rtb_import()
    log = print if args.verbose else (lambda *a, **k: None)

    log("start-up …")
    start_up = startup(quick)
    log("single-configuration latency …")
    tables = {name: load_arm(name) for name in ARMS}
    latencies = {name: latency(t, 3 if quick else 7) for name, t in tables.items()}
    log("batched forward kinematics …")
    fk = {}
    for name, t in tables.items():
        log(f"  {name}")
        fk[name] = batched(t, sizes, rtb, quick)
    log("positions and Jacobian …")
    jac = {name: jacobian_throughput(t, key_n, 3 if quick else 7) for name, t in tables.items()}
    log("calibration …")
    cal = calibration(sizes, fmin_max, quick)
    log("memory …")
    memory = memory_at(sizes[-1])

    # --- targets -----------------------------------------------------------------------
    targets = []

    def target(what: str, value: float | None, ok: bool | None, detail: str) -> None:
        status = "—" if ok is None else "PASS" if ok else "MISS"
        targets.append((what, fmt_ratio(value) if value is not None else detail, status, detail))

    for name in ARMS:
        r = fk[name]["sizes"][key_n]["race"]
        v = r.ratio("pinocchio loop", "numba")
        target(
            f"batched FK ≥ 10× the Pinocchio loop at N = {fmt_n(key_n)} ({name})",
            v,
            v is not None and v >= 10,
            "fk_batch (numba) vs fk_loop",
        )
        v = r.ratio("rtb", "numba")
        if v is None:
            target(
                f"batched FK ≥ 3× the Robotics Toolbox at N = {fmt_n(key_n)} ({name})",
                None,
                None,
                f"not measured: {fk[name]['rtb_reason'] if rtb else rtb_status}",
            )
        else:
            target(
                f"batched FK ≥ 3× the Robotics Toolbox at N = {fmt_n(key_n)} ({name})",
                v,
                v >= 3,
                "fk_batch (numba) vs ets().eval(Q)",
            )
    c = cal[min(key_n, fmin_max)]["race"]
    v = c.ratio("fmin", "calibrate")
    target(
        f"calibration ≥ 10× faster than fmin at N = {fmt_n(min(key_n, fmin_max))}",
        v,
        v is not None and v >= 10,
        "fmin with scipy's default tolerances",
    )
    c = cal[key_n]["race"]
    v = c.ratio("calibrate", "lstsq")
    target(
        f"calibration ≤ 5× the closed-form floor at N = {fmt_n(key_n)}",
        v,
        v is not None and v <= 5,
        "robokin.calibrate vs numpy lstsq",
    )
    fk_cold = statistics.median(start_up["fk"])
    targets.append(
        (
            "`robokin fk` cold start < 1 s",
            fmt_time(fk_cold),
            "PASS" if fk_cold < 1.0 else "MISS",
            "subprocess wall time",
        )
    )

    # --- markdown -------------------------------------------------------------------------
    info, ver = machine(), versions()
    elapsed = time.perf_counter() - started
    md: list[str] = []
    md += [
        "# Benchmarks",
        "",
        f"Written by `scripts/bench.py{' --quick' if quick else ''}` on"
        f" {dt.datetime.now().astimezone():%Y-%m-%d %H:%M %Z}, in one run of"
        f" {elapsed:.0f} s.  Every time is the median of interleaved repeats (each"
        " contender once per round, in rotating order); every ratio is the median of the"
        " per-round ratios.  The machine is shared with other work, so absolute times move"
        " by tens of per cent between runs: read the ratios.",
        "",
        "## Machine and versions",
        "",
        f"- CPU: {info['cpu']}, {info['cores']} cores; memory {info['memory']}",
        f"- OS: {info['os']}; Python {info['python']}",
        "- " + ", ".join(f"{k} {v}" for k, v in ver.items()),
        f"- `OPENBLAS_CORETYPE`: {os.environ.get('OPENBLAS_CORETYPE', 'not set')}"
        " (left as the environment had it); BLAS threads: `OPENBLAS_NUM_THREADS` ="
        f" {os.environ.get('OPENBLAS_NUM_THREADS', 'not set')}, `OMP_NUM_THREADS` ="
        f" {os.environ.get('OMP_NUM_THREADS', 'not set')} (OpenBLAS then uses every core)",
        f"- load average (1 / 5 / 15 min) before: {load_before}; after: {load_average()}",
        f"- Robotics Toolbox: {rtb_status}",
        f"- numba backend available: {batch.numba_available()}; `ROBOKIN_BACKEND` ="
        f" {os.environ.get(batch.BACKEND_ENV, 'not set')}",
        "",
        "## Targets",
        "",
    ]
    md += table_md(["target", "measured", "status", "how"], [list(t) for t in targets])
    md += [""]

    # start-up
    probes = start_up["numba"]
    md += ["## Start-up", "", f"Subprocess wall times, median of {len(start_up['fk'])}.", ""]
    rows = [
        ["`robokin fk anthropomorphic 0.3 0.5 -0.4`", fmt_time(fk_cold)],
        ["`python -c 'import robokin'`", fmt_time(statistics.median(start_up["import"]))],
        ["`import numba` (on first use of the numba backend)", fmt_time(probes[1]["import numba"])],
    ]
    for name in probes[0]["kernels"]:
        compile_first = probes[0]["kernels"][name][0]
        cached_first = probes[1]["kernels"][name][0]
        steady = probes[1]["kernels"][name][1]
        rows.append(
            [
                f"first `{name}` call (N = 10⁴): empty cache (compiles) / warm cache"
                f" (loads) / next call",
                f"{fmt_time(compile_first)} / {fmt_time(cached_first)} / {fmt_time(steady)}",
            ]
        )
    md += table_md(["what", "wall time"], rows)
    md += [
        "",
        "The numba kernels are compiled once with `cache=True` and the machine code is reused"
        " by every later process (here the cache was a fresh `NUMBA_CACHE_DIR` for the"
        " measurement).  `import robokin` and `robokin fk` never import numba; the `auto`"
        f" backend uses numba from {batch.NUMBA_MIN} configurations up, so small one-shot"
        " commands do not pay for the import.",
        "",
    ]

    # latency
    md += [
        "## Single-configuration latency",
        "",
        "Per call, over 200 random configurations; Pinocchio's model and data prepared once.",
        "",
    ]
    rows = []
    for name in ARMS:
        r = latencies[name]
        rows.append(
            [
                name,
                fmt_time(r.median("robokin.fk")),
                fmt_time(r.median("pinocchio")),
                fmt_ratio(r.ratio("robokin.fk", "pinocchio")),
            ]
        )
    md += table_md(["arm", "robokin.fk", "pin.framesForwardKinematics", "robokin.fk / raw"], rows)
    md += [
        "",
        "`robokin.fk` is Pinocchio's call plus what robokin adds per call: finding the"
        " table's model, validating q and copying the pose out.  For many configurations"
        " use `fk_batch`.",
        "",
    ]

    # batched
    md += [
        "## Batched forward kinematics (tool0 poses)",
        "",
        "Nanoseconds per configuration (total time in brackets).  *numba* and *numpy* are"
        " `robokin.fk_batch(table, Q, backend=…)`; *Pinocchio loop* is"
        " `robokin.kinematics.fk_loop` (one `framesForwardKinematics` per row);"
        " *RTB* is the Robotics Toolbox's `DHRobot(...).ets().eval(Q)` built from the same"
        " table.  Max |ΔT| is each path's largest entry difference from the Pinocchio loop"
        " over the first 1000 configurations.",
        "",
    ]
    for name in ARMS:
        t = tables[name]
        md += [f"### {name} ({t.n} joints)", ""]
        rows = []
        for n, entry in fk[name]["sizes"].items():
            r = entry["race"]

            def cell(key: str, r: Race = r, n: int = n) -> str:
                m = r.median(key)
                return "—" if m is None else f"{m / n * 1e9:,.0f} ns ({fmt_time(m)})"

            rows.append(
                [
                    fmt_n(n),
                    cell("numba"),
                    cell("numpy"),
                    cell("pinocchio loop"),
                    cell("rtb"),
                    fmt_ratio(r.ratio("pinocchio loop", "numba")),
                    fmt_ratio(r.ratio("rtb", "numba")),
                    fmt_ratio(r.ratio("numpy", "numba")),
                ]
            )
        md += table_md(
            [
                "N",
                "numba",
                "numpy",
                "Pinocchio loop",
                "RTB",
                "loop / numba",
                "RTB / numba",
                "numpy / numba",
            ],
            rows,
        )
        errs = fk[name]["sizes"][sizes[0]]["errors"]
        md += [
            "",
            "Max |ΔT| vs the Pinocchio loop: "
            + ", ".join(f"{k} {v:.1e}" for k, v in errs.items())
            + ("" if "rtb" in errs else f"; RTB: {fk[name]['rtb_reason']}"),
            "",
        ]

    md += [
        f"### Positions and DH-entry Jacobian at N = {fmt_n(key_n)}",
        "",
        "`batch.positions_and_jacobian(table, Q)`: tool positions and d p / d (a, α, d, θ)"
        " of every joint, what the calibration evaluates.",
        "",
    ]
    rows = []
    for name in ARMS:
        r = jac[name]
        rows.append(
            [
                name,
                f"{r.median('numba') / key_n * 1e9:,.0f} ns",
                f"{r.median('numpy') / key_n * 1e9:,.0f} ns",
                fmt_ratio(r.ratio("numpy", "numba")),
            ]
        )
    md += table_md(
        ["arm", "numba per configuration", "numpy per configuration", "numpy / numba"], rows
    )
    md += [""]

    # calibration
    md += [
        "## Calibration (anthropomorphic, l1 l2 l3)",
        "",
        f"Synthetic measurements as `data/measurements.csv` (σ = {STUDY_NOISE} m per axis,"
        " true lengths of the reference study), N samples.  *calibrate* is"
        " `robokin.calibrate(table, measurements)` (Levenberg–Marquardt with the exact"
        " Jacobian, identifiability analysis and statistics included) on the default"
        " backend; *calibrate numpy* the same with `ROBOKIN_BACKEND=numpy`; *lstsq* the"
        " closed-form linear least squares (`numpy.linalg.lstsq` on p = l1·e_z + l2·u2(q)"
        " + l3·u3(q)), the floor; *fmin* the reference study's Nelder–Mead on the summed"
        " squared error (scipy's default tolerances; *fmin tight*: xtol 1e-10, ftol 1e-14,"
        " the tolerances at which it reaches the same optimum), both calling robokin's"
        " fastest `fk_batch` so that the comparison is of the method."
        f"  fmin is run up to N = {fmt_n(fmin_max)} only: it takes a few hundred full"
        " passes over the data, so at 10⁶ it would take most of this benchmark's budget"
        " (about ten times its 10⁵ time).",
        "",
    ]
    rows = []
    for n, entry in cal.items():
        r = entry["race"]
        agree = entry["agreement"]
        rows.append(
            [
                fmt_n(n),
                fmt_time(r.median("calibrate")),
                fmt_time(r.median("calibrate numpy")),
                fmt_time(r.median("lstsq")),
                fmt_time(r.median("fmin")),
                fmt_time(r.median("fmin tight")),
                fmt_ratio(r.ratio("calibrate", "lstsq")),
                fmt_ratio(r.ratio("fmin", "calibrate")),
                fmt_ratio(r.ratio("fmin tight", "calibrate")),
                ", ".join(f"{k} {v:.0e}" for k, v in agree.items()),
            ]
        )
    md += table_md(
        [
            "N",
            "calibrate",
            "calibrate numpy",
            "lstsq (floor)",
            "fmin",
            "fmin tight",
            "calibrate / floor",
            "fmin / calibrate",
            "fmin tight / calibrate",
            "max |Δl| vs calibrate [m]",
        ],
        rows,
    )
    md += [""]

    # memory
    md += [
        f"## Memory at N = {fmt_n(sizes[-1])}",
        "",
        "Peak memory allocated through numpy while the call runs (tracemalloc), against the"
        " size of the result.  The numpy backend works in chunks of"
        f" {batch.CHUNK} configurations, the numba one configuration by configuration.",
        "",
    ]
    n_last = sizes[-1]
    rows = [[k, f"{v:,.0f} MiB"] for k, v in memory.items()]
    rows.append(["(result of fk_batch: N × 4 × 4 doubles)", f"{n_last * 128 / 2**20:,.0f} MiB"])
    peak_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10
    rows.append(["(peak resident size of the whole benchmark process)", f"{peak_rss:,.0f} MiB"])
    md += table_md(["call", "peak"], rows)
    md += [""]

    # profiles
    anthropomorphic = robokin.load_table("anthropomorphic")
    m = simulate(anthropomorphic, key_n, STUDY_NOISE, STUDY_TRUTH, seed=7)
    md += [
        f"## Where the time goes: robokin.calibrate at N = {fmt_n(key_n)}",
        "",
        "cProfile, own time per function (the kernels are one call each; scipy's"
        " `_lmder` is MINPACK's Levenberg–Marquardt on the 3N × 3 Jacobian).",
        "",
    ]
    md += profile(lambda: robokin.calibrate(anthropomorphic, m))
    missed = [t for t in targets if t[2] == "MISS"]
    if missed:
        md += ["", "### Missed targets", ""]
        for what, value, _, how in missed:
            md += [f"- {what}: measured {value} ({how})."]
        for name in ARMS:  # a batched-FK target missed: where that arm's time goes
            if any("batched FK" in t[0] and f"({name})" in t[0] for t in missed):
                Q = random_configurations(tables[name], key_n)
                md += ["", f"fk_batch (numba) on {name} at N = {fmt_n(key_n)}:", ""]
                md += profile(lambda t=tables[name], Q=Q: batch.fk_batch(t, Q, backend="numba"))
        if any("calibration" in t[0] for t in missed):
            md += ["", "For the calibration, see the profile above: MINPACK's Levenberg–Marquardt"
                   " (`_lmder`) and scipy's copies of the 3N × 3 Jacobian are a fixed cost of"
                   " `least_squares`, next to the kernel's two evaluations."]  # fmt: skip
        if any("cold start" in t[0] for t in missed):
            md += ["", "`python -X importtime` of `robokin fk`, largest cumulative imports:", ""]
            md += import_times()
    md += [
        "",
        "## Notes",
        "",
        "- `robokin.calibrate` runs BLAS on one thread (threadpoolctl): its BLAS work is on"
        " 3N × p arrays of a few columns, memory-bound, and OpenBLAS's helper threads stall"
        " MINPACK on a busy machine; the lstsq floor runs with the default threads.",
        "- The numba kernels run on one thread (`nogil=True`, so callers may thread them);"
        " their time is bounded by `cos` and `sin` of each revolute joint (about half of it"
        " for the 3-joint arms), the rest is the DH update itself and writing the result.",
        "- The numpy backend is kept as the fallback (no numba, or `ROBOKIN_BACKEND=numpy`) and"
        " is tested against numba and Pinocchio to 1e-12.",
        "- Regenerate with `.venv/bin/python scripts/bench.py` (writes this file);"
        " `--quick` for a short run.",
        "",
    ]
    return "\n".join(md)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N ≤ 10⁴, fewer repeats")
    parser.add_argument(
        "--output",
        help="markdown file (default: docs/benchmarks.md for a full run, stdout only for --quick)",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="say what runs")
    args = parser.parse_args(argv)
    text = report(args)
    output = args.output or (None if args.quick else str(ROOT / "docs" / "benchmarks.md"))
    if output:
        atomic_write(output, text)
        print(f"wrote {output}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
