"""Drawing a :class:`robokin.viz.scene.Scene` into a meshcat viewer with Pinocchio's
``MeshcatVisualizer``: the arm (and its ghost), the measured points with their residuals and
the current sample's ring, the DH frames or a URDF chain's joint frames as triads, the camera
and grid framed to the scene, and the steps as a meshcat animation.  meshcat is imported only
inside the functions that draw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robokin.model.spatial import Array, IntArray, transform
from robokin.viz.scene import (
    Drawable,
    Framing,
    Scene,
    arm_radius,
    camera_axes,
    framing,
    grid_lines,
    model_q,
    point_size,
    ring_radii,
)
from robokin.viz.server import Server, import_meshcat
from robokin.viz.urdf_scene import UrdfModel, visualizer_class

GHOST_RGBA = (0.05, 0.70, 0.80, 0.22)
# The ghost is drawn 35 % thicker (and 4 % longer) than the arm so that the two never share a
# surface (coincident faces flicker) and the solid arm shows through the translucent sleeve.
GHOST_SCALE = (1.35, 1.35, 1.04)
POINT_RGB = (0.10, 0.25, 0.75)
RESIDUAL_RGB = (0.85, 0.10, 0.10)
MARKER_RGB = (0.10, 0.80, 0.25)  # the current sample: an opaque sphere in a ring
GRID_RGB = 0x9A9FA8
BACKGROUND = ([0.965, 0.97, 0.98], [0.77, 0.80, 0.84])  # top, bottom RGB [0-1]
_DISCRETE = 2300  # THREE.InterpolateDiscrete: an animation step holds its pose until the next


def _hex(rgb: tuple[float, ...]) -> int:
    return int(rgb[0] * 255) << 16 | int(rgb[1] * 255) << 8 | int(rgb[2] * 255)


@dataclass
class View:
    """A scene drawn into a meshcat viewer; :meth:`step` shows one configuration."""

    viewer: Any  # meshcat.Visualizer
    arm: Any  # pinocchio.visualize.MeshcatVisualizer of the solid arm
    ghost: Any | None
    scene: Scene
    server: Server | None = field(default=None, repr=False)
    _drawn_points: Array | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self._drawn_points = self.scene.drawn_points()

    @property
    def url(self) -> str:
        return self.viewer.url()

    def step(self, k: int) -> None:
        """Show configuration ``k`` (0-based) of the scene."""
        self.display(self.viewer, k)

    def display(self, viewer: Any, k: int) -> None:
        """Place the arms (and the current sample) of step ``k`` into ``viewer`` (the viewer,
        or an animation's frame)."""
        q = self.scene.configurations[k]
        for viz, arm in ((self.arm, self.scene.drawn_table()), (self.ghost, self.scene.nominal)):
            if viz is not None and arm is not None:
                viz.viewer = viewer  # an animation's frame: the placements become its keys
                viz.display(model_q(arm, q))
                viz.viewer = self.viewer
        if self._drawn_points is not None:  # the scene has measured points
            viewer["robokin/current"].set_transform(transform(translation=self._drawn_points[k]))

    def close(self) -> None:
        """Stop the server that :func:`show` started, if any."""
        if self.server is not None:
            self.server.close()


def _load_arm(viewer: Any, arm: Drawable, root: str, ghost: bool) -> Any:
    """Pinocchio's ``MeshcatVisualizer`` of ``arm`` under the node ``root``: a table's
    regenerated URDF, or a URDF chain's own model and visuals placed in its base link."""
    import pinocchio as pin
    from pinocchio.visualize import MeshcatVisualizer

    if isinstance(arm, UrdfModel):
        model, visual = arm.arm.model, arm.visual.copy()
        for geometry in visual.geometryObjects if ghost else ():
            geometry.overrideMaterial = True  # meshes too take the ghost's colour
    else:
        from robokin.kinematics.reference import build_model
        from robokin.urdf.write import to_urdf

        model = build_model(arm)
        visual = pin.buildGeomFromUrdfString(model, to_urdf(arm), pin.GeometryType.VISUAL)
        # a mesh scaled about its own origin would leave the arm: only tables' cylinders grow
        for geometry in visual.geometryObjects if ghost else ():
            geometry.meshScale = np.array(GHOST_SCALE)
    kind = visualizer_class() if isinstance(arm, UrdfModel) else MeshcatVisualizer
    viz = kind(model, None, visual)
    viz.initViewer(viewer=viewer)
    viz.loadViewerModel(rootNodeName=root, visual_color=GHOST_RGBA if ghost else None)
    if isinstance(arm, UrdfModel):
        viewer[root].set_transform(arm.base_T_root)
    return viz


def _draw_points(viewer: Any, scene: Scene) -> None:
    import meshcat.geometry as mg

    points = scene.drawn_points()
    assert points is not None  # callers check
    size = point_size(scene)
    for k, x in enumerate(points):
        node = viewer[f"robokin/points/{k}"]
        node.set_object(mg.Sphere(size), mg.MeshLambertMaterial(color=_hex(POINT_RGB)))
        node.set_transform(transform(translation=x))
    ends = np.empty((3, 2 * scene.n_steps), dtype=np.float32)
    ends[:, 0::2] = scene.drawn_predicted().T
    ends[:, 1::2] = points.T
    viewer["robokin/residuals"].set_object(
        mg.LineSegments(mg.PointsGeometry(ends), mg.LineBasicMaterial(color=_hex(RESIDUAL_RGB)))
    )
    # the current sample: an opaque green sphere 2.5 × a point's size in a flat ring facing
    # the camera, unlit so that its colour is the same from every side
    current = mg.MeshBasicMaterial(color=_hex(MARKER_RGB))
    viewer["robokin/current"].set_object(mg.Sphere(2.5 * size), current)
    vertices, faces = _ring(*ring_radii(scene))
    ring = _on_top()(color=_hex(MARKER_RGB), transparent=True, opacity=1.0)
    viewer["robokin/current/ring"].set_object(mg.TriangularMeshGeometry(vertices, faces), ring)


def _on_top() -> type:
    """A meshcat material drawn over everything (three.js ``depthTest`` off; transparent,
    so it is drawn after the opaque arm), so the current sample's ring is never hidden."""
    import meshcat.geometry as mg

    class OnTop(mg.MeshBasicMaterial):
        def lower(self, object_data: Any) -> dict[str, Any]:
            return {**super().lower(object_data), "depthTest": False}

    return OnTop


def _ring(inner: float, outer: float, segments: int = 64) -> tuple[Array, IntArray]:
    """A flat annulus [m] around the origin in the plane facing the default camera."""
    _, right, up = camera_axes()
    angles = np.linspace(0.0, 2 * math.pi, segments, endpoint=False)
    circle = np.outer(np.cos(angles), right) + np.outer(np.sin(angles), up)
    vertices = np.vstack([inner * circle, outer * circle])
    k = np.arange(segments)
    nxt = (k + 1) % segments
    faces = np.vstack([np.stack([k, nxt, segments + k], axis=1),
                       np.stack([nxt, segments + nxt, segments + k], axis=1)])  # fmt: skip
    return vertices, faces


def _frame_camera(viewer: Any, scene: Scene, frame: Framing) -> None:
    import meshcat.geometry as mg

    shift = transform(translation=-frame.centre)
    viewer["/meshcat"].set_transform(shift)
    axes = shift @ np.diag([*[10.0 * arm_radius(scene.table)] * 3, 1.0])
    viewer["/Axes"].set_transform(axes)  # meshcat's 0.5 m axes, to the size of the frames
    viewer["/Grid"].set_property("visible", False)
    lines, _ = grid_lines(frame)
    grid = mg.LineSegments(mg.PointsGeometry(lines), mg.LineBasicMaterial(color=GRID_RGB))
    viewer["robokin/grid"].set_object(grid)
    camera = viewer["/Cameras/default/rotated/<object>"]
    x, y, z = (float(v) for v in frame.camera)
    camera.set_property("position", [x, z, -y])  # the camera's parent node is y-up
    camera.set_property("far", max(100.0, 20.0 * float(np.linalg.norm(frame.camera))))
    viewer["/Background"].set_property("top_color", BACKGROUND[0])
    viewer["/Background"].set_property("bottom_color", BACKGROUND[1])


class _SteppedAnimation:
    """meshcat's ``set_animation`` command with every track made discrete."""

    def __init__(self, animation: Any, play: bool) -> None:
        from meshcat.commands import SetAnimation

        self._command = SetAnimation(animation, play=play, repetitions=1)

    def lower(self) -> dict[str, Any]:
        data = self._command.lower()
        for entry in data["animations"]:
            for track in entry["clip"]["tracks"]:
                track["interpolation"] = _DISCRETE
        return data


def _animate(view: View, play: bool) -> None:
    from meshcat.animation import Animation

    scene = view.scene
    animation = Animation(default_framerate=scene.fps)
    # Key K repeats step K-1 so that the last step is held as long as the others.
    for k in range(scene.n_steps + 1):
        view.display(animation.at_frame(view.viewer, k), min(k, scene.n_steps - 1))
    view.viewer.window.send(_SteppedAnimation(animation, play))


def draw(viewer: Any, scene: Scene, *, animate: bool = True, play: bool = False) -> View:
    """Draw ``scene`` into a ``meshcat.Visualizer``; with ``animate`` (and more than one
    configuration) its steps become a meshcat animation, played at once with ``play``."""
    import_meshcat()
    arm = _load_arm(viewer, scene.drawn_table(), "robokin/arm", ghost=False)
    ghost = (
        None if scene.nominal is None else _load_arm(viewer, scene.nominal, "robokin/nominal", True)
    )
    if scene.frames:
        shown = scene.table
        if isinstance(shown, UrdfModel):
            ids = shown.frame_ids()
        else:
            from robokin.kinematics.reference import frame_names

            ids = [arm.model.getFrameId(name) for name in frame_names(shown)]
        axis = 5.0 * arm_radius(shown)
        arm.displayFrames(True, frame_ids=ids, axis_length=axis, axis_width=2)
    if scene.points is not None:
        _draw_points(viewer, scene)
    _frame_camera(viewer, scene, framing(scene))
    view = View(viewer, arm, ghost, scene)
    if animate and scene.n_steps > 1:
        _animate(view, play)
    view.step(0)
    return view
