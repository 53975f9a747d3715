"""The simulated UAV in ArduPilot flavour (issue 10) against the GCS's real MAVLink link
and the whole stack: ``python -m vehicles_sim uav`` with ``autopilot = "ardupilot"``,
the :class:`MavlinkLink` detecting the flavour from the heartbeat and setting the
vehicle up (EKF origin, GUID_OPTIONS bit 3), ArduCopter modes for GUIDED and LAND, the
GCS failsafe on loss of the GCS heartbeat, and ``tandem run`` completing the paper's
scenario with the UAV in this flavour."""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import json
import time

import pytest
from helpers import finished_run, processes_mentioning, wait_until
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs.adapters.links.mavlink import MavlinkLink
from gcs.core.metrics import PAPER_BOUNDS

pytestmark = pytest.mark.timeout(300)

GUIDED, LAND = 4, 9


@pytest.fixture
def ardupilot_uav(itest, write_config, spawn):
    """One simulated ArduPilot (vision from its own truth: no mocap process), and its URL."""
    cfg, path = write_config({"team": {"followers": [itest.follower(autopilot="ardupilot")]}})
    child = spawn.uav(path, "uav1", "--vision-from-truth")
    assert "autopilot ardupilot" in "\n".join(child.lines)
    return cfg, cfg.team.followers[0].mavlink


def test_link_sets_up_and_drives_the_simulated_ardupilot(ardupilot_uav, mav_client, itest):
    cfg, url = ardupilot_uav
    with MavlinkLink(url, target_system=1, name="uav1") as link:
        assert link.wait_connected(10.0)
        s = link.status()
        assert (s.autopilot, s.mode) == ("ardupilot", "LOITER")
        # The link's own setup: the EKF origin answered, GUID_OPTIONS bit 3 confirmed.
        wait_until(lambda: link.origin_confirmed and link.thrust_is_thrust, 10.0, "the ArduPilot setup")
        h = link.get_param("GUID_OPTIONS")
        assert h.wait(2.0) and h.ok and int(h.value) & 8
        # GUID_TIMEOUT: the config's [sim.uav] ardupilot_params (0.5 s), over ArduCopter's 3 s.
        guid_timeout = cfg.sim.uav.ardupilot_params["GUID_TIMEOUT"]
        assert guid_timeout == 0.5
        for name, value in (("FS_GCS_ENABLE", 5), ("FS_GCS_TIMEOUT", 5.0), ("GUID_TIMEOUT", guid_timeout),
                            ("EK3_SRC1_POSXY", 6)):
            h = link.get_param(name)
            assert h.wait(2.0) and h.ok and h.value == value, (name, h)
        # Vision counts only after the origin: the vehicle now has a position.
        wait_until(lambda: link.status().position_enu_m is not None, 5.0, "a local position")
        h = link.set_mode_offboard()
        assert h.wait(3.0) and h.ok, h
        wait_until(lambda: link.status().mode == "GUIDED" and link.uav_status().offboard, 5.0, "GUIDED")
        h = link.arm()
        assert h.wait(3.0) and h.ok, h
        wait_until(lambda: link.uav_status().armed, 5.0, "armed")
        # Landing is LAND mode (custom mode 9), not PX4's NAV_LAND.
        h = link.land()
        assert h.wait(3.0) and h.ok, h
        wait_until(lambda: link.status().mode == "LAND", 5.0, "LAND")
        assert link.disarm().wait(3.0)
        wait_until(lambda: not link.uav_status().armed, 5.0, "disarmed")
        assert link.refusal is None
    # A forced flavour that contradicts the heartbeat is refused, not flown.
    with MavlinkLink(url, target_system=1, name="uav1", flavour="px4") as link:
        reason = wait_until(lambda: link.refusal, 5.0, "the flavour refusal")
        assert "says it is ardupilot" in reason and not link.uav_status().connected


def test_gcs_failsafe_on_loss_of_the_gcs_heartbeat(ardupilot_uav, mav_client):
    cfg, url = ardupilot_uav
    port = int(url.rsplit(":", 1)[1])
    watcher = mav_client(port, source_system=250)  # another ground station: not SYSID_MYGCS
    with MavlinkLink(url, target_system=1, name="uav1") as link:
        assert link.wait_connected(10.0)
        wait_until(lambda: link.origin_confirmed and link.status().position_enu_m is not None, 10.0, "position")
        assert link.set_mode_offboard().wait(3.0) and link.arm().wait(3.0)
        wait_until(lambda: link.uav_status().armed, 5.0, "armed")
    t_lost = time.monotonic()  # the GCS (sysid 255) is gone; only sysid 250 still talks
    hb = watcher.wait("HEARTBEAT", lambda m: not m.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED,
                      timeout_s=12.0, src=1)
    assert hb is not None, "the vehicle stayed armed without its GCS"
    # FS_GCS_TIMEOUT is 5 s: not before it (a 1 Hz heartbeat of margin), and said so.
    assert time.monotonic() - t_lost > 5.0 - 1.0
    texts = [m.text for _, m in watcher.messages.get("STATUSTEXT", ())]
    assert any("GCS Failsafe" in t for t in texts), texts


def test_tandem_run_completes_with_the_uav_in_ardupilot_flavour(tmp_path, itest, reaper):
    cfg, path = itest.write_config_in(
        tmp_path, {"team": {"followers": [itest.follower(autopilot="ardupilot")]}}, resolve=False
    )
    out = tmp_path / "run"
    m = finished_run(reaper, out, "--config", str(path))
    assert m["completed"] is True and m["failsafes"] == []
    for (group, key), bound in PAPER_BOUNDS.items():
        if key not in ("roll_max_deg", "pitch_max_deg"):
            assert m[group][key] <= bound, f"{group}.{key} = {m[group][key]}"
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert [e["to"] for e in events if e["kind"] == "phase"] == [
        "arming", "takeoff", "hover", "join", "cooperative", "stop", "landing", "done"]
    assert "autopilot ardupilot" in (out / "logs" / "uav1.log").read_text()
    # What crossed the wire (the GCS's tlog): the flavour, its setup before any attitude
    # target, GUIDED by its ArduCopter number, and the vehicle armed in GUIDED.
    tlog = mavutil.mavlink_connection(str(out / "uav1.tlog"), dialect="ardupilotmega")
    order: list[str] = []
    modes_armed = set()
    set_modes = []
    while (msg := tlog.recv_match()) is not None:
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.get_srcSystem() == 1:
            assert msg.autopilot == mav2.MAV_AUTOPILOT_ARDUPILOTMEGA
            if msg.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED:
                modes_armed.add(msg.custom_mode)
        elif kind == "COMMAND_LONG" and msg.command == mav2.MAV_CMD_DO_SET_MODE:
            set_modes.append(msg.param2)
        elif kind == "PARAM_VALUE" and msg.param_id == "GUID_OPTIONS" and int(msg.param_value) & 8:
            order.append("guid_options")
        elif kind in ("GPS_GLOBAL_ORIGIN", "SET_ATTITUDE_TARGET"):
            order.append(kind)
    assert order.index("GPS_GLOBAL_ORIGIN") < order.index("SET_ATTITUDE_TARGET")
    assert order.index("guid_options") < order.index("SET_ATTITUDE_TARGET")
    assert set_modes and set(set_modes) == {float(GUIDED)}
    assert GUIDED in modes_armed
    time.sleep(0.5)
    assert processes_mentioning(str(out)) == []
