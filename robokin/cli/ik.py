"""``robokin ik``: joint values for targets, from a table or a URDF, optionally through a
calibration's set-up frames (see docs/ik.md, "Inverse kinematics (robokin ik)")."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING, Any

from robokin.cli.common import ANGLES, MODEL_HELP, UNITS, UsageError, add_chain_options

if TYPE_CHECKING:  # imported where they are used, so that other commands start fast
    from pathlib import Path

    from robokin.inverse.arm import Arm
    from robokin.inverse.files import Targets
    from robokin.inverse.frames import Frames
    from robokin.inverse.solve import IKResult


def add_parser(subparsers: Any) -> None:
    ik = subparsers.add_parser("ik", help="inverse kinematics: joint values for targets")
    ik.add_argument(
        "model",
        metavar="MODEL",
        help=MODEL_HELP,
    )
    ik.add_argument(
        "--targets",
        required=True,
        metavar="FILE.csv",
        help="x, y, z [, roll, pitch, yaw] [, q1 … qN starts] per row",
    )
    ik.add_argument(
        "--frames",
        metavar="calibration.json",
        help="targets in its world (instrument) frame; its marker is driven",
    )
    add_chain_options(ik)
    ik.add_argument("--units", choices=UNITS, default="m", help="target positions (default m)")
    ik.add_argument(
        "--angles",
        choices=ANGLES,
        default="rad",
        help="roll/pitch/yaw, start and output revolute joint values (default rad)",
    )
    ik.add_argument(
        "--all-solutions",
        action="store_true",
        help="every closed-form solution: the anthropomorphic arm's shape's four (x, y, z"
        " targets), the UR geometry's eight (full poses)",
    )
    ik.add_argument("-o", "--output", required=True, metavar="JOINTS.csv",
                    help="output file ('-': standard output)")  # fmt: skip
    ik.set_defaults(run=run_ik)


def _load(args: argparse.Namespace) -> Arm:
    from robokin.api import is_urdf, refuse_chain_options
    from robokin.inverse.arm import arm_from_table, arm_from_urdf
    from robokin.model.tables import load_table

    if is_urdf(args.model):
        return arm_from_urdf(args.model, args.base, args.tip)
    refuse_chain_options(args.model, args.base, args.tip)
    return arm_from_table(load_table(args.model))


def run_ik(args: argparse.Namespace) -> int:
    from robokin.cli.common import log, output_target
    from robokin.inverse.files import read_targets
    from robokin.inverse.frames import read_frames
    from robokin.io.files import refuse_overwriting_inputs

    output = output_target(args.output)  # None: -o -, standard output
    model = None if not str(args.model).endswith((".toml", ".urdf")) else args.model
    refuse_overwriting_inputs([args.targets, args.frames, model], [output], UsageError)
    arm = _load(args)
    if args.frames is not None:  # a calibration's files all of one run, or refused
        from robokin.io.provenance import check_outputs

        check_outputs(args.frames)
    frames = None if args.frames is None else read_frames(args.frames)
    names = arm.joint_names if arm.table is None else ()
    targets = read_targets(args.targets, arm.revolute, args.units, args.angles, names)
    if targets.ignored:
        log.warning("%s: ignored columns: %s", targets.source, ", ".join(targets.ignored))
    if targets.start is not None:
        outside = ((targets.start < arm.lower) | (targets.start > arm.upper)).any(axis=1)
        if outside.any():
            first = int(targets.lines[outside.argmax()])
            log.warning(
                "%s:%d: %d start(s) outside the joint limits (this line first); clipped into them",
                targets.source,
                first,
                int(outside.sum()),
            )
    if args.all_solutions:
        return _run_closed_form(args, arm, targets, frames, output)
    from robokin.cli.common import write_output
    from robokin.inverse.files import joints_csv
    from robokin.inverse.solve import ik

    result = ik(arm, targets.array(), targets.start, frames)
    write_output(joints_csv(result, targets.index, arm.revolute, args.angles), output)
    return _summary(output, targets, result, args.units)


# A miss this large [m] with targets read in metres means millimetres, most likely: no arm
# reaches 10 m, and a target written in mm is a thousand times as far as meant.
_UNITS_MISS = 10.0


def _summary(output: Path | None, targets: Targets, result: IKResult, units: str) -> int:
    from robokin.cli.common import notes_stream

    ok = result.converged
    task = "full pose" if result.full_pose else "3-D"
    worst = f"largest error {result.error_pos[ok].max():.1e} m" if ok.any() else "none reached"
    if ok.any() and result.error_rot is not None:
        worst += f", {result.error_rot[ok].max():.1e} rad"
    print(
        f"{output or 'standard output'}: {len(ok)} targets ({task}), {int(ok.sum())} converged"
        f" ({worst})" + ("" if ok.all() else f", {int((~ok).sum())} not converged"),
        file=notes_stream(output),
    )
    sys.stdout.flush()
    for k in (~ok).nonzero()[0]:
        miss = f"{result.error_pos[k]:.3g} m"
        if result.error_rot is not None:
            miss += f", {result.error_rot[k]:.3g} rad"
        if units == "m" and result.error_pos[k] > _UNITS_MISS:
            miss += " (are the targets in millimetres? (--units mm))"
        print(
            f"robokin: {targets.source}:{targets.lines[k]}: index {targets.index[k]}"
            f" not converged: {miss} from the target",
            file=sys.stderr,
        )
    return 0 if ok.all() else 1


def _closed_form(arm: Arm, targets: Targets, frames: Frames | None) -> tuple[Any, Any, Any]:
    """Every closed-form solution ``(N, S, n)`` of the targets (the anthropomorphic shape's
    four for x, y, z; the UR geometry's eight for full poses) and their errors ``(N, S)``
    from Pinocchio's kinematics: position [m] and rotation angle [rad] (None for x, y, z);
    NaN where a solution does not exist."""
    import numpy as np
    import pinocchio as pin

    from robokin.inverse import closed_form, closed_form_ur
    from robokin.model.spatial import invert

    T_base_inst = invert(np.eye(4) if frames is None else frames.world)
    marker = np.eye(4) if frames is None else frames.marker
    T = T_base_inst @ targets.array() if targets.rpy is not None else None
    table = arm.table
    if table is None and (T is None or closed_form_ur.arm_geometry(arm) is None):
        raise UsageError(
            "robokin ik: --all-solutions needs a DH table of the anthropomorphic arm's shape"
            " for x, y, z targets, or an arm of the UR geometry (a table or a URDF) for full"
            " poses"
        )
    if T is not None and table is not None:
        Q = closed_form_ur.solutions(table, T, marker)
    elif T is not None:  # a URDF UR: its nominal geometry's solutions, polished
        Q = _polished(arm, targets, frames, *closed_form_ur.arm_solutions(arm, T, marker))
    elif table is not None:
        P = targets.positions @ T_base_inst[:3, :3].T + T_base_inst[:3, 3]
        Q = closed_form.solutions(table, P, (table.tool_matrix() @ marker)[:3, 3])
    pos = np.full(Q.shape[:2], np.nan)
    rot = None if T is None else pos.copy()
    base_T_root = invert(arm.T_root_base)
    for k, s in zip(*np.nonzero(~np.isnan(Q).any(axis=2)), strict=True):
        reached = base_T_root @ arm.tip_pose(Q[k, s]) @ marker
        if T is None:
            pos[k, s] = np.linalg.norm(reached[:3, 3] - P[k])
        elif rot is not None:
            pos[k, s] = np.linalg.norm(reached[:3, 3] - T[k, :3, 3])
            rot[k, s] = np.linalg.norm(pin.log3(T[k, :3, :3].T @ reached[:3, :3]))
    return Q, pos, rot


def _polished(arm: Arm, targets: Targets, frames: Frames | None, Q: Any, exact: bool) -> Any:
    """The nominal geometry's solutions ``Q`` ``(N, 8, n)`` of an arm near it (a URDF UR),
    each polished by :func:`robokin.ik` from itself (no restarts: the same branch)."""
    import numpy as np

    import robokin

    found = ~np.isnan(Q).any(axis=2)
    if exact or not found.any():
        return Q
    rows, which = np.nonzero(found)
    result = robokin.ik(arm, targets.array()[rows], start=Q[rows, which], frames=frames,
                        restarts=0)  # fmt: skip
    out = Q.copy()
    out[rows, which] = result.q
    return out


def _run_closed_form(
    args: argparse.Namespace,
    arm: Arm,
    targets: Targets,
    frames: Frames | None,
    output: Path | None,
) -> int:
    import numpy as np

    from robokin.cli.common import notes_stream, write_output
    from robokin.inverse.files import solutions_csv

    Q, errors, rot = _closed_form(arm, targets, frames)
    # the cross-check: every solution's error from Pinocchio's forward kinematics
    inside = np.all((arm.lower <= Q) & (arm.upper >= Q), axis=2)
    ok = inside & (errors <= 1e-9) & (True if rot is None else rot <= 1e-9)
    write_output(solutions_csv(targets.index, Q, errors, ok, arm.revolute, args.angles), output)
    reached = ok.any(axis=1)
    print(
        f"{output or 'standard output'}: {len(Q)} targets, {int(ok.sum())} solutions within"
        f" the limits ({int(reached.sum())} targets reached)",
        file=notes_stream(output),
    )
    sys.stdout.flush()
    for k in (~reached).nonzero()[0]:
        print(
            f"robokin: {targets.source}:{targets.lines[k]}: index {targets.index[k]}"
            " has no solution within reach and the limits",
            file=sys.stderr,
        )
    return 0 if reached.all() else 1
