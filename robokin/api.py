"""Any model by one call: a built-in arm's name, a table file or a URDF chain
(docs/python-api.md)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from robokin.errors import TableError

if TYPE_CHECKING:  # imported when a model is loaded, so that ``import robokin`` stays light
    from robokin.model.dh import Table
    from robokin.urdf.arm import UrdfArm


def load(model: str | Path, base: str | None = None, tip: str | None = None) -> Table | UrdfArm:
    """The arm ``model`` names, as every command takes it.

    ``model``: a built-in arm's name (``"ur5"``), the path of a table file (``.toml``), or
    the path of a URDF file (``.urdf``), whose serial chain runs from the link ``base``
    (default: the root) to the link ``tip`` (default: the leaf with the most moving joints,
    ``tool0`` among equals); ``base`` and ``tip`` are for URDF models only.

    Returns a :class:`robokin.Table` for a name or a table file, the URDF's chain (a
    ``robokin.urdf.arm.UrdfArm``) for a URDF; either one goes to ``calibrate``, ``fk_batch``,
    ``plan_poses`` and ``ik``.  Raises :class:`robokin.TableError` (with the file and line)
    for a file that cannot be read or is malformed, an unknown name, or ``base`` or ``tip``
    given with a table.
    """
    from robokin.model.tables import load_table
    from robokin.urdf.arm import load_urdf_arm

    if is_urdf(model):
        return load_urdf_arm(model, base, tip)
    refuse_chain_options(model, base, tip)
    return load_table(model)


def refuse_chain_options(model: str | Path, base: str | None, tip: str | None) -> None:
    """Raise :class:`robokin.TableError` when ``base`` or ``tip`` is given with a table
    ``model`` (they choose a URDF's chain).  A ``model`` that is no table (a missing file, a
    folder, a malformed table) is refused as the table reader refuses it, naming the file,
    rather than called a DH table."""
    option = next((name for name, value in (("base", base), ("tip", tip)) if value is not None),
                  None)  # fmt: skip
    if option is None:
        return
    from robokin.model.tables import load_table

    load_table(model)
    raise TableError(f"{option} is for URDF models; {model} is a DH table", arguments=(option,))


def is_urdf(model: str | Path) -> bool:
    """Whether a MODEL argument names a URDF file (rather than an arm or a table); here,
    beside nothing heavier than the errors, so that ``robokin urdf ARM`` can ask it without
    importing the URDF reader."""
    return str(model).lower().endswith((".urdf", ".xacro"))  # a xacro: "run xacro first"
