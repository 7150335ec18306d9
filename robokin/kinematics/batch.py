"""Batched DH kinematics: many configurations at once, and exact derivatives.

Two backends compute the same thing behind one API (Pinocchio stays the reference; the tests
hold both to it at 1e-12):

- ``"numba"`` — compiled kernels (:mod:`robokin.kinematics._numba`): ``fk_batch``'s in blocks of
  configurations with every loop vectorised, the derivatives' one pass per configuration;
  nothing of size N allocated besides the outputs.  numba is imported on first use only, so
  ``import robokin`` and ``robokin fk`` never load it.  Without numba, ``"auto"`` runs numpy
  (logged at debug level) and ``"numba"`` is refused with a :class:`RobokinError`.
- ``"numpy"`` — vectorised over chunks of :data:`CHUNK` configurations.  Each DH step updates
  the three rotation columns and the origin of the running frame directly (a DH transform is
  one rotation about z and one about x, so no 3×3 product is needed); arrays are ``(3, m)``
  so that per-configuration scalars broadcast along contiguous rows, and results are
  assembled in that layout and transposed into the output once.

Neither backend needs more memory than its outputs and a chunk's temporaries, so N = 10⁶
and more run in a few hundred megabytes (docs/benchmarks.md).

``backend=`` (or the environment variable ``ROBOKIN_BACKEND``) is ``"auto"`` (the default),
``"numba"`` or ``"numpy"``.  Importing numba and loading its cached machine code costs about
0.4 s once per process, nearly all of it numba's own import and start-up, whatever the
kernel (a cached kernel then loads in a few milliseconds; docs/benchmarks.md), more than
numpy takes for a whole one-shot command such as ``robokin calibrate`` on 10⁵ samples
(docs/benchmarks.md).  So ``"auto"`` rents before it buys: it runs numpy until this process
has put :data:`LOAD_AFTER` joint-configurations (configurations × joints, about as much numpy
time as the load costs) through numpy, then loads numba and uses it from then on -- never
more than about twice the better of the two choices, and deterministic: the same calls in
the same order switch at the same call.  A process that has loaded the kernels already (a
call with ``backend="numba"``) runs numba for every batch.  The first process on a machine
to use a kernel compiles it instead (1–3 s per kernel, once, and again after the kernels'
file changes, which numba's cache checks: ``cache=True`` keeps the machine code beside the
module, or under ``NUMBA_CACHE_DIR`` when that is set).

Large batches (from :data:`PARALLEL_MIN` configurations) may be split into contiguous
slices run on :func:`threads` threads: the numba kernels release the GIL (``nogil=True``),
so the slices run on separate cores, and the results are the same to the bit as on one
thread.  Whether that pays depends on the machine: where the other cores are busy, waking a
thread can take milliseconds, as long as a 10⁵ batch of ``fk_batch`` takes alone.  So unless
``ROBOKIN_THREADS`` sets the number of threads, a process times its large batches on all
the cores it may use and on one, by kind of batch and size, and runs the faster way, trying
the other again every eighth batch.  numpy runs on one thread (its Python between the array
operations holds the GIL, and two threads were no faster here).
"""

from __future__ import annotations

import collections
import importlib
import itertools
import logging
import os
import statistics
import time
import weakref
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from robokin.errors import RobokinError
from robokin.model.dh import DHRow, Table
from robokin.model.dh import chain as dh_chain
from robokin.model.spatial import Array

log = logging.getLogger(__name__)

CHUNK = 8192  # configurations per numpy pass: keeps its (3, m) temporaries in cache
LOAD_AFTER = 6_000_000  # joint-configurations through numpy after which "auto" loads numba
PARALLEL_MIN = 32768  # configurations from which a numba batch is split across threads
BACKENDS = ("auto", "numba", "numpy")
BACKEND_ENV = "ROBOKIN_BACKEND"
THREADS_ENV = "ROBOKIN_THREADS"

_kernels: ModuleType | None = None
_kernels_error: str | None = None  # why numba could not be imported, once it was tried
# The calibration's kernels (joint_trig, tool_positions, the residuals' normal equations) are
# about as fast in numpy as compiled: at 10⁶ samples numba saves 0.15 s of a 0.6 s fit, less
# than loading it costs (docs/benchmarks.md), so their numpy work counts a fifth.
FIT_WEIGHT = 0.2
_numpy_work = 0.0  # joint-configurations this process has run through numpy under "auto"
_pool: tuple[ThreadPoolExecutor, int] | None = None  # the helper threads, how many
# [s] per configuration of the last large batches, by (kind, size class, threads)
_paces: dict[tuple[object, int, int], collections.deque[float]] = {}
_large_batches = 0  # large batches whose threads were chosen by measurement


