"""Calibrating an arm's geometry, and the measuring set-up, from measured poses.

A calibration is a pipeline of stages, each a function with a typed result:

1. **options** (:class:`Options`) — what was asked, checked;
2. **model** — the parameter names (groups expanded) as a :class:`ParameterModel`
   (:mod:`robokin.parameters`) over the elementary-step chain of :mod:`robokin.serial`;
3. **start** — the instrument frame and markers from a closed-form registration
   (:mod:`robokin.registration`), and the check that the data can be in the stated units;
4. **identifiability** — at the start point: dead columns refused, group members the poses
   cannot identify dropped (each with what absorbs it), promised names that cannot be
   identified refused (:mod:`robokin.identifiability`);
5. **solve** — ``scipy.optimize.least_squares`` on the weighted residuals (positions [m] over
   σ_pos, orientation rotation vectors of ``R_measᵀ R_pred`` [rad] over σ_rot) with the exact
   Jacobian; σ_pos and σ_rot estimated from the residuals and the fit repeated;
6. **statistics** — σ̂² = SSR / (m − p) of the weighted residuals, covariance σ̂² (JᵀJ)⁻¹,
   Student-t 95 % intervals, outliers for robust losses, identifiability at the solution.

RMS and MSE figures are over 3-D position errors ‖p − x‖ (per marker and sample).
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy import optimize, special

from robokin.dh import Table
from robokin.errors import CalibrationError, IdentifiabilityError
from robokin.identifiability import Dropped, Identifiability, analyse, join_and, select
from robokin.measurements import Measurements
from robokin.parameters import (
    AXES,
    DHEntry,
    FrameAxis,
    Kind,
    ParameterModel,
    Placement,
    chain_order,
    expand,
    valid_names,
)
from robokin.registration import register
from robokin.serial import evaluate
from robokin.spatial import Array, log_jacobian_inverse, matrix_to_rpy, rotation_log
from robokin.urdf_arm import UrdfArm

log = logging.getLogger(__name__)

LOSSES = ("linear", "huber", "soft_l1")
ILL_CONDITIONED = 1e4  # condition number of the scaled Jacobian worth a warning
_QR_ROWS = 16384  # rows per block of _r_factor
_SPAN_LIMIT = 10.0  # points spanning more than this × the reach are in other units
_REGISTRATION_LIMIT = 0.1  # a registration this far off (× the reach) means bad units


def _chi2_999(dof: int) -> float:
    """The 99.9 % quantile of χ² with ``dof`` degrees of freedom."""
    return float(special.chdtri(dof, 0.001))


# --- 1. options -------------------------------------------------------------------------


@dataclass(frozen=True)
class Options:
    """What a calibration was asked to do (see :func:`calibrate`)."""

    params: tuple[str, ...] | None = None
    loss: str = "linear"
    fix: tuple[str, ...] = ()
    holdout: float | None = None
    seed: int = 0
    f_scale: float | None = None
    reduce: bool = False
    sigma_pos: float | None = None  # [m]
    sigma_rot: float | None = None  # [rad]

    def check(self) -> None:
        if self.loss not in LOSSES:
            raise CalibrationError(f"loss must be one of {', '.join(LOSSES)}, got {self.loss!r}")
        if self.f_scale is not None and not 0.0 < self.f_scale < 1e100:
            raise CalibrationError(f"--f-scale must be positive and finite, got {self.f_scale!r}")
        if self.f_scale is not None and self.loss == "linear":
            raise CalibrationError("--f-scale needs a robust loss (--loss huber or soft_l1)")
        if self.holdout and self.seed < 0:
            raise CalibrationError(f"--seed must be zero or positive, got {self.seed!r}")
        for what, value in (("pos", self.sigma_pos), ("rot", self.sigma_rot)):
            if value is not None and not 0.0 < value < 1e100:
                raise CalibrationError(f"--sigma {what} must be positive, got {value!r}")


# --- 2. model -----------------------------------------------------------------------------


@dataclass(frozen=True)
class _Data:
    """The fitted samples as the residual function sees them."""

    q: Array
    points: Array  # (N, K, 3) [m]
    rotations: Array | None  # (N, 3, 3)


def _data(m: Measurements) -> _Data:
    return _Data(m.q, m.points, m.rotations)


def _model(
    table: Table | UrdfArm, m: Measurements, options: Options
) -> tuple[ParameterModel, set[Kind]]:
    K, oriented = m.n_markers, m.rotations is not None
    if options.params is not None:
        names = list(options.params)
    elif table.params:
        names = list(table.params)  # each a promise, as if named one by one
    elif isinstance(table, UrdfArm):
        raise CalibrationError(
            f"nothing to fit: choose with --params (for example placement,world,marker; names"
            f" such as {table.joint_names[0]}.y or world.yaw)"
        )
    else:
        raise CalibrationError(
            f"nothing to fit: {table.name} has no named parameters; choose with --params"
            f" (groups dh, offsets, world, marker, parameters, or names such as"
            f" {', '.join(valid_names(table)[:3])})"
        )
    kinds, grouped = expand(names, table, K, oriented)
    fixed: list[Kind] = []
    for name in options.fix:
        try:
            members, _ = expand([name], table, K, oriented)
        except CalibrationError:
            members = []
        if not members or any(kind not in kinds for kind in members):
            raise CalibrationError(f"--fix {name}: not among the fitted parameters", value=name)
        fixed += members
    kinds = [k for k in kinds if k not in fixed]
    if not kinds:
        raise CalibrationError("nothing to fit: every parameter is fixed")
    if isinstance(table, Table) and any(isinstance(k, Placement) for k in kinds):
        raise CalibrationError(
            "placement corrections cannot be written into a DH table yet: calibrate the arm's"
            " URDF (robokin urdf ARM) with --params placement instead"
        )
    return ParameterModel(table, kinds, K, oriented), grouped


# --- 3. start -----------------------------------------------------------------------------


def _start(model: ParameterModel, data: _Data, units: str) -> float:
    """Registers the set-up into ``model.setup``; returns the arm's reach [m]."""
    fitted = {k.frame for k in model.kinds if isinstance(k, FrameAxis) and k.setup}
    plain = ParameterModel(model.table, [], model.n_markers, False)
    values, _ = plain.values(None)
    tool = _tool_frames(plain, values, data.q)
    reach = max(float(np.linalg.norm(tool[:, :3, 3], axis=1).max()), 1e-3)
    span = float(np.linalg.norm(np.ptp(data.points.reshape(-1, 3), axis=0)))
    if span > _SPAN_LIMIT * reach:
        hint = "are they in millimetres? (--units mm)" if units == "m" else "check --units"
        raise CalibrationError(
            f"the measured points span {span:.4g} m, more than {_SPAN_LIMIT:g} × the arm's"
            f" reach ({reach:.3g} m): {hint}"
        )
    fit_world = "world" in fitted
    fit_markers = any(f.startswith("marker") for f in fitted)
    if not fit_world:
        rms = float(np.sqrt(np.mean(np.sum((tool[:, None, :3, 3] - data.points) ** 2, axis=2))))
        if rms > _REGISTRATION_LIMIT * reach * 5:
            raise CalibrationError(
                f"the measured points are {rms:.4g} m (RMS, 3-D) from the nominal model's, more"
                f" than half the arm's reach ({reach:.3g} m): if they are in an instrument's"
                " frame, fit it (--params …,world); else check --units and --angles"
            )
    if not (fit_world or fit_markers):
        return reach
    result = register(
        tool,
        data.points,
        np.zeros((model.n_markers, 3)),
        fit_world=fit_world,
        fit_markers=fit_markers,
        rotations=data.rotations,
    )
    if fit_world and result.rms > _REGISTRATION_LIMIT * reach:
        raise CalibrationError(
            f"registered onto the model, the measured points are still {result.rms:.4g} m off"
            f" (RMS, 3-D), more than {_REGISTRATION_LIMIT:.0%} of the arm's reach"
            f" ({reach:.3g} m): check --units (mm?) and --angles (deg?)"
        )
    model.set_frame("world", result.world)
    for k, frame in enumerate(model.marker_frames):
        T = np.eye(4)
        T[:3, 3] = result.markers[k]
        if k == 0 and result.marker_rotation is not None:
            T[:3, :3] = result.marker_rotation
        model.set_frame(frame, T)
    return reach


