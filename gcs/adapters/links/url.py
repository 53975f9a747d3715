"""The one MAVLink URL grammar of the project (pure: no pymavlink, no sockets).

Lives beside, not inside, the ``mavlink`` package so that :mod:`gcs.config` can validate
``team.followers[].mavlink`` without importing pymavlink or the link.

=========================  =================================================================
``udp:HOST:PORT``          the autopilot listens at HOST:PORT; the GCS sends there first
                           (pymavlink ``udpout``); the simulated autopilot binds HOST:PORT
``udpout:HOST:PORT``       the same, spelt as pymavlink spells it
``udpin:HOST:PORT``        we listen at HOST:PORT; the autopilot sends to us first
``tcp:HOST:PORT``          TCP client to HOST:PORT
``serial:DEVICE:BAUD``     a serial port, e.g. ``serial:/dev/ttyACM0:921600``
=========================  =================================================================
"""

from __future__ import annotations

from typing import Literal, NamedTuple

Kind = Literal["udp", "udpout", "udpin", "tcp", "serial"]
_NET: tuple[str, ...] = ("udp", "udpout", "udpin", "tcp")
_BAUDS_MAX = 20_000_000


class MavlinkUrl(NamedTuple):
    kind: Kind
    host: str
    """Host name or address (network kinds), or the device path (serial)."""
    port: int
    """UDP/TCP port (0: the OS picks, only for udpin), or the baud rate (serial)."""

    def pymavlink_device(self) -> tuple[str, int]:
        """(device string, baud) for ``pymavlink.mavutil.mavlink_connection``."""
        if self.kind == "serial":
            return self.host, self.port
        kind = "udpout" if self.kind == "udp" else self.kind
        return f"{kind}:{self.host}:{self.port}", 0


def parse_mavlink_url(url: str) -> MavlinkUrl:
    """``kind:HOST:PORT`` or ``serial:DEVICE:BAUD`` -> (kind, host or device, port or baud).

    Raises ValueError with a one-line reason (no port, no baud, a port outside
    1..65535, an unknown scheme...).
    """
    scheme, sep, rest = url.partition(":")
    if not sep or not rest:
        raise ValueError(f"{url!r}: expected scheme:address (udp:HOST:PORT, serial:DEVICE:BAUD...)")
    if scheme in _NET:
        host, sep, port = rest.rpartition(":")
        if not sep:
            raise ValueError(f"{url!r}: no port (expected {scheme}:HOST:PORT)")
        if not host:
            raise ValueError(f"{url!r}: no host (expected {scheme}:HOST:PORT)")
        if not port.isdigit() or not port.isascii():
            raise ValueError(f"{url!r}: port {port!r} is not a number (expected {scheme}:HOST:PORT)")
        n = int(port)
        # Port 0 ("any") only makes sense where we bind: udpin.
        lowest = 0 if scheme == "udpin" else 1
        if not lowest <= n <= 65535:
            raise ValueError(f"{url!r}: port {n} outside {lowest}..65535")
        if any(c.isspace() for c in host) or host.startswith("[") != host.endswith("]"):
            raise ValueError(f"{url!r}: bad host {host!r}")
        return MavlinkUrl(scheme, host, n)  # type: ignore[arg-type]
    if scheme == "serial":
        dev, sep, baud = rest.rpartition(":")
        if not sep or not dev:
            raise ValueError(f"{url!r}: no baud rate (expected serial:DEVICE:BAUD)")
        if not baud.isdigit() or not baud.isascii() or not 0 < int(baud) <= _BAUDS_MAX:
            raise ValueError(f"{url!r}: baud rate {baud!r} is not a positive number")
        return MavlinkUrl("serial", dev, int(baud))
    raise ValueError(f"{url!r}: unknown scheme {scheme!r} (udp, udpout, udpin, tcp, serial)")
