#!/usr/bin/env python3
"""Side-by-side benchmark of robokin's commands, kinematics and calibration; writes
docs/benchmarks.md.

    .venv/bin/python scripts/bench.py              # the full run (about 5 minutes)
    .venv/bin/python scripts/bench.py --quick      # smaller sizes, fewer repeats; prints only
    .venv/bin/python scripts/bench.py --only whole-process,fk-command   # some sections; prints

``--output FILE`` writes the markdown anywhere.  The sections (``SECTIONS``), in one run:

- whole-process: ``robokin calibrate anthropomorphic FILE.csv`` (fit + TOML + URDF + JSON +
  PNG) against the reference study's script (scripts/reference_study.py) at 500, 10⁵ and 10⁶
  samples, as fresh processes, with their peak memory, and robokin's time stage by stage;
- read: ``robokin.read_measurements`` of a 10⁵- and a 10⁶-row file, in this process;
- first-call: fresh processes, ``import robokin`` and a first ``fk_batch`` of 10⁵, against
  one Pinocchio loop over the batch;
- fk-command: ``robokin fk`` as a whole process, and ``python -X importtime`` profiles;
- numba-load: numba's compile and cache-load cost;
- stall: fresh processes calling ``fk_batch``, ``calibrate`` and ``ik`` repeatedly, each call
  timed around the switch to numba (its load off the calling path);
- latency, batched, jacobian, calibration, memory: warm, in this process --
  ``robokin.fk`` against raw Pinocchio, ``fk_batch`` (numba on its threads and on one,
  numpy) against a Pinocchio loop and the Robotics Toolbox's ``ets().eval(Q)`` for the
  built-in arms and the Puma 560, the DH-entry Jacobian, and ``robokin.calibrate`` against
  the closed-form floor and the reference study's ``fmin``;
- real-arms: the UR5 real-arm calibrations, ``robokin poses`` and ``robokin ik``;
- simulate: ``robokin simulate ur5 -n 1000000`` against one numpy FK pass and polars's
  ``write_csv`` of the same columns, as whole processes;
- poses: ``robokin poses ur5 -n 30 --params dh`` from 50 000 and 5000 candidates against
  19 numpy FK passes (a finite-difference Jacobian of the candidates), and the plan's stages;
- general-chain: ``robokin calibrate`` of the UR5's table (``dh,world,marker``) and of its
  vendor URDF (``placement,world,marker``) at 10⁶ samples against polars's ``read_csv`` plus
  one plain numpy FK pass of the chain, with peak memory; ``--params auto`` on 30 poses, and
  on 10⁵ samples against the fixed calibration of the model it chooses.
- ik-closed-form, ik-panda: ``robokin.ik`` warm, in this process, against the Robotics
  Toolbox's compiled ``ik_LM``: the UR5 with its closed form, and the Panda's URDF (7 joints);
- ik-cold: both as fresh processes (import, the arm, the first call) for the UR5 and the Panda.

Each section is a module of scripts/benchmarks/ (benchmarks.report puts them in order).

Contenders are timed in interleaved rounds (every contender once per round, in rotating
order) and reported as medians; ratios are medians of the per-round ratios, which is what
survives on a shared, noisy machine.  No test asserts a time: this script is where speed
is measured.
"""

from __future__ import annotations

import argparse
import sys

from benchmarks.common import ROOT
from benchmarks.report import SECTIONS, report

from robokin.io.files import atomic_write


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes, fewer repeats")
    parser.add_argument(
        "--only",
        type=lambda text: [s.strip() for s in text.split(",") if s.strip()],
        help=f"comma-separated sections to run: {', '.join(SECTIONS)}",
    )
    parser.add_argument(
        "--output",
        help="markdown file (default: docs/benchmarks.md for a full run, else stdout only)",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="say what runs")
    args = parser.parse_args(argv)
    unknown = [s for s in args.only or [] if s not in SECTIONS]
    if unknown:
        parser.error(f"unknown section {', '.join(unknown)}: choose from {', '.join(SECTIONS)}")
    text = report(args)
    full = not args.quick and not args.only
    output = args.output or (str(ROOT / "docs" / "benchmarks.md") if full else None)
    if output:
        atomic_write(output, text)
        print(f"wrote {output}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