def _tool_frames(model: ParameterModel, values: Array, Q: Array) -> Array:
    """``(N, 4, 4)`` tool0 in base_link at the step ``values`` (the world frame left out)."""
    v = values.copy()
    v[[model.slot_of(FrameAxis("world", a)) for a in AXES]] = 0.0
    tool = evaluate(model.chain, v, Q, tool=True).tool
    assert tool is not None
    return tool


# --- residuals ----------------------------------------------------------------------------


@dataclass
class _Residuals:
    """The weighted residual function of a model and data, with its exact Jacobian."""

    model: ParameterModel
    data: _Data
    w_pos: float
    w_rot: float
    history: list[float] = field(default_factory=list)
    _cache: dict[bytes, tuple[Array, Array]] = field(default_factory=dict)

    def raw(self, v: Array) -> tuple[Array, Array | None]:
        """Position errors ``(N, K, 3)`` [m] and rotation vectors ``(N, 3)`` [rad] (or None)."""
        values, _ = self.model.values(v)
        e = evaluate(self.model.chain, values, self.data.q)
        rot = None
        if e.rotation is not None and self.data.rotations is not None:
            rot = rotation_log(np.einsum("nki,nkj->nij", self.data.rotations, e.rotation))
        return e.points - self.data.points, rot

    def _both(self, v: Array) -> tuple[Array, Array]:
        key = v.tobytes()
        if key in self._cache:
            return self._cache[key]
        values, slots, D = self.model.jacobian_slots(v)
        e = evaluate(self.model.chain, values, self.data.q, slots)
        N = len(self.data.q)
        assert e.d_points is not None
        dp = e.d_points.reshape(N, -1, len(slots)) @ D  # (N, 3K, P)
        r = [(e.points - self.data.points).reshape(N, -1) * self.w_pos]
        J = [dp * self.w_pos]
        if e.rotation is not None and self.data.rotations is not None:
            assert e.d_rotation is not None
            Rm = self.data.rotations
            phi = rotation_log(np.einsum("nki,nkj->nij", Rm, e.rotation))
            A = log_jacobian_inverse(phi) @ Rm.transpose(0, 2, 1)
            r.append(phi * self.w_rot)
            J.append(A @ (e.d_rotation @ D) * self.w_rot)
        out = (np.concatenate(r, axis=1).ravel(), np.concatenate(J, axis=1).reshape(-1, D.shape[1]))
        self._cache.clear()
        self._cache[key] = out
        return out

    def residuals(self, v: Array) -> Array:
        return self._both(v)[0]

    def jacobian(self, v: Array) -> Array:
        r, J = self._both(v)
        N = len(self.data.q)
        positions = r.reshape(N, -1)[:, : 3 * self.data.points.shape[1]] / self.w_pos
        self.history.append(_mse(positions))  # the Jacobian is evaluated once per iterate
        return J


