"""``robokin view``: the arm in meshcat, as a self-contained page (``--html``) or served live."""

from __future__ import annotations

import argparse
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from robokin.cli.common import ANGLES, MODEL_HELP, UNITS, add_chain_options
from robokin.model.vocabulary import DEFAULT_PORT

if TYPE_CHECKING:  # imported where they are used, so that other commands start fast
    from robokin.inverse.frames import Frames
    from robokin.io.measurements import Measurements
    from robokin.model.dh import Table
    from robokin.model.spatial import Array
    from robokin.urdf.arm import UrdfArm
    from robokin.viz import Scene, Server
    from robokin.viz.scene import Drawable


def add_parser(subparsers: Any) -> None:
    view = subparsers.add_parser(
        "view",
        help="show the arm in the browser (meshcat)",
        description="Show the arm in meshcat: each --q (or each row of --csv) is one step of an"
        " animation. Write one self-contained page with -o/--html; serve it live on 127.0.0.1"
        " with --serve (the default when no page is written). A URDF's chain is drawn with"
        " its own meshes where they are found, else as cylinders.",
    )
    view.add_argument("arm", help=MODEL_HELP)
    view.add_argument(
        "--q", action="append", default=[], metavar="Q1,...,QN",
        help="joint values [rad or m], comma-separated; repeat for more steps; expressions like"
        " pi/2 work",
    )  # fmt: skip
    view.add_argument(
        "--csv", metavar="FILE.csv", help="a measurements CSV: each row is a step, x,y,z a sphere"
    )
    view.add_argument(
        "--calibrated", metavar="FILE",
        help="a calibrated table of ARM (of a URDF ARM: its calibrated URDF): drawn solid, with"
        " ARM as a translucent ghost",
    )  # fmt: skip
    view.add_argument("-o", "--html", metavar="OUT.html",
                      help="write one self-contained page ('-': standard output)")  # fmt: skip
    view.add_argument("--serve", action="store_true", help="serve live on 127.0.0.1")
    view.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        help=f"port for --serve (default {DEFAULT_PORT}; 0: any free)",
    )
    view.add_argument(
        "--fps", type=float, default=None,
        help="steps per second: of the page's animation (default 1), and of --serve"
        " (without it, --serve steps on Enter)",
    )  # fmt: skip
    view.add_argument(
        "--frames", nargs="?", const=True, default=False, metavar="calibration.json",
        help="draw the DH frames (a URDF's joint frames and tip) as axis triads; given a"
        " calibration.json, the --csv points are in its world (instrument) frame and its"
        " marker is the measured point in tool0",
    )  # fmt: skip
    view.add_argument(
        "--units", choices=UNITS, default="m",
        help="unit of the --csv positions and prismatic joints (default m)",
    )  # fmt: skip
    view.add_argument(
        "--angles", choices=ANGLES, default="rad",
        help="unit of the --csv revolute joints (default rad)",
    )  # fmt: skip
    view.add_argument(
        "--exaggerate", type=float, default=1.0, metavar="K",
        help="draw the --calibrated arm K times as far from its ghost, and the residuals K"
        " times as long (default 1; tables only)",
    )  # fmt: skip
    add_chain_options(view)
    view.set_defaults(run=run_view)


def _configuration(text: str, arm: Drawable) -> list[float]:
    from robokin.cli.common import UsageError, parse_values

    parts = text.split(",")
    if len(parts) != arm.n:
        raise UsageError(
            f"robokin view: --q {text}: {arm.name} has {arm.n} joints: give {arm.n}"
            f" comma-separated values (got {len(parts)})",
            value=text,
        )
    return [parse_values(part.strip(), f"--q {text}: value {i}") for i, part in enumerate(parts, 1)]


def run_view(args: argparse.Namespace) -> int:
    from robokin.cli.common import UsageError
    from robokin.io.files import refuse_overwriting_inputs
    from robokin.optional import require

    require("meshcat", "robokin view")
    serve, html_path = _check_options(args)
    setup = _setup(args)
    model, shown, nominal = _arms(args)
    configurations: list[list[float]] | Array | None
    configurations = [_configuration(text, shown) for text in args.q] or None
    # warned about only once every input has been checked, so an error stays one line
    warnings = [w for q in configurations or [] for w in _outside_limits(model, shown, q)]
    samples = points = labels = marker = None
    if args.csv:
        samples, points, labels, marker = _measured(args, model, shown, setup)
        configurations = samples.q
    inputs = [model.source, shown.source, args.csv]
    if isinstance(args.frames, str):
        inputs.append(args.frames)
    refuse_overwriting_inputs(inputs, [html_path], UsageError)
    scene = _scene(
        args, shown, configurations, nominal=nominal, points=points, labels=labels,
        frames=bool(args.frames), fps=args.fps or 1.0, marker=marker,
        exaggerate=args.exaggerate, samples=samples, source=model.source,
    )  # fmt: skip
    _show(args, scene, html_path, serve, warnings)
    return 0


