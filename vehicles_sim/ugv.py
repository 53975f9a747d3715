"""The simulated UGV, pure: bicycle kinematics plus the deadman, on the caller's clock."""

from __future__ import annotations

import math

from gcs.adapters.schemas import DriveCmd
from gcs.core.control.trajectory import Path
from vehicles_sim.models.bicycle import Bicycle
from vehicles_sim.params import bicycle_params


class SimUgv:
    """The simulated car: the bicycle model (eq. 1) and the firmware's deadman, stepped
    by an explicit clock (``now_ns``): the UGV process passes the wall clock, the
    in-process simulation its simulated one.

    Step signature: ``on_command(cmd, now_ns) -> accepted`` as commands arrive, then
    ``step(now_ns)`` at ``rates.ugv_hz``."""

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
