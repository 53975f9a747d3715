"""The GCS's UGV link chosen by ``[ugv] link`` (docs/ugv_links.md):

- ``zenoh``: tandem's DriveCmd / UgvState on the team's bus
  (:class:`gcs.adapters.zenoh_links.ZenohUgvLink`);
- ``ros2``: a ROS 2 robot over rmw_zenoh (:class:`gcs.adapters.links.ros2.Ros2UgvLink`);
- ``mavlink``: a MAVLink rover (:class:`gcs.adapters.links.ugv_mavlink.MavlinkUgvLink`).

Each implements :class:`gcs.core.interfaces.UgvLink` and has a ``seq`` (commands sent,
for the trace). The ros2 and mavlink links own a session or a socket: they are tied to
the bus's lifetime and closed with it (the GCS's ``with Bus`` block), after the stop the
GCS sends last.
"""

from __future__ import annotations

import logging
import pathlib
from typing import TYPE_CHECKING

from gcs.core.control.steering import within_limits
from gcs.core.interfaces import DriveCommand

if TYPE_CHECKING:  # annotations only: the ros2 and mavlink links import this module for DriveLimits
    from gcs.adapters.bus import Bus
    from gcs.config import Config

log = logging.getLogger("tandem.ugv")


class DriveLimits:
    """The ``[ugv]`` drive limits of the ros2 and mavlink links (their base), counted.

    :meth:`limit` applies :func:`~gcs.core.control.steering.within_limits` (speed to
    ``speed_max_mps``, steering to ``steer_limit_rad``, NaN refused) to a command before
    it is sent, and counts what it did in :attr:`rejected` and :attr:`clipped`."""

    def __init__(self, ugv_cfg) -> None:
        self.steer_limit_rad = ugv_cfg.steer_limit_rad
        self.speed_max_mps = ugv_cfg.speed_max_mps
        self.rejected = 0
        """Non-finite commands, not sent."""
        self.clipped = 0
        """Commands sent with their speed or steering clipped to the car's limits."""

    def limit(self, cmd: DriveCommand) -> tuple[float, float] | None:
        """(speed m/s, steering rad) within the limits, or None (counted) for a command
        that must not be sent."""
        limited = within_limits(cmd.speed_mps, cmd.steer_rad, self.speed_max_mps, self.steer_limit_rad)
        if limited is None:
            self.rejected += 1
        elif limited[0] != cmd.speed_mps or limited[1] != cmd.steer_rad:
            self.clipped += 1
        return limited


class _CloseWithBus:
    """Put among the bus's entities, so that closing the bus closes the link too."""

    def __init__(self, link) -> None:
        self._link = link

    def undeclare(self) -> None:
        try:
            self._link.close()
        except Exception:  # noqa: BLE001 - the bus must still close its own session
            log.exception("closing the UGV link failed")


def make_ugv_link(cfg: Config, bus: Bus, *, signing_key: bytes | None = None, out_dir: pathlib.Path | None = None):
    """The UGV link of ``cfg.ugv.link``. ``signing_key``: the run's MAVLink key (mavlink
    link only); ``out_dir``: where the mavlink link writes ``<ugv>.tlog``."""
    kind = cfg.ugv.link
    if kind == "zenoh":
        from gcs.adapters.zenoh_links import ZenohUgvLink

        return ZenohUgvLink(bus, cfg)
    if kind == "ros2":
        from gcs.adapters.links.ros2 import Ros2UgvLink

        link = Ros2UgvLink(cfg)
    elif kind == "mavlink":
        from gcs.adapters.links.ugv_mavlink import MavlinkUgvLink

        tlog = out_dir / f"{cfg.ugv.name}.tlog" if out_dir is not None else None
        link = MavlinkUgvLink(cfg, signing_key=signing_key, tlog_path=tlog)
    else:  # the config's Literal makes this unreachable from a loaded config
        raise ValueError(f"[ugv] link {kind!r}: one of zenoh, ros2, mavlink")
    bus._entities.append(_CloseWithBus(link))
    return link
