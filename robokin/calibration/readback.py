"""What is written is what was fitted: model files read back and held to the fit's predictions.

Before a calibration's outputs are put in place (docs/commands.md, "robokin calibrate": what it
writes), every model file among them is read back from its text as a user's tool would --
a URDF by Pinocchio, a table by robokin's own loader -- and must place every measured point
(``world · T_base_tip(q) · marker``, per marker) where the fitted model does, to
:data:`TOLERANCE`; otherwise :class:`~robokin.errors.InternalError` is raised and nothing is
written.  ``robokin simulate --truth`` holds its truth file to the simulated points (before
noise) the same way.

To stay cheap on 10⁶ samples, a file of more than :data:`SUBSET` samples is checked on a
seeded random subset of that many (every sample of smaller files).
"""

from __future__ import annotations

import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robokin.calibration.child import Item, answer
from robokin.calibration.pinocchio_tips import chain_tips, fits, joint_ids, resolve_followers
from robokin.errors import InternalError, TableError
from robokin.io.measurements import Measurements
from robokin.model.dh import Table
from robokin.model.spatial import Array, IntArray
from robokin.urdf.arm import UrdfArm
from robokin.urdf.check import pinocchio_model

TOLERANCE = 1e-9  # [m] the largest difference a written file may show
SUBSET = 2000  # samples checked per file of samples, at most
_RANDOM_POSES = 200  # poses checked when no samples are given


@dataclass(frozen=True)
class Expected:
    """Where a written model must place the measured points: joint values ``q`` ``(N, n)``
    [rad, m], the points ``(N, K, 3)`` [m] in the instrument frame, the set-up (``world``
    4×4 base link in the instrument frame, ``markers`` ``(K, 3)`` in the tip link [m]) and
    how each sample is named in a message (``labels``), and what the points are
    (``reference``)."""

    q: Array = field(repr=False)
    points: Array = field(repr=False)
    world: Array = field(repr=False)
    markers: Array = field(repr=False)
    labels: tuple[str, ...] = field(repr=False)
    reference: str = "the fit"  # what the points are, in a message


def model_points(arm: Table | UrdfArm, q: Array, world: Array, markers: Array) -> Array:
    """``(N, K, 3)`` points ``world · T_base_tip(q) · marker`` of an in-memory arm: a URDF
    chain by :meth:`UrdfArm.tip_poses` (its corrected origins), a table through the step
    chain the calibration evaluates (:func:`robokin.calibration.simulation.true_points`, nothing
    moved)."""
    if isinstance(arm, UrdfArm):
        return _points(arm.tip_poses(q), world, markers)
    from robokin.calibration.simulation import true_points

    return true_points(arm, q, world=world, markers=markers)[0]


def _subset(m: Measurements, seed: int) -> tuple[IntArray, list[str]]:
    """Rows of ``m`` to check (all, or a seeded random :data:`SUBSET`) and their labels."""
    rows = np.arange(m.n_samples)
    if m.n_samples > SUBSET:  # (Python's generator: importing numpy's took 8 ms of the run)
        rows = np.array(sorted(random.Random(seed).sample(range(m.n_samples), SUBSET)))
    index = m.index[rows].tolist()  # Python ints, one conversion for all the rows
    if m.lines is not None:
        place = f"{m.source} line " if m.source else "line "
        return rows, [f"{i} ({place}{line})" for i, line in zip(index, m.lines[rows].tolist(),
                                                               strict=True)]  # fmt: skip
    return rows, [f"{i} ({m.source})" if m.source else f"{i}" for i in index]


