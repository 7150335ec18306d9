"""The serial chain: the one kinematic value every part of robokin reads (docs/python-api.md,
"Python API").

A chain is its moving joints in order, base to tip.  Joint i sits at ``placements[i]``
(``T_prev_i``: its frame in joint i-1's frame, or in the base link, at zero) and moves by
``direction[i] · value`` about (revolute) or along (prismatic) ``axes[i]``, a unit vector in
its own frame; ``T_last_tip`` is the tip in the last joint's frame.  With mimic joints the
chain's variables are fewer than its moving joints: the moving joints' values are
``follow @ q + shift``.

A DH row is one such joint: standard DH moves about ``z_{i-1}`` (the row's ``Rz(theta) Tz(d)
Tx(a) Rx(alpha)`` goes into the next placement), modified DH about ``z_i`` (the whole row is
the placement); a placement correction and ``[base]`` / ``[tool]`` are fixed transforms
folded in.  :func:`table_chain` builds it from a table; :func:`robokin.urdf.arm.urdf_chain`
from a URDF's chain; :func:`chain_of` gives any model's.
"""

from __future__ import annotations

import functools
import weakref
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from robokin.model.dh import JointType, Table, split
from robokin.model.spatial import Array, BoolArray, axis_angle, transform

if TYPE_CHECKING:
    from robokin.urdf.arm import UrdfArm

_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True, eq=False)  # arrays: a chain is itself (by identity), not its bytes
class Chain:
    """A serial chain of revolute and prismatic joints (see the module docstring).

    ``name``; ``joint_names``, ``kinds``, ``axes`` ``(m, 3)``, ``directions`` (+1.0 or
    -1.0, a joint that turns the other way), ``placements`` ``(m, 4, 4)`` [m]: one per
    moving joint, followers included; ``T_last_tip`` ``(4, 4)``; ``lower``, ``upper``
    ``(n,)`` [rad, m]: the variables' limits; ``follow`` ``(m, n)`` and ``shift`` ``(m,)``:
    the moving joints' values from the variables (None: every joint is a variable);
    ``base``, ``tip``: the links the chain runs between; ``variables``: the moving joints
    whose values are the variables, with mimic joints (empty: all).  The arrays are not to be
    changed.
    """

    name: str
    joint_names: tuple[str, ...]
    kinds: tuple[JointType, ...]
    axes: Array = field(repr=False)
    directions: tuple[float, ...]
    placements: Array = field(repr=False)
    T_last_tip: Array = field(repr=False)
    lower: Array = field(repr=False)
    upper: Array = field(repr=False)
    follow: Array | None = field(default=None, repr=False)
    shift: Array | None = field(default=None, repr=False)
    base: str = "base_link"
    tip: str = "tool0"
    variables: tuple[int, ...] = ()  # the moving joints that are variables (): all of them

    @property
    def n(self) -> int:
        """Number of variables (the length of ``q``)."""
        return len(self.lower)

    @property
    def moving(self) -> int:
        """Number of moving joints (followers included)."""
        return len(self.kinds)

    @functools.cached_property
    def revolute(self) -> BoolArray:
        """``(m,)``: whether each moving joint is revolute."""
        return np.array([kind == "revolute" for kind in self.kinds], dtype=bool)

    @functools.cached_property
    def signed_axes(self) -> Array:
        """``(m, 3)``: each moving joint's axis times its direction."""
        return np.ascontiguousarray(self.axes * np.asarray(self.directions)[:, None])

    @property
    def leaders(self) -> list[int]:
        """The moving joints that are the ``n`` variables, in order."""
        return list(self.variables) if self.variables else list(range(self.moving))

    @property
    def variable_names(self) -> tuple[str, ...]:
        """The names of the ``n`` variables, in order."""
        return tuple(self.joint_names[k] for k in self.leaders)

    @property
    def variable_revolute(self) -> BoolArray:
        return self.revolute[self.leaders]

    def joint_values(self, Q: Array) -> Array:
        """Every moving joint's value at the variables ``Q`` ``(..., n)`` [rad, m]."""
        Q = np.asarray(Q, dtype=float)
        if self.follow is None or self.shift is None:
            return Q
        return Q @ self.follow.T + self.shift

    def mounted(self, T_root_base: Array) -> Chain:
        """The same chain seen from a frame in which its base link is ``T_root_base``."""
        placements = self.placements.copy()
        placements[0] = np.asarray(T_root_base, dtype=float) @ placements[0]
        return replace(self, placements=placements)


def joint_motion(kind: str, axis: Array, q: float) -> Array:
    """A joint's motion by ``q`` [rad, m] about or along its unit ``axis``."""
    if kind == "prismatic":
        return transform(translation=q * np.asarray(axis, dtype=float))
    return transform(axis_angle(axis, q))


def table_chain(table: Table) -> Chain:
    """The chain of a DH table: joints ``joint1 … jointN`` from ``base_link`` to ``tool0``.

    Each row ``A_i = P_i · M_i(q_i) · S_i`` (:func:`robokin.model.dh.split`) gives joint i the
    placement ``S_{i-1} · P_i`` (``S_0`` is the ``[base]``) and motion ``M_i`` about z; the tip
    is ``S_N`` times the ``[tool]``.
    """
    rows = table.rows()
    placements = np.empty((len(rows), 4, 4))
    before = table.base_matrix()
    for i, row in enumerate(rows):
        P, S = split(row, table.convention)
        placements[i] = before @ P
        before = S
    lower, upper = table.limits()
    return Chain(
        name=table.name,
        joint_names=tuple(f"joint{i}" for i in range(1, table.n + 1)),
        kinds=tuple(row.type for row in rows),
        axes=np.tile(_Z, (len(rows), 1)),
        directions=tuple(-1.0 if joint.flip else 1.0 for joint in table.joints),
        placements=placements,
        T_last_tip=before @ table.tool_matrix(),
        lower=lower,
        upper=upper,
    )


_cache: dict[int, tuple[weakref.ref[object], Chain]] = {}  # by id(model), while it lives


def chain_of(model: Table | UrdfArm | Chain) -> Chain:
    """The :class:`Chain` of any model, the one value every part reads.

    ``model``: a :class:`Chain` (returned as it is), a :class:`~robokin.model.dh.Table`
    (:func:`table_chain`) or a URDF chain from :func:`robokin.load` (its ``to_chain()``:
    :func:`robokin.urdf.arm.urdf_chain`, placement corrections included).  Returns the
    chain, the same value for the same model while the model (a frozen value) lives.
    Raises :class:`robokin.ExpressionError` when a table's expression cannot be evaluated.
    """
    if isinstance(model, Chain):
        return model
    hit = _cache.get(id(model))
    if hit is not None and hit[0]() is model:
        return hit[1]
    chain = table_chain(model) if isinstance(model, Table) else model.to_chain()
    if len(_cache) >= 64:
        _cache.clear()
    _cache[id(model)] = (weakref.ref(model), chain)
    return chain
