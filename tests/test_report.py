"""The calibration plot: what it draws, read back from the PNG's pixels."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from robokin.calibration.pipeline import calibrate
from robokin.calibration.report.files import plot_png
from robokin.calibration.simulation import simulate
from robokin.model.tables import load_table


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


def test_the_plot_data_is_in_the_data_units_and_says_what_it_clips() -> None:
    from robokin.calibration.report.files import plot_data

    table = load_table("anthropomorphic")
    # sub-millimetre noise: the errors are shown in µm; one gross outlier is clipped and told
    m = simulate(table, 1000, 0.00002, {"l2": 2.00005}, seed=3, outliers=0.002,
                 outlier_size=0.0005)  # fmt: skip
    result = calibrate(table, m, loss="huber")
    data = plot_data(result)
    assert data.unit == "µm"
    errors = np.linalg.norm(result.residuals_after, axis=1) * 1e6
    np.testing.assert_allclose(data.after, errors)
    assert data.beyond == int(np.sum(np.concatenate([data.before, data.after]) > data.bins[-1]))
    assert data.beyond >= 2 and data.bins[-1] < errors.max()  # the outliers, told
    # the objective per function evaluation: at least one per iterate, starting at the start
    assert len(data.objective) >= len(result.history)
    assert data.objective[0] == pytest.approx(np.sqrt(result.mse_before) * 1e6, rel=1e-9)
    # without outliers the range covers the largest error
    clean = calibrate(table, simulate(table, 300, 0.002, seed=4))
    plain = plot_data(clean)
    assert plain.unit == "mm" and plain.beyond == 0
    assert plain.bins[-1] == pytest.approx(max(plain.before.max(), plain.after.max()), rel=1e-12)


def test_error_lengths_are_numpys_norms_to_the_bit() -> None:
    """The plot's error lengths are np.linalg.norm's, at every scale (the same histogram)."""
    from robokin.calibration.report.numbers import lengths

    rng = np.random.default_rng(5)
    for scale in (1e-9, 1e-3, 1.0, 1e3):
        vectors = rng.normal(size=(5000, 3)) * scale
        assert np.array_equal(lengths(vectors), np.linalg.norm(vectors, axis=1))


def test_the_histograms_counts_are_numpys_for_its_edges() -> None:
    """Counted by bin arithmetic, the plot's histogram is np.histogram's with the edges given,
    values on the edges (the last one inclusive) and beyond them included."""
    from robokin.calibration.report.files import histogram_counts

    rng = np.random.default_rng(11)
    for top in (1e-9, 0.37, 2.5, 1e4):
        edges = np.linspace(0.0, top, 50)
        near = [np.nextafter(edges, np.inf), np.nextafter(edges, -np.inf)]
        values = np.concatenate([rng.exponential(top / 3, 20_000), edges, edges[-1:] * 1.5, *near])
        counts = histogram_counts(values, edges)
        np.testing.assert_array_equal(counts, np.histogram(values, bins=edges)[0])
        assert counts.sum() == np.sum((values >= 0) & (values <= top))  # nothing outside
