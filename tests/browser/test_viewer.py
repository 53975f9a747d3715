"""The Viser page in real headless Chromium, against a real viewer on loopback.

A feeder thread plays a synthetic run into the viewer (UGV along the planned path, a
UAV above it, phases set by the test); the page must load and connect, move the
vehicles, follow the phase, and turn a press of Land into a request the GCS can take.
"""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest
from helpers import wait_until

try:
    from playwright.sync_api import expect
except ImportError as exc:  # a clear collection error, never a skip
    raise ImportError("the browser tests drive Chromium with playwright: pip install -e '.[test]'") from exc

from gcs.adapters.viewer import (
    ViewerFrame,
    controls_enabled,
    health_markdown,
    is_loopback_host,
    metrics_markdown,
    quadrotor_mesh,
    yaw_to_wxyz,
)

# --- the pure parts (no browser) ---------------------------------------------------


@pytest.mark.parametrize(
    ("host", "loopback"),
    [
        ("127.0.0.1", True),
        ("127.8.9.10", True),
        ("localhost", True),
        ("LOCALHOST", True),
        ("::1", True),
        ("[::1]", True),
        ("0.0.0.0", False),
        ("", False),
        ("::", False),
        ("192.168.1.20", False),
        ("10.0.0.5", False),
        ("gcs.lab.example", False),
        ("128.0.0.1", False),
    ],
)
def test_controls_auto_only_on_loopback(host, loopback):
    assert is_loopback_host(host) is loopback
    assert controls_enabled("auto", host) is loopback


def test_controls_on_and_off_force():
    assert controls_enabled("on", "0.0.0.0") is True
    assert controls_enabled("off", "127.0.0.1") is False
    with pytest.raises(ValueError, match="controls"):
        controls_enabled("maybe", "127.0.0.1")


def test_frame_is_a_frozen_plain_carrier():
    f = ViewerFrame(t_s=1.0, phase="hover")
    assert f.ugv is None and f.lookahead is None and dict(f.uavs) == {}
    with pytest.raises(AttributeError):
        f.phase = "cooperative"  # type: ignore[misc]


def test_yaw_quaternion_and_quadrotor_mesh():
    w, x, y, z = yaw_to_wxyz(math.pi / 2)
    assert (w, x, y) == pytest.approx((math.sqrt(0.5), 0.0, 0.0)) and z == pytest.approx(math.sqrt(0.5))
    mesh = quadrotor_mesh(0.18)
    assert set(mesh) == {"frame", "front_rotors", "rear_rotors"}
    for v, f in mesh.values():
        assert v.ndim == 2 and v.shape[1] == 3 and f.shape[1] == 3
        assert f.min() >= 0 and f.max() < len(v)
    front, rear = mesh["front_rotors"][0], mesh["rear_rotors"][0]
    assert front[:, 0].min() > 0.0 > rear[:, 0].max()  # heading shown by the front pair
    assert np.abs(mesh["frame"][0][:, :2]).max() <= 0.18 + 1e-6


def test_panel_text_tolerates_missing_keys():
    assert "–" in health_markdown({"mocap": {"uav1": {}}, "mavlink": {"uav1": {"mode": "OFFBOARD"}}})
    assert "ugv.lateral_max_m" in metrics_markdown({"ugv": {"lateral_max_m": 0.02}})


# --- the page in Chromium ----------------------------------------------------------


def _vehicle_region(tools, viewer, feeder, page, t_list):
    """Pixel box (u0, v0, u1, v1) holding the UGV and UAV at the given frame times."""
    cam = wait_until(viewer.client_cameras, 10.0, "the page to report its camera")[-1]
    size = page.viewport_size
    pts = []
    for t in t_list:
        f = feeder.frame_at(t)
        x, y, _ = f.ugv
        pts += [(x, y, 0.1)] + [pos for pos, _q in f.uavs.values()]
    uv = tools.project_to_pixels(cam, np.array(pts), size["width"], size["height"])
    pad = 40
    u0, v0 = np.floor(uv.min(axis=0)).astype(int) - pad
    u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + pad
    return max(u0, 0), max(v0, 0), min(u1, size["width"]), min(v1, size["height"])


