"""The UGV links' safety rules over real sockets (review of issue 10's links):

- the MAVLink rover is engaged once, at the first drive command that moves it, never
  in preflight; an operator's takeover (HOLD, disarm) is respected, never undone;
- both links clip the speed to ``[ugv] speed_max_mps``;
- closing either link stops the car (several stops, whatever the connection state;
  the rover disarmed if the link armed it), also when the GCS's Bus closes on an
  exception, and ``tandem gcs`` stopped with Ctrl-C leaves the rover untouched and
  stopped;
- the ROS 2 link believes one Odometry publisher only, and without odometry only the
  configured car node's subscription.

A raw pymavlink rover (ArduPilot Rover's modes and arming) on loopback UDP, and ROS 2
nodes of rmw_zenoh's wire format on a loopback Zenoh router."""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import logging
import math
import signal
import threading
import time

import pytest
from helpers import tandem, wait_until
from mav_peer import Peer
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs.adapters.bus import Bus, zenoh_settings
from gcs.adapters.links import ros2
from gcs.adapters.links.ugv import make_ugv_link
from gcs.adapters.links.ugv_mavlink import MavlinkUgvLink
from gcs.config import config_from_dict, config_to_dict, load_config, save_config
from gcs.core.interfaces import DriveCommand
from gcs.processes.launcher import free_port, resolve_ports

pytestmark = pytest.mark.timeout(180)

HOLD, GUIDED = 4, 15  # ArduPilot Rover custom modes


class FakeRover(Peer):
    """A raw MAVLink 2 ArduPilot-Rover-like autopilot on its own UDP port of 127.0.0.1
    (mav_peer's Peer, its socket and thread): HEARTBEAT at 10 Hz with its mode and arm
    state (HOLD, disarmed at boot), DO_SET_MODE and ARM/DISARM obeyed and acked, every
    setpoint's vx recorded. ``operator(mode, armed)`` stands for an RC switch or another
    GCS; ``mute`` stops its heartbeats; ``drop_once`` holds MAV_CMD ids whose next
    COMMAND_LONG is lost (no effect, no ack: the GCS retries); ``glitch(n)`` makes its
    next n heartbeats report HOLD and disarmed without changing its state (a flaky
    report)."""

    def __init__(self, sysid: int = 2) -> None:
        super().__init__(sysid, hz=10.0, autopilot=mav2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                         vehicle_type=mav2.MAV_TYPE_GROUND_ROVER)
        self.sock.settimeout(0.005)
        self.custom_mode = HOLD
        self.armed = False
        self.mute = False
        self.drop_once: set[int] = set()
        self._glitches = 0
        self.commands: list[tuple[float, str]] = []
        """(monotonic s, 'mode 15' / 'arm' / 'disarm') of every mode or arm command."""
        self.setpoints: list[tuple[float, float]] = []
        """(monotonic s, vx) of every SET_POSITION_TARGET_LOCAL_NED."""
        self._lock = threading.Lock()

    def operator(self, mode: int, armed: bool) -> None:
        with self._lock:
            self.custom_mode, self.armed = mode, armed

    def glitch(self, n: int) -> None:
        with self._lock:
            self._glitches = n

    def _on(self, m) -> None:
        t = time.monotonic()
        kind = m.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.setpoints.append((t, m.vx))
        elif kind == "COMMAND_LONG":
            if m.command in self.drop_once:
                self.drop_once.discard(m.command)
                return
            result = mav2.MAV_RESULT_ACCEPTED
            with self._lock:
                if m.command == mav2.MAV_CMD_DO_SET_MODE:
                    self.custom_mode = int(m.param2)
                    self.commands.append((t, f"mode {int(m.param2)}"))
                elif m.command == mav2.MAV_CMD_COMPONENT_ARM_DISARM:
                    self.armed = m.param1 >= 0.5
                    self.commands.append((t, "arm" if self.armed else "disarm"))
                elif m.command != mav2.MAV_CMD_SET_MESSAGE_INTERVAL:
                    result = mav2.MAV_RESULT_UNSUPPORTED
            self._send(self.mav.command_ack_encode(m.command, result))

    def _run(self) -> None:
        next_hb = time.monotonic()
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
                self.gcs = addr
                for m in self.mav.parse_buffer(data) or ():
                    self._on(m)
            except (TimeoutError, BlockingIOError):
                pass
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + self.period_s
                if not self.mute:
                    with self._lock:
                        armed, mode = self.armed, self.custom_mode
                        if self._glitches:
                            self._glitches -= 1
                            armed, mode = False, HOLD
                        base = mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav2.MAV_MODE_FLAG_SAFETY_ARMED
                                                                         if armed else 0)
                    self._send(self.mav.heartbeat_encode(mav2.MAV_TYPE_GROUND_ROVER, mav2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                         base, mode, mav2.MAV_STATE_STANDBY))


