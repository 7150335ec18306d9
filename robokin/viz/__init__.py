"""The arm in the browser with meshcat (see docs/view.md, "Seeing the arm").

:mod:`robokin.viz.scene` builds a :class:`Scene` (a DH table, or a URDF's chain from
:mod:`robokin.viz.urdf_scene`) and frames it; :mod:`robokin.viz.draw` draws it into a meshcat
viewer; :mod:`robokin.viz.page` writes it as one self-contained page or shows it live
(:func:`show`); :mod:`robokin.viz.server` is the meshcat server on 127.0.0.1 in this process.
meshcat is imported only by the functions that draw, so importing this package is cheap.
"""

from __future__ import annotations

from robokin.viz.draw import MARKER_RGB, POINT_RGB, View, draw
from robokin.viz.page import html, show, write_html
from robokin.viz.scene import (
    FOV,
    Framing,
    Scene,
    exaggerated,
    framing,
    make_scene,
    ring_radii,
)
from robokin.viz.server import DEFAULT_PORT, Server
from robokin.viz.urdf_scene import UrdfModel, load_urdf_view

__all__ = [
    "DEFAULT_PORT",
    "FOV",
    "MARKER_RGB",
    "POINT_RGB",
    "Framing",
    "Scene",
    "Server",
    "UrdfModel",
    "View",
    "draw",
    "exaggerated",
    "framing",
    "html",
    "load_urdf_view",
    "make_scene",
    "ring_radii",
    "show",
    "write_html",
]