def _numba_kernels() -> ModuleType | None:
    """The compiled kernels, or None when numba cannot be imported (said once, at debug)."""
    global _kernels, _kernels_error
    if _kernels is None and _kernels_error is None:
        try:
            _kernels = importlib.import_module("robokin.kinematics._numba")
        except ImportError as exc:
            log.debug("numba is not available (%s): batched kinematics use numpy", exc)
            _kernels_error = str(exc) or type(exc).__name__
    return _kernels


def _compiled() -> ModuleType:
    """The compiled kernels, once :func:`resolve_backend` has chosen ``"numba"`` (it loads
    them, and chooses numba only when they load)."""
    kernels = _numba_kernels()
    if kernels is None:
        raise RobokinError(f"numba is not available ({_kernels_error})")
    return kernels


def numba_available() -> bool:
    """Whether the compiled backend can run (imports numba on the first call)."""
    return _numba_kernels() is not None


def numba_loaded() -> bool:
    """Whether this process has loaded the compiled kernels (without loading them)."""
    return _kernels is not None


def resolve_backend(
    backend: str | None = None, n: int | None = None, joints: int = 1, weight: float = 1.0
) -> str:
    """The backend that runs a batch of ``n`` configurations: ``"numba"`` or ``"numpy"``.

    ``backend`` None reads ``ROBOKIN_BACKEND`` (default ``"auto"``).  Under ``"auto"``, a
    batch that goes to numpy counts ``weight × n × joints`` towards :data:`LOAD_AFTER`
    (module docstring): ``weight`` is what numba would save of that batch's numpy time,
    relative to ``fk_batch`` (:data:`FIT_WEIGHT` for the calibration's kernels), and
    ``"auto"`` runs numpy when numba cannot be imported.  Raises
    :class:`RobokinError` for a name not in :data:`BACKENDS`, and for ``"numba"`` when numba
    cannot be imported.
    """
    global _numpy_work
    source = "backend"
    if backend is None:
        backend, source = os.environ.get(BACKEND_ENV, "") or "auto", BACKEND_ENV
    if backend not in BACKENDS:
        raise RobokinError(
            f"{source} must be one of {', '.join(BACKENDS)}, got {backend!r}", value=backend
        )
    if backend == "numpy":
        return "numpy"
    if backend == "auto" and _kernels is None and _numpy_work < LOAD_AFTER:
        _numpy_work += (n or 0) * joints * weight
        return "numpy"
    if _numba_kernels() is not None:
        return "numba"
    if backend == "numba":
        raise RobokinError(
            f"{source} is 'numba' but numba cannot be imported ({_kernels_error}); install"
            " numba, or choose auto or numpy",
            value=backend,
        )
    return "numpy"


def threads() -> int:
    """Threads for a large numba batch: ``ROBOKIN_THREADS``, else the cores this process
    may use.  Raises :class:`RobokinError` when the variable is not a positive integer."""
    text = os.environ.get(THREADS_ENV, "")
    if text:
        try:
            count = int(text)
        except ValueError:
            count = 0
        if count < 1:
            raise RobokinError(f"{THREADS_ENV} must be a positive integer, got {text!r}",
                               value=text)  # fmt: skip
        return count
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _thread_count(N: int, key: object) -> int:
    """Threads for a batch of ``N`` configurations of kind ``key``: one below
    :data:`PARALLEL_MIN`; ``ROBOKIN_THREADS`` when it is set; else all the cores or one,
    whichever this process has measured the faster for batches of that kind and size (each
    tried first, the slower one again every eighth batch)."""
    if N < PARALLEL_MIN:
        return 1
    count = threads()
    if count <= 1 or os.environ.get(THREADS_ENV):
        return count
    global _large_batches
    _large_batches += 1
    times = [_paces.get((key, N.bit_length(), c)) for c in (count, 1)]
    if times[0] is None or times[1] is None:
        return count if times[0] is None else 1
    faster, slower = (
        (count, 1) if statistics.median(times[0]) <= statistics.median(times[1]) else (1, count)
    )
    return slower if _large_batches % 8 == 0 else faster


