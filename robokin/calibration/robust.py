"""A robust loss on a large set of samples: iteratively reweighted least squares on the
normal equations, which never holds the Jacobian.

``scipy.optimize.least_squares`` (:func:`robokin.calibration.solve.solve`'s robust loss on
other sets) holds the (m, p) Jacobian and its factorisations: at 10⁶ samples several GiB.
From :data:`robokin.calibration.subset.LARGE` fitted samples on, the robust fit instead
minimises scipy's cost ``½ Σ f² ρ((r / f)²)`` (``huber``, ``soft_l1``; ``f`` the scale) by
the steps scipy's own model of it gives: the gradient ``Jᵀ ρ′ r`` and the curvature
``Jᵀ (ρ′ + 2 z ρ″) J``, one pass over the samples per step
(:meth:`robokin.calibration.residuals.Residuals.reweighted`); a step that would raise the
cost is halved.  Where the steps stop is where scipy's stops, ``Σ ρ′ r ∇r = 0``.  It
stops, as the large least-squares fit does, when the next step is below
:data:`robokin.calibration.solve.STAT_TOL` of every standard error, or the cost no longer
falls (docs/calibration.md, "Large files").
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from robokin.calibration.least_squares import Solution, gauss_newton, step_below_noise
from robokin.calibration.residuals import Residuals
from robokin.model.spatial import Array

_STEPS = 100  # at most this many reweighted steps
_HALVINGS = 30  # a step is halved at most this many times before the fit stops


def weigh(loss: str, scale: float) -> Callable[[Array], tuple[Array, Array, Array]]:
    """For residuals ``r``, ``z = (r / f)²``: the curvature weights ``ρ′ + 2 z ρ″`` (at
    least ε, as scipy floors them), the gradient weights ``ρ′`` and the costs ``f² ρ(z)``, as
    scipy defines ``loss`` (``huber``, ``soft_l1``) with ``f_scale`` = ``scale``."""

    def huber(r: Array) -> tuple[Array, Array, Array]:
        z = (r / scale) ** 2
        inside = z <= 1.0
        root = np.sqrt(np.where(inside, 1.0, z))
        cost = scale**2 * np.where(inside, z, 2.0 * root - 1.0)
        return np.where(inside, 1.0, _EPS), np.where(inside, 1.0, 1.0 / root), cost

    def soft_l1(r: Array) -> tuple[Array, Array, Array]:
        z = (r / scale) ** 2
        root = np.sqrt(1.0 + z)
        return np.maximum(root**-3, _EPS), 1.0 / root, scale**2 * 2.0 * (root - 1.0)

    return {"huber": huber, "soft_l1": soft_l1}[loss]


_EPS = float(np.finfo(float).eps)


def reweighted_fit(res: Residuals, v0: Array, loss: str, scale: float, stat_tol: float) -> Solution:
    """The robust fit of ``res`` from ``v0`` (module docstring), until the next step is below
    ``stat_tol`` of every standard error; its ``ssr`` is twice scipy's cost, and each
    evaluation's position MSE is in ``res.evaluations``."""
    rule = weigh(loss, scale)
    m = len(res.data.q) * res.width
    x = np.array(v0, dtype=float)
    at = res.reweighted(x, rule)
    evaluations, accepted = 1, [0]
    for _ in range(_STEPS):
        if step_below_noise(at, m, stat_tol):
            return Solution(x, at.ssr, evaluations, tuple(accepted), _BELOW_NOISE, True)
        step, _ = gauss_newton(at)
        for _ in range(_HALVINGS):
            candidate = res.reweighted(x + step, rule)
            evaluations += 1
            if candidate.ssr <= at.ssr:
                break
            step = step / 2.0
        else:
            return Solution(x, at.ssr, evaluations, tuple(accepted), _STALLED, True)
        falls = at.ssr - candidate.ssr
        x, at = x + step, candidate
        accepted.append(evaluations - 1)
        if falls <= 1e-15 * at.ssr:
            return Solution(x, at.ssr, evaluations, tuple(accepted), _STALLED, True)
    return Solution(x, at.ssr, evaluations, tuple(accepted), _OUT_OF_STEPS, False)


_BELOW_NOISE = "The next step is below `stat_tol` of every standard error."
_STALLED = "The robust cost no longer falls."
_OUT_OF_STEPS = "The maximum number of reweighted steps is reached."
