"""``robokin poses``: plan the measurement campaign."""

from __future__ import annotations

import argparse
import math
import tomllib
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
    split_names,
)
from robokin.model.units import format_length

if TYPE_CHECKING:  # imported where they are used, so that other commands start fast
    from robokin.model.dh import Table
    from robokin.plan.poses import PosePlan
    from robokin.urdf.arm import UrdfArm


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("poses", help="choose the poses that identify the parameters best")
    p.add_argument("arm", help=MODEL_HELP)
    p.add_argument("-n", type=int, required=True, help="number of poses to plan")
    p.add_argument("--params", action="append",
                   help="what the calibration will fit, as for calibrate: names and groups"
                   " (dh, offsets, world, marker, parameters); repeatable (default: every"
                   " named parameter)")  # fmt: skip
    p.add_argument("--fix", action="append", default=[],
                   help="parameters the calibration will hold (repeatable)")  # fmt: skip
    p.add_argument("--reduce", action="store_true",
                   help="drop single names no pose can identify instead of stopping")  # fmt: skip
    p.add_argument("--candidates", type=int, default=5000,
                   help="random candidate poses to choose from (default 5000)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--sigma", type=float,
                   help="measurement noise per coordinate [--units] for the predicted standard"
                   " errors (default 0.05 mm)")  # fmt: skip
    p.add_argument("--units", choices=UNITS, default="m",
                   help="unit of prismatic joints, lengths and --sigma (default m)")  # fmt: skip
    p.add_argument("--angles", choices=ANGLES, default="rad",
                   help="unit of revolute joints and limits (default rad)")  # fmt: skip
    p.add_argument("--marker", action="append", default=[],
                   help="a measured point in tool0: X,Y,Z [--units]; repeat for several"
                   " markers (default: tool0's origin)")  # fmt: skip
    p.add_argument(
        "--keep-above",
        type=float,
        metavar="Z",
        help="keep every marker above the base plane by more than Z [--units]",
    )
    p.add_argument("--limits", action="append", default=[], metavar="jointK=LO,HI",
                   help="narrow a joint's range for the campaign [--angles or --units];"
                   " repeatable")  # fmt: skip
    p.add_argument(
        "--within", metavar="LIMITS.toml", help="a file of campaign ranges: lines jointK = [LO, HI]"
    )
    p.add_argument("--json", action="store_true", help="print the plan as JSON")
    p.add_argument("-o", "--output", required=True,
                   help="the poses file to write (CSV; '-': standard output)")  # fmt: skip
    add_chain_options(p)
    p.set_defaults(run=run_poses)


def _range(texts: list[Any], what: str) -> tuple[float, float]:
    """``(lo, hi)`` from two numbers or expressions: finite, the lower not above the upper."""
    from robokin.cli.common import parse_values

    if len(texts) != 2:
        raise UsageError(f"{what}: expected two values LO, HI, got {len(texts)}")
    values = []
    for text in texts:
        if isinstance(text, bool) or not isinstance(text, int | float | str):
            raise UsageError(f"{what}: {text!r} is not a number or an expression")
        try:
            value = parse_values(text, what) if isinstance(text, str) else float(text)
        except OverflowError:  # a TOML integer beyond any float
            value = math.inf
        if not math.isfinite(value):
            raise UsageError(f"{what}: {text!r} is not a finite number")
        values.append(value)
    lo, hi = values
    if lo > hi:
        raise UsageError(f"{what}: limits {lo:g} … {hi:g}: the lower is above the upper")
    return lo, hi


def _joint_number(name: str, what: str) -> int:
    if not (name.startswith("joint") and name[5:].isdigit()):
        raise UsageError(f"{what}: expected jointK (joint1, joint2, …), got {name!r}")
    return int(name[5:])


def within_file(path: str) -> dict[int, tuple[float, float]]:
    """``{joint: (lo, hi)}`` of a campaign limits file (``jointK = [LO, HI]`` lines, numbers
    or expressions, in the units of --angles / --units); every problem names the file and,
    where there is one, the line."""
    from robokin.io.files import not_utf8, read_input
    from robokin.io.toml_lines import TomlLines, syntax_error

    raw = read_input(path, error_class=UsageError)  # a folder or a FIFO is refused, not read
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise not_utf8(raw, exc, UsageError, path) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message, at = syntax_error(exc, text)
        raise UsageError(f"not valid TOML: {message}", file=path, line=at) from None
    lines = TomlLines(text)
    out: dict[int, tuple[float, float]] = {}
    for name, value in data.items():
        line = lines.of("", 0, name)
        try:
            joint = _joint_number(name, "limits")
            if not isinstance(value, list):
                raise UsageError(f"{name}: expected [LO, HI], got {value!r}")
            out[joint] = _range(value, name)
        except UsageError as exc:
            raise exc.located(path, line) from None
    return out