def _check_options(args: argparse.Namespace) -> tuple[bool, Path | None]:
    """Whether to serve, and the page's path (None: none, or standard output); the options
    are checked against each other before any file is read."""
    from robokin.api import is_urdf
    from robokin.cli.common import UsageError, output_target

    if args.q and args.csv:
        raise UsageError("robokin view: give either --q or --csv, not both")
    if args.fps is not None and not (0 < args.fps <= 1000):
        raise UsageError(f"robokin view: --fps must be in (0, 1000], got {args.fps:g}")
    if args.html == "-" and args.serve:
        raise UsageError(
            "robokin view: --html - writes the page to standard output; not with --serve"
        )
    serve = args.serve or args.html is None
    if serve and not 0 <= args.port <= 65535:
        raise UsageError(f"robokin view: --port must be in 0..65535, got {args.port}")
    if not 0 < args.exaggerate <= 1e6:
        raise UsageError(f"robokin view: --exaggerate must be in (0, 1e6], got {args.exaggerate:g}")
    if args.exaggerate != 1.0 and is_urdf(args.arm):
        raise UsageError(
            f"robokin view: --exaggerate scales a calibrated table's differences from its"
            f" DH table; {args.arm} is a URDF, whose calibrated file is drawn as it is"
        )
    if isinstance(args.frames, str) and not args.csv:
        raise UsageError("robokin view: --frames calibration.json places --csv points: give --csv")
    return serve, output_target(args.html) if args.html else None


def _setup(args: argparse.Namespace) -> Frames | None:
    """The set-up frames of ``--frames calibration.json``, if given."""
    if not isinstance(args.frames, str):
        return None
    from robokin.inverse.frames import read_frames
    from robokin.io.provenance import check_outputs

    check_outputs(args.frames)  # a calibration's files all of one run, or refused
    return read_frames(args.frames)


def _arms(args: argparse.Namespace) -> tuple[Table | UrdfArm, Drawable, Drawable | None]:
    """The model the measurements are read for (ARM), the arm drawn solid and its ghost:
    ARM and None, or the --calibrated arm and ARM."""
    from robokin.api import is_urdf, load
    from robokin.model.dh import Table

    model = load(args.arm, args.base, args.tip)
    if not is_urdf(args.arm):
        assert isinstance(model, Table)  # load gives a table for a name or table file
        if args.calibrated is None:
            return model, model, None
        return model, _calibrated_table(args.calibrated, model), model
    from robokin.cli.common import log
    from robokin.errors import ViewError
    from robokin.viz.urdf_scene import load_urdf_view

    if args.calibrated is not None and not is_urdf(args.calibrated):
        raise ViewError(
            "not a URDF, and ARM is one: --calibrated takes ARM's calibrated URDF (robokin"
            " calibrate writes ROBOT_calibrated.urdf)",
            file=args.calibrated,
        )

    views = [load_urdf_view(path, args.base, args.tip) for path in (args.arm, args.calibrated)
             if path is not None]  # fmt: skip
    for note in dict.fromkeys(view.note for view in views if view.note):
        log.info("%s", note)
    return model, views[-1], views[0] if len(views) == 2 else None


def _calibrated_table(path: str, table: Table) -> Drawable:
    """The --calibrated table of ``table`` (or a URDF, which the scene then refuses)."""
    from robokin.api import is_urdf
    from robokin.errors import ViewError
    from robokin.model.tables import load_table

    if is_urdf(path):
        raise ViewError(
            f"a URDF, and ARM ({table.name}) is a DH table: --calibrated takes a calibrated"
            " table of ARM (a calibrated URDF goes with its URDF: robokin view ROBOT.urdf"
            " --calibrated ROBOT_calibrated.urdf)",
            file=path,
        )
    shown = load_table(path)
    if [j.type for j in shown.joints] != [j.type for j in table.joints]:
        raise ViewError(
            f"{shown.name} ({shown.n} joints) is not a calibrated {table.name}"
            f" ({table.n} joints): the joint types differ",
            file=path,
        )
    return shown


