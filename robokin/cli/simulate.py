"""``robokin simulate``: synthetic measurements of a model, optionally perturbed, seen from
an instrument frame through markers (docs/commands.md, "robokin simulate")."""

from __future__ import annotations

import argparse
import os
import sys
from typing import TYPE_CHECKING, Any

from robokin.cli.common import (
    ANGLES,
    MODEL_HELP,
    UNITS,
    UsageError,
    add_chain_options,
    load_model,
    notes_stream,
    output_path,
    output_target,
    progress,
    write_output,
)

if TYPE_CHECKING:  # imported where they are used, so that other commands start fast
    from pathlib import Path

    from robokin.io.measurements import Measurements
    from robokin.io.pose_files import Poses
    from robokin.model.dh import Table
    from robokin.model.spatial import Array
    from robokin.urdf.arm import UrdfArm


def add_simulate_parser(subparsers: Any) -> None:
    """The ``simulate`` subcommand's options."""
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


def numbers(text: str, what: str, count: int) -> list[float]:
    from robokin.cli.common import parse_values

    parts = [p.strip() for p in text.split(",")]
    if len(parts) != count:
        raise UsageError(f"{what}: expected {count} comma-separated values, got {text!r}")
    return [parse_values(p, what) for p in parts]


def assignments(texts: list[str], what: str = "--set") -> dict[str, float]:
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
    x, y, z, roll, pitch, yaw = numbers(text, "--world", 6)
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
    """``robokin simulate``: check the options, make the true arm, measure it, write."""
    import dataclasses

    import numpy as np

    from robokin.io.measurements import ANGLES, UNITS

    table = load_model(args)
    poses = _poses(args, table)
    if poses is not None:
        args.n = len(poses.q)
    _check_options(args)
    length, angle = UNITS[args.units], ANGLES[args.angles]
    values = assignments(args.set)
    markers = [[c * length for c in numbers(m, "--marker", 3)] for m in args.marker]
    if args.orientation and len(markers) > 1:
        raise UsageError("robokin simulate: --orientation goes with one --marker")
    world = _world(args.world, args.units, args.angles)
    if args.perturb is not None:
        table = _perturbed(table, args.perturb, length, angle, args.seed)
    path = output_target(args.output)  # None: -o -, standard output
    truth_path = output_path(args.truth) if args.truth else None
    _check_memory(args, table, len(markers))
    m = _measure(args, table, values, world, markers, poses)
    if not np.isfinite(m.x).all():
        raise UsageError("robokin simulate: the noise is too large to write finite numbers")
    if poses is not None:
        m = dataclasses.replace(m, index=poses.index)
    files = []
    if truth_path is not None:
        files.append(_truth_file(truth_path, table, values, m, world, markers))
    _write(args, table, m, path, files)
    return 0


def _check_options(args: argparse.Namespace) -> None:
    """Refuses -n, the noises, --outliers and --seed out of range, and --noise-rot without
    --orientation."""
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


def _perturbed(
    table: Table | UrdfArm, perturb: str, length: float, angle: float, seed: int
) -> Table | UrdfArm:
    """The true arm of ``--perturb dh=LEN,ANG`` (a table) or ``placement=LEN,ANG`` (a URDF),
    its σ in ``length`` and ``angle`` units [m, rad per unit]."""
    from robokin.calibration.simulation import perturb as perturb_dh
    from robokin.calibration.simulation import perturb_placement
    from robokin.urdf.arm import UrdfArm

    kind, sep, rest = perturb.partition("=")
    kind = kind.strip()
    urdf = isinstance(table, UrdfArm)
    if kind not in ("dh", "placement") or not sep or (kind == "dh") == urdf:
        wanted = "placement=LEN,ANG (a URDF)" if urdf else "dh=LEN,ANG (a DH table)"
        raise UsageError(f"--perturb: expected {wanted}, got {perturb!r}")
    sigma_len, sigma_ang = numbers(rest, f"--perturb {kind}", 2)
    if not (0 <= sigma_len < 1e100 and 0 <= sigma_ang < 1e100):
        raise UsageError("--perturb: σ must be zero or positive")
    sigmas, seeds = (sigma_len * length, sigma_ang * angle), [seed, 1]
    if isinstance(table, UrdfArm):
        return perturb_placement(table, *sigmas, seeds)
    return perturb_dh(table, *sigmas, seeds)


def _check_memory(args: argparse.Namespace, table: Table | UrdfArm, n_markers: int) -> None:
    """Refuses an -n whose samples would not fit in this machine's memory."""
    # rough bytes per sample: the poses, q and x with their temporaries, and the CSV text
    width = table.n + 3 * max(n_markers, 1) + 3 * args.orientation
    need = args.n * (200 + 32 * width + 60 * (width + 1))
    have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    if need > 0.7 * have:
        raise UsageError(
            f"robokin simulate: -n {args.n} needs about {need / 2**30:.0f} GiB; this machine has"
            f" {have / 2**30:.0f} GiB"
        )


def _measure(
    args: argparse.Namespace,
    table: Table | UrdfArm,
    values: dict[str, float],
    world: Array | None,
    markers: list[list[float]],
    poses: Poses | None,
) -> Measurements:
    """The simulated measurements of the true arm ``table`` (``values`` set on it)."""
    import numpy as np

    from robokin.calibration.simulation import simulate
    from robokin.errors import RobokinError
    from robokin.io.measurements import ANGLES, UNITS

    length, angle = UNITS[args.units], ANGLES[args.angles]
    outlier_size = 0.2 if args.outlier_size is None else args.outlier_size * length
    try:
        with progress(f"simulate: {args.n} samples"):
            return simulate(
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


def _write(
    args: argparse.Namespace,
    table: Table | UrdfArm,
    m: Measurements,
    path: Path | None,
    files: list[tuple[Path, str]],
) -> None:
    """The CSV in ``--units`` and ``--angles`` (to standard output when ``path`` is None),
    with the other ``files``, written together; then the note of what was written."""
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
