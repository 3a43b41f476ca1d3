"""Benchmark: browser update rate and sample-to-browser latency of the monitor's live plots.

Runs the monitor on its built-in live simulation, opens it in headless Chromium
(tests/viewer/browser.py) and wraps the speed chart's ``uPlot.setData`` in the page: each
call records the browser's clock (``Date.now()``) and the newest sample time in the data
(the last point of the chart's hidden clock series, ``viewer.monitor.PLOT_CLOCK_LABEL``:
the x axis itself is time relative to the shown instant).
The simulation computes sample t when the wall clock reaches ``time_origin + t``, so

    latency = browser time of setData - (time_origin + newest t)      [ms]

covers the whole path: simulation thread -> recording -> render thread (rate_hz) ->
viser's message window -> websocket -> browser decode -> React -> uPlot. Browser and
server share this machine's clock. The update rate is the number of setData calls that
brought a newer sample, per second of wall time.

Baseline, side by side in the same process: a bare viser server with one uPlot of the
same size, pushing freshly stamped samples at the same rate (no arm, no simulation):
the transport floor. The ratio says what the monitor adds on top.

Where the page's main thread goes: every requestAnimationFrame callback is timed
(three.js scene traversal, WebGL calls) and long tasks (> 50 ms) are summed. With
``--disable-gpu`` Chromium composites in software, so each 3D frame is read back from
SwiftShader on the main thread (``GLES2::ReadPixels`` in a Chromium trace: it waits for
SwiftShader to finish the frame), outside any script: long tasks, not rAF time. viser
draws frames for 250 ms after each pose update, so above ~4 Hz of poses the 3D view
redraws continuously, as fast as the machine lets it; and a plot update that arrives
while a pose waits in the page's queue is applied only at the next 3D frame. So the
cheaper a 3D frame, the more often the plots can be drawn. ``draw_costs`` times each
WebGL draw call of a frame (a 1-pixel readPixels before and after forces SwiftShader to
finish it): the arm meshes' triangles, not pixels, were most of a frame.

Rows: the monitor in its low-resolution mode for software WebGL (``--pixel-ratio``,
default :data:`viewer.monitor.LOW_PIXEL_RATIO`; every other option its default); the
monitor at the browser's own resolution, kept there (``min_fps=0``: what a page gets by
default until it measures its frame rate, see ``MonitorConfig.min_fps``); with all
defaults, measured once the page has judged its frame rate (and, here, lowered its
resolution); the monitor as this benchmark found it before the
display meshes (pixel ratio 0.35, full meshes, poses at 20 Hz through ViserUrdf's
update_cfg sent right after the plots, and a render thread that slept a full period after
each frame's work: ``BEFORE``); and with both arms hidden (no 3D frames).

Targets (issue 7): >= 30 Hz, <= 100 ms. WebGL runs in software (SwiftShader) on a
shared 2-core machine here: figures are noisy; the load average is printed beside them.

Usage: PYTHONPATH=. python bench/bench_monitor.py [--seconds 10] [--rate 40] [--scene-rate 12] [--pixel-ratio 0.3]
       [--mesh-tolerance 4] [--no-draw-costs]
"""

from __future__ import annotations

import argparse
import os
import threading
import time

import numpy as np

from tests.viewer import browser

HOOK = """([title, clock]) => {
  window.__benchUpdates = [];
  const wrap = () => {
    const reg = (window.__viserTestpoints && window.__viserTestpoints.uplots) || {};
    for (const entry of Object.values(reg)) {
      const chart = entry.chart;
      const t = chart.root.querySelector(".u-title");
      if (chart.__benchWrapped || !t || t.textContent !== title) continue;
      const k = chart.series.findIndex((s) => s.label === clock);
      const setData = chart.setData.bind(chart);
      chart.setData = (data, resetScales) => {
        const x = data[k >= 0 ? k : 0];  // the baseline chart's x is the absolute time
        if (x.length) window.__benchUpdates.push([Date.now(), x[x.length - 1]]);
        return setData(data, resetScales);
      };
      chart.__benchWrapped = true;
    }
  };
  wrap();
  setInterval(wrap, 50);  // a chart may be rebuilt (its y range grew): wrap the new one too
}"""


