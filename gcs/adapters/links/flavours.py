"""Autopilot flavours: PX4 and ArduPilot mode numbers, in one place.

Pure tables and functions (no sockets, no threads), imported by the GCS link (to decode
HEARTBEAT and build DO_SET_MODE) and by the simulated PX4-like autopilot (to report its
modes), so that both sides of the wire read the same numbers.
"""

from __future__ import annotations

import os

# Before the first pymavlink import anywhere (mavutil picks the wire protocol from it).
os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

# --- PX4 -----------------------------------------------------------------------------

# PX4 custom_mode: bits 16-23 main mode, bits 24-31 sub mode (px4_custom_mode.h).
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7

PX4_AUTO_READY = 1
PX4_AUTO_TAKEOFF = 2
PX4_AUTO_LOITER = 3
PX4_AUTO_MISSION = 4
PX4_AUTO_RTL = 5
PX4_AUTO_LAND = 6

PX4_MAIN_MODES: dict[int, str] = {
    PX4_MAIN_MANUAL: "MANUAL",
    PX4_MAIN_ALTCTL: "ALTCTL",
    PX4_MAIN_POSCTL: "POSCTL",
    PX4_MAIN_AUTO: "AUTO",
    PX4_MAIN_ACRO: "ACRO",
    PX4_MAIN_OFFBOARD: "OFFBOARD",
    PX4_MAIN_STABILIZED: "STABILIZED",
    8: "RATTITUDE",
    9: "SIMPLE",
    10: "TERMINATION",
}
PX4_AUTO_SUB_MODES: dict[int, str] = {
    PX4_AUTO_READY: "AUTO_READY",
    PX4_AUTO_TAKEOFF: "AUTO_TAKEOFF",
    PX4_AUTO_LOITER: "AUTO_LOITER",
    PX4_AUTO_MISSION: "AUTO_MISSION",
    PX4_AUTO_RTL: "AUTO_RTL",
    PX4_AUTO_LAND: "AUTO_LAND",
    7: "AUTO_RTGS",
    8: "AUTO_FOLLOW_TARGET",
    9: "AUTO_PRECLAND",
    10: "AUTO_VTOL_TAKEOFF",
}
PX4_POSCTL_SUB_MODES: dict[int, str] = {1: "POSCTL_ORBIT", 2: "POSCTL_SLOW"}

PX4_MODES: dict[str, tuple[int, int]] = {
    **{name: (main, 0) for main, name in PX4_MAIN_MODES.items()},
    **{name: (PX4_MAIN_AUTO, sub) for sub, name in PX4_AUTO_SUB_MODES.items()},
    **{name: (PX4_MAIN_POSCTL, sub) for sub, name in PX4_POSCTL_SUB_MODES.items()},
}
"""Mode name -> (main, sub), for MAV_CMD_DO_SET_MODE's param2/param3."""


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT.custom_mode of a main and sub mode."""
    return ((main & 0xFF) << 16) | ((sub & 0xFF) << 24)


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 HEARTBEAT.custom_mode; the inverse of :func:`px4_custom_mode`."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


# --- ArduPilot -------------------------------------------------------------------------

# ArduCopter custom_mode numbers (ArduCopter/mode.h).
ARDUCOPTER_MODES: dict[int, str] = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    11: "DRIFT",
    13: "SPORT",
    14: "FLIP",
    15: "AUTOTUNE",
    16: "POSHOLD",
    17: "BRAKE",
    18: "THROW",
    19: "AVOID_ADSB",
    20: "GUIDED_NOGPS",
    21: "SMART_RTL",
    22: "FLOWHOLD",
    23: "FOLLOW",
    24: "ZIGZAG",
    25: "SYSTEMID",
    26: "AUTOROTATE",
    27: "AUTO_RTL",
    28: "TURTLE",
}
ARDUPILOT_OFFBOARD_MODES = frozenset({"GUIDED", "GUIDED_NOGPS"})
"""ArduPilot modes that take external setpoints (SET_ATTITUDE_TARGET / SET_POSITION_TARGET_*)."""

# ArduCopter's HEARTBEAT.type values, as pymavlink's mode table has them. Not
# MAV_TYPE_GENERIC: ArduCopter never sends it (GCS_Copter::frame_type() reports a
# quadrotor or helicopter instead, so that ground stations know the modes), and neither
# QGroundControl nor pymavlink reads a generic vehicle as a copter: decoding its modes
# with ArduCopter's numbers would be a guess, and GUIDED might be another mode.
_COPTER_TYPES = frozenset(
    {
        mavlink2.MAV_TYPE_QUADROTOR,
        mavlink2.MAV_TYPE_DECAROTOR,
        mavlink2.MAV_TYPE_COAXIAL,
        mavlink2.MAV_TYPE_HELICOPTER,
        mavlink2.MAV_TYPE_HEXAROTOR,
        mavlink2.MAV_TYPE_OCTOROTOR,
        mavlink2.MAV_TYPE_TRICOPTER,
        mavlink2.MAV_TYPE_DODECAROTOR,
    }
)


def ardupilot_modes(vehicle_type: int) -> dict[int, str]:
    """custom_mode number -> name for an ArduPilot vehicle of MAV_TYPE ``vehicle_type``
    (ArduCopter's table for copters, pymavlink's for Rover, Plane, Sub)."""
    if vehicle_type in _COPTER_TYPES:
        return ARDUCOPTER_MODES
    return mavutil.mode_mapping_bynumber(vehicle_type) or {}


# --- either ----------------------------------------------------------------------------

FLAVOUR_AUTOPILOT: dict[str, int] = {
    "px4": mavlink2.MAV_AUTOPILOT_PX4,
    "ardupilot": mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
}
"""A forced flavour (``[mavlink] flavour``) -> the HEARTBEAT.autopilot it stands for."""

EKF_ORIGIN = (47.397742, 8.545594, 488.0)
"""(latitude deg, longitude deg, altitude m AMSL) the GCS gives an ArduPilot as its EKF
origin (SET_GPS_GLOBAL_ORIGIN), the geodetic point of the lab's local frame: PX4 SITL's
default home, which the simulated vehicles also use."""


def autopilot_flavour(autopilot: int) -> str:
    """'px4', 'ardupilot' or 'other' from HEARTBEAT.autopilot (MAV_AUTOPILOT)."""
    if autopilot == mavlink2.MAV_AUTOPILOT_PX4:
        return "px4"
    if autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return "ardupilot"
    return "other"


def driven_autopilot(flavour: str, autopilot: int) -> int | None:
    """The MAV_AUTOPILOT a link with ``[mavlink] flavour`` (auto, px4, ardupilot) drives
    when a heartbeat says ``autopilot``: the heartbeat's with ``auto``, otherwise the
    forced flavour's; None when the heartbeat names the other known flavour (a refusal)."""
    if flavour == "auto":
        return autopilot
    said = autopilot_flavour(autopilot)
    if said in FLAVOUR_AUTOPILOT and said != flavour:
        return None
    return FLAVOUR_AUTOPILOT[flavour]


