"""The handshake a link runs with an ArduPilot before it can fly it: EKF origin and GUID_OPTIONS.

Apart from :mod:`.link` because it is one flavour's state machine (steps, retries, what
the autopilot confirmed), run from the reader thread's tick, that a PX4 link never
enters. Once an ArduPilot's heartbeat is heard (and the link is not passive) the link:

- sets the EKF origin: SET_GPS_GLOBAL_ORIGIN, resent each second until GPS_GLOBAL_ORIGIN
  answers (also sent before the first vision pose, :meth:`ArduPilotSetup.send_origin`),
  since ArduPilot fuses no vision position without one;
- sets GUID_OPTIONS bit 3 (other bits kept: read, then written), so that
  SET_ATTITUDE_TARGET's thrust is thrust, not ArduCopter's default climb-rate demand;
  the link holds attitude targets back until :attr:`ArduPilotSetup.thrust_is_thrust`.
  Only on ArduCopter's vehicle types: on ArduPilot Rover the bit means something else.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs.adapters.links.mavlink.commands import CommandHandle, Commands
from gcs.adapters.links.mavlink.transport import RateLimitedLog

log = logging.getLogger("tandem.mavlink")

SETUP_PERIOD_NS = 1_000_000_000
"""How often an unanswered step is retried."""
_PARAM_POLL_NS = 50_000_000
"""How soon the next tick looks again at a pending GUID_OPTIONS read or write."""
GUID_OPTIONS_THRUST_AS_THRUST = 1 << 3
"""ArduCopter GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is thrust (not a climb rate)."""
MULTIROTOR_TYPES = frozenset((
    mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_TYPE_HEXAROTOR, mavlink2.MAV_TYPE_OCTOROTOR,
    mavlink2.MAV_TYPE_TRICOPTER, mavlink2.MAV_TYPE_COAXIAL, mavlink2.MAV_TYPE_HELICOPTER,
    mavlink2.MAV_TYPE_DECAROTOR, mavlink2.MAV_TYPE_DODECAROTOR,
))
"""ArduCopter's vehicle types (HEARTBEAT.type): the only ones GUID_OPTIONS bit 3 is set on."""


class ArduPilotSetup:
    """One link's ArduPilot handshake (reader thread; see the module docstring).

    ``send``: sends one message on the link; ``commands``: the link's parameter
    protocol; ``ekf_origin``: (latitude deg, longitude deg, altitude m AMSL)."""

    def __init__(self, *, name: str, target_system: int, ekf_origin: tuple[float, float, float],
                 send: Callable[[Any], Any], commands: Commands, warn: RateLimitedLog) -> None:
        self.name = name
        self.target_system = target_system
        self.ekf_origin = ekf_origin
        self._send = send
        self._commands = commands
        self._warn = warn
        self.origin_sent = False
        self.origin_confirmed = False
        """The ArduPilot answered our SET_GPS_GLOBAL_ORIGIN with GPS_GLOBAL_ORIGIN."""
        self.thrust_is_thrust = False
        """The ArduPilot confirmed GUID_OPTIONS bit 3 (SET_ATTITUDE_TARGET thrust is thrust)."""
        self._next_origin_ns = 0
        self._guid_handle: CommandHandle | None = None
        self._next_guid_ns = 0

    def send_origin(self) -> None:
        """SET_GPS_GLOBAL_ORIGIN of :attr:`ekf_origin`."""
        lat, lon, alt = self.ekf_origin
        self.origin_sent = True
        self._send(mavlink2.MAVLink_set_gps_global_origin_message(
            self.target_system, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1e3)),
            time.time_ns() // 1000,
        ))

    def on_global_origin(self, m: Any) -> None:
        """A GPS_GLOBAL_ORIGIN from the vehicle: the answer to our origin, once sent."""
        if self.origin_sent and not self.origin_confirmed:
            self.origin_confirmed = True
            log.info("link %s: EKF origin set (%.7f, %.7f, %.1f m)", self.name,
                     m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)

    def step(self, now: int, vehicle_type: int) -> int:
        """One step: the EKF origin until it is confirmed, and GUID_OPTIONS read, then
        bit 3 set (other bits kept). Returns when it wants to run next."""
        if not self.origin_confirmed and now >= self._next_origin_ns:
            self._next_origin_ns = now + SETUP_PERIOD_NS
            self.send_origin()
        if not self.thrust_is_thrust and vehicle_type in MULTIROTOR_TYPES:
            h = self._guid_handle
            if h is None and now >= self._next_guid_ns:
                self._guid_handle = self._commands.param_request("GUID_OPTIONS", None, None)
            elif h is not None and h.done:
                self._guid_handle = None
                if not h.ok:
                    self._next_guid_ns = now + SETUP_PERIOD_NS
                    self._warn.warn("guid", "link %s: %s: %s (retrying)", self.name, h.name, h.error)
                elif int(h.value) & GUID_OPTIONS_THRUST_AS_THRUST:
                    self.thrust_is_thrust = True
                    log.info("link %s: GUID_OPTIONS %d: SET_ATTITUDE_TARGET thrust is thrust", self.name, int(h.value))
                else:
                    self._guid_handle = self._commands.param_request(
                        "GUID_OPTIONS", int(h.value) | GUID_OPTIONS_THRUST_AS_THRUST, mavlink2.MAV_PARAM_TYPE_INT32,
                    )
        return min(self._next_origin_ns if not self.origin_confirmed else now + SETUP_PERIOD_NS,
                   now + _PARAM_POLL_NS if self._guid_handle is not None else now + SETUP_PERIOD_NS)
