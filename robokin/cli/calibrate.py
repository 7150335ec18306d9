"""``robokin simulate`` and ``robokin calibrate``."""

from __future__ import annotations

import argparse
import math
import os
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
    progress,
    split_names,
)
from robokin.model.units import format_length
from robokin.model.vocabulary import LOSSES

if TYPE_CHECKING:  # imported where they are used, so that other commands start fast
    from pathlib import Path

    from robokin.calibration.result import CalibrationResult, Selection
    from robokin.io.measurements import Measurements
    from robokin.io.pose_files import Poses
    from robokin.model.dh import Table
    from robokin.model.spatial import Array
    from robokin.urdf.arm import UrdfArm


def add_parser(subparsers: Any) -> None:
    sim = subparsers.add_parser("simulate", help="write synthetic measurements")
    sim.add_argument("arm", help=MODEL_HELP)
    sim.add_argument("-n", type=int, help="number of samples (poses uniform within the limits)")
    sim.add_argument("--poses", metavar="POSES.csv",
                     help="measure these poses instead (index, q1 … qN in --angles, --units;"
                     " as robokin poses writes them)")  # fmt: skip
    sim.add_argument("--noise", type=float, required=True, help="σ per axis [--units]")
    sim.add_argument("--set", action="append", default=[],
                     help="true values of any fitted name, e.g. l1=1.99,joint2.a=-0.4251"
                     " (repeatable)")  # fmt: skip
    sim.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sim.add_argument("--outliers", type=float, default=0.0,
                     help="fraction of gross outliers (default 0)")  # fmt: skip
    sim.add_argument("--outlier-size", type=float,
                     help="the outliers' gross error, 0.5–1.5 × this in a random direction"
                     " [--units] (default 0.2 m)")  # fmt: skip
    sim.add_argument("--world", help="base_link in the instrument frame: X,Y,Z,ROLL,PITCH,YAW"
                     " [--units, --angles] (default: the identity)")  # fmt: skip
    sim.add_argument("--marker", action="append", default=[],
                     help="a measured point in tool0: X,Y,Z [--units]; repeat for several"
                     " markers (default: tool0's origin)")  # fmt: skip
    sim.add_argument("--perturb", help="perturb every DH entry of the true arm: dh=LEN,ANG"
                     " (σ of a, d [--units] and of alpha, theta [--angles])")  # fmt: skip
    sim.add_argument("--orientation", action="store_true",
                     help="also write the marker frame's roll, pitch, yaw")  # fmt: skip
    sim.add_argument("--noise-rot", type=float, default=0.0,
                     help="σ of the orientation noise [--angles] (default 0)")  # fmt: skip
    sim.add_argument("--units", choices=UNITS, default="m",
                     help="unit of positions and lengths (default m)")  # fmt: skip
    sim.add_argument("--angles", choices=ANGLES, default="rad",
                     help="unit of joint angles and orientations (default rad)")  # fmt: skip
    sim.add_argument("--truth", help="also write the true arm here (a table, or for a URDF"
                     " model the URDF with the true origins)")  # fmt: skip
    add_chain_options(sim)
    sim.add_argument("-o", "--output", required=True, help="output CSV file ('-': standard output)")
    sim.set_defaults(run=run_simulate)

    cal = subparsers.add_parser("calibrate", help="fit the arm's parameters to measurements")
    cal.add_argument("arm", help=MODEL_HELP)
    cal.add_argument("csv", help="measurements CSV (q1 … qN, x, y, z or x1 … zK,"
                     " optional roll, pitch, yaw)")  # fmt: skip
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
    cal.add_argument(
        "--out-dir",
        default="out",
        help="where the outputs go; only this last folder is created when missing (default out)",
    )
    cal.add_argument("--json", action="store_true", help="print calibration.json's content")
    add_chain_options(cal)
    cal.set_defaults(run=run_calibrate)


def _numbers(text: str, what: str, count: int) -> list[float]:
    from robokin.cli.common import parse_values

    parts = [p.strip() for p in text.split(",")]
    if len(parts) != count:
        raise UsageError(f"{what}: expected {count} comma-separated values, got {text!r}")
    return [parse_values(p, what) for p in parts]


