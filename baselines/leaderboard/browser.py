"""Headless Chromium from the system's packages, driven by Selenium: the leaderboard site's screenshots.

The browser and its driver are Debian's ``chromium`` and ``chromium-driver`` (``/usr/bin/chromium``,
``/usr/bin/chromedriver``), named explicitly so that Selenium Manager downloads nothing
(``SE_OFFLINE=true`` as well). ``python -m baselines.leaderboard.browser`` writes the screenshots of the
built site that docs/ shows.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["CHROMEDRIVER", "CHROMIUM", "WIDTHS", "chromium", "pixel_std", "screenshot"]

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
WIDTHS = {"desktop": (1280, 900), "phone": (390, 844)}  # CSS px: a laptop screen and a phone
_FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
          "--disable-background-networking", "--disable-component-update", "--disable-sync",
          "--hide-scrollbars", "--force-device-scale-factor=1")


def chromium(width: int, height: int, profile: str | Path) -> Any:
    """A headless Chromium WebDriver of ``width`` × ``height`` CSS px, with a fresh profile in ``profile``.

    Raises:
        FileNotFoundError: naming the missing binary and the packages that provide it.
    """
    for path in (CHROMIUM, CHROMEDRIVER):
        if not Path(path).is_file():
            raise FileNotFoundError(f"{path} is missing; install it with: apt-get install -y chromium chromium-driver")
    os.environ["SE_OFFLINE"] = "true"  # Selenium Manager must not look for (or fetch) a browser
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in _FLAGS:
        opts.add_argument(flag)
    opts.add_argument(f"--user-data-dir={profile}")
    opts.add_argument(f"--window-size={width},{height}")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=opts)
    _viewport(driver, width, height)
    return driver


def _viewport(driver: Any, width: int, height: int) -> None:
    # Window sizes are the outer window's; the viewport, what a page is laid out in, is smaller by the
    # browser's frame, measured after a first resize.
    driver.set_window_size(width, height)
    inner = driver.execute_script("return [window.innerWidth, window.innerHeight];")
    driver.set_window_size(2 * width - inner[0], 2 * height - inner[1])


def screenshot(driver: Any, url: str, path: str | Path, full_height: bool = False) -> Path:
    """Load ``url`` and save a PNG of the viewport (or of the page's whole height, capped at 4000 px)."""
    driver.get(url)
    if full_height:
        width = driver.execute_script("return window.innerWidth;")
        _viewport(driver, width, min(4000, driver.execute_script("return document.documentElement.scrollHeight;")))
    path = Path(path)
    path.write_bytes(driver.get_screenshot_as_png())
    return path


def pixel_std(png: str | Path) -> float:
    """Standard deviation of a PNG's grey levels (0–255): about 0 for a blank page."""
    import numpy as np
    from PIL import Image

    with Image.open(png) as im:
        return float(np.asarray(im.convert("L"), dtype=float).std())


@dataclass
class ShotArgs:
    """Screenshots of the built leaderboard site's main page at a desktop and a phone width."""

    site: str = field(default="leaderboard/site", metadata={"help": "the built site folder"})
    out: str = field(default="docs/img", metadata={"help": "folder for leaderboard_site_{desktop,phone}.png"})


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``python -m baselines.leaderboard.browser``."""
    from baselines.cli import parse_args

    args = parse_args(ShotArgs, argv)
    index = (Path(args.site) / "index.html").resolve()
    if not index.is_file():
        raise SystemExit(f"--site={args.site!r} has no index.html; build it with python evaluate.py "
                         "--build-leaderboard")
    Path(args.out).mkdir(parents=True, exist_ok=True)
    for label, (w, h) in WIDTHS.items():
        with tempfile.TemporaryDirectory() as profile:
            driver = chromium(w, h, profile)
            try:
                path = screenshot(driver, index.as_uri(), Path(args.out) / f"leaderboard_site_{label}.png",
                                  full_height=label == "phone")
            finally:
                driver.quit()
        print(f"wrote {path} ({w} px wide, grey-level sd {pixel_std(path):.1f})")


if __name__ == "__main__":
    main()
