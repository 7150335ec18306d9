"""Batched kinematics of a general :class:`~robokin.model.chain.Chain`: tip poses and the tip
Jacobian for many configurations at once.

One kernel family serves inverse kinematics, :func:`robokin.fk_batch` of a URDF chain and of
a table with placement corrections.  Per configuration it walks the chain once: the running
frame times joint i's placement, then its motion about (or along) the signed axis.  Two
backends compute the same thing, chosen by :func:`robokin.kinematics.backend.resolve_backend`:
the compiled one (:mod:`robokin.kinematics._numba_chain`, Rodrigues' formula about the axis,
one configuration at a time) and numpy here, over chunks of configurations, with every joint
first turned to move about its own z (a change of basis folded into the placements, exact
for axes along ±x, ±y, ±z) so that a turn updates two columns of the frame.  The tests hold
both to Pinocchio at 1e-12.
Mimic joints take ``follow @ q + shift``; a follower's Jacobian column adds to its leader's,
times its multiplier.
"""

from __future__ import annotations

import functools

import numpy as np

from robokin.errors import RobokinError
from robokin.kinematics.backend import PARALLEL_MIN, compiled_chain, in_slices, resolve_backend
from robokin.model.chain import Chain
from robokin.model.spatial import Array

_CHUNK = 8192  # configurations per numpy pass: a chunk's temporaries stay in cache


