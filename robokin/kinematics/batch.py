"""Batched forward kinematics: many configurations at once, and exact derivatives.

:func:`fk_batch` takes any model.  A table without placement corrections runs the
DH-specialised kernels (the fast path: compiled in :mod:`robokin.kinematics._numba`, numpy in
:mod:`robokin.kinematics._numpy_dh`); every other model (a URDF chain, a :class:`Chain`, a
table with corrections) runs the general chain kernels of
:mod:`robokin.kinematics.chain_kernels`.  Pinocchio stays the reference; the tests hold every
kernel to it, and the DH kernels to the general one, at 1e-12.  Which backend runs a batch,
and on how many threads, is :mod:`robokin.kinematics.backend`'s choice.

Neither backend needs more memory than its outputs and a chunk's temporaries, so N = 10⁶
and more run in a few hundred megabytes (docs/benchmarks.md).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from robokin.errors import RobokinError
from robokin.kinematics._numpy_dh import (
    CHUNK,
    _chain_of,
    _check,
    _derivatives_numpy,
    _DHArrays,
    _fk_numpy,
    _forward,
    _pj_numpy,
)
from robokin.kinematics.backend import (
    BACKEND_ENV,
    BACKENDS,
    FIT_WEIGHT,
    LOAD_AFTER,
    PARALLEL_MIN,
    THREADS_ENV,
    _compiled,
    in_slices,
    numba_available,
    numba_loaded,
    on_load,
    preload,
    resolve_backend,
    steady,
    threads,
)
from robokin.kinematics.chain_kernels import chain_poses
from robokin.model.chain import Chain, chain_of
from robokin.model.dh import DHRow, Table
from robokin.model.spatial import Array

if TYPE_CHECKING:
    from robokin.urdf.arm import UrdfArm

__all__ = [
    "BACKENDS", "BACKEND_ENV", "CHUNK", "FIT_WEIGHT", "LOAD_AFTER", "PARALLEL_MIN",
    "THREADS_ENV", "PointResiduals", "fk_batch", "joint_trig", "numba_available",
    "numba_loaded", "positions_and_jacobian", "preload", "resolve_backend", "steady", "threads",
    "tool_positions",
]  # fmt: skip


# --- public API ---------------------------------------------------------------------------


def fk_batch(
    model: Table | UrdfArm | Chain, Q: ArrayLike, frames: bool = False, backend: str | None = None
) -> Array:
    """Poses of the tip (a table's ``tool0``) in the base link for each row of ``Q``:
    ``(N, 4, 4)`` [m].

    ``model``: a :class:`Table`, a URDF chain (:func:`robokin.load` of a ``.urdf``) or a
    :class:`~robokin.model.chain.Chain`; ``Q``: ``(N, n)`` joint values [rad for revolute, m
    for prismatic joints]; ``frames``: every frame too (default False).  Returns new arrays.
    With ``frames=True``, ``(N, K, 4, 4)``: for a table DH frames 0…N and then tool0
    (K = n + 2), frame 0 being ``base_link`` itself or, with a ``[base]``, ``frame0``; for a
    chain the base link, every moving joint's frame, then the tip.  ``backend``:
    ``"numba"``, ``"numpy"`` or None (the faster for N; :mod:`robokin.kinematics.backend`).
    Raises :class:`RobokinError` when ``Q`` is not ``(N, n)``.
    """
    if not isinstance(model, Table):
        return chain_poses(chain_of(model), np.asarray(Q, dtype=float), frames, backend)
    if model.has_placement:
        Q = np.asarray(Q, dtype=float)
        if frames:  # the DH frames are the URDF's frame links: the reference has them
            return _dh_frames(model, _check(model, Q, signed=False))
        return chain_poses(chain_of(model), Q, backend=backend)
    table = model
    Q = _check(table, Q)
    chain = _chain_of(table)
    N, n = Q.shape
    out = np.empty((N, n + 2, 4, 4) if frames else (N, 4, 4))
    if N == 0:
        return out
    if resolve_backend(backend, N, n) == "numba":
        kernel = _compiled().fk
        poses = out if frames else out.reshape(N, 1, 4, 4)  # one kernel, one signature
        in_slices(N, lambda a, b: kernel(Q[a:b], *chain.args(), poses[a:b]), ("fk", n, frames))
    else:
        _fk_numpy(chain, Q, out, frames)
    return out


def _dh_frames(table: Table, Q: Array) -> Array:
    """Every DH frame of a table with placement corrections, from the reference."""
    from robokin.kinematics.reference import dh_frames

    out = np.empty((len(Q), table.n + 2, 4, 4))
    first = 1 if table.base is None else 0  # without a [base], frame 0 is base_link itself
    out[:, 0] = np.eye(4)
    for k, q in enumerate(Q):
        out[k, first:] = [T for _, T in dh_frames(table, q)]
    return out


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
        in_slices(len(Q), lambda a, b: kernel(Q[a:b], dh, out[a:b]))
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
            in_slices(N, lambda a, b: kernel(
                Q[a:b], cs(a, b), *chain.args(), p[a:b], J[a:b], J_tool[a:b]))  # fmt: skip
        else:
            entries = np.argwhere(contract != 0.0).astype(np.int64, order="C")  # (i, f, c) rows
            weights = np.ascontiguousarray(contract[tuple(entries.T)])
            kernel = kernels.positions_jacobian_contracted
            in_slices(N, lambda a, b: kernel(Q[a:b], cs(a, b), *chain.args(), entries,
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
        in_slices(len(Q), lambda a, b: kernel(Q[a:b], cs(a, b), *chain.args(), p[a:b]))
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
        entries = np.argwhere(dh != 0.0).astype(np.int64, order="C")  # (i, f, c) rows
        weights = np.ascontiguousarray(dh[tuple(entries.T)])
        return (*_chain_of(self.table).args(), entries, weights, base, tool,
                np.ascontiguousarray(self.points, dtype=float), float(self.weight))  # fmt: skip

    @functools.cached_property
    def _rows_Q(self) -> Array:
        """``Q`` as the rows take it (a flipped joint's column negated)."""
        return _check(self.table, self.Q)

    def _numba(self) -> bool:
        if self.table.has_placement:
            raise RobokinError("the batched DH Jacobian does not hold placement corrections")
        N, n = self.Q.shape
        return N > 0 and resolve_backend(None, N, n, FIT_WEIGHT) == "numba"

    def evaluate(self) -> tuple[Array, Array]:
        """The residuals ``(N, 3)`` and their Jacobian ``(N, 3, P)``."""
        Q, (N, _), P = self._rows_Q, self.Q.shape, self.derivatives[0].shape[2]
        res, J = np.empty((N, 3)), np.empty((N, 3, P))
        if self._numba():
            kernel, cs, args = _compiled().residuals_jacobian, self._slicer(), self._args()
            in_slices(N, lambda a, b: kernel(Q[a:b], cs(a, b), *args[:-2], args[-2][a:b],
                                              args[-1], res[a:b], J[a:b]))  # fmt: skip
            return res, J
        for start in range(0, N, CHUNK):
            sl = slice(start, start + CHUNK)
            res[sl], J[sl] = self._numpy_part(sl)
        return res, J

    def gram(self, out: Array | None = None) -> Array:
        """``AᵀA`` ``(P + 1, P + 1)`` of ``A = [J | r]`` (the residuals flattened): JᵀJ, Jᵀr
        and rᵀr, without holding J; the residuals also into ``out`` ``(N, 3)`` if given."""
        Q, N, P = self._rows_Q, len(self.Q), self.derivatives[0].shape[2]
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

        in_slices(N, run)
        return np.sum([parts[a] for a in sorted(parts)], axis=0)  # in order: deterministic

    def _slicer(self) -> Callable[[int, int], Array]:
        return _trig_slicer(self.trig, self.Q.shape[1])

    def _numpy_rows(self, sl: slice) -> Array:
        """``(P + 1, 3, m)``: the Jacobian's P columns and the residuals of a chunk, laid out
        as the numpy backend computes them (no transpose), for the Gram."""
        dh, base, tool = self.derivatives
        chain, Q = _chain_of(self.table), self._rows_Q[sl]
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


def _warm() -> None:
    """Every DH and chain kernel once on a tiny batch, with the argument types of the real
    calls (:func:`robokin.kinematics.backend.on_load`): the background load then leaves no
    kernel's machine code to load on a caller's path."""
    from robokin.kinematics.chain_kernels import chain_kinematics
    from robokin.model.tables import load_table

    table = load_table("rrrr")
    Q = np.zeros((2, table.n))
    fk_batch(table, Q, backend="numba")
    fk_batch(table, Q, frames=True, backend="numba")
    trig = joint_trig(table, Q, backend="numba")
    contract = np.ones((table.n, 4, 1))
    for part in (None, trig):
        positions_and_jacobian(table, Q, backend="numba", trig=part)
        positions_and_jacobian(table, Q, contract=contract, backend="numba", trig=part)
        tool_positions(table, Q, part, backend="numba")
        derivatives = (contract, np.zeros((3, 1)), np.zeros((3, 1)))
        residuals = PointResiduals(table, Q, np.zeros((2, 3)), derivatives, trig=part)
        residuals.evaluate()
        residuals.gram(np.empty((2, 3)))
        residuals.gram()
    chain = chain_of(table)
    chain_kinematics(chain, Q, backend="numba")
    chain_kinematics(chain, Q, backend="numba", jacobian=False)


on_load(_warm)
