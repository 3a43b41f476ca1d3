"""The 3D view's resolution: fixed (``pixel_ratio``) or chosen by each page (``min_fps``).

The page's choice runs in the browser (:data:`ADAPT_JS`); the server sends it once and
writes the View panel's note saying which resolution applies (:func:`resolution_text`).
"""

from __future__ import annotations

from viewer.monitor.config import LOW_PIXEL_RATIO, MonitorConfig

UPSCALE_CSS = "canvas { image-rendering: pixelated; }"  # how the page scales canvases up (see install_resolution_policy)
ADAPT_WARMUP_MS = 3000.0  # the page's first seconds (meshes uploaded, panels built) are not judged
ADAPT_WINDOW_MS = 3000.0  # the frame rate is judged over this span
# The page's own choice of resolution (see MonitorConfig.min_fps), run in each browser
# (viser's RunJavascriptMessage). It counts requestAnimationFrame callbacks: a browser
# draws them at the display's rate (60/s) unless its main thread is saturated, which
# in software WebGL the continuously redrawn 3D view does (bench/bench_monitor.py: 7 3D
# frames/s at the browser's own resolution). Below min_fps it sets viser's fixedDpr (its
# dev-settings store, as the ?fixedDpr= option does) and says so in the View panel.
# A gap over 500 ms (a hidden tab) restarts the window.
ADAPT_JS = """(() => {
  if (window.__servotwinAdapt) return;
  const low = %(low)s, minFps = %(min_fps)s, warmup = %(warmup)s, span = %(span)s;
  const state = window.__servotwinAdapt = {fps: null, ratio: null};
  const settings = () => window.__viserTestpoints && window.__viserTestpoints.devSettings;
  let first = null, start = null, last = null, frames = 0;
  const tick = (now) => {
    const store = settings();
    if (store && store.get().fixedDpr !== null) { state.ratio = store.get().fixedDpr; return; }  // fixed: keep it
    if (first === null) first = now;
    if (last !== null && now - last > 500) { start = null; }
    last = now;
    if (now - first < warmup) { requestAnimationFrame(tick); return; }
    if (start === null) { start = now; frames = 0; }
    frames += 1;
    if (now - start >= span) {
      state.fps = 1000 * frames / (now - start);
      if (store && state.fps < minFps) {
        store.set({fixedDpr: low});
        state.ratio = low;
        const css = document.createElement("style");
        css.textContent = "%(upscale)s";
        document.head.appendChild(css);
        const note = document.getElementById("servotwin-resolution");
        if (note) note.textContent = `3D view at ${low} x resolution: this page drew ${state.fps.toFixed(0)} frames/s ` +
          `at the browser's own (below ${minFps}). Sharp always: start the monitor with --min-fps 0.`;
        return;
      }
      start = now; frames = 0;
    }
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
})();"""


def resolution_text(config: MonitorConfig) -> str:
    """What resolution the 3D view is drawn at, and how to change it (the page's script
    replaces it when it lowers the resolution)."""
    ratio, low = config.pixel_ratio, f"{LOW_PIXEL_RATIO:g}"
    if ratio is not None:
        return (f"3D view at {ratio:g} x resolution (--pixel-ratio {ratio:g}: fast in software WebGL, coarse). "
                "Sharp on a GPU: start the monitor without --pixel-ratio.")
    if config.min_fps > 0:
        return (f"3D view at the browser's own resolution; it drops to {low} x if this page draws fewer than "
                f"{config.min_fps:g} frames/s (no GPU). Fixed: --pixel-ratio {low}, or --min-fps 0 for sharp always.")
    return f"3D view at the browser's own resolution (--min-fps 0). Slow (no GPU)? Start with --pixel-ratio {low}."


def add_resolution_note(gui, config: MonitorConfig):
    """The View panel's note on the resolution (the element :data:`ADAPT_JS` rewrites); returns its handle."""
    return gui.add_html(f'<div id="servotwin-resolution" style="font-size:0.85em;opacity:0.8">'
                        f"{resolution_text(config)}</div>")


def install_resolution_policy(gui, config: MonitorConfig) -> None:
    """Make every page draw the 3D view at the configured resolution.

    A fixed ``pixel_ratio`` below 1 gets nearest-neighbour upscaling: the low-resolution
    3D view is scaled up to its CSS size by the browser's compositor on every frame;
    without a GPU that runs on the CPU, and nearest-neighbour scaling took 3.0 ms per
    frame against 6.4 ms bilinear (Chromium trace, viz DrawFrame CPU time): crisp blocks
    instead of blur, half the cost. Without ``pixel_ratio`` and with ``min_fps`` > 0 each
    page runs :data:`ADAPT_JS` (queued, so pages that connect later get it too).
    """
    if config.pixel_ratio is not None and config.pixel_ratio < 1.0:
        gui.add_html(f"<style>{UPSCALE_CSS}</style>", order=-1)
    if config.pixel_ratio is None and config.min_fps > 0:
        from viser import _messages  # viser has no public call for a page script (its plotly setup uses this)

        source = ADAPT_JS % {"low": f"{LOW_PIXEL_RATIO:g}", "min_fps": f"{config.min_fps:g}", "upscale": UPSCALE_CSS,
                             "warmup": f"{ADAPT_WARMUP_MS:g}", "span": f"{ADAPT_WINDOW_MS:g}"}  # fmt: skip
        gui._websock_interface.queue_message(_messages.RunJavascriptMessage(source=source))  # kept for late pages
