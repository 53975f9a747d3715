"""The live tracking-error charts draw lines: read through the page in real headless
Chromium, both from uPlot's own data and scales and from the pixels of each series'
stroke colour inside the plot area, for a page opened before any data and for one
opened mid-run.

Why both readings: the bug these tests pin down (issue 13) left the data on the page
(104 rows) while uPlot's x scale was NaN, so the chart drew its axes and no line. A
check of the data alone would have passed; the x scale and the pixels do not.
"""

from __future__ import annotations

import pathlib
import re
import time

import pytest
from helpers import wait_until

from gcs.adapters.viewer.charts import LATERAL_RGB, LONGITUDINAL_RGB, X_RGB, Y_RGB, Z_RGB

pytestmark = pytest.mark.timeout(240)

# Title -> the series whose lines must show (the yaw series is a thin grey dash).
EXPECTED = {
    "UGV": {"lateral": LATERAL_RGB, "longitudinal": LONGITUDINAL_RGB},
    "UAV uav1": {"x": X_RGB, "y": Y_RGB, "z": Z_RGB},
}
MIN_ROWS = 10  # 1 s of history at the charts' 10 Hz
MIN_PIXELS = 40  # a 2 px line across a few dozen pixels of a ~250 px wide plot


def test_charts_draw_on_a_page_opened_before_any_data(page, tools):
    """A synthetic run: the page connects before the first frame, sees the take-off
    (no errors yet: NaN), then the cooperative phase, and must draw every series."""
    viewer, station, _cfg = tools.start_viewer()
    feeder = None
    try:
        tools.open_viewer_page(page, viewer.url)
        # Nothing to draw yet, and the check says so: it can fail.
        assert tools.charts_drawn(page, EXPECTED, min_rows=1, min_pixels=1) is not None
        feeder = tools.FrameFeeder(viewer, station).start()
        time.sleep(1.5)  # take-off frames: only NaN errors reach the viewer
        state = tools.chart_state(page)
        assert all(c["finite_rows"] == 0 for c in state.values()), state
        feeder.phase = "cooperative"
        tools.wait_charts_drawn(page, EXPECTED, 15.0, "lines in both charts of the page opened before any data",
                                min_rows=MIN_ROWS, min_pixels=MIN_PIXELS)  # fmt: skip
        assert page.js_errors == []
    finally:
        if feeder is not None:
            feeder.stop()
        viewer.close()


def _slow_config(tmp_path: pathlib.Path) -> pathlib.Path:
    """The default config with the UGV's planned speed at 0.12 m/s (0.3 by default): a
    longer cooperative phase (about 27 s instead of 12 s), so a second page has time
    to load in it on a loaded machine (page loads took 6 to 15 s here)."""
    text = (pathlib.Path(__file__).resolve().parents[2] / "config" / "default.toml").read_text()
    head, sep, rest = text.partition("[trajectory]")
    assert sep, "config/default.toml has no [trajectory] table"
    rest, n = re.subn(r"(?m)^speed_max_mps = [0-9.]+", "speed_max_mps = 0.12", rest, count=1)
    assert n == 1, "no trajectory.speed_max_mps in config/default.toml"
    out = tmp_path / "slow.toml"
    out.write_text(head + sep + rest)
    return out


def test_real_run_charts_draw_for_pages_opened_at_start_and_mid_run(tmp_path, browser, tools):
    """`tandem run --viewer-port P`: the page is served on P; a page opened before the
    mission starts and one opened during the cooperative phase both draw lines in
    both charts while the run goes on."""
    port = tools.free_tcp_port()
    first = second = None
    t_start = time.monotonic()

    def mark(what: str) -> None:  # the timeline, printed (shown with -s or on failure)
        print(f"{time.monotonic() - t_start:6.1f} s  {what}", flush=True)

    with tools.TandemRun(tmp_path / "run", port=port, config=_slow_config(tmp_path)) as run:
        url = run.wait_url()
        assert url == f"http://127.0.0.1:{port}", url
        try:
            first = browser.new_page()
            tools.open_viewer_page(first, url)
            opened_in = tools.page_phase(first)
            mark(f"first page open: {opened_in}")
            assert "cooperative" not in opened_in, f"the first page opened too late: {opened_in}"
            wait_until(lambda: "cooperative" in tools.page_phase(first), 120, "the cooperative phase", period_s=0.25)
            mark("cooperative on the first page")
            tools.wait_charts_drawn(first, EXPECTED, 15.0, "lines in both charts of the page opened at the start",
                                    min_rows=MIN_ROWS, min_pixels=MIN_PIXELS)  # fmt: skip
            mark("lines on the first page")
            # It keeps receiving: the newest row moves on (the cooperative phase is on).
            t0 = tools.chart_state(first)["UGV"]["t_last"]
            time.sleep(1.5)
            assert tools.chart_state(first)["UGV"]["t_last"] > t0 + 0.5

            opened_at = tools.page_phase(first)
            assert "cooperative" in opened_at, f"the second page would open too late: {opened_at}"
            second = browser.new_page()
            tools.open_viewer_page(second, url)
            mark(f"second page open ({opened_at} when it started loading)")
            # 30 s, not 15: each poll is a page.evaluate, which waits for the new page's
            # main thread, busy drawing its first frames of the 3-D scene in software.
            # Under two CPU burners one poll took 5.8 s; in a CI run (two workers) the
            # page drew nothing for 15 s. The charts keep 30 s of history, so lines seen
            # after the cooperative phase still come from the rows it sent.
            tools.wait_charts_drawn(second, EXPECTED, 30.0, "lines in both charts of the page opened mid-run",
                                    min_rows=MIN_ROWS, min_pixels=MIN_PIXELS)  # fmt: skip
            mark(f"lines on the second page, {tools.page_phase(second)}")
            # Mid-run: the run is still going.
            assert run.alive(), run.output()
            for name, p in (("first", first), ("second", second)):  # kept for a look
                p.screenshot(path=str(tmp_path / f"{name}.png"))
        finally:
            for p in (first, second):
                if p is not None:
                    p.close()
