"""What the station exchanges with the vehicle links: small value types, in a module of
their own so a link can use them without importing the station (and its planner)."""

from __future__ import annotations

from typing import NamedTuple


class UavStatus(NamedTuple):
    """What the GCS knows of one autopilot (heartbeat, EXTENDED_SYS_STATE)."""

    connected: bool
    armed: bool
    offboard: bool
    landed: bool


class UgvStatus(NamedTuple):
    alive: bool
    speed_mps: float
    """Measured (wheel encoder) speed; NaN when unknown, then mocap's is used."""


class DriveCommand(NamedTuple):
    speed_mps: float
    steer_rad: float


class Request(NamedTuple):
    vehicle: str
    action: str
    """'offboard', 'arm', 'disarm', or 'land' (hand the UAV to its autopilot's own
    landing: the GCS cannot fly it without its mocap pose)."""
