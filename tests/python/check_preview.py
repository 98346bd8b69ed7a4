"""`rangebody preview`'s page as a browser shows it: its first screen tells the subject at a
glance (the stages with their key figures, and pictures), the contents table is collapsed.

Usage: python tests/python/check_preview.py PREVIEW_DIR [PREVIEW_DIR ...]
Renders each PREVIEW_DIR/index.html with headless Chromium (Debian's `chromium`, or
$CHROMIUM) at 1280×800 into PREVIEW_DIR/first_screen.png and checks:
- the page's HTML: the key-figures table and the pictures' strip come before any section,
  the archive's contents are inside a closed <details>;
- the screenshot: at least 10 % of the first screen is pictures (16-pixel blocks darker than
  text on white, or of a colour), while the same page without its <img> measures under 3 %.
Exit 1 on any failure.
"""
import os
import re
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


def picture_share(png: Path) -> float:
    """The share of the screen in 16×16-pixel blocks that are picture: darker than the page's
    text on white (mean luminance < 0.8) or of a colour (saturation > 0.25). Text, tables and
    the white page are neither."""
    a = np.asarray(Image.open(png).convert("RGB"), dtype=np.float64) / 255.0
    h, w, _ = a.shape
    b = 16
    m = a[: h // b * b, : w // b * b].reshape(h // b, b, w // b, b, 3).mean(axis=(1, 3))
    mx, mn = m.max(axis=2), m.min(axis=2)
    sat = np.where(mx > 0, (mx - mn) / np.maximum(mx, 1e-9), 0.0)
    return float(((m.mean(axis=2) < 0.8) | (sat > 0.25)).mean())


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
        share = picture_share(png)
        # the control: the same page without its pictures measures as text
        bare = d / "first_screen_without_pictures.html"
        bare.write_text(re.sub(r"<img [^>]*>", "", html))
        control = d / "first_screen_without_pictures.png"
        screenshot(bare, control)
        text_only = picture_share(control)
        bare.unlink()
        ok = ok_html and im.size == (W, H) and share >= 0.10 and text_only < 0.03
        print(
            f"{'ok  ' if ok else 'FAIL'} {d}: first screen {im.size[0]}×{im.size[1]}, "
            f"{100 * share:.1f} % pictures ({100 * text_only:.1f} % without its <img>); key "
            f"figures before pictures before sections, contents collapsed: {ok_html}"
        )
        failed += not ok
    sys.exit(1 if failed else 0)


main()
