"""MAVProxy (pymavlink's ground station, a real subprocess) connects to the simulated
autopilot, shows its PX4 mode and downloads every parameter."""

from __future__ import annotations

import pathlib
import re
import sys
import time

import pytest

from vehicles_sim.autopilot.px4_params import SPECS

pytestmark = pytest.mark.timeout(60)

MAVPROXY = pathlib.Path(sys.executable).parent / "mavproxy.py"


@pytest.mark.skipif(not MAVPROXY.exists(), reason="MAVProxy is not installed (pip install MAVProxy)")
def test_mavproxy_shows_the_px4_mode_and_fetches_every_parameter(itest, write_config, spawn, tmp_path):
    cfg, path = write_config()
    spawn.uav(path, "uav1")
    port = itest.mavlink_port(cfg)
    state = tmp_path / "mavproxy"
    state.mkdir()
    argv = [
        sys.executable, str(MAVPROXY),
        f"--master=udpout:127.0.0.1:{port}",
        "--source-system=254",
        "--non-interactive",
        "--no-state",
        f"--state-basedir={state}",
    ]
    # Default modules: parameters (FTP first, then the parameter protocol), mission, fence
    # and rally downloads, arming checks, ... as an operator would run it.
    mp = spawn.start("mavproxy", argv, ready_text="Received ", timeout_s=30)
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and not any("Mode " in line for line in mp.lines):
        time.sleep(0.1)
    out = "\n".join(mp.lines)
    assert "Detected vehicle 1:1" in out, out
    assert re.search(r"\bMode POSCTL\b", out), out  # PX4 custom mode decoded by MAVProxy
    got = re.search(r"Received (\d+) parameters", out)
    assert got is not None and int(got.group(1)) == len(SPECS), out
    assert mp.alive()
    # The spawn fixture stops MAVProxy (SIGTERM, then SIGKILL) and reaps it.