def _limits(args: argparse.Namespace, table: Table | UrdfArm) -> dict[int, tuple[float, float]]:
    """The campaign's ranges [rad, m]: --within, then --limits over it."""
    import numpy as np

    from robokin.io.measurements import ANGLES, UNITS

    ranges = within_file(args.within) if args.within else {}
    given: set[int] = set()
    for text in args.limits:
        name, sep, rest = text.partition("=")
        if not sep:
            raise UsageError(f"--limits: expected jointK=LO,HI, got {text!r}")
        joint = _joint_number(name.strip(), "--limits")
        if joint in given:
            raise UsageError(f"--limits: {name.strip()} is given twice")
        given.add(joint)
        ranges[joint] = _range(rest.split(","), f"--limits {name.strip()}")
    out = {}
    for joint, (lo, hi) in ranges.items():
        if not 1 <= joint <= table.n:
            raise UsageError(f"--limits joint{joint}: {table.name} has joints 1 to {table.n}")
        unit = (
            ANGLES[args.angles] if table.joints[joint - 1].type == "revolute" else UNITS[args.units]
        )
        out[joint] = (float(np.float64(lo) * unit), float(np.float64(hi) * unit))
    return out


def run_poses(args: argparse.Namespace) -> int:
    import numpy as np

    from robokin.cli.common import (
        notes_stream,
        output_target,
        parse_values,
        progress,
        write_output,
    )
    from robokin.io.files import json_text, refuse_overwriting_inputs
    from robokin.io.measurements import UNITS
    from robokin.io.pose_files import poses_csv
    from robokin.plan.poses import SIGMA, plan_poses

    table = load_model(args)
    length = UNITS[args.units]
    if args.n < 1:
        raise UsageError(f"robokin poses: -n must be at least 1, got {args.n}")
    if args.candidates < 1:
        raise UsageError(f"robokin poses: --candidates must be at least 1, got {args.candidates}")
    if args.sigma is not None and not 0.0 < args.sigma < 1e100:
        raise UsageError(f"robokin poses: --sigma must be positive, got {args.sigma!r}")
    if args.keep_above is not None and not math.isfinite(args.keep_above):
        raise UsageError(f"robokin poses: --keep-above must be finite, got {args.keep_above!r}")
    markers = []
    for text in args.marker:
        parts = [p.strip() for p in text.split(",")]
        if len(parts) != 3:
            raise UsageError(f"--marker: expected X,Y,Z, got {text!r}")
        markers.append([parse_values(p, "--marker") * length for p in parts])
    path = output_target(args.output)  # None: -o -, standard output
    with progress(f"poses: choosing {args.n} of {args.candidates} candidate poses"):
        plan = plan_poses(
            table,
            args.n,
            split_names(args.params),
            candidates=args.candidates,
            seed=args.seed,
            sigma=SIGMA if args.sigma is None else args.sigma * length,
            markers=np.array(markers) if markers else None,
            keep_above=None if args.keep_above is None else args.keep_above * length,
            limits=_limits(args, table),
            fix=split_names(args.fix) or (),
            reduce=args.reduce,
        )
    refuse_overwriting_inputs([table.source, args.within], [path], UsageError)
    write_output(poses_csv(plan.q, table, units=args.units, angles=args.angles), path)
    notes = notes_stream(path)  # the report goes to stderr when the poses go to stdout
    if args.json:
        notes.write(json_text(plan.to_dict()))
        return 0
    print(summary(plan, args.units), file=notes)
    print(f"wrote {len(plan.q)} poses to {path or 'standard output'}", file=notes)
    return 0


def _angle(value: float) -> str:
    size = abs(value)
    return f"{value * 1e3:.3g} mrad" if size >= 1e-3 else f"{value * 1e6:.3g} µrad"


def _error(name: str, value: float) -> str:
    if not math.isfinite(value):
        return "not identifiable"
    if is_angle(name):
        return _angle(value)
    return format_length(value) if is_length(name) else f"{value:.4g}"


def _number(value: float) -> str:
    return f"{value:.4g}" if math.isfinite(value) else "singular"


def summary(plan: PosePlan, units: str = "m") -> str:
    """The plan next to the median random set, as ``robokin poses`` prints it."""
    sigma = format_length(plan.sigma)
    lines = [
        f"{plan.arm}: {len(plan.q)} poses from {plan.n_candidates} candidates for"
        f" {len(plan.params)} identifiable parameters (σ = {sigma} per coordinate)"
    ]
    lines += [f"  not fitted: {d.sentence()}" for d in plan.dropped]
    width = max(24, *(len(n) + 4 for n in plan.params))
    lines.append(f"  {'':<{width}}{'planned':>18}{'random':>18}  (median of {plan.n_random} sets)")
    rows = [
        ("log det", plan.chosen.log_det, plan.random.log_det),
        ("condition number", plan.chosen.condition_number, plan.random.condition_number),
        ("smallest singular value", plan.chosen.min_singular_value,
         plan.random.min_singular_value),
        ("O1 index", plan.chosen.o1, plan.random.o1),
    ]  # fmt: skip
    for label, a, b in rows:
        lines.append(f"  {label:<{width}}{_number(a):>18}{_number(b):>18}")
    lines.append("  predicted standard error (1σ):")
    for name, a, b in zip(plan.params, plan.chosen.std_errors, plan.random.std_errors,
                          strict=True):  # fmt: skip
        lines.append(f"    {name:<{width - 2}}{_error(name, a):>18}{_error(name, b):>18}")
    return "\n".join(lines)
