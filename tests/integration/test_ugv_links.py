"""The UGV links of ``[ugv] link`` over real sockets: the GCS's ROS 2 link against an
independent rmw_zenoh implementation (zenoh-ros2-sdk), the simulated car behind the
ros2 and mavlink links, and one ``tandem run`` of the paper's scenario on each."""

import json
import math
import time
import types

import pytest
import zenoh
from helpers import finished_run, processes_mentioning, wait_until
# The UGV node tests' Stack fixture (every child reaped, also on failure) and starter.
from test_ugv_mocap_nodes import stack, start_ugv  # noqa: F401

from gcs.adapters.bus import Bus, zenoh_settings
from gcs.adapters.links import ros2
from gcs.adapters.links.ros2 import Ros2UgvLink
from gcs.adapters.links.ugv_mavlink import MavlinkUgvLink
from gcs.adapters.links.mavlink.signing import signing_key_from_config
from gcs.adapters.schemas import UgvState
from gcs.config import load_config, save_config
from gcs.core.interfaces import DriveCommand
from gcs.core.metrics import PAPER_BOUNDS
from gcs.processes.launcher import free_port, resolve_ports

pytestmark = pytest.mark.timeout(300)

# The standard ROS 2 (Jazzy) definitions the SDK needs, from common_interfaces and
# rcl_interfaces: it would otherwise clone them with git at run time.
_MSGS = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Twist": "Vector3 linear\nVector3 angular\n",
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/msg/Pose": "Point position\nQuaternion orientation\n",
    "geometry_msgs/msg/PoseWithCovariance": "Pose pose\nfloat64[36] covariance\n",
    "geometry_msgs/msg/TwistWithCovariance": "Twist twist\nfloat64[36] covariance\n",
    "nav_msgs/msg/Odometry": ("std_msgs/Header header\nstring child_frame_id\n"
                              "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n"),
}


@pytest.fixture
def sdk(tmp_path):
    """zenoh-ros2-sdk with its message definitions from a local folder; its one shared
    session is closed at the end."""
    import zenoh_ros2_sdk.message_registry as registry
    from zenoh_ros2_sdk.session import ZenohSession

    for name, text in _MSGS.items():
        f = tmp_path / "msgs" / f"{name}.msg"
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)
    registry._registry = registry.MessageRegistry(str(tmp_path / "msgs"))
    closers: list = []
    import zenoh_ros2_sdk

    yield zenoh_ros2_sdk, closers
    for c in reversed(closers):
        c.close()
    if ZenohSession._instance is not None:
        ZenohSession._instance.close()
    registry._registry = None


@pytest.fixture
def router():
    """A plain Zenoh router on a free loopback port, standing in for rmw_zenohd."""
    port = free_port("tcp")
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf):
        yield port


