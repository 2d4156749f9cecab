"""Look at a run's replay page as a user would: headless Chromium screenshots, and what is in them.

    python scripts/replay_screenshots.py RESULTS_DIR [--out DIR] [--times 0,MID]

Renders RESULTS_DIR/replay.html (software WebGL, `chromium --headless`) at each time in the
chase view and the overview, saves the PNGs (default RESULTS_DIR/screenshots/) and prints, per
screenshot, how many pixels of each car's colour it shows near the frame's centre, and the
page's title. Needs Debian's `chromium` package (or $CHROMIUM).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path, metavar="RESULTS_DIR", help="a result folder")
    ap.add_argument("--out", type=Path, metavar="DIR", help="where to save the PNGs")
    ap.add_argument("--times", default=None, metavar="LIST",
                    help="comma-separated times in s (default: the start and mid-run)")
    args = ap.parse_args(argv)
    from testbed.figures.replay import CAR_COLOURS
    from testbed.figures.screenshot import INSTALL_HINT, colour_pixels, find_browser, screenshot

    html = args.dir / "replay.html"
    if not html.is_file():
        print(f"replay_screenshots: {html}: no such file", file=sys.stderr)
        return 2
    if find_browser() is None:
        print(f"replay_screenshots: {INSTALL_HINT}", file=sys.stderr)
        return 2
    summary = json.loads((args.dir / "summary.json").read_text())
    names = list(summary["controllers"])
    if args.times:
        times = [float(t) for t in args.times.split(",")]
    else:
        times = [0.0, round(0.5 * summary["trajectory"]["duration_s"], 1)]
    out = args.out or args.dir / "screenshots"
    title = re.search(r"<title>(.*?)</title>", html.read_text()).group(1)
    print(f"page title: {title}")
    for t in times:
        for view in ("chase", "overview"):
            png = screenshot(html, out / f"{view}-t{t:g}.png", t, view=view)
            counts = ", ".join(f"{n} {colour_pixels(png, CAR_COLOURS[i % len(CAR_COLOURS)])}"
                               for i, n in enumerate(names))
            print(f"{png}: pixels of each car's colour in the middle half: {counts}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
