"""What the vehicles are sensed and pushed by: the mocap (its simulated noise and the
lab's real source, ``[mocap]``, ``[mocap.source]``), the wind (``[wind]``) and the
simulator's own settings (``[sim]``, ``[sim.uav]``, ``[sim.ugv]``).

Apart from the vehicles: these describe the world around them (simulated or real), not
a vehicle the GCS drives.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from gcs.config._base import _S, NonNeg, NonNegVec3, Pos, Prob, Vec3

MOCAP_SYSTEMS = ("mock", "optitrack", "optitrack_closed_source", "vicon", "qualisys", "nokov", "vrpn",
                 "motionanalysis", "fzmotion")
"""The systems ``motioncapture.connect`` knows (libmotioncapture's src/motioncapture.cpp)."""


class MocapSource(_S):
    """Where the GCS's mocap poses come from (``tandem mocap-bridge``, docs/mocap.md)."""

    backend: Literal["zenoh", "motioncapture"]
    """zenoh: poses already on Zenoh (the simulated mocap, any other bridge);
    motioncapture: ``tandem gcs`` runs ``tandem mocap-bridge`` over libmotioncapture."""
    system: str
    """motioncapture: the ``motioncapture.connect`` type (optitrack, vicon, qualisys, ...)."""
    hostname: str
    """motioncapture: the mocap server's address."""
    options: dict[str, str]
    """More ``motioncapture.connect`` options, passed through as strings."""
    up_axis: Literal["y", "z"]
    """The streamed frame's up axis: y (Motive's default Y-up streaming) or z."""
    connect_timeout_s: Annotated[float, msgspec.Meta(gt=0, le=600)]
    """A server that has not answered after this is an error (the bridge exits)."""
    latency_s: Annotated[float, msgspec.Meta(ge=0, le=1)]
    """Exposure to receipt, subtracted from the receipt time to stamp a frame
    (libmotioncapture's Python binding reports no latency of its own)."""
    rate_min_hz: NonNeg
    """The bridge warns when the frame rate or a body's rate leaves [rate_min_hz, rate_max_hz]."""
    rate_max_hz: Pos
    bodies: dict[str, str]
    """Vehicle name -> its rigid body's name in the mocap system (motioncapture)."""

    def __post_init__(self) -> None:
        if self.rate_min_hz > self.rate_max_hz:
            raise ValueError("`rate_min_hz`: must be <= rate_max_hz")
        if self.backend != "motioncapture":
            return
        if self.system not in MOCAP_SYSTEMS:
            raise ValueError(f"`system`: {self.system!r} is not one of {', '.join(MOCAP_SYSTEMS)}")
        if not self.hostname and self.system != "mock":
            raise ValueError("`hostname`: required with backend = \"motioncapture\"")
        if "hostname" in self.options:
            raise ValueError("`options`: set hostname as its own key, not in options")
        rigid = list(self.bodies.values())
        if len(set(rigid)) != len(rigid) or not all(rigid):
            raise ValueError(f"`bodies`: rigid-body names must be unique and non-empty, got {rigid}")


class Mocap(_S):
    rate_hz: Annotated[float, msgspec.Meta(ge=10, le=1000)]
    position_noise_m: NonNeg
    attitude_noise_rad: NonNeg
    latency_s: NonNeg
    jitter_s: NonNeg
    dropout_probability: Prob
    outlier_probability: Prob
    outlier_m: NonNeg
    source: MocapSource


class Wind(_S):
    mean_mps: Vec3
    gust_std_mps: NonNegVec3
    gust_time_constant_s: Pos

class SimUav(_S):
    telemetry_hz: dict[str, Annotated[float, msgspec.Meta(ge=0, le=500)]]
    """Default stream rates by MAVLink message name (SET_MESSAGE_INTERVAL changes them)."""
    params: dict[str, float]
    """PX4 parameter overrides for the simulated autopilot, by PX4 name."""
    ardupilot_params: dict[str, float]
    """ArduCopter parameter overrides, by ArduPilot name, for a follower with
    ``autopilot = "ardupilot"`` (``params`` is the PX4 flavour's)."""


class SimUgv(_S):
    state_hz: Annotated[float, msgspec.Meta(ge=1, le=500)]
    max_clock_skew_s: NonNeg
    """A DriveCmd stamped further than this after its arrival is rejected (future)."""
    max_command_valid_ms: Annotated[int, msgspec.Meta(ge=20, le=10_000)]
    """A command holds for min(its valid_for_ms, this) from its arrival, whatever it asks."""


class Sim(_S):
    seed: int
    plant_mass_scale: Annotated[float, msgspec.Meta(ge=0.5, le=2)]
    """Plant mass / design mass: the model mismatch the robust design must absorb."""
    plant_inertia_scale: Annotated[float, msgspec.Meta(ge=0.5, le=2)]
    imu_rate_noise_radps: NonNeg
    imu_attitude_noise_rad: NonNeg
    uav: SimUav
    ugv: SimUgv

