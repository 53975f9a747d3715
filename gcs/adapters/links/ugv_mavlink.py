"""The UGV as a MAVLink ground vehicle: ArduPilot Rover in GUIDED or a PX4 rover in
OFFBOARD, driven by speed and yaw rate (docs/ugv_links.md).

Every drive command becomes one ``SET_POSITION_TARGET_LOCAL_NED`` in
``MAV_FRAME_BODY_NED`` with only ``vx`` (forward speed), ``vy`` (0) and ``yaw_rate``
used (:data:`SPEED_YAW_RATE_MASK`), the way ArduPilot Rover's GUIDED mode takes a speed
and turn rate. The yaw rate comes from the one steering law (eq. 1,
:mod:`gcs.adapters.links.steering`), converted at this boundary from ENU
(counter-clockwise) to NED (clockwise). It goes out at the station's setpoint rate (one
per cycle); the rover's own deadman stops it when they stop (ArduPilot: GUID_TIMEOUT;
the simulated rover: ``[ugv] command_valid_for_ms`` from arrival).

The transport, signing, heartbeats, mode and arm commands are those of the UAV links
(:class:`~gcs.adapters.links.mavlink.link.MavlinkLink`, same ``[mavlink]`` key): the car
is alive while its HEARTBEAT keeps arriving on this host's clock, its speed is
VFR_HUD's groundspeed while fresh. Once the heartbeat is seen the link asks for GUIDED
(OFFBOARD on PX4) and arms, and asks again while the rover is in another mode or
disarmed; on close it sends a stop and disarms.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import math
import time
from typing import NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs.adapters.links.mavlink.link import MavlinkLink
from gcs.adapters.links.steering import yaw_rate_from_steer
from gcs.core.interfaces import DriveCommand, UgvStatus

_T = mavlink2
SPEED_YAW_RATE_MASK = (
    _T.POSITION_TARGET_TYPEMASK_X_IGNORE | _T.POSITION_TARGET_TYPEMASK_Y_IGNORE | _T.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | _T.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | _T.POSITION_TARGET_TYPEMASK_AX_IGNORE | _T.POSITION_TARGET_TYPEMASK_AY_IGNORE | _T.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | _T.POSITION_TARGET_TYPEMASK_YAW_IGNORE
)
"""type_mask of a speed + yaw-rate setpoint: position, vz, acceleration and yaw ignored;
vx, vy and yaw_rate used (1511)."""
FRAME = _T.MAV_FRAME_BODY_NED

VFR_HUD_HZ = 20.0
"""The groundspeed stream the link asks for (SET_MESSAGE_INTERVAL)."""
SPEED_MAX_AGE_S = 0.3
"""An older VFR_HUD is not used (the station falls back to mocap's speed)."""
_REQUEST_EVERY_S = 1.0
"""Mode/arm requests, and the stream request, at most this often."""


class SpeedYawRate(NamedTuple):
    speed_mps: float
    """Forward speed (body x)."""
    yaw_rate_radps: float
    """ENU, counter-clockwise positive."""


def speed_yaw_rate_message(
    cmd: DriveCommand, *, wheelbase_m: float, target_system: int, target_component: int, time_boot_ms: int
) -> mavlink2.MAVLink_set_position_target_local_ned_message:
    """The setpoint of a drive command: vx = v, vy = 0 and yaw_rate = -v tan(δ)/L (NED is
    clockwise) in MAV_FRAME_BODY_NED with :data:`SPEED_YAW_RATE_MASK`."""
    w_enu = yaw_rate_from_steer(cmd.speed_mps, cmd.steer_rad, wheelbase_m)
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        time_boot_ms, target_system, target_component, FRAME, SPEED_YAW_RATE_MASK,
        0.0, 0.0, 0.0, cmd.speed_mps, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -w_enu,
    )


def decode_speed_yaw_rate(msg) -> SpeedYawRate:
    """The speed and ENU yaw rate of a SET_POSITION_TARGET_LOCAL_NED; ValueError for one
    that is not a body-frame speed + yaw-rate setpoint or holds a non-finite value."""
    if msg.type_mask != SPEED_YAW_RATE_MASK:
        raise ValueError(f"type_mask {msg.type_mask}: not speed + yaw rate ({SPEED_YAW_RATE_MASK})")
    if msg.coordinate_frame not in (_T.MAV_FRAME_BODY_NED, _T.MAV_FRAME_BODY_OFFSET_NED):
        raise ValueError(f"coordinate_frame {msg.coordinate_frame}: not a body frame")
    if not all(math.isfinite(v) for v in (msg.vx, msg.vy, msg.yaw_rate)):
        raise ValueError("non-finite velocity or yaw rate")
    # A sideways component cannot be driven by a car: the speed is along the body x.
    return SpeedYawRate(float(msg.vx), -float(msg.yaw_rate))