class TestLivePage:
    """One page on the running viewer: it connects, shows motion, follows the phase,
    and sends the operator's Land."""

    def test_page_loads_and_websocket_connects(self, live, live_page):
        viewer, _feeder = live
        page = live_page
        wait_until(lambda: viewer.clients >= 1, 10.0, "the page's websocket to connect")
        # The panel's contents only arrive over the websocket.
        expect(page.get_by_role("button", name="Land")).to_be_visible()
        expect(page.get_by_text("Tracking errors (last 30 s)")).to_be_visible()
        assert page.evaluate("() => document.querySelectorAll('canvas').length") >= 1
        assert page.js_errors == []

    def test_vehicles_move_between_screenshots(self, live, live_page, tools):
        viewer, feeder = live
        page = live_page
        t_a = feeder.last.t_s
        a = tools.screenshot_array(page)
        time.sleep(1.0)
        t_b = feeder.last.t_s
        b = tools.screenshot_array(page)
        u0, v0, u1, v1 = _vehicle_region(tools, viewer, feeder, page, [t_a, t_b])
        assert u1 - u0 > 40 and v1 - v0 > 40, f"vehicles off screen: region {(u0, v0, u1, v1)}"
        diff = np.abs(a[v0:v1, u0:u1].astype(int) - b[v0:v1, u0:u1].astype(int)).sum(axis=2)
        changed = int((diff > 30).sum())
        assert changed > 200, f"only {changed} pixels changed where the vehicles are ({(u0, v0, u1, v1)})"
        # ... and the vehicles are drawn there: the UGV's red body, the UAV's rotors.
        assert tools.colour_pixels(a[v0:v1, u0:u1], (214, 69, 65), tol=60) > 30
        assert tools.colour_pixels(a[v0:v1, u0:u1], (240, 140, 40), tol=60) > 10

    def test_phase_text_follows_the_mission(self, live, live_page):
        _viewer, feeder = live
        page = live_page
        feeder.phase = "takeoff"
        expect(page.get_by_text("Phase: takeoff", exact=True)).to_be_visible(timeout=5000)
        feeder.phase = "cooperative"
        expect(page.get_by_text("Phase: cooperative", exact=True)).to_be_visible(timeout=5000)
        assert page.js_errors == []

    def test_land_button_puts_land_in_the_request_queue(self, live, live_page, tools):
        viewer, _feeder = live
        page = live_page
        assert viewer.controls_enabled
        viewer.take_requests()
        land = page.get_by_role("button", name="Land")
        expect(land).to_be_enabled()
        tools.click_center(page, land)
        assert wait_until(viewer.take_requests, 5.0, "'land' from the Land button") == ["land"]

    def test_update_is_cheap_and_render_thread_is_light(self, live, live_page):
        viewer, feeder = live
        frame = feeder.last
        n = 20_000
        t0 = time.perf_counter()
        for _ in range(n):
            viewer.update(frame)
        per_call_us = (time.perf_counter() - t0) / n * 1e6
        assert per_call_us < 20.0, per_call_us
        c0, w0 = viewer.stats(), time.monotonic()
        time.sleep(2.0)
        c1, w1 = viewer.stats(), time.monotonic()
        print(f"update(): {per_call_us:.3f} us/call; render thread: {c1}")
        assert c1["tick_cpu_p99_ms"] < 10.0, c1
        assert c1["cpu_fraction"] < 0.3, c1
        assert (c1["renders"] - c0["renders"]) / (w1 - w0) >= 25.0


def test_page_opened_mid_run_gets_scene_and_history(live, page, tools):
    """The feeder pauses first, so nothing is sent after the page connects: what it
    shows is the state the server replays to a new client."""
    viewer, feeder = live
    feeder.phase = "cooperative"
    time.sleep(2.5)  # cooperative-phase history
    feeder.paused = True
    try:
        time.sleep(0.5)  # the viewer's last trail and chart pushes
        last = feeder.last
        tools.open_viewer_page(page, viewer.url)
        expect(page.get_by_text("Phase: cooperative", exact=True)).to_be_visible()
        charts = page.locator(".uplot")
        expect(charts).to_have_count(2)
        red = (214, 69, 65)  # the first series of both charts (UGV lateral, UAV x)
        for i in range(2):
            canvas = charts.nth(i).locator("canvas")
            wait_until(lambda c=canvas: tools.colour_pixels(tools.region_array(page, c), red) > 50, 10.0, f"chart {i}'s history")
        # The UAV's trail: where it was 1.5 s before the pause, drawn in (faded) trail blue.
        cam = wait_until(viewer.client_cameras, 10.0, "the page to report its camera")[-1]
        size = page.viewport_size
        (then_xyz, _q) = next(iter(feeder.frame_at(last.t_s - 1.5).uavs.values()))
        (u, v) = tools.project_to_pixels(cam, np.array([then_xyz]), size["width"], size["height"])[0]
        img = tools.screenshot_array(page)
        patch = img[int(v) - 10 : int(v) + 11, int(u) - 10 : int(u) + 11]
        bluish = int(((patch[..., 2].astype(int) - patch[..., 0]) > 40).sum())
        assert bluish > 5, "no UAV trail where the UAV was 1.5 s ago"
        assert page.js_errors == []
    finally:
        feeder.paused = False


def test_controls_off_disables_the_buttons(page, tools):
    viewer, _station, _cfg = tools.start_viewer({"viewer": {"controls": "off"}})
    try:
        assert not viewer.controls_enabled
        tools.open_viewer_page(page, viewer.url)
        for name in ("Start", "Land", "Stop"):
            expect(page.get_by_role("button", name=name)).to_be_disabled()
        expect(page.get_by_text('Controls are off (viewer.controls = "off")')).to_be_visible()
        tools.click_center(page, page.get_by_role("button", name="Land"))
        time.sleep(0.3)
        assert viewer.take_requests() == []
    finally:
        threads = (viewer._thread, viewer._server._websock_server._server_thread)
        t0 = time.monotonic()
        viewer.close()  # with the page still connected
        close_s = time.monotonic() - t0
    viewer.close()  # idempotent
    assert close_s < 2.0, f"close() took {close_s:.1f} s with a page connected"
    assert not any(t.is_alive() for t in threads), "the render or server thread outlived close()"
    with socket.socket() as s:  # nothing listens there any more (a restart can bind it)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", viewer.port))
        s.listen()


def test_capture_screenshot_helper(live, tools, playwright_driver, tmp_path):
    viewer, feeder = live
    feeder.phase = "cooperative"
    out = tools.capture_screenshot(
        viewer.url, tmp_path / "viewer.png", width=1000, height=700, settle_s=0.0, driver=playwright_driver
    )
    from PIL import Image

    with Image.open(out) as img:
        assert img.size == (1000, 700)
