"""Compiled batched DH kernels (numba), imported lazily by :mod:`robokin.kinematics.batch` only.

``fk`` (:func:`robokin.kinematics.batch.fk_batch`) works on blocks of configurations with every loop
vectorised, and takes cos and sin from its own polynomial (see its section below).  The
other kernels make one pass per configuration.  The running frame of a configuration is a
tuple of twelve floats, ``(x, y, z, o)`` — the three rotation columns and the origin in
base_link — which the compiler keeps in registers; nothing of size N is allocated besides
the outputs, and each output is written contiguously, configuration by configuration.  The
arithmetic is the numpy path's, step by step and in the same order, so the two backends
agree to rounding; the tests hold both to Pinocchio at 1e-12.

The helpers are inlined (``inline="always"``) and index the tuple with constants only: a
call between compiled functions, or a tuple indexed by a variable, would put the frame in
memory and cost about half the speed.

Every kernel is ``nogil=True``: :mod:`robokin.kinematics.batch` runs contiguous slices of a large
batch on several threads at once, each writing its own rows of the outputs.

``cache=True`` stores the machine code beside this file (or under ``NUMBA_CACHE_DIR``), so
only the first process that uses a kernel pays for compiling it.  :mod:`robokin.kinematics.batch`
calls every kernel with float64 C-contiguous writeable arrays (the rows as one ``(n, 8)``
array, see ``_numpy_dh._DHArrays``) and a bool convention flag, so each kernel compiles to exactly
one specialisation.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, inline="always")
def _start(base):
    """Frame 0 (``T_base_frame0``) as the 12-tuple ``(x, y, z, o)``."""
    return (base[0, 0], base[1, 0], base[2, 0], base[0, 1], base[1, 1], base[2, 1],
            base[0, 2], base[1, 2], base[2, 2], base[0, 3], base[1, 3], base[2, 3])  # fmt: skip


@njit(cache=True, nogil=True, inline="always")
def _step(f, qi, i, dh, standard):
    """Frame i + 1 from frame i ``f`` and joint i's value ``qi``."""
    if dh[i, 0] != 0.0:  # revolute
        th = qi + dh[i, 5]
        return _advance(f, math.cos(th), math.sin(th), dh[i, 4], i, dh, standard)
    return _advance(f, dh[i, 6], dh[i, 7], qi + dh[i, 4], i, dh, standard)


@njit(cache=True, nogil=True, inline="always")
def _step_trig(f, qi, cq, sq, i, dh, standard):
    """As :func:`_step`, given ``cq, sq`` = cos, sin of a revolute joint's value: then
    cos(q + theta) = cos q cos theta - sin q sin theta (exactly cos q when theta = 0)."""
    if dh[i, 0] != 0.0:
        ct = cq * dh[i, 6] - sq * dh[i, 7]
        st = sq * dh[i, 6] + cq * dh[i, 7]
        return _advance(f, ct, st, dh[i, 4], i, dh, standard)
    return _advance(f, dh[i, 6], dh[i, 7], qi + dh[i, 4], i, dh, standard)


@njit(cache=True, nogil=True, inline="always")
def _advance(f, ct, st, di, i, dh, standard):
    """Frame i + 1 from frame i ``f``, given cos, sin of theta_i and d_i."""
    ai, c, s = dh[i, 1], dh[i, 2], dh[i, 3]
    x0, x1, x2, y0, y1, y2, z0, z1, z2, o0, o1, o2 = f
    if standard:  # Rz(theta) Tz(d) Tx(a) Rx(alpha)
        u0, u1, u2 = ct * x0 + st * y0, ct * x1 + st * y1, ct * x2 + st * y2
        v0, v1, v2 = ct * y0 - st * x0, ct * y1 - st * x1, ct * y2 - st * x2
        return (u0, u1, u2,
                c * v0 + s * z0, c * v1 + s * z1, c * v2 + s * z2,
                c * z0 - s * v0, c * z1 - s * v1, c * z2 - s * v2,
                o0 + di * z0 + ai * u0, o1 + di * z1 + ai * u1, o2 + di * z2 + ai * u2)  # fmt: skip
    # modified: Rx(alpha) Tx(a) Rz(theta) Tz(d)
    w0, w1, w2 = c * y0 + s * z0, c * y1 + s * z1, c * y2 + s * z2  # y after Rx(alpha)
    r0, r1, r2 = c * z0 - s * y0, c * z1 - s * y1, c * z2 - s * y2  # z after Rx(alpha)
    return (ct * x0 + st * w0, ct * x1 + st * w1, ct * x2 + st * w2,
            ct * w0 - st * x0, ct * w1 - st * x1, ct * w2 - st * x2,
            r0, r1, r2,
            o0 + ai * x0 + di * r0, o1 + ai * x1 + di * r1, o2 + ai * x2 + di * r2)  # fmt: skip


