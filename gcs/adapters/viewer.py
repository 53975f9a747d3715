"""Live view of the team in a browser (Viser): the scene, link health, errors, controls.

The GCS's control loop hands the viewer one :class:`ViewerFrame` per cycle with
:meth:`Viewer.update`, which only stores a reference (the newest frame wins), so the
loop never waits on rendering. A viewer thread wakes at ``render_hz`` (30 Hz), reads
the newest frame and moves the scene's existing nodes (positions and quaternions);
nothing is rebuilt per frame. Heavier updates (trails, charts, the health and metrics
text) run at lower rates on staggered ticks, so no single tick is long: the viewer
shares the GIL with the control loop and a long tick would show up as loop jitter.

Scene state, trails and chart history live on the server (viser keeps the scene and
GUI state and replays it to every new client), so a page opened mid-run shows the
current scene and the recent history.

World frame ENU, metres, radians, seconds; viser's scene is z-up and right-handed like
ENU and takes quaternions as ``wxyz`` like the rest of the project, so nothing is
converted here.

Operator controls (Start, Land, Stop) put ``'start' | 'land' | 'stop'`` in a
thread-safe queue that the GCS drains with :meth:`Viewer.take_requests`. They are on
only when the rule of :func:`controls_enabled` says so: with ``controls = "auto"``
only when the page is served on loopback, since anyone who can reach the page can
press them.
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import math
import queue
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from gcs.config import Config

__all__ = [
    "ACTIONS",
    "Viewer",
    "ViewerFrame",
    "controls_enabled",
    "health_markdown",
    "is_loopback_host",
    "metrics_markdown",
    "quadrotor_mesh",
    "yaw_to_wxyz",
]

_log = logging.getLogger(__name__)

ACTIONS: tuple[str, ...] = ("start", "land", "stop")
"""What the operator's buttons put in the request queue."""

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

# Sizes (metres): a Quanser QCar's body and a QDrone-sized X frame.
UGV_BOX_M: Vec3 = (0.4, 0.2, 0.15)
_UAV_ROTOR_RADIUS_M = 0.065
_UAV_ARM_WIDTH_M = 0.02

# Rates (Hz) and windows (s). Trails and charts are sampled by the frames' own clock.
_TRAIL_S = 15.0
_TRAIL_SAMPLE_HZ = 10.0
_CHART_S = 30.0
_CHART_SAMPLE_HZ = 10.0
_TRAIL_PUSH_EVERY = 6  # render ticks: 5 Hz at 30 Hz
_CHART_PUSH_EVERY = 6
_HEALTH_PUSH_EVERY = 6
_METRICS_PUSH_EVERY = 15
_LAB_MARGIN_M = 0.5
_MARKER_POST_M = 0.25
_REAP_AFTER_S = 0.3

_BACKGROUND_RGB = np.array([255.0, 255.0, 255.0])
_UGV_RGB = (214, 69, 65)
_UAV_RGB = (38, 110, 206)
_UAV_FRONT_RGB = (240, 140, 40)
_FORMATION_RGB = (46, 160, 67)
_LOOKAHEAD_RGB = (230, 170, 0)
_PATH_RGB = (80, 80, 80)
_RAW_RGB = (150, 40, 160)


# --- pure helpers ----------------------------------------------------------------


def is_loopback_host(host: str) -> bool:
    """True for a loopback address (127.0.0.0/8, ``::1``) or the name ``localhost``.

    Pure: no name is resolved. Anything else, the wildcard ``0.0.0.0`` and ``""``
    (every interface) included, is not loopback.
    """
    h = host.strip().lower()
    if h.startswith("[") and h.endswith("]"):
        h = h[1:-1]
    if h == "localhost" or h.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def controls_enabled(controls: Literal["auto", "on", "off"] | str, host: str) -> bool:
    """Whether the Start/Land/Stop buttons act: ``on``/``off`` force it, ``auto`` means
    on only when the viewer is bound to loopback (see :func:`is_loopback_host`)."""
    if controls == "on":
        return True
    if controls == "off":
        return False
    if controls == "auto":
        return is_loopback_host(host)
    raise ValueError(f"controls must be 'auto', 'on' or 'off', got {controls!r}")


