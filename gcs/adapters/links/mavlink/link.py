"""The GCS side of one MAVLink 2 link to an autopilot (PX4 or ArduPilot), over pymavlink.

One :class:`MavlinkLink` per vehicle; a context manager: entering opens the transport
and starts its one reader thread; leaving stops and joins the thread and closes the
transport, also when the body raised. It composes the parts of this package:
:mod:`.transport` (bytes, reader thread, signing), :mod:`.codec` (setpoints and vision
in ENU/FLU -> NED/FRD), :mod:`.commands` (acks, retries, parameters), :mod:`.status`
(what the vehicle says, link quality) and :mod:`.flavours` (PX4 / ArduPilot modes).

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
- ArduPilot: once its heartbeat is heard the link sets the EKF origin
  (SET_GPS_GLOBAL_ORIGIN, resent each second until GPS_GLOBAL_ORIGIN answers; also
  sent before the first vision pose) and GUID_OPTIONS bit 3, so that
  SET_ATTITUDE_TARGET's thrust is thrust, not ArduCopter's default climb-rate demand:
  attitude targets are held back (counted as rejected) until the autopilot confirmed
  the bit. Landing is LAND mode (custom mode 9).
- A listening UDP link (``udpin:``) locks onto the address of the first autopilot
  HEARTBEAT from ``target_system``: from then on it sends only there (pymavlink alone
  would send every setpoint and command to every address that ever sent it a
  datagram), and frames from any other address are counted
  (:attr:`MavlinkLink.other_address_frames`) and ignored. Frames of the configured
  sysid's autopilot component from two addresses that are both alive (each one sent a
  frame after the other's first, within ``heartbeat_timeout_s``; locked or not yet) are
  a refusal, "heartbeats of sysid N from two addresses A and B" (below): the lock is
  kept, so whoever took it still gets nothing of the other's. The vehicle moves to a
  new address (a companion's mavlink-router restarting, DHCP) by an autopilot
  HEARTBEAT from there once the locked address has been silent for at least
  ``heartbeat_timeout_s`` (logged once per move; not a refusal).
  Without signing the lock is only as good as the first heartbeat: anyone on the
  network can send one before the vehicle does, or after it went silent, and be
  locked onto (the refusal above catches them only while the vehicle is also heard).
  Signing is what makes it safe: an unsigned, badly signed or replayed frame is
  rejected before it is looked at, so it neither takes the lock, nor moves it, nor
  raises the refusal (``tandem check`` fails unsigned links that are not loopback).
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
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs.adapters.links.mavlink import codec
from gcs.adapters.links.mavlink.commands import CommandHandle, Commands, failed
from gcs.adapters.links.flavours import (
    EKF_ORIGIN,
    FLAVOUR_AUTOPILOT,
    autopilot_flavour,
    decode_mode,
    mode_accepts_setpoints,
    set_mode_params,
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
from gcs.core.interfaces import Request, UavStatus

if TYPE_CHECKING:
    from gcs.config import Follower
    from gcs.config import Mavlink as MavlinkConfig

log = logging.getLogger("tandem.mavlink")

_HEARTBEAT_PERIOD_NS = 1_000_000_000
_SETUP_PERIOD_NS = 1_000_000_000
"""ArduPilot setup (EKF origin, GUID_OPTIONS): how often an unanswered step is retried."""
GUID_OPTIONS_THRUST_AS_THRUST = 1 << 3
_MULTIROTOR_TYPES = frozenset((
    mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_TYPE_HEXAROTOR, mavlink2.MAV_TYPE_OCTOROTOR,
    mavlink2.MAV_TYPE_TRICOPTER, mavlink2.MAV_TYPE_COAXIAL, mavlink2.MAV_TYPE_HELICOPTER,
    mavlink2.MAV_TYPE_DECAROTOR, mavlink2.MAV_TYPE_DODECAROTOR,
))
"""ArduCopter's vehicle types (HEARTBEAT.type): the only ones GUID_OPTIONS bit 3 is set on."""
"""ArduCopter GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is thrust (not a climb rate)."""


