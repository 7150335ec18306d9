"""``robokin dh`` (a DH table from a URDF; a built-in arm's or a table file's as it is) and
``robokin convert`` (standard ↔ modified)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from robokin.cli.common import ARM_HELP
from robokin.model.vocabulary import CONVENTIONS

if TYPE_CHECKING:  # imported where they are used, so that other commands start fast
    from robokin.model.dh import Table


def add_parser(subparsers: Any) -> None:
    dh = subparsers.add_parser("dh", help="recover a DH table from a serial chain in a URDF")
    from robokin.urdf.examples import EXAMPLE_ROBOTS

    dh.add_argument(
        "urdf", metavar="MODEL", nargs="?",
        help="any URDF (meshes are not loaded); or a built-in arm or table file (.toml), whose"
        " table is written as it is",
    )  # fmt: skip
    dh.add_argument(
        "--example", choices=tuple(EXAMPLE_ROBOTS), metavar="ROBOT",
        help="instead of a file, a real robot shipped with example-robot-data:"
        f" {', '.join(EXAMPLE_ROBOTS)}",
    )  # fmt: skip
    dh.add_argument("--base", metavar="LINK", help="first link of the chain (default: the root)")
    dh.add_argument(
        "--tip", metavar="LINK", help="last link (default: the leaf with the most joints)"
    )
    dh.add_argument(
        "--convention", choices=CONVENTIONS, default=None,
        help="DH convention of the table (default: standard; a table's own)",
    )  # fmt: skip
    dh.add_argument("--name", help="the table's name (default: the URDF robot's)")
    dh.add_argument("-o", "--output", metavar="TABLE.toml",
                    help="output file; default or '-': standard output")  # fmt: skip
    dh.set_defaults(run=run_dh)

    convert = subparsers.add_parser("convert", help="convert a table to the other DH convention")
    convert.add_argument("arm", metavar="TABLE", help=ARM_HELP)
    convert.add_argument(
        "--to", required=True, choices=CONVENTIONS,
        help="the DH convention to write (required; a table already in it is written unchanged)",
    )  # fmt: skip
    convert.add_argument("-o", "--output", metavar="OUT.toml",
                         help="output file; default or '-': standard output")  # fmt: skip
    convert.set_defaults(run=run_convert)


def _write(table: Table, output: Path | None, comment: str) -> None:
    from robokin.errors import TableError
    from robokin.io.files import atomic_write
    from robokin.model.tables import dump_table, parse_table

    text = dump_table(table, comment)
    try:  # never write a table that robokin itself would refuse
        parse_table(text)
    except TableError as exc:
        raise TableError(
            f"the table comes out unreadable ({exc.message})", file=table.source
        ) from None
    if output is None:
        sys.stdout.write(text)
        return
    atomic_write(output, text)


def run_dh(args: argparse.Namespace) -> int:
    from robokin.cli.common import UsageError, output_target
    from robokin.model.tables import name_problem

    # the rule a table file's name follows, checked before the URDF is read
    problem = None if args.name is None else name_problem(args.name)
    if problem is not None:
        raise UsageError(f"robokin dh: --name {args.name!r}: {problem}")
    if (args.urdf is None) == (args.example is None):
        raise UsageError("robokin dh: give either FILE.urdf or --example ROBOT")
    # a bad output is reported before any warning
    output = output_target(args.output)  # None: standard output (no -o, or -o -)
    if args.urdf is not None and _is_table(args.urdf):
        return _dh_of_table(args, output)
    return _dh_of_urdf(args, output)


def _is_table(model: str) -> bool:
    """Whether MODEL names a built-in arm or a table file (anything else is read as a URDF,
    as before tables were taken: a URDF need not be named .urdf)."""
    from robokin.api import is_urdf
    from robokin.model.vocabulary import BUILTIN_ARMS

    return not is_urdf(model) and (model in BUILTIN_ARMS or model.lower().endswith(".toml"))


def _dh_of_urdf(args: argparse.Namespace, output: Path | None) -> int:
    """``robokin dh ROBOT.urdf``: the DH table recovered from the chain."""
    from robokin.cli.common import UsageError, log
    from robokin.io.files import refuse_overwriting_inputs
    from robokin.urdf.to_dh import ACCEPT, urdf_to_table

    urdf, tip = args.urdf, args.tip
    if args.example is not None:
        from robokin.urdf.examples import example_path

        path, default_tip = example_path(args.example)
        urdf, tip = str(path), tip or default_tip
    refuse_overwriting_inputs([urdf], [output], UsageError)
    convention = args.convention or "standard"
    result = urdf_to_table(urdf, args.base, tip, convention, args.name)
    for note in result.notes:
        log.warning("%s", note)
    chain, table = result.chain, result.table
    names = ", ".join(f"joint{i} = {j.name}" for i, j in enumerate(chain.joints, start=1))
    comment = (
        f"Recovered by robokin dh from {Path(urdf).name}: {table.convention} DH,"
        f" base link {chain.base}, tip link {chain.tip}.\n{names}\n"
        f"tool0 matches the URDF's {chain.tip} to {result.max_error:.1e} m at random q."
    )
    if result.max_error > ACCEPT:
        log.warning(
            "tool0 is %.1e m from the URDF's %s at some configuration", result.max_error, chain.tip
        )
    _write(table, output, comment)
    if output is not None:
        print(
            f"{args.output}: {table.n} joints ({chain.joints[0].name} … {chain.joints[-1].name}),"
            f" {table.convention} DH from {chain.base} to {chain.tip};"
            f" tool0 = URDF {chain.tip} to {result.max_error:.1e} m"
        )
    return 0


def _dh_of_table(args: argparse.Namespace, output: Path | None) -> int:
    """``robokin dh ARM``: a built-in arm's or a table file's table, as it is (in
    ``--convention`` if given, converted as ``robokin convert`` does; renamed by ``--name``)."""
    from dataclasses import replace

    from robokin.api import refuse_chain_options
    from robokin.cli.common import UsageError, log
    from robokin.io.files import refuse_overwriting_inputs
    from robokin.model.convert import convert
    from robokin.model.tables import load_table

    refuse_chain_options(args.urdf, args.base, args.tip)
    table = load_table(args.urdf)
    refuse_overwriting_inputs([table.source], [output], UsageError)
    converted = ""
    if args.convention is not None and args.convention != table.convention:
        table, notes = convert(table, args.convention)
        converted = " (converted by robokin convert's rules)"
        for note in notes:
            log.warning("%s", note)
    if args.name is not None:
        table = replace(table, name=args.name)
    names = ", ".join(f"joint{i} = {j.name}" for i, j in enumerate(table.joints, start=1) if j.name)
    comment = (
        f"The DH table of {args.urdf}, written by robokin dh: {table.convention} DH{converted}."
    )
    _write(table, output, comment + (f"\n{names}" if names else ""))
    if output is not None:
        print(f"{args.output}: {table.n} joints, {table.convention} DH of {args.urdf}{converted}")
    return 0


def run_convert(args: argparse.Namespace) -> int:
    from robokin.cli.common import UsageError, log, output_target
    from robokin.io.files import refuse_overwriting_inputs
    from robokin.model.convert import convert
    from robokin.model.tables import load_table

    # a bad output is reported before any warning
    output = output_target(args.output)  # None: standard output (no -o, or -o -)
    table = load_table(args.arm)
    refuse_overwriting_inputs([table.source], [output], UsageError)
    converted, notes = convert(table, args.to)
    for note in notes:
        log.warning("%s", note)
    comment = (
        f"{table.name}: already in {args.to} DH; written unchanged by robokin convert"
        if table.convention == args.to
        else f"{table.name}: converted from {table.convention} to {args.to} DH by robokin convert"
    )
    _write(converted, output, comment)
    if output is not None:
        same = " (already; unchanged)" if table.convention == args.to else ""
        print(f"{args.output}: {table.name} in {args.to} DH{same}")
    return 0
