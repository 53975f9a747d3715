"""The GCS side of one MAVLink 2 link to an autopilot (PX4 or ArduPilot), over pymavlink.

One :class:`MavlinkLink` per vehicle; a context manager: entering opens the transport
and starts its one reader thread; leaving stops and joins the thread and closes the
transport, also when the body raised. It composes the parts of this package:
:mod:`.transport` (bytes, reader thread, signing), :mod:`.codec` (setpoints and vision
in ENU/FLU -> NED/FRD), :mod:`.commands` (acks, retries, parameters), :mod:`.actions`
(arm, offboard, land, ... per flavour), :mod:`.status` (what the vehicle says, link
quality), :mod:`.peer_lock` (a udpin link's one vehicle address), :mod:`.ardupilot`
(an ArduPilot's EKF origin and GUID_OPTIONS), :mod:`.vision` (mocap poses to the
autopilot's estimator) and :mod:`.flavours` (PX4 / ArduPilot modes).

Rules kept here:

- MAVLink 2 only (MAVLink 1 frames are counted and dropped); only messages from
  ``target_system`` are used (others are counted); with a signing key every outgoing
  frame is signed, and unsigned, badly signed or replayed incoming frames are rejected
  and counted (replay protection per (link id, system, component): :mod:`.signing`).
- A setpoint holding any non-finite value is not sent (counted in
  ``setpoints_rejected``).
- Callers never wait on the network: setpoints build and send one datagram; commands
  return a :class:`CommandHandle` to poll.
- The flavour (PX4 or ArduPilot) comes from the heartbeat's autopilot field, or is
  forced by ``flavour``; a heartbeat naming the other known flavour is refused.
- ArduPilot: once its heartbeat is heard the link sets the EKF origin and GUID_OPTIONS
  bit 3 (:mod:`.ardupilot`); attitude targets are held back (counted as rejected) until
  the autopilot confirmed the bit, since without it ArduCopter reads their thrust as a
  climb rate. Landing is LAND mode (custom mode 9).
- A listening UDP link (``udpin:``) locks onto the address of the first autopilot
  HEARTBEAT from ``target_system`` and sends only there; frames from any other address
  are counted (:attr:`MavlinkLink.other_address_frames`) and ignored; two live
  addresses are a refusal; the lock moves once the old address fell silent
  (:mod:`.peer_lock` has the whole rule, and why signing is what makes it safe).
- ``passive=True`` (``tandem check``): the link sends nothing on its own but its
  HEARTBEAT (no ArduPilot setup: no GUID_OPTIONS write, no EKF origin); what a caller
  asks for (a parameter read, a TIMESYNC) still goes out.
- Refusals (:attr:`MavlinkLink.refusal`, :class:`.status.SysidGuard`): a link on which
  only another sysid's autopilot answers, or on which two vehicles answer with the
  configured sysid (interleaved sequence numbers, or two live addresses on a udpin
  link), is refused in one line: it never reports connected.

Vehicle time stamps (``time_boot_ms``) that the GCS sends count from the link's
construction on ``time.monotonic_ns()``; vision time stamps are the caller's mocap
``t_ns // 1000`` (the host's monotonic clock, shared with the simulated vehicles).
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs.adapters.links.mavlink import codec
from gcs.adapters.links.mavlink.actions import VehicleActions
from gcs.adapters.links.mavlink.ardupilot import ArduPilotSetup
from gcs.adapters.links.mavlink.commands import Commands
from gcs.adapters.links.mavlink.peer_lock import PeerLock
from gcs.adapters.links.mavlink.vision import VisionForwarding
from gcs.adapters.links.flavours import (
    EKF_ORIGIN,
    FLAVOUR_AUTOPILOT,
    autopilot_flavour,
    decode_mode,
    driven_autopilot,
    mode_accepts_setpoints,
)
from gcs.adapters.links.mavlink.signing import signing_key_from_config
from gcs.adapters.links.mavlink.status import (
    LinkCounters,
    LinkStatus,
    SeqStats,
    SysidGuard,
    landed,
    telemetry,
)
from gcs.adapters.links.mavlink.transport import RateLimitedLog, Transport
from gcs.core.control.position import AttitudeTarget, PositionReference
from gcs.core.interfaces import UavStatus

if TYPE_CHECKING:
    from gcs.config import Follower
    from gcs.config import Mavlink as MavlinkConfig

log = logging.getLogger("tandem.mavlink")

_HEARTBEAT_PERIOD_NS = 1_000_000_000


class MavlinkLink(VehicleActions, VisionForwarding):
    """The GCS side of one autopilot link. See the module docstring for the rules.

    ``url``: see :mod:`gcs.adapters.links.url` (``udp:H:P``: the autopilot listens at
    H:P; ``udpin:H:P``: we listen; ``tcp:H:P``; ``serial:/dev/ttyX:BAUD``).
    ``tlog_path``: write a MAVLink telemetry log (``.tlog``) of every frame received
    and sent (:class:`~gcs.adapters.links.mavlink.transport.Tlog`).
    """

    def __init__(
        self,
        url: str,
        *,
        target_system: int,
        target_component: int = mavlink2.MAV_COMP_ID_AUTOPILOT1,
        source_system: int = 255,
        source_component: int = 190,
        signing_key: bytes | None = None,
        heartbeat_timeout_s: float = 3.0,
        command_timeout_s: float = 0.5,
        command_retries: int = 3,
        name: str = "",
        tlog_path: str | os.PathLike | None = None,
        flavour: str = "auto",
        ekf_origin: tuple[float, float, float] = EKF_ORIGIN,
        passive: bool = False,
    ) -> None:
        if flavour not in ("auto", *FLAVOUR_AUTOPILOT):
            raise ValueError(f"flavour {flavour!r}: expected auto, px4 or ardupilot")
        if not 1 <= target_system <= 255:
            raise ValueError(f"target_system {target_system} outside 1..255")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError("signing_key must be 32 bytes")
        if heartbeat_timeout_s <= 0 or command_timeout_s <= 0 or command_retries < 0:
            raise ValueError("heartbeat_timeout_s and command_timeout_s must be > 0, command_retries >= 0")
        self.url = url
        self.name = name or f"sysid{target_system}"
        self.target_system = target_system
        self.target_component = target_component
        self.source_system = source_system
        self.source_component = source_component
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.command_timeout_s = command_timeout_s
        self.command_retries = command_retries
        self.signed = signing_key is not None
        """Every outgoing frame is signed and incoming ones must be."""
        self.flavour = flavour
        """'auto' (from the heartbeat), 'px4' or 'ardupilot' (forced)."""
        self.ekf_origin = ekf_origin
        """(latitude deg, longitude deg, altitude m AMSL) sent as an ArduPilot's EKF origin."""
        self.passive = passive
        """Send nothing unasked but HEARTBEAT: no ArduPilot setup (module docstring)."""
        self._t0_ns = time.monotonic_ns()
        self._log = RateLimitedLog()
        self._transport = Transport(  # parses the URL: a bad one raises ValueError here
            url,
            source_system=source_system,
            source_component=source_component,
            signing_key=signing_key,
            name=self.name,
            on_message=self._dispatch,
            on_tick=self._tick,
            on_truncated=self._on_truncated,
            warn=self._log,
            tlog_path=tlog_path,  # every frame in and out, QGroundControl/MAVExplorer's format
        )
        self.commands = Commands(
            target_system=target_system,
            target_component=target_component,
            source_system=source_system,
            source_component=source_component,
            timeout_s=command_timeout_s,
            retries=command_retries,
            send=lambda msg: self._send(msg, command=True),
            bytewise=lambda: self._autopilot == mavlink2.MAV_AUTOPILOT_PX4,
        )
        self._lock = threading.Lock()  # state shared by the reader thread and callers
        self._latest: dict[str, tuple[Any, int]] = {}
        self._hb_ns = 0
        self._autopilot = -1
        self._vehicle_type = -1
        self._base_mode = 0
        self._custom_mode = 0
        self._system_status = 0
        self._was_connected = False
        self._next_hb_ns = 0
        self._seq = SeqStats()
        self._n_other_system = 0
        self._n_malformed = 0
        self._n_unknown = 0
        self._n_mavlink1 = 0
        self._peer = PeerLock(name=self.name, url=url, target_system=target_system,
                              heartbeat_timeout_s=heartbeat_timeout_s, lock_peer=self._transport.lock_peer,
                              warn=self._log)
        self._n_heartbeats = 0
        self._n_setpoints = 0
        self._n_rejected = 0
        self._n_commands = 0
        self._guard = SysidGuard(target_system)
        self._refusal: str | None = None
        self._refusal_said = False
        self._flavour_conflict: str | None = None
        self._ardupilot = ArduPilotSetup(name=self.name, target_system=target_system, ekf_origin=ekf_origin,
                                         send=self._send, commands=self.commands, warn=self._log)

        self.last_setpoint_ns = 0
        """monotonic_ns right after the newest setpoint left (for latency benchmarks)."""
        self.last_setpoint_seq = -1
        """The MAVLink seq of the newest setpoint frame (for tracing)."""
        self.last_vision_ns = 0
        """monotonic_ns right after the newest vision pose left."""

    @classmethod
    def from_config(cls, follower: Follower, mavlink_cfg: MavlinkConfig, *, base_dir=None,
                    passive: bool = False) -> MavlinkLink:
        """A link for a ``[[team.followers]]`` entry with the ``[mavlink]`` section (its
        key from ``signing_key_hex`` or ``signing_key_file``, see
        :func:`~gcs.adapters.links.mavlink.signing.signing_key_from_config`)."""
        return cls.for_vehicle(follower.mavlink, sysid=follower.sysid, name=follower.name,
                               mavlink_cfg=mavlink_cfg, signing_key=signing_key_from_config(mavlink_cfg, base_dir),
                               flavour=mavlink_cfg.flavour, passive=passive)

    @classmethod
    def for_vehicle(cls, url: str, *, sysid: int, name: str, mavlink_cfg: MavlinkConfig,
                    signing_key: bytes | None, flavour: str = "auto", tlog_path=None,
                    passive: bool = False) -> MavlinkLink:
        """A link to any MAVLink vehicle (a UAV, a rover) at ``url`` with the GCS's own
        identity, timeouts and retries from the ``[mavlink]`` section."""
        return cls(
            url,
            target_system=sysid,
            source_system=mavlink_cfg.gcs_sysid,
            source_component=mavlink_cfg.gcs_compid,
            signing_key=signing_key,
            heartbeat_timeout_s=mavlink_cfg.heartbeat_timeout_s,
            command_timeout_s=mavlink_cfg.command_timeout_s,
            command_retries=mavlink_cfg.command_retries,
            name=name,
            flavour=flavour,
            tlog_path=tlog_path,
            passive=passive,
        )

    # --- lifetime ----------------------------------------------------------------------

    def open(self) -> MavlinkLink:
        """Open the transport and start the reader thread (what ``with`` does)."""
        self.commands.start()
        try:
            self._transport.open()
        except BaseException:
            self.commands.close()
            raise
        return self

    def close(self) -> None:
        """Stop and join the reader thread, fail pending commands, close the transport."""
        if not self._transport.running:
            return
        self.commands.close()
        self._transport.close()

    def __enter__(self) -> MavlinkLink:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The local (host, port) of a UDP/TCP link, for diagnostics."""
        return self._transport.local_address

    @property
    def last_tx_seq(self) -> int:
        return self._transport.last_tx_seq

    def __repr__(self) -> str:
        return f"MavlinkLink({self.url!r}, target_system={self.target_system}, name={self.name!r})"

    # --- the reader thread's callbacks -----------------------------------------------------

    def _tick(self, now: int) -> int:
        if now >= self._next_hb_ns:
            self._send_heartbeat()
            self._next_hb_ns = max(self._next_hb_ns + _HEARTBEAT_PERIOD_NS, now + _HEARTBEAT_PERIOD_NS // 2)
        deadline = self.commands.service(now)
        self._check_connection()
        self._check_refusal()
        if self._is_ardupilot() and not self.passive:
            deadline = min(deadline, self._ardupilot.step(now, self._vehicle_type))
        return min(deadline, self._next_hb_ns)

    def _on_truncated(self) -> None:
        self._n_malformed += 1

    def _dispatch(self, m: Any, now: int) -> None:
        mtype = m.get_type()
        if mtype == "BAD_DATA":
            reason = getattr(m, "reason", "")
            if "signature" in reason:
                # Counted by the replay guard, which knows why.
                g = self._transport.guard
                self._log.warn("sig", "link %s: rejected a frame: %s", self.name, g.last_reason if g else reason)
            else:
                self._n_malformed += 1
                self._log.warn("bad", "link %s: malformed frame: %s", self.name, reason)
            return
        buf = m.get_msgbuf()
        if buf[0] == mavlink2.PROTOCOL_MARKER_V1:
            self._n_mavlink1 += 1
            self._log.warn("v1", "link %s: ignoring MAVLink 1 frames (MAVLink 2 only)", self.name)
            return
        unknown = m.get_msgId() < 0
        if unknown:
            # Not in our dialect (e.g. newer than pymavlink): the header still says who sent it.
            src, comp, seq = (buf[5], buf[6], buf[4]) if len(buf) > 6 else (0, 0, 0)
        else:
            src, comp, seq = m.get_srcSystem(), m.get_srcComponent(), m.get_seq()
        addr = self._transport.rx_source if self._transport.listening else None
        if addr is not None and not self._peer.admit(
            addr, now, vehicle=src == self.target_system and comp == self.target_component,
            autopilot_heartbeat=mtype == "HEARTBEAT" and m.autopilot != mavlink2.MAV_AUTOPILOT_INVALID,
        ):
            if src != self.target_system:
                self._n_other_system += 1  # still another system's frame, as counted before the lock
            elif comp == self.target_component and not unknown:
                self._guard.target_frame(seq)  # a second vehicle with our sysid is still refused
            return
        if src != self.target_system:
            self._n_other_system += 1
            if mtype == "HEARTBEAT" and m.autopilot != mavlink2.MAV_AUTOPILOT_INVALID:
                self._guard.foreign_heartbeat(src)
            return
        with self._lock:
            self._seq.add(comp, seq, now)
        if comp == self.target_component:
            self._guard.target_frame(seq)
        if unknown:
            self._n_unknown += 1
            return
        if comp != self.target_component:
            return
        if mtype == "HEARTBEAT":
            if m.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
                return  # a GCS or companion-computer heartbeat, not the autopilot's
            autopilot = driven_autopilot(self.flavour, m.autopilot)
            if autopilot is None:  # the heartbeat names the other flavour than the forced one
                said = autopilot_flavour(m.autopilot)
                self._flavour_conflict = (
                    f"{self.name}: the autopilot at {self.url} says it is {said}, but mavlink.flavour is "
                    f"{self.flavour!r}: refusing it (set flavour = \"auto\" or \"{said}\")"
                )
                return
            if addr is not None and self._peer.address is None:
                self._peer.take(addr)
            self._guard.target_heartbeat()
            with self._lock:
                self._latest[mtype] = (m, now)
                self._n_heartbeats += 1
                self._hb_ns = now
                self._autopilot = autopilot
                self._vehicle_type = m.type
                self._base_mode = m.base_mode
                self._custom_mode = m.custom_mode
                self._system_status = m.system_status
            return
        if mtype == "COMMAND_ACK":
            self.commands.on_ack(m)
        elif mtype == "PARAM_VALUE":
            self.commands.on_param_value(m)
        elif mtype == "STATUSTEXT":
            log.info("link %s: autopilot says: %s", self.name, m.text)
        elif mtype == "GPS_GLOBAL_ORIGIN":
            self._ardupilot.on_global_origin(m)
        with self._lock:
            self._latest[mtype] = (m, now)

    def _check_connection(self) -> None:
        connected = self._hb_ns != 0 and time.monotonic_ns() - self._hb_ns < self.heartbeat_timeout_s * 1e9
        if connected != self._was_connected:
            self._was_connected = connected
            if connected:
                log.info("link %s: heartbeat from sysid %d (%s)", self.name, self.target_system, autopilot_flavour(self._autopilot))
            else:
                log.warning("link %s: no heartbeat for %.1f s: link lost", self.name, self.heartbeat_timeout_s)

    @property
    def refusal(self) -> str | None:
        """Why the GCS must not fly what answers on this link (one line), or None: only
        another sysid answers, two vehicles answer with the configured sysid, or the
        heartbeat names the other flavour than ``flavour`` forces. As the reader thread
        judged it on its last pass (at most SELECT_S ago): the value :meth:`status` and
        :meth:`uav_status` go by, so a refusal seen here is never a connected link there
        (a live value ran ahead of them for a moment, and a loaded CI run caught it)."""
        return self._refusal

    def _current_refusal(self) -> str | None:
        connected = self._hb_ns != 0 and time.monotonic_ns() - self._hb_ns < self.heartbeat_timeout_s * 1e9
        return (self._flavour_conflict or self._peer.refusal
                or self._guard.refusal(connected=connected, url=self.url, name=self.name))

    def _check_refusal(self) -> None:
        reason = self._current_refusal()
        if reason is not None and not self._refusal_said:
            self._refusal_said = True
            log.error("link %s: %s", self.name, reason)
        self._refusal = reason

    def _is_ardupilot(self) -> bool:
        return self._hb_ns != 0 and self._autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA

    # --- sending -----------------------------------------------------------------------

    def _time_boot_ms(self) -> int:
        return ((time.monotonic_ns() - self._t0_ns) // 1_000_000) & 0xFFFFFFFF

    def _send(self, msg: Any, *, command: bool = False) -> int:
        t = self._transport.send(msg)
        if t and command:
            self._n_commands += 1
        return t

    def _send_heartbeat(self) -> None:
        self._send(
            mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE, 3
            )
        )

    def _reject_setpoint(self, what: str, reason: str) -> bool:
        self._n_rejected += 1
        self._log.warn("nan", "link %s: %s not sent: %s", self.name, what, reason)
        return False

    def _send_setpoint(self, msg: Any) -> bool:
        t = self._send(msg)
        return self._sent_setpoint(t, self._transport.last_tx_seq)

    def _sent_setpoint(self, t: int, seq: int) -> bool:
        if t:
            self._n_setpoints += 1
            self.last_setpoint_ns = t
            self.last_setpoint_seq = seq
        return bool(t)

    def send_attitude_target(self, target: AttitudeTarget) -> bool:
        """SET_ATTITUDE_TARGET of an ENU/FLU attitude target (see
        :func:`.codec.attitude_target_message`). Returns True when sent. To an ArduPilot
        only once GUID_OPTIONS bit 3 is confirmed (its thrust would be a climb rate)."""
        # The flavour first: a PX4 link pays one comparison, as before the setup moved out.
        if self._autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA and not self._ardupilot.thrust_is_thrust:
            return self._reject_setpoint("attitude target", "ArduPilot's GUID_OPTIONS bit 3 not confirmed yet")
        if not codec.AT_PAYLOAD_PACKED:  # a pymavlink with another layout: its own pack
            msg = self._encode("attitude target", codec.attitude_target_message, target)
            return msg is not None and self._send_setpoint(msg)
        # Packed straight to its payload (no message object): the setpoint's hot path.
        payload = self._encode("attitude target", codec.attitude_target_payload, target)
        if payload is None:
            return False
        # The seq from under the send lock: the reader thread's heartbeats move last_tx_seq.
        t, seq = self._transport.send_payload(codec.AT_MSG_ID, codec.AT_CRC_EXTRA, payload)
        return self._sent_setpoint(t, seq)

    def send_position_target(self, ref: PositionReference) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED) of an ENU reference (see
        :func:`.codec.position_target_message`). Returns True when sent."""
        msg = self._encode("position target", codec.position_target_message, ref)
        return msg is not None and self._send_setpoint(msg)

    def _encode(self, what: str, encode: Callable[..., Any], value: Any) -> Any | None:
        """``encode(value, ...)`` addressed to this vehicle, now; None (counted, logged)
        when the codec refuses it (a NaN never reaches the wire)."""
        try:
            return encode(value, time_boot_ms=self._time_boot_ms(), target_system=self.target_system,
                          target_component=self.target_component)
        except codec.CodecError as exc:
            self._reject_setpoint(what, str(exc))
            return None

    # --- status ------------------------------------------------------------------------

    def message(self, mtype: str) -> Any | None:
        """The newest message of a type (e.g. ``"BATTERY_STATUS"``) from the autopilot."""
        with self._lock:
            entry = self._latest.get(mtype)
        return entry[0] if entry else None

    def message_age_s(self, mtype: str) -> float:
        with self._lock:
            entry = self._latest.get(mtype)
        return (time.monotonic_ns() - entry[1]) * 1e-9 if entry else math.inf

    def wait_connected(self, timeout_s: float) -> bool:
        """Block until a heartbeat arrives (scripts and tests only)."""
        end = time.monotonic() + timeout_s
        while True:
            if self.status().connected:
                return True
            if time.monotonic() >= end:
                return False
            time.sleep(0.01)

    @property
    def heartbeats(self) -> int:
        """How many autopilot HEARTBEATs of the vehicle were taken (the state that
        :meth:`uav_status` reports changes only with one)."""
        return self._n_heartbeats

    @property
    def other_address_frames(self) -> int:
        """udpin: frames from addresses other than the locked vehicle's, ignored."""
        return self._peer.other_address_frames

    @property
    def peer_address(self) -> tuple[str, int] | None:
        """udpin: the vehicle's address, locked at its first heartbeat (:mod:`.peer_lock`)."""
        return self._peer.address

    @property
    def peer_moves(self) -> int:
        """udpin: how often the lock moved to a new address (the old one silent)."""
        return self._peer.moves

    @property
    def origin_confirmed(self) -> bool:
        """An ArduPilot answered our SET_GPS_GLOBAL_ORIGIN with GPS_GLOBAL_ORIGIN."""
        return self._ardupilot.origin_confirmed

    @property
    def thrust_is_thrust(self) -> bool:
        """An ArduPilot confirmed GUID_OPTIONS bit 3 (SET_ATTITUDE_TARGET thrust is thrust)."""
        return self._ardupilot.thrust_is_thrust

    def counters(self) -> LinkCounters:
        g = self._transport.guard
        sig = g.counters if g is not None else None
        return LinkCounters(
            received=self._seq.received,
            lost=self._seq.lost,
            other_system=self._n_other_system,
            bad_signature=sig.rejected if sig else 0,
            replayed=(sig.replayed + sig.stale_new_stream) if sig else 0,
            malformed=self._n_malformed,
            mavlink1=self._n_mavlink1,
            unknown_type=self._n_unknown,
            sent=self._transport.sent,
            setpoints_sent=self._n_setpoints,
            setpoints_rejected=self._n_rejected,
            commands_sent=self._n_commands,
        )

    def status(self) -> LinkStatus:
        now = time.monotonic_ns()
        with self._lock:
            hb_ns, autopilot, vtype = self._hb_ns, self._autopilot, self._vehicle_type
            base_mode, custom_mode, sys_status = self._base_mode, self._custom_mode, self._system_status
            latest = dict(self._latest)
            quality = self._seq.quality(now)
        hb_age = (now - hb_ns) * 1e-9 if hb_ns else math.inf
        connected = hb_age < self.heartbeat_timeout_s and self._refusal is None
        has_hb = hb_ns != 0
        armed = has_hb and bool(base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        tm = telemetry(latest, now)
        return LinkStatus(
            name=self.name,
            target_system=self.target_system,
            connected=connected,
            heartbeat_age_s=hb_age,
            autopilot=autopilot_flavour(autopilot) if has_hb else "unknown",
            vehicle_type=vtype,
            armed=armed,
            mode=decode_mode(autopilot, vtype, custom_mode) if has_hb else "UNKNOWN",
            offboard=has_hb and mode_accepts_setpoints(autopilot, vtype, custom_mode),
            landed=landed(tm.landed_state, armed),
            landed_state=tm.landed_state,
            system_status=sys_status,
            position_enu_m=tm.position_enu_m,
            velocity_enu_mps=tm.velocity_enu_mps,
            position_age_s=tm.position_age_s,
            rpy_rad=tm.rpy_rad,
            quaternion_wxyz=tm.quaternion_wxyz,
            body_rates_flu_radps=tm.body_rates_flu_radps,
            attitude_age_s=tm.attitude_age_s,
            battery_voltage_v=tm.battery_voltage_v,
            battery_remaining=tm.battery_remaining,
            link_quality=quality if connected else 0.0,
            counters=self.counters(),
        )

    def uav_status(self) -> UavStatus:
        """What the station consumes: :meth:`status`'s connected, armed, offboard and
        landed, computed alone. It runs every cycle before the setpoint is sent, and the
        full status (telemetry decoding, link quality, counters) cost several times more."""
        now = time.monotonic_ns()
        with self._lock:
            hb_ns, autopilot, vtype = self._hb_ns, self._autopilot, self._vehicle_type
            base_mode, custom_mode = self._base_mode, self._custom_mode
            ess = self._latest.get("EXTENDED_SYS_STATE")
        has_hb = hb_ns != 0
        armed = has_hb and bool(base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        return UavStatus(
            connected=has_hb and (now - hb_ns) * 1e-9 < self.heartbeat_timeout_s and self._refusal is None,
            armed=armed,
            offboard=has_hb and mode_accepts_setpoints(autopilot, vtype, custom_mode),
            landed=landed(ess[0].landed_state if ess else None, armed),
        )
