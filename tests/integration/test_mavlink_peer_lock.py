"""A listening MAVLink link (udpin) talks to its vehicle only: it locks onto the address of
the first heartbeat from the configured sysid, so a stranger that sends it packets
receives no setpoint (pymavlink's server mode alone answers every sender); and a passive
link (``tandem check``'s) sends an ArduPilot nothing but HEARTBEAT unasked."""

from __future__ import annotations

import time

import pytest
from helpers import wait_until
from mav_peer import Peer
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs.adapters.links.mavlink import MavlinkLink
from gcs.core.control.position import PositionReference

pytestmark = pytest.mark.timeout(120)


def test_udpin_sends_setpoints_only_to_the_vehicle_not_to_a_stranger():
    with MavlinkLink("udpin:127.0.0.1:0", target_system=1, name="uav1") as link:
        gcs = link.local_address
        with Peer(sysid=1, gcs_address=gcs, autopilot=mav2.MAV_AUTOPILOT_PX4) as vehicle:
            assert wait_until(lambda: link.status().connected, 5.0, "the vehicle")
            # A stranger on the network: a GCS-like sender of another sysid, and one
            # claiming to be another vehicle, both sending to the GCS's port.
            with Peer(sysid=7, gcs_address=gcs, autopilot=mav2.MAV_AUTOPILOT_PX4) as stranger:
                wait_until(lambda: link.other_address_frames > 20, 5.0, "the stranger's frames")
                for _ in range(50):
                    assert link.send_position_target(PositionReference((1.0, 2.0, 3.0)))
                    time.sleep(0.01)
                h = link.set_mode_offboard()
                h.wait(3.0)
                time.sleep(0.3)
            assert vehicle.heard.count("SET_POSITION_TARGET_LOCAL_NED") >= 45
            assert "COMMAND_LONG" in vehicle.heard
            assert stranger.heard == []  # not a setpoint, a command, nor even a heartbeat
            assert link.peer_address == ("127.0.0.1", vehicle.port)
            assert link.status().counters.other_system >= link.other_address_frames > 20
            assert link.refusal is None and link.status().connected


def test_a_passive_link_leaves_an_ardupilot_alone():
    with Peer(sysid=1, autopilot=mav2.MAV_AUTOPILOT_ARDUPILOTMEGA, params={"GUID_OPTIONS": 0}) as peer:
        with MavlinkLink(f"udp:127.0.0.1:{peer.port}", target_system=1, name="v1", passive=True) as link:
            assert wait_until(lambda: link.status().connected, 5.0, "the vehicle")
            time.sleep(2.5)  # the setup would run on every tick and retry each second
            h = link.get_param("GUID_OPTIONS")
            assert h.wait(3.0) and h.ok and h.value == 0
        time.sleep(0.1)
    assert set(peer.heard) == {"HEARTBEAT", "PARAM_REQUEST_READ"}, sorted(set(peer.heard))
