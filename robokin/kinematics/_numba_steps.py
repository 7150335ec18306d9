"""Compiled kernels of the calibration's step chain (:mod:`robokin.kinematics.serial`, numba),
imported lazily by that module only.

They walk the chain's elementary steps once for :data:`LANES` configurations at a time, as the
numpy path does chunk by chunk, with the running frames ``(x, y, z, o)`` in a ``(12, LANES)``
local array: each step's arithmetic is one loop over the lanes, which the compiler turns into
vector instructions, with the same operations in the same order per configuration as one
walked alone (the same bits).  They take the derivative of every marker position with
respect to every differentiated step from the twist of that step (module docstring of
:mod:`robokin.kinematics.serial`).  The derivatives are contracted through the sparse ``D``
as they are made, so the lanes' Jacobian rows ``(3K, P)`` are the only derivatives ever held.

The step chain reaches the kernels packed (:class:`robokin.kinematics.serial.Packed`):

- ``ints`` ``(n_steps, 5)``: the motion (0, 1, 2: a rotation about x, y, z; 3, 4, 5: a
  translation along them), axis, joint (−1: a constant step), site (the index of a
  differentiated step, else −1), and for a joint's rotation the index of its cos and sin in
  ``trig`` ``(m, R, 2)``;
- ``floats`` ``(n_steps, 3)``: scale, and for a constant step its cos and sin (rotation) or
  its value (translation), so that no constant's trigonometry is redone per configuration;
- ``offsets`` ``(K, 3)`` the markers in tool0 and ``marker_sites`` ``(K, 3)`` the site of each
  marker coordinate (−1: not differentiated);
- ``ptr``, ``col``, ``val``: ``D`` (sites × P) in compressed rows.

Every kernel is ``nogil=True`` (the callers run slices of a batch on
:func:`robokin.kinematics.backend.in_slices`'s threads) and ``cache=True``, as those of
:mod:`robokin.kinematics._numba`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

LANES = 64  # configurations walked together: each step's arithmetic one loop over them


@njit(cache=True, nogil=True, inline="always")
def _turn(F, u, v, c, s, n):
    """Rows ``u … u+2`` and ``v … v+2`` of ``F`` (the frame's axes that a rotation about the
    third one turns) turned by the per-lane cos ``c`` and sin ``s``: u' = c u + s v,
    v' = c v − s u."""
    for i in range(3):
        for k in range(n):
            a, b = F[u + i, k], F[v + i, k]
            F[u + i, k] = c[k] * a + s[k] * b
            F[v + i, k] = c[k] * b - s[k] * a


@njit(cache=True, nogil=True, inline="always")
def _turn_by(F, u, v, c, s, n):
    """:func:`_turn` by one constant angle (cos ``c``, sin ``s``)."""
    for i in range(3):
        for k in range(n):
            a, b = F[u + i, k], F[v + i, k]
            F[u + i, k] = c * a + s * b
            F[v + i, k] = c * b - s * a


@njit(cache=True, nogil=True, inline="always")
def _walk(Q, trig, k0, n, ints, floats, F, W, Org, Ct, St, sites):
    """The frames ``F`` ``(12, LANES)`` at tool0 of configurations ``k0 … k0 + n − 1`` (rows:
    x, y, z, o, three each), step by step, each step's arithmetic a loop over the lanes (one
    vector instruction for several configurations); with ``sites``, ``W``, ``Org``
    ``(sites, 3, LANES)`` the twist axis (scaled) and origin of every differentiated step.
    ``Ct``, ``St`` ``(R, LANES)``: scratch for the joints' cos and sin."""
    for t in range(trig.shape[1]):
        for k in range(n):
            Ct[t, k] = trig[k0 + k, t, 0]
            St[t, k] = trig[k0 + k, t, 1]
    F[:, :n] = 0.0
    F[0, :n] = 1.0
    F[4, :n] = 1.0
    F[8, :n] = 1.0
    for st in range(ints.shape[0]):
        code, joint, site, scale = ints[st, 0], ints[st, 2], ints[st, 3], floats[st, 0]
        if code < 3:  # a rotation about the frame's own axis turns the two others
            u, v = 3 * ((code + 1) % 3), 3 * ((code + 2) % 3)
            if joint >= 0:
                _turn(F, u, v, Ct[ints[st, 4]], St[ints[st, 4]], n)
            else:
                _turn_by(F, u, v, floats[st, 1], floats[st, 2], n)
        else:  # a translation along it
            a = 3 * (code - 3)
            value = floats[st, 1]
            for i in range(3):
                if joint < 0:
                    for k in range(n):
                        F[9 + i, k] = F[9 + i, k] + value * F[a + i, k]
                elif scale == 1.0:
                    for k in range(n):
                        F[9 + i, k] = F[9 + i, k] + Q[k0 + k, joint] * F[a + i, k]
                else:
                    for k in range(n):
                        F[9 + i, k] = F[9 + i, k] + scale * Q[k0 + k, joint] * F[a + i, k]
        if sites and site >= 0:
            b = 3 * (code % 3)
            for i in range(3):
                for k in range(n):
                    W[site, i, k] = scale * F[b + i, k]
                    Org[site, i, k] = F[9 + i, k]


