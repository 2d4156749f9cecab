"""Screenshots of a replay page in headless Chromium, and what a user would see in them.

Used by ``scripts/replay_screenshots.py`` and ``tests/test_replay.py`` to look at
``replay.html`` as a user does: rendered by a real browser (Debian's ``chromium`` package,
software WebGL through SwiftShader), at a chosen time and view (the page's URL hash, see
``testbed/figures/replay_assets/replay.js``).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
INSTALL_HINT = ("no headless Chromium found (looked for " + ", ".join(BROWSERS) +
                "); on Debian or Ubuntu: sudo apt-get install chromium")
# Software WebGL, so that it renders on a machine with no GPU and no display.
FLAGS = ("--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--hide-scrollbars", "--mute-audio", "--no-first-run", "--disable-extensions")
HANG_GUARD_S = 600.0  # a browser that has not answered by then is stuck, whatever the load


def find_browser() -> str | None:
    """The first headless-capable Chromium on PATH (or $CHROMIUM), else None."""
    given = os.environ.get("CHROMIUM")
    if given:
        return shutil.which(given)
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    return None


def _run(browser: str, args: list[str], url: str) -> subprocess.CompletedProcess:
    # Virtual time: the page's animation frames run without waiting for the wall clock, so a
    # busy machine renders the same picture, only later.
    cmd = [browser, *FLAGS, "--virtual-time-budget=4000", *args, url]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=HANG_GUARD_S,
                          check=False)


def page_url(html: Path, time_s: float | None = None, view: str | None = None,
             car: str | None = None) -> str:
    """The file URL of a replay page paused at ``time_s`` in ``view`` following ``car``."""
    opts = ["play=0"]
    if time_s is not None:
        opts.append(f"t={time_s:g}")
    if view:
        opts.append(f"view={view}")
    if car:
        opts.append(f"car={car}")
    return Path(html).resolve().as_uri() + "#" + "&".join(opts)


def screenshot(html: Path, out: Path, time_s: float | None = None, view: str | None = None,
               car: str | None = None, size: tuple[int, int] = (1280, 800),
               browser: str | None = None) -> Path:
    """Render the page and save a PNG of it; raises RuntimeError if the browser fails."""
    browser = browser or find_browser()
    if browser is None:
        raise RuntimeError(INSTALL_HINT)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    res = _run(browser, [f"--window-size={size[0]},{size[1]}", f"--screenshot={out}"],
               page_url(html, time_s, view, car))
    if not out.is_file():
        raise RuntimeError(f"{browser} wrote no screenshot (exit {res.returncode}): "
                           f"{res.stderr.strip().splitlines()[-1:] or ''}")
    return out


def rendered_dom(html: Path, time_s: float | None = None, view: str | None = None,
                 browser: str | None = None) -> str:
    """The page's DOM after its scripts ran (the readout, the legend, the title)."""
    browser = browser or find_browser()
    if browser is None:
        raise RuntimeError(INSTALL_HINT)
    res = _run(browser, ["--dump-dom"], page_url(html, time_s, view))
    if res.returncode != 0 or "<html" not in res.stdout:
        raise RuntimeError(f"{browser} --dump-dom failed (exit {res.returncode})")
    return res.stdout


CENTRE = (0.25, 0.25, 0.75, 0.75)  # the middle half of the frame, as fractions (x0, y0, x1, y1)


def _crop(png: Path, box: tuple[float, float, float, float]) -> np.ndarray:
    from PIL import Image

    im = np.asarray(Image.open(png).convert("RGB"), dtype=float) / 255.0
    h, w, _ = im.shape
    return im[int(box[1] * h):int(box[3] * h), int(box[0] * w):int(box[2] * w)]


def colour_pixels(png: Path, colour: str, box: tuple[float, float, float, float] = CENTRE,
                  hue_tol_deg: float = 20.0, min_saturation: float = 0.35) -> int:
    """How many pixels of ``box`` (fractions of width and height) show ``colour``: the same
    hue within ``hue_tol_deg``, and saturated. Hue rather than exact RGB, since lighting and
    translucency change a colour's shade but not its hue."""
    from matplotlib.colors import rgb_to_hsv, to_rgb

    hsv = rgb_to_hsv(_crop(png, box))
    hue = rgb_to_hsv(np.array(to_rgb(colour)))[0]
    dh = np.abs((hsv[..., 0] - hue + 0.5) % 1.0 - 0.5)
    mask = (dh < hue_tol_deg / 360.0) & (hsv[..., 1] > min_saturation) & (hsv[..., 2] > 0.15)
    return int(mask.sum())


def dark_pixels(png: Path, box: tuple[float, float, float, float] = CENTRE,
                threshold: float = 0.25) -> int:
    """How many pixels of ``box`` are near black (the reference line is drawn near black)."""
    return int((_crop(png, box).mean(axis=2) < threshold).sum())


__all__ = ["CENTRE", "INSTALL_HINT", "colour_pixels", "dark_pixels", "find_browser", "page_url",
           "rendered_dom", "screenshot"]
