"""The numpy backend of the batched DH kernels, and a table's rows as the kernels' arrays.

Vectorised over chunks of :data:`CHUNK` configurations.  Each DH step updates the three
rotation columns and the origin of the running frame directly (a DH transform is one rotation
about z and one about x, so no 3×3 product is needed); arrays are ``(3, m)`` so that
per-configuration scalars broadcast along contiguous rows, and results are assembled in that
layout and transposed into the output once.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from robokin.errors import RobokinError
from robokin.model.dh import DHRow, Table
from robokin.model.spatial import Array

CHUNK = 8192  # configurations per numpy pass: keeps its (3, m) temporaries in cache


@dataclass(frozen=True)
class _DHArrays:
    """A table's evaluated rows as the arrays the kernels take."""

    # (n, 8): revolute (1.0, else 0.0), a, cos alpha, sin alpha, d, theta, cos theta, sin theta
    dh: Array
    standard: bool
    base: Array  # T_base_frame0 (4, 4)
    tool: Array  # T_frameN_tool0 (4, 4)

    @classmethod
    def of(cls, table: Table, rows: tuple[DHRow, ...] | None = None) -> _DHArrays:
        rows = table.rows() if rows is None else rows
        dh = np.array(
            [(float(r.revolute), r.a, np.cos(r.alpha), np.sin(r.alpha), r.d, r.theta,
              np.cos(r.theta), np.sin(r.theta)) for r in rows],
            dtype=float,
        ).reshape(len(rows), 8)  # fmt: skip
        return cls(
            dh=dh,
            standard=table.convention == "standard",
            base=np.ascontiguousarray(table.base_matrix(), dtype=float),
            tool=np.ascontiguousarray(table.tool_matrix(), dtype=float),
        )

    def args(self) -> tuple[object, ...]:
        return self.dh, self.standard, self.base, self.tool


_chains: dict[int, tuple[weakref.ref[Table], _DHArrays]] = {}  # by id(table), while it lives


def _chain_of(table: Table) -> _DHArrays:
    """``_DHArrays.of(table)``, kept for the table (a frozen value) while it lives: evaluating
    the rows' expressions takes longer than a small batch's kernel."""
    hit = _chains.get(id(table))
    if hit is not None and hit[0]() is table:
        return hit[1]
    chain = _DHArrays.of(table)
    if len(_chains) >= 64:
        _chains.clear()
    _chains[id(table)] = (weakref.ref(table), chain)
    return chain


def _check(table: Table, Q: ArrayLike, signed: bool = True) -> Array:
    """``Q`` as a C-contiguous, writeable float64 ``(N, n)`` array: the one array type the
    numba kernels are compiled for (a read-only array would be another type, and compile
    its own specialisation, seconds, on first use); with ``signed``, a flipped joint's
    column negated (the value its row takes).  Raises :class:`RobokinError` for a shape
    that is not ``(N, n)``."""
    Q = np.asarray(Q, dtype=float)
    if Q.ndim != 2 or Q.shape[1] != table.n:
        raise RobokinError(
            f"expected an (N, {table.n}) array of joint values, got shape {Q.shape}",
            value=Q.shape,
        )
    if signed and table.has_flip:
        return np.ascontiguousarray(Q * table.directions())
    return np.require(Q, requirements=("C", "W"))


# --- numpy backend ------------------------------------------------------------------------


@dataclass(frozen=True)
class _Frames:
    """Frames 0 … n of a chunk as ``(3, m)`` columns in base_link, and the tool0 origin."""

    x: list[Array]
    y: list[Array]
    z: list[Array]
    o: list[Array]
    tool: Array  # (3, m)


def _forward(chain: _DHArrays, Q: Array, trig: Array | None = None) -> _Frames:
    m = Q.shape[0]
    base = chain.base
    x = [np.repeat(base[:3, 0, None], m, axis=1)]
    y = [np.repeat(base[:3, 1, None], m, axis=1)]
    z = [np.repeat(base[:3, 2, None], m, axis=1)]
    o = [np.repeat(base[:3, 3, None], m, axis=1)]
    for i in range(Q.shape[1]):
        revolute, a, ca, sa, d, theta, ct0, st0 = chain.dh[i]
        if revolute:
            if trig is None:
                angle = Q[:, i] + theta
                ct, st = np.cos(angle), np.sin(angle)
            elif theta == 0.0:
                ct, st = trig[:, i, 0], trig[:, i, 1]
            else:  # cos(q + theta) from cos q and sin q
                ct = trig[:, i, 0] * ct0 - trig[:, i, 1] * st0
                st = trig[:, i, 1] * ct0 + trig[:, i, 0] * st0
            dz = d * z[-1] if d != 0.0 else None
        else:
            ct, st = ct0, st0
            dz = (Q[:, i] + d) * z[-1]
        c0, c1, c2, p = x[-1], y[-1], z[-1], o[-1]
        # Terms whose factor is exactly 0 or 1 (a = 0, alpha = 0) are skipped: for finite
        # values that changes nothing (but the sign of a zero) and saves a third of the work.
        if chain.standard:
            u = ct * c0 + st * c1
            v = ct * c1 - st * c0
            x.append(u)
            if sa == 0.0 and ca == 1.0:
                y.append(v)
                z.append(c2)
            else:
                y.append(ca * v + sa * c2)
                z.append(ca * c2 - sa * v)
            if dz is not None:
                p = p + dz
            o.append(p + a * u if a != 0.0 else p)
        else:
            if sa == 0.0 and ca == 1.0:
                y1, z1 = c1, c2
            else:
                y1 = ca * c1 + sa * c2
                z1 = ca * c2 - sa * c1
            x.append(ct * c0 + st * y1)
            y.append(ct * y1 - st * c0)
            z.append(z1)
            if a != 0.0:
                p = p + a * c0
            if revolute:
                o.append(p + d * z1 if d != 0.0 else p)
            else:
                o.append(p + (Q[:, i] + d) * z1)
    t = chain.tool[:3, 3]
    tool_point = o[-1] + t[0] * x[-1] + t[1] * y[-1] + t[2] * z[-1]
    return _Frames(x, y, z, o, tool_point)