MAIN_THREAD_HOOK = """() => {
  window.__benchFrames = [];
  window.__benchLong = [];
  const raf = window.requestAnimationFrame.bind(window);
  window.requestAnimationFrame = (cb) => raf((ts) => {
    const t0 = performance.now(), wall = Date.now();
    try { cb(ts); } finally { window.__benchFrames.push([wall, performance.now() - t0]); }
  });
  new PerformanceObserver((list) => {
    for (const e of list.getEntries()) window.__benchLong.push(e.duration);
  }).observe({ entryTypes: ["longtask"] });
}"""


def measure(page, title: str, seconds: float, origin: float) -> dict:
    """Install the hooks on the chart titled ``title``, wait ``seconds``.

    Returns:
        rate_hz, p50_ms / p95_ms / max_ms (latency), n (fresh updates), frames_hz (3D
        frames), raf_ms (median rAF callback), long_pct (long-task time / wall time [%]),
        drawn_hz: 3D frames that showed a newer sample than the frame before (a chart
        updated twice between two frames is drawn once; NaN without continuous 3D frames,
        where the charts are drawn by frames of their own).
    """
    from viewer.monitor import PLOT_CLOCK_LABEL

    page.evaluate(HOOK, [title, PLOT_CLOCK_LABEL])
    page.evaluate(MAIN_THREAD_HOOK)
    time.sleep(seconds)
    updates = np.asarray(page.evaluate("() => window.__benchUpdates"), dtype=float).reshape(-1, 2)
    frames = np.asarray(page.evaluate("() => window.__benchFrames"), dtype=float).reshape(-1, 2)
    long_ms = float(np.sum(page.evaluate("() => window.__benchLong")))
    thread = {"frames_hz": len(frames) / seconds, "raf_ms": float(np.median(frames[:, 1])) if len(frames) else float("nan"),
              "long_pct": 100.0 * long_ms / (seconds * 1000.0), "drawn_hz": float("nan")}  # fmt: skip
    if len(updates) < 2:
        return {"rate_hz": 0.0, "p50_ms": float("nan"), "p95_ms": float("nan"), "max_ms": float("nan"), "n": len(updates), **thread}
    fresh = np.concatenate(([True], np.diff(updates[:, 1]) > 0))  # setData with a newer sample
    updates = updates[fresh]
    latency_ms = updates[:, 0] - (origin + updates[:, 1]) * 1000.0
    span_s = (updates[-1, 0] - updates[0, 0]) / 1000.0
    if thread["frames_hz"] > 5.0:  # the 3D view redraws continuously: every page frame runs its rAF
        between = np.searchsorted(frames[:, 0], updates[:, 0], side="left")  # the frame that shows each update
        thread["drawn_hz"] = len(np.unique(between[between < len(frames)])) / seconds
    return {
        "rate_hz": (len(updates) - 1) / span_s if span_s > 0 else 0.0,
        "p50_ms": float(np.percentile(latency_ms, 50)),
        "p95_ms": float(np.percentile(latency_ms, 95)),
        "max_ms": float(latency_ms.max()),
        "n": len(updates),
        **thread,
    }


BEFORE = {"pixel_ratio": 0.35, "mesh_tolerance_m": None, "scene_rate_hz": 20.0}  # + period_after_work_loop


def period_after_work_loop(self) -> None:
    """The render loop the monitor had before (for the ``before`` row): poses sent right
    after the plots, and one full period slept after each frame's work, so every late
    wake-up stretched the period."""
    period = 1.0 / self.config.rate_hz
    last = time.monotonic()
    slow_every = max(1, int(round(self.config.rate_hz / 5.0)))
    pose_every = max(1, int(round(self.config.rate_hz / min(self.config.scene_rate_hz, self.config.rate_hz))))
    while not self._stop.is_set():
        now = time.monotonic()
        wall_dt, last = now - last, now
        k = self.frames_sent
        self.render(wall_dt, slow=(k % slow_every == 0), poses=(k % pose_every == 0))
        self._stop.wait(max(0.0, period - (time.monotonic() - now)))


