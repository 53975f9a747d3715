"""``python -m vehicles_sim uav --config F --name uav1``: a simulated PX4-flavoured
(or, with the follower's ``autopilot = "ardupilot"``, ArduCopter-flavoured) quadrotor
autopilot as a process, for tandem's GCS and for standard ground stations
(QGroundControl, MAVProxy, MAVSDK).

One thread, one fixed-rate loop on ``time.monotonic()``:

- physics: the :class:`~vehicles_sim.models.quadrotor.Quadrotor` at
  ``rates.physics_hz`` with wind, stepped in whole steps to catch up with the wall
  clock (a stall of more than 0.25 s is skipped, not replayed, and counted);
- the autopilot (:mod:`vehicles_sim.autopilot.commander`: modes, failsafes, vision-aided estimate,
  position control, the fuzzy attitude loop and mixer) at ``rates.attitude_hz`` on a
  noisy IMU (model truth plus ``sim.imu_*`` noise) and a barometer;
- MAVLink 2 over UDP (:class:`~vehicles_sim.nodes.mavlink_server.MavlinkServer`): the loop
  sleeps in ``select`` on the socket until the next attitude tick, so a setpoint is
  taken the moment it arrives and flown at the next tick;
- Zenoh: the true state on ``tandem/<dep>/sim/<name>/truth`` every attitude tick, for
  the mocap simulator and the recorder (published from the loop, never a callback).

What it speaks over MAVLink lives in two tables beside this module:
:mod:`vehicles_sim.nodes.uav_telemetry` (the messages it sends, one builder per id: the
heartbeat, the streams, STATUSTEXT) and :mod:`vehicles_sim.nodes.uav_commands` (what it
does with what it hears, one handler per message type and per MAV_CMD). Both are the
MAVLink boundary: NED/FRD on the wire, ENU/FLU inside, converted with
:mod:`gcs.core.frames` and the shared codec only. This module is the wiring and the loop.

``--vision-from-truth`` feeds the autopilot's vision input from the model's own state at
``mocap.rate_hz`` (a perfect onboard mocap): for SITL use with clients that do not send
vision themselves, such as MAVSDK or QGroundControl alone.

Prints one line when ready, ``uav <name> sysid <n> mavlink udp:<host>:<port>``, and one
``uav <name> stats {...}`` JSON line when it stops (SIGTERM or SIGINT: exit status 0).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import select
import sys
import time
from collections import deque


# First: importing it sets MAVLINK20 before anything imports pymavlink.
from vehicles_sim.nodes.mavlink_server import MavlinkServer, Peer, mavlink2  # noqa: I001

from gcs.adapters.trace import Trace
from gcs.adapters.links.mavlink.signing import signing_key_from_config
from gcs.adapters.bus import Bus, zenoh_settings
from gcs.config import Config, Follower
from gcs.processes.runtime import install_stop_signals, load_config_or_exit, ready, realtime
from gcs.adapters.schemas import Truth
from vehicles_sim.uav import SimUav, autopilot_params
from vehicles_sim.autopilot.ardupilot_params import ArduPilotParams
from vehicles_sim.autopilot.px4_params import ParamError, Params
from vehicles_sim.params import quadrotor_params
from vehicles_sim.nodes import uav_commands, uav_telemetry
from vehicles_sim.nodes.uav_commands import RetryCache
from vehicles_sim.nodes.uav_telemetry import HEARTBEAT_PERIOD_S, ORIGIN_ALT_M, ORIGIN_LAT_DEG, ORIGIN_LON_DEG, STREAMS

__all__ = [
    "ORIGIN_ALT_M", "ORIGIN_LAT_DEG", "ORIGIN_LON_DEG", "STREAMS", "NodeError", "UavNode", "main",
    "mavlink_bind_address",
]

_PEER_TIMEOUT_S = 10.0
_MAX_CATCHUP_S = 0.25
_PARAMS_PER_TICK = 8


class NodeError(Exception):
    """A startup problem the user must fix (unknown vehicle, bad stream name...)."""


def _follower(cfg: Config, name: str) -> Follower:
    for f in cfg.team.followers:
        if f.name == name:
            return f
    raise NodeError(f"team.followers: no follower named {name!r} (have {[f.name for f in cfg.team.followers]})")


def mavlink_bind_address(url: str) -> tuple[str, int]:
    """``udp:HOST:PORT`` (or ``udpin:``) -> (HOST, PORT), the address the autopilot binds."""
    scheme, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    if scheme not in ("udp", "udpin") or not host or not port.isdigit():
        raise NodeError(f"mavlink {url!r}: the simulated autopilot serves udp:HOST:PORT only")
    return host, int(port)


def flavour_params(cfg: Config, f: Follower) -> Params:
    """The autopilot's parameters in the follower's flavour: PX4's table with ``[sim.uav]
    params``, or ArduCopter's with ``ardupilot_params`` (this vehicle's sysid and the
    airframe's hover thrust as defaults in both). Raises ParamError naming a bad one."""
    if f.autopilot == "px4":
        return autopilot_params(cfg, f)
    hover = round(quadrotor_params(cfg.uav.airframe).hover_thrust_fraction, 4)
    return ArduPilotParams(
        defaults={"SYSID_THISMAV": f.sysid, "MOT_THST_HOVER": hover}, overrides=cfg.sim.uav.ardupilot_params
    )