def _pose_block(frames: _Frames, index: int, out: Array) -> None:
    """Frame ``index`` into ``out`` ``(4, 4, m)``."""
    for c, column in enumerate((frames.x, frames.y, frames.z, frames.o)):
        out[:3, c] = column[index]
    out[3, :3] = 0.0
    out[3, 3] = 1.0


def _tool_block(frames: _Frames, tool: Array, out: Array) -> None:
    """tool0 into ``out`` ``(4, 4, m)``."""
    x, y, z = frames.x[-1], frames.y[-1], frames.z[-1]
    for c in range(3):
        out[:3, c] = x * tool[0, c] + y * tool[1, c] + z * tool[2, c]
    out[:3, 3] = frames.tool
    out[3, :3] = 0.0
    out[3, 3] = 1.0


def _fk_numpy(chain: _DHArrays, Q: Array, out: Array, frames: bool) -> None:
    n = Q.shape[1]
    for start in range(0, Q.shape[0], CHUNK):
        part = _forward(chain, Q[start : start + CHUNK])
        m = part.tool.shape[1]
        if frames:
            block = np.empty((n + 2, 4, 4, m))
            for k in range(n + 1):
                _pose_block(part, k, block[k])
            _tool_block(part, chain.tool, block[n + 1])
            out[start : start + m] = block.transpose(3, 0, 1, 2)
        else:
            block = np.empty((4, 4, m))
            _tool_block(part, chain.tool, block)
            out[start : start + m] = block.transpose(2, 0, 1)


def _cross_into(a: Array, b: Array, out: Array) -> None:
    np.multiply(a[1], b[2], out=out[0])
    out[0] -= a[2] * b[1]
    np.multiply(a[2], b[0], out=out[1])
    out[1] -= a[0] * b[2]
    np.multiply(a[0], b[1], out=out[2])
    out[2] -= a[1] * b[0]


def _derivatives_numpy(
    chain: _DHArrays, f: _Frames, G: Array, needed: set[tuple[int, int]] | None = None
) -> None:
    """``G[i, e]`` ``(3, m)``: d tool / d (a, alpha, d, theta)[e] of joint i; with
    ``needed``, only those ``(i, e)`` (the others are left as they were)."""
    for i in range(len(f.x) - 1):
        if chain.standard:
            # A_i = Rz(theta) Tz(d) Tx(a) Rx(alpha) about frame i-1, then frame i.
            rot, twist = i, i + 1
        else:
            # A_i = Rx(alpha) Tx(a) Rz(theta) Tz(d): x_{i-1}, then z_i.
            rot, twist = i + 1, i
        if needed is None or (i, 0) in needed:
            G[i, 0] = f.x[twist]
        if needed is None or (i, 1) in needed:
            _cross_into(f.x[twist], f.tool - f.o[twist], G[i, 1])
        if needed is None or (i, 2) in needed:
            G[i, 2] = f.z[rot]
        if needed is None or (i, 3) in needed:
            _cross_into(f.z[rot], f.tool - f.o[rot], G[i, 3])


def _pj_numpy(
    chain: _DHArrays,
    Q: Array,
    trig: Array | None,
    contract: Array | None,
    p: Array,
    J: Array,
    J_tool: Array,
) -> None:
    n = Q.shape[1]
    for start in range(0, Q.shape[0], CHUNK):
        part = None if trig is None else trig[start : start + CHUNK]
        f = _forward(chain, Q[start : start + CHUNK], part)
        m = f.tool.shape[1]
        sl = slice(start, start + m)
        p[sl] = f.tool.T
        J_tool[sl] = np.stack([f.x[-1], f.y[-1], f.z[-1]], axis=1).transpose(2, 0, 1)
        G = np.empty((n, 4, 3, m))  # contiguous writes; one transpose into J below
        _derivatives_numpy(chain, f, G)
        if contract is None:
            J[sl] = G.transpose(3, 2, 0, 1)
            continue
        # The contraction is sparse (a parameter enters a few DH entries): one scaled add
        # per nonzero beats a (p, 4n) @ (4n, 3m) product, whose small inner size BLAS
        # handles poorly.
        part = np.zeros((contract.shape[2], 3, m))
        for i, e, c in zip(*np.nonzero(contract), strict=True):
            part[c] += contract[i, e, c] * G[i, e]
        J[sl] = part.transpose(2, 1, 0)
