"""``python -m vehicles_sim ugv --config F``: the simulated QCar-like UGV as a process.

The car takes its drive commands the way ``[ugv] link`` says a real one would
(docs/ugv_links.md):

- ``zenoh``: tandem's DriveCmd on ``tandem/<dep>/<ugv>/cmd/drive``;
- ``ros2``: as a ROS 2 robot on rmw_zenoh: it stands in for the robot's Zenoh router on
  ``[ugv.ros2] router``, subscribes Twist or AckermannDriveStamped on ``topic`` (as the
  node ``car_node_name``, the one the GCS's link believes) and
  publishes nav_msgs/Odometry on ``odom_topic`` (:mod:`gcs.adapters.links.ros2`);
- ``mavlink``: as an ArduPilot-Rover-like autopilot on ``[ugv.mavlink] url`` (UDP):
  HEARTBEAT (MAV_TYPE_GROUND_ROVER, Rover custom modes, HOLD at boot), DO_SET_MODE,
  ARM/DISARM, SET_MESSAGE_INTERVAL with COMMAND_ACK, VFR_HUD, and speed + yaw-rate
  SET_POSITION_TARGET_LOCAL_NED taken only in GUIDED and armed, signed with
  ``[mavlink]``'s key (:class:`~vehicles_sim.nodes.mavlink_server.MavlinkServer`).

Whichever link, every command that arrived since the last tick is applied, in arrival
order, to the bicycle model (eq. 1) in real time, each judged by
:class:`vehicles_sim.ugv.SimUgv` (stamp against this car's clock, order, limits); the car
brakes to rest (speed command 0, steering held) when the command it holds has expired
(``command_valid_for_ms`` from its arrival for ros2 and mavlink, whose messages carry no
validity) — the deadman a real car's firmware has. It always publishes its UgvState and
its truth on the team's Zenoh bus (the mocap and the launcher's watcher read them) and
holds a liveliness token there for as long as it runs.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
import time

# First: importing it sets MAVLINK20 before anything imports pymavlink.
from vehicles_sim.nodes.mavlink_server import MavlinkServer, mavlink2  # noqa: I001

from gcs.adapters.bus import Bus, zenoh_settings
from gcs.adapters.links import ros2
from gcs.adapters.links.mavlink.signing import signing_key_from_config
from gcs.core.control.steering import steer_from_yaw_rate
from gcs.adapters.links.ugv_mavlink import decode_speed_yaw_rate
from gcs.adapters.links.url import parse_mavlink_url
from gcs.core.frames import quat_from_euler, yaw_enu_to_ned
from gcs.processes.runtime import FixedRateLoop, install_stop_signals, load_config_or_exit, ready, realtime
from gcs.adapters.schemas import DriveCmd, Truth, UgvState
from gcs.adapters.trace import Trace
from vehicles_sim.models.bicycle import BODY_HEIGHT_M
from vehicles_sim.ugv import SimUgv

# Samples the drive subscription holds between two ticks: at ugv_hz = 100 a flood of
# 6 kHz still leaves the newest valid command in the queue.
_DRIVE_QUEUE_DEPTH = 64


class _ZenohDrive:
    """tandem's DriveCmd on the team bus, taken as sent (it carries stamp and validity)."""

    def __init__(self, cfg, bus: Bus, trace: Trace) -> None:
        # A queue deep enough that a flood (garbage or not) between two ticks cannot
        # evict the valid newest command, as a one-sample ring did; every sample is
        # drained and judged each tick. Notifying only to learn arrival times (trace).
        self._sub = bus.subscribe_notify(bus.keys.drive(cfg.ugv.name), DriveCmd, None, depth=_DRIVE_QUEUE_DEPTH)
        self._trace = trace

    @property
    def malformed(self) -> int:
        return self._sub.malformed

    def take(self, node: SimUgv, now_ns: int) -> None:
        # Arrival is taken as this tick (at most one period late): stricter on
        # staleness, at most a period more lenient on a future stamp.
        for arrival_ns, cmd in self._sub.drain_stamped():
            node.on_command(cmd, now_ns)
            self._trace("drive", cmd.seq, arrival_ns)  # every command, at its own arrival

    def publish(self, node: SimUgv, now_ns: int, state_due: bool) -> None:
        pass

    def close(self) -> None:
        pass