def _mse(errors: Array) -> float:
    """Mean over samples (and markers) of the squared 3-D position error [m²]."""
    flat = errors.reshape(-1, 3)
    return float(np.sum(flat * flat)) / flat.shape[0]


# --- 4. identifiability -------------------------------------------------------------------


def _identify(
    model: ParameterModel, data: _Data, grouped: set[Kind], reduce: bool
) -> tuple[ParameterModel, list[Dropped]]:
    """Drops what the poses cannot identify (group members; promises with ``reduce``)."""
    v0 = model.start()
    J = _Residuals(model, data, 1.0, 1.0).jacobian(v0)
    R = _r_factor(J)
    order = [model.kinds.index(k) for k in chain_order(model.kinds, model.table)]
    selection = select(R, model.names, order)
    dropped_kinds = {k for k, _ in selection.dropped}
    broken = [k for k in dropped_kinds if model.kinds[k] not in grouped]
    if broken and not reduce:
        keep = [k for k in range(len(model.kinds)) if k not in dropped_kinds or k in broken]
        report = analyse(R[:, keep], [model.names[k] for k in keep])
        sentences = [g["sentence"] for g in report.unidentifiable]
        if not sentences:
            sentences = [d.sentence() for k, d in selection.dropped if k in broken]
        raise IdentifiabilityError(
            f"{'; '.join(sentences)} (fix parameters at their nominal values with --fix, or"
            " let --reduce drop them)",
            list(report.unidentifiable),
        )
    dropped = [d for _, d in selection.dropped]
    kinds = [model.kinds[k] for k in range(len(model.kinds)) if k not in dropped_kinds]
    if not kinds:
        raise CalibrationError("nothing to fit: none of the parameters is identifiable")
    kept = ParameterModel(model.table, kinds, model.n_markers, model.orientation)
    kept.setup = model.setup.copy()
    return kept, dropped


