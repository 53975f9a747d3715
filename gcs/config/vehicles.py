"""The vehicles' sections: the UGV (its plant, controllers and link: ``[ugv]`` with
``[ugv.pursuit]``, ``[ugv.speed]``, ``[ugv.ros2]``, ``[ugv.mavlink]``), the UAVs'
airframe and control design (``[uav]``) and the team of followers (``[team]``).

Apart from the scenario and the network: one place for what each vehicle is and how
the GCS addresses it (MAVLink URLs and sysids are checked here, when the file loads).
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from gcs.config._base import _S, MavlinkUrl, Name, NonNeg, NonNegVec3, Pos, PosVec3, Vec2, check_mavlink_url


class Pursuit(_S):
    lookahead_gain_s: NonNeg
    lookahead_min_m: Pos
    lookahead_max_m: Pos

    def __post_init__(self) -> None:
        if self.lookahead_max_m < self.lookahead_min_m:
            raise ValueError("lookahead_max_m must be >= lookahead_min_m")


class SpeedControl(_S):
    kf: NonNeg
    kp: NonNeg
    ki: NonNeg
    along_track_gain_per_s: NonNeg
    along_track_max_mps: NonNeg


# A ROS 2 topic name as rmw_zenoh maps it into a key expression: absolute, tokens of
# letters, digits and underscores, no empty token (design.ros2.org topic_and_service_names).
_ROS_TOPIC = r"^(/[A-Za-z_][A-Za-z0-9_]*)+$"
# A Zenoh endpoint, e.g. tcp/127.0.0.1:7447 (protocol/address).
_ZENOH_ENDPOINT = r"^[a-z]+/[^/\s]+$"


class UgvRos2(_S):
    """``[ugv] link = "ros2"``: the car is a ROS 2 robot on rmw_zenoh (docs/ugv_links.md)."""

    router: Annotated[str, msgspec.Meta(pattern=_ZENOH_ENDPOINT)]
    """The car's Zenoh router (rmw_zenohd), e.g. ``tcp/192.168.1.20:7447``: the GCS
    connects there; the simulated car listens there."""
    domain_id: Annotated[int, msgspec.Meta(ge=0, le=232)]
    """ROS_DOMAIN_ID (the first chunk of every key expression)."""
    topic: Annotated[str, msgspec.Meta(pattern=_ROS_TOPIC)]
    """Where the drive commands go, a fully qualified name (``/cmd_vel``)."""
    msg: Literal["twist", "ackermann"]
    """twist: geometry_msgs/msg/Twist (linear.x = speed, angular.z = speed tan(steer) /
    wheelbase); ackermann: ackermann_msgs/msg/AckermannDriveStamped (speed, steering_angle)."""
    odom_topic: Annotated[str, msgspec.Meta(pattern=r"^$|" + _ROS_TOPIC)]
    """nav_msgs/msg/Odometry of the car's own speed (``/odom``); empty: none, and the car
    counts alive while its node's subscription to ``topic`` is in the ROS graph."""
    odom_timeout_s: Pos
    """Odometry older than this (on the GCS's clock) is not used and, with odom_topic,
    the car counts lost."""
    node_name: Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z_][A-Za-z0-9_]{0,63}$")]
    """The GCS's ROS 2 node name in the graph (``ros2 node list``)."""
    car_node_name: Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z_][A-Za-z0-9_]{0,63}$")]
    """The car's node that subscribes ``topic`` (its name in ``ros2 node list``): without
    odom_topic, only its subscription makes the car alive (not ``ros2 topic echo``'s)."""


class UgvMavlink(_S):
    """``[ugv] link = "mavlink"``: a MAVLink ground vehicle (ArduPilot Rover in GUIDED,
    PX4 rover in OFFBOARD), signed with ``[mavlink]``'s key."""

    url: MavlinkUrl
    """Where the GCS reaches the rover's autopilot (the grammar of team.followers[].mavlink)."""
    sysid: Annotated[int, msgspec.Meta(ge=1, le=254)]
    """The rover autopilot's MAVLink system id."""

    def __post_init__(self) -> None:
        check_mavlink_url("url", self.url)


class Ugv(_S):
    name: Name
    start_m: Vec2
    """Rear-axle start position (the trajectory's first waypoint is where it should be)."""
    wheelbase_m: Pos
    steer_limit_rad: Annotated[float, msgspec.Meta(gt=0, le=1.2)]
    steer_rate_limit_radps: Pos
    steer_time_constant_s: Pos
    speed_max_mps: Pos
    drive_time_constant_s: Pos
    drive_gain: Annotated[float, msgspec.Meta(gt=0.2, le=2)]
    rolling_friction_mps2: NonNeg
    accel_max_mps2: Pos
    command_valid_for_ms: Annotated[int, msgspec.Meta(ge=20, le=5000)]
    link: Literal["zenoh", "ros2", "mavlink"]
    """How the GCS reaches the car: tandem's DriveCmd/UgvState over Zenoh, a ROS 2
    robot over rmw_zenoh, or a MAVLink rover (docs/ugv_links.md)."""
    pursuit: Pursuit
    speed: SpeedControl
    ros2: UgvRos2
    mavlink: UgvMavlink