@njit(cache=True, nogil=True, inline="always")
def _marker(F, offsets, m, p, n):
    """Marker ``m``'s positions into ``p`` ``(3, LANES)``."""
    o0, o1, o2 = offsets[m, 0], offsets[m, 1], offsets[m, 2]
    for r in range(3):
        for k in range(n):
            p[r, k] = F[9 + r, k] + o0 * F[r, k] + o1 * F[3 + r, k] + o2 * F[6 + r, k]


@njit(cache=True, nogil=True, inline="always")
def _add(T, e0, e1, col, val, w, d, n, once):
    """``T[c, :, lanes]`` += ``w · D[site] · d`` for the site's entries e0:e1 of ``D`` (``d``
    ``(3, LANES)``); ``once``: the only entries of their columns, written instead of added
    (the same bits)."""
    for e in range(e0, e1):
        g = val[e] * w
        c = col[e]
        for r in range(3):
            if once:
                for k in range(n):
                    T[c, r, k] = g * d[r, k]
            else:
                for k in range(n):
                    T[c, r, k] += g * d[r, k]


@njit(cache=True, nogil=True, inline="always")
def _marker_rows(m, kinds, marker_sites, ptr, col, val, w, F, W, Org, p, D, T, n, once):
    """Marker ``m``'s Jacobian ``T[:P, r, lanes]`` at the walked frames: per differentiated
    step its twist, w × (p − o) for a rotation and w for a translation, through ``D``."""
    P = T.shape[0] - 1
    if not once:
        T[:P, :, :n] = 0.0
    for site in range(W.shape[0]):
        if kinds[site] == 0:  # w × (p − o)
            for k in range(n):
                x, y, z = (
                    p[0, k] - Org[site, 0, k],
                    p[1, k] - Org[site, 1, k],
                    p[2, k] - Org[site, 2, k],
                )
                D[0, k] = W[site, 1, k] * z - W[site, 2, k] * y
                D[1, k] = W[site, 2, k] * x - W[site, 0, k] * z
                D[2, k] = W[site, 0, k] * y - W[site, 1, k] * x
            _add(T, ptr[site], ptr[site + 1], col, val, w, D, n, once)
        else:
            _add(T, ptr[site], ptr[site + 1], col, val, w, W[site], n, once)
    for axis in range(3):
        site = marker_sites[m, axis]
        if site >= 0:
            _add(T, ptr[site], ptr[site + 1], col, val, w, F[3 * axis : 3 * axis + 3], n, once)


@njit(cache=True, nogil=True)
def _written_once(ptr, col, P, n_markers):
    """Whether ``D`` (compressed rows ``ptr``, ``col``) has one entry per site and per
    column, as where every fitted value is a step's own, and there is one marker (another's
    coordinates are zero in its rows): then each entry of a sample's Jacobian rows is one
    site's, written once, with no zeroing and no sum."""
    if n_markers != 1 or ptr.shape[0] - 1 != P:
        return False
    seen = np.zeros(P, dtype=np.bool_)
    for site in range(P):
        if ptr[site + 1] - ptr[site] != 1 or seen[col[ptr[site]]]:
            return False
        seen[col[ptr[site]]] = True
    return True