@njit(cache=True, nogil=True, inline="always")
def _tool(f, tool):
    """``T_base_tool0`` as a 12-tuple, from frame n ``f``."""
    x0, x1, x2, y0, y1, y2, z0, z1, z2, o0, o1, o2 = f
    t = tool
    return (x0 * t[0, 0] + y0 * t[1, 0] + z0 * t[2, 0],
            x1 * t[0, 0] + y1 * t[1, 0] + z1 * t[2, 0],
            x2 * t[0, 0] + y2 * t[1, 0] + z2 * t[2, 0],
            x0 * t[0, 1] + y0 * t[1, 1] + z0 * t[2, 1],
            x1 * t[0, 1] + y1 * t[1, 1] + z1 * t[2, 1],
            x2 * t[0, 1] + y2 * t[1, 1] + z2 * t[2, 1],
            x0 * t[0, 2] + y0 * t[1, 2] + z0 * t[2, 2],
            x1 * t[0, 2] + y1 * t[1, 2] + z1 * t[2, 2],
            x2 * t[0, 2] + y2 * t[1, 2] + z2 * t[2, 2],
            o0 + t[0, 3] * x0 + t[1, 3] * y0 + t[2, 3] * z0,
            o1 + t[0, 3] * x1 + t[1, 3] * y1 + t[2, 3] * z1,
            o2 + t[0, 3] * x2 + t[1, 3] * y2 + t[2, 3] * z2)  # fmt: skip


# --- fk_batch: blocks of configurations, every loop over the block vectorised ---------------
#
# The joints' cos and sin are most of a pose's work, and a libm call per value (about 10 ns
# each) cannot be vectorised.  So the kernels work on BLOCK configurations at a time, in
# structure-of-arrays layout: the angles of a block in one row per joint, their cos and sin
# by one polynomial loop over the rows, then the twelve entries of the running frame
# (``F[e, k]``) joint by joint, each joint one loop over the block.  Every such loop is
# straight-line arithmetic, which LLVM turns into SIMD code (four doubles at a time).

BLOCK = 256  # configurations per block: its arrays, about 40 kB at 6 joints, stay in cache

# cos and sin: x = k pi/2 + r, |r| <= pi/4, with pi/2 split into three parts whose first two
# have 33 significant bits, so that k * part is exact for |k| < 2**20 (Cody and Waite's
# reduction); then Taylor polynomials in r, whose truncation (r^17 / 17!, r^18 / 18!) is below
# 5e-17 for |r| <= pi/4.  Values at or beyond TRIG_LIMIT (and inf, nan) go to libm.
_TWO_OVER_PI = 0.6366197723675814
_PIO2_1 = 1.5707963267341256
_PIO2_2 = 6.077100506303966e-11
_PIO2_3 = 2.0222662487959506e-21
TRIG_LIMIT = 1e5  # [rad]
_S3, _S5, _S7, _S9, _S11, _S13, _S15 = [
    (-1.0) ** j / math.factorial(2 * j + 1) for j in range(1, 8)
]
_C2, _C4, _C6, _C8, _C10, _C12, _C14, _C16 = [
    (-1.0) ** j / math.factorial(2 * j) for j in range(1, 9)
]


