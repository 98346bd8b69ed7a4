"""`rangebody preview`'s page as a browser shows it: its first screen tells the subject at a
glance (the stages with their key figures, and pictures), the contents table is collapsed.

Usage: python tests/python/check_preview.py PREVIEW_DIR [PREVIEW_DIR ...]
Renders each PREVIEW_DIR/index.html with headless Chromium (Debian's `chromium`, or
$CHROMIUM) at 1280×800 into PREVIEW_DIR/first_screen.png and checks:
- the page's HTML: the key-figures table and the pictures' strip come before any section,
  the archive's contents are inside a closed <details>;
- the screenshot: at least 8 % of the first screen is pictures (pixels of colour: the renders
  and colour maps; text, tables and the page are black, grey and white), and it is not blank.
Exit 1 on any failure.
"""
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

W, H = 1280, 800


def chromium():
    for c in (os.environ.get("CHROMIUM"), "chromium", "chromium-browser", "google-chrome"):
        if c and shutil.which(c):
            return shutil.which(c)
    raise SystemExit("no chromium: apt-get install chromium, or set CHROMIUM")


def screenshot(index: Path, out: Path):
    with tempfile.TemporaryDirectory() as profile:
        cmd = [
            chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
            "--no-first-run", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--hide-scrollbars", f"--user-data-dir={profile}",
            f"--window-size={W},{H}", f"--screenshot={out}", index.resolve().as_uri(),
        ]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        if not out.exists():
            raise SystemExit(f"chromium wrote no screenshot: {r.returncode} {r.stderr[-2000:]}")


def colourful(png: Path) -> float:
    """The share of the screen's pixels that are of a colour (HSV saturation > 0.25 and
    value > 0.15): the pictures; the page's text and tables are greys."""
    a = np.asarray(Image.open(png).convert("RGB"), dtype=np.float64) / 255.0
    mx, mn = a.max(axis=2), a.min(axis=2)
    sat = np.where(mx > 0, (mx - mn) / np.maximum(mx, 1e-9), 0.0)
    return float(((sat > 0.25) & (mx > 0.15)).mean())


def main():
    failed = 0
    for d in map(Path, sys.argv[1:]):
        html = (d / "index.html").read_text()
        glance = html.find('<div class="glance">')
        strip = html.find('<div class="strip">')
        first_section = html.find("<h2>")
        details = html.find("<details>")
        ok_html = (
            0 <= glance < strip
            and (first_section == -1 or strip < first_section)
            and details > strip
            and "<details open" not in html
            and html.count("<img", 0, first_section if first_section > 0 else len(html)) >= 1
        )
        png = d / "first_screen.png"
        png.unlink(missing_ok=True)
        screenshot(d / "index.html", png)
        im = Image.open(png)
        share = colourful(png)
        blank = np.asarray(im.convert("L")).std() < 5
        ok = ok_html and im.size == (W, H) and share >= 0.08 and not blank
        print(
            f"{'ok  ' if ok else 'FAIL'} {d}: first screen {im.size[0]}×{im.size[1]}, "
            f"{100 * share:.1f} % pictures; key figures before pictures before sections, "
            f"contents collapsed: {ok_html}"
        )
        failed += not ok
    sys.exit(1 if failed else 0)


main()
