"""The Python API's entry points beyond the kinematics: ``robokin.load`` for any model,
``CalibrationResult.write`` for a calibration's files, and ``robokin.__version__``."""

from __future__ import annotations

import ast
import importlib
import importlib.metadata
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import robokin
from robokin.urdf.arm import UrdfArm

ROOT = Path(__file__).resolve().parents[1]
UR10 = Path(__file__).parent / "fixtures/ur10_description.urdf"


def test_version_is_the_installed_packages_and_import_stays_light() -> None:
    assert robokin.__version__ == importlib.metadata.version("robokin")
    code = (
        "import sys, robokin; robokin.__version__; robokin.load;"
        " print(sorted(m for m in ('scipy', 'yaml', 'pinocchio', 'meshcat') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_load_takes_a_name_a_table_file_and_a_urdf() -> None:
    by_name = robokin.load("anthropomorphic")
    by_path = robokin.load(ROOT / "robokin/model/arms/anthropomorphic.toml")
    assert isinstance(by_name, robokin.Table) and by_name == robokin.load_table("anthropomorphic")
    assert by_path.params == by_name.params
    arm = robokin.load(str(UR10), tip="flange")
    assert isinstance(arm, UrdfArm) and arm.n == 6
    # the chain ends where tip says: flange and tool0 differ by a rotation only here
    model = pin.buildModelFromUrdf(str(UR10))
    data = model.createData()
    q = np.array([0.1, -0.7, 0.4, 0.2, -0.3, 0.5])
    pin.framesForwardKinematics(model, data, q)
    flange = data.oMf[model.getFrameId("flange")].homogeneous
    assert np.allclose(arm.tip_poses(q[None])[0], flange, atol=1e-12)


@pytest.mark.parametrize("option", ["base", "tip"])
def test_load_refuses_a_chain_option_with_a_table(option: str) -> None:
    with pytest.raises(robokin.TableError) as caught:
        robokin.load("prp", **{option: "link1"})
    assert caught.value.arguments == (option,)
    assert caught.value.message.startswith(f"{option} is for URDF models")


def test_calibration_result_write_gives_the_files_of_robokin_calibrate(tmp_path: Path) -> None:
    table = robokin.load("anthropomorphic")
    data = ROOT / "data/measurements.csv"
    result = robokin.calibrate(table, robokin.read_measurements(data, table))
    written = result.write(tmp_path / "out", data=data)
    names = sorted(p.name for p in written)
    assert names == sorted(["anthropomorphic_calibrated.toml", "anthropomorphic_calibrated.urdf",
                            "calibration.json", "calibration.png", "calibration.html"])  # fmt: skip
    written_json = json.loads((tmp_path / "out/calibration.json").read_text())
    provenance = {k: written_json.pop(k) for k in ("robokin_version", "command", "inputs",
                                                   "outputs")}  # fmt: skip
    assert written_json == json.loads(json.dumps(result.to_dict()))
    assert str(data) in provenance["inputs"] and "calibration.html" in provenance["outputs"]
    again = robokin.load(tmp_path / "out/anthropomorphic_calibrated.toml")
    q = [0.3, 0.5, -0.4]
    assert np.allclose(robokin.fk(again, q), robokin.fk(result.table, q), atol=1e-12)
    assert not np.allclose(robokin.fk(table, q), robokin.fk(result.table, q), atol=1e-6)
    clash = tmp_path / "clash"  # an output that is the run's input is refused
    clash.mkdir()
    (clash / "calibration.json").write_text("index,q1,q2,q3,x,y,z\n")
    with pytest.raises(robokin.CalibrationError, match="is also an input"):
        result.write(clash, data=clash / "calibration.json")


def _type_checking_imports() -> dict[str, str]:
    """Name -> module of the ``if TYPE_CHECKING:`` block of ``robokin/__init__.py``."""
    tree = ast.parse((ROOT / "robokin/__init__.py").read_text(encoding="utf-8"))
    blocks = [
        node
        for node in tree.body
        if isinstance(node, ast.If) and ast.unparse(node.test) == "TYPE_CHECKING"
    ]
    assert len(blocks) == 1
    names: dict[str, str] = {}
    for node in blocks[0].body:
        if isinstance(node, ast.ImportFrom):
            for alias in node.names:
                assert alias.asname == alias.name, f"{alias.name}: import it as itself"
                assert alias.name not in names, f"{alias.name} imported twice"
                names[alias.name] = str(node.module)
    return names


def test_all_the_typed_imports_and_the_lazy_exports_name_the_same_api() -> None:
    typed = _type_checking_imports()
    assert typed == robokin._EXPORTS  # the same names, each from the same module
    assert robokin.__all__ == sorted(typed) == sorted(dir(robokin))
    for name, module in typed.items():  # and each is what the module defines
        assert getattr(robokin, name) is getattr(importlib.import_module(module), name)
