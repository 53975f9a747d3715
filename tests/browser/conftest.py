"""Browser-tier fixtures: Debian's headless Chromium driven by Playwright, a real
Viser server on loopback, and a thread feeding it frames of a synthetic run.

Playwright is used only as a driver: it launches ``/usr/bin/chromium`` (Debian's
package) and never downloads a browser of its own. Every browser, page, server and
thread is closed by a finalizer, also when a test fails.

Reusable outside pytest: :func:`capture_screenshot` saves a PNG of any running
viewer, e.g. ``python tests/browser/conftest.py http://127.0.0.1:8080 docs/viewer.png``;
``python tests/browser/conftest.py --demo docs/viewer.png`` starts a viewer fed by
:class:`FrameFeeder` first (a synthetic mid-run frame); ``--run docs/viewer.png``
captures a real `tandem run` mid-way, on a page opened at its start (how the docs
image is made).
"""

from __future__ import annotations

import io
import math
import pathlib
import shutil
import sys
import tempfile
import threading
import time
import types
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from helpers import wait_until

CHROMIUM = "/usr/bin/chromium"
# What works on this kind of machine (closed network, root, no GPU): see the env notes.
CHROMIUM_ARGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)
VIEWPORT = {"width": 1280, "height": 800}
PAGE_TIMEOUT_MS = 20_000


# --- Chromium through Playwright --------------------------------------------------


def chromium_executable() -> str:
    """Path of Debian's Chromium; a clear failure (never a skip) when it is missing."""
    path = CHROMIUM if pathlib.Path(CHROMIUM).exists() else shutil.which("chromium")
    if not path:
        pytest.fail(
            f"Chromium not found at {CHROMIUM}: the browser tests need Debian's package "
            "(apt-get install -y chromium)",
            pytrace=False,
        )
    return path


def _sync_playwright() -> Any:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.fail("playwright is not installed: pip install -e '.[test]' (the test extra has it)", pytrace=False)
    return sync_playwright


def launch_context(pw: Any, user_data_dir: pathlib.Path | str, *, viewport: dict[str, int] = VIEWPORT) -> Any:
    """A Chromium browser context with its own fresh profile directory."""
    return pw.chromium.launch_persistent_context(
        str(user_data_dir),
        executable_path=chromium_executable(),
        headless=True,
        args=list(CHROMIUM_ARGS),
        viewport=viewport,
    )


def open_viewer_page(page: Any, url: str, *, timeout_ms: int = PAGE_TIMEOUT_MS) -> None:
    """Load the viewer and wait until the websocket has delivered the panel (the phase
    text only arrives over it); hide the software-WebGL notice so it covers nothing."""
    page.goto(url, timeout=timeout_ms)
    page.get_by_text("Phase:").first.wait_for(timeout=timeout_ms)
    page.locator("canvas").first.wait_for(timeout=timeout_ms)
    dismiss_notifications(page)


def dismiss_notifications(page: Any) -> None:
    """Hide viser's toasts (e.g. "Software WebGL rendering detected": no GPU here),
    now and later, without waiting for their animations."""
    page.add_style_tag(content=".mantine-Notification-root { display: none !important; }")


def screenshot_array(page: Any) -> np.ndarray:
    """The page as an (H, W, 3) uint8 RGB array."""
    from PIL import Image  # matplotlib's own dependency, so always present

    return np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"))


def capture_screenshot(
    url: str,
    out_path: str | pathlib.Path,
    *,
    width: int = 1600,
    height: int = 1000,
    settle_s: float = 3.0,
    driver: Any = None,
) -> pathlib.Path:
    """Save a PNG of a running viewer (the docs image; reusable with a real run).

    ``driver``: a started Playwright to reuse (inside pytest, the session's); by
    default one is started and stopped here. The browser gets a fresh profile.
    """
    out = pathlib.Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="tandem-chromium-") as profile:
        pw = driver if driver is not None else _sync_playwright()().start()
        try:
            ctx = launch_context(pw, profile, viewport={"width": width, "height": height})
            try:
                page = ctx.new_page()
                open_viewer_page(page, url)
                time.sleep(settle_s)
                page.screenshot(path=str(out))
            finally:
                ctx.close()
        finally:
            if driver is None:
                pw.stop()
    return out


