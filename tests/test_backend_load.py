"""numba's load off the calling path: the background loader, steady(), preload and the CLI's
early start (robokin/kinematics/backend.py; docs/speed.md, "No stalls")."""

from __future__ import annotations

import gc
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

import robokin
import robokin.kinematics.backend as choice
import robokin.kinematics.batch as batch
from robokin.cli.common import preload_for
from robokin.kinematics import aot
from robokin.kinematics._quiet_load import Pacer, no_collections, pacing, unpaced_compiles

needs_numba = pytest.mark.skipif(not batch.numba_available(), reason="numba is not importable")


@pytest.fixture(autouse=True)
def _numbas_own_load(monkeypatch: pytest.MonkeyPatch) -> None:
    """These tests are of numba's load, which a process without a build ahead of time does
    (robokin.kinematics.aot): the build is off for them and their fresh processes."""
    monkeypatch.setenv(aot.AOT_ENV, "0")


def _fresh(script: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """``script`` in a fresh interpreter under the default backend (``ROBOKIN_BACKEND``
    unset): its exit status and what it printed."""
    env = {k: v for k, v in os.environ.items() if k != choice.BACKEND_ENV}
    return subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True,
                          timeout=timeout, env=env)  # fmt: skip


def _fresh_json(script: str, timeout: float = 120) -> dict[str, Any]:
    """:func:`_fresh`, which must succeed, and the JSON it printed."""
    done = _fresh(script, timeout=timeout)
    assert done.returncode == 0, done.stderr
    out: dict[str, Any] = json.loads(done.stdout)
    return out


# A fresh process: numpy until LOAD_AFTER, then a background load while the calls go on
FRESH = r"""
import gc, json, sys, threading
import numpy as np
import robokin.kinematics.backend as choice
import robokin.kinematics.batch as batch
from robokin.model.tables import load_table

choice.LOAD_AFTER = 2000
collections_while_loading = []
gc.callbacks.append(lambda phase, info: phase == "start" and choice._loading()
                    and collections_while_loading.append(info["generation"]))
table = load_table("anthropomorphic")
Q = np.random.default_rng(4).uniform(-3.0, 3.0, size=(400, 3))
expected = batch.fk_batch(table, Q, backend="numpy")
out = {"numba before": "numba" in sys.modules}
batch.fk_batch(table, Q)  # 1200 joint-configurations
out["loader before"] = choice._loader is not None
batch.fk_batch(table, Q)  # 2400: past LOAD_AFTER, but the next call starts the load
first = batch.fk_batch(table, Q)
out["loader"] = choice._loader is not None and choice._loader.name
out["first ran numpy"] = bool(np.array_equal(first, expected))
out["loaded at once"] = batch.numba_loaded()
choice._loader.join()
out["numba after"] = "numba" in sys.modules
kernels = choice._module
out["signatures"] = {name: len(getattr(kernels, name).signatures) for name in (
    "fk", "joint_trig", "positions_jacobian", "positions_jacobian_contracted",
    "tool_positions", "residuals_jacobian", "residual_gram")}
import robokin.kinematics._numba_chain as chain_kernels
out["signatures"]["chain"] = len(chain_kernels.chain.signatures)
after = batch.fk_batch(table, Q)
out["loaded after"] = batch.numba_loaded()
out["difference"] = float(np.abs(after - expected).max())
out["threads"] = [t.name for t in threading.enumerate()]
out["switch interval"] = sys.getswitchinterval()
out["trace"] = repr(sys.gettrace())
out["collections while loading"] = collections_while_loading
out["collector on"] = gc.isenabled()
out["frozen"] = gc.get_freeze_count()
print(json.dumps(out))
"""


