"""The calibration's child process (robokin.calibration.child): its tip poses and its plot are
this process's, to the bit; whatever it does not answer is computed here, with the read-back's
own messages; it ends with its block."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from robokin.calibration import child
from robokin.calibration.child import answer, ask, child_running, start_child
from robokin.calibration.readback import Expected, _urdf_tips, check_files, fitted, urdf_items
from robokin.calibration.report.plot import Plot, draw
from robokin.errors import InternalError
from robokin.io.measurements import Measurements
from robokin.model.dh import Table
from robokin.model.tables import dump_table, load_table
from robokin.urdf.arm import UrdfArm, load_urdf_arm
from robokin.urdf.write import to_urdf
from tests.test_readback import GRIPPER


def _asked_tips(text: str, q: np.ndarray) -> np.ndarray | None:
    return answer("tips", lambda asked: asked[0] == text and np.array_equal(asked[5], q))


def _ask(files: list[tuple[Path, str]], arm: Table | UrdfArm, expected: Expected) -> None:
    ask(urdf_items(files, arm, expected))


def _expected(arm: Table | UrdfArm, n: int = 40) -> Expected:
    """Where ``arm`` places a marker at its tip at ``n`` random poses."""
    frames = {"world": np.eye(4), "marker": np.eye(4)}
    q = np.random.default_rng(5).uniform(-1.0, 1.0, (n, arm.n))
    return fitted(arm, frames, [Measurements(np.arange(n), q, np.zeros((n, 3)), "m.csv")])


@pytest.mark.parametrize("which", ["table", "urdf chain with a mimic joint"])
def test_the_childs_tip_poses_are_this_processs_to_the_bit(which: str, tmp_path: Path) -> None:
    arm: Table | UrdfArm
    if which == "table":
        arm = load_table("prp")
        text = to_urdf(arm)
    else:
        path = tmp_path / "gripper.urdf"
        path.write_text(GRIPPER)
        arm = load_urdf_arm(path, tip="tip")
        text = GRIPPER
    expected = _expected(arm)
    here = _urdf_tips(text, arm, expected.q)  # no child: this process's Pinocchio
    with start_child():
        assert child_running()
        _ask([(tmp_path / "arm.urdf", text), (tmp_path / "arm.toml", "")], arm, expected)
        there = _asked_tips(text, expected.q)
        assert there is not None  # the child answered
        np.testing.assert_array_equal(there, here)
        assert _asked_tips(text, expected.q[:-1]) is None  # not what was asked
    assert not child_running() and _asked_tips(text, expected.q) is None


def test_a_file_the_child_cannot_read_is_refused_here_as_without_it(tmp_path: Path) -> None:
    table = load_table("prp")
    expected = _expected(table)
    broken = to_urdf(table).replace("<robot", "<robt", 1)
    files = [(tmp_path / "prp.urdf", broken)]
    with pytest.raises(InternalError) as alone:
        check_files(files, table, expected)
    with start_child():
        _ask(files, table, expected)
        assert _asked_tips(broken, expected.q) is None  # the child gives no answer
        with pytest.raises(InternalError) as beside:
            check_files(files, table, expected)
    assert beside.value.message == alone.value.message
    assert alone.value.message.startswith("internal error: Pinocchio cannot read the written")


def test_a_written_file_that_differs_is_caught_with_the_childs_answer(tmp_path: Path) -> None:
    table = load_table("prp")
    expected = _expected(table)
    other = to_urdf(table.with_parameters({"l1": table.params["l1"] + 1e-6}))
    with start_child():
        _ask([(tmp_path / "prp.urdf", other)], table, expected)
        assert _asked_tips(other, expected.q) is not None
        with pytest.raises(InternalError, match=r"the written prp.urdf predicts sample "):
            check_files([(tmp_path / "prp.urdf", other)], table, expected)
        check_files([(tmp_path / "prp.toml", dump_table(table))], table, expected)


def test_the_childs_plot_is_this_processs_to_the_byte() -> None:
    rng = np.random.default_rng(9)
    bins = np.linspace(0.0, 3.2, 50)
    counts = (rng.integers(0, 900, 49), rng.integers(0, 400, 49))
    plot = Plot("ur5 <&>", "huber", 12_345, "mm", np.geomspace(40.0, 2.0, 9), bins, counts,
                (1.23456, 0.4321), 17)  # fmt: skip
    here = draw(plot)
    with start_child():
        ask([("png", plot), ("png", "not a plot")])
        assert answer("png", lambda asked: asked == "not a plot") is None  # it failed there
        there = answer("png", lambda asked: isinstance(asked, Plot))
    assert there == here


def test_the_child_ends_with_its_block_whether_asked_or_not() -> None:
    with start_child():
        running = child._child
        assert running is not None
        process = running._process
        assert process is not None and process.poll() is None  # still importing Pinocchio
    assert process.returncode is not None  # ended (killed: it was never asked)
    with start_child(child=False):
        assert not child_running()


def test_a_child_is_worth_it_for_a_large_file_on_an_idle_processor(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    big, small = tmp_path / "big.csv", tmp_path / "small.csv"
    with open(big, "wb") as file:
        file.truncate(child.CHILD_FROM)
    small.write_bytes(b"q1,x,y,z\n")
    monkeypatch.setattr(child, "core_free", lambda: True)
    assert child.worth_a_child([str(big), None])
    assert not child.worth_a_child([str(small), None])
    assert not child.worth_a_child([str(tmp_path / "missing.csv")])
    monkeypatch.setattr(child, "core_free", lambda: False)
    assert not child.worth_a_child([str(big)])


_PROBE = """
import sys
from robokin.calibration import child
child.CHILD_FROM = 0
child.core_free = lambda: {free}
from robokin.cli import main
status = main(["calibrate", "prp", sys.argv[1], "--out-dir", sys.argv[2], "-q"])
print("status", status, "pinocchio" in sys.modules)
"""


def test_calibrate_with_the_child_writes_what_it_writes_without(tmp_path: Path) -> None:
    """A command whose read-back runs in the child never imports Pinocchio itself (the plot
    it draws where the child is behind), and writes the same files, byte for byte."""
    from robokin.cli import main

    csv = tmp_path / "m.csv"
    assert main(["simulate", "prp", "-n", "200", "--noise", "0.001", "--set", "l1=0.31",
                 "--seed", "3", "-o", str(csv), "-q"]) == 0  # fmt: skip
    written = {}
    for free in (True, False):
        out = tmp_path / "out"
        done = subprocess.run([sys.executable, "-c", _PROBE.format(free=free), str(csv), str(out)],
                              capture_output=True, text=True, timeout=300)  # fmt: skip
        assert done.stdout.splitlines()[-1] == f"status 0 {not free}", done.stderr
        written[free] = {p.name: p.read_bytes() for p in sorted(out.iterdir())}
        for p in out.iterdir():
            p.unlink()
        out.rmdir()
    assert len(written[True]) == 5 and written[True] == written[False]


def _frames_poses(model, base: str, tip: str, ids, followers, q: np.ndarray) -> np.ndarray:
    """T_base_tip by Pinocchio's framesForwardKinematics, every joint set one by one."""
    import pinocchio as pin

    data, x = model.createData(), pin.neutral(model)
    base_id, tip_id = model.getFrameId(base, pin.BODY), model.getFrameId(tip, pin.BODY)
    out = np.empty((len(q), 4, 4))
    for n, values in enumerate(q):
        moved = list(zip(ids, values, strict=True))
        moved += [(j, m * values[k] + c) for j, (k, m, c) in followers.items()]
        for j, value in moved:
            at = model.idx_qs[j]
            if model.nqs[j] == 2:
                x[at : at + 2] = np.cos(value), np.sin(value)
            else:
                x[at] = value
        pin.framesForwardKinematics(model, data, x)
        out[n] = data.oMf[base_id].actInv(data.oMf[tip_id]).homogeneous
    return out


