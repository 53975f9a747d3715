"""The simulated autopilot's parameter table: PX4 names, types, units and defaults.

Every parameter here exists in PX4 (v1.14/v1.15) under the same name and type, and
its default is PX4's except where a comment says why not. Each one takes effect in
:mod:`vehicles_sim.autopilot.commander` (or the node's MAVLink layer) when set, except
``MAV_SYS_ID`` and ``MAV_TYPE``, which, as on PX4, apply at the next start.

Wire encoding: PX4 advertises ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``, i.e.
an INT32 parameter travels in PARAM_VALUE / PARAM_SET as the four bytes of the integer
reinterpreted as the float ``param_value`` (not converted). :func:`encode_wire` and
:func:`decode_wire` do exactly that; the node advertises the capability to match.

Pure: no sockets, clocks or files.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import ClassVar

# MAV_PARAM_TYPE values (MAVLink common.xml).
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True, slots=True)
class ParamSpec:
    name: str
    param_type: int
    """MAV_PARAM_TYPE_INT32 or MAV_PARAM_TYPE_REAL32."""
    default: float
    min: float
    max: float
    unit: str
    description: str

    @property
    def is_int(self) -> bool:
        return self.param_type != MAV_PARAM_TYPE_REAL32


def _f(name: str, default: float, lo: float, hi: float, unit: str, description: str) -> ParamSpec:
    return ParamSpec(name, MAV_PARAM_TYPE_REAL32, float(default), float(lo), float(hi), unit, description)


def _i(name: str, default: int, lo: int, hi: int, unit: str, description: str) -> ParamSpec:
    return ParamSpec(name, MAV_PARAM_TYPE_INT32, float(default), float(lo), float(hi), unit, description)


# COM_OBL_RC_ACT values (PX4 commander): what to do after offboard loss.
OBL_POSITION, OBL_ALTITUDE, OBL_MANUAL, OBL_RETURN, OBL_LAND, OBL_HOLD, OBL_TERMINATE, OBL_DISARM = range(8)

SPECS: tuple[ParamSpec, ...] = tuple(
    sorted(
        (
            _f("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s",
               "Auto-disarm this long after landing (<= 0: never)"),
            _f("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, "s",
               "Auto-disarm this long after arming if the vehicle does not take off (<= 0: never)"),
            _f("COM_FAIL_ACT_T", 5.0, 0.0, 25.0, "s",
               "Failsafe delay: hold position this long before the failsafe action"),
            _f("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s",
               "Offboard setpoints older than this: offboard signal lost"),
            # PX4's default is 0 (Position mode), which needs RC sticks; this simulated
            # vehicle has no RC, so the table defaults to Land (4), the no-RC choice.
            _i("COM_OBL_RC_ACT", OBL_LAND, 0, 7, "",
               "Offboard loss action: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm"),
            _i("EKF2_EV_CTRL", 15, 0, 15, "",
               "External vision aiding: bit 0 horizontal position, 1 vertical position, 2 velocity, 3 yaw"),
            _f("EKF2_EV_DELAY", 0.0, 0.0, 300.0, "ms",
               "Vision measurement delay relative to the IMU (used when the sample has no usable time stamp)"),
            _i("MAV_SYS_ID", 1, 1, 250, "", "MAVLink system id (applies at the next start)"),
            _i("MAV_TYPE", 2, 0, 22, "", "MAV_TYPE reported in HEARTBEAT (2: quadrotor; applies at the next start)"),
            _f("MIS_TAKEOFF_ALT", 2.5, 0.0, 80.0, "m", "Take-off height above home"),
            _f("MPC_LAND_SPEED", 0.7, 0.1, 3.0, "m/s", "Landing descent speed"),
            _f("MPC_THR_HOVER", 0.5, 0.1, 0.8, "",
               "Hover thrust (normalised collective); the node sets the airframe's own value as default"),
            _f("MPC_THR_MAX", 1.0, 0.0, 1.0, "", "Maximum collective thrust in position-controlled flight"),
            _f("MPC_THR_MIN", 0.12, 0.05, 1.0, "", "Minimum collective thrust in position-controlled flight"),
            _f("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "deg", "Maximum tilt in air (also clips attitude setpoints)"),
            _f("MPC_TKO_SPEED", 1.5, 0.1, 5.0, "m/s", "Take-off climb speed"),
            _f("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "m/s", "Maximum horizontal speed of position control"),
            _f("MPC_Z_VEL_MAX_DN", 1.5, 0.1, 4.0, "m/s", "Maximum descent speed of position control"),
            _f("MPC_Z_VEL_MAX_UP", 3.0, 0.1, 8.0, "m/s", "Maximum climb speed of position control"),
            _f("SIM_BAT_DRAIN", 60.0, 1.0, 86400.0, "s", "Simulated battery: time to drain 100 % while armed"),
            _f("SIM_BAT_MIN_PCT", 50.0, 0.0, 100.0, "%", "Simulated battery: never below this charge"),
        ),
        key=lambda s: s.name,
    )
)
"""Sorted by name, as PX4 indexes its parameters; the index is the PARAM_VALUE index."""

BY_NAME: dict[str, ParamSpec] = {s.name: s for s in SPECS}


def encode_wire(spec: ParamSpec, value: float) -> float:
    """``param_value`` on the wire: the float itself, or an int's bytes as a float."""
    if spec.is_int:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_wire(param_type: int, wire: float) -> float:
    """The value a PARAM_SET carries, by the type it says it carries."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


class ParamError(ValueError):
    """An unknown parameter name or a value that cannot be set."""


class Params:
    """The current values; ``p["COM_OF_LOSS_T"]`` reads one (cheap: a dict lookup).

    ``defaults`` replaces table defaults (the node gives MAV_SYS_ID its follower's
    sysid and MPC_THR_HOVER the airframe's hover thrust); ``overrides`` are the
    config's ``[sim.uav].params`` and win over both.

    The class attributes are the flavour's table and wire rules (PX4 here;
    :class:`~vehicles_sim.autopilot.ardupilot_params.ArduPilotParams` is ArduPilot's):
    the MAVLink node reads ``specs`` / ``wire_value`` / ``value_from_set`` rather than
    this module's functions, so one parameter protocol serves both flavours.
    """

    flavour = "px4"
    specs: ClassVar[tuple[ParamSpec, ...]] = SPECS
    by_name: ClassVar[Mapping[str, ParamSpec]] = BY_NAME

    def __init__(self, *, defaults: Mapping[str, float] | None = None, overrides: Mapping[str, float] | None = None) -> None:
        self._values: dict[str, float] = {s.name: s.default for s in self.specs}
        self.changes = 0
        """Sets that changed a value since construction."""
        for src in (defaults or {}), (overrides or {}):
            for name, value in src.items():
                ok, reason = self.set(name, value)
                if not ok:
                    raise ParamError(f"{name}: {reason}")
        self.changes = 0

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __len__(self) -> int:
        return len(self.specs)

    def __iter__(self) -> Iterator[tuple[int, ParamSpec, float]]:
        for i, s in enumerate(self.specs):
            yield i, s, self._values[s.name]

    @classmethod
    def index(cls, name: str) -> int:
        for i, s in enumerate(cls.specs):
            if s.name == name:
                return i
        return -1

    @classmethod
    def spec(cls, name: str) -> ParamSpec | None:
        return cls.by_name.get(name)

    @staticmethod
    def wire_value(spec: ParamSpec, value: float) -> float:
        """PARAM_VALUE's ``param_value`` of a value (PX4: integers byte-wise)."""
        return encode_wire(spec, value)

    @staticmethod
    def value_from_set(spec: ParamSpec, param_type: int, wire: float) -> float | None:
        """The value a PARAM_SET of ``param_type`` carries for ``spec``, or None when PX4
        refuses it (an integer sent as a float or the other way round)."""
        if (param_type == MAV_PARAM_TYPE_INT32) != (spec.param_type == MAV_PARAM_TYPE_INT32):
            return None
        return decode_wire(param_type, wire)

    def set(self, name: str, value: float) -> tuple[bool, str]:
        """Set a value, clipped to the parameter's range (ints rounded); returns
        (accepted, reason). Unknown names and non-finite values are refused."""
        spec = self.by_name.get(name)
        if spec is None:
            return False, "unknown parameter"
        try:
            v = float(value)
        except (TypeError, ValueError):
            return False, f"not a number: {value!r}"
        if not math.isfinite(v):
            return False, "not finite"
        v = min(max(v, spec.min), spec.max)
        if spec.is_int:
            v = float(round(v))
        if self._values[name] != v:
            self._values[name] = v
            self.changes += 1
        return True, ""

    def as_dict(self) -> dict[str, float]:
        return dict(self._values)
