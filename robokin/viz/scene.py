"""What a view shows, and where its camera goes (docs/view.md, "Seeing the arm").

A :class:`Scene` is what to show: an arm (a DH table, or a URDF's chain:
:mod:`robokin.viz.urdf_scene`) at K configurations (one animation step each), and optionally
a second, nominal arm drawn as a translucent ghost at the same joint values, the measured
tool0 (or tip) positions as spheres with a segment from each predicted position to its
measured point, and the DH frames (a URDF's joint frames) as axis triads.
:func:`robokin.viz.draw.draw` draws a scene into any ``meshcat.Visualizer``;
:mod:`robokin.viz.page` turns it into one self-contained page or shows it in a live server
(:mod:`robokin.viz.server`).

The scene is shifted so that the centre of everything it holds sits at the viewer's origin,
which is where meshcat's orbit camera looks, and the camera is put where that everything just
fits the view; the grid and axes move with it, so they still mark base_link.  A scene can
exaggerate: with ``exaggerate = K`` the solid arm is drawn K times as far from its nominal
ghost (every DH entry, placement and base/tool value nominal + K · difference) and every
measured point K times as far from its prediction, so a 2 mm correction on a 6 m arm is seen
(tables only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robokin.errors import ViewError
from robokin.kinematics.reference import check_q, frame_placements
from robokin.model.dh import Offset, Table, default_radius
from robokin.model.spatial import Array
from robokin.viz.urdf_scene import UrdfModel

Drawable = Table | UrdfModel  # what a view draws: a DH table or a URDF's chain

FOV = 75.0  # [deg] vertical field of view of meshcat's default camera
VIEW_DIRECTION = (1.0, 0.75, 0.55)  # from the scene's centre towards the camera (base_link axes)
ASPECT = 4 / 3  # [width / height] the narrowest page the camera framing is made for
MAX_EXTENT = 1e6  # [m] the farthest a frame or point of a scene may be from base_link


@dataclass(frozen=True)
class Scene:
    """What a view shows; build it with :func:`make_scene`, which validates it."""

    table: Drawable  # the arm drawn solid (with a ghost: the calibrated arm)
    configurations: Array  # (K, n) joint values [rad, m]; one animation step each
    nominal: Drawable | None = None  # drawn as a translucent ghost at the same joint values
    points: Array | None = None  # (K, 3) measured tool0 positions in base_link [m]
    labels: tuple[str, ...] = ()  # one caption per step
    frames: bool = False  # draw frame1 … frameN and tool0 (a URDF's joints, tip) as triads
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

    def drawn_table(self) -> Drawable:
        """The solid arm as drawn: ``table`` itself, or exaggerated away from ``nominal``."""
        if self.exaggerate == 1.0 or self.nominal is None:
            return self.table
        assert isinstance(self.nominal, Table) and isinstance(self.table, Table)  # make_scene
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

    def _tip(self, arm: Drawable) -> Array:
        T = tip_poses(arm, self.configurations)
        if self.marker is not None:
            T = T @ self.marker
        return T[:, :3, 3]


def tip_poses(arm: Drawable, Q: Array) -> Array:
    """``(K, 4, 4)`` tool0 of a table, or a URDF chain's tip, at each row of ``Q`` [m]."""
    if isinstance(arm, UrdfModel):
        return arm.tip_poses(Q)
    from robokin.kinematics.batch import fk_batch

    return fk_batch(arm, Q)


def placements(arm: Drawable, q: Array) -> list[Array]:
    """The poses a view frames at ``q`` [m, base_link]: a table's every link and frame, a
    URDF chain's joint frames, tip and visuals."""
    if isinstance(arm, UrdfModel):
        return arm.placements(q)
    return list(frame_placements(arm, q).values())


def arm_radius(arm: Drawable) -> float:
    """The arm's link radius [m], which sizes the triads, points and axes."""
    return arm.radius if isinstance(arm, UrdfModel) else default_radius(arm.rows())


def model_q(arm: Drawable, q: Array) -> Array:
    """The drawn Pinocchio model's configuration at the joint values ``q``."""
    return arm.model_q(q) if isinstance(arm, UrdfModel) else q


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


def zero_configuration(table: Drawable) -> Array:
    """``q = 0`` clipped into the joint limits."""
    lower, upper = table.limits()
    return np.clip(np.zeros(table.n), lower, upper)


