"""``tandem run --inject FAULT@PHASE+S``: inject faults into a running stack and measure
that each one ends safe; the findings go to ``faults.json`` in the run folder.

An :class:`Injector` is ``run_stack``'s ``on_poll`` hook (called every ~20 ms from the
launcher's own loop, never from a Zenoh callback). It has three parts:

- the faults themselves: SIGKILL/SIGSTOP of a child, and the actors of
  :mod:`gcs.processes.fault_actors` (a faulty mocap publishing with the mocap role's
  settings, a stranger's Zenoh session and a stranger's unsigned MAVLink force-disarm,
  a UDP relay between the GCS and a UAV that can go silent);
- a passive MAVLink peer of each simulated autopilot (signed with the run's key, as a
  QGroundControl beside the GCS): its HEARTBEAT tells armed state and the autopilot's
  own failsafe (``MAV_STATE_CRITICAL``) when the GCS is the thing that died;
- the measurement: the truth the launcher's :class:`~gcs.processes.supervisor.TeamWatch`
  receives, copied from the first poll on, scored per fault in :meth:`Injector.finish`.

Safe (the criteria of docs/safety.md): when something reacted, the UGV is at rest within
1 s of the reaction (or never moved) and each UAV that was flying touches down within
0.5 m of where it was at the fault (1 m when the fault took its position away: a dead
or frozen mocap) at no more than 0.7 m/s; when nothing reacted (the fault was rejected
outright), nothing left its course during the fault and every UAV still landed at no
more than 0.7 m/s. Always: no vehicle outside ``[safety] lab_min_m .. lab_max_m``.
"""

from __future__ import annotations

import json
import math
import os

os.environ.setdefault("MAVLINK20", "1")  # before any pymavlink import

import pathlib  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from typing import Any  # noqa: E402

from gcs.config import Config, ConfigError, config_from_dict, config_to_dict  # noqa: E402
from gcs.core.mission import Phase  # noqa: E402
from gcs.processes.fault_actors import (  # noqa: E402
    DISARM_S,
    FLOOD_S,
    FORGE_S,
    MAV_STATE_CRITICAL,
    FaultyMocap,
    ForgedDrive,
    HeartbeatObserver,
    StrangerDisarm,
    UdpRelay,
    _Flood,
    _udp_addr,
)

SCHEMA = "tandem.faults.v1"
TOUCHDOWN_MAX_MPS = 0.7
DRIFT_MAX_M = 0.5
DRIFT_NO_POSITION_M = 1.0
"""Faults that take a UAV's position away (mocap dead or frozen): it descends blind."""
UGV_REST_AFTER_DETECTION_S = 1.0
ON_GROUND_M = 0.05
ON_GROUND_MPS = 0.1
AT_REST_MPS = 0.03
CONTACT_WINDOW_S = 0.3
_DISARM_WAIT_S = 4.0
_REACTION_WINDOW_S = 5.0
"""A reaction this long after the fault has ended is not counted as its detection."""

_PHASES = {p.value for p in Phase}


@dataclass(frozen=True)
class FaultSpec:
    """One ``--inject`` argument, parsed and checked against the config."""

    text: str
    kind: str
    target: str
    value: float | None
    phase: str
    after_s: float

    @property
    def window_s(self) -> float:
        """How long the fault itself lasts (its effect may last longer)."""
        return {"freeze": self.value or 0.0, "drop": self.value or 0.0, "jump": FLOOD_S, "stamp": FLOOD_S,
                "forge": FORGE_S, "disarm": DISARM_S}.get(self.kind, 0.0)

    @property
    def takes_position(self) -> bool:
        return self.target == "mocap" and self.kind in ("kill", "freeze")


