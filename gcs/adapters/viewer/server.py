"""The Viser server, the page built on it once, and the thread that renders into it."""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from typing import Any

import numpy as np

from gcs.adapters.viewer._util import Ring, yield_gil
from gcs.adapters.viewer.charts import Charts
from gcs.adapters.viewer.controls import Controls, controls_enabled
from gcs.adapters.viewer.frame import ViewerFrame
from gcs.adapters.viewer.panel import (
    PanelText,
    health_markdown,
    metrics_markdown,
    phase_text,
    time_text,
)
from gcs.adapters.viewer.scene import Scene
from gcs.config import Config

_log = logging.getLogger("gcs.adapters.viewer")

# Pushes at lower rates than the 30 Hz render, on staggered ticks, so no single tick
# is long: the viewer shares the GIL with the control loop.
_TRAIL_PUSH_EVERY = 6  # render ticks: 5 Hz at 30 Hz
_CHART_PUSH_EVERY = 6
_HEALTH_PUSH_EVERY = 6
_METRICS_PUSH_EVERY = 15
_REAP_AFTER_S = 0.3


def _cancel_connection_handlers(loop: asyncio.AbstractEventLoop) -> None:
    """Cut the server's remaining connections short (from any thread).

    Browsers open spare TCP connections ahead of need (Chromium's preconnect); the
    websocket server waits its open timeout (10 s) for a request on each before it can
    finish closing, so ``ViserServer.stop()`` would hang that long (and then give up,
    leaving its thread behind). Called a moment after the stop began, once open pages
    have had their close frames, this cancels the handlers still waiting.
    """

    def cancel() -> None:
        for task in asyncio.all_tasks(loop):
            if getattr(task.get_coro(), "__qualname__", "").endswith("conn_handler"):
                task.cancel()

    try:
        loop.call_soon_threadsafe(cancel)
    except RuntimeError:  # the loop has already finished: nothing is left to cut
        pass


