"""The files a calibration writes: calibrated table and URDF, ``calibration.json``, the plot.

Everything is rendered in memory first and each file is then written atomically, so a
failure leaves no partial output; the nominal table and URDF are never touched.
"""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np

from robokin.calibration import CalibrationResult
from robokin.errors import CalibrationError
from robokin.io import atomic_write_all, json_text
from robokin.tables import dump_table
from robokin.urdf import to_urdf


def file_stem(name: str) -> str:
    """A file-name-safe form of an arm name."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "arm"


def plot_png(result: CalibrationResult) -> bytes:
    """Objective per iteration, and the position errors before and after [mm].

    Kept cheap (it is most of a small calibration's run time): the Agg canvas is used
    directly, the layout is fixed instead of solved, and each histogram is one filled step
    outline instead of a bar per bin.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    fig = Figure(figsize=(11, 4.2), dpi=110)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.07, right=0.985, bottom=0.12, top=0.89, wspace=0.2)
    ax_hist, ax_err = fig.subplots(1, 2)
    steps = np.arange(len(result.history))
    ax_hist.plot(steps, result.history, "o-", color="#d9531e")
    ax_hist.set_xlabel("iteration")
    ax_hist.set_ylabel("MSE [m²]")
    ax_hist.set_title(f"{result.arm}: objective per iteration ({result.loss} loss)")
    ax_hist.ticklabel_format(axis="y", style="sci", scilimits=(-3, 3))
    ax_hist.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax_hist.grid(alpha=0.3)

    before = np.linalg.norm(result.residuals_before, axis=1) * 1e3
    after = np.linalg.norm(result.residuals_after, axis=1) * 1e3
    top = float(np.percentile(np.concatenate([before, after]), 99.5))
    bins = np.linspace(0.0, max(top, 1e-6), 50)
    for errors, alpha, color, label in (
        (before, 0.55, "#7f7f7f", f"nominal: MSE {result.mse_before:.4g} m²"),
        (after, 0.65, "#d9531e", f"calibrated: MSE {result.mse_after:.4g} m²"),
    ):
        counts = np.histogram(errors, bins=bins)[0]
        ax_err.stairs(counts, bins, fill=True, alpha=alpha, color=color, label=label)
    ax_err.set_xlabel("position error ‖p(q) − x‖ [mm]")
    ax_err.set_ylabel("samples")
    ax_err.set_title(f"residuals before and after ({result.n_fit} samples)")
    ax_err.legend(loc="upper right")
    ax_err.grid(alpha=0.3)
    buffer = io.BytesIO()
    fig.canvas.print_png(buffer, pil_kwargs={"compress_level": 1})  # 4× faster, ~1.5× bigger
    return buffer.getvalue()


def write_outputs(
    result: CalibrationResult, out_dir: str | Path, data_path: str, command: str
) -> list[Path]:
    """Write the four calibration outputs into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    stem = file_stem(result.arm)
    fitted = ", ".join(f"{p.name} = {p.estimate!r}" for p in result.params)
    comment = (
        f"Calibrated by robokin from {data_path} ({result.n_fit} samples, {result.loss} loss).\n"
        f"Command: {command}\n"
        f"Fitted: {fitted}\n"
        f"MSE {result.mse_before:.6g} -> {result.mse_after:.6g} m^2; see calibration.json."
    )
    toml_text = dump_table(result.table, comment)
    urdf_text = to_urdf(result.table)
    json_data = json_text(result.to_dict())
    png = plot_png(result)
    files = [
        (out / f"{stem}_calibrated.toml", toml_text),
        (out / f"{stem}_calibrated.urdf", urdf_text),
        (out / "calibration.json", json_data),
        (out / "calibration.png", png),
    ]
    source = result.nominal_table.source
    for path, _ in files:
        if source is not None and path.resolve() == Path(source).resolve():
            raise CalibrationError(
                "would overwrite the nominal table: choose another --out-dir", file=str(path)
            )
    atomic_write_all(files)  # all four, or none
    return [path for path, _ in files]
