"""Regression tests of the fault classes a fuzz pass of the command line found (a traceback
from a robust fit's scale, a header's trailing comma blamed on line 2, table errors not
located in every command), and of a full or read-only output folder.

Each runs the real command line (``robokin.cli.main``) and checks the contract of the
README: exit status 2, one stderr line ``robokin: error: FILE:LINE: …``, nothing written.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import uuid
from collections.abc import Iterator
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from robokin.cli import main

DATA = Path(__file__).resolve().parents[1] / "data"
MEASUREMENTS = DATA / "measurements.csv"
PRP = (resources.files("robokin") / "model" / "arms" / "prp.toml").read_text()


def run(capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, str, str]:
    status = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return status, out, err


def one_error(err: str) -> str:
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("robokin: error: "), err
    assert "Traceback" not in err
    return lines[0].removeprefix("robokin: error: ")


# --- a robust fit's scale -------------------------------------------------------------------


@pytest.mark.parametrize("loss", ["huber", "soft_l1"])
def test_a_robust_scale_too_small_to_stay_finite_is_one_line(capsys, tmp_path, loss) -> None:
    out = tmp_path / "out"
    status, _, err = run(capsys, "calibrate", "anthropomorphic", MEASUREMENTS,
                         "--loss", loss, "--f-scale", "1e-300", "--out-dir", out)  # fmt: skip
    assert status == 2
    message = one_error(err)
    assert message.startswith("--f-scale 1e-300 m is too small"), message
    assert not out.exists() or not any(out.iterdir())


def test_a_small_but_workable_robust_scale_still_fits(capsys, tmp_path) -> None:
    # the refusal is about numbers that overflow, not about small scales as such
    out = tmp_path / "out"
    status, _, err = run(capsys, "calibrate", "anthropomorphic", MEASUREMENTS,
                         "--loss", "huber", "--f-scale", "1e-6", "--out-dir", out)  # fmt: skip
    assert status == 0, err
    assert (out / "calibration.json").exists()


# --- a header's trailing comma --------------------------------------------------------------


def _with_header_comma(source: Path, target: Path, rows: int = 30) -> Path:
    lines = source.read_text().splitlines()
    target.write_text("\n".join([lines[0] + ",", *lines[1 : rows + 1]]) + "\n")
    return target


def test_a_trailing_comma_on_the_header_is_blamed_on_line_1(capsys, tmp_path) -> None:
    bad = _with_header_comma(MEASUREMENTS, tmp_path / "m.csv")
    status, _, err = run(capsys, "calibrate", "anthropomorphic", bad, "--out-dir",
                         tmp_path / "out")  # fmt: skip
    assert status == 2
    assert one_error(err).startswith(f"{bad}:1: the header ends with a comma"), err
    assert not (tmp_path / "out").exists()


def test_a_trailing_comma_on_every_line_is_a_consistent_file(capsys, tmp_path) -> None:
    lines = MEASUREMENTS.read_text().splitlines()[:31]
    file = tmp_path / "m.csv"
    file.write_text("\n".join(line + "," for line in lines) + "\n")
    status, _, err = run(capsys, "calibrate", "anthropomorphic", file, "--out-dir",
                         tmp_path / "out")  # fmt: skip
    assert status == 0, err


def test_a_short_row_after_good_ones_is_still_blamed_on_the_row(capsys, tmp_path) -> None:
    lines = MEASUREMENTS.read_text().splitlines()[:31]
    lines[0] += ","
    lines[1:] = [line + "," for line in lines[1:]]
    lines[5] = lines[5].removesuffix(",")  # line 6 has one cell fewer than the others
    file = tmp_path / "m.csv"
    file.write_text("\n".join(lines) + "\n")
    status, _, err = run(capsys, "calibrate", "anthropomorphic", file, "--out-dir",
                         tmp_path / "out")  # fmt: skip
    assert status == 2
    assert one_error(err).startswith(f"{file}:6: ragged row"), err


def test_pose_and_target_files_blame_a_header_comma_on_its_line(capsys, tmp_path) -> None:
    poses = tmp_path / "poses.csv"
    poses.write_text("# planned\nindex,q1,q2,q3,\n0,0.1,0.2,0.3\n1,0.2,0.3,0.4\n")
    status, _, err = run(capsys, "simulate", "anthropomorphic", "--poses", poses, "--noise",
                         "0", "-o", tmp_path / "sim.csv")  # fmt: skip
    assert status == 2
    assert one_error(err).startswith(f"{poses}:2: the header ends with a comma"), err
    targets = tmp_path / "targets.csv"
    targets.write_text("x,y,z,\n1.0,1.0,1.0\n")
    status, _, err = run(capsys, "ik", "anthropomorphic", "--targets", targets, "-o",
                         tmp_path / "joints.csv")  # fmt: skip
    assert status == 2
    assert one_error(err).startswith(f"{targets}:1: the header ends with a comma"), err
    assert not (tmp_path / "sim.csv").exists() and not (tmp_path / "joints.csv").exists()


# --- table errors are located in every command that reads a table ---------------------------

# (text replaced in prp.toml, what replaces it, the line the error must name)
_FIRST_A = 'a = "sqrt(l1**2 + l2**2)"'
TABLE_FAULTS = [
    ("l1 = 0.3", 'l1 = "x"', None),  # a parameter that is not a number
    (_FIRST_A, 'a = "2*"', None),  # an expression cut short
    (_FIRST_A, 'a = "l9"', None),  # an unknown name
    (_FIRST_A, 'a = "1/0"', None),  # a division by zero
    (_FIRST_A, 'a = "sqrt(-1)"', None),  # outside a function's domain
    (_FIRST_A, "a = 1e400", None),  # a number that is not finite
    (_FIRST_A, 'a = "l1*1e308*10"', None),  # an expression that overflows
    (_FIRST_A, "a = true", None),  # a value of the wrong type
    ('theta = "atan(l1 / l2)"', 'theta = "asin(2)"', None),  # an offset outside the domain
    ("limits = [0.0, 1.0]", "limits = [1.0, 0.0]", None),  # inverted limits
    ("limits = [0.0, 1.0]", 'limits = [0.0, "q"]', None),  # a limit that is a bad name
    ('type = "prismatic"', 'type = "rev"', None),  # an unknown joint type
    ('name = "prp"', 'name = "a\\tb"', None),  # a name with a tab in it
]


def _line_of(text: str, needle: str) -> int:
    return next(k for k, line in enumerate(text.splitlines(), 1) if needle in line)


@pytest.mark.parametrize(("old", "new", "line"), TABLE_FAULTS)
def test_table_errors_name_the_same_line_in_every_command(capsys, tmp_path, old, new,
                                                          line) -> None:  # fmt: skip
    assert old in PRP
    text = PRP.replace(old, new, 1)
    table = tmp_path / "prp.toml"
    table.write_text(text)
    expected_line = line or _line_of(text, new)
    out = tmp_path / "out"
    out.mkdir()
    commands = {
        "urdf": ["urdf", table, "-o", out / "a.urdf"],
        "fk": ["fk", table, "0.1", "0.1", "0.1"],
        "convert": ["convert", table, "--to", "modified", "-o", out / "c.toml"],
        "view": ["view", table, "--html", out / "v.html"],
    }
    messages = {}
    for name, argv in commands.items():
        status, _, err = run(capsys, *argv)
        assert status == 2, (name, err)
        messages[name] = one_error(err)
        assert messages[name].startswith(f"{table}:{expected_line}: "), (name, err)
    assert len(set(messages.values())) == 1, messages  # one message, whichever command
    assert list(out.iterdir()) == []


def test_a_byte_that_is_not_utf8_is_located_in_tables_and_csvs(capsys, tmp_path) -> None:
    table = tmp_path / "prp.toml"
    table.write_bytes(PRP.replace("# ", "# caf\xe9 ", 1).encode("latin-1"))
    status, _, err = run(capsys, "convert", table, "--to", "modified")
    assert status == 2
    line = _line_of(PRP, "# ")
    assert one_error(err) == f"{table}:{line}: not a UTF-8 text file (byte 0xe9 is not UTF-8)"
    csv = tmp_path / "m.csv"
    csv.write_bytes(b"q1,q2,q3,x,y,z\n0,0,0,1,1,1\n0,0,0,1,\xff,1\n")
    status, _, err = run(capsys, "calibrate", "anthropomorphic", csv, "--out-dir",
                         tmp_path / "out")  # fmt: skip
    assert status == 2
    assert one_error(err) == f"{csv}:3: not a UTF-8 text file (byte 0xff is not UTF-8)"


# --- a full disk and a read-only output folder -----------------------------------------------


@contextlib.contextmanager
def _small_filesystem(tmp_path: Path, options: str) -> Iterator[Path | None]:
    """A tmpfs mounted with ``options`` (root only), or None where mounting is not allowed."""
    where = tmp_path / f"fs-{uuid.uuid4().hex[:8]}"
    where.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)],
                          capture_output=True, check=False)  # fmt: skip
    if done.returncode != 0:
        yield None
        return
    try:
        yield where
    finally:
        subprocess.run(["umount", str(where)], capture_output=True, check=False)


def _fill(where: Path) -> None:
    """Fill a file system to the last byte (on the real disk of the fallback: nothing)."""
    if where.stat().st_dev == Path(__file__).stat().st_dev or where == Path("/tmp"):
        return
    with contextlib.suppress(OSError), open(where / "filler", "wb") as f:
        while True:
            f.write(b"\0" * 4096)
            f.flush()


def _refuse_temporary_files(monkeypatch: pytest.MonkeyPatch, errno: int, text: str) -> None:
    """Where no file system can be mounted: the OS error at the same call, the temporary
    file's creation."""

    def refuse(*args: object, **kwargs: object) -> tuple[int, str]:
        raise OSError(errno, text)

    monkeypatch.setattr("robokin.io.files.tempfile.mkstemp", refuse)


