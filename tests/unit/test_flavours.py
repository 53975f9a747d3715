"""ArduPilot vehicle classes from HEARTBEAT.type (gcs/adapters/links/flavours.py): the
copter mode table only for ArduCopter's types, as pymavlink and QGroundControl have them."""

import os

os.environ["MAVLINK20"] = "1"

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs.adapters.links.flavours import (
    ARDUCOPTER_MODES,
    ardupilot_modes,
    decode_mode,
    driven_autopilot,
    set_mode_params,
)

AP = mav2.MAV_AUTOPILOT_ARDUPILOTMEGA


@pytest.mark.parametrize("vtype", [mav2.MAV_TYPE_QUADROTOR, mav2.MAV_TYPE_HEXAROTOR, mav2.MAV_TYPE_OCTOROTOR,
                                   mav2.MAV_TYPE_TRICOPTER, mav2.MAV_TYPE_COAXIAL, mav2.MAV_TYPE_HELICOPTER,
                                   mav2.MAV_TYPE_DECAROTOR, mav2.MAV_TYPE_DODECAROTOR])
def test_arducopter_types_get_the_copter_modes(vtype):
    assert ardupilot_modes(vtype) is ARDUCOPTER_MODES
    assert decode_mode(AP, vtype, 4) == "GUIDED"
    # The same class as pymavlink's own table (ArduPilot's GCS tools).
    assert mavutil.mode_mapping_bynumber(vtype)[4] == "GUIDED"


def test_a_generic_vehicle_is_not_taken_for_a_copter():
    # ArduCopter never reports MAV_TYPE_GENERIC (it reports a quadrotor instead); a
    # generic ArduPilot vehicle's mode 4 is not known to be GUIDED, so the GCS must not
    # command "GUIDED" by ArduCopter's number.
    assert mavutil.mode_mapping_bynumber(mav2.MAV_TYPE_GENERIC) is None
    assert decode_mode(AP, mav2.MAV_TYPE_GENERIC, 4) == "UNKNOWN(4)"
    with pytest.raises(ValueError, match="unknown ArduPilot mode"):
        set_mode_params(AP, mav2.MAV_TYPE_GENERIC, "GUIDED")


def test_a_rover_keeps_its_own_modes():
    assert decode_mode(AP, mav2.MAV_TYPE_GROUND_ROVER, 15) == "GUIDED"
    assert set_mode_params(AP, mav2.MAV_TYPE_GROUND_ROVER, "HOLD")[1] == 4.0


def test_driven_autopilot_follows_the_heartbeat_or_the_forced_flavour():
    """``[mavlink] flavour``: auto drives what the heartbeat says; a forced flavour is
    driven whatever a heartbeat of no known flavour says, and the other known flavour is
    refused (None: the link's refusal)."""
    px4, other = mav2.MAV_AUTOPILOT_PX4, mav2.MAV_AUTOPILOT_GENERIC
    assert driven_autopilot("auto", AP) == AP and driven_autopilot("auto", other) == other
    assert driven_autopilot("ardupilot", AP) == AP and driven_autopilot("ardupilot", other) == AP
    assert driven_autopilot("px4", other) == px4
    assert driven_autopilot("px4", AP) is None and driven_autopilot("ardupilot", px4) is None
