"""``robokin simulate`` and ``robokin calibrate``."""

from __future__ import annotations

import argparse
import math
import os
import shlex
import sys
from typing import Any

from robokin.errors import UsageError

_ARM_HELP = "a built-in arm (anthropomorphic, rrrr, prp, ur5) or the path of a table file"


def add_parser(subparsers: Any) -> None:
    sim = subparsers.add_parser("simulate", help="write synthetic measurements")
    sim.add_argument("arm", help=_ARM_HELP)
    sim.add_argument("-n", type=int, required=True, help="number of samples")
    sim.add_argument("--noise", type=float, required=True, help="σ per axis [m]")
    sim.add_argument("--set", default="", help="true parameter values, e.g. l1=1.99,l2=2.01")
    sim.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sim.add_argument("--outliers", type=float, default=0.0, help="fraction of gross outliers")
    sim.add_argument("--outlier-size", type=float, default=0.2, help="their size [m]")
    sim.add_argument("-o", "--output", required=True, help="output CSV file")
    sim.set_defaults(run=run_simulate)

    cal = subparsers.add_parser("calibrate", help="fit the arm's parameters to measurements")
    cal.add_argument("arm", help=_ARM_HELP)
    cal.add_argument("csv", help="measurements CSV (index, q1 … qN, x, y, z)")
    cal.add_argument("--params", help="what to fit, e.g. l1,l2,l3 or joint2.a,tool.z"
                     " (default: every named parameter)")  # fmt: skip
    cal.add_argument("--fix", default="", help="parameters held at their nominal values")
    cal.add_argument("--loss", default="linear", choices=("linear", "huber", "soft_l1"))
    cal.add_argument("--f-scale", type=float, help="robust loss scale [m] (default: from MAD)")
    cal.add_argument("--holdout", type=float, help="fraction of samples held out (0–1)")
    cal.add_argument("--seed", type=int, default=0, help="seed of the holdout split")
    cal.add_argument("--out-dir", default="out", help="where the outputs go (default out/)")
    cal.add_argument("--json", action="store_true", help="print calibration.json's content")
    cal.set_defaults(run=run_calibrate)


def _names(text: str | None) -> list[str] | None:
    if text is None:
        return None
    names = [part.strip() for part in text.split(",") if part.strip()]
    return names


def _assignments(text: str) -> dict[str, float]:
    from robokin.cli import parse_values

    values: dict[str, float] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        name, sep, value = part.partition("=")
        if not sep or not name.strip():
            raise UsageError(f"--set: expected NAME=VALUE, got {part!r}")
        values[name.strip()] = parse_values(value, f"--set {name.strip()}")
    return values


def run_simulate(args: argparse.Namespace) -> int:
    from robokin.cli import output_path
    from robokin.measurements import simulate, write_measurements
    from robokin.tables import load_table

    table = load_table(args.arm)
    if args.n < 1:
        raise UsageError("robokin simulate: -n must be at least 1")
    if not 0 <= args.noise < math.inf:
        raise UsageError("robokin simulate: --noise must be zero or positive (and finite)")
    if not 0.0 <= args.outliers < 1.0:
        raise UsageError("robokin simulate: --outliers must be a fraction in [0, 1)")
    if not 0 <= args.outlier_size < math.inf:
        raise UsageError("robokin simulate: --outlier-size must be zero or positive (and finite)")
    if args.seed < 0:
        raise UsageError(f"robokin simulate: --seed must be zero or positive, got {args.seed}")
    values = _assignments(args.set)
    unknown = sorted(set(values) - set(table.params))
    if unknown:
        raise UsageError(
            f"--set: {table.name} has no parameter {unknown[0]!r}"
            f" (parameters: {', '.join(table.params) or 'none'})"
        )
    path = output_path(args.output)
    # rough bytes per sample: the poses, q and x with their temporaries, and the CSV text
    need = args.n * (128 + 32 * (table.n + 3) + 60 * (table.n + 4))
    have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    if need > 0.7 * have:
        raise UsageError(
            f"robokin simulate: -n {args.n} needs about {need / 2**30:.0f} GiB; this machine has"
            f" {have / 2**30:.0f} GiB"
        )
    try:
        m = simulate(table, args.n, args.noise, values, args.seed, args.outliers, args.outlier_size)
    except MemoryError:
        raise UsageError(f"robokin simulate: -n {args.n}: not enough memory") from None
    write_measurements(m, path)
    print(f"wrote {m.n_samples} samples of {table.name} to {path}")
    return 0


def run_calibrate(args: argparse.Namespace) -> int:
    from robokin.calibration import calibrate
    from robokin.io import json_text
    from robokin.measurements import read_measurements
    from robokin.report import write_outputs
    from robokin.tables import load_table

    table = load_table(args.arm)
    measurements = read_measurements(args.csv, table)
    result = calibrate(
        table,
        measurements,
        params=_names(args.params),
        loss=args.loss,
        fix=_names(args.fix) or (),
        holdout=args.holdout,
        seed=args.seed,
        f_scale=args.f_scale,
    )
    command = "robokin " + " ".join(shlex.quote(a) for a in args.argv)
    paths = write_outputs(result, args.out_dir, args.csv, command)
    if args.json:
        sys.stdout.write(json_text(result.to_dict()))
        return 0
    print(summary(result))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def summary(result: Any) -> str:
    """A short human summary of a calibration."""
    lines = [
        f"{result.arm}: fitted {', '.join(p.name for p in result.params)} to"
        f" {result.n_fit} samples ({result.loss} loss)"
    ]
    width = max(len(p.name) for p in result.params)
    for p in result.params:
        lo, hi = p.ci95
        lines.append(
            f"  {p.name:<{width}} = {p.estimate:.5f} ± {(hi - lo) / 2:.5f}"
            f"  (95 % CI [{lo:.5f}, {hi:.5f}], nominal {p.nominal:g})"
        )
    lines.append(
        f"  MSE {result.mse_before:.6f} → {result.mse_after:.6f} m²"
        f"  (σ̂ = {result.sigma * 1e3:.2f} mm per axis, max error {result.max_error * 1e3:.1f} mm)"
    )
    if result.rmse_holdout is not None:
        lines.append(
            f"  held-out RMSE {result.rmse_holdout * 1e3:.2f} mm ({result.n_holdout} samples)"
        )
    if result.loss != "linear":
        lines.append(f"  outliers flagged: {len(result.outliers)}")
    ident = result.identifiability
    cond = ident["condition_number"]
    lines.append(
        f"  identifiability: rank {ident['rank']}/{ident['n_params']}, condition number {cond:.3g}"
        if cond is not None
        else "  identifiability: rank deficient"
    )
    return "\n".join(lines)