def _assignments(texts: list[str], what: str = "--set") -> dict[str, float]:
    from robokin.cli.common import parse_values

    values: dict[str, float] = {}
    for text in texts:
        for part in filter(None, (p.strip() for p in text.split(","))):
            name, sep, value = part.partition("=")
            name = name.strip()
            if not sep or not name:
                raise UsageError(f"{what}: expected NAME=VALUE, got {part!r}")
            if name in values:
                raise UsageError(f"{what}: {name} is given twice")
            values[name] = parse_values(value, f"{what} {name}")
    return values


def _world(text: str | None, units: str, angles: str) -> Array | None:
    from robokin.io.measurements import ANGLES, UNITS
    from robokin.model.spatial import rpy_to_matrix, transform

    if text is None:
        return None
    x, y, z, roll, pitch, yaw = _numbers(text, "--world", 6)
    xyz = [c * UNITS[units] for c in (x, y, z)]
    return transform(rpy_to_matrix([a * ANGLES[angles] for a in (roll, pitch, yaw)]), xyz)


def _poses(args: argparse.Namespace, table: Table | UrdfArm) -> Poses | None:
    """The --poses file's poses (None without it); -n and --poses exclude each other."""
    from robokin.io.measurements import Measurements, outside_limits
    from robokin.io.pose_files import read_poses

    if (args.n is None) == (args.poses is None):
        raise UsageError("robokin simulate: give -n N or --poses POSES.csv (one of them)")
    if args.poses is None:
        return None
    poses = read_poses(args.poses, table, units=args.units, angles=args.angles)
    sample = Measurements(poses.index, poses.q, poses.q[:, :0], poses.source)
    if warning := outside_limits(sample, table):
        print(f"robokin: warning: {args.poses}: {warning}", file=sys.stderr)
    return poses


def run_simulate(args: argparse.Namespace) -> int:
    import dataclasses

    import numpy as np

    from robokin.calibration.simulation import perturb, perturb_placement, simulate
    from robokin.cli.common import notes_stream, output_path, output_target, write_output
    from robokin.errors import RobokinError
    from robokin.io.measurements import ANGLES, UNITS
    from robokin.urdf.arm import UrdfArm

    table = load_model(args)
    poses = _poses(args, table)
    if poses is not None:
        args.n = len(poses.q)
    if args.n < 1:
        raise UsageError("robokin simulate: -n must be at least 1")
    for name in ("noise", "outlier_size", "noise_rot"):
        value = getattr(args, name)
        if value is not None and not 0 <= value < 1e100:
            flag = "--" + name.replace("_", "-")
            raise UsageError(f"robokin simulate: {flag} must be zero or positive (and finite)")
    if not 0.0 <= args.outliers < 1.0:
        raise UsageError("robokin simulate: --outliers must be a fraction in [0, 1)")
    if args.seed < 0:
        raise UsageError(f"robokin simulate: --seed must be zero or positive, got {args.seed}")
    if args.noise_rot and not args.orientation:
        raise UsageError("robokin simulate: --noise-rot needs --orientation")
    length, angle = UNITS[args.units], ANGLES[args.angles]
    outlier_size = 0.2 if args.outlier_size is None else args.outlier_size * length
    values = _assignments(args.set)
    markers = [[c * length for c in _numbers(m, "--marker", 3)] for m in args.marker]
    if args.orientation and len(markers) > 1:
        raise UsageError("robokin simulate: --orientation goes with one --marker")
    world = _world(args.world, args.units, args.angles)
    if args.perturb is not None:
        kind, sep, rest = args.perturb.partition("=")
        kind = kind.strip()
        urdf = isinstance(table, UrdfArm)
        if kind not in ("dh", "placement") or not sep or (kind == "dh") == urdf:
            wanted = "placement=LEN,ANG (a URDF)" if urdf else "dh=LEN,ANG (a DH table)"
            raise UsageError(f"--perturb: expected {wanted}, got {args.perturb!r}")
        sigma_len, sigma_ang = _numbers(rest, f"--perturb {kind}", 2)
        if not (0 <= sigma_len < 1e100 and 0 <= sigma_ang < 1e100):
            raise UsageError("--perturb: σ must be zero or positive")
        sigmas, seed = (sigma_len * length, sigma_ang * angle), [args.seed, 1]
        if isinstance(table, UrdfArm):
            table = perturb_placement(table, *sigmas, seed)
        else:
            table = perturb(table, *sigmas, seed)
    path = output_target(args.output)  # None: -o -, standard output
    truth_path = output_path(args.truth) if args.truth else None
    # rough bytes per sample: the poses, q and x with their temporaries, and the CSV text
    width = table.n + 3 * max(len(markers), 1) + 3 * args.orientation
    need = args.n * (200 + 32 * width + 60 * (width + 1))
    have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    if need > 0.7 * have:
        raise UsageError(
            f"robokin simulate: -n {args.n} needs about {need / 2**30:.0f} GiB; this machine has"
            f" {have / 2**30:.0f} GiB"
        )
    try:
        with progress(f"simulate: {args.n} samples"):
            m = simulate(
                table, args.n, args.noise * length, values, args.seed, args.outliers,
                outlier_size, world=world, markers=np.array(markers) if markers else None,
                orientation=args.orientation, noise_rot=args.noise_rot * angle,
                poses=None if poses is None else poses.q,
            )  # fmt: skip
    except MemoryError:
        raise UsageError(f"robokin simulate: -n {args.n}: not enough memory") from None
    except RobokinError as exc:
        if exc.value in values:
            raise UsageError(f"--set: {exc.message}", value=exc.value) from None
        raise
    if not np.isfinite(m.x).all():
        raise UsageError("robokin simulate: the noise is too large to write finite numbers")
    if poses is not None:
        m = dataclasses.replace(m, index=poses.index)
    files = []
    if truth_path is not None:
        files.append(_truth_file(truth_path, table, values, m, world, markers))
    from robokin.io.files import atomic_write_all, refuse_overwriting_inputs
    from robokin.io.measurements import measurements_csv

    csv = measurements_csv(m, table, units=args.units, angles=args.angles)
    files += [] if path is None else [(path, csv)]
    refuse_overwriting_inputs([table.source, args.poses], [p for p, _ in files], UsageError)
    atomic_write_all(files)
    if path is None:
        write_output(csv, None)
    where = "standard output" if path is None else path
    print(f"wrote {m.n_samples} samples of {table.name} to {where}", file=notes_stream(path))
    return 0