class UavNode:
    """The process's wiring: model, autopilot, MAVLink endpoint, Zenoh publisher."""

    def __init__(self, cfg: Config, name: str, *, vision_from_truth: bool = False) -> None:
        self.cfg = cfg
        self.name = name
        self.follower = f = _follower(cfg, name)
        self.sysid = f.sysid
        self.compid = mavlink2.MAV_COMP_ID_AUTOPILOT1
        self.host, self.port = mavlink_bind_address(f.mavlink)
        self.vision_from_truth = vision_from_truth
        intervals: dict[int, float] = {}
        for stream, hz in cfg.sim.uav.telemetry_hz.items():
            if stream not in STREAMS:
                raise NodeError(f"sim.uav.telemetry_hz: unknown stream {stream!r} (supported: {', '.join(STREAMS)})")
            intervals[STREAMS[stream]] = 1.0 / hz if hz > 0 else 0.0
        self.default_intervals_s = intervals
        self.key = signing_key_from_config(cfg.mavlink)

        self.flavour = f.autopilot
        try:
            params = flavour_params(cfg, f)
        except ParamError as exc:
            key = "params" if f.autopilot == "px4" else "ardupilot_params"
            raise NodeError(f"sim.uav.{key}: {exc}") from None
        self.params = params
        self.mav_type = int(self.params["MAV_TYPE"])  # PX4 and ArduPilot: applies at start
        now = time.monotonic()
        self.boot_s = now
        self.sim = SimUav(cfg, name, t0_s=now, params=params)
        self.quad, self.ap = self.sim.quad, self.sim.ap
        self.dt_s, self.n_att = self.sim.dt_s, self.sim.n_att
        self.retries = RetryCache()
        self.trace = Trace(name)
        self.counters = {
            "overruns": 0,
            "lag_resets": 0,
            "attitude_ticks": 0,
            "setpoints": 0,
            "attitude_targets": 0,
            "position_targets": 0,
            "setpoints_rejected": 0,
            "vision": 0,
            "not_for_us": 0,
            "unhandled": 0,
            "commands": 0,
            "truth_published": 0,
            "handler_errors": 0,
        }
        self._last_error_report_s = -math.inf
        self._latency_s: deque[float] = deque(maxlen=20000)
        self.pending_sp_rx: float | None = None
        """Wall time of the first setpoint taken since the last attitude tick."""
        self._truth_seq = 0
        self.cpu_windows: list[float] = []
        """Main-thread CPU % of each ~1 s window (SYS_STATUS.load, the stats line)."""
        self._cpu_total = 0.0
        self.server: MavlinkServer | None = None

    # ------------------------------------------------------------------ the loop

    def run(self, stop, *, duration_s: float | None = None) -> int:
        cfg = self.cfg
        # Made before the server and the session, started once they are up (their threads too).
        with realtime(cfg.realtime.priority, prog=f"uav {self.name}") as rt, MavlinkServer(
            self.host,
            self.port,
            sysid=self.sysid,
            compid=self.compid,
            signing_key=self.key,
            default_intervals_s=self.default_intervals_s,
            peer_timeout_s=_PEER_TIMEOUT_S,
        ) as server, Bus(zenoh_settings(cfg, role="uav"), deployment=cfg.deployment.name, node=self.name) as bus:
            self.server = server
            truth_pub = bus.publisher(bus.keys.truth(self.name), Truth)
            host, port = server.address
            rt.start()
            ready(f"uav {self.name} sysid {self.sysid} mavlink udp:{host}:{port}"
                  + ("" if self.flavour == "px4" else f" autopilot {self.flavour}"))
            self._loop(server, truth_pub, stop, duration_s)
        self._print_stats()
        return 0

    def _loop(self, server: MavlinkServer, truth_pub, stop, duration_s: float | None) -> None:
        sim = self.sim
        dt, n_att = sim.dt_s, sim.n_att
        att_period = dt * n_att
        t0 = sim.t0_s
        next_hb = time.monotonic()
        vision_period = 1.0 / self.cfg.mocap.rate_hz
        next_vision = next_hb
        quad, ap = sim.quad, sim.ap
        cpu0, wall0 = time.process_time(), time.monotonic()
        cpu_mark, wall_mark = cpu0, wall0
        t_end = None if duration_s is None else wall0 + duration_s
        fd = server.fileno()
        # The clock started when the model was built; opening the socket and the Zenoh
        # session since then took a few hundred ms, which is not a stall: resume at now,
        # uncounted, so lag_resets counts only stalls of the running loop.
        sim.skip_to(int((time.monotonic() - t0) / dt))
        while not stop.is_set():
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                break
            due = int((now - t0) / dt) + 1  # every step whose time has come
            if due - sim.k > _MAX_CATCHUP_S / dt:
                # A stall (suspended, swapped): do not replay it, restart the clock.
                self.counters["lag_resets"] += 1
                sim.skip_to(due - n_att)
            while sim.k < due:
                if sim.tick_due:
                    t_tick = sim.t_s
                    if now - t_tick > att_period:
                        self.counters["overruns"] += 1
                    if self.vision_from_truth and t_tick >= next_vision:
                        next_vision += vision_period
                        if next_vision < t_tick:
                            next_vision = t_tick + vision_period
                        ap.vision(t_tick, stamp_s=t_tick, position_m=quad.position_m, quaternion_wxyz=quad.quaternion_wxyz)
                sim.step()
                if (sim.k - 1) % n_att == 0:
                    self.counters["attitude_ticks"] += 1
                    if self.pending_sp_rx is not None:
                        self._latency_s.append(time.monotonic() - self.pending_sp_rx)
                        self.pending_sp_rx = None
                    self._publish_truth(truth_pub, t_tick)
            now = time.monotonic()
            if now >= next_hb:
                next_hb += HEARTBEAT_PERIOD_S
                if next_hb < now:
                    next_hb = now + HEARTBEAT_PERIOD_S
                server.send(uav_telemetry.heartbeat(self))
                server.expire(now)
                cpu, wall = time.process_time(), time.monotonic()
                self.cpu_windows.append(100.0 * (cpu - cpu_mark) / max(wall - wall_mark, 1e-6))
                cpu_mark, wall_mark = cpu, wall
            uav_telemetry.send_events(self)
            self._service_streams(now)
            # Sleep until the next attitude tick, waking for any datagram.
            next_tick = t0 + ((sim.k + n_att - 1) // n_att) * n_att * dt
            timeout = next_tick - time.monotonic()
            if timeout > 0.0:
                readable, _, _ = select.select([fd], [], [], timeout)
            else:
                readable = [fd]
            if readable:
                rx_now = time.monotonic()
                for peer, msg in server.receive(rx_now):
                    self._handle(peer, msg, rx_now)
        self._cpu_total = 100.0 * (time.process_time() - cpu0) / max(time.monotonic() - wall0, 1e-6)

    def _publish_truth(self, pub, t_s: float) -> None:
        q = self.quad
        self._truth_seq += 1
        pub.put(
            Truth(
                t_ns=int(t_s * 1e9),
                seq=self._truth_seq,
                vehicle=self.name,
                position_m=q.position_m,
                quaternion_wxyz=q.quaternion_wxyz,
                velocity_mps=q.velocity_mps,
                rates_radps=q.rates_radps,
            )
        )
        self.counters["truth_published"] += 1

    def stats(self) -> dict:
        lat = sorted(self._latency_s)

        def pct(p: float) -> float:
            return round(1e3 * lat[min(len(lat) - 1, int(p * len(lat)))], 3) if lat else 0.0

        windows = self.cpu_windows
        srv = self.server.counters.as_dict() if self.server is not None else {}
        return {
            **self.counters,
            "cpu_percent": round(self._cpu_total, 2),
            "cpu_percent_max_1s": round(max(windows[1:], default=0.0), 2),
            "setpoint_to_motor_ms": {"p50": pct(0.5), "p99": pct(0.99), "max": pct(1.0) if lat else 0.0},
            "autopilot": {
                "setpoints_rejected": self.ap.setpoints_rejected,
                "vision_accepted": self.ap.vision_accepted,
                "vision_rejected": self.ap.vision_rejected,
                "nonfinite_motor_inputs": self.quad.nonfinite_inputs,
            },
            "mavlink": srv,
        }

    def _print_stats(self) -> None:
        self.trace.close()
        print(f"uav {self.name} stats {json.dumps(self.stats(), separators=(',', ':'))}", flush=True)

    # ------------------------------------------------------------------ MAVLink

    def _service_streams(self, now: float) -> None:
        server = self.server
        for peer in server.peers():
            for msg_id in server.due(peer, now):
                msg = uav_telemetry.build(self, msg_id, now)
                if msg is not None:
                    server.send(msg, peer)
            for _ in range(_PARAMS_PER_TICK):
                if not peer.outbox:
                    break
                server.send(peer.outbox.popleft(), peer)

    def _handle(self, peer: Peer, msg, now: float) -> None:
        kind = msg.get_type()
        handler = uav_commands.HANDLERS.get(kind)
        if handler is None:
            self.counters["unhandled"] += 1
            return
        try:
            handler(self, peer, msg, now)
        except Exception as exc:  # noqa: BLE001 - no frame may take the autopilot down
            # A frame that decodes but carries nonsense for its handler: dropped, counted,
            # reported at most every few seconds.
            self.counters["handler_errors"] += 1
            if now - self._last_error_report_s > 5.0:
                self._last_error_report_s = now
                print(f"uav {self.name}: dropped {kind} ({type(exc).__name__}: {exc}); "
                      f"{self.counters['handler_errors']} so far", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m vehicles_sim uav", description="simulated PX4-like quadrotor autopilot")
    p.add_argument("--config", type=pathlib.Path, default=None)
    p.add_argument("--name", default=None, help="the follower this process simulates (default: the first)")
    p.add_argument("--vision-from-truth", action="store_true",
                   help="feed the autopilot's vision input from the model's own pose (a perfect onboard mocap)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    args = p.parse_args(argv)
    cfg = load_config_or_exit(args.config, prog="uav")
    name = args.name or cfg.team.followers[0].name
    stop = install_stop_signals()
    try:
        node = UavNode(cfg, name, vision_from_truth=args.vision_from_truth)
    except NodeError as exc:
        print(f"uav: config error: {args.config or 'default config'}: {exc}", file=sys.stderr, flush=True)
        return 2
    try:
        return node.run(stop, duration_s=args.duration)
    except OSError as exc:
        print(f"uav {name}: {exc}", file=sys.stderr, flush=True)
        return 1
