"""Batched DH kinematics in numpy: many configurations at once, and exact derivatives.

Each DH step updates the three rotation columns and the origin of the running frame
directly (a DH transform is one rotation about z and one about x, so a 3×3 product is not
needed).  Arrays are kept as ``(3, N)`` so that per-sample scalars broadcast without
reshaping.  Pinocchio stays the reference; the tests hold this kernel to it at 1e-12.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from robokin.dh import DHRow, Table
from robokin.errors import RobokinError
from robokin.spatial import Array

CHUNK = 65536  # samples per pass: bounds the memory of the frames kept for derivatives


@dataclass(frozen=True)
class Frames:
    """Frames ``0 … N`` (and the tool point) of a batch, each column ``(3, N)`` in base_link."""

    x: list[Array]
    y: list[Array]
    z: list[Array]
    o: list[Array]
    tool: Array  # (3, N) tool0 origin


def _check(table: Table, Q: ArrayLike) -> Array:
    Q = np.asarray(Q, dtype=float)
    if Q.ndim != 2 or Q.shape[1] != table.n:
        raise RobokinError(f"expected an (N, {table.n}) array of joint values, got shape {Q.shape}")
    return Q


def _forward(
    rows: tuple[DHRow, ...], convention: str, base: Array, tool: Array, Q: Array
) -> Frames:
    N = Q.shape[0]
    ones = np.ones(N)
    x = [base[:3, 0, None] * ones]
    y = [base[:3, 1, None] * ones]
    z = [base[:3, 2, None] * ones]
    o = [base[:3, 3, None] * ones]
    for i, row in enumerate(rows):
        q = Q[:, i]
        theta = q + row.theta if row.revolute else np.full(N, row.theta)
        d = np.full(N, row.d) if row.revolute else q + row.d
        ct, st = np.cos(theta), np.sin(theta)
        ca, sa = np.cos(row.alpha), np.sin(row.alpha)
        c0, c1, c2, p = x[-1], y[-1], z[-1], o[-1]
        if convention == "standard":
            u = ct * c0 + st * c1
            v = ct * c1 - st * c0
            x.append(u)
            y.append(ca * v + sa * c2)
            z.append(ca * c2 - sa * v)
            o.append(p + d * c2 + row.a * u)
        else:
            y1 = ca * c1 + sa * c2
            z1 = ca * c2 - sa * c1
            x.append(ct * c0 + st * y1)
            y.append(ct * y1 - st * c0)
            z.append(z1)
            o.append(p + row.a * c0 + d * z1)
    t = tool[:3, 3]
    tool_point = o[-1] + t[0] * x[-1] + t[1] * y[-1] + t[2] * z[-1]
    return Frames(x, y, z, o, tool_point)


def _poses(frames: Frames, tool: Array, index: int | None) -> Array:
    """``(N, 4, 4)`` poses of frame ``index``, or of tool0 when ``index`` is None."""
    i = -1 if index is None else index
    R = np.stack([frames.x[i], frames.y[i], frames.z[i]], axis=1)  # (3, 3, N): columns
    out = np.zeros((R.shape[2], 4, 4))
    out[:, :3, :3] = np.moveaxis(R, 2, 0)
    if index is None:
        out[:, :3, :3] = out[:, :3, :3] @ tool[:3, :3]
        out[:, :3, 3] = frames.tool.T
    else:
        out[:, :3, 3] = frames.o[i].T
    out[:, 3, 3] = 1.0
    return out


def fk_batch(table: Table, Q: ArrayLike, frames: bool = False) -> Array:
    """Poses of ``tool0`` in ``base_link`` for each row of ``Q``: ``(N, 4, 4)``.

    With ``frames=True``: ``(N, K, 4, 4)`` for DH frames 0…N and then tool0 (K = n + 2), frame
    0 being ``base_link`` itself or, with a ``[base]``, ``frame0``.
    """
    Q = _check(table, Q)
    rows, base, tool = table.rows(), table.base_matrix(), table.tool_matrix()
    count = table.n + 2 if frames else None
    out = np.empty((Q.shape[0], count, 4, 4) if count else (Q.shape[0], 4, 4))
    for start in range(0, Q.shape[0], CHUNK):
        part = _forward(rows, table.convention, base, tool, Q[start : start + CHUNK])
        if count:
            for k in range(table.n + 1):
                out[start : start + CHUNK, k] = _poses(part, tool, k)
            out[start : start + CHUNK, -1] = _poses(part, tool, None)
        else:
            out[start : start + CHUNK] = _poses(part, tool, None)
    return out


def _cross(a: Array, b: Array) -> Array:
    return np.stack(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def positions_and_jacobian(
    table: Table,
    Q: ArrayLike,
    rows: tuple[DHRow, ...] | None = None,
    contract: Array | None = None,
) -> tuple[Array, Array, Array]:
    """Tool positions and their exact derivatives with respect to every DH entry.

    Returns ``p`` ``(N, 3)`` [m]; ``J_dh`` ``(N, 3, n, 4)``, the derivative of p with respect
    to joint i's ``(a, alpha, d, theta)``; and ``J_tool`` ``(N, 3, 3)``, with respect to the
    tool's ``xyz`` (the base's ``xyz`` enters with the identity).  ``rows`` overrides the
    table's evaluated rows (the calibration passes its current estimate).  With ``contract``
    ``(n, 4, p)`` — the derivatives of the DH entries with respect to p parameters — the
    second result is ``J_dh`` contracted with it, ``(N, 3, p)``, computed chunk by chunk so
    that the full ``(N, 3, n, 4)`` array is never held.
    """
    Q = _check(table, Q)
    rows = table.rows() if rows is None else rows
    base, tool = table.base_matrix(), table.tool_matrix()
    N, n = Q.shape
    p = np.empty((N, 3))
    J_dh = np.empty((N, 3, n, 4) if contract is None else (N, 3, contract.shape[2]))
    J_part = np.empty((min(N, CHUNK), 3, n, 4))
    J_tool = np.empty((N, 3, 3))
    for start in range(0, N, CHUNK):
        f = _forward(rows, table.convention, base, tool, Q[start : start + CHUNK])
        sl = slice(start, start + CHUNK)
        p[sl] = f.tool.T
        J_tool[sl] = np.stack([f.x[-1], f.y[-1], f.z[-1]], axis=1).transpose(2, 0, 1)
        for i in range(n):
            if table.convention == "standard":
                # A_i = Rz(theta) Tz(d) Tx(a) Rx(alpha) about frame i-1, then frame i.
                d_theta = _cross(f.z[i], f.tool - f.o[i])
                d_d = f.z[i]
                d_a = f.x[i + 1]
                d_alpha = _cross(f.x[i + 1], f.tool - f.o[i + 1])
            else:
                # A_i = Rx(alpha) Tx(a) Rz(theta) Tz(d): x_{i-1}, then z_i.
                d_alpha = _cross(f.x[i], f.tool - f.o[i])
                d_a = f.x[i]
                d_theta = _cross(f.z[i + 1], f.tool - f.o[i + 1])
                d_d = f.z[i + 1]
            m = d_a.shape[1]
            J_part[:m, :, i, 0] = d_a.T
            J_part[:m, :, i, 1] = d_alpha.T
            J_part[:m, :, i, 2] = d_d.T
            J_part[:m, :, i, 3] = d_theta.T
        m = f.tool.shape[1]
        if contract is None:
            J_dh[sl] = J_part[:m]
        else:
            J_dh[sl] = (J_part[:m].reshape(m * 3, n * 4) @ contract.reshape(n * 4, -1)).reshape(
                m, 3, -1
            )
    return p, J_dh, J_tool
