"""A listening UDP link's (``udpin:``) lock onto the one address its vehicle speaks from.

Apart from :mod:`.link` because it is one rule with its own state (the addresses heard,
the lock, its moves), run on the reader thread only, and not needed by any other kind
of link: the link asks it about each frame from a ``udpin`` socket and counts what it
turns away.

The rule: the link locks onto the address of the first autopilot HEARTBEAT from
``target_system``: from then on it sends only there (pymavlink alone would send every
setpoint and command to every address that ever sent it a datagram), and frames from
any other address are counted (:attr:`PeerLock.other_address_frames`) and ignored.
Frames of the configured sysid's autopilot component from two addresses that are both
alive (each one sent a frame after the other's first, within ``heartbeat_timeout_s``;
locked or not yet) are a refusal, "heartbeats of sysid N from two addresses A and B"
(:attr:`PeerLock.refusal`): the lock is kept, so whoever took it still gets nothing of
the other's. The vehicle moves to a new address (a companion's mavlink-router
restarting, DHCP) by an autopilot HEARTBEAT from there once the locked address has been
silent for at least ``heartbeat_timeout_s`` (logged once per move; not a refusal).

Without signing the lock is only as good as the first heartbeat: anyone on the network
can send one before the vehicle does, or after it went silent, and be locked onto (the
refusal above catches them only while the vehicle is also heard). Signing is what makes
it safe: an unsigned, badly signed or replayed frame is rejected before it is looked
at, so it neither takes the lock, nor moves it, nor raises the refusal (``tandem
check`` fails unsigned links that are not loopback).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from gcs.adapters.links.mavlink.transport import RateLimitedLog

log = logging.getLogger("tandem.mavlink")

Address = tuple[str, int]

_MAX_ADDRESSES = 16
"""Streams remembered at once: a flood of source addresses forgets the quietest."""


class PeerLock:
    """The udpin lock of one link (reader thread only; see the module docstring).

    ``lock_peer``: tells the transport to send only to an address from now on."""

    def __init__(self, *, name: str, url: str, target_system: int, heartbeat_timeout_s: float,
                 lock_peer: Callable[[Address], None], warn: RateLimitedLog) -> None:
        self.name = name
        self.url = url
        self.target_system = target_system
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.timeout_ns = int(heartbeat_timeout_s * 1e9)
        self._lock_peer = lock_peer
        self._warn = warn
        self.address: Address | None = None
        """The vehicle's address, locked at its first heartbeat."""
        self.moves = 0
        """How often the lock moved to a new address (the old one silent)."""
        self.other_address_frames = 0
        """Frames from addresses other than the locked vehicle's, ignored."""
        self.refusal: str | None = None
        """Set once two live addresses spoke as the vehicle's autopilot."""
        self._seen: dict[Address, list[int]] = {}
        """[first_ns, last_ns] of the current stream of autopilot frames of
        ``target_system`` from each address."""

    def admit(self, addr: Address, now: int, *, vehicle: bool, autopilot_heartbeat: bool) -> bool:
        """Whether a frame from ``addr`` is to be looked at: False (counted, logged) when
        the lock stands on another address. ``vehicle``: the frame is from
        ``target_system``'s autopilot component; ``autopilot_heartbeat``: it is an
        autopilot's HEARTBEAT (which may move the lock here)."""
        if vehicle:
            self._watch(addr, now)
            if autopilot_heartbeat and self.address is not None and addr != self.address:
                self._maybe_move(addr, now)  # on success addr is the peer: admitted below
        locked = self.address
        if locked is None or addr == locked:
            return True
        self.other_address_frames += 1
        self._warn.warn("addr", "link %s: ignoring frames from %s:%d (the vehicle is at %s:%d)", self.name,
                        addr[0], addr[1], locked[0], locked[1])
        return False

    def take(self, addr: Address) -> None:
        """The first autopilot heartbeat of the vehicle came from ``addr``: lock onto it."""
        self.address = addr
        self._lock_peer(addr)
        log.info("link %s: vehicle at %s:%d; sending only there", self.name, addr[0], addr[1])

    def _watch(self, addr: Address, now: int) -> None:
        """One autopilot frame of ``target_system`` from ``addr``.

        Two senders are both alive when one of them sent a frame after the other's
        stream began and the other is speaking now: two vehicles, or a stranger beside
        the vehicle. A vehicle that moved has stopped before its new address began, so
        its streams do not overlap that way, however short the gap."""
        timeout_ns = self.timeout_ns
        seen = self._seen
        entry = seen.get(addr)
        if entry is None or now - entry[1] >= timeout_ns:
            if entry is None:
                for a in [a for a, (_, last) in seen.items() if now - last >= timeout_ns]:
                    del seen[a]
                if len(seen) >= _MAX_ADDRESSES:
                    del seen[min(seen, key=lambda a: seen[a][1])]
            entry = seen[addr] = [now, now]  # a new stream (or one back after a silence)
        else:
            entry[1] = now
        if self.refusal is not None:
            return
        for other, (_, last) in seen.items():
            if other != addr and now - last < timeout_ns and last > entry[0]:
                # Worded as SysidGuard's duplicate (the same refusal), plus the addresses.
                self.refusal = (
                    f"{self.name}: two vehicles answer as sysid {self.target_system} at {self.url}: heartbeats of "
                    f"sysid {self.target_system} from two addresses {other[0]}:{other[1]} and {addr[0]}:{addr[1]}: "
                    f"refusing to fly either (a second vehicle with this sysid, or a stranger forging it: give "
                    f"each vehicle its own sysid, and sign the link)"
                )
                return

    def _maybe_move(self, addr: Address, now: int) -> None:
        """An autopilot HEARTBEAT of ``target_system`` from ``addr``, not the locked
        address: the lock moves there if the locked address has been silent for at least
        ``heartbeat_timeout_s`` and no refusal stands."""
        old = self.address
        if old is None or self.refusal is not None:
            return
        last = self._seen.get(old, (0, -(1 << 62)))[1]
        silent_s = (now - last) * 1e-9
        if silent_s < self.heartbeat_timeout_s:
            return
        self.address = addr
        self._lock_peer(addr)
        self.moves += 1
        log.warning("link %s: the vehicle moved from %s:%d (silent %.1f s) to %s:%d; sending only there",
                    self.name, old[0], old[1], silent_s, addr[0], addr[1])