def make_scene(
    arm: Drawable | str | Path,
    configurations: ArrayLike | None = None,
    *,
    nominal: Drawable | str | Path | None = None,
    points: ArrayLike | None = None,
    labels: tuple[str, ...] | list[str] | None = None,
    frames: bool = False,
    fps: float = 1.0,
    marker: ArrayLike | None = None,
    exaggerate: float = 1.0,
) -> Scene:
    """A validated :class:`Scene`; raises :class:`ViewError` (or a :class:`TableError` from
    loading an arm).

    ``arm`` and ``nominal`` are tables, built-in arm names, table paths, URDF chains
    (:class:`robokin.viz.urdf_scene.UrdfModel`) or ``.urdf`` paths (the default chain);
    ``configurations`` is ``(K, n)`` or one ``(n,)`` vector [rad, m] (default: the zero
    configuration); ``points`` ``(K, 3)`` measured points in base_link [m]; ``labels`` one
    caption per step; ``frames`` draws the DH frames (a URDF's joint frames and tip);
    ``fps`` [steps/s]; ``marker`` the 4×4 pose of the measured point in tool0 [m] (default:
    tool0's origin); ``exaggerate`` (> 0) scales the arm's difference from ``nominal`` and
    the residuals as drawn (the caption says so; a URDF ghost is drawn as it is)."""
    table = _drawable(arm)
    ghost = None if nominal is None else _drawable(nominal)
    Q = _configurations(table, configurations)
    if ghost is not None:
        _check_same_arm(table, ghost, exaggerate)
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


def _drawable(arm: Drawable | str | Path) -> Drawable:
    """A table or URDF chain as given, or loaded from its name or path."""
    if isinstance(arm, Table | UrdfModel):
        return arm
    from robokin.api import is_urdf

    if is_urdf(arm):
        from robokin.viz.urdf_scene import load_urdf_view

        return load_urdf_view(arm)
    from robokin.model.tables import load_table

    return load_table(arm)


def _configurations(arm: Drawable, configurations: ArrayLike | None) -> Array:
    """``(K, n)`` validated joint values (default: one step at the zero configuration)."""
    if configurations is None:
        return zero_configuration(arm)[None, :]
    try:
        Q = np.atleast_2d(np.asarray(configurations, dtype=float))
    except (TypeError, ValueError):
        raise ViewError("configurations must be numbers") from None
    if Q.ndim != 2 or Q.shape[0] == 0:
        raise ViewError(f"configurations must be a (K, {arm.n}) array, got {Q.shape}")
    if isinstance(arm, UrdfModel):
        return np.array([arm.check_q(q) for q in Q])
    return np.array([check_q(arm, q) for q in Q])


def _check_same_arm(table: Drawable, ghost: Drawable, exaggerate: float) -> None:
    """A ghost is the same arm: a table of the same joint types, or a URDF chain of the
    same joints (drawn as it is: only tables are exaggerated)."""
    if isinstance(table, Table) and isinstance(ghost, Table):
        if [j.type for j in ghost.joints] != [j.type for j in table.joints]:
            raise ViewError(
                f"{ghost.name} ({ghost.n} joints) and {table.name} ({table.n} joints) are not"
                " the same arm: their joint types differ"
            )
        return
    if not (isinstance(table, UrdfModel) and isinstance(ghost, UrdfModel)):
        raise ViewError(
            f"{ghost.name} and {table.name} are not the same arm: one is a DH table and the"
            " other a URDF chain"
        )
    if ghost.joint_names != table.joint_names:
        raise ViewError(
            f"{ghost.name} and {table.name} are not the same chain: their joints"
            f" {list(ghost.joint_names)} and {list(table.joint_names)} differ"
        )
    if exaggerate != 1.0:
        raise ViewError(
            f"exaggerate scales a calibrated table's differences from its DH table;"
            f" {table.name} is a URDF chain (give exaggerate=1)",
            value=exaggerate,
        )


def _check_extent(table: Drawable, ghost: Drawable | None, Q: Array, X: Array | None) -> None:
    """Refuse a scene that reaches beyond :data:`MAX_EXTENT` from base_link (a point or a
    frame at 1e300 m cannot be framed, and meshcat draws in single precision); the error's
    ``value`` is the step (0-based) where it does."""
    for k, q in enumerate(Q):
        where = [T[:3, 3] for arm in (table, ghost) if arm is not None
                 for T in placements(arm, q)]  # fmt: skip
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
                points.extend(T[:3, 3] for T in placements(table, q))
    drawn = scene.drawn_points()
    if drawn is not None:
        points.extend(drawn)
        points.extend(scene.drawn_predicted())
    P = np.array(points)
    pad = 2.0 * arm_radius(scene.table)  # the base disc and joint cylinders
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
    return 0.35 * arm_radius(scene.table)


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
