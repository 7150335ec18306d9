"""The table format against every DH model of the Robotics Toolbox for Python.

Each robot of ``roboticstoolbox.models.DH`` is written as a robokin table from its public
attributes (links' ``a``, ``alpha``, ``d``, ``theta``, ``offset``, ``sigma``, ``isflip``,
``qlim``, ``mdh``; the robot's ``base`` and ``tool``), read back by :func:`parse_table`, and
at seeded random configurations :func:`robokin.fk_batch` and Pinocchio on the generated URDF
must agree with ``robot.fkine(q)`` to 1e-9.  The toolbox's own link transform takes ``q``
(negated for a flipped link) plus ``offset`` as ``theta`` of a revolute link and as ``d`` of
a prismatic one, ignoring the other field; the table gets the same numbers.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
import tomli_w

from robokin.kinematics.batch import fk_batch
from robokin.model.dh import Table
from robokin.model.spatial import matrix_to_rpy
from robokin.model.tables import parse_table
from robokin.urdf.write import to_urdf

with warnings.catch_warnings():  # the toolbox's dependencies warn on import
    warnings.simplefilter("ignore")
    rtb_models = pytest.importorskip("roboticstoolbox.models.DH")

ROBOTS = sorted(name for name in dir(rtb_models) if name[0].isupper())
# Robots the table format cannot express, with the reason; none today.  A robot listed here
# fails the test once it becomes expressible, so that the list stays true.
INEXPRESSIBLE: dict[str, str] = {}
SAMPLES = 20


def _offset(T: np.ndarray) -> dict[str, list[float]]:
    return {
        "xyz": [float(v) for v in T[:3, 3]],
        "rpy": [float(v) for v in matrix_to_rpy(T[:3, :3])],
    }


def _joint(link: Any) -> dict[str, Any]:
    prismatic = bool(link.isprismatic)
    if link.qlim is None:
        limits = [-1.0, 1.0] if prismatic else [-math.pi, math.pi]
    else:
        limits = [float(link.qlim[0]), float(link.qlim[1])]
    entry: dict[str, Any] = {
        "type": "prismatic" if prismatic else "revolute",
        "a": float(link.a),
        "alpha": float(link.alpha),
        # the toolbox's A(q): theta = q + offset (revolute), d = q + offset (prismatic)
        "d": float(link.offset) if prismatic else float(link.d),
        "theta": float(link.theta) if prismatic else float(link.offset),
        "limits": limits,
    }
    if link.isflip:
        entry["flip"] = True
    return entry


def rtb_table(robot: Any) -> Table:
    """The robokin table of a toolbox DH robot, through the TOML text a user would write."""
    doc: dict[str, Any] = {
        "name": robot.name.replace(" ", "_") or "robot",
        "convention": "modified" if robot.mdh else "standard",
        "joints": [_joint(link) for link in robot.links],
    }
    for which, T in (("base", robot.base.A), ("tool", robot.tool.A)):
        if not np.array_equal(T, np.eye(4)):
            doc[which] = _offset(T)
    return parse_table(tomli_w.dumps(doc), source=f"{robot.name}.toml")


def _configurations(table: Table, seed: int) -> np.ndarray:
    lower, upper = table.limits()
    rng = np.random.default_rng(seed)
    return rng.uniform(np.maximum(lower, -math.pi), np.minimum(upper, math.pi),
                       size=(SAMPLES, table.n))  # fmt: skip


@pytest.mark.parametrize("name", ROBOTS)
def test_every_toolbox_dh_robot_is_a_table_whose_kinematics_agree(name: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        robot = getattr(rtb_models, name)()
    if name in INEXPRESSIBLE:
        with pytest.raises(AssertionError):
            _check(robot, seed=ROBOTS.index(name))
        return
    _check(robot, seed=ROBOTS.index(name))


def _check(robot: Any, seed: int) -> None:
    table = rtb_table(robot)
    Q = _configurations(table, seed)
    expected = np.array([robot.fkine(q).A for q in Q])
    np.testing.assert_allclose(fk_batch(table, Q), expected, rtol=0, atol=1e-9)
    model = pin.buildModelFromXML(to_urdf(table))
    data, tool = model.createData(), model.getFrameId("tool0")
    for q, T in zip(Q, expected, strict=True):
        pin.framesForwardKinematics(model, data, q)
        np.testing.assert_allclose(data.oMf[tool].homogeneous, T, rtol=0, atol=1e-9)


def test_the_toolbox_robots_cover_what_the_format_must_hold() -> None:
    # flipped joints (Jaco, Mico), prismatic joints, both conventions, base and tool
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tables = {name: rtb_table(getattr(rtb_models, name)()) for name in ROBOTS}
    assert len(tables) >= 24
    assert {name for name, t in tables.items() if t.has_flip} >= {"Jaco", "Mico"}
    assert any(j.type == "prismatic" for t in tables.values() for j in t.joints)
    assert {t.convention for t in tables.values()} == {"standard", "modified"}
    assert any(t.base is not None for t in tables.values())
    assert any(t.tool is not None for t in tables.values())