def test_a_full_disk_leaves_a_one_line_error_and_nothing_partial(capsys, tmp_path,
                                                                 monkeypatch) -> None:  # fmt: skip
    with _small_filesystem(tmp_path, "size=256k") as disk:
        if disk is None:
            disk = tmp_path
            _refuse_temporary_files(monkeypatch, 28, "No space left on device")
        out = disk / "out"
        out.mkdir()
        (out / "calibration.json").write_text("{}")  # an earlier run's file stays as it was
        _fill(disk)
        before = {p.name: p.read_bytes() for p in out.iterdir()}
        status, _, err = run(capsys, "calibrate", "anthropomorphic", MEASUREMENTS, "--out-dir",
                             out)  # fmt: skip
        assert status == 2
        message = one_error(err)
        assert "cannot write" in message and "No space left" in message, message
        assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # nothing partial


def test_a_read_only_output_folder_is_a_one_line_error(capsys, tmp_path, monkeypatch) -> None:
    with _small_filesystem(tmp_path, "size=256k") as disk:
        if disk is None:
            disk = tmp_path
            _refuse_temporary_files(monkeypatch, 30, "Read-only file system")
        (disk / "out").mkdir()
        if disk is not tmp_path:
            subprocess.run(["mount", "-o", "remount,ro", str(disk)], check=True)
        status, _, err = run(capsys, "calibrate", "anthropomorphic", MEASUREMENTS, "--out-dir",
                             disk / "out")  # fmt: skip
        assert status == 2
        message = one_error(err)
        assert "Read-only file system" in message, message
        assert list((disk / "out").iterdir()) == []


