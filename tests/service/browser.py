"""A real server and a real headless Chromium for the viewer and docs tests, and their screenshots.

`python tests/service/browser.py` (with a migrated GTP_DATABASE_URL holding objects) retakes the
screenshots under docs/screenshots; the tests use the same functions.
"""

from __future__ import annotations

import shutil
import socket
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

CHROMIUM_CANDIDATES = ("/usr/bin/chromium", "/usr/bin/chromium-browser", "/usr/bin/google-chrome")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    # WebGL (plotly's 3D scenes) on the software rasteriser, as a machine without a GPU has it.
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
SCREENSHOTS = Path(__file__).resolve().parents[2] / "docs" / "screenshots"


def chromium_path() -> str | None:
    for candidate in CHROMIUM_CANDIDATES:
        if Path(candidate).exists():
            return candidate
    return shutil.which("chromium")


@contextmanager
def serving(app) -> Iterator[str]:  # type: ignore[no-untyped-def]
    """The app served by uvicorn on a free local port in a thread; yields its base URL."""
    import uvicorn

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline:
            raise RuntimeError("uvicorn did not start within 20 s")
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)


@dataclass
class Visit:
    """What a page did: console errors, failed requests (any off-host request fails), a screenshot."""

    errors: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    offsite: list[str] = field(default_factory=list)
    screenshot: bytes = b""
    drawn: str | None = None


@contextmanager
def browser() -> Iterator[object]:
    """A Playwright Chromium (Debian's, never a downloaded one) with a fresh profile."""
    from playwright.sync_api import sync_playwright

    path = chromium_path()
    if path is None:
        raise RuntimeError("no chromium; install it with: apt-get install -y chromium")
    with tempfile.TemporaryDirectory() as profile, sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            profile,
            executable_path=path,
            headless=True,
            args=CHROMIUM_ARGS,
            viewport={"width": 1280, "height": 800},
        )
        try:
            yield context
        finally:
            context.close()


def visit(context, url: str, *, ready: str, setup=None) -> Visit:  # type: ignore[no-untyped-def]
    """Open the URL, run setup(page) if given, wait for the CSS selector `ready`, take a screenshot."""
    seen = Visit()
    page = context.new_page()
    host = url.split("/")[2]
    page.on("console", lambda m: seen.errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: seen.errors.append(str(e)))
    page.on("requestfailed", lambda r: seen.failed.append(r.url))
    page.on("request", lambda r: None if r.url.split("/")[2] == host else seen.offsite.append(r.url))
    # Nothing may come from off this host: the pages must work with no network.
    page.route(lambda u: u.split("/")[2] != host, lambda route: route.abort())
    page.goto(url)
    if setup is not None:
        setup(page)
    page.wait_for_selector(ready, timeout=60_000)
    page.wait_for_timeout(500)
    seen.drawn = page.evaluate("document.body.dataset.drawn || null")
    seen.screenshot = page.screenshot()
    page.close()
    return seen


def ink_fraction(png: bytes) -> float:
    """The fraction of pixels of a PNG that are not (near) white."""
    import io

    import numpy as np
    from PIL import Image

    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)
    return float(np.mean(np.any(pixels < 235, axis=2)))
