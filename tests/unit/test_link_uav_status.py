"""MavlinkLink.uav_status() is status()'s four station fields, computed alone (it runs
before every setpoint, so it skips the telemetry decoding): the same answer for every
state a link can be in - no heartbeat, PX4 or ArduPilot heartbeats, armed or not,
offboard or not, with and without EXTENDED_SYS_STATE, and a heartbeat gone stale."""

from __future__ import annotations

import itertools
import os
import time

os.environ["MAVLINK20"] = "1"

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs.adapters.links.flavours import set_mode_params
from gcs.adapters.links.mavlink import MavlinkLink

SYSID = 7


def _frame(msg, seq: int = 0):
    """A message as the reader thread hands it over: packed and parsed by pymavlink."""
    tx = mavlink2.MAVLink(None, srcSystem=SYSID, srcComponent=mavlink2.MAV_COMP_ID_AUTOPILOT1)
    tx.seq = seq
    buf = msg.pack(tx)
    return mavlink2.MAVLink(None).parse_buffer(buf)[0]


def _heartbeat(autopilot: int, armed: bool, custom_mode: int):
    base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_QUADROTOR, autopilot, base, custom_mode, mavlink2.MAV_STATE_ACTIVE, 3
    )


def _custom_mode(autopilot: int, mode: str) -> int:
    p = set_mode_params(autopilot, mavlink2.MAV_TYPE_QUADROTOR, mode)
    if autopilot == mavlink2.MAV_AUTOPILOT_PX4:
        return (int(p[1]) << 16) | (int(p[2]) << 24)
    return int(p[1])


def _fields(link: MavlinkLink):
    s = link.status()
    return (s.connected, s.armed, s.offboard, s.landed)


def test_uav_status_without_heartbeat():
    link = MavlinkLink("udp:127.0.0.1:9", target_system=SYSID)
    u = link.uav_status()
    assert (u.connected, u.armed, u.offboard, u.landed) == _fields(link) == (False, False, False, True)


CASES = list(itertools.product(
    [(mavlink2.MAV_AUTOPILOT_PX4, "OFFBOARD", "POSCTL"), (mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, "GUIDED", "LOITER")],
    [False, True],  # armed
    [False, True],  # in the mode that takes setpoints
    [None, mavlink2.MAV_LANDED_STATE_ON_GROUND, mavlink2.MAV_LANDED_STATE_IN_AIR, mavlink2.MAV_LANDED_STATE_UNDEFINED],
))


@pytest.mark.parametrize("flavour,armed,offboard,landed_state", CASES)
def test_uav_status_equals_status(flavour, armed, offboard, landed_state):
    autopilot, sp_mode, other_mode = flavour
    link = MavlinkLink("udp:127.0.0.1:9", target_system=SYSID, heartbeat_timeout_s=0.2)
    now = time.monotonic_ns()
    link._dispatch(_frame(_heartbeat(autopilot, armed, _custom_mode(autopilot, sp_mode if offboard else other_mode))), now)
    if landed_state is not None:
        link._dispatch(_frame(mavlink2.MAVLink_extended_sys_state_message(0, landed_state), seq=1), now)
    u = link.uav_status()
    assert (u.connected, u.armed, u.offboard, u.landed) == _fields(link)
    assert u.connected and u.armed == armed and u.offboard == offboard
    time.sleep(0.25)  # the heartbeat goes stale: no longer connected, the rest unchanged
    u = link.uav_status()
    assert (u.connected, u.armed, u.offboard, u.landed) == _fields(link)
    assert not u.connected