_SLICES = 16  # slices of a large batch (fewer when each would be under PARALLEL_MIN / 8)


def _in_slices(N: int, run: Callable[[int, int], object], key: object = None) -> None:
    """``run(start, stop)`` over ``range(N)``: one call, or contiguous slices on threads.

    A large batch is cut into :data:`_SLICES` slices, which the calling thread and
    ``threads() - 1`` pool threads take in turn from one queue: on a shared machine one
    thread may be descheduled, and the others then take its share instead of waiting for it.
    ``key`` names the kind of work, for :func:`_thread_count`'s measurements.
    """
    count = _thread_count(N, key)
    start = time.perf_counter()
    _run_slices(N, run, count)
    if N >= PARALLEL_MIN:
        paces = _paces.setdefault((key, N.bit_length(), count), collections.deque(maxlen=5))
        paces.append((time.perf_counter() - start) / N)


def _run_slices(N: int, run: Callable[[int, int], object], count: int) -> None:
    if N < PARALLEL_MIN:
        run(0, N)
        return
    # The same slices whatever the thread count, so that a result summed slice by slice
    # (a Gram, a blocked QR) has the same bits on one thread as on several
    step = max(PARALLEL_MIN // 8, -(-N // _SLICES))
    slices = list(itertools.pairwise([*range(0, N, step), N]))
    if count <= 1:
        for a, b in slices:
            run(a, b)
        return
    global _pool
    if _pool is None or _pool[1] < count - 1:
        if _pool is not None:
            _pool[0].shutdown(wait=False)  # its threads end once idle
        _pool = ThreadPoolExecutor(count - 1, thread_name_prefix="robokin-batch"), count - 1
    # a C iterator: each next() is atomic under the GIL, so the threads share it safely
    queue = iter(slices)

    def take_turns() -> None:
        for a, b in queue:
            run(a, b)

    helpers = [_pool[0].submit(take_turns) for _ in range(count - 1)]
    failure: BaseException | None = None
    own_failed = False
    try:
        take_turns()
    except BaseException:
        own_failed = True
        raise
    finally:
        for helper in helpers:
            # a helper not started yet (on a busy machine a thread can take milliseconds to
            # wake) has nothing left to do; the running ones are all waited for, so that no
            # slice still writes into the caller's arrays once this returns or raises: first
            # yielding the core for a moment (a slice that is about to end is not worth
            # sleeping for: waking would take as long again), then blocking
            if not helper.cancel():
                deadline = time.perf_counter() + 0.002
                while not helper.done() and time.perf_counter() < deadline:
                    os.sched_yield()
                error = helper.exception()  # blocks until the helper is done
                if failure is None and error is not None:
                    failure = error
        if failure is not None and not own_failed:
            raise failure  # a helper's slice failed (the caller's own error goes first)


@dataclass(frozen=True)
class _DHArrays:
    """A table's evaluated rows as the arrays the kernels take."""

    # (n, 8): revolute (1.0, else 0.0), a, cos alpha, sin alpha, d, theta, cos theta, sin theta
    dh: Array
    standard: bool
    base: Array  # T_base_frame0 (4, 4)
    tool: Array  # T_frameN_tool0 (4, 4)

    @classmethod
    def of(cls, table: Table, rows: tuple[DHRow, ...] | None = None) -> _DHArrays:
        rows = table.rows() if rows is None else rows
        dh = np.array(
            [(float(r.revolute), r.a, np.cos(r.alpha), np.sin(r.alpha), r.d, r.theta,
              np.cos(r.theta), np.sin(r.theta)) for r in rows],
            dtype=float,
        ).reshape(len(rows), 8)  # fmt: skip
        return cls(
            dh=dh,
            standard=table.convention == "standard",
            base=np.ascontiguousarray(table.base_matrix(), dtype=float),
            tool=np.ascontiguousarray(table.tool_matrix(), dtype=float),
        )

    def args(self) -> tuple[object, ...]:
        return self.dh, self.standard, self.base, self.tool


_chains: dict[int, tuple[weakref.ref[Table], _DHArrays]] = {}  # by id(table), while it lives


def _chain_of(table: Table) -> _DHArrays:
    """``_DHArrays.of(table)``, kept for the table (a frozen value) while it lives: evaluating
    the rows' expressions takes longer than a small batch's kernel."""
    hit = _chains.get(id(table))
    if hit is not None and hit[0]() is table:
        return hit[1]
    chain = _DHArrays.of(table)
    if len(_chains) >= 64:
        _chains.clear()
    _chains[id(table)] = (weakref.ref(table), chain)
    return chain


def _check(table: Table, Q: ArrayLike) -> Array:
    """``Q`` as a C-contiguous, writeable float64 ``(N, n)`` array: the one array type the
    numba kernels are compiled for (a read-only array would be another type, and compile
    its own specialisation, seconds, on first use)."""
    Q = np.asarray(Q, dtype=float)
    if Q.ndim != 2 or Q.shape[1] != table.n:
        raise RobokinError(
            f"expected an (N, {table.n}) array of joint values, got shape {Q.shape}",
            value=Q.shape,
        )
    return np.require(Q, requirements=("C", "W"))


# --- numpy backend ------------------------------------------------------------------------


@dataclass(frozen=True)
class _Frames:
    """Frames 0 … n of a chunk as ``(3, m)`` columns in base_link, and the tool0 origin."""

    x: list[Array]
    y: list[Array]
    z: list[Array]
    o: list[Array]
    tool: Array  # (3, m)


def _forward(chain: _DHArrays, Q: Array, trig: Array | None = None) -> _Frames:
    m = Q.shape[0]
    base = chain.base
    x = [np.repeat(base[:3, 0, None], m, axis=1)]
    y = [np.repeat(base[:3, 1, None], m, axis=1)]
    z = [np.repeat(base[:3, 2, None], m, axis=1)]
    o = [np.repeat(base[:3, 3, None], m, axis=1)]
    for i in range(Q.shape[1]):
        revolute, a, ca, sa, d, theta, ct0, st0 = chain.dh[i]
        if revolute:
            if trig is None:
                angle = Q[:, i] + theta
                ct, st = np.cos(angle), np.sin(angle)
            elif theta == 0.0:
                ct, st = trig[:, i, 0], trig[:, i, 1]
            else:  # cos(q + theta) from cos q and sin q
                ct = trig[:, i, 0] * ct0 - trig[:, i, 1] * st0
                st = trig[:, i, 1] * ct0 + trig[:, i, 0] * st0
            dz = d * z[-1] if d != 0.0 else None
        else:
            ct, st = ct0, st0
            dz = (Q[:, i] + d) * z[-1]
        c0, c1, c2, p = x[-1], y[-1], z[-1], o[-1]
        # Terms whose factor is exactly 0 or 1 (a = 0, alpha = 0) are skipped: for finite
        # values that changes nothing (but the sign of a zero) and saves a third of the work.
        if chain.standard:
            u = ct * c0 + st * c1
            v = ct * c1 - st * c0
            x.append(u)
            if sa == 0.0 and ca == 1.0:
                y.append(v)
                z.append(c2)
            else:
                y.append(ca * v + sa * c2)
                z.append(ca * c2 - sa * v)
            if dz is not None:
                p = p + dz
            o.append(p + a * u if a != 0.0 else p)
        else:
            if sa == 0.0 and ca == 1.0:
                y1, z1 = c1, c2
            else:
                y1 = ca * c1 + sa * c2
                z1 = ca * c2 - sa * c1
            x.append(ct * c0 + st * y1)
            y.append(ct * y1 - st * c0)
            z.append(z1)
            if a != 0.0:
                p = p + a * c0
            if revolute:
                o.append(p + d * z1 if d != 0.0 else p)
            else:
                o.append(p + (Q[:, i] + d) * z1)
    t = chain.tool[:3, 3]
    tool_point = o[-1] + t[0] * x[-1] + t[1] * y[-1] + t[2] * z[-1]
    return _Frames(x, y, z, o, tool_point)


def _pose_block(frames: _Frames, index: int, out: Array) -> None:
    """Frame ``index`` into ``out`` ``(4, 4, m)``."""
    for c, column in enumerate((frames.x, frames.y, frames.z, frames.o)):
        out[:3, c] = column[index]
    out[3, :3] = 0.0
    out[3, 3] = 1.0


def _tool_block(frames: _Frames, tool: Array, out: Array) -> None:
    """tool0 into ``out`` ``(4, 4, m)``."""
    x, y, z = frames.x[-1], frames.y[-1], frames.z[-1]
    for c in range(3):
        out[:3, c] = x * tool[0, c] + y * tool[1, c] + z * tool[2, c]
    out[:3, 3] = frames.tool
    out[3, :3] = 0.0
    out[3, 3] = 1.0


def _fk_numpy(chain: _DHArrays, Q: Array, out: Array, frames: bool) -> None:
    n = Q.shape[1]
    for start in range(0, Q.shape[0], CHUNK):
        part = _forward(chain, Q[start : start + CHUNK])
        m = part.tool.shape[1]
        if frames:
            block = np.empty((n + 2, 4, 4, m))
            for k in range(n + 1):
                _pose_block(part, k, block[k])
            _tool_block(part, chain.tool, block[n + 1])
            out[start : start + m] = block.transpose(3, 0, 1, 2)
        else:
            block = np.empty((4, 4, m))
            _tool_block(part, chain.tool, block)
            out[start : start + m] = block.transpose(2, 0, 1)


def _cross_into(a: Array, b: Array, out: Array) -> None:
    np.multiply(a[1], b[2], out=out[0])
    out[0] -= a[2] * b[1]
    np.multiply(a[2], b[0], out=out[1])
    out[1] -= a[0] * b[2]
    np.multiply(a[0], b[1], out=out[2])
    out[2] -= a[1] * b[0]


def _derivatives_numpy(
    chain: _DHArrays, f: _Frames, G: Array, needed: set[tuple[int, int]] | None = None
) -> None:
    """``G[i, e]`` ``(3, m)``: d tool / d (a, alpha, d, theta)[e] of joint i; with
    ``needed``, only those ``(i, e)`` (the others are left as they were)."""
    for i in range(len(f.x) - 1):
        if chain.standard:
            # A_i = Rz(theta) Tz(d) Tx(a) Rx(alpha) about frame i-1, then frame i.
            rot, twist = i, i + 1
        else:
            # A_i = Rx(alpha) Tx(a) Rz(theta) Tz(d): x_{i-1}, then z_i.
            rot, twist = i + 1, i
        if needed is None or (i, 0) in needed:
            G[i, 0] = f.x[twist]
        if needed is None or (i, 1) in needed:
            _cross_into(f.x[twist], f.tool - f.o[twist], G[i, 1])
        if needed is None or (i, 2) in needed:
            G[i, 2] = f.z[rot]
        if needed is None or (i, 3) in needed:
            _cross_into(f.z[rot], f.tool - f.o[rot], G[i, 3])


def _pj_numpy(
    chain: _DHArrays,
    Q: Array,
    trig: Array | None,
    contract: Array | None,
    p: Array,
    J: Array,
    J_tool: Array,
) -> None:
    n = Q.shape[1]
    for start in range(0, Q.shape[0], CHUNK):
        part = None if trig is None else trig[start : start + CHUNK]
        f = _forward(chain, Q[start : start + CHUNK], part)
        m = f.tool.shape[1]
        sl = slice(start, start + m)
        p[sl] = f.tool.T
        J_tool[sl] = np.stack([f.x[-1], f.y[-1], f.z[-1]], axis=1).transpose(2, 0, 1)
        G = np.empty((n, 4, 3, m))  # contiguous writes; one transpose into J below
        _derivatives_numpy(chain, f, G)
        if contract is None:
            J[sl] = G.transpose(3, 2, 0, 1)
            continue
        # The contraction is sparse (a parameter enters a few DH entries): one scaled add
        # per nonzero beats a (p, 4n) @ (4n, 3m) product, whose small inner size BLAS
        # handles poorly.
        part = np.zeros((contract.shape[2], 3, m))
        for i, e, c in zip(*np.nonzero(contract), strict=True):
            part[c] += contract[i, e, c] * G[i, e]
        J[sl] = part.transpose(2, 1, 0)


# --- public API ---------------------------------------------------------------------------


def fk_batch(table: Table, Q: ArrayLike, frames: bool = False, backend: str | None = None) -> Array:
    """Poses of ``tool0`` in ``base_link`` for each row of ``Q`` [rad, m]: ``(N, 4, 4)``.

    ``table``: a :class:`Table`; ``Q``: ``(N, n)`` joint values [rad for revolute, m for
    prismatic joints]; ``frames``: every DH frame too (default False).  Returns new arrays
    [m].  With ``frames=True``: ``(N, K, 4, 4)`` for DH frames 0…N and then
    tool0 (K = n + 2), frame 0 being ``base_link`` itself or, with a ``[base]``, ``frame0``.
    ``backend``: ``"numba"``, ``"numpy"`` or None (the faster for N; see the module
    docstring).  Raises :class:`RobokinError` when ``Q`` is not ``(N, n)``.
    """
    Q = _check(table, Q)
    if table.has_placement:
        return _fk_corrected(table, Q, frames)
    chain = _chain_of(table)
    N, n = Q.shape
    out = np.empty((N, n + 2, 4, 4) if frames else (N, 4, 4))
    if N == 0:
        return out
    if resolve_backend(backend, N, n) == "numba":
        kernel = _compiled().fk
        poses = out if frames else out.reshape(N, 1, 4, 4)  # one kernel, one signature
        _in_slices(N, lambda a, b: kernel(Q[a:b], *chain.args(), poses[a:b]), ("fk", n, frames))
    else:
        _fk_numpy(chain, Q, out, frames)
    return out


def _fk_corrected(table: Table, Q: Array, frames: bool) -> Array:
    """:func:`fk_batch` of a table with placement corrections, which the DH kernels do not
    hold: tool0 through the calibration's step chain (:mod:`robokin.kinematics.serial`), every frame
    through the direct DH product."""
    if frames:
        return np.array([np.stack(dh_chain(table, q)) for q in Q]).reshape(
            len(Q), table.n + 2, 4, 4
        )
    from robokin.calibration.chain_model import ParameterModel
    from robokin.kinematics.serial import evaluate

    model = ParameterModel(table, [])
    tool = evaluate(model.chain, model.values(None)[0], Q, tool=True).tool
    assert tool is not None
    return tool


def joint_trig(table: Table, Q: ArrayLike, backend: str | None = None) -> Array:
    """``(N, n, 2)``: cos and sin of each revolute joint's value (zeros for prismatic ones).

    For :func:`positions_and_jacobian`'s ``trig``: a caller that evaluates the same
    configurations many times (the calibration) computes them once.
    """
    Q = _check(table, Q)
    out = np.empty((*Q.shape, 2))
    rows = table.rows()
    if len(Q) and resolve_backend(backend, len(Q), Q.shape[1], FIT_WEIGHT) == "numba":
        kernel, dh = _compiled().joint_trig, _DHArrays.of(table, rows).dh
        _in_slices(len(Q), lambda a, b: kernel(Q[a:b], dh, out[a:b]))
    else:
        revolute = np.array([row.revolute for row in rows], dtype=bool)
        np.cos(Q, out=out[..., 0])  # straight into place: a third faster than np.where
        np.sin(Q, out=out[..., 1])
        if not revolute.all():
            out[:, ~revolute] = 0.0
    return out


def positions_and_jacobian(
    table: Table,
    Q: ArrayLike,
    rows: tuple[DHRow, ...] | None = None,
    contract: Array | None = None,
    backend: str | None = None,
    trig: Array | None = None,
) -> tuple[Array, Array, Array]:
    """Tool positions and their exact derivatives with respect to every DH entry.

    Returns ``p`` ``(N, 3)`` [m]; ``J_dh`` ``(N, 3, n, 4)``, the derivative of p with respect
    to joint i's ``(a, alpha, d, theta)``; and ``J_tool`` ``(N, 3, 3)``, with respect to the
    tool's ``xyz`` (the base's ``xyz`` enters with the identity).  ``rows`` overrides the
    table's evaluated rows (the calibration passes its current estimate).  With ``contract``
    ``(n, 4, p)`` — the derivatives of the DH entries with respect to p parameters — the
    second result is ``J_dh`` contracted with it, ``(N, 3, p)``, computed configuration by
    configuration (numba) or chunk by chunk (numpy), so that the full ``(N, 3, n, 4)`` array
    is never held.  ``trig``: :func:`joint_trig` of ``Q``, to skip computing the joints'
    cos and sin (``cos(q + theta)`` is then taken as ``cos q cos theta − sin q sin theta``,
    which may differ in the last bit).  ``backend``: see the module docstring.
    """
    Q = _check(table, Q)
    if table.has_placement:
        raise RobokinError("the batched DH Jacobian does not hold placement corrections")
    chain = _DHArrays.of(table, rows)
    N, n = Q.shape
    if contract is not None:
        contract = np.asarray(contract, dtype=float)
        if contract.ndim != 3 or contract.shape[:2] != (n, 4):
            raise RobokinError(
                f"contract must be ({n}, 4, p), got shape {contract.shape}", value=contract.shape
            )
    if trig is not None:
        trig = np.ascontiguousarray(trig, dtype=float)
        if trig.shape != (N, n, 2):
            raise RobokinError(
                f"trig must be ({N}, {n}, 2), got shape {trig.shape}", value=trig.shape
            )
    p = np.empty((N, 3))
    J = np.empty((N, 3, n, 4) if contract is None else (N, 3, contract.shape[2]))
    J_tool = np.empty((N, 3, 3))
    if N == 0:
        return p, J, J_tool
    if resolve_backend(backend, N, n) == "numba":
        kernels = _compiled()
        no_trig = np.empty((0, n, 2))

        def cs(a: int, b: int) -> Array:
            return no_trig if trig is None else trig[a:b]

        if contract is None:
            kernel = kernels.positions_jacobian
            _in_slices(N, lambda a, b: kernel(
                Q[a:b], cs(a, b), *chain.args(), p[a:b], J[a:b], J_tool[a:b]))  # fmt: skip
        else:
            entries = np.argwhere(contract != 0.0).astype(np.int64)  # (i, f, c) rows
            weights = np.ascontiguousarray(contract[tuple(entries.T)])
            kernel = kernels.positions_jacobian_contracted
            _in_slices(N, lambda a, b: kernel(Q[a:b], cs(a, b), *chain.args(), entries,
                                              weights, p[a:b], J[a:b], J_tool[a:b]))  # fmt: skip
    else:
        _pj_numpy(chain, Q, trig, contract, p, J, J_tool)
    return p, J, J_tool


# --- the calibration's residuals ----------------------------------------------------------


def tool_positions(
    table: Table, Q: ArrayLike, trig: Array | None = None, backend: str | None = None
) -> Array:
    """``(N, 3)``: tool0's origin in base_link for each row of ``Q`` [m] (``fk_batch``'s
    translations, without writing the rotations).  ``trig``: :func:`joint_trig` of ``Q``."""
    Q = _check(table, Q)
    chain = _chain_of(table)
    p = np.empty((len(Q), 3))
    if len(Q) and resolve_backend(backend, len(Q), Q.shape[1], FIT_WEIGHT) == "numba":
        kernel, cs = _compiled().tool_positions, _trig_slicer(trig, Q.shape[1])
        _in_slices(len(Q), lambda a, b: kernel(Q[a:b], cs(a, b), *chain.args(), p[a:b]))
    else:
        for start in range(0, len(Q), CHUNK):
            part = None if trig is None else trig[start : start + CHUNK]
            p[start : start + CHUNK] = _forward(chain, Q[start : start + CHUNK], part).tool.T
    return p


def _trig_slicer(trig: Array | None, n: int) -> Callable[[int, int], Array]:
    empty = np.empty((0, n, 2))
    return lambda a, b: empty if trig is None else trig[a:b]


@dataclass(frozen=True)
class PointResiduals:
    """The weighted residuals ``w (p(q) − x)`` of a table's tool positions and their
    Jacobian with respect to P parameters (the calibration's classic case).

    ``derivatives`` is ``(dh, base, tool)``: d (a, alpha, d, theta) of each joint / d
    parameters ``(n, 4, P)``, and d of the base's and the tool's ``xyz`` ``(3, P)``;
    ``points`` ``(N, 3)`` [m]; ``weight`` w [1/m]; ``trig``: :func:`joint_trig` of ``Q``.
    """

    table: Table
    Q: Array
    points: Array
    derivatives: tuple[Array, Array, Array]
    weight: float = 1.0
    trig: Array | None = None

    def _args(self) -> tuple[Any, ...]:  # the kernels' arguments: arrays, then a weight
        dh, base, tool = (np.ascontiguousarray(d, dtype=float) for d in self.derivatives)
        entries = np.argwhere(dh != 0.0).astype(np.int64)  # (i, f, c) rows
        weights = np.ascontiguousarray(dh[tuple(entries.T)])
        return (*_chain_of(self.table).args(), entries, weights, base, tool,
                np.ascontiguousarray(self.points, dtype=float), float(self.weight))  # fmt: skip

    def _numba(self) -> bool:
        if self.table.has_placement:
            raise RobokinError("the batched DH Jacobian does not hold placement corrections")
        N, n = self.Q.shape
        return N > 0 and resolve_backend(None, N, n, FIT_WEIGHT) == "numba"

    def evaluate(self) -> tuple[Array, Array]:
        """The residuals ``(N, 3)`` and their Jacobian ``(N, 3, P)``."""
        Q, (N, _), P = self.Q, self.Q.shape, self.derivatives[0].shape[2]
        res, J = np.empty((N, 3)), np.empty((N, 3, P))
        if self._numba():
            kernel, cs, args = _compiled().residuals_jacobian, self._slicer(), self._args()
            _in_slices(N, lambda a, b: kernel(Q[a:b], cs(a, b), *args[:-2], args[-2][a:b],
                                              args[-1], res[a:b], J[a:b]))  # fmt: skip
            return res, J
        for start in range(0, N, CHUNK):
            sl = slice(start, start + CHUNK)
            res[sl], J[sl] = self._numpy_part(sl)
        return res, J

    def gram(self, out: Array | None = None) -> Array:
        """``AᵀA`` ``(P + 1, P + 1)`` of ``A = [J | r]`` (the residuals flattened): JᵀJ, Jᵀr
        and rᵀr, without holding J; the residuals also into ``out`` ``(N, 3)`` if given."""
        Q, N, P = self.Q, len(self.Q), self.derivatives[0].shape[2]
        if not self._numba():
            G = np.zeros((P + 1, P + 1))
            for start in range(0, N, CHUNK):
                A = self._numpy_rows(slice(start, start + CHUNK))
                if out is not None:
                    out[start : start + CHUNK] = A[P].T
                A = A.reshape(P + 1, -1)
                G += A @ A.T
            return G
        kernel, cs, args = _compiled().residual_gram, self._slicer(), self._args()
        parts: dict[int, Array] = {}
        empty = np.empty((0, 3))

        def run(a: int, b: int) -> None:
            G = np.zeros((P + 1, P + 1))
            res = empty if out is None else out[a:b]
            kernel(Q[a:b], cs(a, b), *args[:-2], args[-2][a:b], args[-1], G, res)
            parts[a] = G

        _in_slices(N, run)
        return np.sum([parts[a] for a in sorted(parts)], axis=0)  # in order: deterministic

    def _slicer(self) -> Callable[[int, int], Array]:
        return _trig_slicer(self.trig, self.Q.shape[1])

    def _numpy_rows(self, sl: slice) -> Array:
        """``(P + 1, 3, m)``: the Jacobian's P columns and the residuals of a chunk, laid out
        as the numpy backend computes them (no transpose), for the Gram."""
        dh, base, tool = self.derivatives
        chain, Q = _chain_of(self.table), self.Q[sl]
        f = _forward(chain, Q, None if self.trig is None else self.trig[sl])
        m, P = Q.shape[0], dh.shape[2]
        G = np.empty((Q.shape[1], 4, 3, m))
        entries = list(zip(*np.nonzero(dh), strict=True))
        # only the DH entries the parameters move (a classic fit: a few of the 4n)
        _derivatives_numpy(chain, f, G, {(i, e) for i, e, _ in entries})
        A = np.zeros((P + 1, 3, m))
        for i, e, c in entries:
            A[c] += dh[i, e, c] * G[i, e]
        for c in range(P):
            # adding a zero changes nothing here (A holds no -0.0: it starts at +0.0)
            if base[:, c].any():
                A[c] += base[:, c, None]
            if tool[:, c].any():  # along frame n's axes
                A[c] += tool[0, c] * f.x[-1] + tool[1, c] * f.y[-1] + tool[2, c] * f.z[-1]
        A[P] = f.tool - self.points[sl].T
        if self.weight != 1.0:
            A *= self.weight
        return A

    def _numpy_part(self, sl: slice) -> tuple[Array, Array]:
        dh, base, tool = self.derivatives
        part = None if self.trig is None else self.trig[sl]
        p, J, J_tool = positions_and_jacobian(
            self.table, self.Q[sl], contract=dh, trig=part, backend="numpy"
        )
        J += base[None]
        if tool.any():
            J += (J_tool.reshape(-1, 3) @ tool).reshape(J.shape)
        return (p - self.points[sl]) * self.weight, J * self.weight
