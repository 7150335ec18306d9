"""Calibrating an arm's geometry from measured tool positions.

The model is the table's tool position ``p(q; v)`` as a function of the fitted values ``v``:
named parameters (``l2``), single DH entries (``joint2.a``, ``joint3.theta``) and base / tool
translations (``base.x``, ``tool.z``).  ``scipy.optimize.least_squares`` minimises
``Σ‖p(q_k; v) − x_k‖²`` (or a robust loss of the residuals) with the exact Jacobian of the
batched kinematics, chained through each expression's exact gradient.

Before fitting, the identification Jacobian at the nominal model says what the poses can
tell apart (:mod:`robokin.identifiability`); a rank-deficient problem is refused.  After
fitting, the statistics are those of nonlinear least squares: σ̂² = SSR / (3N − p), the
covariance σ̂² (JᵀJ)⁻¹ and Student-t 95 % intervals.  With a robust loss they are computed on
the samples not flagged as outliers.
"""

from __future__ import annotations

import contextlib
import logging
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy import optimize, stats

from robokin.batch import fk_batch, joint_trig, positions_and_jacobian
from robokin.dh import DH_FIELDS, Table
from robokin.errors import CalibrationError, IdentifiabilityError
from robokin.identifiability import analyse, join_and
from robokin.measurements import Measurements
from robokin.spatial import Array

log = logging.getLogger(__name__)

LOSSES = ("linear", "huber", "soft_l1")
ILL_CONDITIONED = 1e4  # condition number of the scaled Jacobian worth a warning
_QR_ROWS = 16384  # rows per block of _r_factor
OUTLIER_CHI2 = float(stats.chi2.ppf(0.999, 3))  # squared-norm threshold in units of σ²
_ENTRY = re.compile(r"joint(\d+)\.(a|alpha|d|theta)\Z")
_OFFSET = re.compile(r"(base|tool)\.([xyz])\Z")


@dataclass(frozen=True)
class ParameterEstimate:
    """One fitted value [m or rad] with its standard error and 95 % confidence interval."""

    name: str
    nominal: float
    estimate: float
    std_error: float
    ci95: tuple[float, float]


