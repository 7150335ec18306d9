"""The manual's hook (scripts/mkdocs_hooks.py): the docstrings' Sphinx roles, which
mkdocstrings leaves as text, become code linked to their entries on the page."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("mkdocs_hooks", ROOT / "scripts/mkdocs_hooks.py")
assert spec is not None and spec.loader is not None
hooks = importlib.util.module_from_spec(spec)
spec.loader.exec_module(hooks)

PAGE = (
    '<h3 id="robokin.fk">fk</h3><h3 id="robokin.Table">Table</h3>'
    "<p>See :func:<code>robokin.fk</code>, :class:<code>~robokin.Table</code>, "
    ":class:<code>Table</code>, :meth:<code>robokin.fk()</code> and "
    ":data:<code>robokin.kinematics.backend.LOAD_AFTER</code>; 2:30 is a time.</p>"
)


def test_roles_become_code_linked_where_the_page_has_the_entry() -> None:
    out = hooks.resolve_roles(PAGE)
    assert ":func:" not in out and ":class:" not in out and ":data:" not in out
    assert '<a href="#robokin.fk"><code>robokin.fk</code></a>' in out
    assert '<a href="#robokin.Table"><code>Table</code></a>' in out  # ~ shows the last part
    assert out.count('<a href="#robokin.Table">') == 2  # a name relative to the package too
    assert '<a href="#robokin.fk"><code>robokin.fk()</code></a>' in out
    # an object the page does not document: its code, no link
    assert "<code>robokin.kinematics.backend.LOAD_AFTER</code>;" in out
    assert "2:30 is a time." in out


def test_the_manual_declares_the_hook() -> None:
    import yaml

    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))
    assert "scripts/mkdocs_hooks.py" in config["hooks"]
    assert (ROOT / config["hooks"][0]).exists()
    # the hook's module is plain Python a fresh interpreter imports (mkdocs loads it so)
    subprocess.run([sys.executable, str(ROOT / "scripts/mkdocs_hooks.py")], check=True)