def run_monitor(context, seconds: float, rate_hz: float, *, hide_arms: bool = False, render_loop=None,
                **config) -> tuple[dict, float]:
    """The monitor on its live simulation (``config``: MonitorConfig fields; ``render_loop``:
    another render-thread function, e.g. :func:`period_after_work_loop`); figures, server frames/s."""
    import types

    from viewer.monitor import MonitorConfig, build_monitor

    monitor = build_monitor(MonitorConfig(port=0, rate_hz=rate_hz, **config))
    if render_loop is not None:
        monitor._render_loop = types.MethodType(render_loop, monitor)
    monitor.start()
    if render_loop is period_after_work_loop:  # the before row: poses through ViserUrdf.update_cfg, as then
        monitor.arm._joints = monitor.ghost._joints = None
    if hide_arms:  # what a person gets by unticking both arms: no 3D frames to draw
        monitor.show_arm.value = False
        monitor.show_ghost.value = False
    try:
        page, record = browser.open_page(context, monitor.url)
        browser.wait_for_node(page, monitor.arm.node_names["joint_4"])
        if monitor.config.pixel_ratio is None and monitor.config.min_fps > 0:  # measure after the page's choice
            browser.wait_until(lambda: (page.evaluate("() => window.__servotwinAdapt") or {}).get("fps") is not None,
                               timeout_s=30)
            print(f"the page's choice: {page.evaluate('() => window.__servotwinAdapt')}")
        time.sleep(2.0)  # let the first backlog drain
        t0 = time.perf_counter()
        frames0 = monitor.frames_sent
        figures = measure(page, "Axis-4 speed", seconds, monitor.recording.time_origin)
        server_hz = (monitor.frames_sent - frames0) / (time.perf_counter() - t0)
        if record.console_errors():
            print("console errors:", record.console_errors())
        page.close()
    finally:
        monitor.stop()
    return figures, server_hz


def run_baseline(context, seconds: float, rate_hz: float) -> dict:
    """Bare viser + one uPlot of MAX_PLOT_POINTS x 4 series, freshly stamped samples."""
    import viser
    import viser.uplot as uplot

    from viewer.monitor import MAX_PLOT_POINTS

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    n = MAX_PLOT_POINTS
    origin = time.time()
    zeros = np.zeros(n)
    plot = server.gui.add_uplot(data=(zeros, zeros, zeros, zeros), series=tuple(uplot.Series(label=f"s{k}") for k in range(4)),
                                title="baseline", scales={"x": {"time": False}}, aspect=1.6)  # fmt: skip
    stop = threading.Event()

    def push() -> None:
        while not stop.is_set():
            now = time.time() - origin
            t = now - np.linspace(5.0, 0.0, n)
            y = np.sin(t)
            plot.data = (t, y, 0.9 * y, 1.1 * y)
            stop.wait(1.0 / rate_hz)

    pusher = threading.Thread(target=push, daemon=True)
    pusher.start()
    try:
        page, _ = browser.open_page(context, f"http://127.0.0.1:{server.get_port()}/")
        time.sleep(2.0)
        figures = measure(page, "baseline", seconds, origin)
        page.close()
    finally:
        stop.set()
        pusher.join()
        server.stop()
    return figures


DRAW_TIMER = """(() => {
  // Time each WebGL draw call: a 1-pixel readPixels waits until SwiftShader has finished
  // everything queued, so (sync, t0, sync, t1, draw, sync, t2) gives the draw's cost as
  // (t2 - t1) - (t1 - t0) (the second term: what a bare sync costs).
  const P = WebGL2RenderingContext.prototype, px = new Uint8Array(4), read = P.readPixels;
  const sync = (gl) => read.call(gl, 0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
  for (const fn of ["drawElements", "drawArrays"]) {
    const draw = P[fn];
    P[fn] = function (...args) {
      if (!window.__draws) return draw.apply(this, args);
      sync(this); const t0 = performance.now(); sync(this); const t1 = performance.now();
      const out = draw.apply(this, args); sync(this); const t2 = performance.now();
      window.__draws.push([window.__frame, fn === "drawElements" ? args[1] : args[2], (t2 - t1) - (t1 - t0)]);
      return out;
    };
  }
  window.__frame = 0;
  const raf = window.requestAnimationFrame.bind(window);
  window.requestAnimationFrame = (cb) => raf((ts) => { window.__frame++; cb(ts); });
})()"""