def _warn_parallel_axes(model: ParameterModel) -> None:
    """DH is ill-conditioned where consecutive axes are parallel (a small tilt there is a
    huge d); say so when such entries are fitted."""
    rows = model.table.rows()
    fitted = {(k.joint, k.field) for k in model.kinds if isinstance(k, DHEntry)}
    pairs = [
        (i, i + 1)
        for i in range(1, len(rows))
        if abs(np.sin(rows[i - 1 if model.table.convention == "standard" else i].alpha)) < 1e-9
        and rows[i - 1].revolute
        and rows[i].revolute
        and any((j, f) in fitted for j in (i, i + 1) for f in ("a", "d", "alpha"))
    ]
    if pairs:
        which = join_and([f"{a}–{b}" for a, b in pairs])
        log.warning(
            "joints %s have parallel axes: DH entries are ill-conditioned there (a small tilt"
            " between parallel axes becomes a huge d), so the fit may stop short; placement"
            " corrections stay well-conditioned (calibrate the arm's URDF with --params"
            " placement, see the README)",
            which,
        )


# --- 5. solve -----------------------------------------------------------------------------


def _solve(
    res: _Residuals, v0: Array, loss: str, f_scale: float | None
) -> tuple[Any, Array, float | None]:
    """The solution, the inlier mask of the fitted samples and the robust loss's scale."""

    def run(v_start: Array, loss_name: str, scale: float) -> Any:
        return optimize.least_squares(
            res.residuals,
            v_start,
            jac=res.jacobian,
            method="lm" if loss_name == "linear" else "trf",
            loss=loss_name,
            f_scale=scale,
            x_scale="jac",
            ftol=1e-12,
            xtol=1e-12,
            gtol=1e-12,
        )

    solution = run(v0, "linear", 1.0)
    N = len(res.data.q)
    inliers = np.ones(N, dtype=bool)
    if loss == "linear":
        return solution, inliers, None
    scale = f_scale if f_scale is not None else _scale_of(res.residuals(solution.x))
    solution = run(solution.x, loss, scale)
    if f_scale is None:  # once more with the scale of the robust fit's own residuals
        scale = _scale_of(res.residuals(solution.x))
        solution = run(solution.x, loss, scale)
    r = res.residuals(solution.x).reshape(N, -1)
    sigma = _robust_sigma(r)
    inliers = np.sum(r**2, axis=1) <= _chi2_999(r.shape[1]) * sigma**2
    return solution, inliers, scale


