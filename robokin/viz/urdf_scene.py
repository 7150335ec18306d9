"""A URDF's serial chain as a view draws it (docs/view.md, "Seeing the arm").

:func:`load_urdf_view` reads the chain from ``base`` to ``tip`` as the other commands do
(:func:`robokin.inverse.arm.arm_from_urdf`: Pinocchio's model of the file, every joint off
the chain held at zero, so the rest of the robot is drawn where it stands) and the file's
visual geometry, its ``package://`` and relative meshes looked for in the file's folder, every
folder above it and example-robot-data's.  Where a mesh is not found, or the file has no
visual, the chain is drawn as cylinders between its joints and spheres on them, and
:attr:`UrdfModel.note` says so.  Every pose here is in the chain's base link, as the rest of
a view's; the drawn model is placed there by ``base_T_root``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from robokin.errors import ViewError
from robokin.model.spatial import Array, transform

if TYPE_CHECKING:
    from robokin.inverse.arm import Arm

LINK_RGBA = (0.93, 0.55, 0.14, 1.0)  # the cylinders' colour when the file's meshes are not used


@dataclass(frozen=True, eq=False)
class UrdfModel:
    """A URDF chain to draw: ``arm`` its Pinocchio model (root: the URDF's root link),
    ``visual`` the geometry drawn, ``note`` why that is cylinders (or None)."""

    name: str
    source: str
    arm: Arm = field(repr=False)
    visual: Any = field(repr=False)  # pinocchio.GeometryModel
    note: str | None = None
    radius: float = 0.02  # [m] the cylinders' radius, and the scale of triads and points

    @property
    def n(self) -> int:
        return self.arm.n

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.arm.joint_names

    @property
    def base_T_root(self) -> Array:
        return np.asarray(np.linalg.inv(self.arm.T_root_base), dtype=float)

    def limits(self) -> tuple[Array, Array]:
        """Lower and upper limits of ``q1 … qN`` [rad, m] (continuous joints: ±π)."""
        return self.arm.lower, self.arm.upper

    def check_q(self, q: ArrayLike) -> Array:
        """``q`` as ``(n,)`` finite floats; raises :class:`ViewError`."""
        try:
            values = np.asarray(q, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ViewError(f"joint values must be numbers, got {q!r}") from None
        if values.size != self.n:
            raise ViewError(
                f"the chain of {self.name} has {self.n} moving joints: expected {self.n}"
                f" joint values, got {values.size}",
                value=values.size,
            )
        if not np.all(np.isfinite(values)):
            raise ViewError(f"joint values must be finite, got {values.tolist()}")
        return values

    def model_q(self, q: Array) -> Array:
        """The drawn model's configuration at ``q``: mimic followers with their leaders."""
        return self.arm.model_q(q)

    def frame_ids(self) -> list[int]:
        """Pinocchio's frames of every moving joint of the chain, then of the tip."""
        model = self.arm.model
        import pinocchio as pin

        joints = [model.getFrameId(model.names[j], pin.JOINT) for j in range(1, model.njoints)]
        return [*joints, model.getFrameId(self.arm.tip, pin.BODY)]

    def placements(self, q: Array) -> list[Array]:
        """Every moving joint's frame and the tip's, and the corners of every visual's box, at
        ``q`` [m, base link] (as 4×4 poses: the corners' rotations are the visuals')."""
        import pinocchio as pin

        model, data = self.arm.model, self.arm.model.createData()
        pin.framesForwardKinematics(model, data, self.model_q(q))
        geometry = pin.GeometryData(self.visual)
        pin.updateGeometryPlacements(model, data, self.visual, geometry)
        out = [self.base_T_root @ data.oMf[i].homogeneous for i in self.frame_ids()]
        for obj, M in zip(self.visual.geometryObjects, geometry.oMg, strict=True):
            T = self.base_T_root @ M.homogeneous
            for corner in _box_corners(obj):
                out.append(T @ transform(translation=corner))
        return out

    def tip_poses(self, Q: Array) -> Array:
        """``(K, 4, 4)`` the tip at each row of ``Q`` [m, base link], by Pinocchio."""
        return np.array([self.base_T_root @ self.arm.tip_pose(q) for q in Q])

    def limit_violations(self, q: Array) -> list[str]:
        """One sentence for each value of ``q`` outside its joint's limits."""
        return outside_limits(self.arm, q)


def _box_corners(obj: Any) -> list[Array]:
    """The 8 corners of a geometry object's box in its own frame [m], scaled as drawn."""
    obj.geometry.computeLocalAABB()
    box = obj.geometry.aabb_local
    lo, hi = np.asarray(box.min_) * obj.meshScale, np.asarray(box.max_) * obj.meshScale
    return [
        np.where(np.array(bits, dtype=bool), hi, lo) for bits in itertools.product((0, 1), repeat=3)
    ]


def outside_limits(arm: Arm, q: ArrayLike) -> list[str]:
    """One sentence for each of the chain's values ``q`` outside its joint's limits."""
    values = np.asarray(q, dtype=float).reshape(-1)
    return [f"{name} = {v:g} outside [{lo:g}, {hi:g}]"
            for name, v, lo, hi in zip(arm.joint_names, values.tolist(), arm.lower.tolist(),
                                       arm.upper.tolist(), strict=True)
            if not lo - 1e-12 <= v <= hi + 1e-12]  # fmt: skip


def load_urdf_view(path: str | Path, base: str | None = None, tip: str | None = None) -> UrdfModel:
    """The chain of a URDF file from ``base`` to ``tip`` (defaults as ``robokin dh``), with
    its visual geometry; raises :class:`robokin.TableError` for a file the chain cannot be
    read from (file and line)."""
    from robokin.inverse.arm import arm_from_urdf

    arm = arm_from_urdf(path, base, tip)
    radius = _radius(arm)
    visual, note = _file_visuals(arm, Path(path))
    if visual is None:
        visual = chain_cylinders(arm, radius)
    return UrdfModel(arm.name, str(path), arm, visual, note, radius)


def package_dirs(path: Path) -> list[str]:
    """Where the file's meshes are looked for: its folder, every folder above it, and the
    folder that holds example-robot-data (whose files name ``package://example-robot-data``)."""
    folders = [path.resolve().parent, *path.resolve().parent.parents]
    try:
        from robokin.urdf.examples import robots_folder

        folders.append(robots_folder().parent.parent)
    except Exception:  # robokin.TableError: example-robot-data is not installed
        pass
    return [str(folder) for folder in folders]


def _file_visuals(arm: Arm, path: Path) -> tuple[Any | None, str | None]:
    """The file's visual geometry on ``arm``'s model, or None and the reason it is not used."""
    import pinocchio as pin

    try:
        visual = pin.buildGeomFromUrdf(
            arm.model, str(path), pin.GeometryType.VISUAL, package_dirs=package_dirs(path)
        )
    except (RuntimeError, ValueError) as exc:  # a mesh not found, or one assimp cannot read
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return None, f"{path}: {reason.rstrip('.')}: drawn as cylinders along the chain"
    if visual.ngeoms == 0:
        return None, f"{path}: no <visual> geometry: drawn as cylinders along the chain"
    return visual, None


def _chain_points(arm: Arm) -> list[tuple[int, Array]]:
    """The chain's stations: the base origin, each moving joint's origin and the tip's, each
    with the joint it moves with and its position in that joint's frame [m]."""
    model = arm.model
    points = [(0, arm.T_root_base[:3, 3])]
    for j in range(1, model.njoints):
        points.append((model.parents[j], model.jointPlacements[j].translation))
        points.append((j, np.zeros(3)))
    points.append((model.njoints - 1, arm.T_last_tip[:3, 3]))
    return points


def _radius(arm: Arm) -> float:
    """5 % of the mean nonzero distance between the chain's successive stations [m]."""
    points = _chain_points(arm)
    lengths = [float(np.linalg.norm(b - a)) for (i, a), (j, b) in itertools.pairwise(points)
               if i == j]  # fmt: skip
    lengths = [v for v in lengths if v > 1e-9]
    mean = sum(lengths) / len(lengths) if lengths else 0.4
    return max(0.005, 0.05 * mean)


def chain_cylinders(arm: Arm, radius: float) -> Any:
    """A ``pinocchio.GeometryModel`` of the chain: a cylinder along each segment between its
    stations (base, joints, tip) and a sphere on each moving joint."""
    import coal  # no stubs: its objects are Any here ([tool.mypy] in pyproject.toml)
    import pinocchio as pin

    objects = []
    points = _chain_points(arm)
    for k, ((i, a), (j, b)) in enumerate(itertools.pairwise(points)):
        length = float(np.linalg.norm(b - a))
        if i != j or length < 1e-9:
            continue
        z = (b - a) / length
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
        x /= np.linalg.norm(x)
        R = np.column_stack([x, np.cross(z, x), z])
        placement = pin.SE3(transform(R, (a + b) / 2))
        objects.append(pin.GeometryObject(f"segment_{k}", i, placement,
                                          coal.Cylinder(radius, length)))  # fmt: skip
    for j in range(1, arm.model.njoints):
        objects.append(pin.GeometryObject(f"joint_{j}", j, pin.SE3.Identity(),
                                          coal.Sphere(1.6 * radius)))  # fmt: skip
    geometry = pin.GeometryModel()
    for obj in objects:
        obj.meshColor = np.array(LINK_RGBA)
        geometry.addGeometryObject(obj)
    return geometry


def visualizer_class() -> type:
    """Pinocchio's ``MeshcatVisualizer`` with Collada meshes drawn as URDF tools draw them.

    three.js's Collada loader turns a ``Z_UP`` file's scene by 90° about x (to its own y-up
    convention), while URDF tools (RViz, Pinocchio, urdfdom) take a mesh's coordinates as they
    are: such a file is sent as ``Y_UP`` (edited with lxml), so its vertices stay where the
    URDF puts them (tests/test_viz_urdf.py measures them in the page)."""
    from pinocchio.visualize import MeshcatVisualizer

    class UrdfMeshcatVisualizer(MeshcatVisualizer):
        def loadMeshFromFile(self, geometry_object: Any) -> Any:  # Pinocchio's name
            obj = super().loadMeshFromFile(geometry_object)
            if isinstance(getattr(obj, "dae_raw", None), str):
                obj.dae_raw = collada_y_up(obj.dae_raw)
            return obj

    return UrdfMeshcatVisualizer


def collada_y_up(text: str) -> str:
    """A Collada file's text with its ``<up_axis>Z_UP</up_axis>`` made ``Y_UP`` (and
    unchanged when it has none, or another)."""
    from lxml import etree

    root = etree.fromstring(text.encode("utf-8"), etree.XMLParser(huge_tree=True))
    up = root.find("{*}asset/{*}up_axis")
    if up is None or (up.text or "").strip() != "Z_UP":
        return text
    up.text = "Y_UP"
    return str(etree.tostring(root, encoding="unicode"))