def yaw_to_wxyz(yaw_rad: float) -> Quat:
    """Rotation about +z (ENU yaw, counter-clockwise from +x) as a ``wxyz`` quaternion."""
    h = 0.5 * yaw_rad
    return (math.cos(h), 0.0, 0.0, math.sin(h))


def _box(center: Vec3, size: Vec3, yaw_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    sx, sy, sz = (0.5 * s for s in size)
    v = np.array(
        [[x, y, z] for z in (-sz, sz) for y in (-sy, sy) for x in (-sx, sx)],
        dtype=np.float64,
    )
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    v = v @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) + np.asarray(center)
    # Vertex index = 4 z + 2 y + x (each 0/1); two triangles per side.
    f = np.array(
        [
            [0, 2, 1], [1, 2, 3],  # bottom
            [4, 5, 6], [5, 7, 6],  # top
            [0, 1, 4], [1, 5, 4],  # -y
            [2, 6, 3], [3, 6, 7],  # +y
            [0, 4, 2], [2, 4, 6],  # -x
            [1, 3, 5], [3, 7, 5],  # +x
        ],
        dtype=np.int32,
    )  # fmt: skip
    return v, f


def _disc(center: Vec3, radius_m: float, thickness_m: float, n: int = 20) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    ring = np.stack([radius_m * np.cos(a), radius_m * np.sin(a), np.zeros(n)], axis=1)
    h = 0.5 * thickness_m
    v = np.concatenate([ring - [0, 0, h], ring + [0, 0, h], [[0, 0, -h], [0, 0, h]]]) + np.asarray(center)
    lo, hi, cb, ct = 0, n, 2 * n, 2 * n + 1
    f = []
    for i in range(n):
        j = (i + 1) % n
        f += [[cb, lo + j, lo + i], [ct, hi + i, hi + j], [lo + i, lo + j, hi + i], [lo + j, hi + j, hi + i]]
    return v, np.array(f, dtype=np.int32)


def _merge(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    verts, faces, base = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + base)
        base += len(v)
    return np.concatenate(verts).astype(np.float32), np.concatenate(faces).astype(np.int32)


def quadrotor_mesh(
    arm_length_m: float, *, rotor_radius_m: float = _UAV_ROTOR_RADIUS_M
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """A simple X-frame quadrotor in its body frame (x forward, y left, z up).

    Returns ``{'frame': (vertices, faces), 'front_rotors': ..., 'rear_rotors': ...}``:
    the cross arms with a centre body, and the four rotor discs at the arm tips split
    front/rear so the heading can be shown by colour. Vertices in metres (float32),
    faces as vertex-index triples (int32).
    """
    a = arm_length_m
    arms = [_box((0.0, 0.0, 0.0), (2.0 * a, _UAV_ARM_WIDTH_M, 0.015), yaw) for yaw in (math.pi / 4, -math.pi / 4)]
    body = _box((0.0, 0.0, 0.0), (0.09, 0.06, 0.04))
    d = a / math.sqrt(2.0)
    z = 0.02
    front = [_disc((d, s * d, z), rotor_radius_m, 0.004) for s in (1.0, -1.0)]
    rear = [_disc((-d, s * d, z), rotor_radius_m, 0.004) for s in (1.0, -1.0)]
    return {"frame": _merge([*arms, body]), "front_rotors": _merge(front), "rear_rotors": _merge(rear)}


def _lab_bounds(xs: np.ndarray, ys: np.ndarray, margin_m: float) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) of the points, grown by a margin, on a 0.5 m grid."""
    def lo(v: float) -> float:
        return math.floor((v - margin_m) * 2.0) / 2.0

    def hi(v: float) -> float:
        return math.ceil((v + margin_m) * 2.0) / 2.0

    return lo(float(np.min(xs))), hi(float(np.max(xs))), lo(float(np.min(ys))), hi(float(np.max(ys)))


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


def _yield() -> None:
    """Let a thread that waits for the GIL (the control loop) run now."""
    time.sleep(0)


class _Ring:
    """Fixed-capacity ring of float64 rows; :meth:`rows` returns them oldest first."""

    def __init__(self, capacity: int, width: int) -> None:
        self._buf = np.full((capacity, width), np.nan)
        self._next = 0
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def append(self, row: tuple[float, ...] | list[float]) -> None:
        self._buf[self._next] = row
        self._next = (self._next + 1) % len(self._buf)
        self._count = min(self._count + 1, len(self._buf))

    def rows(self) -> np.ndarray:
        if self._count < len(self._buf):
            return self._buf[: self._count].copy()
        return np.concatenate((self._buf[self._next :], self._buf[: self._next]))

    def clear(self) -> None:
        self._next = self._count = 0


def _fade_segments(points: np.ndarray, rgb: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Line segments through consecutive points, coloured from faint (oldest) to ``rgb``."""
    segs = np.stack([points[:-1], points[1:]], axis=1).astype(np.float32)
    w = np.linspace(0.1, 1.0, len(points))[:, None]
    cols = (_BACKGROUND_RGB + w * (np.asarray(rgb, dtype=np.float64) - _BACKGROUND_RGB)).astype(np.uint8)
    return segs, np.stack([cols[:-1], cols[1:]], axis=1)