def decode_mode(autopilot: int, vehicle_type: int, custom_mode: int) -> str:
    """The mode name of a HEARTBEAT: PX4 main/sub modes (``AUTO_LAND``, ``OFFBOARD``...),
    ArduPilot's per-vehicle custom modes (``GUIDED``...); ``UNKNOWN(...)`` otherwise."""
    flavour = autopilot_flavour(autopilot)
    if flavour == "px4":
        main, sub = px4_main_sub(custom_mode)
        if main == PX4_MAIN_AUTO:
            return PX4_AUTO_SUB_MODES.get(sub, "AUTO")
        if main == PX4_MAIN_POSCTL and sub in PX4_POSCTL_SUB_MODES:
            return PX4_POSCTL_SUB_MODES[sub]
        return PX4_MAIN_MODES.get(main, f"UNKNOWN({main},{sub})")
    if flavour == "ardupilot":
        return ardupilot_modes(vehicle_type).get(custom_mode, f"UNKNOWN({custom_mode})")
    return f"UNKNOWN({custom_mode})"


def mode_accepts_setpoints(autopilot: int, vehicle_type: int, custom_mode: int) -> bool:
    """True in PX4 OFFBOARD and ArduPilot GUIDED / GUIDED_NOGPS."""
    flavour = autopilot_flavour(autopilot)
    if flavour == "px4":
        return px4_main_sub(custom_mode)[0] == PX4_MAIN_OFFBOARD
    if flavour == "ardupilot":
        return decode_mode(autopilot, vehicle_type, custom_mode) in ARDUPILOT_OFFBOARD_MODES
    return False


def set_mode_params(autopilot: int, vehicle_type: int, mode: str) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE's (param1 base mode, param2, param3) for a mode name of the
    autopilot's flavour. Raises ValueError with a one-line reason for an unknown mode
    or flavour."""
    base = float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    flavour = autopilot_flavour(autopilot) if autopilot >= 0 else "unknown"
    if flavour == "px4":
        if mode not in PX4_MODES:
            raise ValueError(f"unknown PX4 mode {mode!r}")
        main, sub = PX4_MODES[mode]
        return base, float(main), float(sub)
    if flavour == "ardupilot":
        numbers = {v: k for k, v in ardupilot_modes(vehicle_type).items()}
        if mode not in numbers:
            raise ValueError(f"unknown ArduPilot mode {mode!r}")
        return base, float(numbers[mode]), 0.0
    raise ValueError(f"autopilot flavour {flavour}: no heartbeat yet or unsupported")
