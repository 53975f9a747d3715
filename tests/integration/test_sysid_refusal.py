"""The GCS refuses what it must not fly (issue 10): a vehicle answering with a sysid that
is not the configured one, and two vehicles answering with the same sysid. Raw pymavlink
peers on loopback UDP against the real :class:`MavlinkLink`, and ``tandem gcs`` itself
against a wrong-sysid peer (it says so in one line and exits 1 without arming)."""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import time

import pytest
from helpers import tandem, wait_until
from mav_peer import Peer  # a raw MAVLink 2 vehicle on its own loopback socket and thread
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs.adapters.links.mavlink import MavlinkLink

pytestmark = pytest.mark.timeout(120)


def test_a_vehicle_answering_with_another_sysid_is_refused():
    with Peer(sysid=2) as peer:
        with MavlinkLink(f"udp:127.0.0.1:{peer.port}", target_system=1, name="uav1") as link:
            reason = wait_until(lambda: link.refusal, 5.0, "the link's refusal")
            assert "answers as sysid 2" in reason and "configured sysid 1" in reason and "uav1" in reason
            time.sleep(0.3)
            assert not link.uav_status().connected and not link.status().connected
            h = link.set_mode_offboard()
            assert h.wait(1.0) and not h.ok  # never heard as sysid 1: nothing to drive


def test_two_vehicles_with_the_configured_sysid_are_refused():
    # The GCS listens (udpin); two vehicles of sysid 1 send to it, each with its own
    # sequence counter: their frames interleave.
    with MavlinkLink("udpin:127.0.0.1:0", target_system=1, name="uav1") as link:
        gcs = link.local_address
        with Peer(sysid=1, gcs_address=gcs) as a:
            assert wait_until(lambda: link.status().connected, 5.0, "the first vehicle")
            assert link.refusal is None  # one vehicle alone is fine, however long
            time.sleep(1.0)
            assert link.refusal is None
            with Peer(sysid=1, gcs_address=gcs, hz=40.0) as b:
                reason = wait_until(lambda: link.refusal, 5.0, "the duplicate refusal")
                time.sleep(0.1)
                assert not link.uav_status().connected
                assert a.heard or b.heard  # the GCS did talk to them
        assert "two vehicles answer as sysid 1" in reason
        # Kept after the second one left: which of the two is flying is unknown.
        time.sleep(0.2)
        assert link.refusal is not None and not link.uav_status().connected


def test_another_vehicle_beside_the_configured_one_is_not_refused():
    with MavlinkLink("udpin:127.0.0.1:0", target_system=1, name="uav1") as link:
        gcs = link.local_address
        with Peer(sysid=1, gcs_address=gcs), Peer(sysid=7, gcs_address=gcs):
            assert wait_until(lambda: link.status().connected, 5.0, "sysid 1")
            time.sleep(1.5)
            assert link.refusal is None and link.uav_status().connected
            assert link.status().counters.other_system > 20


def test_tandem_gcs_refuses_a_wrong_sysid_and_exits(tmp_path, write_config, reaper):
    # The vehicle the config points at (uav1, sysid 1) answers as sysid 3.
    cfg, path = write_config()
    port = int(cfg.team.followers[0].mavlink.rsplit(":", 1)[1])
    with Peer(sysid=3, bind_port=port, hz=20.0, autopilot=mav2.MAV_AUTOPILOT_ARDUPILOTMEGA) as peer:
        p = tandem("gcs", "--config", str(path), "--no-viewer", "--out", str(tmp_path / "run"))
        reaper(p)
        stdout, stderr = p.communicate(timeout=90)
    assert p.returncode == 1, f"stdout:\n{stdout}\nstderr:\n{stderr}"
    line = next(ln for ln in stdout.splitlines() if ln.startswith("gcs: refused:"))
    assert "answers as sysid 3" in line and "configured sysid 1" in line
    assert "COMMAND_LONG" not in peer.heard  # never asked to arm or change mode


@pytest.mark.parametrize("vehicle_type, touched", [(mav2.MAV_TYPE_QUADROTOR, True), (mav2.MAV_TYPE_GROUND_ROVER, False)])
def test_guid_options_is_set_up_on_an_arducopter_only(vehicle_type, touched):
    # GUID_OPTIONS bit 3 (thrust is thrust) is ArduCopter's; on ArduPilot Rover, which the
    # same link drives as a MAVLink UGV, that bit is another option and must be left alone.
    with Peer(sysid=1, autopilot=mav2.MAV_AUTOPILOT_ARDUPILOTMEGA, vehicle_type=vehicle_type) as peer:
        with MavlinkLink(f"udp:127.0.0.1:{peer.port}", target_system=1, name="v1") as link:
            assert wait_until(lambda: link.status().connected, 5.0, "the vehicle")
            if touched:
                wait_until(lambda: "GUID_OPTIONS" in peer.params_heard, 5.0, "GUID_OPTIONS read on a copter")
            else:
                time.sleep(2.0)  # the setup runs every tick; two seconds is many chances
                assert "GUID_OPTIONS" not in peer.params_heard
            assert "SET_GPS_GLOBAL_ORIGIN" in peer.heard  # the EKF origin is for both