def test_the_measurements_are_what_these_tests_think() -> None:
    # the tests above cut the shipped file: it must stay an anthropomorphic file
    header = MEASUREMENTS.read_text().splitlines()[0].split(",")
    assert header == ["index", "q1", "q2", "q3", "x", "y", "z"]
    assert np.loadtxt(MEASUREMENTS, delimiter=",", skiprows=1).shape[0] > 100


# --- unexpanded xacro -------------------------------------------------------------------------

_XACRO_ROBOT = """<?xml version="1.0"?>
<robot name="r" xmlns:xacro="http://www.ros.org/wiki/xacro">
  {property}
  <link name="base_link"/>
  <link name="l1"/>
  <joint name="j1" type="revolute">
    <parent link="base_link"/>
    <child link="l1"/>
    <origin xyz="0 0 {z}" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
</robot>
"""


@pytest.mark.parametrize(
    ("text", "line", "shown"),
    [
        (_XACRO_ROBOT.format(property='<xacro:property name="l" value="0.5"/>', z="${l}"), 3,
         "(<xacro:property>)"),
        (_XACRO_ROBOT.format(property="", z="${l}"), 9, "('0 0 ${l}')"),
        (_XACRO_ROBOT.format(property="", z="$(arg height)"), 9, "('0 0 $(arg height)')"),
        ('<robot name="r"><xacro:macro name="m"/><link name="a"/></robot>', 1, "malformed XML"),
    ],
)  # fmt: skip
def test_an_unexpanded_xacro_file_says_run_xacro_first(capsys, tmp_path, text, line,
                                                       shown) -> None:  # fmt: skip
    urdf = tmp_path / "robot.urdf"
    urdf.write_text(text)
    simulate = ["simulate", urdf, "-n", "5", "--noise", "0", "-o", tmp_path / "s.csv"]
    for argv in (["dh", urdf, "-o", tmp_path / "t.toml"], simulate):
        status, _, err = run(capsys, *argv)
        assert status == 2
        message = one_error(err)
        assert message.startswith(f"{urdf}:{line}: "), message
        assert shown in message and message.endswith("run xacro first (xacro ROBOT.urdf.xacro"
                                                     " > ROBOT.urdf)"), message  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["robot.urdf"]


