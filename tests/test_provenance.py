"""One run's outputs: written only if read back right, described by ``calibration.json``
(version, command, inputs and outputs with SHA-256), one run per folder, and a mixed set
refused by the commands that read a calibration."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

import pytest

import robokin
import robokin.calibration.report.files
import robokin.urdf.arm
from robokin.cli import main
from robokin.errors import OutputSetError
from robokin.io.provenance import LOCK_NAME, _start_time, check_outputs
from robokin.urdf.examples import robots_folder

UR5_URDF = robots_folder() / "ur_description/urdf/ur5_robot.urdf"


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    status = main(list(argv))
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _folder(path: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(path.iterdir())} if path.exists() else {}


@pytest.fixture
def prp_data(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[Path, Path]:
    fit, check = tmp_path / "m.csv", tmp_path / "v.csv"
    for path, seed in ((fit, "3"), (check, "4")):
        argv = ["simulate", "prp", "-n", "60", "--noise", "0.001", "--set", "l1=0.31,l2=0.39"]
        status, _, err = _run(capsys, *argv, "--seed", seed, "-o", str(path))
        assert status == 0, err
    return fit, check


@pytest.fixture
def ur5_data(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> Path:
    csv = tmp_path / "ur5.csv"
    status, _, err = _run(capsys, "simulate", str(UR5_URDF), "-n", "40", "--noise", "0.00001",
                          "--perturb", "placement=0.001,0.001", "--world", "1,0.2,0.3,0,0,0.5",
                          "--marker", "0.03,-0.02,0.08", "--seed", "5", "-o", str(csv))  # fmt: skip
    assert status == 0, err
    return csv


def test_calibration_json_records_version_command_inputs_and_outputs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], prp_data: tuple[Path, Path]
) -> None:
    fit, check = prp_data
    out = tmp_path / "out"
    argv = ["calibrate", "prp", str(fit), "--validate", str(check), "--out-dir", str(out)]
    status, printed, err = _run(capsys, *argv, "--json")
    assert status == 0, err
    data = json.loads((out / "calibration.json").read_text())
    assert printed == (out / "calibration.json").read_text()  # --json prints the file
    assert data["robokin_version"] == metadata.version("robokin")
    assert data["command"] == "robokin " + " ".join([*argv, "--json"])
    model = Path(robokin.__file__).parent / "model" / "arms" / "prp.toml"  # the built-in arm's file
    assert data["inputs"] == {str(model): _sha(model), str(fit): _sha(fit), str(check): _sha(check)}
    others = {p.name for p in out.iterdir()} - {"calibration.json"}
    assert set(data["outputs"]) == others == {
        "prp_calibrated.toml", "prp_calibrated.urdf", "calibration.png",
        "calibration.html"}  # fmt: skip
    for name, digest in data["outputs"].items():
        assert digest == _sha(out / name)
    # written last: no other output is newer
    last = (out / "calibration.json").stat().st_mtime_ns
    assert all((out / name).stat().st_mtime_ns <= last for name in others)
    check_outputs(out / "calibration.json")  # a folder of one run passes


def test_a_mixed_set_is_refused_by_ik_and_view(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], prp_data: tuple[Path, Path]
) -> None:
    fit, check = prp_data
    first, second = tmp_path / "first", tmp_path / "second"
    for out, data in ((first, fit), (second, check)):
        status, _, err = _run(capsys, "calibrate", "prp", str(data), "--out-dir", str(out))
        assert status == 0, err
    frames = first / "calibration.json"
    model = first / "prp_calibrated.toml"
    joints = tmp_path / "joints.csv"
    ik = ["ik", str(model), "--targets", str(check), "--frames", str(frames), "-o", str(joints)]
    assert _run(capsys, *ik)[0] == 0  # one run's folder: fine
    joints.unlink()
    # another run's table put in, as a run killed between two renames would leave it
    own = (first / "prp_calibrated.toml").read_bytes()
    (first / "prp_calibrated.toml").write_bytes((second / "prp_calibrated.toml").read_bytes())
    status, printed, err = _run(capsys, *ik)
    lines = err.strip().splitlines()
    assert status == 2 and printed == "" and len(lines) == 1, err
    assert lines[0] == (
        f"robokin: error: {frames}: prp_calibrated.toml was not written by the run it records"
        " (SHA-256 in outputs): a mixed set of outputs; calibrate again into an empty folder"
    )
    assert not joints.exists()
    html = tmp_path / "view.html"
    view = ["view", "prp", "--csv", str(check), "--frames", str(frames), "--html", str(html)]
    status, _, err = _run(capsys, *view)
    assert status == 2 and len(err.strip().splitlines()) == 1, err
    assert "a mixed set of outputs" in err and not html.exists()
    (first / "prp_calibrated.toml").write_bytes(own)
    (first / "calibration.png").unlink()
    with pytest.raises(OutputSetError, match=r"calibration\.png is missing"):
        check_outputs(frames)


def test_a_calibration_json_without_outputs_is_read_as_before(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], prp_data: tuple[Path, Path]
) -> None:
    fit, check = prp_data
    out = tmp_path / "out"
    assert _run(capsys, "calibrate", "prp", str(fit), "--out-dir", str(out))[0] == 0
    path = out / "calibration.json"
    data = json.loads(path.read_text())
    del data["outputs"]
    path.write_text(json.dumps(data))
    (out / "calibration.png").unlink()  # nothing listed: nothing to compare
    check_outputs(path)
    joints = tmp_path / "joints.csv"
    ik = ["ik", "prp", "--targets", str(check), "--frames", str(path), "-o", str(joints)]
    assert _run(capsys, *ik)[0] == 0


def test_a_live_lock_is_refused_naming_its_process(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], prp_data: tuple[Path, Path]
) -> None:
    fit, _ = prp_data
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("a previous run's file\n")
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        start = _start_time(holder.pid)
        assert start is not None
        (out / LOCK_NAME).write_text(f"{holder.pid} {start}\n")
        before = _folder(out)
        status, printed, err = _run(capsys, "calibrate", "prp", str(fit), "--out-dir", str(out))
    finally:
        holder.kill()
        holder.wait()
    lines = err.strip().splitlines()
    assert status == 2 and printed == "" and len(lines) == 1, err
    assert lines[0] == (
        f"robokin: error: {out}: in use by robokin process {holder.pid}, which is writing its"
        " outputs there: wait for it to end, or give another --out-dir"
    )
    assert _folder(out) == before  # the lock and the old file stay; nothing written


def test_a_stale_lock_is_taken_over_with_a_note(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], prp_data: tuple[Path, Path]
) -> None:
    fit, _ = prp_data
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()  # a run killed without removing its lock
    for pid, start in ((gone.pid, "12345"), (os.getpid(), "1")):  # ended; pid reused
        out = tmp_path / f"out{pid}"
        out.mkdir()
        (out / LOCK_NAME).write_text(f"{pid} {start}\n")
        status, _, err = _run(capsys, "calibrate", "prp", str(fit), "--out-dir", str(out))
        assert status == 0, err
        assert (
            f"robokin: warning: {out}: took over the lock of process {pid}, which ended"
            " without removing it"
        ) in err.splitlines()
        assert not (out / LOCK_NAME).exists()  # released at the end
        assert (out / "calibration.json").exists()


def test_a_writer_that_drops_a_correction_stops_with_status_3_and_writes_nothing(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    ur5_data: Path,
) -> None:
    honest = robokin.urdf.arm.corrected_urdf

    def broken(arm: robokin.urdf.arm.UrdfArm) -> str:
        kept = dict(list(arm.corrections.items())[1:])  # the first joint's correction lost
        return honest(dataclasses.replace(arm, corrections=kept))

    monkeypatch.setattr(robokin.urdf.arm, "corrected_urdf", broken)
    fresh, used = tmp_path / "fresh", tmp_path / "used"
    used.mkdir()
    (used / "calibration.json").write_text("{}\n")  # an earlier run's outputs stay as they are
    (used / "ur5_robot_calibrated.urdf").write_text("<robot/>\n")
    before = _folder(used)
    for out in (fresh, used):
        argv = ["calibrate", str(UR5_URDF), str(ur5_data), "--params", "placement,world,marker"]
        status, printed, err = _run(capsys, *argv, "--out-dir", str(out))
        lines = err.strip().splitlines()
        assert status == 3 and printed == "" and len(lines) == 1, err
        match = re.fullmatch(
            r"robokin: error: internal error: the written ur5_robot_calibrated\.urdf predicts"
            rf" sample (\d+) \({re.escape(str(ur5_data))} line (\d+)\) (\S+) m away from the"
            r" fit; please report",
            lines[0],
        )
        assert match is not None, lines[0]
        assert int(match[2]) == int(match[1]) + 2  # the header, then sample 0 on line 2
        assert float(match[3]) > 1e-4  # the lost correction: about a millimetre
    assert not fresh.exists()
    assert _folder(used) == before
    assert not [p for p in tmp_path.rglob(".*")]  # no temporary file, no lock


def test_a_table_writer_that_loses_a_value_stops_with_status_3(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    prp_data: tuple[Path, Path],
) -> None:
    fit, check = prp_data
    honest = robokin.calibration.report.files.dump_table

    def nominal(table: robokin.calibration.report.files.Table, comment: str | None = None) -> str:
        return honest(table.with_parameters({"l1": 0.3}), comment)  # the fitted l1 lost

    monkeypatch.setattr(robokin.calibration.report.files, "dump_table", nominal)
    out = tmp_path / "out"
    argv = ["calibrate", "prp", str(fit), "--validate", str(check), "--out-dir", str(out)]
    status, _, err = _run(capsys, *argv)
    assert status == 3, err
    assert "internal error: the written prp_calibrated.toml predicts sample" in err
    assert not out.exists()


def test_simulate_truth_is_held_to_the_simulated_points(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    truth, csv = tmp_path / "truth.urdf", tmp_path / "m.csv"
    argv = ["simulate", str(UR5_URDF), "-n", "20", "--noise", "0.001", "--perturb",
            "placement=0.001,0.001", "--truth", str(truth), "-o", str(csv)]  # fmt: skip
    honest = robokin.urdf.arm.corrected_urdf
    monkeypatch.setattr(
        robokin.urdf.arm, "corrected_urdf",
        lambda arm: honest(dataclasses.replace(arm, corrections={})),
    )  # fmt: skip
    status, _, err = _run(capsys, *argv)
    assert status == 3, err
    assert re.fullmatch(
        r"robokin: error: internal error: the written truth\.urdf predicts sample \d+ \S+ m"
        r" away from the simulated points \(before noise\); please report\n",
        err,
    ), err
    assert not truth.exists() and not csv.exists()
    monkeypatch.setattr(robokin.urdf.arm, "corrected_urdf", honest)
    status, _, err = _run(capsys, *argv)
    assert status == 0 and truth.exists() and csv.exists(), err


def test_a_file_hashed_ahead_gives_its_digest_and_a_changed_one_its_new_digest(
    tmp_path: Path,
) -> None:
    from robokin.io import provenance

    path = tmp_path / "big.csv"
    body = b"index,q1,x,y,z\n" + b"0,0.1,0.2,0.3,0.4\n" * (provenance.AHEAD_FROM // 18 + 1)
    path.write_bytes(body)
    provenance.hash_ahead([path, None, tmp_path / "missing.csv"])
    assert provenance.sha256_file(path) == hashlib.sha256(body).hexdigest()
    changed = body + b"1,0.1,0.2,0.3,0.4\n"  # another size: the digest ahead is not used
    path.write_bytes(changed)
    assert provenance.sha256_file(path) == hashlib.sha256(changed).hexdigest()


def test_the_digest_ahead_never_waits_for_its_thread_and_is_right_wherever_it_is_taken(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The thread hashes at the lowest priority, which a busy machine may not run: the
    command takes over from its last block instead of waiting (a thread held back here)."""
    import threading

    from robokin.io import provenance

    body = bytes(range(256)) * (provenance.AHEAD_FROM // 256 + 77)
    expected = hashlib.sha256(body).hexdigest()
    held, waited, policies = threading.Event(), threading.Event(), []
    lowest = provenance.lowest_priority

    def held_back() -> None:
        lowest()
        policies.append(os.getpriority(os.PRIO_PROCESS, 0) if hasattr(os, "getpriority") else None)
        held.wait(30)
        waited.set()

    monkeypatch.setattr(provenance, "lowest_priority", held_back)
    path = tmp_path / "held.csv"
    path.write_bytes(body)
    provenance.hash_ahead([path])
    assert provenance.sha256_file(path) == expected  # nothing hashed by the thread yet
    assert not waited.is_set()  # the digest did not wait for the thread
    held.set()
    if sys.platform.startswith("linux"):
        assert policies == [19]  # the hashing thread's own niceness
    monkeypatch.setattr(provenance, "lowest_priority", lowest)
    monkeypatch.setattr(provenance, "_BLOCK", 4096)
    for k, pause in enumerate((0.0, 0.001, 0.01, 0.05)):  # taken over at some block or after all
        path = tmp_path / f"m{k}.csv"
        path.write_bytes(body)
        provenance.hash_ahead([path])
        time.sleep(pause)
        assert provenance.sha256_file(path) == expected, pause