def _truth_file(
    path: Path,
    table: Table | UrdfArm,
    values: dict[str, float],
    m: Measurements,
    world: Array | None,
    markers: list[list[float]],
) -> tuple[Path, str]:
    """The ``--truth`` file: the true arm, read back and held to the simulated points
    before noise (robokin.calibration.readback) before anything is written."""
    import numpy as np

    from robokin.calibration.readback import check_files, simulated
    from robokin.calibration.simulation import truth_table
    from robokin.model.tables import dump_table
    from robokin.urdf.arm import UrdfArm, corrected_urdf

    truth = truth_table(table, values)
    text = (corrected_urdf(truth) if isinstance(truth, UrdfArm)
            else dump_table(truth, "The true arm of a robokin simulate run."))  # fmt: skip
    at = np.array(markers) if markers else None
    check_files([(path, text)], truth, simulated(table, values, m, world, at))
    return path, text


def _sigma(text: str | None, units: str, angles: str) -> dict[str, float] | None:
    from robokin.io.measurements import ANGLES, UNITS

    if text is None:
        return None
    values = _assignments([text], "--sigma")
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
    values = _assignments([text], "--prior")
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
    from robokin.cli.common import output_folder
    from robokin.io.provenance import output_lock

    output_folder(args.out_dir)  # a mistyped folder is refused before the (long) fit
    with output_lock(args.out_dir):  # one run per folder, from the start
        return _run_calibrate(args)


def _run_calibrate(args: argparse.Namespace) -> int:
    from robokin.calibration.report.files import write_outputs
    from robokin.errors import RobokinError
    from robokin.io.measurements import outside_limits, read_measurements

    table = load_model(args)
    units = {"units": args.units, "angles": args.angles}
    same = {"allow_duplicate_markers": args.allow_duplicate_markers}
    measurements = read_measurements(args.csv, table, **units, **same)
    validate = read_measurements(args.validate, table, **units, **same) if args.validate else None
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
        units=args.units,
        angles=args.angles,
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
