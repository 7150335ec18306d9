"""robokin's own reading of a URDF's kinematic elements against yourdfpy's, to the bit, on
every URDF of the corpus (example-robot-data, pybullet_data, rtbdata and the vendor-style
constructs): the chain a command reads does not depend on which of the two read it."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import yourdfpy
from lxml import etree
from test_dh_corpus import FILES
from test_urdf_corpus import RTB_FILES

from robokin.errors import TableError
from robokin.urdf.elements import Robot
from robokin.urdf.read import lenient_declaration, parse_urdf

CORPUS = [(name, path) for name, path in [*FILES, *RTB_FILES] if path.suffix == ".urdf"]


def _theirs(path: Path) -> object | None:
    """yourdfpy's robot of the file as the reader gives it the tree, or None if it refuses."""
    try:
        data = lenient_declaration(path.read_bytes())  # as the reader reads it
        root = etree.parse(io.BytesIO(data), etree.XMLParser(remove_blank_text=True)).getroot()
        for element in root.xpath("link/visual | link/collision"):
            element.getparent().remove(element)
        return yourdfpy.URDF.load(
            io.BytesIO(etree.tostring(root)), build_scene_graph=False,
            build_collision_scene_graph=False, load_meshes=False, load_collision_meshes=False,
        ).robot  # fmt: skip
    except Exception:
        return None


def _same(a: object, b: object) -> bool:
    if a is None or b is None:
        return a is b
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float)))
    return bool(a == b)


@pytest.mark.slow
@pytest.mark.parametrize("name, path", CORPUS, ids=[n for n, _ in CORPUS])
def test_the_elements_are_yourdfpys_to_the_bit(name: str, path: Path) -> None:
    theirs = _theirs(path)
    try:
        ours, _ = parse_urdf(path, name_given=True)
    except TableError as exc:  # refused, located, whatever yourdfpy makes of it
        assert exc.file == str(path)
        return
    assert theirs is not None  # nothing yourdfpy refuses is read
    assert isinstance(ours, Robot) or ours is theirs
    assert ours.name == theirs.name
    assert [link.name for link in ours.links] == [link.name for link in theirs.links]
    assert len(ours.joints) == len(theirs.joints)
    for a, b in zip(ours.joints, theirs.joints, strict=True):
        for what in ("name", "type", "parent", "child", "origin", "axis"):
            assert _same(getattr(a, what), getattr(b, what)), (a.name, what)
        for part in ("limit", "mimic"):
            x, y = getattr(a, part), getattr(b, part)
            assert (x is None) == (y is None), (a.name, part)
            if x is not None:
                assert {k: getattr(x, k) for k in vars(x)} == {k: getattr(y, k) for k in vars(x)}