class _Ros2Drive:
    """The car as a ROS 2 robot: its own Zenoh router, a drive subscription, Odometry."""

    def __init__(self, cfg, trace: Trace) -> None:
        r = cfg.ugv.ros2
        self.msg = r.msg
        self.msgtype = ros2.MSG_TYPES[r.msg]
        self.wheelbase_m = cfg.ugv.wheelbase_m
        self.valid_for_ms = cfg.ugv.command_valid_for_ms
        self._trace = trace
        self.rejected_nonfinite = 0
        self._n = 0
        self.node = ros2.Ros2Node(endpoint=r.router, mode="router", domain_id=r.domain_id,
                                  node_name=r.car_node_name).__enter__()
        try:
            self._sub = self.node.subscribe(r.topic, self.msgtype, depth=_DRIVE_QUEUE_DEPTH)
            self._odom = self.node.publisher(r.odom_topic, ros2.ODOMETRY) if r.odom_topic else None
        except BaseException:
            self.node.close()
            raise

    @property
    def malformed(self) -> int:
        return self._sub.malformed

    def _drive(self, message, held_steer_rad: float) -> tuple[float, float]:
        if self.msg == "twist":
            v = float(message.linear.x)
            return v, steer_from_yaw_rate(v, float(message.angular.z), self.wheelbase_m, held_steer_rad)
        return float(message.drive.speed), float(message.drive.steering_angle)

    def take(self, node: SimUgv, now_ns: int) -> None:
        got = self._sub.drain()
        for r in got:
            speed, steer = self._drive(r.message, node.model.steer_rad)
            # No stamp or validity in a ROS 2 drive message: it is stamped with its
            # arrival on this car's clock and holds command_valid_for_ms from there;
            # arrival order is the order (the sender's sequence number is not trusted).
            self._n += 1
            node.on_command(DriveCmd(t_ns=now_ns, seq=self._n, speed_mps=speed, steer_rad=steer,
                                     valid_for_ms=self.valid_for_ms), now_ns)
        if got and got[-1].attachment is not None:
            # The GCS's ugv_link.seq is its publisher's sequence number: the bench pairs them.
            self._trace("drive", got[-1].attachment.sequence_number, got[-1].arrival_ns)

    def publish(self, node: SimUgv, now_ns: int, state_due: bool) -> None:
        if self._odom is None or not state_due:
            return
        m = node.model
        self._odom.publish(ros2.odometry_message(t_unix_ns=time.time_ns(), x_m=m.x_m, y_m=m.y_m, yaw_rad=m.yaw_rad,
                                                 speed_mps=m.speed_mps, yaw_rate_radps=m.yaw_rate_radps))

    def close(self) -> None:
        self.node.close()


# ArduPilot Rover's custom modes (pymavlink's table for MAV_TYPE_GROUND_ROVER).
_ROVER_MANUAL, _ROVER_HOLD, _ROVER_GUIDED = 0, 4, 15
_ROVER_MODES = {_ROVER_MANUAL: "MANUAL", _ROVER_HOLD: "HOLD", _ROVER_GUIDED: "GUIDED"}


class EndpointError(Exception):
    """A configured endpoint this simulated car cannot serve (exit status 2)."""