def fitted(
    arm: Table | UrdfArm,
    frames: dict[str, Array],
    samples: Sequence[Measurements],
    residuals: Array | None = None,
) -> Expected:
    """Where the fitted model (``arm``, with the set-up ``frames``) places the points of
    ``samples``' poses.  ``residuals``: the residuals (predicted − measured, ``(N · K, 3)``
    [m]) of the first of ``samples`` when it is the fitted one: the model is then first
    held to the fit's own predictions.  Without samples, seeded random poses within the
    limits are checked."""
    world = frames["world"]
    names = [f for f in frames if f.startswith("marker")]
    markers = np.array([frames[f][:3, 3] for f in names]).reshape(-1, 3)
    qs, labels, subsets = [], [], []
    for k, m in enumerate(samples):
        rows, names_k = _subset(m, k)
        qs.append(m.q[rows])
        labels += names_k
        subsets.append((rows, names_k))
    if not qs:
        lower, upper = arm.limits()
        lo = np.maximum(np.minimum(lower, upper), -np.pi)  # finite, and in order
        hi = np.minimum(np.maximum(lower, upper), np.pi)
        qs.append(np.random.default_rng(0).uniform(lo, hi, (_RANDOM_POSES, arm.n)))
        labels += [f"{k} (a random pose)" for k in range(_RANDOM_POSES)]
    q = np.concatenate(qs)
    points = model_points(arm, q, world, markers)
    if residuals is not None:  # the first sample set's rows lead q (and points)
        m = samples[0]
        rows, first = subsets[0]
        fit = m.points[rows] + residuals.reshape(m.n_samples, -1, 3)[rows]  # those rows only
        _compare("the calibrated model", points[: len(rows)], fit, first)
    return Expected(q, points, world, markers, tuple(labels))


def simulated(
    table: Table | UrdfArm,
    true_values: Mapping[str, float],
    m: Measurements,
    world: Array | None,
    markers: Array | None,
) -> Expected:
    """Where ``robokin simulate`` put the points of ``m`` before noise (its true arm
    ``table`` with ``true_values``, ``world`` and ``markers`` as
    :func:`robokin.calibration.simulation.simulate` takes them)."""
    from robokin.calibration.simulation import true_points

    rows, labels = _subset(m, 0)
    points, world, markers = true_points(
        table, m.q[rows], true_values, world=world, markers=markers
    )
    reference = "the simulated points (before noise)"
    return Expected(m.q[rows], points, world, markers, tuple(labels), reference)


def _compare(
    what: str, got: Array, want: Array, labels: Sequence[str], reference: str = "the fit"
) -> None:
    """Raise :class:`InternalError` where ``got`` is more than :data:`TOLERANCE` from
    ``want`` (both ``(N, K, 3)``)."""
    gap = np.sqrt(np.max(np.sum((got - want) ** 2, axis=2), axis=1))
    worst = int(np.argmax(gap)) if len(gap) else 0
    if len(gap) and not gap[worst] <= TOLERANCE:  # NaN is a difference too
        sample = labels[worst]
        raise InternalError(
            f"internal error: {what} predicts sample {sample} {gap[worst]:.3g} m away from"
            f" {reference}; please report"
        )


def check_files(files: Sequence[tuple[Path, str | bytes]], arm: Table | UrdfArm,
                expected: Expected) -> None:  # fmt: skip
    """Read every model file among ``files`` (``*.urdf``, ``*.toml``) back from its text and
    hold it to ``expected``; raises :class:`InternalError` naming the file and the sample."""
    for path, content in files:
        suffix = Path(path).suffix.lower()
        if suffix not in (".urdf", ".toml"):
            continue
        text = content.decode("utf-8") if isinstance(content, bytes) else content
        if suffix == ".urdf":
            tips = _urdf_tips(text, arm, expected.q)
        elif suffix == ".toml":
            tips = _table_tips(text, str(path), expected.q)
        points = _points(tips, expected.world, expected.markers)
        name = f"the written {Path(path).name}"
        _compare(name, points, expected.points, expected.labels, expected.reference)


def _points(tips: Array, world: Array, markers: Array) -> Array:
    """``(N, K, 3)``: ``world · tip · marker`` for tip poses ``(N, 4, 4)``."""
    T = np.einsum("ij,njk->nik", world, tips)
    return np.einsum("nij,kj->nki", T[:, :3, :3], markers) + T[:, None, :3, 3]


