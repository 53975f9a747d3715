"""`tandem check` is read-only on MAVLink and judges an ArduPilot's failsafe setup: against
raw pymavlink peers on loopback (an ArduCopter and an ArduPilot Rover answering
PARAM_REQUEST_READ and TIMESYNC), a whole check sends them nothing but HEARTBEAT,
PARAM_REQUEST_READ and TIMESYNC (no GUID_OPTIONS write, no EKF origin), and its
failsafe items fail on GUID_TIMEOUT > 1 s (attitude setpoints), a SYSID_MYGCS that is
not the GCS, and a rover whose GCS failsafe is off. Unsigned MAVLink fails the signing
item unless the link is on loopback."""

from __future__ import annotations

import pytest
from conftest import write_config_in
from mav_peer import Peer
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs.adapters.links.mavlink import MavlinkLink
from gcs.config import config_from_dict, config_to_dict
from gcs.processes.check import Probe, check_uav_signing, run_check

pytestmark = pytest.mark.timeout(120)

READ_ONLY = {"HEARTBEAT", "PARAM_REQUEST_READ", "TIMESYNC"}
COPTER_OK = {"EK3_SRC1_POSXY": 6, "FS_GCS_ENABLE": 5, "FS_GCS_TIMEOUT": 2.0, "GUID_TIMEOUT": 0.5,
             "SYSID_MYGCS": 255, "GUID_OPTIONS": 0}
ROVER_OK = {"FS_GCS_ENABLE": 1, "FS_TIMEOUT": 1.5, "FS_ACTION": 2, "SYSID_MYGCS": 255, "GUID_OPTIONS": 0}


def _run(tmp_path, copter: dict, rover: dict):
    ap = mav2.MAV_AUTOPILOT_ARDUPILOTMEGA
    with Peer(sysid=1, params=copter, hz=20.0, autopilot=ap) as uav, \
            Peer(sysid=2, params=rover, hz=20.0, autopilot=ap, vehicle_type=mav2.MAV_TYPE_GROUND_ROVER) as ugv:
        cfg, _ = write_config_in(tmp_path, {  # free Zenoh ports
            "ugv": {"link": "mavlink"},
            "mavlink": {"setpoint_mode": "attitude", "vision_path": "gcs", "heartbeat_timeout_s": 1.0,
                        "gcs_sysid": 255},
            "zenoh": {"security": {"mode": "none", "access_control": False}},
        })
        d = config_to_dict(cfg)  # then the peers' ports, which resolving would have replaced
        d["team"]["followers"][0]["mavlink"] = f"udp:127.0.0.1:{uav.port}"
        d["ugv"]["mavlink"] = {"url": f"udp:127.0.0.1:{ugv.port}", "sysid": 2}
        items = {i.name: i for i in run_check(config_from_dict(d))}
    return items, uav, ugv


def test_check_sends_an_ardupilot_nothing_but_reads_and_passes_a_good_failsafe(tmp_path):
    items, uav, ugv = _run(tmp_path, COPTER_OK, ROVER_OK)
    assert set(uav.heard) <= READ_ONLY and "PARAM_REQUEST_READ" in uav.heard and "TIMESYNC" in uav.heard, \
        sorted(set(uav.heard))
    assert set(ugv.heard) <= READ_ONLY and "PARAM_REQUEST_READ" in ugv.heard, sorted(set(ugv.heard))
    assert "GUID_OPTIONS" not in uav.params_heard + ugv.params_heard
    fs = items["uav1 failsafe"]
    assert fs.ok, fs.detail
    assert "GUID_TIMEOUT 0.5 s" in fs.detail and "SYSID_MYGCS 255" in fs.detail
    rover = items["ugv ugv1"]
    assert rover.ok, rover.detail
    assert "FS_GCS_ENABLE 1" in rover.detail and "after 1.5 s (FS_TIMEOUT)" in rover.detail
    assert "Hold (FS_ACTION 2)" in rover.detail and "SYSID_MYGCS 255" in rover.detail
    assert items["uav1 clock"].ok, items["uav1 clock"].detail
    assert items["uav1 signing"].ok  # unsigned, but on loopback


def test_check_fails_a_long_guid_timeout_a_foreign_mygcs_and_a_rover_without_gcs_failsafe(tmp_path):
    items, uav, ugv = _run(tmp_path, {**COPTER_OK, "GUID_TIMEOUT": 3.0, "SYSID_MYGCS": 250},
                           {**ROVER_OK, "FS_GCS_ENABLE": 0})
    fs = items["uav1 failsafe"]
    assert not fs.ok
    assert "GUID_TIMEOUT over 1 s" in fs.detail, fs.detail
    assert "SYSID_MYGCS 250 is not the GCS's sysid 255" in fs.detail, fs.detail
    rover = items["ugv ugv1"]
    assert not rover.ok and "no GCS failsafe" in rover.detail, rover.detail
    # The other items still judged on their own.
    assert items["uav1 heartbeat"].ok and items["uav1 vision"].ok, (items["uav1 heartbeat"], items["uav1 vision"])
    assert set(uav.heard) <= READ_ONLY and set(ugv.heard) <= READ_ONLY


@pytest.mark.parametrize("url, ok", [
    ("udp:127.0.0.1:14550", True), ("udpin:127.0.0.1:14550", True), ("tcp:localhost:5760", True),
    ("udpin:0.0.0.0:14550", False), ("udp:192.168.1.20:14550", False), ("serial:/dev/ttyUSB0:57600", False),
])
def test_unsigned_mavlink_fails_off_loopback(url, ok):
    from gcs.config import load_config

    d = config_to_dict(load_config())
    d["team"]["followers"][0]["mavlink"] = url
    cfg = config_from_dict(d)
    f = cfg.team.followers[0]
    probe = Probe(cfg, links={f.name: MavlinkLink(url, target_system=f.sysid, name=f.name)})  # never opened
    item = check_uav_signing(probe, f)
    assert item.ok is ok, item.detail
    assert item.detail.startswith("off")
