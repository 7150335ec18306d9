"""What a calibration found, as a typed value; ``to_dict()`` is ``calibration.json``.

The JSON schema lives here and nowhere else (docs/commands.md describes every key).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robokin.calibration.identifiability import Dropped, Identifiability
from robokin.model.dh import Table
from robokin.model.spatial import Array, matrix_to_rpy
from robokin.urdf.arm import UrdfArm


@dataclass(frozen=True)
class ParameterEstimate:
    """One fitted value [m or rad] with its standard error (1σ) and 95 % confidence interval;
    ``tolerance`` [m or rad]: the prior's about ``nominal`` (None: no prior on it)."""

    name: str
    nominal: float
    estimate: float
    std_error: float
    ci95: tuple[float, float]
    tolerance: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """``calibration.json``'s entry for it (keyed there by ``name``)."""
        out: dict[str, Any] = {
            "nominal": self.nominal,
            "estimate": self.estimate,
            "std_error": self.std_error,
            "ci95": list(self.ci95),
        }
        if self.tolerance is not None:
            out["tolerance"] = self.tolerance
        return out


@dataclass(frozen=True)
class Candidate:
    """One model that ``params="auto"`` compared by cross-validation.

    ``label``: how the table of candidates names it (``world,marker``, ``+offsets``,
    ``+placement, prior``); ``params``: the names and groups it fits; ``prior``: whether it
    adds the prior towards nominal; ``n_params``: the parameters it fitted on all training
    samples; ``fit_rms``, ``cv_rms`` [m]: the RMS 3-D error of that fit and of the held-out
    folds (NaN when it could not be fitted: ``note`` says why).
    """

    label: str
    params: tuple[str, ...]
    prior: bool
    n_params: int
    fit_rms: float
    cv_rms: float
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        """``calibration.json``'s entry for it (``selection.candidates``)."""
        nan = self.cv_rms != self.cv_rms
        return {
            "label": self.label,
            "params": list(self.params),
            "prior": self.prior,
            "n_params": self.n_params,
            "fit_rms": None if self.fit_rms != self.fit_rms else self.fit_rms,
            "cv_rms": None if nan else self.cv_rms,
            "note": self.note,
        }


@dataclass(frozen=True)
class Selection:
    """How ``params="auto"`` chose the model: ``folds`` K-fold cross-validation over whole
    poses (seeded by ``seed``), ``candidates`` in the order tried, ``chosen`` the index of
    the winner (the lowest ``cv_rms``); ``n_samples``: the training samples it compared
    them on (a subsample of whole poses on large data sets; 0: not recorded)."""

    folds: int
    seed: int
    candidates: tuple[Candidate, ...]
    chosen: int
    n_samples: int = 0

    def to_dict(self) -> dict[str, Any]:
        """``calibration.json``'s ``selection``."""
        return {
            "folds": self.folds,
            "seed": self.seed,
            "n_samples": self.n_samples,
            "chosen": self.candidates[self.chosen].label,
            "candidates": [c.to_dict() for c in self.candidates],
        }


