"""Real robots' URDFs that ship offline with the ``example-robot-data`` package (a dependency
of robokin), by short name: ``robokin dh --example ur5`` reads the UR5's vendor URDF."""

from __future__ import annotations

from importlib import metadata
from pathlib import Path

from robokin.errors import TableError

# name -> (path below example-robot-data's robots folder, default tip link or None for
# robokin dh's own choice): the serial arms of the package
EXAMPLE_ROBOTS: dict[str, tuple[str, str | None]] = {
    "kinova": ("kinova_description/robots/kinova.urdf", "j2s6s200_end_effector"),
    "panda": ("panda_description/urdf/panda.urdf", "panda_link8"),  # the flange
    "so100": ("so_arm_description/urdf/so100.urdf", None),
    "talos_left_arm": ("talos_data/robots/talos_left_arm.urdf", None),
    "ur3": ("ur_description/urdf/ur3_robot.urdf", None),
    "ur5": ("ur_description/urdf/ur5_robot.urdf", None),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", None),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", None),
    "z1": ("z1_description/urdf/z1.urdf", None),
}


def robots_folder() -> Path:
    """example-robot-data's ``robots`` folder; raises :class:`TableError` when it is missing."""
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        raise TableError(
            "the example robots come with the example-robot-data package, which is not"
            " installed: pip install 'robokin[examples]'"
        ) from None
    folder = Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))
    if not folder.is_dir():
        raise TableError(f"example-robot-data is installed but has no robots folder ({folder})")
    return folder


def example_path(name: str) -> tuple[Path, str | None]:
    """The URDF of an example robot by its short name, and its default tip link."""
    if name not in EXAMPLE_ROBOTS:
        raise TableError(
            f"no example robot {name!r} (examples: {', '.join(EXAMPLE_ROBOTS)})", value=name
        )
    relative, tip = EXAMPLE_ROBOTS[name]
    return robots_folder() / relative, tip