def test_an_expanded_file_with_a_dollar_elsewhere_is_read(capsys, tmp_path) -> None:
    # only values with ${…} or $(…) are xacro's: a $ in a comment or a name is not
    text = _XACRO_ROBOT.format(property="<!-- costs $5 -->", z="0.5").replace('"r"', '"r$"')
    urdf = tmp_path / "robot.urdf"
    urdf.write_text(text)
    status, out, err = run(capsys, "dh", urdf)
    assert status == 0, err
    assert "j1" in out or "[[joints]]" in out


# --- a URDF joint whose lower limit is above its upper one ----------------------------------

_INVERTED = _XACRO_ROBOT.format(property="", z="0.3").replace(
    'lower="-1" upper="1"', 'lower="1.5" upper="-0.5"'
)


def test_simulate_and_poses_refuse_inverted_limits_at_the_joint(capsys, tmp_path) -> None:
    # a pybullet_data file has such a joint: numpy's sampler raised "high - low < 0"
    urdf = tmp_path / "robot.urdf"
    urdf.write_text(_INVERTED)
    simulate = ["simulate", urdf, "-n", "5", "--noise", "0", "-o", tmp_path / "s.csv"]
    poses = ["poses", urdf, "-n", "3", "--params", "placement", "-o", tmp_path / "p.csv"]
    for argv in (simulate, poses):
        status, _, err = run(capsys, *argv)
        assert status == 2, err
        assert one_error(err) == (
            f"{urdf}:6: joint j1: its lower limit 1.5 is above its upper limit -0.5, so no"
            " pose lies within them; correct its <limit>"
        )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["robot.urdf"]


def test_inverted_limits_do_not_stop_given_poses_or_dh(capsys, tmp_path) -> None:
    # only drawing poses needs the limits in order: given poses are simulated, and dh says
    # what it wrote instead
    urdf, poses = tmp_path / "robot.urdf", tmp_path / "q.csv"
    urdf.write_text(_INVERTED)
    poses.write_text("index,j1\n0,0.1\n1,0.2\n")
    status, _, err = run(capsys, "simulate", urdf, "--poses", poses, "--noise", "0",
                         "-o", tmp_path / "s.csv")  # fmt: skip
    assert status == 0, err
    assert len((tmp_path / "s.csv").read_text().splitlines()) == 3
    status, out, err = run(capsys, "dh", urdf)
    assert "[[joints]]" in out
    assert status == 0, err
    assert "j1 has no usable limits: wrote [-pi, pi]" in err