@pytest.mark.parametrize("which", ["ur5", "gripper", "continuous"])
def test_chain_tips_are_pinocchios_frame_placements_to_the_bit(which: str) -> None:
    import pinocchio as pin

    from robokin.calibration.pinocchio_tips import chain_tips, joint_ids, resolve_followers
    from robokin.calibration.readback import _mimics

    text = to_urdf(load_table("ur5")) if which == "ur5" else GRIPPER
    if which == "continuous":
        text = text.replace('name="j1" type="revolute"', 'name="j1" type="continuous"')
    model = pin.buildModelFromXML(text)
    names = None if which == "ur5" else ["j1", "j2"]
    ids = joint_ids(model, names)
    followers = {} if which == "ur5" else resolve_followers(_mimics(text), model, ids)
    base, tip = ("base_link", "tool0") if which == "ur5" else ("base", "tip")
    q = np.random.default_rng(3).uniform(-3.0, 3.0, (300, len(ids)))
    got = chain_tips(model, base, tip, ids, followers, q)
    np.testing.assert_array_equal(got, _frames_poses(model, base, tip, ids, followers, q))
    assert which == "ur5" or followers  # the gripper's finger follows j2


def test_answers_come_one_by_one_in_the_order_asked(tmp_path: Path) -> None:
    table = load_table("prp")
    expected = _expected(table)
    text = to_urdf(table)
    plot = Plot("prp", "linear", 40, "mm", np.array([3.0, 1.0]), np.linspace(0.0, 1.0, 50),
                (np.arange(49), np.arange(49)[::-1]), (0.5, 0.25), 0)  # fmt: skip
    here = _urdf_tips(text, table, expected.q)  # no child: this process's
    with start_child():
        assert child.answered("tips")  # nothing asked: nothing to come
        assert answer("png", lambda asked: True, wait=False) is None
        ask([*urdf_items([(tmp_path / "prp.urdf", text)], table, expected), ("png", plot)])
        assert answer("png", lambda asked: asked is plot) == draw(plot)  # waited for
        assert child.answered("tips")  # asked first, answered first
        tips = answer("tips", lambda asked: asked[0] == text, wait=False)
        np.testing.assert_array_equal(tips, here)


