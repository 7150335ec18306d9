"""``python -m robokin.kinematics.aot``: builds the ahead-of-time kernels unless a current build is
there (``--force``: always); ``--check`` only says whether one is (exit status 1 if not)."""

from __future__ import annotations

import argparse
import sys
import time

from robokin.kinematics.aot import directories
from robokin.kinematics.aot.build import build, current


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m robokin.kinematics.aot", description=__doc__)
    parser.add_argument("--force", action="store_true", help="build even if a build is current")
    parser.add_argument("--check", action="store_true", help="only say whether one is current")
    args = parser.parse_args(argv)
    found = next((d for d in directories() if current(d)), None)
    if args.check:
        print(f"robokin: a current build in {found}" if found else "robokin: no current build")
        return 0 if found else 1
    if found is not None and not args.force:
        return 0
    print("robokin: compiling the kernels ahead of time (a minute or two, once) ...",
          file=sys.stderr)  # fmt: skip
    start = time.perf_counter()
    try:
        where = build()
    except Exception as exc:  # the kernels then run under numba's just-in-time compiler
        print(f"robokin: the build failed ({type(exc).__name__}: {exc}); numba will compile "
              "the kernels when they are first used", file=sys.stderr)  # fmt: skip
        return 1
    print(f"robokin: built in {time.perf_counter() - start:.0f} s into {where}",
          file=sys.stderr)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
