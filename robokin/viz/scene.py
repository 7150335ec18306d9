"""The arm in the browser with meshcat, drawn by Pinocchio's ``MeshcatVisualizer``.

The README's "Seeing the arm" says what the command shows.

A :class:`Scene` is what to show: an arm at K configurations (one animation step each), and
optionally a second, nominal arm drawn as a translucent ghost at the same joint values, the
measured tool0 positions as spheres with a segment from each predicted tool0 position to its
measured point, and the DH frames as axis triads.  :func:`draw` draws a scene into any
``meshcat.Visualizer``; :mod:`robokin.viz.page` turns it into one self-contained page or shows
it in a live server (:mod:`robokin.viz.server`).

The scene is shifted so that the centre of everything it holds sits at the viewer's origin,
which is where meshcat's orbit camera looks, and the camera is put where that everything just
fits the view; the grid and axes move with it, so they still mark base_link.  A scene can
exaggerate: with ``exaggerate = K`` the solid arm is drawn K times as far from its nominal
ghost (every DH entry, placement and base/tool value nominal + K · difference) and every
measured point K times as far from its prediction, so a 2 mm correction on a 6 m arm is seen.
meshcat is imported only inside the functions that need it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robokin.errors import ViewError
from robokin.kinematics.reference import build_model, check_q, frame_names, frame_placements
from robokin.model.dh import Offset, Table, default_radius
from robokin.model.spatial import Array, IntArray, transform
from robokin.urdf.write import to_urdf
from robokin.viz.server import Server, import_meshcat

FOV = 75.0  # [deg] vertical field of view of meshcat's default camera
VIEW_DIRECTION = (1.0, 0.75, 0.55)  # from the scene's centre towards the camera (base_link axes)
GHOST_RGBA = (0.05, 0.70, 0.80, 0.22)
# The ghost is drawn 35 % thicker (and 4 % longer) than the arm so that the two never share a
# surface (coincident faces flicker) and the solid arm shows through the translucent sleeve.
GHOST_SCALE = (1.35, 1.35, 1.04)
POINT_RGB = (0.10, 0.25, 0.75)
RESIDUAL_RGB = (0.85, 0.10, 0.10)
MARKER_RGB = (0.10, 0.80, 0.25)  # the current sample: an opaque sphere in a ring
ASPECT = 4 / 3  # [width / height] the narrowest page the camera framing is made for
GRID_RGB = 0x9A9FA8
BACKGROUND = ([0.965, 0.97, 0.98], [0.77, 0.80, 0.84])  # top, bottom RGB [0-1]
MAX_EXTENT = 1e6  # [m] the farthest a frame or point of a scene may be from base_link
_DISCRETE = 2300  # THREE.InterpolateDiscrete: an animation step holds its pose until the next


def _hex(rgb: tuple[float, ...]) -> int:
    return int(rgb[0] * 255) << 16 | int(rgb[1] * 255) << 8 | int(rgb[2] * 255)


@dataclass(frozen=True)
class Scene:
    """What a view shows; build it with :func:`make_scene`, which validates it."""

    table: Table  # the arm drawn solid (with a ghost: the calibrated arm)
    configurations: Array  # (K, n) joint values [rad, m]; one animation step each
    nominal: Table | None = None  # drawn as a translucent ghost at the same joint values
    points: Array | None = None  # (K, 3) measured tool0 positions in base_link [m]
    labels: tuple[str, ...] = ()  # one caption per step
    frames: bool = False  # draw frame1 … frameN and tool0 as axis triads
    fps: float = 1.0  # animation steps per second
    marker: Array | None = None  # 4×4 measured point in tool0 (default: tool0's origin)
    exaggerate: float = 1.0  # differences from the ghost and residuals drawn × this

    @property
    def n_steps(self) -> int:
        return int(self.configurations.shape[0])

    def predicted(self) -> Array:
        """``(K, 3)`` predicted measured points (tool0, or ``marker``) of the solid arm
        [m, base_link]."""
        return self._tip(self.table)

    def drawn_table(self) -> Table:
        """The solid arm as drawn: ``table`` itself, or exaggerated away from ``nominal``."""
        if self.exaggerate == 1.0 or self.nominal is None:
            return self.table
        return exaggerated(self.nominal, self.table, self.exaggerate)

    def drawn_predicted(self) -> Array:
        """``(K, 3)`` where the drawn arm puts the measured point [m]."""
        return self._tip(self.drawn_table())

    def drawn_points(self) -> Array | None:
        """``(K, 3)`` the measured points as drawn: the drawn prediction plus ``exaggerate``
        times the residual [m] (the points themselves when not exaggerated)."""
        if self.points is None or self.exaggerate == 1.0:
            return self.points
        return self.drawn_predicted() + self.exaggerate * (self.points - self.predicted())

    def _tip(self, table: Table) -> Array:
        from robokin.kinematics.batch import fk_batch

        T = fk_batch(table, self.configurations)
        if self.marker is not None:
            T = T @ self.marker
        return T[:, :3, 3]


def _angle_difference(a: float, b: float) -> float:
    return math.atan2(math.sin(a - b), math.cos(a - b))


def exaggerated(nominal: Table, table: Table, factor: float) -> Table:
    """``table`` moved ``factor`` times as far from ``nominal``: every DH entry, placement
    correction and base / tool component is nominal + factor · (table − nominal) [m, rad;
    angles by their wrapped difference].  Limits and the rest are ``table``'s."""
    from dataclasses import replace

    from robokin.model.expr import Expression

    def scaled(n: float, t: float, angle: bool) -> Expression:
        change = _angle_difference(t, n) if angle else t - n
        return Expression.constant(n + factor * change)

    def offset(n: Array, t: Array) -> Offset:
        return Offset.of(
            [scaled(a, b, False) for a, b in zip(n[:3], t[:3], strict=True)],
            [scaled(a, b, True) for a, b in zip(n[3:], t[3:], strict=True)],
        )

    joints = []
    for joint, n, t in zip(table.joints, nominal.rows(), table.rows(), strict=True):
        fields: dict[str, Any] = {  # Joint fields by name
            name: scaled(getattr(n, name), getattr(t, name), name in ("alpha", "theta"))
            for name in ("a", "alpha", "d", "theta")
        }
        if n.placement is not None or t.placement is not None:
            fields["placement"] = offset(
                np.array(n.placement or [0.0] * 6), np.array(t.placement or [0.0] * 6)
            )
        joints.append(replace(joint, **fields))
    ends: dict[str, Any] = {}  # base and tool, by name
    for which in ("base", "tool"):
        n, t = getattr(nominal, which), getattr(table, which)
        if n is not None or t is not None:
            values = [_offset_values(o, tab) for o, tab in ((n, nominal), (t, table))]
            ends[which] = offset(*values)
    return replace(table, joints=tuple(joints), **ends)


