"""Synthetic measurements: what an instrument would record of a (perturbed) arm.

The true arm is the table with some values changed (``true_values``: any parameter name a
calibration accepts, e.g. ``l2``, ``joint3.d``, ``world.yaw``) and optionally every DH entry
perturbed at random (:func:`perturb`); the instrument sees the markers through its own frame
(``world``), with Gaussian noise on positions and orientations.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np

from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.parameters import AXES, expand
from robokin.errors import CalibrationError, TableError
from robokin.io.measurements import Measurements
from robokin.kinematics.serial import evaluate
from robokin.model.dh import DH_FIELDS, Table
from robokin.model.spatial import Array, matrix_to_rpy, rpy_to_matrix, transform
from robokin.urdf.arm import UrdfArm

_LENGTHS = ("a", "d")
Seed = int | Sequence[int] | None  # what numpy.random.default_rng takes


def perturb(table: Table, sigma_length: float, sigma_angle: float, seed: Seed) -> Table:
    """``table`` with every DH entry moved by Gaussian noise: ``a``, ``d`` by
    ``sigma_length`` [m], ``alpha``, ``theta`` by ``sigma_angle`` [rad] (entries become
    numbers)."""
    rng = np.random.default_rng(seed)
    rows = table.rows()
    out = table
    for i, row in enumerate(rows):
        for f in DH_FIELDS:
            sigma = sigma_length if f in _LENGTHS else sigma_angle
            out = out.with_joint_field(i, f, getattr(row, f) + sigma * float(rng.normal()))
    return out


def perturb_placement(arm: UrdfArm, sigma_length: float, sigma_angle: float, seed: Seed) -> UrdfArm:
    """``arm`` with every moving joint's origin corrected by a random ``C``: translations of
    ``sigma_length`` [m] and rotations of ``sigma_angle`` [rad] (per component)."""
    rng = np.random.default_rng(seed)
    corrections = {}
    for name in arm.moving_names:  # a mimic joint's origin too
        xyz = rng.normal(0.0, sigma_length, 3)
        rpy = rng.normal(0.0, sigma_angle, 3)
        corrections[name] = transform(rpy_to_matrix(rpy), xyz)
    return replace(arm, corrections=corrections)


def simulate(
    table: Table | UrdfArm,
    n: int,
    noise: float,
    true_values: Mapping[str, float] | None = None,
    seed: int | None = 0,
    outliers: float = 0.0,
    outlier_size: float = 0.2,
    *,
    world: Array | None = None,
    markers: Array | None = None,
    orientation: bool = False,
    noise_rot: float = 0.0,
    poses: Array | None = None,
) -> Measurements:
    """``n`` synthetic samples of ``table`` (or the given ``poses`` ``(N, n_joints)``).

    ``q`` uniform within the limits; positions with isotropic Gaussian noise ``noise`` [m]
    per axis; a fraction ``outliers`` of samples displaced by a gross error of about
    ``outlier_size`` [m] (0.5–1.5 × that, in a random direction).  ``world`` (4×4) is
    base_link in the instrument frame, ``markers`` ``(K, 3)`` the measured points in tool0
    [m]; with ``orientation`` the marker frame's orientation is measured too, with noise
    ``noise_rot`` [rad] (a rotation vector per sample).
    """
    model, v = _true_model(table, true_values, world, markers, orientation)
    table, K = model.table, model.n_markers
    steps, _ = model.values(v)

    rng = np.random.default_rng(seed)
    if poses is None:
        lower, upper = ordered_limits(table)
        for k, (lo, hi) in enumerate(zip(lower, upper, strict=True), start=1):
            if not math.isfinite(float(hi) - float(lo)):
                raise TableError(f"joint {k}: limits too far apart to sample", file=table.source)
        q = rng.uniform(lower, upper, size=(n, table.n))
    else:
        q = np.asarray(poses, dtype=float)
        n = len(q)
    e = evaluate(model.chain, steps, q)
    x = e.points.reshape(n, 3 * K) + rng.normal(0.0, noise, size=(n, 3 * K))
    n_out = round(outliers * n)
    if n_out:
        rows = rng.choice(n, size=n_out, replace=False)
        direction = rng.normal(size=(n_out, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        x[rows, :3] += direction * outlier_size * rng.uniform(0.5, 1.5, size=(n_out, 1))
    rotations = None
    if orientation:
        assert e.rotation is not None
        turn = rng.normal(0.0, noise_rot, size=(n, 3))
        rotations = e.rotation @ _exp(turn)
    return Measurements(np.arange(n), q, x, None, rotations)


def ordered_limits(table: Table | UrdfArm) -> tuple[Array, Array]:
    """``table.limits()`` for drawing poses within them; raises :class:`TableError` at the
    joint's line where a URDF's lower limit is above its upper one (``robokin dh`` writes
    such a joint as having no usable limits; docs/commands.md, ``robokin simulate``).  A table's
    limits are in order already: its reader refuses them otherwise."""
    lower, upper = table.limits()
    if isinstance(table, UrdfArm):
        for joint, lo, hi in zip(table.joints, lower, upper, strict=True):
            if lo > hi:
                raise TableError(
                    f"joint {joint.name}: its lower limit {float(lo)!r} is above its upper"
                    f" limit {float(hi)!r}, so no pose lies within them; correct its <limit>",
                    file=table.source,
                    line=joint.line,
                )
    return lower, upper


def _true_model(
    table: Table | UrdfArm,
    true_values: Mapping[str, float] | None,
    world: Array | None,
    markers: Array | None,
    orientation: bool = False,
) -> tuple[ParameterModel, Array]:
    """The true arm and set-up of :func:`simulate` as a model and its values."""
    markers = np.zeros((1, 3)) if markers is None else np.asarray(markers, dtype=float)
    K = markers.shape[0]
    if isinstance(table, UrdfArm) and table.corrections:
        true_values = {**_correction_values(table), **(true_values or {})}
        table = replace(table, corrections={})
    if orientation and K != 1:
        raise CalibrationError("orientations go with one marker")
    values = dict(true_values or {})
    kinds, _ = expand(list(values), table, K, orientation)
    model = ParameterModel(table, kinds, K, orientation)
    if world is not None:
        model.set_frame("world", np.asarray(world, dtype=float))
    for k, frame in enumerate(model.marker_frames):
        T = np.eye(4)
        T[:3, 3] = markers[k]
        model.set_frame(frame, T)
    return model, np.array([values[kind.label] for kind in kinds], dtype=float)


def true_points(
    table: Table | UrdfArm,
    q: Array,
    true_values: Mapping[str, float] | None = None,
    *,
    world: Array | None = None,
    markers: Array | None = None,
) -> tuple[Array, Array, Array]:
    """What :func:`simulate` measures at the poses ``q`` before noise: the points
    ``(N, K, 3)`` [m], and the true set-up, ``world`` (4×4) and ``markers`` ``(K, 3)`` [m]
    (``true_values`` may move them: ``world.x``, ``marker.z``)."""
    model, v = _true_model(table, true_values, world, markers)
    steps, _ = model.values(v)
    points = evaluate(model.chain, steps, np.asarray(q, dtype=float)).points
    setup = [model.frame_at(v, frame)[:3, 3] for frame in model.marker_frames]
    return points, model.frame_at(v, "world"), np.array(setup)


def _correction_values(arm: UrdfArm) -> dict[str, float]:
    """An arm's corrections as placement parameter values (``joint.x`` … ``joint.yaw``)."""
    values = {}
    for name, C in arm.corrections.items():
        for axis, value in zip(AXES, (*C[:3, 3], *matrix_to_rpy(C[:3, :3])), strict=True):
            values[f"{name}.{axis}"] = float(value)
    return values


def _exp(phi: Array) -> Array:
    """Rotations ``(N, 3, 3)`` of rotation vectors ``(N, 3)`` (Rodrigues)."""
    theta = np.linalg.norm(phi, axis=1)
    safe = np.where(theta > 0.0, theta, 1.0)
    u = phi / safe[:, None]
    S = np.zeros((len(phi), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -u[:, 2], u[:, 1], -u[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = u[:, 2], -u[:, 1], u[:, 0]
    s, c = np.sin(theta)[:, None, None], (1.0 - np.cos(theta))[:, None, None]
    return np.eye(3) + s * S + c * (S @ S)


def truth_table(table: Table | UrdfArm, true_values: Mapping[str, float]) -> Table | UrdfArm:
    """The arm part of ``true_values`` applied to ``table`` (set-up names are ignored)."""
    kinds, _ = expand(list(true_values), table)
    arm = [k for k in kinds if not getattr(k, "setup", False)]
    model = ParameterModel(table, arm)
    return model.table_at(np.array([true_values[k.label] for k in arm], dtype=float))
