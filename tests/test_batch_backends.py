"""The two backends of the batched kinematics: numba and numpy, against each other and Pinocchio.

Every check runs on both backends, forced with ``backend=``; numba-only checks are skipped when
numba cannot be imported (the numpy fallback is then what runs everywhere).
"""

from __future__ import annotations

import collections
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from batch_checks import BACKENDS, check_derivatives, pinocchio_frames
from dh_reference import BUILTINS, Arm, arm_toml, arms, random_arm, random_q
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import robokin.kinematics.backend as choice
import robokin.kinematics.batch as batch
from robokin.errors import RobokinError
from robokin.kinematics import aot
from robokin.kinematics.aot import calls
from robokin.kinematics.batch import fk_batch, positions_and_jacobian, resolve_backend
from robokin.model.tables import load_table, parse_table

PUMA = Path(__file__).resolve().parents[1] / "data" / "puma560.toml"
needs_numba = pytest.mark.skipif(not batch.numba_available(), reason="numba is not importable")
FEW = settings(
    derandomize=True, deadline=None, max_examples=25, suppress_health_check=[HealthCheck.too_slow]
)


@needs_numba
@FEW
@given(arms(), st.integers(0, 2**32 - 1))
def test_backends_agree_with_each_other_and_with_pinocchio(arm: Arm, seed: int) -> None:
    table = parse_table(arm_toml(arm))
    Q = random_q(arm, np.random.default_rng(seed), 5)
    frames = {b: fk_batch(table, Q, frames=True, backend=b) for b in BACKENDS}
    for k, q in enumerate(Q):
        reference = pinocchio_frames(table, q)
        for b in BACKENDS:
            np.testing.assert_allclose(frames[b][k], reference, rtol=0, atol=1e-12, err_msg=b)
    np.testing.assert_allclose(frames["numba"], frames["numpy"], rtol=0, atol=1e-12)
    for b in BACKENDS:
        np.testing.assert_array_equal(fk_batch(table, Q, backend=b), frames[b][:, -1])
    # the derivatives too, with and without a contraction
    contract = np.random.default_rng(seed).normal(size=(table.n, 4, 2))
    for c in (None, contract):
        numba_out = positions_and_jacobian(table, Q, contract=c, backend="numba")
        numpy_out = positions_and_jacobian(table, Q, contract=c, backend="numpy")
        for x, y in zip(numba_out, numpy_out, strict=True):
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)
    np.testing.assert_allclose(numba_out[0], frames["numpy"][:, -1, :3, 3], rtol=0, atol=1e-12)


