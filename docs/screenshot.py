"""Screenshot of the Rerun web viewer in headless Chromium (for the README).

    python docs/screenshot.py URL OUT.png [--wait-s 25]

Needs Playwright's Python package and Debian's chromium (neither is a project
dependency): ``pip install playwright`` in any venv, ``apt-get install chromium``.
"""

from __future__ import annotations

import argparse

from playwright.sync_api import sync_playwright

CHROMIUM_FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("url")
    ap.add_argument("out")
    ap.add_argument("--wait-s", type=float, default=25.0)
    ap.add_argument("--size", default="1600x900")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path="/usr/bin/chromium", headless=True,
                                     args=CHROMIUM_FLAGS)
        page = browser.new_page(viewport={"width": w, "height": h})
        page.goto(args.url)
        page.wait_for_timeout(1000 * args.wait_s)
        page.screenshot(path=args.out, timeout=120_000)
        browser.close()


if __name__ == "__main__":
    main()