class Viewer:
    """The Viser server, its scene and panel, and the thread that renders into them.

    ``update(frame)`` is cheap and never blocks; ``take_requests()`` drains the
    operator's button presses; ``close()`` stops the thread and the server (idempotent;
    also a context manager). ``url`` is where the page is served (the bound port when
    ``port=0`` asked for a free one).
    """

    def __init__(
        self,
        cfg: Config,
        station: Any,
        *,
        host: str | None = None,
        port: int | None = None,
        render_hz: float = 30.0,
    ) -> None:
        import viser  # lazily: the GCS imports this package only with the viewer on

        self.host = cfg.viewer.host if host is None else host
        want_port = cfg.viewer.port if port is None else port
        self.controls_enabled = controls_enabled(cfg.viewer.controls, self.host)
        self._period_s = 1.0 / render_hz
        self._frame: ViewerFrame | None = None
        self._stop = threading.Event()
        self._closed = False
        self._close_lock = threading.Lock()
        self._tick_cpu_ns = Ring(256, 1)
        self._ticks = 0
        self._renders = 0
        self._cpu_total_ns = 0
        self._t_started = time.monotonic()

        self._server = viser.ViserServer(host=self.host, port=want_port, label="tandem GCS", verbose=False)
        try:
            self._build(viser, cfg, station)
        except BaseException:
            self._server.stop()
            raise
        self._thread = threading.Thread(target=self._run, name="tandem-viewer", daemon=True)
        self._thread.start()

    # --- the GCS's side -------------------------------------------------------------

    @property
    def url(self) -> str:
        """``http://host:port`` of the page. The port is the one bound: a free one for
        ``port=0``, and viser moves on to the next free port when the asked one is taken."""
        h = self.host if ":" not in self.host else f"[{self.host.strip('[]')}]"
        return f"http://{h}:{self._server.get_port()}"

    @property
    def port(self) -> int:
        return self._server.get_port()

    @property
    def clients(self) -> int:
        """Browser pages connected right now (over the websocket)."""
        return len(self._server.get_clients())

    def client_cameras(self) -> list[dict[str, Any]]:
        """Each connected page's camera (OpenCV convention: +z looks, -y is up), as
        ``{'position', 'wxyz', 'fov_rad' (vertical), 'aspect'}`` in world ENU."""
        out = []
        for c in self._server.get_clients().values():
            cam = c.camera
            out.append(
                {
                    "position": tuple(float(v) for v in cam.position),
                    "wxyz": tuple(float(v) for v in cam.wxyz),
                    "fov_rad": float(cam.fov),
                    "aspect": float(cam.aspect),
                }
            )
        return out

    def update(self, frame: ViewerFrame) -> None:
        """Hand over the newest frame (a reference swap; the viewer thread renders it)."""
        self._frame = frame

    def take_requests(self) -> list[str]:
        """Operator actions (``'start' | 'land' | 'stop'``) pressed since the last call."""
        return self._controls.take_requests()

    def close(self) -> None:
        """Stop the render thread and the server; safe to call more than once."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        reaper = threading.Timer(_REAP_AFTER_S, _cancel_connection_handlers, args=(self._server.get_event_loop(),))
        reaper.daemon = True
        reaper.start()
        try:
            self._server.stop()
        finally:
            reaper.cancel()
            reaper.join()

    def __enter__(self) -> Viewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stats(self) -> dict[str, float]:
        """The render thread's own cost: ticks rendered, its rate, the CPU time per tick
        (mean and p99, ms) and its share of one core since start."""
        cpu = self._tick_cpu_ns.rows()[:, 0] / 1e6
        wall = max(time.monotonic() - self._t_started, 1e-9)
        return {
            "renders": float(self._renders),
            "render_hz": self._renders / wall,
            "tick_cpu_mean_ms": float(np.mean(cpu)) if len(cpu) else math.nan,
            "tick_cpu_p99_ms": float(np.percentile(cpu, 99)) if len(cpu) else math.nan,
            "cpu_fraction": self._cpu_total_ns / 1e9 / wall,
        }

    # --- building the page once -----------------------------------------------------

    def _build(self, viser: Any, cfg: Config, station: Any) -> None:
        gui = self._server.gui
        gui.configure_theme(control_width="large", dark_mode=False, show_logo=False, show_share_button=False)
        self._scene = Scene(self._server, cfg, station)
        self.lab_bounds_m = self._scene.lab_bounds_m

        # Panel, top to bottom: phase, clock, controls, health, charts, metrics.
        self._text = PanelText()
        text = phase_text(str(station.mission.phase))
        self._text.add("phase", gui.add_markdown(text), text)
        self._text.add("t", gui.add_markdown(time_text(math.nan)), time_text(math.nan))
        self._controls = Controls(gui, enabled=self.controls_enabled, setting=cfg.viewer.controls, host=self.host)
        with gui.add_folder("Link health"):
            self._text.add("health", gui.add_markdown(health_markdown({})), health_markdown({}))
        self._charts = Charts(
            gui, viser.uplot, gui.add_folder("Tracking errors (last 30 s)"), [f.name for f in cfg.team.followers]
        )
        with gui.add_folder("Metrics so far"):
            self._text.add("metrics", gui.add_markdown(metrics_markdown({})), metrics_markdown({}))
        self._last_rendered: ViewerFrame | None = None

    # --- the render thread ----------------------------------------------------------

    def _run(self) -> None:
        next_t = time.monotonic()
        errors = 0
        while not self._stop.is_set():
            c0 = time.thread_time_ns()
            try:
                self._render(self._ticks)
            except Exception:  # noqa: BLE001 - never let a bad frame kill the view
                errors += 1
                if errors <= 3 or errors % 100 == 0:
                    _log.exception("viewer: render failed (%d so far)", errors)
            dt = time.thread_time_ns() - c0
            self._cpu_total_ns += dt
            self._tick_cpu_ns.append((dt,))
            self._ticks += 1
            next_t += self._period_s
            now = time.monotonic()
            if next_t < now - self._period_s:  # fell behind (suspended?): don't burst
                next_t = now
            self._stop.wait(max(0.0, next_t - now))

    def _render(self, tick: int) -> None:
        frame = self._frame
        if frame is None:
            return
        # One atomic block per tick: clients apply the tick's updates together, and
        # viser wakes its event loop once per tick instead of once per message. The
        # yield_gil() calls between the parts let the control loop take the GIL, which
        # it would otherwise wait for until this thread's switch interval (5 ms) ran out.
        with self._server.atomic():
            if frame is not self._last_rendered:
                self._last_rendered = frame
                self._renders += 1
                self._text.set("phase", phase_text(frame.phase))
                for name in frame.uavs:
                    self._charts.ensure_uav(name)
                self._scene.render(frame)
                self._scene.sample_trails(frame)
                self._charts.sample(frame.t_s, frame.errors)
                yield_gil()
            if tick % _TRAIL_PUSH_EVERY == 1 and self._scene.trails_dirty:
                self._scene.push_trails()
            if tick % _CHART_PUSH_EVERY == 3 and self._charts.dirty:
                self._charts.push()
            if tick % _HEALTH_PUSH_EVERY == 2:
                self._text.set("health", health_markdown(frame.health))
                self._text.set("t", time_text(frame.t_s))
            if tick % _METRICS_PUSH_EVERY == 4:
                self._text.set("metrics", metrics_markdown(frame.metrics))
