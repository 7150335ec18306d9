"""``robokin calibrate``: its options, the run (read, fit, warn, write) and the console
summary; it also adds ``robokin simulate`` (:mod:`robokin.cli.simulate`), its companion."""

from __future__ import annotations

import argparse
import math
import shlex
import sys
from typing import TYPE_CHECKING, Any

from robokin.cli.common import (
    ANGLES,
    MODEL_HELP,
    UNITS,
    UsageError,
    add_chain_options,
    is_angle,
    is_length,
    load_model,
    log,
    preload_for,
    progress,
    split_names,
)
from robokin.cli.simulate import add_simulate_parser, assignments
from robokin.model.units import format_length
from robokin.model.vocabulary import LOSSES

if TYPE_CHECKING:  # imported where they are used, so that other commands start fast
    from robokin.calibration.result import CalibrationResult, Selection
    from robokin.io.measurements import Measurements
    from robokin.model.dh import Table
    from robokin.urdf.arm import UrdfArm


def add_parser(subparsers: Any) -> None:
    """The ``simulate`` and ``calibrate`` subcommands."""
    add_simulate_parser(subparsers)
    cal = subparsers.add_parser("calibrate", help="fit the arm's parameters to measurements")
    cal.add_argument("arm", help=MODEL_HELP)
    cal.add_argument("csv", help="measurements CSV (q1 … qN, x, y, z or x1 … zK,"
                     " optional roll, pitch, yaw)")  # fmt: skip
    _add_model_options(cal)
    _add_data_options(cal)
    cal.add_argument(
        "--out-dir",
        default="out",
        help="where the outputs go; only this last folder is created when missing (default out)",
    )
    cal.add_argument("--json", action="store_true", help="print calibration.json's content")
    add_chain_options(cal)
    cal.set_defaults(run=run_calibrate)


def _add_model_options(cal: argparse.ArgumentParser) -> None:
    """What to fit, and how: --params, --prior, --fix, --reduce, --loss, --f-scale, --sigma."""
    cal.add_argument("--params", action="append",
                     help="what to fit: names (l1, joint2.a, tool.z, world.yaw, marker.x) and"
                     " groups (dh, offsets, placement, world, marker, parameters); repeatable;"
                     " auto: chosen by cross-validation (default: every named parameter, auto"
                     " for a model without any)")  # fmt: skip
    cal.add_argument("--prior", metavar="length=L,angle=A",
                     help="fit towards nominal with these tolerances [--units, --angles]"
                     " (a maximum a posteriori fit; either may be left out: 1 mm,"
                     " 1 mrad)")  # fmt: skip
    cal.add_argument("--fix", action="append", default=[],
                     help="parameters held at their nominal values (repeatable)")  # fmt: skip
    cal.add_argument(
        "--reduce",
        action="store_true",
        help="drop single names the poses cannot identify instead of stopping",
    )
    cal.add_argument("--loss", default="linear", choices=LOSSES,
                     help="residual loss (default linear)")  # fmt: skip
    cal.add_argument("--f-scale", type=float, help="robust loss scale [m] (default: from MAD)")
    cal.add_argument("--sigma", metavar="pos=σ,rot=σ",
                     help="residual weights pos=σ [--units],rot=σ [--angles]"
                     " (default: estimated from the data)")  # fmt: skip


def _add_data_options(cal: argparse.ArgumentParser) -> None:
    """The data and its units: --units, --angles, --validate, --allow-duplicate-markers,
    --holdout, --seed."""
    cal.add_argument(
        "--units",
        choices=UNITS,
        default="m",
        help="unit of positions (and prismatic joints) in the files (default m)",
    )
    cal.add_argument(
        "--angles",
        choices=ANGLES,
        default="rad",
        help="unit of revolute joints and orientations in the files (default rad)",
    )
    cal.add_argument("--validate", help="a second measurements file, never fitted, to report")
    cal.add_argument("--allow-duplicate-markers", action="store_true",
                     help="fit marker columns that are the same point (refused by default:"
                     " they would count one point twice)")  # fmt: skip
    cal.add_argument("--holdout", type=float, help="fraction of samples held out (0–1)")
    cal.add_argument("--seed", type=int, default=0,
                     help="seed of the holdout split and of auto's folds (default 0)")  # fmt: skip


def _sigma(text: str | None, units: str, angles: str) -> dict[str, float] | None:
    from robokin.io.measurements import ANGLES, UNITS

    if text is None:
        return None
    values = assignments([text], "--sigma")
    unknown = sorted(set(values) - {"pos", "rot"})
    if unknown:
        raise UsageError(f"--sigma: expected pos=…,rot=…, got {unknown[0]!r}")
    typed = {name.strip(): value for name, _, value in (p.partition("=") for p in text.split(","))}
    for name, value in values.items():  # refused here, so the message quotes what was typed
        if not 0.0 < value < math.inf:
            raise UsageError(f"--sigma {name} must be positive, got {typed[name].strip()}")
    out = {}
    if "pos" in values:
        out["pos"] = values["pos"] * UNITS[units]
    if "rot" in values:
        out["rot"] = values["rot"] * ANGLES[angles]
    return out


