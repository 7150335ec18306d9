"""``robokin urdf`` and ``robokin fk``."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING, Any

from robokin.cli.common import ARM_HELP, MODEL_HELP, STDOUT, UsageError, add_chain_options

if TYPE_CHECKING:  # imported where they are used, so that other commands start fast
    from robokin.model.spatial import Array


def add_parser(subparsers: Any) -> None:
    urdf = subparsers.add_parser("urdf", help="write the URDF of an arm")
    urdf.add_argument("arm", metavar="ARM", nargs="?",
                      help=ARM_HELP + ", or a UR URDF with --ur-kinematics")  # fmt: skip
    urdf.add_argument("--all", action="store_true", help="every built-in arm, into -o DIR")
    urdf.add_argument(
        "--ur-kinematics", metavar="FILE.yaml",
        help="a UR kinematics file (ur_description's default_kinematics.yaml) whose origins"
        " replace those of the URDF ARM's shoulder_pan_joint … wrist_3_joint",
    )  # fmt: skip
    urdf.add_argument(
        "-o", "--output", metavar="FILE",
        help="output file (folder with --all); default or '-': standard output",
    )  # fmt: skip
    urdf.set_defaults(run=run_urdf)

    fk = subparsers.add_parser("fk", help="print forward kinematics from Pinocchio")
    fk.add_argument("arm", help=MODEL_HELP)
    fk.add_argument("q", nargs="*", help="joint values [rad or m]; expressions like pi/2 work")
    fk.add_argument("--frames", action="store_true", help="print every T_i^0, not only T_N^0")
    fk.add_argument("--json", action="store_true", help="machine-readable output")
    fk.add_argument(
        "--symbolic", action="store_true", help="each A_i and T_N^0 as symbolic matrices (sympy)"
    )
    fk.add_argument("--latex", action="store_true", help="symbolic output as LaTeX bmatrix")
    fk.add_argument(
        "--check",
        metavar="FILE",
        help="compare your T_N^0 (one row per line) with the derived one; exit 1 if it differs",
    )
    add_chain_options(fk)
    fk.set_defaults(run=run_fk)


def run_urdf(args: argparse.Namespace) -> int:
    from robokin.io.files import atomic_write_all
    from robokin.model.tables import load_table
    from robokin.model.vocabulary import BUILTIN_ARMS
    from robokin.urdf.write import to_urdf, write_urdf

    if args.all:
        if args.arm is not None:
            raise UsageError("robokin urdf: give either ARM or --all, not both")
        if args.output is None or args.output == STDOUT:
            raise UsageError("robokin urdf: --all needs -o DIR (one file per arm)")
        from robokin.cli.common import output_folder

        folder = output_folder(args.output)
        tables = [load_table(name) for name in BUILTIN_ARMS]  # all validated before writing
        files = [(folder / f"{table.name}.urdf", to_urdf(table)) for table in tables]
        atomic_write_all(files)  # every file, or none
        for path, _ in files:
            print(path)
        return 0
    if args.arm is None:
        raise UsageError("robokin urdf: give ARM (or --all -o DIR)")
    from robokin.api import is_urdf

    if is_urdf(args.arm):
        from robokin.cli.export import apply_to_urdf

        return apply_to_urdf(args)
    if args.ur_kinematics is not None:
        raise UsageError(f"robokin urdf: --ur-kinematics applies to a URDF; {args.arm} is a table")
    table = load_table(args.arm)
    if args.output is None or args.output == STDOUT:
        sys.stdout.write(to_urdf(table))
        return 0
    from robokin.cli.common import output_path
    from robokin.io.files import refuse_overwriting_inputs

    refuse_overwriting_inputs([table.source], [args.output], UsageError)
    write_urdf(table, output_path(args.output))
    print(args.output)
    return 0


def _format_matrix(T: Array, indent: str = "  ") -> str:
    rows = []
    for row in T:
        rows.append(indent + "[" + " ".join(f"{round(v, 8) + 0.0:12.8f}" for v in row) + " ]")
    return "\n".join(rows)


def run_fk(args: argparse.Namespace) -> int:
    from robokin.api import is_urdf, refuse_chain_options

    urdf = is_urdf(args.arm)
    if args.symbolic or args.latex or args.check is not None:
        if urdf and args.check is not None:
            raise UsageError(
                f"robokin fk: --check takes a DH table; {args.arm} is a URDF"
                " (robokin dh FILE.urdf -o TABLE.toml gives its table)"
            )
        from robokin.cli.symbolic import run_fk_symbolic  # imports sympy, so only here

        return run_fk_symbolic(args)
    if urdf:
        return _run_fk_urdf(args)
    refuse_chain_options(args.arm, args.base, args.tip)
    from robokin.cli.common import log, parse_values
    from robokin.io.files import json_text
    from robokin.kinematics.reference import dh_frames, limit_violations
    from robokin.model.tables import load_table

    table = load_table(args.arm)
    q = [parse_values(text, f"joint value {i}") for i, text in enumerate(args.q, start=1)]
    if len(q) != table.n:
        raise UsageError(
            f"robokin fk: {table.name} has {table.n} joints: give {table.n} joint values"
            f" (got {len(q)})"
        )
    for warning in limit_violations(table, q):
        log.warning("%s; computed anyway", warning)
    frames = dh_frames(table, q)
    if not args.frames:
        frames = frames[-1:]
    if args.json:
        data = {
            "arm": table.name,
            "convention": table.convention,
            "q": q,
            "frames": {name: T.tolist() for name, T in frames},
        }
        sys.stdout.write(json_text(data))
        return 0
    n = table.n
    shown = ", ".join(f"{v:g}" for v in q)
    print(f"{table.name} ({table.convention} DH) at q = [{shown}], poses in base_link:")
    # what is printed is the pose in base_link: with a [base], that is base · T_i^0
    base = "base · " if table.base is not None else ""
    for name, T in frames:
        if name == "frame0":
            label = "base (frame0: DH frame 0 in base_link)"
        elif name.startswith("frame"):
            label = f"{base}T_{name[5:]}^0 ({name})"
        elif table.tool is not None:
            label = f"{base}T_{n}^0 · tool = {name}"
        else:
            label = f"{base}T_{n}^0 ({name})"
        print(label)
        print(_format_matrix(T))
    return 0


def _run_fk_urdf(args: argparse.Namespace) -> int:
    """``robokin fk ROBOT.urdf Q…``: the chain's tip (and with ``--frames`` every moving
    joint's frame) in its base link, from Pinocchio on the file itself; mimic joints follow
    their leaders (docs/commands.md, "robokin fk")."""
    import numpy as np

    from robokin.cli.common import log, parse_values
    from robokin.inverse.arm import arm_from_urdf, joint_frames
    from robokin.io.files import json_text

    arm = arm_from_urdf(args.arm, args.base, args.tip)
    q = [parse_values(text, f"joint value {i}") for i, text in enumerate(args.q, start=1)]
    if len(q) != arm.n:
        raise UsageError(
            f"robokin fk: the chain of {args.arm} has {arm.n} moving joints"
            f" ({', '.join(arm.joint_names)}): give {arm.n} joint values (got {len(q)})"
        )
    outside = [f"{name} = {v:g} outside [{lo:g}, {hi:g}]"
               for name, v, lo, hi in zip(arm.joint_names, q, arm.lower, arm.upper, strict=True)
               if not lo - 1e-12 <= v <= hi + 1e-12]  # fmt: skip
    for warning in outside:
        log.warning("%s; computed anyway", warning)
    frames = joint_frames(arm, np.array(q))
    if not args.frames:
        frames = frames[-1:]
    base = arm.base
    if args.json:
        data = {"arm": arm.name, "base": base, "tip": arm.tip, "q": q,
                "frames": {name: T.tolist() for name, T in frames}}  # fmt: skip
        sys.stdout.write(json_text(data))
        return 0
    shown = ", ".join(f"{v:g}" for v in q)
    print(f"{arm.name} (URDF chain {base} → {arm.tip}) at q = [{shown}], poses in {base}:")
    for name, T in frames:
        print(name)
        print(_format_matrix(T))
    return 0
