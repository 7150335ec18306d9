"""The files a calibration writes: calibrated table and URDF, ``calibration.json``, the plot
and ``calibration.html`` (:mod:`robokin.calibration.report.html`).

Everything is rendered in memory first; every model file is read back and must predict the
measurements as the fit did (:mod:`robokin.calibration.readback`); the files are then written
atomically (all or none), ``calibration.json`` last with their SHA-256
(:mod:`robokin.io.provenance`), so a failure leaves no partial output and a folder whose JSON
does not match its files is detectable; the nominal table and URDF are never touched.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from robokin.calibration.report.numbers import column_counts, largest, lengths, percentile
from robokin.calibration.report.units import data_unit
from robokin.errors import CalibrationError
from robokin.io.files import atomic_write, atomic_write_all, json_text, refuse_overwriting_inputs
from robokin.model.dh import Table
from robokin.model.spatial import Array
from robokin.model.tables import dump_table
from robokin.urdf.write import to_urdf

if TYPE_CHECKING:  # annotations only: result.py writes through this module
    from robokin.calibration.report.plot import Plot
    from robokin.calibration.result import CalibrationResult
    from robokin.io.measurements import Measurements


def file_stem(name: str) -> str:
    """A file-name-safe form of an arm name."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "arm"


@dataclass(frozen=True)
class PlotData:
    """What the plot shows, in ``unit`` (``m``, ``mm`` or ``µm``): ``objective``, the RMS
    3-D error per function evaluation; ``before``, ``after``, the 3-D error of each sample;
    ``bins``, the histogram's edges; ``beyond``, how many errors lie past its last edge."""

    unit: str
    objective: Array
    before: Array
    after: Array
    bins: Array
    beyond: int


def plot_data(result: CalibrationResult) -> PlotData:
    """What :func:`plot_png` draws, in the unit of the data's size: the RMS 3-D error per
    function evaluation, and the histogram of the 3-D errors before and after (its range
    covers the largest error unless a few outliers would squeeze the rest; then it is
    clipped and says how many it leaves out)."""
    unit, scale = data_unit(result)
    objective = np.sqrt(np.asarray(result.evaluations or result.history, dtype=float)) * scale
    before = lengths(result.residuals_before) * scale
    after = lengths(result.residuals_after) * scale
    # the largest error scaled: the largest scaled error (rounding keeps the order)
    top = max(largest(r)[1] for r in (result.residuals_before, result.residuals_after)) * scale
    typical = percentile([before, after], 99.5)
    clipped = top > 3.0 * typical and typical > 0
    edge = 1.2 * typical if clipped else top
    beyond = sum(int(np.count_nonzero(e > edge)) for e in (before, after)) if clipped else 0
    return PlotData(
        unit=unit,
        objective=objective,
        before=before,
        after=after,
        bins=np.linspace(0.0, max(edge, 1e-12), 50),
        beyond=beyond,
    )


def histogram_counts(values: Array, edges: Array) -> Array:
    """``np.histogram(values, bins=edges)[0]`` for the equal bins ``np.linspace`` makes
    from ``edges[0]`` to ``edges[-1]`` (:func:`robokin.calibration.report.numbers.column_counts`:
    numpy's counts, in fewer passes)."""
    return column_counts(values, float(edges[0]), float(edges[-1]), len(edges) - 1)[0]


def plot_of(result: CalibrationResult) -> Plot:
    """The numbers :func:`plot_png` draws (:func:`plot_data`, the histograms' counts and the
    RMS errors)."""
    from robokin.calibration.report.plot import Plot

    data = plot_data(result)
    counts = (histogram_counts(data.before, data.bins), histogram_counts(data.after, data.bins))
    rms = (np.sqrt(np.mean(data.before**2)), np.sqrt(np.mean(data.after**2)))
    return Plot(result.arm, result.loss, result.n_fit, data.unit, data.objective, data.bins,
                counts, rms, data.beyond)  # fmt: skip


def plot_png(result: CalibrationResult) -> bytes:
    """RMS 3-D error per function evaluation (log scale), and the 3-D errors before and
    after, in the unit of the data's size (see :func:`plot_data`), drawn by
    :func:`robokin.calibration.report.plot.draw`."""
    return _draw(plot_of(result))


def _draw(plot: Plot) -> bytes:
    from robokin.calibration.report.plot import draw

    return draw(plot)


