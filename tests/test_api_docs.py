"""The Python API explains itself: every public callable of ``robokin.__all__`` has a
docstring that names each of its arguments (a class: each field), and functions say what
they return and raise; ``help(robokin.calibrate)`` documents names, groups, losses and the
result's fields."""

from __future__ import annotations

import inspect
import pydoc
import re

import pytest

import robokin
from robokin.model.vocabulary import LOSSES

PUBLIC = [name for name in robokin.__all__ if callable(getattr(robokin, name))]
FUNCTIONS = [n for n in PUBLIC if inspect.isfunction(getattr(robokin, n))]
CLASSES = [n for n in PUBLIC if inspect.isclass(getattr(robokin, n))]


def _arguments(obj) -> list[str]:
    return [
        p.name
        for p in inspect.signature(obj).parameters.values()
        if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    ]


def _docs(cls) -> str:
    """A class's docstring and those of its robokin bases (an error's fields live in
    :class:`RobokinError`)."""
    return "\n".join(c.__doc__ or "" for c in cls.__mro__ if c.__module__.startswith("robokin"))


def test_the_api_is_what_this_checks() -> None:
    assert {"calibrate", "fk", "fk_batch", "ik", "load_table", "plan_poses"} <= set(FUNCTIONS)
    assert {"CalibrationResult", "Table", "RobokinError", "Measurements"} <= set(CLASSES)


@pytest.mark.parametrize("name", FUNCTIONS)
def test_a_function_names_its_arguments_its_result_and_its_errors(name: str) -> None:
    doc = inspect.getdoc(getattr(robokin, name))
    assert doc, f"robokin.{name} has no docstring"
    missing = [a for a in _arguments(getattr(robokin, name)) if f"``{a}``" not in doc]
    assert not missing, f"robokin.{name}: the docstring does not mention {missing}"
    assert re.search(r"\bReturns?\b", doc), f"robokin.{name}: what it returns is not said"
    assert re.search(r"\bRaises?\b", doc), f"robokin.{name}: what it raises is not said"
    assert "SPEC" not in doc


@pytest.mark.parametrize("name", CLASSES)
def test_a_class_names_its_fields(name: str) -> None:
    cls = getattr(robokin, name)
    doc = _docs(cls)
    assert inspect.getdoc(cls), f"robokin.{name} has no docstring"
    missing = [a for a in _arguments(cls) if f"``{a}``" not in doc]
    assert not missing, f"robokin.{name}: the docstring does not mention {missing}"


def test_help_of_calibrate_documents_names_groups_losses_and_the_result() -> None:
    text = pydoc.render_doc(robokin.calibrate, renderer=pydoc.plaintext)
    for name in ("joint2.a", "world.yaw", "marker.x", "tool.z", "base.x"):
        assert name in text
    for group in ("dh", "offsets", "world", "marker", "parameters", "placement"):
        assert f'``"{group}"``' in text, group
    for loss in LOSSES:
        assert f'``"{loss}"``' in text, loss
    for field in ("params", "table", "frames", "to_dict"):
        assert f"result.{field}" in text
    result = inspect.getdoc(robokin.CalibrationResult)
    fields = [f.name for f in robokin.CalibrationResult.__dataclass_fields__.values()]
    assert [f for f in fields if f"``{f}``" not in result] == []
    assert "[m²]" in result and "[rad]" in result  # the units are said
