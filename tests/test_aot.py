"""The kernels built ahead of time (robokin/aot; docs/speed.md, "Compiled kernels ahead of
time"): every export gives numba's own kernel's results to the bit, releases the GIL, and is
used only where it was built from the current source; other argument types run numba's
kernel; a process running them never imports numba.  ``./scripts/test`` builds them first
(``python -m robokin.kinematics.aot``): without a build these tests fail, they do not skip."""

from __future__ import annotations

import copy
import importlib
import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_serial import _setup

import robokin
from robokin.calibration.report import numbers
from robokin.calibration.residuals import Residuals
from robokin.calibration.simulation import simulate
from robokin.io import csv_block
from robokin.io.measurements import read_measurements, write_measurements
from robokin.kinematics import aot, backend, serial
from robokin.kinematics.aot import calls

BUILT = aot.built()


def _fresh(script: str, *args: str, **env: str) -> subprocess.CompletedProcess[str]:
    """``script`` with ``args`` in a fresh interpreter, the build and backend as by default
    unless ``env`` sets them."""
    environ = {k: v for k, v in os.environ.items() if k not in (aot.AOT_ENV, aot.DIR_ENV)}
    environ.pop(backend.BACKEND_ENV, None)
    return subprocess.run([sys.executable, "-c", script, *args], capture_output=True,
                          text=True, timeout=300, env={**environ, **env})  # fmt: skip


