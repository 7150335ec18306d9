"""A prior towards the nominal arm: manufacturing tolerances as extra residual rows.

A maximum-a-posteriori fit adds ``Σ ((p − p_nominal) / tolerance)²`` over the arm's
parameters (never the set-up, ``world`` and ``marker``) to the weighted sum of squares.
Each term is one more residual row ``(p − p_nominal) · weight`` beside the data rows, so the
solver, the normal equations (which gain ``diag(weight²)``), the standard errors
(covariance ``(JᵀJ + Λ)⁻¹`` σ̂²) and the identifiability all see it.  The data rows are the
errors over σ, so ``weight = 1 / tolerance`` there; residuals on another scale (unit weights:
metres) take ``weight = σ · w / tolerance``.  See the README, "Priors".
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from robokin.chain_model import ParameterModel
from robokin.dh import Table
from robokin.errors import CalibrationError
from robokin.least_squares import Normal
from robokin.parameters import DHEntry, FrameAxis, Kind, Named, Placement, offset_is_angle
from robokin.spatial import Array, IntArray
from robokin.urdf_arm import UrdfArm
from robokin.vocabulary import DEFAULT_TOLERANCE_ANGLE, DEFAULT_TOLERANCE_LENGTH

PRIOR_KEYS = ("length", "angle")


@dataclass(frozen=True)
class Tolerances:
    """The prior's tolerances: ``length`` [m] and ``angle`` [rad] (1σ of the arm's
    parameters about nominal)."""

    length: float = DEFAULT_TOLERANCE_LENGTH
    angle: float = DEFAULT_TOLERANCE_ANGLE

    @classmethod
    def of(cls, prior: Mapping[str, float]) -> Tolerances:
        """From ``{"length": [m], "angle": [rad]}`` (either may be left out: its default);
        raises :class:`CalibrationError` for another key or a value that is not positive."""
        unknown = sorted(set(prior) - set(PRIOR_KEYS))
        if unknown:
            raise CalibrationError(f"prior takes length and angle, got {unknown[0]!r}",
                                   value=unknown[0], arguments=("prior",))  # fmt: skip
        for key, value in prior.items():
            if not 0.0 < value < 1e100:
                raise CalibrationError(f"prior {key} must be positive and finite, got {value!r}",
                                       value=value, arguments=("prior",))  # fmt: skip
        return cls(**{k: float(v) for k, v in prior.items()})

    def to_dict(self) -> dict[str, float]:
        return {"length": self.length, "angle": self.angle}


@dataclass(frozen=True)
class Prior:
    """The prior rows ``(v[columns] − centre) · weight`` of a fit's values ``v``."""

    columns: IntArray
    centre: Array
    weight: Array

    def rows(self, v: Array) -> Array:
        return (v[self.columns] - self.centre) * self.weight

    def factor_rows(self, v: Array) -> Array:
        """The rows ``[J | r]`` ``(n, P + 1)`` to stack under a factor of ``[J | r]``."""
        out = np.zeros((len(self.columns), len(v) + 1))
        out[np.arange(len(self.columns)), self.columns] = self.weight
        out[:, -1] = self.rows(v)
        return out

    def add_to(self, normal: Normal, v: Array) -> Normal:
        """The normal equations with the prior rows added."""
        JTJ, JTr = normal.JTJ.copy(), normal.JTr.copy()
        JTJ[self.columns, self.columns] += self.weight**2
        r = self.rows(v)
        JTr[self.columns] += self.weight * r
        return Normal(JTJ, JTr, normal.ssr + float(r @ r))

    def scaled(self, factor: float) -> Prior:
        """The same prior for residuals ``factor`` times larger."""
        return Prior(self.columns, self.centre, self.weight * factor)


def tolerance_of(kind: Kind, table: Table | UrdfArm, tolerances: Tolerances) -> float | None:
    """The prior's tolerance [m or rad] of a fitted kind, or None for the set-up."""
    if isinstance(kind, FrameAxis):
        if kind.setup:
            return None
        return tolerances.length if kind.axis in ("x", "y", "z") else tolerances.angle
    if isinstance(kind, DHEntry):
        return tolerances.length if kind.field in ("a", "d") else tolerances.angle
    if isinstance(kind, Placement):
        if kind.axis == "offset":
            return tolerances.angle if offset_is_angle(kind, table) else tolerances.length
        return tolerances.length if kind.axis in ("x", "y", "z") else tolerances.angle
    return _named_tolerance(kind, table, tolerances)


def _named_tolerance(kind: Named, table: Table | UrdfArm, tolerances: Tolerances) -> float:
    """A named parameter is a length unless it only enters angles (alpha, theta)."""
    assert isinstance(table, Table)  # a URDF chain has no named parameters
    angles = lengths = 0
    for joint in table.joints:
        for field, is_angle in (("a", False), ("alpha", True), ("d", False), ("theta", True)):
            if kind.name in getattr(joint, field).names:
                angles += is_angle
                lengths += not is_angle
    return tolerances.angle if angles and not lengths else tolerances.length


def prior_rows(model: ParameterModel, tolerances: Tolerances, scale: float = 1.0) -> Prior:
    """The prior of ``model``'s arm parameters about their nominal values (the start),
    for residuals in units of ``scale`` σ (1: the errors over σ)."""
    start = model.start()
    columns, centre, weight = [], [], []
    for c, kind in enumerate(model.kinds):
        tolerance = tolerance_of(kind, model.table, tolerances)
        if tolerance is not None:
            columns.append(c)
            centre.append(start[c])
            weight.append(scale / tolerance)
    return Prior(np.array(columns, dtype=np.intp), np.array(centre), np.array(weight))