def _config(ugv: dict, mavlink: dict | None = None):
    """The default config on free Zenoh ports (resolve_ports would move the car's own
    endpoint too, so it runs before the car's endpoint is set), with these changes."""
    d = config_to_dict(resolve_ports(load_config()))
    for k, v in ugv.items():
        d["ugv"][k] = {**d["ugv"][k], **v} if isinstance(v, dict) else v
    d["mavlink"].update(mavlink or {})
    return config_from_dict(d, source="<test config>")


def _rover_cfg(rover: FakeRover):
    return _config({"link": "mavlink", "mavlink": {"url": f"udp:127.0.0.1:{rover.port}"}},
                   {"heartbeat_timeout_s": 1.0})


def _drive(link, speed_mps: float, seconds: float) -> None:
    """The station's 50 Hz stream of one command."""
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        link.send_drive(time.monotonic_ns(), DriveCommand(speed_mps, 0.0))
        time.sleep(0.02)


def _engage(link) -> None:
    def moved():
        link.send_drive(time.monotonic_ns(), DriveCommand(0.3, 0.0))
        time.sleep(0.02)
        return link.engaged
    wait_until(moved, 10.0, "the rover in GUIDED and armed")


def _trailing_zeros(setpoints) -> int:
    n = 0
    for _, vx in reversed(setpoints):
        if vx != 0.0:
            break
        n += 1
    return n


def test_rover_is_engaged_only_when_the_mission_moves_it_and_a_takeover_is_respected(caplog):
    caplog.set_level(logging.INFO, logger="tandem.ugv")
    with FakeRover() as rover:
        cfg = _rover_cfg(rover)
        link = MavlinkUgvLink(cfg, signing_key=None)
        try:
            wait_until(lambda: link.ugv_status(time.monotonic_ns()).alive, 5.0, "the rover's heartbeat")
            # Preflight: the station sends speed 0 every cycle. The car is left alone.
            _drive(link, 0.0, 2.0)
            assert rover.commands == [] and (rover.custom_mode, rover.armed) == (HOLD, False)
            assert len(rover.setpoints) > 50 and {vx for _, vx in rover.setpoints} == {0.0}
            # The first command that moves it: GUIDED and armed, once.
            _engage(link)
            assert [c for _, c in rover.commands] == [f"mode {GUIDED}", "arm"]
            # Speed clipped to the car's limit (not 1e6 m/s to the rover).
            n = len(rover.setpoints)
            link.send_drive(time.monotonic_ns(), DriveCommand(1e6, 0.0))
            wait_until(lambda: len(rover.setpoints) > n, 2.0, "the clipped setpoint")
            assert rover.setpoints[-1][1] == pytest.approx(cfg.ugv.speed_max_mps) and link.clipped == 1
            # The operator flips the RC switch to HOLD and disarms: the GCS lets go.
            rover.operator(HOLD, False)
            t_takeover = time.monotonic()

            def let_go():
                link.send_drive(time.monotonic_ns(), DriveCommand(0.3, 0.0))
                time.sleep(0.02)
                return not link.ugv_status(time.monotonic_ns()).alive
            wait_until(let_go, 3.0, "the link reporting the car lost")
            assert link.state == "released" and "operator took the car over" in link.released_reason
            t_released = time.monotonic()
            _drive(link, 0.3, 2.5)  # the station keeps asking (until its failsafe acts)
            assert [c for t, c in rover.commands if t > t_takeover] == []
            assert [vx for t, vx in rover.setpoints if t > t_released + 0.05] == []
            assert (rover.custom_mode, rover.armed) == (HOLD, False)
            assert not link.ugv_status(time.monotonic_ns()).alive
        finally:
            link.close()
        time.sleep(0.1)
        # Closing: stops sent anyway, but the operator's car is not disarmed or re-moded.
        assert [c for t, c in rover.commands if t > t_takeover] == []
        assert _trailing_zeros(rover.setpoints) >= 5
    said = [r for r in caplog.records if "took the car over" in r.getMessage()]
    assert len(said) == 1


