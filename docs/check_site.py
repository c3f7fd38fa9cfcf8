"""Look at the built documentation in a real headless browser.

Serves the built site (default docs/_build/html) on a loopback port, has headless Chromium
take a screenshot of the landing page and of the API page (into docs/_build/screenshots/),
and checks what a reader would: each page has its title and content (the API page
documents ``mlvjax.simulate``; the landing page shows its figures, every image loaded), and
each screenshot is a rendered page, not a blank one.

    python -m sphinx -W -b html docs docs/_build/html && python docs/check_site.py

Chromium: Debian's ``chromium`` package (or $CHROMIUM). Exit code 0 when every check
passes, 1 when one fails, 2 when no browser is installed (nothing checked).
"""

import argparse
import functools
import http.server
import os
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np
from PIL import Image

PAGES = {  # page: text its rendered DOM must hold
    "index.html": ["mlvjax", "Getting started", "The paper"],
    "api.html": ["mlvjax.solve", "simulate", "SolverSettings"],
}
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
]


def browser() -> str | None:
    return (
        os.environ.get("CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
    )


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):  # the browser's requests are not the report
        pass


def serve(root: Path):
    handler = functools.partial(_Quiet, directory=str(root))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def chromium(exe: str, url: str, *args: str) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run(
            [exe, *FLAGS, f"--user-data-dir={profile}", *args, url],
            capture_output=True,
            text=True,
            timeout=120,
        )


# Counts the page's images and how many of them failed to load, once the page has loaded.
IMAGES_JS = (
    "<script>window.addEventListener('load',()=>{const i=[...document.images];"
    "document.title='images '+i.length+' broken '+i.filter(x=>!x.naturalWidth).length;});"
    "</script>"
)


def check(site: Path, out: Path) -> list[str]:
    exe = browser()
    if exe is None:
        print("check_site: no Chromium found (apt-get install chromium, or set CHROMIUM)")
        sys.exit(2)
    out.mkdir(parents=True, exist_ok=True)
    server = serve(site)
    base = f"http://127.0.0.1:{server.server_address[1]}"
    problems = []
    try:
        for page, texts in PAGES.items():
            shot = out / page.replace(".html", ".png")
            r = chromium(exe, f"{base}/{page}", f"--screenshot={shot}", "--window-size=1280,1100")
            if not shot.exists():
                problems.append(f"{page}: no screenshot ({r.stderr.strip()[-300:]})")
                continue
            pixels = np.asarray(Image.open(shot).convert("L"), dtype=float)
            if pixels.std() < 5:
                problems.append(f"{page}: the screenshot is blank")
            dom = chromium(exe, f"{base}/{page}", "--dump-dom", "--virtual-time-budget=5000").stdout
            problems += [f"{page}: {t!r} not on the rendered page" for t in texts if t not in dom]
            print(f"{page}: screenshot {shot} ({pixels.shape[1]}x{pixels.shape[0]})")
        # every image of the landing page loads (a copy of it with a counting script)
        probe = site / "_check_images.html"
        probe.write_text(
            (site / "index.html").read_text().replace("</head>", IMAGES_JS + "</head>")
        )
        try:
            dom = chromium(
                exe, f"{base}/{probe.name}", "--dump-dom", "--virtual-time-budget=8000"
            ).stdout
        finally:
            probe.unlink()
        title = dom.split("<title>", 1)[-1].split("</title>", 1)[0]
        print(f"index.html: {title}")
        if not title.startswith("images ") or not title.endswith(" broken 0"):
            problems.append(f"index.html: images did not all load ({title!r})")
    finally:
        server.shutdown()
    return problems


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    here = Path(__file__).parent
    p.add_argument("--site", type=Path, default=here / "_build" / "html")
    p.add_argument("--out", type=Path, default=here / "_build" / "screenshots")
    args = p.parse_args(argv)
    if not (args.site / "index.html").exists():
        print(f"check_site: no built site in {args.site} (build it first)")
        return 1
    problems = check(args.site, args.out)
    for line in problems:
        print(f"check_site: {line}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