class MavlinkUgvLink:
    """:class:`~gcs.core.interfaces.UgvLink` over MAVLink, from ``[ugv.mavlink]`` and
    ``[mavlink]``. Opens at construction; :meth:`close` stops, disarms and closes."""

    def __init__(self, cfg, *, signing_key: bytes | None, tlog_path=None) -> None:
        u, m = cfg.ugv, cfg.mavlink
        self.name = u.name
        self.wheelbase_m = u.wheelbase_m
        self.steer_limit_rad = u.steer_limit_rad
        self.link = MavlinkLink(
            u.mavlink.url,
            target_system=u.mavlink.sysid,
            source_system=m.gcs_sysid,
            source_component=m.gcs_compid,
            signing_key=signing_key,
            heartbeat_timeout_s=m.heartbeat_timeout_s,
            command_timeout_s=m.command_timeout_s,
            command_retries=m.command_retries,
            name=u.name,
            tlog_path=tlog_path,
        ).open()
        self.seq = 0
        self.rejected = 0
        self._t0_ns = time.monotonic_ns()
        self._pending: list = []
        self._next_request_ns = 0
        self._stream_requested = False

    def close(self) -> None:
        if self.link.uav_status().connected:
            self._send(DriveCommand(0.0, 0.0))
            self.link.disarm().wait(1.0)
        self.link.close()

    def _send(self, cmd: DriveCommand) -> bool:
        msg = speed_yaw_rate_message(
            cmd, wheelbase_m=self.wheelbase_m, target_system=self.link.target_system,
            target_component=self.link.target_component,
            time_boot_ms=((time.monotonic_ns() - self._t0_ns) // 1_000_000) & 0xFFFFFFFF,
        )
        # The UAV links' setpoint path (one signed datagram, counted in setpoints_sent).
        return self.link._send_setpoint(msg)

    def _engage(self, now_ns: int) -> None:
        """GUIDED/OFFBOARD and armed, asked again while the rover is not, never faster
        than every second and never while the previous requests are unanswered."""
        if now_ns < self._next_request_ns or any(not h.done for h in self._pending):
            return
        st = self.link.uav_status()
        if not st.connected:
            return
        self._next_request_ns = now_ns + int(_REQUEST_EVERY_S * 1e9)
        self._pending = []
        if not self._stream_requested:
            self._pending.append(self.link.set_message_interval(mavlink2.MAVLINK_MSG_ID_VFR_HUD, VFR_HUD_HZ))
            self._stream_requested = True
        if not st.offboard:
            self._pending.append(self.link.set_mode_offboard())
        elif not st.armed:
            self._pending.append(self.link.arm())

    def send_drive(self, t_ns: int, cmd: DriveCommand) -> None:
        self._engage(time.monotonic_ns())
        if not (math.isfinite(cmd.speed_mps) and math.isfinite(cmd.steer_rad)):
            self.rejected += 1  # NaN never reaches an actuator; the rover's deadman stops it
            return
        steer = min(max(cmd.steer_rad, -self.steer_limit_rad), self.steer_limit_rad)
        if self._send(DriveCommand(cmd.speed_mps, steer)):
            self.seq += 1

    def ugv_status(self, now_ns: int) -> UgvStatus:
        st = self.link.uav_status()
        hud = self.link.message("VFR_HUD")
        fresh = hud is not None and self.link.message_age_s("VFR_HUD") <= SPEED_MAX_AGE_S
        # VFR_HUD's groundspeed has no sign: right for a leader that only drives forward.
        speed = float(hud.groundspeed) if fresh and st.connected else math.nan
        return UgvStatus(alive=st.connected, speed_mps=speed if math.isfinite(speed) else math.nan)

    @property
    def engaged(self) -> bool:
        """In the setpoint mode and armed (what the station needs to drive)."""
        st = self.link.uav_status()
        return st.connected and st.offboard and st.armed