@njit(cache=True, nogil=True, inline="always")
def _cos_sin_into(x, c, s, m):
    """``c[j], s[j]`` = cos, sin of ``x[j]`` for ``j < m``, to about an ulp."""
    for j in range(m):
        v = x[j] if abs(x[j]) < TRIG_LIMIT else 0.0  # the others are done below
        k = math.floor(v * _TWO_OVER_PI + 0.5)
        r = ((v - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
        r2 = r * r
        sr = r + r * r2 * (_S3 + r2 * (_S5 + r2 * (_S7 + r2 * (_S9 + r2 * (_S11 + r2 * (
            _S13 + r2 * _S15))))))  # fmt: skip
        cr = 1.0 + r2 * (_C2 + r2 * (_C4 + r2 * (_C6 + r2 * (_C8 + r2 * (_C10 + r2 * (
            _C12 + r2 * (_C14 + r2 * _C16)))))))  # fmt: skip
        q = np.int64(k) & 3  # the quadrant: sin x = sin r, cos r, -sin r, -cos r
        a = cr if q & 1 else sr
        b = sr if q & 1 else cr
        s[j] = -a if q & 2 else a
        c[j] = -b if (q + 1) & 2 else b
    for j in range(m):
        if not abs(x[j]) < TRIG_LIMIT:
            c[j] = math.cos(x[j])
            s[j] = math.sin(x[j])


@njit(cache=True, nogil=True, inline="always")
def _joint_values(Q, k0, m, dh, x, c, s, d):
    """Row i of ``c, s, d`` (``(n, BLOCK)``): cos, sin of theta_i and d_i of configurations
    ``k0 … k0 + m - 1``; ``x`` is scratch."""
    n = Q.shape[1]
    for i in range(n):
        revolute = dh[i, 0] != 0.0
        for kk in range(m):
            if revolute:
                x[i, kk] = Q[k0 + kk, i] + dh[i, 5]
                d[i, kk] = dh[i, 4]
            else:
                x[i, kk] = 0.0
                d[i, kk] = Q[k0 + kk, i] + dh[i, 4]
    _cos_sin_into(x.reshape(x.size), c.reshape(c.size), s.reshape(s.size), x.size)
    for i in range(n):
        if dh[i, 0] == 0.0:  # prismatic: theta is constant
            for kk in range(m):
                c[i, kk] = dh[i, 6]
                s[i, kk] = dh[i, 7]


@njit(cache=True, nogil=True, inline="always")
def _base_block(base, F, m):
    """Frame 0 (``T_base_frame0``) into every column of ``F`` ``(12, BLOCK)``."""
    for e in range(12):
        value = base[e % 3, e // 3]
        for kk in range(m):
            F[e, kk] = value


@njit(cache=True, nogil=True, inline="always")
def _joint_block(F, c, s, d, i, m, dh, standard):
    """Frame i + 1 from frame i in every column of ``F``: the arithmetic of :func:`_advance`."""
    ai, ca, sa = dh[i, 1], dh[i, 2], dh[i, 3]
    ci, si, di = c[i], s[i], d[i]
    if standard:  # Rz(theta) Tz(d) Tx(a) Rx(alpha)
        for kk in range(m):
            ct, st, dk = ci[kk], si[kk], di[kk]
            x0, x1, x2, y0, y1, y2 = F[0, kk], F[1, kk], F[2, kk], F[3, kk], F[4, kk], F[5, kk]
            z0, z1, z2 = F[6, kk], F[7, kk], F[8, kk]
            u0, u1, u2 = ct * x0 + st * y0, ct * x1 + st * y1, ct * x2 + st * y2
            v0, v1, v2 = ct * y0 - st * x0, ct * y1 - st * x1, ct * y2 - st * x2
            F[0, kk], F[1, kk], F[2, kk] = u0, u1, u2
            F[3, kk], F[4, kk], F[5, kk] = ca * v0 + sa * z0, ca * v1 + sa * z1, ca * v2 + sa * z2
            F[6, kk], F[7, kk], F[8, kk] = ca * z0 - sa * v0, ca * z1 - sa * v1, ca * z2 - sa * v2
            F[9, kk] = F[9, kk] + dk * z0 + ai * u0
            F[10, kk] = F[10, kk] + dk * z1 + ai * u1
            F[11, kk] = F[11, kk] + dk * z2 + ai * u2
    else:  # modified: Rx(alpha) Tx(a) Rz(theta) Tz(d)
        for kk in range(m):
            ct, st, dk = ci[kk], si[kk], di[kk]
            x0, x1, x2, y0, y1, y2 = F[0, kk], F[1, kk], F[2, kk], F[3, kk], F[4, kk], F[5, kk]
            z0, z1, z2 = F[6, kk], F[7, kk], F[8, kk]
            w0, w1, w2 = ca * y0 + sa * z0, ca * y1 + sa * z1, ca * y2 + sa * z2
            r0, r1, r2 = ca * z0 - sa * y0, ca * z1 - sa * y1, ca * z2 - sa * y2
            F[0, kk], F[1, kk], F[2, kk] = ct * x0 + st * w0, ct * x1 + st * w1, ct * x2 + st * w2
            F[3, kk], F[4, kk], F[5, kk] = ct * w0 - st * x0, ct * w1 - st * x1, ct * w2 - st * x2
            F[6, kk], F[7, kk], F[8, kk] = r0, r1, r2
            F[9, kk] = F[9, kk] + ai * x0 + dk * r0
            F[10, kk] = F[10, kk] + ai * x1 + dk * r1
            F[11, kk] = F[11, kk] + ai * x2 + dk * r2


@njit(cache=True, nogil=True, inline="always")
def _tool_block(F, t, m):
    """``T_base_tool0`` = frame n · ``t`` in every column of ``F``, in place."""
    for kk in range(m):
        x0, x1, x2, y0, y1, y2 = F[0, kk], F[1, kk], F[2, kk], F[3, kk], F[4, kk], F[5, kk]
        z0, z1, z2 = F[6, kk], F[7, kk], F[8, kk]
        for col in range(3):
            F[3 * col, kk] = x0 * t[0, col] + y0 * t[1, col] + z0 * t[2, col]
            F[3 * col + 1, kk] = x1 * t[0, col] + y1 * t[1, col] + z1 * t[2, col]
            F[3 * col + 2, kk] = x2 * t[0, col] + y2 * t[1, col] + z2 * t[2, col]
        F[9, kk] = F[9, kk] + t[0, 3] * x0 + t[1, 3] * y0 + t[2, 3] * z0
        F[10, kk] = F[10, kk] + t[0, 3] * x1 + t[1, 3] * y1 + t[2, 3] * z1
        F[11, kk] = F[11, kk] + t[0, 3] * x2 + t[1, 3] * y2 + t[2, 3] * z2


@njit(cache=True, nogil=True, inline="always")
def _write_block(F, m, out, k0, f):
    """Column kk of ``F`` as the 4×4 pose ``out[k0 + kk, f]`` (``out`` ``(N, K, 4, 4)``)."""
    for kk in range(m):
        T = out[k0 + kk, f]
        T[0, 0], T[0, 1], T[0, 2], T[0, 3] = F[0, kk], F[3, kk], F[6, kk], F[9, kk]
        T[1, 0], T[1, 1], T[1, 2], T[1, 3] = F[1, kk], F[4, kk], F[7, kk], F[10, kk]
        T[2, 0], T[2, 1], T[2, 2], T[2, 3] = F[2, kk], F[5, kk], F[8, kk], F[11, kk]
        T[3, 0], T[3, 1], T[3, 2], T[3, 3] = 0.0, 0.0, 0.0, 1.0


@njit(cache=True, nogil=True)
def fk(Q, dh, standard, base, tool, out):
    """``out[k]`` = ``T_base_tool0`` at ``Q[k]`` (``out`` ``(N, 1, 4, 4)``), or, when ``out``
    is ``(N, n + 2, 4, 4)``, frames 0…n and then tool0."""
    N, n = Q.shape
    frames = out.shape[1] > 1
    x = np.zeros((n, BLOCK))  # the angles: the unused tail of the last block stays 0
    c, s, d = np.empty((n, BLOCK)), np.empty((n, BLOCK)), np.empty((n, BLOCK))
    F = np.empty((12, BLOCK))
    for k0 in range(0, N, BLOCK):
        m = min(BLOCK, N - k0)
        _joint_values(Q, k0, m, dh, x, c, s, d)
        _base_block(base, F, m)
        if frames:
            _write_block(F, m, out, k0, 0)
        for i in range(n):
            _joint_block(F, c, s, d, i, m, dh, standard)
            if frames:
                _write_block(F, m, out, k0, i + 1)
        _tool_block(F, tool, m)
        _write_block(F, m, out, k0, out.shape[1] - 1)


@njit(cache=True, nogil=True, inline="always")
def _store(f, F, i):
    F[i, 0], F[i, 1], F[i, 2], F[i, 3], F[i, 4], F[i, 5] = f[0], f[1], f[2], f[3], f[4], f[5]
    F[i, 6], F[i, 7], F[i, 8], F[i, 9], F[i, 10], F[i, 11] = f[6], f[7], f[8], f[9], f[10], f[11]


@njit(cache=True, nogil=True, inline="always")
def _frames_and_tool(Q, trig, k, dh, standard, base, tool, F, t):
    """Frames 0…n of configuration k into ``F`` ``(n + 1, 12)``, tool0's origin into ``t``.

    ``trig`` ``(N, n, 2)`` holds cos, sin of the joint values, or is empty: then they are
    computed here.
    """
    f = _start(base)
    _store(f, F, 0)
    use_trig = trig.shape[0] > 0
    for i in range(Q.shape[1]):
        if use_trig:
            f = _step_trig(f, Q[k, i], trig[k, i, 0], trig[k, i, 1], i, dh, standard)
        else:
            f = _step(f, Q[k, i], i, dh, standard)
        _store(f, F, i + 1)
    g = _tool(f, tool)
    t[0], t[1], t[2] = g[9], g[10], g[11]


@njit(cache=True, nogil=True)
def joint_trig(Q, dh, out):
    """``out[k, i]`` = cos, sin of ``Q[k, i]`` for revolute joints (0, 0 for prismatic)."""
    for k in range(Q.shape[0]):
        for i in range(Q.shape[1]):
            if dh[i, 0] != 0.0:
                out[k, i, 0] = math.cos(Q[k, i])
                out[k, i, 1] = math.sin(Q[k, i])
            else:
                out[k, i, 0] = 0.0
                out[k, i, 1] = 0.0


@njit(cache=True, nogil=True, inline="always")
def _derivative(F, t, standard, i, e):
    """d t / d (a, alpha, d, theta)[e] of joint i, from the frames ``F``, as a 3-tuple.

    Standard DH: theta and d act about / along z_{i-1} (row i of F), a and alpha along /
    about x_i (row i + 1).  Modified: alpha and a about / along x_{i-1} (row i), theta and
    d about / along z_i (row i + 1).  A translation moves t along the axis; a rotation
    moves it by axis × (t − origin).
    """
    if e < 2:
        j = i + 1 if standard else i
        ux, uy, uz = F[j, 0], F[j, 1], F[j, 2]
    else:
        j = i if standard else i + 1
        ux, uy, uz = F[j, 6], F[j, 7], F[j, 8]
    if e == 0 or e == 2:
        return ux, uy, uz
    bx, by, bz = t[0] - F[j, 9], t[1] - F[j, 10], t[2] - F[j, 11]
    return uy * bz - uz * by, uz * bx - ux * bz, ux * by - uy * bx


@njit(cache=True, nogil=True, inline="always")
def _derivatives(F, t, standard, G):
    """``G[r, i, e]``: d t_r / d (a, alpha, d, theta)[e] of joint i."""
    for i in range(F.shape[0] - 1):
        for e in range(4):
            gx, gy, gz = _derivative(F, t, standard, i, e)
            G[0, i, e] = gx
            G[1, i, e] = gy
            G[2, i, e] = gz


@njit(cache=True, nogil=True, inline="always")
def _write_rotation(F, n, R):
    """Frame n's rotation (d tool0 / d tool xyz) into ``R`` ``(3, 3)``."""
    for r in range(3):
        R[r, 0] = F[n, r]
        R[r, 1] = F[n, 3 + r]
        R[r, 2] = F[n, 6 + r]


@njit(cache=True, nogil=True)
def positions_jacobian(Q, trig, dh, standard, base, tool, p, J, J_tool):
    """Tool positions ``p`` ``(N, 3)``, ``J`` ``(N, 3, n, 4)`` wrt DH entries, ``J_tool``."""
    n = Q.shape[1]
    F = np.empty((n + 1, 12))
    for k in range(Q.shape[0]):
        _frames_and_tool(Q, trig, k, dh, standard, base, tool, F, p[k])
        _derivatives(F, p[k], standard, J[k])
        _write_rotation(F, n, J_tool[k])


@njit(cache=True, nogil=True)
def positions_jacobian_contracted(
    Q, trig, dh, standard, base, tool, entries, weights, p, J, J_tool
):
    """As :func:`positions_jacobian`, with ``J`` ``(N, 3, P)`` = J_dh · contract.

    The contraction comes as its nonzero entries: ``entries[m] = (i, e, c)`` and
    ``weights[m]`` = d (DH entry e of joint i) / d (parameter c).
    """
    n = Q.shape[1]
    F = np.empty((n + 1, 12))
    for k in range(Q.shape[0]):
        _frames_and_tool(Q, trig, k, dh, standard, base, tool, F, p[k])
        Jk = J[k]
        Jk[:, :] = 0.0
        # only the derivatives that the contraction uses are computed
        for m in range(entries.shape[0]):
            i, e, c = entries[m, 0], entries[m, 1], entries[m, 2]
            w = weights[m]
            gx, gy, gz = _derivative(F, p[k], standard, i, e)
            Jk[0, c] += gx * w
            Jk[1, c] += gy * w
            Jk[2, c] += gz * w
        _write_rotation(F, n, J_tool[k])


# --- the calibration's residuals: tool positions, and their weighted residuals and Jacobian ---


@njit(cache=True, nogil=True)
def tool_positions(Q, trig, dh, standard, base, tool, p):
    """``p[k]`` = tool0's origin in base_link at ``Q[k]``; ``p`` is ``(N, 3)``."""
    F = np.empty((Q.shape[1] + 1, 12))
    for k in range(Q.shape[0]):
        _frames_and_tool(Q, trig, k, dh, standard, base, tool, F, p[k])


@njit(cache=True, nogil=True, inline="always")
def _residual_rows(Q, trig, k, dh, standard, base, tool, entries, weights, d_base, d_tool,
                   points, w, F, t, Jk):  # fmt: skip
    """Configuration k's weighted residual ``w (t − points[k])`` into ``t`` and its Jacobian
    ``Jk`` ``(3, P)``: the contracted DH derivatives (as :func:`positions_jacobian_contracted`),
    then the base's translations ``d_base`` ``(3, P)`` (along base_link's axes) and the tool's
    ``d_tool`` (along frame n's axes), all times ``w``."""
    n = Q.shape[1]
    _frames_and_tool(Q, trig, k, dh, standard, base, tool, F, t)
    Jk[:, :] = 0.0
    for m in range(entries.shape[0]):
        i, e, c = entries[m, 0], entries[m, 1], entries[m, 2]
        gx, gy, gz = _derivative(F, t, standard, i, e)
        Jk[0, c] += gx * weights[m]
        Jk[1, c] += gy * weights[m]
        Jk[2, c] += gz * weights[m]
    for c in range(Jk.shape[1]):
        tx, ty, tz = d_tool[0, c], d_tool[1, c], d_tool[2, c]
        for r in range(3):
            Jk[r, c] = (Jk[r, c] + d_base[r, c]
                        + (F[n, r] * tx + F[n, 3 + r] * ty + F[n, 6 + r] * tz)) * w  # fmt: skip
    for r in range(3):
        t[r] = (t[r] - points[k, r]) * w


@njit(cache=True, nogil=True)
def residuals_jacobian(Q, trig, dh, standard, base, tool, entries, weights, d_base, d_tool,
                       points, w, res, J):  # fmt: skip
    """Weighted residuals ``res`` ``(N, 3)`` and their Jacobian ``J`` ``(N, 3, P)``."""
    F = np.empty((Q.shape[1] + 1, 12))
    for k in range(Q.shape[0]):
        _residual_rows(Q, trig, k, dh, standard, base, tool, entries, weights, d_base, d_tool,
                       points, w, F, res[k], J[k])  # fmt: skip


@njit(cache=True, nogil=True)
def residual_gram(Q, trig, dh, standard, base, tool, entries, weights, d_base, d_tool,
                  points, w, G, res):  # fmt: skip
    """``G`` ``(P + 1, P + 1)`` += AᵀA of the rows ``A = [J | res]`` (normal equations of the
    residuals, with their sum of squares in the corner); the residuals into ``res``
    ``(N, 3)`` unless it is empty; nothing else of size N is written.

    The rows of a block of configurations are gathered column by column, and the block's
    AᵀA added by BLAS (a matrix product several times faster than summing in the kernel for
    many columns; up to :data:`_SMALL_GRAM` summed here), the blocks in a fixed order, so
    the result is the same from run to run."""
    P = G.shape[0] - 1
    F = np.empty((Q.shape[1] + 1, 12))
    t = np.empty(3)
    Jk = np.empty((3, P))
    A = np.zeros((P + 1, 3 * _GRAM_BLOCK))
    for start in range(0, Q.shape[0], _GRAM_BLOCK):
        stop = min(start + _GRAM_BLOCK, Q.shape[0])
        for k in range(start, stop):
            _residual_rows(Q, trig, k, dh, standard, base, tool, entries, weights, d_base,
                           d_tool, points, w, F, t, Jk)  # fmt: skip
            o = 3 * (k - start)
            for r in range(3):
                for c in range(P):
                    A[c, o + r] = Jk[r, c]
                A[P, o + r] = t[r]
            if res.shape[0] > 0:
                res[k, 0], res[k, 1], res[k, 2] = t[0], t[1], t[2]
        rows = 3 * (stop - start)
        if rows < A.shape[1]:
            A[:, rows:] = 0.0  # the last block's unused rows add nothing
        if P + 1 <= _SMALL_GRAM:
            _add_gram(A, rows, G)
        else:
            G += A @ A.T


@njit(cache=True, nogil=True, inline="always")
def _add_gram(A, rows, G):
    """``G += A[:, :rows] A[:, :rows]ᵀ`` summed here (``rows`` a multiple of 3; in three
    running sums, which the processor overlaps), the upper triangle mirrored."""
    for a in range(A.shape[0]):
        for b in range(a, A.shape[0]):
            s0 = s1 = s2 = 0.0
            for r in range(0, rows, 3):
                s0 += A[a, r] * A[b, r]
                s1 += A[a, r + 1] * A[b, r + 1]
                s2 += A[a, r + 2] * A[b, r + 2]
            s = s0 + s1 + s2
            G[a, b] += s
            if b != a:
                G[b, a] += s


_GRAM_BLOCK = 256  # configurations per block of residual_gram (3 × 256 rows: in cache)
# Up to this many columns of [J | res] the block's AᵀA is summed in the kernel, as fast as
# BLAS there, whose first call would import scipy.linalg for its function pointers (about
# 0.1 s, more than a small fit takes)
_SMALL_GRAM = 6
