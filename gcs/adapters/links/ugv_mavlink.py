"""The UGV as a MAVLink ground vehicle: ArduPilot Rover in GUIDED or a PX4 rover in
OFFBOARD, driven by speed and yaw rate (docs/ugv_links.md).

Every drive command becomes one ``SET_POSITION_TARGET_LOCAL_NED`` in
``MAV_FRAME_BODY_NED`` with only ``vx`` (forward speed), ``vy`` (0) and ``yaw_rate``
used (:data:`SPEED_YAW_RATE_MASK`), the way ArduPilot Rover's GUIDED mode takes a speed
and turn rate. The yaw rate comes from the one steering law (eq. 1,
:mod:`gcs.core.control.steering`), converted at this boundary from ENU
(counter-clockwise) to NED (clockwise). It goes out at the station's setpoint rate (one
per cycle), speed clipped to ``[ugv] speed_max_mps`` and steering to ``steer_limit_rad``;
the rover's own deadman stops it when they stop (ArduPilot Rover's GUIDED: a fixed 3 s
without a new target, docs/ugv_links.md; the simulated rover: ``[ugv]
command_valid_for_ms`` from arrival).

The transport, signing, heartbeats, mode and arm commands are those of the UAV links
(:class:`~gcs.adapters.links.mavlink.link.MavlinkLink`, same ``[mavlink]`` key): the car
is alive while its HEARTBEAT keeps arriving on this host's clock and the link has not
let it go (:class:`MavlinkUgvLink`: engaged once, at the first drive command that
moves; an operator's takeover is respected), its speed is VFR_HUD's groundspeed while
fresh. On close it sends stops, and disarms a rover it armed.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import logging
import math
import time
from typing import NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs.adapters.links.mavlink.link import MavlinkLink
from gcs.adapters.links.ugv import DriveLimits
from gcs.core.control.steering import yaw_rate_from_steer
from gcs.core.interfaces import DriveCommand, UavStatus, UgvStatus

log = logging.getLogger("tandem.ugv")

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
"""A failed stream request is asked again at most this often."""
STOP_REPEATS = 5
STOP_SPACING_S = 0.01
"""On close: this many setpoints of speed 0, this far apart (a datagram can be lost)."""
TAKEOVER_HEARTBEATS = 2
"""Consecutive autopilot heartbeats out of the setpoint mode or disarmed that mean an
operator took the engaged car over."""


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


class MavlinkUgvLink(DriveLimits):
    """:class:`~gcs.core.interfaces.UgvLink` over MAVLink, from ``[ugv.mavlink]`` and
    ``[mavlink]``. Opens at construction; :meth:`close` stops (always), disarms (only a
    rover this link armed and still holds) and closes.

    Engagement, once: the rover is left in whatever mode and arm state it is in until
    the first drive command with a nonzero speed (the station sends speed 0 until the
    mission is under way: preflight, halt and close never engage). Then the link asks
    for GUIDED (OFFBOARD on PX4) and, if the rover is disarmed, arms it, once each (the
    link's own retries cover a lost datagram). A drive command of speed 0 while those
    requests are unconfirmed (the station halting the car) withdraws them: their
    retries stop, so an abort never arms the rover later; the next nonzero speed
    engages anew, and a rover the requests did arm meanwhile is disarmed on close.
    After the rover has been seen in that mode and armed, it leaving the mode or
    disarming in :data:`TAKEOVER_HEARTBEATS` consecutive heartbeats is the operator
    taking the car over (an RC switch, another GCS; one heartbeat alone may be a flaky
    report): the link stops sending setpoints, never asks for the mode or the arm
    again, reports the car not alive (the station's ``ugv_lost`` failsafe lands the
    UAVs) and says so once in the log. A refused or unanswered engagement ends the same
    way."""

    def __init__(self, cfg, *, signing_key: bytes | None, tlog_path=None) -> None:
        u, m = cfg.ugv, cfg.mavlink
        DriveLimits.__init__(self, u)
        self.name = u.name
        self.wheelbase_m = u.wheelbase_m
        self.link = MavlinkLink.for_vehicle(u.mavlink.url, sysid=u.mavlink.sysid, name=u.name, mavlink_cfg=m,
                                            signing_key=signing_key, tlog_path=tlog_path).open()
        # The acks (every retry), then a heartbeat that shows the new mode and arm state.
        self._engage_timeout_ns = int((m.command_timeout_s * (m.command_retries + 1) + m.heartbeat_timeout_s) * 1e9)
        self.seq = 0
        self.state = "idle"
        """``idle`` (never engaged), ``engaging``, ``engaged``, ``released`` (taken over
        by an operator, or the engagement failed: see :attr:`released_reason`)."""
        self.released_reason: str | None = None
        self._armed_by_us = False
        self._t0_ns = time.monotonic_ns()
        self._pending: list = []
        self._engage_deadline_ns = 0
        self._stream: object | None = None
        self._next_stream_ns = 0
        self._off_heartbeats = 0
        """Consecutive heartbeats of the engaged rover out of its setpoint mode or disarmed."""
        self._last_heartbeat = 0
        """The link's heartbeat count at the last takeover check."""

    def close(self) -> None:
        # Whatever the state and the heartbeat: UDP needs no connection, and one stop can
        # be lost. A rover the operator took over is left to the operator (a setpoint of
        # 0 is ignored outside GUIDED); one this link armed is disarmed.
        for i in range(STOP_REPEATS):
            if i:
                time.sleep(STOP_SPACING_S)
            self._send(DriveCommand(0.0, 0.0))
        if self._armed_by_us and self.state != "released":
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

    def _release(self, reason: str) -> None:
        self.state = "released"
        self.released_reason = reason
        log.error("ugv %s: %s: no more setpoints, the car counts lost", self.name, reason)

    def _status(self) -> tuple[UavStatus, int | None]:
        """The rover's status and the number of the heartbeat it comes from (None when a
        heartbeat arrived while it was read: the two may not match)."""
        n = self.link.heartbeats
        st = self.link.uav_status()
        return st, (n if self.link.heartbeats == n else None)

    def _update(self, st: UavStatus, now_ns: int, heartbeat: int | None = None) -> None:
        """The engagement's progress and the takeover watch, from the newest heartbeat
        (number ``heartbeat``, see :meth:`_status`)."""
        # The speed stream changes no behaviour of the rover: asked for as soon as it answers.
        if st.connected and now_ns >= self._next_stream_ns and (
                self._stream is None or (self._stream.done and not self._stream.ok)):
            self._next_stream_ns = now_ns + int(_REQUEST_EVERY_S * 1e9)
            self._stream = self.link.set_message_interval(mavlink2.MAVLINK_MSG_ID_VFR_HUD, VFR_HUD_HZ)
        if self.state == "engaging":
            failed = next((h for h in self._pending if h.done and not h.ok), None)
            if st.connected and st.offboard and st.armed:
                self.state = "engaged"
                self._off_heartbeats, self._last_heartbeat = 0, heartbeat or 0
                log.info("ugv %s: engaged (%s, armed)", self.name, st.mode or "setpoint mode")
            elif failed is not None:
                self._release(f"the rover refused {failed.name} ({failed.error})")
            elif now_ns >= self._engage_deadline_ns:
                self._release(f"the rover was not in its setpoint mode and armed "
                              f"{self._engage_timeout_ns / 1e9:.1f} s after the requests")
        elif self.state == "engaged" and st.connected and heartbeat is not None and heartbeat != self._last_heartbeat:
            self._last_heartbeat = heartbeat  # judged once per heartbeat, not per call
            if st.offboard and st.armed:
                self._off_heartbeats = 0
                return
            self._off_heartbeats += 1
            if self._off_heartbeats >= TAKEOVER_HEARTBEATS:
                what = "disarmed" if not st.armed else f"left its setpoint mode (now {st.mode or '?'})"
                self._release(f"the rover {what} without the GCS asking ({self._off_heartbeats} heartbeats in a "
                              f"row): an operator took the car over")

    def _withdraw(self) -> None:
        """Speed 0 while engaging: stop the unconfirmed mode and arm requests' retries
        (an abort must not arm the rover later) and go back to idle."""
        cancelled = [h.name for h in self._pending if self.link.commands.cancel(h)]
        self._pending = []
        self.state = "idle"
        log.info("ugv %s: speed 0 while engaging: engagement withdrawn (%s)", self.name,
                 ", ".join(cancelled) or "nothing left unanswered")

    def _engage(self, st: UavStatus, now_ns: int) -> None:
        self.state = "engaging"
        self._engage_deadline_ns = now_ns + self._engage_timeout_ns
        self._pending = []
        if not st.offboard:
            self._pending.append(self.link.set_mode_offboard())
        if not st.armed:
            self._armed_by_us = True
            self._pending.append(self.link.arm())
        log.info("ugv %s: first drive command: engaging (%s)", self.name,
                 ", ".join(h.name for h in self._pending) or "already in its setpoint mode and armed")

    def send_drive(self, t_ns: int, cmd: DriveCommand) -> None:
        now = time.monotonic_ns()
        st, heartbeat = self._status()
        self._update(st, now, heartbeat)
        if self.state == "released":
            return  # the operator's car now, or one that would not engage: hands off
        limited = self.limit(cmd)
        if limited is None:
            return
        speed, steer = limited
        if self.state == "idle" and speed != 0.0 and st.connected:
            self._engage(st, now)
        elif self.state == "engaging" and speed == 0.0:
            self._withdraw()
        if self._send(DriveCommand(speed, steer)):
            self.seq += 1

    def ugv_status(self, now_ns: int) -> UgvStatus:
        st, heartbeat = self._status()
        self._update(st, time.monotonic_ns(), heartbeat)
        alive = st.connected and self.state != "released"
        hud = self.link.message("VFR_HUD")
        fresh = hud is not None and self.link.message_age_s("VFR_HUD") <= SPEED_MAX_AGE_S
        # VFR_HUD's groundspeed has no sign: right for a leader that only drives forward.
        speed = float(hud.groundspeed) if fresh and alive else math.nan
        return UgvStatus(alive=alive, speed_mps=speed if math.isfinite(speed) else math.nan)

    @property
    def engaged(self) -> bool:
        """In the setpoint mode and armed (what the station needs to drive)."""
        st = self.link.uav_status()
        return self.state == "engaged" and st.connected and st.offboard and st.armed
