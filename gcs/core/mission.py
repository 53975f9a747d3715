"""Mission phases of the cooperative run (section 4's experiment) and their events.

preflight (mocap bodies tracked, UAV links up, UGV alive) -> arming (setpoints stream,
offboard + arm requested) -> takeoff (to the formation height above the start) ->
hover -> join (blend into the formation reference) -> cooperative (the UGV drives its
trajectory, the UAVs follow) -> stop (UGV halted, UAVs hold) -> landing -> done.

Failures go to ``aborted`` through a failsafe: the UGV stops, airborne UAVs land where
they are. A shutdown (Ctrl-C, ``--duration``, the viewer's Stop) takes the same way
down: landing, then ``aborted``. ``completed`` means the scenario reached ``done`` with
no failsafe and no shutdown. The phase logic is pure: it reads a :class:`MissionInputs` and the clock,
and says what phase it is in; the station acts on the phase.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import NamedTuple


class Phase(enum.StrEnum):
    PREFLIGHT = "preflight"
    ARMING = "arming"
    TAKEOFF = "takeoff"
    HOVER = "hover"
    JOIN = "join"
    COOPERATIVE = "cooperative"
    STOP = "stop"
    LANDING = "landing"
    DONE = "done"
    ABORTED = "aborted"


# Phases in which a UAV is (or may be) in the air.
AIRBORNE = frozenset({Phase.TAKEOFF, Phase.HOVER, Phase.JOIN, Phase.COOPERATIVE, Phase.STOP, Phase.LANDING})


@dataclass(frozen=True, kw_only=True)
class MissionTiming:
    hover_s: float
    join_s: float
    settle_s: float
    stop_hold_s: float
    timeout_s: float
    trajectory_s: float
    """Duration of the UGV's speed profile."""
    landing_timeout_s: float = 20.0
    arming_timeout_s: float = 10.0
    takeoff_timeout_s: float = 20.0


class MissionInputs(NamedTuple):
    bodies_tracked: bool
    uavs_connected: bool
    ugv_alive: bool
    uavs_armed: bool
    uavs_offboard: bool
    uavs_landed: bool
    """Every UAV still connected is on the ground (a UAV that is gone counts as down:
    nothing the GCS does reaches it, and the others must still land)."""
    uavs_at_height: bool
    ugv_stopped: bool
    takeoff_ramp_done: bool
    any_armed: bool | None = None
    """Some connected UAV is armed (None: read ``uavs_armed``); landing ends when none is."""


@dataclass(frozen=True, slots=True)
class Event:
    t_s: float
    kind: str
    data: dict = field(default_factory=dict)