def _prior(text: str | None, units: str, angles: str) -> dict[str, float] | None:
    """``--prior length=L,angle=A`` in SI units (None without it)."""
    from robokin.io.measurements import ANGLES, UNITS

    if text is None:
        return None
    values = assignments([text], "--prior")
    unknown = sorted(set(values) - {"length", "angle"})
    if unknown or not values:
        got = repr(unknown[0]) if unknown else repr(text)
        raise UsageError(f"--prior: expected length=…,angle=…, got {got}")
    for name, value in values.items():
        if not 0.0 < value < 1e100:
            raise UsageError(f"--prior: {name} must be positive (and finite), got {value:g}")
    scale = {"length": UNITS[units], "angle": ANGLES[angles]}
    return {name: value * scale[name] for name, value in values.items()}


def run_calibrate(args: argparse.Namespace) -> int:
    from robokin.calibration.child import start_child, worth_a_child
    from robokin.cli.common import output_folder
    from robokin.io.provenance import output_lock

    output_folder(args.out_dir)  # a mistyped folder is refused before the (long) fit
    # the read-back's Pinocchio and the plot's Pillow imported by a child process beside the
    # run where that pays; one run per folder, from the start
    with start_child(worth_a_child([args.csv, args.validate])), output_lock(args.out_dir):
        return _run_calibrate(args)


def _run_calibrate(args: argparse.Namespace) -> int:
    from robokin.calibration.report.files import write_outputs
    from robokin.errors import RobokinError
    from robokin.io.measurements import outside_limits, read_measurements
    from robokin.io.provenance import hash_ahead

    hash_ahead([args.csv, args.validate])  # calibration.json's digests, while the fit runs
    table = load_model(args)
    from robokin.calibration.start import work_per_sample

    params = split_names(args.params)  # numba's load, if the fit will want it, beside the read
    preload_for(args.csv, lambda markers, oriented: work_per_sample(table, markers, oriented,
                                                                   params))  # fmt: skip
    units = {"units": args.units, "angles": args.angles}
    same = {"allow_duplicate_markers": args.allow_duplicate_markers}
    measurements = read_measurements(args.csv, table, **units, **same)
    validate = read_measurements(args.validate, table, **units, **same) if args.validate else None
    from robokin.calibration.child import child_running
    from robokin.calibration.pinocchio_tips import import_ahead

    if not child_running():  # no child: Pinocchio imported on a thread, beside the fit
        import_ahead()
    warnings = [f"{m.source}: {w}" for m in (measurements, validate)
                if m is not None and (w := outside_limits(m, table))]  # fmt: skip
    try:
        with progress(f"calibrate: fitting {measurements.n_samples} samples"):
            result = _calibrate(args, table, measurements, validate)
    except RobokinError as exc:
        if warnings:  # the likely cause, on the same line
            exc.message += f" (note: {warnings[0]})"
        raise
    for warning in warnings:
        print(f"robokin: warning: {warning}", file=sys.stderr)
    from robokin.calibration.advice import calibration_warnings

    for warning in calibration_warnings(result, measurements, validate):
        log.warning("%s", warning)
    command = "robokin " + " ".join(shlex.quote(a) for a in args.argv)
    samples = [m for m in (measurements, validate) if m is not None]
    paths = write_outputs(result, args.out_dir, args.csv, command, [args.validate], samples)
    if args.json:  # what calibration.json holds, as written
        from pathlib import Path

        sys.stdout.write(Path(args.out_dir, "calibration.json").read_text(encoding="utf-8"))
        return 0
    if result.selection is not None:
        print(selection_table(result.selection))
    print(summary(result))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def _calibrate(
    args: argparse.Namespace,
    table: Table | UrdfArm,
    measurements: Measurements,
    validate: Measurements | None,
) -> CalibrationResult:
    from robokin.calibration.pipeline import calibrate

    return calibrate(
        table,
        measurements,
        params=split_names(args.params),
        loss=args.loss,
        fix=split_names(args.fix) or (),
        holdout=args.holdout,
        seed=args.seed,
        f_scale=args.f_scale,
        reduce=args.reduce,
        sigma=_sigma(args.sigma, args.units, args.angles),
        validate=validate,
        prior=_prior(args.prior, args.units, args.angles),
    )