def test_a_halt_while_engaging_withdraws_the_engagement_the_rover_is_never_armed():
    # Security review 2, finding 6: the first moving command asks for GUIDED and the
    # arm; both datagrams are lost. The station halts the car at once (an abort: speed
    # 0 from then on). The link's retries must not arm the rover later.
    with FakeRover() as rover:
        link = MavlinkUgvLink(_rover_cfg(rover), signing_key=None)
        try:
            wait_until(lambda: link.ugv_status(time.monotonic_ns()).alive, 5.0, "the rover's heartbeat")
            rover.drop_once = {mav2.MAV_CMD_DO_SET_MODE, mav2.MAV_CMD_COMPONENT_ARM_DISARM}
            link.send_drive(time.monotonic_ns(), DriveCommand(0.3, 0.0))
            assert link.state == "engaging"
            _drive(link, 0.0, 3.0)  # past every retry (0.5 s x 3) of the requests
            assert rover.drop_once == set()  # the requests did go out (and were lost)
            assert rover.commands == [] and (rover.custom_mode, rover.armed) == (HOLD, False)
            assert link.state == "idle"
            # The mission moves the car again: a new engagement, which now gets through.
            _engage(link)
            assert [c for _, c in rover.commands] == [f"mode {GUIDED}", "arm"]
        finally:
            link.close()
        time.sleep(0.1)
        assert rover.commands[-1][1] == "disarm" and not rover.armed


def test_one_flaky_heartbeat_is_not_a_takeover_two_in_a_row_are(caplog):
    # Finding 7: a single heartbeat without GUIDED + armed used to release the car for
    # the rest of the mission.
    caplog.set_level(logging.INFO, logger="tandem.ugv")
    with FakeRover() as rover:
        link = MavlinkUgvLink(_rover_cfg(rover), signing_key=None)
        try:
            _engage(link)
            for _ in range(3):
                rover.glitch(1)
                _drive(link, 0.3, 0.6)  # heartbeats at 10 Hz: the glitch and good ones after it
                assert link.state == "engaged" and link.ugv_status(time.monotonic_ns()).alive
            rover.glitch(2)
            wait_until(lambda: (_drive(link, 0.3, 0.05), link.state == "released")[1], 3.0, "the release")
            assert "2 heartbeats in a row" in link.released_reason
        finally:
            link.close()
    assert len([r for r in caplog.records if "took the car over" in r.getMessage()]) == 1


def test_rover_close_stops_it_even_while_its_heartbeat_is_lost():
    with FakeRover() as rover:
        link = MavlinkUgvLink(_rover_cfg(rover), signing_key=None)
        try:
            _engage(link)
            _drive(link, 0.5, 0.3)
            rover.mute = True  # its telemetry radio drops out; our datagrams still reach it
            wait_until(lambda: not link.ugv_status(time.monotonic_ns()).alive, 5.0, "the heartbeat lost")
            _drive(link, 0.5, 0.2)
            assert rover.setpoints[-1][1] == 0.5
        finally:
            link.close()
        time.sleep(0.1)
        assert _trailing_zeros(rover.setpoints) >= 5


def test_the_gcs_bus_closing_on_an_exception_stops_and_disarms_the_rover(tmp_path):
    with FakeRover() as rover:
        cfg = _rover_cfg(rover)
        with pytest.raises(RuntimeError, match="boom"):
            # The GCS's own wiring: the link is closed with the bus (gcs/adapters/links/ugv.py).
            with Bus(zenoh_settings(cfg, role="gcs"), deployment=cfg.deployment.name, node="gcs") as bus:
                link = make_ugv_link(cfg, bus, out_dir=tmp_path)
                _engage(link)
                _drive(link, 0.5, 0.3)
                raise RuntimeError("boom")  # anything that escapes the GCS's loop
        time.sleep(0.1)
        assert _trailing_zeros(rover.setpoints) >= 5
        assert rover.commands[-1][1] == "disarm" and not rover.armed


