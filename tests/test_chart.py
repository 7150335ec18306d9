"""The Pillow charts of the calibration report: tick choice, labels, and drawing edge cases."""

from __future__ import annotations

import io
import math
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from PIL import Image

from robokin.calibration.report.chart import (
    Chart,
    drawable,
    has_glyph,
    hex_colour,
    nice_ticks,
    tick_labels,
)


@settings(derandomize=True, max_examples=200, deadline=None)
@given(
    st.floats(-1e6, 1e6, allow_nan=False),
    st.floats(1e-9, 1e6, allow_nan=False),
)
def test_ticks_are_round_evenly_spaced_and_cover_the_range(lo: float, span: float) -> None:
    assume(span > 1e-6 * abs(lo))  # a range of at least a millionth of its values
    hi = lo + span
    ticks = nice_ticks(lo, hi)
    assert 2 <= len(ticks) <= 13
    steps = np.diff(ticks)
    np.testing.assert_allclose(steps, steps[0], rtol=1e-6)
    # the step is 1, 2, 2.5 or 5 times a power of ten
    mantissa = steps[0] / 10.0 ** math.floor(math.log10(steps[0]))
    assert min(abs(mantissa - m) for m in (1, 2, 2.5, 5, 10)) < 1e-6
    # inside the range, and no step of the range left without a tick
    tolerance = 1e-6 * steps[0]
    assert lo - tolerance <= ticks[0] and ticks[-1] <= hi + tolerance
    assert ticks[0] - lo < steps[0] + tolerance and hi - ticks[-1] < steps[0] + tolerance


def test_labels_scale_tiny_values_and_keep_counts_whole() -> None:
    assert tick_labels(nice_ticks(2.14e-3, 2.2e-3)) == (["2.14", "2.16", "2.18", "2.20"], "×1e-3")
    assert tick_labels([0.0, 1000.0, 2000.0]) == (["0", "1000", "2000"], "")
    assert tick_labels([0.0, 2.5, 5.0]) == (["0.0", "2.5", "5.0"], "")
    assert tick_labels([0.0, 2e5, 4e5]) == (["0", "2", "4"], "×1e5")


def _png_pixels(chart: Chart) -> np.ndarray:
    png = chart.png()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


@pytest.mark.parametrize(
    "y",
    [[3.0], [2.0, 2.0, 2.0], [1e-3, 1e-12, 1e-24], [5.0, math.inf, 4.0], [math.nan]],
)
def test_degenerate_series_still_draw(y: list[float]) -> None:
    chart = Chart(300, 200)
    x = list(range(len(y)))
    axes = chart.axes((50, 20, 290, 170), x, y, integer_x=True)
    assert axes.xlim[0] < axes.xlim[1] and axes.ylim[0] < axes.ylim[1]
    assert all(float(t).is_integer() for t in axes.xticks)
    chart.line(axes, x, y, hex_colour("#d9531e"))
    chart.finish_axes(axes, "title", "x", "y")
    image = _png_pixels(chart)
    assert image.shape == (200, 300, 3)
    orange = (image[..., 0].astype(int) - image[..., 2] > 60).sum()
    finite = sum(math.isfinite(v) for v in y)
    assert (orange > 20) == (finite > 0)  # every finite point is drawn, nothing else is orange


def test_a_histogram_fills_the_area_under_its_counts() -> None:
    chart = Chart(400, 300)
    edges = np.linspace(0.0, 10.0, 11)
    counts = np.array([0, 0, 0, 0, 0, 100, 100, 0, 0, 0])  # one block over [5, 7]
    axes = chart.axes((40, 20, 380, 260), edges, [0, 100])
    axes.ylim = (0.0, axes.ylim[1])
    chart.steps(axes, edges, counts, (0, 0, 255), alpha=1.0)
    image = _png_pixels(chart)
    blue = (image[..., 2] > 200) & (image[..., 0] < 60)
    columns = np.nonzero(blue.any(axis=0))[0]
    left, _ = axes.point(5.0, 0.0)
    right, _ = axes.point(7.0, 0.0)
    assert abs(columns.min() - left / 2) <= 2 and abs(columns.max() - right / 2) <= 2
    rows = np.nonzero(blue.any(axis=1))[0]
    _, top = axes.point(5.0, 100.0)
    _, bottom = axes.point(5.0, 0.0)
    assert abs(rows.min() - top / 2) <= 2 and abs(rows.max() - bottom / 2) <= 2


def test_every_sign_the_calibration_plot_draws_has_a_glyph(monkeypatch: pytest.MonkeyPatch) -> None:
    """Pillow's font lacks ‖ − × µ σ …: the plot's labels are spelled with signs it has (a
    box for a missing glyph would read as garbage), and a sign with no spelling becomes ?."""
    from robokin.calibration.pipeline import calibrate
    from robokin.calibration.report.files import plot_png
    from robokin.calibration.simulation import simulate
    from robokin.model.tables import load_table

    drawn: list[str] = []
    original = Chart.text

    def record(self: Chart, xy: tuple[float, float], text: str, *args: Any, **kw: Any) -> None:
        drawn.append(text)
        original(self, xy, text, *args, **kw)

    monkeypatch.setattr(Chart, "text", record)
    table = load_table("anthropomorphic")
    # sub-millimetre noise: the unit is µm, and the x label has ‖ and −
    result = calibrate(table, simulate(table, 200, 0.00002, {"l1": 2.00001}, seed=7))
    plot_png(result)
    labels = " ".join(drawn)
    assert "µm" in labels and "‖" in labels and "−" in labels  # what needs spelling is drawn
    assert not has_glyph("‖") and not has_glyph("µ")  # the font lacks them: the test matters
    assert all(has_glyph(c) for c in drawable(labels))
    assert drawable("error ‖p(q) − x‖ [µm] ×1e-3, bras_é") == "error |p(q) - x| [um] x1e-3, bras_?"


def test_the_plot_needs_no_matplotlib() -> None:
    """calibration.png draws its text with Pillow's own font: with matplotlib impossible to
    import or find, the plot still has its labels, and matplotlib is no dependency."""
    script = (
        "import sys, importlib.abc\n"
        "class Refuse(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] == 'matplotlib':\n"
        "            raise ImportError('matplotlib is not installed')\n"
        "sys.meta_path.insert(0, Refuse())\n"
        "from robokin.calibration.report.chart import Chart\n"
        "chart = Chart(200, 60)\n"
        "chart.text((100, 30), 'calibrated: RMS 1.2 mm', 13)\n"
        "sys.stdout.buffer.write(chart.png())\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=120)
    assert done.returncode == 0, done.stderr.decode()
    image = np.asarray(Image.open(io.BytesIO(done.stdout)).convert("L"))
    assert (image < 128).sum() > 100  # the text is drawn
    pyproject = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert not any(d.startswith("matplotlib") for d in pyproject["project"]["dependencies"])
