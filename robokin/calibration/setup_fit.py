"""The nominal arm with only its set-up fitted: the calibration's "before".

"Before" figures are of the nominal arm with ``world`` and the markers fitted
(:func:`fit_setup_only`), not of the starting registration (docs/commands.md, "robokin calibrate").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.least_squares import gauss_newton
from robokin.calibration.parameters import AXES, FrameAxis
from robokin.calibration.problem import Problem
from robokin.calibration.registration import Moments, alternate
from robokin.calibration.residuals import FitData, Residuals, fit_data, mse
from robokin.calibration.solve import Fit, minimise, near_on_subset, on_every_sample
from robokin.calibration.subset import is_large
from robokin.io.measurements import Measurements
from robokin.kinematics.serial import frame_moments, pack
from robokin.model.spatial import Array, transform


@dataclass(frozen=True)
class SetupFit:
    """The nominal arm with only its set-up fitted: ``model`` (the nominal arm, its kinds
    the set-up's: ``world``, markers), ``values`` the fitted values of those kinds, and the
    errors there: positions ``(N, K, 3)`` [m] and rotation vectors ``(N, 3)`` [rad] (or
    None)."""

    model: ParameterModel
    values: Array
    positions: Array
    rotations: Array | None

    def rmse(self, samples: Measurements) -> float:
        """The RMS 3-D position error [m] of this arm and set-up on other ``samples``."""
        return rmse_of(self.model, self.values, samples)


def rmse_of(model: ParameterModel, v: Array, samples: Measurements) -> float:
    """The RMS 3-D position error [m] of ``model`` at ``v`` on ``samples``."""
    return float(np.sqrt(mse(Residuals(model, fit_data(samples), 1.0, 1.0).raw(v)[0])))


def fit_setup_only(
    model: ParameterModel, data: FitData, sigma_pos: float = 1.0, sigma_rot: float = 1e-3
) -> SetupFit:
    """The best the nominal arm can do: least squares over ``model``'s set-up parameters
    (those of ``world`` and the markers it fits; the arm's own held nominal), from its
    set-up (the registered start: :attr:`ParameterModel.setup`), the residuals weighted by
    1 / ``sigma_pos`` [m] and 1 / ``sigma_rot`` [rad] as the calibration weighs them.

    A small Levenberg–Marquardt problem (at most 6 + 6 + 3 (K − 1) parameters, K markers);
    with no set-up parameters in ``model`` it is the nominal arm at the start.  This is the
    calibration's "before" (docs/commands.md, "robokin calibrate")."""
    kinds = [k for k in model.kinds if isinstance(k, FrameAxis) and k.setup]
    setup = ParameterModel(model.table, kinds, model.n_markers, model.orientation)
    setup.setup = model.setup.copy()
    v = setup.start()
    res = Residuals(setup, data, 1.0 / sigma_pos, 1.0 / sigma_rot)
    if kinds and is_large(len(data.q)):
        return _registered(setup, res) or _one_step_on_every_sample(
            setup, res, near_on_subset(res, v)
        )
    if kinds:
        v = minimise(res, v).x
    positions, rotations = res.raw(v)
    return SetupFit(setup, v, positions, rotations)


def _registered(setup: ParameterModel, res: Residuals) -> SetupFit | None:
    """A large set's set-up as the registration of the nominal tool0 frames onto the points
    (:func:`robokin.calibration.registration.alternate`) on the moments of every sample, one
    compiled pass that holds no frame (:func:`robokin.kinematics.serial.frame_moments`): the
    least squares of the positions where the fit takes ``world`` whole and each marker's
    offset whole or not at all, without orientations.  None elsewhere, where the step kernels
    do not run, or where the steps do not settle."""
    data, frames = res.data, [k.frame for k in setup.kinds if isinstance(k, FrameAxis)]
    fit_world, markers = "world" in frames, setup.marker_frames
    fit_markers = markers[0] in frames
    whole = [frames.count(f) for f in markers] == [3 * fit_markers] * len(markers)
    if data.rotations is not None or setup.orientation or not whole:
        return None
    if fit_world and frames.count("world") != len(AXES):
        return None
    steps = res._steps(setup.start(), False)  # the kernels and the joints' cos and sin
    if steps is None:
        return None
    kernels, _, trig = steps
    plain = ParameterModel(setup.table, [], setup.n_markers, False)  # tool0 in base_link
    packed = pack(plain.chain, plain.values(None)[0])  # (the same joints' turns)
    mean, G = frame_moments(kernels, packed, data.q, trig, data.points)
    start = [setup.frame_at(None, f)[:3, 3] for f in markers]
    world, offsets, settled = alternate(
        Moments.of_frames(len(data.q), mean, G), setup.frame_at(None, "world"), np.array(start),
        fit_world, fit_markers,
    )  # fmt: skip
    if not settled:
        return None
    held = setup.setup.copy()
    setup.set_frame("world", world)
    for frame, offset in zip(markers, offsets, strict=True):
        setup.set_frame(frame, transform(np.eye(3), offset))
    v, setup.setup = setup.start(), held
    positions, _ = res.raw(v)
    return SetupFit(setup, v, positions, None)


def _one_step_on_every_sample(setup: ParameterModel, res: Residuals, near: Array) -> SetupFit:
    """A large set's set-up from its subset's optimum ``near``: one Gauss–Newton step on every
    sample, kept when it lowers ``rᵀr`` by at least half what the linear model predicts (on
    these nearly linear problems its error is second order in the step, far below what the
    "before" figures show); else Levenberg–Marquardt goes on from ``near`` as the fit does.
    One pass for the normal equations and one for the errors, instead of three or four
    (docs/calibration.md, "Large files")."""
    at = res.normal(near)
    step, predicted = gauss_newton(at)
    v = near + step
    positions, rotations = res.raw(v)
    ssr = res.w_pos**2 * _squares(positions)
    if rotations is not None:
        ssr += res.w_rot**2 * _squares(rotations)
    if not at.ssr - ssr >= 0.5 * predicted:  # (not: also where ssr is not finite)
        v = on_every_sample(res, near).x
        positions, rotations = res.raw(v)
    return SetupFit(setup, v, positions, rotations)


def _squares(a: Array) -> float:
    """The sum of the squares of ``a`` (without an array of them)."""
    flat = a.reshape(len(a), -1)
    return float(np.einsum("ij,ij->", flat, flat))


def baseline(problem: Problem, fitted: Fit) -> SetupFit:
    """What the "before" figures are of: the nominal arm with the fit's set-up parameters
    fitted (:func:`fit_setup_only`); the fit itself when it is of the set-up alone; the
    nominal arm at the start (whose errors the start stage has) when it fits no set-up."""
    model, v = problem.model, fitted.solution.x
    setup = [k for k in model.kinds if isinstance(k, FrameAxis) and k.setup]
    if not setup:
        N, K = len(problem.fit), model.n_markers
        r = problem.start.residuals
        rotations = r[:, 3 * K :] if model.orientation else None
        return SetupFit(model, model.start(), r[:, : 3 * K].reshape(N, K, 3), rotations)
    if len(setup) == len(model.kinds):
        return SetupFit(model, v, *fitted.residuals.raw(v))
    return fit_setup_only(model, problem.data, fitted.sigma_pos, fitted.sigma_rot or 1e-3)