class MavlinkLink:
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
        self._n_other_address = 0
        self.peer_address: tuple[str, int] | None = None
        """udpin: the vehicle's address, locked at its first heartbeat (module docstring)."""
        self._addr_seen: dict[tuple[str, int], list[int]] = {}
        """udpin: [first_ns, last_ns] of the current stream of autopilot frames of
        ``target_system`` from each address (reader thread only)."""
        self._two_addresses: str | None = None
        self.peer_moves = 0
        """udpin: how often the lock moved to a new address (the old one silent)."""
        self._n_heartbeats = 0
        self._n_setpoints = 0
        self._n_rejected = 0
        self._n_commands = 0
        self._guard = SysidGuard(target_system)
        self._refusal: str | None = None
        self._refusal_said = False
        self._flavour_conflict: str | None = None
        # ArduPilot setup: EKF origin and GUID_OPTIONS bit 3 (reader thread only).
        self._origin_sent = False
        self.origin_confirmed = False
        """An ArduPilot answered our SET_GPS_GLOBAL_ORIGIN with GPS_GLOBAL_ORIGIN."""
        self.thrust_is_thrust = False
        """An ArduPilot confirmed GUID_OPTIONS bit 3 (SET_ATTITUDE_TARGET thrust is thrust)."""
        self._next_origin_ns = 0
        self._guid_handle: CommandHandle | None = None
        self._next_guid_ns = 0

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
            deadline = min(deadline, self._ardupilot_setup(now))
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
        if addr is not None and src == self.target_system and comp == self.target_component:
            self._watch_address(addr, now)
            if (self.peer_address is not None and addr != self.peer_address and mtype == "HEARTBEAT"
                    and m.autopilot != mavlink2.MAV_AUTOPILOT_INVALID):
                self._maybe_move(addr, now)  # on success addr is the peer: handled below
        if addr is not None and self.peer_address is not None and addr != self.peer_address:
            self._n_other_address += 1
            self._log.warn("addr", "link %s: ignoring frames from %s:%d (the vehicle is at %s:%d)", self.name,
                           addr[0], addr[1], self.peer_address[0], self.peer_address[1])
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
            autopilot = self._effective_autopilot(m.autopilot)
            if autopilot is None:
                return  # refused: the heartbeat names the other flavour
            if addr is not None and self.peer_address is None:
                self.peer_address = addr
                self._transport.lock_peer(addr)
                log.info("link %s: vehicle at %s:%d; sending only there", self.name, addr[0], addr[1])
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
        elif mtype == "GPS_GLOBAL_ORIGIN" and self._origin_sent and not self.origin_confirmed:
            self.origin_confirmed = True
            log.info("link %s: EKF origin set (%.7f, %.7f, %.1f m)", self.name,
                     m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
        with self._lock:
            self._latest[mtype] = (m, now)

    def _watch_address(self, addr: tuple[str, int], now: int) -> None:
        """udpin: one autopilot frame of ``target_system`` from ``addr`` (reader thread).

        Two senders are both alive when one of them sent a frame after the other's
        stream began and the other is speaking now: two vehicles, or a stranger beside
        the vehicle. A vehicle that moved has stopped before its new address began, so
        its streams do not overlap that way, however short the gap."""
        timeout_ns = int(self.heartbeat_timeout_s * 1e9)
        entry = self._addr_seen.get(addr)
        if entry is None or now - entry[1] >= timeout_ns:
            if entry is None:
                stale = [a for a, (_, last) in self._addr_seen.items() if now - last >= timeout_ns]
                for a in stale:
                    del self._addr_seen[a]
                if len(self._addr_seen) >= 16:  # a flood of source addresses: forget the quietest
                    del self._addr_seen[min(self._addr_seen, key=lambda a: self._addr_seen[a][1])]
            entry = self._addr_seen[addr] = [now, now]  # a new stream (or one back after a silence)
        else:
            entry[1] = now
        if self._two_addresses is not None:
            return
        for other, (_, last) in self._addr_seen.items():
            if other != addr and now - last < timeout_ns and last > entry[0]:
                # Worded as SysidGuard's duplicate (the same refusal), plus the addresses.
                self._two_addresses = (
                    f"{self.name}: two vehicles answer as sysid {self.target_system} at {self.url}: heartbeats of "
                    f"sysid {self.target_system} from two addresses {other[0]}:{other[1]} and {addr[0]}:{addr[1]}: "
                    f"refusing to fly either (a second vehicle with this sysid, or a stranger forging it: give "
                    f"each vehicle its own sysid, and sign the link)"
                )
                return

    def _maybe_move(self, addr: tuple[str, int], now: int) -> None:
        """udpin: an autopilot HEARTBEAT of ``target_system`` from ``addr``, not the locked
        address: the lock moves there if the locked address has been silent for at least
        ``heartbeat_timeout_s`` and no refusal stands (reader thread)."""
        old = self.peer_address
        if old is None or self._two_addresses is not None:
            return
        last = self._addr_seen.get(old, (0, -(1 << 62)))[1]
        silent_s = (now - last) * 1e-9
        if silent_s < self.heartbeat_timeout_s:
            return
        self.peer_address = addr
        self._transport.lock_peer(addr)
        self.peer_moves += 1
        log.warning("link %s: the vehicle moved from %s:%d (silent %.1f s) to %s:%d; sending only there",
                    self.name, old[0], old[1], silent_s, addr[0], addr[1])

    def _check_connection(self) -> None:
        connected = self._hb_ns != 0 and time.monotonic_ns() - self._hb_ns < self.heartbeat_timeout_s * 1e9
        if connected != self._was_connected:
            self._was_connected = connected
            if connected:
                log.info("link %s: heartbeat from sysid %d (%s)", self.name, self.target_system, autopilot_flavour(self._autopilot))
            else:
                log.warning("link %s: no heartbeat for %.1f s: link lost", self.name, self.heartbeat_timeout_s)

    def _effective_autopilot(self, autopilot: int) -> int | None:
        """The MAV_AUTOPILOT the link drives: the heartbeat's, or the forced flavour's;
        None (and a refusal) when a forced flavour meets a heartbeat of the other one."""
        if self.flavour == "auto":
            return autopilot
        forced = FLAVOUR_AUTOPILOT[self.flavour]
        said = autopilot_flavour(autopilot)
        if said in FLAVOUR_AUTOPILOT and said != self.flavour:
            self._flavour_conflict = (
                f"{self.name}: the autopilot at {self.url} says it is {said}, but mavlink.flavour is "
                f"{self.flavour!r}: refusing it (set flavour = \"auto\" or \"{said}\")"
            )
            return None
        return forced

    @property
    def refusal(self) -> str | None:
        """Why the GCS must not fly what answers on this link (one line), or None: only
        another sysid answers, two vehicles answer with the configured sysid, or the
        heartbeat names the other flavour than ``flavour`` forces."""
        connected = self._hb_ns != 0 and time.monotonic_ns() - self._hb_ns < self.heartbeat_timeout_s * 1e9
        return (self._flavour_conflict or self._two_addresses
                or self._guard.refusal(connected=connected, url=self.url, name=self.name))

    def _check_refusal(self) -> None:
        reason = self.refusal
        if reason is not None and not self._refusal_said:
            self._refusal_said = True
            log.error("link %s: %s", self.name, reason)
        self._refusal = reason

    def _is_ardupilot(self) -> bool:
        return self._hb_ns != 0 and self._autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA

    def _send_origin(self) -> None:
        lat, lon, alt = self.ekf_origin
        self._origin_sent = True
        self._send(mavlink2.MAVLink_set_gps_global_origin_message(
            self.target_system, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1e3)),
            time.time_ns() // 1000,
        ))

    def _ardupilot_setup(self, now: int) -> int:
        """One step of an ArduPilot's setup (reader thread): the EKF origin until it is
        confirmed, and GUID_OPTIONS read, then bit 3 set (other bits kept). Returns when
        it wants to run next."""
        if not self.origin_confirmed and now >= self._next_origin_ns:
            self._next_origin_ns = now + _SETUP_PERIOD_NS
            self._send_origin()
        # GUID_OPTIONS bit 3 is ArduCopter's meaning only: on ArduPilot Rover (a MAVLink
        # UGV behind this same link) the bit is another option, so never touch it there.
        if not self.thrust_is_thrust and self._vehicle_type in _MULTIROTOR_TYPES:
            h = self._guid_handle
            if h is None and now >= self._next_guid_ns:
                self._guid_handle = self.get_param("GUID_OPTIONS")
            elif h is not None and h.done:
                self._guid_handle = None
                if not h.ok:
                    self._next_guid_ns = now + _SETUP_PERIOD_NS
                    self._log.warn("guid", "link %s: %s: %s (retrying)", self.name, h.name, h.error)
                elif int(h.value) & GUID_OPTIONS_THRUST_AS_THRUST:
                    self.thrust_is_thrust = True
                    log.info("link %s: GUID_OPTIONS %d: SET_ATTITUDE_TARGET thrust is thrust", self.name, int(h.value))
                else:
                    self._guid_handle = self.set_param(
                        "GUID_OPTIONS", int(h.value) | GUID_OPTIONS_THRUST_AS_THRUST,
                        param_type=mavlink2.MAV_PARAM_TYPE_INT32,
                    )
        return min(self._next_origin_ns if not self.origin_confirmed else now + _SETUP_PERIOD_NS,
                   now + 50_000_000 if self._guid_handle is not None else now + _SETUP_PERIOD_NS)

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
        if t:
            self._n_setpoints += 1
            self.last_setpoint_ns = t
            self.last_setpoint_seq = self._transport.last_tx_seq
        return bool(t)

    def send_attitude_target(self, target: AttitudeTarget) -> bool:
        """SET_ATTITUDE_TARGET of an ENU/FLU attitude target (see
        :func:`.codec.attitude_target_message`). Returns True when sent. To an ArduPilot
        only once GUID_OPTIONS bit 3 is confirmed (its thrust would be a climb rate)."""
        if not self.thrust_is_thrust and self._autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return self._reject_setpoint("attitude target", "ArduPilot's GUID_OPTIONS bit 3 not confirmed yet")
        try:
            msg = codec.attitude_target_message(
                target,
                time_boot_ms=self._time_boot_ms(),
                target_system=self.target_system,
                target_component=self.target_component,
            )
        except codec.CodecError as exc:
            return self._reject_setpoint("attitude target", str(exc))
        return self._send_setpoint(msg)

    def send_position_target(self, ref: PositionReference) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED) of an ENU reference (see
        :func:`.codec.position_target_message`). Returns True when sent."""
        try:
            msg = codec.position_target_message(
                ref,
                time_boot_ms=self._time_boot_ms(),
                target_system=self.target_system,
                target_component=self.target_component,
            )
        except codec.CodecError as exc:
            return self._reject_setpoint("position target", str(exc))
        return self._send_setpoint(msg)

    def send_vision_pose(
        self,
        t_ns: int,
        position_m: Sequence[float],
        quaternion_wxyz: Sequence[float],
        *,
        position_variance_m2: float | None = None,
        angle_variance_rad2: float | None = None,
        reset_counter: int = 0,
    ) -> bool:
        """VISION_POSITION_ESTIMATE of a mocap pose (ENU position, ENU/FLU wxyz) taken at
        ``t_ns`` (mid-exposure, monotonic). Without variances the covariance is sent as
        "unknown", so the autopilot uses its own noise parameters. An ArduPilot gets
        its EKF origin first."""
        if not self._origin_sent and self._is_ardupilot() and not self.passive:
            self._send_origin()
        try:
            msg = codec.vision_position_estimate_message(
                t_ns,
                position_m,
                quaternion_wxyz,
                position_variance_m2=position_variance_m2,
                angle_variance_rad2=angle_variance_rad2,
                reset_counter=reset_counter,
            )
        except codec.CodecError as exc:
            return self._reject_setpoint("vision pose", str(exc))
        t = self._send(msg)
        if t:
            self.last_vision_ns = t
        return bool(t)

    def send_odometry(
        self,
        t_ns: int,
        position_m: Sequence[float],
        quaternion_wxyz: Sequence[float],
        velocity_mps: Sequence[float] | None = None,
        body_rates_flu_radps: Sequence[float] | None = None,
        **options: Any,
    ) -> bool:
        """ODOMETRY of a mocap pose (see :func:`.codec.odometry_message` for the frames
        and the keyword options)."""
        try:
            msg = codec.odometry_message(t_ns, position_m, quaternion_wxyz, velocity_mps, body_rates_flu_radps, **options)
        except codec.CodecError as exc:
            return self._reject_setpoint("odometry", str(exc))
        t = self._send(msg)
        if t:
            self.last_vision_ns = t
        return bool(t)

    # --- commands ----------------------------------------------------------------------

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
        return self._n_other_address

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
