"""Typed, frozen configuration loaded from TOML (``config/default.toml`` is the reference).

Every key is declared here with its unit in the name and its valid range. Decoding is
strict: an unknown key, a missing key, a wrong type or an out-of-range value is a
:class:`ConfigError` naming the file, the key and the reason, raised before anything
starts. msgspec does the type and range checks (and reports the key path); the
cross-field checks live in ``__post_init__`` of the struct that owns the fields.
"""

from __future__ import annotations

import dataclasses

import copy
import math
import pathlib
import re
import tomllib
from collections.abc import Mapping
from typing import Annotated, Any, Literal

import msgspec

# Pure helpers (no pymavlink): the MAVLink URL grammar and signing-key files.
from gcs.adapters.links.keys import signing_key
from gcs.adapters.links.url import parse_mavlink_url

DEFAULT_CONFIG_PATH = pathlib.Path(__file__).resolve().parent.parent / "config" / "default.toml"

Pos = Annotated[float, msgspec.Meta(gt=0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0)]
Prob = Annotated[float, msgspec.Meta(ge=0, le=1)]
Vec2 = Annotated[tuple[float, float], msgspec.Meta()]
Vec3 = Annotated[tuple[float, float, float], msgspec.Meta()]
PosVec3 = tuple[Pos, Pos, Pos]
NonNegVec3 = tuple[NonNeg, NonNeg, NonNeg]
Name = Annotated[str, msgspec.Meta(pattern=r"^[a-z][a-z0-9_]{0,31}$")]


class ConfigError(Exception):
    """A configuration file that cannot be used: names the file, the key and the reason."""

    def __init__(self, path: str | pathlib.Path, key: str, reason: str) -> None:
        self.path = str(path)
        self.key = key
        self.reason = reason
        super().__init__(f"{self.path}: {key or '<file>'}: {reason}")


