"""Playwright helpers for the browser tests and the monitor benchmark.

Launches the system's Debian Chromium headless (never ``playwright install``: downloads
fail on this machine) with WebGL on SwiftShader, a fresh profile per browser, every
network request and console message recorded, so a test can prove that the page drew
the scene, that nothing outside 127.0.0.1 / localhost was contacted and that the page
logged no error. The executable is ``SERVOTWIN_CHROMIUM`` (default /usr/bin/chromium,
Debian ``chromium``; :func:`servotwin.doctor.chromium_path`); tests marked ``browser`` are
skipped (failed with CI=true) when it is missing (tests/system.py).
"""

from __future__ import annotations

import contextlib
import io
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from urllib.parse import urlsplit

import numpy as np

from servotwin.doctor import chromium_path

CHROMIUM_ARGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    # WebGL without a GPU: ANGLE on SwiftShader (checked: the page reports
    # "WebGL support: true, renderer: ANGLE (... SwiftShader ...)").
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
)
LOCAL_HOSTS = ("127.0.0.1", "localhost", "[::1]", "::1")


@dataclass
class PageRecord:
    """Everything a page did that a test may want to check."""

    requests: list[str] = field(default_factory=list)
    console: list[tuple[str, str]] = field(default_factory=list)
    page_errors: list[str] = field(default_factory=list)

    def outside_requests(self) -> list[str]:
        """Requests to anything but the loopback host (``data:`` / ``blob:`` are local)."""
        outside = []
        for url in self.requests:
            parts = urlsplit(url)
            if parts.scheme in ("data", "blob", "about"):
                continue
            if parts.hostname not in LOCAL_HOSTS:
                outside.append(url)
        return outside

    def console_errors(self) -> list[str]:
        """Console messages of type ``error`` plus uncaught page exceptions."""
        return [text for kind, text in self.console if kind == "error"] + list(self.page_errors)


@contextlib.contextmanager
def chromium(width: int = 1280, height: int = 800) -> Iterator[object]:
    """A headless Chromium context with a fresh profile (closed and removed on exit)."""
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="servotwin-chromium-") as profile, sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            profile,
            executable_path=chromium_path(),
            headless=True,
            args=list(CHROMIUM_ARGS),
            viewport={"width": width, "height": height},
        )
        try:
            yield context
        finally:
            context.close()


def open_page(context, url: str, *, timeout_s: float = 30.0, init_script: str | None = None):
    """Open ``url`` in a new page that records requests / console; wait for the scene.

    Args:
        init_script: JavaScript run in the page before any of its own (e.g. to wrap
            WebGL calls for timing).

    Returns:
        (page, record): the playwright page, once the three.js canvas exists and viser
        has exposed its scene (``window.__viserMutable.scene``), and its PageRecord.
    """
    record = PageRecord()
    page = context.new_page()
    page.on("request", lambda request: record.requests.append(request.url))
    page.on("console", lambda message: record.console.append((message.type, message.text)))
    page.on("pageerror", lambda error: record.page_errors.append(f"{error}\n{error.stack}"))
    if init_script is not None:
        page.add_init_script(init_script)
    page.goto(url, timeout=timeout_s * 1000)
    page.wait_for_selector("canvas", timeout=timeout_s * 1000)
    page.wait_for_function(
        "() => window.__viserMutable && window.__viserMutable.scene !== null",
        timeout=timeout_s * 1000,
    )
    return page, record


def wait_for_node(page, name: str, timeout_s: float = 20.0) -> None:
    """Wait until the browser's scene holds the viser node ``name``."""
    page.wait_for_function(
        "(name) => !!window.__viserMutable.nodeRefFromName[name]", arg=name, timeout=timeout_s * 1000
    )


def node_local_wxyz(page, name: str) -> np.ndarray:
    """Local rotation (w, x, y, z) of a viser node as three.js holds it in the browser."""
    q = page.evaluate(
        "(name) => { const o = window.__viserMutable.nodeRefFromName[name];"
        " return o ? [o.quaternion.w, o.quaternion.x, o.quaternion.y, o.quaternion.z] : null; }",
        name,
    )
    if q is None:
        raise AssertionError(f"scene node {name!r} not found in the browser")
    return np.asarray(q, dtype=float)


def screenshot(page, settle_s: float = 0.5) -> np.ndarray:
    """RGB screenshot of the page as a uint8 array [height, width, 3]."""
    from PIL import Image

    time.sleep(settle_s)  # let the demand-driven renderer draw the last update
    png = page.screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def changed_pixels(a: np.ndarray, b: np.ndarray, threshold: int = 24) -> int:
    """Pixels whose largest channel difference exceeds ``threshold`` (of 255)."""
    diff = np.abs(a.astype(np.int16) - b.astype(np.int16)).max(axis=2)
    return int((diff > threshold).sum())


def wait_until(predicate, timeout_s: float = 10.0, poll_s: float = 0.05) -> bool:
    """Poll ``predicate()`` until true or the timeout (returns the last value)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value or time.monotonic() > deadline:
            return bool(value)
        time.sleep(poll_s)


CHART_STATE = """([uuid, colours, tol]) => {
  const r = window.__viserTestpoints && window.__viserTestpoints.uplots && window.__viserTestpoints.uplots[uuid];
  if (!r) return null;
  const u = r.chart, xs = u.data[0];
  const series = u.series.slice(1).map((s, k) => ({label: s.label, show: s.show, idxs: s.idxs ? [...s.idxs] : null,
                                                  n: u.data[k + 1] ? u.data[k + 1].length : 0}));
  // a chart just (re)built is not laid out yet: no pixels to read, not drawn yet
  if (!u.ctx.canvas.width || !u.ctx.canvas.height) return null;
  const img = u.ctx.getImageData(0, 0, u.ctx.canvas.width, u.ctx.canvas.height).data;
  const rgb = colours.map((c) => [1, 3, 5].map((i) => parseInt(c.slice(i, i + 2), 16)));
  const pixels = rgb.map(() => 0);
  for (let p = 0; p < img.length; p += 4) {
    rgb.forEach((c, k) => {
      if (Math.abs(img[p] - c[0]) <= tol && Math.abs(img[p + 1] - c[1]) <= tol && Math.abs(img[p + 2] - c[2]) <= tol) pixels[k]++;
    });
  }
  return {x_min: u.scales.x.min, x_max: u.scales.x.max, data_min: xs.length ? xs[0] : null,
          data_max: xs.length ? xs[xs.length - 1] : null, n: xs.length, series, pixels};
}"""


def chart_state(page, uuid: str, colours: list[str], tol: int = 40) -> dict | None:
    """What a uPlot chart of the page holds and draws (None until viser registered it and
    its canvas has a size).

    Returns:
        x_min / x_max (the x scale), data_min / data_max / n (its x data), series (label,
        show, idxs: the data index range uPlot draws, n), pixels: how many canvas pixels
        are within ``tol`` (of 255, each channel) of each ``#rrggbb`` colour in ``colours``.
    """
    return page.evaluate(CHART_STATE, [uuid, list(colours), tol])
