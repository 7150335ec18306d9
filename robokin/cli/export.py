"""``robokin export``: a (calibrated) model in a robot's own format, and the reading back of
one by ``robokin urdf ROBOT.urdf --ur-kinematics FILE.yaml``."""

from __future__ import annotations

import argparse
from typing import Any

from robokin.cli.common import UsageError, write_text

EXPORT_FORMATS = ("ur-kinematics",)  # the choices of --to


def add_parser(subparsers: Any) -> None:
    export = subparsers.add_parser(
        "export", help="write a URDF's kinematics in a robot's own format",
        description="Write the kinematics of a URDF (a calibrated one, typically) in a robot's"
        " own format. ur-kinematics: the default_kinematics.yaml of ur_description, the origins"
        " of shoulder_pan_joint … wrist_3_joint.",
    )  # fmt: skip
    export.add_argument("urdf", metavar="FILE.urdf", help="the URDF to export")
    export.add_argument(
        "--to", required=True, choices=EXPORT_FORMATS,
        help="the format to write (ur-kinematics: a UR kinematics YAML)",
    )  # fmt: skip
    export.add_argument("-o", "--output", metavar="FILE.yaml",
                        help="output file (default or '-': standard output)")  # fmt: skip
    export.set_defaults(run=run_export)


def run_export(args: argparse.Namespace) -> int:
    from robokin.errors import InternalError
    from robokin.urdf.ur_kinematics import parse_ur_kinematics, ur_kinematics_of_urdf

    _check_calibration(args.urdf)
    kinematics = ur_kinematics_of_urdf(_urdf_text(args.urdf), args.urdf)
    out = kinematics.to_yaml()
    if parse_ur_kinematics(out) != kinematics:  # read back by the reader robokin urdf uses
        raise InternalError("the kinematics file does not read back as written")
    write_text(out, args.output, inputs=[args.urdf])
    return 0


def _urdf_text(path: str) -> str:
    """The URDF file's text; raises :class:`TableError` for one that cannot be read or is
    not UTF-8 (one message for both commands that read one here)."""
    from robokin.errors import TableError
    from robokin.io.files import read_input

    data = read_input(path, error_class=TableError)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise TableError(f"not UTF-8 text ({exc.reason})", file=path) from None


def _check_calibration(urdf: str) -> None:
    """A URDF that a calibration wrote (the ``calibration.json`` beside it lists it among its
    ``outputs``) is exported only with the rest of that run's files as they were written, as ``ik
    --frames`` and ``view --frames`` read them (docs/calibration.md, "UR kinematics"); a mixed set
    raises :class:`robokin.errors.OutputSetError`."""
    from pathlib import Path

    from robokin.io.provenance import check_outputs, recorded_outputs

    if urdf == "-":
        return
    record = Path(urdf).parent / "calibration.json"
    outputs = recorded_outputs(record)  # None: no calibration beside it (or not robokin's)
    if outputs is not None and Path(urdf).name in outputs:
        check_outputs(record)


def apply_to_urdf(args: argparse.Namespace) -> int:
    """``robokin urdf ROBOT.urdf --ur-kinematics FILE.yaml [-o OUT.urdf]``: the URDF with the
    file's six origins, checked by loading the result in yourdfpy.  The URDF is first read as
    every command reads one, so that a fault of its own (a bad ``<axis>``, a joint without
    ``<parent>``) is reported at its line rather than met in the result."""
    from pathlib import Path

    from robokin.urdf.read import parse_urdf
    from robokin.urdf.ur_kinematics import apply_ur_kinematics, read_ur_kinematics

    if args.ur_kinematics is None:
        raise UsageError(
            f"robokin urdf: {args.arm} is a URDF already; to apply a UR kinematics file to it"
            " give --ur-kinematics FILE.yaml"
        )
    kinematics = read_ur_kinematics(args.ur_kinematics)
    parse_urdf(Path(args.arm))
    out = apply_ur_kinematics(_urdf_text(args.arm), kinematics, args.arm)
    _check_origins(out, kinematics.origins)
    write_text(out, args.output, inputs=[args.arm, args.ur_kinematics])
    return 0


def _check_origins(text: str, origins: Any) -> None:
    """Load ``text`` in yourdfpy and hold each joint's origin to the one asked for."""
    import io

    import numpy as np
    import yourdfpy
    from lxml import etree

    from robokin.errors import InternalError
    from robokin.urdf.read import lenient_declaration  # the input's declaration was let be

    root = etree.fromstring(lenient_declaration(text.encode("utf-8")))
    for element in root.xpath("link/visual | link/collision"):  # kinematics only, as robokin dh
        element.getparent().remove(element)
    robot = yourdfpy.URDF.load(
        io.BytesIO(etree.tostring(root)), build_scene_graph=False, load_meshes=False,
        build_collision_scene_graph=False, load_collision_meshes=False,
    ).robot  # fmt: skip
    joints = {j.name: j for j in robot.joints}
    for name, origin in origins.items():
        got = joints[name].origin if name in joints else None
        if got is None or not np.allclose(got, origin.matrix(), rtol=0.0, atol=1e-12):
            raise InternalError(f"the written URDF's joint {name!r} is not at the file's origin")