def test_lists_asked_one_after_another_are_answered_in_their_order(tmp_path: Path) -> None:
    """The command asks for the plot as soon as it has it, and for the read-back later: the
    child answers the first list, then reads the second; a child ended while nothing more is
    asked leaves its exchange, and the answers not given are None."""
    table = load_table("prp")
    expected = _expected(table)
    text = to_urdf(table)
    plot = Plot("prp", "linear", 40, "mm", np.array([3.0, 1.0]), np.linspace(0.0, 1.0, 50),
                (np.arange(49), np.arange(49)[::-1]), (0.5, 0.25), 0)  # fmt: skip
    with start_child():
        ask([("png", plot)])
        assert answer("png", lambda asked: asked is plot) == draw(plot)
        ask(urdf_items([(tmp_path / "prp.urdf", text)], table, expected))
        tips = answer("tips", lambda asked: asked[0] == text)
        np.testing.assert_array_equal(tips, _urdf_tips(text, table, expected.q))
        running = child._child
        assert running is not None
        running.close()  # the exchange waits for a third list: it ends
        assert running.answered("png") and running.answered("tips")
        ask([("png", plot)])  # an ended child is asked nothing
        assert answer("png", lambda asked: asked is plot) is not None  # (the first one's)


def test_a_processor_is_free_by_the_tasks_runnable_now_and_the_waits_or_the_minutes_load(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import os

    def load(value: float) -> None:
        monkeypatch.setattr(os, "getloadavg", lambda: (value, 0.0, 0.0))

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    monkeypatch.setattr(child, "_cpu_pressure", lambda: None)  # (below, with it)
    monkeypatch.setattr(child, "_runnable_now", lambda: None)  # the minute's load alone
    load(1.2)
    assert child.core_free()  # this command's own runs and a little more
    load(1.6)
    assert not child.core_free()  # another process busy on the other processor
    monkeypatch.setattr(child, "_runnable_now", lambda: 1)  # this command alone, now
    assert child.core_free()  # the minute's 1.6: the commands run before this one
    load(1.8)
    assert not child.core_free()  # nearly two processors busy over the minute
    monkeypatch.setattr(child, "_runnable_now", lambda: 2)  # another task runs beside it
    load(0.9)
    assert not child.core_free()
    early = child.Child(start=False)
    early._process = object()  # type: ignore[assignment]  # (running: the command's own)
    monkeypatch.setattr(child, "_early", early)
    assert not child.core_free()  # the child started early is one of the tasks now, but
    assert child.worth_a_child([__file__] * 400)  # the command keeps it for a large file
    assert not child.worth_a_child([__file__])  # (a small one: no child is worth it)
    monkeypatch.setattr(child, "_early", None)
    assert not child.worth_a_child([__file__] * 400)
    # where the system says how long tasks waited for a processor, that, not the minute's load
    monkeypatch.setattr(child, "_runnable_now", lambda: 1)
    load(1.9)
    for pressure, free in ((0.0, True), (child.PRESSURE, True), (child.PRESSURE + 0.1, False)):
        monkeypatch.setattr(child, "_cpu_pressure", lambda p=pressure: p)
        assert child.core_free() is free, pressure  # the commands before ran, none waited
    monkeypatch.setattr(child, "_runnable_now", lambda: 2)  # but another task runs now
    monkeypatch.setattr(child, "_cpu_pressure", lambda: 0.0)
    assert not child.core_free()
    monkeypatch.undo()
    running = child._runnable_now()  # this machine's, read
    assert running is None or running >= 1  # (this test runs)
    pressure = child._cpu_pressure()
    assert pressure is None or 0.0 <= pressure <= 100.0
    monkeypatch.setattr(os, "cpu_count", lambda: 1)
    load(0.0)
    assert not child.core_free()  # no other processor

    def unknown() -> tuple[float, float, float]:
        raise OSError("no load average here")

    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    monkeypatch.setattr(os, "getloadavg", unknown)
    assert not child.core_free()


def test_an_early_child_is_taken_by_the_command_or_ended(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    big = tmp_path / "big.csv"
    with open(big, "wb") as file:
        file.truncate(child.CHILD_FROM)
    words = ["calibrate", "ur5", str(big), "--out-dir", str(tmp_path)]
    monkeypatch.setattr(child, "core_free", lambda: True)
    child.start_early(["calibrate", "ur5", str(tmp_path / "missing.csv")])
    assert child._early is None  # no large file named: none
    child.start_early(words)
    early = child._early
    assert early is not None and early.running
    with start_child():  # taken: the same process
        assert child._child is early and child_running()
    assert not early.running and child._early is None
    child.start_early(words)
    early = child._early
    assert early is not None
    process = early._process
    with start_child(child=False):  # not wanted: ended at once
        assert not child_running()
    assert process is not None and process.returncode is not None
    child.start_early(words)
    process = child._early._process if child._early is not None else None
    child.end_early()  # no command took it (an error in the options, --help)
    assert process is not None and process.returncode is not None and child._early is None
    monkeypatch.setattr(child, "core_free", lambda: False)
    child.start_early(words)
    assert child._early is None  # a busy machine: none
