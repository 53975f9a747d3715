"""The UGV and the simulation's truth over Zenoh, as the station driver's protocols
(:class:`gcs.core.interfaces.UgvLink`, :class:`gcs.core.interfaces.TruthSource`).

The UGV link publishes ``DriveCmd`` on ``tandem/<dep>/<ugv>/cmd/drive`` (a command
topic: real-time priority, express, dropped rather than queued) and reads the car's
``UgvState`` and its liveliness token. Freshness is judged on this host's clock: a
state report counts while it arrived recently, whatever its own stamp says.
"""

from __future__ import annotations

import math

from gcs.adapters.bus import Bus
from gcs.adapters.schemas import DriveCmd, Truth, UgvState
from gcs.config import Config
from gcs.core.frames import euler_from_quat
from gcs.core.interfaces import DriveCommand, TruthState, UgvStatus


class ZenohUgvLink:
    def __init__(self, bus: Bus, cfg: Config) -> None:
        k = bus.keys
        self.name = cfg.ugv.name
        self.valid_for_ms = cfg.ugv.command_valid_for_ms
        self._pub = bus.publisher(k.drive(self.name), DriveCmd, command=True)
        self._state = bus.subscribe(k.ugv_state(self.name), UgvState, depth=1)
        self._alive = bus.watch_alive()
        hz = cfg.sim.ugv.state_hz
        # A few report periods without one: the speed loop falls back to mocap's speed.
        self._state_max_age_ns = int(3e9 / hz) if hz > 0 else 200_000_000
        self._last: UgvState | None = None
        self._last_arrival_ns = 0
        self.seq = 0

    def send_drive(self, t_ns: int, cmd: DriveCommand) -> None:
        self.seq += 1
        self._pub.put(DriveCmd(t_ns=t_ns, seq=self.seq, speed_mps=cmd.speed_mps, steer_rad=cmd.steer_rad,
                               valid_for_ms=self.valid_for_ms))

    def ugv_status(self, now_ns: int) -> UgvStatus:
        st = self._state.latest()
        if st is not None:
            self._last, self._last_arrival_ns = st, now_ns
        alive = self.name in self._alive.poll()
        fresh = self._last is not None and now_ns - self._last_arrival_ns <= self._state_max_age_ns
        speed = self._last.speed_mps if fresh and alive and math.isfinite(self._last.speed_mps) else math.nan
        return UgvStatus(alive=alive, speed_mps=speed)

    @property
    def alive_nodes(self) -> set[str]:
        return self._alive.poll()


class ZenohTruth:
    """The simulated vehicles' truth (``tandem/<dep>/sim/*/truth``), for scoring only."""

    def __init__(self, bus: Bus) -> None:
        self._sub = bus.subscribe(bus.keys.truth_all(), Truth, depth=64)
        self._latest: dict[str, TruthState] = {}

    def truth(self) -> dict[str, TruthState]:
        for tr in self._sub.drain():
            self._latest[tr.vehicle] = TruthState(
                tuple(tr.position_m), euler_from_quat(tr.quaternion_wxyz), tuple(tr.velocity_mps), tr.rates_radps[2]
            )
        return self._latest