def _offset_values(offset: Offset | None, table: Table) -> Array:
    if offset is None:
        return np.zeros(6)
    return np.array(offset.values(table.params))


def zero_configuration(table: Table) -> Array:
    """``q = 0`` clipped into the joint limits."""
    lower, upper = table.limits()
    return np.clip(np.zeros(table.n), lower, upper)


def make_scene(
    arm: Table | str | Path,
    configurations: ArrayLike | None = None,
    *,
    nominal: Table | str | Path | None = None,
    points: ArrayLike | None = None,
    labels: tuple[str, ...] | list[str] | None = None,
    frames: bool = False,
    fps: float = 1.0,
    marker: ArrayLike | None = None,
    exaggerate: float = 1.0,
) -> Scene:
    """A validated :class:`Scene`; raises :class:`ViewError` (or a :class:`TableError` from
    loading an arm).

    ``arm`` and ``nominal`` are tables, built-in arm names or table paths; ``configurations``
    is ``(K, n)`` or one ``(n,)`` vector [rad, m] (default: the zero configuration);
    ``points`` ``(K, 3)`` measured points in base_link [m]; ``labels`` one caption per step;
    ``frames`` draws the DH frames; ``fps`` [steps/s]; ``marker`` the 4×4 pose of the measured
    point in tool0 [m] (default: tool0's origin); ``exaggerate`` (> 0) scales the arm's
    difference from ``nominal`` and the residuals as drawn (the caption says so)."""
    from robokin.model.tables import load_table

    table = arm if isinstance(arm, Table) else load_table(arm)
    ghost = nominal if isinstance(nominal, Table) or nominal is None else load_table(nominal)
    if configurations is None:
        Q = zero_configuration(table)[None, :]
    else:
        try:
            Q = np.atleast_2d(np.asarray(configurations, dtype=float))
        except (TypeError, ValueError):
            raise ViewError("configurations must be numbers") from None
        if Q.ndim != 2 or Q.shape[0] == 0:
            raise ViewError(f"configurations must be a (K, {table.n}) array, got {Q.shape}")
        Q = np.array([check_q(table, q) for q in Q])
    if ghost is not None:
        kinds = [j.type for j in table.joints]
        if [j.type for j in ghost.joints] != kinds:
            raise ViewError(
                f"{ghost.name} ({ghost.n} joints) and {table.name} ({table.n} joints) are not"
                " the same arm: their joint types differ"
            )
    X = None
    if points is not None:
        X = np.asarray(points, dtype=float)
        if X.shape != (Q.shape[0], 3) or not np.all(np.isfinite(X)):
            raise ViewError(f"points must be a finite ({Q.shape[0]}, 3) array, got {X.shape}")
    if labels is not None and len(labels) != Q.shape[0]:
        raise ViewError(f"{len(labels)} labels for {Q.shape[0]} configurations")
    if not (math.isfinite(fps) and fps > 0):
        raise ViewError(f"fps must be a positive number, got {fps!r}", value=fps)
    if not (math.isfinite(exaggerate) and 0 < exaggerate <= 1e6):
        raise ViewError(f"exaggerate must be in (0, 1e6], got {exaggerate!r}", value=exaggerate)
    M = None
    if marker is not None:
        M = np.asarray(marker, dtype=float)
        if M.shape != (4, 4) or not np.all(np.isfinite(M)):
            raise ViewError(f"marker must be a finite 4×4 pose, got shape {M.shape}")
    _check_extent(table, ghost, Q, X)
    if labels is None:
        labels = ["q = [" + ", ".join(f"{v:.4g}" for v in q) + "]" for q in Q]
    return Scene(table, Q, ghost, X, tuple(labels), frames, float(fps), M, float(exaggerate))


