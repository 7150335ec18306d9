"""The options of a calibration: what to fit and how, as one typed, checked value.

:func:`robokin.calibrate` takes them as keywords and builds a :class:`CalibrationOptions`;
every stage after it reads that value.  docs/python-api.md lists what each means.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from robokin.calibration.prior import Tolerances
from robokin.errors import CalibrationError
from robokin.model.vocabulary import LOSSES

AUTO = "auto"  # params=…: the model chosen by cross-validation (robokin.calibration.selection)


@dataclass(frozen=True)
class CalibrationOptions:
    """What a calibration is asked to do; :func:`robokin.calibrate` explains each.

    ``params`` the names and groups to fit (None: every named parameter of the table, or
    ``"auto"`` for a model without any), ``loss`` ``"linear"``, ``"huber"`` or ``"soft_l1"``,
    ``fix`` the names held at nominal, ``holdout`` the fraction of poses held out (split by
    ``seed``), ``f_scale`` [m] the robust loss's scale, ``reduce`` whether single names the
    poses cannot identify are dropped rather than refused, ``sigma_pos`` [m] and
    ``sigma_rot`` [rad] the residuals' weights (None: estimated), ``prior`` the tolerances of
    a fit towards nominal (:mod:`robokin.calibration.prior`) and ``sigma_start`` [m] σ_pos's
    first guess under a prior (None: guessed; the model selection passes its own).
    :meth:`of` builds one from :func:`robokin.calibrate`'s keywords.
    """

    params: tuple[str, ...] | None = None
    loss: str = "linear"
    fix: tuple[str, ...] = ()
    holdout: float | None = None
    seed: int = 0
    f_scale: float | None = None
    reduce: bool = False
    sigma_pos: float | None = None  # [m]
    sigma_rot: float | None = None  # [rad]
    prior: Tolerances | None = None
    sigma_start: float | None = None  # [m]

    @classmethod
    def of(
        cls,
        params: str | Sequence[str] | None = None,
        loss: str = "linear",
        *,
        fix: Sequence[str] = (),
        holdout: float | None = None,
        seed: int = 0,
        f_scale: float | None = None,
        reduce: bool = False,
        sigma: Mapping[str, float] | None = None,
        prior: Mapping[str, float] | None = None,
    ) -> CalibrationOptions:
        """The options of :func:`robokin.calibrate`'s keywords (``params`` one name or
        several; ``sigma`` ``{"pos": [m], "rot": [rad]}``; ``prior`` ``{"length": [m],
        "angle": [rad]}``), not yet checked (:meth:`check`)."""
        names = (params,) if isinstance(params, str) else params
        return cls(
            tuple(names) if names is not None else None, loss, tuple(fix), holdout, seed,
            f_scale, reduce, (sigma or {}).get("pos"), (sigma or {}).get("rot"),
            None if prior is None else Tolerances.of(prior),
        )  # fmt: skip

    @property
    def auto(self) -> bool:
        """Whether the model is chosen by cross-validation (``params="auto"``)."""
        return self.params is not None and AUTO in self.params

    def check(self) -> None:
        """Raises :class:`CalibrationError` for options that do not go together or are out
        of range (the library's argument names in the message)."""
        if self.loss not in LOSSES:
            raise CalibrationError(f"loss must be one of {', '.join(LOSSES)}, got {self.loss!r}",
                                   value=self.loss, arguments=("loss",))  # fmt: skip
        if self.f_scale is not None and not 0.0 < self.f_scale < 1e100:
            raise CalibrationError(f"f_scale must be positive and finite, got {self.f_scale!r}",
                                   value=self.f_scale, arguments=("f_scale",))  # fmt: skip
        if self.f_scale is not None and self.loss == "linear":
            raise CalibrationError("f_scale needs a robust loss (loss='huber' or loss='soft_l1')",
                                   arguments=("f_scale", "loss"))  # fmt: skip
        if self.holdout and self.seed < 0:
            raise CalibrationError(f"seed must be zero or positive, got {self.seed!r}",
                                   value=self.seed, arguments=("seed",))  # fmt: skip
        if self.params is not None and AUTO in self.params and len(self.params) > 1:
            raise CalibrationError(f"params={AUTO!r} chooses the whole model: give it alone",
                                   value=AUTO, arguments=("params",))  # fmt: skip
        if self.prior is not None and self.loss != "linear":
            raise CalibrationError("prior needs the least-squares loss (loss='linear')",
                                   arguments=("prior", "loss"))  # fmt: skip
        for what, value in (("pos", self.sigma_pos), ("rot", self.sigma_rot)):
            if value is not None and not 0.0 < value < 1e100:
                raise CalibrationError(f"sigma {what} must be positive, got {value!r}",
                                       value=value, arguments=("sigma",))  # fmt: skip
