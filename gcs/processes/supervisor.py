"""What the launcher watches of the simulated team: the vehicles' truth and the GCS's
status, over Zenoh, from a session of its own (role ``supervisor``: it only listens).

The launcher never stops a vehicle that is still in the air or a UGV still moving
unless forced: :meth:`TeamWatch.safe` says when every UAV is on the ground (or its
process is gone) and the UGV is at rest. The same record of truth measures faults
(``tandem run --inject``): where each UAV was, how fast it moved, when it touched down.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

from gcs.adapters.bus import Bus, zenoh_settings
from gcs.adapters.schemas import GcsStatus, Truth
from gcs.config import Config

UAV_ON_GROUND_M = 0.05
"""A UAV whose true height is below this (and slow) is on the ground."""
AT_REST_MPS = 0.03


@dataclass
class Track:
    """One vehicle's recent truth on the watcher's clock."""

    t_s: deque = field(default_factory=lambda: deque(maxlen=4000))
    xyz: deque = field(default_factory=lambda: deque(maxlen=4000))
    speed: deque = field(default_factory=lambda: deque(maxlen=4000))
    vz: deque = field(default_factory=lambda: deque(maxlen=4000))

    def add(self, t: float, tr: Truth) -> None:
        self.t_s.append(t)
        self.xyz.append(tuple(tr.position_m))
        v = tr.velocity_mps
        self.speed.append(math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))
        self.vz.append(v[2])

    @property
    def last_xyz(self) -> tuple[float, float, float] | None:
        return self.xyz[-1] if self.xyz else None

    @property
    def last_t(self) -> float:
        return self.t_s[-1] if self.t_s else -math.inf


class TeamWatch:
    """A context manager: a listening Zenoh session; call :meth:`poll` often."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.uavs = [f.name for f in cfg.team.followers]
        self.ugv = cfg.ugv.name
        self.tracks: dict[str, Track] = {n: Track() for n in (self.ugv, *self.uavs)}
        self.phase: str | None = None
        self.phase_since_s: dict[str, float] = {}
        self.status: GcsStatus | None = None
        self.status_t_s = -math.inf
        self._bus = Bus(zenoh_settings(cfg, role="supervisor"), deployment=cfg.deployment.name, node="supervisor")

    def __enter__(self) -> TeamWatch:
        self._bus.__enter__()
        k = self._bus.keys
        self._truth = self._bus.subscribe(k.truth_all(), Truth, depth=512)
        self._status = self._bus.subscribe(k.gcs_status(), GcsStatus, depth=8)
        return self

    def __exit__(self, *exc: object) -> None:
        self._bus.__exit__(*exc)

    @property
    def bus(self) -> Bus:
        return self._bus

    def poll(self) -> None:
        now = time.monotonic()
        for tr in self._truth.drain():
            track = self.tracks.get(tr.vehicle)
            if track is not None:
                track.add(now, tr)
        for st in self._status.drain():
            self.status, self.status_t_s = st, now
            if st.phase != self.phase:
                self.phase = st.phase
                self.phase_since_s.setdefault(st.phase, now)

    def fresh(self, name: str, now: float, max_age_s: float = 0.5) -> bool:
        return now - self.tracks[name].last_t <= max_age_s

    def uav_on_ground(self, name: str) -> bool:
        t = self.tracks[name]
        return bool(t.xyz) and t.xyz[-1][2] < UAV_ON_GROUND_M and t.speed[-1] < 0.1

    def ugv_at_rest(self) -> bool:
        t = self.tracks[self.ugv]
        return bool(t.speed) and t.speed[-1] < AT_REST_MPS

    def safe(self, alive: dict[str, bool]) -> bool:
        """Every UAV whose process lives is on the ground, and the UGV (if it lives) is at
        rest: only then may the launcher stop the vehicles."""
        now = time.monotonic()
        for name in self.uavs:
            if alive.get(name, False) and not (self.fresh(name, now) and self.uav_on_ground(name)):
                return False
        if alive.get("ugv", False) and not (self.fresh(self.ugv, now) and self.ugv_at_rest()):
            return False
        return True
