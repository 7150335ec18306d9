"""The compiled kernel of the general chain (:mod:`robokin.kinematics.chain_kernels`, numba),
imported lazily only.  Per configuration it walks the chain once, as the numpy path does, with the
running frame in small local arrays; ``cache=True`` keeps the machine code on disk, so only
the first process pays for compiling it.  The tests hold it to Pinocchio at 1e-12."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, inline="always")
def _place(R, p, M, u, o_i, z_i, Rn):
    """``(Rn, o_i)`` = the running frame ``(R, p)`` times the placement ``M``, and ``z_i`` the
    joint's axis ``u`` in the base; ``p`` moves to ``o_i``."""
    for a in range(3):
        p_a = p[a]
        for b in range(3):
            p_a += R[a, b] * M[b, 3]
        o_i[a] = p_a
    for a in range(3):
        for b in range(3):
            s = 0.0
            for c in range(3):
                s += R[a, c] * M[c, b]
            Rn[a, b] = s
    for a in range(3):
        z_i[a] = Rn[a, 0] * u[0] + Rn[a, 1] * u[1] + Rn[a, 2] * u[2]
        p[a] = o_i[a]


@njit(cache=True, nogil=True, inline="always")
def _turn(Rn, u, angle, R):
    """``Rn = Rn @ (I + s K + (1 - c) K K)``, K = skew(u), using ``R`` as scratch."""
    sn, cs = math.sin(angle), math.cos(angle)
    for a in range(3):
        for b in range(3):
            kk = u[a] * u[b] - (1.0 if a == b else 0.0)  # (K K)[a, b]
            R[a, b] = (1.0 if a == b else 0.0) + (1.0 - cs) * kk
    R[0, 1] -= sn * u[2]
    R[0, 2] += sn * u[1]
    R[1, 0] += sn * u[2]
    R[1, 2] -= sn * u[0]
    R[2, 0] -= sn * u[1]
    R[2, 1] += sn * u[0]
    for a in range(3):
        r0, r1, r2 = Rn[a, 0], Rn[a, 1], Rn[a, 2]
        Rn[a, 0] = r0 * R[0, 0] + r1 * R[1, 0] + r2 * R[2, 0]
        Rn[a, 1] = r0 * R[0, 1] + r1 * R[1, 1] + r2 * R[2, 1]
        Rn[a, 2] = r0 * R[0, 2] + r1 * R[1, 2] + r2 * R[2, 2]


@njit(cache=True, nogil=True, inline="always")
def _tip(R, p, last, T):
    """``T`` = the running frame ``(R, p)`` times ``last``."""
    for a in range(3):
        t = p[a]
        for b in range(3):
            t += R[a, b] * last[b, 3]
            s = 0.0
            for c in range(3):
                s += R[a, c] * last[c, b]
            T[a, b] = s
        T[a, 3] = t
        T[3, a] = 0.0
    T[3, 3] = 1.0


@njit(cache=True, nogil=True, inline="always")
def _jacobian(T, z, o, revolute, J):
    """``J`` = the tip Jacobian from the joints' axes ``z`` and origins ``o`` in the base."""
    for i in range(z.shape[0]):
        if revolute[i]:
            dx, dy, dz = T[0, 3] - o[i, 0], T[1, 3] - o[i, 1], T[2, 3] - o[i, 2]
            J[0, i] = z[i, 1] * dz - z[i, 2] * dy
            J[1, i] = z[i, 2] * dx - z[i, 0] * dz
            J[2, i] = z[i, 0] * dy - z[i, 1] * dx
            J[3, i], J[4, i], J[5, i] = z[i, 0], z[i, 1], z[i, 2]
        else:
            J[0, i], J[1, i], J[2, i] = z[i, 0], z[i, 1], z[i, 2]
            J[3, i] = J[4, i] = J[5, i] = 0.0


@njit(cache=True, nogil=True)
def chain(Q, placements, axes, revolute, last, T_out, J_out, jacobian):  # pragma: no cover
    """``T_out[k]`` = T_base_tip and, with ``jacobian``, ``J_out[k]`` = the tip Jacobian at
    ``Q[k]`` (``axes`` signed by each joint's direction)."""
    N, n = Q.shape
    R = np.empty((3, 3))
    Rn = np.empty((3, 3))
    p = np.empty(3)
    z = np.empty((n, 3))
    o = np.empty((n, 3))
    for k in range(N):
        for a in range(3):
            p[a] = 0.0
            for b in range(3):
                R[a, b] = 1.0 if a == b else 0.0
        for i in range(n):
            _place(R, p, placements[i], axes[i], o[i], z[i], Rn)
            if revolute[i]:
                _turn(Rn, axes[i], Q[k, i], R)
            else:
                for a in range(3):
                    p[a] += z[i, a] * Q[k, i]
            for a in range(3):
                for b in range(3):
                    R[a, b] = Rn[a, b]
        _tip(R, p, last, T_out[k])
        if jacobian:
            _jacobian(T_out[k], z, o, revolute, J_out[k])