# --- a URDF urdfdom refuses, a kinematics file with a control character ----------------------

_NO_K_VELOCITY = _XACRO_ROBOT.format(property="", z="0.3").replace(
    "  </joint>", '    <safety_controller soft_lower_limit="-0.5" soft_upper_limit="0.5"/>\n'
    "  </joint>"
)  # fmt: skip


def test_a_urdf_urdfdom_refuses_is_one_line_with_its_reason(capfd, tmp_path) -> None:
    # robokin's reader passes it; the read-back by Pinocchio failed and was reported as an
    # internal error (exit 3), after urdfdom's own six lines on the process's stderr
    urdf, csv = tmp_path / "robot.urdf", tmp_path / "m.csv"
    urdf.write_text(_NO_K_VELOCITY)
    csv.write_text("index,j1,x,y,z\n" + "".join(f"{k},{k / 10},0,0,0.3\n" for k in range(9)))
    truth = ["simulate", urdf, "-n", "9", "--noise", "0", "--perturb", "placement=0.001,0.001",
             "--truth", tmp_path / "t.urdf", "-o", tmp_path / "s.csv"]  # fmt: skip
    calibrate = ["calibrate", urdf, csv, "--params", "placement", "--out-dir", tmp_path / "o"]
    for argv in (truth, calibrate):
        status, _, err = run(capfd, *argv)  # capfd: what urdfdom prints on descriptor 2 too
        assert status == 2, err
        assert one_error(err) == f"{urdf}: urdfdom (Pinocchio) cannot read it: joint safety:" \
                                 " no k_velocity"  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.csv", "robot.urdf"]


def test_a_kinematics_file_with_a_control_character_is_located(capsys, tmp_path) -> None:
    # PyYAML's reader refuses it before parsing, with a two-line message and no line
    from robokin.urdf.examples import robots_folder

    yaml = tmp_path / "k.yaml"
    yaml.write_bytes(b"kinematics:\n  shoulder:\n    x: 0.1\x1f\n")
    urdf = robots_folder() / "ur_description/urdf/ur5_robot.urdf"
    status, _, err = run(capsys, "urdf", urdf, "--ur-kinematics", yaml, "-o", tmp_path / "u.urdf")
    assert status == 2
    assert one_error(err) == f"{yaml}:3: not YAML: character U+001F: special characters are" \
                             " not allowed"  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["k.yaml"]


# --- a mimic follower's offset in auto and in the prior ----------------------------------------

_MIMIC = """<?xml version="1.0"?>
<robot name="r">
  <link name="base_link"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="tool0"/>
  <joint name="j1" type="revolute"><parent link="base_link"/><child link="l1"/>
    <origin xyz="0 0 0.3"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0.1 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/><mimic joint="j1"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.4 0 0" rpy="0 0 0.2"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="flange" type="fixed"><parent link="l3"/><child link="tool0"/>
    <origin xyz="0.3 0 0.05" rpy="0 0.3 0"/></joint>
</robot>
"""


@pytest.mark.parametrize("options", [[], ["--params", "placement,world,marker", "--prior",
                                           "length=0.001,angle=0.001"]])  # fmt: skip
def test_a_mimic_followers_offset_is_fitted_by_auto_and_the_prior(capsys, tmp_path,
                                                                  options) -> None:  # fmt: skip
    # the follower's offset is a placement parameter, but it is not a variable of the chain:
    # looking its type up among the variables raised "ValueError: 'j2' is not in list"
    urdf, csv, out = tmp_path / "r.urdf", tmp_path / "m.csv", tmp_path / "out"
    urdf.write_text(_MIMIC)
    status, _, err = run(capsys, "simulate", urdf, "-n", "25", "--noise", "0.0001",
                         "--perturb", "placement=0.001,0.001", "--world",
                         "1,0.3,0.2,0.1,-0.2,0.5", "--marker", "0.02,-0.01,0.05",
                         "-o", csv)  # fmt: skip
    assert status == 0, err
    status, _, err = run(capsys, "calibrate", urdf, csv, *options, "--out-dir", out)
    assert status == 0, err
    report = json.loads((out / "calibration.json").read_text())
    assert report["mse_after"] < 1e-7  # the 0.1 mm noise per axis, not a failed fit
    if not options:  # auto: the placement candidates were fitted and scored
        scored = {c["label"]: c["cv_rms"] for c in report["selection"]["candidates"]}
        assert scored["+placement"] > 0 and scored["+placement, prior"] > 0, scored


