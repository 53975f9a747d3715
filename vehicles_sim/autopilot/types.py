"""The simulated autopilot's vocabulary: MAVLink result/state enums, PX4 navigation
states and how HEARTBEAT reports them, setpoints in the project's frames, and limits."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from gcs.adapters.links import flavours as fl

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
OptVec3 = tuple[float | None, float | None, float | None]

OFFBOARD_SETPOINT_TIMEOUT_S = 0.5
"""PX4 leaves OFFBOARD (and refuses to enter it or arm in it) without a setpoint this recent."""
ATTITUDE_SETPOINT_VALID_S = 0.1
"""An attitude setpoint is flown this long at most: a stale one (the GCS stalled or
died mid-stream) is not held until COM_OF_LOSS_T - its thrust may be a descent's -
but replaced by a hold here (on vision; level on the barometer without it) until the
stream resumes or the offboard-loss failsafe takes over."""
VISION_TIMEOUT_S = 0.5
_VISION_FRESH_S = 0.06
"""Vision sampled within this (three samples at 50 Hz) is used as is; older, the
estimate runs on inertial dead reckoning until VISION_TIMEOUT_S."""
"""A position estimate whose newest vision sample is older than this is invalid."""
TAKEOFF_TRIGGER_M = 0.2
"""On the ground, a position target this far above the vehicle means 'take off'."""
FORCE_MAGIC = 21196
"""COMPONENT_ARM_DISARM param2 that forces (PX4, ArduPilot)."""
_VISION_STAMP_WINDOW_S = 1.0
"""A vision time stamp within this of our clock is taken as on our clock (same host)."""
_HOLD_RADIUS_M = 0.1
"""RTL: horizontal distance to home at which the landing starts."""
BATTERY_CELLS = 4
_CELL_V_EMPTY, _CELL_V_FULL = 3.6, 4.05  # PX4's BAT1_V_EMPTY / BAT1_V_CHARGED defaults
_DESCEND_GAIN_PER_S = 2.0
"""DESCEND: vertical-speed loop gain on the barometric climb rate."""
_SHAPE_GAIN_PER_S = (1.5, 1.5, 2.0)
"""Reference shaping: the position P gain per axis (PX4's MPC_XY_P / MPC_Z_P role)."""
_SHAPE_ACCEL_MPS2 = (1.5, 1.5, 2.0)
"""Reference shaping: acceleration limits, half the outer loop's so it keeps margin."""


class Result(IntEnum):
    """MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class LandedState(IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class Severity(IntEnum):
    """MAV_SEVERITY of the STATUSTEXT events."""

    CRITICAL = 2
    WARNING = 4
    NOTICE = 5
    INFO = 6


# PX4 custom main modes and AUTO sub modes: the numbers the GCS's link decodes, from
# the one table both sides read.
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO = fl.PX4_MAIN_MANUAL, fl.PX4_MAIN_ALTCTL, fl.PX4_MAIN_POSCTL, fl.PX4_MAIN_AUTO
MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = fl.PX4_MAIN_ACRO, fl.PX4_MAIN_OFFBOARD, fl.PX4_MAIN_STABILIZED
SUB_READY, SUB_TAKEOFF, SUB_LOITER = fl.PX4_AUTO_READY, fl.PX4_AUTO_TAKEOFF, fl.PX4_AUTO_LOITER
SUB_MISSION, SUB_RTL, SUB_LAND = fl.PX4_AUTO_MISSION, fl.PX4_AUTO_RTL, fl.PX4_AUTO_LAND

# MAV_MODE_FLAG bits.
FLAG_CUSTOM_MODE = 1
FLAG_AUTO = 4
FLAG_GUIDED = 8
FLAG_STABILIZE = 16
FLAG_MANUAL_INPUT = 64
FLAG_SAFETY_ARMED = 128
_AUTO_FLAGS = FLAG_AUTO | FLAG_GUIDED | FLAG_STABILIZE

# MAV_STATE.
STATE_STANDBY, STATE_ACTIVE, STATE_CRITICAL = 3, 4, 5


class Nav(IntEnum):
    """Navigation state (PX4's nav_state): what the vehicle is doing now."""

    POSCTL = 0
    AUTO_TAKEOFF = 1
    AUTO_LOITER = 2
    AUTO_LAND = 3
    AUTO_RTL = 4
    OFFBOARD = 5
    DESCEND = 6
    TERMINATION = 7


# nav state -> (main mode, sub mode, base mode flags) as PX4's HEARTBEAT reports them.
_REPORT: dict[Nav, tuple[int, int, int]] = {
    Nav.POSCTL: (MAIN_POSCTL, 0, FLAG_MANUAL_INPUT | FLAG_STABILIZE | FLAG_GUIDED),
    Nav.AUTO_TAKEOFF: (MAIN_AUTO, SUB_TAKEOFF, _AUTO_FLAGS),
    Nav.AUTO_LOITER: (MAIN_AUTO, SUB_LOITER, _AUTO_FLAGS),
    Nav.AUTO_LAND: (MAIN_AUTO, SUB_LAND, _AUTO_FLAGS),
    Nav.AUTO_RTL: (MAIN_AUTO, SUB_RTL, _AUTO_FLAGS),
    Nav.OFFBOARD: (MAIN_OFFBOARD, 0, _AUTO_FLAGS),
    Nav.DESCEND: (MAIN_AUTO, SUB_LAND, _AUTO_FLAGS),
    Nav.TERMINATION: (MAIN_MANUAL, 0, FLAG_MANUAL_INPUT),
}
_NEEDS_POSITION = frozenset({Nav.POSCTL, Nav.AUTO_TAKEOFF, Nav.AUTO_LOITER, Nav.AUTO_LAND, Nav.AUTO_RTL})


@dataclass(frozen=True, slots=True)
class AttitudeSetpoint:
    """SET_ATTITUDE_TARGET in ENU/FLU; None where the client's type_mask says ignore."""

    quaternion_wxyz: Quat | None
    body_rates_radps: OptVec3 = (None, None, None)
    """FLU body rates; with an attitude only the yaw rate is used (feed-forward)."""
    thrust: float | None = None
    """Normalised collective thrust 0..1 (clipped)."""


@dataclass(frozen=True, slots=True)
class PositionSetpoint:
    """SET_POSITION_TARGET_LOCAL_NED in ENU, per axis; None where ignored."""

    position_m: OptVec3 = (None, None, None)
    velocity_mps: OptVec3 = (None, None, None)
    accel_mps2: OptVec3 = (None, None, None)
    yaw_rad: float | None = None
    yaw_rate_radps: float | None = None


@dataclass(slots=True)
class _Failsafe:
    kind: str
    """'offboard_loss' or 'position_loss'."""
    t_start_s: float
    nav: Nav
    acting: bool
    """False during the COM_FAIL_ACT_T hold, True once the action runs."""


@dataclass(frozen=True, slots=True)
class Battery:
    remaining: float
    """0..1."""
    voltage_v: float
    current_a: float
    consumed_mah: float


def _finite_or_none(v: float | None) -> bool:
    return v is None or math.isfinite(v)


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v