def _rotations(axis: Array, angles: Array) -> Array:
    """``(N, 3, 3)`` rotations by ``angles`` [rad] about the unit ``axis`` (Rodrigues)."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angles)[:, None, None], np.cos(angles)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def check_configurations(chain: Chain, Q: Array) -> Array:
    """``Q`` as a C-contiguous float ``(N, n)`` array; raises :class:`RobokinError`."""
    Q = np.asarray(Q, dtype=float)
    if Q.ndim != 2 or Q.shape[1] != chain.n:
        raise RobokinError(
            f"expected an (N, {chain.n}) array of joint values, got shape {Q.shape}",
            value=Q.shape,
        )
    return np.require(Q, requirements=("C", "W"))


def chain_kinematics(
    chain: Chain,
    Q: Array,
    T_last_tip: Array | None = None,
    backend: str | None = None,
    jacobian: bool = True,
) -> tuple[Array, Array]:
    """``T_base_tip`` ``(N, 4, 4)`` and the tip Jacobian ``(N, 6, n)`` (linear [m], angular;
    in base axes at the tip point, as Pinocchio's LOCAL_WORLD_ALIGNED) at ``Q`` ``(N, n)``.

    ``T_last_tip``: another tip in the last joint's frame (default the chain's);
    ``backend`` as :func:`robokin.kinematics.backend.resolve_backend`; ``jacobian`` False
    leaves the Jacobian unset (poses only).
    """
    last = chain.T_last_tip if T_last_tip is None else T_last_tip
    values = np.ascontiguousarray(chain.joint_values(Q), dtype=float)
    N, m = len(values), chain.moving
    T, J = np.empty((N, 4, 4)), np.empty((N, 6, m) if jacobian else (0, 6, m))
    if N and resolve_backend(backend, N, m) == "numba":
        kernel = compiled_chain().chain
        args = (chain.placements, chain.signed_axes, chain.revolute, np.ascontiguousarray(last))
        if N < PARALLEL_MIN:  # one call: the small batches of ik's iterations
            kernel(values, *args, T, J, jacobian)
        else:
            in_slices(N, lambda a, b: kernel(values[a:b], *args, T[a:b],
                                              J[a:b] if jacobian else J, jacobian))  # fmt: skip
    else:
        for a in range(0, N, _CHUNK):
            b = min(a + _CHUNK, N)
            _chain_numpy(chain, values[a:b], last, T[a:b], J[a:b] if jacobian else None)
    if jacobian and chain.follow is not None:
        return T, J @ chain.follow
    return T, J


def _onto_z(u: Array) -> Array:
    """A rotation ``A`` with ``A e_z = u`` (exact for an axis along ±x, ±y or ±z)."""
    e = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = e - (e @ u) * u
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(u, x), u])


@functools.lru_cache(maxsize=64)
def _z_form(chain: Chain) -> tuple[Array, Array]:
    """The chain with every joint turned to move about (along) its +z: the placements
    ``B_{k-1}ᵀ · placement_k · B_k`` (``B_k`` takes z onto joint k's signed axis), and
    ``B_lastᵀ``, which goes before the tip.  For a table's joints ``B_k`` is the identity,
    and for a flipped one a half turn about x."""
    placements = np.empty_like(chain.placements)
    back = np.eye(4)
    for k, u in enumerate(chain.signed_axes):
        B = np.eye(4)
        B[:3, :3] = _onto_z(u)
        placements[k] = back @ chain.placements[k] @ B
        back = B.T
    return placements, back


def _chain_numpy(chain: Chain, values: Array, last: Array, T_out: Array, J: Array | None) -> None:
    """The numpy backend: the frame as ``(4, 3, N)`` columns (x, y, z, origin in the base),
    every joint about its z, a placement one 3×3 product with all the columns at once."""
    placements, back = _z_form(chain)
    N, m = values.shape
    F = np.zeros((4, 3, N))
    for k in range(3):
        F[k, k] = 1.0
    V = np.ascontiguousarray(values.T)  # (m, N): each joint's values contiguous
    C, S = np.cos(V), np.sin(V)
    x, y = np.empty((3, N)), np.empty((3, N))
    axes, origins = [], []
    for i in range(m):
        F = _place(F, placements[i])
        axes.append(F[2])  # neither motion below moves z, nor a turn the origin
        origins.append(F[3])
        if chain.revolute[i]:
            np.multiply(F[0], C[i], out=x)
            x += np.multiply(F[1], S[i], out=y)
            np.multiply(F[1], C[i], out=F[1])
            F[1] -= np.multiply(F[0], S[i], out=y)
            F[0] = x
        else:
            F[3] = F[3] + V[i] * F[2]  # after origins took the joint's own
    F = _place(F, back @ last)
    T_out[:, :3, :] = F.transpose(2, 1, 0)
    T_out[:, 3, :] = (0.0, 0.0, 0.0, 1.0)
    if J is None:
        return
    A, D = np.stack(axes), F[3][None] - np.stack(origins)  # (m, 3, N) each
    cross = A[:, [1, 2, 0]] * D[:, [2, 0, 1]] - A[:, [2, 0, 1]] * D[:, [1, 2, 0]]
    rev = chain.revolute
    J[:, :3] = np.where(rev[:, None, None], cross, A).transpose(2, 1, 0)
    J[:, 3:] = np.where(rev[:, None, None], A, 0.0).transpose(2, 1, 0)


def _place(F: Array, M: Array) -> Array:
    """The frame ``F`` ``(4, 3, N)`` times the fixed transform ``M``, as a new array."""
    G = np.empty_like(F)
    flat = F[:3].reshape(3, -1)
    np.matmul(M[:3, :3].T, flat, out=G[:3].reshape(3, -1))
    np.matmul(M[:3, 3], flat, out=G[3].reshape(-1))
    G[3] += F[3]
    return G


def chain_poses(chain: Chain, Q: Array, frames: bool = False, backend: str | None = None) -> Array:
    """Tip poses ``(N, 4, 4)`` in the base link at ``Q`` ``(N, n)``; with ``frames``,
    ``(N, m + 2, 4, 4)``: the base link (the identity), every moving joint's frame after its
    motion, then the tip."""
    Q = check_configurations(chain, Q)
    if not frames:
        return chain_kinematics(chain, Q, backend=backend, jacobian=False)[0]
    values = chain.joint_values(Q)
    N, m = values.shape
    out = np.empty((N, m + 2, 4, 4))
    out[:, 0] = np.eye(4)
    T = np.broadcast_to(np.eye(4), (N, 4, 4)).copy()
    for i in range(m):
        T = T @ chain.placements[i]
        if chain.revolute[i]:
            T[:, :3, :3] = T[:, :3, :3] @ _rotations(chain.signed_axes[i], values[:, i])
        else:
            T[:, :3, 3] += (T[:, :3, :3] @ chain.signed_axes[i]) * values[:, i, None]
        out[:, i + 1] = T
    out[:, m + 1] = T @ chain.T_last_tip
    return out