def test_the_puma_table_has_the_standard_dh_of_the_puma_560() -> None:
    table = load_table(PUMA)
    rows = table.rows()
    assert (table.n, table.convention) == (6, "standard")
    assert [r.a for r in rows] == [0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0]
    assert [r.d for r in rows] == [0.67183, 0.0, 0.15005, 0.4318, 0.0, 0.0]
    halves = [r.alpha / (math.pi / 2) for r in rows]
    np.testing.assert_allclose(halves, [1, 0, -1, 1, -1, 0], atol=1e-15)
    # at q = 0 the upper arm and the elbow offset reach along x0, the shoulder offset is
    # along -y0, the forearm points up from the shoulder, and the tool is aligned with base
    T = fk_batch(table, np.zeros((1, 6)))[0]
    np.testing.assert_allclose(T[:3, 3], [0.4318 + 0.0203, -0.15005, 0.67183 + 0.4318],
                               rtol=0, atol=1e-12)  # fmt: skip
    np.testing.assert_allclose(T[:3, :3], np.eye(3), rtol=0, atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("convention", ["standard", "modified"])
def test_jacobian_matches_finite_differences(backend: str, convention: str) -> None:
    if backend == "numba" and not batch.numba_available():
        pytest.skip("numba is not importable")
    rng = np.random.default_rng(21 if convention == "standard" else 23)
    arm = random_arm(rng, 6, convention, base_pitch=None, tool_pitch=-math.pi / 2)
    assert {r.type for r in arm.rows} == {"revolute", "prismatic"}  # both joint types
    check_derivatives(parse_table(arm_toml(arm)), random_q(arm, rng, 7), backend)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("convention", ["standard", "modified"])
def test_precomputed_joint_trig_gives_the_same_derivatives(backend: str, convention: str) -> None:
    if backend == "numba" and not batch.numba_available():
        pytest.skip("numba is not importable")
    rng = np.random.default_rng(31)
    arm = random_arm(rng, 5, convention, base_pitch=None, tool_pitch=None)
    table = parse_table(arm_toml(arm))
    assert any(r.theta != 0.0 for r in arm.rows)  # cos(q + theta) by the addition formula
    Q = random_q(arm, rng, 40)
    trig = batch.joint_trig(table, Q, backend=backend)
    revolute = np.array([r.type == "revolute" for r in arm.rows])
    np.testing.assert_allclose(trig[:, revolute, 0], np.cos(Q[:, revolute]), atol=1e-15)
    np.testing.assert_allclose(trig[:, revolute, 1], np.sin(Q[:, revolute]), atol=1e-15)
    contract = rng.normal(size=(table.n, 4, 3))
    for c in (None, contract):
        plain = positions_and_jacobian(table, Q, contract=c, backend=backend)
        given = positions_and_jacobian(table, Q, contract=c, backend=backend, trig=trig)
        for x, y in zip(plain, given, strict=True):
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-13)
    with pytest.raises(RobokinError, match=r"trig must be \(40, 5, 2\)"):
        positions_and_jacobian(table, Q, backend=backend, trig=trig[:-1])


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("offset", [-1, 0, 1])
def test_chunk_boundaries_change_nothing(backend: str, offset: int) -> None:
    if backend == "numba" and not batch.numba_available():
        pytest.skip("numba is not importable")
    table = load_table("rrrr").with_offset_xyz("tool", 0, 0.1)
    N = batch.CHUNK + offset
    Q = random_q(BUILTINS["rrrr"], np.random.default_rng(offset + 2), N)
    T = fk_batch(table, Q, backend=backend)
    F = fk_batch(table, Q, frames=True, backend=backend)
    p, J, J_tool = positions_and_jacobian(table, Q, backend=backend)
    contract = np.zeros((4, 4, 2))
    contract[1, 0, 0] = contract[3, 0, 1] = 1.0
    _, J_c, _ = positions_and_jacobian(table, Q, contract=contract, backend=backend)
    assert T.shape == (N, 4, 4) and F.shape == (N, 6, 4, 4) and J_c.shape == (N, 3, 2)
    # the rows either side of the chunk boundary, and the last one, are each right
    for k in sorted({0, batch.CHUNK - 2, batch.CHUNK - 1, batch.CHUNK, N - 1} & set(range(N))):
        one = Q[k : k + 1]
        np.testing.assert_allclose(F[k], pinocchio_frames(table, Q[k]), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(T[k], F[k, -1])
        single = positions_and_jacobian(table, one, backend=backend)
        for whole, alone in zip((p, J, J_tool), single, strict=True):
            np.testing.assert_array_equal(whole[k], alone[0])
        np.testing.assert_array_equal(
            J_c[k], positions_and_jacobian(table, one, contract=contract, backend=backend)[1][0]
        )
    # fk_batch's numba kernel takes cos and sin from its own vectorised polynomial, the
    # Jacobian's from libm: the two may differ in the last bit
    np.testing.assert_allclose(p, T[:, :3, 3], rtol=0, atol=1e-14)
    np.testing.assert_allclose(J_c, np.einsum("nxie,iep->nxp", J, contract), atol=1e-15)


@pytest.mark.parametrize("backend", BACKENDS)
def test_empty_and_single_batches(backend: str) -> None:
    table = load_table("prp")
    n = table.n
    assert fk_batch(table, np.zeros((0, n)), backend=backend).shape == (0, 4, 4)
    assert fk_batch(table, np.zeros((0, n)), frames=True, backend=backend).shape == (0, n + 2, 4, 4)
    p, J, J_tool = positions_and_jacobian(table, np.zeros((0, n)), backend=backend)
    assert (p.shape, J.shape, J_tool.shape) == ((0, 3), (0, 3, n, 4), (0, 3, 3))
    _, J_c, _ = positions_and_jacobian(table, np.zeros((0, n)), contract=np.zeros((n, 4, 5)),
                                       backend=backend)  # fmt: skip
    assert J_c.shape == (0, 3, 5)
    q = np.array([[0.5, 1.0, 0.25]])
    np.testing.assert_allclose(fk_batch(table, q, backend=backend)[0],
                               pinocchio_frames(table, q[0])[-1], rtol=0, atol=1e-12)  # fmt: skip
    # a Fortran-ordered or integer array is the same configurations
    Q = np.asfortranarray(random_q(BUILTINS["prp"], np.random.default_rng(0), 9))
    C_order = np.ascontiguousarray(Q)
    np.testing.assert_array_equal(fk_batch(table, Q, backend=backend),
                                  fk_batch(table, C_order, backend=backend))  # fmt: skip
    np.testing.assert_array_equal(fk_batch(table, [[0, 1, 0]], backend=backend),
                                  fk_batch(table, [[0.0, 1.0, 0.0]], backend=backend))  # fmt: skip


@pytest.mark.parametrize("backend", BACKENDS)
def test_wrong_shapes_are_robokin_errors(backend: str) -> None:
    table = load_table("rrrr")
    for Q in (np.zeros((5, 3)), np.zeros((5, 5)), np.zeros(4), np.zeros((2, 4, 1))):
        with pytest.raises(RobokinError, match=r"\(N, 4\)") as info:
            fk_batch(table, Q, backend=backend)
        assert info.value.value == Q.shape
        with pytest.raises(RobokinError, match=r"\(N, 4\)"):
            fk_batch(table, Q, frames=True, backend=backend)
        with pytest.raises(RobokinError, match=r"\(N, 4\)"):
            positions_and_jacobian(table, Q, backend=backend)
    with pytest.raises(RobokinError, match=r"contract must be \(4, 4, p\)"):
        positions_and_jacobian(table, np.zeros((2, 4)), contract=np.zeros((3, 4, 2)),
                               backend=backend)  # fmt: skip


def test_backend_choice_argument_environment_and_auto(monkeypatch: pytest.MonkeyPatch) -> None:
    table = load_table("rrrr")
    monkeypatch.delenv(batch.BACKEND_ENV, raising=False)
    assert resolve_backend("numpy") == "numpy"
    monkeypatch.setenv(batch.BACKEND_ENV, "numpy")
    assert resolve_backend(None, 10**6) == "numpy"
    if batch.numba_available():  # without numba, the test above runs in a child process
        assert resolve_backend("numba") == "numba"
        assert resolve_backend("numba", 10**6) == "numba"  # the argument wins
    monkeypatch.setenv(batch.BACKEND_ENV, "fortran")
    with pytest.raises(RobokinError, match="ROBOKIN_BACKEND must be one of auto, numba, numpy"):
        fk_batch(table, np.zeros((1, 4)))
    with pytest.raises(RobokinError, match="backend must be one of") as info:
        fk_batch(table, np.zeros((1, 4)), backend="gpu")
    assert info.value.value == "gpu"


@needs_numba
def test_auto_runs_numpy_until_its_work_would_have_paid_for_loading_numba(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv(batch.BACKEND_ENV, raising=False)
    monkeypatch.setenv(aot.AOT_ENV, "0")  # numba's own load, as without a build
    kernels = choice._numba_kernels()
    monkeypatch.setattr(choice, "_kernels", None)  # as in a fresh process
    monkeypatch.setattr(choice, "_numpy_work", 0)
    monkeypatch.setattr(choice, "LOAD_AFTER", 1000)
    # 3 batches of 100 configurations of 4 joints: 400, 800, 1200 joint-configurations
    assert [resolve_backend(None, 100, 4) for _ in range(3)] == ["numpy"] * 3
    assert choice._numpy_work == 1200 and not batch.numba_loaded()
    # past LOAD_AFTER the kernels are loaded, and from then on every batch runs them
    assert resolve_backend(None, 100, 4) == "numba" and choice._kernels is kernels
    assert resolve_backend(None, 1, 1) == "numba" and choice._numpy_work == 1200
    # an "auto" call through the API counts its configurations times its joints
    monkeypatch.setattr(choice, "_kernels", None)
    monkeypatch.setattr(choice, "_numpy_work", 0)
    fk_batch(load_table("rrrr"), np.zeros((7, 4)))
    batch.joint_trig(load_table("prp"), np.zeros((5, 3)))
    positions_and_jacobian(load_table("anthropomorphic"), np.zeros((2, 3)))
    # (the calibration's kernels count a fifth: numba saves them little;
    # robokin/kinematics/batch.py)
    assert choice._numpy_work == pytest.approx(7 * 4 + batch.FIT_WEIGHT * 5 * 3 + 2 * 3)


@needs_numba
@pytest.mark.parametrize("n, loads", [(300, False), (3000, True)])
def test_a_fit_loads_numba_up_front_only_when_its_passes_would_pay_for_it(
    monkeypatch: pytest.MonkeyPatch, n: int, loads: bool
) -> None:
    import robokin.calibration.pipeline as calibration
    from robokin.calibration.simulation import simulate

    monkeypatch.delenv(batch.BACKEND_ENV, raising=False)
    monkeypatch.setenv(aot.AOT_ENV, "0")  # numba's own load, as without a build
    table = load_table("anthropomorphic")
    data = simulate(table, n, 0.001, {"l1": 1.1, "l2": 0.9, "l3": 1.05}, seed=3)
    kernels = choice._numba_kernels()
    monkeypatch.setattr(choice, "_kernels", None)  # as in a fresh process
    monkeypatch.setattr(choice, "_numpy_work", 0)
    # 5 passes x n samples x 3 joints x the fit's weight: 900 for 300 samples, 9000 for 3000
    monkeypatch.setattr(choice, "LOAD_AFTER", 5000)
    result = calibration.calibrate(table, data)
    assert batch.numba_loaded() is loads
    assert choice._kernels is (kernels if loads else None)
    assert {p.name: p.estimate for p in result.params}["l2"] == pytest.approx(0.9, abs=0.01)


def test_threads_come_from_the_environment_or_the_cores(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(batch.THREADS_ENV, "3")
    assert batch.threads() == 3
    monkeypatch.delenv(batch.THREADS_ENV)
    assert 1 <= batch.threads() <= (os.cpu_count() or 1)
    for bad in ("0", "-2", "two", "1.5"):
        monkeypatch.setenv(batch.THREADS_ENV, bad)
        with pytest.raises(RobokinError, match="ROBOKIN_THREADS must be a positive integer"):
            batch.threads()


@needs_numba
@pytest.mark.parametrize("count", [2, 3])
def test_threaded_slices_give_the_single_thread_result(
    monkeypatch: pytest.MonkeyPatch, count: int
) -> None:
    table = load_table("rrrr").with_offset_xyz("tool", 2, 0.05)
    N = 1001  # not a multiple of the thread count: the slices differ in length
    Q = random_q(BUILTINS["rrrr"], np.random.default_rng(count), N)
    contract = np.random.default_rng(5).normal(size=(4, 4, 2))

    def everything() -> list[np.ndarray]:
        trig = batch.joint_trig(table, Q, backend="numba")
        return [
            fk_batch(table, Q, backend="numba"),
            fk_batch(table, Q, frames=True, backend="numba"),
            trig,
            *positions_and_jacobian(table, Q, backend="numba"),
            *positions_and_jacobian(table, Q, contract=contract, backend="numba", trig=trig),
        ]

    monkeypatch.setenv(batch.THREADS_ENV, "1")
    alone = everything()
    monkeypatch.setenv(batch.THREADS_ENV, str(count))
    monkeypatch.setattr(choice, "PARALLEL_MIN", 100)
    monkeypatch.setattr(choice, "_pool", None)
    split = everything()
    assert choice._pool is not None and choice._pool[1] == count - 1  # the helpers did run
    for whole, parts in zip(alone, split, strict=True):
        np.testing.assert_array_equal(parts, whole)
    # and the poses are Pinocchio's, every 50th row and the last (slices are 42 rows or fewer)
    for k in [*range(0, N, 50), N - 1]:
        np.testing.assert_allclose(split[1][k], pinocchio_frames(table, Q[k]), rtol=0, atol=1e-12)


# A child process in which numba cannot be imported: a finder ahead of all others refuses it.
NO_NUMBA = r"""
import json, logging, os, sys

class NoNumba:
    def find_spec(self, name, path=None, target=None):
        if name == "numba" or name.startswith("numba."):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

sys.meta_path.insert(0, NoNumba())
import numpy as np
import robokin.kinematics.backend as choice
import robokin.kinematics.batch as batch
from robokin.errors import RobokinError
from robokin.model.tables import load_table

said = []
handler = logging.Handler(logging.DEBUG)
handler.emit = lambda record: said.append([record.levelname, record.getMessage()])
logging.getLogger("robokin.kinematics.backend").addHandler(handler)
logging.getLogger("robokin.kinematics.backend").setLevel(logging.DEBUG)
table = load_table("anthropomorphic")
Q = np.random.default_rng(6).uniform(-3.0, 3.0, size=(50, 3))
expected = batch.fk_batch(table, Q, backend="numpy")
import robokin.kinematics.backend as choice
choice.LOAD_AFTER = 0  # "auto" would load numba now
out = {"auto": bool(np.array_equal(batch.fk_batch(table, Q), expected))}
out["auto jacobian"] = batch.positions_and_jacobian(table, Q)[0].shape == (50, 3)
for how in ("argument", "environment"):
    try:
        if how == "argument":
            batch.fk_batch(table, Q, backend="numba")
        else:
            os.environ[batch.BACKEND_ENV] = "numba"
            batch.positions_and_jacobian(table, Q)
    except RobokinError as exc:
        out[how] = [str(exc), exc.value]
out["available"] = batch.numba_available()
out["said"] = said
out["numba imported"] = "numba" in sys.modules
print(json.dumps(out))
"""


def test_without_numba_auto_runs_numpy_and_numba_is_refused() -> None:
    # (no build ahead of time either: one needs numba to be made)
    env = {**os.environ, aot.AOT_ENV: "0"}
    done = subprocess.run([sys.executable, "-c", NO_NUMBA], capture_output=True, text=True,
                          timeout=120, env=env)  # fmt: skip
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    # "auto" runs numpy, with the same result as asking for it, and says why once, at debug
    assert out["auto"] and out["auto jacobian"]
    assert len(out["said"]) == 1 and out["said"][0][0] == "DEBUG"
    assert "numba is not available (No module named 'numba')" in out["said"][0][1]
    # asking for numba, by argument or environment, is an error naming the source and why
    message, value = out["argument"]
    assert message.startswith("backend is 'numba' but numba cannot be imported")
    assert "No module named 'numba'" in message and value == "numba"
    assert out["environment"][0].startswith("ROBOKIN_BACKEND is 'numba' but numba cannot")
    assert out["available"] is False and out["numba imported"] is False


def test_import_robokin_and_robokin_fk_do_not_import_numba() -> None:
    code = (
        "import sys, robokin\n"
        "from robokin.cli import main\n"
        "assert main(['fk', 'rrrr', '0', '0.5', '0', '0']) == 0\n"
        "assert 'numba' not in sys.modules, 'numba was imported'\n"
        "import numpy as np\n"
        "robokin.fk_batch(robokin.load_table('rrrr'), np.zeros((10, 4)))\n"
        "assert 'numba' not in sys.modules, 'a small batch imported numba'\n"
        "robokin.fk_batch(robokin.load_table('rrrr'), np.zeros((10**5, 4)))\n"
        "assert 'numba' not in sys.modules, 'one batch of 10^5 imported numba'\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "T_4^0" in done.stdout


@needs_numba
def test_every_input_array_runs_the_one_compiled_specialisation() -> None:
    table = load_table("rrrr")
    Q = random_q(BUILTINS["rrrr"], np.random.default_rng(8), 40)
    expected = fk_batch(table, Q, backend="numba")
    frozen = Q.copy()
    frozen.flags.writeable = False
    for variant in (frozen, np.asfortranarray(Q), Q.tolist(), np.repeat(Q, 2, axis=0)[::2]):
        np.testing.assert_array_equal(fk_batch(table, variant, backend="numba"), expected)
        fk_batch(table, variant, frames=True, backend="numba")
    # a read-only or strided array would otherwise compile a specialisation of its own (or,
    # built ahead of time, find no export and go to numba's compiler)
    kernel = choice._numba_kernels().fk
    if isinstance(kernel, calls.Kernel):
        assert all(any(f is v for v, _ in kernel.variants) for f in kernel._chosen.values())
    else:
        assert len(kernel.signatures) == 1


@needs_numba
def test_the_kernels_cos_and_sin_are_libms_to_an_ulp() -> None:
    from robokin.kinematics import _numba as kernels

    rng = np.random.default_rng(9)
    quarter = np.arange(-400, 401) * (np.pi / 4)  # the quadrants' edges, where r is ±pi/4
    x = np.concatenate([
        rng.uniform(-50.0, 50.0, 20000),
        quarter, np.nextafter(quarter, np.inf), np.nextafter(quarter, -np.inf),
        rng.uniform(-kernels.TRIG_LIMIT, kernels.TRIG_LIMIT, 2000),  # the largest reduced
        [0.0, -0.0, 1e-300, 5e-324, np.nextafter(kernels.TRIG_LIMIT, 0.0)],
    ])  # fmt: skip
    c, s = np.empty_like(x), np.empty_like(x)
    kernels._cos_sin_into(x, c, s, len(x))
    np.testing.assert_allclose(c, np.cos(x), rtol=0, atol=2.3e-16)
    np.testing.assert_allclose(s, np.sin(x), rtol=0, atol=2.3e-16)
    # beyond the reduction's range, and for inf and nan, libm's own values
    big = np.array([kernels.TRIG_LIMIT, -3e5, 1e22, np.inf, -np.inf, np.nan])
    c, s = np.empty_like(big), np.empty_like(big)
    kernels._cos_sin_into(big, c, s, len(big))
    with np.errstate(invalid="ignore"):
        expected_c = np.array([math.cos(v) if math.isfinite(v) else math.nan for v in big])
        expected_s = np.array([math.sin(v) if math.isfinite(v) else math.nan for v in big])
    np.testing.assert_array_equal(c, expected_c)
    np.testing.assert_array_equal(s, expected_s)


@needs_numba
def test_huge_joint_angles_agree_with_pinocchio() -> None:
    table = load_table("anthropomorphic")
    Q = np.array([[3e5, -1e5, 2.5], [1e5 - 1e-3, 12345.678, -7e6], [0.1, 1e9, -99999.0]])
    frames = fk_batch(table, Q, frames=True, backend="numba")
    for k, q in enumerate(Q):
        np.testing.assert_allclose(frames[k], pinocchio_frames(table, q), rtol=0, atol=1e-12)


def test_slices_cover_the_batch_once_and_a_slices_error_reaches_the_caller(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import threading

    monkeypatch.setenv(batch.THREADS_ENV, "3")
    monkeypatch.setattr(choice, "PARALLEL_MIN", 80)
    monkeypatch.setattr(choice, "_pool", None)
    N = 1001
    seen = np.zeros(N, dtype=int)
    lock = threading.Lock()

    def mark(a: int, b: int) -> None:
        with lock:
            seen[a:b] += 1

    choice.in_slices(N, mark)
    assert (seen == 1).all()  # every configuration exactly once, whichever thread ran it

    def fail_at_500(a: int, b: int) -> None:
        if a <= 500 < b:
            raise RobokinError("slice failed")

    with pytest.raises(RobokinError, match="slice failed"):
        choice.in_slices(N, fail_at_500)

    # once the error is raised, no slice is still running: nothing writes into the caller's
    # arrays afterwards (a slow helper slice is waited for, not left behind)
    import time

    running, failed = np.zeros(1, dtype=int), []

    def slow_or_failing(a: int, b: int) -> None:
        # the first slice a pool thread takes fails at once; every other slice is slow
        with lock:
            running[0] += 1
            fail = not failed and threading.current_thread().name.startswith("robokin-batch")
            if fail:
                failed.append(a)
        try:
            if fail:
                raise RobokinError("a helper's slice failed")
            time.sleep(0.01)
        finally:
            with lock:
                running[0] -= 1

    for _ in range(5):
        failed.clear()
        with pytest.raises(RobokinError, match="a helper's slice failed"):
            choice.in_slices(N, slow_or_failing)
        assert running[0] == 0


@pytest.mark.parametrize("backend", ["numpy", pytest.param("numba", marks=needs_numba)])
def test_a_calibration_has_the_same_bits_on_one_thread_or_several(
    monkeypatch: pytest.MonkeyPatch, backend: str
) -> None:
    # The Gram and the blocked QR are summed slice by slice: the slices must not depend on
    # the thread count, or the estimates' last bits would change with it (and, unless
    # ROBOKIN_THREADS is set, from one call to the next as the process re-measures)
    from robokin.calibration.pipeline import calibrate
    from robokin.calibration.simulation import simulate

    table = load_table("ur5")
    data = simulate(table, 3000, 1e-4, {"joint2.a": -0.4253}, seed=2)
    monkeypatch.setattr(choice, "PARALLEL_MIN", 256)
    monkeypatch.setenv(batch.BACKEND_ENV, backend)
    results = []
    for count in ("1", "2", "3"):
        monkeypatch.setenv(batch.THREADS_ENV, count)
        monkeypatch.setattr(choice, "_pool", None)
        result = calibrate(table, data, params=["dh"], reduce=True)
        results.append(np.array([p.estimate for p in result.params]))
    np.testing.assert_array_equal(results[1], results[0])
    np.testing.assert_array_equal(results[2], results[0])


def test_threads_unless_set_are_whichever_this_process_measured_faster(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from collections import deque

    monkeypatch.delenv(batch.THREADS_ENV, raising=False)
    cores = batch.threads()
    if cores < 2:
        pytest.skip("one core: there is no choice to make")
    monkeypatch.setattr(choice, "_paces", {})
    monkeypatch.setattr(choice, "_large_batches", 0)
    N = batch.PARALLEL_MIN
    size = N.bit_length()
    assert choice._thread_count(N - 1, "k") == 1  # a small batch: no threads
    assert choice._thread_count(N, "k") == cores  # nothing measured: all the cores first ...
    choice._paces["k", size, cores] = deque([2e-9])
    assert choice._thread_count(N, "k") == 1  # ... then one
    choice._paces["k", size, 1] = deque([1e-9, 5e-9, 1e-9])  # one thread was faster (median)
    choices = [choice._thread_count(N, "k") for _ in range(16)]
    assert choices.count(cores) == 2 and choices.count(1) == 14  # the slower every 8th batch
    assert choice._thread_count(N, "other kind") == cores  # measured apart
    monkeypatch.setenv(batch.THREADS_ENV, "3")
    assert choice._thread_count(N, "k") == 3  # the environment decides when it is set
    # a real batch records its time per configuration under the count it ran on
    monkeypatch.delenv(batch.THREADS_ENV)
    choice.in_slices(N, lambda a, b: None, "fresh")
    assert len(choice._paces["fresh", size, cores]) == 1
    # and, from the slices' processor time, a first estimate for one thread: the next batch
    # of the kind is not run on one thread just to learn its pace
    assert len(choice._paces["fresh", size, 1]) == 1 and choice._paces["fresh", size, 1][0] >= 0
    assert choice._thread_count(N, "fresh") in (1, cores)  # the two compared at once


@needs_numba
def test_comparing_the_threads_paces_imports_nothing_on_the_calling_path() -> None:
    # the batch that first compared two paces once imported `statistics` (fractions,
    # decimal): 4 ms, three times a warm batch, the worst call of a repeated fk_batch
    code = (
        "import sys, numpy as np, robokin\n"
        "table = robokin.load_table('anthropomorphic')\n"
        f"Q = np.zeros(({batch.PARALLEL_MIN}, 3))\n"
        "robokin.fk_batch(table, Q, backend='numba')\n"
        "before = set(sys.modules)\n"
        "for _ in range(9):\n"
        "    robokin.fk_batch(table, Q, backend='numba')\n"
        "print(sorted(set(sys.modules) - before))\n"
    )
    env = {**os.environ, batch.THREADS_ENV: ""}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, env=env)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


@pytest.mark.parametrize("paces", [[3.0], [2.0, 1.0], [5.0, 1.0, 3.0], [4.0, 1.0, 3.0, 2.0]])
def test_the_paces_median_is_the_middle_one_or_the_mean_of_the_two(paces: list[float]) -> None:
    import statistics

    assert choice._median(collections.deque(paces)) == statistics.median(paces)