def _check_extent(table: Table, ghost: Table | None, Q: Array, X: Array | None) -> None:
    """Refuse a scene that reaches beyond :data:`MAX_EXTENT` from base_link (a point or a
    frame at 1e300 m cannot be framed, and meshcat draws in single precision); the error's
    ``value`` is the step (0-based) where it does."""
    for k, q in enumerate(Q):
        where = [T[:3, 3] for arm in (table, ghost) if arm is not None
                 for T in frame_placements(arm, q).values()]  # fmt: skip
        what = "the arm"
        if X is not None and not np.abs(X[k]).max() <= MAX_EXTENT:
            where, what = [X[k]], "the measured point"
        far = max(float(np.abs(p).max()) for p in where)
        if not far <= MAX_EXTENT:
            raise ViewError(
                f"step {k + 1}: {what} is {far:.3g} m from base_link, beyond the"
                f" {MAX_EXTENT:.0e} m a view can show",
                value=k,
            )


@dataclass(frozen=True)
class Framing:
    """Where the camera goes: ``centre`` [m, base_link] is put at the viewer's origin and the
    camera at ``camera`` [m] from it (base_link axes), far enough to hold a sphere of ``radius``
    [m] in the vertical field of view ``FOV``; ``half_size`` sizes the grid."""

    centre: Array
    camera: Array
    radius: float
    half_size: Array  # [m] half the size of the scene's bounding box along x, y, z


