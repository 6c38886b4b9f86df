"""Headless Chromium for the studio (Debian's chromium + PyPI playwright): the end-to-end test and
the README's screenshots use the same browser, the same flags and the same blank-canvas check.

SwiftShader renders WebGL in software, so the 3D canvas shows in screenshots without a GPU.
"""

from __future__ import annotations

import contextlib
import faulthandler
import io
import os
import re
import shutil
import time

import numpy as np

CHROMIUM = os.environ.get("GSC_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
ARGS = (
    "--no-sandbox", "--headless=new", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
    "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic",
)
VIEWPORT = {"width": 1280, "height": 800}  # screenshots
SMALL = {"width": 760, "height": 560}  # tests: software rendering costs CPU in proportion to the pixels


def available() -> str | None:
    """Why a browser cannot run here, or None when it can."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed"
    if not os.path.exists(CHROMIUM):
        return f"no chromium at {CHROMIUM} (apt-get install -y chromium)"
    return None


@contextlib.contextmanager
def chromium():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=list(ARGS))
        try:
            yield browser
        finally:
            browser.close()


def open_studio(browser, url: str, timeout_s: float = 120.0, viewport=VIEWPORT):
    """A page on the studio, once its panel is up (the Plan button shows). Actions wait up to `timeout_s`:
    with two pages rendering in software on a busy machine, a click can take long to become possible."""
    page = browser.new_page(viewport=viewport)
    page.set_default_timeout(timeout_s * 1000)
    page.goto(url)
    page.get_by_role("button", name="Plan").wait_for(timeout=timeout_s * 1000)
    return page


def dismiss_notifications(page) -> None:
    """Close the notifications (viser warns about software WebGL) so they do not cover the scene; a few
    rounds, since one can arrive while the others close."""
    for _ in range(3):
        buttons = page.locator(".mantine-Notification-closeButton").all()
        if not buttons:
            return
        for button in buttons:
            with contextlib.suppress(Exception):
                button.click(timeout=5000)
        page.wait_for_timeout(600)


def choose(page, label: str, option: str) -> None:
    """Pick `option` in the dropdown labelled `label`."""
    page.get_by_label(label).first.click()
    page.get_by_role("option", name=option, exact=True).click()


def text_box(page, label: str):
    """The text box in the row labelled exactly `label` (viser ties no label to a text box, so `get_by_label`
    misses it; and a label that only contains it, such as viser's own "Log Camera to Console", is not it)."""
    row = page.locator("label", has_text=re.compile(rf"^\s*{re.escape(label)}\s*$")).first.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]")
    return row.locator("input").first


def wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.1)
    faulthandler.dump_traceback(all_threads=True)  # where the server's threads were, for the failure report
    raise TimeoutError(f"waited {timeout_s:.0f} s for {what}")


def canvas_png(page) -> bytes:
    return page.locator("canvas").first.screenshot()


def blankness(png: bytes) -> float:
    """The share of the canvas in its most common colour: 1.0 for a blank canvas."""
    from PIL import Image

    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).reshape(-1, 3) // 8  # coarse bins
    _, counts = np.unique(pixels, axis=0, return_counts=True)
    return float(counts.max() / counts.sum())