@pytest.fixture(scope="session")
def playwright_driver() -> Iterator[Any]:
    chromium_executable()
    pw = _sync_playwright()().start()
    try:
        yield pw
    finally:
        pw.stop()


@pytest.fixture(scope="session")
def browser(playwright_driver: Any, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """One Chromium for the session, with a fresh --user-data-dir."""
    ctx = launch_context(playwright_driver, tmp_path_factory.mktemp("chromium-profile"))
    try:
        yield ctx
    finally:
        ctx.close()


def _new_page(browser: Any) -> Any:
    p = browser.new_page()
    errors: list[str] = []
    p.on("pageerror", lambda exc: errors.append(str(exc)))
    p.js_errors = errors  # JavaScript errors on the page, for the tests to check
    return p


@pytest.fixture
def page(browser: Any) -> Iterator[Any]:
    """A new tab of its own for one test."""
    p = _new_page(browser)
    try:
        yield p
    finally:
        p.close()


def wait_first_render(page: Any) -> None:
    """Block until the page has drawn a frame of the 3D scene. Software WebGL compiles
    its shaders on the first frame (seconds here); a screenshot waits for a frame."""
    page.screenshot()


# --- a viewer fed by a synthetic run ----------------------------------------------


class FrameFeeder:
    """Feeds a viewer frames of a synthetic run at ``rate_hz``: the UGV drives back and
    forth along the station's planned path at ``speed_mps``, the UAV flies 1 m above,
    just behind it, with yaw = UGV heading. ``phase`` is set by the test (the frames
    carry whatever it is); errors are finite only in the cooperative phase."""

    def __init__(self, viewer: Any, station: Any, *, rate_hz: float = 100.0, speed_mps: float = 0.6) -> None:
        from gcs.adapters.viewer import ViewerFrame

        self._Frame = ViewerFrame
        self.viewer = viewer
        self.uav_names = list(station.followers)
        self.ugv_name = station.ugv_name
        self.x = np.asarray(station.path.x_m, dtype=float)
        self.y = np.asarray(station.path.y_m, dtype=float)
        seg = np.hypot(np.diff(self.x), np.diff(self.y))
        self.s = np.concatenate([[0.0], np.cumsum(seg)])
        self.rate_hz = rate_hz
        self.speed_mps = speed_mps
        self.phase = "takeoff"
        self.paused = False
        """While True, no frames reach the viewer (it keeps showing the last one)."""
        self.frames = 0
        self.last: Any = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="frame-feeder", daemon=True)

    def start(self) -> FrameFeeder:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    def pose_at(self, t_s: float) -> tuple[float, float, float]:
        length = self.s[-1]
        d = (self.speed_mps * t_s) % (2.0 * length)
        s = d if d <= length else 2.0 * length - d
        forward = d <= length
        x, y = float(np.interp(s, self.s, self.x)), float(np.interp(s, self.s, self.y))
        i = min(int(np.searchsorted(self.s, s)), len(self.s) - 1)
        i = max(i, 1)
        yaw = math.atan2(self.y[i] - self.y[i - 1], self.x[i] - self.x[i - 1]) + (0.0 if forward else math.pi)
        return x, y, yaw

    def frame_at(self, t_s: float) -> Any:
        x, y, yaw = self.pose_at(t_s)
        coop = self.phase == "cooperative"
        nan = math.nan
        uavs, formation, raw, errors, mav = {}, {}, {self.ugv_name: (x + 0.002, y - 0.001, 0.1)}, {}, {}
        for k, name in enumerate(self.uav_names):
            back = 0.3 + 0.4 * k
            ux, uy = x - back * math.cos(yaw), y - back * math.sin(yaw)
            roll = 0.06 * math.sin(2.0 * t_s)
            q = (math.cos(yaw / 2) * math.cos(roll / 2), math.sin(roll / 2) * math.cos(yaw / 2),
                 math.sin(roll / 2) * math.sin(yaw / 2), math.sin(yaw / 2) * math.cos(roll / 2))  # fmt: skip
            uavs[name] = ((ux, uy, 1.0), q)
            formation[name] = (ux + 0.02 * math.sin(t_s), uy, 1.0) if self.phase in ("join", "cooperative", "stop") else None
            raw[name] = (ux + 0.003, uy - 0.002, 1.0)
            errors[name] = (
                {"x_m": 0.03 * math.sin(1.3 * t_s), "y_m": 0.02 * math.cos(t_s), "z_m": 0.01 * math.sin(0.5 * t_s),
                 "yaw_deg": 2.0 * math.sin(0.8 * t_s)}  # fmt: skip
                if coop
                else {"x_m": nan, "y_m": nan, "z_m": nan, "yaw_deg": nan}
            )
            mav[name] = {"heartbeat_age_s": 0.3, "link_quality": 0.99, "mode": "OFFBOARD", "armed": True}
        errors["ugv_lateral_m"] = 0.02 * math.sin(t_s) if coop else nan
        errors["ugv_longitudinal_m"] = 0.015 * math.cos(0.7 * t_s) if coop else nan
        i_ahead = min(int(np.searchsorted(self.s, np.interp(x, self.x, self.s))) + 30, len(self.x) - 1)
        return self._Frame(
            t_s=t_s,
            phase=self.phase,
            ugv=(x, y, yaw),
            uavs=uavs,
            raw_mocap=raw,
            formation=formation,
            lookahead=(float(self.x[i_ahead]), float(self.y[i_ahead])) if coop else None,
            errors=errors,
            health={
                "mocap": {b: {"rate_hz": 120.0, "age_ms": 8.5} for b in raw},
                "mavlink": mav,
                "ugv_alive": True,
                "loop": {"cycle_p99_us": 350.0, "jitter_p99_us": 120.0},
            },
            metrics={
                "ugv": {"lateral_max_m": 0.02, "lateral_rms_m": 0.014, "longitudinal_max_m": 0.015, "longitudinal_rms_m": 0.01},
                "uav": {"x_max_m": 0.03, "y_max_m": 0.02, "z_max_m": 0.01, "xy_rms_m": 0.025, "yaw_max_deg": 2.0,
                        "roll_max_deg": 3.4, "pitch_max_deg": 1.2},  # fmt: skip
            }
            if coop
            else {},
        )

    def _run(self) -> None:
        t0 = time.monotonic()
        period = 1.0 / self.rate_hz
        next_t = t0
        while not self._stop.is_set():
            if not self.paused:
                f = self.frame_at(time.monotonic() - t0)
                self.viewer.update(f)
                self.last = f
                self.frames += 1
            next_t += period
            self._stop.wait(max(0.0, next_t - time.monotonic()))