class _Model:
    """Fitted values ``v`` → the table at ``v``, tool positions and their Jacobian."""

    def __init__(self, table: Table, names: Sequence[str]) -> None:
        self.table = table
        self.names = list(names)
        self.kinds: list[tuple[Any, ...]] = []
        valid = self.valid_names(table)
        for name in self.names:
            if name in table.params:
                self.kinds.append(("param", name))
            elif m := _ENTRY.match(name):
                joint = int(m.group(1))
                if not 1 <= joint <= table.n:
                    raise CalibrationError(f"{name}: {table.name} has joints 1 to {table.n}")
                self.kinds.append(("entry", joint - 1, DH_FIELDS.index(m.group(2))))
            elif m := _OFFSET.match(name):
                self.kinds.append((m.group(1), "xyz".index(m.group(2))))
            else:
                raise CalibrationError(
                    f"unknown parameter {name!r} (choose from: {', '.join(valid)})", value=name
                )
        if len(set(self.names)) != len(self.names):
            raise CalibrationError(f"a parameter is listed twice: {', '.join(self.names)}")
        fitted = {k[1] for k in self.kinds if k[0] == "param"}
        for param in fitted:
            # a fitted DH entry or offset replaces its expression, so a parameter that
            # appears only in fitted ones would silently drop out of the model
            places = [
                (f"joint{i + 1}.{f}", ("entry", i, k))
                for i, joint in enumerate(table.joints)
                for k, f in enumerate(DH_FIELDS)
                if param in getattr(joint, f).names
            ]
            for which in ("base", "tool"):
                offset = getattr(table, which)
                if offset is not None:
                    places += [(f"{which}.{a}", (which, k)) for k, a in enumerate("xyz")
                               if param in offset.xyz[k].names]  # fmt: skip
            if places and all(kind in self.kinds for _, kind in places):
                where = join_and([name for name, _ in places])
                which = "which is fitted on its own" if len(places) == 1 else "fitted on their own"
                raise CalibrationError(
                    f"{param} appears only in {where}, {which}: fit {param} or {where}, not both",
                    value=param,
                )
        for which in ("base", "tool"):
            offset = getattr(table, which)
            if offset is not None and any(e.names & fitted for e in offset.rpy):
                raise CalibrationError(f"[{which}] rpy depends on a fitted parameter; only xyz may")

    @staticmethod
    def valid_names(table: Table) -> list[str]:
        entries = [f"joint{i}.{f}" for i in range(1, table.n + 1) for f in DH_FIELDS]
        offsets = [f"{w}.{a}" for w in ("base", "tool") for a in "xyz"]
        return [*table.params, *entries, *offsets]

    def nominal(self) -> Array:
        values = []
        rows = self.table.rows()
        for kind in self.kinds:
            if kind[0] == "param":
                values.append(self.table.params[kind[1]])
            elif kind[0] == "entry":
                values.append(getattr(rows[kind[1]], DH_FIELDS[kind[2]]))
            else:
                offset = getattr(self.table, kind[0])
                values.append(
                    0.0 if offset is None else offset.xyz[kind[1]].evaluate(self.table.params)
                )
        return np.array(values)

    def table_at(self, v: Array) -> Table:
        t = self.table.with_parameters(
            {k[1]: float(x) for k, x in zip(self.kinds, v, strict=True) if k[0] == "param"}
        )
        for kind, x in zip(self.kinds, v, strict=True):
            if kind[0] == "entry":
                t = t.with_joint_field(kind[1], DH_FIELDS[kind[2]], float(x))
            elif kind[0] in ("base", "tool"):
                t = t.with_offset_xyz(kind[0], kind[1], float(x))
        return t

    def evaluate(self, v: Array, Q: Array, trig: Array | None = None) -> tuple[Array, Array]:
        """Tool positions ``(N, 3)`` and their Jacobian ``(N, 3, p)`` at ``v``.

        ``trig``: :func:`robokin.batch.joint_trig` of ``Q``, when it is evaluated repeatedly.
        """
        t = self.table_at(v)
        params = t.params
        index = {k[1]: c for c, k in enumerate(self.kinds) if k[0] == "param"}
        P = len(self.kinds)
        D = np.zeros((t.n, 4, P))
        for i, joint in enumerate(t.joints):
            for f, name in enumerate(DH_FIELDS):
                _, grad = getattr(joint, name).evaluate_with_gradient(params)
                for param, g in grad.items():
                    if param in index:
                        D[i, f, index[param]] += g
        for c, kind in enumerate(self.kinds):
            if kind[0] == "entry":
                D[kind[1], kind[2], c] = 1.0
        p, J, J_tool = positions_and_jacobian(t, Q, contract=D, trig=trig)
        for which in ("base", "tool"):
            offset = getattr(t, which)
            if offset is None:
                continue
            for axis, e in enumerate(offset.xyz):
                column = np.eye(3)[axis] if which == "base" else J_tool[:, :, axis]
                for param, g in e.evaluate_with_gradient(params)[1].items():
                    if param in index:
                        J[:, :, index[param]] += g * column
        for c, kind in enumerate(self.kinds):
            if kind[0] == "base":
                J[:, :, c] = np.eye(3)[kind[1]]
            elif kind[0] == "tool":
                J[:, :, c] = J_tool[:, :, kind[1]]
        return p, J


@dataclass
class CalibrationResult:
    """Everything a calibration found; ``to_dict()`` is what ``calibration.json`` holds."""

    arm: str
    loss: str
    n_samples: int
    n_fit: int
    n_holdout: int
    params: list[ParameterEstimate]
    mse_before: float
    mse_after: float
    rmse_holdout: float | None
    history: list[float]
    identifiability: dict[str, Any]
    outliers: list[int]
    sigma: float
    dof: int
    correlation: Array
    per_axis_rms: Array
    max_error: float
    f_scale: float | None
    message: str
    table: Table = field(repr=False)
    nominal_table: Table = field(repr=False)
    residuals_before: Array = field(repr=False)
    residuals_after: Array = field(repr=False)

    def to_dict(self) -> dict[str, Any]:
        names = [p.name for p in self.params]
        data: dict[str, Any] = {
            "arm": self.arm,
            "loss": self.loss,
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
            "mse_before": self.mse_before,
            "mse_after": self.mse_after,
        }
        if self.n_holdout:
            data["rmse_holdout"] = self.rmse_holdout
        data.update(
            {
                "history": self.history,
                "identifiability": self.identifiability,
                "outliers": self.outliers,
                "sigma": self.sigma,
                "dof": self.dof,
                "correlation": {"params": names, "matrix": self.correlation.tolist()},
                "per_axis_rms": dict(zip("xyz", self.per_axis_rms.tolist(), strict=True)),
                "max_error": self.max_error,
                "f_scale": self.f_scale,
                "message": self.message,
            }
        )
        return data


