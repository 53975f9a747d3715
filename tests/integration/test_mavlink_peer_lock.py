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


# --- who holds the lock (security review 2: findings 2 and 3) ----------------------------

def _setpoints(link, n: int = 50) -> None:
    for _ in range(n):
        link.send_position_target(PositionReference((1.0, 2.0, 3.0)))
        time.sleep(0.01)


def test_a_stranger_first_is_a_refusal_not_a_capture(caplog):
    # Unsigned: a stranger's forged sysid-1 heartbeats (1 Hz) reach the GCS before the
    # real 50 Hz vehicle. The lock cannot tell them apart, but two live addresses of one
    # sysid are refused, said once; the lock stays where it was.
    with MavlinkLink("udpin:127.0.0.1:0", target_system=1, name="uav1") as link:
        gcs = link.local_address
        with Peer(sysid=1, gcs_address=gcs, hz=10.0) as stranger:
            assert wait_until(lambda: link.peer_address is not None, 5.0, "the lock")
            assert link.peer_address == ("127.0.0.1", stranger.port)
            with Peer(sysid=1, gcs_address=gcs) as vehicle:
                assert wait_until(lambda: link.refusal is not None, 5.0, "the refusal")
                time.sleep(1.5)
                assert "heartbeats of sysid 1 from two addresses" in link.refusal
                assert f":{stranger.port}" in link.refusal and f":{vehicle.port}" in link.refusal
                assert not link.status().connected and not link.uav_status().connected
                assert link.peer_address == ("127.0.0.1", stranger.port)  # kept: not handed to a newcomer
                assert vehicle.heard == []
    said = [r for r in caplog.records if "two addresses" in r.getMessage()]
    assert len(said) == 1, [r.getMessage() for r in said]


def test_a_stranger_beside_the_vehicle_is_a_refusal_and_the_lock_stays_on_the_vehicle():
    with MavlinkLink("udpin:127.0.0.1:0", target_system=1, name="uav1") as link:
        gcs = link.local_address
        with Peer(sysid=1, gcs_address=gcs) as vehicle:
            assert wait_until(lambda: link.status().connected, 5.0, "the vehicle")
            with Peer(sysid=1, gcs_address=gcs, hz=10.0) as stranger:
                assert wait_until(lambda: link.refusal is not None, 5.0, "the refusal")
                assert "two addresses" in link.refusal and not link.status().connected
                # Whatever the GCS still sends (a LAND) goes to the vehicle, not the stranger.
                assert link.land().wait(3.0)
                assert link.peer_address == ("127.0.0.1", vehicle.port)
            assert "COMMAND_LONG" in vehicle.heard and stranger.heard == []


def test_a_vehicle_restarting_on_a_new_port_is_followed_once_the_old_one_is_silent(caplog):
    timeout_s = 1.0
    with MavlinkLink("udpin:127.0.0.1:0", target_system=1, name="uav1", heartbeat_timeout_s=timeout_s) as link:
        gcs = link.local_address
        with Peer(sysid=1, gcs_address=gcs) as old:
            assert wait_until(lambda: link.status().connected, 5.0, "the vehicle")
        t_silent = time.monotonic()
        # Its mavlink-router restarts at once, on another port, a new sequence counter.
        with Peer(sysid=1, gcs_address=gcs) as new:
            assert wait_until(lambda: link.peer_address == ("127.0.0.1", new.port), 10.0, "the move")
            assert time.monotonic() - t_silent >= timeout_s  # not before the old address fell silent
            assert wait_until(lambda: link.status().connected, 5.0, "connected again")
            _setpoints(link)
            time.sleep(0.2)
            assert new.heard.count("SET_POSITION_TARGET_LOCAL_NED") >= 45
            assert link.refusal is None and link.peer_moves == 1
        assert old.port != new.port
    moved = [r for r in caplog.records if "moved from" in r.getMessage()]
    assert len(moved) == 1


KEY = bytes(range(32))


def test_a_signed_link_ignores_an_unsigned_stranger_before_beside_and_after_the_vehicle():
    timeout_s = 1.0
    with MavlinkLink("udpin:127.0.0.1:0", target_system=1, name="uav1", signing_key=KEY,
                     heartbeat_timeout_s=timeout_s) as link:
        gcs = link.local_address
        with Peer(sysid=1, gcs_address=gcs, hz=10.0) as stranger:  # unsigned, first
            time.sleep(1.0)
            assert link.peer_address is None and link.refusal is None
            with Peer(sysid=1, gcs_address=gcs, signing_key=KEY) as vehicle:
                assert wait_until(lambda: link.status().connected, 5.0, "the signed vehicle")
                assert link.peer_address == ("127.0.0.1", vehicle.port)
                time.sleep(1.0)  # beside it: rejected before the lock looks at it
                assert link.refusal is None and link.status().connected
                n_before = len(stranger.heard)
                _setpoints(link)
                time.sleep(0.2)
                assert vehicle.heard.count("SET_POSITION_TARGET_LOCAL_NED") >= 45
            # The vehicle silent for longer than the timeout: the unsigned stranger still
            # cannot move the lock to itself.
            time.sleep(2.5 * timeout_s)
            assert link.peer_address == ("127.0.0.1", vehicle.port) and link.peer_moves == 0
            assert link.refusal is None and not link.status().connected
            _setpoints(link, 10)
            time.sleep(0.2)
            assert len(stranger.heard) == n_before  # nothing more since the lock
            assert set(stranger.heard) <= {"HEARTBEAT"}  # the GCS heartbeats it got before the lock
            assert link.counters().bad_signature > 20
