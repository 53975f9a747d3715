"""The whole stack with the viewer: a browser watches a real `tandem run` and presses
Land; the UAV lands, as a second MAVLink station sees in its telemetry."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import wait_until

from gcs.config import load_config
from gcs.adapters.links.mavlink import MavlinkLink, signing_key_from_config

pytestmark = pytest.mark.timeout(240)


def viewer_url(log: pathlib.Path) -> str | None:
    if not log.exists():
        return None
    for line in log.read_text().splitlines():
        if line.startswith("viewer: "):
            return line.split(" ", 1)[1].strip()
    return None


def test_land_button_lands_the_uav(tmp_path, page, tools):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "run", "--out", str(out), "--duration", "150"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )
    try:
        url = wait_until(lambda: viewer_url(out / "logs" / "gcs.log"), 60, "the GCS to print its viewer URL")
        assert url.startswith("http://127.0.0.1:")
        cfg = load_config(out / "config.toml")
        follower = cfg.team.followers[0]
        # A monitoring station on the UAV's MAVLink port, as QGroundControl would be; it
        # signs with the run's key (tandem run signs MAVLink per run; the autopilot
        # refuses unsigned frames).
        key = signing_key_from_config(cfg.mavlink)
        # The page first: the mission reaches the cooperative phase some 12 s after the
        # GCS starts, and the page must see it get there.
        tools.open_viewer_page(page, url)
        phases = [page.get_by_text("Phase:").first.inner_text()]
        with MavlinkLink(follower.mavlink, target_system=follower.sysid, source_system=254, source_component=191,
                         name="monitor", signing_key=key) as mon:
            assert mon.wait_connected(20.0)
            tools.wait_first_render(page)

            def phase_is(name):
                text = page.get_by_text("Phase:").first.inner_text()
                if not phases or phases[-1] != text:
                    phases.append(text)
                return name in text

            wait_until(lambda: phase_is("cooperative"), 90, "the cooperative phase on the page", period_s=0.25)
            assert len(phases) >= 2, phases  # the page showed the phase advancing
            a = tools.screenshot_array(page)
            time.sleep(1.0)
            b = tools.screenshot_array(page)
            changed = np.any(np.abs(a.astype(int) - b.astype(int)) > 30, axis=2)
            assert changed.sum() > 200, "the scene did not move between two screenshots a second apart"
            st = mon.status()
            assert st.armed and not st.landed and st.position_enu_m[2] > 0.8
            tools.click_center(page, page.get_by_role("button", name="Land"))
            st = wait_until(lambda: (lambda s: s if (s.landed and not s.armed) else None)(mon.status()), 40,
                            "the UAV to land and disarm (MAVLink telemetry)")
            assert st.position_enu_m[2] < 0.1
        events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
        assert {"kind": "operator", "button": "land"}.items() <= next(
            e for e in events if e["kind"] == "operator").items()
        assert any(e["kind"] == "phase" and e["to"] == "landing" and e.get("reason") == "land requested" for e in events)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