def _scale_of(r: Array) -> float:
    return max(1.5 * _robust_sigma(r), 1e-12)


def _robust_sigma(residuals: Array) -> float:
    """σ per coordinate from the median absolute deviation of the residuals."""
    r = residuals.ravel()
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


@dataclass(frozen=True)
class _Fit:
    """The solve stage's outcome: residual function, solution, inliers, σ of the weights."""

    residuals: _Residuals
    solution: Any
    inliers: Array
    f_scale: float | None
    sigma_pos: float  # [m]
    sigma_rot: float | None  # [rad]


def _fit(model: ParameterModel, data: _Data, options: Options) -> _Fit:
    """Fit, estimate σ_pos and σ_rot from the residuals, refit."""
    oriented = data.rotations is not None
    sigma_pos = options.sigma_pos or (1.0 if not oriented else 1e-3)
    sigma_rot = options.sigma_rot or 1e-3
    rounds = 1 if not oriented or (options.sigma_pos and options.sigma_rot) else 3
    v = model.start()
    history: list[float] = []
    for _ in range(rounds):
        res = _Residuals(model, data, 1.0 / sigma_pos, 1.0 / sigma_rot, history)
        solution, inliers, scale = _solve(res, v, options.loss, options.f_scale)
        v = solution.x
        if rounds > 1:
            pos, rot = res.raw(v)
            assert rot is not None
            frac = 1.0 - len(v) / (pos[inliers].size + rot[inliers].size)
            rms_pos = float(np.sqrt(np.mean(pos[inliers] ** 2) / frac))
            rms_rot = float(np.sqrt(np.mean(rot[inliers] ** 2) / frac))
            sigma_pos = options.sigma_pos or max(rms_pos, 1e-12)
            sigma_rot = options.sigma_rot or max(rms_rot, 1e-15)
    return _Fit(res, solution, inliers, scale, sigma_pos, sigma_rot if oriented else None)


# --- 6. statistics and the result ---------------------------------------------------------


@dataclass(frozen=True)
class ParameterEstimate:
    """One fitted value [m or rad] with its standard error (1σ) and 95 % confidence interval."""

    name: str
    nominal: float
    estimate: float
    std_error: float
    ci95: tuple[float, float]


@dataclass(frozen=True)
class CalibrationResult:
    """Everything a calibration found; ``to_dict()`` is what ``calibration.json`` holds.

    Lengths in metres, angles in radians; ``mse_*`` is the mean squared 3-D position error
    [m²], ``rmse_*`` the root of such a mean [m].
    """

    arm: str
    loss: str
    n_samples: int
    n_fit: int
    n_holdout: int
    params: list[ParameterEstimate]
    mse_before: float
    mse_after: float
    rmse_holdout: float | None
    rmse_validate: tuple[float, float] | None
    rms_rot: tuple[float, float] | None  # [rad] before, after
    history: list[float]
    identifiability: Identifiability
    dropped: list[Dropped]
    outliers: list[int]
    sigma_pos: float
    sigma_rot: float | None
    dof: int
    correlation: Array
    per_axis_rms: Array
    max_error: float
    f_scale: float | None
    message: str
    frames: dict[str, Array]
    units: dict[str, str]
    table: Table | UrdfArm = field(repr=False)
    nominal_table: Table | UrdfArm = field(repr=False)
    residuals_before: Array = field(repr=False)
    residuals_after: Array = field(repr=False)

    @property
    def sigma(self) -> float:
        """σ̂ of the position residuals per axis [m]."""
        return self.sigma_pos

    def to_dict(self) -> dict[str, Any]:
        """The content of ``calibration.json`` (the README describes every key)."""
        names = [p.name for p in self.params]
        data: dict[str, Any] = {
            "arm": self.arm,
            "loss": self.loss,
            "units": dict(self.units),
            "n_samples": self.n_samples,
            "n_fit": self.n_fit,
            "n_holdout": self.n_holdout,
            "params": {
                p.name: {
                    "nominal": p.nominal,
                    "estimate": p.estimate,
                    "std_error": p.std_error,
                    "ci95": list(p.ci95),
                }
                for p in self.params
            },
            "dropped": [d.to_dict() for d in self.dropped],
            "frames": {
                name: {
                    "xyz": T[:3, 3].tolist(),
                    "rpy": list(matrix_to_rpy(T[:3, :3])),
                    "matrix": T.tolist(),
                }
                for name, T in self.frames.items()
            },
            "mse_before": self.mse_before,
            "mse_after": self.mse_after,
        }
        if self.n_holdout:
            data["rmse_holdout"] = self.rmse_holdout
        if self.rmse_validate is not None:
            data["rmse_validate"] = dict(zip(("before", "after"), self.rmse_validate, strict=True))
        if self.rms_rot is not None:
            data["rms_rot"] = dict(zip(("before", "after"), self.rms_rot, strict=True))
        data.update(
            {
                "history": self.history,
                "identifiability": self.identifiability.to_dict(),
                "outliers": self.outliers,
                "sigma": {"pos": self.sigma_pos, "rot": self.sigma_rot},
                "dof": self.dof,
                "correlation": {"params": names, "matrix": self.correlation.tolist()},
                "per_axis_rms": dict(zip("xyz", self.per_axis_rms.tolist(), strict=True)),
                "max_error": self.max_error,
                "f_scale": self.f_scale,
                "message": self.message,
            }
        )
        return data


