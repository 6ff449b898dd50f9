"""Screenshot of the app after one run on the example pair (for the README):
`python tools/app_screenshot.py --weights W [--out assets/app_screenshot.png]`.

Serves the app on a free local port, drives Debian's Chromium with Playwright (no browser download),
and writes a palette PNG small enough for the repository (< 300 KB)."""
from __future__ import annotations

import argparse
import io
import os
import socket
import sys
import time
from pathlib import Path

os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", type=Path, required=True)
    p.add_argument("--out", type=Path, default=ROOT / "assets" / "app_screenshot.png")
    p.add_argument("--width", type=int, default=1280, help="browser viewport width (px)")
    p.add_argument("--colors", type=int, default=128, help="palette size of the PNG")
    args = p.parse_args()

    from PIL import Image
    from playwright.sync_api import sync_playwright

    from sam.io.atomic import write_bytes_atomic
    from sam.webapp import build_demo, launch

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    demo = build_demo(args.weights)
    launch(demo, "127.0.0.1", port, prevent_thread_lock=True, quiet=True)
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": args.width, "height": 900})
            page.goto(f"http://127.0.0.1:{port}/")
            page.wait_for_selector("#run-button", timeout=60_000)
            page.locator("#image0 input[type=file]").set_input_files(str(ROOT / "assets" / "graf1.png"))
            page.locator("#image1 input[type=file]").set_input_files(str(ROOT / "assets" / "graf3.png"))
            page.wait_for_selector("#image1 img", timeout=30_000)
            page.click("#run-button")
            page.wait_for_selector("#groups img", timeout=120_000)
            page.wait_for_function("document.querySelector('#headline').innerText.includes('matches')", timeout=30_000)
            time.sleep(1.0)  # let the images fade in
            png = page.screenshot(full_page=True)
            browser.close()
    finally:
        demo.close()
    img = Image.open(io.BytesIO(png)).convert("RGB").quantize(args.colors, method=Image.Quantize.MEDIANCUT)
    buf = io.BytesIO()
    img.save(buf, "PNG", optimize=True)
    write_bytes_atomic(args.out, buf.getvalue())
    print(f"{args.out}: {img.width}x{img.height}, {len(buf.getvalue()) // 1024} KB")


if __name__ == "__main__":
    main()