def _mse(residuals: Array) -> float:
    """Mean over samples of the squared position error [m²]."""
    # one contiguous sum (a reduction over rows of 3 is slow in numpy; a BLAS dot product
    # would start threads, which stall on a busy machine)
    return float(np.sum(residuals * residuals)) / residuals.shape[0]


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


def _r_factor(A: Array) -> Array:
    """The p × p triangular factor R of a tall ``A = QR`` (up to the signs of its rows).

    By blocks of rows, then once more on their stacked factors: each block's work stays in
    cache, which makes it about three times faster than one QR of a (3N, p) array.
    """
    if A.shape[0] <= 2 * _QR_ROWS:
        return np.linalg.qr(A, mode="r")
    blocks = [np.linalg.qr(A[k : k + _QR_ROWS], mode="r") for k in range(0, len(A), _QR_ROWS)]
    return np.linalg.qr(np.vstack(blocks), mode="r")


def _robust_sigma(residuals: Array) -> float:
    """σ per axis [m] from the median absolute deviation of the residual coordinates."""
    r = residuals.ravel()
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


def calibrate(
    table: Table,
    measurements: Measurements,
    params: Sequence[str] | None = None,
    loss: str = "linear",
    *,
    fix: Sequence[str] = (),
    holdout: float | None = None,
    seed: int = 0,
    f_scale: float | None = None,
) -> CalibrationResult:
    """Fit ``params`` (default: every named parameter but ``fix``) to the measurements.

    ``holdout`` is the fraction of samples kept out of the fit (a seeded random split) to
    report ``rmse_holdout``.  Raises :class:`IdentifiabilityError` when the poses cannot tell
    the parameters apart, :class:`CalibrationError` for other impossible requests.
    """
    with _one_blas_thread():
        return _calibrate(
            table, measurements, params, loss, fix=fix, holdout=holdout, seed=seed, f_scale=f_scale
        )


