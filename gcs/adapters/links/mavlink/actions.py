"""What the station asks of a vehicle (arm, offboard, land, ...) as its flavour's MAVLink commands.

Apart from :mod:`.link` because it is the intent-to-command table (MAVSDK's ``action``
subsystem): which MAV_CMD, which parameters, which mode for PX4 or ArduPilot. It sends
nothing itself and keeps no state: every method hands one request to the link's
:class:`~.commands.Commands` (acks, retries, timeouts) and returns its
:class:`~.commands.CommandHandle`. :class:`VehicleActions` is a base of
:class:`~.link.MavlinkLink`, so ``link.arm()`` stays one call.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import math
import threading
from collections.abc import Sequence
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs.adapters.links.flavours import autopilot_flavour, set_mode_params
from gcs.adapters.links.mavlink.commands import CommandHandle, Commands, failed
from gcs.core.interfaces import Request


class VehicleActions:
    """The commands of :class:`~.link.MavlinkLink` (its base; see the module docstring).

    The link provides ``commands``, ``name``, the heartbeat's ``_autopilot`` and
    ``_vehicle_type`` (-1 before one) under ``_lock``, and ``_is_ardupilot()``."""

    commands: Commands
    name: str
    _lock: threading.Lock
    _autopilot: int
    _vehicle_type: int

    def command_long(self, command: int, params: Sequence[float] = (), **kw: Any) -> CommandHandle:
        """COMMAND_LONG with ack, retries and timeout (see :meth:`.commands.Commands.command_long`)."""
        return self.commands.command_long(command, params, **kw)

    def arm(self) -> CommandHandle:
        return self.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), name="arm")

    def disarm(self, force: bool = False) -> CommandHandle:
        """Disarm; ``force`` (param2 = 21196) disarms in flight too: motors stop."""
        return self.command_long(
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 21196.0 if force else 0.0), name="disarm"
        )

    def set_mode(self, mode: str) -> CommandHandle:
        """MAV_CMD_DO_SET_MODE to a mode name of the autopilot's flavour (PX4 names such as
        ``OFFBOARD``/``AUTO_LAND``, ArduPilot names such as ``GUIDED``). Needs a heartbeat
        first, to know the flavour."""
        with self._lock:
            autopilot, vtype = self._autopilot, self._vehicle_type
        label = f"set_mode {mode}"
        try:
            params = set_mode_params(autopilot, vtype, mode)
        except ValueError as exc:
            return failed(label, mavlink2.MAV_CMD_DO_SET_MODE, str(exc))
        return self.command_long(mavlink2.MAV_CMD_DO_SET_MODE, params, name=label)

    def set_mode_offboard(self, *, nogps: bool = False) -> CommandHandle:
        """The mode that takes external setpoints: PX4 OFFBOARD (main mode 6);
        ArduPilot GUIDED (4), or GUIDED_NOGPS (20) with ``nogps``.

        ArduCopter's GUIDED takes both attitude and position targets but needs a
        position estimate (mocap vision gives one); GUIDED_NOGPS takes attitude targets
        only. (ArduCopter reads SET_ATTITUDE_TARGET.thrust as thrust only with
        GUID_OPTIONS bit 3; otherwise as a climb rate.)
        """
        with self._lock:
            flavour = autopilot_flavour(self._autopilot) if self._autopilot >= 0 else "unknown"
        if flavour == "ardupilot":
            return self.set_mode("GUIDED_NOGPS" if nogps else "GUIDED")
        return self.set_mode("OFFBOARD")

    def land(self) -> CommandHandle:
        """Land here: ArduPilot's LAND mode (custom mode 9); otherwise MAV_CMD_NAV_LAND
        (yaw, latitude, longitude unset: NaN per the spec)."""
        if self._is_ardupilot():
            return self.set_mode("LAND")
        return self.command_long(mavlink2.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, 0.0), name="land")

    def takeoff(self, alt_m: float) -> CommandHandle:
        """MAV_CMD_NAV_TAKEOFF. ``alt_m`` goes out as param7 unchanged: ArduPilot reads
        it relative to home, PX4 as AMSL (NaN there means PX4's MIS_TAKEOFF_ALT)."""
        return self.command_long(
            mavlink2.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, float(alt_m)), name="takeoff"
        )

    def set_message_interval(self, msg_id: int, hz: float | None) -> CommandHandle:
        """Stream ``msg_id`` at ``hz``; 0 stops it, None restores the autopilot's default."""
        if hz is None:
            interval_us = 0.0
        elif hz <= 0:
            interval_us = -1.0
        else:
            interval_us = 1e6 / hz
        return self.command_long(
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), interval_us), name=f"set_message_interval {msg_id}"
        )

    def request_message(self, msg_id: int) -> CommandHandle:
        """MAV_CMD_REQUEST_MESSAGE: the autopilot sends ``msg_id`` once (see ``message()``)."""
        return self.command_long(mavlink2.MAV_CMD_REQUEST_MESSAGE, (float(msg_id),), name=f"request_message {msg_id}")

    def execute(self, request: Request) -> CommandHandle:
        """The station's 'offboard' | 'arm' | 'disarm' | 'land' as commands."""
        if request.vehicle != self.name:
            return failed(request.action, -1, f"request for {request.vehicle!r} on link {self.name!r}")
        actions = {"offboard": self.set_mode_offboard, "arm": self.arm, "disarm": self.disarm, "land": self.land}
        act = actions.get(request.action)
        if act is None:
            return failed(request.action, -1, f"unknown action {request.action!r}")
        return act()

    def set_param(self, name: str, value: float, *, param_type: int | None = None) -> CommandHandle:
        """PARAM_SET, resolved by the PARAM_VALUE echo. An int is sent as INT32 unless
        ``param_type`` says otherwise (PX4 byte-wise encoding, ArduPilot cast). The handle
        fails with ``"rejected"`` when the echoed value differs (the autopilot kept its
        value); ``value`` is what the autopilot now holds."""
        return self.commands.param_request(name, value, param_type)

    def get_param(self, name: str) -> CommandHandle:
        """PARAM_REQUEST_READ by name; the handle's ``value`` is the autopilot's."""
        return self.commands.param_request(name, None, None)