def start_viewer(overrides: dict[str, Any] | None = None) -> tuple[Any, Any, Any]:
    """(viewer, station, config) on 127.0.0.1 with a free port."""
    from gcs.config import load_config
    from gcs.core.station import Station
    from gcs.adapters.viewer import Viewer

    cfg = load_config(overrides=overrides)
    station = Station(cfg)
    return Viewer(cfg, station, host="127.0.0.1", port=0), station, cfg


@pytest.fixture(scope="module")
def live() -> Iterator[tuple[Any, FrameFeeder]]:
    """A running viewer and the feeder driving it; both stopped at module end."""
    viewer, station, _cfg = start_viewer()
    feeder = None
    try:
        feeder = FrameFeeder(viewer, station).start()
        yield viewer, feeder
    finally:
        if feeder is not None:
            feeder.stop()
        viewer.close()


@pytest.fixture(scope="class")
def live_page(browser: Any, live: tuple[Any, FrameFeeder]) -> Iterator[Any]:
    """One tab on the live viewer, loaded and rendered once for a class of tests that
    look and click (a page load with its first software-rendered frame costs seconds),
    and closed after them so it does not compete with later pages for the CPU."""
    viewer, _feeder = live
    p = _new_page(browser)
    try:
        open_viewer_page(p, viewer.url)
        wait_first_render(p)
        yield p
    finally:
        p.close()


