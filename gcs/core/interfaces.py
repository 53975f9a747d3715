"""What the station exchanges with the outside: small value types, and one ``Protocol``
per outside thing (a UAV link, a UGV link, a source of truth for scoring), so the one
station driver runs over Zenoh and MAVLink or over in-process vehicles alike.

Pure: the protocols name methods; the adapters (gcs/adapters) and the simulator's
in-process links (vehicles_sim/inprocess.py) implement them.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from typing import NamedTuple, Protocol

from gcs.core.control.position import AttitudeTarget, PositionReference


class UavStatus(NamedTuple):
    """What the GCS knows of one autopilot (heartbeat, EXTENDED_SYS_STATE)."""

    connected: bool
    armed: bool
    offboard: bool
    landed: bool
    mode: str = ""
    """The autopilot's mode name in its own flavour ('OFFBOARD', 'AUTO_LAND', 'GUIDED')."""


class UgvStatus(NamedTuple):
    alive: bool
    speed_mps: float
    """Measured (wheel encoder) speed; NaN when unknown, then mocap's is used."""


class DriveCommand(NamedTuple):
    speed_mps: float
    steer_rad: float


class Action(enum.StrEnum):
    """What the station asks of an autopilot."""

    OFFBOARD = "offboard"
    """The mode that takes the GCS's setpoints (PX4 OFFBOARD, ArduPilot GUIDED)."""
    ARM = "arm"
    DISARM = "disarm"
    LAND = "land"
    """Hand the UAV to its autopilot's own landing (the GCS cannot fly it without its
    mocap pose)."""


class Request(NamedTuple):
    vehicle: str
    action: Action | str


class Commandable(Protocol):
    """The commands an autopilot link offers; each returns the link's own handle."""

    def set_mode_offboard(self) -> object: ...
    def arm(self) -> object: ...
    def disarm(self) -> object: ...
    def land(self) -> object: ...


_METHODS = {
    Action.OFFBOARD: "set_mode_offboard",
    Action.ARM: "arm",
    Action.DISARM: "disarm",
    Action.LAND: "land",
}


def dispatch(link: Commandable, action: Action | str) -> object:
    """The one dispatcher from a station request to a link's command."""
    try:
        name = _METHODS[Action(action)]
    except ValueError:
        raise ValueError(f"unknown action {action!r}") from None
    return getattr(link, name)()


class UavLink(Commandable, Protocol):
    """One UAV's autopilot as the station driver uses it (gcs/adapters/links/mavlink for
    a real or simulated autopilot over MAVLink, vehicles_sim/inprocess.py in process)."""

    def uav_status(self) -> UavStatus: ...
    def send_attitude_target(self, target: AttitudeTarget) -> bool: ...
    def send_position_target(self, ref: PositionReference) -> bool: ...
    def send_vision_pose(
        self, t_ns: int, position_m: Sequence[float], quaternion_wxyz: Sequence[float]
    ) -> bool: ...


class UgvLink(Protocol):
    """The UGV as the station driver uses it (Zenoh DriveCmd/UgvState, or in process)."""

    def send_drive(self, t_ns: int, cmd: DriveCommand) -> None: ...
    def ugv_status(self, now_ns: int) -> UgvStatus: ...


class TruthState(NamedTuple):
    """A vehicle's true state (simulation only), for scoring the run."""

    position_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    yaw_rate_radps: float


class TruthSource(Protocol):
    def truth(self) -> dict[str, TruthState]: ...
