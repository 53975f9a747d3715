"""The simulated autopilot's parameter table in ArduPilot flavour: ArduCopter names,
types, units and defaults (``[[team.followers]] autopilot = "ardupilot"``).

Every parameter on the wire here exists in ArduCopter (4.5) under the same name, and
its default is ArduCopter's except where a comment says why not (a mocap lab's
ExternalNav setup and a GCS failsafe that lands: this vehicle has no RC). Units are
ArduPilot's own (cm, cm/s, centidegrees, ms) on the wire.

The flight code the two flavours share (:mod:`vehicles_sim.autopilot.commander` and
:mod:`~vehicles_sim.autopilot.control`) reads PX4 names; :class:`ArduPilotParams`
answers those reads from the ArduPilot values (``MPC_LAND_SPEED`` is ``LAND_SPEED /
100``...), so both flavours fly the same code with their own tables. Those derived
names are not parameters of this vehicle: a PARAM_SET or PARAM_REQUEST_READ of one is
ignored, as ArduPilot ignores an unknown name.

Wire encoding: ArduPilot sends every value as a float cast (``MAV_PROTOCOL_CAPABILITY_
PARAM_ENCODE_C_CAST``), with its own MAV_PARAM_TYPE (INT8, INT16, INT32, REAL32), and
takes a PARAM_SET whatever type it says it carries, casting the float.

Pure: no sockets, clocks or files.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import ClassVar

from vehicles_sim.autopilot.px4_params import MAV_PARAM_TYPE_REAL32, ParamSpec, Params

# MAV_PARAM_TYPE values ArduPilot uses besides REAL32 (MAVLink common.xml).
MAV_PARAM_TYPE_INT8 = 2
MAV_PARAM_TYPE_INT16 = 4
MAV_PARAM_TYPE_INT32 = 6

GUID_OPTIONS_THRUST_AS_THRUST = 1 << 3
"""GUID_OPTIONS bit 3 "SetAttitudeTarget interprets Thrust As Thrust"; clear, the thrust
of SET_ATTITUDE_TARGET is a climb-rate demand (0.5 holds the height)."""
EK3_SRC_EXTNAV = 6
"""EK3_SRC1_POSXY / POSZ / YAW value for ExternalNav (mocap through VISION_POSITION_ESTIMATE)."""

# FS_GCS_ENABLE values (ArduCopter): what the GCS failsafe does in flight.
FS_GCS_DISABLED = 0
FS_GCS_RTL = 1
FS_GCS_SMARTRTL_RTL = 3
FS_GCS_SMARTRTL_LAND = 4
FS_GCS_LAND = 5
FS_GCS_AUTO_DO_LAND_START_RTL = 6
FS_GCS_BRAKE_LAND = 7


def _f(name: str, default: float, lo: float, hi: float, unit: str, description: str) -> ParamSpec:
    return ParamSpec(name, MAV_PARAM_TYPE_REAL32, float(default), float(lo), float(hi), unit, description)


def _i(name: str, ptype: int, default: int, lo: int, hi: int, unit: str, description: str) -> ParamSpec:
    return ParamSpec(name, ptype, float(default), float(lo), float(hi), unit, description)


I8, I16, I32 = MAV_PARAM_TYPE_INT8, MAV_PARAM_TYPE_INT16, MAV_PARAM_TYPE_INT32

SPECS: tuple[ParamSpec, ...] = tuple(
    sorted(
        (
            _i("ANGLE_MAX", I16, 3000, 1000, 8000, "cdeg", "Maximum lean angle in all flight modes"),
            _i("DISARM_DELAY", I8, 10, 0, 127, "s",
               "Auto-disarm this long after landing, or after arming without a take-off (0: never)"),
            # ArduCopter's default is 3 (GPS); a mocap lab sets ExternalNav (6).
            _i("EK3_SRC1_POSXY", I8, EK3_SRC_EXTNAV, 0, 6, "",
               "EKF3 horizontal position source: 0 None, 3 GPS, 4 Beacon, 6 ExternalNav"),
            _i("EK3_SRC1_POSZ", I8, EK3_SRC_EXTNAV, 0, 6, "",
               "EKF3 vertical position source: 1 Baro, 2 RangeFinder, 3 GPS, 6 ExternalNav (default 1 in ArduCopter)"),
            _i("EK3_SRC1_YAW", I8, EK3_SRC_EXTNAV, 0, 6, "",
               "EKF3 yaw source: 1 Compass, 6 ExternalNav (default 1 in ArduCopter)"),
            _i("FRAME_CLASS", I8, 1, 1, 1, "", "Frame class (1: quad; applies at the next start)"),
            # ArduCopter's default is 0 (disabled); this vehicle has no RC to fall back
            # on, so a lost GCS lands it (5), the PX4 table's COM_OBL_RC_ACT choice.
            _i("FS_GCS_ENABLE", I8, FS_GCS_LAND, 0, 7, "",
               "GCS failsafe on loss of the GCS heartbeat: 0 Disabled, 1 RTL, 3 SmartRTL or RTL, "
               "4 SmartRTL or Land, 5 Land, 6 DO_LAND_START or RTL, 7 Brake or Land"),
            _f("FS_GCS_TIMEOUT", 5.0, 2.0, 120.0, "s", "No heartbeat from SYSID_MYGCS this long: GCS failsafe"),
            _i("FS_EKF_ACTION", I8, 1, 1, 3, "", "EKF failsafe action (1: Land; 2 AltHold and 3 Land-even-in-Stabilize land here too)"),
            _i("GUID_OPTIONS", I32, 0, 0, 0xFFFF, "",
               "Guided options bitmask; bit 3 (8): SetAttitudeTarget interprets Thrust As Thrust"),
            _f("GUID_TIMEOUT", 3.0, 0.1, 5.0, "s",
               "Guided velocity/acceleration/angle targets older than this: stop (hold)"),
            _i("LAND_SPEED", I16, 50, 30, 200, "cm/s", "Descent speed of the final landing stage"),
            _f("MOT_THST_HOVER", 0.35, 0.125, 0.6875, "",
               "Hover thrust (normalised collective); the node sets the airframe's own value as default"),
            _i("PILOT_TKOFF_ALT", I16, 0, 0, 1000, "cm",
               "Take-off height when a take-off gives none (0: 2.5 m here; ArduCopter takes the command's)"),
            _f("SIM_BAT_DRAIN", 60.0, 1.0, 86400.0, "s", "Simulated battery (tandem): time to drain 100 % while armed"),
            _f("SIM_BAT_MIN_PCT", 50.0, 0.0, 100.0, "%", "Simulated battery (tandem): never below this charge"),
            _i("SYSID_MYGCS", I16, 255, 1, 255, "", "The ground station whose heartbeat the GCS failsafe watches"),
            _i("SYSID_THISMAV", I16, 1, 1, 255, "", "MAVLink system id (applies at the next start)"),
            _i("VISO_DELAY_MS", I16, 10, 0, 250, "ms",
               "Vision delay relative to the IMU (used when the sample has no usable time stamp)"),
            # ArduCopter's default is 0 (none); a mocap lab sets MAVLink (1).
            _i("VISO_TYPE", I8, 1, 0, 3, "", "Visual odometry camera: 0 None, 1 MAVLink"),
            _i("WPNAV_SPEED", I16, 1000, 10, 2000, "cm/s", "Horizontal speed of position control"),
            _i("WPNAV_SPEED_DN", I16, 150, 10, 500, "cm/s",
               "Descent speed of position control (and of a SET_ATTITUDE_TARGET climb-rate thrust of 0)"),
            _i("WPNAV_SPEED_UP", I16, 250, 10, 1000, "cm/s",
               "Climb speed of position control (and of a SET_ATTITUDE_TARGET climb-rate thrust of 1)"),
        ),
        key=lambda s: s.name,
    )
)
"""Sorted by name; the index is the PARAM_VALUE index."""

BY_NAME: dict[str, ParamSpec] = {s.name: s for s in SPECS}

# What the shared flight code reads (PX4 names) from the ArduPilot values.
_DERIVED: dict[str, Callable[[Mapping[str, float]], float]] = {
    "COM_DISARM_LAND": lambda v: v["DISARM_DELAY"] if v["DISARM_DELAY"] > 0 else -1.0,
    "COM_DISARM_PRFLT": lambda v: v["DISARM_DELAY"] if v["DISARM_DELAY"] > 0 else -1.0,
    # Vision aids the EKF only from a MAVLink camera set as its position source.
    "EKF2_EV_CTRL": lambda v: 15.0 if v["VISO_TYPE"] != 0 and v["EK3_SRC1_POSXY"] == EK3_SRC_EXTNAV else 0.0,
    "EKF2_EV_DELAY": lambda v: v["VISO_DELAY_MS"],
    "MAV_SYS_ID": lambda v: v["SYSID_THISMAV"],
    "MAV_TYPE": lambda v: 2.0,  # FRAME_CLASS 1 (quad): MAV_TYPE_QUADROTOR
    "MIS_TAKEOFF_ALT": lambda v: v["PILOT_TKOFF_ALT"] / 100.0 if v["PILOT_TKOFF_ALT"] > 0 else 2.5,
    "MPC_LAND_SPEED": lambda v: v["LAND_SPEED"] / 100.0,
    "MPC_THR_HOVER": lambda v: v["MOT_THST_HOVER"],
    "MPC_THR_MAX": lambda v: 1.0,
    "MPC_THR_MIN": lambda v: 0.12,
    "MPC_TILTMAX_AIR": lambda v: v["ANGLE_MAX"] / 100.0,
    "MPC_TKO_SPEED": lambda v: v["WPNAV_SPEED_UP"] / 100.0,
    "MPC_XY_VEL_MAX": lambda v: v["WPNAV_SPEED"] / 100.0,
    "MPC_Z_VEL_MAX_DN": lambda v: v["WPNAV_SPEED_DN"] / 100.0,
    "MPC_Z_VEL_MAX_UP": lambda v: v["WPNAV_SPEED_UP"] / 100.0,
}


class ArduPilotParams(Params):
    """ArduCopter's parameters; ``p["GUID_TIMEOUT"]`` reads one, ``p["MPC_LAND_SPEED"]``
    reads what the shared flight code needs, derived from them (see the module
    docstring). ``defaults`` / ``overrides`` as for PX4 (ArduPilot names)."""

    flavour = "ardupilot"
    specs: ClassVar[tuple[ParamSpec, ...]] = SPECS
    by_name: ClassVar[Mapping[str, ParamSpec]] = BY_NAME  # the base's declared types (mypyc insists)

    def __init__(self, *, defaults: Mapping[str, float] | None = None, overrides: Mapping[str, float] | None = None) -> None:
        self._derived: dict[str, float] = {}
        super().__init__(defaults=defaults, overrides=overrides)
        self._derive()

    def _derive(self) -> None:
        self._derived = {name: float(f(self._values)) for name, f in _DERIVED.items()}

    def __getitem__(self, name: str) -> float:
        v = self._values.get(name)
        return v if v is not None else self._derived[name]

    def set(self, name: str, value: float) -> tuple[bool, str]:
        ok, reason = super().set(name, value)
        if ok and getattr(self, "_derived", None) is not None:
            self._derive()
        return ok, reason

    @staticmethod
    def wire_value(spec: ParamSpec, value: float) -> float:
        """ArduPilot casts: the value itself as a float, integers included."""
        return float(value)

    @staticmethod
    def value_from_set(spec: ParamSpec, param_type: int, wire: float) -> float | None:
        """ArduPilot takes the float and casts it to the parameter's own type."""
        return float(wire)