def test_tandem_gcs_stopped_in_preflight_leaves_the_rover_alone_and_stopped(tmp_path, reaper):
    with FakeRover() as rover:
        cfg = _rover_cfg(rover)
        path = save_config(cfg, tmp_path / "config.toml")
        p = tandem("gcs", "--config", str(path), "--no-viewer", "--out", str(tmp_path / "run"))
        reaper(p)
        # The GCS is up and streaming its preflight commands (no UAV, no mocap: it waits).
        wait_until(lambda: len(rover.setpoints) > 100 or p.poll() is not None, 60.0, "the GCS's setpoints")
        assert p.poll() is None, p.communicate()
        p.send_signal(signal.SIGINT)  # Ctrl-C
        stdout, stderr = p.communicate(timeout=60)
    # A run stopped before it started is not a completed mission: exit 1, aborted.
    assert p.returncode == 1 and "aborted (stop signal)" in stdout, f"stdout:\n{stdout}\nstderr:\n{stderr}"
    assert rover.commands == [] and (rover.custom_mode, rover.armed) == (HOLD, False)
    assert {vx for _, vx in rover.setpoints} == {0.0} and _trailing_zeros(rover.setpoints) >= 5


# --- ROS 2 ---------------------------------------------------------------------------


@pytest.fixture
def car():
    """The robot's side: a Zenoh router on a free loopback port with the car's ROS 2 node
    ``ugv1_base`` (the default car_node_name) subscribing /cmd_vel (Twist)."""
    port = free_port("tcp")
    with ros2.Ros2Node(endpoint=f"tcp/127.0.0.1:{port}", mode="router", domain_id=0, node_name="ugv1_base") as node:
        node.port = port
        yield node


def _ros2_cfg(port: int, odom_topic: str = "/odom"):
    return _config({"link": "ros2", "ros2": {"router": f"tcp/127.0.0.1:{port}", "odom_topic": odom_topic}})


def _odom(pub) -> None:
    pub.publish(ros2.odometry_message(t_unix_ns=time.time_ns(), x_m=0.0, y_m=0.0, yaw_rad=0.0, speed_mps=0.2,
                                      yaw_rate_radps=0.0))


def test_ros2_speed_is_clipped_and_the_bus_closing_on_an_exception_stops_the_car(car):
    cmd_vel = car.subscribe("/cmd_vel", ros2.TWIST, depth=256)
    odom = car.publisher("/odom", ros2.ODOMETRY)
    cfg = _ros2_cfg(car.port)
    got: list = []
    with pytest.raises(RuntimeError, match="boom"):
        with Bus(zenoh_settings(cfg, role="gcs"), deployment=cfg.deployment.name, node="gcs") as bus:
            link = make_ugv_link(cfg, bus)

            def alive():
                _odom(odom)
                time.sleep(0.02)
                return link.ugv_status(time.monotonic_ns()).alive
            wait_until(alive, 10.0, "the car's odometry at the link")

            def received():
                link.send_drive(time.monotonic_ns(), DriveCommand(1e6, 0.0))
                time.sleep(0.02)
                got.extend(r.message for r in cmd_vel.drain())
                return got
            wait_until(received, 10.0, "a Twist at the car")
            assert got[-1].linear.x == cfg.ugv.speed_max_mps and link.clipped >= 1
            raise RuntimeError("boom")
    time.sleep(0.2)
    got.extend(r.message for r in cmd_vel.drain())
    # The last word was speed 0, several times, though the GCS never reached its halt.
    tail = [m.linear.x for m in got[-5:]]
    assert len(got) >= 6 and tail == [0.0] * 5


