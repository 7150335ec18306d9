"""The self-contained page of a scene (``robokin view -o view.html``) and :func:`show`, which
draws a scene into a live meshcat server or any ``meshcat.Visualizer`` (for notebooks).

The page inlines meshcat's viewer and the scene's recorded commands, so it needs no network.
"""

from __future__ import annotations

import base64
import json
from importlib import resources
from pathlib import Path
from typing import Any

from numpy.typing import ArrayLike

from robokin.errors import RobokinError
from robokin.io.files import atomic_write
from robokin.viz.draw import View, draw
from robokin.viz.scene import Drawable, Scene, framing, grid_lines, make_scene
from robokin.viz.server import DEFAULT_PORT, Server, import_meshcat
from robokin.viz.urdf_scene import UrdfModel


class _Recorder:
    """A meshcat "window" that keeps the final scene in memory instead of sending it to a
    server, with the server's rules: the last transform and each property's last value win."""

    web_url = "about:blank"

    def __init__(self) -> None:
        self.nodes: dict[str, dict[str, Any]] = {}
        self.animation: bytes | None = None

    def send(self, command: Any) -> None:
        import umsgpack

        data = command.lower()
        kind, path = data["type"], data.get("path", "")
        packed = umsgpack.packb(data)
        if kind == "set_animation":
            self.animation = packed
        elif kind == "delete":
            for key in [k for k in self.nodes if k == path or k.startswith(path + "/")]:
                del self.nodes[key]
        else:
            node = self.nodes.setdefault(
                path, {"object": None, "properties": {}, "transform": None}
            )
            if kind == "set_object":
                node["object"], node["properties"] = packed, {}
            elif kind == "set_property":
                node["properties"][data["property"]] = packed
            elif kind == "set_transform":
                node["transform"] = packed

    def commands(self) -> list[bytes]:
        out: list[bytes] = []
        for node in self.nodes.values():
            out += [
                c for c in (node["object"], *node["properties"].values(), node["transform"]) if c
            ]
        return out + ([self.animation] if self.animation else [])


_PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>robokin view: {title}</title>
<style>
html, body {{ margin: 0; height: 100%; overflow: hidden; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#robokin-caption {{ position: absolute; left: 8px; top: 8px; max-width: 55vw; padding: 4px 8px;
  font: 13px/1.4 sans-serif; color: #222; background: rgba(255, 255, 255, 0.8);
  border-radius: 4px; white-space: pre-line; pointer-events: none; }}
</style>
</head>
<body>
<div id="meshcat-pane"></div>
<div id="robokin-caption"></div>
<script>
{meshcat_js}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
var robokin = {info};
(function () {{
  for (const text of robokin.commands) {{
    const raw = atob(text);
    const bytes = new Uint8Array(raw.length);
    for (let i = 0; i < raw.length; i++) bytes[i] = raw.charCodeAt(i);
    viewer.handle_command_bytearray(bytes);
  }}
  delete robokin.commands;
  const caption = document.getElementById("robokin-caption");
  if (robokin.labels.length > 1) {{
    // Loaded playing, so that the time scrubber moves the arm at once; start paused at step 1.
    viewer.animator.pause();
    viewer.animator.seek(0);
  }}
  function update() {{
    const n = robokin.labels.length;
    const k = Math.min(n - 1, Math.floor(viewer.animator.time * robokin.fps + 1e-6));
    caption.textContent = robokin.title + "\\nstep " + (k + 1) + "/" + n + ": " +
      robokin.labels[k] + (n > 1 ? "\\n" + robokin.hint : "");
  }}
  update();
  setInterval(update, 200);
}})();
</script>
</body>
</html>
"""


def _title(scene: Scene) -> str:
    arm = scene.table
    if isinstance(arm, UrdfModel):
        shown = "cylinders" if arm.note else "its visuals"
        parts = [f"{arm.name}: URDF chain {arm.arm.base} → {arm.arm.tip} ({shown})"]
    else:
        parts = [f"{arm.name} (orange)"]
    if scene.nominal is not None:
        parts.append(f"nominal {scene.nominal.name} (cyan ghost)")
    if scene.points is not None:
        parts.append(
            f"{scene.n_steps} measured points (blue), residuals (red), this sample (green ring)"
        )
    if scene.exaggerate != 1.0:
        what = "differences from the ghost and residuals" if scene.nominal else "residuals"
        parts.append(f"{what} × {scene.exaggerate:g}")
    parts.append(f"grid {grid_lines(framing(scene))[1]:g} m")
    return " · ".join(parts)


def html(scene: Scene) -> str:
    """The self-contained page of a scene: meshcat's viewer and the scene inlined, no network."""
    recorder = _Recorder()
    draw(import_meshcat().Visualizer(window=recorder), scene, animate=True, play=True)
    js = (resources.files("meshcat") / "viewer" / "dist" / "main.min.js").read_text("utf-8")
    info = {
        "title": _title(scene),
        "labels": list(scene.labels),
        "fps": scene.fps,
        "hint": "Open Controls → Animations → default: play, or drag time to step",
        "commands": [base64.b64encode(c).decode("ascii") for c in recorder.commands()],
    }
    data = json.dumps(info, ensure_ascii=True).replace("</", "<\\/")
    return _PAGE.format(title=_escape(scene.table.name), meshcat_js=js, info=data)


def _escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def write_html(path: str | Path, scene: Scene) -> None:
    """Write the page of :func:`html` atomically."""
    atomic_write(path, html(scene))


def show(
    arm: Drawable | str | Path | Scene,
    configurations: ArrayLike | None = None,
    *,
    viewer: Any = None,
    port: int = DEFAULT_PORT,
    play: bool = True,
    **options: Any,
) -> View:
    """Show an arm (a table, a URDF chain, or a :class:`Scene`) in meshcat, e.g. from a
    notebook.

    Without ``viewer`` a :class:`Server` is started on 127.0.0.1 (``view.url``; stop it with
    ``view.close()``); ``options`` are those of :func:`make_scene`.  The configurations become
    an animation in the viewer's controls; ``view.step(k)`` shows configuration k.
    """
    scene = arm if isinstance(arm, Scene) else make_scene(arm, configurations, **options)
    server = None
    if viewer is None:
        server = Server(port)
        viewer = server.visualizer()
    try:
        view = draw(viewer, scene, animate=True, play=play)
    except (RobokinError, OSError):
        if server is not None:
            server.close()
        raise
    view.server = server
    return view
