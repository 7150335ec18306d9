"""The statistics of a calibration at its solution: σ̂² = SSR / (m − p) of the weighted
residuals, the covariance σ̂² (JᵀJ)⁻¹ (with repeated poses, a sandwich over the pose means),
Student-t 95 % intervals and the identifiability there.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

from robokin.calibration.identifiability import (
    Identifiability,
    analyse,
    join_and,
    poorly_told_apart,
)
from robokin.calibration.quantiles import t_quantile
from robokin.calibration.residuals import FitData, Residuals
from robokin.calibration.solve import Fit
from robokin.calibration.subset import is_large
from robokin.errors import IdentifiabilityError
from robokin.model.spatial import Array, BoolArray, IntArray

log = logging.getLogger(__name__)

ILL_CONDITIONED = 1e4  # condition number of the scaled Jacobian worth a warning


@dataclass(frozen=True)
class Statistics:
    """Standard errors (1σ), correlation, the degrees of freedom of the intervals, σ̂² of the
    weighted residuals (SSR / (m − p)), Student-t 95 % quantile and the identifiability at
    the solution."""

    std_errors: Array
    correlation: Array
    dof: int
    sigma2: float
    t95: float
    identifiability: Identifiability
    method: str = "rows"  # how the standard errors were computed (see StandardErrors)
    n_poses: int = 0  # the distinct poses among the samples the statistics are over


def statistics_of(
    fitted: Fit, poses: IntArray | None = None, factored: tuple[Array, Array] | None = None
) -> Statistics:
    """Nonlinear least-squares statistics at the solution, on the inliers.  ``poses``: the
    pose of each fitted sample (:meth:`Measurements.pose_ids`) when some are repeats, else
    None (see :func:`_covariance`); ``factored``: :meth:`Residuals.factored` at the solution
    (over the inliers), if at hand."""
    res, v, inliers = fitted.residuals, fitted.solution.x, fitted.inliers
    r, R_aug = factored or res.factored(v, None if inliers.all() else inliers,
                                        large=is_large(len(inliers)))  # fmt: skip
    P = len(v)
    if not inliers.all():
        r = r[inliers]
    dof = r.size - P
    sigma2 = float(np.einsum("ij,ij->", r, r) / dof)
    R = R_aug[:P, :P]
    ident = analyse(R, res.model.names)
    if ident.rank < P:
        sentences = "; ".join(g.sentence for g in ident.unidentifiable)
        raise IdentifiabilityError(
            f"at the solution, {sentences} (fix parameters with fix=…)",
            [g.to_dict() for g in ident.unidentifiable],
            arguments=("fix",),
        )
    if ident.condition_number is not None and ident.condition_number > ILL_CONDITIONED:
        log.warning(
            "the poses barely tell %s apart (condition number %.3g): expect large error bars",
            join_and(poorly_told_apart(R, res.model.names, ILL_CONDITIONED)),
            ident.condition_number,
        )
    errors = _covariance(res, v, r, R, sigma2, poses, inliers)
    return Statistics(
        std_errors=errors.std_errors,
        correlation=errors.correlation,
        dof=errors.dof,
        sigma2=sigma2,
        t95=t_quantile(0.975, errors.dof),
        identifiability=ident,
        method=errors.method,
        n_poses=errors.n_poses,
    )


@dataclass(frozen=True)
class StandardErrors:
    """The estimates' standard errors (1σ) and correlation, the degrees of freedom of their
    intervals and how they were computed: ``method`` ``"rows"`` (σ̂² (JᵀJ)⁻¹, every sample
    an independent measurement) or ``"poses"`` (repeats of a pose share its model error:
    docs/commands.md, "Repeated poses"), over ``n_poses`` distinct poses."""

    std_errors: Array
    correlation: Array
    dof: int
    method: str
    n_poses: int


def _covariance(
    res: Residuals,
    v: Array,
    r: Array,
    R: Array,
    sigma2: float,
    poses: IntArray | None,
    inliers: BoolArray,
) -> StandardErrors:
    """The standard errors at ``v`` from the weighted residuals ``r`` ``(n, width)`` of the
    ``inliers`` (a mask of ``res``'s samples), the factor ``R`` of their JᵀJ and
    σ̂² = SSR / (m − p); ``poses``: each of ``res``'s samples' pose, or None when none repeats.

    Without repeats: σ̂² (JᵀJ)⁻¹ with m − p degrees of freedom.  With repeats, each pose's
    mean residual is one observation of its own (the model error it has is shared by its
    repeats): see :func:`_pose_covariance`, with width · P − p degrees of freedom."""
    P = len(v)
    _, s, Vt = np.linalg.svd(R)
    unscaled = (Vt.T / s**2) @ Vt  # (JᵀJ)⁻¹
    # from (JᵀJ)⁻¹, which σ̂² only scales: defined even for an exact fit (σ̂ = 0)
    root = np.sqrt(np.diag(unscaled))
    rows = StandardErrors(np.sqrt(np.diag(sigma2 * unscaled)), unscaled / np.outer(root, root),
                          r.size - P, "rows", len(r))  # fmt: skip
    if poses is None:
        return rows
    kept = np.flatnonzero(inliers)
    _, first, ids = np.unique(poses[kept], return_index=True, return_inverse=True)
    n_poses = len(first)
    dof = r.shape[1] * n_poses - P
    if n_poses == len(r):
        return rows
    if dof <= 0:
        log.warning(
            "%d poses (with repeats) leave no degrees of freedom for %d parameters: the"
            " standard errors count the repeats as new poses",
            n_poses,
            P,
        )
        return replace(rows, n_poses=n_poses)
    cov = _pose_covariance(res, v, r, ids.reshape(-1), kept[first], unscaled, dof)
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    # an exact fit (no error at all) has the shape of its covariance from (JᵀJ)⁻¹
    correlation = cov / np.outer(se, se) if np.all(se > 0.0) else rows.correlation
    return StandardErrors(se, correlation, dof, "poses", n_poses)


def _pose_covariance(
    res: Residuals, v: Array, r: Array, ids: IntArray, first: IntArray, unscaled: Array, dof: int
) -> Array:
    """The covariance of the estimates when samples repeat poses: ``ids`` ``(n,)`` the pose
    (0 … P−1) of each row of ``r``, ``first`` a sample of each pose (an index into ``res``'s
    data), ``unscaled`` (JᵀJ)⁻¹,
    ``dof`` = width · P − p.  With a prior ``unscaled`` is (JᵀJ + Λ)⁻¹ (``res.prior``).

    The error of pose g's mean residual r̄_g (per coordinate) has the variance
    τ² + σ_w² / n_g: a model error τ² shared by the pose's n_g repeats, and the scatter σ_w²
    of the repeats about their mean, averaged.  σ_w² is the pooled scatter within poses, and
    τ² = max(0, Σ‖r̄_g‖² / dof − σ_w² · mean(1 / n_g)) (moments).  The least-squares
    estimate weighs pose g by n_g, so its covariance is
    (JᵀJ)⁻¹ (τ² Σ_g n_g² J_gᵀ J_g + σ_w² JᵀJ) (JᵀJ)⁻¹, J_g the pose's Jacobian; with equal
    repeats this is exactly that of a fit to the pose means.  With a prior the sandwich
    has the prior's information in the bread and the data's alone in the meat:
    (JᵀJ + Λ)⁻¹ (τ² Σ_g n_g² J_gᵀ J_g + σ_w² JᵀJ) (JᵀJ + Λ)⁻¹ (docs/commands.md, "Priors")."""
    n_poses, width = len(first), r.shape[1]
    counts = np.bincount(ids, minlength=n_poses).astype(float)
    sums = [np.bincount(ids, weights=r[:, c], minlength=n_poses) for c in range(width)]
    means = np.stack(sums, axis=1) / counts[:, None]
    spread = r - means[ids]
    within = float(np.einsum("ij,ij->", spread, spread)) / (width * (len(r) - n_poses))
    between = float(np.einsum("ij,ij->", means, means)) / dof
    tau2 = max(between - within * float(np.mean(1.0 / counts)), 0.0)
    M = _pose_gram(res, v, first, counts)
    cov = tau2 * (unscaled @ M @ unscaled) + within * unscaled
    prior = res.prior
    if prior is not None and len(prior.columns):  # JᵀJ = (JᵀJ + Λ) − Λ in the meat
        side = unscaled[:, prior.columns] * prior.weight
        cov -= within * (side @ side.T)
    return cov


_POSE_BLOCK = 4096  # poses per block of _pose_gram


def _pose_gram(res: Residuals, v: Array, rows: IntArray, weights: Array) -> Array:
    """``Σ_g w_g² J_gᵀ J_g`` over the samples ``rows`` of ``res``'s data (one per pose;
    ``weights`` w_g), J_g the weighted residuals' Jacobian of that sample at ``v``."""
    data, P = res.data, len(v)
    M = np.zeros((P, P))
    for a in range(0, len(rows), _POSE_BLOCK):
        take = rows[a : a + _POSE_BLOCK]
        turns = None if data.rotations is None else data.rotations[take]
        part = FitData(data.q[take], data.points[take], turns)
        _, J = Residuals(res.model, part, res.w_pos, res.w_rot, general=res.general).both(v)
        Jw = (J.reshape(len(take), -1, P) * weights[a : a + _POSE_BLOCK, None, None]).reshape(-1, P)
        M += Jw.T @ Jw
    return M
