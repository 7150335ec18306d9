#!/usr/bin/env python3
"""Screenshot of a ``robokin view --html`` page in headless Chromium, for the README.

    .venv/bin/python scripts/screenshot.py                     # out/view.html -> docs/view.png
    .venv/bin/python scripts/screenshot.py PAGE.html -o X.png --step 5 --size 1200x800

Make the page first (``./scripts/demo`` writes out/view.html).  It uses the same browser
driver as the viewer tests (tests/browser.py) and needs Debian's ``chromium``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

from browser import Chromium, find_chromium  # noqa: E402

from robokin.io.files import atomic_write  # noqa: E402


def screenshot(page_path: Path, width: int, height: int, step: int) -> bytes:
    """PNG bytes of the page at animation step ``step`` (1-based) once it has rendered."""
    with Chromium() as browser:
        page = browser.page(width, height)
        page.goto(page_path.resolve().as_uri())
        page.wait_for("typeof viewer !== 'undefined' && typeof robokin !== 'undefined'")
        n = page.evaluate("robokin.labels.length")
        if not 1 <= step <= n:
            raise SystemExit(f"screenshot: --step must be in 1..{n}")
        if n > 1:  # the middle of step k's time slot, through the page's own scrubber
            page.evaluate(
                f"viewer.animator.time_scrubber.setValue({step - 0.5} / robokin.fps) && 0"
            )
        page.wait_for(
            f"document.getElementById('robokin-caption').textContent.includes('step {step}/')"
        )
        page.settle()
        return page.screenshot_png()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("page", nargs="?", default=str(ROOT / "out" / "view.html"))
    parser.add_argument("-o", "--output", default=str(ROOT / "docs" / "view.png"))
    parser.add_argument("--size", default="1000x640", help="WIDTHxHEIGHT in pixels")
    parser.add_argument("--step", type=int, default=1, help="animation step to show (1-based)")
    args = parser.parse_args(argv)
    page = Path(args.page)
    if not page.is_file():
        print(f"screenshot: {page}: no such page (run ./scripts/demo first)", file=sys.stderr)
        return 2
    if find_chromium() is None:
        print("screenshot: chromium not found (apt-get install chromium)", file=sys.stderr)
        return 2
    width, height = (int(v) for v in args.size.lower().split("x"))
    atomic_write(args.output, screenshot(page, width, height, args.step))
    print(args.output)
    return 0


if __name__ == "__main__":
    sys.exit(main())
