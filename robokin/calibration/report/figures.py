"""The figures of ``calibration.html`` as inline SVG (docs/commands.md, the outputs of
``robokin calibrate``).

Error per sample before and after, residuals per axis, the parameters' correlation matrix, and the
cross-validation of the candidate models.  Lengths are shown in the unit of the data's size
(:func:`robokin.calibration.report.units.data_unit`, as in calibration.png).  Large data are
aggregated so that the page stays small: past :data:`MAX_POINTS` samples, each dot is the largest
error of a run of consecutive samples, and the figure says so.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from robokin.calibration.report.numbers import column_counts, largest, lengths, square_sums
from robokin.calibration.report.svg import Figure, diverging, escape, limits
from robokin.calibration.report.units import data_unit, display_unit
from robokin.model.spatial import Array

if TYPE_CHECKING:  # annotations only: result.py writes through this package
    from robokin.calibration.result import CalibrationResult, Selection

MAX_POINTS = 1000  # dots per series of the error-per-sample figure
BEFORE, AFTER = "#7f7f7f", "#d9531e"  # the colours of calibration.png


def sample_errors(residuals: Array, n_fit: int) -> Array:
    """The RMS 3-D error of each fitted sample [m] over its K markers (rows ``i·K + k``);
    with one marker, the residuals' lengths as the plot has them (the same numbers)."""
    if len(residuals) == n_fit:
        return lengths(residuals)
    squares = residuals[:, 0] ** 2 + residuals[:, 1] ** 2 + residuals[:, 2] ** 2
    if len(squares) > n_fit:  # several markers (a sum over an axis of 3 is slow in numpy)
        squares = np.mean(squares.reshape(n_fit, -1), axis=1)
    return np.sqrt(squares)


def _runs(values: Array, size: int) -> Array:
    """The largest of each run of ``size`` consecutive values (the last run may be shorter)."""
    whole = len(values) // size * size
    out = values[:whole].reshape(-1, size).max(axis=1)
    if whole < len(values):
        out = np.append(out, values[whole:].max())
    return np.asarray(out)


def error_per_sample_svg(result: CalibrationResult) -> str:
    """Each fitted sample's 3-D error before (nominal arm) and after, in sample order."""
    unit, scale = data_unit(result)
    before = sample_errors(result.residuals_before, result.n_fit) * scale
    after = sample_errors(result.residuals_after, result.n_fit) * scale
    run = max(1, math.ceil(len(before) / MAX_POINTS))
    title = f"3-D error per sample ({result.n_fit} fitted samples)"
    if run > 1:  # the page stays small: the worst of each run of samples
        before, after = _runs(before, run), _runs(after, run)
        title = f"largest 3-D error of each {run} consecutive samples ({result.n_fit} fitted)"
    x = (np.arange(len(before)) * run + 1).astype(float)
    figure = Figure(900, 350, "3-D error per sample before and after calibration")
    ylim = limits(np.concatenate([before, after]), start_at_zero=True)
    axes = figure.axes((70, 30, 880, 280), limits(x), ylim, title, "fitted sample",
                       f"3-D error [{unit}]")  # fmt: skip
    figure.dots(axes, x, before, BEFORE, opacity=0.7)
    figure.dots(axes, x, after, AFTER)
    rms = [math.sqrt(result.mse_before) * scale, math.sqrt(result.mse_after) * scale]
    figure.legend(250, 340, [(f"nominal arm: RMS {rms[0]:.4g} {unit}", BEFORE)])
    figure.legend(500, 340, [(f"calibrated: RMS {rms[1]:.4g} {unit}", AFTER)])
    return figure.render()


TYPICAL_FROM = 200_000  # residual components from which the typical size is taken from a subsample