class Airframe(_S):
    """Quadrotor parameters (QDrone-sized; sources and estimates in default.toml)."""

    mass_kg: Pos
    inertia_kgm2: PosVec3
    arm_length_m: Pos
    thrust_coeff_N_per_radps2: Pos
    torque_coeff_m: Pos
    rotor_inertia_kgm2: NonNeg
    motor_time_constant_s: Pos
    motor_speed_min_radps: NonNeg
    motor_speed_max_radps: Pos
    drag_coeff_Ns_per_m: NonNegVec3

    def __post_init__(self) -> None:
        if self.motor_speed_max_radps <= self.motor_speed_min_radps:
            raise ValueError("motor_speed_max_radps must exceed motor_speed_min_radps")
        max_thrust = 4.0 * self.thrust_coeff_N_per_radps2 * self.motor_speed_max_radps**2
        if max_thrust <= 1.2 * self.mass_kg * 9.81:
            raise ValueError(
                f"max thrust {max_thrust:.2f} N is under 1.2 x weight ({1.2 * self.mass_kg * 9.81:.2f} N): cannot hover with margin"
            )


class AttitudeDesign(_S):
    """T-S fuzzy PDC design (eq. 6-20)."""

    design: Literal["fuzzy", "single"]
    """fuzzy: one gain per rule, blended by the memberships (eq. 13); single: the baseline,
    one gain from the same LMIs at the premise box's centre only."""
    theorem: Literal[2, 3, 4]
    rate_bounds_radps: PosVec3
    disk_q: Pos
    disk_r: Pos
    gain_bound: Pos
    lmi_margin: Pos

    def __post_init__(self) -> None:
        if self.disk_q <= self.disk_r:
            raise ValueError("disk_q must exceed disk_r: the pole disk must lie in the left half plane")


class PositionControl(_S):
    """Outer-loop position PID (section 3.1) and its limits."""

    kp_xy_per_s2: NonNeg
    ki_xy_per_s3: NonNeg
    kd_xy_per_s: NonNeg
    kp_z_per_s2: NonNeg
    ki_z_per_s3: NonNeg
    kd_z_per_s: NonNeg
    integral_limit_mps2: NonNeg
    accel_max_xy_mps2: Pos
    accel_max_z_mps2: Pos
    tilt_max_rad: Annotated[float, msgspec.Meta(gt=0, le=1.0)]
    hover_thrust: Annotated[float, msgspec.Meta(gt=0.05, lt=0.95)]
    """Normalised collective thrust that hovers (PX4's MPC_THR_HOVER)."""


class Uav(_S):
    airframe: Airframe
    attitude: AttitudeDesign
    position: PositionControl
    takeoff_speed_mps: Pos
    land_speed_mps: Pos


class Follower(_S):
    name: Name
    sysid: Annotated[int, msgspec.Meta(ge=1, le=254)]
    """MAVLink system id of this UAV's autopilot."""
    mavlink: MavlinkUrl
    """Where the GCS reaches the autopilot, e.g. ``udp:127.0.0.1:14580`` (the simulated
    autopilot listens there) or ``serial:/dev/ttyACM0:921600``; the grammar is
    :func:`gcs.adapters.links.url.parse_mavlink_url`'s."""
    mode: Literal["eq5", "offset"]
    """eq5: distance L from the leader along the leader->follower line (eq. 5);
    offset: a fixed offset in the leader's body frame."""
    distance_m: NonNeg
    offset_m: Vec2
    height_m: Annotated[float, msgspec.Meta(gt=0.2, le=10)]
    start_m: Vec2
    """Where the UAV stands before take-off (beside the UGV)."""
    autopilot: Literal["px4", "ardupilot"] = "px4"
    """The simulated autopilot's flavour (``python -m vehicles_sim uav``): PX4 or
    ArduCopter modes, parameters, thrust semantics and failsafes. The one key with a
    default: follower tables written before it existed fly PX4, as they did."""

    def __post_init__(self) -> None:
        check_mavlink_url("mavlink", self.mavlink)


class Team(_S):
    followers: list[Follower]

    def __post_init__(self) -> None:
        if not self.followers:
            raise ValueError("followers: at least one UAV follower is needed")
        names = [f.name for f in self.followers]
        if len(set(names)) != len(names):
            raise ValueError(f"followers: names must be unique, got {names}")
        ids = [f.sysid for f in self.followers]
        if len(set(ids)) != len(ids):
            raise ValueError(f"followers: sysids must be unique, got {ids}")

