"""``python -m vehicles_sim ugv --config F``: the simulated QCar-like UGV as a process.

It subscribes to its DriveCmd on Zenoh, applies the newest one to the bicycle model
(eq. 1) in real time, brakes to rest (speed command 0, steering held) when that
command is older than its own ``valid_for_ms`` — the deadman a real car's firmware
has — and publishes its state and its truth. It holds a liveliness token for as long
as it runs.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import threading
import time

from gcs.adapters.bus import Bus, zenoh_settings
from gcs.core.control.trajectory import Path
from gcs.core.frames import quat_from_euler
from gcs.processes.runtime import FixedRateLoop, install_stop_signals, load_config_or_exit, ready
from gcs.adapters.schemas import DriveCmd, Truth, UgvState
from gcs.adapters.trace import Trace
from vehicles_sim.models.bicycle import BODY_HEIGHT_M, Bicycle
from vehicles_sim.params import bicycle_params


class UgvNode:
    """The UGV's command handling, apart from the loop so tests can drive it."""

    def __init__(self, cfg, *, now_ns: int) -> None:
        self.cfg = cfg
        u = cfg.ugv
        path = Path.from_waypoints(cfg.trajectory.waypoints_m, spacing_m=cfg.trajectory.spacing_m)
        self.model = Bicycle(bicycle_params(cfg), x_m=u.start_m[0], y_m=u.start_m[1], yaw_rad=path.heading_at(0.0))
        self.cmd: DriveCmd | None = None
        self.rejected = 0
        self.mode = "stopped"
        self._last_t_ns = now_ns

    def on_command(self, cmd: DriveCmd, now_ns: int) -> bool:
        """Take a command unless it is older than the one held, or already expired."""
        if self.cmd is not None and cmd.seq <= self.cmd.seq and cmd.t_ns <= self.cmd.t_ns:
            self.rejected += 1
            return False
        if not (math.isfinite(cmd.speed_mps) and math.isfinite(cmd.steer_rad)):
            self.rejected += 1
            return False
        if now_ns - cmd.t_ns > cmd.valid_for_ms * 1_000_000:
            self.rejected += 1
            return False
        self.cmd = cmd
        return True

    def step(self, now_ns: int) -> None:
        dt = (now_ns - self._last_t_ns) / 1e9
        self._last_t_ns = now_ns
        if dt <= 0.0:
            return
        c = self.cmd
        if c is not None and now_ns - c.t_ns <= c.valid_for_ms * 1_000_000:
            self.mode = "drive"
            speed, steer = c.speed_mps, c.steer_rad
        else:
            # Deadman: no fresh command, brake to rest and keep the wheels where they are.
            self.mode = "stopped"
            speed, steer = 0.0, self.model.steer_rad
        # Bicycle.step clips to the vehicle's speed and steering limits.
        self.model.step(dt, speed_cmd_mps=speed, steer_cmd_rad=steer)


def run(cfg, *, stop, duration_s: float | None = None) -> int:
    name = cfg.ugv.name
    with Bus(zenoh_settings(cfg, role="ugv"), deployment=cfg.deployment.name, node=name) as bus:
        keys = bus.keys
        # Notifying (callback-fed) only to learn each command's arrival time; the loop
        # still takes the newest at its own rate.
        sub = bus.subscribe_notify(keys.drive(name), DriveCmd, threading.Event(), depth=1)
        trace = Trace(name)
        pub_state = bus.publisher(keys.ugv_state(name), UgvState)
        pub_truth = bus.publisher(keys.truth(name), Truth)
        loop = FixedRateLoop(cfg.rates.ugv_hz)
        node = UgvNode(cfg, now_ns=time.monotonic_ns())
        state_every = max(1, round(cfg.rates.ugv_hz / cfg.sim.ugv.state_hz))
        ready(f"ugv {name} up")
        t_end = None if duration_s is None else time.monotonic() + duration_s
        seq = 0
        while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
            loop.wait(stop)
            now = time.monotonic_ns()
            cmd = sub.latest()
            if cmd is not None:
                trace("drive", cmd.seq, sub.last_arrival_ns)
                node.on_command(cmd, now)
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
            if seq % state_every == 0:
                pub_state.put(
                    UgvState(
                        t_ns=now,
                        seq=seq // state_every,
                        speed_mps=m.speed_mps,
                        steer_rad=m.steer_rad,
                        mode=node.mode,
                        commands_rejected=node.rejected + sub.malformed,
                    )
                )
        trace.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m vehicles_sim ugv", description="simulated UGV (bicycle, eq. 1)")
    p.add_argument("--config", type=pathlib.Path, default=None)
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    args = p.parse_args(argv)
    cfg = load_config_or_exit(args.config, prog="ugv")
    return run(cfg, stop=install_stop_signals(), duration_s=args.duration)