class _S(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    pass


class Deployment(_S):
    name: Name
    """Zenoh key prefix: tandem/<name>/..."""


class Rates(_S):
    gcs_hz: Annotated[float, msgspec.Meta(ge=10, le=1000)]
    """Timer rate of the GCS cycle. With gcs_trigger = "mocap" the cycle follows the
    frames, and when they stop a watchdog runs it every 1.5 / gcs_hz s."""
    gcs_trigger: Literal["mocap", "timer"]
    """mocap: a cycle runs as soon as a complete mocap frame has arrived (lowest
    latency, the loop runs at the mocap rate); timer: at gcs_hz on the clock."""
    attitude_hz: Annotated[float, msgspec.Meta(ge=100, le=2000)]
    physics_hz: Annotated[float, msgspec.Meta(ge=200, le=5000)]
    ugv_hz: Annotated[float, msgspec.Meta(ge=20, le=1000)]

    def __post_init__(self) -> None:
        if self.physics_hz < self.attitude_hz:
            raise ValueError("physics_hz must be >= attitude_hz (the plant steps at least as often as its controller)")
        for name in ("attitude_hz", "gcs_hz", "ugv_hz"):
            ratio = self.physics_hz / getattr(self, name)
            if abs(ratio - round(ratio)) > 1e-9:
                raise ValueError(f"physics_hz must be a whole multiple of {name} (the simulation steps in whole physics steps)")


# Consecutive waypoints closer than this are one point (the path's heading is undefined).
_WAYPOINT_MIN_GAP_M = 1.0e-3


class Trajectory(_S):
    waypoints_m: list[Vec2]
    speed_max_mps: Annotated[float, msgspec.Meta(gt=0, le=3)]
    accel_max_mps2: Annotated[float, msgspec.Meta(gt=0, le=5)]
    lateral_accel_max_mps2: Annotated[float, msgspec.Meta(gt=0, le=5)]
    spacing_m: Annotated[float, msgspec.Meta(gt=0, le=0.2)]

    def __post_init__(self) -> None:
        if len(self.waypoints_m) < 2:
            raise ValueError("waypoints_m needs at least 2 points")
        for i, (x, y) in enumerate(self.waypoints_m):
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError(f"waypoints_m[{i}] = {[x, y]} is not finite")
        for i in range(1, len(self.waypoints_m)):
            (x0, y0), (x1, y1) = self.waypoints_m[i - 1], self.waypoints_m[i]
            if math.hypot(x1 - x0, y1 - y0) < _WAYPOINT_MIN_GAP_M:
                raise ValueError(
                    f"waypoints_m[{i}] = {[x1, y1]} repeats waypoints_m[{i - 1}] (closer than "
                    f"{_WAYPOINT_MIN_GAP_M * 1e3:g} mm): the path has no direction there"
                )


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

    url: Annotated[str, msgspec.Meta(pattern=r"^(udp|udpout|udpin|tcp|serial):.+$")]
    """Where the GCS reaches the rover's autopilot (the grammar of team.followers[].mavlink)."""
    sysid: Annotated[int, msgspec.Meta(ge=1, le=254)]
    """The rover autopilot's MAVLink system id."""

    def __post_init__(self) -> None:
        try:
            parse_mavlink_url(self.url)
        except ValueError as exc:
            raise ValueError(f"`url`: {exc}") from None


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
    mavlink: Annotated[str, msgspec.Meta(pattern=r"^(udp|udpout|udpin|tcp|serial):.+$")]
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
        try:
            parse_mavlink_url(self.mavlink)
        except ValueError as exc:
            raise ValueError(f"`mavlink`: {exc}") from None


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


class Mission(_S):
    auto_start: bool
    """Start as soon as preflight passes; false: wait for the operator's Start."""
    hover_s: NonNeg
    """Hover time above the start before joining the formation."""
    join_s: Pos
    """Time to blend from the hover point into the formation reference."""
    settle_s: NonNeg
    """Time held in formation before the UGV starts."""
    stop_hold_s: NonNeg
    """Hover after the UGV stops, before landing."""
    timeout_s: Pos
    landing_timeout_s: Pos
    """A landing not done after this is given up: each UAV is handed to its own
    autopilot's landing and the mission ends aborted."""


class Safety(_S):
    """The envelope the GCS watches: leaving it aborts the mission into the safe state
    (UGV at rest, every airborne UAV landed in place)."""

    uav_max_error_m: Pos
    """A UAV farther than this from its reference (hover, join, formation) is a breach."""
    uav_max_altitude_m: Pos
    ugv_max_path_error_m: Pos
    """The UGV's distance from its planned path, in the cooperative phase."""
    ugv_max_speed_mps: Pos
    lab_min_m: Vec3
    """The lab's volume (world ENU): a tracked body outside it is a breach."""
    lab_max_m: Vec3

    def __post_init__(self) -> None:
        if any(lo >= hi for lo, hi in zip(self.lab_min_m, self.lab_max_m)):
            raise ValueError("lab_min_m must be below lab_max_m on every axis")


class Estimation(_S):
    position_gain: Annotated[float, msgspec.Meta(gt=0, le=1)]
    """alpha of the alpha-beta filter per mocap sample."""
    velocity_gain: Annotated[float, msgspec.Meta(gt=0, le=1)]
    """beta of the alpha-beta filter per mocap sample."""
    gate_m: Pos
    """Innovations larger than this are outliers and dropped."""
    stale_after_s: Pos
    """A body whose newest accepted sample ARRIVED longer ago than this is stale."""
    control_stale_s: Pos
    """A UAV's pose older than this (by arrival) is not flown on: the GCS stops its
    setpoints (the autopilot holds) rather than close the loop on a prediction."""
    max_clock_skew_s: NonNeg
    """A pose stamped further than this after its own arrival is rejected (future)."""
    max_latency_s: Pos
    """A pose stamped further than this before its own arrival is rejected (late)."""
    max_speed_mps: Pos
    """Fastest any tracked body moves; a pose implying more is rejected, never adopted."""
    reinit_samples: Annotated[int, msgspec.Meta(ge=2, le=100)]
    """Consecutive mutually consistent poses needed to re-initialise a body's filter."""
    reject_failsafe_count: Annotated[int, msgspec.Meta(ge=1, le=100_000)]
    """This many implausible poses of a body within reject_window_s: failsafe."""
    reject_window_s: Pos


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


class ZenohTls(_S):
    """zenoh's own TLS (``transport/link/tls``), used on ``tls/`` endpoints. Paths to PEM
    files; "" = not set."""

    enabled: bool
    root_ca_certificate: str
    listen_certificate: str
    listen_private_key: str
    connect_certificate: str
    connect_private_key: str
    enable_mtls: bool

    def __post_init__(self) -> None:
        if not self.enabled:
            return
        if not self.root_ca_certificate:
            raise ValueError("root_ca_certificate is required when enabled")
        for a, b in (("listen_certificate", "listen_private_key"), ("connect_certificate", "connect_private_key")):
            if bool(getattr(self, a)) != bool(getattr(self, b)):
                raise ValueError(f"{a} and {b} go together (both set or both empty)")
        if self.enable_mtls and not self.connect_certificate:
            raise ValueError("enable_mtls needs connect_certificate/connect_private_key (the client's identity)")
        for name in ("root_ca_certificate", "listen_certificate", "listen_private_key",
                     "connect_certificate", "connect_private_key"):
            _check_file(name, getattr(self, name))


def _check_file(key: str, path: str) -> None:
    if path and not pathlib.Path(path).is_file():
        raise ValueError(f"{key}: no such file {path!r}")


class ZenohSecurity(_S):
    """Who may join the Zenoh network and what each may publish (zenoh's own usrpwd
    authentication and access control; see docs/security.md)."""

    mode: Literal["per_run", "usrpwd", "none"]
    """per_run: ``tandem run``/``tandem sim`` generate fresh credentials into the run
    folder (the GCS is the hub router that checks them); usrpwd: the files named here;
    none: no authentication."""
    credentials_dir: str
    """usrpwd: folder of ``<user>.password`` files, one per role; each process reads
    only its own (gcs, ugv, mocap, uav-<name>, viewer)."""
    dictionary_file: str
    """usrpwd: ``user:password`` lines the hub checks connections against; only the
    GCS reads it. "" when an outside router does the checking."""
    access_control: bool
    """The hub enforces the standard rules (who may put on which key), by username."""
    direct_dictionary_file: str
    """usrpwd with ``zenoh.direct_endpoints``: the ``user:password`` lines (mocap, ugv)
    the GCS checks on its direct endpoints; "" otherwise."""
    tls: ZenohTls

    def __post_init__(self) -> None:
        if self.mode == "usrpwd":
            if not self.credentials_dir:
                raise ValueError("credentials_dir is required with mode = \"usrpwd\"")
            if not pathlib.Path(self.credentials_dir).is_dir():
                raise ValueError(f"credentials_dir: no such folder {self.credentials_dir!r}")
            _check_file("dictionary_file", self.dictionary_file)
            _check_file("direct_dictionary_file", self.direct_dictionary_file)
            if self.access_control and not self.dictionary_file:
                raise ValueError("access_control needs dictionary_file (rules match the "
                                 "usernames the hub has authenticated)")
        elif self.mode == "none" and self.access_control:
            raise ValueError("access_control needs authentication (mode \"usrpwd\" or \"per_run\")")


class Zenoh(_S):
    """Zenoh endpoints. The GCS listens on ``gcs_listen``; every other node listens on
    ``node_listen`` and connects to ``connect`` (peers then mesh through gossip). With
    per-run credentials every process is a router without listeners except the GCS, the
    hub, so all traffic crosses the hub's authentication and access control."""

    mode: Literal["peer", "client", "router"]
    hub: Literal["gcs", "supervisor", "router"]
    """The process that listens on ``gcs_listen`` (and, with security, holds the
    dictionary and the rules): the GCS, or ``tandem run``'s own watcher, which outlives
    the GCS so the vehicles stay connected while they settle after it has gone; or
    "router": an outside router (``tandem router``, a lab's zenohd) at ``connect``,
    every tandem process its node."""
    gcs_listen: list[str]
    node_listen: list[str]
    connect: list[str]
    direct_endpoints: list[str]
    """``unixsock-stream/PATH`` endpoints where the GCS, when it is not the hub, also
    listens and the mocap and the UGV also connect: their poses and the drive commands
    take one hop instead of two through the hub (tandem run sets one; [] = off)."""
    multicast_scouting: bool
    security: ZenohSecurity

    def __post_init__(self) -> None:
        for ep in self.direct_endpoints:
            # The GCS's access rules tell the hub's link from a direct one by its protocol.
            if not ep.startswith("unixsock-stream/"):
                raise ValueError(f"direct_endpoints: {ep!r}: only unixsock-stream/PATH (same host)")
        if self.direct_endpoints and self.security.mode == "usrpwd" and not self.security.direct_dictionary_file:
            raise ValueError("direct_endpoints with security usrpwd needs security.direct_dictionary_file")
        # ... so the GCS must have no other listener, and its link to the hub must not be
        # a unixsock-stream one (zenoh_security.direct_access_control).
        if self.direct_endpoints and self.node_listen:
            raise ValueError("`node_listen`: must be [] with direct_endpoints (the GCS's access rules would take "
                             "a session on a node_listen endpoint for its link to the hub)")
        if self.direct_endpoints and any(ep.startswith("unixsock-stream/") for ep in self.connect):
            raise ValueError("`connect`: no unixsock-stream endpoint with direct_endpoints (the GCS tells its "
                             "link to the hub from the direct ones by protocol)")
        # hub = "router" with security per_run: `tandem router --config F` writes the
        # credentials and the config its clients use (tandem run refuses to make its own:
        # the router would not know them).
        if self.hub == "router" and not self.connect:
            raise ValueError("`connect`: hub = \"router\" needs the router's endpoint")


class Mavlink(_S):
    gcs_sysid: Annotated[int, msgspec.Meta(ge=1, le=255)]
    gcs_compid: Annotated[int, msgspec.Meta(ge=1, le=255)]
    signing_key_hex: Annotated[str, msgspec.Meta(pattern=r"^([0-9a-fA-F]{64})?$")]
    """32-byte MAVLink 2 signing key as hex; empty: unsigned (unless signing_key_file)."""
    signing_key_file: str
    """A file holding the key (64 hex digits, or 32 raw bytes); a relative path is taken
    from the current working directory. Empty: none. Exclusive with signing_key_hex."""
    heartbeat_timeout_s: Pos
    command_timeout_s: Pos
    command_retries: Annotated[int, msgspec.Meta(ge=0, le=10)]
    setpoint_mode: Literal["attitude", "position"]
    """attitude: SET_ATTITUDE_TARGET from the GCS's position PID (the paper's split);
    position: SET_POSITION_TARGET_LOCAL_NED for stock autopilots' own position loop."""
    vision_hz: Annotated[float, msgspec.Meta(ge=1, le=200)]
    """Rate of VISION_POSITION_ESTIMATE forwarded to each autopilot."""
    vision_path: Literal["gcs", "direct"]
    """gcs: the GCS forwards the poses it fuses; direct: the mocap source sends each UAV
    its pose itself (a dead GCS then leaves the UAV with position)."""
    flavour: Literal["auto", "px4", "ardupilot"]
    """The autopilots' MAVLink flavour as the GCS drives them: auto detects it from each
    HEARTBEAT's autopilot field; px4 / ardupilot forces it (for an autopilot that says
    MAV_AUTOPILOT_GENERIC); a heartbeat naming the other flavour is refused."""

    def __post_init__(self) -> None:
        if self.signing_key_hex and self.signing_key_file:
            raise ValueError("`signing_key_file`: set signing_key_hex or signing_key_file, not both")
        if self.signing_key_file:
            try:
                signing_key("", self.signing_key_file)
            except ValueError as exc:
                raise ValueError(f"`signing_key_file`: {exc}") from None


class Viewer(_S):
    enabled: bool
    host: str
    port: Annotated[int, msgspec.Meta(ge=0, le=65535)]
    controls: Literal["auto", "on", "off"]
    """Start/Land/Stop buttons; auto: on only when bound to loopback."""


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


class Config(_S):
    deployment: Deployment
    rates: Rates
    trajectory: Trajectory
    ugv: Ugv
    uav: Uav
    team: Team
    mission: Mission
    safety: Safety
    estimation: Estimation
    mocap: Mocap
    wind: Wind
    sim: Sim
    zenoh: Zenoh
    mavlink: Mavlink
    viewer: Viewer

    def __post_init__(self) -> None:
        src = self.mocap.source
        if src.backend == "motioncapture":
            vehicles = [self.ugv.name, *(f.name for f in self.team.followers)]
            missing = [v for v in vehicles if v not in src.bodies]
            unknown = sorted(set(src.bodies) - set(vehicles))
            if missing or unknown:
                raise ValueError(f"`mocap.source.bodies`: must map exactly the vehicles {vehicles} to rigid bodies"
                                 + (f"; missing {missing}" if missing else "") + (f"; unknown {unknown}" if unknown else ""))
            if self.mavlink.vision_path == "direct":
                raise ValueError("`mocap.source.backend`: \"motioncapture\" needs mavlink.vision_path = \"gcs\" "
                                 "(the bridge sends no VISION_POSITION_ESTIMATE to the autopilots)")


_PATH_RE = re.compile(r"^(?P<reason>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)


def _split_validation_error(message: str) -> tuple[str, str]:
    m = _PATH_RE.match(message)
    assert m is not None
    reason = m.group("reason")
    key = (m.group("path") or "").lstrip(".")
    # msgspec names the struct, not the field, for unknown/missing fields: add the name.
    field = re.search(r"(?:unknown|missing required) field `([^`]+)`", reason)
    if field:
        key = f"{key}.{field.group(1)}" if key else field.group(1)
    # A cross-field check that blames one element says so first: "waypoints_m[3] ...".
    elem = re.match(r"([a-z_][a-z0-9_]*\[\d+\]) ", reason)
    if elem:
        key = f"{key}.{elem.group(1)}" if key else elem.group(1)
    # A check of one field of the struct names it first: "`mavlink`: reason".
    own = re.match(r"`([a-z_][a-z0-9_.]*)`: (.*)$", reason, re.S)
    if own:
        key, reason = (f"{key}.{own.group(1)}" if key else own.group(1)), own.group(2)
    return key, reason


def _merge(base: dict[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in overrides.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _extend(base: Any, derived: Any) -> Any:
    if isinstance(base, dict) and isinstance(derived, dict):
        return {**base, **{k: _extend(base[k], v) if k in base else v for k, v in derived.items()}}
    if (isinstance(base, list) and isinstance(derived, list) and derived
            and all(isinstance(d, dict) for d in base + derived)):
        return [_extend(base[i], d) if i < len(base) else d for i, d in enumerate(derived)]
    return derived


def _read_toml(p: pathlib.Path) -> dict[str, Any]:
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(p, "", "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(p, "", f"cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(p, "", f"invalid TOML: {exc}") from None


def load_config(
    path: str | pathlib.Path | None = None, *, overrides: Mapping[str, Any] | None = None
) -> Config:
    """Load and validate a config file; ``overrides`` (nested dict) is merged in first.

    A top-level ``extends = "default.toml"`` (relative to the file) takes every key from
    that file first, so a scenario file (config/aggressive.toml) holds only what differs
    and stays complete as keys are added. Tables merge key by key, an array of tables
    element by element (its n-th ``[[team.followers]]`` over the base's n-th; its length
    wins), other arrays (waypoints) replace. Raises :class:`ConfigError` naming the file, the key
    and the reason.
    """
    p = pathlib.Path(path) if path is not None else DEFAULT_CONFIG_PATH
    raw = _read_toml(p)
    base = raw.pop("extends", None)
    if base is not None:
        if not isinstance(base, str) or not base:
            raise ConfigError(p, "extends", "must be the name of a config file, relative to this one")
        base_raw = _read_toml(p.parent / base)
        if "extends" in base_raw:
            raise ConfigError(p.parent / base, "extends", "a base config cannot itself extend another")
        raw = _extend(base_raw, raw)
    if overrides:
        raw = _merge(raw, overrides)
    return config_from_dict(raw, source=p)


def config_from_dict(raw: Mapping[str, Any], *, source: str | pathlib.Path = "<dict>") -> Config:
    try:
        return msgspec.convert(raw, Config, strict=True)
    except msgspec.ValidationError as exc:
        key, reason = _split_validation_error(str(exc))
        raise ConfigError(source, key, reason) from None


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """Plain nested dict of a config (for run folders and overrides)."""
    return msgspec.to_builtins(cfg)


def save_config(cfg: Config, path: str | pathlib.Path) -> pathlib.Path:
    """Write a config as TOML that :func:`load_config` reads back to an equal config."""
    p = pathlib.Path(path)
    p.write_bytes(msgspec.toml.encode(config_to_dict(cfg)))
    return p


def params_from(section: msgspec.Struct, cls, **changes):
    """``cls`` (a component's parameter dataclass or NamedTuple) from the fields of the
    same names in a config section: the config names its keys as the components name
    their parameters, so the mapping is by name, not a hand-kept list. ``changes``
    give what the section does not have (or override). A required parameter neither
    in the section nor in ``changes`` is an error; one with a default (a physical
    constant such as gravity) keeps it."""
    if dataclasses.is_dataclass(cls):
        names = [f.name for f in dataclasses.fields(cls)]
        required = {
            f.name for f in dataclasses.fields(cls)
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        }
    else:
        names = list(cls._fields)
        required = set(names) - set(cls._field_defaults)
    values = {**{k: v for k, v in msgspec.structs.asdict(section).items() if k in names}, **changes}
    missing = sorted(required - set(values))
    if missing:
        raise TypeError(f"{cls.__name__}: no config value for {', '.join(missing)}")
    return cls(**values)