def click_center(page: Any, locator: Any) -> None:
    """A real mouse click at the middle of an element, without Playwright's wait for
    the page to hold still (the panel keeps updating; software-rendered frames are slow)."""
    box = locator.bounding_box()
    assert box is not None, f"{locator} is not on the page"
    page.mouse.click(box["x"] + 0.5 * box["width"], box["y"] + 0.5 * box["height"])


# --- screen geometry --------------------------------------------------------------


def _rotation_wxyz(q: tuple[float, float, float, float]) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def project_to_pixels(camera: dict[str, Any], points_world: np.ndarray, width: int, height: int) -> np.ndarray:
    """World ENU points -> (u, v) pixels for a viser client camera (OpenCV frame:
    x right, y down, z forward; vertical field of view)."""
    r = _rotation_wxyz(camera["wxyz"])  # world <- camera
    p_cam = (np.asarray(points_world, dtype=float) - np.asarray(camera["position"])) @ r
    f = 0.5 * height / math.tan(0.5 * camera["fov_rad"])
    u = 0.5 * width + f * p_cam[:, 0] / p_cam[:, 2]
    v = 0.5 * height + f * p_cam[:, 1] / p_cam[:, 2]
    return np.stack([u, v], axis=1)


def region_array(page: Any, locator: Any) -> np.ndarray:
    """The part of the page an element covers, as (H, W, 3) uint8 RGB. Crops a page
    screenshot rather than waiting for the element to hold still (the panel's text
    keeps updating)."""
    from PIL import Image

    locator.evaluate("e => e.scrollIntoView({block: 'nearest'})")
    box = locator.bounding_box()
    if box is None:
        return np.zeros((0, 0, 3), dtype=np.uint8)
    return np.asarray(Image.open(io.BytesIO(page.screenshot(clip=box))).convert("RGB"))


def colour_pixels(img: np.ndarray, rgb: tuple[int, int, int], *, tol: int = 40) -> int:
    """Pixels within ``tol`` (per channel) of a colour, e.g. a chart series' stroke."""
    return int((np.abs(img.astype(int) - np.asarray(rgb)).max(axis=2) <= tol).sum())


# --- the live charts, read through the page ----------------------------------------

_CHARTS_JS = """() => {
  const reg = (window.__viserTestpoints || {}).uplots || {};
  return Object.values(reg).map(({chart}) => ({
    title: chart.root.querySelector('.u-title')?.textContent ?? '',
    rows: chart.data[0].length,
    finite_rows: chart.data[0].filter((_, i) => chart.data.every(col => Number.isFinite(col[i]))).length,
    x_min: chart.scales.x.min, x_max: chart.scales.x.max,
    t_last: chart.data[0].length ? chart.data[0][chart.data[0].length - 1] : null,
  }));
}"""


def chart_state(page: Any) -> dict[str, dict[str, Any]]:
    """Title -> what uPlot itself holds for each chart on the page: ``rows`` (all),
    ``finite_rows`` (every series finite), the x scale's ``x_min``/``x_max`` (None
    or NaN when the scale is broken) and ``t_last``. Read from viser's own test hook
    (``window.__viserTestpoints.uplots``, registered by its uPlot component)."""
    return {c["title"]: c for c in page.evaluate(_CHARTS_JS)}


_LINE_PIXELS_JS = """([title, colours, tol]) => {
  const reg = (window.__viserTestpoints || {}).uplots || {};
  const hit = Object.values(reg).find(({chart}) => chart.root.querySelector('.u-title')?.textContent === title);
  if (!hit) return null;
  const u = hit.chart;
  const {left, top, width, height} = u.bbox;  // the plot area, in canvas pixels
  if (!(width > 0 && height > 0)) return {};
  const px = u.ctx.getImageData(Math.round(left), Math.round(top), Math.round(width), Math.round(height)).data;
  const out = {};
  for (const [name, [r, g, b]] of Object.entries(colours)) {
    let n = 0;
    for (let i = 0; i < px.length; i += 4) {
      if (px[i + 3] > 128 && Math.abs(px[i] - r) <= tol && Math.abs(px[i + 1] - g) <= tol && Math.abs(px[i + 2] - b) <= tol) n++;
    }
    out[name] = n;
  }
  return out;
}"""