def draw_costs(context, seconds: float = 3.0, **config) -> dict:
    """Where a 3D frame of the monitor goes in software WebGL (``config``: MonitorConfig fields).

    Returns:
        frame_ms (median sum of a frame's draw calls), meshes_ms (the arm and ghost meshes),
        quads_ms (viser's background and the floor grid: 2 triangles each, pixel-bound),
        triangles (per frame), frames (measured) [ms, -].
    """
    from viewer.monitor import MonitorConfig, build_monitor

    monitor = build_monitor(MonitorConfig(port=0, **config)).start()
    try:
        page, _ = browser.open_page(context, monitor.url, init_script=DRAW_TIMER)
        browser.wait_for_node(page, monitor.arm.node_names["joint_4"])
        time.sleep(1.0)
        page.evaluate("() => { window.__draws = []; }")
        time.sleep(seconds)
        draws = np.asarray(page.evaluate("() => { const d = window.__draws; window.__draws = null; return d; }"), dtype=float)
        page.close()
    finally:
        monitor.stop()
    frames = [draws[draws[:, 0] == f] for f in np.unique(draws[:, 0])]
    n_draws = max({len(f) for f in frames}, key=[len(f) for f in frames].count)  # the usual frame
    frames = [f for f in frames if len(f) == n_draws]
    quad = lambda f: f[:, 1] <= 6  # noqa: E731  (index count of a 2-triangle quad)
    return {"frame_ms": float(np.median([f[:, 2].sum() for f in frames])),
            "meshes_ms": float(np.median([f[~quad(f), 2].sum() for f in frames])),
            "quads_ms": float(np.median([f[quad(f), 2].sum() for f in frames])),
            "triangles": int(frames[0][~quad(frames[0]), 1].sum() // 3), "frames": len(frames)}  # fmt: skip


def render_cost_ms(repeats: int = 200) -> float:
    """Server-side cost of one monitor frame (poses of both arms + plots) [ms]."""
    from viewer.monitor import DemoArmSimulation, Monitor, MonitorConfig, Recording

    rec = Recording(title="bench", live=True)
    sim = DemoArmSimulation(rec)
    rec.append(sim.step_rows(6000))
    monitor = Monitor(MonitorConfig(port=0, rate_hz=1.0), rec).start()
    try:
        spent = 0.0
        for k in range(repeats):
            rec.append(sim.step_rows(25))  # 25 ms of new samples per frame (not timed)
            t0 = time.perf_counter()
            monitor.render(0.025)
            spent += time.perf_counter() - t0
        return spent / repeats * 1000.0
    finally:
        monitor.stop()


def main() -> None:
    from viewer.monitor import LOW_PIXEL_RATIO, MonitorConfig

    defaults = MonitorConfig()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--rate", type=float, default=defaults.rate_hz, help="monitor rate_hz (plots)")
    parser.add_argument("--scene-rate", type=float, default=defaults.scene_rate_hz, help="monitor scene_rate_hz (arm poses)")
    parser.add_argument("--pixel-ratio", type=float, default=LOW_PIXEL_RATIO,
                        help=f"monitor pixel_ratio (3D view) of the first row (default {LOW_PIXEL_RATIO:g}, the "
                             "low-resolution mode; 0: the browser's own)")
    parser.add_argument("--mesh-tolerance", type=float, default=1000.0 * defaults.mesh_tolerance_m,
                        help="monitor mesh_tolerance_m [mm] (0: full meshes)")
    parser.add_argument("--no-draw-costs", action="store_true", help="skip the per-draw-call timing of a 3D frame")
    args = parser.parse_args()
    config = {"scene_rate_hz": args.scene_rate, "pixel_ratio": args.pixel_ratio or None,
              "mesh_tolerance_m": args.mesh_tolerance / 1000.0 or None}  # fmt: skip
    print(f"load average before: {os.getloadavg()[0]:.2f} (2 cores shared; figures are noisy)")
    print(f"server-side frame cost (poses + plots, no browser): {render_cost_ms():.2f} ms")
    with browser.chromium() as context:
        base = run_baseline(context, args.seconds, args.rate)
        mon, server_hz = run_monitor(context, args.seconds, args.rate, **config)
        own, _ = run_monitor(context, args.seconds, args.rate, min_fps=0.0)
        adaptive, _ = run_monitor(context, args.seconds, defaults.rate_hz)
        before, before_server_hz = run_monitor(context, args.seconds, args.rate, render_loop=period_after_work_loop, **BEFORE)
        hidden, _ = run_monitor(context, args.seconds, args.rate, hide_arms=True, **config)
        costs = None if args.no_draw_costs else (draw_costs(context, **config), draw_costs(context, **BEFORE))
    print(f"{'':48s} {'rate [Hz]':>9s} {'p50 [ms]':>9s} {'p95 [ms]':>9s} {'max [ms]':>9s} {'updates':>7s}"
          f" {'3D fr/s':>7s} {'drawn':>6s} {'rAF [ms]':>8s} {'long [%]':>8s}")  # fmt: skip
    tol = f"{args.mesh_tolerance:g} mm meshes" if config["mesh_tolerance_m"] else "full meshes"
    rows = (("baseline (bare viser uPlot)", base),
            (f"monitor (dpr {args.pixel_ratio or 'own'}, {tol}, poses {args.scene_rate:g} Hz)", mon),
            ("monitor, the browser's own dpr (min_fps 0)", own),
            ("monitor, all defaults (after the page's choice)", adaptive),
            ("before (dpr 0.35, full meshes, 20 Hz, old loop)", before), ("monitor, both arms hidden", hidden))  # fmt: skip
    for name, f in rows:
        print(f"{name:48s} {f['rate_hz']:9.1f} {f['p50_ms']:9.1f} {f['p95_ms']:9.1f} {f['max_ms']:9.1f} {f['n']:7d}"
              f" {f['frames_hz']:7.1f} {f['drawn_hz']:6.1f} {f['raf_ms']:8.1f} {f['long_pct']:8.0f}")  # fmt: skip
    pose_hz = args.rate / max(1, round(args.rate / min(args.scene_rate, args.rate)))  # the render thread's pose_every
    print(f"monitor render thread: {server_hz:.1f} frames/s (before: {before_server_hz:.1f}; target rate {args.rate:g} Hz, "
          f"arm poses at {pose_hz:.3g} Hz)")
    print(f"ratio monitor / baseline: rate {mon['rate_hz'] / max(base['rate_hz'], 1e-9):.2f}, "
          f"p50 latency {mon['p50_ms'] / max(base['p50_ms'], 1e-9):.2f}; monitor / before: rate "
          f"{mon['rate_hz'] / max(before['rate_hz'], 1e-9):.2f}, p95 latency {mon['p95_ms'] / max(before['p95_ms'], 1e-9):.2f}")  # fmt: skip
    if costs is not None:
        for name, c in zip((f"{tol}, dpr {args.pixel_ratio or 'own'}", "full meshes, dpr 0.35 (before)"), costs):
            print(f"3D frame in software WebGL, {name}: {c['frame_ms']:.1f} ms of draw calls (arm + ghost meshes "
                  f"{c['meshes_ms']:.1f} ms for {c['triangles']} triangles, background + floor {c['quads_ms']:.1f} ms; "
                  f"median of {c['frames']} frames)")
    ok = mon["rate_hz"] >= 30.0 and mon["p95_ms"] <= 100.0
    print(f"target >= 30 Hz and p95 <= 100 ms: {'met' if ok else 'NOT met'} (load average after: {os.getloadavg()[0]:.2f})")


if __name__ == "__main__":
    main()