def camera_axes() -> tuple[Array, Array, Array]:
    """The default camera's ``(direction, right, up)`` unit vectors in base_link: from the
    scene's centre towards the camera, and the screen's right and up."""
    direction = np.array(VIEW_DIRECTION) / np.linalg.norm(VIEW_DIRECTION)
    right = np.cross(-direction, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return direction, right, np.cross(right, -direction)


def framing(scene: Scene) -> Framing:
    """The framing that holds every pose of every arm in the scene, and every point, as
    tightly as the view allows.

    The centre is the middle of everything's extent across and up the screen; the camera
    goes back along ``VIEW_DIRECTION`` until every frame origin and point (padded by the
    links' thickness) is inside both the vertical field of view ``FOV`` and the horizontal
    one of a page of aspect ``ASPECT``, perspective included."""
    points: list[Array] = []
    for table in (scene.drawn_table(), scene.nominal):
        if table is not None:
            for q in scene.configurations:
                points.extend(T[:3, 3] for T in frame_placements(table, q).values())
    drawn = scene.drawn_points()
    if drawn is not None:
        points.extend(drawn)
        points.extend(scene.drawn_predicted())
    P = np.array(points)
    pad = 2.0 * default_radius(scene.table.rows())  # the base disc and joint cylinders
    direction, right, up = camera_axes()
    basis = np.stack([right, up, direction])
    C = P @ basis.T  # across, up, towards the camera
    centre = ((C.min(axis=0) + C.max(axis=0)) / 2) @ basis
    rel = (P - centre) @ basis.T
    tan_v = math.tan(math.radians(FOV) / 2)
    tan_h = tan_v * ASPECT
    needed = rel[:, 2] + np.maximum((np.abs(rel[:, 1]) + pad) / tan_v,
                                    (np.abs(rel[:, 0]) + pad) / tan_h)  # fmt: skip
    distance = 1.03 * float(needed.max()) + pad
    radius = float(np.linalg.norm(P - centre, axis=1).max()) + pad
    return Framing(centre, distance * direction, radius, (P.max(axis=0) - P.min(axis=0)) / 2)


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
        q = self.scene.configurations[k]
        for viz in (self.arm, self.ghost):
            if viz is not None:
                viz.display(q)
        if self._drawn_points is not None:  # the scene has measured points
            self.viewer["robokin/current"].set_transform(
                transform(translation=self._drawn_points[k])
            )

    def close(self) -> None:
        """Stop the server that :func:`show` started, if any."""
        if self.server is not None:
            self.server.close()


def _load_arm(viewer: Any, table: Table, root: str, ghost: bool) -> Any:
    import pinocchio as pin
    from pinocchio.visualize import MeshcatVisualizer

    model = build_model(table)
    visual = pin.buildGeomFromUrdfString(model, to_urdf(table), pin.GeometryType.VISUAL)
    if ghost:
        for geometry in visual.geometryObjects:
            geometry.meshScale = np.array(GHOST_SCALE)
    viz = MeshcatVisualizer(model, None, visual)
    viz.initViewer(viewer=viewer)
    viz.loadViewerModel(rootNodeName=root, visual_color=GHOST_RGBA if ghost else None)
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


RING_RADII = (4.0, 5.5)  # [point sizes] inner and outer radius of the current sample's ring
RING_VIEW = 0.06  # [× the view's half-height at the scene's centre] the ring's least size


def ring_radii(scene: Scene) -> tuple[float, float]:
    """Inner and outer radius [m] of the current sample's ring: ``RING_RADII`` point sizes,
    and at least ``RING_VIEW`` of the view's half-height at the scene's centre, so that it
    is seen in a dense cloud of points."""
    frame = framing(scene)
    half_height = float(np.linalg.norm(frame.camera)) * math.tan(math.radians(FOV) / 2)
    outer = max(RING_RADII[1] * point_size(scene), RING_VIEW * half_height)
    return outer * RING_RADII[0] / RING_RADII[1], outer


def point_size(scene: Scene) -> float:
    """The radius of a measured point's sphere [m]: a third of a link's radius."""
    return 0.35 * default_radius(scene.table.rows())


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


def grid_lines(frame: Framing) -> tuple[NDArray[np.float32], float]:
    """Lines of a grid on the base plane (z = 0) under the scene [m], with its spacing [m].

    Lines through the base origin at a 1-2-5 spacing, about ten cells across the scene's
    footprint.  It stays in front of the camera: lines that cross the camera plane vanish in
    some renderers (SwiftShader), as meshcat's fixed 20 m grid does around small arms.
    """
    half = float(max(frame.half_size[:2].max(), 0.6 * frame.radius))
    rough = 2 * half / 10
    decade = 10 ** math.floor(math.log10(rough))
    spacing = next(m * decade for m in (1, 2, 5, 10) if m * decade >= rough)
    lo = np.floor((frame.centre[:2] - half) / spacing) * spacing
    hi = np.ceil((frame.centre[:2] + half) / spacing) * spacing
    ends = []
    for x in np.arange(lo[0], hi[0] + spacing / 2, spacing):
        ends += [(x, lo[1], 0.0), (x, hi[1], 0.0)]
    for y in np.arange(lo[1], hi[1] + spacing / 2, spacing):
        ends += [(lo[0], y, 0.0), (hi[0], y, 0.0)]
    return np.array(ends, dtype=np.float32).T, spacing


def _frame_camera(viewer: Any, scene: Scene, frame: Framing) -> None:
    import meshcat.geometry as mg

    shift = transform(translation=-frame.centre)
    viewer["/meshcat"].set_transform(shift)
    axes = shift @ np.diag([*[10.0 * default_radius(scene.table.rows())] * 3, 1.0])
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

    scene, arms = view.scene, [v for v in (view.arm, view.ghost) if v is not None]
    animation = Animation(default_framerate=scene.fps)
    try:
        # Key K repeats step K-1 so that the last step is held as long as the others.
        for k in range(scene.n_steps + 1):
            step = min(k, scene.n_steps - 1)
            frame = animation.at_frame(view.viewer, k)
            for viz in arms:
                viz.viewer = frame  # Pinocchio draws into the frame: its placements become keys
                viz.display(scene.configurations[step])
            if view._drawn_points is not None:  # the scene has measured points
                frame["robokin/current"].set_transform(
                    transform(translation=view._drawn_points[step])
                )
    finally:
        for viz in arms:
            viz.viewer = view.viewer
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
        ids = [arm.model.getFrameId(name) for name in frame_names(scene.table)]
        axis = 5.0 * default_radius(scene.table.rows())
        arm.displayFrames(True, frame_ids=ids, axis_length=axis, axis_width=2)
    if scene.points is not None:
        _draw_points(viewer, scene)
    _frame_camera(viewer, scene, framing(scene))
    view = View(viewer, arm, ghost, scene)
    if animate and scene.n_steps > 1:
        _animate(view, play)
    view.step(0)
    return view