def selection_table(selection: Selection) -> str:
    """The candidates of ``--params auto``, the chosen one marked with ``*``."""
    rows = [("model", "params", "fit RMS", "cross-validated RMS")]
    for c in selection.candidates:
        if c.cv_rms == c.cv_rms:  # not NaN
            rows.append((c.label, str(c.n_params), format_length(c.fit_rms),
                         format_length(c.cv_rms)))  # fmt: skip
        else:
            rows.append((c.label, str(c.n_params or "–"), "–", f"– ({c.note})"))
    width = [max(len(r[k]) for r in rows) for k in range(3)]
    lines = [
        f"params auto: {selection.folds}-fold cross-validation over whole poses of"
        f" {selection.n_samples} samples (seed {selection.seed}; RMS 3-D error)"
    ]
    for k, (label, n, fit, cv) in enumerate(rows):
        mark = "*" if k - 1 == selection.chosen else " "
        lines.append(f"{mark} {label:<{width[0]}}  {n:>{width[1]}}  {fit:>{width[2]}}  {cv}")
    return "\n".join(lines)


def _base_link(model: Table | UrdfArm) -> str:
    """The link the world frame places: a URDF chain's base, a table's base_link."""
    chain = getattr(model, "chain", None)
    return str(chain.base) if chain is not None else "base_link"


def summary(result: CalibrationResult) -> str:
    """A short human summary of a calibration; ± is the 95 % half-width."""
    lines = [
        f"{result.arm}: fitted {len(result.params)} parameters to {result.n_fit} samples"
        f" ({result.loss} loss); ± is the 95 % half-width"
        if len(result.params) > 6
        else f"{result.arm}: fitted {', '.join(p.name for p in result.params)} to"
        f" {result.n_fit} samples ({result.loss} loss); ± is the 95 % half-width"
    ]
    width = max(len(p.name) for p in result.params)
    for p in result.params:
        lo, hi = p.ci95
        half = (hi - lo) / 2
        # the set-up has no nominal value: it starts from the registration
        start = "start" if p.name.startswith(("world.", "marker")) else "nominal"
        if is_angle(p.name, result.nominal_table):
            spread = f"{half:.3g} rad" if half >= 1.0 else f"{half * 1e3:.3g} mrad"  # not 1e+03
            lines.append(f"  {p.name:<{width}} = {p.estimate:.6f} rad ± {spread}"
                         f"  ({start} {p.nominal:.6g})")  # fmt: skip
        elif is_length(p.name, result.nominal_table):
            lines.append(f"  {p.name:<{width}} = {p.estimate:.6f} m ± {format_length(half)}"
                         f"  ({start} {p.nominal:.6g})")  # fmt: skip
        else:
            lines.append(
                f"  {p.name:<{width}} = {p.estimate:.5f} ± {half:.5f}"
                f"  (95 % CI [{lo:.5f}, {hi:.5f}], nominal {p.nominal:g})"
            )
    for d in result.dropped:
        lines.append(f"  not fitted: {d.sentence()}")
    rms_before, rms_after = math.sqrt(result.mse_before), math.sqrt(result.mse_after)
    lines.append(
        f"  RMS 3-D position error {format_length(rms_before)} → {format_length(rms_after)}"
        f"  (MSE {result.mse_before:.6g} → {result.mse_after:.6g} m²; σ̂ ="
        f" {format_length(result.sigma_pos)} per axis; max error {format_length(result.max_error)})"
    )
    if result.rms_rot is not None and result.sigma_rot is not None:  # with orientations
        before, after = result.rms_rot
        lines.append(
            f"  RMS orientation error {before * 1e3:.3g} → {after * 1e3:.3g} mrad"
            f"  (σ̂ = {result.sigma_rot * 1e3:.3g} mrad per axis)"
        )
    if result.rmse_holdout is not None:
        held_out = format_length(result.rmse_holdout)
        lines.append(f"  held-out RMS 3-D error {held_out} ({result.n_holdout} samples)")
    if result.rmse_validate is not None:
        before, after = result.rmse_validate
        lines.append(f"  validation RMS 3-D error {format_length(before)} → {format_length(after)}")
    world = result.frames.get("world")
    if world is not None and any(p.name.startswith("world.") for p in result.params):
        lines.append(
            f"  world ({_base_link(result.nominal_table)} in the instrument frame): xyz ["
            + ", ".join(f"{c:.6f}" for c in world[:3, 3])
            + "] m"
        )
    if result.loss != "linear":
        lines.append(f"  outliers flagged: {len(result.outliers)}")
    ident = result.identifiability  # full rank: a deficient one stops the calibration
    lines.append(
        f"  identifiability: rank {ident.rank}/{ident.n_params}, condition number"
        f" {ident.condition_number:.3g}"
    )
    return "\n".join(lines)