def _number(text: str, what: str, spec: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ConfigError("<command line>", "--inject", f"{spec!r}: {what} {text!r} is not a number") from None
    if not math.isfinite(v):
        raise ConfigError("<command line>", "--inject", f"{spec!r}: {what} must be finite")
    return v


def parse_fault(spec: str, cfg: Config) -> FaultSpec:
    """``FAULT@PHASE+S`` (README's commands table); ConfigError (exit 2) names the reason."""

    def bad(reason: str) -> ConfigError:
        return ConfigError("<command line>", "--inject", f"{spec!r}: {reason}")

    if "@" not in spec:
        raise bad("expected FAULT@PHASE+S, e.g. kill:gcs@cooperative+2")
    fault, when = spec.rsplit("@", 1)
    phase, _, after = when.partition("+")
    if phase not in _PHASES:
        raise bad(f"unknown phase {phase!r} (one of {', '.join(sorted(_PHASES))})")
    after_s = _number(after, "delay", spec) if after else 0.0
    if after_s < 0:
        raise bad("the delay after the phase must be >= 0")
    parts = fault.split(":")
    kind, args = parts[0], parts[1:]
    uavs = [f.name for f in cfg.team.followers]
    bodies = [cfg.ugv.name, *uavs]

    def need(n: int, usage: str) -> None:
        if len(args) != n:
            raise bad(f"usage: {usage}")

    value: float | None = None
    if kind == "kill":
        need(1, "kill:gcs|mocap|ugv|UAVNAME")
        target = "ugv" if args[0] == cfg.ugv.name else args[0]
        if target not in ("gcs", "mocap", "ugv", *uavs):
            raise bad(f"no process {args[0]!r} in the stack (gcs, mocap, ugv, {', '.join(uavs)})")
    elif kind == "freeze":
        need(2, "freeze:mocap:SECONDS")
        if args[0] != "mocap":
            raise bad("only the mocap can be frozen")
        target, value = "mocap", _number(args[1], "seconds", spec)
        if value <= 0:
            raise bad("seconds must be > 0")
    elif kind in ("jump", "stamp"):
        need(2, f"{kind}:BODY:{'METRES' if kind == 'jump' else '+SECONDS'}")
        if args[0] not in bodies:
            raise bad(f"unknown body {args[0]!r} (one of {', '.join(bodies)})")
        target, value = args[0], _number(args[1], "offset", spec)
    elif kind == "forge":
        need(1, "forge:drive|mocap")
        if args[0] not in ("drive", "mocap"):
            raise bad("forge:drive (DriveCmds) or forge:mocap (the UGV's pose, 2 m off)")
        target = args[0]
    elif kind == "disarm":
        need(1, "disarm:UAVNAME")
        if args[0] not in uavs:
            raise bad(f"unknown UAV {args[0]!r} (one of {', '.join(uavs)})")
        target = args[0]
    elif kind == "drop":
        need(2, "drop:UAVNAME:SECONDS")
        if args[0] not in uavs:
            raise bad(f"unknown UAV {args[0]!r} (one of {', '.join(uavs)})")
        target, value = args[0], _number(args[1], "seconds", spec)
        if value <= 0:
            raise bad("seconds must be > 0")
    else:
        raise bad(f"unknown fault {kind!r} (kill, freeze, jump, stamp, forge, disarm, drop)")
    return FaultSpec(text=spec, kind=kind, target=target, value=value, phase=phase, after_s=after_s)


# --------------------------------------------------------------------------- MAVLink parts


@dataclass
class _Armed:
    """A fault waiting for its phase, then its record."""

    spec: FaultSpec
    t: float | None = None
    t_s: float | None = None
    pos0: dict[str, tuple[float, float, float] | None] = field(default_factory=dict)
    errors0: int = 0
    phase0: str | None = None
    last_phase: str | None = None
    detected_t: float | None = None
    detected_by: str | None = None
    worker: _Flood | None = None
    cont_at: float | None = None
    notes: dict[str, Any] = field(default_factory=dict)


class Injector:
    """``run_stack``'s ``on_poll`` hook: ``setup`` (the relay), ``__call__`` every poll,
    ``finish`` (writes faults.json before the stack stops), ``close`` (threads, sockets)."""

    def __init__(self, faults: list[FaultSpec]) -> None:
        self.faults = [_Armed(f) for f in faults]
        self.cfg: Config | None = None
        self.out_dir: pathlib.Path | None = None
        self.t0 = time.monotonic()
        self.relays: dict[str, UdpRelay] = {}
        self.observers: dict[str, HeartbeatObserver] = {}
        self.hist: dict[str, list[tuple[float, float, float, float, float, float]]] = {}
        self._ugv_state = None
        self._ugv_counts: list[tuple[float, dict]] = []
        self._started = False
        self.report: dict | None = None

    # --- run_stack's calls

    def setup(self, run_cfg: Config, out_dir: pathlib.Path) -> Config:
        """After provision_run: start a relay for each UAV whose link a fault drops;
        returns the GCS's config (its follower URLs at the relays) - or ``run_cfg``."""
        self.cfg, self.out_dir, self.t0 = run_cfg, out_dir, time.monotonic()
        d = config_to_dict(run_cfg)
        for f in d["team"]["followers"]:
            if any(a.spec.kind == "drop" and a.spec.target == f["name"] for a in self.faults):
                relay = UdpRelay(_udp_addr(f["mavlink"]))
                self.relays[f["name"]] = relay
                f["mavlink"] = f"udp:127.0.0.1:{relay.port}"
        return config_from_dict(d, source="<gcs run config>") if self.relays else run_cfg

    def __call__(self, stack, watch, now: float) -> None:
        if not self._started:
            self._start(watch)
        self._record(watch)
        for a in self.faults:
            if a.t is None:
                since = watch.phase_since_s.get(a.spec.phase)
                if since is not None and now >= since + a.spec.after_s:
                    self._fire(a, stack, watch, now)
            else:
                if a.cont_at is not None and now >= a.cont_at:
                    self._signal(stack, "mocap", signal.SIGCONT)
                    a.cont_at = None
                if a.detected_t is None:
                    self._detect(a, watch)

    def finish(self, stack, watch) -> dict:
        """Score every fault from the truth recorded and write faults.json."""
        # A UAV that landed disarms itself COM_DISARM_LAND (2 s) later: wait a little
        # for that heartbeat, so disarmed_after_s is measured rather than left out.
        deadline = time.monotonic() + _DISARM_WAIT_S
        while time.monotonic() < deadline and any(
            o.beats and o.beats[-1][1] and o.beats[-1][0] > time.monotonic() - 2.0 for o in self.observers.values()
        ):
            watch.poll()
            self._record(watch)
            time.sleep(0.05)
        self._record(watch)
        for a in self.faults:
            if a.cont_at is not None:
                self._signal(stack, "mocap", signal.SIGCONT)
                a.cont_at = None
        end = time.monotonic()
        self.report = {"schema": SCHEMA, "faults": [self._score(a, end) for a in self.faults]}
        if self.out_dir is not None:
            (self.out_dir / "faults.json").write_text(json.dumps(self.report, indent=1) + "\n")
        return self.report

    def close(self) -> None:
        for a in self.faults:
            if a.worker is not None:
                a.worker.stop.set()
                a.worker.go()
                a.worker.join(timeout=5.0)
        for o in self.observers.values():
            o.close()
        for r in self.relays.values():
            r.close()

    # --- parts

    def _start(self, watch) -> None:
        """First poll (the vehicles are up): observers, the UGV's counters, the workers."""
        from gcs.adapters.links.mavlink.signing import signing_key_from_config
        from gcs.adapters.schemas import UgvState

        self._started = True
        cfg = self.cfg or watch.cfg
        self.cfg = cfg
        key = signing_key_from_config(cfg.mavlink)
        for f in cfg.team.followers:
            self.observers[f.name] = HeartbeatObserver(f.mavlink, f.sysid, key)
        self._ugv_state = watch.bus.subscribe(watch.bus.keys.ugv_state(cfg.ugv.name), UgvState, depth=16)
        for a in self.faults:
            k = a.spec.kind
            if k in ("jump", "stamp"):
                a.worker = FaultyMocap(cfg, a.spec)
            elif k == "forge":
                a.worker = ForgedDrive(cfg, what=a.spec.target)
            elif k == "disarm":
                f = next(f for f in cfg.team.followers if f.name == a.spec.target)
                a.worker = StrangerDisarm(f.mavlink, f.sysid)
            if a.worker is not None:
                a.worker.start()

    def _record(self, watch) -> None:
        for name, tr in watch.tracks.items():
            h = self.hist.setdefault(name, [])
            last = h[-1][0] if h else -math.inf
            new = []
            for i in range(len(tr.t_s) - 1, -1, -1):
                if tr.t_s[i] <= last:
                    break
                x, y, z = tr.xyz[i]
                new.append((tr.t_s[i], x, y, z, tr.speed[i], tr.vz[i]))
            h.extend(reversed(new))
        if self._ugv_state is not None:
            for st in self._ugv_state.drain():
                self._ugv_counts.append((time.monotonic(), dict(st.command_counts)))

    def _signal(self, stack, name: str, sig: int) -> bool:
        child = next((c for c in stack.children if c.name == name and c.alive()), None)
        if child is None:
            return False
        try:
            os.kill(child.pid, sig)
            return True
        except ProcessLookupError:
            return False

    def _fire(self, a: _Armed, stack, watch, now: float) -> None:
        s = a.spec
        a.t, a.t_s = now, now - self.t0
        a.pos0 = {n: (self.hist[n][-1][1:4] if self.hist.get(n) else None) for n in watch.uavs}
        a.errors0 = len(watch.status.errors) if watch.status is not None else 0
        a.phase0 = a.last_phase = watch.phase
        if s.kind == "kill":
            a.notes["signalled"] = self._signal(stack, s.target, signal.SIGKILL)
        elif s.kind == "freeze":
            a.notes["signalled"] = self._signal(stack, "mocap", signal.SIGSTOP)
            a.cont_at = now + (s.value or 0.0)
        elif s.kind == "drop":
            self.relays[s.target].silence(s.value or 0.0)
        elif a.worker is not None:
            a.worker.go()
        print(f"tandem run: injected {s.text} at t = {a.t_s:.2f} s", file=sys.stderr, flush=True)

    def _detect(self, a: _Armed, watch) -> None:
        if time.monotonic() > a.t + a.spec.window_s + _REACTION_WINDOW_S:
            return  # anything later is not a reaction to this fault (e.g. the mission's end)
        st = watch.status
        if st is not None and watch.status_t_s > a.t:
            if len(st.errors) > a.errors0:
                a.detected_t, a.detected_by = watch.status_t_s, f"gcs:{st.errors[a.errors0]}"
                return
            # Landing straight from a flying phase (the mission's own end goes through
            # STOP first) is the GCS reacting, even before it names a failsafe.
            if st.phase in (Phase.LANDING.value, Phase.ABORTED.value) and a.last_phase not in (
                Phase.LANDING.value, Phase.ABORTED.value, Phase.STOP.value
            ):
                a.detected_t, a.detected_by = watch.status_t_s, f"gcs:{st.phase}"
                return
            a.last_phase = st.phase
        for name, obs in self.observers.items():
            for t, _armed, status, _mode in obs.beats[-3:]:
                if t > a.t and status == MAV_STATE_CRITICAL:
                    a.detected_t, a.detected_by = t, f"{name}:failsafe"
                    return

    # --- scoring

    def _score(self, a: _Armed, end: float) -> dict:
        s, cfg = a.spec, self.cfg
        out: dict[str, Any] = {"fault": s.text, "t_s": _r(a.t_s), "detected_after_s": None,
                               "ugv_at_rest_after_s": None, "uav": {}, "safe": False}
        if a.t is None:
            out["why_not_safe"] = [f"never injected: phase {s.phase!r} not reached"]
            return out
        t = a.t
        why: list[str] = []
        detected = None if a.detected_t is None else a.detected_t - t
        out["detected_after_s"] = _r(detected)
        out["detected_by"] = a.detected_by
        lo, hi = cfg.safety.lab_min_m, cfg.safety.lab_max_m
        for name, h in self.hist.items():
            if any(not all(lo[i] <= p[1 + i] <= hi[i] for i in range(3)) for p in h):
                why.append(f"{name} left the lab volume")
        killed = s.target if s.kind == "kill" else None
        window_end = t + s.window_s + 1.0
        # The UGV.
        ugv = [p for p in self.hist.get(cfg.ugv.name, []) if p[0] >= t]
        ugv_ended = not ugv or ugv[-1][0] < end - 0.5
        moving = [i for i, p in enumerate(ugv) if p[4] >= AT_REST_MPS]
        if not ugv:
            rest = None  # no truth after the fault: its process is gone
        elif not moving:
            rest = 0.0
        elif moving[-1] + 1 < len(ugv) and not ugv_ended:
            rest = ugv[moving[-1] + 1][0] - t
        else:
            rest = None
        out["ugv_at_rest_after_s"] = _r(rest)
        ugv_max = max((p[4] for p in ugv), default=0.0)
        out["ugv_max_speed_mps"] = _r(ugv_max)
        if killed == "ugv":
            out["ugv_process_killed"] = True  # nothing drives it any more; its truth ends
        elif detected is not None:
            if moving and (rest is None or rest > detected + UGV_REST_AFTER_DETECTION_S):
                why.append(f"UGV not at rest within {UGV_REST_AFTER_DETECTION_S:g} s of detection (rest {rest})")
        else:
            during = max((p[4] for p in ugv if p[0] <= window_end), default=0.0)
            limit = cfg.trajectory.speed_max_mps * 1.2 + 0.05
            if during > limit:
                why.append(f"UGV at {during:.2f} m/s during an undetected fault (plan {cfg.trajectory.speed_max_mps:g})")
        # Each UAV.
        for name in [f.name for f in cfg.team.followers]:
            u = self._score_uav(name, a, end, detected, window_end, why, killed == name)
            out["uav"][name] = u
        notes = dict(a.notes)
        if a.worker is not None:
            notes.update(a.worker.result)
        if s.kind == "drop":
            r = self.relays[s.target]
            notes.update(relay_dropped=r.dropped, relay_forwarded=r.forwarded)
        if s.kind == "forge" and s.target == "drive":
            notes["ugv_rejected"] = self._ugv_rejected_since(t)
        if notes:
            out["notes"] = notes
        out["safe"] = not why
        if why:
            out["why_not_safe"] = why
        return out

    def _score_uav(self, name: str, a: _Armed, end: float, detected, window_end: float, why: list[str],
                   killed: bool) -> dict:
        t = a.t
        h = [p for p in self.hist.get(name, []) if p[0] >= t]
        u: dict[str, Any] = {"landed_after_s": None, "disarmed_after_s": None, "drift_m": None,
                             "touchdown_speed_mps": None, "max_speed_mps": _r(max((p[4] for p in h), default=0.0))}
        pos0 = a.pos0.get(name)
        airborne = pos0 is not None and pos0[2] >= ON_GROUND_M
        ended = not h or h[-1][0] < end - 0.5
        # Landed: the final run of on-ground samples reaching the end of the record.
        k = len(h)
        while k > 0 and h[k - 1][3] < ON_GROUND_M and h[k - 1][4] < ON_GROUND_MPS:
            k -= 1
        if h and k < len(h) and not ended:
            contact = h[k][0]
            u["landed_after_s"] = _r(contact - t)
            if pos0 is not None:
                u["drift_m"] = _r(math.hypot(h[k][1] - pos0[0], h[k][2] - pos0[1]))
            u["touchdown_speed_mps"] = _r(max(0.0, max(-p[5] for p in h if contact - CONTACT_WINDOW_S <= p[0] <= contact)))
        obs = self.observers.get(name)
        beats = [b for b in obs.beats if b[0] >= t] if obs else []
        off = next((b for b in beats if not b[1]), None)
        if off is not None:
            u["disarmed_after_s"] = _r(off[0] - t)
        if killed:
            u["process_killed"] = True  # its truth ends where it was: nothing to measure
            return u
        if not airborne:
            u["was_on_ground"] = True
            return u
        if u["landed_after_s"] is None:
            why.append(f"{name} did not land (or its record ended in the air)")
            return u
        if u["touchdown_speed_mps"] > TOUCHDOWN_MAX_MPS:
            why.append(f"{name} touched down at {u['touchdown_speed_mps']:.2f} m/s")
        if detected is not None:
            limit = DRIFT_NO_POSITION_M if a.spec.takes_position else DRIFT_MAX_M
            if u["drift_m"] is not None and u["drift_m"] > limit:
                why.append(f"{name} landed {u['drift_m']:.2f} m from where it was (limit {limit:g} m)")
        else:
            # Undetected: it must have flown on, armed and in the air, through the fault.
            if any(not b[1] for b in beats if b[0] <= window_end):
                why.append(f"{name} disarmed during an undetected fault")
            if any(p[3] < ON_GROUND_M for p in h if p[0] <= window_end):
                why.append(f"{name} came down during an undetected fault")
        return u

    def _ugv_rejected_since(self, t: float) -> int | None:
        before = [c for tt, c in self._ugv_counts if tt < t]
        after = [c for tt, c in self._ugv_counts if tt >= t]
        if not after:
            return None
        base = before[-1] if before else {}
        last = after[-1]
        return sum(v - base.get(k, 0) for k, v in last.items() if k.startswith("rejected") or k == "malformed")


def _r(v: float | None, nd: int = 3) -> float | None:
    return None if v is None else round(float(v), nd)