def _calibrate(
    table: Table,
    measurements: Measurements,
    params: Sequence[str] | None,
    loss: str,
    *,
    fix: Sequence[str],
    holdout: float | None,
    seed: int,
    f_scale: float | None,
) -> CalibrationResult:
    if loss not in LOSSES:
        raise CalibrationError(f"loss must be one of {', '.join(LOSSES)}, got {loss!r}")
    if f_scale is not None and not 0.0 < f_scale < np.inf:
        raise CalibrationError(f"--f-scale must be positive and finite, got {f_scale!r}")
    if f_scale is not None and loss == "linear":
        raise CalibrationError("--f-scale needs a robust loss (--loss huber or soft_l1)")
    if holdout and seed < 0:
        raise CalibrationError(f"--seed must be zero or positive, got {seed!r}")
    if measurements.q.shape[1] != table.n:
        raise CalibrationError(
            f"the measurements have {measurements.q.shape[1]} joint values, {table.name} has"
            f" {table.n} joints"
        )
    names = list(params) if params is not None else list(table.params)
    unknown_fix = [f for f in fix if f not in names]
    if unknown_fix:
        raise CalibrationError(f"--fix {unknown_fix[0]}: not among the fitted parameters")
    names = [n for n in names if n not in fix]
    if not names:
        raise CalibrationError(
            f"nothing to fit: {table.name} has no named parameters left; choose with --params"
            f" ({', '.join(_Model.valid_names(table)[:6])}, …)"
        )
    model = _Model(table, names)

    fit, hold = _split(measurements.n_samples, holdout, seed)
    Q, X = measurements.q[fit], measurements.x[fit]
    P = len(names)
    if 3 * len(fit) <= P:
        raise CalibrationError(f"{len(fit)} samples are too few to fit {P} parameters")

    v0 = model.nominal()
    trig = joint_trig(table, Q)  # the joints' cos and sin, computed once for every evaluation
    p0, J0 = model.evaluate(v0, Q, trig)
    # The analysis sees J0's P × P triangular factor: the same column norms, singular values
    # and right singular vectors as the 3N × P Jacobian, for one pass over its rows.
    identifiability = analyse(_r_factor(J0.reshape(-1, P)), names)
    if identifiability["rank"] < P:
        sentences = "; ".join(g["sentence"] for g in identifiability["unidentifiable"])
        raise IdentifiabilityError(
            f"{sentences} (fix parameters at their nominal values with --fix)",
            identifiability["unidentifiable"],
        )

    condition = identifiability["condition_number"]
    if condition is not None and condition > ILL_CONDITIONED:
        log.warning(
            "the poses barely tell %s apart (condition number %.3g): expect large error bars",
            ", ".join(names),
            condition,
        )

    history: list[float] = []
    cache: dict[bytes, tuple[Array, Array]] = {v0.tobytes(): (p0, J0)}

    def at(v: Array) -> tuple[Array, Array]:
        key = v.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = model.evaluate(v, Q, trig)
        return cache[key]

    def residuals(v: Array) -> Array:
        return (at(v)[0] - X).ravel()

    def jacobian(v: Array) -> Array:
        p, J = at(v)
        history.append(_mse(p - X))  # the Jacobian is evaluated once per iterate
        return J.reshape(-1, P)

    def solve(v_start: Array, loss_name: str, scale: float) -> Any:
        return optimize.least_squares(
            residuals,
            v_start,
            jac=jacobian,
            method="lm" if loss_name == "linear" else "trf",
            loss=loss_name,
            f_scale=scale,
            x_scale="jac",
            ftol=1e-12,
            xtol=1e-12,
            gtol=1e-12,
        )

    solution = solve(v0, "linear", 1.0)
    scale = None
    inliers = np.ones(len(fit), dtype=bool)
    if loss != "linear":
        scale = f_scale if f_scale is not None else 1.5 * _robust_sigma(at(solution.x)[0] - X)
        scale = max(scale, 1e-12)
        solution = solve(solution.x, loss, scale)
        if f_scale is None:  # once more with the scale of the robust fit's own residuals
            scale = max(1.5 * _robust_sigma(at(solution.x)[0] - X), 1e-12)
            solution = solve(solution.x, loss, scale)
        r = at(solution.x)[0] - X
        sigma_robust = _robust_sigma(r)
        inliers = np.sum(r**2, axis=1) <= OUTLIER_CHI2 * sigma_robust**2
    v = solution.x
    p, J = at(v)
    after = p - X
    mse_after = _mse(after)
    if not history or history[-1] != mse_after:
        history.append(mse_after)

    # Without outliers, no copy of the (3N, P) Jacobian; and its SVD is that of its P × P
    # triangular factor (same singular values and right vectors, without forming the 3N × P
    # left vectors, which cost most of a full SVD).
    all_in = bool(inliers.all())
    r = after if all_in else after[inliers]
    J_in = (J if all_in else J[inliers]).reshape(-1, P)
    dof = 3 * int(inliers.sum()) - P
    sigma2 = float(np.sum(r**2) / dof)
    _, s, Vt = np.linalg.svd(_r_factor(J_in))
    unscaled = (Vt.T / s**2) @ Vt  # (JᵀJ)⁻¹
    cov = sigma2 * unscaled
    se = np.sqrt(np.diag(cov))
    t = float(stats.t.ppf(0.975, dof))
    # from (JᵀJ)⁻¹, which σ̂² only scales: defined even for an exact fit (σ̂ = 0)
    root = np.sqrt(np.diag(unscaled))
    correlation = unscaled / np.outer(root, root)
    estimates = [
        ParameterEstimate(n, float(v0[k]), float(v[k]), float(se[k]),
                          (float(v[k] - t * se[k]), float(v[k] + t * se[k])))
        for k, n in enumerate(names)
    ]  # fmt: skip

    calibrated = replace(model.table_at(v), name=f"{table.name}_calibrated", source=None)
    rmse_holdout = None
    if len(hold):
        p_hold = fk_batch(calibrated, measurements.q[hold])[:, :3, 3]  # no Jacobian needed
        rmse_holdout = float(np.sqrt(_mse(p_hold - measurements.x[hold])))
    before = p0 - X
    outliers = sorted(int(i) for i in measurements.index[fit][~inliers])
    return CalibrationResult(
        arm=table.name,
        loss=loss,
        n_samples=measurements.n_samples,
        n_fit=len(fit),
        n_holdout=len(hold),
        params=estimates,
        mse_before=_mse(before),
        mse_after=mse_after,
        rmse_holdout=rmse_holdout,
        history=history,
        identifiability=identifiability,
        outliers=outliers,
        sigma=float(np.sqrt(sigma2)),
        dof=dof,
        correlation=correlation,
        per_axis_rms=np.sqrt(np.mean(after**2, axis=0)),
        max_error=float(np.sqrt(np.max(np.einsum("ij,ij->i", after, after)))),
        f_scale=scale,
        message=str(solution.message),
        table=calibrated,
        nominal_table=table,
        residuals_before=before,
        residuals_after=after,
    )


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
