"""``robokin fk ROBOT.urdf Q…``: the chain's poses by Pinocchio on the file itself, against
Pinocchio driven here by hand; the table-only options refused in one line (``view`` of a
URDF: tests/test_viz_urdf.py)."""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

from robokin.cli import main
from robokin.urdf.examples import example_path

UR5, _ = example_path("ur5")
Q = [0.1, -0.7, 1.2, 0.4, -0.5, 2.9]


def run(capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, str, str]:
    status = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return status, out, err


def _by_hand(base: str, frame: str, q: list[float]) -> np.ndarray:
    """``frame`` in ``base`` by Pinocchio on the whole file (every joint of the UR5 moves)."""
    model = pin.buildModelFromUrdf(str(UR5))
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.array(q))
    oMb, oMf = data.oMf[model.getFrameId(base)], data.oMf[model.getFrameId(frame)]
    return (oMb.actInv(oMf)).homogeneous


def test_fk_of_a_vendor_urdf_is_pinocchios(capsys) -> None:
    status, out, err = run(capsys, "fk", UR5, *Q, "--json")
    assert status == 0, err
    data = json.loads(out)
    assert (data["base"], data["tip"], data["q"]) == ("world", "tool0", Q)
    assert list(data["frames"]) == ["tool0"]
    assert np.allclose(data["frames"]["tool0"], _by_hand("world", "tool0", Q), atol=1e-12)


def test_fk_frames_of_a_chosen_chain(capsys) -> None:
    status, out, err = run(capsys, "fk", UR5, *Q[:5], "--base", "base_link", "--tip",
                           "wrist_2_link", "--frames", "--json")  # fmt: skip
    assert status == 0, err
    frames = json.loads(out)["frames"]
    names = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
             "wrist_2_joint", "wrist_2_link"]  # fmt: skip
    assert list(frames) == names
    # a 5-joint chain to wrist_2_link: wrist_3_joint is not in it (held at 0)
    full = [*Q[:5], 0.0]
    assert np.allclose(frames["wrist_2_link"], _by_hand("base_link", "wrist_2_link", full),
                       atol=1e-12)  # fmt: skip
    assert np.allclose(frames["elbow_joint"], _by_hand("base_link", "forearm_link", full),
                       atol=1e-12)  # fmt: skip


def test_fk_of_a_urdf_prints_the_chain_and_its_base(capsys) -> None:
    status, out, _ = run(capsys, "fk", UR5, *Q)
    assert status == 0
    lines = out.splitlines()
    assert lines[0] == f"ur5 (URDF chain world → tool0) at q = [{', '.join(map(str, Q))}]," \
        " poses in world:"  # fmt: skip
    shown = np.array([[float(v) for v in line.strip(" []").split()] for line in lines[2:6]])
    assert np.allclose(shown, _by_hand("world", "tool0", Q), atol=1e-8)  # printed to 8 places


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["1", "2"], "the chain of {urdf} has 6 moving joints (shoulder_pan_joint,"),
        (["--check", "T.txt"], "--check takes a DH table; {urdf} is a URDF"),
        (["0"] * 6 + ["--tip", "no_such_link"], "{urdf}: --tip: no link 'no_such_link'"),
    ],
)
def test_fk_of_a_urdf_refuses_in_one_line(capsys, args, message) -> None:
    status, out, err = run(capsys, "fk", UR5, *args)
    assert status == 2 and out == ""
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("robokin: error: "), err
    assert message.format(urdf=UR5) in lines[0], err


def test_symbolic_fk_of_a_urdf_is_its_chain_with_the_origins_as_numbers(capsys) -> None:
    import re

    import sympy as sp

    status, out, _ = run(capsys, "fk", UR5, "--symbolic", "--frames")
    assert status == 0
    lines = out.splitlines()
    assert lines[0].startswith("# ur5 (URDF chain world → tool0): q1 = shoulder_pan_joint,")
    assert sum(line.startswith("T_world_") for line in lines) == 7  # six joints and the tip
    # the printed tip, in c1, s234, …, at Q: the pose computed by hand
    values = np.array(Q, dtype=float)
    names = {}
    for digits in ("1", "2", "3", "4", "5", "6", "23", "234"):
        angle = sum(values[int(d) - 1] for d in digits)
        names[sp.Symbol(f"c{digits}")] = np.cos(angle)
        names[sp.Symbol(f"s{digits}")] = np.sin(angle)
    start = lines.index("T_world_tool0 =")
    rows = [[float(sp.sympify(e).subs(names)) for e in re.split(r" {2,}", line.strip(" []"))]
            for line in lines[start + 1 : start + 5]]  # fmt: skip
    np.testing.assert_allclose(rows, _by_hand("world", "tool0", Q), rtol=0, atol=1e-12)


def test_base_and_tip_are_for_urdfs_only(capsys) -> None:
    status, _, err = run(capsys, "fk", "ur5", *Q, "--base", "base_link")
    assert status == 2
    assert err == "robokin: error: --base is for URDF models; ur5 is a DH table\n"
