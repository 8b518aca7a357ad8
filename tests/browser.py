"""Open an HTML page in headless Chromium: its console errors, and which of its images did not load.

A copy of the page beside it gets a script that, once everything has loaded, writes the images
that failed (not complete, or decoded to zero width) into an attribute of <body>; Chromium's
``--dump-dom`` prints the document after the load, and ``--enable-logging=stderr`` its console.
"""
import json
import re
import shutil
import subprocess
from pathlib import Path

PROBE = """<script>window.addEventListener('load', () => {
  const bad = [...document.images].filter(i => !i.complete || i.naturalWidth === 0).map(i => i.getAttribute('src'));
  document.body.setAttribute('data-probe', JSON.stringify({n: document.images.length, bad: bad}));
});</script>"""


def chromium():
    """The Chromium executable (Debian's ``chromium``; ``make system-packages`` installs it as root).

    Without one the calling test is skipped, saying what to install — unless
    ``LUNARSHAPE_BROWSER=required`` (CI, which has root and installs it), where it fails."""
    import os
    import pytest
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    why = "no Chromium on PATH for the report's browser test: sudo apt-get install chromium (make system-packages)"
    if os.environ.get("LUNARSHAPE_BROWSER") == "required":
        pytest.fail(why)
    pytest.skip(why)


def open_page(page):
    """Load ``page``; returns (number of images, images that failed, console error lines)."""
    page = Path(page).resolve()
    probe = page.with_name(f".probe-{page.name}")
    probe.write_text(page.read_text(encoding="utf-8").replace("</body>", PROBE + "</body>"), encoding="utf-8")
    try:
        p = subprocess.run([chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr",
                            "--v=0", "--allow-file-access-from-files", "--virtual-time-budget=10000",
                            "--dump-dom", probe.as_uri()], capture_output=True, text=True, timeout=120)
    finally:
        probe.unlink()
    m = re.search(r'data-probe="([^"]*)"', p.stdout)
    if not m:
        raise AssertionError(f"the page did not finish loading in Chromium: {p.stderr[-2000:]}")
    doc = json.loads(m.group(1).replace("&quot;", '"'))
    console = [ln for ln in p.stderr.splitlines() if "CONSOLE" in ln and ("rror" in ln or "Failed" in ln)]
    return doc["n"], doc["bad"], console
