"""The simulated UGV, pure: bicycle kinematics plus the deadman, on the caller's clock."""

from __future__ import annotations

import math

from gcs.adapters.schemas import DriveCmd
from gcs.core.control.trajectory import Path
from vehicles_sim.models.bicycle import Bicycle
from vehicles_sim.params import bicycle_params

REJECT_REASONS = ("rejected_nonfinite", "rejected_future", "rejected_stale", "rejected_order")


class SimUgv:
    """The simulated car: the bicycle model (eq. 1) and the firmware's deadman, stepped
    by an explicit clock (``now_ns``): the UGV process passes the wall clock, the
    in-process simulation its simulated one.

    Step signature: ``on_command(cmd, now_ns) -> accepted`` as commands arrive (``now_ns``
    is the ARRIVAL on this car's clock), then ``step(now_ns)`` at ``rates.ugv_hz``.

    A sender's stamp and seq are checked, never trusted alone. The rule, in order:

    1. a non-finite speed or steering is rejected;
    2. a stamp further than ``[sim.ugv] max_clock_skew_s`` after its arrival is
       implausible and rejected outright (it can never become the "newest" command and
       lock the others out, as a stamp of +1 h with seq 2^62 did);
    3. a command already older than its validity when it arrives is rejected (stale);
    4. among plausible commands the newest STAMP wins: one stamped before the held one
       is rejected (reordered); seq only breaks a tie of equal stamps. Since every held
       stamp is at most the skew ahead of this clock, a later command is never locked
       out for longer than that;
    5. speed and steering beyond the car's limits are clipped to them (counted).

    A taken command holds for ``min(valid_for_ms, [sim.ugv] max_command_valid_ms)``
    from its ARRIVAL; after that the deadman brakes to rest (steering held)."""

    def __init__(self, cfg, *, now_ns: int) -> None:
        self.cfg = cfg
        u = cfg.ugv
        path = Path.from_waypoints(cfg.trajectory.waypoints_m, spacing_m=cfg.trajectory.spacing_m)
        self.model = Bicycle(bicycle_params(cfg), x_m=u.start_m[0], y_m=u.start_m[1], yaw_rad=path.heading_at(0.0))
        self._skew_ns = round(cfg.sim.ugv.max_clock_skew_s * 1e9)
        self._cap_ms = cfg.sim.ugv.max_command_valid_ms
        self._speed_max = u.speed_max_mps
        self._steer_max = u.steer_limit_rad
        self.cmd: DriveCmd | None = None
        """The held command, already clipped to the car's limits."""
        self._expires_ns = now_ns  # when the held command stops holding
        self.counters: dict[str, int] = {"accepted": 0, **{r: 0 for r in REJECT_REASONS}, "clipped": 0}
        self.mode = "stopped"
        self._last_t_ns = now_ns

    @property
    def rejected(self) -> int:
        return sum(self.counters[r] for r in REJECT_REASONS)

    def _reject(self, reason: str) -> bool:
        self.counters[reason] += 1
        return False

    def on_command(self, cmd: DriveCmd, now_ns: int) -> bool:
        """Take ``cmd``, arrived at ``now_ns``, unless the rule above rejects it."""
        if not (math.isfinite(cmd.speed_mps) and math.isfinite(cmd.steer_rad)):
            return self._reject("rejected_nonfinite")
        if cmd.t_ns - now_ns > self._skew_ns:
            return self._reject("rejected_future")
        valid_ns = min(cmd.valid_for_ms, self._cap_ms) * 1_000_000
        if now_ns - cmd.t_ns > valid_ns:
            return self._reject("rejected_stale")
        held = self.cmd
        if held is not None and (cmd.t_ns < held.t_ns or (cmd.t_ns == held.t_ns and cmd.seq <= held.seq)):
            return self._reject("rejected_order")
        speed = min(max(cmd.speed_mps, -self._speed_max), self._speed_max)
        steer = min(max(cmd.steer_rad, -self._steer_max), self._steer_max)
        if speed != cmd.speed_mps or steer != cmd.steer_rad:
            self.counters["clipped"] += 1
            cmd = DriveCmd(t_ns=cmd.t_ns, seq=cmd.seq, speed_mps=speed, steer_rad=steer, valid_for_ms=cmd.valid_for_ms)
        self.cmd = cmd
        self._expires_ns = now_ns + valid_ns
        self.counters["accepted"] += 1
        return True

    def step(self, now_ns: int) -> None:
        dt = (now_ns - self._last_t_ns) / 1e9
        self._last_t_ns = now_ns
        if dt <= 0.0:
            return
        c = self.cmd
        if c is not None and now_ns <= self._expires_ns:
            self.mode = "drive"
            speed, steer = c.speed_mps, c.steer_rad
        else:
            # Deadman: no fresh command, brake to rest and keep the wheels where they are.
            self.mode = "stopped"
            speed, steer = 0.0, self.model.steer_rad
        self.model.step(dt, speed_cmd_mps=speed, steer_cmd_rad=steer)
