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

from gcs.adapters.bus import Bus
from gcs.config import Config

log = logging.getLogger("tandem.ugv")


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