def write_outputs(
    result: CalibrationResult,
    out_dir: str | Path,
    data_path: str,
    command: str,
    inputs: Sequence[str | Path | None] = (),
    samples: Sequence[Measurements] = (),
) -> list[Path]:
    """Write the calibration outputs into ``out_dir``; returns their paths.

    For a table: the calibrated table and its URDF; for a URDF: the input file with the
    corrected origins (``<stem>_calibrated.urdf``); then the plot and the report page
    (``calibration.html``), and ``calibration.json`` last, with the SHA-256 of every other
    file (:mod:`robokin.io.provenance`).  ``inputs``: the run's other input files
    (``--validate``); ``samples``: the measurements fitted (first) and validated, which
    every model file must predict as the fit did (:mod:`robokin.calibration.readback`; without them,
    random poses are checked).  One run at a time writes into ``out_dir``
    (:func:`robokin.io.provenance.output_lock`); a failure before the JSON leaves no output
    in place.
    """
    from robokin.calibration import child
    from robokin.calibration.readback import check_files, fitted, urdf_items
    from robokin.calibration.report.html import report_html
    from robokin.io.provenance import Provenance, output_lock

    out = Path(out_dir)
    data = result.to_dict()
    _json_of(data, data_path)  # a fit that is not finite is refused before anything else
    plot = plot_of(result)
    child.ask([("png", plot)])  # drawn there (if a child runs) while the rest is made here
    models = _model_files(result, out, data_path, command)
    residuals = None
    if samples and not result.n_holdout and samples[0].n_samples == result.n_fit:
        residuals = result.residuals_after  # samples[0]'s: the fit's own predictions
    expected = fitted(result.table, result.frames, samples, residuals)
    if child.child_running():  # the URDFs read back there, beside the page
        child.ask(urdf_items(models, result.table, expected))
    page = report_html(result)
    check_files(models, result.table, expected)  # a table here; a URDF by the child's answer
    others: list[tuple[Path, str | bytes]] = [
        (out / "calibration.png", child.answer("png", lambda asked: asked is plot) or _draw(plot)),
        (out / "calibration.html", page),
    ]
    files = models + others
    json_path = out / "calibration.json"
    # no output may replace an input of the run (whatever link or path leads to it)
    sources = [result.nominal_table.source, data_path, *inputs]
    refuse_overwriting_inputs(sources, [json_path, *(p for p, _ in files)], CalibrationError)
    with output_lock(out):
        atomic_write_all(files)  # all, or none
        provenance = Provenance.of(command, sources, files)
        atomic_write(json_path, _json_of({**data, **provenance.to_dict()}, data_path))
    return [*(p for p, _ in models), json_path, *(p for p, _ in others)]


def _json_of(data: dict[str, Any], data_path: str) -> str:
    try:
        return json_text(data)
    except ValueError:  # json refuses NaN and infinity: the fit did not stay finite
        raise CalibrationError(
            "the fit produced numbers that are not finite; check the data's units and size",
            file=data_path,
        ) from None


def _model_files(
    result: CalibrationResult, out: Path, data_path: str, command: str
) -> list[tuple[Path, str | bytes]]:
    """The calibrated model's files: the corrected URDF, or the table and its URDF."""
    from robokin.urdf.arm import UrdfArm, corrected_urdf

    if isinstance(result.table, UrdfArm):
        name = f"{file_stem(result.table.stem)}_calibrated.urdf"
        return [(out / name, corrected_urdf(result.table))]
    return _table_files(result, out, data_path, command)


def _table_files(
    result: CalibrationResult, out: Path, data_path: str, command: str
) -> list[tuple[Path, str | bytes]]:
    stem = file_stem(result.arm)
    fitted = ", ".join(f"{p.name} = {p.estimate!r}" for p in result.params)
    comment = (
        f"Calibrated by robokin from {data_path} ({result.n_fit} samples, {result.loss} loss).\n"
        f"Command: {command}\n"
        f"Fitted: {fitted}\n"
        f"MSE {result.mse_before:.6g} -> {result.mse_after:.6g} m^2; see calibration.json."
    )
    assert isinstance(result.table, Table)
    return [
        (out / f"{stem}_calibrated.toml", dump_table(result.table, comment)),
        (out / f"{stem}_calibrated.urdf", to_urdf(result.table)),
    ]