def chart_line_pixels(page: Any, title: str, colours: dict[str, tuple[int, int, int]], *, tol: int = 50) -> dict[str, int] | None:
    """Series name -> pixels of its stroke colour in the plot area of the chart titled
    ``title`` (uPlot's ``bbox``: inside the axes, so neither tick labels nor the
    legend's colour boxes), read from the chart's own canvas (``getImageData``: the
    drawn pixels, without waiting for a software-rendered frame of the 3-D scene as a
    screenshot would). None when there is no such chart."""
    return page.evaluate(_LINE_PIXELS_JS, [title, {k: list(v) for k, v in colours.items()}, tol])


def charts_drawn(page: Any, expected: dict[str, dict[str, tuple[int, int, int]]], *, min_rows: int, min_pixels: int) -> str | None:
    """None when every chart in ``expected`` (title -> series colours) holds at least
    ``min_rows`` finite rows, has a finite x scale, and shows each series' colour on at
    least ``min_pixels`` pixels of its plot area; else what is missing (for a poll)."""
    state = chart_state(page)
    for title, colours in expected.items():
        c = state.get(title)
        if c is None:
            return f"no chart {title!r} on the page (have {sorted(state)})"
        if c["finite_rows"] < min_rows:
            return f"chart {title!r}: {c['finite_rows']} finite rows < {min_rows}"
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in (c["x_min"], c["x_max"])):
            return f"chart {title!r}: x scale {c['x_min']}..{c['x_max']} (a broken scale draws no line)"
        px = chart_line_pixels(page, title, colours) or {}
        low = {k: v for k, v in px.items() if v < min_pixels}
        if low:
            return f"chart {title!r}: too few line pixels {low} (all: {px})"
    return None


def wait_charts_drawn(page: Any, expected: dict[str, dict[str, tuple[int, int, int]]], timeout_s: float, what: str, *,
                      min_rows: int, min_pixels: int) -> None:  # fmt: skip
    """Poll :func:`charts_drawn` until it is None; on time-out the test fails with the
    last thing it found missing (the chart, rows, x scale or pixels: different faults)."""
    last: list[str | None] = [None]

    def drawn() -> bool:
        last[0] = charts_drawn(page, expected, min_rows=min_rows, min_pixels=min_pixels)
        return last[0] is None

    if not wait_until(drawn, timeout_s):
        raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}; last seen: {last[0]}")


# --- a real `tandem run` ---------------------------------------------------------