@njit(cache=True, nogil=True)
def rows(Q, trig, ints, floats, kinds, offsets, marker_sites, ptr, col, val, points, w, A):
    """``A`` ``(m · 3K, P + 1)`` = the weighted rows ``[J | r]`` of the configurations ``Q``
    ``(m, n)`` (``points`` ``(m, K, 3)``), sample by sample: :data:`LANES` configurations
    walked at a time, their rows made lane by lane and then written in ``A``'s order."""
    P, K = A.shape[1] - 1, offsets.shape[0]
    F, p, D = np.empty((12, LANES)), np.empty((3, LANES)), np.empty((3, LANES))
    W = np.empty((kinds.shape[0], 3, LANES))
    Org = np.empty((kinds.shape[0], 3, LANES))
    Ct, St = np.empty((trig.shape[1], LANES)), np.empty((trig.shape[1], LANES))
    T = np.empty((P + 1, 3, LANES))
    once = _written_once(ptr, col, P, K)
    for k0 in range(0, Q.shape[0], LANES):
        n = min(LANES, Q.shape[0] - k0)
        _walk(Q, trig, k0, n, ints, floats, F, W, Org, Ct, St, True)
        for m in range(K):
            _marker(F, offsets, m, p, n)
            _marker_rows(m, kinds, marker_sites, ptr, col, val, w, F, W, Org, p, D, T, n, once)
            for r in range(3):
                for k in range(n):
                    T[P, r, k] = (p[r, k] - points[k0 + k, m, r]) * w
            for k in range(n):
                row = 3 * (K * (k0 + k) + m)
                for r in range(3):
                    for c in range(P + 1):
                        A[row + r, c] = T[c, r, k]


@njit(cache=True, nogil=True)
def positions(Q, trig, ints, floats, offsets, points, errors):
    """``errors`` ``(m, K, 3)`` = the markers' positions at ``Q`` minus ``points``."""
    F, p = np.empty((12, LANES)), np.empty((3, LANES))
    W = np.empty((0, 3, LANES))
    Ct, St = np.empty((trig.shape[1], LANES)), np.empty((trig.shape[1], LANES))
    for k0 in range(0, Q.shape[0], LANES):
        n = min(LANES, Q.shape[0] - k0)
        _walk(Q, trig, k0, n, ints, floats, F, W, W, Ct, St, False)
        for m in range(offsets.shape[0]):
            _marker(F, offsets, m, p, n)
            for r in range(3):
                for k in range(n):
                    errors[k0 + k, m, r] = p[r, k] - points[k0 + k, m, r]


@njit(cache=True, nogil=True)
def turn_trig(Q, joints, scales, out):
    """``out`` ``(m, R, 2)`` = cos and sin of ``scales[t] · Q[:, joints[t]]``."""
    for k in range(Q.shape[0]):
        for t in range(joints.shape[0]):
            value = Q[k, joints[t]] if scales[t] == 1.0 else scales[t] * Q[k, joints[t]]
            out[k, t, 0], out[k, t, 1] = math.cos(value), math.sin(value)


_GROUP = 8  # lanes of the moments' partial sums (vector registers' worth, no reduction)


@njit(cache=True, nogil=True)
def moments(Q, trig, ints, floats, points, shift, S1, S2):
    """Adds to ``S1`` ``(M,)`` and to the upper triangle of ``S2`` ``(M, M)`` the sums over
    the configurations ``Q`` of ``d = z − shift`` and of ``d dᵀ``, with ``z`` ``(M = 12 + 3K)``
    a configuration's tool0 frame as :func:`_walk` holds it (its x, y and z axes, then its
    origin) followed by its ``points`` ``(m, K, 3)``.  Each sum is kept in :data:`_GROUP`
    partial sums, whose additions the compiler makes vector instructions, added up in order at
    the end."""
    M = S1.shape[0]
    F, Z = np.empty((12, LANES)), np.empty((M, LANES))
    W = np.empty((0, 3, LANES))
    Ct, St = np.empty((trig.shape[1], LANES)), np.empty((trig.shape[1], LANES))
    s1, s2 = np.zeros((M, _GROUP)), np.zeros((M, M, _GROUP))
    for k0 in range(0, Q.shape[0], LANES):
        n = min(LANES, Q.shape[0] - k0)
        _walk(Q, trig, k0, n, ints, floats, F, W, W, Ct, St, False)
        for a in range(12):
            for k in range(n):
                Z[a, k] = F[a, k] - shift[a]
        for j in range(M - 12):
            for k in range(n):
                Z[12 + j, k] = points[k0 + k, j // 3, j % 3] - shift[12 + j]
        for k in range(n, -(-n // _GROUP) * _GROUP):  # a last group's missing lanes add 0
            Z[:, k] = 0.0
        for a in range(M):
            for g in range(0, n, _GROUP):
                for lane in range(_GROUP):
                    s1[a, lane] += Z[a, g + lane]
            for b in range(a, M):
                for g in range(0, n, _GROUP):
                    for lane in range(_GROUP):
                        s2[a, b, lane] += Z[a, g + lane] * Z[b, g + lane]
    for a in range(M):
        for lane in range(_GROUP):
            S1[a] += s1[a, lane]
        for b in range(a, M):
            for lane in range(_GROUP):
                S2[a, b] += s2[a, b, lane]
