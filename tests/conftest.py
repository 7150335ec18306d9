"""The suite's own pytest hook: every test that drives Chromium (the ``browser`` fixture of
tests/test_viz.py, or ``page`` on top of it) is marked ``browser``, so that
``pytest -m "not slow and not browser"`` leaves all of them out."""

from __future__ import annotations

import pytest


@pytest.hookimpl(tryfirst=True)  # before pytest's own -m selection
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if "browser" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.browser)