def test_the_build_is_there_and_current() -> None:
    assert BUILT is not None, "no current build: run python -m robokin.kinematics.aot"
    assert set(BUILT) == set(aot.KERNELS)
    for name, entries in aot.KERNELS.items():
        for entry in entries:
            assert getattr(BUILT[name], entry).variants, f"{name}.{entry} has no export"
    done = subprocess.run([sys.executable, "-m", "robokin.kinematics.aot", "--check"],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 0 and "current build" in done.stdout


def _bits(value: object) -> object:
    if isinstance(value, np.ndarray):
        return (value.dtype.str, value.shape, value.tobytes())
    if isinstance(value, tuple):
        return tuple(map(_bits, value))
    return value


def _workload(tmp_path: Path) -> None:
    """The real calls: every warm-up (the build's own types), then larger batches of the DH
    kernels, a calibration on the step kernels, and IK through the chain and UR kernels."""
    from robokin.kinematics.batch import fk_batch

    backend.warm_up()
    rng = np.random.default_rng(3)
    for arm in ("anthropomorphic", "rrrr", "prp"):
        table = robokin.load_table(arm)
        Q = rng.uniform(-3.0, 3.0, size=(3000, table.n))
        fk_batch(table, Q, backend="numba")
        fk_batch(table, Q, frames=True, backend="numba")
    ur5 = robokin.load_table("ur5")
    Q = rng.uniform(-3.0, 3.0, size=(300, 6))
    T = fk_batch(ur5, Q, backend="numpy")
    robokin.ik(ur5, T)
    robokin.ik(ur5, T[:, :3, 3], start=Q + 0.05)
    for case in ("ur5 two markers", "ur5_robot.urdf placement,world,marker"):
        model, data, v = _setup(case, tmp_path, 3000)
        res = Residuals(model, data, 2.0, 1.0)
        res.normal(v)
        res.raw(v)
        plain = serial.pack(model.chain, model.values(None)[0])  # a large set's "before"
        kernels = serial.compiled_steps(len(data.q), data.q.shape[1])
        trig = serial.turn_trig(kernels, plain, data.q)
        serial.frame_moments(kernels, plain, data.q, trig, data.points)
    m = simulate(ur5, 3000, 1e-4, seed=5, markers=np.array([[0.03, -0.02, 0.08]]))
    write_measurements(m, tmp_path / "m.csv")  # (one thread: the test's copies see one call)
    assert np.array_equal(read_measurements(tmp_path / "m.csv", ur5).q, m.q)
    vectors = rng.normal(size=(2 * numbers.COMPILED_FROM, 3))  # a large file's report
    assert np.array_equal(numbers.lengths(vectors), np.linalg.norm(vectors, axis=1))
    numbers.column_counts(vectors, -1.0, 1.0, 40)


def test_every_export_gives_numbas_own_results_to_the_bit(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert BUILT is not None
    made: list[tuple[calls.Kernel, tuple[Any, ...], tuple[Any, ...], object]] = []
    real_call = calls.Kernel.__call__

    def recorded(self: calls.Kernel, *args: object) -> object:
        before = copy.deepcopy(args)
        result = real_call(self, *args)
        chosen = self._chosen[tuple(map(calls.kind, args))]
        assert any(chosen is f for f, _ in self.variants), f"{self.__name__}: no export"
        made.append((self, before, copy.deepcopy(args), copy.deepcopy(result)))
        return result

    monkeypatch.setattr(calls.Kernel, "__call__", recorded)
    monkeypatch.setattr(csv_block, "SPLIT_FROM", 1 << 60)  # one call per read, on this thread
    monkeypatch.setenv(backend.BACKEND_ENV, "numba")
    _workload(tmp_path)
    called = {(k.module, k.__name__) for k, *_ in made}
    every = {(name, entry) for name, entries in aot.KERNELS.items() for entry in entries}
    assert called == every
    for kernel, before, after, result in made:
        jit = getattr(importlib.import_module(kernel.module), kernel.__name__)
        args = copy.deepcopy(before)
        again = jit(*args)
        where = f"{kernel.module}.{kernel.__name__}"
        assert _bits(again) == _bits(result), where
        assert list(map(_bits, args)) == list(map(_bits, after)), where


def test_the_built_parser_reads_a_file_on_two_threads_as_polars_does(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ur5 = robokin.load_table("ur5")
    m = simulate(ur5, 20000, 1e-4, seed=6, markers=np.array([[0.03, -0.02, 0.08]]))
    path = tmp_path / "m.csv"
    write_measurements(m, path)
    assert path.stat().st_size > csv_block.SPLIT_FROM  # two slices, on two threads
    assert csv_block._compiled_kernels() is not None
    built = read_measurements(path, ur5)
    monkeypatch.setattr(csv_block, "_compiled_kernels", lambda: None)
    other = read_measurements(path, ur5)
    assert np.array_equal(built.q, other.q) and np.array_equal(built.x, other.x)
    assert np.array_equal(built.q, m.q)


def test_an_export_releases_the_gil_while_it_runs() -> None:
    # A thread runs a long export; meanwhile this thread runs a short Python loop.  Held,
    # the GIL would let the loop run only after the export has returned.
    assert BUILT is not None
    kernels = BUILT["robokin.kinematics._numba_steps"]
    rng = np.random.default_rng(0)
    Q = rng.uniform(-3.0, 3.0, size=(2_000_000, 6))
    joints, scales = np.arange(6, dtype=np.int64), np.ones(6)
    out = np.empty((len(Q), 6, 2))
    started, done = threading.Event(), threading.Event()

    def run() -> None:
        started.set()
        for _ in range(3):
            kernels.turn_trig(Q, joints, scales, out)
        done.set()

    worker = threading.Thread(target=run)
    worker.start()
    started.wait()
    total = 0
    for k in range(200_000):
        total += k
    finished_first = done.is_set()
    worker.join()
    assert not finished_first
    assert np.array_equal(out[:, :, 0], np.cos(Q)) and np.array_equal(out[:, :, 1], np.sin(Q))


def test_other_argument_types_run_numbas_kernel_with_the_same_results() -> None:
    assert BUILT is not None
    kernel = BUILT["robokin.kinematics._numba_steps"].turn_trig
    rng = np.random.default_rng(1)
    wide = rng.uniform(-3.0, 3.0, size=(50, 12))
    Q = wide[:, ::2]  # not contiguous: no export was built for it
    joints, scales = np.arange(6, dtype=np.int64), np.full(6, 0.5)
    out = np.empty((50, 6, 2))
    kernel(Q, joints, scales, out)
    chosen = kernel._chosen[tuple(map(calls.kind, (Q, joints, scales, out)))]
    assert all(chosen is not f for f, _ in kernel.variants)  # numba's own kernel
    expected = np.empty_like(out)
    kernel(np.ascontiguousarray(Q), joints, scales, expected)  # the export
    assert np.array_equal(out, expected)
    # an unaligned array (numba types it apart) goes to numba's kernel too
    raw = np.zeros(Q.size * 8 + 1, dtype=np.uint8)
    unaligned = np.frombuffer(raw.data, dtype=np.float64, count=Q.size, offset=1).reshape(Q.shape)
    unaligned[:] = Q
    assert not unaligned.flags.aligned and calls.kind(unaligned) is None
    again = np.empty_like(out)
    kernel(unaligned, joints, scales, again)
    assert np.array_equal(again, expected)


def test_a_read_only_array_goes_to_an_export_for_read_only_and_not_the_reverse() -> None:
    writable = ("<f8", 2, "C", True)
    read_only = ("<f8", 2, "C", False)
    assert calls.accepts(("<f8", 2, "A", False), writable)
    assert calls.accepts(read_only, writable)
    assert not calls.accepts(writable, read_only)
    assert not calls.accepts(("<f8", 2, "F", True), writable)
    assert not calls.accepts(("<f4", 2, "C", True), writable)
    assert calls.accepts(("t", writable, "f"), ("t", writable, "f"))
    assert not calls.accepts(("t", writable, "f"), ("t", writable))


RUNS = r"""
import json, sys
import numpy as np
import robokin
from robokin.kinematics import aot
from robokin.kinematics.batch import fk_batch
table = robokin.load_table("ur5")
Q = np.random.default_rng(2).uniform(-3.0, 3.0, size=(20000, 6))
T = fk_batch(table, Q)
q = robokin.ik(table, T[:200]).q
print(json.dumps({"built": aot.built() is not None, "numba": "numba" in sys.modules,
                  "sum": float(T.sum()), "q": float(np.abs(q).sum())}))
"""


def test_a_process_running_the_build_never_imports_numba_and_agrees_with_one_without() -> None:
    runs = {}
    for setting in ("1", "0"):
        done = _fresh(RUNS, ROBOKIN_AOT=setting, ROBOKIN_BACKEND="numba")
        assert done.returncode == 0, done.stderr
        runs[setting] = json.loads(done.stdout)
    assert runs["1"]["built"] and not runs["1"]["numba"]
    assert not runs["0"]["built"] and runs["0"]["numba"]
    assert runs["1"]["sum"] == runs["0"]["sum"] and runs["1"]["q"] == runs["0"]["q"]


def test_the_cli_calibrates_on_the_build_without_numba(tmp_path: Path) -> None:
    data = tmp_path / "m.csv"
    simulate = [sys.executable, "-m", "robokin", "simulate", "ur5", "-n", "60000", "--noise",
                "0.00005", "--seed", "3", "-o", str(data)]  # fmt: skip
    assert subprocess.run(simulate, capture_output=True, timeout=300).returncode == 0
    script = (  # (main given its words returns: the console script's own ends the process)
        "import sys\n"
        "from robokin.cli import main\n"
        "argv = ['calibrate', 'ur5', sys.argv[1], '--params', 'dh,world,marker',"
        " '--out-dir', sys.argv[2], '-q']\n"
        "assert main(argv) == 0\n"
        "print('numba' in sys.modules)\n"
    )
    done = _fresh(script, str(data), str(tmp_path / "out"))
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "False"
    assert (tmp_path / "out" / "ur5_calibrated.urdf").is_file()


def _copy_build(tmp_path: Path) -> Path:
    source = next(d for d in aot.directories() if (d / aot.MANIFEST).is_file())
    target = tmp_path / "build"
    shutil.copytree(source, target, ignore=shutil.ignore_patterns(".build-*"))
    return target


def test_a_build_of_other_source_is_not_used(tmp_path: Path) -> None:
    target = _copy_build(tmp_path)
    probe = "from robokin.kinematics import aot; print(aot.built() is not None)"
    done = _fresh(probe, ROBOKIN_AOT_DIR=str(target))
    assert done.stdout.strip() == "True", done.stderr
    manifest = json.loads((target / aot.MANIFEST).read_text())
    manifest["key"] = "0" * 16  # as made from other kernels' source
    (target / aot.MANIFEST).write_text(json.dumps(manifest))
    done = _fresh(probe, ROBOKIN_AOT_DIR=str(target))
    assert done.stdout.strip() == "False", done.stderr
    (target / aot.MANIFEST).unlink()
    done = _fresh(probe, ROBOKIN_AOT_DIR=str(target))
    assert done.stdout.strip() == "False", done.stderr


def test_the_source_key_follows_every_kernel_modules_text(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    key = aot.source_key()
    assert len(key) == 16 and key == aot.source_key()
    real = aot.source_path
    for name in (*aot.KERNELS, *aot.CALLERS):
        edited = tmp_path / f"{name}.py"
        edited.write_bytes(real(name).read_bytes() + b"\n")
        monkeypatch.setattr(aot, "source_path",
                            lambda n, e=edited, m=name: e if n == m else real(n))  # fmt: skip
        assert aot.source_key() != key, name
        monkeypatch.setattr(aot, "source_path", real)


def test_aot_off_gives_the_modules_themselves(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(aot.AOT_ENV, "0")
    assert aot.built() is None
    assert aot.module("robokin.kinematics._numba_steps") is importlib.import_module(
        "robokin.kinematics._numba_steps"
    )
