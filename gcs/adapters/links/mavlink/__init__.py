"""MAVLink 2 for the workstation (and the simulated autopilot's shared parts).

- :mod:`.link` - :class:`MavlinkLink`, the GCS side of one autopilot link;
- :mod:`.transport` - URL, pymavlink connection, the one reader thread;
- :mod:`.codec` - pure encode/decode of setpoints and vision (ENU/FLU <-> NED/FRD);
- :mod:`.commands` - :class:`CommandHandle`, acks, retries, parameters;
- :mod:`.actions` - arm, offboard, land, ... as each flavour's commands (a base of the link);
- :mod:`.vision` - mocap poses to the autopilot's estimator (a base of the link);
- :mod:`.peer_lock` - a ``udpin`` link's lock onto its one vehicle address;
- :mod:`.ardupilot` - an ArduPilot's EKF origin and GUID_OPTIONS handshake;
- :mod:`.status` - :class:`LinkStatus`, :class:`LinkCounters`, link quality;
- :mod:`.flavours` - PX4 and ArduPilot modes;
- :mod:`.signing` - signing with replay protection, parser set-up, keys from config.

The public names are re-exported here: ``from gcs.adapters.links.mavlink import
MavlinkLink``.
"""

from __future__ import annotations

import os

# Must precede the first import of pymavlink.mavutil, which picks the wire protocol from it.
os.environ["MAVLINK20"] = "1"

from gcs.adapters.links.mavlink.codec import CodecError
from gcs.adapters.links.mavlink.commands import MAV_RESULT_NAMES, CommandHandle
from gcs.adapters.links.flavours import (
    ARDUCOPTER_MODES,
    ARDUPILOT_OFFBOARD_MODES,
    PX4_AUTO_SUB_MODES,
    PX4_MAIN_MODES,
    PX4_MAIN_OFFBOARD,
    PX4_MODES,
    PX4_POSCTL_SUB_MODES,
    autopilot_flavour,
    decode_mode,
    mode_accepts_setpoints,
    px4_custom_mode,
)
from gcs.adapters.links.mavlink.link import MavlinkLink
from gcs.adapters.links.mavlink.signing import (
    ReplayGuard,
    signing_key_from_config,
    signing_timestamp_now,
)
from gcs.adapters.links.mavlink.status import LinkCounters, LinkStatus
from gcs.adapters.links.url import MavlinkUrl, parse_mavlink_url

__all__ = [
    "ARDUCOPTER_MODES",
    "ARDUPILOT_OFFBOARD_MODES",
    "MAV_RESULT_NAMES",
    "PX4_AUTO_SUB_MODES",
    "PX4_MAIN_MODES",
    "PX4_MAIN_OFFBOARD",
    "PX4_MODES",
    "PX4_POSCTL_SUB_MODES",
    "CodecError",
    "CommandHandle",
    "LinkCounters",
    "LinkStatus",
    "MavlinkLink",
    "MavlinkUrl",
    "ReplayGuard",
    "autopilot_flavour",
    "decode_mode",
    "mode_accepts_setpoints",
    "parse_mavlink_url",
    "px4_custom_mode",
    "signing_key_from_config",
    "signing_timestamp_now",
]
