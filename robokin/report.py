"""The files a calibration writes: calibrated table and URDF, ``calibration.json``, the plot.

Everything is rendered in memory first and each file is then written atomically, so a
failure leaves no partial output; the nominal table and URDF are never touched.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from robokin.dh import Table
from robokin.errors import CalibrationError
from robokin.io import atomic_write_all, json_text, refuse_overwriting_inputs
from robokin.result import CalibrationResult
from robokin.tables import dump_table
from robokin.urdf import to_urdf


def file_stem(name: str) -> str:
    """A file-name-safe form of an arm name."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "arm"


def plot_png(result: CalibrationResult) -> bytes:
    """Objective per iteration, and the position errors before and after [mm].

    Drawn with :mod:`robokin.chart` (Pillow), not matplotlib, whose import alone would be
    most of a small calibration's run time (docs/benchmarks.md).
    """
    from robokin.chart import Chart, hex_colour

    orange, grey = hex_colour("#d9531e"), hex_colour("#7f7f7f")
    chart = Chart(1210, 462)
    steps = np.arange(len(result.history))
    history = np.asarray(result.history, dtype=float)
    axes = chart.axes((80, 40, 590, 400), steps, history, integer_x=True)
    chart.line(axes, steps, history, orange)
    chart.finish_axes(axes, f"{result.arm}: objective per iteration ({result.loss} loss)",
                      "iteration", "MSE [m²]")  # fmt: skip

    before = np.linalg.norm(result.residuals_before, axis=1) * 1e3
    after = np.linalg.norm(result.residuals_after, axis=1) * 1e3
    top = float(np.percentile(np.concatenate([before, after]), 99.5))
    bins = np.linspace(0.0, max(top, 1e-6), 50)
    counts = [np.histogram(errors, bins=bins)[0] for errors in (before, after)]
    axes = chart.axes((690, 40, 1195, 400), bins, [0, max(c.max() for c in counts)])
    axes.ylim = (0.0, axes.ylim[1])  # counts start at zero
    entries = [
        (f"nominal: MSE {result.mse_before:.4g} m²", grey, 0.55),
        (f"calibrated: MSE {result.mse_after:.4g} m²", orange, 0.65),
    ]
    for count, (_, colour, alpha) in zip(counts, entries, strict=True):
        chart.steps(axes, bins, count, colour, alpha)
    chart.finish_axes(axes, f"residuals before and after ({result.n_fit} samples)",
                      "position error ‖p(q) − x‖ [mm]", "samples")  # fmt: skip
    chart.legend(axes, entries)
    return chart.png()


def write_outputs(
    result: CalibrationResult,
    out_dir: str | Path,
    data_path: str,
    command: str,
    inputs: Sequence[str | Path | None] = (),
) -> list[Path]:
    """Write the calibration outputs into ``out_dir``; returns their paths.

    For a table: the calibrated table and its URDF; for a URDF: the input file with the
    corrected origins (``<stem>_calibrated.urdf``); then ``calibration.json`` and the plot.
    """
    from robokin.urdf_arm import UrdfArm, corrected_urdf

    out = Path(out_dir)
    try:
        json_data = json_text(result.to_dict())
    except ValueError:  # json refuses NaN and infinity: the fit did not stay finite
        raise CalibrationError(
            "the fit produced numbers that are not finite; check the data's units and size",
            file=data_path,
        ) from None
    png = plot_png(result)
    if isinstance(result.table, UrdfArm):
        files = [(out / f"{file_stem(result.table.stem)}_calibrated.urdf",
                  corrected_urdf(result.table))]  # fmt: skip
    else:
        files = _table_files(result, out, data_path, command)
    files += [(out / "calibration.json", json_data), (out / "calibration.png", png)]
    # no output may replace an input of the run (whatever link or path leads to it)
    sources = [result.nominal_table.source, data_path, *inputs]
    refuse_overwriting_inputs(sources, [path for path, _ in files], CalibrationError)
    atomic_write_all(files)  # all, or none
    return [path for path, _ in files]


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
