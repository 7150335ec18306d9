"""Levenberg–Marquardt on the normal equations: the calibration's solver for least squares.

A calibration has a few parameters and many residuals (three per sample), so each iteration
needs only ``JᵀJ`` (p × p), ``Jᵀr`` and ``rᵀr`` -- one pass over the samples that never holds
the (m, p) Jacobian (:meth:`robokin.kinematics.batch.PointResiduals.gram`).  The problem is
scaled by the Jacobian's column norms (the largest seen so far, as MINPACK's ``mode=1`` and scipy's
``x_scale="jac"``), which makes metres and radians comparable; the damped step solves
``(S + λ I) y = −g`` from one eigendecomposition of the scaled ``S = D⁻¹ JᵀJ D⁻¹``.  λ starts
at zero (a Gauss–Newton step: the classic calibrations are nearly linear in their parameters
and converge in two or three steps), grows when a step fails to reduce the sum of squares as
the linear model predicts and shrinks when it succeeds (Nielsen's rule).

It stops as MINPACK does (``ftol``, ``xtol``, ``gtol``, at most ``100 · p`` evaluations), with
scipy's wording of the reason; ``tests/test_least_squares.py`` holds it to
``scipy.optimize.least_squares(method="lm")`` on the same problems.  Squaring the condition
number costs little here: the identifiability selection keeps columns up to a scaled
condition number of about 1e7 (:mod:`robokin.calibration.identifiability`), so ``S``'s
eigenvalues down to about 1e-14 of the largest carry information; only those below
rounding (ε · p of the largest) are damped away, and an inexact step costs an iteration,
never the optimum (where ``Jᵀr = 0``; the test holds nearly collinear columns to the
least-squares optimum).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from robokin.model.spatial import Array

_ACCEPT = 1e-4  # a step is taken when it achieves this fraction of the predicted reduction


@dataclass(frozen=True)
class Normal:
    """The normal equations at a point: ``JᵀJ`` ``(p, p)``, ``Jᵀr`` ``(p,)``, ``rᵀr``."""

    JTJ: Array
    JTr: Array
    ssr: float

    @classmethod
    def of_gram(cls, G: Array) -> Normal:
        """From ``AᵀA`` of ``A = [J | r]`` ``(p + 1, p + 1)``."""
        return cls(G[:-1, :-1], G[:-1, -1], float(G[-1, -1]))

    @classmethod
    def of(cls, r: Array, J: Array) -> Normal:
        return cls(J.T @ J, J.T @ r, float(r @ r))


@dataclass(frozen=True)
class Solution:
    """Where the solver stopped: ``x``, its sum of squares ``ssr``, how many evaluations it
    made, which of them were the iterates it moved to (``accepted``, the start first) and
    why it stopped (``message``; ``success`` False when out of evaluations or where the
    residuals are not finite)."""

    x: Array
    ssr: float
    n_evaluations: int
    accepted: tuple[int, ...]
    message: str
    success: bool


_ROUNDING = 2.2e-16  # float64's epsilon: JᵀJ's eigenvalues below ~ε·p·max are noise


def levenberg_marquardt(
    normal: Callable[[Array], Normal],
    x0: Array,
    ftol: float = 1e-12,
    xtol: float = 1e-12,
    gtol: float = 1e-12,
    max_evaluations: int | None = None,
    start: Normal | None = None,
    stat_tol: float = 0.0,
    n_residuals: int = 0,
) -> Solution:
    """Minimise ``rᵀr`` from ``x0``; ``normal(x)`` gives the normal equations at x.

    ``ftol``: stop when both the actual and the predicted relative reduction of ``rᵀr`` are
    below it; ``xtol``: when the scaled step is below it relative to the scaled x; ``gtol``:
    when every scaled gradient component (the cosine between r and a column of J) is below
    it.  ``start``: the normal equations at ``x0`` when they are at hand (counted as the
    first evaluation).  ``stat_tol``: also stop, once a step has been taken, when the next
    Gauss–Newton step is below it in every estimate's standard error (σ̂² = rᵀr / (m − p),
    ``n_residuals`` = m): what is left to gain lies below the noise.  Returns a
    :class:`Solution`.
    """
    x = np.array(x0, dtype=float)
    limit = max_evaluations if max_evaluations is not None else 100 * len(x)
    at = normal(x) if start is None else start
    evaluations, accepted = 1, [0]
    scale = _column_norms(at, np.zeros(len(x)))
    lam, grow = 0.0, 2.0
    while True:
        if at.ssr == 0.0:
            return Solution(x, at.ssr, evaluations, tuple(accepted), "The residuals are zero.",
                            True)  # fmt: skip
        S = at.JTJ / np.outer(scale, scale)
        g = at.JTr / scale
        if not (np.isfinite(at.ssr) and np.all(np.isfinite(S)) and np.all(np.isfinite(g))):
            return Solution(x, at.ssr, evaluations, tuple(accepted), _MESSAGES[5], False)
        if np.max(np.abs(g) / np.sqrt(np.maximum(np.diag(S), 1e-300) * at.ssr)) <= gtol:
            return Solution(x, at.ssr, evaluations, tuple(accepted), _MESSAGES[4], True)
        w, V = np.linalg.eigh(S)
        w = np.maximum(w, 0.0)
        Vg = V.T @ g
        if stat_tol and len(accepted) > 1 and _below_noise(w, V, Vg, at.ssr, n_residuals, stat_tol):
            return Solution(x, at.ssr, evaluations, tuple(accepted), _MESSAGES[6], True)
        while True:
            if lam == 0.0:
                lam = _rounding_floor(w)
            y, predicted = _damped_step(w, V, Vg, lam)
            step = y / scale
            candidate = normal(x + step)
            evaluations += 1
            actual = at.ssr - candidate.ssr
            rho = actual / predicted if predicted > 0.0 else -np.inf
            f_done = predicted <= ftol * at.ssr and abs(actual) <= ftol * at.ssr
            x_done = float(np.linalg.norm(y)) <= xtol * float(np.linalg.norm(scale * x))
            # where the reductions are down to rounding, ρ is noise: the step (to the linear
            # model's minimum) is taken when it makes rᵀr no worse than rounding does
            if rho > _ACCEPT or f_done:
                x, at = x + step, candidate
                accepted.append(evaluations - 1)
                scale = _column_norms(at, scale)
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                grow = 2.0
            else:
                lam = 1e-3 * w[-1] if lam == 0.0 else lam * grow
                grow *= 2.0
            done = 1 * f_done + 2 * x_done
            if done and not np.isfinite(candidate.ssr):  # the steps shrank against a wall
                return Solution(x, at.ssr, evaluations, tuple(accepted), _MESSAGES[5], False)
            if done:
                return Solution(x, at.ssr, evaluations, tuple(accepted), _MESSAGES[done], True)
            if evaluations >= limit:
                return Solution(x, at.ssr, evaluations, tuple(accepted), _MESSAGES[0], False)
            if rho > _ACCEPT:
                break


_MESSAGES = {
    0: "The maximum number of function evaluations is exceeded.",
    1: "`ftol` termination condition is satisfied.",
    2: "`xtol` termination condition is satisfied.",
    3: "Both `ftol` and `xtol` termination conditions are satisfied.",
    4: "`gtol` termination condition is satisfied.",
    5: "The residuals or their Jacobian are not finite.",
    6: "The next step is below `stat_tol` of every standard error.",
}


def gauss_newton(at: Normal) -> tuple[Array, float]:
    """The Gauss–Newton step from the point of the normal equations ``at`` (the directions
    rounding cannot resolve left out, as :func:`levenberg_marquardt`'s first step leaves
    them) and the reduction of ``rᵀr`` the linear model predicts for it."""
    scale = _column_norms(at, np.zeros(len(at.JTr)))
    w, V = np.linalg.eigh(at.JTJ / np.outer(scale, scale))
    w = np.maximum(w, 0.0)
    y, predicted = _damped_step(w, V, V.T @ (at.JTr / scale), _rounding_floor(w))
    return y / scale, predicted


def step_below_noise(at: Normal, n_residuals: int, tol: float) -> bool:
    """Whether the Gauss–Newton step at ``at`` is below ``tol`` of every estimate's standard
    error there (σ̂² = rᵀr / (m − p), ``n_residuals`` = m), as ``levenberg_marquardt``'s
    ``stat_tol`` judges it."""
    scale = _column_norms(at, np.zeros(len(at.JTr)))
    w, V = np.linalg.eigh(at.JTJ / np.outer(scale, scale))
    w = np.maximum(w, 0.0)
    return _below_noise(w, V, V.T @ (at.JTr / scale), at.ssr, n_residuals, tol)


def _rounding_floor(w: Array) -> float:
    """The damping of an undamped step: none, unless ``JᵀJ`` (eigenvalues ``w``, ascending)
    is singular to rounding; then just enough that the directions rounding cannot resolve
    take no step, the others their Gauss–Newton one."""
    return _ROUNDING * len(w) * w[-1] if w[0] <= _ROUNDING * len(w) * w[-1] else 0.0


def _damped_step(w: Array, V: Array, Vg: Array, lam: float) -> tuple[Array, float]:
    """The scaled step ``y`` solving ``(S + λ I) y = −g`` (``S = V diag(w) Vᵀ``, ``Vg = Vᵀ
    g``) and the reduction ``rᵀr − ‖r + J δ‖²`` the linear model predicts for it."""
    c = -Vg / (w + lam)
    return V @ c, -(2.0 * float(Vg @ c) + float(w @ (c * c)))


def _below_noise(w: Array, V: Array, Vg: Array, ssr: float, m: int, tol: float) -> bool:
    """Whether the Gauss–Newton step of the scaled problem (``S = V diag(w) Vᵀ``,
    ``Vg = Vᵀ g``) is below ``tol`` of every estimate's standard error there (directions
    rounding cannot resolve left out, as the steps leave them)."""
    keep = w > _ROUNDING * len(w) * w[-1]
    if m <= len(w) or not keep.any():
        return False
    y = V[:, keep] @ (-Vg[keep] / w[keep])
    se = np.sqrt(ssr / (m - len(w)) * ((V[:, keep] ** 2) @ (1.0 / w[keep])))
    return bool(np.all(np.abs(y) <= tol * se))


def _column_norms(at: Normal, previous: Array) -> Array:
    """The Jacobian's column norms, never smaller than before (and 1 for a zero column)."""
    norms = np.sqrt(np.maximum(np.diag(at.JTJ), 0.0))
    norms = np.maximum(norms, previous)
    return np.where(norms > 0.0, norms, 1.0)
