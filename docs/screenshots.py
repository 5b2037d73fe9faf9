"""Screenshots of the docs site's main pages and of rerun's web viewer on a twin episode, taken
in headless Chromium: what a newcomer sees, to look at rather than describe.

    pip install '.[screenshots]'          # playwright (its Python driver; no browser download)
    apt-get install chromium              # Debian's Chromium, which playwright drives
    python docs/screenshots.py --out screenshots

The site is built with ``mkdocs build`` into a temporary folder and served on 127.0.0.1; the
viewer is ``rerun --serve-web`` on a ``--view-save`` file of a short twin trial (episode 1 of
seed 0 on the hammer: three probes, then the grasp), bound to 127.0.0.1. The viewer draws with
WebGL, which headless Chromium gives through SwiftShader; it is given ``--viewer-wait-s`` to
load and lay out the recording."""

from __future__ import annotations

import argparse
import functools
import http.server
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = {  # file name: the site's path
    "docs-getting-started.png": "",
    "docs-first-week.png": "first-week/",
    "docs-lab.png": "lab/",
    "docs-results.png": "results/",
    "docs-cli-reference.png": "cli/",
}
CHROMIUM_FLAGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]


def find_chromium(given: str | None) -> str:
    for candidate in ([given] if given else ["chromium", "chromium-browser", "google-chrome"]):
        path = shutil.which(candidate) or (candidate if candidate and Path(candidate).is_file() else None)
        if path:
            return path
    sys.exit("screenshots: no Chromium found: install Debian's (apt-get install chromium) or give --chromium PATH")


def serve_directory(directory: Path) -> tuple[http.server.ThreadingHTTPServer, str]:
    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(directory)))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}/"


def viewer_url(rrd: Path, log: Path) -> tuple[subprocess.Popen, str]:
    """``rerun --serve-web FILE`` on free ports; the URL it prints to connect a browser to it."""
    rerun = shutil.which("rerun", path=os.pathsep.join([str(Path(sys.executable).parent), os.environ["PATH"]]))
    if rerun is None:
        sys.exit("screenshots: no `rerun` command: pip install '.[view]'")
    err = open(log, "w+")
    proc = subprocess.Popen([rerun, "--serve-web", str(rrd), "--bind", "127.0.0.1", "--port", "0",
                             "--web-viewer-port", "0"], stdout=subprocess.DEVNULL, stderr=err,
                            env={**os.environ, "RUST_LOG": "info", "NO_COLOR": "1"}, start_new_session=True)
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        m = re.search(r"connect at (http://\S+)", log.read_text())
        if m:
            return proc, m.group(1)
        if proc.poll() is not None:
            break
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGTERM)
    sys.exit(f"screenshots: rerun --serve-web printed no address within 30 s (its log: {log})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("screenshots"), help="folder for the PNGs (default: screenshots)")
    ap.add_argument("--chromium", help="the Chromium binary (default: chromium on PATH)")
    ap.add_argument("--width", type=int, default=1440)
    ap.add_argument("--height", type=int, default=900)
    ap.add_argument("--viewer-wait-s", type=float, default=45.0,
                    help="time the web viewer gets to load and play the episode to its end (default 45)")
    ap.add_argument("--skip-viewer", action="store_true", help="only the docs pages")
    args = ap.parse_args(argv)
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sys.exit("screenshots: playwright is not installed: pip install '.[screenshots]'")
    chromium = find_chromium(args.chromium)
    args.out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="dagrd-screenshots-"))
    site = work / "site"
    subprocess.run([sys.executable, "-m", "mkdocs", "build", "--quiet", "--site-dir", str(site)], cwd=ROOT, check=True)
    server, base = serve_directory(site)
    viewer = None
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_FLAGS)
            page = browser.new_page(viewport={"width": args.width, "height": args.height})
            for name, path in PAGES.items():
                page.goto(base + path, wait_until="networkidle")
                page.screenshot(path=str(args.out / name))
                print(f"{args.out / name}: {base + path}")
            if not args.skip_viewer:
                run = work / "trial"
                print("a two-episode twin trial for the viewer ...", flush=True)
                subprocess.run([sys.executable, "-m", "trials.cli", "trial", "--backend", "sim", "--object", "hammer",
                                "--method", "da-grd-pi", "--episodes", "2", "--out", str(run), "--view-save",
                                str(run / "episodes.rrd")], cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
                viewer, url = viewer_url(run / "episodes.rrd", work / "rerun.log")
                page.goto(url)
                page.wait_for_timeout(args.viewer_wait_s * 1000)
                page.screenshot(path=str(args.out / "viewer.png"))
                print(f"{args.out / 'viewer.png'}: {url}")
            browser.close()
    finally:
        server.shutdown()
        if viewer is not None:  # its group: the rerun script runs the viewer's binary as a child
            os.killpg(viewer.pid, signal.SIGTERM)
            viewer.wait(10.0)
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
