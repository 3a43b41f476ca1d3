"""Tests of viewer.monitor.app (the Monitor): serving, the resolution note, and the page in
a real headless Chromium.

The browser tests start the monitor in-process on a free port, load the page in Debian's
Chromium (tests/viewer/browser.py), and check what a person would see: the three.js
canvas, the arm drawn (pixels change when the server hides it), controls that reach the
server, the replayed joint angle in the browser's scene graph, no console errors, no
request to another host, and a free port after shutdown."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import numpy as np
import pytest

from tests.viewer import browser
from tests.viewer.monitor.common import TEST_RATE_HZ, port_is_free, q4_exact
from twin.errors import ParameterError
from viewer.monitor import (
    PLOT_CLOCK_LABEL,
    LOW_PIXEL_RATIO,
    Monitor,
    MonitorConfig,
    PortInUseError,
    build_monitor,
    recording_from_columns,
)
from viewer.monitor.plots import LivePlots


def test_viser_moving_to_another_port_is_detected(monkeypatch):
    """Without our own probe viser silently takes the next port: the monitor refuses that."""
    import viewer.monitor.app as monitor_app

    monkeypatch.setattr(monitor_app, "check_port_free", lambda host, port: None)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        rec = recording_from_columns(np.arange(3.0), {"vel": np.zeros(3), "i_q": np.zeros(3)}, {}, title="x")
        with pytest.raises(PortInUseError, match="viser moved to"):
            Monitor(MonitorConfig(port=port), rec).start()
    assert port_is_free(port + 1)  # the server viser opened on the next port was stopped again


def test_monitor_is_sharp_by_default_and_says_so(replay_log):
    """No fixedDpr in the URL by default (the browser's own resolution); the low-resolution
    mode is asked for, carried in the URL, and the page names the one in use."""
    for ratio, option in ((None, ""), (0.3, "?fixedDpr=0.3")):
        monitor = build_monitor(MonitorConfig(port=0, rate_hz=TEST_RATE_HZ, pixel_ratio=ratio), replay=str(replay_log))
        monitor.start()
        try:
            assert monitor.url == f"http://127.0.0.1:{monitor.port}/{option}"
            text = monitor.resolution_html.content
            if ratio is None:
                assert "browser's own resolution; it drops to 0.3 x if this page draws fewer than 20 frames/s" in text
            else:
                assert "0.3 x resolution" in text and "without --pixel-ratio" in text
        finally:
            monitor.stop()
    assert MonitorConfig().pixel_ratio is None
    with pytest.raises(ParameterError, match="min_fps"):
        MonitorConfig(min_fps=-1.0)


CANVAS_WIDTHS = "() => { const c = window.__viserMutable.canvas; return [c.width, c.getBoundingClientRect().width]; }"


def _canvas(image: np.ndarray) -> np.ndarray:
    """The 3D view left of the control panel (the panel's plots are excluded)."""
    return image[:, :600]


@pytest.mark.browser
@pytest.mark.slow
def test_replay_in_browser_draws_the_logged_motion(chromium, replay_log):
    import models
    from scipy.spatial.transform import Rotation

    urdf = models.load_urdf()
    sent = []

    def send(progress) -> str:  # stands in for the twin loop's gain update (not written yet)
        progress(1.0, "sent")
        sent.append(time.monotonic())
        return "gains sent"

    # The low-resolution mode (the pixel counts below are for it).
    config = MonitorConfig(port=0, rate_hz=TEST_RATE_HZ, allow_update=True, pixel_ratio=LOW_PIXEL_RATIO)
    monitor = build_monitor(config, replay=str(replay_log), urdf=urdf)
    monitor.actions["send"] = send
    monitor.start()
    port = monitor.port
    try:
        assert monitor.url.endswith(f"/?fixedDpr={LOW_PIXEL_RATIO:g}")
        page, record = browser.open_page(chromium, monitor.url)
        joint4_node = monitor.arm.node_names["joint_4"]
        browser.wait_for_node(page, joint4_node)
        # viser read the option: the WebGL canvas is drawn at pixel_ratio x its CSS size.
        width, css_width = page.evaluate(CANVAS_WIDTHS)
        assert width == pytest.approx(LOW_PIXEL_RATIO * css_width, abs=1.0)  # rounded to whole pixels

        # A control in the browser reaches the server: Pause stops the replay clock.
        page.get_by_role("button", name="Pause").click()
        assert browser.wait_until(lambda: not monitor.playback.playing)

        # Seek to a chosen time; the server poses joint 4 as the log says there.
        t_star = 1.2345
        monitor.playback.seek(t_star)
        assert browser.wait_until(lambda: abs(monitor.current_time - t_star) < 1e-12)
        time.sleep(3.0 / monitor.config.rate_hz)
        # Linear interpolation between 1 ms samples of 0.8 sin(pi t): error <= dt^2/8 max|q''|
        # = 1e-6/8 * 0.8 pi^2 ~ 1e-6 rad.
        assert monitor.arm.q[3] == pytest.approx(q4_exact(t_star), abs=2e-6)

        # The browser's scene node of link_4 has the joint's rotation: origin x Rot(axis, q).
        joint = urdf.joint_map["joint_4"]
        expected = Rotation.from_matrix(joint.origin[:3, :3]) * Rotation.from_rotvec(np.asarray(joint.axis) * q4_exact(t_star))
        x, y, z, w = expected.as_quat()
        expected_wxyz = np.array([w, x, y, z])

        def browser_matches() -> bool:
            got = browser.node_local_wxyz(page, joint4_node)
            return min(np.abs(got - expected_wxyz).max(), np.abs(got + expected_wxyz).max()) < 1e-5

        # three.js holds float64 quaternions from float32/float64 wire data; 1e-5 covers
        # float32 rounding (6e-8) of the message and the 2e-6 rad interpolation error.
        assert browser.wait_until(browser_matches, timeout_s=10), browser.node_local_wxyz(page, joint4_node)

        # The arm is drawn: hiding it (server side) changes many pixels of the 3D view.
        shown = _canvas(browser.screenshot(page))
        shown_again = _canvas(browser.screenshot(page))
        still = browser.changed_pixels(shown, shown_again)
        monitor.arm.visible = False
        monitor.ghost.visible = False
        hidden = _canvas(browser.screenshot(page, settle_s=1.0))
        gone = browser.changed_pixels(shown, hidden)
        # The arm covers several % of the 600x720 view; a paused scene is static (few pixels).
        assert gone > 5000 and still < 500, (gone, still)
        Path("/tmp/servotwin-monitor-replay.png").write_bytes(page.screenshot())
        monitor.arm.visible = True
        # ... and moving it changes them too: seek to where q4 differs by 1.3 rad. Axis 4
        # rolls the (nearly round) forearm, so only the wrist and flange change: ~1000 px.
        monitor.playback.seek(0.5)
        moved = _canvas(browser.screenshot(page, settle_s=1.0))
        assert browser.changed_pixels(shown, moved) > 300

        # Sending gains (allowed here) asks first, in a modal; Cancel sends nothing.
        assert not monitor.send_button.disabled
        page.get_by_role("button", name="Send gains").click()
        page.get_by_text("Send gains to the physical controller?").wait_for(timeout=20000)
        page.get_by_role("button", name="Cancel").click()
        assert browser.wait_until(lambda: "cancelled" in monitor.status_md.content)
        assert sent == []
        page.get_by_role("button", name="Send gains").click()
        page.get_by_role("button", name="Send", exact=True).click()
        assert browser.wait_until(lambda: len(sent) == 1 and "done" in monitor.status_md.content, timeout_s=20)

        assert record.console_errors() == []
        assert record.outside_requests() == []
        page.close()
    finally:
        monitor.stop()
    assert port_is_free(port)


@pytest.mark.browser
@pytest.mark.slow
def test_live_demo_in_browser_plots_and_obeys_controls(chromium):
    monitor = build_monitor(MonitorConfig(port=0, rate_hz=TEST_RATE_HZ, min_fps=0.0))  # the browser's own, never lowered
    monitor.start()
    port = monitor.port
    try:
        assert "fixedDpr" not in monitor.url  # sharp by default
        page, record = browser.open_page(chromium, monitor.url)
        browser.wait_for_node(page, monitor.arm.node_names["joint_4"])
        # The browser's own resolution: devicePixelRatio x the CSS size, which viser's
        # adaptive resolution lowers to 0.75 x while frames are slow (as in software WebGL).
        width, css_width = page.evaluate(CANVAS_WIDTHS)
        dpr = page.evaluate("() => window.devicePixelRatio")
        assert 0.75 * dpr * css_width - 1.0 <= width <= dpr * css_width + 1.0  # whole pixels
        page.get_by_text("3D view at the browser's own resolution (--min-fps 0)").wait_for(timeout=20000)  # says which
        # The newest absolute sample time: the last point of the hidden clock series.
        last_x = ("(u) => { const r = window.__viserTestpoints && window.__viserTestpoints.uplots"
                  " && window.__viserTestpoints.uplots[u]; if (!r) return null;"
                  " const d = r.chart.data[r.chart.data.length - 1]; return d.length ? d[d.length - 1] : null; }")  # fmt: skip

        def newest_plotted() -> float | None:  # the chart may be rebuilt (new uuid) as its range grows
            return page.evaluate(last_x, monitor.speed_plot._impl.uuid)

        assert browser.wait_until(lambda: newest_plotted() is not None, timeout_s=30)
        first = newest_plotted()
        # The live plot in the browser moves on with the simulation (by 0.5 s of data).
        assert browser.wait_until(lambda: (newest_plotted() or 0.0) > first + 0.5, timeout_s=30)

        # Clicking the "Physical arm" checkbox in the page hides the arm on the server.
        page.get_by_label("Physical arm").click()
        assert browser.wait_until(lambda: monitor.show_arm.value is False and not monitor.arm.visible)
        # Sending gains is disabled without --allow-update.
        assert monitor.send_button.disabled
        Path("/tmp/servotwin-monitor-live.png").write_bytes(page.screenshot())
        assert record.console_errors() == []
        assert record.outside_requests() == []
        page.close()
    finally:
        monitor.stop()
    assert port_is_free(port)


@pytest.mark.browser
@pytest.mark.slow
def test_page_lowers_its_resolution_below_min_fps_and_says_so(chromium):
    """A page drawing fewer frames/s than min_fps switches its 3D view to LOW_PIXEL_RATIO
    and says so. min_fps 1000: no browser draws that many, so the switch must happen
    (in ~ADAPT_WARMUP_MS + ADAPT_WINDOW_MS); that it does not happen at min_fps 0 is
    the live test above (the canvas stays at the browser's own size)."""
    monitor = build_monitor(MonitorConfig(port=0, rate_hz=TEST_RATE_HZ, min_fps=1000.0))
    monitor.start()
    try:
        page, record = browser.open_page(chromium, monitor.url)
        browser.wait_for_node(page, monitor.arm.node_names["joint_4"])
        page.get_by_text(f"3D view at {LOW_PIXEL_RATIO:g} x resolution: this page drew").wait_for(timeout=30000)
        state = page.evaluate("() => window.__servotwinAdapt")
        assert state["ratio"] == LOW_PIXEL_RATIO and state["fps"] < 1000.0, state
        width, css_width = page.evaluate(CANVAS_WIDTHS)
        assert browser.wait_until(lambda: abs(page.evaluate(CANVAS_WIDTHS)[0] - LOW_PIXEL_RATIO * css_width) <= 1.0)
        assert record.console_errors() == []
        page.close()
    finally:
        monitor.stop()


PAGE_LOADS = 6  # the bug hit ~1 load in 4: six clean loads would occur by chance with p = 0.75^6 = 0.18 each run


@pytest.mark.browser
@pytest.mark.slow
def test_live_plots_draw_lines_on_every_page_load(chromium):
    """Each chart's x scale is the fixed [-window, 0], holds its data, and its canvas shows
    the line colours, on every one of several page loads (the bug fixed in issue 14: ~1 load in 4 froze
    the x axis over a span before the data and drew nothing). At the default 40 Hz, as a
    person gets it: at 10 Hz the old chart seldom showed the bug (0 of 8 loads; at 40 Hz
    1 of 10, its x scale on a 1 s span 6 s before the data, 0 line pixels)."""
    monitor = build_monitor(MonitorConfig(port=0))
    monitor.start()
    window = monitor.config.window_s
    effort = monitor.recording.effort_name
    colours = {title.format(effort=effort): [line[2] for line in lines] for title, _, lines in LivePlots.PLOTS}
    try:
        for load in range(PAGE_LOADS):
            page, record = browser.open_page(chromium, monitor.url)

            def states() -> list[dict | None]:
                handles = [plot[0] for plot in monitor.plots]  # the render thread may rebuild the charts
                assert len(handles) == len(colours)  # the demo has every series
                return [browser.chart_state(page, h._impl.uuid, colours[h.title]) for h in handles]

            def drawn(state: dict | None) -> bool:
                return bool(state and state["n"] >= 2 and all(count > 0 for count in state["pixels"]))

            assert browser.wait_until(lambda: all(drawn(s) for s in states()), timeout_s=30), (load, states())
            for state in states():
                # The x scale is exactly the configured range (set as numbers, no rounding).
                assert (state["x_min"], state["x_max"]) == (-window, 0.0), (load, state)
                # The data lie inside it: the newest sample is at x = 0 (live: the newest
                # row is the shown instant), the oldest no more than the window before
                # (1e-9 s: rounding of t - t_now at t ~ 10 s is ~1e-15 s).
                assert -window - 1e-9 <= state["data_min"] < state["data_max"] == 0.0, (load, state)
                for s in state["series"]:
                    if s["label"] == PLOT_CLOCK_LABEL:
                        assert not s["show"]  # the clock series is data only
                        continue
                    i0, i1 = s["idxs"]
                    # uPlot draws the points i0..i1: the whole window is in view.
                    assert (i0, i1) == (0, s["n"] - 1), (load, s)
                # A 2 px line across the ~300 px wide plot covers several hundred pixels of
                # its colour; 100 leaves room for antialiasing, dashes and overlap of the
                # physical and twin lines (the legend's colour markers are not on the canvas).
                assert all(count > 100 for count in state["pixels"]), (load, state)
            assert record.console_errors() == [], load
            page.close()
    finally:
        monitor.stop()
