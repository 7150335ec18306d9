"""The compiled kernels of the UR geometry's closed form (:mod:`robokin.inverse.closed_form_ur`,
numba), imported lazily only: the eight solutions of one target in scalar code, and the pick
of the one nearest a start.

The steps are the module docstring's of ``closed_form_ur``; where the numpy path takes the
sine and cosine of an angle it has just made with ``atan2``, this one reads them off the
angle's two arguments instead (``θ5``'s off the unit vector ``w``, ``θ6``'s, ``θ1``'s and
``θ2 + θ3 + θ4``'s off theirs, ``θ3``'s as ``c_3`` and ``√(1 - c_3²)``), the same values to
rounding; and its ``atan2`` (about twenty per target, most of the time) is :func:`_atan2`,
a table of eighths and a short series, within 1e-15 of ``math.atan2``.  ``cache=True``
keeps the machine code on disk.  The tests hold both paths equal, and both to Pinocchio's
forward kinematics.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_TURN = 2.0 * math.pi
_PER_TURN = 1.0 / _TURN
_ATAN_EIGHTHS = np.array([math.atan(k / 8.0) for k in range(9)])  # atan(0), atan(1/8), …


@njit(cache=True, nogil=True, inline="always")
def _atan2(y, x):
    """``math.atan2(y, x)`` to a few units in the last place, about twice as fast: with
    ``t = min/max(|x|, |y|)`` and ``c`` the nearest eighth, ``atan(t) = atan(c) + atan(u)``,
    ``u = (t - c) / (1 + t c)``, ``|u| ≤ 1/16``, by its series to ``u¹³`` (the next term is
    below 1e-19).  Zeros, infinities and NaN go to ``math.atan2``."""
    ax, ay = abs(x), abs(y)
    swap = ay > ax
    big, small = (ay, ax) if swap else (ax, ay)
    if not (0.0 < big < np.inf and small <= big):  # zeros, infinities, NaN
        return math.atan2(y, x)
    t = small / big
    k = int(t * 8.0 + 0.5)
    c = k * 0.125
    u = (t - c) / (1.0 + t * c)
    u2 = u * u
    series = u2 * (-1.0 / 3.0 + u2 * (1.0 / 5.0 + u2 * (-1.0 / 7.0 + u2 * (1.0 / 9.0 + u2 * (
        -1.0 / 11.0 + u2 * (1.0 / 13.0))))))  # fmt: skip
    a = _ATAN_EIGHTHS[k] + (u + u * series)
    if swap:
        a = 0.5 * math.pi - a
    if x < 0.0:
        a = math.pi - a
    return math.copysign(a, y)


@njit(cache=True, nogil=True, inline="always")
def _wrap(x, shift):
    """``(x + shift) mod 2π - π`` in ``[-π, π)``, as ``np.remainder`` to rounding."""
    y = x + shift
    y -= _TURN * math.floor(y * _PER_TURN)
    if y >= _TURN:  # rounding can leave 2π itself, or a hair below 0
        y -= _TURN
    elif y < 0.0:
        y += _TURN
    return y - math.pi


@njit(cache=True, nogil=True, inline="always")
def _into_limits(q, lower, upper):
    """``q`` moved by 2π into ``[lower, upper]`` where it is outside and fits."""
    for turn in (_TURN, -_TURN):
        moved = q + turn
        if (q < lower or q > upper) and lower <= moved <= upper:
            q = moved
    return q


@njit(cache=True, nogil=True, inline="always")
def _links(T, c1, s1, c5, s5, c6, s6, sg1, sg5):
    """``θ2 + θ3 + θ4`` and its cosine and sine, from frame 4's x axis ``R (cos θ5 cos θ6,
    -cos θ5 sin θ6, s_5 sin θ5)`` seen in frame 1."""
    v0, v1, v2 = c5 * c6, -c5 * s6, sg5 * s5
    x4 = (T[0, 0] * v0 + T[0, 1] * v1 + T[0, 2] * v2,
          T[1, 0] * v0 + T[1, 1] * v1 + T[1, 2] * v2,
          T[2, 0] * v0 + T[2, 1] * v1 + T[2, 2] * v2)  # fmt: skip
    X, Y = c1 * x4[0] + s1 * x4[1], sg1 * x4[2]
    r = math.sqrt(X * X + Y * Y)
    if r > 0.0:
        return _atan2(Y, X), X / r, Y / r
    return 0.0, 1.0, 0.0


@njit(cache=True, nogil=True, inline="always")
def _elbows(T, p, t1, c1, s1, t5, t6, c6, s6, links, g, out, at):
    """The two elbows of one shoulder and wrist into ``out[at]``, ``out[at + 1]``."""
    d, a, sg1, sg5 = g[0], g[1], g[3], g[5]
    t234, c234, s234 = links
    # frame 4's origin, less frame 1's, in frame 0 (z_4 = s_5 R (sin θ6, cos θ6, 0))
    o0 = p[0] - d[4] * sg5 * (T[0, 0] * s6 + T[0, 1] * c6) - a[0] * c1
    o1 = p[1] - d[4] * sg5 * (T[1, 0] * s6 + T[1, 1] * c6) - a[0] * s1
    o2 = p[2] - d[4] * sg5 * (T[2, 0] * s6 + T[2, 1] * c6) - d[0]
    x, y = c1 * o0 + s1 * o1, sg1 * o2
    x, y = x - a[3] * c234, y - a[3] * s234
    a2, a3 = a[1], a[2]
    c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
    if not abs(c3) <= 1.0 + 1e-12:
        for e in range(2):
            for j in range(6):
                out[at + e, j] = np.nan
        return
    c3 = min(max(c3, -1.0), 1.0)
    root = math.sqrt(max((1.0 - c3) * (1.0 + c3), 0.0))  # sin θ3, accurate near c3 = ±1
    up = _atan2(root, c3)  # acos(c3)
    for e in range(2):
        sign = 1.0 if e == 0 else -1.0
        t3 = sign * up
        s3 = sign * root
        # atan2(y, x) - atan2(B, A) as one atan2 (the same angle, mod 2π)
        A, B = a2 + a3 * c3, a3 * s3
        t2 = _atan2(y * A - x * B, x * A + y * B)
        i = at + e
        out[i, 0], out[i, 1], out[i, 2] = t1, t2, t3
        out[i, 3], out[i, 4], out[i, 5] = t234 - t2 - t3, t5, t6


@njit(cache=True, nogil=True)
def _one(T, g, out):
    """The eight solutions ``out`` (8, 6) before the offsets, NaN where none exists."""
    d, s1g, s4g, s5g = g[0], g[3], g[4], g[5]
    p = (T[0, 3] - d[5] * T[0, 2], T[1, 3] - d[5] * T[1, 2], T[2, 3] - d[5] * T[2, 2])
    D = d[1] + d[2] + d[3]
    r2 = p[0] * p[0] + p[1] * p[1]
    disc = r2 - D * D
    if not disc >= -1e-12 * (r2 + D * D):
        out[:, :] = np.nan
        return
    root = math.sqrt(max(disc, 0.0))
    for sh in range(2):
        side = root if sh == 0 else -root
        # θ1 = atan2(p_y, p_x) + atan2(s_1 D, side): its cosine and sine off the arguments
        scale = math.sqrt(r2 * (D * D + side * side))
        if scale > 0.0:
            c1 = (p[0] * side - p[1] * s1g * D) / scale
            s1 = (p[1] * side + p[0] * s1g * D) / scale
            t1 = _atan2(s1, c1)
        else:
            t1 = _atan2(p[1], p[0]) + _atan2(s1g * D, side)
            c1, s1 = math.cos(t1), math.sin(t1)
        z0, z1 = s1g * s1, -s1g * c1  # z_1 in frame 0 (its z is 0)
        w0 = T[0, 0] * z0 + T[1, 0] * z1
        w1 = T[0, 1] * z0 + T[1, 1] * z1
        w2 = T[0, 2] * z0 + T[1, 2] * z1
        h = math.hypot(w0, w1)
        c5 = -s4g * s5g * w2  # cos θ5; sin θ5 = ±h (w is a unit vector)
        up5 = _atan2(h, c5)
        wx, wy = s4g * w0, s4g * w1
        up6 = _atan2(-wy, wx) if h > 0.0 else 0.0
        links = (0.0, 1.0, 0.0)
        for wr in range(2):
            sign = 1.0 if wr == 0 else -1.0
            t5, s5 = sign * up5, sign * h
            if h > 0.0:  # wrist down: θ6 turned by π, and frame 4's x axis reversed
                t6 = up6 if wr == 0 else up6 + math.pi
                c6, s6 = sign * wx / h, -sign * wy / h
            else:
                t6, c6, s6 = 0.0, 1.0, 0.0
            if wr == 0 or h == 0.0:
                links = _links(T, c1, s1, c5, s5, c6, s6, s1g, s5g)
            else:
                links = (links[0] + math.pi, -links[1], -links[2])
            _elbows(T, p, t1, c1, s1, t5, t6, c6, s6, links, g, out, 4 * sh + 2 * wr)


@njit(cache=True, nogil=True)
def solutions(T06, g, lower, upper, into_limits, out):  # pragma: no cover
    """``out`` (N, 8, 6) = the eight solutions for the poses of frame 6 ``T06`` (N, 4, 4),
    each angle in ``[-π, π)`` and, with ``into_limits``, moved by 2π into the limits where
    it fits; ``g`` = ``(d, a, π - theta, s1, s4, s5)``."""
    shift = g[2]
    for k in range(T06.shape[0]):
        S = out[k]
        _one(T06[k], g, S)
        for s in range(8):
            for j in range(6):
                q = _wrap(S[s, j], shift[j])
                S[s, j] = _into_limits(q, lower[j], upper[j]) if into_limits else q


@njit(cache=True, nogil=True, inline="always")
def _turns(S, start, lower, upper, row):
    """``row`` = the solution ``S`` (n,), each joint by the turn of 2π nearest its start that
    fits (NaN where none does); returns the squared distance from ``start``."""
    distance = 0.0
    for j in range(S.shape[0]):
        base = S[j] + _TURN * np.rint((start[j] - S[j]) / _TURN)  # within π of the start
        away = -_TURN if base > start[j] else _TURN
        row[j] = np.nan
        for cand in (base - away, base + away, base):  # the last that fits wins: nearest
            if lower[j] <= cand <= upper[j]:
                row[j] = cand
        distance += (row[j] - start[j]) ** 2
    return distance


@njit(cache=True, nogil=True)
def nearest(S, start, lower, upper, out):  # pragma: no cover
    """``out`` (N, n) = per target, the solution of ``S`` (N, K, n) nearest ``start``
    (N, n) within the limits, as closed_form_ur.nearest picks it (the first of the nearest;
    where none fits, the first solution, with NaN where a joint fits nowhere)."""
    N, K, n = S.shape
    row = np.empty(n)
    for k in range(N):
        shortest = np.inf
        for s in range(K):
            distance = _turns(S[k, s], start[k], lower, upper, row)
            if distance < shortest:  # (False for NaN)
                shortest = distance
                out[k, :] = row
        if shortest == np.inf:
            _turns(S[k, 0], start[k], lower, upper, out[k])
