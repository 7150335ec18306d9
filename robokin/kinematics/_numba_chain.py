"""The compiled kernel of the general chain (:mod:`robokin.kinematics.chain_kernels`, numba),
imported lazily only.  Per configuration it walks the chain once, as the numpy path does, with the
running frame in small local arrays; ``cache=True`` keeps the machine code on disk, so only
the first process pays for compiling it.  The tests hold it to Pinocchio at 1e-12.

Below it, robokin.inverse.solve's compiled steps (:func:`lm`, :func:`nearest`), which call the
one-configuration walk :func:`pose` inside compiled code; tests/test_ik_compiled.py holds them
to the numpy steps."""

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


@njit(cache=True, nogil=True, inline="always")
def pose(q, placements, axes, revolute, last, T, J, jacobian, R, Rn, p, z, o):
    """``T`` = T_base_tip and, with ``jacobian``, ``J`` = the tip Jacobian at one
    configuration ``q``; ``R``, ``Rn``, ``p``, ``z``, ``o`` are scratch."""
    for a in range(3):
        p[a] = 0.0
        for b in range(3):
            R[a, b] = 1.0 if a == b else 0.0
    for i in range(q.shape[0]):
        _place(R, p, placements[i], axes[i], o[i], z[i], Rn)
        if revolute[i]:
            _turn(Rn, axes[i], q[i], R)
        else:
            for a in range(3):
                p[a] += z[i, a] * q[i]
        for a in range(3):
            for b in range(3):
                R[a, b] = Rn[a, b]
    _tip(R, p, last, T)
    if jacobian:
        _jacobian(T, z, o, revolute, J)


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
    unused = np.empty((6, n))  # the Jacobian's place when it is not asked for
    for k in range(N):
        J = J_out[k] if jacobian else unused
        pose(Q[k], placements, axes, revolute, last, T_out[k], J, jacobian, R, Rn, p, z, o)


# ---------------------------------------------------------------------------- for ik
# robokin.inverse.solve's Levenberg–Marquardt and nearest-solution steps, one target at a
# time in scalar code (the module docstring there says what they do); they live here because
# they call the chain's kernel inside compiled code, which numba can cache only from one
# module's globals.


@njit(cache=True, nogil=True, inline="always")
def _rotation_vector(M, out):
    """``out[3:6]`` = the rotation vector of ``M`` (as robokin.inverse.solve's
    rotation_vectors: the symmetric part's axis past cos θ < -0.9)."""
    w0 = 0.5 * (M[2, 1] - M[1, 2])
    w1 = 0.5 * (M[0, 2] - M[2, 0])
    w2 = 0.5 * (M[1, 0] - M[0, 1])
    c = min(max(0.5 * (M[0, 0] + M[1, 1] + M[2, 2] - 1.0), -1.0), 1.0)
    s = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    theta = math.atan2(s, c)
    f = theta / s if s > 0.0 else 1.0
    out[3], out[4], out[5] = w0 * f, w1 * f, w2 * f
    if c < -0.9:
        j, best = 0, -np.inf
        for i in range(3):
            if M[i, i] - c > best:
                j, best = i, M[i, i] - c
        norm = math.sqrt((1.0 - c) * best)
        a0 = (0.5 * (M[0, j] + M[j, 0]) - (c if j == 0 else 0.0)) / norm
        a1 = (0.5 * (M[1, j] + M[j, 1]) - (c if j == 1 else 0.0)) / norm
        a2 = (0.5 * (M[2, j] + M[j, 2]) - (c if j == 2 else 0.0)) / norm
        sign = -1.0 if a0 * w0 + a1 * w1 + a2 * w2 < 0.0 else 1.0
        out[3], out[4], out[5] = a0 * sign * theta, a1 * sign * theta, a2 * sign * theta


@njit(cache=True, nogil=True)
def _residual(q, P, R, full, model, work, e, J):
    """The error ``e`` (m,) and Jacobian ``J`` (m, n) at ``q`` for the target ``P``, ``R``;
    returns ``|e|²``."""
    placements, axes, revolute, last = model
    T, J6, Rs, Rn, p, z, o = work[:7]
    pose(q, placements, axes, revolute, last, T, J6, True, Rs, Rn, p, z, o)
    m = 6 if full else 3
    for a in range(3):
        e[a] = P[a] - T[a, 3]
    if full:
        for a in range(3):
            for b in range(3):
                Rn[a, b] = R[a, 0] * T[b, 0] + R[a, 1] * T[b, 1] + R[a, 2] * T[b, 2]
        _rotation_vector(Rn, e)
    cost = 0.0
    for a in range(m):
        cost += e[a] * e[a]
        for i in range(q.shape[0]):
            J[a, i] = J6[a, i]
    return cost


