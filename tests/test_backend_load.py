"""numba's load off the calling path: the background loader, steady(), preload and the CLI's
early start (robokin/kinematics/backend.py; docs/speed.md, "No stalls")."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import robokin
import robokin.kinematics.backend as choice
import robokin.kinematics.batch as batch
from robokin.cli.common import preload_for

needs_numba = pytest.mark.skipif(not batch.numba_available(), reason="numba is not importable")

# A fresh process: numpy until LOAD_AFTER, then a background load while the calls go on
FRESH = r"""
import json, sys, threading
import numpy as np
import robokin.kinematics.backend as choice
import robokin.kinematics.batch as batch
from robokin.model.tables import load_table

choice.LOAD_AFTER = 2000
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
out["finders"] = [type(f).__name__ for f in sys.meta_path]
print(json.dumps(out))
"""


@needs_numba
def test_auto_loads_numba_on_a_background_thread_while_calls_run_numpy() -> None:
    env = {k: v for k, v in os.environ.items() if k != choice.BACKEND_ENV}
    done = subprocess.run([sys.executable, "-c", FRESH], capture_output=True, text=True,
                          timeout=300, env=env)  # fmt: skip
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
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
    # and left the interpreter as it found it: the switch interval, the import finders
    assert out["switch interval"] == 0.005 and "_Pacer" not in out["finders"]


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
