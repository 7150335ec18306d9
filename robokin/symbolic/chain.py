"""Symbolic forward kinematics of any :class:`~robokin.model.chain.Chain` (a URDF's): its fixed
transforms as numbers, its joints' motions symbolic in ``q1 … qN``.

A URDF's origins are numbers, so the matrices are numbers and trigonometric terms of the
joint variables; entries within 1e-15 of 0 or ±1 (a rotation by π/2 written in full
precision) are written as those, and multiples of π/12 as such.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from robokin.model.chain import Chain
from robokin.model.spatial import Array
from robokin.symbolic.derivation import format_matrix, number, short_names, simplify

_CHOP = 1e-15  # entries this close to 0 or ±1 are written as those


@dataclass(frozen=True)
class ChainFK:
    """The symbolic kinematics of a chain: ``frames`` holds each moving joint's frame in the
    base link (after its motion), ``T`` the tip's, as 4×4 ``sympy.Matrix`` [m, rad]."""

    chain: Chain
    q: tuple[sp.Symbol, ...]
    frames: tuple[sp.Matrix, ...]
    T: sp.Matrix

    def short(self, expr: sp.Expr) -> sp.Expr:
        return short_names(self.q, expr)


def _value(x: float) -> sp.Expr:
    for exact in (0.0, 1.0, -1.0):
        if abs(x - exact) <= _CHOP:
            return sp.Integer(int(exact))
    return number(float(x))


def _matrix(T: Array) -> sp.Matrix:
    return sp.Matrix(4, 4, [_value(float(x)) for x in T.reshape(-1)])


def _motion(kind: str, axis: Array, value: sp.Expr) -> sp.Matrix:
    """The joint's motion by the symbolic ``value`` about or along the unit ``axis``."""
    u = sp.Matrix([_value(float(a)) for a in axis])
    M = sp.eye(4)
    if kind == "prismatic":
        M[:3, 3] = u * value
        return M
    K = sp.Matrix([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    M[:3, :3] = sp.eye(3) + sp.sin(value) * K + (1 - sp.cos(value)) * (K * K)
    return M


def derive_chain(chain: Chain) -> ChainFK:
    """Each moving joint's frame and the tip's in the base link, symbolic in ``q1 … qN``
    (a mimic joint's value is ``multiplier · q_leader + offset``)."""
    q = tuple(sp.Symbol(f"q{i}", real=True) for i in range(1, chain.n + 1))
    values = list(q) if chain.follow is None or chain.shift is None else [
        sum((_value(float(m)) * qj for m, qj in zip(row, q, strict=True)), _value(float(b)))
        for row, b in zip(chain.follow, chain.shift, strict=True)
    ]  # fmt: skip
    T, frames = sp.eye(4), []
    for k in range(chain.moving):
        motion = _motion(chain.kinds[k], chain.signed_axes[k], values[k])
        T = (T * _matrix(chain.placements[k]) * motion).applyfunc(simplify)
        frames.append(T)
    tip = (T * _matrix(chain.T_last_tip)).applyfunc(simplify)
    return ChainFK(chain=chain, q=q, frames=tuple(frames), T=tip)


def report_chain(fk: ChainFK, frames: bool = False, latex: bool = False) -> str:
    """The text of ``robokin fk ROBOT.urdf --symbolic``: the tip (or every joint's frame and
    the tip) in the base link, and which joint each variable is."""
    chain = fk.chain
    comment = "%" if latex else "#"
    joints = ", ".join(f"q{i} = {name}" for i, name in enumerate(chain.variable_names, 1))
    parts = [
        f"{comment} {chain.name} (URDF chain {chain.base} → {chain.tip}): {joints};"
        " c1 = cos(q1), s23 = sin(q2 + q3), …; the file's origins are numbers"
    ]
    if frames:
        parts += [format_matrix(f"T_{chain.base}_{name}", T, fk, latex)
                  for name, T in zip(chain.joint_names, fk.frames, strict=True)]  # fmt: skip
    parts.append(format_matrix(f"T_{chain.base}_{chain.tip}", fk.T, fk, latex))
    return "\n".join(parts) + "\n"