def _r_factor(A: Array) -> Array:
    """The p × p triangular factor R of a tall ``A = QR`` (up to the signs of its rows).

    By blocks of rows, then once more on their stacked factors: each block's work stays in
    cache, which makes it about three times faster than one QR of a (3N, p) array.
    """
    if A.shape[0] <= 2 * _QR_ROWS:
        return np.linalg.qr(A, mode="r") if A.shape[0] >= A.shape[1] else A
    blocks = [np.linalg.qr(A[k : k + _QR_ROWS], mode="r") for k in range(0, len(A), _QR_ROWS)]
    return np.linalg.qr(np.vstack(blocks), mode="r")


def _statistics(
    res: _Residuals, v: Array, inliers: Array
) -> tuple[list[float], Array, Array, int, float, Identifiability]:
    """Standard errors, covariance-derived correlation, t quantile, dof, σ̂² and the
    identifiability at the solution."""
    r, J = res._both(v)
    N, P = len(res.data.q), len(v)
    width = len(r) // N
    if not inliers.all():
        r = r.reshape(N, width)[inliers].ravel()
        J = J.reshape(N, width, P)[inliers].reshape(-1, P)
    dof = len(r) - P
    sigma2 = float(np.sum(r**2) / dof)
    R = _r_factor(J)
    _, s, Vt = np.linalg.svd(R)
    unscaled = (Vt.T / s**2) @ Vt  # (JᵀJ)⁻¹
    se = np.sqrt(np.diag(sigma2 * unscaled))
    root = np.sqrt(np.diag(unscaled))
    correlation = unscaled / np.outer(root, root)
    return list(se), correlation, R, dof, sigma2, analyse(R, res.model.names)