def _table_tips(text: str, source: str, q: Array) -> Array:
    """tool0 in base_link of a table file's text, by robokin's own loader and kernels."""
    from robokin.kinematics.batch import fk_batch
    from robokin.model.tables import parse_table

    return fk_batch(parse_table(text, source), q)


def _urdf_tips(text: str, arm: Table | UrdfArm, q: Array) -> Array:
    """``T_base_tip`` of a URDF's text by Pinocchio: for a URDF chain its ``base`` and
    ``tip`` links with its joints by name (other joints at zero); for a table's URDF
    ``base_link`` to ``tool0`` with every moving joint in order.  The answer of the child
    process started ahead (:mod:`robokin.calibration.child`) when it has one, else
    computed here."""
    tips = answer("tips", lambda asked: asked[0] == text and np.array_equal(asked[5], q))
    if tips is not None:
        return tips
    try:
        model = pinocchio_model(text, None)
    except TableError as exc:
        if isinstance(arm, UrdfArm):  # urdfdom refuses the input too: the file's fault
            pinocchio_model(arm.text, arm.source)
        raise InternalError(
            f"internal error: Pinocchio cannot read the written URDF ({exc}); please report"
        ) from None
    ids = joint_ids(model, arm.joint_names if isinstance(arm, UrdfArm) else None)
    if not fits(model, ids, q.shape[1]):
        raise InternalError(
            "internal error: the written URDF does not have the fitted chain's joints;"
            " please report"
        )
    # a table's URDF has no mimic joints (robokin.urdf.write writes none): every joint in
    # it is one of ``ids``, and a stray one would fail the count above
    followers = _followers(text, model, ids) if isinstance(arm, UrdfArm) else {}
    return chain_tips(model, *_ends(arm), ids, followers, q)


def _ends(arm: Table | UrdfArm) -> tuple[str, str]:
    """The links whose relative pose is checked: a URDF chain's base and tip, a table's
    URDF's ``base_link`` and ``tool0``."""
    if isinstance(arm, UrdfArm):
        return arm.chain.base, arm.chain.tip
    return "base_link", "tool0"


def _mimics(text: str) -> dict[str, tuple[str, float, float]]:
    """The mimic joints of a URDF's text: name → (its leader's name, multiplier, offset)."""
    from lxml import etree

    from robokin.urdf.edit import xml_bytes

    root = etree.fromstring(xml_bytes(text), etree.XMLParser(huge_tree=True))
    direct = {}
    for joint in root.findall("joint"):
        mimic, name = joint.find("mimic"), joint.get("name")
        if mimic is not None and name is not None:
            factor, offset = float(mimic.get("multiplier", "1")), float(mimic.get("offset", "0"))
            direct[name] = (mimic.get("joint"), factor, offset)
    return direct


def _followers(text: str, model: Any, ids: Sequence[int]) -> dict[int, tuple[int, float, float]]:
    """The mimic joints of the file that follow a joint of the chain: Pinocchio's joint id
    → (the leader's column in ``q``, multiplier, offset), the follower moving as
    ``multiplier · leader + offset`` (Pinocchio reads them as independent joints)."""
    return resolve_followers(_mimics(text), model, ids)


def urdf_items(files: Sequence[tuple[Path, str | bytes]], arm: Table | UrdfArm,
               expected: Expected) -> list[Item]:  # fmt: skip
    """What the child process (:mod:`robokin.calibration.child`) is asked for the URDFs
    among ``files``: their tip poses at ``expected.q``, which :func:`check_files` then takes
    from its answers."""
    items: list[Item] = []
    for path, content in files:
        if Path(path).suffix.lower() == ".urdf":
            text = content.decode("utf-8") if isinstance(content, bytes) else content
            names = arm.joint_names if isinstance(arm, UrdfArm) else None
            mimics = _mimics(text) if isinstance(arm, UrdfArm) else {}
            items.append(("tips", (text, *_ends(arm), names, mimics, expected.q)))
    return items
