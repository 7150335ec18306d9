"""Calibrating an arm's geometry, and the measuring set-up, from measured poses:
:func:`calibrate`.

A calibration is a pipeline of stages, each a function with a typed result a test can call alone:
options (:class:`~robokin.calibration.options.CalibrationOptions`) → model, start and
identifiability (:func:`~robokin.calibration.problem.prepare`, a
:class:`~robokin.calibration.problem.Problem`) → solve and statistics, until what the measurements
resolve settles (:func:`~robokin.calibration.settle.settle`) → the result
(:func:`~robokin.calibration.assemble.assemble_result`).  ``params="auto"`` chooses the model first
(:mod:`robokin.calibration.selection`).  docs/commands.md ("robokin calibrate")
describes the method.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace

from robokin.calibration.fixed import fit_model
from robokin.calibration.options import AUTO, CalibrationOptions
from robokin.calibration.result import CalibrationResult
from robokin.calibration.start import fit_work
from robokin.errors import CalibrationError
from robokin.io.measurements import Measurements
from robokin.kinematics.backend import load_for, steady
from robokin.kinematics.blas import one_blas_thread
from robokin.model.dh import Table
from robokin.urdf.arm import UrdfArm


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
    prior: Mapping[str, float] | None = None,
    options: CalibrationOptions | None = None,
) -> CalibrationResult:
    """Fit the arm's geometry (and the measuring set-up) to measured positions/orientations.

    Arguments:

    - ``table``: the nominal arm, a :class:`Table` (see :func:`robokin.load_table`) or a URDF
      chain (``robokin.urdf.arm.load_urdf_arm``); it is not changed.
    - ``measurements``: samples from :func:`robokin.read_measurements` (joint values [rad, m],
      points [m] in the instrument's frame, optional orientations).
    - ``params``: what to fit (default ``None``: every named parameter of the table, or
      ``"auto"`` for a model without any), ``"auto"`` (chosen by cross-validation, below) or
      a list of names and groups:

      - ``"l2"``: a named parameter of the table;
      - ``"joint2.a"``, ``"joint3.theta"``: one DH entry (``a``, ``alpha``, ``d``, ``theta``)
        of a joint counted from 1;
      - ``"base.x"`` … ``"base.yaw"``, ``"tool.z"``, ``"tool.roll"``: the table's base and
        tool transforms (``x y z roll pitch yaw``);
      - ``"world.x"`` … ``"world.yaw"``: base_link in the instrument's frame;
      - ``"marker.x"``, ``"marker.y"``, ``"marker.z"`` (``"marker.roll"`` … with
        orientations; ``"marker1.x"`` … with several markers): the measured point in tool0;
      - for a URDF chain, ``"<joint>.x"`` … ``"<joint>.yaw"`` (placement corrections) and
        ``"<joint>.offset"``;
      - groups ``"dh"`` (every DH entry), ``"offsets"`` (every joint's zero), ``"world"``,
        ``"marker"``, ``"parameters"`` (every named parameter), ``"placement"`` (URDF).

      Members of a group that the measurements cannot identify — or resolve through their
      noise (``sigma``, else σ̂) — are dropped and the fit redone (``result.dropped`` says
      what absorbs each); a name given singly that cannot be identified raises, unless
      ``reduce``.  A ``world`` the fit moves farther than the arm's reach from its start, or
      a marker it puts farther than that from tool0 or cannot separate from ``world``, is
      held (at the start; at tool0's origin) with a warning.
    - ``loss``: ``"linear"`` (least squares), ``"huber"`` or ``"soft_l1"`` (robust; samples
      beyond the χ² 99.9 % bound become ``result.outliers`` and the statistics leave them out).
    - ``fix``: names held at their nominal values.
    - ``holdout``: a fraction in (0, 1) of the poses kept out of the fit, each with all its
      repeats (rows with identical joint values; split by ``seed``), reported as
      ``result.rmse_holdout`` [m].
    - ``seed``: the seed of that split.
    - ``f_scale``: the robust loss's scale [m] (default: from the median absolute deviation).
    - ``reduce``: drop single names the poses cannot identify instead of raising.
    - ``sigma``: ``{"pos": σ [m], "rot": σ [rad]}`` fixes the residual weights (default:
      estimated from the data).
    - ``validate``: a second :class:`Measurements`, never fitted, reported as
      ``result.rmse_validate`` [m].
    - ``prior``: ``{"length": [m], "angle": [rad]}`` (either may be left out: 1 mm, 1 mrad)
      makes the fit a maximum a posteriori one, adding ``Σ ((p − p_nominal) / tolerance)²``
      over the arm's parameters (not ``world``/``marker``); the standard errors and the
      identifiability include it (least squares only).
    - ``options``: a :class:`~robokin.calibration.options.CalibrationOptions` in place of the
      keywords ``params`` … ``prior`` above (``validate`` aside), which are then left out.

    The units the measurements' file was written in (:attr:`Measurements.units`,
    :attr:`Measurements.angles`) label the report and the hints; the values are in SI units.

    ``params="auto"`` (the default for a model without named parameters: a URDF chain,
    ``ur5``) chooses what to fit by cross-validation over whole poses
    (:func:`robokin.calibration.selection.choose`): ``result.selection`` holds the candidates.

    Returns a :class:`CalibrationResult`: ``result.params`` (each ``name``, ``nominal``,
    ``estimate``, ``std_error``, ``ci95``), ``result.table`` (the calibrated arm),
    ``result.frames`` (``{"world": 4×4, "marker": 4×4}``), errors before (the nominal arm,
    its set-up fitted) and after, the identifiability analysis; ``result.to_dict()`` is
    ``calibration.json``.  See docs/commands.md, "robokin calibrate", for the method.

    Raises :class:`IdentifiabilityError` when the poses cannot tell parameters given by name
    apart (``.combinations`` says which), :class:`CalibrationError` for an unknown name or
    loss, a joint count that does not match, data that cannot be in the stated units, or a
    fit that does not give finite numbers.
    """
    given = CalibrationOptions.of(
        params, loss, fix=fix, holdout=holdout, seed=seed, f_scale=f_scale, reduce=reduce,
        sigma=sigma, prior=prior,
    )  # fmt: skip
    if options is not None and given != CalibrationOptions():
        raise CalibrationError("give the options as options=… or as keywords, not both",
                               arguments=("options",))  # fmt: skip
    return calibrate_with(table, measurements, options or given, validate)


def calibrate_with(
    table: Table | UrdfArm,
    measurements: Measurements,
    options: CalibrationOptions,
    validate: Measurements | None = None,
) -> CalibrationResult:
    """:func:`calibrate` with its ``options`` as one value (``params=None`` becomes
    ``"auto"`` for a model without named parameters); the model chosen first when
    ``options.auto``.  Returns the :class:`CalibrationResult`; raises as :func:`calibrate`."""
    if options.params is None and not table.params:
        options = replace(options, params=(AUTO,))  # nothing named to fit: the data choose
    options.check()
    if measurements.q.shape[1] != table.n:
        raise CalibrationError(
            f"the measurements have {measurements.q.shape[1]} joint values, {table.name} has"
            f" {table.n} joints"
        )
    # the selection's many small eigen- and singular-value problems run several times
    # slower with BLAS's helper threads than on one (on a busy machine above all); one
    # backend for the whole fit, so that its result does not depend on when numba's
    # background load finished (robokin.kinematics.backend); a fit large enough to pay for
    # numba waits for its load (started here, or early by the command line) instead
    load_for(fit_work(table, measurements, options))
    with steady(), one_blas_thread(measurements.n_samples >= _BLAS_SAMPLES or options.auto):
        if options.auto:
            from robokin.calibration.selection import choose

            return choose(table, measurements, options, validate)
        return fit_model(table, measurements, options, validate)


_BLAS_SAMPLES = 10_000  # from this many samples BLAS is held to one thread