@njit(cache=True, nogil=True, inline="always")
def _reached(e, full, bound):
    lin = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]) <= bound
    return lin and (not full or math.sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5]) <= bound)


@njit(cache=True, nogil=True)
def _cholesky(A):
    """``A``'s lower Cholesky factor, in place, for a symmetric positive definite ``A``;
    returns the smallest pivot over the largest diagonal entry (0 when one is not positive)."""
    n = A.shape[0]
    top = 0.0
    for i in range(n):
        top = max(top, A[i, i])
    low = np.inf
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if not s > 0.0:
            return 0.0
        low = min(low, s)
        A[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= A[i, k] * A[j, k]
            A[i, j] = t / A[j, j]
    return low / top if top > 0.0 else 0.0


@njit(cache=True, nogil=True)
def _solve_factored(L, b, x):
    """``x`` = (L Lᵀ)⁻¹ b."""
    n = L.shape[0]
    for i in range(n):
        t = b[i]
        for k in range(i):
            t -= L[i, k] * x[k]
        x[i] = t / L[i, i]
    for i in range(n - 1, -1, -1):
        t = x[i]
        for k in range(i + 1, n):
            t -= L[k, i] * x[k]
        x[i] = t / L[i, i]


@njit(cache=True, nogil=True)
def _damped_step(J, e, lam, q, lower, upper, A, b, dq, max_step):
    """``dq`` = the damped step, joints at a limit it would push beyond left out."""
    m, n = J.shape
    blocked = np.zeros(n, dtype=np.bool_)
    for attempt in range(2):
        trace = 0.0
        for i in range(n):
            for j in range(n):
                s = 0.0
                if not (blocked[i] or blocked[j]):
                    for a in range(m):
                        s += J[a, i] * J[a, j]
                A[i, j] = s
            trace += A[i, i]
            t = 0.0
            if not blocked[i]:
                for a in range(m):
                    t += J[a, i] * e[a]
            b[i] = t
        scale = max(trace / n, 1e-12)
        for i in range(n):
            A[i, i] += lam * scale
        _cholesky(A)  # positive: the damping is
        _solve_factored(A, b, dq)
        if attempt == 1:
            break
        any_blocked = False
        for i in range(n):
            blocked[i] = (q[i] <= lower[i] and dq[i] < 0.0) or (q[i] >= upper[i] and dq[i] > 0.0)
            any_blocked = any_blocked or blocked[i]
        if not any_blocked:
            break
    biggest = 1e-300
    for i in range(n):
        biggest = max(biggest, abs(dq[i]))
    f = min(1.0, max_step / biggest)
    for i in range(n):
        dq[i] *= f


@njit(cache=True, nogil=True)
def _lm_one(q, P, R, full, model, limits, tol, iterations, max_step, work, e):
    """Levenberg–Marquardt from ``q`` (clipped, and moved, in place) for one target; ``e``
    ends as the error there; returns ``|e|²``."""
    lower, upper, turn = limits
    n = q.shape[0]
    J, e_try, J_try, A, b, dq, q_try = work[7:]
    for i in range(n):
        q[i] = min(max(q[i], lower[i]), upper[i])
    cost = _residual(q, P, R, full, model, work, e, J)
    lam, stalls = 1e-3, 0
    live = not _reached(e, full, 1e-3 * tol)
    for _ in range(iterations):
        if not live:
            break
        _damped_step(J, e, lam, q, lower, upper, A, b, dq, max_step)
        for i in range(n):
            x = q[i] + dq[i]
            if turn[i]:  # a revolute joint whose range spans a full turn
                x = x - 2.0 * math.pi if x > upper[i] else x
                x = x + 2.0 * math.pi if x < lower[i] else x
            q_try[i] = min(max(x, lower[i]), upper[i])
        cost_try = _residual(q_try, P, R, full, model, work, e_try, J_try)
        if cost_try < cost:
            gain = (cost - cost_try) / max(cost, 1e-300)
            stalls = stalls + 1 if gain < 1e-6 else 0
            q[:] = q_try
            e[:] = e_try
            J[:, :] = J_try
            cost = cost_try
            lam = max(lam / 3.0, 1e-12)
        else:
            lam *= 4.0
        live = not _reached(e, full, 1e-3 * tol) and lam < 1e12 and stalls < 5
    return cost


@njit(cache=True, nogil=True)
def _work(n, m):
    """Scratch: :func:`_residual`'s (the pose, the Jacobian, the chain kernel's own), then
    :func:`_lm_one`'s (its trial error zeroed: copied whole into the caller's row, whose
    last three stay zero for a position target)."""
    return (np.empty((4, 4)), np.empty((6, n)), np.empty((3, 3)), np.empty((3, 3)),
            np.empty(3), np.empty((n, 3)), np.empty((n, 3)),
            np.empty((m, n)), np.zeros(6), np.empty((m, n)), np.empty((n, n)), np.empty(n),
            np.empty(n), np.empty(n))  # fmt: skip


@njit(cache=True, nogil=True)
def lm(Q, rows, P, R, full, model, limits, tol, iterations, max_step, cost, E):
    """Levenberg–Marquardt for the targets ``rows`` from ``Q`` (overwritten with the final
    joint values); ``cost`` and ``E`` (K, 6) get ``|e|²`` and the errors there."""
    work = _work(Q.shape[1], 6 if full else 3)
    for k in range(Q.shape[0]):
        t = rows[k]
        cost[k] = _lm_one(Q[k], P[t], R[t], full, model, limits, tol, iterations, max_step,
                          work, E[k])  # fmt: skip


@njit(cache=True, nogil=True, inline="always")
def _transposed_solve(J, L, rhs, y, out):
    """``out`` = Jᵀ (L Lᵀ)⁻¹ rhs."""
    m, n = J.shape
    _solve_factored(L, rhs, y)
    for i in range(n):
        s = 0.0
        for a in range(m):
            s += J[a, i] * y[a]
        out[i] = s


@njit(cache=True, nogil=True)
def _pinv_products(J, e, d, G, y, v, jp_e, jp_jd):
    """``jp_e`` = J⁺ e and ``jp_jd`` = J⁺ J d (n,) by the normal equations
    ``J⁺ = Jᵀ (J Jᵀ)⁻¹`` where ``J`` (m, n) is well conditioned, else by
    ``np.linalg.pinv(J, 1e-8)``."""
    m, n = J.shape
    for a in range(m):
        s = 0.0
        for i in range(n):
            s += J[a, i] * d[i]
        v[a] = s
        for c in range(m):
            s = 0.0
            for i in range(n):
                s += J[a, i] * J[c, i]
            G[a, c] = s
    # a relative pivot of 1e-10 keeps σ_min/σ_max far above pinv's cut of 1e-8 (Cholesky's
    # pivots overstate λ_min by a factor below 4^m)
    if _cholesky(G) > 1e-10:
        _transposed_solve(J, G, e, y, jp_e)
        _transposed_solve(J, G, v, y, jp_jd)
    else:
        Jp = np.linalg.pinv(J, 1e-8)
        jp_e[:] = Jp @ np.ascontiguousarray(e[:m])
        jp_jd[:] = Jp @ v


@njit(cache=True, nogil=True)
def nearest(Q, Q0, P, R, full, model, limits, tol, iterations, max_step, steps, out):
    """robokin.inverse.solve's redundancy step for each target: ``out`` = the solution near
    ``Q`` nearest the start ``Q0`` when it is nearer and still reaches the target, else
    ``Q``."""
    N, n = Q.shape
    lower, upper = limits[0], limits[1]
    m = 6 if full else 3
    work = _work(n, m)
    e, J, G = np.empty(6), np.empty((m, n)), np.empty((m, m))
    x, d, y, v, jp_e, jp_jd = (np.empty(n), np.empty(n), np.empty(m), np.empty(m),
                               np.empty(n), np.empty(n))  # fmt: skip
    for k in range(N):
        out[k] = Q[k]
        _residual(Q[k], P[k], R[k], full, model, work, e, J)
        if not _reached(e, full, tol):
            continue
        x[:] = Q[k]
        for _ in range(steps):
            _residual(x, P[k], R[k], full, model, work, e, J)
            for i in range(n):
                d[i] = Q0[k, i] - x[i]
            _pinv_products(J, e, d, G, y, v, jp_e, jp_jd)
            biggest = 0.0
            for i in range(n):
                toward = d[i] - jp_jd[i]
                biggest = max(biggest, abs(toward))
                x[i] = min(max(x[i] + jp_e[i] + toward, lower[i]), upper[i])
            if biggest < 1e-12:
                break
        _lm_one(x, P[k], R[k], full, model, limits, tol, iterations, max_step, work, e)
        _residual(x, P[k], R[k], full, model, work, e, J)
        near, before = 0.0, 0.0
        for i in range(n):
            near += (x[i] - Q0[k, i]) ** 2
            before += (Q[k, i] - Q0[k, i]) ** 2
        if _reached(e, full, tol) and near < before:
            out[k] = x