def _edge(before: Array, after: Array) -> float:
    """The histograms' half-range [m]: the largest |component|, unless a few outliers would
    squeeze the rest (then 1.2 × the 99.5th percentile, of an evenly strided subsample when
    there are more than :data:`TYPICAL_FROM` components: it only sets the figure's range)."""
    top = max(largest(before)[0], largest(after)[0])
    step = max(1, (before.size + after.size) // TYPICAL_FROM)
    size = np.abs(np.concatenate([before[::step].ravel(), after[::step].ravel()]))
    rank = int(0.995 * (len(size) - 1))
    typical = float(np.partition(size, rank)[rank])
    if top > 3.0 * typical > 0:
        return 1.2 * typical
    return max(top, 1e-12)


def axis_residuals_svg(result: CalibrationResult) -> str:
    """Histograms of the residuals along x, y and z, before and after."""
    unit, scale = data_unit(result)
    before, after = result.residuals_before, result.residuals_after
    edge = _edge(before, after)
    bins = np.linspace(-edge, edge, 41)  # [m]; drawn in the unit
    figure = Figure(900, 320, "residuals per axis before and after calibration")
    beyond = 0
    # np.histogram's counts of each axis in 40 bins over [-edge, edge], all axes at once
    per_axis = [column_counts(r, -edge, edge, len(bins) - 1).astype(float) for r in (before, after)]
    for k, axis in enumerate("xyz"):
        counts = [per_axis[0][k], per_axis[1][k]]
        beyond += len(before) + len(after) - int(sum(c.sum() for c in counts))
        left = 60 + 290 * k
        rms = [math.sqrt(square_sums(r)[k] / len(r)) * scale for r in (before, after)]
        title = f"{axis}: RMS {rms[0]:.3g} → {rms[1]:.3g} {unit}"
        ylim = (0.0, 1.05 * max(1.0, max(float(c.max()) for c in counts)))
        xlabel = f"predicted − measured {axis} [{unit}]"
        axes = figure.axes((left, 30, left + 230, 250), (-edge * scale, edge * scale), ylim,
                           title, xlabel, "samples" if k == 0 else "")  # fmt: skip
        figure.steps(axes, bins * scale, counts[0], BEFORE, 0.45)
        figure.steps(axes, bins * scale, counts[1], AFTER, 0.55)
    clipped = f"; {beyond} residuals beyond ±{edge * scale:.3g} {unit} not shown"
    figure.text(450, 312, "grey: nominal arm, orange: calibrated" + (clipped if beyond else ""),
                size=11)  # fmt: skip
    return figure.render()


def correlation_svg(result: CalibrationResult) -> str:
    """The correlation matrix of the estimates as a heat map with the parameters' names;
    its cells, row by row, carry their value (``data-r``) and, up to :data:`MAX_TIPS`
    parameters, a tooltip."""
    names = [p.name for p in result.params]
    n = len(names)
    cell = int(max(8, min(36, 560 // max(n, 1))))
    margin = int(12 + 6.5 * max((len(name) for name in names), default=1))
    width = margin + max(n * cell, 21 * 12) + 30  # the matrix, or the colour scale below it
    figure = Figure(width, margin + n * cell + 60, "correlation matrix of the estimates")
    for i, name in enumerate(names):
        middle = margin + (i + 0.5) * cell
        figure.text(margin - 5, middle + 4, name, "end", 11)
        figure.text(middle + 4, margin - 5, name, "start", 11, rotate=True)
    figure.parts += _cells(result.correlation, names, margin, cell)
    bottom = margin + n * cell + 20
    for k, value in enumerate(np.linspace(-1.0, 1.0, 21)):
        figure.rect(margin + k * 12, bottom, 12, 12, diverging(float(value)))
    figure.text(margin, bottom + 28, "−1", "middle", 11)
    figure.text(margin + 126, bottom + 28, "0", "middle", 11)
    figure.text(margin + 252, bottom + 28, "+1", "middle", 11)
    return figure.render()


MAX_TIPS = 24  # past this many parameters the cells have no tooltip (the page stays small)


def _cells(matrix: Array, names: list[str], margin: int, cell: int) -> list[str]:
    """The heat map's cells, whole pixels, row by row; their values written in them when
    they are large enough to read."""
    parts = []
    tips = len(names) <= MAX_TIPS
    for i, row in enumerate(names):
        for j, column in enumerate(names):
            r = float(matrix[i, j])
            x, y = margin + j * cell, margin + i * cell
            tip = f"<title>{escape(f'{row} / {column}: {r:.3f}')}</title>" if tips else ""
            parts.append(f'<rect class="cell" x="{x}" y="{y}" width="{cell - 1}" '
                         f'height="{cell - 1}" fill="{diverging(r)}" data-r="{r:.4f}">'
                         f"{tip}</rect>")  # fmt: skip
            if cell >= 30:
                ink = "#fff" if abs(r) > 0.6 else "#000"
                parts.append(f'<text x="{x + cell / 2 - 0.5:.1f}" y="{y + cell / 2 + 3:.1f}" '
                             f'text-anchor="middle" fill="{ink}" style="font-size:9px">'
                             f"{r:.2f}</text>")  # fmt: skip
    return parts


def candidates_svg(selection: Selection) -> str:
    """Cross-validated and fit RMS of each candidate model, the chosen one marked."""
    finite = [v for c in selection.candidates for v in (c.cv_rms, c.fit_rms) if v == v]
    unit, scale = display_unit(max(finite, default=1e-3))
    top = max(finite, default=1e-3) * scale * 1.15
    label_width = 12 + 7.0 * max(len(c.label) + 9 for c in selection.candidates)
    height = 50 + 36 * len(selection.candidates) + 40
    figure = Figure(int(label_width + 520), height, "cross-validation of the candidate models")
    axes = figure.axes((label_width, 30, label_width + 400, height - 50), (0.0, top),
                       (0.0, float(len(selection.candidates))),
                       f"{selection.folds}-fold cross-validation over whole poses",
                       f"RMS 3-D error [{unit}]", "", yticks=False)  # fmt: skip
    for k, c in enumerate(selection.candidates):
        row = 30 + 36 * k
        chosen = k == selection.chosen
        figure.text(label_width - 8, row + 22, c.label + (" (chosen)" if chosen else ""), "end",
                    12, bold=chosen)  # fmt: skip
        if c.cv_rms != c.cv_rms:
            figure.text(label_width + 8, row + 22, f"not fitted: {c.note}", "start", 11)
            continue
        for value, colour, offset in ((c.cv_rms, AFTER, 6), (c.fit_rms, BEFORE, 19)):
            if value == value:
                width = float(axes.x(value * scale)) - label_width
                figure.rect(label_width, row + offset, width, 11, colour)
                figure.text(label_width + width + 4, row + offset + 10, f"{value * scale:.4g}",
                            "start", 10)  # fmt: skip
    figure.legend(label_width + 410, 50, [("cross-validated", AFTER), ("fit", BEFORE)])
    return figure.render()