def test_ros2_odometry_is_locked_to_one_publisher(car, caplog):
    odom = car.publisher("/odom", ros2.ODOMETRY)
    cfg = _ros2_cfg(car.port)
    link = ros2.Ros2UgvLink(cfg)
    try:
        def alive():
            _odom(odom)
            time.sleep(0.02)
            return link.ugv_status(time.monotonic_ns()).alive
        wait_until(alive, 10.0, "the car's odometry")
        time.sleep(0.5)
        assert alive() and link.refusal is None  # one publisher, however long
        # A stranger puts Odometry on the car's key without any graph token (another GID).
        stranger = ros2.Attachment(1, time.time_ns(), bytes(16)).encode()
        payload = ros2.serialize(ros2.odometry_message(t_unix_ns=time.time_ns(), x_m=5.0, y_m=5.0, yaw_rad=0.0,
                                                       speed_mps=1.4, yaw_rate_radps=0.0), ros2.ODOMETRY)
        car.session.put(ros2.topic_key(0, "/odom", ros2.ODOMETRY), payload, attachment=stranger)
        wait_until(lambda: not alive(), 5.0, "the refusal")
        assert "two publishers of Odometry" in link.refusal
        time.sleep(0.3)
        assert not alive() and math.isnan(link.ugv_status(time.monotonic_ns()).speed_mps)  # kept
    finally:
        link.close()
    # A second publisher in the graph (a test node, a replayed bag) is refused too.
    link = ros2.Ros2UgvLink(cfg)
    try:
        wait_until(alive, 10.0, "the car's odometry (second link)")
        with ros2.Ros2Node(endpoint=f"tcp/127.0.0.1:{car.port}", mode="client", domain_id=0,
                           node_name="bag_player") as other:
            other.publisher("/odom", ros2.ODOMETRY)
            wait_until(lambda: not alive(), 5.0, "the refusal of a second publisher token")
        assert "2 Odometry publishers" in link.refusal and "bag_player" in link.refusal
    finally:
        link.close()
    assert sum("refused" in r.getMessage() for r in caplog.records if r.name == "tandem.ros2") == 2


def test_ros2_without_odometry_only_the_car_nodes_subscription_counts(car):
    port = car.port
    link = ros2.Ros2UgvLink(_ros2_cfg(port, odom_topic=""))
    try:
        # A lab member's `ros2 topic echo /cmd_vel`: a subscription from another node.
        with ros2.Ros2Node(endpoint=f"tcp/127.0.0.1:{port}", mode="client", domain_id=0,
                           node_name="ros2cli_echo") as echo:
            echo.subscribe("/cmd_vel", ros2.TWIST)
            wait_until(lambda: link._graph.endpoints("MS", "/cmd_vel", ros2.TWIST), 10.0, "the echo's token")
            time.sleep(0.3)
            assert not link.ugv_status(time.monotonic_ns()).alive
            car.subscribe("/cmd_vel", ros2.TWIST)  # the car's base controller comes up
            wait_until(lambda: link.ugv_status(time.monotonic_ns()).alive, 10.0, "the car's own subscription")
    finally:
        link.close()



def test_ros2_link_started_before_the_cars_router_reaches_it_when_it_comes_up():
    # The GCS is a Zenoh client of the car's router (a peer would hear none of the
    # robot's nodes through rmw_zenohd); a client cannot open without it, so the link retries.
    port = free_port("tcp")
    link = ros2.Ros2UgvLink(_ros2_cfg(port, odom_topic=""))
    try:
        time.sleep(0.8)
        link.send_drive(time.monotonic_ns(), DriveCommand(0.3, 0.0))
        assert not link.ready and not link.ugv_status(time.monotonic_ns()).alive and link.unsent == 1
        with ros2.Ros2Node(endpoint=f"tcp/127.0.0.1:{port}", mode="router", domain_id=0,
                           node_name="ugv1_base") as car:
            cmd_vel = car.subscribe("/cmd_vel", ros2.TWIST)
            wait_until(lambda: link.ugv_status(time.monotonic_ns()).alive, 10.0, "the car, once its router is up")

            def received():
                link.send_drive(time.monotonic_ns(), DriveCommand(0.3, 0.0))
                time.sleep(0.02)
                return cmd_vel.drain()
            assert wait_until(received, 10.0, "a Twist at the car")[-1].message.linear.x == 0.3
    finally:
        link.close()