def test_a_follower_of_a_follower_is_read_back_as_it_was_fitted(capsys, tmp_path) -> None:
    # j3 mimics j1, which mimics j2: the read-back left j3 at zero, the written file then
    # "missed" the fit by 0.67 m and a sound calibration ended as an internal error (exit 3)
    text = _MIMIC.replace('<mimic joint="j1"/>', "").replace(
        '<axis xyz="0 0 1"/>\n    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>',
        '<axis xyz="0 0 1"/>\n    <limit lower="-3" upper="3" effort="1" velocity="1"/>'
        '<mimic joint="j2" multiplier="-1" offset="0.1"/></joint>', 1,
    ).replace('velocity="1"/></joint>\n  <joint name="flange"',
              'velocity="1"/><mimic joint="j1"/></joint>\n  <joint name="flange"')  # fmt: skip
    assert text.count("<mimic") == 2
    urdf, csv, out = tmp_path / "r.urdf", tmp_path / "m.csv", tmp_path / "out"
    urdf.write_text(text)
    status, _, err = run(capsys, "simulate", urdf, "-n", "25", "--noise", "0.0001",
                         "--perturb", "placement=0.001,0.001", "--world",
                         "1,0.3,0.2,0.1,-0.2,0.5", "--marker", "0.02,-0.01,0.05",
                         "--truth", tmp_path / "truth.urdf", "-o", csv)  # fmt: skip
    assert status == 0, err
    status, _, err = run(capsys, "calibrate", urdf, csv, "--params", "placement,world,marker",
                         "--out-dir", out)  # fmt: skip
    assert status == 0, err
    assert json.loads((out / "calibration.json").read_text())["mse_after"] < 1e-7


@pytest.mark.parametrize(("attribute", "shown"), [
    ('multiplier="nan"', "multiplier nan"),
    ('multiplier="1e300"', "multiplier 1e+300"),
    ('offset="-1001"', "offset -1001.0"),
])  # fmt: skip
def test_a_mimic_multiplier_beyond_1000_is_refused_at_its_joint(capsys, tmp_path, attribute,
                                                                 shown) -> None:  # fmt: skip
    # nan: Pinocchio refuses it; robokin's reader took it, and simulate blamed "the noise".
    # 1e300: the follower's angle is known to no digit, and the truth file's read-back
    # "missed" the simulated points by 9 cm (an internal error, exit 3)
    urdf = tmp_path / "r.urdf"
    urdf.write_text(_MIMIC.replace('<mimic joint="j1"/>', f'<mimic joint="j1" {attribute}/>'))
    for argv in (["simulate", urdf, "-n", "5", "--noise", "0", "-o", tmp_path / "m.csv"],
                 ["dh", urdf, "-o", tmp_path / "t.toml"]):  # fmt: skip
        status, _, err = run(capsys, *argv)
        assert status == 2
        assert one_error(err) == f"{urdf}:7: joint 'j2': its <mimic> {shown} is not a number" \
                                 " within ±1000"  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.urdf"]


def test_a_mimic_multiplier_of_1000_is_calibrated(capsys, tmp_path) -> None:
    # the bound refuses nonsense, not gear ratios
    urdf, csv = tmp_path / "r.urdf", tmp_path / "m.csv"
    urdf.write_text(_MIMIC.replace('<mimic joint="j1"/>', '<mimic joint="j1" multiplier="-1000"/>'))
    status, _, err = run(capsys, "simulate", urdf, "-n", "30", "--noise", "0", "--perturb",
                         "placement=0.001,0.001", "--truth", tmp_path / "t.urdf",
                         "-o", csv)  # fmt: skip
    assert status == 0, err