def calibrate(
    table: Table | UrdfArm,
    measurements: Measurements,
    params: Sequence[str] | None = None,
    loss: str = "linear",
    *,
    fix: Sequence[str] = (),
    holdout: float | None = None,
    seed: int = 0,
    f_scale: float | None = None,
    reduce: bool = False,
    sigma: Mapping[str, float] | None = None,
    validate: Measurements | None = None,
    units: str = "m",
    angles: str = "rad",
) -> CalibrationResult:
    """Fit ``params`` (names and groups; default: every named parameter) to the measurements.

    Parameter names, groups and the set-up frames are described in the README ("Calibrating a
    real arm"); ``loss`` is one of :data:`LOSSES`.  ``holdout`` is the fraction of samples
    kept out of the fit (a seeded random split) to report ``rmse_holdout``; ``validate`` a
    second set never fitted, reported as ``rmse_validate``.  ``reduce`` drops single names
    that cannot be identified instead of refusing them.  ``sigma`` ``{"pos": [m], "rot":
    [rad]}`` fixes the residual weights (default: estimated).  ``units`` / ``angles`` only
    label the report (the measurements are already in metres and radians).

    Raises :class:`IdentifiabilityError` when the poses cannot tell promised parameters
    apart, :class:`CalibrationError` for other impossible requests.
    """
    options = Options(
        tuple(params) if params is not None else None, loss, tuple(fix), holdout, seed,
        f_scale, reduce, (sigma or {}).get("pos"), (sigma or {}).get("rot"),
    )  # fmt: skip
    options.check()
    if measurements.q.shape[1] != table.n:
        raise CalibrationError(
            f"the measurements have {measurements.q.shape[1]} joint values, {table.name} has"
            f" {table.n} joints"
        )
    with _one_blas_thread():
        return _calibrate(
            table, measurements, options, validate, {"positions": units, "angles": angles}
        )


def _calibrate(
    table: Table | UrdfArm,
    measurements: Measurements,
    options: Options,
    validate: Measurements | None,
    units: dict[str, str],
) -> CalibrationResult:
    model, grouped = _model(table, measurements, options)
    fit, hold = _split(measurements.n_samples, options.holdout, options.seed)
    data = _data(measurements.take(fit))
    P_asked = len(model.kinds)
    width = 3 * measurements.n_markers + (3 if measurements.rotations is not None else 0)
    if width * len(fit) <= P_asked:
        raise CalibrationError(
            f"{len(fit)} samples are too few to fit {P_asked} parameters",
            file=measurements.source,
        )
    _start(model, data, units["positions"])
    model, dropped = _identify(model, data, grouped, options.reduce)
    if any(isinstance(k, DHEntry) for k in model.kinds):
        _warn_parallel_axes(model)
    v0 = model.start()
    start = _Residuals(model, data, 1.0, 1.0)
    before_pos, before_rot = start.raw(v0)

    fitted = _fit(model, data, options)
    res, solution, inliers = fitted.residuals, fitted.solution, fitted.inliers
    sigma_pos, sigma_rot = fitted.sigma_pos, fitted.sigma_rot
    v = solution.x
    after_pos, after_rot = res.raw(v)
    mse_after = _mse(after_pos)
    history = res.history
    if not history or history[-1] != mse_after:
        history.append(mse_after)

    se, correlation, _, dof, sigma2, ident = _statistics(res, v, inliers)
    if ident.rank < len(v):
        sentences = "; ".join(g["sentence"] for g in ident.unidentifiable)
        raise IdentifiabilityError(
            f"at the solution, {sentences} (fix parameters with --fix)", list(ident.unidentifiable)
        )
    if ident.condition_number is not None and ident.condition_number > ILL_CONDITIONED:
        log.warning(
            "the poses barely tell %s apart (condition number %.3g): expect large error bars",
            ", ".join(model.names),
            ident.condition_number,
        )
    t = float(special.stdtrit(dof, 0.975))
    estimates = [
        ParameterEstimate(n, float(v0[k]), float(v[k]), float(se[k]),
                          (float(v[k] - t * se[k]), float(v[k] + t * se[k])))
        for k, n in enumerate(model.names)
    ]  # fmt: skip
    # σ̂ of the weighted residuals scales the weights' σ (exactly σ̂ [m] for positions only)
    scale = float(np.sqrt(sigma2))
    sigma_pos_hat = sigma_pos * scale if sigma_rot is None else sigma_pos
    calibrated = model.table_at(v)
    if isinstance(calibrated, Table):
        calibrated = replace(calibrated, name=f"{table.name}_calibrated", source=None)
    frames = _frames(model, v)
    rmse_holdout = None
    if len(hold):
        held, _ = _Residuals(model, _data(measurements.take(hold)), 1.0, 1.0).raw(v)
        rmse_holdout = float(np.sqrt(_mse(held)))
    rmse_validate = None
    if validate is not None:
        check = _Residuals(model, _data(validate), 1.0, 1.0)
        rmse_validate = (float(np.sqrt(_mse(check.raw(v0)[0]))),
                         float(np.sqrt(_mse(check.raw(v)[0]))))  # fmt: skip
    rms_rot = None
    if before_rot is not None and after_rot is not None:
        rms_rot = (float(np.sqrt(np.mean(np.sum(before_rot**2, axis=1)))),
                   float(np.sqrt(np.mean(np.sum(after_rot**2, axis=1)))))  # fmt: skip
    flat_after = after_pos.reshape(-1, 3)
    outliers = sorted(int(i) for i in measurements.index[fit][~inliers])
    return CalibrationResult(
        arm=table.name,
        loss=options.loss,
        n_samples=measurements.n_samples,
        n_fit=len(fit),
        n_holdout=len(hold),
        params=estimates,
        mse_before=_mse(before_pos),
        mse_after=mse_after,
        rmse_holdout=rmse_holdout,
        rmse_validate=rmse_validate,
        rms_rot=rms_rot,
        history=history,
        identifiability=ident,
        dropped=dropped,
        outliers=outliers,
        sigma_pos=sigma_pos_hat,
        sigma_rot=sigma_rot,
        dof=dof,
        correlation=correlation,
        per_axis_rms=np.sqrt(np.mean(flat_after**2, axis=0)),
        max_error=float(np.sqrt(np.max(np.einsum("ij,ij->i", flat_after, flat_after)))),
        f_scale=fitted.f_scale,
        message=str(solution.message),
        frames=frames,
        units=units,
        table=calibrated,
        nominal_table=table,
        residuals_before=before_pos.reshape(-1, 3),
        residuals_after=flat_after,
    )


