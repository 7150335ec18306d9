"""``calibration.html``: one self-contained page that shows what a calibration found.

The summary (samples, RMS before and after, validation, σ̂, the model chosen and its
candidates, the prior), the parameter table and the figures of
:mod:`robokin.calibration.report.figures`
(docs/commands.md, the outputs of ``robokin calibrate``).  The page loads nothing: no script, font,
image or style sheet from anywhere (its content security policy forbids it), and every name
in it is escaped.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from robokin.calibration.advice import quantity, show
from robokin.calibration.report.figures import (
    MAX_POINTS,
    axis_residuals_svg,
    candidates_svg,
    correlation_svg,
    error_per_sample_svg,
)
from robokin.calibration.report.svg import escape

if TYPE_CHECKING:  # annotations only: result.py writes through this package
    from robokin.calibration.result import CalibrationResult, ParameterEstimate, Selection

_STYLE = """body{font-family:sans-serif;margin:1.5em auto;max-width:1000px;color:#222}
table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{padding:2px 10px;text-align:left}
table.numbers td{text-align:right;font-variant-numeric:tabular-nums}
table.numbers td:first-child{text-align:left}tr:nth-child(even){background:#f4f4f4}
th{border-bottom:1px solid #999}figure{margin:0 0 1.5em}figcaption{color:#555;font-size:90%}
tr.chosen{font-weight:bold}"""
# nothing may be fetched: not even by a name a URDF smuggled past the escaping
_POLICY = "default-src 'none'; style-src 'unsafe-inline'"


def report_html(result: CalibrationResult) -> str:
    """The page, as text."""
    title = f"Calibration of {result.arm}"
    body = [f"<h1>{escape(title)}</h1>", "<h2>Summary</h2>", _summary(result)]
    if result.selection is not None:
        body += ["<h2>Model chosen by cross-validation</h2>", _candidates(result.selection)]
    body += ["<h2>Parameters</h2>", _parameters(result), "<h2>Figures</h2>"]
    large = result.n_fit > MAX_POINTS
    caption = (f"Past {MAX_POINTS} samples each dot is the largest error of a run of "
               "consecutive samples (the page stays small)." if large else "")  # fmt: skip
    figures = [
        (error_per_sample_svg(result), "Each fitted sample's 3-D error before (nominal arm) and"
         f" after (calibrated). {caption}"),
        (axis_residuals_svg(result), "Predicted − measured positions along each axis of the"
         " instrument frame, every marker of every fitted sample."),
        (correlation_svg(result), "Correlation of the estimates (blue −1, white 0, red +1);"
         " strongly correlated parameters are hard to tell apart."),
    ]  # fmt: skip
    if result.selection is not None:
        figures.append((candidates_svg(result.selection), "Cross-validated and fit RMS of each"
                        " candidate model; the lowest cross-validated one is chosen."))  # fmt: skip
    body += [_figure(svg, caption) for svg, caption in figures]
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f'<meta http-equiv="Content-Security-Policy" content="{_POLICY}">'
        f"<title>{escape(title)}</title><style>{_STYLE}</style></head>\n<body>\n"
        + "\n".join(body)
        + "\n</body></html>\n"
    )


def _figure(svg: str, caption: str) -> str:
    return f"<figure>{svg}<figcaption>{escape(caption)}</figcaption></figure>"


def _rows(rows: list[tuple[str, str]]) -> str:
    cells = "".join(f"<tr><th>{escape(k)}</th><td>{escape(v)}</td></tr>" for k, v in rows)
    return f'<table class="summary">{cells}</table>'


def _summary(result: CalibrationResult) -> str:
    rms = (math.sqrt(result.mse_before), math.sqrt(result.mse_after))
    held = f", {result.n_holdout} held out" if result.n_holdout else ""
    rows = [("arm", result.arm), ("loss", result.loss),
            ("samples", f"{result.n_samples} read, {result.n_fit} fitted{held}")]  # fmt: skip
    if result.n_poses:  # 0: not counted
        repeats = result.n_samples - result.n_poses
        rows.append(("poses", f"{result.n_poses} distinct poses among the samples read"
                     + (f" ({repeats} samples repeat a pose)" if repeats else "")))  # fmt: skip
    rows += [
        ("RMS 3-D error", f"{_length(rms[0])} → {_length(rms[1])} (nominal arm →"
                          " calibrated)"),
        ("largest 3-D error after", _length(result.max_error)),
        ("RMS per axis after", ", ".join(f"{a} {_length(float(v))}"
                                         for a, v in zip("xyz", result.per_axis_rms, strict=True))),
        ("σ̂ per axis", _length(result.sigma_pos)),
    ]  # fmt: skip
    if result.rms_rot is not None:
        rows.append(("RMS orientation error", " → ".join(f"{v * 1e3:.4g} mrad"
                                                         for v in result.rms_rot)))  # fmt: skip
    if result.sigma_rot is not None:
        rows.append(("σ̂ of orientations", f"{result.sigma_rot * 1e3:.4g} mrad"))
    if result.rmse_holdout is not None:
        rows.append(("held-out RMS 3-D error", _length(result.rmse_holdout)))
    if result.rmse_validate is not None:
        before, after = result.rmse_validate
        rows.append(("validation RMS 3-D error", f"{_length(before)} → {_length(after)}"))
    rows += _model_rows(result)
    return _rows(rows)


def _model_rows(result: CalibrationResult) -> list[tuple[str, str]]:
    ident = result.identifiability
    method = {"poses": "from the poses (their repeats share a model error)",
              "rows": "from the rows (each sample independent)"}  # fmt: skip
    rows = [("parameters fitted", f"{len(result.params)}, intervals with {result.dof} degrees"
                                  " of freedom"),
            ("standard errors", method.get(result.std_error_method, result.std_error_method)),
            ("identifiability", f"rank {ident.rank}/{ident.n_params}, condition number"
                                f" {ident.condition_number:.3g}")]  # fmt: skip
    if result.selection is not None:
        chosen = result.selection.candidates[result.selection.chosen]
        rows.append(("model", f"{chosen.label} (chosen by {result.selection.folds}-fold"
                              " cross-validation)"))  # fmt: skip
    if result.prior is not None:
        length, angle = result.prior["length"], result.prior["angle"]
        rows.append(("prior towards nominal", f"tolerance {_length(length)} for lengths,"
                     f" {angle * 1e3:.4g} mrad for angles"))  # fmt: skip
    rows += [("not fitted", d.sentence()) for d in result.dropped]
    if result.loss != "linear":
        rows.append(("outliers flagged", str(len(result.outliers))))
    rows.append(("solver", result.message))
    return rows


def _candidates(selection: Selection) -> str:
    head = ("<tr><th>model</th><th>parameters</th><th>fit RMS</th>"
            "<th>cross-validated RMS</th><th>note</th></tr>")  # fmt: skip
    rows = []
    for k, c in enumerate(selection.candidates):
        fit, cv = (_length(v) if v == v else "–" for v in (c.fit_rms, c.cv_rms))
        mark = ' class="chosen"' if k == selection.chosen else ""
        cells = [c.label + (" (chosen)" if mark else ""), str(c.n_params), fit, cv, c.note]
        rows.append(f"<tr{mark}>" + "".join(f"<td>{escape(v)}</td>" for v in cells) + "</tr>")
    caption = f"{selection.folds} folds over whole poses, seed {selection.seed}"
    return (f'<table class="numbers candidates"><caption>{escape(caption)}</caption>{head}'
            + "".join(rows) + "</table>")  # fmt: skip


def _parameters(result: CalibrationResult) -> str:
    head = ("<tr><th>name</th><th>estimate</th><th>± 95 %</th><th>nominal</th>"
            "<th>estimate − nominal</th><th>prior tolerance</th></tr>")  # fmt: skip
    rows = [_parameter_row(p, quantity(p.name, result.nominal_table) or "", result.prior)
            for p in result.params]  # fmt: skip
    note = ("± is the half-width of the 95 % confidence interval; for world and marker the"
            " nominal is the registered start, and no prior applies to them")  # fmt: skip
    return (f'<table class="numbers parameters"><caption>{escape(note)}</caption>{head}'
            + "".join(rows) + "</table>")  # fmt: skip


def _parameter_row(p: ParameterEstimate, kind: str, prior: dict[str, float] | None) -> str:
    """One row: the values in rad or m, their differences in mrad or mm (unitless when the
    name's kind is not known)."""
    unit, small, scale = {"angle": ("rad", "mrad", 1e3), "length": ("m", "mm", 1e3)}.get(
        kind, ("", "", 1.0)
    )
    half = (p.ci95[1] - p.ci95[0]) / 2
    setup = p.name.startswith(("world.", "marker"))
    tolerance = "–"
    if prior is not None and kind and not setup:
        tolerance = f"{prior[kind] * scale:.4g} {small}"
    change = (p.estimate - p.nominal) * scale
    cells = [
        p.name,
        f"{p.estimate:.6f} {unit}".rstrip(),
        f"{_digits(half * scale)} {small}".rstrip(),
        f"{p.nominal:.6g} {unit}".rstrip() + (" (start)" if setup else ""),
        f"{'+' if change >= 0 else ''}{_digits(change)} {small}".rstrip(),
        tolerance,
    ]
    return (
        f'<tr data-name="{escape(p.name)}">'
        + "".join(f"<td>{escape(c)}</td>" for c in cells)
        + "</tr>"
    )


def _digits(value: float) -> str:
    """Three significant digits, without an exponent (``1400``, ``0.0106``)."""
    if not math.isfinite(value):
        return str(value)
    return str(np.format_float_positional(value, precision=3, fractional=False, trim="-"))


def _length(value: float) -> str:
    """A length [m] in the unit that suits its size (m, mm or µm)."""
    return show(value, "length")
