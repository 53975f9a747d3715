"""Link status: counters, the snapshot callers read, and link quality from sequence gaps.

Pure bookkeeping (no sockets, no threads): the link's reader thread feeds it, callers
read :class:`LinkStatus` snapshots. Telemetry is turned into the project's frames
(ENU/FLU, SI) here, through :mod:`gcs.core.frames`.
"""

from __future__ import annotations

import collections
import math
import os
from dataclasses import dataclass
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs.core import frames

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class LinkCounters:
    received: int
    """Messages from target_system accepted (any component)."""
    lost: int
    """Missing sequence numbers in those (MAVLink's per-sender seq)."""
    other_system: int
    """Valid messages from other system ids, ignored."""
    bad_signature: int
    """Frames rejected by signing while a key is set: unsigned, badly signed, replayed."""
    replayed: int
    """Of those, correctly signed frames refused for their timestamp: not after the
    stream's last one (a replay), or a new stream over a minute old."""
    malformed: int
    """Bad CRC, bad length, bad prefix: bytes that are not a MAVLink frame."""
    mavlink1: int
    """MAVLink 1 frames, ignored."""
    unknown_type: int
    """Valid frames of message ids outside pymavlink's dialect, ignored."""
    sent: int
    setpoints_sent: int
    setpoints_rejected: int
    """Setpoints not sent because a value was not finite (or thrust outside 0..1)."""
    commands_sent: int
    """COMMAND_LONG / PARAM_* frames including retries."""


@dataclass(frozen=True, slots=True)
class LinkStatus:
    """A snapshot of one link and its vehicle, in the project's frames (ENU/FLU, SI)."""

    name: str
    target_system: int
    connected: bool
    """A heartbeat from the autopilot is younger than heartbeat_timeout_s."""
    heartbeat_age_s: float
    """inf before the first heartbeat."""
    autopilot: str
    """'px4', 'ardupilot', 'other'; 'unknown' before the first heartbeat."""
    vehicle_type: int
    """MAV_TYPE from the heartbeat (-1 unknown)."""
    armed: bool
    mode: str
    offboard: bool
    """The autopilot accepts external setpoints now (PX4 OFFBOARD, ArduPilot GUIDED/GUIDED_NOGPS)."""
    landed: bool
    """EXTENDED_SYS_STATE says ON_GROUND; without that message: not armed."""
    landed_state: int | None
    """MAV_LANDED_STATE, None when the autopilot sends no EXTENDED_SYS_STATE."""
    system_status: int
    """MAV_STATE from the heartbeat."""
    position_enu_m: Vec3 | None
    velocity_enu_mps: Vec3 | None
    position_age_s: float
    rpy_rad: Vec3 | None
    """ENU/FLU ZYX roll, pitch, yaw."""
    quaternion_wxyz: Quat | None
    """ENU/FLU attitude."""
    body_rates_flu_radps: Vec3 | None
    attitude_age_s: float
    battery_voltage_v: float
    """NaN when unknown."""
    battery_remaining: float
    """0..1, NaN when unknown."""
    link_quality: float
    """Fraction of the target system's frames that arrived over the last few seconds
    (from sequence-number gaps); 0 when nothing arrived."""
    counters: LinkCounters


_QUALITY_WINDOW_S = 5


class SeqStats:
    """Received/lost frame counts from MAVLink sequence numbers, in 1 s buckets."""

    __slots__ = ("_buckets", "_last", "lost", "received")

    def __init__(self) -> None:
        self._last: dict[int, int] = {}
        self._buckets: collections.deque[list[int]] = collections.deque(maxlen=_QUALITY_WINDOW_S + 1)
        self.received = 0
        self.lost = 0

    def add(self, component: int, seq: int, now_ns: int) -> None:
        lost = 0
        last = self._last.get(component)
        if last is not None:
            gap = (seq - last - 1) & 0xFF
            # A jump "backwards" (gap >= 128) is a duplicate, a reordered frame or a
            # restarted sender: not counted as loss.
            if gap < 128:
                lost = gap
        self._last[component] = seq
        sec = now_ns // 1_000_000_000
        if not self._buckets or self._buckets[-1][0] != sec:
            self._buckets.append([sec, 0, 0])
        b = self._buckets[-1]
        b[1] += 1
        b[2] += lost
        self.received += 1
        self.lost += lost

    def quality(self, now_ns: int) -> float:
        oldest = now_ns // 1_000_000_000 - _QUALITY_WINDOW_S
        rx = lost = 0
        for sec, r, lo in self._buckets:
            if sec > oldest:
                rx += r
                lost += lo
        return rx / (rx + lost) if rx else 0.0


@dataclass(frozen=True, slots=True)
class Telemetry:
    """What the newest telemetry messages say, in ENU/FLU; None/NaN where unknown."""

    position_enu_m: Vec3 | None
    velocity_enu_mps: Vec3 | None
    position_age_s: float
    rpy_rad: Vec3 | None
    quaternion_wxyz: Quat | None
    body_rates_flu_radps: Vec3 | None
    attitude_age_s: float
    battery_voltage_v: float
    battery_remaining: float
    landed_state: int | None