def _outside_limits(model: Table | UrdfArm, shown: Drawable, q: list[float]) -> list[str]:
    """The limit warnings of one --q: against the table ARM, or the URDF chain drawn."""
    import numpy as np

    from robokin.kinematics.reference import limit_violations
    from robokin.model.dh import Table
    from robokin.viz.urdf_scene import UrdfModel

    if isinstance(shown, UrdfModel):
        return shown.limit_violations(np.array(q))
    assert isinstance(model, Table)
    return limit_violations(model, q)


def _scene(
    args: argparse.Namespace, shown: Drawable, configurations: Any, *,
    samples: Measurements | None, source: str | None, **options: Any,
) -> Scene:  # fmt: skip
    """The scene of ``options`` (:func:`robokin.viz.make_scene`); a step too far out is
    located at the CSV line or the --q it came from."""
    from robokin import viz
    from robokin.errors import ViewError

    try:
        return viz.make_scene(shown, configurations, **options)
    except ViewError as exc:
        if isinstance(exc.value, int) and samples is not None and samples.lines is not None:
            exc.located(file=args.csv, line=int(samples.lines[exc.value]))
        elif isinstance(exc.value, int) and args.q:
            exc.message = f"robokin view: --q {args.q[exc.value]}: {exc.message}"
        elif isinstance(exc.value, int):  # at q = 0: the table's lengths
            exc.located(file=args.calibrated or source)
        raise


def _show(
    args: argparse.Namespace, scene: Scene, html_path: Path | None, serve: bool,
    warnings: list[str],
) -> None:  # fmt: skip
    """Write the page (--html) and serve the scene (--serve) once every input is checked."""
    from robokin import viz
    from robokin.cli.common import flush_warnings, log, write_output

    server = viz.Server(args.port) if serve else None  # a taken port fails before any writing
    for warning in warnings:
        log.warning("%s; shown anyway", warning)
    try:
        if args.html:
            write_output(viz.html(scene), html_path)
            if html_path is not None:
                print(html_path, flush=True)
        if server is not None:
            flush_warnings()  # serving goes on until stopped
            _serve(server, scene, args.fps)
    finally:
        if server is not None:
            server.close()


def _measured(
    args: argparse.Namespace, model: Table | UrdfArm, shown: Drawable, setup: Frames | None
) -> tuple[Measurements, Array, list[str], Array | None]:
    """The --csv samples, their points in base_link [m], one label per step and the marker
    (4×4 in tool0, or None): with --frames calibration.json the instrument's points are
    placed by its world frame (world⁻¹ · x) and the prediction is its marker."""
    import numpy as np

    from robokin.cli.common import UsageError
    from robokin.io.measurements import read_measurements
    from robokin.viz.scene import tip_poses

    samples = read_measurements(args.csv, model, units=args.units, angles=args.angles)
    if samples.n_markers != 1:
        raise UsageError(
            f"robokin view: {samples.n_markers} markers per sample; the view shows one",
            file=args.csv,
        )
    points, marker = samples.x, None
    predicted = tip_poses(shown, samples.q)
    if setup is not None:
        from robokin.model.spatial import invert

        world_inv, marker = invert(setup.world), setup.marker
        points = points @ world_inv[:3, :3].T + world_inv[:3, 3]
        predicted = predicted @ marker
    errors = np.hypot.reduce(predicted[:, :3, 3] - points, axis=1)
    labels = [f"sample {i}, residual {_length(e)}" for i, e in
              zip(samples.index, errors, strict=True)]  # fmt: skip
    return samples, points, labels, marker


def _length(value: float) -> str:
    """A residual [m] in mm, or µm below 0.1 mm."""
    return f"{value * 1e3:.1f} mm" if value >= 1e-4 else f"{value * 1e6:.1f} µm"


def _serve(server: Server, scene: Scene, fps: float | None) -> None:
    """Show the scene live, stepping at ``fps`` or on each Enter, until Ctrl-C (or SIGTERM)."""
    import signal
    import sys
    import time

    from robokin import viz

    def stop(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        view = viz.draw(server.visualizer(), scene, animate=False)
        n = scene.n_steps
        how = "" if n == 1 else (f"{fps:g} steps/s, " if fps else "Enter: next step, ")
        print(f"serving {scene.table.name} at {server.url} ({how}Ctrl-C: stop)", flush=True)
        k = 0
        print(f"step 1/{n}: {scene.labels[0]}", flush=True)
        while n > 1:
            if fps:
                time.sleep(1.0 / fps)
            elif not sys.stdin or not sys.stdin.readline():
                break  # no more input: hold this step
            k = (k + 1) % n
            view.step(k)
            print(f"step {k + 1}/{n}: {scene.labels[k]}", flush=True)
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        print("robokin: stopped", file=sys.stderr, flush=True)
    finally:
        signal.signal(signal.SIGTERM, previous)