@dataclass(frozen=True)
class CalibrationResult:
    """Everything a calibration found; ``to_dict()`` is what ``calibration.json`` holds.

    Lengths in metres, angles in radians; ``mse_*`` is the mean squared 3-D position error
    [m²], ``rmse_*`` the root of such a mean [m].  The fields:

    - ``arm``, ``loss``: the arm's name and the loss used; ``units``: the units of the input
      files (``{"positions": "m"|"mm", "angles": "rad"|"deg"}``).
    - ``n_samples``, ``n_fit``, ``n_holdout``: samples read, fitted and held out;
      ``n_poses``: the distinct poses among those read (repeats of a pose are one pose).
    - ``params``: one :class:`ParameterEstimate` per fitted name (``name``, ``nominal``,
      ``estimate``, ``std_error`` (1σ), ``ci95`` (Student-t 95 % interval)) [m or rad];
      for ``world`` and ``marker`` the nominal is the registered start.
    - ``dropped``: group members not fitted, each with ``absorbed_by``.
    - ``table``: the calibrated arm (a :class:`Table`, or the URDF chain); ``nominal_table``
      the arm it started from.
    - ``frames``: the set-up, ``{"world": 4×4 base_link in the instrument frame, "marker":
      4×4 the measured point in tool0}`` (``marker1`` … with several markers); a measured
      point is predicted as ``world · T_base_tool0(q) · marker · [0 0 0 1]ᵀ``.
    - ``mse_before``, ``mse_after`` [m²]: of the nominal arm with its set-up (the fitted
      ``world`` and ``marker`` parameters) fitted, and at the end; ``max_error`` [m] the
      largest 3-D error after; ``per_axis_rms`` ``(3,)`` [m] the RMS error along x, y, z
      after.
    - ``rmse_holdout`` [m] (with ``holdout``, else None); ``rmse_validate`` ``(before,
      after)`` [m] (with ``validate``, else None); ``rms_rot`` ``(before, after)`` [rad]
      (with orientations, else None).
    - ``sigma_pos`` [m] (also ``sigma``) and ``sigma_rot`` [rad]: σ̂ of the residuals per
      axis; ``dof``: the degrees of freedom of the intervals (m − p, or width · poses − p
      with repeated poses); ``std_error_method``: ``"rows"`` or ``"poses"`` (repeats of a
      pose share its model error); ``correlation``: the p×p correlation matrix of the
      estimates, in ``params`` order.
    - ``identifiability``: ``rank``, ``n_params``, ``condition_number``,
      ``singular_values`` and ``unidentifiable`` of the column-scaled Jacobian.
    - ``outliers``: sample indices flagged by a robust loss; ``f_scale`` [m] its scale.
    - ``history``: the MSE [m²] along the fit, ending at ``mse_after`` (``evaluations``: at
      every residual evaluation, as the plot shows it); ``message``: the
      solver's own message.
    - ``residuals_before``, ``residuals_after``: ``(n_fit · K, 3)`` predicted − measured
      positions [m] (K markers per sample).
    - ``selection``: how ``params="auto"`` chose the model (:class:`Selection`), else None;
      ``prior``: the prior's tolerances ``{"length": [m], "angle": [rad]}``, else None.
    """

    arm: str
    loss: str
    n_samples: int
    n_fit: int
    n_holdout: int
    params: tuple[ParameterEstimate, ...]
    mse_before: float
    mse_after: float
    rmse_holdout: float | None
    rmse_validate: tuple[float, float] | None
    rms_rot: tuple[float, float] | None  # [rad] before, after
    history: tuple[float, ...]
    evaluations: tuple[float, ...]  # MSE [m²] at each residual evaluation of the fit
    identifiability: Identifiability
    dropped: tuple[Dropped, ...]
    outliers: tuple[int, ...]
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
    # how params="auto" chose the model (None when the parameters were given)
    selection: Selection | None = None
    # the prior's tolerances {"length": [m], "angle": [rad]} (None: no prior)
    prior: dict[str, float] | None = None
    # distinct poses among the samples read (rows with the same joint values are one pose)
    n_poses: int = 0
    # how the standard errors were computed: "rows" (each sample independent) or "poses"
    # (repeats of a pose share its model error; docs/commands.md, "Repeated poses")
    std_error_method: str = "rows"

    @property
    def sigma(self) -> float:
        """σ̂ of the position residuals per axis [m]."""
        return self.sigma_pos

    def write(self, out_dir: str | Path, data: str | Path | None = None) -> list[Path]:
        """Write the files ``robokin calibrate`` writes (the calibrated model,
        ``calibration.json``, the plot, ``calibration.html``) into the folder ``out_dir``;
        ``data``: the measurements file, named in the calibrated table's comment and never
        overwritten.
        Returns the paths written; raises :class:`robokin.CalibrationError` where an output
        would replace an input, or the fit is not finite."""
        from robokin.calibration.report.files import write_outputs

        source = "the Python API" if data is None else str(data)
        return write_outputs(self, out_dir, source, f"CalibrationResult.write({str(out_dir)!r})")

    def to_dict(self) -> dict[str, Any]:
        """The content of ``calibration.json`` (docs/commands.md describes every key)."""
        names = [p.name for p in self.params]
        data: dict[str, Any] = {
            "arm": self.arm,
            "loss": self.loss,
            "units": dict(self.units),
            "n_samples": self.n_samples,
            "n_fit": self.n_fit,
            "n_holdout": self.n_holdout,
            "n_poses": self.n_poses,
            "params": {p.name: p.to_dict() for p in self.params},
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
                "history": list(self.history),
                "evaluations": list(self.evaluations),
                "identifiability": self.identifiability.to_dict(),
                "outliers": list(self.outliers),
                "sigma": {"pos": self.sigma_pos, "rot": self.sigma_rot},
                "dof": self.dof,
                "std_errors": self.std_error_method,
                "correlation": {"params": names, "matrix": self.correlation.tolist()},
                "per_axis_rms": dict(zip("xyz", self.per_axis_rms.tolist(), strict=True)),
                "max_error": self.max_error,
                "f_scale": self.f_scale,
                "message": self.message,
            }
        )
        if self.selection is not None:
            data["selection"] = self.selection.to_dict()
        if self.prior is not None:
            data["prior"] = dict(self.prior)
        return data
