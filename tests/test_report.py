"""The calibration plot: what it draws, read back from the PNG's pixels."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

from robokin.calibration import calibrate
from robokin.report import plot_png
from robokin.simulation import simulate
from robokin.tables import load_table


def _warm(image: np.ndarray) -> np.ndarray:
    """Pixels of the orange (#d9531e) at any opacity over white or grey."""
    rgb = image.astype(int)
    return (rgb[..., 0] - rgb[..., 2] > 60) & (rgb[..., 0] > rgb[..., 1])


def _mid_grey(image: np.ndarray) -> np.ndarray:
    """Pixels of the translucent grey (#7f7f7f at 0.55 over white: about 185)."""
    rgb = image.astype(int)
    flat = (np.ptp(rgb, axis=-1) < 6) & (rgb[..., 0] > 170) & (rgb[..., 0] < 200)
    return flat


def test_the_plot_shows_the_objective_and_both_histograms() -> None:
    table = load_table("anthropomorphic")
    truth = {"l1": 1.9956, "l2": 1.9949, "l3": 2.0034}
    result = calibrate(table, simulate(table, 400, 0.0267, truth, seed=7))
    png = plot_png(result)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    assert image.shape == (462, 1210, 3)  # 11 × 4.2 inches at 110 dpi
    left, right = image[:, :605], image[:, 605:]
    # left: the objective per iteration, an orange line with markers (no filled area)
    assert 300 < _warm(left).sum() < 20_000
    # right: two filled histograms, the calibrated one (orange) over the nominal one (grey,
    # showing where the nominal errors are larger): far more of both than text and grid give
    assert _warm(right).sum() > 30_000
    assert _mid_grey(right).sum() > 4 * _mid_grey(left).sum()
