"""Compiled kernels of the calibration's step chain (:mod:`robokin.kinematics.serial`, numba),
imported lazily by that module only.

Per configuration they walk the chain's elementary steps once, as the numpy path does chunk by
chunk, with the running frame ``(x, y, z, o)`` in a 12-float local array, and take the
derivative of every marker position with respect to every differentiated step from the twist
of that step (module docstring of :mod:`robokin.kinematics.serial`).  The derivatives are
contracted through the sparse ``D`` as they are made, so a configuration's Jacobian rows
``(3K, P)`` are the only derivatives ever held.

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


@njit(cache=True, nogil=True, inline="always")
def _walk(Q, trig, k, ints, floats, F, W, Org, sites):
    """The frame ``F`` (12) at tool0 for configuration ``k``; with ``sites``, ``W``, ``Org``
    ``(sites, 3)`` the twist axis (scaled) and origin of every differentiated step.

    The frame is twelve scalars, each step's axis chosen by a branch on constants, so that the
    compiler keeps them in registers (an array indexed by the axis would put them in memory)."""
    x0, x1, x2, y0, y1, y2, z0, z1, z2 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    o0 = o1 = o2 = 0.0
    for st in range(ints.shape[0]):
        code, joint, site, scale = ints[st, 0], ints[st, 2], ints[st, 3], floats[st, 0]
        if code < 3:  # a rotation about the frame's own axis turns the two others
            if joint >= 0:
                c, s = trig[k, ints[st, 4], 0], trig[k, ints[st, 4], 1]
            else:
                c, s = floats[st, 1], floats[st, 2]
            if code == 0:
                y0, y1, y2, z0, z1, z2 = (
                    c * y0 + s * z0, c * y1 + s * z1, c * y2 + s * z2,
                    c * z0 - s * y0, c * z1 - s * y1, c * z2 - s * y2,
                )  # fmt: skip
            elif code == 1:
                z0, z1, z2, x0, x1, x2 = (
                    c * z0 + s * x0, c * z1 + s * x1, c * z2 + s * x2,
                    c * x0 - s * z0, c * x1 - s * z1, c * x2 - s * z2,
                )  # fmt: skip
            else:
                x0, x1, x2, y0, y1, y2 = (
                    c * x0 + s * y0, c * x1 + s * y1, c * x2 + s * y2,
                    c * y0 - s * x0, c * y1 - s * x1, c * y2 - s * x2,
                )  # fmt: skip
        else:  # a translation along it
            value = floats[st, 1]
            if joint >= 0:
                value = Q[k, joint] if scale == 1.0 else scale * Q[k, joint]
            if code == 3:
                o0, o1, o2 = o0 + value * x0, o1 + value * x1, o2 + value * x2
            elif code == 4:
                o0, o1, o2 = o0 + value * y0, o1 + value * y1, o2 + value * y2
            else:
                o0, o1, o2 = o0 + value * z0, o1 + value * z1, o2 + value * z2
        if sites and site >= 0:
            axis = code % 3
            if axis == 0:
                W[site, 0], W[site, 1], W[site, 2] = scale * x0, scale * x1, scale * x2
            elif axis == 1:
                W[site, 0], W[site, 1], W[site, 2] = scale * y0, scale * y1, scale * y2
            else:
                W[site, 0], W[site, 1], W[site, 2] = scale * z0, scale * z1, scale * z2
            Org[site, 0], Org[site, 1], Org[site, 2] = o0, o1, o2
    F[0], F[1], F[2], F[3], F[4], F[5] = x0, x1, x2, y0, y1, y2
    F[6], F[7], F[8], F[9], F[10], F[11] = z0, z1, z2, o0, o1, o2


@njit(cache=True, nogil=True, inline="always")
def _marker(F, offsets, m, p):
    """Marker ``m``'s position into ``p`` (3)."""
    for r in range(3):
        p[r] = F[9 + r] + offsets[m, 0] * F[r] + offsets[m, 1] * F[3 + r] + offsets[m, 2] * F[6 + r]