class _MavlinkRover:
    """The car as an ArduPilot-Rover-like autopilot over UDP MAVLink 2.

    Boots disarmed in HOLD. Takes DO_SET_MODE to MANUAL/HOLD/GUIDED, ARM/DISARM and
    SET_MESSAGE_INTERVAL (acked); a speed + yaw-rate SET_POSITION_TARGET_LOCAL_NED
    (body frame, type_mask 1511) drives the car only in GUIDED and armed, as one command
    holding ``command_valid_for_ms`` from its arrival (then the deadman stops the car).
    Disarming or leaving GUIDED drops the held command at once."""

    def __init__(self, cfg, trace: Trace) -> None:
        u = cfg.ugv
        url = parse_mavlink_url(u.mavlink.url)
        if url.kind not in ("udp", "udpout"):
            raise EndpointError(f"ugv.mavlink.url: {u.mavlink.url!r}: the simulated rover serves udp:HOST:PORT only")
        self.sysid = u.mavlink.sysid
        self.compid = mavlink2.MAV_COMP_ID_AUTOPILOT1
        self.wheelbase_m = u.wheelbase_m
        self.valid_for_ms = u.command_valid_for_ms
        self._trace = trace
        self._default_intervals_s = {mavlink2.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
                                     mavlink2.MAVLINK_MSG_ID_VFR_HUD: 1.0 / cfg.sim.ugv.state_hz}
        self.server = MavlinkServer(
            url.host, url.port, sysid=self.sysid, compid=self.compid,
            signing_key=signing_key_from_config(cfg.mavlink),
            default_intervals_s=self._default_intervals_s,
        )
        self.armed = False
        self.custom_mode = _ROVER_HOLD
        # The few parameters a GCS reads or sets (ArduPilot casts values to float).
        self.params: dict[str, tuple[float, int]] = {"GUID_OPTIONS": (0.0, mavlink2.MAV_PARAM_TYPE_INT32)}
        self.counters = {"setpoints": 0, "setpoints_not_guided": 0, "setpoints_rejected": 0, "commands": 0}
        self._n = 0

    @property
    def malformed(self) -> int:
        c = self.server.counters
        return c.malformed + c.bad_signature

    @property
    def guided(self) -> bool:
        return self.custom_mode == _ROVER_GUIDED

    def _ack(self, peer, command: int, result: int) -> None:
        self.server.send(self.server.encoder.command_ack_encode(command, result), peer)

    def _command(self, peer, m, node: SimUgv) -> None:
        self.counters["commands"] += 1
        A = mavlink2
        if m.command == A.MAV_CMD_DO_SET_MODE:
            mode = int(m.param2)
            if not int(m.param1) & A.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or mode not in _ROVER_MODES:
                return self._ack(peer, m.command, A.MAV_RESULT_DENIED)
            self.custom_mode = mode
            if not self.guided:
                node.cmd = None  # out of GUIDED: the GCS's setpoint no longer drives
            return self._ack(peer, m.command, A.MAV_RESULT_ACCEPTED)
        if m.command == A.MAV_CMD_COMPONENT_ARM_DISARM:
            # As ArduPilot Rover: disarming is allowed while rolling (the car then
            # brakes on the deadman; there is nothing to fall).
            self.armed = m.param1 >= 0.5
            if not self.armed:
                node.cmd = None
            return self._ack(peer, m.command, A.MAV_RESULT_ACCEPTED)
        if m.command == A.MAV_CMD_SET_MESSAGE_INTERVAL:
            # MAVLink: interval in us; -1 stops the stream, 0 restores its default.
            msg_id, interval_us = int(m.param1), m.param2
            if interval_us < 0:
                interval_s = 0.0
            elif interval_us == 0:
                interval_s = self._default_intervals_s.get(msg_id, 0.0)
            else:
                interval_s = interval_us * 1e-6
            self.server.set_interval(peer, msg_id, interval_s, time.monotonic())
            return self._ack(peer, m.command, A.MAV_RESULT_ACCEPTED)
        return self._ack(peer, m.command, A.MAV_RESULT_UNSUPPORTED)

    def _param_value(self, peer, name: str) -> None:
        value, ptype = self.params[name]
        index = sorted(self.params).index(name)
        self.server.send(self.server.encoder.param_value_encode(name.encode(), value, ptype, len(self.params), index),
                         peer)

    def take(self, node: SimUgv, now_ns: int) -> None:
        for peer, m in self.server.receive(now_ns * 1e-9):
            mtype = m.get_type()
            if mtype == "COMMAND_LONG":
                if m.target_system in (0, self.sysid):
                    self._command(peer, m, node)
            elif mtype in ("PARAM_REQUEST_READ", "PARAM_SET"):
                name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id
                if m.target_system != self.sysid or name not in self.params:
                    continue  # as ArduPilot: an unknown parameter gets no answer
                if mtype == "PARAM_SET" and math.isfinite(m.param_value):
                    self.params[name] = (float(m.param_value), self.params[name][1])
                self._param_value(peer, name)
            elif mtype == "SET_GPS_GLOBAL_ORIGIN":
                # The EKF origin an ArduPilot GCS sets for mocap navigation: confirmed as set.
                self.server.send(self.server.encoder.gps_global_origin_encode(m.latitude, m.longitude, m.altitude,
                                                                              time.time_ns() // 1000), peer)
            elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
                if m.target_system not in (0, self.sysid):
                    continue
                if not (self.armed and self.guided):
                    self.counters["setpoints_not_guided"] += 1
                    continue
                try:
                    sp = decode_speed_yaw_rate(m)
                except ValueError:
                    self.counters["setpoints_rejected"] += 1
                    continue
                self.counters["setpoints"] += 1
                self._n += 1
                steer = steer_from_yaw_rate(sp.speed_mps, sp.yaw_rate_radps, self.wheelbase_m, node.model.steer_rad)
                node.on_command(DriveCmd(t_ns=now_ns, seq=self._n, speed_mps=sp.speed_mps, steer_rad=steer,
                                         valid_for_ms=self.valid_for_ms), now_ns)
                self._trace("drive", self._n, m._rx_ns)  # its datagram's arrival (MavlinkServer.receive)

    def publish(self, node: SimUgv, now_ns: int, state_due: bool) -> None:
        A = mavlink2
        now_s = now_ns * 1e-9
        self.server.expire(now_s)
        for peer in self.server.peers():
            for msg_id in self.server.due(peer, now_s):
                if msg_id == A.MAVLINK_MSG_ID_HEARTBEAT:
                    base = A.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (A.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                    status = A.MAV_STATE_ACTIVE if self.armed else A.MAV_STATE_STANDBY
                    msg = self.server.encoder.heartbeat_encode(A.MAV_TYPE_GROUND_ROVER, A.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                               base, self.custom_mode, status)
                elif msg_id == A.MAVLINK_MSG_ID_VFR_HUD:
                    m = node.model
                    heading = round(math.degrees(yaw_enu_to_ned(m.yaw_rad))) % 360
                    msg = self.server.encoder.vfr_hud_encode(abs(m.speed_mps), abs(m.speed_mps), heading, 0, 0.0, 0.0)
                else:
                    continue
                self.server.send(msg, peer)

    def close(self) -> None:
        self.server.close()


def _drive_endpoint(cfg, bus: Bus, trace: Trace):
    if cfg.ugv.link == "ros2":
        return _Ros2Drive(cfg, trace)
    if cfg.ugv.link == "mavlink":
        return _MavlinkRover(cfg, trace)
    return _ZenohDrive(cfg, bus, trace)


def run(cfg, *, stop, duration_s: float | None = None) -> int:
    name = cfg.ugv.name
    with realtime(cfg.realtime.priority, prog="ugv") as rt, \
            Bus(zenoh_settings(cfg, role="ugv"), deployment=cfg.deployment.name, node=name) as bus:
        keys = bus.keys
        trace = Trace(name)
        pub_state = bus.publisher(keys.ugv_state(name), UgvState)
        pub_truth = bus.publisher(keys.truth(name), Truth)
        drive = _drive_endpoint(cfg, bus, trace)
        try:
            loop = FixedRateLoop(cfg.rates.ugv_hz)
            node = SimUgv(cfg, now_ns=time.monotonic_ns())
            state_every = max(1, round(cfg.rates.ugv_hz / cfg.sim.ugv.state_hz))
            rt.start()
            ready(f"ugv {name} up ({cfg.ugv.link} link)")
            t_end = None if duration_s is None else time.monotonic() + duration_s
            seq = 0
            while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
                loop.wait(stop)
                now = time.monotonic_ns()
                drive.take(node, now)
                node.step(now)
                m = node.model
                seq += 1
                c, s = math.cos(m.yaw_rad), math.sin(m.yaw_rad)
                pub_truth.put(
                    Truth(
                        t_ns=now,
                        seq=seq,
                        vehicle=name,
                        position_m=(m.x_m, m.y_m, BODY_HEIGHT_M),
                        quaternion_wxyz=quat_from_euler(0.0, 0.0, m.yaw_rad),
                        velocity_mps=(m.speed_mps * c, m.speed_mps * s, 0.0),
                        rates_radps=(0.0, 0.0, m.yaw_rate_radps),
                    )
                )
                state_due = seq % state_every == 0
                drive.publish(node, now, state_due)
                if state_due:
                    pub_state.put(
                        UgvState(
                            t_ns=now,
                            seq=seq // state_every,
                            speed_mps=m.speed_mps,
                            steer_rad=m.steer_rad,
                            mode=node.mode,
                            commands_rejected=node.rejected + drive.malformed,
                            command_counts={**node.counters, "malformed": drive.malformed},
                        )
                    )
        finally:
            rt.restore()  # the trace's write and the closes are not the loop's
            drive.close()
            trace.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m vehicles_sim ugv", description="simulated UGV (bicycle, eq. 1)")
    p.add_argument("--config", type=pathlib.Path, default=None)
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    args = p.parse_args(argv)
    cfg = load_config_or_exit(args.config, prog="ugv")
    try:
        return run(cfg, stop=install_stop_signals(), duration_s=args.duration)
    except EndpointError as exc:
        print(f"ugv: config error: {args.config or 'default config'}: {exc}", file=sys.stderr, flush=True)
        return 2
    except OSError as exc:  # e.g. the rover's UDP port is in use
        print(f"ugv {cfg.ugv.name}: {exc}", file=sys.stderr, flush=True)
        return 2
