"""Inverse kinematics: the joint values that put the arm's tip (or a marker) at targets.

A target is a position (a 3-D task) or a pose (a full-pose task) of the driven frame: the tip
(``tool0`` of a table), or with set-up frames (a calibration's ``world`` and ``marker``) the
marker, the target then given in the instrument frame.  The solver, batched over targets:

1. **Levenberg–Marquardt** from the start (default the middle of the limits): the step
   ``(JᵀJ + λ s I)⁻¹ Jᵀ e`` on the tip Jacobian, ``e`` the position error [m] and for full
   poses the rotation vector of ``R_target R(q)ᵀ`` [rad]; ``s`` is the mean of ``diag(JᵀJ)``;
   λ shrinks 3× after a step that lowers ``|e|²`` and grows 4× after one that does not (the
   step is then not taken).  A step moving any joint more than 0.5 [rad or m] is scaled down
   to that, which keeps the first steps from a singular start (the UR5 at q = 0) sane.
2. **Limits** by projection: every step is clipped into the limits (a revolute joint whose
   range spans a full turn is turned back by 2π instead, the same pose), and a joint at a limit
   whose step points outwards is left out of that step (its column of J set to zero).
3. **Restarts**: a target not reached after ``iterations`` steps, or whose progress stalls
   (λ above 1e12, or five accepted steps each gaining less than 1e-6 of the cost), starts
   again from a random configuration within the limits (seeded), up to ``restarts`` times
   (four at a time, batched); the best attempt is kept.  A restarted target may end on
   another branch than its start's.
4. **Redundancy** (more joints than task dimensions): from the reached configuration, steps
   ``J⁺e + (I - J⁺J)(q_start - q)`` move along the solutions towards the start until the
   difference is normal to them (the nearest solution, locally), followed by LM to polish;
   kept when it is nearer the start and still reaches the target.
5. **Errors** are measured with Pinocchio's forward kinematics at the final joint values: the
   position distance [m] and the rotation angle [rad]; a target is ``converged`` when both are
   within ``tol`` (1e-9 by default).

Steps 1-4 run batched in numpy, or, where the backend is numba and the chain has no mimic
joints, as compiled scalar code one target at a time (``_Problem.compiled``): the same steps,
the same solutions from warm starts to rounding.  See docs/ik.md ("Inverse kinematics
(robokin ik)").
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from robokin.errors import RobokinError
from robokin.inverse.arm import Arm, load_arm
from robokin.inverse.frames import Frames, frames_from_mapping, read_frames
from robokin.kinematics.backend import compiled_chain, on_load
from robokin.kinematics.chain_kernels import chain_kinematics
from robokin.model.dh import Table
from robokin.model.spatial import Array, BoolArray, IntArray, invert, rpy_to_matrix

if TYPE_CHECKING:
    from robokin.model.chain import Chain
    from robokin.urdf.arm import UrdfArm

log = logging.getLogger(__name__)

TOLERANCE = 1e-9  # [m] and [rad]
ITERATIONS = 100  # LM steps per attempt
RESTARTS = 40  # further attempts from random configurations
RESTART_WIDTH = 4  # of them tried at once for each target
_NEAREST_STEPS = 30
MAX_STEP = 0.5  # [rad or m] per joint and step
CHAIN_PASSES = 100  # fk_batch configurations of numpy time per target, for the backend


@dataclass(frozen=True, eq=False)
class IKResult:
    """Joint values ``q`` ``(N, n)`` [rad, m], the remaining errors and which targets were met.

    ``error_pos`` ``(N,)`` is the distance [m] of the driven point from its target,
    ``error_rot`` ``(N,)`` the rotation angle [rad] left for full poses (None for 3-D tasks);
    ``converged`` ``(N,)`` is True where both are within the tolerance; ``joint_names`` the
    chain's joints (a URDF's names, or ``joint1`` … for a table).
    """

    q: Array = field(repr=False)
    error_pos: Array = field(repr=False)
    error_rot: Array | None = field(repr=False)
    converged: BoolArray = field(repr=False)
    joint_names: tuple[str, ...] = ()

    @property
    def full_pose(self) -> bool:
        return self.error_rot is not None

    def to_dict(self) -> dict[str, Any]:
        return {
            "joint_names": list(self.joint_names),
            "q": self.q.tolist(),
            "error_pos": self.error_pos.tolist(),
            "error_rot": None if self.error_rot is None else self.error_rot.tolist(),
            "converged": self.converged.tolist(),
        }


# ---------------------------------------------------------------------------- inputs


def as_targets(targets: ArrayLike) -> tuple[Array, Array | None]:
    """Positions ``(N, 3)`` [m] and rotations ``(N, 3, 3)`` (None for 3-D tasks) from
    ``(N, 3)`` positions, ``(N, 6)`` x y z roll pitch yaw [m, rad] or ``(N, 4, 4)`` poses
    (or one of each)."""
    T = np.asarray(targets, dtype=float)
    if T.ndim == 1 or T.shape == (4, 4):
        T = T[None]
    if T.ndim == 3 and T.shape[1:] == (4, 4):
        return T[:, :3, 3].copy(), T[:, :3, :3].copy()
    if T.ndim == 2 and T.shape[1] == 3:
        return T.copy(), None
    if T.ndim == 2 and T.shape[1] == 6:
        return T[:, :3].copy(), np.array([rpy_to_matrix(r) for r in T[:, 3:]]).reshape(-1, 3, 3)
    raise RobokinError(
        f"targets must be (N, 3) positions, (N, 6) positions and rpy or (N, 4, 4) poses,"
        f" got shape {T.shape}"
    )


def as_frames(frames: Frames | Mapping[str, Any] | str | Path | None) -> Frames | None:
    """Frames from a :class:`Frames`, a ``{"world": …, "marker": …}`` mapping (4×4 matrices
    or ``{"matrix": 4×4}``) or a calibration.json path."""
    if frames is None or isinstance(frames, Frames):
        return frames
    if isinstance(frames, str | Path):
        return read_frames(frames)
    return frames_from_mapping(frames)


def _starts(arm: Arm, start: ArrayLike | None, N: int) -> Array:
    if start is None:
        return np.tile(arm.middle(), (N, 1))
    Q = np.asarray(start, dtype=float)
    if Q.ndim == 1:
        Q = np.tile(Q, (N, 1))
    if Q.shape != (N, arm.n) or not np.all(np.isfinite(Q)):
        raise RobokinError(
            f"start must be {arm.n} finite joint values or an ({N}, {arm.n}) array,"
            f" got shape {Q.shape}",
            value=Q.shape,
        )
    return np.clip(Q, arm.lower, arm.upper)


# ---------------------------------------------------------------------------- the solver


def rotation_vectors(R: Array) -> Array:
    """The rotation vectors ``(N, 3)`` [rad] (axis × angle in [0, π]) of rotations ``(N, 3, 3)``.

    From the skew part ``sin θ · axis`` and ``cos θ`` off the trace; past θ ≈ 2.7 rad, where
    the skew part fades, the axis is read off the symmetric part ``(1 - cos θ) axis axisᵀ``
    instead, its sign from the skew part.
    """
    w = 0.5 * np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0],
                        R[:, 1, 0] - R[:, 0, 1]], axis=1)  # fmt: skip
    c = np.clip(0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0), -1.0, 1.0)
    s = np.linalg.norm(w, axis=1)
    theta = np.arctan2(s, c)
    out = w * np.where(s > 0.0, theta / np.where(s > 0.0, s, 1.0), 1.0)[:, None]
    far = np.flatnonzero(c < -0.9)
    if far.size:
        S = 0.5 * (R[far] + R[far].transpose(0, 2, 1)) - c[far, None, None] * np.eye(3)
        j = np.argmax(np.diagonal(S, axis1=1, axis2=2), axis=1)
        rows = np.arange(far.size)
        axis = S[rows, :, j] / np.sqrt((1.0 - c[far]) * S[rows, j, j])[:, None]
        sign = np.where(np.einsum("ij,ij->i", axis, w[far]) < 0.0, -1.0, 1.0)
        out[far] = axis * (sign * theta[far])[:, None]
    return out


@dataclass
class _Problem:
    """Targets in the model's root frame and the driven frame in the last joint's frame."""

    arm: Arm
    P: Array  # (N, 3)
    R: Array | None  # (N, 3, 3)
    T_last_tip: Array
    tol: float
    backend: str = "numpy"  # of the batched chain, chosen once for the whole problem

    @property
    def m(self) -> int:
        return 3 if self.R is None else 6

    def residuals(self, Q: Array, rows: IntArray) -> tuple[Array, Array]:
        """Errors ``e`` ``(K, m)`` and Jacobians ``(K, m, n)`` for targets ``rows`` at ``Q``."""
        T, J = chain_kinematics(self.arm.chain, Q, self.T_last_tip, self.backend)
        e = self.P[rows] - T[:, :3, 3]
        if self.R is not None:
            left = self.R[rows] @ T[:, :3, :3].transpose(0, 2, 1)
            e = np.hstack([e, rotation_vectors(left)])
        return e, J[:, : self.m]

    @functools.cached_property
    def compiled(self) -> tuple[Any, tuple[Any, ...]] | None:
        """The compiled steps (:mod:`robokin.kinematics.backend`'s ``compiled_chain``) and
        their arguments ``(P, R, full, model, limits)``, when the backend is numba and the
        chain has no mimic joints (the steps take the variables as the joints' values)."""
        chain = self.arm.chain
        if self.backend != "numba" or chain.follow is not None:
            return None
        R = np.zeros((len(self.P), 3, 3)) if self.R is None else np.ascontiguousarray(self.R)
        revolute = np.ascontiguousarray(chain.revolute)
        model = (np.ascontiguousarray(chain.placements), np.ascontiguousarray(chain.signed_axes),
                 revolute, np.ascontiguousarray(self.T_last_tip))  # fmt: skip
        lower, upper = np.ascontiguousarray(self.arm.lower), np.ascontiguousarray(self.arm.upper)
        limits = (lower, upper, revolute & (upper - lower >= 2.0 * np.pi))
        full = self.R is not None
        return compiled_chain(), (np.ascontiguousarray(self.P), R, full, model, limits)

    def reached(self, e: Array, margin: float = 1e-3) -> BoolArray:
        """Errors within ``margin`` × the tolerance: LM stops there, well inside it (one
        more step costs little where convergence is quadratic); restarts use margin 1."""
        ok = np.linalg.norm(e[:, :3], axis=1) <= margin * self.tol
        if self.R is not None:
            ok &= np.linalg.norm(e[:, 3:], axis=1) <= margin * self.tol
        return ok


def _step(J: Array, e: Array, lam: Array, q: Array, lower: Array, upper: Array) -> Array:
    """The damped step, leaving out joints at a limit that it would push beyond."""

    def solve(J: Array, e: Array, lam: Array) -> Array:
        JtJ = J.transpose(0, 2, 1) @ J
        scale = np.maximum(np.trace(JtJ, axis1=1, axis2=2) / J.shape[2], 1e-12)
        A = JtJ + (lam * scale)[:, None, None] * np.eye(J.shape[2])
        return np.linalg.solve(A, (J.transpose(0, 2, 1) @ e[:, :, None]))[:, :, 0]

    dq = solve(J, e, lam)
    blocked = ((q <= lower) & (dq < 0.0)) | ((q >= upper) & (dq > 0.0))
    rows = np.flatnonzero(blocked.any(axis=1))
    if rows.size:
        dq[rows] = solve(J[rows] * ~blocked[rows, None, :], e[rows], lam[rows])
    return dq * np.minimum(1.0, MAX_STEP / np.maximum(np.abs(dq).max(axis=1), 1e-300))[:, None]


def _project(arm: Arm, q: Array) -> Array:
    """Into the limits: a revolute joint whose range spans a full turn is turned back by 2π
    past a limit (the same pose), any other joint clipped."""
    full = arm.revolute & (arm.upper - arm.lower >= 2.0 * np.pi)
    if full.any():
        turn = 2.0 * np.pi
        q = np.where(full & (q > arm.upper), q - turn, q)
        q = np.where(full & (q < arm.lower), q + turn, q)
    return np.clip(q, arm.lower, arm.upper)


def _lm(problem: _Problem, Q: Array, rows: IntArray, iterations: int) -> tuple[Array, Array, Array]:
    """LM from ``Q`` for targets ``rows``: the final joint values, squared errors and
    errors."""
    if problem.compiled is not None:
        kernels, (P, R, full, model, limits) = problem.compiled
        q, cost, E = (
            np.array(Q, dtype=float, order="C"),
            np.empty(len(rows)),
            np.zeros((len(rows), 6)),
        )
        kernels.lm(q, np.ascontiguousarray(rows, dtype=np.int64), P, R, full, model, limits,
                   problem.tol, iterations, MAX_STEP, cost, E)  # fmt: skip
        return q, cost, E[:, : problem.m]
    arm = problem.arm
    q = np.clip(Q, arm.lower, arm.upper)
    e, J = problem.residuals(q, rows)
    cost = np.einsum("ij,ij->i", e, e)
    lam = np.full(len(rows), 1e-3)
    stalls = np.zeros(len(rows), dtype=int)
    live = ~problem.reached(e)
    for _ in range(iterations):
        k = np.flatnonzero(live)
        if not k.size:
            break
        q_try = _project(arm, q[k] + _step(J[k], e[k], lam[k], q[k], arm.lower, arm.upper))
        e_try, J_try = problem.residuals(q_try, rows[k])
        cost_try = np.einsum("ij,ij->i", e_try, e_try)
        better = cost_try < cost[k]
        good = k[better]
        gain = (cost[good] - cost_try[better]) / np.maximum(cost[good], 1e-300)
        stalls[good] = np.where(gain < 1e-6, stalls[good] + 1, 0)
        q[good], e[good], J[good], cost[good] = (
            q_try[better],
            e_try[better],
            J_try[better],
            cost_try[better],
        )
        lam[good] = np.maximum(lam[good] / 3.0, 1e-12)
        lam[k[~better]] *= 4.0
        live[k] = ~problem.reached(e[k]) & (lam[k] < 1e12) & (stalls[k] < 5)
    return q, cost, e


def _random_starts(arm: Arm, count: int, rng: np.random.Generator) -> Array:
    lo = np.where(np.isfinite(arm.lower), arm.lower, np.where(arm.revolute, -np.pi, -1.0))
    hi = np.where(np.isfinite(arm.upper), arm.upper, np.where(arm.revolute, np.pi, 1.0))
    return rng.uniform(lo, hi, size=(count, arm.n))


def _solve(problem: _Problem, Q0: Array, iterations: int, restarts: int, seed: int) -> Array:
    """Steps 1-3 of the module docstring: the best joint values found for every target."""
    N = len(Q0)
    rows = np.arange(N)
    q, cost, e = _lm(problem, Q0, rows, iterations)  # e: the errors at q, as residuals gives
    rng = np.random.default_rng(seed)
    left = restarts
    while left > 0:
        failed = np.flatnonzero(~problem.reached(e, margin=1.0))
        if not failed.size:
            break
        # a few random starts per target at once: fewer rounds of small batches
        width = min(left, RESTART_WIDTH)
        left -= width
        log.debug("ik: restarting %d targets %d times", failed.size, width)
        copies = np.repeat(failed, width)
        starts = _random_starts(problem.arm, copies.size, rng)
        q_new, cost_new, e_new = _lm(problem, starts, copies, iterations)
        best = cost_new.reshape(-1, width).argmin(axis=1) + width * np.arange(failed.size)
        better = cost_new[best] < cost[failed]
        q[failed[better]], cost[failed[better]] = q_new[best[better]], cost_new[best[better]]
        e[failed[better]] = e_new[best[better]]
    return q


def _nearest(problem: _Problem, q: Array, Q0: Array, iterations: int) -> Array:
    """Step 4 of the module docstring for the targets reached with more joints than the task
    has dimensions."""
    arm = problem.arm
    if arm.n <= problem.m:
        return q
    if problem.compiled is not None:
        kernels, (P, R, full, model, limits) = problem.compiled
        out = np.empty_like(q)
        kernels.nearest(np.ascontiguousarray(q), np.ascontiguousarray(Q0, dtype=float), P, R,
                        full, model, limits, problem.tol, iterations, MAX_STEP, _NEAREST_STEPS,
                        out)  # fmt: skip
        return out
    e, _J = problem.residuals(q, np.arange(len(q)))
    rows = np.flatnonzero(problem.reached(e, margin=1.0))
    if not rows.size:
        return q
    x = q[rows].copy()
    live = np.arange(rows.size)  # a target leaves once its step towards the start is nil
    for _ in range(_NEAREST_STEPS):
        e, J = problem.residuals(x[live], rows[live])
        d = Q0[rows[live]] - x[live]
        jp_e, jp_jd = _pinv_products(J, e, d)
        toward = d - jp_jd
        x[live] = np.clip(x[live] + jp_e + toward, arm.lower, arm.upper)
        live = live[np.abs(toward).max(axis=1) >= 1e-12]
        if not live.size:
            break
    x, _cost, _e = _lm(problem, x, rows, iterations)
    e, _J = problem.residuals(x, rows)
    keep = problem.reached(e, margin=1.0) & (
        np.linalg.norm(x - Q0[rows], axis=1) < np.linalg.norm(q[rows] - Q0[rows], axis=1)
    )
    out = q.copy()
    out[rows[keep]] = x[keep]
    return out


def _pinv_products(J: Array, e: Array, d: Array) -> tuple[Array, Array]:
    """``J⁺ e`` and ``J⁺ J d`` ``(K, n)`` for Jacobians ``(K, m, n)``: by the normal equations
    ``J⁺ = Jᵀ (J Jᵀ)⁻¹`` where J is well conditioned (a smallest Cholesky pivot of ``J Jᵀ``
    above 1e-10 of its largest diagonal entry keeps σ_min/σ_max far above pinv's cut), else
    by ``np.linalg.pinv(J, rcond=1e-8)``; as the compiled step does."""
    Jt = J.transpose(0, 2, 1)
    G = J @ Jt
    rhs = np.stack([e, (J @ d[:, :, None])[:, :, 0]], axis=2)  # (K, m, 2)
    try:
        pivots = np.diagonal(np.linalg.cholesky(G), axis1=1, axis2=2) ** 2
        good = pivots.min(axis=1) > 1e-10 * np.diagonal(G, axis1=1, axis2=2).max(axis=1)
    except np.linalg.LinAlgError:  # one of them not positive definite
        good = np.zeros(len(J), dtype=bool)
    out = np.empty((len(J), J.shape[2], 2))
    out[good] = Jt[good] @ np.linalg.solve(G[good], rhs[good])
    bad = ~good
    if bad.any():
        out[bad] = np.linalg.pinv(J[bad], rcond=1e-8) @ rhs[bad]
    return out[:, :, 0], out[:, :, 1]


def _length(v: Array) -> float:
    """``np.linalg.norm(v)`` of a vector, bit for bit (``√(v·v)``), without its overhead."""
    return math.sqrt(v.dot(v))


def _errors(problem: _Problem, q: Array) -> tuple[Array, Array | None]:
    """Step 5: distances [m] and angles [rad] from Pinocchio's kinematics."""
    arm = problem.arm
    model = arm.model
    data = model.createData()
    tip = model.getFrameId(arm.tip, pin.BODY)  # a link: a joint may share its name
    T_tip_driven = invert(arm.T_last_tip) @ problem.T_last_tip
    marker = None if np.array_equal(T_tip_driven, np.eye(4)) else pin.SE3(T_tip_driven)
    H = np.empty((len(q), 4, 4))
    mimics = arm.chain.follow is not None
    kinematics, frame = pin.forwardKinematics, pin.updateFramePlacement
    for k, qk in enumerate(q):
        kinematics(model, data, arm.model_q(qk) if mimics else qk)
        oMt = frame(model, data, tip)
        # (a product with the identity is exact: skipped)
        H[k] = (oMt if marker is None else oMt * marker).homogeneous
    # the differences and rotation products as one batch: the same bits as one by one
    pos = np.array([_length(v) for v in problem.P - H[:, :3, 3]])
    R = problem.R
    if R is None:
        return pos, None
    left = R.transpose(0, 2, 1) @ H[:, :3, :3]
    log3 = pin.log3
    return pos, np.array([_length(log3(M)) for M in left])


def ik(
    model: Table | UrdfArm | Chain | Arm | str | Path,
    targets: ArrayLike,
    start: ArrayLike | None = None,
    frames: Frames | Mapping[str, Any] | str | Path | None = None,
    *,
    base: str | None = None,
    tip: str | None = None,
    tol: float = TOLERANCE,
    iterations: int = ITERATIONS,
    restarts: int = RESTARTS,
    seed: int = 0,
) -> IKResult:
    """Solve inverse kinematics for every target (see the module docstring).

    ``model``: a table, a URDF arm or a chain (:func:`robokin.load`, placement corrections
    included), a built-in arm name, a table file or a ``.urdf`` file (its chain from
    ``base`` to ``tip``).  ``targets``: see :func:`as_targets`; in the chain's base link, or
    with ``frames`` in the instrument frame (the marker is then driven to them).  ``start``:
    joint values ``(n,)`` or ``(N, n)`` [rad, m], clipped into the limits; default the middle
    of the limits.  ``frames``: the set-up, ``{"world": 4×4, "marker": 4×4}`` [m] or a
    calibration.json path (default: targets in the base link, tool0 driven).  ``base``,
    ``tip``: the URDF chain's links (default: the root, and the leaf ``robokin dh`` takes).
    ``tol`` [m, rad]: when a target counts as reached; ``iterations``: Levenberg–Marquardt
    steps per attempt; ``restarts``: seeded random restarts for targets that stall;
    ``seed``: their seed.

    Returns an :class:`IKResult` (``q`` ``(N, n)``, ``error_pos`` [m], ``error_rot`` [rad]
    or None, ``converged``); targets not reached keep the nearest configuration found.
    Raises :class:`RobokinError` for targets, starts or a tolerance of the wrong shape or
    not finite, :class:`TargetError` for frames that are not rigid transforms (or a
    calibration.json without them), :class:`TableError` for a model that cannot be loaded.
    """
    arm = load_arm(model, base, tip)
    P, R = as_targets(targets)
    setup = as_frames(frames)
    world = np.eye(4) if setup is None else setup.world
    marker = np.eye(4) if setup is None else setup.marker
    T_root_inst = arm.T_root_base @ invert(world)
    P_root = P @ T_root_inst[:3, :3].T + T_root_inst[:3, 3]
    R_root = None if R is None else T_root_inst[:3, :3] @ R
    if not (tol > 0.0 and np.all(np.isfinite(P))):
        raise RobokinError("targets must be finite and tol positive")
    from robokin.kinematics.batch import resolve_backend

    # a target costs numpy about CHAIN_PASSES fk_batch configurations' time (the steps with
    # their Jacobians, the redundancy step): what the compiled steps would save
    backend = resolve_backend(None, len(P), arm.n, weight=CHAIN_PASSES)
    problem = _Problem(arm, P_root, R_root, arm.T_last_tip @ marker, tol, backend)
    Q0 = _starts(arm, start, len(P))
    seeds = Q0
    if R_root is not None:  # the UR geometry's closed form, where the arm has or is near it
        from robokin.inverse.closed_form_ur import seeds as closed_form_seeds

        T_root = np.zeros((len(P), 4, 4))
        T_root[:, :3, :3], T_root[:, :3, 3], T_root[:, 3, 3] = R_root, P_root, 1.0
        seeds = closed_form_seeds(arm, T_root, problem.T_last_tip, Q0, backend)
    q = _solve(problem, seeds, iterations, restarts, seed)
    q = _nearest(problem, q, Q0, iterations)
    pos, rot = _errors(problem, q)
    converged = (pos <= tol) & (True if rot is None else rot <= tol)
    return IKResult(
        q=q, error_pos=pos, error_rot=rot, converged=converged, joint_names=arm.joint_names
    )


def _warm() -> None:
    """``ik`` once on two UR5 targets, full poses and positions, from the closed form's seeds
    and from a start (:func:`robokin.kinematics.backend.on_load`): the background load then
    leaves none of the solver's compiled steps to load on a caller's path."""
    from robokin.kinematics.batch import fk_batch
    from robokin.model.tables import load_table

    table = load_table("ur5")
    Q = np.array([[0.1, -1.0, 1.2, 0.3, 0.5, 0.2], [0.4, -0.5, 0.8, -0.3, 1.0, -0.2]])
    T = fk_batch(table, Q, backend="numpy")
    ik(table, T)
    ik(table, T[:, :3, 3], start=Q + 0.1)


on_load(_warm)