def _fmt(v: Any, spec: str = ".3f") -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, float)):
        return "–" if isinstance(v, float) and not math.isfinite(v) else format(v, spec)
    return "–" if v is None else str(v)


def _flatten(d: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.extend(_flatten(v, f"{key}."))
        else:
            out.append((key, v))
    return out


def health_markdown(health: Mapping[str, Any]) -> str:
    """The link-health panel as markdown (missing keys show as a dash)."""
    lines = ["| mocap body | rate Hz | age ms |", "| --- | ---: | ---: |"]
    for body, h in sorted((health.get("mocap") or {}).items()):
        age = h.get("age_ms")
        warn = " ⚠" if isinstance(age, (int, float)) and age > 100.0 else ""
        lines.append(f"| {body}{warn} | {_fmt(h.get('rate_hz'), '.0f')} | {_fmt(age, '.0f')} |")
    lines += ["", "| UAV | heartbeat s | link | mode | armed |", "| --- | ---: | ---: | --- | --- |"]
    for name, h in sorted((health.get("mavlink") or {}).items()):
        hb = h.get("heartbeat_age_s")
        warn = " ⚠" if isinstance(hb, (int, float)) and hb > 1.5 else ""
        q = h.get("link_quality")
        q_txt = f"{100.0 * q:.0f} %" if isinstance(q, (int, float)) and math.isfinite(q) else _fmt(q)
        lines.append(f"| {name}{warn} | {_fmt(hb, '.2f')} | {q_txt} | {_fmt(h.get('mode'))} | {_fmt(h.get('armed'))} |")
    loop = health.get("loop") or {}
    alive = health.get("ugv_alive")
    lines += [
        "",
        f"UGV alive: **{_fmt(alive) if alive is not None else '–'}**  ",
        f"GCS loop p99: cycle {_fmt(loop.get('cycle_p99_us'), '.0f')} µs, "
        f"jitter {_fmt(loop.get('jitter_p99_us'), '.0f')} µs",
    ]
    return "\n".join(lines)


def metrics_markdown(metrics: Mapping[str, Any]) -> str:
    """The running metrics (nested groups flattened to ``group.key``) as a table."""
    rows = _flatten(metrics)
    if not rows:
        return "*no metrics yet (they start with the cooperative phase)*"
    return "\n".join(["| metric | value |", "| --- | ---: |", *(f"| {k} | {_fmt(v)} |" for k, v in rows)])


# --- the frame the GCS fills -------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ViewerFrame:
    """One snapshot of the team for the viewer; the GCS builds a new one per cycle.

    A plain data carrier: ENU metres, radians, seconds unless a name says otherwise.
    The viewer thread reads it after :meth:`Viewer.update` returns, so the caller must
    not mutate the dicts it put in (build fresh ones each cycle).
    """

    t_s: float
    """Mission clock (s); charts and trails are sampled by it. A clock that goes back
    (a new run) clears the history."""
    phase: str
    """Mission phase name, e.g. ``'cooperative'`` (gcs.core.mission.Phase values)."""
    ugv: tuple[float, float, float] | None = None
    """UGV rear-axle point and heading ``(x_m, y_m, yaw_rad)``; None: not tracked."""
    uavs: Mapping[str, tuple[Vec3, Quat]] = field(default_factory=dict)
    """UAV name -> (position ``(x, y, z)`` m, attitude quaternion ``wxyz``), filtered."""
    raw_mocap: Mapping[str, Vec3] = field(default_factory=dict)
    """Mocap body -> last raw sample position (m), before filtering."""
    formation: Mapping[str, Vec3 | None] = field(default_factory=dict)
    """UAV name -> formation reference position (m, eq. 5); None outside the formation."""
    lookahead: Vec2 | None = None
    """Pure-pursuit target point (m, eq. 22); None when the UGV is not tracking."""
    errors: Mapping[str, Any] = field(default_factory=dict)
    """``'ugv_lateral_m'``, ``'ugv_longitudinal_m'`` (m) and per UAV name
    ``{'x_m', 'y_m', 'z_m', 'yaw_deg'}``; NaN outside the cooperative phase."""
    health: Mapping[str, Any] = field(default_factory=dict)
    """``'mocap'``: body -> ``{'rate_hz', 'age_ms'}``; ``'mavlink'``: UAV name ->
    ``{'heartbeat_age_s', 'link_quality' (0..1), 'mode' (str), 'armed' (bool)}``;
    ``'ugv_alive'``: bool; ``'loop'``: ``{'cycle_p99_us', 'jitter_p99_us'}``."""
    metrics: Mapping[str, Any] = field(default_factory=dict)
    """Running summary, ``{'ugv': {...}, 'uav': {...}}`` with the keys of
    ``tandem.metrics.v1``'s groups (units in the key names)."""


# --- the viewer --------------------------------------------------------------------


@dataclass(slots=True)
class _UavNodes:
    root: Any
    body: Any
    drop: Any
    formation: Any
    chart: Any
    trail: Any
    trail_ring: _Ring
    chart_ring: _Ring
    drop_h: float = 1.0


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
        import viser  # lazily: the GCS imports this module only with the viewer on

        self.host = cfg.viewer.host if host is None else host
        want_port = cfg.viewer.port if port is None else port
        self.controls_enabled = controls_enabled(cfg.viewer.controls, self.host)
        self._period_s = 1.0 / render_hz
        self._requests: queue.SimpleQueue[str] = queue.SimpleQueue()
        self._frame: ViewerFrame | None = None
        self._stop = threading.Event()
        self._closed = False
        self._close_lock = threading.Lock()
        self._tick_cpu_ns = _Ring(256, 1)
        self._ticks = 0
        self._renders = 0
        self._cpu_total_ns = 0
        self._t_started = time.monotonic()

        self._server = viser.ViserServer(host=self.host, port=want_port, label="tandem GCS", verbose=False)
        try:
            self._build(cfg, station)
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
        out: list[str] = []
        while True:
            try:
                out.append(self._requests.get_nowait())
            except queue.Empty:
                return out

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

    def _build(self, cfg: Config, station: Any) -> None:
        import viser

        server = self._server
        scene, gui = server.scene, server.gui
        self._viser = viser
        self._arm_length_m = cfg.uav.airframe.arm_length_m
        self._mesh = quadrotor_mesh(self._arm_length_m)
        self._uav_names_cfg = [f.name for f in cfg.team.followers]

        px = np.asarray(station.path.x_m, dtype=np.float64)
        py = np.asarray(station.path.y_m, dtype=np.float64)
        starts = [cfg.ugv.start_m, *(f.start_m for f in cfg.team.followers)]
        x0, x1, y0, y1 = _lab_bounds(
            np.concatenate([px, [s[0] for s in starts]]), np.concatenate([py, [s[1] for s in starts]]), _LAB_MARGIN_M
        )
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        self.lab_bounds_m = (x0, x1, y0, y1)

        gui.configure_theme(control_width="large", dark_mode=False, show_logo=False, show_share_button=False)
        span = max(x1 - x0, y1 - y0)
        # From the south, above; looking a little right of the centre, so the lab sits
        # in the part of the page the panel leaves free.
        server.initial_camera.position = (cx - 0.05 * span, cy - 0.8 * span, 0.62 * span)
        server.initial_camera.look_at = (cx + 0.12 * span, cy + 0.05 * span, 0.2)
        server.initial_camera.up = (0.0, 0.0, 1.0)

        # No shadow maps: they re-render the scene once more per frame, and the UAV's
        # drop line to the ground shows its height as well as a shadow would.
        scene.configure_default_lights(enabled=True, cast_shadow=False)

        # Static scene: grid, lab bounds, planned path.
        scene.add_grid(
            "/lab/grid", width=x1 - x0, height=y1 - y0, cell_size=0.25, section_size=1.0,
            position=(cx, cy, 0.0), shadow_opacity=0.0,
        )  # fmt: skip
        corners = np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])
        scene.add_line_segments(
            "/lab/bounds", np.stack([corners, np.roll(corners, -1, axis=0)], axis=1), (60, 60, 60),
            thickness=0.012,
        )  # fmt: skip
        pz = np.full_like(px, 0.002)
        path = np.stack([px, py, pz], axis=1)
        scene.add_line_segments("/lab/path", np.stack([path[:-1], path[1:]], axis=1), _PATH_RGB, thickness=0.02)

        # UGV: a frame at the rear axle; the box sits half a wheelbase ahead of it.
        wb = cfg.ugv.wheelbase_m
        self._ugv = scene.add_frame("/ugv", show_axes=False, visible=False)
        scene.add_box(
            "/ugv/body", _UGV_RGB, UGV_BOX_M, position=(0.5 * wb, 0.0, 0.5 * UGV_BOX_M[2] + 0.02),
        )  # fmt: skip
        scene.add_arrows(
            "/ugv/heading", np.array([[[0.5 * wb, 0.0, UGV_BOX_M[2] + 0.04], [0.5 * wb + 0.35, 0.0, UGV_BOX_M[2] + 0.04]]]),
            (150, 20, 20), shaft_radius=0.012, head_radius=0.03, head_length=0.07,
        )  # fmt: skip
        scene.add_label("/ugv/label", cfg.ugv.name, position=(0.0, 0.0, 0.3))
        # The pursuit target is often within the car's length (L_d = k v + L_0): a marker
        # on a post, above the body, keeps it in sight.
        self._lookahead = scene.add_frame("/lookahead", show_axes=False, visible=False)
        scene.add_icosphere("/lookahead/marker", 0.035, _LOOKAHEAD_RGB, subdivisions=2, position=(0.0, 0.0, _MARKER_POST_M))
        scene.add_line_segments(
            "/lookahead/post", np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, _MARKER_POST_M]]]), _LOOKAHEAD_RGB, thickness=0.008
        )
        self._ugv_trail = scene.add_line_segments(
            "/trails/ugv", np.zeros((1, 2, 3)), _UGV_RGB, thickness=0.015, visible=False
        )
        self._ugv_trail_ring = _Ring(int(_TRAIL_S * _TRAIL_SAMPLE_HZ) + 1, 3)
        self._raw = scene.add_point_cloud(
            "/mocap/raw", np.zeros((1, 3), dtype=np.float32), _RAW_RGB, point_size=0.025,
            point_shape="circle", precision="float32", visible=False,
        )  # fmt: skip

        # Panel: phase, controls, health, charts, metrics.
        self._phase_md = gui.add_markdown(self._phase_text(str(station.mission.phase)))
        self._time_md = gui.add_markdown("t = – s")
        if self.controls_enabled:
            hint = None
        elif cfg.viewer.controls == "off":
            hint = 'Controls are off (viewer.controls = "off")'
        else:
            hint = f"Controls are off: the page is served on {self.host}, not on loopback"
        self._buttons = {}
        for action, label, color in (("start", "Start", "green"), ("land", "Land", "orange"), ("stop", "Stop", "red")):
            b = gui.add_button(label, color=color, disabled=not self.controls_enabled, hint=hint)
            b.on_click(lambda _event, a=action: self._on_button(a))
            self._buttons[action] = b
        if hint is not None:
            gui.add_markdown(f"*{hint}*")
        with gui.add_folder("Link health"):
            self._health_md = gui.add_markdown(health_markdown({}))
        self._errors_folder = gui.add_folder("Tracking errors (last 30 s)")
        with self._errors_folder:
            self._ugv_chart = gui.add_uplot(
                (np.zeros(0), np.zeros(0), np.zeros(0)),
                (
                    viser.uplot.Series(label="t [s]"),
                    viser.uplot.Series(label="lateral [m]", stroke="#d64541", width=2),
                    viser.uplot.Series(label="longitudinal [m]", stroke="#266ece", width=2),
                ),
                title="UGV",
                scales={"x": viser.uplot.Scale(time=False)},
                aspect=2.5,
            )
        self._ugv_chart_ring = _Ring(int(_CHART_S * _CHART_SAMPLE_HZ) + 1, 3)
        self._uavs: dict[str, _UavNodes] = {}
        for name in self._uav_names_cfg:
            self._ensure_uav(name)
        with gui.add_folder("Metrics so far"):
            self._metrics_md = gui.add_markdown(metrics_markdown({}))

        # Render state (touched by the viewer thread only).
        self._shown: dict[str, Any] = {"phase": None, "health": None, "metrics": None, "raw": None, "t": None}
        self._last_rendered: ViewerFrame | None = None
        self._last_trail_t = -math.inf
        self._last_chart_t = -math.inf
        self._last_t = -math.inf
        self._charts_dirty = False
        self._trails_dirty = False

    def _ensure_uav(self, name: str) -> _UavNodes:
        nodes = self._uavs.get(name)
        if nodes is not None:
            return nodes
        scene = self._server.scene
        # Position and attitude on separate frames: the drop line to the ground hangs
        # from the position frame (scaled to the height), the body from the attitude one.
        root = scene.add_frame(f"/uav/{name}", show_axes=False, visible=False)
        body = scene.add_frame(f"/uav/{name}/body", show_axes=False)
        drop = scene.add_line_segments(
            f"/uav/{name}/drop", np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, -1.0]]]), (120, 140, 170), thickness=0.006
        )
        for part, rgb, opacity in (
            ("frame", (50, 50, 55), None),
            ("front_rotors", _UAV_FRONT_RGB, 0.8),
            ("rear_rotors", _UAV_RGB, 0.8),
        ):
            v, f = self._mesh[part]
            scene.add_mesh_simple(f"/uav/{name}/body/{part}", v, f, color=rgb, opacity=opacity, side="double", flat_shading=True)
        scene.add_label(f"/uav/{name}/label", name, position=(0.0, 0.0, 0.15))
        formation = scene.add_icosphere(
            f"/formation/{name}", 0.035, _FORMATION_RGB, subdivisions=2, opacity=0.7, visible=False
        )
        trail = scene.add_line_segments(f"/trails/{name}", np.zeros((1, 2, 3)), _UAV_RGB, thickness=0.015, visible=False)
        with self._errors_folder:
            chart = self._uav_chart(name)
        nodes = _UavNodes(
            root=root,
            body=body,
            drop=drop,
            formation=formation,
            chart=chart,
            trail=trail,
            trail_ring=_Ring(int(_TRAIL_S * _TRAIL_SAMPLE_HZ) + 1, 4),
            chart_ring=_Ring(int(_CHART_S * _CHART_SAMPLE_HZ) + 1, 5),
        )
        self._uavs[name] = nodes
        return nodes

    def _uav_chart(self, name: str) -> Any:
        uplot = self._viser.uplot
        return self._server.gui.add_uplot(
            (np.zeros(0),) * 5,
            (
                uplot.Series(label="t [s]"),
                uplot.Series(label="x [m]", stroke="#d64541", width=2, scale="m"),
                uplot.Series(label="y [m]", stroke="#2ea043", width=2, scale="m"),
                uplot.Series(label="z [m]", stroke="#266ece", width=2, scale="m"),
                uplot.Series(label="yaw [deg]", stroke="#999999", width=1.5, scale="deg", dash=(4.0, 3.0)),
            ),
            title=f"UAV {name}",
            scales={"x": uplot.Scale(time=False), "m": uplot.Scale(auto=True), "deg": uplot.Scale(auto=True)},
            axes=(
                uplot.Axis(),
                uplot.Axis(scale="m", label="m"),
                uplot.Axis(scale="deg", side=1, label="deg", grid={"show": False}),
            ),
            aspect=2.5,
        )

    @staticmethod
    def _phase_text(phase: str) -> str:
        return f"Phase: **{phase}**"

    def _on_button(self, action: str) -> None:
        # The buttons are disabled on the page when controls are off; this check also
        # covers a client that sends a click for a disabled button anyway.
        if self.controls_enabled:
            self._requests.put(action)

    # --- the render thread ----------------------------------------------------------

    def _run(self) -> None:
        next_t = time.monotonic()
        errors = 0
        while not self._stop.is_set():
            c0 = time.thread_time_ns()
            try:
                self._render(self._ticks)
            except Exception:  # never let a bad frame kill the view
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
        # _yield() calls between the parts let the control loop take the GIL, which it
        # would otherwise wait for until this thread's switch interval (5 ms) ran out.
        with self._server.atomic():
            if frame is not self._last_rendered:
                self._last_rendered = frame
                self._renders += 1
                self._render_poses(frame)
                self._sample_history(frame)
                _yield()
            if tick % _TRAIL_PUSH_EVERY == 1 and self._trails_dirty:
                self._push_trails()
            if tick % _CHART_PUSH_EVERY == 3 and self._charts_dirty:
                self._push_charts()
            if tick % _HEALTH_PUSH_EVERY == 2:
                self._set_md("health", self._health_md, health_markdown(frame.health))
                t_txt = f"t = {frame.t_s:.1f} s" if math.isfinite(frame.t_s) else "t = – s"
                self._set_md("t", self._time_md, t_txt)
            if tick % _METRICS_PUSH_EVERY == 4:
                self._set_md("metrics", self._metrics_md, metrics_markdown(frame.metrics))

    def _set_md(self, key: str, handle: Any, text: str) -> None:
        if self._shown[key] != text:
            self._shown[key] = text
            handle.content = text

    def _render_poses(self, f: ViewerFrame) -> None:
        self._set_md("phase", self._phase_md, self._phase_text(f.phase))
        if f.ugv is not None:
            x, y, yaw = f.ugv
            self._ugv.position = (x, y, 0.0)
            self._ugv.wxyz = yaw_to_wxyz(yaw)
        self._ugv.visible = f.ugv is not None
        _yield()
        if f.lookahead is not None:
            self._lookahead.position = (f.lookahead[0], f.lookahead[1], 0.0)
        self._lookahead.visible = f.lookahead is not None
        seen = set()
        for name, (pos, wxyz) in f.uavs.items():
            n = self._ensure_uav(name)
            n.root.position = pos
            n.body.wxyz = wxyz
            n.root.visible = True
            h = max(float(pos[2]), 1e-3)
            if abs(h - n.drop_h) > 0.005:
                n.drop_h = h
                n.drop.scale = (1.0, 1.0, h)
            _yield()
            seen.add(name)
        for name, n in self._uavs.items():
            if name not in seen:
                n.root.visible = False
            ref = f.formation.get(name)
            if ref is not None:
                n.formation.position = ref
            n.formation.visible = ref is not None
        _yield()
        raw = tuple(f.raw_mocap.values())
        if raw != self._shown["raw"]:
            self._shown["raw"] = raw
            if raw:
                self._raw.points = np.asarray(raw, dtype=np.float32).reshape(-1, 3)
            self._raw.visible = bool(raw)

    def _sample_history(self, f: ViewerFrame) -> None:
        t = f.t_s
        if not math.isfinite(t):
            return
        if t < self._last_t:  # a new run: start the history afresh
            self._ugv_trail_ring.clear()
            self._ugv_chart_ring.clear()
            for n in self._uavs.values():
                n.trail_ring.clear()
                n.chart_ring.clear()
            self._last_trail_t = self._last_chart_t = -math.inf
        self._last_t = t
        if t - self._last_trail_t >= 1.0 / _TRAIL_SAMPLE_HZ - 1e-9:
            self._last_trail_t = t
            if f.ugv is not None:
                self._ugv_trail_ring.append((t, f.ugv[0], f.ugv[1]))
            for name, (pos, _q) in f.uavs.items():
                self._uavs[name].trail_ring.append((t, pos[0], pos[1], pos[2]))
            self._trails_dirty = True
        if t - self._last_chart_t >= 1.0 / _CHART_SAMPLE_HZ - 1e-9:
            self._last_chart_t = t
            e = f.errors
            self._ugv_chart_ring.append(
                (t, float(e.get("ugv_lateral_m", math.nan)), float(e.get("ugv_longitudinal_m", math.nan)))
            )
            for name, n in self._uavs.items():
                ue = e.get(name) or {}
                n.chart_ring.append(
                    (t, *(float(ue.get(k, math.nan)) for k in ("x_m", "y_m", "z_m", "yaw_deg")))
                )
            self._charts_dirty = True

    def _push_trails(self) -> None:
        self._trails_dirty = False
        t_min = self._last_t - _TRAIL_S
        rows = self._ugv_trail_ring.rows()
        rows = rows[rows[:, 0] >= t_min]
        if len(rows) >= 2:
            pts = np.column_stack([rows[:, 1], rows[:, 2], np.full(len(rows), 0.01)])
            segs, cols = _fade_segments(pts, _UGV_RGB)
            self._ugv_trail.points = segs
            self._ugv_trail.colors = cols
            self._ugv_trail.visible = True
        for n in self._uavs.values():
            rows = n.trail_ring.rows()
            rows = rows[rows[:, 0] >= t_min]
            if len(rows) >= 2:
                segs, cols = _fade_segments(rows[:, 1:4], _UAV_RGB)
                n.trail.points = segs
                n.trail.colors = cols
                n.trail.visible = True
            _yield()

    def _push_charts(self) -> None:
        self._charts_dirty = False
        t_min = self._last_t - _CHART_S
        for ring, handle in [(self._ugv_chart_ring, self._ugv_chart), *((n.chart_ring, n.chart) for n in self._uavs.values())]:
            rows = ring.rows()
            # uPlot takes null, not NaN, for a gap, and one NaN blanks the whole chart:
            # rows outside the cooperative phase are left out instead.
            rows = rows[(rows[:, 0] >= t_min) & np.all(np.isfinite(rows), axis=1)]
            handle.data = tuple(np.ascontiguousarray(rows[:, i]) for i in range(rows.shape[1]))
            _yield()