def free_tcp_port() -> int:
    """A port nothing listens on right now (127.0.0.1)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_viewer_url(out_dir: pathlib.Path) -> str | None:
    """The viewer URL a `tandem run` printed into its GCS log, once it has."""
    log = out_dir / "logs" / "gcs.log"
    if not log.exists():
        return None
    for line in log.read_text().splitlines():
        if line.startswith("viewer: "):
            return line.split(" ", 1)[1].strip()
    return None


class TandemRun:
    """``tandem run --viewer-port PORT`` as a subprocess in its own session, for a
    ``with`` block; on exit it gets SIGINT (the CLI's safe stop), then SIGKILL if it
    does not end, so no process outlives the test."""

    def __init__(self, out_dir: pathlib.Path, *, port: int, config: pathlib.Path | None = None,
                 duration_s: float = 150.0) -> None:  # fmt: skip
        self.out_dir = out_dir
        self.port = port
        self.args = [sys.executable, "-m", "gcs.cli", "run", "--out", str(out_dir), "--duration", str(duration_s),
                     "--viewer-port", str(port)]  # fmt: skip
        if config is not None:
            self.args += ["--config", str(config)]
        self.proc: Any = None

    def __enter__(self) -> TandemRun:
        import subprocess

        # Its console output goes to a file, not a pipe: nobody reads a pipe while the
        # test runs, and a full one would stall the run.
        self.out_dir.parent.mkdir(parents=True, exist_ok=True)
        self._console = open(self.out_dir.parent / f"{self.out_dir.name}.console.txt", "w+")  # noqa: SIM115
        self.proc = subprocess.Popen(self.args, stdout=self._console, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True, cwd=pathlib.Path(__file__).resolve().parents[2])  # fmt: skip
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def wait_url(self, timeout_s: float = 60.0) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            url = run_viewer_url(self.out_dir)
            if url:
                return url
            if not self.alive():
                raise AssertionError(f"tandem run ended before serving the viewer:\n{self.output()}")
            time.sleep(0.1)
        raise AssertionError(f"tandem run printed no viewer URL within {timeout_s:g} s")

    def output(self) -> str:
        """The end of what the run printed so far (for failure messages)."""
        if self.proc is None:
            return ""
        self._console.flush()
        self._console.seek(0)
        return self._console.read()[-3000:]

    def __exit__(self, *exc: object) -> None:
        import os
        import signal
        import subprocess

        if self.proc is None:
            return
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        # The vehicles run in the same session: none may outlive the run.
        end = time.monotonic() + 10.0
        while True:
            try:
                os.killpg(self.proc.pid, 0)
            except ProcessLookupError:
                break
            if time.monotonic() > end:
                os.killpg(self.proc.pid, signal.SIGKILL)
                break
            time.sleep(0.1)
        self._console.close()


def page_phase(page: Any) -> str:
    return page.get_by_text("Phase:").first.inner_text()


@pytest.fixture(scope="session")
def tools() -> types.SimpleNamespace:
    """This module's helpers for the tests (a test module cannot import a conftest)."""
    return types.SimpleNamespace(
        FrameFeeder=FrameFeeder,
        start_viewer=start_viewer,
        open_viewer_page=open_viewer_page,
        screenshot_array=screenshot_array,
        project_to_pixels=project_to_pixels,
        region_array=region_array,
        colour_pixels=colour_pixels,
        capture_screenshot=capture_screenshot,
        click_center=click_center,
        wait_first_render=wait_first_render,
        chart_state=chart_state,
        chart_line_pixels=chart_line_pixels,
        charts_drawn=charts_drawn,
        wait_charts_drawn=wait_charts_drawn,
        free_tcp_port=free_tcp_port,
        TandemRun=TandemRun,
        page_phase=page_phase,
    )


# --- command line: the docs screenshot --------------------------------------------


def _capture_real_run(out_png: pathlib.Path, *, coop_s: float = 7.0) -> pathlib.Path:
    """The docs image from a real `tandem run` (default config): a page opened before
    the mission starts, captured ``coop_s`` seconds into the cooperative phase."""
    from playwright.sync_api import sync_playwright

    out_png.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="tandem-docs-") as tmp:
        with TandemRun(pathlib.Path(tmp) / "run", port=free_tcp_port()) as run, sync_playwright() as pw:
            url = run.wait_url()
            ctx = launch_context(pw, pathlib.Path(tmp) / "profile", viewport={"width": 1600, "height": 1000})
            try:
                page = ctx.new_page()
                open_viewer_page(page, url)
                end = time.monotonic() + 120.0
                while "cooperative" not in page_phase(page):
                    if time.monotonic() > end or not run.alive():
                        raise RuntimeError(f"no cooperative phase on the page: {page_phase(page)}")
                    time.sleep(0.25)
                time.sleep(coop_s)
                page.screenshot(path=str(out_png))
            finally:
                ctx.close()
    return out_png


def _main(argv: list[str]) -> int:
    if len(argv) == 2 and argv[0] == "--demo":
        viewer, station, _ = start_viewer()
        feeder = FrameFeeder(viewer, station, speed_mps=0.3).start()
        try:
            time.sleep(3.0)
            feeder.phase = "cooperative"
            time.sleep(9.0)
            print(capture_screenshot(viewer.url, argv[1], settle_s=2.0))
        finally:
            feeder.stop()
            viewer.close()
        return 0
    if len(argv) == 2 and argv[0] == "--run":
        print(_capture_real_run(pathlib.Path(argv[1])))
        return 0
    if len(argv) == 2:
        print(capture_screenshot(argv[0], argv[1]))
        return 0
    print("usage: conftest.py URL OUT.png | conftest.py --demo OUT.png | conftest.py --run OUT.png", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