def _frames(model: ParameterModel, v: Array) -> dict[str, Array]:
    """The set-up frames at ``v``: ``world`` and each marker."""
    frames = {"world": model.frame_at(v, "world")}
    for frame in model.marker_frames:
        frames[frame] = model.frame_at(v, frame)
    return frames


def _split(n: int, holdout: float | None, seed: int) -> tuple[Array, Array]:
    """Indices of the fitted and held-out samples (a seeded random split)."""
    if holdout is None or holdout == 0:
        return np.arange(n), np.arange(0)
    if not 0 < holdout < 1:
        raise CalibrationError(f"--holdout must be a fraction between 0 and 1, got {holdout!r}")
    order = np.random.default_rng(seed).permutation(n)
    n_hold = round(holdout * n)
    if n_hold == 0 or n_hold == n:
        raise CalibrationError(f"--holdout {holdout} leaves no samples on one side of {n}")
    return np.sort(order[n_hold:]), np.sort(order[:n_hold])


_blas: Any = None  # threadpoolctl's controller, made on first use


@contextlib.contextmanager
def _one_blas_thread() -> Iterator[None]:
    """BLAS and LAPACK on one thread while a calibration runs.

    Every BLAS call of a fit is on a (3N, p) array of a few columns: memory-bound, so more
    threads do not make it faster, and on a busy machine (CI, a shared workstation) a call
    that waits for a descheduled helper thread makes MINPACK's Levenberg–Marquardt about
    twice as slow (docs/benchmarks.md).  Without threadpoolctl nothing is limited.
    """
    global _blas
    if _blas is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:
            _blas = False
        else:
            _blas = ThreadpoolController()
    if not _blas:
        yield
        return
    with _blas.limit(limits=1, user_api="blas"):
        yield