def test_ros2_link_speaks_rmw_zenoh_to_an_independent_implementation(router, sdk):
    lib, closers = sdk
    port = router
    cfg = load_config(overrides={"ugv": {"link": "ros2", "ros2": {"router": f"tcp/127.0.0.1:{port}",
                                                                   "odom_topic": "/odom", "odom_timeout_s": 0.3}}})
    link = Ros2UgvLink(cfg)
    closers.append(link)
    got: list = []
    sub = lib.ROS2Subscriber(topic="/cmd_vel", msg_type=ros2.TWIST, callback=got.append, router_port=port,
                             node_name="car_base")
    closers.append(sub)
    # The SDK computed the type hash on its own: the same data key expression as ours.
    assert sub.keyexpr == ros2.topic_key(0, "/cmd_vel", ros2.TWIST)
    # Raw samples on the SDK's key, for the attachment.
    raw: list = []
    session = lib.ZenohSession.get_instance("127.0.0.1", port).session
    zsub = session.declare_subscriber(sub.keyexpr, lambda s: raw.append(s.attachment.to_bytes()))
    closers.append(types.SimpleNamespace(close=zsub.undeclare))

    # The SDK's subscription is in our graph view (its MS token matches ours)...
    wait_until(lambda: link._graph.endpoints("MS", "/cmd_vel", ros2.TWIST), 10.0, "the SDK's subscription token")
    # ... and our publisher is in `ros2 topic list` as the SDK discovers it.
    topics = dict(lib.get_topic_names_and_types(router_port=port, timeout=1.0))
    assert topics.get("/cmd_vel") == [ros2.TWIST]

    def drive_until_received() -> bool:
        link.send_drive(time.monotonic_ns(), DriveCommand(0.3, 0.2))
        time.sleep(0.02)
        return bool(got)

    wait_until(drive_until_received, 10.0, "a Twist at the SDK's subscriber")
    t = got[-1]
    assert t.linear.x == 0.3 and (t.linear.y, t.linear.z, t.angular.x, t.angular.y) == (0.0, 0.0, 0.0, 0.0)
    assert t.angular.z == pytest.approx(0.3 * math.tan(0.2) / cfg.ugv.wheelbase_m, rel=1e-12)
    # A NaN command is not sent; an out-of-range steer is clipped to the car's limit.
    n = len(got)
    link.send_drive(time.monotonic_ns(), DriveCommand(math.nan, 0.0))
    link.send_drive(time.monotonic_ns(), DriveCommand(0.3, 3.0))
    wait_until(lambda: len(got) > n, 5.0, "the clipped command")
    assert link.rejected == 1
    assert got[-1].angular.z == pytest.approx(0.3 * math.tan(cfg.ugv.steer_limit_rad) / cfg.ugv.wheelbase_m)
    atts = [lib.attachment.Attachment.from_bytes(a) for a in raw]
    seqs = [a.sequence_id for a in atts]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs) and seqs[-1] == link.seq
    assert {len(a.gid) for a in atts} == {16} and len({a.gid for a in atts}) == 1
    assert abs(atts[-1].timestamp_ns - time.time_ns()) < 5e9  # UNIX epoch, as the design says

    # Odometry from the SDK: the car is alive and its speed is the odometry's, while fresh.
    assert link.ugv_status(time.monotonic_ns()).alive is False
    pub = lib.ROS2Publisher(topic="/odom", msg_type=ros2.ODOMETRY, router_port=port, node_name="car_odom")
    closers.append(pub)
    store = lib.ZenohSession.get_instance("127.0.0.1", port).store
    T = store.types
    import numpy as np

    V = T["geometry_msgs/msg/Vector3"]
    odom = dict(
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id="odom"),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=0.0),
                                             orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
            covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=V(x=0.42, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.1)),
            covariance=np.zeros(36)),
    )

    def odom_seen():
        pub.publish(**odom)
        time.sleep(0.02)
        st = link.ugv_status(time.monotonic_ns())
        return st if st.alive else None

    st = wait_until(odom_seen, 10.0, "the SDK's odometry at the link")
    assert st.speed_mps == 0.42
    # Judged on the GCS's clock: silent odometry makes the car lost after odom_timeout_s.
    time.sleep(0.5)
    st = link.ugv_status(time.monotonic_ns())
    assert st.alive is False and math.isnan(st.speed_mps)


@pytest.mark.parametrize("msg, odom_topic", [("twist", "/odom"), ("ackermann", "")])
def test_simulated_ros2_car_drives_and_stops_on_silence(tmp_path, stack, msg, odom_topic):
    cfg = resolve_ports(load_config(overrides={"ugv": {"link": "ros2", "ros2": {"msg": msg, "odom_topic": odom_topic}}}))
    path = save_config(cfg, tmp_path / "config.toml")
    with Bus(zenoh_settings(cfg, role="gcs"), deployment=cfg.deployment.name, node="test") as bus:
        state = bus.subscribe(bus.keys.ugv_state(cfg.ugv.name), UgvState, depth=64)
        start_ugv(stack, cfg, path)
        link = Ros2UgvLink(cfg)
        try:
            # Alive by its odometry, or (without) by its subscription in the ROS graph.
            wait_until(lambda: link.ugv_status(time.monotonic_ns()).alive, 15.0, "the car")
            t0 = time.monotonic()
            while time.monotonic() - t0 < 2.0:  # the GCS's 50 Hz stream
                link.send_drive(time.monotonic_ns(), DriveCommand(0.5, 0.2))
                time.sleep(0.02)
            st = link.ugv_status(time.monotonic_ns())
            if odom_topic:
                assert st.alive and st.speed_mps > 0.3  # the odometry reports the car's own speed
            else:
                assert st.alive and math.isnan(st.speed_mps)  # unknown: the station uses mocap's
            moving = [s for s in state.drain() if s.mode == "drive"]
            assert moving and moving[-1].command_counts["accepted"] > 50
            assert abs(moving[-1].steer_rad - 0.2) < 0.02  # the steering, through either message
            time.sleep(1.5)  # silence: the car's deadman (command_valid_for_ms from arrival)
            after = state.drain()
            assert after and after[-1].mode == "stopped" and abs(after[-1].speed_mps) < 0.02
        finally:
            link.close()


