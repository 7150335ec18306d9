"""A serial chain as elementary steps, evaluated for many configurations at once.

This is the calibration's kinematic model.  Every quantity a calibration can fit — a DH
entry, a component of the table's base or tool transform, the instrument frame (``world``), a
marker on the tool — is the value of one *elementary step*: a rotation about, or a
translation along, one axis of the running frame.  A standard DH row is the steps
``Rz(q) Rz(theta) Tz(d) Tx(a) Rx(alpha)``; a URDF-style ``xyz``/``rpy`` transform is
``Tx Ty Tz Rz(yaw) Ry(pitch) Rx(roll)``.

Because each step moves the frame about or along one of its own axes, the derivative of a
point ``p`` with respect to the step's value is a unit twist of the frame right after the
step: ``w × (p − o)`` for a rotation about the world axis ``w`` through ``o``, and ``w`` for a
translation along it.  One forward pass therefore gives the exact Jacobian of every marker
position and of the end orientation with respect to every step value.

Arrays follow :mod:`robokin.kinematics.batch`: the running frame of a chunk of m configurations is
kept as four ``(3, m)`` columns (x, y and z axes and the origin, in the chain's root frame).

:func:`evaluate` is the numpy chain.  The compiled one (:mod:`robokin.kinematics._numba_steps`,
chosen by :func:`compiled_steps`) walks the same steps per configuration and gives what a
calibration's solver needs of the marker positions without holding the Jacobian: the Gram
``AᵀA`` of ``A = [J | r]`` (:func:`point_gram`), a block's rows (:func:`point_rows`) and the
positions (:func:`point_errors`), the chain packed once per point by :func:`pack`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

import numpy as np

from robokin.kinematics import aot
from robokin.kinematics.aot import Kernels
from robokin.kinematics.backend import in_slices, load_for, on_load, resolve_backend
from robokin.model.spatial import Array, IntArray

ROT, TRANS = "rot", "trans"
CHUNK = 8192  # configurations per pass: keeps the (3, m) temporaries in cache
# the two axes a rotation about axis k turns, in cyclic order
_TURNED = ((1, 2), (2, 0), (0, 1))


@dataclass(frozen=True)
class Step:
    """One elementary motion of the running frame about or along its own ``axis``.

    ``slot`` indexes the value vector (a constant of the model); ``joint`` (0-based) marks
    the motion of a joint, whose value is that joint's variable.  Exactly one is set.
    """

    kind: str  # ROT or TRANS
    axis: int  # 0, 1, 2 for x, y, z
    slot: int = -1
    joint: int = -1
    scale: float = 1.0  # the motion is scale · value (-1 for an axis along −x, −y, −z; a
    # mimic joint's multiplier times that, its value being its leader's variable)


@dataclass(frozen=True)
class StepChain:
    """Steps from the root frame to ``tool0``, then a point (and frame) per marker.

    ``markers[k]`` holds the value slots of marker k's ``(x, y, z)`` in tool0;
    ``marker_rotation`` the slots of marker 1's ``(yaw, pitch, roll)`` when orientations are
    measured (the marker frame is ``T(x, y, z) Rz(yaw) Ry(pitch) Rx(roll)`` in tool0).
    """

    steps: tuple[Step, ...]
    markers: tuple[tuple[int, int, int], ...]
    marker_rotation: tuple[int, int, int] | None = None

    @property
    def n_markers(self) -> int:
        return len(self.markers)


@dataclass(frozen=True)
class Evaluation:
    """Predicted marker positions and orientation, and their derivatives.

    ``points`` ``(N, K, 3)`` [m]; ``rotation`` ``(N, 3, 3)`` of marker 1's frame, or None;
    ``d_points`` ``(N, K, 3, S)`` and ``d_rotation`` ``(N, 3, S)`` (the rotation's change as an
    angular velocity in the root frame [rad per unit]) with respect to the requested slots,
    in the order asked, or None when no derivatives were asked for.
    """

    points: Array
    rotation: Array | None
    d_points: Array | None
    d_rotation: Array | None
    tool: Array | None = None  # (N, 4, 4) tool0 in the root frame, when asked for


def _rotate(F: Array, axis: int, c: Array | float, s: Array | float) -> None:
    i, j = _TURNED[axis]
    Fi, Fj = F[i], F[j]
    F[i], F[j] = c * Fi + s * Fj, c * Fj - s * Fi


def evaluate(
    chain: StepChain,
    values: Array,
    Q: Array,
    wanted: list[int] | None = None,
    tool: bool = False,
    contract: Array | None = None,
) -> Evaluation:
    """The chain at ``values`` (one per slot) for each row of ``Q`` ``(N, n)``.

    ``wanted``: the slots to differentiate with respect to (None: no derivatives);
    ``tool``: also return the tool0 frames; ``contract`` ``(S, P)``: return the derivatives
    multiplied by it (with respect to P parameters instead of the S slots), chunk by chunk,
    so that the ``(N, K, 3, S)`` array is never held.
    """
    Q = np.asarray(Q, dtype=float)
    N, K = Q.shape[0], chain.n_markers
    S = len(wanted) if wanted is not None else 0
    P = S if contract is None else contract.shape[1]
    column = {slot: c for c, slot in enumerate(wanted or [])}
    oriented = chain.marker_rotation is not None
    derivatives = wanted is not None
    points = np.empty((N, K, 3))
    rotation = np.empty((N, 3, 3)) if oriented else None
    d_points = np.zeros((N, K, 3, P)) if derivatives else None
    d_rotation = np.zeros((N, 3, P)) if derivatives and oriented else None
    tools = np.zeros((N, 4, 4)) if tool else None
    for start in range(0, N, CHUNK):
        sl = slice(start, min(start + CHUNK, N))
        m = sl.stop - sl.start
        dp: Array | None = None
        dr: Array | None = None
        if d_points is not None:  # derivatives wanted
            dp = d_points[sl] if contract is None else np.zeros((m, K, 3, S))
            if d_rotation is not None:  # and oriented
                dr = d_rotation[sl] if contract is None else np.zeros((m, 3, S))
        F = _evaluate_chunk(chain, values, Q[sl], column, derivatives, points[sl],
                            None if rotation is None else rotation[sl], dp, dr)  # fmt: skip
        if contract is not None and d_points is not None and dp is not None:
            d_points[sl] = (dp.reshape(-1, S) @ contract).reshape(m, K, 3, P)
            if d_rotation is not None and dr is not None:
                d_rotation[sl] = (dr.reshape(-1, S) @ contract).reshape(m, 3, P)
        if tools is not None:
            tools[sl, :3, :] = F.transpose(2, 1, 0)
            tools[sl, 3, 3] = 1.0
    return Evaluation(points, rotation, d_points, d_rotation, tools)


def _evaluate_chunk(
    chain: StepChain,
    values: Array,
    Q: Array,
    column: dict[int, int],
    derivatives: bool,
    points: Array,
    rotation: Array | None,
    d_points: Array | None,
    d_rotation: Array | None,
) -> Array:
    """Fills the outputs of one chunk; returns its tool0 frames ``(4, 3, m)``."""
    m = Q.shape[0]
    F = np.zeros((4, 3, m))
    for k in range(3):
        F[k, k] = 1.0
    # (column, kind, world axis, origin) of every differentiated step before tool0
    sites: list[tuple[int, str, Array, Array | None]] = []
    for step in chain.steps:
        if step.joint >= 0:
            value: Array | float = (
                Q[:, step.joint] if step.scale == 1.0 else step.scale * Q[:, step.joint]
            )
        else:
            value = step.scale * float(values[step.slot])
            if value == 0.0 and step.slot not in column:
                continue  # the identity
        if step.kind == ROT:
            _rotate(F, step.axis, np.cos(value), np.sin(value))
        else:
            F[3] = F[3] + value * F[step.axis]
        if step.slot in column:
            origin = F[3].copy() if step.kind == ROT else None
            sites.append((column[step.slot], step.kind, step.scale * F[step.axis], origin))

    for k, slots in enumerate(chain.markers):
        offset = [float(values[s]) for s in slots]
        p = F[3] + offset[0] * F[0] + offset[1] * F[1] + offset[2] * F[2]
        points[:, k] = p.T
        if not derivatives:
            continue
        assert d_points is not None
        for c, kind, w, o in sites:
            d_points[:, k, :, c] = (np.cross(w, p - o, axis=0) if kind == ROT else w).T
        for axis, slot in enumerate(slots):
            if slot in column:
                d_points[:, k, :, column[slot]] = F[axis].T

    if rotation is None:
        return F
    # marker 1's frame: tool0 · T(x, y, z) · Rz(yaw) Ry(pitch) Rx(roll); rotations about
    # the marker's own origin do not move it
    G = F[:3].copy()
    for axis, slot in zip((2, 1, 0), chain.marker_rotation or (), strict=True):
        angle = float(values[slot])
        if angle != 0.0:
            _rotate(G, axis, np.cos(angle), np.sin(angle))
        if derivatives and slot in column:
            assert d_rotation is not None
            d_rotation[:, :, column[slot]] = G[axis].T
    rotation[:] = G.transpose(2, 1, 0)  # (m, 3 rows, 3 columns)
    if derivatives:
        assert d_rotation is not None
        for c, kind, w, _ in sites:
            if kind == ROT:
                d_rotation[:, :, c] = w.T
    return F


# --- the compiled step chain: the residuals' Gram and the marker positions ---------------


@dataclass(frozen=True)
class Packed:
    """A step chain at given values, as :mod:`robokin.kinematics._numba_steps` takes it (its
    module docstring describes the arrays)."""

    ints: IntArray
    floats: Array
    kinds: IntArray
    offsets: Array
    marker_sites: IntArray
    ptr: IntArray
    col: IntArray
    val: Array
    n_params: int  # P
    turns: tuple[tuple[int, float], ...]  # (joint, scale) of each joint rotation, in order

    def args(self) -> tuple[Array | IntArray, ...]:
        return (self.ints, self.floats, self.kinds, self.offsets, self.marker_sites,
                self.ptr, self.col, self.val)  # fmt: skip


def pack(
    chain: StepChain, values: Array, wanted: list[int] | None = None, contract: Array | None = None
) -> Packed:
    """``chain`` at ``values`` for the compiled kernels: the differentiated slots ``wanted``
    (None: none) and their contraction ``contract`` ``(S, P)`` (None: the identity), kept
    as the sparse rows of its nonzero entries."""
    column = {slot: c for c, slot in enumerate(wanted or [])}
    D = np.eye(len(column)) if contract is None else np.asarray(contract, dtype=float)
    ints, floats, kinds, rows, turns = _pack_steps(chain, values, column)
    offsets = np.array([[float(values[s]) for s in slots] for slots in chain.markers])
    marker_sites = np.full((chain.n_markers, 3), -1, dtype=np.int64)
    for k, slots in enumerate(chain.markers):
        for axis, slot in enumerate(slots):
            if slot in column:
                marker_sites[k, axis] = len(rows)
                rows.append(column[slot])
    ptr, col, val = [0], [], []
    for r in rows:  # D's rows of the sites, in compressed form
        nonzero = np.flatnonzero(D[r])
        col.extend(nonzero.tolist())
        val.extend(D[r, nonzero].tolist())
        ptr.append(len(col))
    return Packed(np.array(ints, dtype=np.int64).reshape(-1, 5),
                  np.array(floats, dtype=float).reshape(-1, 3), np.array(kinds, dtype=np.int64),
                  offsets.reshape(-1, 3), marker_sites, np.array(ptr, dtype=np.int64),
                  np.array(col, dtype=np.int64), np.array(val, dtype=float),
                  D.shape[1], tuple(turns))  # fmt: skip


def _pack_steps(
    chain: StepChain, values: Array, column: dict[int, int]
) -> tuple[list[tuple[int, ...]], list[tuple[float, ...]], list[int], list[int],
           list[tuple[int, float]]]:  # fmt: skip
    """The steps' rows of :class:`Packed` (``ints``, ``floats``), each site's kind and row of
    ``D``, and the joint rotations ``(joint, scale)``; a constant step at zero that is not
    differentiated is left out (the identity)."""
    ints: list[tuple[int, ...]] = []
    floats: list[tuple[float, ...]] = []
    kinds: list[int] = []
    rows: list[int] = []
    turns: list[tuple[int, float]] = []
    for step in chain.steps:
        site, motion = -1, (0 if step.kind == ROT else 3) + step.axis
        if step.slot in column:
            site = len(kinds)
            kinds.append(0 if step.kind == ROT else 1)
            rows.append(column[step.slot])
        if step.joint >= 0:
            turn = len(turns) if step.kind == ROT else -1
            if step.kind == ROT:
                turns.append((step.joint, step.scale))
            ints.append((motion, step.axis, step.joint, site, turn))
            floats.append((step.scale, 0.0, 0.0))
            continue
        value = step.scale * float(values[step.slot])
        if value == 0.0 and site < 0:
            continue
        ints.append((motion, step.axis, -1, site, -1))
        trig = (float(np.cos(value)), float(np.sin(value)))
        floats.append((step.scale, *(trig if step.kind == ROT else (value, 0.0))))
    return ints, floats, kinds, rows, turns


def turn_trig(kernels: Kernels, packed: Packed, Q: Array) -> Array:
    """``(N, R, 2)``: cos and sin of each joint rotation of ``packed`` (``scale · q``) at the
    configurations ``Q`` — the same at every value of the other steps, so worth keeping."""
    Q = _c(Q)
    out = np.empty((len(Q), len(packed.turns), 2))
    joints = np.array([j for j, _ in packed.turns], dtype=np.int64)
    scales = np.array([s for _, s in packed.turns], dtype=float)
    in_slices(len(Q), lambda a, b: kernels.turn_trig(Q[a:b], joints, scales, out[a:b]), "trig")
    return out


# numba's saving on the step chain per joint-configuration, relative to fk_batch's numpy time
# (the weight of robokin.kinematics.backend.resolve_backend): the numpy chain's Jacobian and
# its Gram cost about thirteen numpy fk_batch passes, its positions alone about one
GRAM_WEIGHT = 10.0
POSITIONS_WEIGHT = 1.0


def compiled_steps(N: int, n: int, weight: float = GRAM_WEIGHT) -> Kernels | None:
    """The compiled step kernels when the backend runs numba for a batch of ``N``
    configurations of ``n`` joints (``weight``: :data:`GRAM_WEIGHT` or
    :data:`POSITIONS_WEIGHT`), else None (numpy).  Under ``"auto"`` a batch whose own
    numpy time pays for loading numba loads it at once
    (:func:`robokin.kinematics.backend.load_for`)."""
    load_for(N * n * weight)  # a batch whose numpy time alone pays for the load waits for it
    if resolve_backend(None, N, n, weight) != "numba":
        return None
    return aot.module("robokin.kinematics._numba_steps")


def point_gram(kernels: Kernels, packed: Packed, Q: Array, trig: Array, points: Array,
               weight: float, out: Array | None = None) -> Array:  # fmt: skip
    """``G = AᵀA`` ``(P + 1, P + 1)`` of ``A = [J | r]``, the weighted position residuals
    ``r = weight · (p(Q) − points)`` (``points`` ``(N, K, 3)`` [m]) flattened sample by
    sample and their Jacobian with respect to ``packed``'s P parameters, without holding J;
    the residuals also into ``out`` ``(N, 3K)`` if given; ``trig``: :func:`turn_trig`.  On
    :func:`~robokin.kinematics.backend.in_slices`' threads, the slices' Grams summed in
    order (the same bits on any number of threads)."""
    Q, points = _c(Q), _c(points)
    P, K3, args = packed.n_params, 3 * points.shape[1], packed.args()
    per = max(1, _GRAM_ROWS // K3)  # samples per block
    parts: dict[int, Array] = {}

    def run(a: int, b: int) -> None:
        G, A = np.zeros((P + 1, P + 1)), np.empty((per * K3, P + 1))
        for start in range(a, b, per):
            stop = min(start + per, b)
            rows = A[: (stop - start) * K3]
            kernels.rows(Q[start:stop], trig[start:stop], *args, points[start:stop],
                         float(weight), rows)  # fmt: skip
            G += rows.T @ rows  # BLAS's rank update: several times the compiled loops' pace
            if out is not None:
                out[start:stop] = rows[:, P].reshape(-1, K3)
        parts[a] = G

    in_slices(len(Q), run, "steps-gram")
    return np.sum([parts[a] for a in sorted(parts)], axis=0)  # in order: deterministic


def point_rows(
    kernels: Kernels, packed: Packed, Q: Array, trig: Array, points: Array, weight: float
) -> Array:
    """``A = [J | r]`` ``(N · 3K, P + 1)`` as :func:`point_gram` sums it, for a block of
    samples small enough to hold (on the calling thread)."""
    Q, points = _c(Q), _c(points)
    A = np.empty((len(Q) * 3 * points.shape[1], packed.n_params + 1))
    kernels.rows(Q, _c(trig), *packed.args(), points, float(weight), A)
    return A


_GRAM_ROWS = 6144  # rows [J | r] per rank update of point_gram: a block stays in cache


def point_errors(kernels: Kernels, packed: Packed, Q: Array, trig: Array, points: Array) -> Array:
    """The markers' positions at ``Q`` minus ``points``, ``(N, K, 3)`` [m]; ``trig``:
    :func:`turn_trig`."""
    Q, points = _c(Q), _c(points)
    errors = np.empty(points.shape)
    kernel, args = kernels.positions, (packed.ints, packed.floats, packed.offsets)
    in_slices(
        len(Q), lambda a, b: kernel(Q[a:b], trig[a:b], *args, points[a:b], errors[a:b]), "steps"
    )
    return errors


def frame_moments(
    kernels: Kernels, packed: Packed, Q: Array, trig: Array, points: Array
) -> tuple[Array, Array]:
    """The mean ``(M,)`` and the Gram about it ``(M, M)`` of ``z = [x, y, z, o, points]``
    over the configurations ``Q``: tool0's axes and origin ``(12,)`` at each (``packed``'s
    frame before its markers), then its ``points`` ``(N, K, 3)`` [m] (``M = 12 + 3K``); what a
    registration of the frames onto the points needs (:mod:`robokin.calibration.registration`),
    in one pass that holds no frame.  ``trig``: :func:`turn_trig`."""
    Q, points = _c(Q), _c(points)
    N, M = len(Q), 12 + 3 * points.shape[1]
    shift = np.zeros(M)  # about a rough mean: the sums of squares then cancel little
    shift[12:] = points[:: max(1, N // 1024)].reshape(-1, M - 12).mean(axis=0)
    parts: dict[int, tuple[Array, Array]] = {}

    def run(a: int, b: int) -> None:
        S1, S2 = np.zeros(M), np.zeros((M, M))
        kernels.moments(Q[a:b], trig[a:b], packed.ints, packed.floats, points[a:b], shift, S1, S2)
        parts[a] = S1, S2

    in_slices(N, run, "steps")
    S1 = np.sum([parts[a][0] for a in sorted(parts)], axis=0)  # in order: deterministic
    S2 = np.sum([parts[a][1] for a in sorted(parts)], axis=0)
    S2 = np.triu(S2) + np.triu(S2, 1).T
    return shift + S1 / N, S2 - np.outer(S1, S1) / N


def _c(a: Array) -> Array:
    return np.ascontiguousarray(a, dtype=float)


def _warm() -> None:
    """The compiled step kernels once on a tiny chain, with the argument types of the real
    calls (:func:`robokin.kinematics.backend.on_load`): a calibration then finds their
    machine code loaded by the background load."""
    kernels = importlib.import_module("robokin.kinematics._numba_steps")
    steps = (Step(ROT, 2, joint=0), Step(TRANS, 0, slot=0), Step(ROT, 1, slot=1))
    packed = pack(StepChain(steps, ((2, 3, 4),)), np.array([0.1, 0.2, 0.0, 0.0, 0.05]), [0, 1, 4])
    Q, points = np.zeros((2, 1)), np.zeros((2, 1, 3))
    trig = turn_trig(kernels, packed, Q)
    point_gram(kernels, packed, Q, trig, points, 1.0, np.empty((2, 3)))
    point_rows(kernels, packed, Q, trig, points, 1.0)
    point_errors(kernels, packed, Q, trig, points)
    frame_moments(kernels, packed, Q, trig, points)


on_load(_warm)
