"""Batched kinematics of a general :class:`~robokin.model.chain.Chain`: tip poses and the tip
Jacobian for many configurations at once.

One kernel family serves inverse kinematics, :func:`robokin.fk_batch` of a URDF chain and of
a table with placement corrections.  Per configuration it walks the chain once: the running
frame times joint i's placement, then its motion (Rodrigues' formula about the signed axis,
or a slide along it).  Two backends compute the same thing (the compiled one in
:mod:`robokin.kinematics._numba_chain`, numpy here, batched over configurations), chosen by
:func:`robokin.kinematics.backend.resolve_backend`; the tests hold both to Pinocchio at 1e-12.
Mimic joints take ``follow @ q + shift``; a follower's Jacobian column adds to its leader's,
times its multiplier.
"""

from __future__ import annotations

import numpy as np

from robokin.errors import RobokinError
from robokin.kinematics.backend import _in_slices, compiled_chain, resolve_backend
from robokin.model.chain import Chain
from robokin.model.spatial import Array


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
    values = chain.joint_values(Q)
    N, m = len(values), chain.moving
    T, J = np.empty((N, 4, 4)), np.empty((N, 6, m) if jacobian else (0, 6, m))
    if N and resolve_backend(backend, N, m) == "numba":
        kernel, values = compiled_chain().chain, np.ascontiguousarray(values, dtype=float)
        args = (chain.placements, chain.signed_axes, chain.revolute, np.ascontiguousarray(last))
        _in_slices(N, lambda a, b: kernel(values[a:b], *args, T[a:b],
                                          J[a:b] if jacobian else J, jacobian))  # fmt: skip
    elif N:
        _chain_numpy(chain, values, last, T, J if jacobian else None)
    if jacobian and chain.follow is not None:
        return T, J @ chain.follow
    return T, J


def _chain_numpy(chain: Chain, values: Array, last: Array, T_out: Array, J: Array | None) -> None:
    N, m = values.shape
    T = np.broadcast_to(np.eye(4), (N, 4, 4)).copy()
    axes_world, origins = np.empty((N, m, 3)), np.empty((N, m, 3))
    axes, rev = chain.signed_axes, chain.revolute
    for i in range(m):
        T = T @ chain.placements[i]
        axes_world[:, i] = T[:, :3, :3] @ axes[i]
        origins[:, i] = T[:, :3, 3]
        if rev[i]:
            T[:, :3, :3] = T[:, :3, :3] @ _rotations(axes[i], values[:, i])
        else:
            T[:, :3, 3] += axes_world[:, i] * values[:, i, None]
    T_out[:] = T @ last
    if J is None:
        return
    J[:] = 0.0
    tip = T_out[:, None, :3, 3]
    J[:, :3, rev] = np.cross(axes_world[:, rev], tip - origins[:, rev]).transpose(0, 2, 1)
    J[:, 3:, rev] = axes_world[:, rev].transpose(0, 2, 1)
    J[:, :3, ~rev] = axes_world[:, ~rev].transpose(0, 2, 1)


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