@needs_numba
def test_auto_loads_numba_on_a_background_thread_while_calls_run_numpy() -> None:
    out = _fresh_json(FRESH, timeout=300)
    assert not out["numba before"] and not out["loader before"]
    # the call past LOAD_AFTER started the load and did not wait for it: it ran numpy
    assert out["loader"] == "robokin-numba-load"
    assert out["first ran numpy"] and not out["loaded at once"]
    # the loader imported numba and loaded every kernel once, with the real calls' types
    assert out["numba after"]
    assert out["signatures"] == dict.fromkeys(out["signatures"], 1)
    # the first call after the load runs numba, equal to numpy's result
    assert out["loaded after"] and out["difference"] < 1e-12
    assert "robokin-numba-load" not in out["threads"]  # the loader has ended
    # no garbage collection ran during the load (a full one holds the GIL for as long as
    # it takes to scan every object); the collector is back on, and the objects the load
    # made are frozen, so that no later pass scans them either
    assert out["collections while loading"] == []
    assert out["collector on"] and out["frozen"] > 0
    # and left the interpreter as it found it: the switch interval, no trace function
    assert out["switch interval"] == 0.005 and out["trace"] == "None"


@needs_numba
def test_steady_keeps_the_backend_of_its_start_until_the_block_ends(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv(choice.BACKEND_ENV, raising=False)
    choice._numba_kernels()  # imported: a "load" that finishes at once
    monkeypatch.setattr(choice, "_kernels", None)
    monkeypatch.setattr(choice, "_numpy_work", 0)
    monkeypatch.setattr(choice, "LOAD_AFTER", 1000)
    with choice.steady():
        # past LOAD_AFTER the kernels are taken up, but the block keeps numpy
        assert [choice.resolve_backend(None, 300, 4) for _ in range(3)] == ["numpy"] * 3
        assert batch.numba_loaded()
        with choice.steady():  # a nested block keeps the outer one's
            assert choice.resolve_backend(None, 300, 4) == "numpy"
        assert choice.resolve_backend(None, 300, 4) == "numpy"
        assert choice.resolve_backend("numba", 300, 4) == "numba"  # asked for: given
    assert choice.resolve_backend(None, 300, 4) == "numba"
    with choice.steady():
        assert choice.resolve_backend(None, 1, 1) == "numba"
    monkeypatch.setenv(choice.BACKEND_ENV, "numpy")
    with choice.steady():
        assert choice.resolve_backend(None, 1, 1) == "numpy"  # the environment still wins


@needs_numba
def test_a_calibration_that_crosses_load_after_runs_one_backend_throughout(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import robokin.calibration.pipeline as calibration
    from robokin.calibration.simulation import simulate
    from robokin.model.tables import load_table

    monkeypatch.delenv(choice.BACKEND_ENV, raising=False)
    table = load_table("anthropomorphic")
    data = simulate(table, 2000, 0.001, {"l1": 1.1, "l2": 0.9}, seed=5)
    choice._numba_kernels()
    monkeypatch.setattr(choice, "_kernels", None)
    # the fit's own work (5 passes · 2000 · 3 joints · a fifth: 6000) would not pay for the
    # load, so it does not wait for it; with what the process did before, it crosses
    # LOAD_AFTER in the fit's first batches
    monkeypatch.setattr(choice, "_numpy_work", 6500)
    monkeypatch.setattr(choice, "LOAD_AFTER", 7000)
    monkeypatch.setenv(choice.BACKEND_ENV, "numpy")
    forced = calibration.calibrate(table, data, params=["l1", "l2", "l3"])
    monkeypatch.delenv(choice.BACKEND_ENV)
    held = calibration.calibrate(table, data, params=["l1", "l2", "l3"])
    assert batch.numba_loaded()  # taken up during the fit, for the calls after it
    # the fit started on numpy and stayed there: the same bits as numpy throughout
    for a, b in zip(held.params, forced.params, strict=True):
        assert a.estimate == b.estimate and a.std_error == b.std_error
    assert held.to_dict() == forced.to_dict()


@needs_numba
def test_a_fit_that_pays_for_the_load_alone_waits_for_it_and_runs_compiled(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import robokin.calibration.pipeline as calibration
    from robokin.calibration.simulation import simulate
    from robokin.model.tables import load_table

    table = load_table("anthropomorphic")
    data = simulate(table, 2000, 0.001, {"l1": 1.1, "l2": 0.9}, seed=5)
    monkeypatch.setenv(choice.BACKEND_ENV, "numba")
    compiled = calibration.calibrate(table, data, params=["l1", "l2", "l3"])
    monkeypatch.delenv(choice.BACKEND_ENV)
    monkeypatch.setattr(choice, "_kernels", None)
    monkeypatch.setattr(choice, "_loader", None)
    monkeypatch.setattr(choice, "_numpy_work", 0)
    monkeypatch.setattr(choice, "LOAD_AFTER", 1000)  # the fit's work alone: 6000
    waited = calibration.calibrate(table, data, params=["l1", "l2", "l3"])
    assert batch.numba_loaded()
    assert waited.to_dict() == compiled.to_dict()  # compiled from its first batch


def test_preload_does_nothing_when_numpy_is_asked_for(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(choice.BACKEND_ENV, "numpy")
    monkeypatch.setattr(choice, "_loader", None)
    monkeypatch.setattr(choice, "_numpy_work", 0)
    choice.preload()
    assert choice._loader is None and choice._numpy_work == 0


@needs_numba
@pytest.mark.parametrize("rows, starts", [(100, False), (600, True)])
def test_the_cli_starts_the_load_for_a_file_whose_fit_will_want_it(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, rows: int, starts: bool
) -> None:
    monkeypatch.delenv(choice.BACKEND_ENV, raising=False)
    path = tmp_path / "m.csv"
    body = "".join(f"{k * 1e-3:.6f},0.5,-0.25,0.1,0.2,0.3\n" for k in range(rows))
    path.write_text("q1,q2,q3,x,y,z\n" + body)
    choice._numba_kernels()
    monkeypatch.setattr(choice, "_kernels", None)
    monkeypatch.setattr(choice, "_loader", None)
    monkeypatch.setattr(choice, "_numpy_work", 0)
    monkeypatch.setattr(choice, "LOAD_AFTER", 1000)  # 600 rows × 3 joints pass it, 100 not
    preload_for(str(path), lambda markers, oriented: 3.0)
    assert (choice._loader is not None) is starts
    if starts:
        choice._loader.join()
        assert choice._numpy_work == 1000 and choice.resolve_backend(None, 1, 1) == "numba"
    else:
        assert choice._numpy_work == 0 and choice.resolve_backend(None, 1, 1) == "numpy"
    preload_for(str(tmp_path / "missing.csv"), lambda m, o: 3.0)  # the reader names it


@needs_numba
@pytest.mark.parametrize("params, starts", [(["dh"], False), (["dh", "world"], True),
                                            (["auto"], True)])  # fmt: skip
def test_the_cli_weighs_a_fit_before_reading_as_the_fit_does(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, params: list[str], starts: bool
) -> None:
    """The estimate before the read is the fit's own (calibration.start.work_per_sample):
    a set-up fitted takes the step chain, worth far more per sample than the DH kernels, so
    a file too small for a DH fit to load numba starts the load for it."""
    from robokin.calibration.options import CalibrationOptions
    from robokin.calibration.simulation import simulate
    from robokin.calibration.start import fit_work, work_per_sample
    from robokin.io.measurements import write_measurements

    monkeypatch.delenv(choice.BACKEND_ENV, raising=False)
    table = robokin.load_table("ur5")
    path = tmp_path / "m.csv"
    write_measurements(simulate(table, 200, 0.0, seed=1), path)
    per = work_per_sample(table, 1, False, params)
    options = CalibrationOptions.of(params=params)
    assert fit_work(table, robokin.read_measurements(path, table), options) == 200 * per
    choice._numba_kernels()
    monkeypatch.setattr(choice, "_kernels", None)
    monkeypatch.setattr(choice, "_loader", None)
    monkeypatch.setattr(choice, "_numpy_work", 0)
    monkeypatch.setattr(choice, "LOAD_AFTER", 200 * work_per_sample(table, 1, False, ["dh"]) * 2)
    preload_for(str(path), lambda markers, oriented: work_per_sample(table, markers, oriented,
                                                                     params))  # fmt: skip
    assert (choice._loader is not None) is starts
    if starts:
        choice._loader.join()


def test_the_header_gives_the_markers_and_orientations_before_the_read() -> None:
    from robokin.cli.common import _header_shape

    assert _header_shape(b"# a comment\n\nq1,q2,x1,y1,z1,x2,y2,z2,roll,pitch,yaw\n0,") == (2, True)
    assert _header_shape(b"index, q1, q2, X, Y, Z\n1,2") == (1, False)
    assert _header_shape(b"") == (1, False)


@needs_numba
def test_the_load_runs_warm_ups_registered_while_it_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(choice.BACKEND_ENV, raising=False)
    ran: list[str] = []

    def late() -> None:
        ran.append("late")

    def first() -> None:  # as a module imported during the load registers its own
        ran.append("first")
        choice.on_load(late)

    monkeypatch.setattr(choice, "_warmers", [first])
    monkeypatch.setattr(choice, "_kernels", None)
    monkeypatch.setattr(choice, "_loader", None)
    monkeypatch.setattr(choice, "_numpy_work", 0)
    choice.preload()
    assert choice._loader is not None
    choice._loader.join()
    assert ran == ["first", "late"]


# The load opens llvmlite's library itself, without the GIL: llvmlite must then use it
PREOPEN = r"""
import json, os, sys
from robokin.kinematics._quiet_load import llvmlite_library, preopen_llvmlite

handle = preopen_llvmlite()
out = {"imported before": "llvmlite.binding" in sys.modules, "handle": handle}
import llvmlite.binding.ffi as ffi

out["llvmlite's handle"] = ffi.lib._lib._handle
out["version"] = ffi.lib.LLVMPY_GetVersionInfo()  # a call through it works
with open("/proc/self/maps") as maps:
    out["mapped"] = sorted({line.split()[-1] for line in maps if "libllvmlite" in line})
out["expected"] = os.path.realpath(llvmlite_library())
print(json.dumps(out))
"""


@needs_numba
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/maps")
def test_the_library_opened_ahead_is_the_one_llvmlite_then_uses() -> None:
    done = subprocess.run([sys.executable, "-c", PREOPEN], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert not out["imported before"] and out["handle"]
    # the same handle: llvmlite's own dlopen found the library already loaded
    assert out["llvmlite's handle"] == out["handle"] and out["version"] > 0
    assert out["mapped"] == [out["expected"]]  # mapped once, from llvmlite's own file


# numba missing: the load fails quietly, the calls stay on numpy, nothing is left changed
NO_NUMBA = r"""
import gc, json, sys
sys.modules["numba"] = None  # an import of numba now raises ImportError
import numpy as np
import robokin.kinematics.backend as choice
import robokin.kinematics.batch as batch
from robokin.model.tables import load_table

choice.LOAD_AFTER = 1000
table = load_table("anthropomorphic")
Q = np.random.default_rng(2).uniform(-3.0, 3.0, size=(400, 3))
expected = batch.fk_batch(table, Q, backend="numpy")
same = [bool(np.array_equal(batch.fk_batch(table, Q), expected)) for _ in range(3)]
choice._loader.join()
same.append(bool(np.array_equal(batch.fk_batch(table, Q), expected)))
with open("/proc/self/maps") as maps:
    mapped = any("libllvmlite" in line for line in maps)
print(json.dumps({"same": same, "error": choice._kernels_error, "backend":
    choice.resolve_backend(None, 1, 1), "collector on": gc.isenabled(), "frozen":
    gc.get_freeze_count(), "llvmlite mapped": mapped, "interval": sys.getswitchinterval()}))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/maps")
def test_without_numba_the_load_fails_quietly_and_changes_nothing() -> None:
    out = _fresh_json(NO_NUMBA)
    assert out["same"] == [True] * 4 and out["error"] and out["backend"] == "numpy"
    # the collector back on with nothing frozen, llvmlite's library not opened
    assert out["collector on"] and out["frozen"] == 0 and not out["llvmlite mapped"]
    assert out["interval"] == 0.005


# A process may end at any point of the load (the loader is a daemon thread)
EXIT_MID_LOAD = r"""
import sys, time
import robokin.kinematics.batch as batch

batch.preload()
time.sleep(float(sys.argv[1]))
print("done")
"""


@needs_numba
@pytest.mark.parametrize("after", [0.0, 0.005, 0.05, 0.3])
def test_a_process_that_ends_during_the_load_ends_cleanly(after: float) -> None:
    done = _fresh(EXIT_MID_LOAD, str(after))
    assert (done.returncode, done.stdout, done.stderr) == (0, "done\n", "")


def test_pacing_pauses_the_thread_and_sets_its_trace_function_back() -> None:
    before = sys.gettrace()
    pacer = Pacer(0.0005, 0.0001)
    with pacing(pacer):
        assert sys.gettrace() is pacer
        deadline = time.perf_counter() + 5.0
        while pacer.pauses < 3 and time.perf_counter() < deadline:
            sum(abs(k) for k in range(1000))  # Python running, making calls
        assert pacer.pauses >= 3  # it paused, again and again, within a stretch of Python
        pacer.stop()
        sum(abs(k) for k in range(1000))  # the next call drops it: flat out from here
        assert sys.gettrace() is None and pacer.pauses <= pacer.pauses_at_stop + 1
    assert sys.gettrace() is before
    with pacing(None):  # the unpaced load: no trace function at all
        assert sys.gettrace() is before


# A large fit waits for a paced load under way: the load goes on unpaced
HURRY = r"""
import json, time
import robokin.kinematics.backend as choice
import robokin.kinematics.batch as batch

choice._start_load(paced=True)  # as "auto" starts it among calls
time.sleep(0.3)
pacer = choice._pacer
choice.load_for(2 * choice.LOAD_AFTER)
print(json.dumps({"paused before": pacer.pauses_at_stop, "after": pacer.pauses
    - pacer.pauses_at_stop, "loading": choice._loading(), "numba": batch.numba_loaded()
    or choice.resolve_backend(None, 1, 1) == "numba"}))
"""


@needs_numba
def test_a_fit_that_waits_for_a_paced_load_lets_it_run_unpaced() -> None:
    out = _fresh_json(HURRY)
    assert out["paused before"] > 0  # it was paced until the fit came
    assert out["after"] <= 1 and not out["loading"] and out["numba"]


def test_no_collections_pauses_the_collector_and_freezes_only_what_it_is_told_to() -> None:
    assert gc.isenabled()
    frozen = gc.get_freeze_count()
    with no_collections():
        assert not gc.isenabled()
    assert gc.isenabled() and gc.get_freeze_count() == frozen  # not kept: nothing frozen
    gc.disable()  # off already (as in a command): left off, nothing frozen even if kept
    try:
        with no_collections() as keep:
            keep()
        assert not gc.isenabled() and gc.get_freeze_count() == frozen
    finally:
        gc.enable()


# Cycles the load's freeze keeps are freed when the process exits (their finalisers run)
FREED_AT_EXIT = r"""
import gc
import robokin.kinematics.backend as choice
import robokin.kinematics.batch as batch


class Finalised:
    def __del__(self):
        print("freed", flush=True)


cycle = [Finalised()]
cycle.append(cycle)
batch.preload()
choice._loader.join()
del cycle  # garbage now, but frozen with everything else at the load's end
gc.collect()
print("kept", gc.get_freeze_count() > 0, flush=True)
"""


@needs_numba
def test_what_the_load_froze_is_freed_when_the_process_exits() -> None:
    done = _fresh(FREED_AT_EXIT)
    assert (done.returncode, done.stdout, done.stderr) == (0, "kept True\nfreed\n", "")


@needs_numba
def test_a_compile_during_the_load_stops_its_pacing_and_a_loaded_kernel_does_not() -> None:
    import numba

    @numba.njit(nogil=True)
    def twice(x: float) -> float:
        return 2.0 * x

    compiling = Pacer(0.001, 0.001)
    with unpaced_compiles(compiling):
        assert twice(1.5) == 3.0  # compiled here: a cache miss, as after an install
    assert compiling.stopped
    loaded = Pacer(0.001, 0.001)
    with unpaced_compiles(loaded):
        assert twice(2.5) == 5.0  # its machine code is there: nothing compiles
    assert not loaded.stopped
    with unpaced_compiles(None):  # an unpaced load: nothing to stop
        assert twice(0.5) == 1.0