class Mission:
    """Step signature: ``update(t_s, inputs) -> Phase``; events pile up in ``events``
    until the caller drains them with :meth:`drain_events`."""

    def __init__(self, timing: MissionTiming, *, auto_start: bool = True) -> None:
        self.timing = timing
        self.phase = Phase.PREFLIGHT
        self.phase_start_s = 0.0
        self._t0: float | None = None
        self._events: list[Event] = []
        self.failsafes: list[dict] = []
        self._stop_requested = False
        self._land_requested = False
        self._start_requested = auto_start
        self.shutdown_reason: str | None = None

    # --- operator requests (viewer buttons, CLI) --------------------------------

    def request_start(self, t_s: float, reason: str = "operator") -> None:
        self._start_requested = True
        self._events.append(Event(t_s, "request", {"what": "start", "reason": reason}))

    def request_land(self, t_s: float, reason: str = "operator") -> None:
        self._land_requested = True
        self._events.append(Event(t_s, "request", {"what": "land", "reason": reason}))

    def request_stop(self, t_s: float, reason: str = "operator") -> None:
        """Halt the UGV and hold the UAVs: meaningful once they fly in formation; a
        press before then is refused (and logged), not kept for later."""
        accepted = self.phase in (Phase.HOVER, Phase.JOIN, Phase.COOPERATIVE)
        self._stop_requested = accepted
        self._events.append(Event(t_s, "request", {"what": "stop", "reason": reason, "accepted": accepted}))

    def request_shutdown(self, t_s: float, reason: str) -> None:
        """End the run safely now: airborne UAVs land in place and the UGV stops; on the
        ground, the run ends. The mission then ends ``aborted``, not completed."""
        if self.shutdown_reason is not None or self.phase in (Phase.DONE, Phase.ABORTED):
            return
        self.shutdown_reason = reason
        self._events.append(Event(t_s, "shutdown", {"reason": reason, "phase": str(self.phase)}))
        if self.phase == Phase.LANDING:
            return
        self._enter(t_s, Phase.LANDING if self.phase in AIRBORNE else Phase.ABORTED, reason=reason)

    @property
    def completed(self) -> bool:
        """The scenario ended in its final phase with no failsafe and no shutdown."""
        return self.phase == Phase.DONE and not self.failsafes and self.shutdown_reason is None

    def failsafe(self, t_s: float, kind: str, detail: str) -> None:
        """Abort the mission: the UGV stops, airborne UAVs land in place."""
        if self.phase in (Phase.DONE, Phase.ABORTED):
            return
        if any(f["kind"] == kind for f in self.failsafes):
            return  # already acting on it: re-entering would restart the landing
        entry = {"t_s": round(t_s, 4), "kind": kind, "detail": detail, "phase": str(self.phase)}
        self.failsafes.append(entry)
        self._events.append(Event(t_s, "failsafe", entry))
        if self.phase == Phase.LANDING:
            return
        self._enter(t_s, Phase.LANDING if self.phase in AIRBORNE else Phase.ABORTED, reason=kind)

    def drain_events(self) -> list[Event]:
        out, self._events = self._events, []
        return out

    @property
    def aborted(self) -> bool:
        return bool(self.failsafes)

    def _enter(self, t_s: float, phase: Phase, **data) -> None:
        self._events.append(Event(t_s, "phase", {"from": str(self.phase), "to": str(phase), **data}))
        self.phase = phase
        self.phase_start_s = t_s

    def update(self, t_s: float, inp: MissionInputs) -> Phase:
        if self._t0 is None:
            self._t0 = t_s
            self.phase_start_s = t_s
        tm = self.timing
        in_phase = t_s - self.phase_start_s
        ph = self.phase
        # The timeout runs from the start of the mission proper: waiting in preflight
        # (vehicles coming up, the operator's Start) is not flying.
        if ph == Phase.PREFLIGHT:
            self._t0 = t_s
        if ph not in (Phase.DONE, Phase.ABORTED, Phase.LANDING) and t_s - self._t0 > tm.timeout_s:
            self.failsafe(t_s, "mission_timeout", f"mission exceeded {tm.timeout_s:.0f} s")
            return self.phase
        if self._land_requested and ph in AIRBORNE and ph != Phase.LANDING:
            self._enter(t_s, Phase.LANDING, reason="land requested")
            return self.phase
        if self._stop_requested and ph in (Phase.JOIN, Phase.COOPERATIVE, Phase.HOVER):
            self._stop_requested = False
            self._enter(t_s, Phase.STOP, reason="stop requested")
            return self.phase
        if ph == Phase.PREFLIGHT:
            if inp.bodies_tracked and inp.uavs_connected and inp.ugv_alive and self._start_requested:
                self._enter(t_s, Phase.ARMING)
        elif ph == Phase.ARMING:
            if inp.uavs_armed and inp.uavs_offboard:
                self._enter(t_s, Phase.TAKEOFF)
            elif in_phase > tm.arming_timeout_s:
                self.failsafe(t_s, "arming_timeout", "UAVs did not arm in offboard in time")
        elif ph == Phase.TAKEOFF:
            if inp.takeoff_ramp_done and inp.uavs_at_height:
                self._enter(t_s, Phase.HOVER)
            elif in_phase > tm.takeoff_timeout_s:
                self.failsafe(t_s, "takeoff_timeout", "UAVs did not reach the formation height")
        elif ph == Phase.HOVER:
            if in_phase >= tm.hover_s:
                self._enter(t_s, Phase.JOIN)
        elif ph == Phase.JOIN:
            if in_phase >= tm.join_s + tm.settle_s:
                self._enter(t_s, Phase.COOPERATIVE)
        elif ph == Phase.COOPERATIVE:
            if in_phase >= tm.trajectory_s and inp.ugv_stopped:
                self._enter(t_s, Phase.STOP)
        elif ph == Phase.STOP:
            if in_phase >= tm.stop_hold_s:
                self._enter(t_s, Phase.LANDING)
        elif ph == Phase.LANDING:
            ended = self.failsafes or self.shutdown_reason is not None
            armed = inp.uavs_armed if inp.any_armed is None else inp.any_armed
            if inp.uavs_landed and not armed:
                self._enter(t_s, Phase.ABORTED if ended else Phase.DONE)
            elif in_phase > tm.landing_timeout_s:
                # The UAVs' own autopilots were asked to land (station requests); the
                # GCS stops waiting for them rather than sit in LANDING for ever.
                self.failsafe(t_s, "landing_timeout", f"not landed after {tm.landing_timeout_s:.0f} s")
                self._enter(t_s, Phase.ABORTED, reason="landing_timeout")
        return self.phase
