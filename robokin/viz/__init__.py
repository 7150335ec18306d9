"""The arm in the browser with meshcat (see the README, "Seeing the arm").

:mod:`robokin.viz.scene` builds and draws a :class:`Scene`; :mod:`robokin.viz.page` writes it
as one self-contained page or shows it live (:func:`show`); :mod:`robokin.viz.server` is the
meshcat server on 127.0.0.1 in this process.  meshcat is imported only by the functions that
draw, so importing this package is cheap.
"""

from __future__ import annotations

from robokin.viz.page import html, show, write_html
from robokin.viz.scene import (
    FOV,
    MARKER_RGB,
    POINT_RGB,
    Framing,
    Scene,
    View,
    draw,
    exaggerated,
    framing,
    make_scene,
    ring_radii,
)
from robokin.viz.server import DEFAULT_PORT, Server

__all__ = [
    "DEFAULT_PORT",
    "FOV",
    "MARKER_RGB",
    "POINT_RGB",
    "Framing",
    "Scene",
    "Server",
    "View",
    "draw",
    "exaggerated",
    "framing",
    "html",
    "make_scene",
    "ring_radii",
    "show",
    "write_html",
]