def test_simulated_rover_arms_in_guided_drives_and_stops_on_silence(tmp_path, stack):
    cfg = resolve_ports(load_config(overrides={"ugv": {"link": "mavlink"},
                                               "mavlink": {"signing_key_hex": "ab" * 32}}))
    path = save_config(cfg, tmp_path / "config.toml")
    with Bus(zenoh_settings(cfg, role="gcs"), deployment=cfg.deployment.name, node="test") as bus:
        state = bus.subscribe(bus.keys.ugv_state(cfg.ugv.name), UgvState, depth=64)
        start_ugv(stack, cfg, path)
        link = MavlinkUgvLink(cfg, signing_key=signing_key_from_config(cfg.mavlink))
        try:
            wait_until(lambda: link.ugv_status(time.monotonic_ns()).alive, 15.0, "the rover's heartbeat")
            # Speed 0 (preflight) leaves it in HOLD; the first command that moves it
            # engages it (setpoints before GUIDED+armed are ignored by the rover).
            link.send_drive(time.monotonic_ns(), DriveCommand(0.0, 0.0))
            time.sleep(0.3)
            assert link.state == "idle" and link.link.status().mode == "HOLD"

            def engaged():
                link.send_drive(time.monotonic_ns(), DriveCommand(0.5, 0.2))
                time.sleep(0.02)
                return link.engaged
            wait_until(engaged, 15.0, "GUIDED and armed")
            assert link.link.status().mode == "GUIDED"
            t0 = time.monotonic()
            while time.monotonic() - t0 < 2.0:
                link.send_drive(time.monotonic_ns(), DriveCommand(0.5, 0.2))
                time.sleep(0.02)
            st = link.ugv_status(time.monotonic_ns())
            assert st.alive and st.speed_mps > 0.3  # VFR_HUD groundspeed
            moving = [s for s in state.drain() if s.mode == "drive"]
            assert moving and abs(moving[-1].steer_rad - 0.2) < 0.02  # the steer, back from the yaw rate
            time.sleep(1.5)  # silence: the rover's deadman
            after = state.drain()
            assert after[-1].mode == "stopped" and abs(after[-1].speed_mps) < 0.02
            assert link.link.counters().bad_signature == 0  # both ends signed with the one key
        finally:
            link.close()


def _run(tmp_path, link, reaper):
    cfg_path = save_config(load_config(overrides={"ugv": {"link": link}}), tmp_path / f"{link}.toml")
    out = tmp_path / f"run_{link}"
    m = finished_run(reaper, out, "--config", str(cfg_path))
    assert m["completed"] is True and m["failsafes"] == []
    for (group, key), bound in PAPER_BOUNDS.items():
        if group == "ugv":
            assert m[group][key] <= bound, f"{group}.{key} = {m[group][key]}"
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    phases = [e["to"] for e in events if e["kind"] == "phase"]
    assert phases == ["arming", "takeoff", "hover", "join", "cooperative", "stop", "landing", "done"]
    assert f"({link} link)" in (out / "logs" / "ugv.log").read_text()
    time.sleep(0.5)
    assert processes_mentioning(str(out)) == []
    return out


def test_tandem_run_completes_with_the_ugv_on_ros2(tmp_path, reaper):
    _run(tmp_path, "ros2", reaper)


def test_tandem_run_completes_with_the_ugv_on_mavlink(tmp_path, reaper):
    out = _run(tmp_path, "mavlink", reaper)
    # The GCS drove the rover over MAVLink: its tlog holds the speed + yaw-rate setpoints.
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(out / "ugv1.tlog"))
    n = 0
    while (msg := log.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")) is not None:
        n += 1
        assert msg.type_mask == 1511
    assert n > 1000