@njit(cache=True, nogil=True, inline="always")
def _add(A, row, e0, e1, col, val, w, d0, d1, d2, once):
    """Rows ``row … row + 2`` of ``A`` += ``w · d ⊗ D[site]`` (the site's entries e0:e1);
    ``once``: the only entries of their columns, written instead of added (the same bits)."""
    for e in range(e0, e1):
        g = val[e] * w
        c = col[e]
        if once:
            A[row, c] = g * d0
            A[row + 1, c] = g * d1
            A[row + 2, c] = g * d2
        else:
            A[row, c] += g * d0
            A[row + 1, c] += g * d1
            A[row + 2, c] += g * d2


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


@njit(cache=True, nogil=True, inline="always")
def _sample_rows(Q, trig, k, ints, floats, kinds, offsets, marker_sites, ptr, col, val, points, w,
                 F, W, Org, p, A, row0, once):  # fmt: skip
    """Configuration k's weighted rows ``[J | r]`` (3K of them) into ``A`` from ``row0``;
    returns the weighted residuals in ``A[row0:row0 + 3K, P]``.  ``once``:
    :func:`_written_once`."""
    P = A.shape[1] - 1
    _walk(Q, trig, k, ints, floats, F, W, Org, True)
    for m in range(offsets.shape[0]):
        row = row0 + 3 * m
        if not once:
            for r in range(3):
                for c in range(P):
                    A[row + r, c] = 0.0
        _marker(F, offsets, m, p)
        for site in range(W.shape[0]):
            if kinds[site] == 0:  # w × (p − o)
                x, y, z = p[0] - Org[site, 0], p[1] - Org[site, 1], p[2] - Org[site, 2]
                d0 = W[site, 1] * z - W[site, 2] * y
                d1 = W[site, 2] * x - W[site, 0] * z
                d2 = W[site, 0] * y - W[site, 1] * x
            else:
                d0, d1, d2 = W[site, 0], W[site, 1], W[site, 2]
            _add(A, row, ptr[site], ptr[site + 1], col, val, w, d0, d1, d2, once)
        for axis in range(3):
            site = marker_sites[m, axis]
            if site >= 0:
                _add(A, row, ptr[site], ptr[site + 1], col, val, w,
                     F[3 * axis], F[3 * axis + 1], F[3 * axis + 2], once)  # fmt: skip
        for r in range(3):
            A[row + r, P] = (p[r] - points[k, m, r]) * w


@njit(cache=True, nogil=True)
def rows(Q, trig, ints, floats, kinds, offsets, marker_sites, ptr, col, val, points, w, A):
    """``A`` ``(m · 3K, P + 1)`` = the weighted rows ``[J | r]`` of the configurations ``Q``
    ``(m, n)`` (``points`` ``(m, K, 3)``), sample by sample."""
    F = np.empty(12)
    W = np.empty((kinds.shape[0], 3))
    Org = np.empty((kinds.shape[0], 3))
    p = np.empty(3)
    K3 = 3 * offsets.shape[0]
    once = _written_once(ptr, col, A.shape[1] - 1, offsets.shape[0])
    for k in range(Q.shape[0]):
        _sample_rows(Q, trig, k, ints, floats, kinds, offsets, marker_sites, ptr, col, val, points,
                     w, F, W, Org, p, A, K3 * k, once)  # fmt: skip


@njit(cache=True, nogil=True)
def positions(Q, trig, ints, floats, offsets, points, errors):
    """``errors`` ``(m, K, 3)`` = the markers' positions at ``Q`` minus ``points``."""
    F = np.empty(12)
    W = np.empty((0, 3))
    p = np.empty(3)
    for k in range(Q.shape[0]):
        _walk(Q, trig, k, ints, floats, F, W, W, False)
        for m in range(offsets.shape[0]):
            _marker(F, offsets, m, p)
            for r in range(3):
                errors[k, m, r] = p[r] - points[k, m, r]


@njit(cache=True, nogil=True)
def turn_trig(Q, joints, scales, out):
    """``out`` ``(m, R, 2)`` = cos and sin of ``scales[t] · Q[:, joints[t]]``."""
    for k in range(Q.shape[0]):
        for t in range(joints.shape[0]):
            value = Q[k, joints[t]] if scales[t] == 1.0 else scales[t] * Q[k, joints[t]]
            out[k, t, 0], out[k, t, 1] = math.cos(value), math.sin(value)
