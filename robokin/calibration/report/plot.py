"""``calibration.png`` from its numbers (:class:`Plot`): the RMS 3-D error per function
evaluation (log scale), and the histograms of the 3-D errors before and after.

Drawn with :mod:`robokin.calibration.report.chart` (Pillow), not matplotlib, whose import
alone would be most of a small calibration's run time.  The numbers are few (the counts, not
the errors), so that a child process can draw the plot
(:mod:`robokin.calibration.child`); this module imports nothing of robokin but the chart,
and that only to draw.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Plot:
    """What the plot shows, in ``unit``: the calibration's ``arm``, ``loss`` and ``n_fit``;
    ``objective``, the RMS 3-D error per function evaluation; ``bins``, the histograms'
    edges; ``counts`` and ``rms``, before and after; ``beyond``, how many errors lie past
    the last edge."""

    arm: str
    loss: str
    n_fit: int
    unit: str
    objective: np.ndarray = field(repr=False)
    bins: np.ndarray = field(repr=False)
    counts: tuple[np.ndarray, np.ndarray] = field(repr=False)
    rms: tuple[float, float]
    beyond: int


def draw(plot: Plot) -> bytes:
    """The plot as PNG bytes (Pillow imported here: the numbers are made without it)."""
    from robokin.calibration.report.chart import Chart, hex_colour

    unit = plot.unit
    orange, grey = hex_colour("#d9531e"), hex_colour("#7f7f7f")
    chart = Chart(1210, 462)
    steps = np.arange(1, len(plot.objective) + 1)
    axes = chart.axes((80, 40, 590, 400), steps, plot.objective, integer_x=True, log_y=True)
    chart.line(axes, steps, plot.objective, orange)
    title = f"{plot.arm}: objective per function evaluation ({plot.loss} loss)"
    chart.finish_axes(axes, title, "function evaluation", f"RMS 3-D error [{unit}], log scale")

    bins, counts, rms = plot.bins, plot.counts, plot.rms
    axes = chart.axes((690, 40, 1195, 400), bins, [0, max(c.max() for c in counts)])
    axes.ylim = (0.0, axes.ylim[1])  # counts start at zero
    entries = [
        (f"nominal: RMS {rms[0]:.4g} {unit}", grey, 0.55),
        (f"calibrated: RMS {rms[1]:.4g} {unit}", orange, 0.65),
    ]
    for count, (_, colour, alpha) in zip(counts, entries, strict=True):
        chart.steps(axes, bins, count, colour, alpha)
    title = f"3-D errors before and after ({plot.n_fit} samples)"
    if plot.beyond:
        title += f"; {plot.beyond} beyond {bins[-1]:.3g} {unit} not shown"
    chart.finish_axes(axes, title, f"position error ‖p(q) − x‖ [{unit}]", "samples")
    chart.legend(axes, entries)
    return chart.png()
