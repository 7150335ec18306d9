"""A prior towards the nominal arm: manufacturing tolerances as extra residual rows.

A maximum-a-posteriori fit adds ``Σ ((p − p_nominal) / tolerance)²`` over the arm's
parameters (never the set-up, ``world`` and ``marker``) to the weighted sum of squares.
Each term is one more residual row ``(p − p_nominal) · weight`` beside the data rows, so the
solver, the normal equations (which gain ``diag(weight²)``), the standard errors
(covariance ``(JᵀJ + Λ)⁻¹`` σ̂²; with repeated poses the bread of the poses' sandwich,
whose meat is the data's) and the identifiability at the solution all see it; what the
measurements resolve is judged on the data rows alone.  The data rows are the
errors over σ, so ``weight = 1 / tolerance`` there; residuals on another scale (unit weights:
metres) take ``weight = σ · w / tolerance``.  See docs/commands.md, "Priors".
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.least_squares import Normal
from robokin.calibration.parameters import FrameAxis, Kind
from robokin.errors import CalibrationError
from robokin.model.dh import Table
from robokin.model.dimensions import kind_quantity
from robokin.model.spatial import Array, IntArray
from robokin.model.vocabulary import DEFAULT_TOLERANCE_ANGLE, DEFAULT_TOLERANCE_LENGTH
from robokin.urdf.arm import UrdfArm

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


def tolerance_of(kind: Kind, table: Table | UrdfArm, tolerances: Tolerances) -> float | None:
    """The prior's tolerance [m or rad] of a fitted kind, or None for the set-up; a named
    parameter is a length unless it only enters angles (:func:`robokin.model.dimensions.
    kind_quantity`)."""
    if isinstance(kind, FrameAxis) and kind.setup:
        return None
    return tolerances.angle if kind_quantity(kind, table) == "angle" else tolerances.length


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