def telemetry(latest: dict[str, tuple[Any, int]], now_ns: int) -> Telemetry:
    """Decode the newest message of each type (``latest``: type -> (message, rx ns))."""

    def age(entry: tuple[Any, int] | None) -> float:
        return (now_ns - entry[1]) * 1e-9 if entry else math.inf

    ess = latest.get("EXTENDED_SYS_STATE")
    landed_state = ess[0].landed_state if ess else None

    lpn = latest.get("LOCAL_POSITION_NED")
    pos = vel = None
    if lpn:
        m = lpn[0]
        pos = frames.ned_to_enu((m.x, m.y, m.z))
        vel = frames.ned_to_enu((m.vx, m.vy, m.vz))

    att, attq = latest.get("ATTITUDE"), latest.get("ATTITUDE_QUATERNION")
    rpy = quat = rates = None
    src = attq if attq and (not att or attq[1] >= att[1]) else att
    if src:
        m = src[0]
        if src is attq:
            q_ned = (m.q1, m.q2, m.q3, m.q4)
        else:
            q_ned = frames.quat_from_euler(m.roll, m.pitch, m.yaw)
        try:
            quat = frames.quat_ned_frd_to_enu_flu(q_ned)
            rpy = frames.euler_from_quat(quat)
            rates = frames.frd_to_flu((m.rollspeed, m.pitchspeed, m.yawspeed))
        except ValueError:
            quat = rpy = rates = None

    volt, remaining = math.nan, math.nan
    sys_st, bat = latest.get("SYS_STATUS"), latest.get("BATTERY_STATUS")
    if bat and (not sys_st or bat[1] >= sys_st[1]):
        m = bat[0]
        # Per-cell voltages, unused cells UINT16_MAX; or the total alone in cell 0.
        cells = [v for v in m.voltages if v != 0xFFFF]
        if cells:
            volt = sum(cells) * 1e-3
        if m.battery_remaining >= 0:
            remaining = m.battery_remaining * 1e-2
    elif sys_st:
        m = sys_st[0]
        if m.voltage_battery != 0xFFFF:
            volt = m.voltage_battery * 1e-3
        if m.battery_remaining >= 0:
            remaining = m.battery_remaining * 1e-2
    return Telemetry(
        position_enu_m=pos,
        velocity_enu_mps=vel,
        position_age_s=age(lpn),
        rpy_rad=rpy,
        quaternion_wxyz=quat,
        body_rates_flu_radps=rates,
        attitude_age_s=age(src),
        battery_voltage_v=volt,
        battery_remaining=remaining,
        landed_state=landed_state,
    )


def landed(landed_state: int | None, armed: bool) -> bool:
    """EXTENDED_SYS_STATE's ON_GROUND; without it (or UNDEFINED): not armed."""
    if landed_state is not None and landed_state != mavlink2.MAV_LANDED_STATE_UNDEFINED:
        return landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
    return not armed


class SysidGuard:
    """Who answers on a link, for the GCS to refuse what it must not fly.

    - A vehicle whose sysid is not the configured one: autopilot heartbeats from other
      system ids (at least ``foreign_heartbeats``) while none from ``target_system`` is
      fresh. Another vehicle beside the configured one (a shared radio or router) is
      not refused: only a link on which the configured sysid is silent.
    - Two vehicles answering with the configured sysid: MAVLink's per-sender sequence
      numbers of the autopilot component run backwards (two interleaved counters) in
      ``regressions`` or more of the last ``window`` frames. One sender only ever moves
      forward (a lost frame is a forward gap; a restart is one step back, once).

    Pure bookkeeping, fed by the link's reader thread. :attr:`refusal` is the reason in
    one line, or None; a duplicate is kept (a second vehicle does not leave because the
    first went quiet), a wrong sysid clears when the configured one is heard.
    """

    __slots__ = ("_backwards", "_foreign", "_last_seq", "duplicate", "target_system", "regressions", "foreign_heartbeats")

    def __init__(self, target_system: int, *, window: int = 64, regressions: int = 16, foreign_heartbeats: int = 3) -> None:
        self.target_system = target_system
        self.regressions = regressions
        self.foreign_heartbeats = foreign_heartbeats
        self._backwards: collections.deque[bool] = collections.deque(maxlen=window)
        self._last_seq: int | None = None
        self._foreign: dict[int, int] = {}
        self.duplicate = False

    def target_frame(self, seq: int) -> None:
        """A frame of the configured sysid's autopilot component."""
        last, self._last_seq = self._last_seq, seq
        if last is None:
            return
        # Backwards by 1..127: another counter. The same seq again (gap 255) is not
        # counted: a repeated frame, or a sender that never advances its seq.
        self._backwards.append(128 <= ((seq - last - 1) & 0xFF) < 255)
        if not self.duplicate and sum(self._backwards) >= self.regressions:
            self.duplicate = True

    def foreign_heartbeat(self, sysid: int) -> None:
        """An autopilot heartbeat from another system id."""
        self._foreign[sysid] = self._foreign.get(sysid, 0) + 1

    def target_heartbeat(self) -> None:
        self._foreign.clear()

    def refusal(self, *, connected: bool, url: str, name: str) -> str | None:
        if self.duplicate:
            return (f"{name}: two vehicles answer as sysid {self.target_system} at {url} (their MAVLink sequence "
                    f"numbers interleave): refusing to fly either; give each vehicle its own sysid")
        if not connected:
            seen = sorted(s for s, n in self._foreign.items() if n >= self.foreign_heartbeats)
            if seen:
                ids = ", ".join(map(str, seen))
                return (f"{name}: the vehicle at {url} answers as sysid {ids}, not the configured sysid "
                        f"{self.target_system} (team.followers sysid): refusing it")
        return None
