"""``python -m vehicles_sim ugv --config F``: the simulated QCar-like UGV as a process.

It subscribes to its DriveCmd on Zenoh, applies every command that arrived since the
last tick, in arrival order, to the bicycle model (eq. 1) in real time (each judged by
:class:`vehicles_sim.ugv.SimUgv`: stamp against this car's clock, order, limits),
brakes to rest (speed command 0, steering held) when the command it holds has expired —
the deadman a real car's firmware has — and publishes its state (with its command
counters) and its truth. It holds a liveliness token for as long as it runs.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import threading
import time

from gcs.adapters.bus import Bus, zenoh_settings
from gcs.core.frames import quat_from_euler
from gcs.processes.runtime import FixedRateLoop, install_stop_signals, load_config_or_exit, ready
from gcs.adapters.schemas import DriveCmd, Truth, UgvState
from gcs.adapters.trace import Trace
from vehicles_sim.models.bicycle import BODY_HEIGHT_M
from vehicles_sim.ugv import SimUgv

# Samples the drive subscription holds between two ticks: at ugv_hz = 100 a flood of
# 6 kHz still leaves the newest valid command in the queue.
_DRIVE_QUEUE_DEPTH = 64


def run(cfg, *, stop, duration_s: float | None = None) -> int:
    name = cfg.ugv.name
    with Bus(zenoh_settings(cfg, role="ugv"), deployment=cfg.deployment.name, node=name) as bus:
        keys = bus.keys
        # A queue deep enough that a flood (garbage or not) between two ticks cannot
        # evict the valid newest command, as a one-sample ring did; every sample is
        # drained and judged each tick. Notifying only to learn arrival times (trace).
        sub = bus.subscribe_notify(keys.drive(name), DriveCmd, threading.Event(), depth=_DRIVE_QUEUE_DEPTH)
        trace = Trace(name)
        pub_state = bus.publisher(keys.ugv_state(name), UgvState)
        pub_truth = bus.publisher(keys.truth(name), Truth)
        loop = FixedRateLoop(cfg.rates.ugv_hz)
        node = SimUgv(cfg, now_ns=time.monotonic_ns())
        state_every = max(1, round(cfg.rates.ugv_hz / cfg.sim.ugv.state_hz))
        ready(f"ugv {name} up")
        t_end = None if duration_s is None else time.monotonic() + duration_s
        seq = 0
        while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
            loop.wait(stop)
            now = time.monotonic_ns()
            # Arrival is taken as this tick (at most one period late): stricter on
            # staleness, at most a period more lenient on a future stamp.
            cmds = sub.drain()
            for cmd in cmds:
                node.on_command(cmd, now)
            if cmds:
                trace("drive", cmds[-1].seq, sub.last_arrival_ns)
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
                        command_counts={**node.counters, "malformed": sub.malformed},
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
